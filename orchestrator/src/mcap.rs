//! `runs/<id>/run.mcap`: the run record as MCAP (for Foxglove, the mcap tools, any MCAP reader),
//! written from `events.jsonl` at the end of every run. One channel per key expression, JSON
//! messages, each channel with the JSON Schema of its message type (`docs/schema/`):
//!
//! | topic | schema | from record lines |
//! |---|---|---|
//! | `cartesian/v1/hand/<h>/state` | AgentState | `state`, `agent_state` |
//! | `cartesian/v1/hand/<h>/event` | AgentEvent | `event`, `event_recovered` |
//! | `cartesian/v1/hand/<h>/cmd` | ToAgent | `command` |
//! | `cartesian/v1/hand/<h>/cmd/reply` | FromAgent | `reply` |
//! | `cartesian/v1/orchestrator/<run>/status` | RunStatus | `status` (node changes) |
//! | `cartesian/v1/orchestrator/<run>/control` | RunControl | `run_control` |
//! | `cartesian/v1/estop` | EStop | `estop` |
//! | `cartesian/v1/orchestrator/<run>/geometry` | CellGeometry | `cell_geometry` |
//! | `cartesian/v1/orchestrator/<run>/cell` | CellPose | `cell` |
//! | `/tf` | foxglove.FrameTransforms | `cell_geometry`, `cell`, `state` (fingertips) |
//! | `/scene` | foxglove.SceneUpdate | `cell_geometry`, and when a colour or label changes |
//! | `cartesian/v1/orchestrator/<run>/record` | RecordLine | everything else |
//!
//! The last two are the 3D scene ([`crate::foxglove`]), with Foxglove's own JSON Schemas: its 3D
//! panel replays a run's arms, hands, fingertips and objects from the file alone.
//!
//! Log times are UNIX nanoseconds: the record's start (from `run_started`) plus each line's
//! `t_wall_s`.

use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::Path;

use protocol::{self, schema};
use serde_json::{json, Value};

/// Why `run.mcap` could not be written.
#[derive(Debug, thiserror::Error)]
pub enum McapError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}: {0}", file = .1)]
    Mcap(mcap::McapError, String),
}

/// The schema of the catch-all record channel.
fn record_line_schema() -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "RecordLine",
        "description": "A run-record line with no wire message of its own (node changes, run start and end, arm motions).",
        "type": "object",
        "required": ["what", "data"],
        "properties": {"what": {"type": "string"}, "data": {}}
    })
}

/// Where a record line goes: (topic, schema name, message). Pure.
pub fn channel_of(run: &str, what: &str, data: &Value) -> (String, &'static str, Value) {
    let hand = || {
        data["hand"]
            .as_str()
            .filter(|h| !h.is_empty() && !h.contains(['/', '*', '$', '?', '#']))
            .map(str::to_string)
    };
    let on = |key: fn(&str) -> String, schema: &'static str, msg: &Value| {
        hand().map(|h| (key(&h), schema, msg.clone()))
    };
    let typed = match what {
        "state" | "agent_state" => on(protocol::hand_state, "AgentState", data),
        "event" | "event_recovered" => on(protocol::hand_event, "AgentEvent", data),
        "command" => on(protocol::hand_cmd, "ToAgent", &data["message"]),
        "reply" => on(protocol::hand_cmd_reply, "FromAgent", data),
        "status" => Some((protocol::run_status(run), "RunStatus", data.clone())),
        "run_control" => {
            let key = serde_json::from_value::<protocol::RunAction>(data["action"].clone())
                .map(|a| protocol::run_control(run, a))
                .unwrap_or_else(|_| protocol::run_control_all(run));
            Some((key, "RunControl", data.clone()))
        }
        "estop" => Some((protocol::ESTOP.to_string(), "EStop", data.clone())),
        "cell_geometry" => Some((protocol::run_geometry(run), "CellGeometry", data.clone())),
        "cell" => Some((protocol::run_cell(run), "CellPose", data.clone())),
        _ => None,
    };
    typed.unwrap_or_else(|| {
        (
            protocol::run_record(run),
            "RecordLine",
            json!({"what": what, "data": data}),
        )
    })
}

