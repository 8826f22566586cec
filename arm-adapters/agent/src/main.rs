//! `arm-agent`: one arm as a zenoh peer (`arm-agent run --arm <name> --embodiment <file>`).

use clap::Parser;

#[derive(Parser)]
#[command(name = "arm-agent", about = "One arm of the cell as a zenoh peer")]
enum Cli {
    /// Serve one arm until SIGINT or SIGTERM.
    Run(arm_agent::cli::RunArgs),
}

fn main() {
    agent_runtime::net::init_logging();
    let r = match Cli::parse() {
        Cli::Run(a) => arm_agent::cli::run(a),
    };
    if let Err(e) = r {
        eprintln!("arm-agent: {e:#}");
        std::process::exit(1);
    }
}
