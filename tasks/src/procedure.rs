//! Procedure files (`config/procedures/*.toml`): one procedure per object category, written as
//! a sequence of Table II primitives with loops, contact measurements and derived parameters.
//!
//! Every number in a step is an expression (a number, or a formula over the procedure's
//! parameters, the measurements taken so far, derived values, `dir` and `pi`), parsed at load
//! by [`crate::formula`]. Loading checks everything that can be checked without a hand moving: the
//! primitive exists and moves the joints it may, every name an expression uses is a declared
//! parameter, a derived value or a measurement taken by an *earlier* step, and parameter kinds
//! are known. Errors name the file, line and field.
//!
//! `dir` is +1 when the procedure runs forward (e.g. open a cap) and -1 when it runs in reverse
//! (close it); a reversible procedure writes its targets in terms of `dir`.

use std::collections::{BTreeMap, BTreeSet};
use std::ops::Range;
use std::path::Path;

use crate::formula::Formula;
use serde::Deserialize;
use toml::Spanned;

use crate::config::{read, ConfigError, Source};
use crate::hand::HandSpec;
use crate::primitive::{Gripper, Primitive, Slot};

/// Names every expression may use without declaring them.
pub const BUILTINS: [&str; 2] = ["dir", "pi"];

/// What a parameter measures, so its value can be range-checked against the hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ParamKind {
    /// A jaw position (half the opening), within the jaw joints' travel.
    JawMm,
    /// A fingertip slide position, within the slide joints' travel.
    SlideMm,
    /// A separation (q3) position, within its travel.
    SeparationMm,
    /// An effort limit, 0..=torque limit.
    Effort,
    /// A speed, (0, max joint speed].
    Speed,
    /// Revolutions (any sign).
    Revs,
    /// A length that is not a joint target (a clearance, a stroke), >= 0.
    Mm,
    /// Seconds, >= 0.
    Seconds,
    /// A plain number.
    Number,
}

/// A formula that could not be evaluated (the message names the formula).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct EvalError(pub String);

/// A parameter value outside its kind's range (the message names the range).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ParamError(pub String);

/// Longest hold a `seconds` parameter may ask for.
pub const MAX_SECONDS: f64 = 3600.0;
/// Longest length an `mm` parameter may give (the hand is about 100 mm across).
pub const MAX_MM: f64 = 500.0;
/// Most revolutions a `revs` parameter may ask for, either way.
pub const MAX_REVS: f64 = 100.0;
/// Largest magnitude of a plain `number`.
pub const MAX_NUMBER: f64 = 1e6;

impl ParamKind {
    /// Checks a value against the hand; the message says what range was broken. Every kind is
    /// bounded, so nothing downstream (durations, loop counts) can overflow.
    pub fn check(self, v: f64, hand: &HandSpec) -> Result<(), ParamError> {
        let j = &hand.joints;
        let within = |lo: f64, hi: f64, what: &str| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(ParamError(format!(
                    "{v} is outside the {what} range [{lo}, {hi}]"
                )))
            }
        };
        match self {
            ParamKind::JawMm => within(j[0].min_mm, j[0].max_mm, "jaw travel"),
            ParamKind::SlideMm => within(j[1].min_mm, j[1].max_mm, "fingertip slide travel"),
            ParamKind::SeparationMm => within(j[3].min_mm, j[3].max_mm, "separation travel"),
            ParamKind::Effort => within(0.0, f64::from(hand.torque_limit), "effort (torque limit)"),
            ParamKind::Speed => {
                let max = j.iter().map(|j| j.max_speed_mm_s).fold(0.0, f64::max);
                if v > 0.0 && v <= max {
                    Ok(())
                } else {
                    Err(ParamError(format!(
                        "{v} is outside the speed range (0, {max}] mm/s"
                    )))
                }
            }
            ParamKind::Mm => within(0.0, MAX_MM, "length (mm)"),
            ParamKind::Seconds => within(0.0, MAX_SECONDS, "duration (s)"),
            ParamKind::Revs => within(-MAX_REVS, MAX_REVS, "revolutions"),
            ParamKind::Number => within(-MAX_NUMBER, MAX_NUMBER, "number"),
        }
    }
}

