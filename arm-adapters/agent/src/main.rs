//! `arm-agent`: one arm as a zenoh peer (`arm-agent run --arm <name> --embodiment <file>`).

#![forbid(unsafe_code)]

use clap::Parser;

#[derive(Parser)]
#[command(name = "arm-agent", about = "One arm of the cell as a zenoh peer")]
enum Cli {
    /// Serve one arm until SIGINT or SIGTERM.
    Run(arm_agent::cli::RunArgs),
    /// Connect to a robot, read one state and say whether it can move (nothing moves); exit 2
    /// when it cannot.
    Check(arm_agent::cli::CheckArgs),
}

fn main() {
    agent_runtime::net::init_logging();
    let r = match Cli::parse() {
        Cli::Run(a) => arm_agent::cli::run(a),
        Cli::Check(a) => match arm_agent::cli::check(a) {
            Ok(true) => Ok(()),
            // The check ran and the robot failed it (docs/exit-codes.md).
            Ok(false) => std::process::exit(4),
            Err(e) => Err(e),
        },
    };
    if let Err(e) = r {
        eprintln!("arm-agent: {e:#}");
        std::process::exit(1);
    }
}
