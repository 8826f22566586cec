//! Writing tuned parameters back: the object file's `[params]` table rewritten value by value,
//! and a placed grasp height as every part's `z_mm` and the approach's grasp z; every other line
//! (comments, criteria, the rest of the geometry) kept as it was.

use std::collections::BTreeMap;

/// A number as the object files write it: integers without a fraction, others to 0.01.
pub fn number(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e9 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.2}");
        let s = s.trim_end_matches('0');
        if s.ends_with('.') {
            format!("{s}0")
        } else {
            s.to_string()
        }
    }
}

/// Why an object file could not be rewritten (nothing is written).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RewriteError {
    #[error("the file has no [params] table")]
    NoParams,
    #[error("`{0}` is not in the file's [params] table")]
    NotAParam(String),
    #[error("line {line}: `{key}` is not a one-line array of numbers")]
    NotAnArray { line: usize, key: String },
    #[error("the file has no [approach] grasp_xyz_mm")]
    NoGrasp,
}

/// `text` with each `key = value` line of its `[params]` table set to `params[key]`. Fails if
/// there is no `[params]` table or a key of `params` is not in it.
pub fn rewrite_params(text: &str, params: &BTreeMap<String, f64>) -> Result<String, RewriteError> {
    let mut out = String::with_capacity(text.len());
    let mut inside = false;
    let mut found = false;
    let mut done: BTreeMap<&str, bool> = params.keys().map(|k| (k.as_str(), false)).collect();
    for line in text.split_inclusive('\n') {
        let t = line.trim();
        if t.starts_with('[') {
            inside = t == "[params]";
            found |= inside;
        }
        if inside {
            if let Some((k, rest)) = t.split_once('=') {
                let k = k.trim();
                if let Some(v) = params.get(k) {
                    let comment = rest.find('#').map(|i| &rest[i..]).unwrap_or("");
                    let eol = if line.ends_with('\n') { "\n" } else { "" };
                    let sep = if comment.is_empty() { "" } else { "  " };
                    out.push_str(&format!(
                        "{k} = {}{sep}{}{eol}",
                        number(*v),
                        comment.trim_end()
                    ));
                    done.insert(
                        params.get_key_value(k).map_or("", |(k, _)| k.as_str()),
                        true,
                    );
                    continue;
                }
            }
        }
        out.push_str(line);
    }
    if !found {
        return Err(RewriteError::NoParams);
    }
    if let Some((k, _)) = done.iter().find(|(_, d)| !**d) {
        return Err(RewriteError::NotAParam(k.to_string()));
    }
    Ok(out)
}

/// The numbers of a one-line `[a, b, ...]` array, or None.
fn array(v: &str) -> Option<Vec<f64>> {
    let v = v.trim().strip_prefix('[')?.strip_suffix(']')?;
    v.split(',').map(|x| x.trim().parse().ok()).collect()
}

