//! The Cartesian Hand's model: seven prismatic joints in the paper's order, their limits, the
//! constant 12x7 fingertip Jacobian (p = Jq), the axis-aligned fingertip workspaces, the rack
//! force, unit conversion between millimetres and servo counts, and the checks that refuse a
//! command outside travel, speed or effort before anything is sent to a servo.

use nalgebra::{SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

/// Number of joints of one hand.
pub const JOINT_COUNT: usize = 7;

/// A joint index, 0..=6, in the paper's order.
pub type Joint = usize;

/// What each joint does, in the paper's order q0..q6.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JointRole {
    /// q0: base gripper opening (y).
    BaseJaw,
    /// q1: base left fingertip slide (x).
    BaseTipLeft,
    /// q2: base right fingertip slide (x).
    BaseTipRight,
    /// q3: separation of the auxiliary gripper above the base (z).
    Separation,
    /// q4: auxiliary gripper opening (y).
    AuxJaw,
    /// q5: auxiliary left fingertip slide (x).
    AuxTipLeft,
    /// q6: auxiliary right fingertip slide (x).
    AuxTipRight,
}

impl JointRole {
    pub const ALL: [JointRole; JOINT_COUNT] = [
        JointRole::BaseJaw,
        JointRole::BaseTipLeft,
        JointRole::BaseTipRight,
        JointRole::Separation,
        JointRole::AuxJaw,
        JointRole::AuxTipLeft,
        JointRole::AuxTipRight,
    ];

    /// The key used in config files.
    pub fn key(self) -> &'static str {
        match self {
            JointRole::BaseJaw => "base_jaw",
            JointRole::BaseTipLeft => "base_tip_left",
            JointRole::BaseTipRight => "base_tip_right",
            JointRole::Separation => "separation",
            JointRole::AuxJaw => "aux_jaw",
            JointRole::AuxTipLeft => "aux_tip_left",
            JointRole::AuxTipRight => "aux_tip_right",
        }
    }

    /// Hand-frame axis the joint moves along.
    pub fn axis(self) -> char {
        match self {
            JointRole::BaseJaw | JointRole::AuxJaw => 'y',
            JointRole::Separation => 'z',
            _ => 'x',
        }
    }

    /// Jaws open and close the grippers; their position is half the jaw opening.
    pub fn is_jaw(self) -> bool {
        matches!(self, JointRole::BaseJaw | JointRole::AuxJaw)
    }
}

/// Which hard stop homing seeks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HomeEnd {
    /// The stop at 0 mm.
    Min,
    /// The stop at `travel_mm` (jaws home open, so an object in the jaws cannot fool homing).
    Max,
}

#[derive(Debug, Clone, PartialEq)]
pub struct JointSpec {
    pub index: Joint,
    pub name: String,
    pub role: JointRole,
    /// Distance between the hard stops; the min stop is 0 mm.
    pub travel_mm: f64,
    /// Software limits, inside the hard stops.
    pub min_mm: f64,
    pub max_mm: f64,
    pub max_speed_mm_s: f64,
    /// +1 when servo counts grow with the joint coordinate, -1 otherwise.
    pub direction: i8,
    /// Efforts (0..1000) below this do not move the joint at all.
    pub effort_floor: u16,
    pub home: HomeEnd,
    /// A move of this joint has reached its goal within this distance. The separation axis
    /// carries more friction, so its position loop settles further from the goal.
    pub tolerance_mm: f64,
}

/// Fingertip dimensions that extend the joint-travel box into the fingertip workspace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FingertipSpec {
    /// Along x (the slide direction).
    pub length_mm: f64,
    /// Along y, beyond the contact face.
    pub thickness_mm: f64,
    /// Along z.
    pub height_mm: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct BusSpec {
    pub port: String,
    pub baud: u32,
    pub timeout_ms: u64,
    pub retries: u32,
}

