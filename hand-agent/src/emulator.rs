//! The servo-bus emulator: a [`ServoBank`] on the far end of a pseudo-terminal.
//!
//! It opens a pty pair, puts it in raw mode, symlinks the slave device to the path the user gave,
//! and answers the bytes written to that device exactly as the servos on a USB-serial adapter
//! would, with the physics paced to wall-clock time. Any serial client (this project's
//! [`feetech::SerialBus`], a vendor tool) can open the link path as if it were the adapter.
//! The emulator keeps its own handle on the slave open, so clients may come and go.
//!
//! [`Pace::Instant`] answers as soon as the bytes arrive (a pty has no baud rate).
//! [`Pace::Wire`] answers no sooner than a real bus would: each reply is written when its last
//! byte would have reached the host, by the timing of [`crate::sim::wire`].

use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};

use crate::sim::wire::Line;
use crate::sim::ServoBank;

/// When the emulator's replies go out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Pace {
    /// As soon as the instruction has arrived.
    #[default]
    Instant,
    /// No sooner than the bytes, return delays and processing times would take on the wire.
    Wire,
}

#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    #[error("cannot create a pseudo-terminal: {0}")]
    Pty(nix::Error),
    #[error("{path}: {why}")]
    Link { path: PathBuf, why: String },
    #[error("pty I/O: {0}")]
    Io(#[from] std::io::Error),
}

/// A pty whose slave is linked at a path.
pub struct Pty {
    master: File,
    _slave: File,
    pub device: PathBuf,
    pub link: PathBuf,
}

impl Pty {
    /// Opens a raw-mode pty and symlinks its slave device to `link` (replacing a stale symlink,
    /// refusing to replace anything else).
    pub fn open(link: &Path) -> Result<Self, EmulatorError> {
        let pair = nix::pty::openpty(None, None).map_err(EmulatorError::Pty)?;
        for fd in [pair.master.as_fd(), pair.slave.as_fd()] {
            let mut t = tcgetattr(fd).map_err(EmulatorError::Pty)?;
            cfmakeraw(&mut t);
            tcsetattr(fd, SetArg::TCSANOW, &t).map_err(EmulatorError::Pty)?;
        }
        let device = nix::unistd::ttyname(pair.slave.as_fd()).map_err(EmulatorError::Pty)?;
        let link_err = |why: String| EmulatorError::Link {
            path: link.to_path_buf(),
            why,
        };
        match std::fs::symlink_metadata(link) {
            Ok(m) if m.file_type().is_symlink() => std::fs::remove_file(link)
                .map_err(|e| link_err(format!("cannot replace stale link: {e}")))?,
            Ok(_) => {
                return Err(link_err(
                    "exists and is not a symlink; refusing to replace it".into(),
                ))
            }
            Err(_) => {}
        }
        std::os::unix::fs::symlink(&device, link)
            .map_err(|e| link_err(format!("cannot create link: {e}")))?;
        Ok(Pty {
            master: File::from(pair.master),
            _slave: File::from(pair.slave),
            device,
            link: link.to_path_buf(),
        })
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        if std::fs::read_link(&self.link).is_ok_and(|t| t == self.device) {
            let _ = std::fs::remove_file(&self.link);
        }
    }
}