/// `text` with the object raised `d` mm in the hand: each `z_mm = [a, b]` line of a `[[parts]]`
/// table gets `d` added, and the `[approach]` table's `grasp_xyz_mm = [x, y, z]` gets it taken
/// from z. Nothing changes when `d` is 0. Fails if a line it must change is not a one-line array.
pub fn rewrite_grasp(text: &str, d: f64) -> Result<String, RewriteError> {
    if d == 0.0 {
        return Ok(text.to_string());
    }
    let mut out = String::with_capacity(text.len());
    let mut table = String::new();
    let mut grasp = false;
    for (n, line) in text.split_inclusive('\n').enumerate() {
        let t = line.trim();
        if t.starts_with('[') {
            table = t.to_string();
        }
        let eol = if line.ends_with('\n') { "\n" } else { "" };
        // The generated comment over a grasp pose names the seat's height: keep it true.
        const SEAT: (&str, &str) = ("its seat ", " mm below the base pads");
        if table == "[approach]" && t.starts_with('#') {
            if let Some((head, rest)) = line.split_once(SEAT.0) {
                if let Some((v, tail)) = rest.split_once(SEAT.1) {
                    if let Ok(z) = v.trim().parse::<f64>() {
                        out.push_str(&format!("{head}{}{:.1}{}{tail}", SEAT.0, z - d, SEAT.1));
                        continue;
                    }
                }
            }
        }
        let kv = t.split_once('=').map(|(k, v)| (k.trim(), v));
        let (key, value) = match kv {
            Some((k, v)) if k == "z_mm" && table == "[[parts]]" => (k, v),
            Some((k, v)) if k == "grasp_xyz_mm" && table == "[approach]" => (k, v),
            _ => {
                out.push_str(line);
                continue;
            }
        };
        let (value, comment) = value.split_once('#').map_or((value, ""), |(v, c)| (v, c));
        let bad = || RewriteError::NotAnArray {
            line: n + 1,
            key: key.to_string(),
        };
        let mut v = array(value).ok_or_else(bad)?;
        if key == "z_mm" {
            if v.len() != 2 {
                return Err(bad());
            }
            v.iter_mut().for_each(|x| *x += d);
        } else {
            if v.len() != 3 {
                return Err(bad());
            }
            v[2] -= d;
            grasp = true;
        }
        let nums: Vec<String> = v.iter().map(|x| format!("{:.1}", x)).collect();
        let comment = if comment.is_empty() {
            String::new()
        } else {
            format!("  #{}", comment.trim_end())
        };
        out.push_str(&format!("{key} = [{}]{comment}{eol}", nums.join(", ")));
    }
    if !grasp {
        return Err(RewriteError::NoGrasp);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_params_values_change() {
        let text = "name = \"x\"\n[params]\nrevs = 0.6   # turns\ncap_effort = 350\n\n[[parts]]\nrevs = 9\n";
        let p: BTreeMap<String, f64> = [
            ("revs".to_string(), 1.25),
            ("cap_effort".to_string(), 412.0),
        ]
        .into();
        let out = rewrite_params(text, &p).unwrap();
        assert_eq!(
            out,
            "name = \"x\"\n[params]\nrevs = 1.25  # turns\ncap_effort = 412\n\n[[parts]]\nrevs = 9\n"
        );
        let missing: BTreeMap<String, f64> = [("stroke_mm".to_string(), 1.0)].into();
        assert!(rewrite_params(text, &missing)
            .unwrap_err()
            .to_string()
            .contains("stroke_mm"));
        assert!(rewrite_params("a = 1\n", &p).is_err());
    }

    #[test]
    fn a_grasp_height_moves_the_parts_and_the_seat_together() {
        let text = "[[parts]]\nname = \"body\"\nz_mm = [18.0, 30.0]\n[[parts]]\nz_mm = [30.0, 38.0]  # lid\nmechanism = { z_mm = 1 }\n[approach]\n# its seat -18.0 mm below the base pads\ngrasp_xyz_mm = [-70.0, 0.0, -18.0]\n";
        assert_eq!(rewrite_grasp(text, 0.0).unwrap(), text);
        assert_eq!(
            rewrite_grasp(text, 4.0).unwrap(),
            "[[parts]]\nname = \"body\"\nz_mm = [22.0, 34.0]\n[[parts]]\nz_mm = [34.0, 42.0]  # lid\nmechanism = { z_mm = 1 }\n[approach]\n# its seat -22.0 mm below the base pads\ngrasp_xyz_mm = [-70.0, 0.0, -22.0]\n"
        );
        assert!(rewrite_grasp(
            "[[parts]]\nz_mm = [1.0]\n[approach]\ngrasp_xyz_mm = [0, 0, 0]\n",
            1.0
        )
        .unwrap_err()
        .to_string()
        .contains("line 2"));
        assert!(rewrite_grasp("[[parts]]\nz_mm = [1.0, 2.0]\n", 1.0).is_err());
    }

    #[test]
    fn numbers_are_written_as_the_files_write_them() {
        assert_eq!(number(400.0), "400");
        assert_eq!(number(0.6), "0.6");
        assert_eq!(number(31.25), "31.25");
        assert_eq!(number(2.0 / 3.0), "0.67");
        assert_eq!(number(12.5), "12.5");
    }
}
