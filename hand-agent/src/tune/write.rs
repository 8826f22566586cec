//! Writing tuned parameters back: the object file's `[params]` table rewritten value by value,
//! every other line (comments, geometry, criteria) kept as it was.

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

/// `text` with each `key = value` line of its `[params]` table set to `params[key]`. Fails if
/// there is no `[params]` table or a key of `params` is not in it.
pub fn rewrite_params(text: &str, params: &BTreeMap<String, f64>) -> Result<String, String> {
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
        return Err("the file has no [params] table".into());
    }
    if let Some((k, _)) = done.iter().find(|(_, d)| !**d) {
        return Err(format!("`{k}` is not in the file's [params] table"));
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
            .contains("stroke_mm"));
        assert!(rewrite_params("a = 1\n", &p).is_err());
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
