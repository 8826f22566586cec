//! Tuning templates (`config/templates/<procedure>.toml`): the neutral starting values a new
//! object of a category begins from (never the shipped object's own), which of them the search
//! moves and within what bounds, and which separations and jaw openings are placed from the
//! object's geometry (the aux pads on a part, a released jaw clear of it).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use tasks::object::{Mechanism, ObjectSpec, Quantity};
use tasks::procedure::{ParamKind, Procedure};
use tasks::HandSpec;

use super::search::Dim;

/// Why a template cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum TemplateError {
    #[error("{file}: {source}")]
    Io {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}: {msg}")]
    Parse { file: PathBuf, msg: String },
    #[error("{file}: {msg}")]
    Invalid { file: PathBuf, msg: String },
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTemplate {
    procedure: String,
    params: BTreeMap<String, f64>,
    #[serde(default)]
    search: Vec<String>,
    #[serde(default)]
    place: BTreeMap<String, String>,
    #[serde(default)]
    bounds: BTreeMap<String, [f64; 2]>,
    #[serde(default)]
    grasp: Option<String>,
}

/// A loaded template.
#[derive(Debug, Clone)]
pub struct Template {
    pub procedure: String,
    pub params: BTreeMap<String, f64>,
    pub search: Vec<String>,
    pub place: BTreeMap<String, String>,
    pub bounds: BTreeMap<String, [f64; 2]>,
    /// The part the base pads hold: the grasp height is placed so they hold it clear of parts
    /// as wide as it (see [`place_grasp`]). None keeps the object file's grasp.
    pub grasp: Option<String>,
    pub file: PathBuf,
}

impl Template {
    /// `<config>/templates/<procedure>.toml`, checked against the procedure.
    pub fn load(config_dir: &Path, proc: &Procedure) -> Result<Template, TemplateError> {
        let file = config_dir
            .join("templates")
            .join(format!("{}.toml", proc.name));
        let text = std::fs::read_to_string(&file).map_err(|source| TemplateError::Io {
            file: file.clone(),
            source,
        })?;
        Self::parse(&text, &file, proc)
    }

    pub fn parse(text: &str, file: &Path, proc: &Procedure) -> Result<Template, TemplateError> {
        let bad = |msg: String| TemplateError::Invalid {
            file: file.to_path_buf(),
            msg,
        };
        let raw: RawTemplate = toml::from_str(text).map_err(|e| TemplateError::Parse {
            file: file.to_path_buf(),
            msg: e.to_string(),
        })?;
        if raw.procedure != proc.name {
            return Err(bad(format!(
                "template is for procedure `{}`, not `{}`",
                raw.procedure, proc.name
            )));
        }
        for k in proc.params.keys() {
            if !raw.params.contains_key(k) && !raw.place.contains_key(k) {
                return Err(bad(format!(
                    "parameter `{k}` has neither a starting value nor a placement"
                )));
            }
        }
        let names = raw
            .params
            .keys()
            .chain(raw.place.keys())
            .chain(raw.search.iter())
            .chain(raw.bounds.keys());
        for k in names {
            if !proc.params.contains_key(k) {
                return Err(bad(format!(
                    "procedure `{}` has no parameter `{k}`",
                    proc.name
                )));
            }
        }
        for (k, [lo, hi]) in &raw.bounds {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(bad(format!("bounds of `{k}`: [{lo}, {hi}] is not a range")));
            }
        }
        Ok(Template {
            procedure: raw.procedure,
            params: raw.params,
            search: raw.search,
            place: raw.place,
            bounds: raw.bounds,
            grasp: raw.grasp,
            file: file.to_path_buf(),
        })
    }

    /// The starting point for `obj`: the template's values, separations placed from geometry.
    pub fn start(
        &self,
        obj: &ObjectSpec,
        proc: &Procedure,
        hand: &HandSpec,
    ) -> BTreeMap<String, f64> {
        let mut p = self.params.clone();
        for (k, role) in &self.place {
            let v = match proc.params.get(k) {
                Some(ParamKind::SeparationMm) => place_aux(obj, role, hand),
                Some(ParamKind::JawMm) => open_jaw(obj, role, hand),
                _ => None,
            };
            if let Some(v) = v {
                p.insert(k.clone(), v);
            }
        }
        p
    }

    /// The dimensions the search moves, with bounds from the parameter's kind and the hand
    /// (narrowed by the template's `bounds`).
    pub fn dims(&self, proc: &Procedure, hand: &HandSpec) -> Vec<Dim> {
        self.search
            .iter()
            .filter_map(|k| {
                let kind = *proc.params.get(k)?;
                let j = &hand.joints;
                let (lo, hi, step, min_step, integer) = match kind {
                    ParamKind::SeparationMm => (j[3].min_mm, j[3].max_mm, 2.0, 0.5, false),
                    ParamKind::SlideMm => (j[1].min_mm, j[1].max_mm, 4.0, 1.0, false),
                    ParamKind::JawMm => (j[0].min_mm, j[0].max_mm, 2.0, 0.5, false),
                    ParamKind::Effort => (150.0, f64::from(hand.torque_limit), 50.0, 12.0, true),
                    ParamKind::Speed => (5.0, 40.0, 5.0, 2.0, false),
                    ParamKind::Revs => (0.0, 10.0, 0.25, 0.03, false),
                    ParamKind::Mm => (0.0, 60.0, 2.0, 0.5, false),
                    ParamKind::Seconds => (0.0, 3.0, 0.25, 0.1, false),
                    ParamKind::Number => return None,
                };
                let [lo, hi] = self.bounds.get(k).copied().unwrap_or([lo, hi]);
                Some(Dim {
                    name: k.clone(),
                    lo,
                    hi,
                    step,
                    min_step,
                    integer,
                })
            })
            .collect()
    }
}