/// The contact-aware control rule's parameters (facts file, "as tuned on hardware").
#[derive(Debug, Clone, PartialEq)]
pub struct ControlSpec {
    pub rate_hz: f64,
    /// Contact when the windowed speed is below this ...
    pub contact_speed_mm_s: f64,
    /// ... for this many consecutive ticks (also the speed window length) ...
    pub contact_ticks: u32,
    /// ... while more than this far from the goal.
    pub contact_min_distance_mm: f64,
    /// A move has reached its goal within this distance.
    pub goal_tolerance_mm: f64,
    /// A free move may be slow to start for this long before a stall counts as a fault.
    pub free_move_grace_s: f64,
    /// After contact, hold with the goal this far past the contact point.
    pub bite_mm: f64,
    /// No reply from any servo for this long is a dead bus.
    pub dead_bus_s: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct HomingSpec {
    pub seek_speed_mm_s: f64,
    pub locate_speed_mm_s: f64,
    pub backoff_mm: f64,
}

/// Everything known about one hand, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct HandSpec {
    pub name: String,
    pub first_id: u8,
    /// Torque-limit register (0..1000) written at startup.
    pub torque_limit: u16,
    pub servo_model: String,
    pub counts_per_mm: f64,
    pub counts_per_rev: u32,
    pub pitch_radius_mm: f64,
    pub stall_torque_nm: f64,
    pub no_load_speed_mm_s: f64,
    pub fingertip: FingertipSpec,
    pub bus: BusSpec,
    pub control: ControlSpec,
    pub homing: HomingSpec,
    pub joints: [JointSpec; JOINT_COUNT],
}

/// A command the hand model refuses. Raised before any byte reaches a servo.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HandError {
    #[error("joint {joint} ({name}): target {target_mm:.2} mm is outside travel [{min_mm}, {max_mm}] mm")]
    OutOfTravel {
        joint: Joint,
        name: String,
        target_mm: f64,
        min_mm: f64,
        max_mm: f64,
    },
    #[error("joint {joint} ({name}): speed {speed_mm_s:.2} mm/s must be in (0, {max_mm_s}] mm/s")]
    Speed {
        joint: Joint,
        name: String,
        speed_mm_s: f64,
        max_mm_s: f64,
    },
    #[error("joint {joint} ({name}): effort {effort} must be in [{floor}, {limit}] (floor, torque limit)")]
    Effort {
        joint: Joint,
        name: String,
        effort: u16,
        floor: u16,
        limit: u16,
    },
    #[error("joint index {0} does not exist (0..=6)")]
    NoSuchJoint(Joint),
}

impl HandSpec {
    /// Servo ID of a joint: the hand's ID block is first_id + joint index.
    pub fn servo_id(&self, joint: Joint) -> u8 {
        self.first_id + joint as u8
    }

    pub fn servo_ids(&self) -> [u8; JOINT_COUNT] {
        std::array::from_fn(|j| self.servo_id(j))
    }

    /// Theoretical rack force at stall: torque over pinion radius (~170 N in the paper).
    pub fn rack_force_n(&self) -> f64 {
        self.stall_torque_nm / (self.pitch_radius_mm / 1000.0)
    }

    /// Raw servo count for a joint position, given that joint's zero count.
    pub fn mm_to_counts(&self, joint: Joint, mm: f64, zero: i32) -> i32 {
        let d = f64::from(self.joints[joint].direction);
        zero + (d * mm * self.counts_per_mm).round() as i32
    }

    /// Joint position in mm for a raw servo count.
    pub fn counts_to_mm(&self, joint: Joint, counts: i32, zero: i32) -> f64 {
        let d = f64::from(self.joints[joint].direction);
        d * f64::from(counts - zero) / self.counts_per_mm
    }

    /// Speed register value (counts/s, never 0: 0 would mean "full speed" on the servo).
    pub fn speed_to_counts(&self, mm_s: f64) -> u16 {
        (mm_s * self.counts_per_mm).round().clamp(1.0, 32767.0) as u16
    }

    fn joint(&self, joint: Joint) -> Result<&JointSpec, HandError> {
        self.joints.get(joint).ok_or(HandError::NoSuchJoint(joint))
    }

