//! The orchestrator's own arm path (not the simulator's copy of it) fills its record's gaps from
//! the arm agents' event logs, and names a gap it cannot fill: a simulated arm agent served on a
//! real zenoh session in this process, its events published before the orchestrator listened.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use agent_runtime::wire::ArmWire;
use orchestrator::arms::Arms;
use orchestrator::record::Record;
use protocol::arm::ArmCommand;
use protocol::ToAgent;

fn config_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config")
}

async fn reset(session: &zenoh::Session, k: u32) {
    let msg = ToAgent::new(format!("reset-{k}"), ArmCommand::Reset);
    let r =
        agent_runtime::client::command::<ArmWire>(session, "left", &msg, Duration::from_secs(3))
            .await
            .expect("the arm agent answers");
    assert!(r.ok, "{r:?}");
}

async fn seen(arms: &Arms) {
    let t0 = Instant::now();
    while arms.latest("left").is_none() {
        assert!(t0.elapsed() < Duration::from_secs(5), "no arm state");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[test]
fn arm_events_the_orchestrator_missed_are_read_back_and_a_gap_it_cannot_fill_is_named() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let session = zenoh::open(
            agent_runtime::net::ZenohOptions::default()
                .config()
                .unwrap(),
        )
        .await
        .unwrap();
        let opts = arm_agent::peer::ArmAgentOptions {
            embodiment_file: config_dir().join("embodiments/humanoid.toml"),
            config_dir: config_dir(),
            arm: "left".into(),
            backend: arm_agent::peer::Backend::Sim,
            time_scale: 1.0,
            zenoh: Default::default(),
            token: None,
            deadman_ms: 300,
            state_dir: None,
        };
        let (end_tx, end_rx) = tokio::sync::oneshot::channel::<()>();
        let agent = {
            let session = session.clone();
            tokio::spawn(async move {
                let end = async move {
                    let _ = end_rx.await;
                };
                arm_agent::peer::run_on(&session, opts, end).await
            })
        };
        // Three events (one per reset) that no orchestrator heard.
        let t0 = Instant::now();
        loop {
            let msg = ToAgent::new("status", ArmCommand::Status);
            let r = agent_runtime::client::command::<ArmWire>(
                &session,
                "left",
                &msg,
                Duration::from_millis(500),
            )
            .await;
            if r.is_ok_and(|r| r.ok) {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the arm agent never answered"
            );
        }
        for k in 1..=3 {
            reset(&session, k).await;
        }
        let root = std::env::temp_dir().join(format!("arm-gaps-{}", std::process::id()));
        let record = Arc::new(Record::create(&root, "run").unwrap());
        let arms = Arms::start(&session, record.clone()).await.unwrap();
        seen(&arms).await;
        let left: BTreeSet<String> = ["left".to_string()].into();
        let (gaps, recovered) = arms.finish(&left, &record, Duration::from_secs(3)).await;
        assert!(gaps.is_empty(), "{gaps:?}");
        assert_eq!(recovered, 3, "the three resets were read back");
        record.flush();
        let text = std::fs::read_to_string(root.join("run/events.jsonl")).unwrap();
        assert_eq!(text.matches("arm_event_recovered").count(), 3, "{text}");

        // Another listener that missed them too, and the agent gone before it could ask: the
        // gap is named, with why, not filled with nothing.
        let record2 = Arc::new(Record::create(&root, "run2").unwrap());
        let late = Arms::start(&session, record2.clone()).await.unwrap();
        seen(&late).await;
        let _ = end_tx.send(());
        let _ = agent.await;
        let (gaps, recovered) = late
            .finish(&left, &record2, Duration::from_millis(600))
            .await;
        assert_eq!(recovered, 0);
        assert_eq!(gaps.len(), 1, "{gaps:?}");
        assert_eq!(gaps[0].hand, "arm:left");
        assert!(gaps[0].why.contains("could not be read"), "{gaps:?}");
        let _ = std::fs::remove_dir_all(&root);
    });
}
