//! Contact-aware control on the in-memory simulated bus (virtual time): the contact rule,
//! standing orders, homing, refusals and faults. Success is read from the simulated world's
//! state (the bank's joint physics), not only from what the controller reports.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use feetech::Fault;
use hand_agent::backend::{self, AnyHand};
use hand_agent::clock::Clock;
use hand_agent::control::{ControlError, JointMove, MoveOutcome};
use hand_agent::sim::{ServoBank, SimHandParams};
use tasks::{Calibration, HandConfig, HandError};

fn cfg() -> HandConfig {
    HandConfig::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/hands/left.toml"
    ))
    .unwrap()
}

fn cal(c: &HandConfig) -> Calibration {
    backend::calibration(c).unwrap().unwrap()
}

/// A connected hand on a simulated bank; `tweak` edits the world first.
fn sim(tweak: impl FnOnce(&mut SimHandParams, &mut ServoBank)) -> (AnyHand, Arc<Mutex<ServoBank>>) {
    let c = cfg();
    let mut p = backend::sim_params(&c, Some(&cal(&c)));
    let mut bank = ServoBank::new();
    tweak(&mut p, &mut bank);
    bank.add_hand(&p);
    let bank = Arc::new(Mutex::new(bank));
    let hand = backend::connect_sim(&c, bank.clone()).unwrap();
    (hand, bank)
}

fn homed(
    tweak: impl FnOnce(&mut SimHandParams, &mut ServoBank),
) -> (AnyHand, Arc<Mutex<ServoBank>>) {
    let (mut h, b) = sim(tweak);
    h.home().unwrap();
    (h, b)
}

/// The world's truth: joint position of servo `id` in mm.
fn world_mm(bank: &Arc<Mutex<ServoBank>>, id: u8) -> f64 {
    bank.lock().unwrap().servo(id).unwrap().joint.state.x_mm
}

#[test]
fn startup_writes_the_goal_before_enabling_torque() {
    let (mut h, bank) = sim(|_, _| {});
    let before: Vec<f64> = (0..7).map(|id| world_mm(&bank, id)).collect();
    h.hold(Duration::from_secs(1)).unwrap();
    for id in 0..7u8 {
        let after = world_mm(&bank, id);
        assert!(
            (after - before[id as usize]).abs() < 0.05,
            "servo {id} moved {} -> {after}",
            before[id as usize]
        );
        let regs = bank.lock().unwrap().servo(id).unwrap().regs;
        assert_eq!(
            u16::from_le_bytes([regs[48], regs[49]]),
            800,
            "torque limit lowered"
        );
    }
}

#[test]
fn out_of_travel_is_refused_before_any_byte_is_sent() {
    let (mut h, _) = homed(|_, _| {});
    let tx = h.bus().stats().tx_bytes;
    let e = h
        .execute(&[
            JointMove::free(1, 30.0, 20.0, 300),
            JointMove::free(0, 52.5, 20.0, 300),
        ])
        .unwrap_err();
    assert!(
        matches!(
            e,
            ControlError::Refused(HandError::OutOfTravel { joint: 0, .. })
        ),
        "{e}"
    );
    let e = h
        .execute(&[JointMove::free(1, 30.0, 90.0, 300)])
        .unwrap_err();
    assert!(
        matches!(e, ControlError::Refused(HandError::Speed { .. })),
        "{e}"
    );
    let e = h
        .execute(&[JointMove::free(1, 30.0, 20.0, 950)])
        .unwrap_err();
    assert!(
        matches!(e, ControlError::Refused(HandError::Effort { .. })),
        "{e}"
    );
    assert_eq!(h.bus().stats().tx_bytes, tx, "nothing was written");
}

#[test]
fn moves_before_homing_are_refused() {
    let (mut h, _) = sim(|_, _| {});
    assert!(matches!(
        h.execute(&[JointMove::free(1, 30.0, 20.0, 300)]),
        Err(ControlError::NotHomed(_))
    ));
}

