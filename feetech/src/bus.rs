//! Bus transactions on a Feetech bus, behind the [`ServoBus`] trait.
//!
//! [`FeetechBus`] does the protocol work (encode, send, collect the expected status packets,
//! drop garbage and bad checksums, retry a bounded number of times, then report the servos that
//! stayed silent by ID). It runs over a [`Link`] that only moves bytes: a serial device
//! ([`crate::SerialLink`]), a pseudo-terminal, or an in-memory servo model of the caller's.

use std::io;
use std::time::{Duration, Instant};

use crate::codec::{FrameDecoder, Instruction, Status};

/// A bus transaction failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("serial I/O on {port}: {source}")]
    Io {
        port: String,
        #[source]
        source: io::Error,
    },
    #[error("no reply from servo ID(s) {ids:?} after {attempts} attempt(s)")]
    Silent { ids: Vec<u8>, attempts: u32 },
    #[error("servo ID {id}: unexpected reply: {why}")]
    BadReply { id: u8, why: String },
    #[error("cannot open serial port {port}: {source}")]
    Open {
        port: String,
        #[source]
        source: serialport::Error,
    },
}

/// Moves bytes; knows nothing of packets.
pub trait Link: Send {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()>;
    /// Reads what arrives within `timeout`; `Ok(0)` when nothing did.
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize>;
    /// Discards unread input (before a retry).
    fn flush_input(&mut self) -> io::Result<()>;
    /// What the link is, for messages: a device path, `memory`.
    fn name(&self) -> String;
}

/// What one PING heard ([`FeetechBus::census`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Census {
    pub replies: Vec<Status>,
    /// Garbage bytes and bad checksums while listening.
    pub garbled_bytes: u64,
}

/// Counters for diagnostics and benchmarks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusStats {
    pub transactions: u64,
    pub retries: u64,
    pub timeouts: u64,
    pub tx_bytes: u64,
    pub rx_bytes: u64,
    pub garbage_bytes: u64,
    pub bad_checksums: u64,
    pub stray_replies: u64,
}

/// Servo bus operations used by the controller.
pub trait ServoBus: Send {
    fn ping(&mut self, id: u8) -> Result<Status, BusError>;
    /// One PING attempt with a short timeout, for scanning: `Ok(false)` if nobody answered.
    fn probe(&mut self, id: u8) -> Result<bool, BusError>;
    fn read(&mut self, id: u8, addr: u8, len: u8) -> Result<Status, BusError>;
    fn write(&mut self, id: u8, addr: u8, data: &[u8]) -> Result<Status, BusError>;
    /// One reply per requested ID, `None` for a servo that stayed silent through the retries.
    fn sync_read(&mut self, addr: u8, len: u8, ids: &[u8])
        -> Result<Vec<Option<Status>>, BusError>;
    fn sync_write(&mut self, addr: u8, len: u8, items: &[(u8, Vec<u8>)]) -> Result<(), BusError>;
    fn stats(&self) -> BusStats;
}

/// A boxed bus is a bus (a controller over whichever bus a config chose).
impl<T: ServoBus + ?Sized> ServoBus for Box<T> {
    fn ping(&mut self, id: u8) -> Result<Status, BusError> {
        (**self).ping(id)
    }
    fn probe(&mut self, id: u8) -> Result<bool, BusError> {
        (**self).probe(id)
    }
    fn read(&mut self, id: u8, addr: u8, len: u8) -> Result<Status, BusError> {
        (**self).read(id, addr, len)
    }
    fn write(&mut self, id: u8, addr: u8, data: &[u8]) -> Result<Status, BusError> {
        (**self).write(id, addr, data)
    }
    fn sync_read(
        &mut self,
        addr: u8,
        len: u8,
        ids: &[u8],
    ) -> Result<Vec<Option<Status>>, BusError> {
        (**self).sync_read(addr, len, ids)
    }
    fn sync_write(&mut self, addr: u8, len: u8, items: &[(u8, Vec<u8>)]) -> Result<(), BusError> {
        (**self).sync_write(addr, len, items)
    }
    fn stats(&self) -> BusStats {
        (**self).stats()
    }
}

