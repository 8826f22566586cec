//! R3, serial robustness: bus transactions (7-servo sync-read of position/speed/load, then a
//! 7-servo sync-write, then a single read) over the in-memory bus with bit errors both ways on
//! the line. Counts panics, transactions that failed and how (typed), retries, frames rejected
//! for their checksum, and frames accepted whose content was wrong (a checksum collision: the
//! one-byte Feetech checksum cannot catch every multi-bit error). The servos hold still, so any
//! position that differs from the servo's register was a corrupted frame that got through.
//! Run: `cargo bench -p hand-agent --bench ber` (BENCH_N transactions, default 1 000 000).

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use feetech::table::{addr, decode_sign_magnitude, position_write, u16_le, Feedback};
use feetech::{BusError, FeetechBus, ServoBus};
use hand_agent::backend;
use hand_agent::clock::SimClock;
use hand_agent::sim::bank::Noise;
use hand_agent::sim::MemoryLink;
use tasks::HandConfig;

fn main() {
    let n: u64 = std::env::var("BENCH_N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let ber = 1e-3;
    let retries = 3;
    let cfg = HandConfig::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/hands/left.toml"
    ))
    .expect("hand config");
    let mut bank = backend::sim_bank(&cfg, None);
    bank.noise = Noise {
        ber,
        seed: 7,
        ..Default::default()
    };
    let bank = Arc::new(Mutex::new(bank));
    let clock = SimClock::new();
    let mut bus = FeetechBus::new(
        MemoryLink::new(bank.clone(), clock),
        Duration::from_millis(20),
        retries,
    );
    let ids: Vec<u8> = (0..7).collect();
    // The truth: torque is off, the servos stay where they are.
    let truth: Vec<i32> = {
        let b = bank.lock().unwrap();
        ids.iter()
            .map(|&id| {
                let r = &b.servo(id).unwrap().regs;
                let a = addr::PRESENT_POSITION as usize;
                decode_sign_magnitude(u16_le(&r[a..a + 2]), 15)
            })
            .collect()
    };
    let items: Vec<(u8, Vec<u8>)> = ids
        .iter()
        .zip(&truth)
        .map(|(&id, &p)| (id, position_write(0, p, 0, 0).to_vec()))
        .collect();
    let (mut ok, mut panics, mut wrong) = (0u64, 0u64, 0u64);
    let mut failures: BTreeMap<String, u64> = BTreeMap::new();
    let t0 = Instant::now();
    for i in 0..n {
        let r = catch_unwind(AssertUnwindSafe(|| -> Result<u64, BusError> {
            let mut bad = 0;
            match i % 3 {
                0 => {
                    let replies = bus.sync_read(Feedback::ADDR, Feedback::LEN, &ids)?;
                    for (k, r) in replies.iter().enumerate() {
                        match r {
                            Some(s) => match Feedback::parse(&s.params) {
                                Some(f) if f.position == truth[k] => {}
                                _ => bad += 1,
                            },
                            None => {
                                return Err(BusError::Silent {
                                    ids: vec![ids[k]],
                                    attempts: retries + 1,
                                })
                            }
                        }
                    }
                }
                1 => bus.sync_write(addr::ACCELERATION, 7, &items)?,
                _ => {
                    let s = bus.read(ids[(i / 3) as usize % 7], addr::PRESENT_POSITION, 2)?;
                    let p = decode_sign_magnitude(u16_le(&s.params), 15);
                    if p != truth[(i / 3) as usize % 7] {
                        bad += 1;
                    }
                }
            }
            Ok(bad)
        }));
        match r {
            Ok(Ok(bad)) => {
                ok += 1;
                wrong += bad;
            }
            Ok(Err(e)) => {
                let kind = match e {
                    BusError::Silent { attempts, .. } => {
                        format!("silent after {attempts} attempts")
                    }
                    BusError::BadReply { .. } => "bad reply".into(),
                    BusError::Io { .. } => "I/O".into(),
                    BusError::Open { .. } => "open".into(),
                };
                *failures.entry(kind).or_default() += 1;
            }
            Err(_) => panics += 1,
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    let s = bus.stats();
    let flipped = bank.lock().unwrap().bits_flipped;
    println!("R3: {n} transactions over the in-memory bus at BER {ber:e} both ways, {retries} retries ({wall:.1} s)");
    println!("| transactions | succeeded | failed (typed) | panics | bits flipped | frames rejected (checksum) | garbage bytes skipped | retries | wrong values accepted |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let failed: u64 = failures.values().sum();
    println!(
        "| {n} | {ok} | {failed} | {panics} | {flipped} | {} | {} | {} | {wrong} |",
        s.bad_checksums, s.garbage_bytes, s.retries
    );
    for (k, v) in &failures {
        println!("  failed: {v} x {k}");
    }
    assert_eq!(panics, 0, "a transaction panicked");
}
