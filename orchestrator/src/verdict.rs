//! How a node's work ended, from the events of the agent that did it: pure functions of an
//! event, used by the executor (over zenoh) and by the cell simulator alike, so that both decide
//! a node's end by the same rules.
//!
//! - A hand's `finished` counts only with the simulated world's verdict (`success: true`), and
//!   then only if the bench world agrees about the liquid; a completion nothing judged is
//!   `Unverified`, unless the node must be verified.
//! - A `stopped` caused by an e-stop is [`NodeError::EStopped`]: the run is aborted as for any
//!   e-stop, even when the agent saw it before this run did. Any other stop, a failure or a
//!   fault fails the node.

use protocol::{Event, StopCause};

use crate::scheduler::{Completion, NodeError};

/// A hand node's verdict from one of its agent's events; `None`: the work goes on.
/// `liquid` says what the bench world finds wrong with the liquid after a success (asked only
/// then); `must_verify`: a completion nothing judged fails the node.
pub fn hand_node(
    ev: &Event,
    must_verify: bool,
    liquid: impl FnOnce() -> Option<String>,
) -> Option<Result<Completion, NodeError>> {
    Some(match ev {
        Event::Finished {
            success, reasons, ..
        } => match success {
            Some(true) => match liquid() {
                Some(why) => Err(NodeError::Failed(format!("the bench world says no: {why}"))),
                None => Ok(Completion::Verified),
            },
            None if must_verify => Err(NodeError::Failed(
                "completed but not verified, and this node must be verified (no world to judge \
                 it)"
                .into(),
            )),
            None => Ok(Completion::Unverified),
            Some(false) => Err(NodeError::Failed(format!(
                "the simulated world says no: {}",
                reasons.join("; ")
            ))),
        },
        Event::Failed { reason } => Err(NodeError::Failed(reason.clone())),
        Event::Stopped { reason, cause } => Err(stopped(*cause, reason, "stopped: ")),
        _ => return None,
    })
}

/// An arm motion's end from one of its agent's events; `None`: it goes on. `Ok` carries
/// nothing: where the arm arrived is read from its state.
pub fn arm_motion(arm: &str, ev: &Event) -> Option<Result<(), NodeError>> {
    Some(match ev {
        Event::Finished {
            success: Some(true),
            ..
        } => Ok(()),
        Event::Finished { reasons, .. } => Err(NodeError::Failed(format!(
            "arm `{arm}` did not arrive: {}",
            reasons.join("; ")
        ))),
        Event::Failed { reason } => Err(NodeError::Failed(format!("arm `{arm}`: {reason}"))),
        Event::Stopped { reason, cause } => {
            Err(stopped(*cause, reason, &format!("arm `{arm}` stopped: ")))
        }
        Event::Fault { reason } => Err(NodeError::Failed(format!("arm `{arm}` fault: {reason}"))),
        _ => return None,
    })
}

fn stopped(cause: StopCause, reason: &str, prefix: &str) -> NodeError {
    match cause {
        StopCause::Estop => NodeError::EStopped(
            reason
                .strip_prefix("e-stop: ")
                .unwrap_or(reason)
                .to_string(),
        ),
        _ => NodeError::Failed(format!("{prefix}{reason}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn finished(success: Option<bool>) -> Event {
        Event::Finished {
            success,
            reasons: vec!["cap still on".into()],
            hand_s: 1.0,
            readings: vec![],
        }
    }

    #[test]
    fn only_the_world_verifies_a_hand_node() {
        let ok = || None;
        assert_eq!(
            hand_node(&finished(Some(true)), true, ok),
            Some(Ok(Completion::Verified))
        );
        assert_eq!(
            hand_node(&finished(None), false, ok),
            Some(Ok(Completion::Unverified))
        );
        assert!(matches!(
            hand_node(&finished(None), true, ok),
            Some(Err(NodeError::Failed(_)))
        ));
        assert!(matches!(
            hand_node(&finished(Some(false)), false, ok),
            Some(Err(NodeError::Failed(w))) if w.contains("cap still on")
        ));
        assert!(matches!(
            hand_node(&finished(Some(true)), false, || Some("2 µL spilled".into())),
            Some(Err(NodeError::Failed(w))) if w.contains("spilled")
        ));
        let step = Event::StepStarted { step: "x".into() };
        assert_eq!(hand_node(&step, true, ok), None);
    }

    #[test]
    fn an_estop_is_typed_by_its_cause_not_by_its_text() {
        let ev = |cause| Event::Stopped {
            reason: "e-stop: button".into(),
            cause,
        };
        assert_eq!(
            hand_node(&ev(StopCause::Estop), false, || None),
            Some(Err(NodeError::EStopped("button".into())))
        );
        // The same text with another cause is a plain failure.
        assert!(matches!(
            hand_node(&ev(StopCause::Command), false, || None),
            Some(Err(NodeError::Failed(_)))
        ));
        assert_eq!(
            arm_motion("left", &ev(StopCause::Estop)),
            Some(Err(NodeError::EStopped("button".into())))
        );
        assert_eq!(arm_motion("left", &finished(Some(true))), Some(Ok(())));
    }
}
