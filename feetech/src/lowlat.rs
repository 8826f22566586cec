//! Low latency on USB-serial adapters. An FTDI adapter holds received bytes for its
//! `latency_timer` (16 ms by default) before passing them to the host, which alone turns a
//! 1.5 ms sync-read into 16 ms and breaks a 50 Hz loop; Dynamixel and Feetech users set it to
//! 1 ms as a known first step. Opening a real adapter therefore lowers the timer where sysfs lets
//! us, sets the tty's `ASYNC_LOW_LATENCY` flag (TIOCSSERIAL), and a ping round trip above
//! [`SLOW_PING_MS`] is reported with the fix. The sysfs part takes its root as an argument, so a
//! test runs it on a fake tree.

use std::path::{Path, PathBuf};

/// A ping round trip above this is too slow for the 50 Hz loop's bus budget (ms).
pub const SLOW_PING_MS: f64 = 2.0;

/// What became of an adapter's latency timer.
#[derive(Debug, Clone, PartialEq)]
pub enum Timer {
    /// No `latency_timer` for this device (not an FTDI adapter, or a pty).
    NotFtdi,
    /// Already at `ms`.
    Low { ms: u32 },
    /// Lowered from `from_ms` to 1 ms.
    Lowered { from_ms: u32 },
    /// At `from_ms` and could not be lowered (permissions): the fix is in `why`.
    Denied {
        file: PathBuf,
        from_ms: u32,
        why: String,
    },
}

impl Timer {
    /// One line for the person at the bench.
    pub fn describe(&self) -> String {
        match self {
            Timer::NotFtdi => "no FTDI latency timer for this device".into(),
            Timer::Low { ms } => format!("FTDI latency timer at {ms} ms"),
            Timer::Lowered { from_ms } => format!("FTDI latency timer lowered from {from_ms} ms to 1 ms"),
            Timer::Denied { file, from_ms, why } => format!(
                "FTDI latency timer at {from_ms} ms and not writable ({why}): run `echo 1 | sudo tee {}` or add a udev rule (ATTR{{latency_timer}}=\"1\")",
                file.display()
            ),
        }
    }
}

/// The `latency_timer` file of the USB-serial device behind `dev` (a symlink such as
/// `/dev/serial/by-id/...` is followed), under the sysfs tree at `sysfs`.
pub fn latency_timer_file(sysfs: &Path, dev: &Path) -> Option<PathBuf> {
    let real = std::fs::canonicalize(dev).unwrap_or_else(|_| dev.to_path_buf());
    let name = real.file_name()?.to_str()?;
    let f = sysfs
        .join("bus/usb-serial/devices")
        .join(name)
        .join("latency_timer");
    f.is_file().then_some(f)
}

/// Lowers the latency timer of `dev`'s adapter to 1 ms where it is higher and sysfs allows.
pub fn lower_latency_timer(sysfs: &Path, dev: &Path) -> Timer {
    let Some(file) = latency_timer_file(sysfs, dev) else {
        return Timer::NotFtdi;
    };
    let read = |f: &Path| {
        std::fs::read_to_string(f)
            .ok()
            .and_then(|t| t.trim().parse::<u32>().ok())
    };
    let Some(ms) = read(&file) else {
        return Timer::NotFtdi;
    };
    if ms <= 1 {
        return Timer::Low { ms };
    }
    match std::fs::write(&file, "1\n") {
        Ok(()) if read(&file) == Some(1) => Timer::Lowered { from_ms: ms },
        Ok(()) => Timer::Denied {
            file,
            from_ms: ms,
            why: "the driver kept its value".into(),
        },
        Err(e) => Timer::Denied {
            file,
            from_ms: ms,
            why: e.to_string(),
        },
    }
}

/// The kernel's `struct serial_struct` (linux/serial.h), for TIOCGSERIAL/TIOCSSERIAL.
#[repr(C)]
#[derive(Default)]
struct SerialStruct {
    kind: i32,
    line: i32,
    port: u32,
    irq: i32,
    flags: i32,
    xmit_fifo_size: i32,
    custom_divisor: i32,
    baud_base: i32,
    close_delay: u16,
    io_type: i8,
    reserved_char: i8,
    hub6: i32,
    closing_wait: u16,
    closing_wait2: u16,
    iomem_base: usize,
    iomem_reg_shift: u16,
    port_high: u32,
    iomap_base: usize,
}

/// `ASYNC_LOW_LATENCY` in `serial_struct.flags`.
const ASYNC_LOW_LATENCY: i32 = 1 << 13;

#[cfg(target_os = "linux")]
nix::ioctl_read_bad!(tiocgserial, nix::libc::TIOCGSERIAL, SerialStruct);
#[cfg(target_os = "linux")]
nix::ioctl_write_ptr_bad!(tiocsserial, nix::libc::TIOCSSERIAL, SerialStruct);

