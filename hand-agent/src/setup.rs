//! Setup trials on a live hand (`hand-agent setup`): the operator's verdict on each trial, the
//! simulation model that verdict corrects, the next parameters the tuner proposes under the
//! corrected model, and the `setup.jsonl` record of every trial. Pure: the command line
//! (`cli/setup.rs`) brings the agent's events and the operator's answers.
//!
//! A trial is accepted only when the operator says it did the task and, on a simulated backend,
//! the world agrees (a yes against a failed world is not enough: verdicts fail closed). On
//! hardware the operator's judgement is the verification, and the record says so.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tasks::object::{Library, Mechanism, ObjectSpec};
use tasks::HandConfig;

use crate::eval::Perturb;
use crate::tune::{self, template::Template, TuneError, TuneOptions, TuneReport};

/// The paper's claim: a new object in an established category in at most five setup trials.
pub const MAX_TRIALS: usize = 5;

/// What the operator saw go wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Observed {
    /// A grip slipped: on the part, or the object in the hand.
    Slipped,
    /// A part stopped short: not turned, pressed or pulled far enough.
    Short,
    /// Pads on the wrong part or at the wrong height; a collision.
    Misplaced,
    Other,
}

impl Observed {
    /// The menu the operator answers from.
    pub const MENU: &'static str =
        "1 slipped, 2 stopped short (not far enough), 3 pads on the wrong part or height, 4 other";

    pub fn parse(word: &str) -> Option<Observed> {
        Some(match word.to_ascii_lowercase().as_str() {
            "1" | "slipped" | "slip" => Observed::Slipped,
            "2" | "short" => Observed::Short,
            "3" | "misplaced" | "place" | "height" => Observed::Misplaced,
            "4" | "other" => Observed::Other,
            _ => return None,
        })
    }
}

/// The operator's judgement of one trial.
#[derive(Debug, Clone, PartialEq)]
pub enum Judgement {
    Success { note: String },
    Failed { observed: Observed, note: String },
}

/// Why an answer line was not understood (the operator is asked again).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnswerError {
    #[error(
        "answer `y` (it did the task) or `n <what went wrong>`: {}",
        Observed::MENU
    )]
    Unclear,
    #[error("after `n`, say what went wrong: {}", Observed::MENU)]
    NoCause,
}

/// Parses `y [note]` or `n <1-4 or word> [note]`.
pub fn parse_judgement(line: &str) -> Result<Judgement, AnswerError> {
    let mut words = line.split_whitespace();
    let first = words.next().map(str::to_ascii_lowercase);
    match first.as_deref() {
        Some("y" | "yes") => Ok(Judgement::Success {
            note: words.collect::<Vec<_>>().join(" "),
        }),
        Some("n" | "no") => {
            let observed = words
                .next()
                .and_then(Observed::parse)
                .ok_or(AnswerError::NoCause)?;
            Ok(Judgement::Failed {
                observed,
                note: words.collect::<Vec<_>>().join(" "),
            })
        }
        _ => Err(AnswerError::Unclear),
    }
}

/// What the operator's verdicts taught the simulation: the real grip holds less, the real
/// mechanism resists more, the real placement scatters more than modelled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Model {
    /// Scales the fingertip friction coefficient.
    pub mu_scale: f64,
    /// Scales every mechanism's friction, springs, torques and holding forces.
    pub resistance_scale: f64,
    /// Added to the tuner's placement variation (mm).
    pub extra_pose_mm: f64,
}

impl Default for Model {
    fn default() -> Self {
        Model {
            mu_scale: 1.0,
            resistance_scale: 1.0,
            extra_pose_mm: 0.0,
        }
    }
}

impl Model {
    /// Corrects the model for what went wrong; returns what changed, for the operator.
    pub fn update(&mut self, o: Observed) -> String {
        match o {
            Observed::Slipped => {
                self.mu_scale *= 0.8;
                format!("grip friction x0.8 (now x{:.2})", self.mu_scale)
            }
            Observed::Short => {
                self.resistance_scale *= 1.3;
                format!(
                    "mechanism resistance x1.3 (now x{:.2})",
                    self.resistance_scale
                )
            }
            Observed::Misplaced => {
                self.extra_pose_mm += 1.0;
                format!(
                    "placement variation +1 mm (now +{:.1} mm)",
                    self.extra_pose_mm
                )
            }
            Observed::Other => {
                self.mu_scale *= 0.9;
                self.resistance_scale *= 1.15;
                self.extra_pose_mm += 0.5;
                "friction x0.9, resistance x1.15, placement +0.5 mm".to_string()
            }
        }
    }