/// A compiled expression and where it was written.
#[derive(Debug, Clone)]
pub struct Expr {
    pub text: String,
    formula: Formula,
    /// Byte span in the file (for error messages at run time, too).
    pub span: Range<usize>,
}

/// The values an expression is evaluated against.
#[derive(Debug, Clone, Default)]
pub struct Scope {
    pub values: BTreeMap<String, f64>,
}

impl Scope {
    pub fn set(&mut self, name: &str, v: f64) {
        self.values.insert(name.to_string(), v);
    }
    pub fn get(&self, name: &str) -> Option<f64> {
        self.values.get(name).copied()
    }
}

impl Expr {
    fn compile(
        src: &Source,
        value: &Spanned<toml::Value>,
        field: &str,
    ) -> Result<Expr, ConfigError> {
        let span = value.span();
        let text = match value.get_ref() {
            toml::Value::Integer(i) => i.to_string(),
            toml::Value::Float(f) => format!("{f:?}"),
            toml::Value::String(s) => s.clone(),
            other => {
                return Err(src.error(
                    span,
                    field,
                    format!("expected a number or a formula, found {}", other.type_str()),
                ))
            }
        };
        let formula = Formula::parse(&text)
            .map_err(|e| src.error(span.clone(), field, format!("bad formula `{text}`: {e}")))?;
        Ok(Expr {
            text,
            formula,
            span,
        })
    }

    /// The names this expression reads.
    pub fn names(&self) -> BTreeSet<String> {
        self.formula.names()
    }

    /// Evaluates against `scope` (derived values must already be in it).
    pub fn eval(&self, scope: &Scope) -> Result<f64, EvalError> {
        self.formula
            .eval(&|n| scope.get(n))
            .map_err(|e| EvalError(format!("`{}`: {e}", self.text)))
    }
}

/// How a joint's move ends (the contact rule of the hand foundation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Until {
    /// Must reach the target; a stall is a fault.
    Goal,
    /// Must stop on contact; reaching the target means nothing was there.
    Contact,
    /// Ends at the target or at a stall, neither is a fault (e.g. turning a cap onto its seat).
    Stop,
}

/// One joint's part of a step.
#[derive(Debug, Clone)]
pub struct SlotMove {
    pub slot: Slot,
    pub to: Expr,
    pub speed: Expr,
    pub effort: Expr,
    pub until: Until,
    pub tolerance: Option<Expr>,
    /// Store the final position (mm) under this name.
    pub measure: Option<String>,
}

/// A step: one primitive, or a loop over steps.
#[derive(Debug, Clone)]
pub enum Step {
    Primitive {
        primitive: Primitive,
        gripper: Gripper,
        moves: Vec<SlotMove>,
        /// For static hold.
        seconds: Option<Expr>,
        /// Line in the procedure file, for reports.
        line: usize,
    },
    Repeat {
        count: Expr,
        body: Vec<Step>,
        line: usize,
    },
}

/// A loaded procedure.
#[derive(Debug, Clone)]
pub struct Procedure {
    pub name: String,
    pub file: std::path::PathBuf,
    pub description: String,
    pub reversible: bool,
    pub params: BTreeMap<String, ParamKind>,
    /// Derived values in the order written (each may use earlier ones).
    pub derive: Vec<(String, Expr)>,
    pub steps: Vec<Step>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProcedure {
    #[serde(deserialize_with = "crate::name::de")]
    name: String,
    description: String,
    #[serde(default)]
    reversible: bool,
    params: BTreeMap<String, Spanned<ParamKind>>,
    #[serde(default)]
    derive: toml::Table,
    step: Vec<Spanned<toml::Table>>,
}

const STEP_KEYS: [&str; 8] = [
    "primitive",
    "gripper",
    "speed",
    "effort",
    "until",
    "seconds",
    "repeat",
    "body",
];
const SLOT_KEYS: [&str; 6] = ["to", "speed", "effort", "until", "tolerance", "measure"];

struct Loader<'a> {
    src: Source<'a>,
    /// Names known so far while walking the steps in order.
    known: BTreeSet<String>,
    derived: BTreeMap<String, BTreeSet<String>>,
    measured: BTreeSet<String>,
}

