//! Wire timing of a half-duplex Feetech bus, for the emulator's `--pace wire`: when the last
//! byte of an instruction reaches the servos, and when each status packet has fully reached the
//! host. Pure arithmetic on seconds; the emulator owns the clock.
//!
//! - A byte takes 10 bits (8N1) at the line's baud.
//! - The line carries one thing at a time. Bytes the host writes while the servos are still
//!   answering, or while earlier bytes are still on the wire, wait for it.
//! - A servo answers after its return delay (register 7, 2 µs units) plus its processing time,
//!   counted from the end of the instruction or, in a sync-read, from the end of the reply of
//!   the servo before it.
//!
//! The processing time is not in any datasheet we have. It is fitted to the one hardware figure
//! the project has (facts file): a 7-servo sync-read of 6 bytes at 1 Mbaud took 1.47 ms. The
//! bytes alone take 0.99 ms (15 out, 7 × 12 back), which leaves 68.6 µs per reply. That lumps
//! the servo's turnaround with the USB adapter's share. [`sync_read_s`] gives the model's figure
//! for any such read.

/// Each servo's processing time before it answers (see the module doc).
pub const PROCESSING_S: f64 = 68.6e-6;

/// Bits per byte on the wire: start, 8 data, stop.
pub const BITS_PER_BYTE: f64 = 10.0;

/// The baud a servo's BAUD register (address 6) selects (facts file), if it is one of them.
pub fn baud_of_index(index: u8) -> Option<u32> {
    Some(match index {
        0 => 1_000_000,
        1 => 500_000,
        2 => 250_000,
        3 => 128_000,
        4 => 115_200,
        5 => 76_800,
        6 => 57_600,
        7 => 38_400,
        _ => return None,
    })
}

/// Seconds `bytes` take on the wire at `baud`.
pub fn bytes_s(bytes: usize, baud: u32) -> f64 {
    bytes as f64 * BITS_PER_BYTE / f64::from(baud.max(1))
}

/// The model's time for a sync-read of `servos` servos, `len` bytes each, at `baud` with return
/// delay 0: from the host's first byte to the last reply's last byte.
pub fn sync_read_s(servos: usize, len: usize, baud: u32) -> f64 {
    // FF FF FE LEN 82 addr len id.. CHK, and each reply FF FF ID LEN ERR data.. CHK.
    let instruction = 8 + servos;
    let reply = 6 + len;
    bytes_s(instruction + servos * reply, baud) + servos as f64 * PROCESSING_S
}

/// The state of the line: when it is next free.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Line {
    busy_until_s: f64,
}

impl Line {
    /// The host wrote `bytes` bytes at `t_s`: when the last of them has reached the servos.
    pub fn host_sends(&mut self, t_s: f64, bytes: usize, baud: u32) -> f64 {
        let end = t_s.max(self.busy_until_s) + bytes_s(bytes, baud);
        self.busy_until_s = end;
        end
    }

    /// A servo whose return delay register reads `return_delay` answers `bytes` bytes: when the
    /// last of them has reached the host. Called in reply order, after [`Line::host_sends`].
    pub fn servo_answers(&mut self, bytes: usize, baud: u32, return_delay: u8) -> f64 {
        let start = self.busy_until_s + f64::from(return_delay) * 2e-6 + PROCESSING_S;
        let end = start + bytes_s(bytes, baud);
        self.busy_until_s = end;
        end
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_seed_figure_is_the_models_seven_servo_sync_read() {
        let t = sync_read_s(7, 6, 1_000_000);
        assert!((t - 1.47e-3).abs() < 1e-6, "{t}");
        // The same through the line: one instruction, then seven replies in turn.
        let mut line = Line::default();
        let rx = line.host_sends(0.0, 15, 1_000_000);
        assert!((rx - 150e-6).abs() < 1e-12);
        let mut end = 0.0;
        for _ in 0..7 {
            end = line.servo_answers(12, 1_000_000, 0);
        }
        assert!((end - t).abs() < 1e-12, "{end} vs {t}");
    }

    #[test]
    fn bytes_written_while_the_line_is_busy_wait_for_it() {
        let mut line = Line::default();
        // A 63-byte sync-write takes 630 µs; a sync-read written 10 µs later queues behind it.
        let w = line.host_sends(0.0, 63, 1_000_000);
        let r = line.host_sends(10e-6, 15, 1_000_000);
        assert!(
            (w - 630e-6).abs() < 1e-12 && (r - 780e-6).abs() < 1e-12,
            "{w} {r}"
        );
        // A host that waits for an idle line starts at once.
        let later = line.host_sends(1.0, 6, 1_000_000);
        assert!((later - 1.000_06).abs() < 1e-12);
    }

    #[test]
    fn return_delay_and_baud_slow_the_reply() {
        let mut line = Line::default();
        line.host_sends(0.0, 6, 115_200);
        let end = line.servo_answers(6, 115_200, 250);
        let expect = bytes_s(12, 115_200) + 500e-6 + PROCESSING_S;
        assert!((end - expect).abs() < 1e-12, "{end} vs {expect}");
        assert_eq!(baud_of_index(4), Some(115_200));
        assert_eq!(baud_of_index(8), None);
    }
}
