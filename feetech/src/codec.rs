//! Sans-IO codec for the Feetech SCS/STS/HLS serial protocol.
//!
//! Instruction packets `FF FF ID LEN INST P1..Pn CHK` and status packets `FF FF ID LEN ERR P1..Pn
//! CHK` share one framing, LEN = n + 2 and CHK = !(ID + LEN + INST/ERR + sum P). [`FrameDecoder`]
//! takes bytes in any chunking and yields whole frames; it resynchronises after garbage, drops
//! frames with a wrong checksum and never panics on any input. Nothing here does I/O.

use crate::table::Faults;

/// Broadcast ID: every servo acts, none replies (except to PING on some firmwares).
pub const BROADCAST: u8 = 0xFE;
/// Largest LEN byte we accept: a full sync-write of 8 hands' worth of 7-byte writes fits.
pub const MAX_LEN: u8 = 250;

/// Instruction codes.
pub mod inst {
    pub const PING: u8 = 0x01;
    pub const READ: u8 = 0x02;
    pub const WRITE: u8 = 0x03;
    pub const REG_WRITE: u8 = 0x04;
    pub const ACTION: u8 = 0x05;
    pub const RECOVERY: u8 = 0x06;
    pub const RESET: u8 = 0x0A;
    pub const SYNC_READ: u8 = 0x82;
    pub const SYNC_WRITE: u8 = 0x83;
}

/// One decoded packet: an instruction (code = INST) or a status (code = ERR byte).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub id: u8,
    pub code: u8,
    pub params: Vec<u8>,
}

fn checksum(id: u8, len: u8, code: u8, params: &[u8]) -> u8 {
    let sum = params
        .iter()
        .fold(u32::from(id) + u32::from(len) + u32::from(code), |a, &b| {
            a + u32::from(b)
        });
    !(sum as u8)
}

impl Frame {
    pub fn new(id: u8, code: u8, params: impl Into<Vec<u8>>) -> Self {
        Frame {
            id,
            code,
            params: params.into(),
        }
    }

    /// Most parameter bytes one frame carries: the decoder accepts lengths up to [`MAX_LEN`]
    /// (the length byte counts the parameters plus 2). Found by the fuzzer: a 253-byte reply
    /// (length byte 0xFF) could not be decoded.
    pub const MAX_PARAMS: usize = MAX_LEN as usize - 2;

    /// Wire bytes of this frame. Parameters beyond [`Frame::MAX_PARAMS`] cannot be sent and are
    /// cut (callers check first: the emulator stays silent instead of answering such a read).
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.params.len() + 6);
        self.encode_into(&mut out);
        out
    }

    pub fn encode_into(&self, out: &mut Vec<u8>) {
        let params = &self.params[..self.params.len().min(Self::MAX_PARAMS)];
        let len = params.len() as u8 + 2;
        out.extend_from_slice(&[0xFF, 0xFF, self.id, len, self.code]);
        out.extend_from_slice(params);
        out.push(checksum(self.id, len, self.code, params));
    }

    /// Interprets a frame received from a servo as a status packet.
    pub fn as_status(&self) -> Status {
        Status {
            id: self.id,
            faults: Faults::from_bits(self.code),
            params: self.params.clone(),
        }
    }
}

/// A servo's reply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Status {
    pub id: u8,
    pub faults: Faults,
    pub params: Vec<u8>,
}

/// Instruction packets the driver sends (and the emulator understands).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Instruction {
    Ping {
        id: u8,
    },
    Read {
        id: u8,
        addr: u8,
        len: u8,
    },
    Write {
        id: u8,
        addr: u8,
        data: Vec<u8>,
    },
    SyncRead {
        addr: u8,
        len: u8,
        ids: Vec<u8>,
    },
    SyncWrite {
        addr: u8,
        len: u8,
        items: Vec<(u8, Vec<u8>)>,
    },
    /// Anything else (REG_WRITE, ACTION, RESET, ...), kept as raw parameters.
    Other {
        id: u8,
        code: u8,
        params: Vec<u8>,
    },
}

