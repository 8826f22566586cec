//! Bring-up tools for a new hand on its bus: `scan` (who answers, what they are, what they say),
//! `set-id` (unlock the EEPROM, write the ID, lock it, check by ping) and the guided
//! `assign-ids` (one servo connected at a time; [`plan_joint`] decides what to do with it). The decisions (what a
//! clash is, what may be written) are here over any [`Link`], so the in-memory bus tests them;
//! the binary opens the serial port.

use std::time::Duration;

use serde::Serialize;

use crate::bus::{BusError, FeetechBus, Link, ServoBus};
use crate::feetech::codec::Instruction;
use crate::feetech::table::{addr, decode_sign_magnitude, u16_le, Faults, MODEL_HL3915};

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

/// Pings every ID in `ids` and reads what the servos that answer say about themselves.
pub fn scan<L: Link>(
    bus: &mut FeetechBus<L>,
    ids: impl IntoIterator<Item = u8>,
    listen: Duration,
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
        if model != MODEL_HL3915 {
            f.problem = Some(format!(
                "model {model:#06x} is not an HL-3915 ({MODEL_HL3915:#06x}): the hand's figures do not hold for it"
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
    #[error("servo at ID {id} is model {model:#06x}, not an HL-3915: nothing written (it is not this hand's servo)")]
    Model { id: u8, model: u16 },
    #[error("ID {0} is taken by another servo on this bus: nothing written")]
    Taken(u8),
    #[error("wrote ID {to} to the servo at {from}, but {why}")]
    NotTaken { from: u8, to: u8, why: String },
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// Gives the servo at `from` the ID `to`: identified first (one servo answers at `from`, an
/// HL-3915, and none at `to`), then EEPROM unlocked (register 55 = 0), ID written, EEPROM locked
/// again (at the new ID) and the change checked by PING (the new ID answers, the old does not).
/// Nothing is written to a servo that was not first identified.
pub fn set_id<L: Link>(
    bus: &mut FeetechBus<L>,
    from: u8,
    to: u8,
    listen: Duration,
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
    if model != MODEL_HL3915 {
        return Err(SetIdError::Model { id: from, model });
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

/// What `assign-ids` does with the bus it found while one joint's servo should be connected.
#[derive(Debug, Clone, PartialEq)]
pub enum JointPlan {
    /// Exactly one servo, an HL-3915 without a clash: give it the joint's ID.
    Assign { from: u8, to: u8 },
    /// Exactly one servo and it already has the joint's ID.
    AlreadySet(u8),
    /// Nothing answered.
    NoneConnected,
    /// More than one ID answered: all but this joint's servo must be disconnected.
    Several(Vec<u8>),
    /// One ID answered but it cannot be given the joint's ID (a clash, another model).
    Refused(String),
}

/// Decides, from a scan of the whole bus, what to do for the joint whose ID is `target`.
/// Servos already given an earlier joint's ID (`done`) may stay connected (a daisy chain grows
/// one servo at a time); any other second servo is refused.
pub fn plan_joint(found: &[Found], target: u8, done: &[u8]) -> JointPlan {
    let new: Vec<&Found> = found.iter().filter(|f| !done.contains(&f.id)).collect();
    match new.as_slice() {
        [] if found.iter().any(|f| f.id == target) => JointPlan::AlreadySet(target),
        [] => JointPlan::NoneConnected,
        [f] if f.clash() => JointPlan::Refused(format!(
            "ID {} answers twice (two new servos share it): connect only this joint's servo",
            f.id
        )),
        [f] if f.model != Some(MODEL_HL3915) => JointPlan::Refused(format!(
            "the servo at ID {} is model {}, not an HL-3915: nothing written",
            f.id,
            f.model.map_or("unknown".to_string(), |m| format!("{m:#06x}"))
        )),
        [f] if f.id == target => JointPlan::AlreadySet(target),
        [f] if found.iter().any(|g| g.id == target) => JointPlan::Refused(format!(
            "ID {target} is already taken on this bus (by a servo of an earlier joint?): nothing written to ID {}",
            f.id
        )),
        [f] => JointPlan::Assign {
            from: f.id,
            to: target,
        },
        several => JointPlan::Several(several.iter().map(|f| f.id).collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::{MemoryLink, SimBus};
    use crate::clock::SimClock;
    use crate::sim::{ServoBank, SimHandParams};
    use std::sync::{Arc, Mutex};

    /// A bank with a hand at each first ID.
    fn hands(first: &[u8]) -> ServoBank {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let cfg = tasks::HandConfig::load(dir.join("hands/left.toml")).unwrap();
        let mut bank = ServoBank::new();
        for &f in first {
            let mut p = SimHandParams::from_spec(&cfg.spec, [2048; 7]);
            p.first_id = f;
            bank.add_hand(&p);
        }
        bank
    }

    fn bus(bank: ServoBank) -> (SimBus, Arc<Mutex<ServoBank>>) {
        let bank = Arc::new(Mutex::new(bank));
        let link = MemoryLink::new(bank.clone(), SimClock::new());
        (FeetechBus::new(link, Duration::from_millis(5), 1), bank)
    }

    #[test]
    fn a_scan_finds_seven_servos_reads_them_and_names_a_clash() {
        // Two hands at 0..6 and 4..10: IDs 4, 5 and 6 are on the bus twice.
        let (mut b, _) = bus(hands(&[0, 4]));
        let found = scan(&mut b, 0..=12, LISTEN).unwrap();
        let ids: Vec<u8> = found.iter().map(|f| f.id).collect();
        assert_eq!(ids, (0..=10).collect::<Vec<_>>());
        for f in &found {
            if (4..=6).contains(&f.id) {
                assert!(f.clash(), "{f:?}");
                assert!(f.problem.as_ref().unwrap().contains("ID clash"), "{f:?}");
                assert_eq!(f.model, None);
            } else {
                assert!(!f.clash(), "{f:?}");
                assert_eq!(f.model, Some(MODEL_HL3915));
                assert!(f.voltage_v.is_some_and(|v| v > 5.0), "{f:?}");
                assert!(f.problem.is_none(), "{f:?}");
            }
        }
    }

    #[test]
    fn set_id_identifies_first_writes_and_checks_and_refuses_what_it_cannot_know() {
        let (mut b, bank) = bus(hands(&[0]));
        set_id(&mut b, 6, 20, LISTEN).unwrap();
        let ids: Vec<u8> = scan(&mut b, 0..=30, LISTEN)
            .unwrap()
            .iter()
            .map(|f| f.id)
            .collect();
        assert_eq!(ids, [0, 1, 2, 3, 4, 5, 20]);
        assert!(matches!(
            set_id(&mut b, 6, 21, LISTEN),
            Err(SetIdError::Absent(6))
        ));
        assert!(matches!(
            set_id(&mut b, 0, 1, LISTEN),
            Err(SetIdError::Taken(1))
        ));
        assert!(matches!(
            set_id(&mut b, 0, 254, LISTEN),
            Err(SetIdError::Range(254))
        ));
        assert!(matches!(
            set_id(&mut b, 3, 3, LISTEN),
            Err(SetIdError::Same(3))
        ));
        // A servo of another model is never written to.
        {
            let mut k = bank.lock().unwrap();
            let s = k.servo_mut(2).unwrap();
            s.regs[addr::MODEL as usize] = 0x09;
        }
        let e = set_id(&mut b, 2, 22, LISTEN).unwrap_err();
        assert!(matches!(e, SetIdError::Model { id: 2, .. }), "{e}");
        assert_eq!(bank.lock().unwrap().servo(2).unwrap().id(), 2, "untouched");
        let found = scan(&mut b, 2..=2, LISTEN).unwrap();
        assert!(
            found[0]
                .problem
                .as_ref()
                .unwrap()
                .contains("not an HL-3915"),
            "{found:?}"
        );
        // A silent servo is not found.
        bank.lock().unwrap().servo_mut(3).unwrap().silent = true;
        assert!(scan(&mut b, 3..=3, LISTEN).unwrap().is_empty());
        let (mut b, _) = bus(hands(&[0, 4]));
        assert!(matches!(
            set_id(&mut b, 5, 30, LISTEN),
            Err(SetIdError::Clash(_, 5))
        ));
    }

    fn found(id: u8, model: u16, replies: usize) -> Found {
        Found {
            id,
            replies,
            garbled_bytes: 0,
            model: Some(model),
            position: Some(2048),
            voltage_v: Some(12.0),
            temperature_c: Some(28),
            faults: vec![],
            problem: None,
        }
    }

    #[test]
    fn a_joint_plan_assigns_only_one_new_hl3915() {
        let hl = MODEL_HL3915;
        assert_eq!(
            plan_joint(&[found(1, hl, 1)], 7, &[]),
            JointPlan::Assign { from: 1, to: 7 }
        );
        // Earlier joints' servos may stay on the chain.
        assert_eq!(
            plan_joint(&[found(1, hl, 1), found(7, hl, 1)], 8, &[7]),
            JointPlan::Assign { from: 1, to: 8 }
        );
        assert_eq!(
            plan_joint(&[found(7, hl, 1)], 7, &[]),
            JointPlan::AlreadySet(7)
        );
        assert_eq!(
            plan_joint(&[found(7, hl, 1)], 7, &[7]),
            JointPlan::AlreadySet(7)
        );
        assert_eq!(plan_joint(&[], 7, &[]), JointPlan::NoneConnected);
        assert_eq!(
            plan_joint(&[found(7, hl, 1)], 8, &[7]),
            JointPlan::NoneConnected
        );
        assert_eq!(
            plan_joint(&[found(1, hl, 1), found(2, hl, 1)], 7, &[]),
            JointPlan::Several(vec![1, 2])
        );
        assert!(
            matches!(plan_joint(&[found(1, hl, 2)], 7, &[]), JointPlan::Refused(w) if w.contains("answers twice"))
        );
        assert!(
            matches!(plan_joint(&[found(1, 0x0909, 1)], 7, &[]), JointPlan::Refused(w) if w.contains("not an HL-3915"))
        );
        // The target taken by a servo that is not an earlier joint's: refused, not overwritten.
        assert!(matches!(
            plan_joint(&[found(1, hl, 1), found(7, hl, 1)], 7, &[]),
            JointPlan::Several(_)
        ));
        assert!(matches!(
            plan_joint(&[found(1, hl, 1), found(7, hl, 1)], 7, &[8]),
            JointPlan::Several(_)
        ));
    }
}
