//! The command line, as clap reads it: every subcommand (their shared argument groups are
//! [`super::common`]'s).

use std::path::PathBuf;

use clap::{Parser, Subcommand};

use super::common::RunControlArgs;

#[derive(Parser)]
#[command(
    name = "orchestrator",
    version,
    about = "Orchestrates Cartesian Hands and the arms that carry them"
)]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
}

/// `orchestrator hand-agent run …`: what `hand-agent run` does, from this binary.
#[derive(Subcommand)]
pub(crate) enum HandAgentCmd {
    /// Serve one hand (the same arguments as `hand-agent run`).
    Run(hand_agent::agent::run_cli::RunArgs),
}

/// `orchestrator arm-agent run …`: what `arm-agent run` does, from this binary.
#[derive(Subcommand)]
pub(crate) enum ArmAgentCmd {
    /// Serve one arm (the same arguments as `arm-agent run`).
    Run(arm_agent::cli::RunArgs),
}

#[derive(Subcommand)]
pub(crate) enum Command {
    /// Print the completion script of this command for a shell (e.g. `orchestrator completions
    /// bash > /etc/bash_completion.d/orchestrator`).
    Completions {
        /// The shell.
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
    /// Serve an arm as `arm-agent run` does (how `demo` starts its arm agents).
    #[command(hide = true)]
    ArmAgent {
        #[command(subcommand)]
        cmd: ArmAgentCmd,
    },
    /// Serve a hand as `hand-agent run` does (how `demo` starts its agents without a second
    /// binary).
    #[command(hide = true)]
    HandAgent {
        #[command(subcommand)]
        cmd: HandAgentCmd,
    },
    /// Run the bimanual transfer on two simulated hand agents (separate processes, zenoh peers on
    /// loopback): open the tube || prepare the pipette -> position the arms -> dispense -> close.
    Demo(super::run::DemoArgs),
    /// Run a protocol on agents that are already running (possibly on other computers).
    Run(super::run::RunArgs),
    /// Validate a protocol and print its predicted timeline; nothing moves.
    Check(super::run::CheckArgs),
    /// List live hand and arm agents and their state.
    Agents(super::cell::AgentsArgs),
    /// The deployment's zenoh router (every process its client), with the deployment's TLS
    /// and access control. `--print-config` writes the equivalent JSON5 for a stock `zenohd`.
    Router(super::cell::RouterArgs),
    /// Issue a CA (reused if DIR has one) and a certificate per name, for mutual TLS. Names are
    /// roles: router, orchestrator, operator, agent-<hand>.
    Certs {
        /// Folder the CA, the certificates and their keys are written to (keys 0600).
        #[arg(long)]
        out: PathBuf,
        /// Comma-separated common names.
        #[arg(long, value_delimiter = ',', required_unless_present = "record_key")]
        names: Vec<String>,
        /// Validity in days from now (negative: already expired, for refusal tests).
        #[arg(long, default_value_t = 365, allow_hyphen_values = true)]
        days: i64,
        /// Also make the Ed25519 key that signs run records (`record-key.pem`, 0600, and
        /// `record-key.pub`): keep it outside the runs folder.
        #[arg(long)]
        record_key: bool,
    },
    /// Pause a run: each hand finishes its current primitive step and holds, arms stop at their
    /// next waypoint, nothing new is dispatched.
    Pause(RunControlArgs),
    /// Resume a paused run where it stood.
    Resume(RunControlArgs),
    /// Abort a run: everything stops, grasps are kept, the run ends `aborted`.
    Abort(RunControlArgs),
    /// Emergency stop: every agent stops within a control tick and latches until `reset`.
    Estop(super::cell::EstopArgs),
    /// Clear a hand's latched e-stop, fault or stop (after checking the cell). Refused while
    /// the e-stop is still being published.
    Reset(super::cell::ResetArgs),
    /// Fault campaigns on the bimanual transfer with real processes: r1 (SIGKILL a hand agent at
    /// random moments), r2 (SIGSTOP the orchestrator at random moments, time scale 1).
    Campaign(super::campaign::CampaignArgs),
    /// Serve the live web page of the cell's runs as a separate zenoh client (default role
    /// operator). Read-only unless --control.
    View(super::cell::ViewArgs),
    /// Play a run record back into the live view (read-only).
    Replay(super::records::ReplayArgs),
    /// Rewrite a run's self-contained report (`<RUN_DIR>/report.html`) from its record. Names
    /// each file and line it could not read and renders the rest (exit status 1 then).
    Report {
        /// A run's record folder (runs/<id>).
        run_dir: PathBuf,
    },
    /// Check a run record: its hash chain line by line, that summary.json closes it and is the
    /// record's own end, that the snapshot's files are the ones recorded, and who signed its
    /// head. Prints OK, or the first thing that breaks it (exit status 1).
    Verify {
        /// A run's record folder (runs/<id>).
        run_dir: PathBuf,
        /// The record must be signed by this key (a `record-key.pub`, or the key itself):
        /// without it, a signature only says some key signed.
        #[arg(long, value_name = "FILE")]
        key: Option<PathBuf>,
    },
    /// Run a record's snapshot again (its protocol, embodiment, workstation, hands, objects
    /// and procedures, not today's files) on simulated agents, and compare the outcome with
    /// the record: verdicts, node order, measurements and the world at the end, within stated
    /// tolerances. Prints the differences (exit status 1 if any).
    Rerun(super::rerun::RerunArgs),
    /// The runs folder: list the records, show one, prune old ones.
    Runs {
        #[command(subcommand)]
        cmd: super::records::RunsCmd,
    },
    /// Arm kinematics and approach planning for an embodiment.
    Arm {
        #[command(subcommand)]
        cmd: super::arm::ArmCmd,
    },
}
