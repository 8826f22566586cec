//! The servo-bus emulator: a [`ServoBank`] on the far end of a pseudo-terminal.
//!
//! It opens a pty pair, puts it in raw mode, symlinks the slave device to the path the user gave,
//! and answers the bytes written to that device exactly as the servos on a USB-serial adapter
//! would, with the physics paced to wall-clock time. Any serial client (this project's
//! [`crate::bus::SerialBus`], a vendor tool) can open the link path as if it were the adapter.
//! The emulator keeps its own handle on the slave open, so clients may come and go.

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

use crate::sim::ServoBank;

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

/// Serves `bank` on `pty` until `stop` is set. Physics follows the wall clock from the call.
pub fn serve(
    pty: &mut Pty,
    bank: &Mutex<ServoBank>,
    stop: &AtomicBool,
) -> Result<(), EmulatorError> {
    let start = Instant::now();
    let t0 = bank.lock().expect("bank").time_s();
    let mut buf = [0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        let ready = {
            let mut fds = [PollFd::new(pty.master.as_fd(), PollFlags::POLLIN)];
            match poll(&mut fds, PollTimeout::from(5u8)) {
                Ok(n) => {
                    n > 0
                        && fds[0]
                            .revents()
                            .is_some_and(|r| r.contains(PollFlags::POLLIN))
                }
                Err(nix::Error::EINTR) => false,
                Err(e) => return Err(EmulatorError::Pty(e)),
            }
        };
        let now = t0 + start.elapsed().as_secs_f64();
        if !ready {
            bank.lock().expect("bank").advance_to(now);
            continue;
        }
        let n = match pty.master.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) if e.raw_os_error() == Some(nix::libc::EIO) => {
                std::thread::sleep(Duration::from_millis(2));
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        let reply = {
            let mut b = bank.lock().expect("bank");
            b.advance_to(now);
            b.handle_bytes(&buf[..n])
        };
        if !reply.is_empty() {
            pty.master.write_all(&reply)?;
        }
    }
    Ok(())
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
        let mut pty = Pty::open(link)?;
        let bank = Arc::new(Mutex::new(bank));
        let stop = Arc::new(AtomicBool::new(false));
        let (b, s) = (bank.clone(), stop.clone());
        let join = std::thread::Builder::new()
            .name("servo-emulator".into())
            .spawn(move || serve(&mut pty, &b, &s))?;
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
