//! Which run-control requests a run obeys (pure). A request (pause, resume, abort) arrives on
//! `…/orchestrator/<run>/control/<action>`; it is obeyed only if
//! - the key's run is this run and the key's action is the body's (the deployment's access
//!   control grants the keys by role: `resume` only to `command` roles, `pause` and `abort` to
//!   `estop` roles too; the router, the agents and the orchestrator enforce it);
//! - its `sent_unix_ms` is within [`MAX_AGE_S`] of this computer's clock;
//! - its `seq` is above every `seq` this run obeyed from the same sender (a replay of a
//!   recorded request is refused however soon it comes);
//! - where the run has a control key (the deployment's token), its tag verifies.
//!
//! A refusal is one line that says why, and changes nothing.

use std::collections::{HashMap, VecDeque};

use protocol::secret::Secret;
use protocol::{RunAction, RunControl};

/// How old (or how far in the future) a request may be, by this computer's clock.
pub const MAX_AGE_S: f64 = 5.0;
/// How many senders' last sequence numbers are remembered.
const SENDERS: usize = 1024;

/// The last `seq` obeyed per sender.
#[derive(Debug, Default)]
pub struct Freshness {
    last: HashMap<String, u64>,
    order: VecDeque<String>,
}

impl Freshness {
    fn sender(c: &RunControl) -> String {
        c.by.clone().unwrap_or_default()
    }
    fn seen(&self, c: &RunControl) -> Option<u64> {
        self.last.get(&Self::sender(c)).copied()
    }
    fn obey(&mut self, c: &RunControl) {
        let who = Self::sender(c);
        if self.last.insert(who.clone(), c.seq).is_none() {
            self.order.push_back(who);
            while self.order.len() > SENDERS {
                if let Some(old) = self.order.pop_front() {
                    self.last.remove(&old);
                }
            }
        }
    }
}

/// The action named by a key's last chunk.
pub fn action_of_key(key: &str) -> Option<RunAction> {
    match key.rsplit('/').next()? {
        "pause" => Some(RunAction::Pause),
        "resume" => Some(RunAction::Resume),
        "abort" => Some(RunAction::Abort),
        _ => None,
    }
}

/// Why a run does not obey a run-control request (the record's `refused_control` line says it).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Disobeyed {
    #[error("its body asks to {asks:?} but it was put on the key for {key:?}")]
    OtherAction { asks: RunAction, key: RunAction },
    #[error("it is not for this run: key {key:?}, run {run:?}")]
    OtherKey { key: String, run: String },
    #[error("its body names another run ({0:?})")]
    OtherRun(String),
    #[error(
        "its tag does not verify under the deployment's token (forged, or sent without the token)"
    )]
    Untagged,
    #[error(
        "it was sent {age_s:.1} s from now by this computer's clock (at most {MAX_AGE_S} s \
         either way: a replay, or clocks out of step)"
    )]
    Stale { age_s: f64 },
    #[error(
        "its sequence number {seq} is not above {last}, the last obeyed from this sender (a \
         replay)"
    )]
    Replayed { seq: u64, last: u64 },
}

/// Whether run `run` obeys `c`, which arrived on `key` at `now_unix_s`; an obeyed request is
/// remembered in `fresh` (its sender's later requests must have a higher `seq`).
pub fn judge(
    run: &str,
    key: &str,
    c: &RunControl,
    control_key: Option<&Secret>,
    now_unix_s: f64,
    fresh: &mut Freshness,
) -> Result<(), Disobeyed> {
    if protocol::run_control(run, c.action) != key {
        return match action_of_key(key) {
            Some(a) if a != c.action => Err(Disobeyed::OtherAction {
                asks: c.action,
                key: a,
            }),
            _ => Err(Disobeyed::OtherKey {
                key: key.to_string(),
                run: c.run.clone(),
            }),
        };
    }
    if c.run != run {
        return Err(Disobeyed::OtherRun(c.run.clone()));
    }
    if let Some(k) = control_key {
        if !c.verifies(k.expose()) {
            return Err(Disobeyed::Untagged);
        }
    }
    let age = now_unix_s - c.sent_unix_ms as f64 / 1e3;
    if !age.is_finite() || age.abs() > MAX_AGE_S {
        return Err(Disobeyed::Stale { age_s: age });
    }
    if let Some(last) = fresh.seen(c).filter(|last| c.seq <= *last) {
        return Err(Disobeyed::Replayed { seq: c.seq, last });
    }
    fresh.obey(c);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(action: RunAction, t: f64, token: Option<&str>) -> RunControl {
        RunControl::new("r1", action, None, Some("op@host".into()), t, token)
    }

    #[test]
    fn replays_stale_forged_and_misplaced_requests_are_refused() {
        let key = |a| protocol::run_control("r1", a);
        let mut f = Freshness::default();
        let now = 1.7e9;
        let pause = req(RunAction::Pause, now, None);
        assert!(judge("r1", &key(RunAction::Pause), &pause, None, now, &mut f).is_ok());
        let resume = req(RunAction::Resume, now + 0.5, None);
        assert!(judge(
            "r1",
            &key(RunAction::Resume),
            &resume,
            None,
            now + 0.6,
            &mut f
        )
        .is_ok());
        let pause2 = req(RunAction::Pause, now + 1.0, None);
        assert!(judge(
            "r1",
            &key(RunAction::Pause),
            &pause2,
            None,
            now + 1.1,
            &mut f
        )
        .is_ok());
        // The captured resume, put again 1 s later: a replay.
        let e = judge(
            "r1",
            &key(RunAction::Resume),
            &resume,
            None,
            now + 1.6,
            &mut f,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("replay"), "{e}");
        // ... or 10 s later: stale.
        let e = judge(
            "r1",
            &key(RunAction::Resume),
            &resume,
            None,
            now + 10.0,
            &mut f,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("sent -9.5 s from now") || e.contains("9.5 s"),
            "{e}"
        );
        // A resume put on the pause key (the one an operator may use).
        let r3 = req(RunAction::Resume, now + 2.0, None);
        let e = judge("r1", &key(RunAction::Pause), &r3, None, now + 2.0, &mut f)
            .unwrap_err()
            .to_string();
        assert!(e.contains("key for Pause"), "{e}");
        // Another run's key.
        let e = judge("r2", &key(RunAction::Resume), &r3, None, now + 2.0, &mut f)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not for this run"), "{e}");
        // With a token: untagged or wrongly tagged requests are refused, tagged ones obeyed.
        let tok = Secret::new("tok");
        let e = judge(
            "r1",
            &key(RunAction::Pause),
            &req(RunAction::Pause, now + 3.0, None),
            Some(&tok),
            now + 3.0,
            &mut f,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("tag does not verify"), "{e}");
        let bad = req(RunAction::Pause, now + 3.0, Some("guess"));
        assert!(judge(
            "r1",
            &key(RunAction::Pause),
            &bad,
            Some(&tok),
            now + 3.0,
            &mut f
        )
        .is_err());
        let good = req(RunAction::Pause, now + 3.0, Some("tok"));
        assert!(judge(
            "r1",
            &key(RunAction::Pause),
            &good,
            Some(&tok),
            now + 3.0,
            &mut f
        )
        .is_ok());
        // A tagged request whose body was edited (a pause turned into an abort).
        let mut edited = req(RunAction::Pause, now + 4.0, Some("tok"));
        edited.action = RunAction::Abort;
        assert!(judge(
            "r1",
            &key(RunAction::Abort),
            &edited,
            Some(&tok),
            now + 4.0,
            &mut f
        )
        .is_err());
    }
}
