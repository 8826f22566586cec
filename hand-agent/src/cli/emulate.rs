//! `hand-agent demo` and `hand-agent emulate`: the grasp demo on a simulated or emulated bus,
//! and the servo-bus emulator on a pseudo-terminal until a signal.

use super::*;

pub(super) fn demo(
    config: Option<&Path>,
    bus: BusKind,
    hold: f64,
    json: Option<&Path>,
) -> Result<()> {
    if !(hold.is_finite() && (0.0..=3600.0).contains(&hold)) {
        bail!("--hold {hold}: must be between 0 and 3600 seconds");
    }
    let (cfg, cal) = load(config)?;
    let world = DemoWorld::default();
    let mut bank = backend::sim_bank(&cfg, cal.as_ref());
    world.place(&mut bank, cfg.spec.first_id);
    let wall = Instant::now();
    let mut emu = None;
    let mut hand: AnyHand = match bus {
        BusKind::Sim => backend::connect_sim(&cfg, Arc::new(Mutex::new(bank)))?,
        BusKind::Pty => {
            let link =
                std::env::temp_dir().join(format!("hand-agent-demo-{}.pty", std::process::id()));
            let e = EmulatorThread::spawn(&link, bank)?;
            let h = backend::connect_serial(&cfg, &link, BackendKind::Emulated)?;
            emu = Some(e);
            h
        }
    };
    out!(
        "hand `{}`: servo IDs {}..={} found on the {} bus; torque limit {}",
        cfg.spec.name,
        cfg.spec.first_id,
        cfg.spec.first_id + 6,
        match bus {
            BusKind::Sim => "simulated in-memory",
            BusKind::Pty => "pty-emulated serial",
        },
        cfg.spec.torque_limit
    );
    out!(
        "world: {:.1} mm tube body between the base jaws, {:.1} mm cap between the aux jaws",
        world.base_width_mm,
        world.aux_width_mm
    );
    let r = grasp_sequence(&mut hand, Duration::from_secs_f64(hold)).context("demo sequence")?;
    print_report(&r, &world);
    out!(
        "bus: {} transactions, {} retries, {} timeouts, {} bytes out, {} bytes in; {} ticks over {:.2} s hand time, {:.2} s wall time",
        r.bus.transactions, r.bus.retries, r.bus.timeouts, r.bus.tx_bytes, r.bus.rx_bytes, r.ticks, r.hand_time_s,
        wall.elapsed().as_secs_f64()
    );
    if let Some(p) = json {
        std::fs::write(p, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    drop(hand);
    if let Some(e) = emu {
        e.stop()?;
    }
    Ok(())
}

pub(super) fn print_report(r: &GraspReport, w: &DemoWorld) {
    let turns: Vec<String> = r
        .calibration_turns
        .iter()
        .map(|t| t.map_or("-".into(), |t| format!("{t:+}")))
        .collect();
    out!(
        "homed: zero counts {:?} (turns vs calibration: {})",
        r.zero_raw,
        turns.join(" ")
    );
    out!(
        "base jaw (q0): contact at {:.2} mm -> felt width {:.2} mm (object {:.1} mm, squeezed at effort {})",
        r.base_contact_mm,
        r.base_width_mm(),
        w.base_width_mm,
        GRASP_EFFORT
    );
    out!(
        "aux jaw (q4):  contact at {:.2} mm -> felt width {:.2} mm (object {:.1} mm)",
        r.aux_contact_mm,
        r.aux_width_mm(),
        w.aux_width_mm
    );
    out!(
        "held {:.1} s on standing orders: q0 {:.2} mm, q4 {:.2} mm",
        r.hold_s,
        r.base_after_hold_mm,
        r.aux_after_hold_mm
    );
}

pub(super) static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: nix::libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// The emulated hands' first IDs, and whether they may overlap (a rehearsed ID clash).
pub(super) struct Hands<'a> {
    pub(super) first_ids: &'a [u8],
    pub(super) allow_clash: bool,
    pub(super) pace: emulator::Pace,
}

pub(super) fn emulate(
    link: &Path,
    config: Option<&Path>,
    hands: Hands<'_>,
    objects: &[(u8, f64)],
    stiffness: f64,
    silent: &[u8],
    noise: Noise,
) -> Result<()> {
    let Hands {
        first_ids,
        allow_clash,
        pace,
    } = hands;
    let (cfg, cal) = load(config)?;
    let mut bank = ServoBank::new();
    let firsts = if first_ids.is_empty() {
        vec![cfg.spec.first_id]
    } else {
        first_ids.to_vec()
    };
    for &first in &firsts {
        let mut p = backend::sim_params(&cfg, cal.as_ref());
        p.first_id = first;
        bank.add_hand(&p);
    }
    let mut ids: Vec<u8> = bank.servos.iter().map(|s| s.id()).collect();
    ids.sort_unstable();
    if ids.windows(2).any(|w| w[0] == w[1]) {
        if !allow_clash {
            bail!("two emulated hands share servo IDs: {firsts:?} overlap (--allow-clash to rehearse an ID clash)");
        }
        eprintln!("hand-agent emulate: hands {firsts:?} overlap: those IDs answer twice");
    }
    for &(id, w) in objects {
        if bank.servo(id).is_none() {
            bail!("--object {id}={w}: no emulated servo has ID {id}");
        }
        bank.place_between_jaws(id, w, stiffness);
    }
    for &id in silent {
        bank.servo_mut(id)
            .with_context(|| format!("--silent {id}: no such servo"))?
            .silent = true;
    }
    bank.noise = noise;
    for sig in [
        nix::sys::signal::Signal::SIGINT,
        nix::sys::signal::Signal::SIGTERM,
    ] {
        // SAFETY: the handler only stores to an atomic.
        unsafe { nix::sys::signal::signal(sig, nix::sys::signal::SigHandler::Handler(on_signal)) }?;
    }
    let mut pty = Pty::open(link)?;
    out!(
        "emulating {} HLS servos (IDs {:?}) on {} -> {}{}",
        ids.len(),
        ids,
        pty.device.display(),
        link.display(),
        match pace {
            emulator::Pace::Instant => String::new(),
            emulator::Pace::Wire => format!(", paced to a {} baud wire", bank.line_baud()),
        }
    );
    use std::io::Write;
    std::io::stdout().flush()?;
    let bank = Mutex::new(bank);
    emulator::serve(&mut pty, &bank, &STOP, pace)?;
    let b = bank.lock().unwrap_or_else(|e| e.into_inner());
    eprintln!(
        "emulator stopped: {} instructions handled, {} malformed dropped",
        b.handled, b.malformed
    );
    Ok(())
}
