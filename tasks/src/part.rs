//! An object's parts and their mechanisms, as object files write them: a rigid [`Part`]
//! (a cylinder or block in the hand frame), the [`Mechanism`] that links a moving part to the
//! body (thread, rotary, linear, squeeze), and the world [`Quantity`]s a mechanism exposes to
//! success criteria. The object files ([`crate::object`]), their figures ([`crate::figure`]) and
//! their liquid ([`crate::liquid`]) are built on these.

use serde::{Deserialize, Serialize};

/// How a moving part is linked to the body (or, for a free part, to nothing).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Mechanism {
    /// A screw thread between the part (a cap) and the body. Turning the part open
    /// (counter-clockwise from above) by `engaged_turns` frees it.
    Thread {
        pitch_mm: f64,
        engaged_turns: f64,
        /// Running friction torque while engaged.
        torque_nm: f64,
        /// Torque to break a seated cap loose (and to tighten past the seat).
        breakaway_nm: f64,
        /// Turns out from seated at the start (0: closed; engaged_turns: resting loose on top).
        #[serde(default)]
        initial_turns: f64,
        /// Child-safe cap: the thread only turns while pressed down with at least this force.
        #[serde(default)]
        press_n: f64,
    },
    /// A part that turns about its own axis against a resisting torque: a knob on a body
    /// (`against_body`: the body's grip must react it), or a whole object rolled in the
    /// fingertips, whose torque is reacted by the world (a screwdriver driving a screw,
    /// `depth_per_rev_mm`) or by nothing (a whisk reoriented in the hand).
    Rotary {
        torque_nm: f64,
        #[serde(default)]
        depth_per_rev_mm: f64,
        #[serde(default)]
        against_body: bool,
        /// A screw: depth at which its head seats. The screw turns no further (the seated head
        /// resists far more than any fingertip grip holds).
        #[serde(default)]
        seat_mm: Option<f64>,
    },
    /// A part that slides along z relative to the body: a plunger, a push-on cap, a pivoted
    /// handle pair (separation of the handles), a press button. Displacement is part minus body.
    Linear {
        /// Displacement limits [min, max] in mm (hard stops).
        range_mm: [f64; 2],
        friction_n: f64,
        #[serde(default)]
        spring_n_per_mm: f64,
        #[serde(default)]
        preload_n: f64,
        /// Press fit: extra holding force until the part is `release_mm` out, then it is free.
        #[serde(default)]
        hold_n: f64,
        #[serde(default)]
        release_mm: Option<f64>,
        /// For a pivot: handle length from the pivot, to report the opening angle.
        #[serde(default)]
        pivot_arm_mm: Option<f64>,
    },
    /// A part squeezed by a jaw against a spring: a trigger, a squeeze bottle's wall.
    Squeeze {
        travel_mm: f64,
        preload_n: f64,
        spring_n_per_mm: f64,
    },
}

/// A world quantity a success criterion reads (shared by the object files and the world).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Quantity {
    /// Thread: turns out from seated; rotary: turns since the command began.
    Turns,
    /// Rotary: depth driven since the command began (turns x depth per rev).
    DepthMm,
    DisplacementMm,
    MaxDisplacementMm,
    MinDisplacementMm,
    /// 1 when the part is off its mechanism, else 0.
    Detached,
    TravelMm,
    MaxTravelMm,
    /// Linear with a pivot arm: the angle the displacement makes.
    AngleDeg,
    /// Thread: how far the detached cap was carried off the object's axis (mm, along the
    /// fingertips' slide).
    AsideMm,
}

impl std::fmt::Display for Quantity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = serde_json::to_value(self).ok();
        write!(f, "{}", s.as_ref().and_then(|v| v.as_str()).unwrap_or("?"))
    }
}

impl Mechanism {
    /// World quantities this mechanism exposes to success criteria.
    pub fn quantities(&self) -> &'static [Quantity] {
        use Quantity::*;
        match self {
            Mechanism::Thread { .. } => &[Turns, Detached, AsideMm],
            Mechanism::Rotary { .. } => &[Turns, DepthMm],
            Mechanism::Linear { .. } => &[
                DisplacementMm,
                MaxDisplacementMm,
                MinDisplacementMm,
                Detached,
                AngleDeg,
            ],
            Mechanism::Squeeze { .. } => &[TravelMm, MaxTravelMm],
        }
    }
}

/// A rigid part of an object: a cylinder (or a block, by its width across the jaws).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Part {
    pub name: String,
    /// Width across the jaws (a cylinder's diameter).
    pub diameter_mm: f64,
    /// Extent along z in the hand frame.
    pub z_mm: [f64; 2],
    /// Centre along x in the hand frame.
    pub x_mm: f64,
    /// Contact stiffness of the surface the pads press on.
    #[serde(default = "default_stiffness")]
    pub stiffness_n_per_mm: f64,
    /// Absent for the body, the reference every mechanism moves against.
    #[serde(default)]
    pub mechanism: Option<Mechanism>,
}

fn default_stiffness() -> f64 {
    80.0
}
