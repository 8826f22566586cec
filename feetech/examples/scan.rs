//! Scans a Feetech bus: every ID that answers, its model, position, voltage, temperature and
//! faults, and any clash (two servos on one ID).
//!
//! ```text
//! cargo run -p feetech --example scan -- /dev/ttyUSB0 [--baud 1000000] [--ids 0-253] [--model sts3215] [--pty]
//! ```
//!
//! `--model` names the model every servo should be (a servo of another is a problem); `--pty`
//! opens a pseudo-terminal (an emulator) without tuning it as a USB adapter. Exits 0 when every
//! servo that answered is fine, 1 when one needs attention or none answered, 2 on bad
//! arguments, 3 when the bus cannot be used.

use std::process::ExitCode;
use std::time::Duration;

use feetech::scan::{scan, LISTEN, MAX_ID};
use feetech::{FeetechBus, Model, SerialLink};

struct Args {
    port: String,
    baud: u32,
    ids: (u8, u8),
    model: Option<&'static Model>,
    pty: bool,
}

fn parse(mut it: impl Iterator<Item = String>) -> Result<Args, String> {
    let mut port = None;
    let mut a = Args {
        port: String::new(),
        baud: 1_000_000,
        ids: (0, MAX_ID),
        model: None,
        pty: false,
    };
    while let Some(arg) = it.next() {
        let mut value = |flag: &str| it.next().ok_or(format!("{flag} needs a value"));
        match arg.as_str() {
            "--baud" => {
                let v = value("--baud")?;
                a.baud = v
                    .parse()
                    .map_err(|_| format!("--baud {v}: not a baud rate"))?;
            }
            "--ids" => {
                let v = value("--ids")?;
                let (lo, hi) = v.split_once('-').unwrap_or((&v, &v));
                let id = |s: &str| {
                    s.parse::<u8>().ok().filter(|&i| i <= MAX_ID).ok_or(format!(
                        "--ids {v}: IDs are 0..={MAX_ID}, as LO-HI or one ID"
                    ))
                };
                a.ids = (id(lo)?, id(hi)?);
                if a.ids.0 > a.ids.1 {
                    return Err(format!("--ids {v}: the first ID is above the last"));
                }
            }
            "--model" => {
                let v = value("--model")?;
                let known: Vec<&str> = feetech::model::MODELS.iter().map(|m| m.name).collect();
                a.model = Some(Model::from_name(&v).ok_or(format!(
                    "--model {v}: not a known model ({})",
                    known.join(", ")
                ))?);
            }
            "--pty" => a.pty = true,
            "-h" | "--help" => return Err(String::new()),
            s if s.starts_with('-') => return Err(format!("{s}: not an option")),
            s if port.is_none() => port = Some(s.to_string()),
            s => return Err(format!("{s}: only one port is scanned at a time")),
        }
    }
    a.port = port.ok_or("which serial port? (e.g. /dev/ttyUSB0)")?;
    Ok(a)
}

fn main() -> ExitCode {
    let a = match parse(std::env::args().skip(1)) {
        Ok(a) => a,
        Err(why) => {
            if !why.is_empty() {
                eprintln!("error: {why}");
            }
            eprintln!("usage: scan PORT [--baud B] [--ids LO-HI] [--model NAME] [--pty]");
            return ExitCode::from(2);
        }
    };
    let link = if a.pty {
        SerialLink::open(&a.port, a.baud)
    } else {
        SerialLink::open_adapter(&a.port, a.baud)
    };
    let link = match link {
        Ok(l) => l,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(3);
        }
    };
    for t in &link.tuning {
        println!("{}: {t}", a.port);
    }
    let mut bus = FeetechBus::new(link, Duration::from_millis(10), 2);
    let found = match scan(&mut bus, a.ids.0..=a.ids.1, LISTEN, a.model) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(3);
        }
    };
    for f in &found {
        let model = f.model.map_or("?".to_string(), Model::describe);
        let pos = f.position.map_or("?".to_string(), |p| p.to_string());
        let volt = f.voltage_v.map_or("?".to_string(), |v| format!("{v:.1} V"));
        let temp = f
            .temperature_c
            .map_or("?".to_string(), |t| format!("{t} °C"));
        println!("ID {:3}: {model}, position {pos}, {volt}, {temp}", f.id);
        if let Some(p) = &f.problem {
            println!("        problem: {p}");
        }
    }
    let problems = found.iter().filter(|f| f.problem.is_some()).count();
    println!(
        "{} servo(s) answered on IDs {}..={}, {problems} need attention",
        found.len(),
        a.ids.0,
        a.ids.1
    );
    if found.is_empty() || problems > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    }
}
