//! Bus-cycle benchmark: one 7-servo sync-read (position, speed, load) plus one sync-write of
//! the 7-byte position/torque/speed block, the control loop's work per tick. All in one run:
//! - this project's driver over the pty emulator (real pseudo-terminal, `serialport`), with where
//!   its time goes, and over the in-memory bus;
//! - the official Feetech Python SDK (`ftservo-python-sdk`, `tests/python/feetech_sdk.py`) over
//!   the same emulator, when a Python with it is found ($CARTESIAN_PYTHON, else `.ci/venv`);
//! - the driver over the emulator paced to a 1 Mbaud wire (`--pace wire`), against the wire time
//!   the model gives, and the share of a 50 Hz tick it takes;
//! - how much faster than real time the simulated hand's 50 Hz control runs.
//!
//! Run: `cargo bench -p hand-agent --bench bus_cycle` (BENCH_SECS per measurement, default 3).

use std::io;
use std::path::PathBuf;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use feetech::codec::Instruction;
use feetech::table::{addr, position_write};
use feetech::{FeetechBus, Link, SerialLink, ServoBus};
use hand_agent::backend;
use hand_agent::clock::SimClock;
use hand_agent::emulator::{EmulatorThread, Pace};
use hand_agent::sim::MemoryLink;
use hand_agent::sim::{wire, ServoBank};
use tasks::HandConfig;

fn cycle<B: ServoBus>(bus: &mut B, ids: &[u8], items: &[(u8, Vec<u8>)]) {
    let r = bus
        .sync_read(addr::PRESENT_POSITION, 6, ids)
        .expect("sync read");
    assert!(r.iter().all(Option::is_some), "a servo stayed silent");
    bus.sync_write(addr::ACCELERATION, 7, items)
        .expect("sync write");
}

/// A link that times each of its operations.
struct Timed<L> {
    inner: L,
    send: Duration,
    recv: Duration,
    flush: Duration,
    calls: [u64; 3],
}

impl<L: Link> Timed<L> {
    fn new(inner: L) -> Self {
        Timed {
            inner,
            send: Duration::ZERO,
            recv: Duration::ZERO,
            flush: Duration::ZERO,
            calls: [0; 3],
        }
    }
}

impl<L: Link> Link for Timed<L> {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        let t = Instant::now();
        let r = self.inner.send(bytes);
        self.send += t.elapsed();
        self.calls[0] += 1;
        r
    }
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        let t = Instant::now();
        let r = self.inner.recv(buf, timeout);
        self.recv += t.elapsed();
        self.calls[1] += 1;
        r
    }
    fn flush_input(&mut self) -> io::Result<()> {
        let t = Instant::now();
        let r = self.inner.flush_input();
        self.flush += t.elapsed();
        self.calls[2] += 1;
        r
    }
    fn name(&self) -> String {
        self.inner.name()
    }
}

struct Figures {
    rate: f64,
    p50_us: f64,
    p99_us: f64,
    bytes: f64,
}

/// Runs cycles for about `secs` after a warm-up.
fn measure<L: Link>(
    bus: &mut FeetechBus<L>,
    ids: &[u8],
    items: &[(u8, Vec<u8>)],
    secs: f64,
) -> Figures {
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
    let p = |q: f64| tasks::stats::percentile(&lat, q * 100.0);
    Figures {
        rate: n / wall,
        p50_us: p(0.5),
        p99_us: p(0.99),
        bytes,
    }
}

/// The Python with the Feetech SDK, or why there is none.
fn sdk_python() -> Result<PathBuf, String> {
    let python = std::env::var_os("CARTESIAN_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../.ci/venv/bin/python").into());
    let ok = Command::new(&python)
        .args(["-c", "import scservo_sdk"])
        .output()
        .map_err(|e| format!("{}: {e}", python.display()))?;
    if !ok.status.success() {
        return Err(format!(
            "{} has no scservo_sdk (pip install ftservo-python-sdk==2.0.1; .ci/run makes one)",
            python.display()
        ));
    }
    Ok(python)
}