/// Sets the tty's `ASYNC_LOW_LATENCY` flag: `Ok(true)` if it is set now, `Ok(false)` if the
/// device has no serial driver to ask (a pty answers ENOTTY).
#[cfg(target_os = "linux")]
pub fn set_async_low_latency(fd: std::os::unix::io::RawFd) -> std::io::Result<bool> {
    let mut s = SerialStruct::default();
    // SAFETY: `fd` is an open descriptor; the kernel fills `s`, a repr(C) serial_struct.
    if let Err(e) = unsafe { tiocgserial(fd, &mut s) } {
        return match e {
            nix::errno::Errno::ENOTTY | nix::errno::Errno::EINVAL => Ok(false),
            e => Err(e.into()),
        };
    }
    if s.flags & ASYNC_LOW_LATENCY != 0 {
        return Ok(true);
    }
    s.flags |= ASYNC_LOW_LATENCY;
    // SAFETY: as above; the kernel reads `s`.
    unsafe { tiocsserial(fd, &s) }.map_err(std::io::Error::from)?;
    Ok(true)
}

#[cfg(not(target_os = "linux"))]
pub fn set_async_low_latency(_fd: i32) -> std::io::Result<bool> {
    Ok(false)
}

/// The warning for a slow ping round trip, naming the fix; None if it is fast enough.
pub fn slow_ping_advice(rtt_ms: f64, timer: &Timer) -> Option<String> {
    if rtt_ms <= SLOW_PING_MS {
        return None;
    }
    let fix = match timer {
        Timer::Denied { .. } | Timer::Low { .. } | Timer::Lowered { .. } => timer.describe(),
        Timer::NotFtdi => "check the adapter's own latency setting (CH340/CP210x have none; a hub or a VM adds delay), the servos' return delay (register 7) and the baud".into(),
    };
    Some(format!(
        "ping round trip {rtt_ms:.2} ms is above {SLOW_PING_MS} ms: the 50 Hz loop will miss its bus budget; {fix}"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fake sysfs with one FTDI adapter `ttyUSB0` at `ms`, and `/dev` links to it.
    fn tree(tag: &str, ms: &str) -> (PathBuf, PathBuf) {
        let root = std::env::temp_dir().join(format!("lowlat-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let dev = root.join("bus/usb-serial/devices/ttyUSB0");
        std::fs::create_dir_all(&dev).unwrap();
        std::fs::write(dev.join("latency_timer"), ms).unwrap();
        let devdir = root.join("dev");
        std::fs::create_dir_all(devdir.join("serial/by-id")).unwrap();
        std::fs::write(devdir.join("ttyUSB0"), "").unwrap();
        std::os::unix::fs::symlink(
            devdir.join("ttyUSB0"),
            devdir.join("serial/by-id/usb-FTDI_FT232R-if00-port0"),
        )
        .unwrap();
        (root, devdir)
    }

    #[test]
    fn an_ftdi_timer_is_lowered_through_a_by_id_link_and_others_are_left_alone() {
        let (root, dev) = tree("lowered", "16\n");
        let by_id = dev.join("serial/by-id/usb-FTDI_FT232R-if00-port0");
        assert_eq!(
            latency_timer_file(&root, &by_id),
            Some(root.join("bus/usb-serial/devices/ttyUSB0/latency_timer"))
        );
        assert_eq!(
            lower_latency_timer(&root, &by_id),
            Timer::Lowered { from_ms: 16 }
        );
        assert_eq!(lower_latency_timer(&root, &by_id), Timer::Low { ms: 1 });
        // A pty or a CDC-ACM device has no timer.
        assert_eq!(
            lower_latency_timer(&root, Path::new("/dev/pts/3")),
            Timer::NotFtdi
        );
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_timer_that_cannot_be_written_names_the_fix_and_a_slow_ping_says_so() {
        let (root, dev) = tree("denied", "16\n");
        let f = root.join("bus/usb-serial/devices/ttyUSB0/latency_timer");
        // Read-only, as sysfs is to a user without the dialout rule (root writes it anyway).
        let mut perm = std::fs::metadata(&f).unwrap().permissions();
        std::os::unix::fs::PermissionsExt::set_mode(&mut perm, 0o444);
        std::fs::set_permissions(&f, perm).unwrap();
        let t = lower_latency_timer(&root, &dev.join("ttyUSB0"));
        // SAFETY: geteuid has no preconditions and cannot fail.
        let root_user = unsafe { nix::libc::geteuid() } == 0;
        if root_user {
            assert_eq!(
                t,
                Timer::Lowered { from_ms: 16 },
                "root writes a read-only file"
            );
        } else {
            assert!(matches!(&t, Timer::Denied { from_ms: 16, .. }), "{t:?}");
            assert!(t.describe().contains("sudo tee"), "{}", t.describe());
        }
        let denied = Timer::Denied {
            file: f.clone(),
            from_ms: 16,
            why: "Permission denied".into(),
        };
        let w = slow_ping_advice(16.4, &denied).unwrap();
        assert!(
            w.contains("16.40 ms is above 2 ms") && w.contains("latency_timer"),
            "{w}"
        );
        assert!(slow_ping_advice(0.6, &denied).is_none());
        assert!(slow_ping_advice(5.0, &Timer::NotFtdi)
            .unwrap()
            .contains("return delay"));
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_pty_has_no_serial_driver_to_set_low_latency_on() {
        let pty = nix::pty::openpty(None, None).unwrap();
        use std::os::fd::AsRawFd;
        assert!(!set_async_low_latency(pty.slave.as_raw_fd()).unwrap());
    }
}