/// The Feetech protocol over any [`Link`].
pub struct FeetechBus<L> {
    link: L,
    decoder: FrameDecoder,
    timeout: Duration,
    retries: u32,
    stats: BusStats,
    buf: Vec<u8>,
    /// The line may hold stale bytes (a timeout, a retry, a stray or garbled reply, or nothing
    /// read yet): the next transaction discards pending input first. After a clean exchange
    /// nothing more is owed, so the input flush (a system call) is skipped.
    dirty: bool,
}

/// The serial bus: a real serial device.
pub type SerialBus = FeetechBus<crate::SerialLink>;

impl<L: Link> FeetechBus<L> {
    pub fn new(link: L, timeout: Duration, retries: u32) -> Self {
        FeetechBus {
            link,
            decoder: FrameDecoder::new(),
            timeout,
            retries,
            stats: BusStats::default(),
            buf: vec![0; 1024],
            dirty: true,
        }
    }

    pub fn link(&self) -> &L {
        &self.link
    }

    fn io(&self, source: io::Error) -> BusError {
        BusError::Io {
            port: self.link.name(),
            source,
        }
    }

    /// Reads what arrives within `left` into the decoder; the byte count (0: nothing came).
    fn receive(&mut self, left: Duration) -> Result<usize, BusError> {
        let n = {
            let (link, buf) = (&mut self.link, &mut self.buf);
            link.recv(buf, left)
        }
        .map_err(|e| self.io(e))?;
        self.stats.rx_bytes += n as u64;
        self.decoder.push(&self.buf[..n]);
        Ok(n)
    }

    /// Sends `ins` and collects one status from each of `expect`, retrying while any is missing.
    fn exchange(
        &mut self,
        ins: &Instruction,
        expect: &[u8],
        attempts: u32,
        timeout: Duration,
    ) -> Result<Vec<Option<Status>>, BusError> {
        let bytes = ins.encode();
        let mut got: Vec<Option<Status>> = vec![None; expect.len()];
        self.stats.transactions += 1;
        for attempt in 0..attempts {
            if attempt > 0 {
                self.stats.retries += 1;
                self.dirty = true;
            }
            if std::mem::take(&mut self.dirty) {
                self.link.flush_input().map_err(|e| self.io(e))?;
                self.decoder.clear();
            }
            self.link.send(&bytes).map_err(|e| self.io(e))?;
            self.stats.tx_bytes += bytes.len() as u64;
            if expect.is_empty() {
                return Ok(got);
            }
            let deadline = Instant::now() + timeout;
            while got.iter().any(Option::is_none) {
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    self.stats.timeouts += 1;
                    break;
                }
                if self.receive(left)? == 0 {
                    self.stats.timeouts += 1;
                    break;
                }
                while let Some(frame) = self.decoder.next_frame() {
                    match expect.iter().position(|&id| id == frame.id) {
                        Some(i) if got[i].is_none() => got[i] = Some(frame.as_status()),
                        _ => {
                            self.stats.stray_replies += 1;
                            self.dirty = true;
                        }
                    }
                }
            }
            let ds = self.decoder.stats;
            if ds.garbage_bytes != self.stats.garbage_bytes
                || ds.bad_checksums != self.stats.bad_checksums
                || self.decoder.pending() > 0
            {
                self.dirty = true;
            }
            self.stats.garbage_bytes = ds.garbage_bytes;
            self.stats.bad_checksums = ds.bad_checksums;
            if got.iter().all(Option::is_some) {
                break;
            }
            self.dirty = true;
        }
        Ok(got)
    }

    /// One PING of `id`, listening for the whole `timeout`: every reply from that ID, and how
    /// many bytes arrived that were not a valid packet (two servos answering at once garble
    /// each other on a real bus). For scanning.
    pub fn census(&mut self, id: u8, timeout: Duration) -> Result<Census, BusError> {
        self.listen(&Instruction::Ping { id }, &[id], timeout)
    }

    /// Sends `ins` once and listens for the whole `timeout`: the replies from any of `ids`,
    /// and the bytes that were no valid packet. For instructions whose reply may come from
    /// either of two IDs (writing a servo's ID) or from several servos (a clash).
    pub fn listen(
        &mut self,
        ins: &Instruction,
        ids: &[u8],
        timeout: Duration,
    ) -> Result<Census, BusError> {
        let bytes = ins.encode();
        self.link.flush_input().map_err(|e| self.io(e))?;
        self.decoder.clear();
        // Whatever comes after the listening window is the next transaction's to discard.
        self.dirty = true;
        let before = self.decoder.stats;
        self.link.send(&bytes).map_err(|e| self.io(e))?;
        self.stats.transactions += 1;
        self.stats.tx_bytes += bytes.len() as u64;
        let deadline = Instant::now() + timeout;
        let mut replies = vec![];
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            if self.receive(left)? == 0 {
                break;
            }
            while let Some(frame) = self.decoder.next_frame() {
                if ids.contains(&frame.id) {
                    replies.push(frame.as_status());
                } else {
                    self.stats.stray_replies += 1;
                }
            }
        }
        let after = self.decoder.stats;
        Ok(Census {
            replies,
            garbled_bytes: after.garbage_bytes.saturating_sub(before.garbage_bytes)
                + after.bad_checksums.saturating_sub(before.bad_checksums),
        })
    }

    fn one(&mut self, ins: Instruction, id: u8) -> Result<Status, BusError> {
        let attempts = self.retries + 1;
        let timeout = self.timeout;
        self.exchange(&ins, &[id], attempts, timeout)?
            .pop()
            .flatten()
            .ok_or(BusError::Silent {
                ids: vec![id],
                attempts,
            })
    }
}

