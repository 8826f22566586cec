//! Servo models as data. The SCS/STS/HLS servos this driver speaks to share one control table
//! ([`crate::table::addr`]): the same addresses, sizes and encodings for every register the
//! driver reads or writes. What differs between two models is data, held here: the number a
//! servo reports at address 3, its resolution, and what word 44 means (goal torque on HLS, goal
//! time on STS). Code that needs a model's behaviour reads these fields; nothing branches on a
//! model's name.

use crate::table::{encode_sign_magnitude, position_write};

/// What the 2-byte word at address 44 holds on a model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Word44 {
    /// Goal torque, 0..=1000 of stall (HLS): each move carries its own effort limit, and 0
    /// means the servo will not move.
    GoalTorque,
    /// Goal time in ms (STS): 0 moves at the goal speed; effort is limited only by the torque
    /// limit at address 48.
    GoalTime,
}

/// One servo model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Model {
    /// The model's name as Feetech writes it.
    pub name: &'static str,
    /// What the servo reports at address 3 (2 bytes, little-endian).
    pub number: u16,
    /// Encoder counts per output revolution.
    pub counts_per_rev: u32,
    /// What word 44 holds.
    pub word_44: Word44,
    /// Stall torque at the rated voltage, N·m (for diagnoses: what an effort cap can apply).
    pub stall_torque_nm: f64,
    /// Where the figures come from.
    pub source: &'static str,
}

/// The Cartesian Hand's servo. Its model number is in none of our references: this is the
/// number the hand's emulator reports, and a scan names any other number.
pub const HL3915: Model = Model {
    name: "HL-3915",
    number: 0x0F33,
    counts_per_rev: 4096,
    word_44: Word44::GoalTorque,
    stall_torque_nm: 1.39,
    source: "number: the hand's emulator (none published); torque: the hand's measured peak stall",
};

/// The servo of common open-source arms (SO-100/SO-101, Koch): STS series, 12-bit encoder.
pub const STS3215: Model = Model {
    name: "STS3215",
    number: 777,
    counts_per_rev: 4096,
    word_44: Word44::GoalTime,
    stall_torque_nm: 1.9,
    source: "number: Feetech's model table (as its SDK and LeRobot read it); torque: 19.5 kg·cm at 7.4 V",
};

/// Every model this crate knows.
pub const MODELS: [&Model; 2] = [&HL3915, &STS3215];

impl Model {
    /// The known model that reports `number`.
    pub fn from_number(number: u16) -> Option<&'static Model> {
        MODELS.into_iter().find(|m| m.number == number)
    }

    /// The known model called `name` (case and `-` ignored: `sts3215`, `HL-3915`).
    pub fn from_name(name: &str) -> Option<&'static Model> {
        let norm = |s: &str| s.to_ascii_lowercase().replace('-', "");
        MODELS.into_iter().find(|m| norm(m.name) == norm(name))
    }

    /// A reported model number in words: `an STS3215 (model 777)`, `model 0x1234 (unknown)`.
    pub fn describe(number: u16) -> String {
        match Model::from_number(number) {
            Some(m) => format!("an {} (model {})", m.name, m.number),
            None => format!("model {number:#06x} (unknown)"),
        }
    }

    /// The 7-byte block written from address 41 for one move: acceleration, goal position,
    /// word 44, goal speed. `torque` (0..=1000) goes into word 44 where it is a goal torque;
    /// where it is a goal time, word 44 is 0 (move at the goal speed) and the effort must be set
    /// with the torque limit (address 48).
    pub fn goal_block(&self, acc: u8, position: i32, torque: u16, speed: i32) -> [u8; 7] {
        match self.word_44 {
            Word44::GoalTorque => position_write(acc, position, torque, speed),
            Word44::GoalTime => {
                let p = encode_sign_magnitude(position, 15).to_le_bytes();
                let s = encode_sign_magnitude(speed, 15).to_le_bytes();
                [acc, p[0], p[1], 0, 0, s[0], s[1]]
            }
        }
    }

    /// Degrees per encoder count.
    pub fn degrees_per_count(&self) -> f64 {
        360.0 / f64::from(self.counts_per_rev)
    }
}

impl std::fmt::Display for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} (model {})", self.name, self.number)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::{decode_sign_magnitude, u16_le};

    #[test]
    fn numbers_and_names_find_their_models_and_nothing_else() {
        assert_eq!(Model::from_number(777), Some(&STS3215));
        assert_eq!(Model::from_number(0x0F33), Some(&HL3915));
        assert_eq!(Model::from_number(1284), None);
        assert_eq!(Model::from_name("sts3215"), Some(&STS3215));
        assert_eq!(Model::from_name("HL-3915"), Some(&HL3915));
        assert_eq!(Model::from_name("hl3915"), Some(&HL3915));
        assert_eq!(Model::from_name("scs0009"), None);
        assert_eq!(Model::describe(777), "an STS3215 (model 777)");
        assert_eq!(Model::describe(0x1234), "model 0x1234 (unknown)");
    }

    #[test]
    fn the_models_differ_only_in_word_44_and_their_figures() {
        // Same resolution: a position means the same on both.
        assert_eq!(HL3915.counts_per_rev, STS3215.counts_per_rev);
        assert!((STS3215.degrees_per_count() - 0.087_890_625).abs() < 1e-12);
        // The block from 41 is laid out alike: acceleration, position and speed in the same
        // bytes with the same encodings; only word 44 holds something else.
        for (acc, pos, torque, speed) in [
            (0, 0, 0, 0),
            (20, -1234, 600, 800),
            (254, 4095, 1000, -3000),
        ] {
            let h = HL3915.goal_block(acc, pos, torque, speed);
            let s = STS3215.goal_block(acc, pos, torque, speed);
            assert_eq!((h[0], &h[1..3], &h[5..7]), (s[0], &s[1..3], &s[5..7]));
            assert_eq!(decode_sign_magnitude(u16_le(&s[1..3]), 15), pos);
            assert_eq!(decode_sign_magnitude(u16_le(&s[5..7]), 15), speed);
            assert_eq!(u16_le(&h[3..5]), torque, "HLS: word 44 is the goal torque");
            assert_eq!(
                u16_le(&s[3..5]),
                0,
                "STS: word 44 is the goal time, 0 = at goal speed"
            );
        }
    }
}
