//! The arm moves while the hand holds: the arm's trajectory (as an arm agent follows it) is
//! stepped on the hand's own clock between control ticks, so the hand's standing orders keep
//! being written during the move, and the world says the object is still held when the arm
//! arrives.

use std::path::Path;
use std::sync::{Arc, Mutex};

use arm_adapters::trajectory::{of_plan, Motion};
use arm_adapters::{Embodiment, JointTrajectory};
use hand_agent::backend;
use hand_agent::clock::Clock;
use hand_agent::control::JointMove;
use hand_agent::eval::pads;
use hand_agent::sim::world::ObjectWorld;
use tasks::object::Library;
use tasks::HandConfig;

#[test]
fn a_grasp_is_held_on_standing_orders_while_the_arm_moves() {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let cfg = HandConfig::load(config.join("hands/left.toml")).unwrap();
    let lib = Library::load(&config, &cfg.spec).unwrap();
    let obj = lib
        .objects
        .iter()
        .find(|o| o.name == "glass_bottle_250ml")
        .unwrap()
        .clone();
    let cal = backend::calibration(&cfg).unwrap();
    let bank = Arc::new(Mutex::new(backend::sim_bank(&cfg, cal.as_ref())));
    let mut hand = backend::connect_sim(&cfg, bank.clone()).unwrap();
    hand.set_zero(cal.unwrap().zero_counts);
    hand.execute(&[
        JointMove::free(0, 52.0, 40.0, 300),
        JointMove::free(4, 52.0, 40.0, 300),
    ])
    .unwrap();
    bank.lock()
        .unwrap()
        .place_object(cfg.spec.first_id, ObjectWorld::new(obj, pads(&cfg)));
    // Grasp the body with the base gripper (the bottle is 450 g).
    hand.execute(&[JointMove::probe(0, 0.0, 20.0, 450)])
        .unwrap();
    hand.hold(std::time::Duration::from_millis(500)).unwrap();
    assert!(
        bank.lock()
            .unwrap()
            .world(cfg.spec.first_id)
            .unwrap()
            .lifted
    );

    let emb =
        Embodiment::load(config.join("embodiments/panda.toml"), &["left".to_string()]).unwrap();
    let arm = &emb.arms[0];
    let target = [0.4, -0.3, 0.1, -2.0, 0.2, 1.9, 0.6];
    let motion = of_plan(&JointTrajectory::plan(
        &arm.chain,
        &arm.home,
        &target,
        arm.speed_scale,
    ));
    motion.check(&arm.chain.joints).unwrap();
    let t0 = hand.clock().now().as_secs_f64();
    let d = motion.duration_s();
    assert!(d > 1.0, "a real move: {d} s");
    let writes0 = hand.bus().stats().tx_bytes;
    let ticks0 = hand.ticks();
    loop {
        hand.tick().unwrap(); // re-sends every standing order
        let t = hand.clock().now().as_secs_f64() - t0;
        let (q, _) = motion.sample(t).unwrap();
        if t >= d {
            assert!(q.iter().zip(&target).all(|(a, b)| (a - b).abs() < 1e-12));
            break;
        }
    }
    let ticks = hand.ticks() - ticks0;
    assert!(
        ticks as f64 >= d * 50.0 * 0.95,
        "{ticks} ticks over {d} s at 50 Hz"
    );
    assert!(hand.bus().stats().tx_bytes > writes0);
    let w = bank.lock().unwrap();
    let w = w.world(cfg.spec.first_id).unwrap();
    assert!(
        w.lifted && !w.dropped,
        "still held after the move: {:?}",
        w.events
    );
}
