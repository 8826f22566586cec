//! Wire JSON: every message kind decoded, and commands put through the agent's static checks
//! (object, procedure, parameter ranges, success criteria, joint limits). Nothing may panic.
#![no_main]
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use tasks::protocol::{self, AgentEvent, AgentState, Command, EStop, Heartbeat, RunControl, ToAgent};

fn ctx() -> &'static (tasks::HandConfig, tasks::object::Library) {
    static C: OnceLock<(tasks::HandConfig, tasks::object::Library)> = OnceLock::new();
    C.get_or_init(|| {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let cfg = tasks::HandConfig::load(dir.join("hands/left.toml")).expect("hand");
        let lib = tasks::object::Library::load(&dir, &cfg.spec).expect("library");
        (cfg, lib)
    })
}

fuzz_target!(|data: &[u8]| {
    let _ = protocol::decode::<Heartbeat>(data);
    let _ = protocol::decode::<EStop>(data);
    let _ = protocol::decode::<RunControl>(data);
    let _ = protocol::decode::<AgentState>(data);
    let _ = protocol::decode::<AgentEvent>(data);
    if let Ok(m) = protocol::decode::<ToAgent>(data) {
        let (cfg, lib) = ctx();
        match &m.command {
            Command::RunProcedure(req) => {
                let _ = hand_agent::agent::prepare(cfg, lib, req);
            }
            Command::Move { joint, target_mm, speed_mm_s, effort, .. } => {
                let _ = cfg.spec.check_move(*joint, *target_mm, *speed_mm_s, *effort);
            }
            _ => {}
        }
        let _ = protocol::encode(&m);
    }
});
