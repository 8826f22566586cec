//! Wire JSON: every message kind decoded, and commands put through the agents' static checks
//! (a hand's object, procedure, parameter ranges, success criteria, joint limits; an arm's
//! trajectory against the Panda's limits, and sampled). Nothing may panic.
#![no_main]
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use protocol::{self, AgentEvent, AgentState, Command, EStop, Heartbeat, RunControl, ToAgent};

fn ctx() -> &'static (tasks::HandConfig, tasks::object::Library) {
    static C: OnceLock<(tasks::HandConfig, tasks::object::Library)> = OnceLock::new();
    C.get_or_init(|| {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let cfg = tasks::HandConfig::load(dir.join("hands/left.toml")).expect("hand");
        let lib = tasks::object::Library::load(&dir, &cfg.spec).expect("library");
        (cfg, lib)
    })
}

fn panda() -> &'static arm_adapters::Arm {
    static A: OnceLock<arm_adapters::Arm> = OnceLock::new();
    A.get_or_init(|| {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let hands = vec!["left".to_string(), "right".to_string()];
        arm_adapters::Embodiment::load(dir.join("embodiments/panda.toml"), &hands)
            .expect("panda")
            .arms
            .remove(0)
    })
}

fuzz_target!(|data: &[u8]| {
    let _ = protocol::decode::<protocol::arm::ArmState>(data);
    let _ = protocol::decode::<protocol::arm::ArmEvent>(data);
    if let Ok(m) = protocol::decode::<protocol::arm::ToArm>(data) {
        use arm_adapters::trajectory::Motion;
        if let protocol::arm::ArmCommand::Follow { trajectory } = &m.command {
            let _ = trajectory.check(&panda().chain.joints);
            let _ = trajectory.sample(0.5);
            let _ = trajectory.waypoint_at(0.5);
        }
        let _ = protocol::encode(&m);
    }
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
