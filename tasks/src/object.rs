//! Object files (`config/objects/*.toml`): the paper's Table I objects as data.
//!
//! Each file gives the object's domain and category, the procedure that operates it and that
//! procedure's scalar parameters, its geometry as parts in the hand frame (where the arm's
//! prescribed grasp pose puts it), the mechanism that links each moving part to the body, its
//! mass, and the success criteria that are read from the simulated world's state. A new object
//! in an existing category is a new file; no code changes.
//!
//! Hand frame: x along the fingertip slides (a fingertip pad spans [q, q + length]), y across the
//! jaws, z up; the base pads span z in [0, height], the aux pads [q3, q3 + height].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use toml::Spanned;

use crate::config::{read, ConfigError, Source};
use crate::figure::{resolve_all, Figure};
use crate::hand::HandSpec;
use crate::liquid::{Pipette, Vessel};
pub use crate::part::{Mechanism, Part, Quantity};
use crate::procedure::Procedure;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Domain {
    Biology,
    Engineering,
    Home,
}

/// Table I's task categories.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Category {
    Pump,
    Pipette,
    Cap,
    TwoHandle,
    Screwdriver,
    Trigger,
    Reorientation,
}

impl Category {
    pub fn label(self) -> &'static str {
        match self {
            Category::Pump => "Pump",
            Category::Pipette => "Pipette",
            Category::Cap => "Cap",
            Category::TwoHandle => "Two-handle",
            Category::Screwdriver => "Screwdriver",
            Category::Trigger => "Trigger",
            Category::Reorientation => "Reorientation",
        }
    }
}

/// Where Table I lists a category within a domain (the home rows put pump after trigger).
pub fn table_rank(d: Domain, c: Category) -> u8 {
    match (d, c) {
        (Domain::Home, Category::Pump) => 7,
        (Domain::Home, Category::Reorientation) => 8,
        _ => c as u8,
    }
}

impl Domain {
    pub fn label(self) -> &'static str {
        match self {
            Domain::Biology => "Biology",
            Domain::Engineering => "Engineering",
            Domain::Home => "Home",
        }
    }
}

/// A condition on the world's state at the end of a trial. Its bounds are numbers (`min`,
/// `max`: a protocol's or a wire override's own) or figures of the part (`at_least`,
/// `at_most`, `at` = within the figure's tolerance), which object files must use.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Criterion {
    pub part: String,
    pub quantity: Quantity,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<f64>,
    /// The quantity is at least this figure of the part.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_least: Option<String>,
    /// The quantity is at most this figure of the part.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_most: Option<String>,
    /// The quantity is within this figure's tolerance of its value.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at: Option<String>,
    /// What it means, for the report ("cap off the thread").
    pub means: String,
}

/// Why a success criterion cannot be judged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CriterionError {
    #[error("no part named `{0}`")]
    NoPart(String),
    #[error("part `{part}` has no quantity `{quantity}`; it has {has:?}")]
    NoQuantity {
        part: String,
        quantity: Quantity,
        has: Vec<Quantity>,
    },
    #[error("criterion on `{0}` has neither `min` nor `max`: it could never fail")]
    NoBound(String),
    #[error("criterion on `{0}` has a bound that is not a finite number")]
    NotFinite(String),
    #[error("part `{part}` has no figure `{figure}`; it has {has:?}")]
    NoFigure {
        part: String,
        figure: String,
        has: Vec<String>,
    },
    #[error("criterion on `{0}` gives its lower or upper bound twice (a number and a figure)")]
    BoundTwice(String),
    #[error("figure `{0}` has no tolerance, so `at` cannot use it")]
    NoTolerance(String),
}

impl Criterion {
    /// A criterion with numeric bounds (a protocol's or a wire override's own).
    pub fn numeric(
        part: &str,
        quantity: Quantity,
        min: Option<f64>,
        max: Option<f64>,
        means: &str,
    ) -> Criterion {
        Criterion {
            part: part.into(),
            quantity,
            min,
            max,
            at_least: None,
            at_most: None,
            at: None,
            means: means.into(),
        }
    }