/// The 3D scene's topics: Foxglove's 3D panel draws them with no configuration.
pub const SCENE_TOPIC: &str = "/scene";
pub const TF_TOPIC: &str = "/tf";

/// The schema text of a channel's message type: the protocol's, Foxglove's, or the record
/// line's.
fn schema_text(name: &str) -> String {
    match name {
        crate::foxglove::FRAME_TRANSFORMS => crate::foxglove::FRAME_TRANSFORMS_SCHEMA.to_string(),
        crate::foxglove::SCENE_UPDATE => crate::foxglove::SCENE_UPDATE_SCHEMA.to_string(),
        _ => schema::schema(name)
            .unwrap_or_else(record_line_schema)
            .to_string(),
    }
}

/// The writer with its schemas and channels, each made on first use.
struct Out<W: std::io::Write + std::io::Seek> {
    w: mcap::Writer<W>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, (u16, u32)>,
    messages: usize,
}

impl<W: std::io::Write + std::io::Seek> Out<W> {
    /// One message on `topic` at (log, publish) time in ns.
    fn put(
        &mut self,
        topic: &str,
        schema_name: &'static str,
        (log_time, publish_time): (u64, u64),
        msg: &Value,
    ) -> Result<(), mcap::McapError> {
        let sid = match self.schemas.get(schema_name) {
            Some(id) => *id,
            None => {
                let id = self.w.add_schema(
                    schema_name,
                    "jsonschema",
                    schema_text(schema_name).as_bytes(),
                )?;
                self.schemas.insert(schema_name, id);
                id
            }
        };
        let (cid, seq) = match self.channels.get_mut(topic) {
            Some(c) => {
                c.1 += 1;
                *c
            }
            None => {
                let id = self.w.add_channel(sid, topic, "json", &BTreeMap::new())?;
                self.channels.insert(topic.to_string(), (id, 0));
                (id, 0)
            }
        };
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: cid,
                sequence: seq,
                log_time,
                publish_time,
            },
            msg.to_string().as_bytes(),
        )?;
        self.messages += 1;
        Ok(())
    }
}

/// What was written.
#[derive(Debug, Default, PartialEq)]
pub struct Written {
    pub messages: usize,
    pub channels: usize,
    /// Lines of events.jsonl that were not JSON (skipped).
    pub skipped: usize,
}