    /// The object as the corrected model sees it.
    pub fn apply(&self, obj: &ObjectSpec) -> ObjectSpec {
        let mut o = obj.clone();
        o.mu *= self.mu_scale;
        let k = self.resistance_scale;
        for p in &mut o.parts {
            match &mut p.mechanism {
                Some(Mechanism::Thread {
                    torque_nm,
                    breakaway_nm,
                    ..
                }) => {
                    *torque_nm *= k;
                    *breakaway_nm *= k;
                }
                Some(Mechanism::Rotary { torque_nm, .. }) => *torque_nm *= k,
                Some(Mechanism::Linear {
                    friction_n,
                    spring_n_per_mm,
                    preload_n,
                    hold_n,
                    ..
                }) => {
                    *friction_n *= k;
                    *spring_n_per_mm *= k;
                    *preload_n *= k;
                    *hold_n *= k;
                }
                Some(Mechanism::Squeeze {
                    preload_n,
                    spring_n_per_mm,
                    ..
                }) => {
                    *preload_n *= k;
                    *spring_n_per_mm *= k;
                }
                None => {}
            }
        }
        o
    }

    /// The tuner's variation under the corrected model.
    pub fn perturb(&self, base: Perturb) -> Perturb {
        Perturb {
            pose_mm: base.pose_mm + self.extra_pose_mm,
            ..base
        }
    }
}

/// Whether a trial counts as done: the procedure ran to its end, the operator says it did the
/// task and, where there is a simulated world, the world agrees.
pub fn accept(agent: &AgentOutcome, judged: &Judgement) -> Result<(), String> {
    if let Judgement::Failed { .. } = judged {
        return Err("the operator judged it failed".into());
    }
    if !agent.finished {
        return Err(format!(
            "the procedure did not finish ({}): the operator's yes is not enough",
            agent.error.as_deref().unwrap_or("no reason given")
        ));
    }
    if agent.world_success == Some(false) {
        return Err(
            "the simulated world says the task failed: the operator's yes is not enough".into(),
        );
    }
    Ok(())
}

/// What the agent reported for a trial.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AgentOutcome {
    /// The procedure ran to its end.
    pub finished: bool,
    /// The simulated world's verdict (None on hardware: completed, not verified by a world).
    pub world_success: Option<bool>,
    pub reasons: Vec<String>,
    /// The procedure failed (a stalled move, a slip the procedure noticed): the trial failed.
    pub error: Option<String>,
    /// The agent refused, stopped or faulted: not a parameter problem, setup stops.
    #[serde(default)]
    pub halted: bool,
}

/// One line of `setup.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    pub trial: usize,
    pub object: String,
    pub hand: String,
    /// UNIX seconds when the trial was judged.
    pub clock_s: f64,
    pub params: BTreeMap<String, f64>,
    pub agent: AgentOutcome,
    /// "success" or "failed" (the operator's word), "none" when the trial never finished.
    pub operator: String,
    #[serde(default)]
    pub observed: Option<Observed>,
    #[serde(default)]
    pub note: String,
    /// Who verified it: "world and operator" (simulated backends) or "operator" (hardware).
    pub verified_by: String,
    pub accepted: bool,
    #[serde(default)]
    pub refused: Option<String>,
    /// The model after this trial's correction.
    pub model: Model,
    /// What the tuner proposes next under that model, with its simulated success.
    #[serde(default)]
    pub next_params: Option<BTreeMap<String, f64>>,
    #[serde(default)]
    pub next_sim_success: Option<(usize, usize)>,
    #[serde(default)]
    pub next_trials_spent: Option<usize>,
}

impl TrialRecord {
    pub fn json_line(&self) -> String {
        let mut s =
            serde_json::to_string(self).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"));
        s.push('\n');
        s
    }
}

