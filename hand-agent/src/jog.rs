//! `hand-agent jog`'s decisions, without a terminal or a bus: which key does what to which
//! joint, at which step and effort, and what the screen shows ([`Reading`]). What a key asks of
//! the hand is a wire [`Command`] (move, release, home, stop, reset), the same whether the
//! binary's `cli/jog.rs` carries it to a local bus or to a live agent. Keys are this module's
//! own [`Key`], so the state machine is tested without a terminal.

use protocol::{Command, Jaws};
use tasks::{HandSpec, JOINT_COUNT};

/// The keys the jog tool knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    Up,
    Down,
    Left,
    Right,
    Char(char),
}

/// What the hand shows, from whichever backend.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Reading {
    /// Joint positions (mm), if the hand is homed (or calibrated).
    pub q_mm: Option<[f64; JOINT_COUNT]>,
    pub speed_mm_s: [f64; JOINT_COUNT],
    /// Effort cap of each joint's standing order (0..1000).
    pub effort: [u16; JOINT_COUNT],
    pub contact: [bool; JOINT_COUNT],
    /// Per joint: its faults by name, or "disabled"; empty when well.
    pub faults: [Vec<String>; JOINT_COUNT],
    /// What the hand is doing ("idle", "moving q1", "homing", an agent's activity).
    pub activity: String,
}

/// Steps the jog can take (mm).
pub const STEPS_MM: [f64; 4] = [0.1, 0.5, 1.0, 5.0];
/// Effort changes in steps of this much (of 1000).
pub const EFFORT_STEP: u16 = 50;

/// The jog's state: the selected joint, the step and effort chosen, and the last message.
#[derive(Debug, Clone, PartialEq)]
pub struct Jog {
    pub selected: usize,
    step: usize,
    pub effort: u16,
    pub speed_mm_s: f64,
    pub message: String,
    pub quit: bool,
}

impl Jog {
    /// Starts on q0 with a 1 mm step at `effort` (clamped to what the hand allows).
    pub fn new(spec: &HandSpec, effort: u16) -> Self {
        Jog {
            selected: 0,
            step: 2,
            effort: effort.min(spec.torque_limit),
            speed_mm_s: 10.0,
            message: "ready: H homes the hand first".into(),
            quit: false,
        }
    }

    pub fn step_mm(&self) -> f64 {
        STEPS_MM[self.step]
    }

    /// The effort a move of `joint` uses: the chosen one, raised to the joint's floor.
    pub fn effort_for(&self, spec: &HandSpec, joint: usize) -> u16 {
        self.effort
            .max(spec.joints[joint].effort_floor)
            .min(spec.torque_limit)
    }

    /// Takes a key; returns what the hand should do, if anything.
    pub fn on_key(&mut self, key: Key, spec: &HandSpec, now: &Reading) -> Option<Command> {
        let j = self.selected;
        match key {
            Key::Up | Key::Char('k') => {
                self.selected = (j + JOINT_COUNT - 1) % JOINT_COUNT;
                None
            }
            Key::Down | Key::Char('j') => {
                self.selected = (j + 1) % JOINT_COUNT;
                None
            }
            Key::Left | Key::Right | Key::Char('h') | Key::Char('l') => {
                let sign = if matches!(key, Key::Right | Key::Char('l')) {
                    1.0
                } else {
                    -1.0
                };
                let Some(q) = now.q_mm else {
                    self.message = "not homed: press H to home first".into();
                    return None;
                };
                let js = &spec.joints[j];
                let target = (q[j] + sign * self.step_mm()).clamp(js.min_mm, js.max_mm);
                if (target - q[j]).abs() < 1e-6 {
                    self.message = format!(
                        "q{j} is at its limit ({:.1} .. {:.1} mm)",
                        js.min_mm, js.max_mm
                    );
                    return None;
                }
                let effort = self.effort_for(spec, j);
                self.message = format!("q{j} to {target:.2} mm at effort {effort}");
                Some(Command::Move {
                    joint: j,
                    target_mm: target,
                    speed_mm_s: self.speed_mm_s.min(js.max_speed_mm_s),
                    effort,
                    probe: false,
                })
            }
            Key::Char('[') => {
                self.step = self.step.saturating_sub(1);
                self.message = format!("step {} mm", self.step_mm());
                None
            }
            Key::Char(']') => {
                self.step = (self.step + 1).min(STEPS_MM.len() - 1);
                self.message = format!("step {} mm", self.step_mm());
                None
            }
            Key::Char('-') => {
                self.effort = self.effort.saturating_sub(EFFORT_STEP);
                self.message = format!("effort {}", self.effort);
                None
            }
            Key::Char('+') | Key::Char('=') => {
                self.effort = (self.effort + EFFORT_STEP).min(spec.torque_limit);
                self.message = format!("effort {}", self.effort);
                None
            }
            Key::Char('o') | Key::Char('c') => {
                let Some(jaws) = gripper_of(j) else {
                    self.message =
                        "q3 is the separation: select a joint of the base (q0-q2) or aux (q4-q6) gripper".into();
                    return None;
                };
                let jaw = jaws.joints()[0];
                if key == Key::Char('o') {
                    self.message = format!("opening the {jaws:?} jaw (q{jaw})").to_lowercase();
                    return Some(Command::Release { gripper: jaws });
                }
                let effort = self.effort_for(spec, jaw);
                self.message = format!("closing q{jaw} until contact at effort {effort}");
                Some(Command::Move {
                    joint: jaw,
                    target_mm: spec.joints[jaw].min_mm,
                    speed_mm_s: self.speed_mm_s.min(spec.joints[jaw].max_speed_mm_s),
                    effort,
                    probe: true,
                })
            }
            Key::Char('H') => {
                self.message = "homing every joint".into();
                Some(Command::Home)
            }
            Key::Char(' ') | Key::Char('s') => {
                self.message = "stop: standing orders kept".into();
                Some(Command::Stop)
            }
            Key::Char('R') => {
                self.message = "reset: stop and faults cleared (nothing moves)".into();
                Some(Command::Reset)
            }
            Key::Char('q') => {
                self.quit = true;
                None
            }
            _ => None,
        }
    }
}

