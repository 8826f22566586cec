//! The primitive vocabulary of the paper's Table II, and the enumeration that reduces the
//! 2^7 binary actuation states to 21 symmetry-reduced patterns.
//!
//! A primitive is named by what it does and by the *logical* joints it moves: `jaw`, `a`, `b`
//! (the gripper's jaw and its two fingertips), `separation` (q3), and `other_jaw`, `other_a`,
//! `other_b` (the same joints of the other gripper). Which physical joints those are depends on
//! the step's gripper role: the paper's exchange (q0,q1,q2,q3,q4,q5,q6) <-> (q4,q5,q6,q3,q0,q1,q2)
//! maps the base-role reading onto the aux-role one, so one primitive covers both gripper levels.

use std::collections::BTreeSet;

use serde::{Deserialize, Serialize};

use crate::hand::{Joint, JOINT_COUNT};

/// Which gripper a step treats as "its" gripper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Gripper {
    Base,
    Aux,
}

impl Gripper {
    pub fn other(self) -> Gripper {
        match self {
            Gripper::Base => Gripper::Aux,
            Gripper::Aux => Gripper::Base,
        }
    }
    /// (jaw, fingertip a, fingertip b) of this gripper.
    pub fn joints(self) -> (Joint, Joint, Joint) {
        match self {
            Gripper::Base => (0, 1, 2),
            Gripper::Aux => (4, 5, 6),
        }
    }
}

/// The paper's base/aux exchange of joint indices.
pub const EXCHANGE: [Joint; JOINT_COUNT] = [4, 5, 6, 3, 0, 1, 2];

/// A logical joint of a primitive, resolved against a gripper role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Slot {
    Jaw,
    A,
    B,
    Separation,
    OtherJaw,
    OtherA,
    OtherB,
}

impl Slot {
    pub const ALL: [Slot; 7] = [
        Slot::Jaw,
        Slot::A,
        Slot::B,
        Slot::Separation,
        Slot::OtherJaw,
        Slot::OtherA,
        Slot::OtherB,
    ];

    pub fn key(self) -> &'static str {
        match self {
            Slot::Jaw => "jaw",
            Slot::A => "a",
            Slot::B => "b",
            Slot::Separation => "separation",
            Slot::OtherJaw => "other_jaw",
            Slot::OtherA => "other_a",
            Slot::OtherB => "other_b",
        }
    }

    pub fn from_key(key: &str) -> Option<Slot> {
        Slot::ALL.into_iter().find(|s| s.key() == key)
    }

    /// The physical joint this slot is when `gripper` is the step's own gripper. For the aux
    /// role this is exactly the paper's exchange applied to the base-role joint.
    pub fn joint(self, gripper: Gripper) -> Joint {
        let base = match self {
            Slot::Jaw => 0,
            Slot::A => 1,
            Slot::B => 2,
            Slot::Separation => 3,
            Slot::OtherJaw => 4,
            Slot::OtherA => 5,
            Slot::OtherB => 6,
        };
        match gripper {
            Gripper::Base => base,
            Gripper::Aux => EXCHANGE[base],
        }
    }
}

/// A step commanding slots its primitive does not allow (the message names the slot).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct SlotError(pub String);

/// The eleven entries of the paper's Table II.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Primitive {
    StaticHold,
    PointPushPull,
    HorizontalOpenClose,
    VerticalOpenClose,
    TranslatePivotTwist,
    DualRotate,
    DualTranslate,
    DualGrasp,
    SqueezeLiftLower,
    SqueezeTwistLiftLower,
    SqueezePushPull,
}

/// Fingertips of one gripper within this of each other are level (a pure translation).
pub const LEVEL_MM: f64 = 0.5;

/// How the slots of a primitive may be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlotRule {
    /// Slots that must all be commanded.
    pub required: &'static [Slot],
    /// Slots of which exactly one must be commanded (point push/pull), if not empty.
    pub one_of: &'static [Slot],
}

impl Primitive {
    pub const ALL: [Primitive; 11] = [
        Primitive::StaticHold,
        Primitive::PointPushPull,
        Primitive::HorizontalOpenClose,
        Primitive::VerticalOpenClose,
        Primitive::TranslatePivotTwist,
        Primitive::DualRotate,
        Primitive::DualTranslate,
        Primitive::DualGrasp,
        Primitive::SqueezeLiftLower,
        Primitive::SqueezeTwistLiftLower,
        Primitive::SqueezePushPull,
    ];

