//! The run record: `runs/<id>/events.jsonl` (every command, reply, event, node state change and
//! agent state change, one JSON object a line, flushed as written) and `summary.json` at the end,
//! also when the run fails.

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
        })
    }

    /// Appends `{"t_wall_s": .., "what": .., "data": ..}` and flushes.
    pub fn log<T: Serialize>(&self, what: &str, data: &T) {
        let line = serde_json::json!({
            "t_wall_s": self.start.elapsed().as_secs_f64(),
            "what": what,
            "data": data,
        });
        let mut f = self.file.lock().unwrap();
        let _ = writeln!(f, "{line}");
        let _ = f.flush();
    }

    pub fn summary<T: Serialize>(&self, s: &T) -> std::io::Result<()> {
        std::fs::write(self.dir.join("summary.json"), serde_json::to_vec_pretty(s)?)
    }
}
