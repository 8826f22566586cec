//! The cell simulator's own tests: a seed replays exactly, the figures do not depend on the
//! number of workers, a clean cell runs the transfer to success, every injected bug breaks the
//! rule it names, and the seeds that once failed pass.

use std::path::PathBuf;
use std::time::Duration;

use cell_sim::faults::{Fault, Mix};
use cell_sim::setup::Setup;
use cell_sim::world::{run, RunSpec};
use cell_sim::Bug;

fn setup() -> Setup {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"));
    Setup::load(
        &dir,
        &dir.join("embodiments/humanoid.toml"),
        &dir.join("protocols/bimanual-transfer.toml"),
        Duration::from_millis(300),
        Duration::from_millis(5),
    )
    .expect("the embedded configuration loads")
}

fn spec(seed: u64, mix: Mix) -> RunSpec {
    RunSpec {
        seed,
        mix,
        faults: None,
        bug: None,
    }
}

#[test]
fn a_seed_replays_exactly_and_a_clean_cell_succeeds() {
    let s = setup();
    let a = run(&s, &spec(7, Mix::All));
    let b = run(&s, &spec(7, Mix::All));
    assert_eq!(a.digest, b.digest, "the same seed did something else");
    assert_eq!(a.outcome, b.outcome);
    assert_eq!(a.checks, b.checks);
    assert_eq!(a.violations, b.violations);
    let clean = run(&s, &spec(1, Mix::None));
    assert_eq!(clean.outcome, "Succeeded", "{:?}", clean.trace);
    assert!(clean.violations.is_empty(), "{:?}", clean.violations);
    assert!(
        clean.checks > 10_000,
        "the invariants were checked ({} checks)",
        clean.checks
    );
}

#[test]
fn the_figures_do_not_depend_on_the_number_of_workers() {
    let s = setup();
    let seeds: Vec<u64> = (100..106).collect();
    let one = cell_sim::campaign::campaign(&s, &seeds, Mix::All, 1, None, "");
    let two = cell_sim::campaign::campaign(&s, &seeds, Mix::All, 2, None, "");
    assert_eq!(one.outcomes, two.outcomes);
    assert_eq!(one.checks, two.checks);
    assert_eq!(one.faults, two.faults);
    assert_eq!(one.packets, two.packets);
    assert!(one.failures.is_empty(), "{:?}", one.failures);
}

/// The faults that give a bug its chance, where a dozen seeds' draws rarely do: a captured command
/// replayed to the left hand every 4 s (to catch it idle), two pauses of 4 s in the middle of
/// the transfer (to catch a paused node). None: the seeds' own faults.
fn chance_for(bug: Bug) -> Option<Vec<Fault>> {
    use cell_sim::faults::{Kind, Rogue};
    use cell_sim::net::Proc;
    match bug {
        Bug::ObeyReplays => Some(
            (3..=15u64)
                .map(|k| Fault {
                    at_ms: 4_000 * k,
                    kind: Kind::Rogue {
                        what: Rogue::ReplayedCommand,
                        to: Proc::Hand(0),
                    },
                })
                .collect(),
        ),
        Bug::ResumeOnHeartbeat => Some(
            [20_000, 30_000]
                .map(|at_ms| Fault {
                    at_ms,
                    kind: Kind::Pause { resume_ms: 4_000 },
                })
                .to_vec(),
        ),
        _ => None,
    }
}

/// Before this is resolved: the simulator catches an injected bug, one per rule.
#[test]
fn every_injected_bug_breaks_the_rule_it_names() {
    let s = setup();
    let mut rules: Vec<&str> = Bug::ALL.iter().map(|b| b.rule()).collect();
    rules.sort_unstable();
    rules.dedup();
    assert_eq!(
        rules,
        [
            "deadman",
            "dispatch-order",
            "ends",
            "estop-latch",
            "grip-kept",
            "no-resume",
            "once",
            "record"
        ],
        "one bug for each rule of cell_sim::invariants"
    );
    for bug in Bug::ALL {
        let mix = if bug == Bug::IgnoreEstops {
            Mix::EStops
        } else {
            Mix::All
        };
        // The first of a dozen seeds that catches it.
        let caught = (1..=12u64).find_map(|seed| {
            let r = run(
                &s,
                &RunSpec {
                    seed,
                    mix,
                    faults: chance_for(bug),
                    bug: Some(bug),
                },
            );
            r.violations
                .iter()
                .any(|v| v.rule == bug.rule())
                .then_some(r)
        });
        let r = caught.unwrap_or_else(|| {
            panic!(
                "bug {} was not caught by `{}` in 12 runs",
                bug.name(),
                bug.rule()
            )
        });
        // The same faults without the bug break nothing: the bug is what the rule caught.
        if let Some(faults) = chance_for(bug) {
            let clean = run(
                &s,
                &RunSpec {
                    seed: r.seed,
                    mix,
                    faults: Some(faults),
                    bug: None,
                },
            );
            assert!(clean.violations.is_empty(), "{:?}", clean.violations);
        }
        // Shrunk: no fault left that the failure does not need.
        let x = cell_sim::campaign::shrink(&s, &r, mix, Some(bug), "");
        assert_eq!(x.rule, bug.rule());
        assert!(x.faults.len() <= r.faults.len());
        assert!(x.replay.contains(&format!("--seed {}", x.seed)));
    }
}

#[test]
fn the_seeds_that_once_failed_pass() {
    let s = setup();
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/regressions.txt"))
        .expect("regressions.txt");
    let list = cell_sim::campaign::regressions("regressions.txt", &text).expect("a good list");
    let mut n = 0;
    for (seed, mix) in list {
        let r = run(&s, &spec(seed, mix));
        assert!(r.violations.is_empty(), "seed {seed}: {:?}", r.violations);
        n += 1;
    }
    assert!(n >= 6);
}

/// A quantum of a control tick or more would let a hand's loop run on without giving the baton
/// back (it ran out of memory before this check): refused with the reason.
#[test]
fn a_quantum_of_a_tick_or_more_is_refused() {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"));
    let load = |quantum_ms| {
        Setup::load(
            &dir,
            &dir.join("embodiments/humanoid.toml"),
            &dir.join("protocols/bimanual-transfer.toml"),
            Duration::from_millis(300),
            Duration::from_millis(quantum_ms),
        )
    };
    for q in [20, 999_999_999_999] {
        let e = load(q).err().expect("refused").to_string();
        assert!(e.contains("control period (20 ms)"), "{e}");
    }
    assert!(load(19).is_ok());
}