/// An instruction frame whose parameters do not fit its instruction.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("malformed instruction 0x{code:02X} to ID {id}: {why}")]
pub struct MalformedInstruction {
    pub id: u8,
    pub code: u8,
    pub why: &'static str,
}

impl Instruction {
    pub fn to_frame(&self) -> Frame {
        match self {
            Instruction::Ping { id } => Frame::new(*id, inst::PING, vec![]),
            Instruction::Read { id, addr, len } => Frame::new(*id, inst::READ, vec![*addr, *len]),
            Instruction::Write { id, addr, data } => {
                let mut p = Vec::with_capacity(data.len() + 1);
                p.push(*addr);
                p.extend_from_slice(data);
                Frame::new(*id, inst::WRITE, p)
            }
            Instruction::SyncRead { addr, len, ids } => {
                let mut p = vec![*addr, *len];
                p.extend_from_slice(ids);
                Frame::new(BROADCAST, inst::SYNC_READ, p)
            }
            Instruction::SyncWrite { addr, len, items } => {
                let mut p = Vec::with_capacity(2 + items.len() * (1 + *len as usize));
                p.extend_from_slice(&[*addr, *len]);
                for (id, data) in items {
                    debug_assert_eq!(data.len(), *len as usize);
                    p.push(*id);
                    p.extend_from_slice(data);
                }
                Frame::new(BROADCAST, inst::SYNC_WRITE, p)
            }
            Instruction::Other { id, code, params } => Frame::new(*id, *code, params.clone()),
        }
    }

    pub fn encode(&self) -> Vec<u8> {
        self.to_frame().encode()
    }

    /// Parses an instruction frame (what a servo, or the emulator, receives).
    pub fn from_frame(f: &Frame) -> Result<Self, MalformedInstruction> {
        let bad = |why| MalformedInstruction {
            id: f.id,
            code: f.code,
            why,
        };
        let p = &f.params;
        Ok(match f.code {
            inst::PING => Instruction::Ping { id: f.id },
            inst::READ => match p.as_slice() {
                [addr, len] => Instruction::Read {
                    id: f.id,
                    addr: *addr,
                    len: *len,
                },
                _ => return Err(bad("READ takes address and length")),
            },
            inst::WRITE => match p.split_first() {
                Some((addr, data)) if !data.is_empty() => Instruction::Write {
                    id: f.id,
                    addr: *addr,
                    data: data.to_vec(),
                },
                _ => return Err(bad("WRITE takes an address and at least one byte")),
            },
            inst::SYNC_READ => match p.as_slice() {
                [addr, len, ids @ ..] if !ids.is_empty() => Instruction::SyncRead {
                    addr: *addr,
                    len: *len,
                    ids: ids.to_vec(),
                },
                _ => return Err(bad("SYNC_READ takes address, length and IDs")),
            },
            inst::SYNC_WRITE => {
                let [addr, len, rest @ ..] = p.as_slice() else {
                    return Err(bad("SYNC_WRITE takes address and length"));
                };
                let stride = 1 + *len as usize;
                if *len == 0 || rest.is_empty() || rest.len() % stride != 0 {
                    return Err(bad(
                        "SYNC_WRITE data is not a whole number of [id, data] items",
                    ));
                }
                Instruction::SyncWrite {
                    addr: *addr,
                    len: *len,
                    items: rest
                        .chunks(stride)
                        .map(|c| (c[0], c[1..].to_vec()))
                        .collect(),
                }
            }
            code => Instruction::Other {
                id: f.id,
                code,
                params: p.clone(),
            },
        })
    }
}

/// Counters of what the decoder threw away.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    pub frames: u64,
    pub garbage_bytes: u64,
    pub bad_checksums: u64,
}