/// The holder's placement error the geometric model leaves room for (mm).
const SLACK_MM: f64 = 2.0;
/// Pads close on a part they overlap by at least this much (the world's rule, mm).
const MEETS_MM: f64 = 3.0;
/// The most a part as wide as the held one may overlap a pad band at nominal: the ±2 mm must
/// leave it 1 mm short of the world's 3 mm (so a gap, or touching).
const CLEAR_MM: f64 = MEETS_MM - SLACK_MM - 1.0;

/// How far to raise the object in the hand (mm, on a 0.5 mm grid; the hand goes that much
/// lower) so the base pads, a band `[0, height]` in the hand frame, hold the part `role` names
/// by at least 3 mm plus the ±2 mm, with every other part at least 90 % as wide (sizes vary)
/// clear of the band by the same ±2 mm and 1 mm more. 0 if the grasp already does; the
/// smallest change that does, else None (the grasp stays as the file has it). Parts that the
/// task moves are checked where they start.
pub fn place_grasp(obj: &ObjectSpec, role: &str, hand: &HandSpec) -> Option<f64> {
    let (i, held) = obj.parts.iter().enumerate().find(|(_, p)| p.name == role)?;
    let h = hand.fingertip.height_mm;
    let overlap = |z: [f64; 2], d: f64| h.min(z[1] + d) - 0.0f64.max(z[0] + d);
    let fits = |d: f64| {
        overlap(held.z_mm, d) >= MEETS_MM + SLACK_MM
            && obj.parts.iter().enumerate().all(|(j, p)| {
                j == i || p.diameter_mm < 0.9 * held.diameter_mm || overlap(p.z_mm, d) <= CLEAR_MM
            })
    };
    // Nearest first: 0, +0.5, -0.5, +1, ... up to the pad height either way.
    let steps = (2.0 * h).ceil() as usize;
    (0..=2 * steps)
        .map(|k| {
            let m = 0.5 * k.div_ceil(2) as f64;
            if k % 2 == 1 {
                m
            } else {
                -m
            }
        })
        .find(|&d| fits(d))
}

/// The object raised by `d` mm in the hand: every part's z (they are in the hand frame at
/// grasp) and the seat the grasp pose names.
pub fn shift_grasp(obj: &ObjectSpec, d: f64) -> ObjectSpec {
    let mut o = obj.clone();
    for p in &mut o.parts {
        p.z_mm = [p.z_mm[0] + d, p.z_mm[1] + d];
    }
    o.approach.grasp_xyz_mm[2] -= d;
    o
}

