//! Serial bytes: the driver's frame decoder and instruction parser, and the emulator's servo
//! bank answering them. Nothing may panic; every reply must be a frame the decoder accepts.
#![no_main]
use std::sync::OnceLock;

use feetech::codec::{FrameDecoder, Instruction};
use hand_agent::sim::ServoBank;
use libfuzzer_sys::fuzz_target;

fn cfg() -> &'static tasks::HandConfig {
    static C: OnceLock<tasks::HandConfig> = OnceLock::new();
    C.get_or_init(|| {
        tasks::HandConfig::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/hands/left.toml"))
            .expect("hand config")
    })
}

fuzz_target!(|data: &[u8]| {
    let mut dec = FrameDecoder::new();
    dec.push(data);
    while let Some(f) = dec.next_frame() {
        let _ = Instruction::from_frame(&f);
        let _ = f.as_status();
    }
    let mut bank: ServoBank = hand_agent::backend::sim_bank(cfg(), None);
    let out = bank.handle_bytes(data);
    let mut back = FrameDecoder::new();
    back.push(&out);
    while back.next_frame().is_some() {}
    assert_eq!(back.stats.bad_checksums, 0, "the bank wrote a frame with a bad checksum");
});