    /// Refuses a target outside the joint's software limits.
    pub fn check_target(&self, joint: Joint, target_mm: f64) -> Result<(), HandError> {
        let j = self.joint(joint)?;
        if !(target_mm.is_finite() && target_mm >= j.min_mm && target_mm <= j.max_mm) {
            return Err(HandError::OutOfTravel {
                joint,
                name: j.name.clone(),
                target_mm,
                min_mm: j.min_mm,
                max_mm: j.max_mm,
            });
        }
        Ok(())
    }

    /// Refuses a move whose target, speed or effort is out of range.
    pub fn check_move(
        &self,
        joint: Joint,
        target_mm: f64,
        speed_mm_s: f64,
        effort: u16,
    ) -> Result<(), HandError> {
        self.check_target(joint, target_mm)?;
        let j = self.joint(joint)?;
        if !(speed_mm_s.is_finite() && speed_mm_s > 0.0 && speed_mm_s <= j.max_speed_mm_s) {
            return Err(HandError::Speed {
                joint,
                name: j.name.clone(),
                speed_mm_s,
                max_mm_s: j.max_speed_mm_s,
            });
        }
        if effort < j.effort_floor || effort > self.torque_limit {
            return Err(HandError::Effort {
                joint,
                name: j.name.clone(),
                effort,
                floor: j.effort_floor,
                limit: self.torque_limit,
            });
        }
        Ok(())
    }

    /// Axis-aligned reachable box of one fingertip of each gripper: (base, aux), in the hand frame.
    pub fn workspace_boxes(&self) -> (Aabb, Aabb) {
        let f = &self.fingertip;
        let j = &self.joints;
        let tip = |slide: &JointSpec, jaw: &JointSpec, z0: f64, z1: f64| Aabb {
            min: Vector3::new(slide.min_mm, jaw.min_mm, z0),
            max: Vector3::new(
                slide.max_mm + f.length_mm,
                jaw.max_mm + f.thickness_mm,
                z1 + f.height_mm,
            ),
        };
        (
            tip(&j[1], &j[0], 0.0, 0.0),
            tip(&j[5], &j[4], j[3].min_mm, j[3].max_mm),
        )
    }
}

/// An axis-aligned box in mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

impl Aabb {
    pub fn size(&self) -> Vector3<f64> {
        self.max - self.min
    }
}

/// The paper's constant fingertip Jacobian: p = J q, p = [p1; p2; p3; p4] in R^12.
pub fn jacobian() -> SMatrix<f64, 12, JOINT_COUNT> {
    let mut j = SMatrix::<f64, 12, JOINT_COUNT>::zeros();
    // p1 = (q1, -q0, 0)
    j[(0, 1)] = 1.0;
    j[(1, 0)] = -1.0;
    // p2 = (q2, q0, 0)
    j[(3, 2)] = 1.0;
    j[(4, 0)] = 1.0;
    // p3 = (q5, -q4, q3)
    j[(6, 5)] = 1.0;
    j[(7, 4)] = -1.0;
    j[(8, 3)] = 1.0;
    // p4 = (q6, q4, q3)
    j[(9, 6)] = 1.0;
    j[(10, 4)] = 1.0;
    j[(11, 3)] = 1.0;
    j
}

/// Fingertip reference points p1..p4 (mm, hand frame) for joint positions q (mm).
pub fn fingertips(q: &[f64; JOINT_COUNT]) -> [Vector3<f64>; 4] {
    let p = jacobian() * SVector::<f64, JOINT_COUNT>::from_column_slice(q);
    std::array::from_fn(|i| Vector3::new(p[3 * i], p[3 * i + 1], p[3 * i + 2]))
}