/// The SDK's cycles/s over `link` for `secs`, or why it did not run.
fn sdk_rate(link: &std::path::Path, first_id: u8, secs: f64) -> Result<f64, String> {
    let python = sdk_python()?;
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/python/feetech_sdk.py"
    );
    let out = Command::new(python)
        .arg(script)
        .arg("bench")
        .arg(link)
        .arg(first_id.to_string())
        .arg(secs.to_string())
        .output()
        .map_err(|e| e.to_string())?;
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(text.trim())
        .map_err(|e| format!("{e}: {text} {}", String::from_utf8_lossy(&out.stderr)))?;
    v["cycles_per_s"]
        .as_f64()
        .ok_or_else(|| format!("the SDK said {v}"))
}

/// Microseconds the bank alone takes to answer one cycle's bytes (the emulator's compute).
fn bank_share_us(bank: &mut ServoBank, ids: &[u8], items: &[(u8, Vec<u8>)]) -> f64 {
    let read = Instruction::SyncRead {
        addr: addr::PRESENT_POSITION,
        len: 6,
        ids: ids.to_vec(),
    }
    .encode();
    let write = Instruction::SyncWrite {
        addr: addr::ACCELERATION,
        len: 7,
        items: items.to_vec(),
    }
    .encode();
    let n = 20_000;
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(bank.handle_bytes(&read));
        std::hint::black_box(bank.handle_bytes(&write));
    }
    t.elapsed().as_secs_f64() * 1e6 / f64::from(n)
}