    /// The bounds (lower, upper) with the part's figures put in.
    pub fn bounds(&self, figures: &[Figure]) -> Result<(Option<f64>, Option<f64>), CriterionError> {
        let fig = |name: &str| {
            figures
                .iter()
                .find(|f| f.part == self.part && f.name == name)
                .ok_or_else(|| CriterionError::NoFigure {
                    part: self.part.clone(),
                    figure: name.to_string(),
                    has: figures
                        .iter()
                        .filter(|f| f.part == self.part)
                        .map(|f| f.name.clone())
                        .collect(),
                })
        };
        let mut lo = self.min;
        let mut hi = self.max;
        let set = |slot: &mut Option<f64>, v: f64| {
            if slot.replace(v).is_some() {
                Err(CriterionError::BoundTwice(self.part.clone()))
            } else {
                Ok(())
            }
        };
        if let Some(n) = &self.at_least {
            set(&mut lo, fig(n)?.value())?;
        }
        if let Some(n) = &self.at_most {
            set(&mut hi, fig(n)?.value())?;
        }
        if let Some(n) = &self.at {
            let f = fig(n)?;
            let t = f
                .tolerance
                .ok_or_else(|| CriterionError::NoTolerance(n.clone()))?;
            set(&mut lo, f.value() - t)?;
            set(&mut hi, f.value() + t)?;
        }
        Ok((lo, hi))
    }

    /// The figures this criterion's bounds name.
    pub fn figure_names(&self) -> impl Iterator<Item = &str> {
        [&self.at_least, &self.at_most, &self.at]
            .into_iter()
            .flatten()
            .map(String::as_str)
    }

    /// Checks that the criterion can be judged on an object with these parts and figures: the
    /// part exists, its mechanism has the quantity, the figures it names exist, and there is a
    /// finite lower or upper bound. Refused criteria never reach the judge (objects, protocol
    /// nodes and wire overrides alike).
    pub fn validate(&self, parts: &[Part], figures: &[Figure]) -> Result<(), CriterionError> {
        let part = parts
            .iter()
            .find(|p| p.name == self.part)
            .ok_or_else(|| CriterionError::NoPart(self.part.clone()))?;
        let mut has: Vec<Quantity> = part
            .mechanism
            .as_ref()
            .map_or(vec![], |m| m.quantities().to_vec());
        // An angle needs the pivot arm that turns a displacement into one.
        if let Some(Mechanism::Linear {
            pivot_arm_mm: None, ..
        }) = &part.mechanism
        {
            has.retain(|q| *q != Quantity::AngleDeg);
        }
        if !has.contains(&self.quantity) {
            return Err(CriterionError::NoQuantity {
                part: self.part.clone(),
                quantity: self.quantity,
                has,
            });
        }
        let (lo, hi) = self.bounds(figures)?;
        if lo.is_none() && hi.is_none() {
            return Err(CriterionError::NoBound(self.part.clone()));
        }
        if lo.iter().chain(hi.iter()).any(|v| !v.is_finite()) {
            return Err(CriterionError::NotFinite(self.part.clone()));
        }
        Ok(())
    }
}

/// How the arm presents the hand to the object (the paper: "a predefined grasp pose").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Approach {
    /// The hand frame's origin in the object frame at grasp (object frame: the holder's seat,
    /// z up along the object's axis).
    pub grasp_xyz_mm: [f64; 3],
    /// The hand frame's orientation in the object frame (roll, pitch, yaw).
    pub grasp_rpy_deg: [f64; 3],
    /// Pre-grasp offset from the grasp, in the hand frame (back off out of the fingers: -x).
    pub pregrasp_mm: [f64; 3],
    /// Lift off the holder after the grasp, along the workstation's z.
    pub lift_mm: f64,
}

/// Direction a reversible procedure runs in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Operation {
    Forward,
    Reverse,
}

impl Operation {
    pub fn dir(self) -> f64 {
        match self {
            Operation::Forward => 1.0,
            Operation::Reverse => -1.0,
        }
    }
}

