//! Mechanism figures: the numbers about a real object that decide whether its task is done.
//!
//! A success criterion in an object file does not carry a bare threshold: it names a figure
//! (`at_least = "actuation_mm"`), and the figure says where its value comes from (a `source`,
//! or an `estimate` with the reasoning) and the range a real unit may have. A figure is either
//! one of the part's mechanism fields (`engaged_turns`, `release_mm`, `stop_min_mm`: its value
//! is the mechanism's) or a mark on the mechanism (`value = 5.5`: a trigger's actuation point, a
//! syringe's fill mark). So a threshold states an object's state ("trigger past its switch
//! point"), never a fraction of what the procedure commands.

use serde::{Deserialize, Serialize};

use crate::part::{Mechanism, Part};

/// A figure about one part of an object, as an object file's `[[figures]]` entry. Criteria
/// on that part name it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Figure {
    pub part: String,
    pub name: String,
    /// A mark's value; absent when the figure is the part's mechanism field of this name.
    #[serde(default)]
    pub value: Option<f64>,
    /// The range a real unit's figure lies in (what a user measuring their own may find).
    pub range: [f64; 2],
    /// For a criterion `at = name`: the state holds within value ± tolerance.
    #[serde(default)]
    pub tolerance: Option<f64>,
    /// Where the figure comes from (a standard, a datasheet, a measurement).
    #[serde(default)]
    pub source: Option<String>,
    /// Or: an estimate, with how it was made.
    #[serde(default)]
    pub estimate: Option<String>,
}

/// Why a figure entry is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FigureError {
    #[error("figure `{0}`: no part named `{1}`")]
    NoPart(String, String),
    #[error("figure `{0}` needs a `source` or an `estimate` (exactly one)")]
    NoSource(String),
    #[error("figure `{0}` is the mechanism's own field; it cannot also set a `value`")]
    ValueTwice(String),
    #[error(
        "figure `{0}` is not a field of `{1}`'s mechanism ({2}), so it needs a `value` (a mark)"
    )]
    NoValue(String, String, String),
    #[error("figure `{name}`: {value} lies outside its range [{lo}, {hi}]")]
    OutsideRange {
        name: String,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error("figure `{0}`: tolerance must be a positive number")]
    BadTolerance(String),
    #[error("figure `{0}` is given twice for one part")]
    Twice(String),
}

impl Mechanism {
    /// The mechanism's fields a figure may name, with their values.
    pub fn fields(&self) -> Vec<(&'static str, f64)> {
        match *self {
            Mechanism::Thread {
                pitch_mm,
                engaged_turns,
                breakaway_nm,
                press_n,
                ..
            } => vec![
                ("pitch_mm", pitch_mm),
                ("engaged_turns", engaged_turns),
                ("breakaway_nm", breakaway_nm),
                ("press_n", press_n),
            ],
            Mechanism::Rotary {
                torque_nm,
                depth_per_rev_mm,
                seat_mm,
                ..
            } => {
                let mut v = vec![
                    ("torque_nm", torque_nm),
                    ("depth_per_rev_mm", depth_per_rev_mm),
                ];
                if let Some(s) = seat_mm {
                    v.push(("seat_mm", s));
                }
                v
            }
            Mechanism::Linear {
                range_mm,
                hold_n,
                release_mm,
                ..
            } => {
                let mut v = vec![
                    ("stop_min_mm", range_mm[0]),
                    ("stop_max_mm", range_mm[1]),
                    ("hold_n", hold_n),
                ];
                if let Some(r) = release_mm {
                    v.push(("release_mm", r));
                }
                v
            }
            Mechanism::Squeeze {
                travel_mm,
                preload_n,
                ..
            } => vec![("travel_mm", travel_mm), ("preload_n", preload_n)],
        }
    }

    /// The figure that decides whether the part is off its mechanism (`detached`).
    pub fn detach_figure(&self) -> Option<&'static str> {
        match self {
            Mechanism::Thread { .. } => Some("engaged_turns"),
            Mechanism::Linear {
                release_mm: Some(_),
                ..
            } => Some("release_mm"),
            _ => None,
        }
    }
}

