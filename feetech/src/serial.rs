//! A serial device as a [`Link`], through the `serialport` crate: 8N1, no flow control,
//! exclusive, written with `write(2)` and read by spinning briefly on non-blocking reads before
//! sleeping in `poll`, so a reply already on its way is taken without the scheduler's wake-up
//! latency.

use std::io;
use std::path::Path;
use std::time::{Duration, Instant};

use crate::bus::{BusError, Link};

/// A serial device opened with `serialport` (8N1, no flow control, exclusive).
pub struct SerialLink {
    port: Box<dyn serialport::SerialPort>,
    /// The port's descriptor, for the non-blocking reads of the first microseconds.
    fd: std::os::fd::RawFd,
    path: String,
    /// What opening a real adapter did for latency (the FTDI timer, ASYNC_LOW_LATENCY).
    pub tuning: Vec<String>,
}

impl SerialLink {
    /// Opens a USB-serial adapter at `path` and lowers its latency as far as the driver allows
    /// (the FTDI latency timer, `ASYNC_LOW_LATENCY`; what was done is in [`SerialLink::tuning`]).
    pub fn open_adapter(path: &str, baud: u32) -> Result<Self, BusError> {
        let mut link = SerialLink::open(path, baud)?;
        let timer = crate::lowlat::lower_latency_timer(Path::new("/sys"), Path::new(path));
        link.tuning.push(timer.describe());
        match crate::lowlat::set_async_low_latency(link.fd) {
            Ok(true) => link.tuning.push("ASYNC_LOW_LATENCY set".into()),
            Ok(false) => link
                .tuning
                .push("no serial driver to set ASYNC_LOW_LATENCY on".into()),
            Err(e) => link.tuning.push(format!("ASYNC_LOW_LATENCY not set: {e}")),
        }
        for t in &link.tuning {
            tracing::info!("{path}: {t}");
        }
        Ok(link)
    }

    /// Opens the serial device at `path` at `baud` as it is (a pseudo-terminal, an emulator:
    /// nothing to tune).
    pub fn open(path: &str, baud: u32) -> Result<Self, BusError> {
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
        Ok(SerialLink {
            port: Box::new(port),
            fd,
            path: path.to_string(),
            tuning: vec![],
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
}

/// How long [`SerialLink`] spins on non-blocking reads before it sleeps in poll.
const SPIN: Duration = Duration::from_micros(150);
