//! One procedure request on one hand: the checks that refuse it before anything moves
//! ([`prepare`]), and running it on a homed hand with the simulated world's verdict
//! ([`execute_procedure`]). The agent's control thread, the simulated hand (`sim::hand`, the
//! orchestrator's predictor) and the campaigns share it: it sits below `agent` and beside
//! `sim`, so the simulation never imports the agent.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use protocol::ProcedureRequest;
use tasks::object::{Library, ObjectSpec, Operation};
use tasks::HandConfig;

use crate::control::{ControlError, Hand};
use crate::eval::pads;
use crate::procedure::{self, ProcedureError, Progress};
use crate::sim::world::ObjectWorld;
use crate::sim::ServoBank;

/// Why a request is refused before anything moves.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    #[error("unknown object `{0}`")]
    UnknownObject(String),
    #[error("unknown procedure `{0}`")]
    UnknownProcedure(String),
    #[error("procedure `{procedure}` has no parameter `{param}`")]
    NoParam { procedure: String, param: String },
    #[error("parameter `{param}`: {source}")]
    BadParam {
        param: String,
        #[source]
        source: tasks::procedure::ParamError,
    },
    #[error("object `{object}` lacks parameter `{param}` of procedure `{procedure}`")]
    MissingParam {
        object: String,
        param: String,
        procedure: String,
    },
    #[error("procedure `{0}` is not reversible")]
    NotReversible(String),
    #[error("success criterion: {0}")]
    Criterion(#[from] tasks::object::CriterionError),
    #[error(transparent)]
    Precheck(#[from] ProcedureError),
    #[error("hand holds `{0}`: release it first")]
    Holds(String),
}

/// Why a request did not run to its verdict.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    /// Refused before anything moved.
    #[error(transparent)]
    Refused(#[from] RequestError),
    #[error(transparent)]
    Control(#[from] ControlError),
    #[error(transparent)]
    Procedure(#[from] ProcedureError),
}

impl ExecError {
    /// The hand-level error under it, if any (a fault, a stop, a refusal by the controller).
    pub fn control(&self) -> Option<&ControlError> {
        match self {
            ExecError::Control(c) => Some(c),
            ExecError::Procedure(p) => p.control(),
            ExecError::Refused(RequestError::Precheck(p)) => p.control(),
            ExecError::Refused(_) => None,
        }
    }
}

/// How a procedure ended: the world's verdict (None without a simulated world), the reasons,
/// and the hand time it took.
#[derive(Debug, Clone)]
pub struct Done {
    pub success: Option<bool>,
    pub reasons: Vec<String>,
    pub hand_s: f64,
    /// The world's part states at the end (simulated backends only).
    pub readings: Vec<protocol::Reading>,
}

/// Checks a request against the library and the hand: the object, the procedure, parameter
/// overrides (kinds and ranges), reversibility and every measurement-free target. Nothing moves.
pub fn prepare(
    cfg: &HandConfig,
    lib: &Library,
    req: &ProcedureRequest,
) -> Result<(ObjectSpec, tasks::procedure::Procedure), RequestError> {
    let mut obj: ObjectSpec = lib
        .objects
        .iter()
        .find(|o| o.name == req.object)
        .cloned()
        .ok_or_else(|| RequestError::UnknownObject(req.object.clone()))?;
    let pname = req
        .procedure
        .clone()
        .unwrap_or_else(|| obj.procedure.clone());
    let proc = lib
        .procedures
        .get(&pname)
        .cloned()
        .ok_or_else(|| RequestError::UnknownProcedure(pname.clone()))?;
    for (k, v) in &req.params {
        let kind = proc.params.get(k).ok_or_else(|| RequestError::NoParam {
            procedure: pname.clone(),
            param: k.clone(),
        })?;
        kind.check(*v, &cfg.spec)
            .map_err(|source| RequestError::BadParam {
                param: k.clone(),
                source,
            })?;
        obj.params.insert(k.clone(), *v);
    }
    if let Some(k) = proc.params.keys().find(|k| !obj.params.contains_key(*k)) {
        return Err(RequestError::MissingParam {
            object: req.object.clone(),
            param: k.clone(),
            procedure: pname,
        });
    }
    if let Some(cs) = &req.success {
        for c in cs {
            c.validate(&obj.parts, &obj.figures)?;
        }
    }
    if req.reverse {
        if !proc.reversible {
            return Err(RequestError::NotReversible(pname));
        }
        obj.operation = Operation::Reverse;
    }
    procedure::precheck(&proc, &obj, &cfg.spec)?;
    Ok((obj, proc))
}

/// Runs a request on a homed hand: on a simulated backend the object is put in the world first
/// (once: the arm has presented it), and the world judges the result.
pub fn execute_procedure<B: feetech::ServoBus, C: crate::clock::Clock>(
    hand: &mut Hand<B, C>,
    bank: Option<&Arc<Mutex<ServoBank>>>,
    cfg: &HandConfig,
    lib: &Library,
    req: &ProcedureRequest,
    observe: &mut dyn FnMut(Progress, &str),
) -> Result<Done, ExecError> {
    let (obj, proc) = prepare(cfg, lib, req)?;
    let t0 = hand.clock().now();
    if let Some(bank) = bank {
        let (placed, other_held) = {
            let b = bank.lock().unwrap_or_else(|e| e.into_inner());
            match b.world(cfg.spec.first_id) {
                Some(w) if w.lifted && !w.dropped && (req.fresh || w.spec.name != obj.name) => {
                    (false, Some(w.spec.name.clone()))
                }
                Some(w) if w.spec.name == obj.name && !req.fresh => (true, None),
                _ => (false, None),
            }
        };
        if let Some(held) = other_held {
            // Never let go of one object to take another: that takes an explicit release.
            return Err(RequestError::Holds(held).into());
        }
        if !placed {
            hand.execute(&crate::control::approach_moves(&cfg.spec))?;
            bank.lock()
                .unwrap_or_else(|e| e.into_inner())
                .place_object(cfg.spec.first_id, ObjectWorld::new(obj.clone(), pads(cfg)));
        }
    }
    if let Some(bank) = bank {
        // Judge this command on what happens from now on, not on an earlier run's extremes.
        if let Some(w) = bank
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .world_mut(cfg.spec.first_id)
        {
            w.begin_command();
        }
    }
    let file = proc.file.display().to_string();
    let outcome = procedure::run_observed(hand, &proc, &obj, &mut |p| observe(p, &file));
    if let Some(e) = outcome.error {
        return Err(e.into());
    }
    // Let the grasp settle, then ask the world.
    hand.hold(Duration::from_millis(300))?;
    let hand_s = (hand.clock().now() - t0).as_secs_f64();
    let (success, reasons, readings) = match bank {
        Some(bank) => {
            let b = bank.lock().unwrap_or_else(|e| e.into_inner());
            match b.world(cfg.spec.first_id) {
                Some(w) => {
                    let why = w.judge_with(req.success.as_deref().unwrap_or(&obj.success));
                    (Some(why.is_empty()), why, w.readings())
                }
                None => (
                    Some(false),
                    vec!["no object in the simulated world".into()],
                    vec![],
                ),
            }
        }
        None => (None, vec![], vec![]),
    };
    Ok(Done {
        success,
        reasons,
        hand_s,
        readings,
    })
}
