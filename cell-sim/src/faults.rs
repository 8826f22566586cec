//! A run's faults, drawn from its seed: each is a time and a kind, so a failing run's faults can
//! be removed one by one while it still fails (shrinking), and printed as its trace.

use std::time::Duration;

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::net::Proc;

/// One fault or operator action, at a virtual time.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Fault {
    pub at_ms: u64,
    pub kind: Kind,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Kind {
    /// A process cut off from the network for a while (it heals).
    Partition {
        who: Proc,
        ms: u64,
    },
    /// An agent process dies; it is started again `restart_ms` later (if given).
    Crash {
        who: Proc,
        restart_ms: Option<u64>,
    },
    /// The orchestrator's computer stops the world for a while.
    Freeze {
        ms: u64,
    },
    /// The operator pauses the run, and resumes it `resume_ms` later.
    Pause {
        resume_ms: u64,
    },
    Abort,
    /// Someone presses the e-stop (it is published for a second).
    EStop,
    /// A rogue peer: a forged heartbeat, a replayed one, a command with a guessed token, a
    /// replayed command it captured, a forged event, an unsigned run control, garbage.
    Rogue {
        what: Rogue,
        to: Proc,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Rogue {
    ForgedHeartbeat,
    ReplayedHeartbeat,
    GuessedToken,
    ReplayedCommand,
    ForgedEvent,
    UnsignedControl,
    ReplayedControl,
    Garbage,
}

impl Kind {
    /// Its name, for the counts.
    pub fn name(&self) -> &'static str {
        match self {
            Kind::Partition { .. } => "partition",
            Kind::Crash {
                restart_ms: Some(_),
                ..
            } => "crash_restart",
            Kind::Crash { .. } => "crash",
            Kind::Freeze { .. } => "freeze",
            Kind::Pause { .. } => "pause",
            Kind::Abort => "abort",
            Kind::EStop => "estop",
            Kind::Rogue { .. } => "rogue",
        }
    }
}

/// Which faults a campaign draws, and how many a run gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mix {
    /// Nothing but a clean network: the run must succeed.
    None,
    /// Everything, several per run, with a lossy, reordering network.
    All,
    /// Agent kills (the R1 campaign's fault), one per run.
    Kills,
    /// Orchestrator freezes (R2), one per run.
    Freezes,
    /// E-stops (R6), one per run.
    EStops,
}

impl std::str::FromStr for Mix {
    type Err = String;
    fn from_str(s: &str) -> Result<Mix, String> {
        Ok(match s {
            "none" => Mix::None,
            "all" => Mix::All,
            "kills" => Mix::Kills,
            "freezes" => Mix::Freezes,
            "estops" => Mix::EStops,
            _ => {
                return Err(format!(
                    "unknown fault mix `{s}` (none, all, kills, freezes, estops)"
                ))
            }
        })
    }
}

/// Draws a run's faults over its first `span` of virtual time.
pub fn draw(
    mix: Mix,
    rng: &mut ChaCha8Rng,
    span: Duration,
    hands: usize,
    arms: usize,
) -> Vec<Fault> {
    let span_ms = span.as_millis().max(1) as u64;
    let agent = |rng: &mut ChaCha8Rng| {
        let k = rng.random_range(0..hands + arms);
        if k < hands {
            Proc::Hand(k)
        } else {
            Proc::Arm(k - hands)
        }
    };
    let at = |rng: &mut ChaCha8Rng| rng.random_range(0..span_ms);
    let one = |rng: &mut ChaCha8Rng, kind: u32| -> Kind {
        match kind {
            0 => Kind::Partition {
                who: if rng.random_bool(0.2) {
                    Proc::Orch
                } else {
                    agent(rng)
                },
                ms: rng.random_range(50..3000),
            },
            1 => Kind::Crash {
                who: agent(rng),
                restart_ms: rng.random_bool(0.5).then(|| rng.random_range(200..3000)),
            },
            2 => Kind::Freeze {
                ms: rng.random_range(50..1500),
            },
            3 => Kind::Pause {
                resume_ms: rng.random_range(100..5000),
            },
            4 => Kind::Abort,
            5 => Kind::EStop,
            _ => Kind::Rogue {
                what: [
                    Rogue::ForgedHeartbeat,
                    Rogue::ReplayedHeartbeat,
                    Rogue::GuessedToken,
                    Rogue::ReplayedCommand,
                    Rogue::ForgedEvent,
                    Rogue::UnsignedControl,
                    Rogue::ReplayedControl,
                    Rogue::Garbage,
                ][rng.random_range(0..8usize)],
                to: agent(rng),
            },
        }
    };
    let mut out = match mix {
        Mix::None => vec![],
        Mix::Kills => vec![Fault {
            at_ms: at(rng),
            kind: Kind::Crash {
                who: agent(rng),
                restart_ms: None,
            },
        }],
        Mix::Freezes => vec![Fault {
            at_ms: at(rng),
            kind: Kind::Freeze {
                ms: rng.random_range(50..1500),
            },
        }],
        Mix::EStops => vec![Fault {
            at_ms: at(rng),
            kind: Kind::EStop,
        }],
        Mix::All => {
            let n = rng.random_range(0..=4usize);
            (0..n)
                .map(|_| {
                    // Rogue peers and pauses are common, run-enders rarer, so that many runs
                    // live long enough for faults to meet.
                    let w: u32 = rng.random_range(0..100);
                    let kind = match w {
                        0..=14 => 0,
                        15..=24 => 1,
                        25..=34 => 2,
                        35..=49 => 3,
                        50..=53 => 4,
                        54..=59 => 5,
                        _ => 6,
                    };
                    Fault {
                        at_ms: at(rng),
                        kind: one(rng, kind),
                    }
                })
                .collect()
        }
    };
    out.sort_by_key(|f| f.at_ms);
    out
}
