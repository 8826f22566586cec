//! The servo bus: transactions on a Feetech HLS bus, behind the [`ServoBus`] trait.
//!
//! [`FeetechBus`] does the protocol work (encode, send, collect the expected status packets,
//! drop garbage and bad checksums, retry a bounded number of times, then report the servos that
//! stayed silent by ID). It runs over a [`Link`] that only moves bytes:
//! - [`MemoryLink`]: an in-memory [`ServoBank`] on virtual time (the simulated bus, [`SimBus`]);
//! - [`SerialLink`]: a real serial device through the `serialport` crate ([`SerialBus`]) — a USB
//!   adapter on the real hand, or the pty of `hand-agent emulate`.

use std::io;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tasks::config::BackendKind;

use crate::clock::{Clock, SimClock};
use crate::feetech::codec::{FrameDecoder, Instruction, Status};
use crate::sim::ServoBank;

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
    fn name(&self) -> String;
    fn backend(&self) -> BackendKind;
}

/// The in-memory link: bytes go straight into a [`ServoBank`] stepped to the virtual clock.
pub struct MemoryLink {
    bank: Arc<Mutex<ServoBank>>,
    clock: SimClock,
    pending: Vec<u8>,
}

impl MemoryLink {
    pub fn new(bank: Arc<Mutex<ServoBank>>, clock: SimClock) -> Self {
        MemoryLink {
            bank,
            clock,
            pending: Vec::new(),
        }
    }
}

impl Link for MemoryLink {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        let mut bank = self.bank.lock().expect("bank lock");
        bank.advance_to(self.clock.now().as_secs_f64());
        let out = bank.handle_bytes(bytes);
        self.pending.extend_from_slice(&out);
        Ok(())
    }
    fn recv(&mut self, buf: &mut [u8], _timeout: Duration) -> io::Result<usize> {
        let n = self.pending.len().min(buf.len());
        buf[..n].copy_from_slice(&self.pending[..n]);
        self.pending.drain(..n);
        Ok(n)
    }
    fn flush_input(&mut self) -> io::Result<()> {
        self.pending.clear();
        Ok(())
    }
    fn name(&self) -> String {
        "memory".into()
    }
    fn backend(&self) -> BackendKind {
        BackendKind::Simulated
    }
}

/// A serial device opened with `serialport` (8N1, no flow control, exclusive).
pub struct SerialLink {
    port: Box<dyn serialport::SerialPort>,
    /// The port's descriptor, for the non-blocking reads of the first microseconds.
    fd: std::os::fd::RawFd,
    path: String,
    backend: BackendKind,
    /// What opening a real adapter did for latency (the FTDI timer, ASYNC_LOW_LATENCY).
    pub tuning: Vec<String>,
}

impl SerialLink {
    /// Opens `path` at `baud`. `backend` says whether it is the real hand or the emulator's pty
    /// (only the real hand may write a calibration).
    pub fn open(path: &str, baud: u32, backend: BackendKind) -> Result<Self, BusError> {
        let port = serialport::new(path, baud)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(Duration::from_millis(10))
            .open_native()
            .map_err(|source| BusError::Open {
                port: path.to_string(),
                source,
            })?;
        use std::os::unix::io::AsRawFd;
        let fd = port.as_raw_fd();
        // Non-blocking, so the first microseconds of a receive can spin on reads (a raw tty
        // has VMIN = 1: a blocking read with nothing there would wait forever). `serialport`
        // still polls before its own reads and writes.
        {
            // SAFETY: `fd` is the open port's, which lives as long as this link.
            let borrowed = unsafe { std::os::fd::BorrowedFd::borrow_raw(fd) };
            nix::fcntl::fcntl(
                borrowed,
                nix::fcntl::FcntlArg::F_SETFL(nix::fcntl::OFlag::O_NONBLOCK),
            )
            .map_err(|e| BusError::Open {
                port: path.to_string(),
                source: serialport::Error::new(
                    serialport::ErrorKind::Io(io::ErrorKind::Other),
                    format!("cannot make the port non-blocking: {e}"),
                ),
            })?;
        }
        // A real adapter: as little latency as the driver allows (the emulator's pty has none
        // to lower, and its sysfs is not an adapter's).
        let mut tuning = vec![];
        if backend == BackendKind::Hardware {
            let timer = crate::lowlat::lower_latency_timer(
                std::path::Path::new("/sys"),
                std::path::Path::new(path),
            );
            tuning.push(timer.describe());
            match crate::lowlat::set_async_low_latency(port.as_raw_fd()) {
                Ok(true) => tuning.push("ASYNC_LOW_LATENCY set".into()),
                Ok(false) => tuning.push("no serial driver to set ASYNC_LOW_LATENCY on".into()),
                Err(e) => tuning.push(format!("ASYNC_LOW_LATENCY not set: {e}")),
            }
            for t in &tuning {
                tracing::info!("{path}: {t}");
            }
        }
        Ok(SerialLink {
            port: Box::new(port),
            fd,
            path: path.to_string(),
            backend,
            tuning,
        })
    }
}

