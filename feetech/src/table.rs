//! The HLS control table (register addresses and sizes), sign-magnitude encoding, the status
//! error bits as typed faults, and helpers for the multi-byte values the driver writes and reads.

/// Register addresses (facts file). Multi-byte values are little-endian.
pub mod addr {
    pub const MODEL: u8 = 3; // 2
    pub const ID: u8 = 5; // 1
    pub const BAUD: u8 = 6; // 1
    pub const RETURN_DELAY: u8 = 7; // 1, 2 us units
    pub const MIN_ANGLE: u8 = 9; // 2
    pub const MAX_ANGLE: u8 = 11; // 2
    pub const MAX_TEMPERATURE: u8 = 13; // 1
    pub const MAX_TORQUE: u8 = 16; // 2
    pub const MODE: u8 = 33; // 1
    pub const TORQUE_ENABLE: u8 = 40; // 1
    pub const ACCELERATION: u8 = 41; // 1
    pub const GOAL_POSITION: u8 = 42; // 2, sign bit 15
    /// Goal torque on HLS, goal time on STS: what it holds is the model's
    /// ([`crate::model::Word44`]).
    pub const GOAL_TORQUE: u8 = 44; // 2
    pub const GOAL_SPEED: u8 = 46; // 2, sign bit 15
    pub const TORQUE_LIMIT: u8 = 48; // 2, 0..1000, SRAM
    pub const LOCK: u8 = 55; // 1
    pub const PRESENT_POSITION: u8 = 56; // 2, sign bit 15
    pub const PRESENT_SPEED: u8 = 58; // 2, sign bit 15
    pub const PRESENT_LOAD: u8 = 60; // 2, sign bit 10
    pub const VOLTAGE: u8 = 62; // 1, 0.1 V
    pub const TEMPERATURE: u8 = 63; // 1, deg C
    pub const STATUS: u8 = 65; // 1
    pub const MOVING: u8 = 66; // 1
    pub const PRESENT_CURRENT: u8 = 69; // 2
    /// Size of the emulated table.
    pub const TABLE_SIZE: usize = 72;
}

/// Encodes a signed value as sign-magnitude with the sign in `sign_bit` (15 for position and
/// speed, 10 for load). The magnitude saturates at the bits below the sign.
pub fn encode_sign_magnitude(value: i32, sign_bit: u8) -> u16 {
    let max = (1u32 << sign_bit) - 1;
    let mag = value.unsigned_abs().min(max) as u16;
    if value < 0 {
        mag | (1 << sign_bit)
    } else {
        mag
    }
}

/// Decodes a sign-magnitude register value. Bits above the sign bit are ignored.
pub fn decode_sign_magnitude(raw: u16, sign_bit: u8) -> i32 {
    let mag = i32::from(raw & ((1u16 << sign_bit) - 1));
    if raw & (1 << sign_bit) != 0 {
        -mag
    } else {
        mag
    }
}

pub fn u16_le(b: &[u8]) -> u16 {
    u16::from_le_bytes([b[0], b[1]])
}

/// The 7-byte HLS "position with effort" block written from address 41:
/// acceleration, goal position (2), goal torque (2), goal speed (2). For a model whose word 44
/// is not a torque, [`crate::model::Model::goal_block`] writes it.
pub fn position_write(acc: u8, position: i32, torque: u16, speed: i32) -> [u8; 7] {
    let p = encode_sign_magnitude(position, 15).to_le_bytes();
    let t = torque.min(1000).to_le_bytes();
    let s = encode_sign_magnitude(speed, 15).to_le_bytes();
    [acc, p[0], p[1], t[0], t[1], s[0], s[1]]
}

/// Present position, speed and load as read in one 6-byte block from address 56.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Feedback {
    pub position: i32,
    pub speed: i32,
    pub load: i32,
}

impl Feedback {
    pub const ADDR: u8 = addr::PRESENT_POSITION;
    pub const LEN: u8 = 6;

    pub fn parse(b: &[u8]) -> Option<Self> {
        (b.len() == 6).then(|| Feedback {
            position: decode_sign_magnitude(u16_le(&b[0..2]), 15),
            speed: decode_sign_magnitude(u16_le(&b[2..4]), 15),
            load: decode_sign_magnitude(u16_le(&b[4..6]), 10),
        })
    }
}

/// The status packet's error byte, as typed faults.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct Faults(u8);

/// One fault bit of the status byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Fault {
    Voltage,
    AngleSensor,
    Overheat,
    OverCurrent,
    Overload,
    /// A bit our references do not name.
    Unknown(u8),
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fault::Voltage => write!(f, "voltage"),
            Fault::AngleSensor => write!(f, "angle sensor"),
            Fault::Overheat => write!(f, "overheat"),
            Fault::OverCurrent => write!(f, "over-current"),
            Fault::Overload => write!(f, "overload"),
            Fault::Unknown(b) => write!(f, "unknown error bit {b}"),
        }
    }
}

impl Faults {
    pub const VOLTAGE: u8 = 1 << 0;
    pub const ANGLE_SENSOR: u8 = 1 << 1;
    pub const OVERHEAT: u8 = 1 << 2;
    pub const OVER_CURRENT: u8 = 1 << 3;
    pub const OVERLOAD: u8 = 1 << 5;

    pub fn from_bits(b: u8) -> Self {
        Faults(b)
    }
    pub fn bits(self) -> u8 {
        self.0
    }
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
    pub fn contains(self, f: Fault) -> bool {
        self.list().contains(&f)
    }
    pub fn list(self) -> Vec<Fault> {
        (0..8)
            .filter(|b| self.0 & (1 << b) != 0)
            .map(|b| match b {
                0 => Fault::Voltage,
                1 => Fault::AngleSensor,
                2 => Fault::Overheat,
                3 => Fault::OverCurrent,
                5 => Fault::Overload,
                b => Fault::Unknown(b),
            })
            .collect()
    }
}

impl std::fmt::Display for Faults {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<String> = self.list().iter().map(ToString::to_string).collect();
        write!(f, "{}", names.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn sign_magnitude_bits() {
        assert_eq!(encode_sign_magnitude(-1, 15), 0x8001);
        assert_eq!(encode_sign_magnitude(2048, 15), 0x0800);
        assert_eq!(decode_sign_magnitude(0x8400 | 5, 15), -(0x0400 | 5));
        assert_eq!(encode_sign_magnitude(-300, 10), 0x0400 | 300);
        assert_eq!(decode_sign_magnitude(0x0400 | 300, 10), -300);
        assert_eq!(
            encode_sign_magnitude(5000, 10),
            1023,
            "saturates below the sign bit"
        );
    }

    #[test]
    fn fault_bits_are_typed() {
        let f = Faults::from_bits(0b0010_1001);
        assert_eq!(
            f.list(),
            vec![Fault::Voltage, Fault::OverCurrent, Fault::Overload]
        );
        assert!(f.contains(Fault::Overload) && !f.contains(Fault::Overheat));
        assert_eq!(
            Faults::from_bits(0b110).list(),
            vec![Fault::AngleSensor, Fault::Overheat]
        );
        assert_eq!(f.to_string(), "voltage, over-current, overload");
    }

    proptest! {
        #[test]
        fn sign_magnitude_round_trip(v in -32767i32..=32767) {
            prop_assert_eq!(decode_sign_magnitude(encode_sign_magnitude(v, 15), 15), v);
        }
        #[test]
        fn load_round_trip(v in -1023i32..=1023) {
            prop_assert_eq!(decode_sign_magnitude(encode_sign_magnitude(v, 10), 10), v);
        }
    }
}
