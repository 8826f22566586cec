//! Bus-cycle benchmark: one 7-servo sync-read (position, speed, load) plus one sync-write of
//! the 7-byte position/torque/speed block, the control loop's work per tick. Measured over the
//! pty emulator (real pseudo-terminal, `serialport`) and over the in-memory bus, printed next to
//! the time the same bytes need on a 1 Mbaud wire. Also: how much faster than real time the
//! simulated hand's 50 Hz control runs. Run: `cargo bench -p hand-agent --bench bus_cycle`.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hand_agent::backend;
use hand_agent::bus::{FeetechBus, Link, MemoryLink, SerialLink, ServoBus};
use hand_agent::clock::SimClock;
use hand_agent::emulator::EmulatorThread;
use hand_agent::feetech::table::{addr, position_write};
use tasks::config::BackendKind;
use tasks::HandConfig;

fn cycle<B: ServoBus>(bus: &mut B, ids: &[u8], items: &[(u8, Vec<u8>)]) {
    let r = bus
        .sync_read(addr::PRESENT_POSITION, 6, ids)
        .expect("sync read");
    assert!(r.iter().all(Option::is_some), "a servo stayed silent");
    bus.sync_write(addr::ACCELERATION, 7, items)
        .expect("sync write");
}

/// Runs cycles for about `secs`; returns (cycles/s, µs per cycle p50, p99, bytes per cycle).
fn measure<L: Link>(
    bus: &mut FeetechBus<L>,
    ids: &[u8],
    items: &[(u8, Vec<u8>)],
    secs: f64,
) -> (f64, f64, f64, f64) {
    for _ in 0..200 {
        cycle(bus, ids, items);
    }
    let s0 = bus.stats();
    let mut lat = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs {
        let t = Instant::now();
        cycle(bus, ids, items);
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let wall = t0.elapsed().as_secs_f64();
    let s1 = bus.stats();
    assert_eq!(s1.retries, s0.retries, "no retries during the measurement");
    let n = lat.len() as f64;
    let bytes = (s1.tx_bytes - s0.tx_bytes + s1.rx_bytes - s0.rx_bytes) as f64 / n;
    lat.sort_by(f64::total_cmp);
    let p = |q: f64| lat[((lat.len() - 1) as f64 * q) as usize];
    (n / wall, p(0.5), p(0.99), bytes)
}

fn main() {
    let cfg = HandConfig::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/hands/left.toml"
    ))
    .unwrap();
    let cal = backend::calibration(&cfg).unwrap();
    let ids: Vec<u8> = cfg.spec.servo_ids().to_vec();
    let items: Vec<(u8, Vec<u8>)> = ids
        .iter()
        .map(|&id| (id, position_write(0, 2048, 300, 1000).to_vec()))
        .collect();
    let secs = std::env::var("BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3.0);

    let bank = Arc::new(Mutex::new(backend::sim_bank(&cfg, cal.as_ref())));
    let mut mem = FeetechBus::new(
        MemoryLink::new(bank, SimClock::new()),
        Duration::from_millis(20),
        0,
    );
    let (m_rate, m50, m99, bytes) = measure(&mut mem, &ids, &items, secs);

    let link = std::env::temp_dir().join(format!("bench-bus-{}.pty", std::process::id()));
    let emu = EmulatorThread::spawn(&link, backend::sim_bank(&cfg, cal.as_ref())).unwrap();
    let serial =
        SerialLink::open(&link.to_string_lossy(), 1_000_000, BackendKind::Emulated).unwrap();
    let mut pty = FeetechBus::new(serial, Duration::from_millis(20), 0);
    let (p_rate, p50, p99, pbytes) = measure(&mut pty, &ids, &items, secs);
    emu.stop().unwrap();

    // Wire time: 10 bits per byte (8N1) at 1 Mbit/s, no return delay.
    let wire_us = bytes * 10.0 / 1.0;
    println!("bus cycle = 7-servo sync-read (6 bytes each) + 7-servo sync-write (7 bytes each), {bytes:.0} bytes on the wire");
    println!(
        "{:<18} {:>12} {:>12} {:>12} {:>14}",
        "bus", "cycles/s", "p50 us", "p99 us", "vs 1 Mbaud wire"
    );
    println!(
        "{:<18} {:>12.0} {:>12.1} {:>12.1} {:>13.2}x",
        "pty emulator",
        p_rate,
        p50,
        p99,
        wire_us / p50
    );
    println!(
        "{:<18} {:>12.0} {:>12.1} {:>12.1} {:>13.2}x",
        "in-memory",
        m_rate,
        m50,
        m99,
        wire_us / m50
    );
    println!(
        "{:<18} {:>12.0} {:>12.1} {:>12} {:>14}",
        "1 Mbaud wire",
        1e6 / wire_us,
        wire_us,
        "-",
        "1.00x"
    );
    assert_eq!(bytes, pbytes, "same bytes on both buses");

    // The simulated hand under 50 Hz control: simulated seconds per wall second.
    let bank = Arc::new(Mutex::new(backend::sim_bank(&cfg, cal.as_ref())));
    let mut hand = backend::connect_sim(&cfg, bank).unwrap();
    let t0 = Instant::now();
    hand.hold(Duration::from_secs(60)).unwrap();
    let wall = t0.elapsed().as_secs_f64();
    println!("simulated hand, 50 Hz control with 1 ms physics: 60 s of hand time in {:.3} s wall = {:.0}x real time", wall, 60.0 / wall);
    println!(
        "target: >= 5000 cycles/s over the pty: {}",
        if p_rate >= 5000.0 { "met" } else { "NOT met" }
    );
}