#[test]
fn free_move_reaches_its_goal_and_keeps_a_standing_order() {
    let (mut h, bank) = homed(|_, _| {});
    let out = h
        .execute(&[
            JointMove::free(1, 50.0, 40.0, 300),
            JointMove::free(2, 10.0, 40.0, 300),
        ])
        .unwrap();
    for (j, o) in &out {
        let target = if *j == 1 { 50.0 } else { 10.0 };
        assert!(
            matches!(o, MoveOutcome::Reached { at_mm } if (at_mm - target).abs() <= 1.0),
            "{o:?}"
        );
    }
    h.hold(Duration::from_secs(2)).unwrap();
    assert!(
        (world_mm(&bank, 1) - 50.0).abs() < 1.0,
        "world: {}",
        world_mm(&bank, 1)
    );
    let z = h.zero().unwrap();
    assert_eq!(
        h.orders()[1].goal,
        h.spec().mm_to_counts(1, 50.0, z[1]),
        "the goal is still commanded"
    );
}

#[test]
fn free_move_speed_is_respected() {
    let (mut h, _) = homed(|_, _| {});
    h.execute(&[JointMove::free(1, 5.0, 60.0, 300)]).unwrap();
    let t0 = h.clock().now();
    h.execute(&[JointMove::free(1, 55.0, 25.0, 300)]).unwrap();
    let dt = (h.clock().now() - t0).as_secs_f64();
    // 50 mm at 25 mm/s: 2 s, plus the settling of the last millimetre and one tick
    assert!((1.9..2.4).contains(&dt), "{dt} s");
}

#[test]
fn probe_stops_on_contact_and_measures_the_width() {
    let (mut h, bank) = homed(|_, _| {});
    bank.lock().unwrap().place_between_jaws(0, 30.0, 400.0);
    let out = h.execute(&[JointMove::probe(0, 0.0, 20.0, 300)]).unwrap();
    let MoveOutcome::Contact { at_mm } = out[0].1 else {
        panic!("{out:?}")
    };
    let width = tasks::hand::jaw_opening_mm(at_mm);
    // a stiff object: squeezed (cap - friction)/k = 0.08 mm per side
    assert!((width - 30.0).abs() < 0.3, "felt {width} mm");
    // the standing order is a bounded bite 2 mm past contact
    let z = h.zero().unwrap()[0];
    let bite = h.spec().counts_to_mm(0, h.orders()[0].goal, z);
    assert!(
        (at_mm - bite - 2.0).abs() < 0.05,
        "bite goal {bite} vs contact {at_mm}"
    );
    h.hold(Duration::from_secs(5)).unwrap();
    assert!(
        (world_mm(&bank, 0) - at_mm).abs() < 0.2,
        "grasp held in the world"
    );
}

#[test]
fn probe_that_finds_nothing_has_failed() {
    let (mut h, _) = homed(|_, _| {});
    let e = h
        .execute(&[JointMove::probe(0, 5.0, 30.0, 300)])
        .unwrap_err();
    assert!(matches!(e, ControlError::NoContact { joint: 0, .. }), "{e}");
}

#[test]
fn free_move_that_stalls_is_a_fault_and_closing_jaws_keep_squeezing() {
    let (mut h, bank) = homed(|_, _| {});
    bank.lock().unwrap().place_between_jaws(4, 20.0, 200.0);
    let e = h
        .execute(&[
            JointMove::free(4, 2.0, 20.0, 300),
            JointMove::free(1, 60.0, 5.0, 300),
        ])
        .unwrap_err();
    let ControlError::Stalled {
        joint: 4, at_mm, ..
    } = e
    else {
        panic!("{e}")
    };
    assert!((at_mm - 10.0).abs() < 0.5, "{at_mm}");
    let z = h.zero().unwrap();
    assert_eq!(
        h.orders()[4].goal,
        h.spec().mm_to_counts(4, 2.0, z[4]),
        "jaw keeps closing on the object"
    );
    let q1 = h.spec().counts_to_mm(1, h.orders()[1].goal, z[1]);
    assert!(
        q1 < 60.0 - 5.0,
        "the slide stopped where it was ({q1} mm), not at its target"
    );
    h.hold(Duration::from_secs(1)).unwrap();
    assert!((world_mm(&bank, 4) - 10.0).abs() < 0.5, "object still held");
}