impl Figure {
    /// Checks the entry against the object's parts and fills a mechanism field's value.
    pub fn resolve(mut self, parts: &[Part]) -> Result<Figure, FigureError> {
        let part = parts
            .iter()
            .find(|p| p.name == self.part)
            .ok_or_else(|| FigureError::NoPart(self.name.clone(), self.part.clone()))?;
        let named = |s: &Option<String>| s.as_ref().is_some_and(|s| !s.trim().is_empty());
        if named(&self.source) == named(&self.estimate) {
            return Err(FigureError::NoSource(self.name.clone()));
        }
        let fields = part.mechanism.as_ref().map_or(vec![], Mechanism::fields);
        match (fields.iter().find(|(n, _)| *n == self.name), self.value) {
            (Some(_), Some(_)) => return Err(FigureError::ValueTwice(self.name.clone())),
            (Some((_, v)), None) => self.value = Some(*v),
            (None, None) => {
                let names: Vec<&str> = fields.iter().map(|(n, _)| *n).collect();
                return Err(FigureError::NoValue(
                    self.name.clone(),
                    self.part.clone(),
                    names.join(", "),
                ));
            }
            (None, Some(_)) => {}
        }
        let value = self.value.unwrap_or(f64::NAN);
        let [lo, hi] = self.range;
        if !(value.is_finite() && lo <= value && value <= hi) {
            return Err(FigureError::OutsideRange {
                name: self.name.clone(),
                value,
                lo,
                hi,
            });
        }
        if self.tolerance.is_some_and(|t| !(t.is_finite() && t > 0.0)) {
            return Err(FigureError::BadTolerance(self.name.clone()));
        }
        Ok(self)
    }

    /// The figure's value (filled by [`Figure::resolve`]).
    pub fn value(&self) -> f64 {
        self.value.unwrap_or(f64::NAN)
    }
}

