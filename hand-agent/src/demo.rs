//! The hand demo sequence: home, close both grippers on the objects between them, hold, and
//! report what the hand felt. Shared by `hand-agent demo` and the bus-equivalence test, so the
//! same sequence runs on the in-memory bus and through the pty emulator.

use std::time::Duration;

use serde::Serialize;

use crate::clock::Clock;
use crate::control::{ControlError, Hand, HomedJoint, JointMove, MoveOutcome};
use crate::sim::ServoBank;
use feetech::{BusStats, ServoBus};

/// The demo's world: a 50 mL centrifuge tube between the base jaws, its cap between the aux jaws.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DemoWorld {
    pub base_width_mm: f64,
    pub aux_width_mm: f64,
    pub stiffness_n_per_mm: f64,
}

impl Default for DemoWorld {
    fn default() -> Self {
        // 50 mL conical tube: ~29 mm barrel, ~34 mm cap (common polypropylene tubes).
        DemoWorld {
            base_width_mm: 29.0,
            aux_width_mm: 34.0,
            stiffness_n_per_mm: 80.0,
        }
    }
}

impl DemoWorld {
    /// Puts the objects between the jaws of the hand whose first servo ID is `first_id`.
    pub fn place(&self, bank: &mut ServoBank, first_id: u8) {
        bank.place_between_jaws(first_id, self.base_width_mm, self.stiffness_n_per_mm);
        bank.place_between_jaws(first_id + 4, self.aux_width_mm, self.stiffness_n_per_mm);
    }
}

/// What the sequence measured.
#[derive(Debug, Clone, Serialize)]
pub struct GraspReport {
    pub zero_raw: [i32; 7],
    pub calibration_turns: [Option<i32>; 7],
    pub base_contact_mm: f64,
    pub aux_contact_mm: f64,
    pub base_contact_raw: i32,
    pub aux_contact_raw: i32,
    /// Jaw positions after holding (the standing orders keep the grasp).
    pub base_after_hold_mm: f64,
    pub aux_after_hold_mm: f64,
    pub hold_s: f64,
    pub ticks: u64,
    pub hand_time_s: f64,
    #[serde(skip)]
    pub bus: BusStats,
}

impl GraspReport {
    pub fn base_width_mm(&self) -> f64 {
        tasks::hand::jaw_opening_mm(self.base_contact_mm)
    }
    pub fn aux_width_mm(&self) -> f64 {
        tasks::hand::jaw_opening_mm(self.aux_contact_mm)
    }
}

/// Closing speed and effort of the grasp probes.
pub const GRASP_SPEED_MM_S: f64 = 20.0;
pub const GRASP_EFFORT: u16 = 300;

/// Home, then close both jaws until contact, then hold for `hold`.
pub fn grasp_sequence<B: ServoBus, C: Clock>(
    hand: &mut Hand<B, C>,
    hold: Duration,
) -> Result<GraspReport, ControlError> {
    let homed: [HomedJoint; 7] = hand.home_at_start()?;
    let out = hand.execute(&[
        JointMove::probe(0, 0.0, GRASP_SPEED_MM_S, GRASP_EFFORT),
        JointMove::probe(4, 0.0, GRASP_SPEED_MM_S, GRASP_EFFORT),
    ])?;
    let contact = |j| match out.iter().find(|(k, _)| *k == j).map(|(_, o)| *o) {
        Some(MoveOutcome::Contact { at_mm }) => at_mm,
        other => unreachable!("a probe ends in contact or an error, got {other:?}"),
    };
    let zero = hand.zero().expect("homed");
    let (b, a) = (contact(0), contact(4));
    let spec = hand.spec().clone();
    let t0 = hand.clock().now();
    hand.hold(hold)?;
    let pos = hand.positions_mm()?;
    Ok(GraspReport {
        zero_raw: zero,
        calibration_turns: std::array::from_fn(|j| homed[j].turns_vs_calibration),
        base_contact_mm: b,
        aux_contact_mm: a,
        base_contact_raw: spec.mm_to_counts(0, b, zero[0]),
        aux_contact_raw: spec.mm_to_counts(4, a, zero[4]),
        base_after_hold_mm: pos[0],
        aux_after_hold_mm: pos[4],
        hold_s: (hand.clock().now() - t0).as_secs_f64(),
        ticks: hand.ticks(),
        hand_time_s: hand.clock().now().as_secs_f64(),
        bus: hand.bus().stats(),
    })
}
