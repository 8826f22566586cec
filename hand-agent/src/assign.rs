//! The guided `assign-ids` of a new hand: one servo connected at a time, [`plan_joint`] decides
//! from a bus scan what to do with it. Feetech's [`feetech::scan`] does the scanning and the ID
//! writes; the tests here run both on the simulated bus.

use feetech::model::HL3915;
use feetech::scan::Found;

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
        [f] if f.model != Some(HL3915.number) => JointPlan::Refused(format!(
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
    use crate::clock::SimClock;
    use crate::sim::{MemoryLink, SimBus};
    use crate::sim::{ServoBank, SimHandParams};
    use feetech::scan::{scan, set_id, SetIdError, LISTEN};
    use feetech::{addr, FeetechBus};
    use std::sync::{Arc, Mutex};
    use std::time::Duration;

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
        let found = scan(&mut b, 0..=12, LISTEN, Some(&HL3915)).unwrap();
        let ids: Vec<u8> = found.iter().map(|f| f.id).collect();
        assert_eq!(ids, (0..=10).collect::<Vec<_>>());
        for f in &found {
            if (4..=6).contains(&f.id) {
                assert!(f.clash(), "{f:?}");
                assert!(f.problem.as_ref().unwrap().contains("ID clash"), "{f:?}");
                assert_eq!(f.model, None);
            } else {
                assert!(!f.clash(), "{f:?}");
                assert_eq!(f.model, Some(HL3915.number));
                assert!(f.voltage_v.is_some_and(|v| v > 5.0), "{f:?}");
                assert!(f.problem.is_none(), "{f:?}");
            }
        }
    }

    #[test]
    fn set_id_identifies_first_writes_and_checks_and_refuses_what_it_cannot_know() {
        let (mut b, bank) = bus(hands(&[0]));
        set_id(&mut b, 6, 20, LISTEN, &HL3915).unwrap();
        let ids: Vec<u8> = scan(&mut b, 0..=30, LISTEN, Some(&HL3915))
            .unwrap()
            .iter()
            .map(|f| f.id)
            .collect();
        assert_eq!(ids, [0, 1, 2, 3, 4, 5, 20]);
        assert!(matches!(
            set_id(&mut b, 6, 21, LISTEN, &HL3915),
            Err(SetIdError::Absent(6))
        ));
        assert!(matches!(
            set_id(&mut b, 0, 1, LISTEN, &HL3915),
            Err(SetIdError::Taken(1))
        ));
        assert!(matches!(
            set_id(&mut b, 0, 254, LISTEN, &HL3915),
            Err(SetIdError::Range(254))
        ));
        assert!(matches!(
            set_id(&mut b, 3, 3, LISTEN, &HL3915),
            Err(SetIdError::Same(3))
        ));
        // A servo of another model is never written to.
        {
            let mut k = bank.lock().unwrap();
            let s = k.servo_mut(2).unwrap();
            s.regs[addr::MODEL as usize] = 0x09;
        }
        let e = set_id(&mut b, 2, 22, LISTEN, &HL3915).unwrap_err();
        assert!(matches!(e, SetIdError::Model { id: 2, .. }), "{e}");
        assert_eq!(bank.lock().unwrap().servo(2).unwrap().id(), 2, "untouched");
        let found = scan(&mut b, 2..=2, LISTEN, Some(&HL3915)).unwrap();
        assert!(
            found[0]
                .problem
                .as_ref()
                .unwrap()
                .contains("not an HL-3915"),
            "{found:?}"
        );
        // A servo of a known other model is named: an STS3215 (model 777) on the hand's bus.
        {
            let mut k = bank.lock().unwrap();
            let s = k.servo_mut(2).unwrap();
            let [lo, hi] = feetech::model::STS3215.number.to_le_bytes();
            s.regs[addr::MODEL as usize] = lo;
            s.regs[addr::MODEL as usize + 1] = hi;
        }
        let found = scan(&mut b, 2..=2, LISTEN, Some(&HL3915)).unwrap();
        let problem = found[0].problem.as_deref().unwrap_or_default();
        assert!(
            problem.starts_with("an STS3215 (model 777) is not an HL-3915"),
            "{problem}"
        );
        let e = set_id(&mut b, 2, 22, LISTEN, &HL3915)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("is an STS3215 (model 777), not an HL-3915"),
            "{e}"
        );
        // Scanned for an STS3215, it is fine.
        let found = scan(&mut b, 2..=2, LISTEN, Some(&feetech::model::STS3215)).unwrap();
        assert_eq!(found[0].problem, None, "{found:?}");
        // A silent servo is not found.
        bank.lock().unwrap().servo_mut(3).unwrap().silent = true;
        assert!(scan(&mut b, 3..=3, LISTEN, Some(&HL3915))
            .unwrap()
            .is_empty());
        let (mut b, _) = bus(hands(&[0, 4]));
        assert!(matches!(
            set_id(&mut b, 5, 30, LISTEN, &HL3915),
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
        let hl = HL3915.number;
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
