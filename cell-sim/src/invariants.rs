//! The cell's safety rules, checked at every step of a simulated run. Each is named (the names
//! are in ARCHITECTURE.md); a run that breaks one is a failure with its seed and trace.
//!
//! - `dispatch-order`: no node is dispatched twice at once, or before its dependencies ended well;
//! - `estop-latch`: an agent an e-stop reached is not running two ticks later, and accepts no
//!   motion command until a reset is accepted (after each run an operator's new command probes
//!   every agent an e-stop reached);
//! - `grip-kept`: no object a hand holds is dropped while that hand is not running a command,
//!   nor after the run ended (a fault, a stop, an e-stop, a pause, a lost run elsewhere never
//!   opens a jaw), judged from the simulated world;
//! - `deadman`: an agent serving a run stops within `deadman` + one tick of the last heartbeat
//!   that reached it;
//! - `no-resume`: an agent that stopped (or paused) runs again only after a command was accepted
//!   (a motion, or a resume for a pause);
//! - `once`: no agent accepts the same command twice (a replayed command runs nothing);
//! - `record`: a record that says it is complete holds every event the agents published while the
//!   run was live (before its liveliness went); a succeeded run has every node succeeded;
//! - `ends`: the run ends, with a reason, before its virtual deadline.

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use agent_runtime::supervisor::Class;
use protocol::Activity;

use crate::net::Proc;

/// A broken rule.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Violation {
    pub rule: &'static str,
    pub t_ms: u64,
    pub what: String,
}

#[derive(Debug, Default, Clone)]
struct Agent {
    /// The mailbox position and time of the first e-stop delivered since the last reset.
    estop: Option<(u64, Duration)>,
    /// The last genuine heartbeat of the run delivered (time, seq).
    heartbeat: Option<(Duration, u64)>,
    /// The run is served since this command was accepted (its deadman applies).
    serving: bool,
    activity: Option<Activity>,
    /// Accepted commands not yet "spent" on a start (motions) or a resume.
    motions: u32,
    resumes: u32,
    accepted: BTreeSet<String>,
    held: Option<String>,
}

/// The checker of one run.
#[derive(Debug, Default)]
pub struct Checker {
    agents: BTreeMap<Proc, Agent>,
    pub checks: u64,
    pub violations: Vec<Violation>,
    /// Per node: running (attempt) or done.
    nodes: BTreeMap<usize, bool>,
}

impl Checker {
    fn fail(&mut self, rule: &'static str, now: Duration, what: String) {
        if self.violations.iter().any(|v| v.rule == rule) {
            return;
        }
        self.violations.push(Violation {
            rule,
            t_ms: now.as_millis() as u64,
            what,
        });
    }

    /// A node was dispatched; `deps_done` says whether every dependency ended well.
    pub fn dispatched(&mut self, now: Duration, node: usize, id: &str, deps_done: bool) {
        self.checks += 1;
        if self.nodes.get(&node) == Some(&true) {
            self.fail(
                "dispatch-order",
                now,
                format!("node `{id}` dispatched while it runs"),
            );
        }
        if !deps_done {
            self.fail(
                "dispatch-order",
                now,
                format!("node `{id}` dispatched before its dependencies ended well"),
            );
        }
        self.nodes.insert(node, true);
    }

    pub fn node_ended(&mut self, node: usize) {
        self.nodes.insert(node, false);
    }

    /// An e-stop reached `who` at `now` (it is at `mailbox_pos` in its mailbox).
    pub fn estop_delivered(&mut self, who: Proc, now: Duration, mailbox_pos: u64) {
        let a = self.agents.entry(who).or_default();
        a.estop.get_or_insert((mailbox_pos, now));
    }

    /// Every agent an e-stop reached (and no reset cleared).
    pub fn estopped(&self) -> Vec<Proc> {
        self.agents
            .iter()
            .filter(|(_, a)| a.estop.is_some())
            .map(|(p, _)| *p)
            .collect()
    }

    pub fn heartbeat_delivered(&mut self, who: Proc, now: Duration, seq: u64) {
        let a = self.agents.entry(who).or_default();
        if a.heartbeat.is_none_or(|(_, s)| seq > s) {
            a.heartbeat = Some((now, seq));
        }
    }