impl Loader<'_> {
    /// The text region of a step: from its header to the next top-level `[[step]]` (toml gives
    /// an array-of-tables element the span of its header only).
    fn region(&self, within: &Range<usize>) -> Range<usize> {
        let text = self.src.text;
        let start = within.start.min(text.len());
        // The first char boundary after `start` (found by the fuzzer: a file starting with a
        // byte-order mark put `start + 1` inside a character).
        let from = (start + 1..=text.len())
            .find(|&i| text.is_char_boundary(i))
            .unwrap_or(text.len());
        let end = text[from..]
            .find("\n[[step]]")
            .map_or(text.len(), |i| from + i);
        start..end.max(within.end.min(text.len()))
    }

    /// Finds the byte span of `key = ...` (whose line holds `value`, if given) in a step.
    fn locate_value(&self, within: &Range<usize>, key: &str, value: Option<&str>) -> Range<usize> {
        // An empty key (`[[step.""]]`, found by the fuzzer) matches everywhere and would never
        // advance the search: it has no place of its own.
        if key.is_empty() {
            return within.clone();
        }
        let region = self.region(within);
        let text = &self.src.text[region.clone()];
        let mut off = 0;
        for line in text.split_inclusive('\n') {
            let mut search = 0;
            while let Some(i) = line[search..].find(key).map(|i| i + search) {
                let before = if i == 0 {
                    None
                } else {
                    line.as_bytes().get(i - 1).copied()
                };
                let after = line[i + key.len()..].trim_start();
                let boundary = matches!(before, None | Some(b' ' | b'{' | b',' | b'\t'));
                if boundary && after.starts_with('=') && value.is_none_or(|v| line.contains(v)) {
                    let start = region.start + off + i;
                    return start..start + key.len();
                }
                search = i + key.len();
            }
            off += line.len();
        }
        if value.is_some() {
            return self.locate_value(within, key, None);
        }
        within.clone()
    }

    fn locate(&self, within: &Range<usize>, key: &str) -> Range<usize> {
        self.locate_value(within, key, None)
    }

    fn expr(
        &self,
        within: &Range<usize>,
        value: &toml::Value,
        field: &str,
    ) -> Result<Expr, ConfigError> {
        let shown = match value {
            toml::Value::String(v) => v.clone(),
            other => other.to_string(),
        };
        let span = self.locate_value(
            within,
            field.rsplit('.').next().unwrap_or(field),
            Some(&shown),
        );
        let mut e = Expr::compile(&self.src, &Spanned::new(span.clone(), value.clone()), field)?;
        e.span = span;
        self.check_names(&e, field)?;
        Ok(e)
    }

    /// Every name must be a builtin, a parameter, a derived value whose own names are known,
    /// or a measurement already taken.
    fn check_names(&self, e: &Expr, field: &str) -> Result<(), ConfigError> {
        for n in e.names() {
            let ok = match self.derived.get(&n) {
                Some(deps) => deps.iter().find(|d| !self.known.contains(*d)).map(|d| {
                    format!(
                        "derived value `{n}` needs `{d}`, which is not measured before this step"
                    )
                }),
                None if self.known.contains(&n) => None,
                None if self.measured_later(&n) => {
                    Some(format!("`{n}` is used before the step that measures it"))
                }
                None => Some(format!(
                    "unknown name `{n}`: not a parameter, measurement, derived value or builtin"
                )),
            };
            if let Some(msg) = ok {
                return Err(self.src.error(e.span.clone(), field, msg));
            }
        }
        Ok(())
    }

    fn measured_later(&self, n: &str) -> bool {
        self.measured.contains(n)
    }

    fn steps(
        &mut self,
        raw: &[Spanned<toml::Table>],
        defaults: &Defaults,
    ) -> Result<Vec<Step>, ConfigError> {
        let mut out = vec![];
        for t in raw {
            out.push(self.step(t, defaults)?);
        }
        Ok(out)
    }

    fn step(&mut self, t: &Spanned<toml::Table>, parent: &Defaults) -> Result<Step, ConfigError> {
        let span = t.span();
        let table = t.get_ref();
        let (line, _) = self.src.line_col(span.start);
        let err =
            |this: &Self, key: &str, msg: String| this.src.error(this.locate(&span, key), key, msg);
        for k in table.keys() {
            if !STEP_KEYS.contains(&k.as_str()) && Slot::from_key(k).is_none() {
                let shown = if k.is_empty() { "\"\"" } else { k.as_str() };
                return Err(err(
                    self,
                    k,
                    format!("unknown key `{shown}` in a step (a step takes {STEP_KEYS:?} and joint slots)"),
                ));
            }
        }
        let mut d = parent.clone();
        for key in ["speed", "effort"] {
            if let Some(v) = table.get(key) {
                let e = self.expr(&span, v, key)?;
                if key == "speed" {
                    d.speed = Some(e)
                } else {
                    d.effort = Some(e)
                }
            }
        }
        if let Some(v) = table.get("until") {
            d.until = parse_until(v).ok_or_else(|| {
                err(
                    self,
                    "until",
                    format!("`until` must be goal, contact or stop, not {v}"),
                )
            })?;
        }
        if let Some(count) = table.get("repeat") {
            let count = self.expr(&span, count, "repeat")?;
            let body = match table.get("body") {
                Some(toml::Value::Array(a)) => a,
                _ => {
                    return Err(err(
                        self,
                        "repeat",
                        "a `repeat` step needs a `body` list of steps ([[step.body]])".into(),
                    ))
                }
            };
            let mut steps = vec![];
            for b in body {
                let toml::Value::Table(bt) = b else {
                    return Err(err(self, "body", "`body` entries must be steps".into()));
                };
                // Nested tables lose their spans; locate by the parent step's span.
                let st = Spanned::new(span.clone(), bt.clone());
                steps.push(self.step(&st, &d)?);
            }
            return Ok(Step::Repeat {
                count,
                body: steps,
                line,
            });
        }
        let pname = match table.get("primitive") {
            Some(toml::Value::String(s)) => s.clone(),
            _ => {
                return Err(err(
                    self,
                    "primitive",
                    "a step needs `primitive` (a Table II name) or `repeat`".into(),
                ))
            }
        };
        let primitive = Primitive::from_key(&pname).ok_or_else(|| {
            let span = self.locate_value(&span, "primitive", Some(&pname));
            self.src.error(
                span,
                "primitive",
                format!(
                    "unknown primitive `{pname}`; known: {}",
                    Primitive::ALL.map(|p| p.key()).join(", ")
                ),
            )
        })?;
        let err = |this: &Self, key: &str, msg: String| {
            let v = if key == "primitive" {
                Some(pname.as_str())
            } else {
                None
            };
            this.src.error(this.locate_value(&span, key, v), key, msg)
        };
        let gripper = match table.get("gripper") {
            None => Gripper::Base,
            Some(toml::Value::String(s)) if s == "base" => Gripper::Base,
            Some(toml::Value::String(s)) if s == "aux" => Gripper::Aux,
            Some(v) => {
                return Err(err(
                    self,
                    "gripper",
                    format!("`gripper` must be base or aux, not {v}"),
                ))
            }
        };
        let mut used = BTreeSet::new();
        let mut moves = vec![];
        let mut new_measures = vec![];
        for (k, v) in table {
            let Some(slot) = Slot::from_key(k) else {
                continue;
            };
            used.insert(slot);
            let m = self.slot_move(&span, slot, v, &d)?;
            if let Some(n) = &m.measure {
                new_measures.push(n.clone());
            }
            moves.push(m);
        }
        primitive
            .check_slots(&used)
            .map_err(|m| err(self, "primitive", m.to_string()))?;
        let seconds = match table.get("seconds") {
            Some(v) if primitive == Primitive::StaticHold => Some(self.expr(&span, v, "seconds")?),
            Some(_) => {
                return Err(err(
                    self,
                    "seconds",
                    "only static_hold takes `seconds`".into(),
                ))
            }
            None if primitive == Primitive::StaticHold => {
                return Err(err(self, "primitive", "static_hold needs `seconds`".into()))
            }
            None => None,
        };
        for n in new_measures {
            self.known.insert(n);
        }
        Ok(Step::Primitive {
            primitive,
            gripper,
            moves,
            seconds,
            line,
        })
    }

    fn slot_move(
        &self,
        span: &Range<usize>,
        slot: Slot,
        v: &toml::Value,
        d: &Defaults,
    ) -> Result<SlotMove, ConfigError> {
        let key = slot.key();
        let table = match v {
            toml::Value::Table(t) => t.clone(),
            other => {
                let mut t = toml::Table::new();
                t.insert("to".into(), other.clone());
                t
            }
        };
        for k in table.keys() {
            if !SLOT_KEYS.contains(&k.as_str()) {
                return Err(self.src.error(
                    self.locate(span, k),
                    &format!("{key}.{k}"),
                    format!("unknown key `{k}`; a joint takes {SLOT_KEYS:?}"),
                ));
            }
        }
        let field = |k: &str| format!("{key}.{k}");
        let to = match table.get("to") {
            Some(v) => self.expr(span, v, &field("to"))?,
            None => {
                return Err(self.src.error(
                    self.locate(span, key),
                    key,
                    format!("`{key}` needs a target `to`"),
                ))
            }
        };
        let pick = |k: &str, dflt: &Option<Expr>| -> Result<Expr, ConfigError> {
            match table.get(k) {
                Some(v) => self.expr(span, v, &field(k)),
                None => dflt.clone().ok_or_else(|| {
                    self.src.error(
                        self.locate(span, key),
                        &field(k),
                        format!("`{key}` has no `{k}` and the step gives none"),
                    )
                }),
            }
        };
        let speed = pick("speed", &d.speed)?;
        let effort = pick("effort", &d.effort)?;
        let until = match table.get("until") {
            Some(v) => parse_until(v).ok_or_else(|| {
                self.src.error(
                    self.locate(span, "until"),
                    &field("until"),
                    format!("must be goal, contact or stop, not {v}"),
                )
            })?,
            None => d.until,
        };
        let tolerance = table
            .get("tolerance")
            .map(|v| self.expr(span, v, &field("tolerance")))
            .transpose()?;
        let measure = match table.get("measure") {
            Some(toml::Value::String(s)) => Some(s.clone()),
            Some(v) => {
                return Err(self.src.error(
                    self.locate(span, "measure"),
                    &field("measure"),
                    format!("`measure` takes a name, not {v}"),
                ))
            }
            None => None,
        };
        Ok(SlotMove {
            slot,
            to,
            speed,
            effort,
            until,
            tolerance,
            measure,
        })
    }
}