/// A separation that puts the aux pads on the part `role` names (`moving`: the first part
/// with a mechanism; else a part's name). The tuner's geometric model: a part both grippers
/// hold (it reaches down into the base pads' band) is held as high as the pads fit; otherwise
/// the separation is the one, on a 0.5 mm grid over its travel, that keeps the pads on the part
/// with the most overlap while no wider part (or one up to 10 % narrower: sizes vary) comes
/// within reach of them, both where the part starts and where the task takes it (a linear part
/// moves with the pads by its range in the task's direction, a press-fit lid 2 mm past its
/// release point; the other parts stay), with room for the ±2 mm a holder may be off and for
/// the separation stopping anywhere within its goal tolerance (if no placement has room for
/// that, the best without it). Among equals, the one nearest the part's centre.
pub fn place_aux(obj: &ObjectSpec, role: &str, hand: &HandSpec) -> Option<f64> {
    let (i, part) = if role == "moving" {
        obj.parts
            .iter()
            .enumerate()
            .find(|(_, p)| p.mechanism.is_some())?
    } else {
        obj.parts.iter().enumerate().find(|(_, p)| p.name == role)?
    };
    let h = hand.fingertip.height_mm;
    let [z0, z1] = part.z_mm;
    let (lo, hi) = (hand.joints[3].min_mm, hand.joints[3].max_mm);
    let tol = hand.joints[3].tolerance_mm;
    if z0 < h - 3.0 {
        return Some((z1 - h - 2.0).clamp(lo, hi));
    }
    // How far the task moves the part (and the pads with it) along z: to its criterion's mark,
    // or through its range in the task's direction.
    let mark = obj
        .success
        .iter()
        .filter(|c| c.part == part.name)
        .find_map(|c| match (c.quantity, c.bounds(&obj.figures).ok()?) {
            (Quantity::MinDisplacementMm, (_, hi)) => hi,
            (Quantity::MaxDisplacementMm, (lo, _)) => lo,
            (Quantity::DisplacementMm, (Some(lo), Some(hi))) => Some((lo + hi) / 2.0),
            _ => None,
        });
    // A press fit that comes off goes only a little past its release point, not its whole range.
    let comes_off = obj
        .success
        .iter()
        .any(|c| c.part == part.name && c.quantity == Quantity::Detached);
    let travel = match (&part.mechanism, task_direction(obj, &part.name)) {
        (Some(Mechanism::Linear { .. }), _) if mark.is_some() => mark.unwrap_or_default(),
        (
            Some(Mechanism::Linear {
                release_mm: Some(r),
                ..
            }),
            _,
        ) if comes_off => r + 2.0,
        (Some(Mechanism::Linear { range_mm, .. }), Some(dir)) if dir < 0.0 => range_mm[0].min(0.0),
        (Some(Mechanism::Linear { range_mm, .. }), Some(_)) => range_mm[1].max(0.0),
        _ => 0.0,
    };
    let overlap = |band: [f64; 2], z: [f64; 2]| band[1].min(z[1]) - band[0].max(z[0]);
    // The separation itself must stay inside its travel on the way, with room for the position
    // loop's dead band and the ±2 mm.
    let reach = |q: f64| q >= lo + SLACK_MM && q <= hi - 2.0 * SLACK_MM;
    let fitness = |q3: f64, tol: f64| -> Option<f64> {
        let mut worst = f64::INFINITY;
        if travel != 0.0 && !reach(q3 + travel) {
            return None;
        }
        for d in [0.0, travel] {
            let band = [q3 + d, q3 + d + h];
            let on = overlap(band, [z0 + d, z1 + d]);
            if on < MEETS_MM + SLACK_MM {
                return None;
            }
            // Sizes vary (±5 % each): a part up to 10 % narrower may turn out the wider one.
            // The separation stops anywhere within `tol` of its goal: the band may sit that
            // much lower or higher.
            let wide = [band[0] - tol, band[1] + tol];
            let wider_near = obj.parts.iter().enumerate().any(|(j, p)| {
                j != i
                    && p.diameter_mm >= 0.9 * part.diameter_mm
                    && overlap(wide, p.z_mm) > CLEAR_MM
            });
            if wider_near {
                return None;
            }
            worst = worst.min(on);
        }
        Some(worst)
    };
    let centre = 0.5 * (z0 + z1) - h / 2.0;
    let steps = ((hi - lo) / 0.5).floor() as usize;
    // Robust to the separation's whole goal tolerance if any placement is; else to none of it.
    let best = [tol, 0.0].into_iter().find_map(|t| {
        (0..=steps)
            .map(|k| lo + 0.5 * k as f64)
            .filter_map(|q| fitness(q, t).map(|f| (q, f)))
            .max_by(|a, b| {
                a.1.total_cmp(&b.1)
                    .then((b.0 - centre).abs().total_cmp(&(a.0 - centre).abs()))
            })
    });
    Some(best.map_or(centre, |(q, _)| q).clamp(lo, hi))
}

/// A jaw position that clears the part `role` names (its radius and 3 mm), within the jaw's
/// travel: where a released jaw lets a squeezed part spring back fully.
pub fn open_jaw(obj: &ObjectSpec, role: &str, hand: &HandSpec) -> Option<f64> {
    let part = if role == "moving" {
        obj.parts.iter().find(|p| p.mechanism.is_some())?
    } else {
        obj.parts.iter().find(|p| p.name == role)?
    };
    let j = &hand.joints[4];
    Some((part.diameter_mm / 2.0 + 3.0).clamp(j.min_mm, j.max_mm))
}

/// Which way the task moves a linear part: down (-1) if a criterion asks for a low minimum
/// displacement, up (+1) for a high maximum, else the object's operation.
fn task_direction(obj: &ObjectSpec, part: &str) -> Option<f64> {
    let on = |q: Quantity| {
        obj.success
            .iter()
            .any(|c| c.part == part && c.quantity == q)
    };
    if on(Quantity::MinDisplacementMm) {
        Some(-1.0)
    } else if on(Quantity::MaxDisplacementMm) {
        Some(1.0)
    } else {
        Some(obj.operation.dir())
    }
}
