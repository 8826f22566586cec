//! `hand-agent`: the command line of one Cartesian Hand.
//!
//! - `hand-agent demo [--bus sim|pty]`: home the hand, close both grippers on two objects and
//!   print what it felt (contact positions, widths, hold forces, bus figures);
//! - `hand-agent emulate --link PATH`: play seven HLS servos on a pseudo-terminal until killed;
//! - `hand-agent model`: print the hand model (joints, Jacobian, workspace, rack force).

/// `println!` and `print!` that never panic: a closed stdout (`| head`, a dropped terminal) loses
/// the text, not the process.
macro_rules! out {
    () => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout());
    }};
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

/// [`out!`] without the newline.
#[allow(unused_macros)]
macro_rules! out_part {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($t)*);
        let _ = std::io::stdout().flush();
    }};
}

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