/// The next parameters: the tuner searches from the last trial's parameters, on the object as
/// the corrected model sees it, under its variation. When that search does not succeed in every
/// simulated check, it also searches from the category's template (placed from the geometry:
/// a bad start, such as a jaw told to open too little, is not always a step away) and keeps the
/// better of the two; the trials of both are counted.
pub fn propose(
    cfg: &HandConfig,
    lib: &Library,
    config_dir: &Path,
    obj: &ObjectSpec,
    from: &BTreeMap<String, f64>,
    model: &Model,
    opt: &TuneOptions,
) -> Result<TuneReport, TuneError> {
    let proc = lib
        .procedures
        .get(&obj.procedure)
        .ok_or_else(|| TuneError::Invalid(format!("no procedure `{}`", obj.procedure)))?;
    let tpl = Template::load(config_dir, proc)?;
    let seen = model.apply(obj);
    let opt = TuneOptions {
        perturb: model.perturb(opt.perturb),
        ..*opt
    };
    let wall = Instant::now();
    let near = tune::tune_from(cfg, lib, &seen, &tpl, from.clone(), &opt, wall)?;
    if near.check_successes == near.check_trials {
        return Ok(near);
    }
    let fresh = tune::tune_with(cfg, lib, &seen, &tpl, &opt, wall)?;
    let key = |r: &TuneReport| (r.check_successes, r.margin);
    let spent = near.trials_spent + fresh.trials_spent;
    let mut best = if key(&fresh) > key(&near) {
        fresh
    } else {
        near
    };
    best.trials_spent = spent;
    Ok(best)
}

/// The parameters that changed between two sets, as `name a -> b`.
pub fn changes(a: &BTreeMap<String, f64>, b: &BTreeMap<String, f64>) -> Vec<String> {
    b.iter()
        .filter_map(|(k, v)| {
            let old = a.get(k).copied();
            (old != Some(*v)).then(|| {
                let was = old.map_or("-".into(), tune::write::number);
                format!("{k} {was} -> {}", tune::write::number(*v))
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn answers_parse_and_unclear_ones_are_asked_again() {
        assert_eq!(
            parse_judgement("y cap came off cleanly").unwrap(),
            Judgement::Success {
                note: "cap came off cleanly".into()
            }
        );
        assert_eq!(
            parse_judgement("n 1 fingertips slid on the cap").unwrap(),
            Judgement::Failed {
                observed: Observed::Slipped,
                note: "fingertips slid on the cap".into()
            }
        );
        assert_eq!(
            parse_judgement("N short").unwrap(),
            Judgement::Failed {
                observed: Observed::Short,
                note: String::new()
            }
        );
        assert_eq!(parse_judgement("n"), Err(AnswerError::NoCause));
        assert_eq!(parse_judgement("n 7"), Err(AnswerError::NoCause));
        assert_eq!(parse_judgement(""), Err(AnswerError::Unclear));
        assert_eq!(parse_judgement("maybe"), Err(AnswerError::Unclear));
    }

    #[test]
    fn a_yes_against_a_failed_world_or_procedure_is_refused_and_hardware_trusts_the_operator() {
        let yes = Judgement::Success {
            note: String::new(),
        };
        let no = Judgement::Failed {
            observed: Observed::Other,
            note: String::new(),
        };
        let ran = |world| AgentOutcome {
            finished: true,
            world_success: world,
            ..Default::default()
        };
        let stalled = AgentOutcome {
            error: Some("joint 4 stalled".into()),
            ..Default::default()
        };
        assert!(accept(&ran(Some(true)), &yes).is_ok());
        assert!(accept(&ran(None), &yes).is_ok());
        assert!(accept(&ran(Some(false)), &yes)
            .unwrap_err()
            .contains("world"));
        assert!(accept(&stalled, &yes)
            .unwrap_err()
            .contains("joint 4 stalled"));
        assert!(accept(&ran(Some(true)), &no).is_err());
    }

    #[test]
    fn verdicts_correct_the_model() {
        let mut m = Model::default();
        m.update(Observed::Slipped);
        m.update(Observed::Slipped);
        assert!((m.mu_scale - 0.64).abs() < 1e-12);
        m.update(Observed::Short);
        assert!((m.resistance_scale - 1.3).abs() < 1e-12);
        m.update(Observed::Misplaced);
        let p = m.perturb(Perturb::HOLDER);
        assert!((p.pose_mm - (Perturb::HOLDER.pose_mm + 1.0)).abs() < 1e-12);
        assert_eq!(p.size_pct, Perturb::HOLDER.size_pct);
    }

    #[test]
    fn changes_lists_what_moved() {
        let a: BTreeMap<String, f64> = [("revs".into(), 1.0), ("speed".into(), 30.0)].into();
        let b: BTreeMap<String, f64> = [("revs".into(), 1.25), ("speed".into(), 30.0)].into();
        assert_eq!(changes(&a, &b), vec!["revs 1 -> 1.25".to_string()]);
    }
}
