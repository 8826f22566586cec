//! The Feetech HLS serial-bus protocol, sans-IO: packet framing and decoding ([`codec`]) and
//! the control table, value encodings and fault bits ([`table`]).

pub mod codec;
pub mod table;

pub use codec::{Frame, FrameDecoder, Instruction, Status, BROADCAST};
pub use table::{addr, Fault, Faults, Feedback};
