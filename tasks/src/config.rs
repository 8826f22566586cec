//! Hand configuration files (`config/hands/*.toml`) and calibration files.
//!
//! Parsing is strict: unknown keys, missing fields, wrong types and semantic faults (a duplicate
//! servo ID, a min above a max, a value out of its register range) all fail with a
//! [`ConfigError`] that names the file, the line and the field. Nothing here opens a port: a
//! caller that gets an error has not touched the hardware yet.
//!
//! The calibration (the raw servo count at each joint's zero) lives in a file of its own, next to
//! the hand file. Only a hardware backend may write it; see [`Calibration::save`].

use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use toml::Spanned;

use crate::hand::{
    BusSpec, ControlSpec, FingertipSpec, HandSpec, HomeEnd, HomingSpec, JointRole, JointSpec,
    JOINT_COUNT,
};

/// A configuration file could not be used. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Io {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}:{line}:{column}: field `{field}`: {message}")]
    Invalid {
        file: PathBuf,
        line: usize,
        column: usize,
        field: String,
        message: String,
    },
    #[error("{file}: refusing to write calibration from a {backend} backend: only real hardware may calibrate")]
    CalibrationWriteRefused { file: PathBuf, backend: String },
}

impl ConfigError {
    /// The field an `Invalid` error names (for tests and tools).
    pub fn field(&self) -> Option<&str> {
        match self {
            ConfigError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
    /// The 1-based line an `Invalid` error names.
    pub fn line(&self) -> Option<usize> {
        match self {
            ConfigError::Invalid { line, .. } => Some(*line),
            _ => None,
        }
    }
}

/// Locates byte offsets of a source text as 1-based line and column, and builds the errors that
/// name them. Shared by every config format of the workspace.
pub struct Source<'a> {
    pub file: &'a Path,
    pub text: &'a str,
}

impl Source<'_> {
    pub fn line_col(&self, offset: usize) -> (usize, usize) {
        let offset = offset.min(self.text.len());
        let before = &self.text[..offset];
        let line = before.matches('\n').count() + 1;
        let column = before.rfind('\n').map_or(offset, |nl| offset - nl - 1) + 1;
        (line, column)
    }

    pub fn error(
        &self,
        span: Range<usize>,
        field: &str,
        message: impl Into<String>,
    ) -> ConfigError {
        let (line, column) = self.line_col(span.start);
        ConfigError::Invalid {
            file: self.file.to_path_buf(),
            line,
            column,
            field: field.to_string(),
            message: message.into(),
        }
    }

    /// Turns a toml/serde error into one naming line and field. The field is the first
    /// back-quoted name in serde's message (unknown/missing field), else the key on that line.
    pub fn toml_error(&self, err: &toml::de::Error) -> ConfigError {
        let span = err.span().unwrap_or(0..0);
        let message = err.message().trim().to_string();
        // Only "missing field `x`" and "unknown field `x`" quote the field; other messages quote
        // a value (`-5`, a variant) or a token: then the key is the one on the error's line.
        let quoted = if message.starts_with("missing field") || message.starts_with("unknown field")
        {
            backquoted(&message)
        } else {
            None
        };
        let field = quoted
            .or_else(|| self.key_at(span.start))
            .unwrap_or_else(|| "(document)".to_string());
        self.error(span, &field, message)
    }

    fn key_at(&self, offset: usize) -> Option<String> {
        let offset = offset.min(self.text.len());
        let start = self.text[..offset].rfind('\n').map_or(0, |i| i + 1);
        let line = self.text[start..].lines().next()?;
        let (key, _) = line.split_once('=')?;
        let key = key.trim().trim_matches('"');
        (!key.is_empty()).then(|| key.to_string())
    }
}

fn backquoted(message: &str) -> Option<String> {
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(message[start..start + len].to_string())
}

pub fn read(file: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(file).map_err(|source| ConfigError::Io {
        file: file.to_path_buf(),
        source,
    })
}