/// Incremental frame decoder over a byte stream.
#[derive(Debug, Default)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    start: usize,
    pub stats: DecoderStats,
}

impl FrameDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 && self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        } else if self.start > 4096 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// Drops everything buffered (after a timeout, before a retry).
    pub fn clear(&mut self) {
        self.stats.garbage_bytes += (self.buf.len() - self.start) as u64;
        self.buf.clear();
        self.start = 0;
    }

    /// Bytes buffered but not yet consumed.
    pub fn pending(&self) -> usize {
        self.buf.len() - self.start
    }

    /// The next whole, checksum-valid frame, if the buffer holds one.
    pub fn next_frame(&mut self) -> Option<Frame> {
        loop {
            let b = &self.buf[self.start..];
            // Find the FF FF header.
            let Some(pos) = b.windows(2).position(|w| w == [0xFF, 0xFF]) else {
                // Keep a trailing 0xFF: it may be the first half of a header.
                let keep = usize::from(b.last() == Some(&0xFF));
                self.skip(b.len() - keep, true);
                return None;
            };
            if pos > 0 {
                self.skip(pos, true);
                continue;
            }
            if b.len() < 4 {
                return None;
            }
            let (id, len) = (b[2], b[3]);
            if id == 0xFF || !(2..=MAX_LEN).contains(&len) {
                // Not a header after all (e.g. FF FF FF ...): slide one byte and rescan.
                self.skip(1, true);
                continue;
            }
            let total = 4 + len as usize;
            if b.len() < total {
                return None;
            }
            let code = b[4];
            let params = &b[5..total - 1];
            if checksum(id, len, code, params) != b[total - 1] {
                self.stats.bad_checksums += 1;
                self.skip(1, true);
                continue;
            }
            let frame = Frame::new(id, code, params.to_vec());
            self.skip(total, false);
            self.stats.frames += 1;
            return Some(frame);
        }
    }

    fn skip(&mut self, n: usize, garbage: bool) {
        if garbage {
            self.stats.garbage_bytes += n as u64;
        }
        self.start += n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::{addr, encode_sign_magnitude, position_write};
    use proptest::prelude::*;

    #[test]
    fn facts_file_vectors() {
        assert_eq!(
            Instruction::Ping { id: 1 }.encode(),
            [0xFF, 0xFF, 0x01, 0x02, 0x01, 0xFB]
        );
        assert_eq!(
            Instruction::Read {
                id: 1,
                addr: 0x2B,
                len: 1
            }
            .encode(),
            [0xFF, 0xFF, 0x01, 0x04, 0x02, 0x2B, 0x01, 0xCC]
        );
    }

    #[test]
    fn write_sync_read_and_sync_write_bytes() {
        // WRITE torque enable (40) = 1 to ID 1: FF FF 01 04 03 28 01 CHK
        let w = Instruction::Write {
            id: 1,
            addr: 40,
            data: vec![1],
        }
        .encode();
        assert_eq!(
            w,
            [
                0xFF,
                0xFF,
                0x01,
                0x04,
                0x03,
                0x28,
                0x01,
                !(1u8 + 4 + 3 + 0x28 + 1)
            ]
        );
        // SYNC_READ 6 bytes from 56 of IDs 1,2
        let sr = Instruction::SyncRead {
            addr: 56,
            len: 6,
            ids: vec![1, 2],
        }
        .encode();
        assert_eq!(
            sr,
            [
                0xFF,
                0xFF,
                0xFE,
                0x06,
                0x82,
                0x38,
                0x06,
                0x01,
                0x02,
                !(0xFEu8.wrapping_add(6 + 0x82 + 0x38 + 6 + 1 + 2))
            ]
        );
        // SYNC_WRITE of the 7-byte position+torque+speed block from 41 to IDs 1 and 2
        let d1 = position_write(0, 2048, 500, 1000).to_vec();
        let d2 = position_write(0, -10, 300, 100).to_vec();
        let sw = Instruction::SyncWrite {
            addr: addr::ACCELERATION,
            len: 7,
            items: vec![(1, d1.clone()), (2, d2.clone())],
        };
        let bytes = sw.encode();
        assert_eq!(&bytes[..7], &[0xFF, 0xFF, 0xFE, 2 + 2 + 16, 0x83, 41, 7]);
        assert_eq!(&bytes[7..15], &[1, 0, 0x00, 0x08, 0xF4, 0x01, 0xE8, 0x03]);
        // -10 in sign-magnitude, bit 15: 0x800A little-endian
        assert_eq!(&bytes[15..23], &[2, 0, 0x0A, 0x80, 0x2C, 0x01, 0x64, 0x00]);
        let mut dec = FrameDecoder::new();
        dec.push(&bytes);
        let f = dec.next_frame().unwrap();
        assert_eq!(Instruction::from_frame(&f).unwrap(), sw);
        assert_eq!(encode_sign_magnitude(-10, 15), 0x800A);
    }

    #[test]
    fn resyncs_after_garbage_and_bad_checksum() {
        let good = Frame::new(3, 0, vec![1, 2, 3]).encode();
        let mut bad = good.clone();
        *bad.last_mut().unwrap() ^= 0x55;
        let mut stream = vec![0x00, 0xFF, 0x13, 0xFF, 0xFF, 0xFF];
        stream.extend_from_slice(&bad);
        stream.extend_from_slice(&[0xFF, 0xFF, 0x01]); // truncated header ...
        stream.extend_from_slice(&good); // ... that the next frame's bytes do not fool
        let mut dec = FrameDecoder::new();
        let mut got = vec![];
        for chunk in stream.chunks(3) {
            dec.push(chunk);
            while let Some(f) = dec.next_frame() {
                got.push(f);
            }
        }
        assert_eq!(got, vec![Frame::new(3, 0, vec![1, 2, 3])]);
        assert!(dec.stats.bad_checksums >= 1);
        assert!(dec.stats.garbage_bytes > 0);
    }

    proptest! {
        #[test]
        fn decoder_never_panics(chunks in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..64), 0..16)) {
            let mut dec = FrameDecoder::new();
            for c in &chunks {
                dec.push(c);
                while let Some(f) = dec.next_frame() {
                    let _ = Instruction::from_frame(&f);
                    let _ = f.as_status();
                }
            }
        }

        #[test]
        fn frames_survive_garbage_and_any_chunking(
            pre in proptest::collection::vec(0u8..0xFF, 0..40),
            id in 0u8..0xFE, code in any::<u8>(),
            params in proptest::collection::vec(any::<u8>(), 0..40),
            cut in 1usize..9,
        ) {
            let frame = Frame::new(id, code, params);
            let mut stream = pre;
            stream.extend_from_slice(&frame.encode());
            let mut dec = FrameDecoder::new();
            let mut got = vec![];
            for c in stream.chunks(cut) {
                dec.push(c);
                while let Some(f) = dec.next_frame() { got.push(f); }
            }
            prop_assert_eq!(got.last(), Some(&frame));
        }

        #[test]
        fn instruction_round_trip(addr in any::<u8>(), ids in proptest::collection::vec(0u8..0xFE, 1..14)) {
            let items: Vec<(u8, Vec<u8>)> = ids.iter().map(|&i| (i, vec![i, addr, 7, 1, 2, 3, 4])).collect();
            for ins in [
                Instruction::SyncRead { addr, len: 6, ids: ids.clone() },
                Instruction::SyncWrite { addr, len: 7, items },
                Instruction::Write { id: ids[0], addr, data: ids.clone() },
                Instruction::Read { id: ids[0], addr, len: 2 },
            ] {
                let mut dec = FrameDecoder::new();
                dec.push(&ins.encode());
                prop_assert_eq!(Instruction::from_frame(&dec.next_frame().unwrap()).unwrap(), ins);
            }
        }
    }
}