    /// The name used in procedure files.
    pub fn key(self) -> &'static str {
        match self {
            Primitive::StaticHold => "static_hold",
            Primitive::PointPushPull => "point_push_pull",
            Primitive::HorizontalOpenClose => "horizontal_open_close",
            Primitive::VerticalOpenClose => "vertical_open_close",
            Primitive::TranslatePivotTwist => "translate_pivot_twist",
            Primitive::DualRotate => "dual_rotate",
            Primitive::DualTranslate => "dual_translate",
            Primitive::DualGrasp => "dual_grasp",
            Primitive::SqueezeLiftLower => "squeeze_lift_lower",
            Primitive::SqueezeTwistLiftLower => "squeeze_twist_lift_lower",
            Primitive::SqueezePushPull => "squeeze_push_pull",
        }
    }

    pub fn from_key(key: &str) -> Option<Primitive> {
        Primitive::ALL.into_iter().find(|p| p.key() == key)
    }

    /// Table II's "Primitive" column (composition of the five joint-action primitives).
    pub fn label(self) -> &'static str {
        match self {
            Primitive::StaticHold => "0",
            Primitive::PointPushPull => "1",
            Primitive::HorizontalOpenClose => "2",
            Primitive::VerticalOpenClose => "3",
            Primitive::TranslatePivotTwist => "4",
            Primitive::DualRotate | Primitive::DualTranslate => "4+4",
            Primitive::DualGrasp => "2+2",
            Primitive::SqueezeLiftLower => "2+3",
            Primitive::SqueezeTwistLiftLower => "2+3+4",
            Primitive::SqueezePushPull => "1+1+2",
        }
    }

    /// Table II's "Function" column.
    pub fn function(self) -> &'static str {
        match self {
            Primitive::StaticHold => "Static hold",
            Primitive::PointPushPull => "Point push/pull",
            Primitive::HorizontalOpenClose => "Horizontal open/close",
            Primitive::VerticalOpenClose => "Vertical open/close",
            Primitive::TranslatePivotTwist => "Translate / pivot / twist",
            Primitive::DualRotate => "Dual rotate",
            Primitive::DualTranslate => "Dual translate",
            Primitive::DualGrasp => "Dual grasp",
            Primitive::SqueezeLiftLower => "Squeeze-lift/lower",
            Primitive::SqueezeTwistLiftLower => "Squeeze-twist-lift/lower",
            Primitive::SqueezePushPull => "Squeeze-push/pull",
        }
    }

    /// Which slots a step of this primitive commands.
    pub fn slots(self) -> SlotRule {
        use Slot::*;
        let req = |required: &'static [Slot]| SlotRule {
            required,
            one_of: &[],
        };
        match self {
            Primitive::StaticHold => req(&[]),
            Primitive::PointPushPull => SlotRule {
                required: &[],
                one_of: &[A, B],
            },
            Primitive::HorizontalOpenClose => req(&[Jaw]),
            Primitive::VerticalOpenClose => req(&[Separation]),
            Primitive::TranslatePivotTwist => req(&[A, B]),
            Primitive::DualRotate | Primitive::DualTranslate => req(&[A, B, OtherA, OtherB]),
            Primitive::DualGrasp => req(&[Jaw, OtherJaw]),
            Primitive::SqueezeLiftLower => req(&[Jaw, Separation]),
            Primitive::SqueezeTwistLiftLower => req(&[Jaw, A, B, Separation]),
            Primitive::SqueezePushPull => req(&[Jaw, A, B]),
        }
    }

    /// Table II's "Representative DoFs" for the base role (the aux role is the exchange).
    pub fn representative_dofs(self, gripper: Gripper) -> Vec<Joint> {
        let r = self.slots();
        let mut js: Vec<Joint> = r
            .required
            .iter()
            .chain(r.one_of)
            .map(|s| s.joint(gripper))
            .collect();
        js.sort_unstable();
        js
    }

    /// Checks what a step's targets do, once they are known (mm, by slot): a dual translate
    /// keeps each gripper's two fingertips level with each other (its pads stay opposite, so
    /// what they hold slides along x without turning); a dual rotate shears both grippers' pads
    /// (each gripper's fingertips go to different places, so what each holds turns). A dual
    /// translate whose targets would turn a part, or a dual rotate that turns nothing, is
    /// refused before it moves.
    pub fn check_targets(self, targets: &[(Slot, f64)]) -> Result<(), SlotError> {
        let at = |s: Slot| targets.iter().find(|(t, _)| *t == s).map(|(_, v)| *v);
        let pairs = [
            (Slot::A, Slot::B, "its own"),
            (Slot::OtherA, Slot::OtherB, "the other"),
        ];
        for (a, b, which) in pairs {
            let (Some(va), Some(vb)) = (at(a), at(b)) else {
                continue;
            };
            let shear = (va - vb).abs();
            match self {
                Primitive::DualTranslate if shear > LEVEL_MM => {
                    return Err(SlotError(format!(
                        "dual_translate moves {which} gripper's fingertips to {va} and {vb} mm: {shear:.2} mm apart would turn the part (a dual_rotate), not translate it"
                    )))
                }
                Primitive::DualRotate if shear <= LEVEL_MM => {
                    return Err(SlotError(format!(
                        "dual_rotate moves {which} gripper's fingertips both to about {va} mm: level pads turn nothing (a dual_translate)"
                    )))
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// Checks the slots a step commands: names the first one that is wrong.
    pub fn check_slots(self, used: &BTreeSet<Slot>) -> Result<(), SlotError> {
        let r = self.slots();
        for s in r.required {
            if !used.contains(s) {
                return Err(SlotError(format!("{} needs `{}`", self.key(), s.key())));
            }
        }
        let extra: Vec<&Slot> = used
            .iter()
            .filter(|s| !r.required.contains(s) && !r.one_of.contains(s))
            .collect();
        if let Some(s) = extra.first() {
            return Err(SlotError(format!(
                "{} does not move `{}`",
                self.key(),
                s.key()
            )));
        }
        if !r.one_of.is_empty() && used.iter().filter(|s| r.one_of.contains(s)).count() != 1 {
            return Err(SlotError(format!(
                "{} moves exactly one of {:?}",
                self.key(),
                r.one_of.iter().map(|s| s.key()).collect::<Vec<_>>()
            )));
        }
        Ok(())
    }
}

/// The paper's reduction of actuation states, computed by enumeration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct PatternCount {
    /// Each of 7 joints holds or moves.
    pub binary_states: usize,
    /// Fingertip slides coordinated in pairs: 5 groups.
    pub paired_states: usize,
    /// Plus the four single-fingertip cases.
    pub candidate_states: usize,
    /// Paired states unchanged by the base/aux exchange.
    pub exchange_invariant: usize,
    /// Pairs of paired states that map onto each other.
    pub symmetric_pairs: usize,
    /// invariant + pairs.
    pub classes: usize,
    /// classes + the single-fingertip class.
    pub patterns: usize,
}

/// Enumerates the actuation states and reduces them as the paper does.
pub fn enumerate_patterns() -> PatternCount {
    let binary_states = (0u32..1 << JOINT_COUNT).count();
    // A state is the set of moving joints (bit j = joint j moves). A paired state moves q1 and q2
    // together and q5 and q6 together.
    let paired = |s: u32| {
        let bit = |j: usize| (s >> j) & 1;
        bit(1) == bit(2) && bit(5) == bit(6)
    };
    let paired_states: Vec<u32> = (0u32..1 << JOINT_COUNT).filter(|&s| paired(s)).collect();
    // The four single-fingertip states.
    let singles: Vec<u32> = [1usize, 2, 5, 6].iter().map(|&j| 1u32 << j).collect();
    let candidate_states = paired_states.len() + singles.len();
    let exchange = |s: u32| -> u32 {
        (0..JOINT_COUNT)
            .filter(|&j| (s >> j) & 1 == 1)
            .map(|j| 1u32 << EXCHANGE[j])
            .fold(0, |a, b| a | b)
    };
    let exchange_invariant = paired_states.iter().filter(|&&s| exchange(s) == s).count();
    let mut orbits = BTreeSet::new();
    for &s in &paired_states {
        let e = exchange(s);
        if e != s {
            orbits.insert((s.min(e), s.max(e)));
        }
    }
    let symmetric_pairs = orbits.len();
    // The single-fingertip states are one class: they are kinematically equivalent (one
    // fingertip pushing or pulling a point), whichever fingertip it is.
    let classes = exchange_invariant + symmetric_pairs;
    PatternCount {
        binary_states,
        paired_states: paired_states.len(),
        candidate_states,
        exchange_invariant,
        symmetric_pairs,
        classes,
        patterns: classes + usize::from(!singles.is_empty()),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn dual_translate_and_dual_rotate_allow_different_targets() {
        use Slot::*;
        let level = [(A, 32.0), (B, 32.0), (OtherA, 20.0), (OtherB, 20.2)];
        let sheared = [(A, 40.0), (B, 24.0), (OtherA, 40.0), (OtherB, 24.0)];
        assert!(Primitive::DualTranslate.check_targets(&level).is_ok());
        let e = Primitive::DualTranslate
            .check_targets(&sheared)
            .unwrap_err();
        assert!(e.0.contains("would turn the part"), "{e}");
        assert!(Primitive::DualRotate.check_targets(&sheared).is_ok());
        let e = Primitive::DualRotate.check_targets(&level).unwrap_err();
        assert!(e.0.contains("turn nothing"), "{e}");
        // One gripper sheared and the other level: a rotate that turns only one part is not a
        // dual rotate either.
        let half = [(A, 40.0), (B, 24.0), (OtherA, 30.0), (OtherB, 30.0)];
        assert!(Primitive::DualRotate.check_targets(&half).is_err());
        assert!(Primitive::DualTranslate.check_targets(&half).is_err());
        // Other primitives are not constrained here.
        assert!(Primitive::TranslatePivotTwist
            .check_targets(&sheared)
            .is_ok());
    }

    use super::*;

    #[test]
    fn enumeration_gives_the_papers_numbers() {
        let c = enumerate_patterns();
        assert_eq!(c.binary_states, 128);
        assert_eq!(c.paired_states, 32);
        assert_eq!(c.candidate_states, 36);
        assert_eq!(c.exchange_invariant, 8);
        assert_eq!(c.symmetric_pairs, 12);
        assert_eq!(c.classes, 20);
        assert_eq!(c.patterns, 21);
    }

    #[test]
    fn table_two_has_eleven_entries_with_the_papers_dofs() {
        assert_eq!(Primitive::ALL.len(), 11);
        let dofs = |p: Primitive| {
            (
                p.representative_dofs(Gripper::Base),
                p.representative_dofs(Gripper::Aux),
            )
        };
        assert_eq!(dofs(Primitive::StaticHold), (vec![], vec![]));
        assert_eq!(
            dofs(Primitive::PointPushPull),
            (vec![1, 2], vec![5, 6]),
            "q1,q2,q5 or q6"
        );
        assert_eq!(dofs(Primitive::HorizontalOpenClose), (vec![0], vec![4]));
        assert_eq!(dofs(Primitive::VerticalOpenClose), (vec![3], vec![3]));
        assert_eq!(
            dofs(Primitive::TranslatePivotTwist),
            (vec![1, 2], vec![5, 6])
        );
        assert_eq!(dofs(Primitive::DualRotate).0, vec![1, 2, 5, 6]);
        assert_eq!(dofs(Primitive::DualGrasp).0, vec![0, 4]);
        assert_eq!(dofs(Primitive::SqueezeLiftLower), (vec![0, 3], vec![3, 4]));
        assert_eq!(
            dofs(Primitive::SqueezeTwistLiftLower),
            (vec![0, 1, 2, 3], vec![3, 4, 5, 6])
        );
        assert_eq!(
            dofs(Primitive::SqueezePushPull),
            (vec![0, 1, 2], vec![4, 5, 6])
        );
        for p in Primitive::ALL {
            assert_eq!(Primitive::from_key(p.key()), Some(p));
        }
    }

    #[test]
    fn exchange_is_an_involution_and_slots_follow_it() {
        for j in 0..JOINT_COUNT {
            assert_eq!(EXCHANGE[EXCHANGE[j]], j);
        }
        for s in Slot::ALL {
            assert_eq!(s.joint(Gripper::Aux), EXCHANGE[s.joint(Gripper::Base)]);
            assert_eq!(Slot::from_key(s.key()), Some(s));
        }
    }

    #[test]
    fn slot_rules_name_what_is_wrong() {
        let set = |v: &[Slot]| v.iter().copied().collect::<BTreeSet<_>>();
        assert!(Primitive::DualGrasp
            .check_slots(&set(&[Slot::Jaw, Slot::OtherJaw]))
            .is_ok());
        let e = Primitive::DualGrasp
            .check_slots(&set(&[Slot::Jaw]))
            .unwrap_err();
        assert!(e.0.contains("other_jaw"), "{e}");
        let e = Primitive::VerticalOpenClose
            .check_slots(&set(&[Slot::Separation, Slot::A]))
            .unwrap_err();
        assert!(e.0.contains("`a`"), "{e}");
        assert!(Primitive::PointPushPull
            .check_slots(&set(&[Slot::A, Slot::B]))
            .is_err());
        assert!(Primitive::PointPushPull
            .check_slots(&set(&[Slot::B]))
            .is_ok());
    }
}