/// Serves `bank` on `pty` until `stop` is set, answering at `pace`. Physics follows the wall
/// clock from the call.
pub fn serve(
    pty: &mut Pty,
    bank: &Mutex<ServoBank>,
    stop: &AtomicBool,
    pace: Pace,
) -> Result<(), EmulatorError> {
    let start = Instant::now();
    let t0 = lock(bank).time_s();
    let mut line = Line::default();
    let mut buf = [0u8; 4096];
    // Right after an exchange the next instruction is usually on its way: for SPIN the loop
    // reads without sleeping (the master is non-blocking), so it is taken without the
    // scheduler's wake-up latency (the emulator's own share of a bus cycle). An idle emulator
    // sleeps in poll.
    nix::fcntl::fcntl(
        &pty.master,
        nix::fcntl::FcntlArg::F_SETFL(nix::fcntl::OFlag::O_NONBLOCK),
    )
    .map_err(EmulatorError::Pty)?;
    let mut busy_until = start;
    while !stop.load(Ordering::Relaxed) {
        let n = match pty.master.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => 0,
            // No client has the slave open (EIO): wait for one.
            Err(e) if e.raw_os_error() == Some(nix::libc::EIO) => {
                std::thread::sleep(Duration::from_millis(2));
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        let now = start.elapsed().as_secs_f64();
        if n == 0 {
            if Instant::now() >= busy_until {
                lock(bank).advance_to(t0 + now);
                wait_readable(&pty.master, PollTimeout::from(5u8))?;
            }
            continue;
        }
        let (replies, baud) = {
            let mut b = lock(bank);
            b.advance_to(t0 + now);
            (b.handle_bytes_timed(&buf[..n]), b.line_baud())
        };
        match pace {
            Pace::Instant => {
                let out: Vec<u8> = replies.into_iter().flat_map(|r| r.bytes).collect();
                write_all(&mut pty.master, &out)?;
            }
            Pace::Wire => {
                line.host_sends(now, n, baud);
                for r in replies {
                    let due = line.servo_answers(r.bytes.len(), baud, r.return_delay);
                    sleep_until(start, due);
                    write_all(&mut pty.master, &r.bytes)?;
                }
            }
        }
        busy_until = Instant::now() + SPIN;
    }
    Ok(())
}

/// How long the emulator polls without sleeping after an exchange.
const SPIN: Duration = Duration::from_micros(50);

/// Waits up to `timeout` for input on the (non-blocking) master.
fn wait_readable(master: &File, timeout: PollTimeout) -> Result<(), EmulatorError> {
    let mut fds = [PollFd::new(master.as_fd(), PollFlags::POLLIN)];
    match poll(&mut fds, timeout) {
        Ok(_) | Err(nix::Error::EINTR) => Ok(()),
        Err(e) => Err(EmulatorError::Pty(e)),
    }
}

/// Writes all of `bytes` to the non-blocking master. If the client does not read for 100 ms
/// (its input buffer full), the rest is dropped, as bytes nobody reads are lost on a bus.
fn write_all(master: &mut File, mut bytes: &[u8]) -> Result<(), EmulatorError> {
    let mut stalled = 0;
    while !bytes.is_empty() {
        match master.write(bytes) {
            Ok(n) => bytes = &bytes[n..],
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                stalled += 1;
                if stalled > 20 {
                    return Ok(());
                }
                let mut fds = [PollFd::new(master.as_fd(), PollFlags::POLLOUT)];
                match poll(&mut fds, PollTimeout::from(5u8)) {
                    Ok(_) | Err(nix::Error::EINTR) => {}
                    Err(e) => return Err(EmulatorError::Pty(e)),
                }
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

fn lock(bank: &Mutex<ServoBank>) -> std::sync::MutexGuard<'_, ServoBank> {
    // A panic while the bank was locked poisons it; the bank itself is still whole.
    bank.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Sleeps until `due_s` after `start`: the kernel's sleep for all but the last 200 µs (its
/// wake-up is late by up to the timer slack), then a spin on the clock.
fn sleep_until(start: Instant, due_s: f64) {
    // A due time that is not a finite, representable duration (it cannot come from the wire
    // model's finite sums, but must not panic if it did) is "now".
    let Ok(after) = Duration::try_from_secs_f64(due_s.max(0.0)) else {
        return;
    };
    let due = start + after;
    loop {
        let now = Instant::now();
        if now >= due {
            return;
        }
        let left = due - now;
        if left > Duration::from_micros(300) {
            std::thread::sleep(left - Duration::from_micros(200));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// An emulator running on a thread of this process (for the demo, tests and benchmarks).
pub struct EmulatorThread {
    pub link: PathBuf,
    pub bank: Arc<Mutex<ServoBank>>,
    stop: Arc<AtomicBool>,
    join: Option<JoinHandle<Result<(), EmulatorError>>>,
}

impl EmulatorThread {
    pub fn spawn(link: &Path, bank: ServoBank) -> Result<Self, EmulatorError> {
        Self::spawn_paced(link, bank, Pace::Instant)
    }

    /// An emulator answering at `pace`.
    pub fn spawn_paced(link: &Path, bank: ServoBank, pace: Pace) -> Result<Self, EmulatorError> {
        let mut pty = Pty::open(link)?;
        let bank = Arc::new(Mutex::new(bank));
        let stop = Arc::new(AtomicBool::new(false));
        let (b, s) = (bank.clone(), stop.clone());
        let join = std::thread::Builder::new()
            .name("servo-emulator".into())
            .spawn(move || serve(&mut pty, &b, &s, pace))?;
        Ok(EmulatorThread {
            link: link.to_path_buf(),
            bank,
            stop,
            join: Some(join),
        })
    }

    pub fn stop(mut self) -> Result<(), EmulatorError> {
        self.finish()
    }

    fn finish(&mut self) -> Result<(), EmulatorError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.join.take() {
            Some(j) => j.join().expect("emulator thread panicked"),
            None => Ok(()),
        }
    }
}

impl Drop for EmulatorThread {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_due_time_that_is_no_duration_does_not_panic_or_sleep() {
        let t0 = Instant::now();
        for due in [f64::NAN, f64::INFINITY, f64::MAX, -1.0] {
            sleep_until(Instant::now(), due);
        }
        assert!(t0.elapsed() < Duration::from_secs(1));
    }
}
