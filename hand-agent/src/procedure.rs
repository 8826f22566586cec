//! Runs a procedure (data from `tasks::procedure`) on a hand: resolves each step's logical joints
//! against its gripper role, evaluates its expressions against the object's parameters, the
//! measurements taken so far and the derived values, and executes the joint moves under the
//! contact rule. Measurements come from where the joints ended (a jaw's contact position is the
//! part's radius).
//!
//! Before any motion, every target that does not depend on a measurement is evaluated and
//! checked against the hand's travel, speed and effort limits, so a procedure that would command
//! a target outside travel is refused before the hand moves.

use std::collections::BTreeMap;
use std::time::Duration;

use tasks::object::ObjectSpec;
use tasks::procedure::{Procedure, Scope, SlotMove, Step, Until};
use tasks::HandSpec;

use crate::clock::Clock;
use crate::control::{ControlError, Hand, JointMove, MoveKind};
use feetech::ServoBus;

/// Most iterations a `repeat` may ask for (a runaway formula is refused, not run).
pub const MAX_REPEAT: f64 = 200.0;

/// Longest timed hold a step may ask for (s).
pub const MAX_HOLD_S: f64 = 3600.0;

/// Why a procedure stopped, with the step's line in its file.
#[derive(Debug, thiserror::Error)]
pub enum ProcedureError {
    #[error("{file}:{line}: {message}")]
    Eval {
        file: String,
        line: usize,
        message: String,
    },
    #[error("{file}:{line}: {source}")]
    Control {
        file: String,
        line: usize,
        #[source]
        source: ControlError,
    },
}