/// A loaded, validated object.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectSpec {
    pub name: String,
    pub label: String,
    pub domain: Domain,
    pub category: Category,
    pub procedure: String,
    pub operation: Operation,
    pub mass_g: f64,
    /// Friction coefficient between the fingertip tape and this object.
    pub mu: f64,
    pub parts: Vec<Part>,
    pub params: BTreeMap<String, f64>,
    pub success: Vec<Criterion>,
    pub approach: Approach,
    pub sources: Vec<String>,
    /// The figures that decide success, each with its source or estimate and range.
    pub figures: Vec<Figure>,
    /// A container's mouth, bore and volume, if it holds liquid.
    pub vessel: Option<Vessel>,
    /// A pipette's tip and volume scale, if it is one.
    pub pipette: Option<Pipette>,
    #[serde(skip)]
    pub file: PathBuf,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawObject {
    #[serde(deserialize_with = "crate::name::de")]
    name: String,
    label: String,
    domain: Domain,
    category: Spanned<Category>,
    procedure: Spanned<String>,
    #[serde(default = "forward")]
    operation: Spanned<Operation>,
    mass_g: Spanned<f64>,
    #[serde(default = "default_mu")]
    mu: f64,
    sources: Vec<String>,
    params: BTreeMap<Spanned<String>, Spanned<f64>>,
    parts: Vec<Spanned<Part>>,
    success: Vec<Spanned<Criterion>>,
    #[serde(default)]
    figures: Vec<Spanned<Figure>>,
    approach: Approach,
    #[serde(default)]
    vessel: Option<Spanned<Vessel>>,
    #[serde(default)]
    pipette: Option<Spanned<Pipette>>,
}

fn forward() -> Spanned<Operation> {
    Spanned::new(0..0, Operation::Forward)
}

/// Friction tape on plastic or glass (rubber-like tape: 0.6..1.0; the middle is taken).
fn default_mu() -> f64 {
    0.8
}

/// The largest mass one gripper is rated to hold (paper: a 2 kg bottle).
pub const MAX_MASS_G: f64 = 2000.0;

impl ObjectSpec {
    /// Loads an object file, checking it against its procedure and the hand.
    pub fn load(
        file: impl AsRef<Path>,
        procedures: &BTreeMap<String, Procedure>,
        hand: &HandSpec,
    ) -> Result<ObjectSpec, ConfigError> {
        let file = file.as_ref();
        Self::parse(&read(file)?, file, procedures, hand)
    }