#[test]
fn overload_trip_is_reported_and_the_other_grasp_stays_held() {
    let c = cfg();
    let mut spec = c.spec.clone();
    spec.control.bite_mm = 10.0; // a goal deep inside the object, as the facts file warns
    let mut bank = ServoBank::new();
    bank.add_hand(&backend::sim_params(&c, Some(&cal(&c))));
    bank.place_between_jaws(0, 30.0, 80.0);
    bank.place_between_jaws(4, 34.0, 80.0);
    let bank = Arc::new(Mutex::new(bank));
    let clock = hand_agent::clock::SimClock::new();
    let bus = feetech::FeetechBus::new(
        hand_agent::sim::MemoryLink::new(bank.clone(), clock.clone()),
        Duration::from_millis(10),
        2,
    );
    let mut h = hand_agent::control::Hand::connect(
        spec,
        Some(cal(&c)),
        bus,
        clock,
        tasks::config::BackendKind::Simulated,
    )
    .unwrap();
    h.home().unwrap();
    let out = h
        .execute(&[
            JointMove::probe(0, 0.0, 20.0, 550),
            JointMove::probe(4, 0.0, 20.0, 300),
        ])
        .unwrap();
    let aux_contact = out.iter().find(|(j, _)| *j == 4).unwrap().1.at_mm();
    let aux_order = h.orders()[4];
    let t0 = h.clock().now();
    let e = h.hold(Duration::from_secs(10)).unwrap_err();
    let tripped_after = (h.clock().now() - t0).as_secs_f64();
    let ControlError::ServoFault {
        joint: 0,
        id: 0,
        faults,
    } = e
    else {
        panic!("{e}")
    };
    assert!(faults.contains(Fault::Overload), "{faults}");
    assert!(
        (2.0..4.0).contains(&tripped_after),
        "tripped after {tripped_after} s of holding"
    );
    assert_eq!(
        h.orders()[4],
        aux_order,
        "the aux grasp's standing order is untouched"
    );
    assert!(
        (world_mm(&bank, 4) - aux_contact).abs() < 0.3,
        "aux still grips in the world"
    );
}

#[test]
fn a_dead_bus_is_a_fault_in_the_tick_that_finds_it() {
    let (mut h, bank) = homed(|_, _| {});
    h.hold(Duration::from_millis(200)).unwrap();
    let t0 = h.clock().now();
    for s in bank.lock().unwrap().servos.iter_mut() {
        s.silent = true;
    }
    let e = h.hold(Duration::from_secs(5)).unwrap_err();
    let after = (h.clock().now() - t0).as_secs_f64();
    assert!(matches!(e, ControlError::DeadBus { .. }), "{e}");
    // Silent through the bus's retries in one sync-read: typed at once, not half a second later.
    assert!(after < 0.1, "{after}");
}