#[derive(Clone)]
struct Defaults {
    speed: Option<Expr>,
    effort: Option<Expr>,
    until: Until,
}

fn parse_until(v: &toml::Value) -> Option<Until> {
    match v.as_str()? {
        "goal" => Some(Until::Goal),
        "contact" => Some(Until::Contact),
        "stop" => Some(Until::Stop),
        _ => None,
    }
}

/// Every measurement name a list of steps takes, anywhere.
fn measures_in(raw: &[Spanned<toml::Table>]) -> BTreeSet<String> {
    fn walk(t: &toml::Table, out: &mut BTreeSet<String>) {
        for (k, v) in t {
            match v {
                toml::Value::Table(st) if Slot::from_key(k).is_some() => {
                    if let Some(toml::Value::String(m)) = st.get("measure") {
                        out.insert(m.clone());
                    }
                }
                toml::Value::Array(a) if k == "body" => {
                    for b in a.iter().filter_map(|b| b.as_table()) {
                        walk(b, out);
                    }
                }
                _ => {}
            }
        }
    }
    let mut out = BTreeSet::new();
    for t in raw {
        walk(t.get_ref(), &mut out);
    }
    out
}

impl Procedure {
    pub fn load(file: impl AsRef<Path>) -> Result<Procedure, ConfigError> {
        let file = file.as_ref();
        Self::parse(&read(file)?, file)
    }

