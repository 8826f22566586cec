//! JSON Schemas of every wire message, generated from the Rust types (schemars), for clients in
//! other languages and for the MCAP channels. `docs/schema/` holds them; a test keeps it current.

use schemars::{schema_for, JsonSchema};

use super::*;

fn one<T: JsonSchema>(name: &'static str) -> (&'static str, serde_json::Value) {
    let mut v = schema_for!(T).to_value();
    // A generic type's own name says its parameter (`ToAgent_for_ArmCommand`): the message's is
    // the one clients know.
    v["title"] = name.into();
    (name, v)
}

/// Every message, by its type name.
pub fn schemas() -> Vec<(&'static str, serde_json::Value)> {
    vec![
        one::<ToAgent>("ToAgent"),
        one::<FromAgent>("FromAgent"),
        one::<AgentState>("AgentState"),
        one::<AgentEvent>("AgentEvent"),
        one::<EventLog>("EventLog"),
        one::<Heartbeat>("Heartbeat"),
        one::<RunControl>("RunControl"),
        one::<EStop>("EStop"),
        one::<RunStatus>("RunStatus"),
        one::<arm::ToArm>("ToArm"),
        one::<arm::FromArm>("FromArm"),
        one::<arm::ArmState>("ArmState"),
        one::<arm::ArmEvent>("ArmEvent"),
        one::<arm::ArmEventLog>("ArmEventLog"),
        one::<cell::CellGeometry>("CellGeometry"),
        one::<cell::CellPose>("CellPose"),
    ]
}

/// The schema of one message type, if it is one.
pub fn schema(name: &str) -> Option<serde_json::Value> {
    schemas()
        .into_iter()
        .find(|(n, _)| *n == name)
        .map(|(_, s)| s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_accepts_a_real_message_shape() {
        let all = schemas();
        assert_eq!(all.len(), 16);
        for (name, s) in &all {
            assert_eq!(s["title"], *name, "{name}");
        }
        // Required fields follow serde: `version` is required everywhere, defaults are not.
        let st = schema("AgentState").unwrap();
        let req = st["required"].as_array().unwrap();
        assert!(req.contains(&serde_json::json!("version")));
        assert!(!req.contains(&serde_json::json!("fault")));
    }
}

#[cfg(test)]
mod committed {
    use super::*;
    use std::path::Path;

    /// `docs/schema/<Type>.json` must be what the types generate. To update them after a change
    /// to the protocol: `UPDATE_SCHEMAS=1 cargo test -p protocol schemas_are_current`.
    #[test]
    fn schemas_are_current() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/schema");
        let update = std::env::var_os("UPDATE_SCHEMAS").is_some();
        let mut stale = vec![];
        for (name, s) in schemas() {
            let path = dir.join(format!("{name}.json"));
            let want = serde_json::to_string_pretty(&s).unwrap() + "\n";
            if update {
                std::fs::create_dir_all(&dir).unwrap();
                std::fs::write(&path, &want).unwrap();
            } else if std::fs::read_to_string(&path).ok().as_deref() != Some(want.as_str()) {
                stale.push(path.display().to_string());
            }
        }
        assert!(
            stale.is_empty(),
            "stale JSON Schemas (run `UPDATE_SCHEMAS=1 cargo test -p protocol schemas_are_current`): {stale:?}"
        );
    }
}