/// Jaw opening (distance between the two contact faces) for a jaw joint position.
pub fn jaw_opening_mm(jaw_mm: f64) -> f64 {
    2.0 * jaw_mm
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::HandConfig;
    use proptest::prelude::*;

    fn spec() -> HandSpec {
        HandConfig::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/hands/left.toml"
        ))
        .unwrap()
        .spec
    }

    #[test]
    fn jacobian_matches_paper_and_has_rank_7() {
        let j = jacobian();
        #[rustfmt::skip]
        let paper: [[f64; 7]; 12] = [
            [0., 1., 0., 0., 0., 0., 0.],
            [-1., 0., 0., 0., 0., 0., 0.],
            [0., 0., 0., 0., 0., 0., 0.],
            [0., 0., 1., 0., 0., 0., 0.],
            [1., 0., 0., 0., 0., 0., 0.],
            [0., 0., 0., 0., 0., 0., 0.],
            [0., 0., 0., 0., 0., 1., 0.],
            [0., 0., 0., 0., -1., 0., 0.],
            [0., 0., 0., 1., 0., 0., 0.],
            [0., 0., 0., 0., 0., 0., 1.],
            [0., 0., 0., 0., 1., 0., 0.],
            [0., 0., 0., 1., 0., 0., 0.],
        ];
        for (r, row) in paper.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert_eq!(j[(r, c)], *v, "J[{r},{c}]");
            }
        }
        assert_eq!(j.rank(1e-9), 7);
    }

    proptest! {
        #[test]
        fn fingertips_follow_the_paper(q in proptest::array::uniform7(0.0f64..65.0)) {
            let p = fingertips(&q);
            prop_assert_eq!(p[0], Vector3::new(q[1], -q[0], 0.0));
            prop_assert_eq!(p[1], Vector3::new(q[2], q[0], 0.0));
            prop_assert_eq!(p[2], Vector3::new(q[5], -q[4], q[3]));
            prop_assert_eq!(p[3], Vector3::new(q[6], q[4], q[3]));
        }

        #[test]
        fn counts_round_trip_within_half_a_count(mm in 0.0f64..65.0, zero in -5000i32..5000, j in 0usize..7) {
            let s = spec();
            let c = s.mm_to_counts(j, mm, zero);
            prop_assert!((s.counts_to_mm(j, c, zero) - mm).abs() <= 0.5 / s.counts_per_mm + 1e-12);
        }
    }

    #[test]
    fn workspace_boxes_match_the_paper() {
        let (base, aux) = spec().workspace_boxes();
        let (b, a) = (base.size(), aux.size());
        assert!(
            (b.x - 159.0).abs() < 0.5 && (b.y - 52.0).abs() < 0.5 && (b.z - 32.0).abs() < 0.5,
            "{b}"
        );
        assert!(
            (a.x - 159.0).abs() < 0.5 && (a.y - 52.0).abs() < 0.5 && (a.z - 84.0).abs() < 0.5,
            "{a}"
        );
    }

    #[test]
    fn rack_force_is_about_170_newtons() {
        let f = spec().rack_force_n();
        assert!((165.0..180.0).contains(&f), "{f}");
    }

    #[test]
    fn travel_and_speed_match_the_paper() {
        let s = spec();
        let travel: Vec<f64> = s.joints.iter().map(|j| j.travel_mm).collect();
        assert_eq!(travel, vec![52.0, 65.0, 65.0, 52.0, 52.0, 65.0, 65.0]);
        assert!(s.joints.iter().all(|j| j.max_speed_mm_s == 60.0));
        assert!((s.no_load_speed_mm_s - 83.78).abs() < 0.05);
    }

    #[test]
    fn out_of_range_commands_are_refused() {
        let s = spec();
        assert!(matches!(
            s.check_target(1, 65.5),
            Err(HandError::OutOfTravel { joint: 1, .. })
        ));
        assert!(matches!(
            s.check_target(0, -0.1),
            Err(HandError::OutOfTravel { .. })
        ));
        assert!(matches!(
            s.check_target(0, f64::NAN),
            Err(HandError::OutOfTravel { .. })
        ));
        assert!(matches!(
            s.check_target(7, 1.0),
            Err(HandError::NoSuchJoint(7))
        ));
        assert!(matches!(
            s.check_move(0, 10.0, 61.0, 300),
            Err(HandError::Speed { .. })
        ));
        assert!(matches!(
            s.check_move(0, 10.0, 20.0, 801),
            Err(HandError::Effort { .. })
        ));
        assert!(matches!(
            s.check_move(3, 10.0, 20.0, 100),
            Err(HandError::Effort { .. })
        ));
        s.check_move(0, 10.0, 20.0, 300).unwrap();
    }
}