    pub fn parse(text: &str, file: &Path) -> Result<Procedure, ConfigError> {
        let src = Source { file, text };
        let raw: RawProcedure = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let params: BTreeMap<String, ParamKind> = raw
            .params
            .iter()
            .map(|(k, v)| (k.clone(), *v.get_ref()))
            .collect();
        let mut known: BTreeSet<String> = params.keys().cloned().collect();
        known.extend(BUILTINS.iter().map(|s| s.to_string()));
        let mut loader = Loader {
            src,
            known,
            derived: BTreeMap::new(),
            measured: measures_in(&raw.step),
        };
        for n in params.keys() {
            if BUILTINS.contains(&n.as_str()) {
                let span = loader.locate(&(0..text.len()), n);
                return Err(loader
                    .src
                    .error(span, n, format!("`{n}` is a builtin name")));
            }
        }
        let whole = 0..text.len();
        let mut derive = vec![];
        for (name, v) in &raw.derive {
            let span = loader.locate(&whole, name);
            let e = Expr::compile(&loader.src, &Spanned::new(span.clone(), v.clone()), name)?;
            // A derived value may use parameters, builtins, measurements and earlier derived values.
            let mut deps = BTreeSet::new();
            for n in e.names() {
                if let Some(d) = loader.derived.get(&n) {
                    deps.extend(d.iter().cloned());
                } else if loader.known.contains(&n) || loader.measured.contains(&n) {
                    deps.insert(n);
                } else {
                    return Err(loader.src.error(span, name, format!(
                        "unknown name `{n}`: not a parameter, measurement, earlier derived value or builtin"
                    )));
                }
            }
            loader.derived.insert(name.clone(), deps);
            derive.push((name.clone(), e));
        }
        let defaults = Defaults {
            speed: None,
            effort: None,
            until: Until::Goal,
        };
        let steps = loader.steps(&raw.step, &defaults)?;
        Ok(Procedure {
            name: raw.name,
            file: file.to_path_buf(),
            description: raw.description,
            reversible: raw.reversible,
            params,
            derive,
            steps,
        })
    }

