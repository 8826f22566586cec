//! The run record: `runs/<id>/events.jsonl` (every command, reply, event, node state change and
//! agent state change, one JSON object a line, flushed as written) and `summary.json` at the end,
//! also when the run fails. Agent events also carry `t_run_s`: when they happened on this
//! computer's clock (from the agent's clock and its estimated offset), seconds since the record
//! started, so one timeline spans every computer.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use serde::Serialize;

pub struct Record {
    pub dir: PathBuf,
    file: Mutex<BufWriter<File>>,
    start: Instant,
    /// This computer's clock at `start` (UNIX s).
    pub start_unix: f64,
}

impl Record {
    pub fn create(root: &Path, run: &str) -> std::io::Result<Record> {
        let dir = root.join(run);
        std::fs::create_dir_all(&dir)?;
        let file = File::create(dir.join("events.jsonl"))?;
        Ok(Record {
            dir,
            file: Mutex::new(BufWriter::new(file)),
            start: Instant::now(),
            start_unix: hand_agent::agent::clock_s(),
        })
    }

    /// Appends `{"t_wall_s": .., "what": .., "data": ..}` and flushes.
    pub fn log<T: Serialize>(&self, what: &str, data: &T) {
        self.log_at(what, data, None)
    }

    /// [`Record::log`] with the time it happened on this computer's clock (UNIX s), if known.
    pub fn log_at<T: Serialize>(&self, what: &str, data: &T, at_unix: Option<f64>) {
        let mut line = serde_json::json!({
            "t_wall_s": self.start.elapsed().as_secs_f64(),
            "what": what,
            "data": data,
        });
        if let Some(t) = at_unix {
            line["t_run_s"] = serde_json::json!(t - self.start_unix);
        }
        let mut f = self.file.lock().unwrap_or_else(|e| e.into_inner());
        let _ = writeln!(f, "{line}");
        let _ = f.flush();
    }

    pub fn summary<T: Serialize>(&self, s: &T) -> std::io::Result<()> {
        std::fs::write(self.dir.join("summary.json"), serde_json::to_vec_pretty(s)?)
    }
}