    pub fn parse(
        text: &str,
        file: &Path,
        procedures: &BTreeMap<String, Procedure>,
        hand: &HandSpec,
    ) -> Result<ObjectSpec, ConfigError> {
        let src = Source { file, text };
        let raw: RawObject = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let pname = raw.procedure.get_ref();
        let proc = procedures.get(pname).ok_or_else(|| {
            src.error(
                raw.procedure.span(),
                "procedure",
                format!(
                    "unknown procedure `{pname}`; known: {}",
                    procedures.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            )
        })?;
        if *raw.operation.get_ref() == Operation::Reverse && !proc.reversible {
            return Err(src.error(
                raw.operation.span(),
                "operation",
                format!("procedure `{pname}` is not reversible"),
            ));
        }
        let m = *raw.mass_g.get_ref();
        if !(m > 0.0 && m <= MAX_MASS_G) {
            return Err(src.error(
                raw.mass_g.span(),
                "mass_g",
                format!("{m} g is outside (0, {MAX_MASS_G}] g, what one gripper can hold"),
            ));
        }
        let mut params = BTreeMap::new();
        for (k, v) in &raw.params {
            let name = k.get_ref();
            let Some(kind) = proc.params.get(name) else {
                return Err(src.error(
                    k.span(),
                    &format!("params.{name}"),
                    format!("procedure `{pname}` has no parameter `{name}`"),
                ));
            };
            kind.check(*v.get_ref(), hand)
                .map_err(|msg| src.error(v.span(), &format!("params.{name}"), msg.to_string()))?;
            params.insert(name.clone(), *v.get_ref());
        }
        if let Some(missing) = proc.params.keys().find(|k| !params.contains_key(*k)) {
            let span = text.find("[params]").map_or(0..0, |i| i..i + 8);
            return Err(src.error(
                span,
                &format!("params.{missing}"),
                format!("procedure `{pname}` needs parameter `{missing}`"),
            ));
        }
        let parts: Vec<Part> = raw.parts.iter().map(|p| p.get_ref().clone()).collect();
        for p in &raw.parts {
            let part = p.get_ref();
            if !(part.diameter_mm > 0.0 && part.z_mm[0] < part.z_mm[1]) {
                return Err(src.error(
                    p.span(),
                    "parts",
                    format!(
                        "part `{}`: needs diameter > 0 and z_mm[0] < z_mm[1]",
                        part.name
                    ),
                ));
            }
            if part.diameter_mm > 2.0 * hand.joints[0].max_mm {
                return Err(src.error(
                    p.span(),
                    "parts",
                    format!(
                        "part `{}`: {} mm is wider than the jaws open ({} mm)",
                        part.name,
                        part.diameter_mm,
                        2.0 * hand.joints[0].max_mm
                    ),
                ));
            }
        }
        if parts.iter().filter(|p| p.mechanism.is_none()).count() != 1
            && !parts.iter().any(|p| {
                matches!(
                    p.mechanism,
                    Some(Mechanism::Rotary {
                        against_body: false,
                        ..
                    })
                )
            })
        {
            return Err(src.error(
                raw.parts.first().map_or(0..0, |p| p.span()),
                "parts",
                "exactly one part (the body) must have no mechanism",
            ));
        }
        let spans: Vec<_> = raw.figures.iter().map(|f| f.span()).collect();
        let figures = resolve_all(
            raw.figures.iter().map(|f| f.get_ref().clone()).collect(),
            &parts,
        )
        .map_err(|(i, e)| {
            src.error(
                spans.get(i).cloned().unwrap_or(0..0),
                "figures",
                e.to_string(),
            )
        })?;
        for c in &raw.success {
            let crit = c.get_ref();
            if let Err(e) = crit.validate(&parts, &figures) {
                let field = match e {
                    CriterionError::NoPart(_) => "success.part",
                    CriterionError::NoQuantity { .. } => "success.quantity",
                    CriterionError::NoFigure { .. } | CriterionError::NoTolerance(_) => {
                        "success.at"
                    }
                    CriterionError::NoBound(_)
                    | CriterionError::NotFinite(_)
                    | CriterionError::BoundTwice(_) => "success.min",
                };
                return Err(src.error(c.span(), field, e.to_string()));
            }
            if let Some(msg) = state_rule(crit, &parts, &figures) {
                return Err(src.error(c.span(), "success", msg));
            }
        }
        if raw.success.is_empty() {
            return Err(src.error(
                0..0,
                "success",
                "an object needs at least one success criterion",
            ));
        }
        if let Some(v) = &raw.vessel {
            v.get_ref()
                .validate(&parts)
                .map_err(|e| src.error(v.span(), e.field, e.msg))?;
        }
        if let Some(p) = &raw.pipette {
            p.get_ref()
                .validate(&parts)
                .map_err(|e| src.error(p.span(), e.field, e.msg))?;
        }
        Ok(ObjectSpec {
            name: raw.name,
            label: raw.label,
            domain: raw.domain,
            category: *raw.category.get_ref(),
            procedure: pname.clone(),
            operation: *raw.operation.get_ref(),
            mass_g: m,
            mu: raw.mu,
            parts,
            params,
            success: raw.success.iter().map(|c| c.get_ref().clone()).collect(),
            approach: raw.approach,
            sources: raw.sources,
            figures,
            vessel: raw.vessel.map(|v| v.into_inner()),
            pipette: raw.pipette.map(|p| p.into_inner()),
            file: file.to_path_buf(),
        })
    }
}

/// An object file's criterion states the object's state: a bound names a figure of the part
/// (with its source or estimate), and `detached` needs the figure that decides it. A bare number
/// is how thresholds came to mirror commands (0.9 x the stroke); it is refused here. Returns
/// the reason a criterion is refused.
fn state_rule(c: &Criterion, parts: &[Part], figures: &[Figure]) -> Option<String> {
    let has = |name: &str| figures.iter().any(|f| f.part == c.part && f.name == name);
    if c.quantity == Quantity::Detached {
        let mech = parts
            .iter()
            .find(|p| p.name == c.part)
            .and_then(|p| p.mechanism.as_ref());
        return match mech.and_then(Mechanism::detach_figure) {
            Some(f) if !has(f) => Some(format!(
                "`detached` on `{}` is decided by its `{f}`: add a [[figures]] entry for it \
                 (part = \"{}\", name = \"{f}\", range, source or estimate)",
                c.part, c.part
            )),
            Some(_) => None,
            None => Some(format!(
                "`{}` has no mechanism figure that decides `detached`",
                c.part
            )),
        };
    }
    (c.min.is_some() || c.max.is_some()).then(|| {
        format!(
            "criterion on `{}` uses a bare number; an object's threshold must name a figure \
             (`at_least`, `at_most` or `at`) that has a source or an estimate and a range",
            c.part
        )
    })
}

/// The procedures and objects under a config folder (`procedures/`, `objects/`).
#[derive(Debug, Clone)]
pub struct Library {
    pub procedures: BTreeMap<String, Procedure>,
    pub objects: Vec<ObjectSpec>,
}

pub(crate) fn toml_files(dir: &Path) -> Result<Vec<PathBuf>, ConfigError> {
    let rd = std::fs::read_dir(dir).map_err(|source| ConfigError::Io {
        file: dir.to_path_buf(),
        source,
    })?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    v.sort();
    Ok(v)
}

impl Library {
    /// Loads `<config>/procedures/*.toml` then `<config>/objects/*.toml`.
    pub fn load(config_dir: &Path, hand: &HandSpec) -> Result<Library, ConfigError> {
        let mut procedures = BTreeMap::new();
        for f in toml_files(&config_dir.join("procedures"))? {
            let p = Procedure::load(&f)?;
            procedures.insert(p.name.clone(), p);
        }
        let mut objects = vec![];
        for f in toml_files(&config_dir.join("objects"))? {
            objects.push(ObjectSpec::load(&f, &procedures, hand)?);
        }
        // Table I order: domain, then category as the table lists it, then name.
        objects.sort_by(|a, b| {
            (a.domain, table_rank(a.domain, a.category), &a.name).cmp(&(
                b.domain,
                table_rank(b.domain, b.category),
                &b.name,
            ))
        });
        Ok(Library {
            procedures,
            objects,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::HandConfig;

    fn root() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
    }

    fn hand() -> HandSpec {
        HandConfig::load(root().join("hands/left.toml"))
            .unwrap()
            .spec
    }

    fn lib() -> Library {
        Library::load(&root(), &hand()).unwrap()
    }

    fn shipped(name: &str) -> String {
        std::fs::read_to_string(root().join("objects").join(format!("{name}.toml"))).unwrap()
    }

    fn parse_obj(text: &str) -> Result<ObjectSpec, ConfigError> {
        ObjectSpec::parse(
            text,
            Path::new("objects/x.toml"),
            &lib().procedures,
            &hand(),
        )
    }

    fn line_of(text: &str, needle: &str) -> usize {
        text[..text.find(needle).expect(needle)]
            .matches('\n')
            .count()
            + 1
    }

    #[test]
    fn the_library_is_table_one() {
        let l = lib();
        assert_eq!(l.objects.len(), 35);
        let count = |d: Domain, c: Category| {
            l.objects
                .iter()
                .filter(|o| o.domain == d && o.category == c)
                .count()
        };
        use Category::*;
        use Domain::*;
        assert_eq!(count(Biology, Pump), 2);
        assert_eq!(count(Biology, Pipette), 2);
        assert_eq!(count(Biology, Cap), 10);
        assert_eq!(count(Engineering, TwoHandle), 4);
        assert_eq!(count(Engineering, Screwdriver), 3);
        assert_eq!(count(Engineering, Trigger), 3);
        assert_eq!(count(Home, Cap), 5);
        assert_eq!(count(Home, TwoHandle), 2);
        assert_eq!(count(Home, Trigger), 2);
        assert_eq!(count(Home, Pump), 1);
        assert_eq!(count(Home, Reorientation), 1);
        // Table I order: the home rows end with pump, then reorientation.
        let last: Vec<Category> = l.objects.iter().rev().take(2).map(|o| o.category).collect();
        assert_eq!(last, vec![Reorientation, Pump]);
        assert_eq!(l.procedures.len(), 11);
        for o in &l.objects {
            assert!(
                !o.sources.is_empty(),
                "{} says where its numbers came from",
                o.name
            );
        }
    }

    #[test]
    fn unknown_category_names_line_and_field() {
        let t = shipped("centrifuge_tube_50ml").replace("category = \"cap\"", "category = \"lid\"");
        let e = parse_obj(&t).unwrap_err();
        assert_eq!(e.field(), Some("category"), "{e}");
        assert_eq!(e.line(), Some(line_of(&t, "category =")), "{e}");
    }

    #[test]
    fn parameter_outside_the_hands_range_is_refused() {
        let t =
            shipped("centrifuge_tube_50ml").replace("separation_mm = 32.0", "separation_mm = 60.0");
        let e = parse_obj(&t).unwrap_err();
        assert_eq!(e.field(), Some("params.separation_mm"), "{e}");
        assert_eq!(e.line(), Some(line_of(&t, "separation_mm = 60")), "{e}");
        assert!(e.to_string().contains("separation travel"), "{e}");
        let t = shipped("centrifuge_tube_50ml").replace("cap_effort = 350", "cap_effort = 950");
        let e = parse_obj(&t).unwrap_err();
        assert_eq!(e.field(), Some("params.cap_effort"), "{e}");
        assert!(e.to_string().contains("torque limit"), "{e}");
    }

    #[test]
    fn missing_and_unknown_parameters_are_named() {
        let t = shipped("centrifuge_tube_50ml").replace("clearance_mm = 3.0\n", "");
        let e = parse_obj(&t).unwrap_err();
        assert_eq!(e.field(), Some("params.clearance_mm"), "{e}");
        let t = shipped("centrifuge_tube_50ml")
            .replace("clearance_mm = 3.0", "clearance_mm = 3.0\nclearence = 2.0");
        let e = parse_obj(&t).unwrap_err();
        assert_eq!(e.field(), Some("params.clearence"), "{e}");
        assert_eq!(e.line(), Some(line_of(&t, "clearence")), "{e}");
        let t = shipped("centrifuge_tube_50ml").replace("mass_g = 65\n", "");
        let e = parse_obj(&t).unwrap_err();
        assert_eq!(e.field(), Some("mass_g"), "{e}");
    }

    #[test]
    fn success_must_name_a_real_quantity() {
        let t = shipped("centrifuge_tube_50ml")
            .replace("quantity = \"detached\"", "quantity = \"travel_mm\"");
        let e = parse_obj(&t).unwrap_err();
        assert_eq!(e.field(), Some("success.quantity"), "{e}");
    }

    #[test]
    fn a_vessel_without_a_volume_or_a_pipette_without_a_scale_is_refused_with_line_and_field() {
        let tube = shipped("centrifuge_tube_50ml");
        let o = parse_obj(&tube).unwrap();
        assert_eq!(o.vessel.as_ref().map(|v| v.volume_ul), Some(48_000.0));
        let t = tube.replace("volume_ul = 48000.0\n", "");
        let e = parse_obj(&t).unwrap_err();
        assert!(e.to_string().contains("volume_ul"), "{e}");
        assert_eq!(e.line(), Some(line_of(&t, "[vessel]")), "{e}");
        let t = tube.replace("inner_diameter_mm = 26.5", "inner_diameter_mm = 31.0");
        let e = parse_obj(&t).unwrap_err();
        assert_eq!(e.field(), Some("vessel.inner_diameter_mm"), "{e}");
        let t = tube.replace("liquid_ul = 0.0", "liquid_ul = 60000.0");
        assert_eq!(parse_obj(&t).unwrap_err().field(), Some("vessel.liquid_ul"));
        let t = tube.replace("closed_by = \"cap\"", "closed_by = \"lid\"");
        assert_eq!(parse_obj(&t).unwrap_err().field(), Some("vessel.closed_by"));
        let pip = shipped("pipette_single");
        assert!(parse_obj(&pip).unwrap().pipette.is_some());
        let t = pip.replace("ul_per_turn = 100.0\n", "");
        let e = parse_obj(&t).unwrap_err();
        assert!(e.to_string().contains("ul_per_turn"), "{e}");
        let t = pip.replace(
            "estimate = \"a 100-1000",
            "source = \"x\"\nestimate = \"a 100-1000",
        );
        assert_eq!(parse_obj(&t).unwrap_err().field(), Some("pipette.source"));
        let t = pip.replace("knob = \"knob\"", "knob = \"body\"");
        assert_eq!(parse_obj(&t).unwrap_err().field(), Some("pipette.knob"));
        let t = pip.replace("set_ul = 500.0", "set_ul = 5000.0");
        assert_eq!(parse_obj(&t).unwrap_err().field(), Some("pipette.set_ul"));
    }
}