/// Checks figure entries: each resolves, and no part has a name twice.
pub fn resolve_all(raw: Vec<Figure>, parts: &[Part]) -> Result<Vec<Figure>, (usize, FigureError)> {
    let mut out: Vec<Figure> = Vec::with_capacity(raw.len());
    for (i, f) in raw.into_iter().enumerate() {
        if out.iter().any(|g| g.name == f.name && g.part == f.part) {
            return Err((i, FigureError::Twice(f.name)));
        }
        out.push(f.resolve(parts).map_err(|e| (i, e))?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use std::path::{Path, PathBuf};

    use crate::config::HandConfig;
    use crate::object::{Library, ObjectSpec, Quantity};
    use crate::ConfigError;

    fn root() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
    }

    fn lib() -> Library {
        let hand = HandConfig::load(root().join("hands/left.toml"))
            .unwrap()
            .spec;
        Library::load(&root(), &hand).unwrap()
    }

    fn parse_edited(
        name: &str,
        edit: impl Fn(String) -> String,
    ) -> Result<ObjectSpec, ConfigError> {
        let hand = HandConfig::load(root().join("hands/left.toml"))
            .unwrap()
            .spec;
        let text = std::fs::read_to_string(root().join(format!("objects/{name}.toml"))).unwrap();
        let edited = edit(text.clone());
        assert_ne!(edited, text, "the edit changed nothing");
        ObjectSpec::parse(
            &edited,
            Path::new("objects/x.toml"),
            &lib().procedures,
            &hand,
        )
    }

    /// The round fractions a threshold copied from a command tends to be (0.9 x the stroke).
    const FRACTIONS: [f64; 10] = [0.5, 0.6, 2.0 / 3.0, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0];

    /// Whether a threshold is a length or a count of turns.
    #[derive(Clone, Copy, PartialEq, Debug)]
    enum Unit {
        Mm,
        Turns,
    }

    /// What each object's procedure commands, by unit: its stroke, press, close and lift
    /// lengths, its turns and, for a screw, the depth its turns drive.
    fn commands(o: &ObjectSpec, lib: &Library) -> Vec<(String, f64, Unit)> {
        use crate::procedure::ParamKind;
        let kinds = &lib.procedures[&o.procedure].params;
        let mut v: Vec<(String, f64, Unit)> = o
            .params
            .iter()
            .filter_map(|(k, v)| match kinds.get(k) {
                Some(ParamKind::Mm) => Some((k.clone(), *v, Unit::Mm)),
                Some(ParamKind::Revs) => Some((k.clone(), *v, Unit::Turns)),
                _ => None,
            })
            .collect();
        for p in &o.parts {
            if let Some(crate::object::Mechanism::Rotary {
                depth_per_rev_mm, ..
            }) = p.mechanism
            {
                if let Some(revs) = o.params.get("revs") {
                    let name = format!("revs x {depth_per_rev_mm} mm/rev");
                    v.push((name, revs * depth_per_rev_mm, Unit::Mm));
                }
            }
        }
        v
    }

    /// The numbers that decide each object's verdict: every criterion's bounds (a `detached`
    /// criterion's is the figure that frees the part).
    fn thresholds(o: &ObjectSpec) -> Vec<(String, f64, Unit)> {
        let mut v = vec![];
        for c in &o.success {
            if c.quantity == Quantity::Detached {
                let mech = o
                    .parts
                    .iter()
                    .find(|p| p.name == c.part)
                    .and_then(|p| p.mechanism.as_ref());
                let name = mech.and_then(|m| m.detach_figure()).unwrap_or("?");
                let f = o
                    .figures
                    .iter()
                    .find(|f| f.part == c.part && f.name == name);
                let unit = if name == "engaged_turns" {
                    Unit::Turns
                } else {
                    Unit::Mm
                };
                v.push((
                    format!("{}.{name}", c.part),
                    f.map_or(f64::NAN, |f| f.value()),
                    unit,
                ));
                continue;
            }
            let unit = if c.quantity == Quantity::Turns {
                Unit::Turns
            } else {
                Unit::Mm
            };
            let (lo, hi) = c.bounds(&o.figures).unwrap();
            for b in lo.into_iter().chain(hi) {
                v.push((format!("{} {}", c.part, c.quantity), b, unit));
            }
        }
        v
    }

    /// Thresholds that are a round fraction of a command in the same unit.
    fn mirrors(o: &ObjectSpec, lib: &Library) -> Vec<String> {
        let mut found = vec![];
        for (t, tv, tu) in thresholds(o) {
            for (p, pv, pu) in commands(o, lib) {
                if tu != pu || tv == 0.0 || pv == 0.0 {
                    continue;
                }
                let r = (tv / pv).abs();
                if let Some(f) = FRACTIONS.iter().find(|f| (r / **f - 1.0).abs() < 5e-3) {
                    found.push(format!("{}: {t} = {tv} is {f:.3} x {p} = {pv}", o.name));
                }
            }
        }
        found
    }

    #[test]
    fn no_threshold_is_a_round_fraction_of_a_command() {
        let lib = lib();
        let found: Vec<String> = lib.objects.iter().flat_map(|o| mirrors(o, &lib)).collect();
        assert!(
            found.is_empty(),
            "thresholds that mirror commands:\n{}",
            found.join("\n")
        );
    }

    #[test]
    fn every_object_threshold_names_a_sourced_figure_with_a_range() {
        for o in &lib().objects {
            for c in &o.success {
                assert!(
                    c.min.is_none() || c.quantity == Quantity::Detached,
                    "{}: bare min",
                    o.name
                );
                assert!(c.max.is_none(), "{}: bare max", o.name);
            }
            for f in &o.figures {
                assert!(
                    f.source.is_some() != f.estimate.is_some(),
                    "{} {}",
                    o.name,
                    f.name
                );
                assert!(
                    f.range[0] <= f.value() && f.value() <= f.range[1],
                    "{} {}",
                    o.name,
                    f.name
                );
            }
            assert!(
                !thresholds(o).iter().any(|(_, v, _)| v.is_nan()),
                "{}",
                o.name
            );
        }
    }

    #[test]
    fn the_test_above_catches_a_mirrored_threshold() {
        // The syringe as it was: drawn 18 mm, 0.9 x its 20 mm stroke.
        let lib = lib();
        let mut o = lib
            .objects
            .iter()
            .find(|o| o.name == "syringe_20ml")
            .unwrap()
            .clone();
        assert!(mirrors(&o, &lib).is_empty());
        o.params.insert("stroke_mm".into(), 20.0);
        o.figures[0].value = Some(19.0);
        o.figures[0].tolerance = Some(1.0);
        let hits = mirrors(&o, &lib);
        assert!(
            hits.iter().any(|h| h.contains("18 is 0.900 x stroke_mm")),
            "{hits:?}"
        );
    }

    #[test]
    fn bad_figures_and_bare_thresholds_are_refused_with_line_and_field() {
        let e = parse_edited("drill", |t| {
            t.replace("at_least = \"actuation_mm\"", "min = 9.0")
        })
        .unwrap_err();
        assert!(e.to_string().contains("bare number"), "{e}");
        assert_eq!(e.field(), Some("success"));
        let e = parse_edited("drill", |t| {
            t.replace("at_least = \"actuation_mm\"", "at_least = \"click\"")
        })
        .unwrap_err();
        assert!(e.to_string().contains("no figure `click`"), "{e}");
        let e = parse_edited("drill", |t| t.replace("value = 8.5", "value = 12.0")).unwrap_err();
        assert!(e.to_string().contains("outside its range"), "{e}");
        assert_eq!(e.field(), Some("figures"));
        let e = parse_edited("drill", |t| {
            t.replacen("estimate = ", "source = \"x\"\nestimate = ", 1)
        })
        .unwrap_err();
        assert!(e.to_string().contains("exactly one"), "{e}");
        let e = parse_edited("dropper_bottle", |t| {
            t.replace("name = \"engaged_turns\"", "name = \"pitch\"")
        })
        .unwrap_err();
        assert!(e.to_string().contains("needs a `value`"), "{e}");
        let e = parse_edited("dropper_bottle", |t| {
            t.replace("name = \"engaged_turns\"", "name = \"pitch_mm\"")
                .replace("range = [0.9, 1.2]", "range = [2.0, 4.0]")
        })
        .unwrap_err();
        assert!(
            e.to_string().contains("decided by its `engaged_turns`"),
            "{e}"
        );
        let e = parse_edited("syringe_20ml", |t| t.replace("tolerance = 0.5\n", "")).unwrap_err();
        assert!(e.to_string().contains("no tolerance"), "{e}");
    }
}
