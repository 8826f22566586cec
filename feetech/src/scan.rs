//! Bring-up on a bus: [`scan`] (who answers, what they are, what they say) and [`set_id`]
//! (unlock the EEPROM, write the ID, lock it, check by ping). The decisions (what a clash is,
//! what may be written) are here over any [`Link`], so an in-memory bus tests them.

use std::time::Duration;

use serde::Serialize;

use crate::bus::{BusError, FeetechBus, Link, ServoBus};
use crate::codec::Instruction;
use crate::model::Model;
use crate::table::{addr, decode_sign_magnitude, u16_le, Faults};

/// IDs a servo may have (254 is broadcast, 255 a header byte).
pub const MAX_ID: u8 = 253;
/// How long a scan listens after each PING: a servo answers a PING within its return delay
/// (up to 0.5 ms) plus 6 bytes on the wire (0.6 ms at 115 200 baud).
pub const LISTEN: Duration = Duration::from_millis(4);

/// One ID that answered.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Found {
    pub id: u8,
    /// Replies to one PING: more than one, or garbled bytes, is an ID clash.
    pub replies: usize,
    pub garbled_bytes: u64,
    /// Read from the servo (None for a clash: the replies cannot be told apart).
    pub model: Option<u16>,
    pub position: Option<i32>,
    pub voltage_v: Option<f64>,
    pub temperature_c: Option<u8>,
    /// The status byte's fault bits, by name.
    pub faults: Vec<String>,
    /// Why this servo needs attention (a clash, another model, a fault), if it does.
    pub problem: Option<String>,
}

impl Found {
    pub fn clash(&self) -> bool {
        self.replies > 1 || self.garbled_bytes > 0
    }
}

/// Pings every ID in `ids` and reads what the servos that answer say about themselves. A servo
/// that is not of the `expected` model (when one is given) is a problem, named.
pub fn scan<L: Link>(
    bus: &mut FeetechBus<L>,
    ids: impl IntoIterator<Item = u8>,
    listen: Duration,
    expected: Option<&Model>,
) -> Result<Vec<Found>, BusError> {
    let mut out = vec![];
    for id in ids {
        let c = bus.census(id, listen)?;
        if c.replies.is_empty() && c.garbled_bytes == 0 {
            continue;
        }
        let mut f = Found {
            id,
            replies: c.replies.len(),
            garbled_bytes: c.garbled_bytes,
            model: None,
            position: None,
            voltage_v: None,
            temperature_c: None,
            faults: c
                .replies
                .first()
                .map(|s| fault_names(s.faults))
                .unwrap_or_default(),
            problem: None,
        };
        if f.clash() {
            f.problem = Some(format!(
                "ID clash: {} replies and {} garbled bytes to one PING; connect one servo at a time and give each its own ID (set-id)",
                f.replies, f.garbled_bytes
            ));
            out.push(f);
            continue;
        }
        let model = bus.read(id, addr::MODEL, 2).map(|s| u16_le(&s.params))?;
        let pos = bus.read(id, addr::PRESENT_POSITION, 2)?;
        let volt = bus.read(id, addr::VOLTAGE, 2)?;
        f.model = Some(model);
        f.position = Some(decode_sign_magnitude(u16_le(&pos.params), 15));
        f.voltage_v = volt.params.first().map(|v| f64::from(*v) / 10.0);
        f.temperature_c = volt.params.get(1).copied();
        if let Some(want) = expected.filter(|m| m.number != model) {
            f.problem = Some(format!(
                "{} is not an {want}: the figures for {} do not hold for it",
                Model::describe(model),
                want.name
            ));
        } else if !f.faults.is_empty() {
            f.problem = Some(format!("reports {}", f.faults.join(", ")));
        }
        out.push(f);
    }
    Ok(out)
}

fn fault_names(f: Faults) -> Vec<String> {
    f.list().iter().map(|x| x.to_string()).collect()
}

/// Why an ID change was refused or did not take.
#[derive(Debug, thiserror::Error)]
pub enum SetIdError {
    #[error("ID {0} is not a servo ID (0..={MAX_ID})")]
    Range(u8),
    #[error("from and to are both {0}")]
    Same(u8),
    #[error("no servo answers at ID {0}: nothing written")]
    Absent(u8),
    #[error("{0} servos answer at ID {1} (an ID clash): connect only the one to change; nothing written")]
    Clash(usize, u8),
    #[error("servo at ID {id} is {}, not an {}: nothing written (it is not the servo asked for)", Model::describe(*.model), .expected)]
    Model {
        id: u8,
        model: u16,
        expected: &'static Model,
    },
    #[error("ID {0} is taken by another servo on this bus: nothing written")]
    Taken(u8),
    #[error("wrote ID {to} to the servo at {from}, but {why}")]
    NotTaken { from: u8, to: u8, why: String },
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// Gives the servo at `from` the ID `to`: identified first (one servo answers at `from`, of the
/// `expected` model, and none at `to`), then EEPROM unlocked (register 55 = 0), ID written, EEPROM locked
/// again (at the new ID) and the change checked by PING (the new ID answers, the old does not).
/// Nothing is written to a servo that was not first identified.
pub fn set_id<L: Link>(
    bus: &mut FeetechBus<L>,
    from: u8,
    to: u8,
    listen: Duration,
    expected: &'static Model,
) -> Result<(), SetIdError> {
    for id in [from, to] {
        if id > MAX_ID {
            return Err(SetIdError::Range(id));
        }
    }
    if from == to {
        return Err(SetIdError::Same(from));
    }
    let c = bus.census(from, listen)?;
    match (c.replies.len(), c.garbled_bytes) {
        (0, 0) => return Err(SetIdError::Absent(from)),
        (1, 0) => {}
        (n, _) => return Err(SetIdError::Clash(n.max(2), from)),
    }
    let model = bus.read(from, addr::MODEL, 2).map(|s| u16_le(&s.params))?;
    if model != expected.number {
        return Err(SetIdError::Model {
            id: from,
            model,
            expected,
        });
    }
    let t = bus.census(to, listen)?;
    if !t.replies.is_empty() || t.garbled_bytes > 0 {
        return Err(SetIdError::Taken(to));
    }
    bus.write(from, addr::LOCK, &[0])?;
    // The reply to this write may come from the old ID or the new one: the PINGs below decide.
    bus.listen(
        &Instruction::Write {
            id: from,
            addr: addr::ID,
            data: vec![to],
        },
        &[from, to],
        listen,
    )?;
    let lock = bus.write(to, addr::LOCK, &[1]);
    let new = bus.census(to, listen)?;
    let old = bus.census(from, listen)?;
    let why = if new.replies.len() != 1 {
        Some(format!("{} servos answer at {to}", new.replies.len()))
    } else if !old.replies.is_empty() {
        Some(format!("a servo still answers at {from}"))
    } else {
        lock.err()
            .map(|e| format!("locking its EEPROM failed: {e}"))
    };
    match why {
        Some(why) => Err(SetIdError::NotTaken { from, to, why }),
        None => Ok(()),
    }
}