impl Link for SerialLink {
    fn send(&mut self, mut bytes: &[u8]) -> io::Result<()> {
        // Straight to write(2): `serialport` polls for room before each write, a system call
        // a few bytes into an empty buffer do not need. Only a full buffer waits, in its poll.
        // No tcdrain: the replies are read as they come, and waiting for the UART to empty
        // only adds a system call (Feetech's and Dynamixel's SDKs do not wait either).
        while !bytes.is_empty() {
            // SAFETY: the descriptor is this link's, open for its lifetime.
            let fd = unsafe { std::os::fd::BorrowedFd::borrow_raw(self.fd) };
            match nix::unistd::write(fd, bytes) {
                Ok(n) => bytes = &bytes[n..],
                Err(nix::Error::EINTR) => {}
                Err(nix::Error::EAGAIN) => return self.port.write_all(bytes),
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        // Spin on non-blocking reads for the first microseconds: a reply already on its way
        // is taken without the scheduler's wake-up latency. Then sleep in poll until the
        // deadline. Ok(0) only when nothing came within `timeout`.
        let start = Instant::now();
        let timeout = timeout.max(Duration::from_micros(100));
        // SAFETY: the descriptor is this link's, open for its lifetime.
        let fd = unsafe { std::os::fd::BorrowedFd::borrow_raw(self.fd) };
        loop {
            match nix::unistd::read(fd, buf) {
                Ok(0) | Err(nix::Error::EAGAIN) | Err(nix::Error::EINTR) => {}
                Ok(n) => return Ok(n),
                Err(e) => return Err(e.into()),
            }
            let waited = start.elapsed();
            if waited >= timeout {
                return Ok(0);
            }
            if waited < SPIN {
                std::hint::spin_loop();
                continue;
            }
            let left = timeout - waited;
            let ms = u16::try_from(left.as_micros().div_ceil(1000)).unwrap_or(u16::MAX);
            let mut fds = [nix::poll::PollFd::new(fd, nix::poll::PollFlags::POLLIN)];
            match nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(ms)) {
                Ok(_) | Err(nix::Error::EINTR) => {}
                Err(e) => return Err(e.into()),
            }
        }
    }
    fn flush_input(&mut self) -> io::Result<()> {
        self.port
            .clear(serialport::ClearBuffer::Input)
            .map_err(io::Error::other)
    }
    fn name(&self) -> String {
        self.path.clone()
    }
    fn backend(&self) -> BackendKind {
        self.backend
    }
}

/// How long [`SerialLink`] spins on non-blocking reads before it sleeps in poll.
const SPIN: Duration = Duration::from_micros(150);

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
    fn backend(&self) -> BackendKind;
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

/// The simulated bus: in memory, virtual time.
pub type SimBus = FeetechBus<MemoryLink>;
/// The serial bus: a real serial device.
pub type SerialBus = FeetechBus<SerialLink>;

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

    fn backend(&self) -> BackendKind {
        self.link.backend()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::feetech::table::addr;
    use crate::sim::{Noise, SimHandParams};

    fn sim(noise: Noise) -> (SimBus, Arc<Mutex<ServoBank>>) {
        let spec = tasks::HandConfig::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/hands/left.toml"
        ))
        .unwrap()
        .spec;
        let mut bank = ServoBank::new();
        bank.add_hand(&SimHandParams::from_spec(&spec, [2048; 7]));
        bank.noise = noise;
        let bank = Arc::new(Mutex::new(bank));
        let bus = FeetechBus::new(
            MemoryLink::new(bank.clone(), SimClock::new()),
            Duration::from_millis(10),
            2,
        );
        (bus, bank)
    }

    #[test]
    fn garbage_and_bad_checksums_are_dropped_and_retried() {
        let (mut bus, _) = sim(Noise {
            corrupt_every: 3,
            garbage_every: 2,
            ..Default::default()
        });
        let ids: Vec<u8> = (0..7).collect();
        for _ in 0..20 {
            let r = bus.sync_read(addr::PRESENT_POSITION, 6, &ids).unwrap();
            assert!(r.iter().all(Option::is_some));
        }
        let s = bus.stats();
        assert!(
            s.retries > 0 && s.bad_checksums > 0 && s.garbage_bytes > 0,
            "{s:?}"
        );
    }

    #[test]
    fn a_silent_servo_is_reported_by_id() {
        let (mut bus, bank) = sim(Noise::default());
        bank.lock().unwrap().servo_mut(4).unwrap().silent = true;
        match bus.ping(4) {
            Err(BusError::Silent { ids, attempts }) => assert_eq!((ids, attempts), (vec![4], 3)),
            other => panic!("{other:?}"),
        }
        let r = bus
            .sync_read(addr::PRESENT_POSITION, 6, &[3, 4, 5])
            .unwrap();
        assert!(r[0].is_some() && r[1].is_none() && r[2].is_some());
        assert!(!bus.probe(4).unwrap() && bus.probe(5).unwrap());
    }
}