    /// Fills `scope` with the derived values that can be computed from what it holds now.
    pub fn derive_into(&self, scope: &mut Scope) {
        for (name, e) in &self.derive {
            if let Ok(v) = e.eval(scope) {
                scope.set(name, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> String {
        std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../config/procedures/{name}.toml")),
        )
        .unwrap()
    }

    fn parse(text: &str) -> Result<Procedure, ConfigError> {
        Procedure::parse(text, Path::new("procedures/x.toml"))
    }

    fn line_of(text: &str, needle: &str) -> usize {
        text[..text.find(needle).expect(needle)]
            .matches('\n')
            .count()
            + 1
    }

    #[test]
    fn shipped_procedures_load_with_their_loops_and_derivations() {
        for n in [
            "cap",
            "pump",
            "pipette",
            "two_handle",
            "screwdriver",
            "trigger",
            "reorient",
        ] {
            let p = parse(&shipped(n)).unwrap_or_else(|e| panic!("{n}: {e}"));
            assert_eq!(p.name, n);
        }
        let cap = parse(&shipped("cap")).unwrap();
        assert!(cap.reversible);
        assert!(cap.steps.iter().any(|s| matches!(s, Step::Repeat { .. })));
        let names: Vec<&str> = cap.derive.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["strokes", "stroke_mm"]);
    }

    #[test]
    fn strokes_follow_the_facts_file_formula() {
        let cap = parse(&shipped("cap")).unwrap();
        let mut s = Scope::default();
        s.set("pi", std::f64::consts::PI);
        s.set("span_mm", 40.0);
        // 50 mL tube: r = 17 mm, 0.65 rev -> ceil(max(0.65*2pi*17/40, 1.3)) = ceil(1.736) = 2
        s.set("revs", 0.65);
        s.set("cap_radius", 17.0);
        cap.derive_into(&mut s);
        assert_eq!(s.get("strokes"), Some(2.0));
        let d = s.get("stroke_mm").unwrap();
        assert!((d - 0.65 * std::f64::consts::TAU * 17.0 / 2.0).abs() < 1e-9);
        // small radius: the 2-strokes-per-rev floor wins: 2.5 rev, r = 5 -> max(1.96, 5) = 5
        s.set("revs", 2.5);
        s.set("cap_radius", 5.0);
        cap.derive_into(&mut s);
        assert_eq!(s.get("strokes"), Some(5.0));
        // 0 rev (a pull-off lid): at least one stroke, of zero length
        s.set("revs", 0.0);
        cap.derive_into(&mut s);
        assert_eq!(s.get("strokes"), Some(1.0));
        assert_eq!(s.get("stroke_mm"), Some(0.0));
    }

    #[test]
    fn unknown_primitive_is_named_with_its_line() {
        let t = shipped("pump").replace("primitive = \"dual_grasp\"", "primitive = \"dual_grab\"");
        let e = parse(&t).unwrap_err();
        assert_eq!(e.field(), Some("primitive"), "{e}");
        assert_eq!(e.line(), Some(line_of(&t, "dual_grab")), "{e}");
    }

    #[test]
    fn a_primitive_that_moves_the_wrong_joints_is_refused() {
        let t = shipped("pump").replace(
            "primitive = \"vertical_open_close\"\nseparation = \"separation_mm\"",
            "primitive = \"vertical_open_close\"\njaw = \"separation_mm\"",
        );
        let e = parse(&t).unwrap_err();
        assert!(e.to_string().contains("vertical_open_close"), "{e}");
    }

    #[test]
    fn unknown_names_and_measurements_used_too_early_are_refused() {
        let t = shipped("pump").replace(
            "\"separation_mm + dir * stroke_mm\"",
            "\"separation_mm + dir * strok_mm\"",
        );
        let e = parse(&t).unwrap_err();
        assert!(e.to_string().contains("unknown name `strok_mm`"), "{e}");
        assert_eq!(e.field(), Some("separation.to"), "{e}");
        assert_eq!(e.line(), Some(line_of(&t, "strok_mm")), "{e}");
        // part_radius is measured by the dual grasp; using it in the first step is too early.
        let t = shipped("pump").replacen(
            "separation = \"separation_mm\"",
            "separation = \"part_radius\"",
            1,
        );
        let e = parse(&t).unwrap_err();
        assert!(
            e.to_string().contains("before the step that measures it"),
            "{e}"
        );
    }

    #[test]
    fn a_bad_formula_is_refused() {
        let t = shipped("pump").replacen(
            "separation = \"separation_mm\"",
            "separation = \"(separation_mm\"",
            1,
        );
        let e = parse(&t).unwrap_err();
        assert!(e.to_string().contains("bad formula"), "{e}");
    }
}