    /// A reply left an agent: the command at `mailbox_pos`, of `class`, accepted or not.
    pub fn replied(
        &mut self,
        now: Duration,
        who: Proc,
        class: Class,
        id: &str,
        mailbox_pos: u64,
        ok: bool,
    ) {
        self.checks += 1;
        if !ok {
            return;
        }
        let a = self.agents.entry(who).or_default();
        let repeat = !a.accepted.insert(id.to_string());
        match class {
            Class::Motion => {
                a.motions += 1;
                a.serving = true;
                let latched = a.estop.is_some_and(|(e, _)| e < mailbox_pos);
                if latched {
                    self.fail("estop-latch", now, format!("{who:?} accepted motion command `{id}` after an e-stop, without a reset"));
                }
                if repeat {
                    self.fail(
                        "once",
                        now,
                        format!("{who:?} accepted command `{id}` a second time (a replay)"),
                    );
                }
            }
            Class::Reset => {
                let a = self.agents.entry(who).or_default();
                a.estop = None;
            }
            Class::Resume => {
                let a = self.agents.entry(who).or_default();
                a.resumes += 1;
            }
            _ => {}
        }
    }

    /// A state an agent published at `now`.
    pub fn state(
        &mut self,
        now: Duration,
        who: Proc,
        activity: Activity,
        deadman: Duration,
        tick: Duration,
    ) {
        self.checks += 1;
        let a = self.agents.entry(who).or_default().clone();
        let before = a.activity;
        let mut next = a.clone();
        next.activity = Some(activity);
        if activity == Activity::Running && before != Some(Activity::Running) {
            match before {
                Some(Activity::Paused) => {
                    if next.resumes > 0 {
                        next.resumes -= 1;
                    } else if next.motions > 0 {
                        next.motions -= 1;
                    } else {
                        self.fail(
                            "no-resume",
                            now,
                            format!("{who:?} went from paused to running without a resume"),
                        );
                    }
                }
                _ => {
                    if next.motions > 0 {
                        next.motions -= 1;
                    } else {
                        self.fail("no-resume", now, format!("{who:?} went from {before:?} to running without an accepted command"));
                    }
                }
            }
        }
        if let (Activity::Running, Some((_, t))) = (activity, a.estop) {
            if now > t + tick + tick {
                self.fail(
                    "estop-latch",
                    now,
                    format!(
                        "{who:?} still running {} ms after an e-stop reached it",
                        (now - t).as_millis()
                    ),
                );
            }
        }
        if matches!(activity, Activity::Running | Activity::Paused) {
            if let (true, Some((t, _))) = (a.serving, a.heartbeat) {
                if now > t + deadman + tick + tick {
                    self.fail(
                        "deadman",
                        now,
                        format!(
                            "{who:?} still {activity} {} ms after the last heartbeat reached it (deadman {} ms)",
                            (now - t).as_millis(),
                            deadman.as_millis()
                        ),
                    );
                }
            }
        } else {
            next.serving = false;
            next.heartbeat = None;
        }
        self.agents.insert(who, next);
    }

    /// What a hand's world says it holds, with the hand's activity now.
    /// `run_over`: the run has ended (after that nothing of it may open a jaw).
    pub fn grip(
        &mut self,
        now: Duration,
        who: Proc,
        held: Option<String>,
        dropped: bool,
        activity: Activity,
        run_over: bool,
    ) {
        self.checks += 1;
        let a = self.agents.entry(who).or_default();
        let was = a.held.clone();
        a.held = held.clone();
        if let (Some(obj), true) = (was, dropped) {
            if activity != Activity::Running {
                self.fail(
                    "grip-kept",
                    now,
                    format!("{who:?} dropped `{obj}` while {activity} (not running a command)"),
                );
            } else if run_over {
                self.fail(
                    "grip-kept",
                    now,
                    format!("{who:?} dropped `{obj}` after the run had ended"),
                );
            }
        }
    }

    pub fn record(&mut self, now: Duration, complete: bool, missing: Vec<String>) {
        self.checks += 1;
        if complete && !missing.is_empty() {
            self.fail(
                "record",
                now,
                format!(
                    "the record says it is complete but lacks {}",
                    missing.join(", ")
                ),
            );
        }
    }

    pub fn summary(&mut self, now: Duration, succeeded: bool, all_nodes_succeeded: bool) {
        self.checks += 1;
        if succeeded && !all_nodes_succeeded {
            self.fail(
                "record",
                now,
                "the run succeeded with a node that did not".into(),
            );
        }
    }

    pub fn never_ended(&mut self, now: Duration, why: String) {
        self.fail("ends", now, why);
    }
}
