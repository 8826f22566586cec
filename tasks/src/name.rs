//! Names: one rule for every name that becomes a key expression, a path, an element id or text
//! on a page (hands, arms, nodes, objects, procedures, runs, roles): `[A-Za-z0-9_-]{1,64}`.
//!
//! Configuration files parse theirs with [`de`] (so a bad name is refused with file:line:field
//! by the TOML reader), and wire messages are checked with [`check`] on arrival. A name that
//! passes holds no `/`, `*`, `$`, `.`, `<`, quote or space: it cannot widen a key expression, leave
//! a folder, or become markup.

use serde::{Deserialize, Deserializer};

/// The longest name.
pub const MAX_LEN: usize = 64;

/// Why a name was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{kind} name {shown} is not a name: {why} (names are 1 to 64 of A-Z a-z 0-9 _ -)")]
pub struct NameError {
    /// What the name names ("hand", "object", ...).
    pub kind: String,
    /// The refused text, quoted and cut to 40 characters (never markup: it is escaped by `{:?}`).
    pub shown: String,
    pub why: &'static str,
}

/// Checks `s` against the rule; `kind` says what it names, for the error.
pub fn check(kind: &str, s: &str) -> Result<(), NameError> {
    let why = if s.is_empty() {
        Some("it is empty")
    } else if s.len() > MAX_LEN {
        Some("it is longer than 64 characters")
    } else if !s
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        Some("it holds a character outside the rule")
    } else {
        None
    };
    match why {
        None => Ok(()),
        Some(why) => Err(NameError {
            kind: kind.to_string(),
            shown: shown(s),
            why,
        }),
    }
}

/// A command-line argument that names something (`#[arg(value_parser = tasks::name::arg)]`):
/// `--hand '*'` would otherwise become a wildcard key expression.
pub fn arg(s: &str) -> Result<String, NameError> {
    check("the", s).map(|()| s.to_string())
}

/// Whether `s` is a name.
pub fn is_name(s: &str) -> bool {
    check("", s).is_ok()
}

/// `s` quoted for an error message, cut to 40 characters.
fn shown(s: &str) -> String {
    let cut: String = s.chars().take(40).collect();
    if cut.len() < s.len() {
        format!("{cut:?}…")
    } else {
        format!("{cut:?}")
    }
}

/// For `#[serde(deserialize_with = "tasks::name::de")]` on a `String` field of a file: a bad
/// name is refused by the reader, which names the file, the line and the field.
pub fn de<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    let s = String::deserialize(d)?;
    check("the", &s).map_err(serde::de::Error::custom)?;
    Ok(s)
}

/// [`de`] for an optional field (use with `#[serde(default)]`).
pub fn de_opt<'de, D: Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    let s = Option::<String>::deserialize(d)?;
    if let Some(s) = &s {
        check("the", s).map_err(serde::de::Error::custom)?;
    }
    Ok(s)
}

/// [`de`] for a list of names (use with `#[serde(default)]`).
pub fn de_vec<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<String>, D::Error> {
    let v = Vec::<String>::deserialize(d)?;
    for s in &v {
        check("the", s).map_err(serde::de::Error::custom)?;
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rule_refuses_what_could_become_markup_a_path_or_a_wildcard() {
        for ok in [
            "left",
            "right_2",
            "centrifuge_tube_50ml",
            "a-b",
            &"x".repeat(64),
        ] {
            assert!(is_name(ok), "{ok}");
        }
        for bad in [
            "",
            "*",
            "**",
            "left/**",
            "../../x",
            "a.b",
            "x\"><img src=x onerror=alert(1)>",
            "<script>",
            "a b",
            "é",
            "$*",
            &"x".repeat(65),
        ] {
            let e = check("hand", bad).unwrap_err();
            assert!(e.to_string().starts_with("hand name "), "{e}");
            assert!(!e.to_string().contains('<') || e.shown.starts_with('"'));
        }
        let long = check("hand", &"<".repeat(100)).unwrap_err();
        assert!(long.shown.ends_with('…') && long.shown.len() < 50, "{long}");
    }

    #[test]
    fn a_name_in_a_file_is_refused_with_its_line() {
        #[derive(Deserialize, Debug)]
        struct F {
            #[allow(dead_code)]
            #[serde(deserialize_with = "de")]
            name: String,
        }
        let e = toml::from_str::<F>("\n\nname = \"../x\"\n").unwrap_err();
        assert!(e.to_string().contains("not a name"), "{e}");
        assert_eq!(e.span().map(|s| s.start), Some(9));
        assert!(toml::from_str::<F>("name = \"left\"").is_ok());
    }
}