#[test]
fn a_silent_servo_is_named() {
    let (mut h, bank) = homed(|_, _| {});
    bank.lock().unwrap().servo_mut(5).unwrap().silent = true;
    let e = h.hold(Duration::from_secs(5)).unwrap_err();
    assert!(
        matches!(
            e,
            ControlError::ServoSilent {
                joint: 5,
                id: 5,
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn a_missing_servo_stops_the_connection() {
    let c = cfg();
    let mut bank = backend::sim_bank(&c, None);
    bank.servo_mut(3).unwrap().silent = true;
    let e = backend::connect_sim(&c, Arc::new(Mutex::new(bank)))
        .err()
        .unwrap();
    assert!(
        matches!(&e, ControlError::NotFound { missing, .. } if missing == &vec![3]),
        "{e}"
    );
}

#[test]
fn two_hands_on_one_bus_are_refused() {
    let c = cfg();
    let mut bank = backend::sim_bank(&c, None);
    let mut other = backend::sim_params(&c, None);
    other.first_id = 7;
    bank.add_hand(&other);
    let e = backend::connect_sim(&c, Arc::new(Mutex::new(bank)))
        .err()
        .unwrap();
    assert!(
        matches!(&e, ControlError::ForeignServos { others, .. } if others == &(7..14).collect::<Vec<u8>>()),
        "{e}"
    );
}

#[test]
fn homing_resolves_whole_turns_and_refuses_a_stop_off_the_calibration() {
    let (mut h, _) = sim(|p, _| p.raw_zero[1] += 4096);
    let homed = h.home().unwrap();
    assert_eq!(homed[1].turns_vs_calibration, Some(1));
    assert!(
        homed.iter().all(|j| j.residual_mm.unwrap().abs() < 0.1),
        "{homed:?}"
    );

    let (mut h, _) = sim(|p, _| p.raw_zero[2] += 163); // 2 mm off: not a whole turn
    let e = h.home().unwrap_err();
    assert!(
        matches!(e, ControlError::HomingMismatch { joint: 2, residual_mm } if (residual_mm.abs() - 2.0).abs() < 0.1),
        "{e}"
    );
}

#[test]
fn homing_is_repeatable_and_parks_at_mid_travel() {
    let mut zeros = vec![];
    for start in [
        [30.0, 20.0, 24.0, 12.0, 28.0, 22.0, 18.0],
        [50.0, 60.0, 3.0, 40.0, 5.0, 1.0, 64.0],
    ] {
        let (mut h, bank) = sim(|p, _| p.initial_mm = start);
        h.home().unwrap();
        zeros.push(h.zero().unwrap());
        let mid = [26.0, 32.5, 32.5, 26.0, 26.0, 32.5, 32.5];
        for id in 0..7u8 {
            let tol = h.spec().joints[id as usize].tolerance_mm;
            assert!(
                (world_mm(&bank, id) - mid[id as usize]).abs() <= tol + 0.1,
                "joint {id} parked at {}",
                world_mm(&bank, id)
            );
        }
    }
    for (j, (a, b)) in zeros[0].iter().zip(&zeros[1]).enumerate() {
        let d = f64::from((a - b).abs()) / 81.49;
        assert!(d <= 0.07, "joint {j}: zeros differ by {d} mm");
    }
}

#[test]
fn simulated_hands_never_write_the_calibration() {
    let (h, _) = homed(|_, _| {});
    let file = std::env::temp_dir().join(format!("never-{}.toml", std::process::id()));
    let e = h.save_calibration(&file).unwrap_err();
    assert!(e.to_string().contains("refusing"), "{e}");
    assert!(!file.exists());
}

/// One sync-read lost on the line with its retries (a USB adapter's hiccup) ends a plain
/// homing with a dead bus; homing at start homes again and succeeds. A bus that stays silent
/// still ends it, after at most `HOMING_ATTEMPTS` tries.
#[test]
fn homing_at_start_rides_out_one_lost_read_but_not_a_dead_bus() {
    let c = cfg();
    let lost = 1 + c.spec.bus.retries;
    let (mut h, bank) = sim(|_, _| {});
    h.hold(Duration::from_millis(100)).unwrap();
    bank.lock().unwrap().blackout = lost;
    let e = h.home().unwrap_err();
    assert!(matches!(e, ControlError::DeadBus { .. }), "{e}");

    let (mut h, bank) = sim(|_, _| {});
    h.hold(Duration::from_millis(100)).unwrap();
    bank.lock().unwrap().blackout = lost;
    h.home_at_start().unwrap();
    assert!(h.positions_mm().is_ok(), "homed");
    assert_eq!(bank.lock().unwrap().blackout, 0, "the lost read happened");

    let (mut h, bank) = sim(|_, _| {});
    for s in bank.lock().unwrap().servos.iter_mut() {
        s.silent = true;
    }
    let t0 = h.clock().now();
    let e = h.home_at_start().unwrap_err();
    assert!(matches!(e, ControlError::DeadBus { .. }), "{e}");
    assert!(
        (h.clock().now() - t0).as_secs_f64() < c.spec.control.dead_bus_s,
        "a dead bus is not waited out"
    );
}