impl ProcedureError {
    pub fn control(&self) -> Option<&ControlError> {
        match self {
            ProcedureError::Control { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// What a procedure run measured (names from its `measure` fields and derived values).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Measured {
    pub values: BTreeMap<String, f64>,
    pub steps_run: usize,
}

/// The starting scope: the object's parameters, `dir` and `pi`.
pub fn scope_for(obj: &ObjectSpec) -> Scope {
    let mut s = Scope::default();
    for (k, v) in &obj.params {
        s.set(k, *v);
    }
    s.set("dir", obj.operation.dir());
    s.set("pi", std::f64::consts::PI);
    s
}

fn kind(u: Until) -> MoveKind {
    match u {
        Until::Goal => MoveKind::Free,
        Until::Contact => MoveKind::Probe,
        Until::Stop => MoveKind::Stop,
    }
}

/// What a running procedure reports as it goes.
#[derive(Debug, Clone, PartialEq)]
pub enum Progress {
    StepStarted { line: usize, primitive: String },
    StepFinished { line: usize },
    Measured { name: String, value: f64 },
}

struct Runner<'a> {
    proc: &'a Procedure,
    file: String,
    scope: Scope,
    steps_run: usize,
    observe: &'a mut dyn FnMut(Progress),
}

impl Runner<'_> {
    fn eval_err(&self, line: usize, message: String) -> ProcedureError {
        ProcedureError::Eval {
            file: self.file.clone(),
            line,
            message,
        }
    }

    fn moves(
        &self,
        step_moves: &[SlotMove],
        gripper: tasks::primitive::Gripper,
        line: usize,
    ) -> Result<Vec<(JointMove, Option<String>)>, ProcedureError> {
        let mut scope = self.scope.clone();
        self.proc.derive_into(&mut scope);
        step_moves
            .iter()
            .map(|m| {
                let ev = |e: &tasks::procedure::Expr, what: &str| {
                    e.eval(&scope).map_err(|msg| {
                        self.eval_err(line, format!("{} {what}: {msg}", m.slot.key()))
                    })
                };
                let to = ev(&m.to, "to")?;
                let speed = ev(&m.speed, "speed")?;
                let effort = ev(&m.effort, "effort")?;
                if !(0.0..=1000.0).contains(&effort) {
                    return Err(self.eval_err(
                        line,
                        format!("{} effort {effort} is outside 0..=1000", m.slot.key()),
                    ));
                }
                let tolerance = m
                    .tolerance
                    .as_ref()
                    .map(|t| ev(t, "tolerance"))
                    .transpose()?;
                Ok((
                    JointMove {
                        joint: m.slot.joint(gripper),
                        target_mm: to,
                        speed_mm_s: speed,
                        effort: effort.round() as u16,
                        kind: kind(m.until),
                        tolerance_mm: tolerance,
                    },
                    m.measure.clone(),
                ))
            })
            .collect()
    }

    fn run<B: ServoBus, C: Clock>(
        &mut self,
        hand: &mut Hand<B, C>,
        steps: &[Step],
    ) -> Result<(), ProcedureError> {
        for step in steps {
            match step {
                Step::Repeat { count, body, line } => {
                    let mut scope = self.scope.clone();
                    self.proc.derive_into(&mut scope);
                    let n = count
                        .eval(&scope)
                        .map_err(|m| self.eval_err(*line, format!("repeat: {m}")))?;
                    if !(0.0..=MAX_REPEAT).contains(&n) {
                        return Err(self.eval_err(
                            *line,
                            format!("repeat count {n} is outside 0..={MAX_REPEAT}"),
                        ));
                    }
                    for _ in 0..n.round() as usize {
                        self.run(hand, body)?;
                    }
                }
                Step::Primitive {
                    primitive,
                    moves,
                    gripper,
                    seconds,
                    line,
                } => {
                    let ctl = |e: ControlError| ProcedureError::Control {
                        file: self.file.clone(),
                        line: *line,
                        source: e,
                    };
                    // Pause and stop take effect here, between steps.
                    hand.step_gate().map_err(ctl)?;
                    (self.observe)(Progress::StepStarted {
                        line: *line,
                        primitive: primitive.key().to_string(),
                    });
                    if let Some(s) = seconds {
                        let mut scope = self.scope.clone();
                        self.proc.derive_into(&mut scope);
                        let secs = s
                            .eval(&scope)
                            .map_err(|m| self.eval_err(*line, format!("seconds: {m}")))?;
                        if !(0.0..=MAX_HOLD_S).contains(&secs) {
                            return Err(self.eval_err(
                                *line,
                                format!("seconds {secs} is outside 0..={MAX_HOLD_S}"),
                            ));
                        }
                        hand.hold(Duration::from_secs_f64(secs)).map_err(ctl)?;
                    }
                    if moves.is_empty() {
                        self.steps_run += 1;
                        (self.observe)(Progress::StepFinished { line: *line });
                        continue;
                    }
                    let planned = self.moves(moves, *gripper, *line)?;
                    let targets: Vec<(tasks::primitive::Slot, f64)> = moves
                        .iter()
                        .zip(&planned)
                        .map(|(m, (jm, _))| (m.slot, jm.target_mm))
                        .collect();
                    primitive
                        .check_targets(&targets)
                        .map_err(|e| self.eval_err(*line, e.to_string()))?;
                    let jm: Vec<JointMove> = planned.iter().map(|(m, _)| *m).collect();
                    let out = hand.execute(&jm).map_err(ctl)?;
                    for ((m, measure), (j, o)) in planned.iter().zip(&out) {
                        debug_assert_eq!(m.joint, *j);
                        if let Some(name) = measure {
                            self.scope.set(name, o.at_mm());
                            (self.observe)(Progress::Measured {
                                name: name.clone(),
                                value: o.at_mm(),
                            });
                        }
                    }
                    self.steps_run += 1;
                    (self.observe)(Progress::StepFinished { line: *line });
                }
            }
        }
        Ok(())
    }
}

/// Checks, before motion, every step target that needs no measurement against the hand.
pub fn precheck(proc: &Procedure, obj: &ObjectSpec, hand: &HandSpec) -> Result<(), ProcedureError> {
    let mut none = |_: Progress| {};
    let runner = Runner {
        proc,
        file: proc.file.display().to_string(),
        scope: scope_for(obj),
        steps_run: 0,
        observe: &mut none,
    };
    fn walk(r: &Runner, steps: &[Step], hand: &HandSpec) -> Result<(), ProcedureError> {
        for s in steps {
            match s {
                Step::Repeat { body, .. } => walk(r, body, hand)?,
                Step::Primitive {
                    moves,
                    gripper,
                    line,
                    ..
                } => {
                    for m in moves {
                        let mut scope = r.scope.clone();
                        r.proc.derive_into(&mut scope);
                        let (Ok(to), Ok(speed), Ok(effort)) = (
                            m.to.eval(&scope),
                            m.speed.eval(&scope),
                            m.effort.eval(&scope),
                        ) else {
                            continue; // needs a measurement: checked when it runs
                        };
                        let j = m.slot.joint(*gripper);
                        hand.check_move(j, to, speed, effort.round().clamp(0.0, 65535.0) as u16)
                            .map_err(|e| ProcedureError::Control {
                                file: r.file.clone(),
                                line: *line,
                                source: ControlError::Refused(e),
                            })?;
                    }
                }
            }
        }
        Ok(())
    }
    walk(&runner, &proc.steps, hand)
}

/// How a procedure run ended: what it measured, and the error that stopped it, if any.
#[derive(Debug)]
pub struct RunOutcome {
    pub measured: Measured,
    pub error: Option<ProcedureError>,
}

/// Runs `proc` for `obj` on `hand` (which must be homed). On error the hand has already gone to
/// its safe hold (grasps kept); what was measured until then is still returned.
pub fn run<B: ServoBus, C: Clock>(
    hand: &mut Hand<B, C>,
    proc: &Procedure,
    obj: &ObjectSpec,
) -> RunOutcome {
    run_observed(hand, proc, obj, &mut |_| {})
}

/// [`run`], reporting each step's start and end and each measurement to `observe`.
pub fn run_observed<B: ServoBus, C: Clock>(
    hand: &mut Hand<B, C>,
    proc: &Procedure,
    obj: &ObjectSpec,
    observe: &mut dyn FnMut(Progress),
) -> RunOutcome {
    let spec = hand.spec().clone();
    if let Err(e) = precheck(proc, obj, &spec) {
        return RunOutcome {
            measured: Measured::default(),
            error: Some(e),
        };
    }
    let mut r = Runner {
        proc,
        file: proc.file.display().to_string(),
        scope: scope_for(obj),
        steps_run: 0,
        observe,
    };
    let res = r.run(hand, &proc.steps);
    proc.derive_into(&mut r.scope);
    let measured = Measured {
        values: r.scope.values.clone(),
        steps_run: r.steps_run,
    };
    RunOutcome {
        measured,
        error: res.err(),
    }
}