fn main() {
    let cfg = HandConfig::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/hands/left.toml"
    ))
    .unwrap();
    let cal = backend::calibration(&cfg).unwrap();
    let ids: Vec<u8> = cfg.spec.servo_ids().to_vec();
    let first = cfg.spec.first_id;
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
    let m = measure(&mut mem, &ids, &items, secs);

    // The driver, then the SDK, over one unpaced emulator.
    let link = std::env::temp_dir().join(format!("bench-bus-{}.pty", std::process::id()));
    let emu = EmulatorThread::spawn(&link, backend::sim_bank(&cfg, cal.as_ref())).unwrap();
    let serial = SerialLink::open(&link.to_string_lossy(), 1_000_000).unwrap();
    let mut pty = FeetechBus::new(Timed::new(serial), Duration::from_millis(20), 0);
    let before = (pty.link().send, pty.link().recv, pty.link().flush);
    let calls0 = pty.link().calls;
    let p = measure(&mut pty, &ids, &items, secs);
    let l = pty.link();
    let cycles = p.rate * secs;
    let per = |d: Duration, d0: Duration| (d - d0).as_secs_f64() * 1e6 / cycles;
    let (send_us, recv_us, flush_us) = (
        per(l.send, before.0),
        per(l.recv, before.1),
        per(l.flush, before.2),
    );
    let calls: Vec<f64> = (0..3)
        .map(|i| (l.calls[i] - calls0[i]) as f64 / cycles)
        .collect();
    drop(pty);
    let sdk = sdk_rate(&link, first, secs);
    emu.stop().unwrap();
    let bank_us = bank_share_us(&mut backend::sim_bank(&cfg, cal.as_ref()), &ids, &items);

    // The driver over the emulator paced to the wire.
    let link_w = std::env::temp_dir().join(format!("bench-bus-wire-{}.pty", std::process::id()));
    let emu_w =
        EmulatorThread::spawn_paced(&link_w, backend::sim_bank(&cfg, cal.as_ref()), Pace::Wire)
            .unwrap();
    let serial = SerialLink::open(&link_w.to_string_lossy(), 1_000_000).unwrap();
    let mut paced = FeetechBus::new(serial, Duration::from_millis(20), 0);
    let w = measure(&mut paced, &ids, &items, secs);
    // The seed's hardware figure: a 7-servo sync-read of 6 bytes alone.
    let mut reads = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs.min(1.0) {
        let t = Instant::now();
        let r = paced
            .sync_read(addr::PRESENT_POSITION, 6, &ids)
            .expect("sync read");
        assert!(r.iter().all(Option::is_some));
        reads.push(t.elapsed().as_secs_f64() * 1e6);
    }
    reads.sort_by(f64::total_cmp);
    let read_p50 = tasks::stats::percentile(&reads, 50.0);
    drop(paced);
    emu_w.stop().unwrap();

    // Wire time of a cycle: its bytes at 10 bits each at 1 Mbaud, plus each reply's processing
    // time (the model's; return delay 0).
    let wire_us = wire::bytes_s(p.bytes.round() as usize, 1_000_000) * 1e6
        + ids.len() as f64 * wire::PROCESSING_S * 1e6;
    let bytes_us = p.bytes * 10.0;
    println!(
        "bus cycle = 7-servo sync-read (6 bytes each) + 7-servo sync-write (7 bytes each), {:.0} bytes on the wire",
        p.bytes
    );
    println!(
        "{:<34} {:>10} {:>9} {:>9}",
        "bus", "cycles/s", "p50 us", "p99 us"
    );
    let row = |name: &str, f: &Figures| {
        println!(
            "{:<34} {:>10.0} {:>9.1} {:>9.1}",
            name, f.rate, f.p50_us, f.p99_us
        );
    };
    row("driver, pty emulator", &p);
    match &sdk {
        Ok(rate) => println!(
            "{:<34} {:>10.0} {:>9.1} {:>9}",
            "Feetech Python SDK, same emulator",
            rate,
            1e6 / rate,
            "-"
        ),
        Err(why) => println!("Feetech Python SDK: skipped: {why}"),
    }
    row("driver, in-memory bus", &m);
    row("driver, emulator paced to the wire", &w);
    println!(
        "{:<34} {:>10.0} {:>9.1} {:>9}",
        "wire model (1 Mbaud + processing)",
        1e6 / wire_us,
        wire_us,
        "-"
    );
    if let Ok(rate) = &sdk {
        println!(
            "driver / SDK over the same emulator: {:.2}x (target >= 3x: {})",
            p.rate / rate,
            if p.rate / rate >= 3.0 {
                "met"
            } else {
                "NOT met"
            }
        );
    }
    let off = (w.p50_us - wire_us) / wire_us * 100.0;
    println!(
        "paced: driver p50 {:.1} us vs wire {:.1} us: {:+.1} % (target within 5 %: {}); bytes alone {:.0} us",
        w.p50_us,
        wire_us,
        off,
        if off.abs() <= 5.0 { "met" } else { "NOT met" },
        bytes_us
    );
    let seed_us = 1470.0;
    let read_off = (read_p50 - seed_us) / seed_us * 100.0;
    println!(
        "paced: a 7-servo sync-read alone, p50 {:.1} us vs the hardware's 1470 us: {:+.1} % (target within 15 %: {}; the model gives {:.1} us)",
        read_p50,
        read_off,
        if read_off.abs() <= 15.0 { "met" } else { "NOT met" },
        wire::sync_read_s(ids.len(), 6, 1_000_000) * 1e6
    );
    println!(
        "50 Hz tick budget: a paced cycle takes {:.1} % of the 20 ms tick ({:.1} ms headroom)",
        w.p50_us / 20_000.0 * 100.0,
        (20_000.0 - w.p99_us) / 1000.0
    );
    println!(
        "where a pty cycle's {:.1} us go (means): send {:.1} ({:.1} writes), recv {:.1} ({:.1} reads: waiting on the emulator and the pty), input flush {:.1} ({:.2} calls), protocol in the driver {:.1}; of the wait, the emulator's bank computes {:.1}",
        1e6 / p.rate,
        send_us,
        calls[0],
        recv_us,
        calls[1],
        flush_us,
        calls[2],
        1e6 / p.rate - send_us - recv_us - flush_us,
        bank_us
    );

    // The simulated hand under 50 Hz control: simulated seconds per wall second.
    let bank = Arc::new(Mutex::new(backend::sim_bank(&cfg, cal.as_ref())));
    let mut hand = backend::connect_sim(&cfg, bank).unwrap();
    let t0 = Instant::now();
    hand.hold(Duration::from_secs(60)).unwrap();
    let wall = t0.elapsed().as_secs_f64();
    println!("simulated hand, 50 Hz control with 1 ms physics: 60 s of hand time in {:.3} s wall = {:.0}x real time", wall, 60.0 / wall);
}
