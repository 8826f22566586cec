//! Liquid in the object files: a container's `[vessel]` (its mouth, bore, depth, volume and
//! what closes it) and a pipette's `[pipette]` (its tip, the knob that sets its volume with a
//! µL-per-turn scale, the plunger that moves it). The bench world moves liquid with them.

use serde::{Deserialize, Serialize};

use crate::part::{Mechanism, Part};

/// A container: liquid goes in at the mouth, the top of `mouth_part`, on the object's axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vessel {
    /// The part whose top end is the mouth.
    pub mouth_part: String,
    /// The part that closes the mouth (a cap, a lid): open only while it is off.
    #[serde(default)]
    pub closed_by: Option<String>,
    /// The bore at the mouth (a tip must pass inside it).
    pub inner_diameter_mm: f64,
    /// From the rim down to the inside bottom.
    pub depth_mm: f64,
    /// What it holds when full (µL).
    pub volume_ul: f64,
    /// What it holds at the start (µL).
    #[serde(default)]
    pub liquid_ul: f64,
}

/// A pipette: its tip is `tip_length_mm` below the bottom of `tip_part`, on the axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pipette {
    pub tip_part: String,
    /// The (disposable) tip below the part.
    pub tip_length_mm: f64,
    /// The tip's outer diameter at its end.
    pub tip_diameter_mm: f64,
    /// The rotary part whose turns set the volume.
    pub knob: String,
    /// The linear part pressed to its first stop to dispense and let back to draw.
    pub plunger: String,
    /// Volume set at the start (µL).
    pub set_ul: f64,
    /// Volume per knob turn (counter-clockwise from above raises it).
    pub ul_per_turn: f64,
    /// The settable range (µL).
    pub range_ul: [f64; 2],
    /// Where the volume scale comes from, or an estimate with how it was made.
    #[serde(default)]
    pub source: Option<String>,
    #[serde(default)]
    pub estimate: Option<String>,
}

/// Why a `[vessel]` or `[pipette]` table is refused: the field and the reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {msg}")]
pub struct LiquidError {
    pub field: &'static str,
    pub msg: String,
}

fn bad(field: &'static str, msg: impl Into<String>) -> LiquidError {
    LiquidError {
        field,
        msg: msg.into(),
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), LiquidError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(bad(field, format!("{v} must be a positive number")))
    }
}

fn part<'a>(parts: &'a [Part], field: &'static str, name: &str) -> Result<&'a Part, LiquidError> {
    parts.iter().find(|p| p.name == name).ok_or_else(|| {
        bad(
            field,
            format!(
                "no part `{name}` (parts: {})",
                parts
                    .iter()
                    .map(|p| p.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )
    })
}

impl Vessel {
    pub fn validate(&self, parts: &[Part]) -> Result<(), LiquidError> {
        let mouth = part(parts, "vessel.mouth_part", &self.mouth_part)?;
        if let Some(c) = &self.closed_by {
            part(parts, "vessel.closed_by", c)?;
        }
        positive("vessel.inner_diameter_mm", self.inner_diameter_mm)?;
        if self.inner_diameter_mm >= mouth.diameter_mm {
            return Err(bad(
                "vessel.inner_diameter_mm",
                format!(
                    "{} mm is not inside `{}` ({} mm across)",
                    self.inner_diameter_mm, mouth.name, mouth.diameter_mm
                ),
            ));
        }
        positive("vessel.depth_mm", self.depth_mm)?;
        positive("vessel.volume_ul", self.volume_ul)?;
        if !(self.liquid_ul.is_finite() && (0.0..=self.volume_ul).contains(&self.liquid_ul)) {
            return Err(bad(
                "vessel.liquid_ul",
                format!(
                    "{} µL is not between 0 and its volume {} µL",
                    self.liquid_ul, self.volume_ul
                ),
            ));
        }
        let bore_ul = self.bore_area_mm2() * self.depth_mm;
        if self.volume_ul > bore_ul * 1.05 {
            return Err(bad(
                "vessel.volume_ul",
                format!(
                    "{} µL does not fit a {} mm bore {} mm deep ({bore_ul:.0} µL)",
                    self.volume_ul, self.inner_diameter_mm, self.depth_mm
                ),
            ));
        }
        Ok(())
    }

    /// The bore's cross-section (mm², so µL per mm of height).
    pub fn bore_area_mm2(&self) -> f64 {
        std::f64::consts::PI * (self.inner_diameter_mm / 2.0).powi(2)
    }

    /// How far below the rim the liquid's surface is with `liquid_ul` in it (mm).
    pub fn surface_below_rim_mm(&self, liquid_ul: f64) -> f64 {
        (self.depth_mm - liquid_ul / self.bore_area_mm2()).max(0.0)
    }
}

impl Pipette {
    pub fn validate(&self, parts: &[Part]) -> Result<(), LiquidError> {
        part(parts, "pipette.tip_part", &self.tip_part)?;
        positive("pipette.tip_length_mm", self.tip_length_mm)?;
        positive("pipette.tip_diameter_mm", self.tip_diameter_mm)?;
        let knob = part(parts, "pipette.knob", &self.knob)?;
        if !matches!(knob.mechanism, Some(Mechanism::Rotary { .. })) {
            return Err(bad(
                "pipette.knob",
                format!("`{}` is not a rotary part", self.knob),
            ));
        }
        let plunger = part(parts, "pipette.plunger", &self.plunger)?;
        if !matches!(plunger.mechanism, Some(Mechanism::Linear { .. })) {
            return Err(bad(
                "pipette.plunger",
                format!("`{}` is not a linear part", self.plunger),
            ));
        }
        positive("pipette.ul_per_turn", self.ul_per_turn)?;
        let [lo, hi] = self.range_ul;
        if !(lo.is_finite() && hi.is_finite() && 0.0 < lo && lo < hi) {
            return Err(bad(
                "pipette.range_ul",
                format!("[{lo}, {hi}] is not a range of volumes"),
            ));
        }
        if !(lo..=hi).contains(&self.set_ul) {
            return Err(bad(
                "pipette.set_ul",
                format!("{} µL is outside its range [{lo}, {hi}]", self.set_ul),
            ));
        }
        match (&self.source, &self.estimate) {
            (Some(_), None) | (None, Some(_)) => Ok(()),
            _ => Err(bad(
                "pipette.source",
                "the volume scale needs exactly one of `source` or `estimate`",
            )),
        }
    }

    /// The volume set after the knob turned `turns` from `set_ul`, within the range.
    pub fn volume_after(&self, set_ul: f64, turns: f64) -> f64 {
        (set_ul + turns * self.ul_per_turn).clamp(self.range_ul[0], self.range_ul[1])
    }

    /// The plunger's first stop (its mechanism's lower end, mm; 0 if it has none).
    pub fn first_stop_mm(&self, parts: &[Part]) -> f64 {
        match parts
            .iter()
            .find(|p| p.name == self.plunger)
            .and_then(|p| p.mechanism.as_ref())
        {
            Some(Mechanism::Linear { range_mm, .. }) => range_mm[0],
            _ => 0.0,
        }
    }
}
