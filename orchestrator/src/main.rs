//! `orchestrator`: the command line of the orchestrator.
//!
//! - `orchestrator demo`: two simulated hand agents and the bimanual protocol, on loopback;
//! - `orchestrator run PROTOCOL --embodiment FILE --deployment FILE`: agents already running;
//! - `orchestrator check PROTOCOL --embodiment FILE`: validate and predict, no motion;
//! - `orchestrator agents`: live agents and their state;
//! - `orchestrator arm fk|ik|check`: the arm adapters.

// `unsafe` only in the modules allowed it below (system calls), each block with a SAFETY line.
#![deny(unsafe_code)]

#[macro_use]
extern crate hand_agent;

use std::process::ExitCode;

use anyhow::Result;
use clap::Parser;

use cli::args::{Cli, Command};

mod cli;

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Completions { shell } => completions(shell)?,
        Command::ArmAgent {
            cmd: cli::args::ArmAgentCmd::Run(a),
        } => arm_agent::cli::run(a)?,
        Command::HandAgent {
            cmd: cli::args::HandAgentCmd::Run(a),
        } => hand_agent::agent::run_cli::run(a)?,
        Command::View(a) => cli::cell::view(a)?,
        Command::Replay(a) => cli::records::replay(a)?,
        Command::Verify { run_dir, key } => cli::records::verify(&run_dir, key.as_deref())?,
        Command::Rerun(a) => cli::rerun::rerun(a)?,
        Command::Runs { cmd } => cli::records::runs(cmd)?,
        Command::Report { run_dir } => cli::records::report(&run_dir)?,
        Command::Demo(a) => cli::run::demo_cmd(a)?,
        Command::Run(a) => cli::run::run_on(a)?,
        Command::Check(a) => cli::run::check(a)?,
        Command::Router(a) => cli::cell::router_cmd(a)?,
        Command::Certs {
            out,
            names,
            days,
            record_key,
        } => {
            let mut files = if names.is_empty() {
                vec![]
            } else {
                orchestrator::certs::issue(&orchestrator::certs::Request {
                    out: out.clone(),
                    names,
                    days,
                })?
            };
            if record_key {
                files.extend(orchestrator::certs::record_key(&out)?);
            }
            for f in files {
                out!("wrote {}", f.display());
            }
        }
        Command::Agents(a) => cli::cell::agents(a)?,
        Command::Campaign(a) => cli::campaign::campaign(a)?,
        Command::Pause(a) => cli::cell::run_control(a, protocol::RunAction::Pause)?,
        Command::Resume(a) => cli::cell::run_control(a, protocol::RunAction::Resume)?,
        Command::Abort(a) => cli::cell::run_control(a, protocol::RunAction::Abort)?,
        Command::Estop(a) => cli::cell::estop(a)?,
        Command::Reset(a) => cli::cell::reset(a)?,
        Command::Arm { cmd } => cli::arm::arm(cmd)?,
    }
    Ok(())
}

/// A shell's completion script on stdout (a closed stdout is an error, never a panic).
fn completions(shell: clap_complete::Shell) -> Result<()> {
    use clap::CommandFactory;
    use std::io::Write;
    let mut script = vec![];
    clap_complete::generate(shell, &mut Cli::command(), "orchestrator", &mut script);
    std::io::stdout().write_all(&script)?;
    Ok(())
}

fn main() -> ExitCode {
    agent_runtime::net::init_logging();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("orchestrator: {e:#}");
            ExitCode::from(cli::exit::code_of(&e))
        }
    }
}