// ---------------------------------------------------------------------------------------------
// Hand file
// ---------------------------------------------------------------------------------------------

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHand {
    #[serde(deserialize_with = "crate::name::de")]
    name: String,
    first_id: Spanned<u32>,
    torque_limit: Spanned<u32>,
    calibration: String,
    transmission: RawTransmission,
    servo: RawServo,
    bus: RawBus,
    control: RawControl,
    homing: RawHoming,
    fingertip: FingertipSpec,
    joints: Vec<Spanned<RawJoint>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTransmission {
    pitch_diameter_mm: Spanned<f64>,
    counts_per_rev: Spanned<u32>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawServo {
    model: String,
    stall_torque_nm: Spanned<f64>,
    no_load_rpm: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBus {
    port: String,
    baud: Spanned<u32>,
    timeout_ms: Spanned<u64>,
    retries: u32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawControl {
    rate_hz: Spanned<f64>,
    contact_speed_mm_s: f64,
    contact_ticks: Spanned<u32>,
    goal_tolerance_mm: f64,
    contact_min_distance_mm: f64,
    free_move_grace_s: f64,
    bite_mm: f64,
    dead_bus_s: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHoming {
    seek_speed_mm_s: f64,
    locate_speed_mm_s: f64,
    backoff_mm: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawJoint {
    index: Spanned<u32>,
    #[serde(deserialize_with = "crate::name::de")]
    name: String,
    role: Spanned<JointRole>,
    travel_mm: Spanned<f64>,
    min_mm: Spanned<f64>,
    max_mm: Spanned<f64>,
    max_speed_mm_s: Spanned<f64>,
    direction: Spanned<i32>,
    effort_floor: Spanned<u32>,
    home: HomeEnd,
    /// Goal tolerance of this joint; defaults to `control.goal_tolerance_mm`.
    #[serde(default)]
    tolerance_mm: Option<Spanned<f64>>,
}

/// Baud rates the HLS servos support, by their baud-register index (facts file).
pub const BAUD_TABLE: [u32; 8] = [
    1_000_000, 500_000, 250_000, 128_000, 115_200, 76_800, 57_600, 38_400,
];

/// A loaded, validated hand file.
#[derive(Debug, Clone)]
pub struct HandConfig {
    /// The file it came from.
    pub file: PathBuf,
    /// The calibration file it names, resolved against the hand file's folder.
    pub calibration_file: PathBuf,
    pub spec: HandSpec,
}

impl HandConfig {
    /// Every hand config under `<config_dir>/hands` (calibration files aside), by hand name.
    pub fn load_all(
        config_dir: &Path,
    ) -> Result<std::collections::BTreeMap<String, HandConfig>, ConfigError> {
        let dir = config_dir.join("hands");
        let io = |source| ConfigError::Io {
            file: dir.clone(),
            source,
        };
        let mut hands = std::collections::BTreeMap::new();
        for e in std::fs::read_dir(&dir).map_err(io)? {
            let p = e.map_err(io)?.path();
            let is_hand = p.extension().is_some_and(|x| x == "toml")
                && !p.to_string_lossy().ends_with(".calibration.toml");
            if is_hand {
                let c = HandConfig::load(&p)?;
                hands.insert(c.spec.name.clone(), c);
            }
        }
        Ok(hands)
    }

    /// Loads and validates a hand file.
    pub fn load(file: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let file = file.as_ref();
        let text = read(file)?;
        Self::parse(&text, file)
    }

    /// Parses a hand file's text; `file` is used for messages and to resolve the calibration path.
    pub fn parse(text: &str, file: &Path) -> Result<Self, ConfigError> {
        let src = Source { file, text };
        let raw: RawHand = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let spec = validate(&src, &raw)?;
        let dir = file.parent().unwrap_or_else(|| Path::new("."));
        Ok(HandConfig {
            file: file.to_path_buf(),
            calibration_file: dir.join(&raw.calibration),
            spec,
        })
    }
}

fn check<T>(
    src: &Source,
    v: &Spanned<T>,
    field: &str,
    ok: impl FnOnce(&T) -> bool,
    why: impl FnOnce(&T) -> String,
) -> Result<(), ConfigError> {
    if ok(v.get_ref()) {
        Ok(())
    } else {
        Err(src.error(v.span(), field, why(v.get_ref())))
    }
}

fn validate(src: &Source, raw: &RawHand) -> Result<HandSpec, ConfigError> {
    check(
        src,
        &raw.first_id,
        "first_id",
        |&id| id + 6 <= 252,
        |id| format!("servo IDs {id}..{} exceed the bus range 0..=252", id + 6),
    )?;
    check(
        src,
        &raw.torque_limit,
        "torque_limit",
        |&t| (1..=1000).contains(&t),
        |t| format!("{t} is outside the register range 1..=1000"),
    )?;
    let t = &raw.transmission;
    check(
        src,
        &t.pitch_diameter_mm,
        "pitch_diameter_mm",
        |&d| d > 0.0,
        |d| format!("{d} must be > 0"),
    )?;
    check(
        src,
        &t.counts_per_rev,
        "counts_per_rev",
        |&c| c > 0,
        |_| "must be > 0".into(),
    )?;
    let s = &raw.servo;
    check(
        src,
        &s.stall_torque_nm,
        "stall_torque_nm",
        |&v| v > 0.0,
        |v| format!("{v} must be > 0"),
    )?;
    check(
        src,
        &s.no_load_rpm,
        "no_load_rpm",
        |&v| v > 0.0,
        |v| format!("{v} must be > 0"),
    )?;
    check(
        src,
        &raw.bus.baud,
        "baud",
        |b| BAUD_TABLE.contains(b),
        |b| format!("{b} is not an HLS baud rate (one of {BAUD_TABLE:?})"),
    )?;
    check(
        src,
        &raw.bus.timeout_ms,
        "timeout_ms",
        |&v| v > 0,
        |_| "must be > 0".into(),
    )?;
    check(
        src,
        &raw.control.rate_hz,
        "rate_hz",
        |&v| v > 0.0 && v <= 1000.0,
        |v| format!("{v} must be in (0, 1000]"),
    )?;
    check(
        src,
        &raw.control.contact_ticks,
        "contact_ticks",
        |&v| v >= 2,
        |_| "must be >= 2".into(),
    )?;

    let mm_per_rev = std::f64::consts::PI * t.pitch_diameter_mm.get_ref();
    let counts_per_mm = f64::from(*t.counts_per_rev.get_ref()) / mm_per_rev;
    let no_load_speed_mm_s = s.no_load_rpm.get_ref() / 60.0 * mm_per_rev;

    let mut slots: [Option<JointSpec>; JOINT_COUNT] = Default::default();
    for sj in &raw.joints {
        let j = sj.get_ref();
        check(
            src,
            &j.index,
            "index",
            |&i| (i as usize) < JOINT_COUNT,
            |i| format!("joint index {i} is outside 0..=6"),
        )?;
        let index = *j.index.get_ref() as usize;
        if slots[index].is_some() {
            return Err(src.error(
                j.index.span(),
                "index",
                format!(
                    "duplicate joint index {index}: servo ID {} is already taken by an earlier joint",
                    raw.first_id.get_ref() + index as u32
                ),
            ));
        }
        let expected = JointRole::ALL[index];
        check(
            src,
            &j.role,
            "role",
            |&r| r == expected,
            |r| {
                format!(
                    "joint {index} must be `{}` in the paper's order, not `{}`",
                    expected.key(),
                    r.key()
                )
            },
        )?;
        check(
            src,
            &j.travel_mm,
            "travel_mm",
            |&v| v > 0.0,
            |v| format!("{v} must be > 0"),
        )?;
        check(
            src,
            &j.min_mm,
            "min_mm",
            |&v| v >= 0.0,
            |v| format!("{v} is below the hard stop at 0"),
        )?;
        check(
            src,
            &j.max_mm,
            "max_mm",
            |&v| v <= *j.travel_mm.get_ref(),
            |v| format!("{v} is beyond the travel of {} mm", j.travel_mm.get_ref()),
        )?;
        if j.min_mm.get_ref() >= j.max_mm.get_ref() {
            return Err(src.error(
                j.min_mm.span(),
                "min_mm",
                format!(
                    "min_mm {} is not below max_mm {}",
                    j.min_mm.get_ref(),
                    j.max_mm.get_ref()
                ),
            ));
        }
        check(
            src,
            &j.max_speed_mm_s,
            "max_speed_mm_s",
            |&v| v > 0.0 && v <= no_load_speed_mm_s,
            |v| format!("{v} must be in (0, {no_load_speed_mm_s:.1}] (the servo's no-load speed)"),
        )?;
        check(
            src,
            &j.direction,
            "direction",
            |&d| d == 1 || d == -1,
            |d| format!("{d} must be 1 or -1"),
        )?;
        check(
            src,
            &j.effort_floor,
            "effort_floor",
            |&e| e <= *raw.torque_limit.get_ref(),
            |e| format!("{e} is above torque_limit {}", raw.torque_limit.get_ref()),
        )?;
        if let Some(t) = &j.tolerance_mm {
            check(
                src,
                t,
                "tolerance_mm",
                |&v| v > 0.0,
                |v| format!("{v} must be > 0"),
            )?;
        }
        slots[index] = Some(JointSpec {
            index,
            name: j.name.clone(),
            role: expected,
            travel_mm: *j.travel_mm.get_ref(),
            min_mm: *j.min_mm.get_ref(),
            max_mm: *j.max_mm.get_ref(),
            max_speed_mm_s: *j.max_speed_mm_s.get_ref(),
            direction: *j.direction.get_ref() as i8,
            effort_floor: *j.effort_floor.get_ref() as u16,
            home: j.home,
            tolerance_mm: j
                .tolerance_mm
                .as_ref()
                .map_or(raw.control.goal_tolerance_mm, |t| *t.get_ref()),
        });
    }
    let joints_span = raw.joints.last().map_or(0..0, |j| j.span());
    let mut joints = Vec::with_capacity(JOINT_COUNT);
    for (i, slot) in slots.into_iter().enumerate() {
        match slot {
            Some(j) => joints.push(j),
            None => {
                return Err(src.error(
                    joints_span.clone(),
                    "joints",
                    format!("joint {i} (`{}`) is missing", JointRole::ALL[i].key()),
                ))
            }
        }
    }

    let c = &raw.control;
    Ok(HandSpec {
        name: raw.name.clone(),
        first_id: *raw.first_id.get_ref() as u8,
        torque_limit: *raw.torque_limit.get_ref() as u16,
        servo_model: s.model.clone(),
        counts_per_mm,
        counts_per_rev: *t.counts_per_rev.get_ref(),
        pitch_radius_mm: t.pitch_diameter_mm.get_ref() / 2.0,
        stall_torque_nm: *s.stall_torque_nm.get_ref(),
        no_load_speed_mm_s,
        fingertip: raw.fingertip.clone(),
        bus: BusSpec {
            port: raw.bus.port.clone(),
            baud: *raw.bus.baud.get_ref(),
            timeout_ms: *raw.bus.timeout_ms.get_ref(),
            retries: raw.bus.retries,
        },
        control: ControlSpec {
            rate_hz: *c.rate_hz.get_ref(),
            contact_speed_mm_s: c.contact_speed_mm_s,
            contact_ticks: *c.contact_ticks.get_ref(),
            goal_tolerance_mm: c.goal_tolerance_mm,
            contact_min_distance_mm: c.contact_min_distance_mm,
            free_move_grace_s: c.free_move_grace_s,
            bite_mm: c.bite_mm,
            dead_bus_s: c.dead_bus_s,
        },
        homing: HomingSpec {
            seek_speed_mm_s: raw.homing.seek_speed_mm_s,
            locate_speed_mm_s: raw.homing.locate_speed_mm_s,
            backoff_mm: raw.homing.backoff_mm,
        },
        joints: joints.try_into().expect("seven joints"),
    })
}

// ---------------------------------------------------------------------------------------------
// Calibration file
// ---------------------------------------------------------------------------------------------

/// The raw servo count at each joint's zero (its `min` hard stop), as found by homing on the
/// real hand. A power cycle may shift the servo's multi-turn counter by whole turns; homing
/// resolves that against these values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub hand: String,
    pub zero_counts: [i32; JOINT_COUNT],
}

/// Which kind of backend is asking to write a calibration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendKind {
    Simulated,
    Emulated,
    Hardware,
}

impl BackendKind {
    fn name(self) -> &'static str {
        match self {
            BackendKind::Simulated => "simulated",
            BackendKind::Emulated => "emulated (pty)",
            BackendKind::Hardware => "hardware",
        }
    }
}

impl Calibration {
    pub fn load(file: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let file = file.as_ref();
        let text = read(file)?;
        Self::parse(&text, file)
    }

    pub fn parse(text: &str, file: &Path) -> Result<Self, ConfigError> {
        let src = Source { file, text };
        toml::from_str(text).map_err(|e| src.toml_error(&e))
    }

    /// Writes the calibration. Refused for any backend but real hardware, so that a simulated
    /// run can never overwrite the numbers measured on the real hand.
    pub fn save(&self, file: &Path, backend: BackendKind) -> Result<(), ConfigError> {
        if backend != BackendKind::Hardware {
            return Err(ConfigError::CalibrationWriteRefused {
                file: file.to_path_buf(),
                backend: backend.name().to_string(),
            });
        }
        let text = format!(
            "# Written by hand-agent homing on real hardware. Raw servo counts at each joint's zero.\n{}",
            toml::to_string(self).expect("calibration serialises")
        );
        std::fs::write(file, text).map_err(|source| ConfigError::Io {
            file: file.to_path_buf(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> String {
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/hands/left.toml"
        ))
        .unwrap()
    }

    fn parse(text: &str) -> Result<HandConfig, ConfigError> {
        HandConfig::parse(text, Path::new("left.toml"))
    }

    fn line_of(text: &str, needle: &str) -> usize {
        text.lines().position(|l| l.contains(needle)).unwrap() + 1
    }

    #[test]
    fn shipped_configs_load() {
        for name in ["left", "right"] {
            let path = format!("{}/../config/hands/{name}.toml", env!("CARGO_MANIFEST_DIR"));
            let cfg = HandConfig::load(&path).unwrap();
            assert_eq!(cfg.spec.name, name);
            assert!(
                (cfg.spec.counts_per_mm - 81.487).abs() < 0.01,
                "{}",
                cfg.spec.counts_per_mm
            );
            assert_eq!(cfg.spec.torque_limit, 800);
            Calibration::load(&cfg.calibration_file).unwrap();
        }
        let l = HandConfig::load(format!(
            "{}/../config/hands/left.toml",
            env!("CARGO_MANIFEST_DIR")
        ));
        let r = HandConfig::load(format!(
            "{}/../config/hands/right.toml",
            env!("CARGO_MANIFEST_DIR")
        ));
        let (l, r) = (l.unwrap().spec, r.unwrap().spec);
        let lids: Vec<u8> = (0..7).map(|j| l.servo_id(j)).collect();
        assert!(
            (0..7).all(|j| !lids.contains(&r.servo_id(j))),
            "hands share no servo ID"
        );
    }

    #[test]
    fn unknown_key_names_line_and_field() {
        let text = shipped().replace(
            "torque_limit = 800",
            "torque_limit = 800\ntorque_limt = 900",
        );
        let err = parse(&text).unwrap_err();
        assert_eq!(err.field(), Some("torque_limt"), "{err}");
        assert_eq!(err.line(), Some(line_of(&text, "torque_limt")), "{err}");
        assert!(err.to_string().starts_with("left.toml:"), "{err}");
    }

    #[test]
    fn missing_field_is_named() {
        let text = shipped().replace("bite_mm = 2.0\n", "");
        let err = parse(&text).unwrap_err();
        assert_eq!(err.field(), Some("bite_mm"), "{err}");
        assert!(err.to_string().contains("missing"), "{err}");
    }

    #[test]
    fn duplicate_servo_id_is_refused() {
        let text = shipped().replacen("index = 2", "index = 1", 1);
        let err = parse(&text).unwrap_err();
        assert_eq!(err.field(), Some("index"), "{err}");
        assert!(err.to_string().contains("duplicate"), "{err}");
        // the second occurrence of `index = 1` is where the fault is
        let second = text
            .lines()
            .enumerate()
            .filter(|(_, l)| l.trim() == "index = 1")
            .nth(1)
            .unwrap()
            .0
            + 1;
        assert_eq!(err.line(), Some(second));
    }

    #[test]
    fn min_above_max_is_refused() {
        let text = shipped().replacen("min_mm = 0.0", "min_mm = 60.0", 1);
        let err = parse(&text).unwrap_err();
        // 60 > max 52 of q0: either bound check names min_mm
        assert_eq!(err.field(), Some("min_mm"), "{err}");
        assert_eq!(err.line(), Some(line_of(&text, "min_mm = 60.0")));
    }

    #[test]
    fn wrong_type_names_the_key() {
        let text = shipped().replacen("travel_mm = 52.0", "travel_mm = \"wide\"", 1);
        let err = parse(&text).unwrap_err();
        assert_eq!(err.field(), Some("travel_mm"), "{err}");
        assert_eq!(err.line(), Some(line_of(&text, "\"wide\"")));
    }

    #[test]
    fn role_out_of_order_is_refused() {
        let text = shipped().replacen("role = \"base_jaw\"", "role = \"aux_jaw\"", 1);
        let err = parse(&text).unwrap_err();
        assert_eq!(err.field(), Some("role"), "{err}");
    }

    #[test]
    fn simulated_backends_cannot_write_calibration() {
        let dir = std::env::temp_dir().join(format!("cal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("x.calibration.toml");
        let cal = Calibration {
            hand: "x".into(),
            zero_counts: [1; 7],
        };
        for b in [BackendKind::Simulated, BackendKind::Emulated] {
            assert!(matches!(
                cal.save(&file, b),
                Err(ConfigError::CalibrationWriteRefused { .. })
            ));
            assert!(!file.exists());
        }
        cal.save(&file, BackendKind::Hardware).unwrap();
        assert_eq!(Calibration::load(&file).unwrap(), cal);
        std::fs::remove_dir_all(dir).unwrap();
    }
}

/// Where the configuration folder was found, and how.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigDir {
    pub path: PathBuf,
    /// "$CARTESIAN_HAND_CONFIG", "./config", "/etc/cartesian-hand", or "the build's checkout".
    pub how: String,
}

/// The environment variable that names the configuration folder.
pub const CONFIG_ENV: &str = "CARTESIAN_HAND_CONFIG";
/// The system's configuration folder on a robot computer.
pub const SYSTEM_CONFIG_DIR: &str = "/etc/cartesian-hand";

/// Why no configuration folder was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigDirError {
    /// `$CARTESIAN_HAND_CONFIG` names a folder without `hands/` (never a silent fallback).
    #[error("${} is {} but that has no hands/ folder", CONFIG_ENV, .0.display())]
    EnvHasNoHands(PathBuf),
    /// None of the places had `hands/`: where it looked.
    #[error("no configuration folder (one with hands/): looked in {}; give --config-dir or set ${}", .0.join(", "), CONFIG_ENV)]
    NotFound(Vec<String>),
}

/// The configuration folder for a binary that was not given `--config-dir`: `$CARTESIAN_HAND_CONFIG`,
/// then `./config`, then [`SYSTEM_CONFIG_DIR`], then the checkout the binary was built from (a
/// developer's machine only; `built` is that path). A folder counts if it has `hands/`. When none
/// does, `Err` lists where it looked.
pub fn locate_config_dir(
    env: Option<&std::ffi::OsStr>,
    cwd: &Path,
    built: &Path,
) -> Result<ConfigDir, ConfigDirError> {
    let mut looked = vec![];
    let mut candidates: Vec<(PathBuf, String)> = vec![];
    match env {
        // Set on purpose: it is the folder, or an error (never a silent fallback elsewhere).
        Some(v) if !v.is_empty() => {
            let p = PathBuf::from(v);
            if p.join("hands").is_dir() {
                return Ok(ConfigDir {
                    path: p,
                    how: format!("${CONFIG_ENV}"),
                });
            }
            return Err(ConfigDirError::EnvHasNoHands(p));
        }
        _ => looked.push(format!("${CONFIG_ENV} (unset)")),
    }
    candidates.push((cwd.join("config"), "./config".into()));
    candidates.push((PathBuf::from(SYSTEM_CONFIG_DIR), SYSTEM_CONFIG_DIR.into()));
    candidates.push((built.to_path_buf(), "the build's checkout".into()));
    for (p, how) in candidates {
        if p.join("hands").is_dir() {
            return Ok(ConfigDir { path: p, how });
        }
        looked.push(p.display().to_string());
    }
    Err(ConfigDirError::NotFound(looked))
}

/// [`locate_config_dir`] for this process: its environment and working directory. When none
/// is found, the returned path names where it looked, so the first file read fails saying so.
pub fn default_config_dir(built: &str) -> PathBuf {
    let cwd = std::env::current_dir().unwrap_or_else(|_| PathBuf::from("."));
    match locate_config_dir(
        std::env::var_os(CONFIG_ENV).as_deref(),
        &cwd,
        Path::new(built),
    ) {
        Ok(d) => d.path,
        Err(why) => PathBuf::from(format!("<{why}>")),
    }
}

#[cfg(test)]
mod config_dir_tests {
    use super::*;

    #[test]
    fn the_config_folder_is_found_in_order_and_a_missing_one_says_where_it_looked() {
        let root = std::env::temp_dir().join(format!("cfgdir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let (env, cwd, built) = (root.join("env"), root.join("cwd"), root.join("built"));
        let nowhere = root.join("none");
        for d in [&env, &cwd.join("config"), &built] {
            std::fs::create_dir_all(d.join("hands")).unwrap();
        }
        let e = Some(env.as_os_str());
        let d = locate_config_dir(e, &cwd, &built).unwrap();
        assert_eq!(
            (d.path, d.how.as_str()),
            (env.clone(), "$CARTESIAN_HAND_CONFIG")
        );
        let d = locate_config_dir(None, &cwd, &built).unwrap();
        assert_eq!((d.path, d.how.as_str()), (cwd.join("config"), "./config"));
        let wrong = Some(nowhere.as_os_str());
        let e = locate_config_dir(wrong, &cwd, &built)
            .unwrap_err()
            .to_string();
        assert!(e.contains("has no hands/ folder"), "{e}");
        // An installed binary: no ./config, the build's checkout gone, no /etc folder here.
        if !Path::new(SYSTEM_CONFIG_DIR).join("hands").is_dir() {
            let e = locate_config_dir(None, &nowhere, &nowhere)
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("$CARTESIAN_HAND_CONFIG (unset)")
                    && e.contains(&nowhere.join("config").display().to_string())
                    && e.contains(SYSTEM_CONFIG_DIR)
                    && e.contains("--config-dir"),
                "{e}"
            );
            let d = locate_config_dir(None, &nowhere, &built).unwrap();
            assert_eq!(d.how, "the build's checkout");
        }
        std::fs::remove_dir_all(&root).unwrap();
    }
}