impl<L: Link> ServoBus for FeetechBus<L> {
    fn ping(&mut self, id: u8) -> Result<Status, BusError> {
        self.one(Instruction::Ping { id }, id)
    }

    fn probe(&mut self, id: u8) -> Result<bool, BusError> {
        let t = self.timeout.min(Duration::from_millis(3));
        Ok(self.exchange(&Instruction::Ping { id }, &[id], 1, t)?[0].is_some())
    }

    fn read(&mut self, id: u8, addr: u8, len: u8) -> Result<Status, BusError> {
        let s = self.one(Instruction::Read { id, addr, len }, id)?;
        if s.params.len() != len as usize {
            return Err(BusError::BadReply {
                id,
                why: format!("asked for {len} bytes from {addr}, got {}", s.params.len()),
            });
        }
        Ok(s)
    }

    fn write(&mut self, id: u8, addr: u8, data: &[u8]) -> Result<Status, BusError> {
        self.one(
            Instruction::Write {
                id,
                addr,
                data: data.to_vec(),
            },
            id,
        )
    }

    fn sync_read(
        &mut self,
        addr: u8,
        len: u8,
        ids: &[u8],
    ) -> Result<Vec<Option<Status>>, BusError> {
        let ins = Instruction::SyncRead {
            addr,
            len,
            ids: ids.to_vec(),
        };
        let (attempts, timeout) = (self.retries + 1, self.timeout);
        let mut got = self.exchange(&ins, ids, attempts, timeout)?;
        for s in got.iter_mut() {
            if s.as_ref().is_some_and(|s| s.params.len() != len as usize) {
                *s = None;
            }
        }
        Ok(got)
    }

    fn sync_write(&mut self, addr: u8, len: u8, items: &[(u8, Vec<u8>)]) -> Result<(), BusError> {
        let ins = Instruction::SyncWrite {
            addr,
            len,
            items: items.to_vec(),
        };
        let timeout = self.timeout;
        self.exchange(&ins, &[], 1, timeout).map(|_| ())
    }

    fn stats(&self) -> BusStats {
        self.stats
    }
}