/// The gripper a joint belongs to (q3, the separation, belongs to neither).
pub fn gripper_of(joint: usize) -> Option<Jaws> {
    match joint {
        0..=2 => Some(Jaws::Base),
        4..=6 => Some(Jaws::Aux),
        _ => None,
    }
}

/// A position as a bar across the joint's travel, `width` characters wide.
pub fn travel_bar(q_mm: f64, travel_mm: f64, width: usize) -> String {
    let width = width.max(2);
    let f = if travel_mm > 0.0 {
        (q_mm / travel_mm).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let at = ((width - 1) as f64 * f).round() as usize;
    (0..width)
        .map(|i| if i == at { '|' } else { '-' })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> HandSpec {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        tasks::HandConfig::load(dir.join("hands/left.toml"))
            .unwrap()
            .spec
    }

    fn at(q: [f64; JOINT_COUNT]) -> Reading {
        Reading {
            q_mm: Some(q),
            ..Reading::default()
        }
    }

    #[test]
    fn arrows_select_and_step_within_travel() {
        let s = spec();
        let mut jog = Jog::new(&s, 300);
        let r = at([20.0; JOINT_COUNT]);
        assert_eq!(jog.on_key(Key::Up, &s, &r), None);
        assert_eq!(jog.selected, 6, "wraps round");
        jog.on_key(Key::Down, &s, &r);
        jog.on_key(Key::Down, &s, &r);
        assert_eq!(jog.selected, 1);
        let Some(Command::Move {
            joint, target_mm, ..
        }) = jog.on_key(Key::Right, &s, &r)
        else {
            panic!("a move");
        };
        assert_eq!((joint, target_mm), (1, 21.0));
        jog.on_key(Key::Char(']'), &s, &r);
        let Some(Command::Move { target_mm, .. }) = jog.on_key(Key::Left, &s, &r) else {
            panic!("a move");
        };
        assert_eq!(target_mm, 15.0, "5 mm step");
        // At the limit: clamped, then nothing to do.
        let max = s.joints[1].max_mm;
        let r = at([max; JOINT_COUNT]);
        assert_eq!(jog.on_key(Key::Right, &s, &r), None);
        assert!(jog.message.contains("at its limit"), "{}", jog.message);
    }

    #[test]
    fn effort_is_raised_to_the_floor_and_capped_at_the_torque_limit() {
        let s = spec();
        let mut jog = Jog::new(&s, 0);
        assert_eq!(jog.effort_for(&s, 3), s.joints[3].effort_floor);
        for _ in 0..40 {
            jog.on_key(Key::Char('+'), &s, &Reading::default());
        }
        assert_eq!(jog.effort, s.torque_limit);
    }

    #[test]
    fn grippers_open_and_close_by_probe_and_unhomed_hands_do_not_step() {
        let s = spec();
        let mut jog = Jog::new(&s, 300);
        let r = at([20.0; JOINT_COUNT]);
        jog.selected = 5;
        assert_eq!(
            jog.on_key(Key::Char('o'), &s, &r),
            Some(Command::Release { gripper: Jaws::Aux })
        );
        let Some(Command::Move { joint, probe, .. }) = jog.on_key(Key::Char('c'), &s, &r) else {
            panic!("a probe");
        };
        assert_eq!((joint, probe), (4, true));
        jog.selected = 3;
        assert_eq!(jog.on_key(Key::Char('o'), &s, &r), None);
        assert_eq!(jog.on_key(Key::Right, &s, &Reading::default()), None);
        assert!(jog.message.contains("not homed"));
        assert_eq!(jog.on_key(Key::Char('H'), &s, &r), Some(Command::Home));
        assert_eq!(jog.on_key(Key::Char(' '), &s, &r), Some(Command::Stop));
        jog.on_key(Key::Char('q'), &s, &r);
        assert!(jog.quit);
    }

    #[test]
    fn the_bar_marks_the_position_in_the_travel() {
        assert_eq!(travel_bar(0.0, 50.0, 5), "|----");
        assert_eq!(travel_bar(25.0, 50.0, 5), "--|--");
        assert_eq!(travel_bar(80.0, 50.0, 5), "----|");
    }
}