/// Writes `dir/run.mcap` from `dir/events.jsonl`.
pub fn write(dir: &Path, run: &str) -> Result<Written, McapError> {
    let src = dir.join("events.jsonl");
    let text = std::fs::read_to_string(&src).map_err(|e| McapError::Io {
        file: src.display().to_string(),
        source: e,
    })?;
    let out = dir.join("run.mcap");
    let name = out.display().to_string();
    let io = |e| McapError::Io {
        file: name.clone(),
        source: e,
    };
    let mc = |e| McapError::Mcap(e, name.clone());
    let file = std::fs::File::create(&out).map_err(io)?;
    let w = mcap::WriteOptions::new()
        .compression(None)
        .profile("")
        .create(BufWriter::new(file))
        .map_err(mc)?;
    let mut out = Out {
        w,
        schemas: HashMap::new(),
        channels: HashMap::new(),
        messages: 0,
    };
    let mut skipped = 0;
    let mut t0_ns: u64 = 0;
    let mut scene = crate::foxglove::Scene3d::default();
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<Value>(line) else {
            skipped += 1;
            continue;
        };
        let what = v["what"].as_str().unwrap_or("");
        if what == "run_started" {
            if let Some(t) = v["data"]["start_unix"].as_f64() {
                t0_ns = (t * 1e9) as u64;
            }
        }
        let (topic, schema_name, msg) = channel_of(run, what, &v["data"]);
        let t = t0_ns + (v["t_wall_s"].as_f64().unwrap_or(0.0).max(0.0) * 1e9) as u64;
        let publish = v["data"]["clock_s"]
            .as_f64()
            .map(|c| (c.max(0.0) * 1e9) as u64)
            .unwrap_or(t);
        out.put(&topic, schema_name, (t, publish), &msg)
            .map_err(mc)?;
        // The 3D scene, in Foxglove's messages, from the same lines.
        let drawn = match what {
            "cell_geometry" => serde_json::from_value(v["data"].clone())
                .map(|g| scene.geometry(g, t))
                .unwrap_or_default(),
            "cell" => serde_json::from_value(v["data"].clone())
                .map(|p| scene.pose(p, t))
                .unwrap_or_default(),
            "state" | "agent_state" => serde_json::from_value(v["data"].clone())
                .map(|st| scene.state(&st, t))
                .unwrap_or_default(),
            _ => vec![],
        };
        for d in drawn {
            match d {
                crate::foxglove::Out3d::Scene(m) => {
                    out.put(SCENE_TOPIC, crate::foxglove::SCENE_UPDATE, (t, t), &m)
                }
                crate::foxglove::Out3d::Tf { msg, .. } => {
                    out.put(TF_TOPIC, crate::foxglove::FRAME_TRANSFORMS, (t, t), &msg)
                }
            }
            .map_err(mc)?;
        }
    }
    let written = Written {
        messages: out.messages,
        channels: out.channels.len(),
        skipped,
    };
    let w = out.w;
    let mut w = w;
    w.finish().map_err(mc)?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_go_to_their_key_expressions() {
        let (t, s, _) = channel_of("r", "state", &json!({"hand": "left"}));
        assert_eq!(
            (t.as_str(), s),
            ("cartesian/v1/hand/left/state", "AgentState")
        );
        let (t, s, m) = channel_of(
            "r",
            "command",
            &json!({"hand": "right", "message": {"id": "x"}}),
        );
        assert_eq!((t.as_str(), s), ("cartesian/v1/hand/right/cmd", "ToAgent"));
        assert_eq!(m, json!({"id": "x"}));
        let (t, s, _) = channel_of("r", "status", &json!({}));
        assert_eq!(
            (t.as_str(), s),
            ("cartesian/v1/orchestrator/r/status", "RunStatus")
        );
        // A hand name that is no key chunk, or none: the catch-all channel.
        let (t, s, m) = channel_of("r", "state", &json!({"hand": "a/b"}));
        assert_eq!(
            (t.as_str(), s),
            ("cartesian/v1/orchestrator/r/record", "RecordLine")
        );
        assert_eq!(m["what"], "state");
    }

    #[test]
    fn a_record_becomes_an_mcap_file_the_mcap_reader_reads_back() {
        let dir = std::env::temp_dir().join(format!("mcap-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("events.jsonl"),
            "{\"t_wall_s\":0.0,\"what\":\"run_started\",\"data\":{\"start_unix\":1000.0}}\n\
             {\"t_wall_s\":0.5,\"what\":\"estop\",\"data\":{\"version\":1,\"reason\":\"x\"}}\n\
             garbage\n",
        )
        .unwrap();
        let w = write(&dir, "r").unwrap();
        assert_eq!(
            w,
            Written {
                messages: 2,
                channels: 2,
                skipped: 1
            }
        );
        let bytes = std::fs::read(dir.join("run.mcap")).unwrap();
        let msgs: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(msgs[1].channel.topic, "cartesian/v1/estop");
        assert_eq!(msgs[1].log_time, 1_000_500_000_000);
        let schema = msgs[1].channel.schema.as_ref().unwrap();
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("EStop", "jsonschema")
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
