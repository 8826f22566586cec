//! The live cell: the web view, the router, the agents list, run control and the e-stop.

use std::path::PathBuf;

use super::common::{NetArgs, RunControlArgs, DEFAULT_CONFIG_DIR};
use super::load::load_hands;
use super::{operator_name, runtime, shutdown_signal, subject};
use anyhow::{bail, Context, Result};

#[derive(clap::Args, Clone)]
pub(crate) struct ViewArgs {
    #[command(flatten)]
    pub(crate) net: NetArgs,
    /// Address the page is served on (host:port).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub(crate) listen: String,
    /// Enable the pause, resume, abort and e-stop buttons, for a browser that opens the address
    /// printed at start (its #token=… fragment is the key; every other request is refused).
    #[arg(long)]
    pub(crate) control: bool,
    /// Show this run only (default: the first run the view hears of).
    #[arg(long, value_parser = tasks::name::arg)]
    pub(crate) run: Option<String>,
    /// Another `Host` name the view answers (e.g. this computer's name, for a view on 0.0.0.0);
    /// its address and localhost always are.
    #[arg(long, value_name = "NAME")]
    pub(crate) allow_host: Vec<String>,
}

#[derive(clap::Args, Clone)]
pub(crate) struct RouterArgs {
    /// Deployment file: the cell's agents, zenoh endpoints and certificates, time scale, deadman
    /// and token.
    #[arg(long)]
    pub(crate) deployment: PathBuf,
    /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
    /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
    /// checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
    pub(crate) config_dir: PathBuf,
    /// Print the router's zenoh configuration (JSON5, for a stock zenohd) and exit.
    #[arg(long)]
    pub(crate) print_config: bool,
}

#[derive(clap::Args, Clone)]
pub(crate) struct AgentsArgs {
    #[command(flatten)]
    pub(crate) net: NetArgs,
}

#[derive(clap::Args, Clone)]
pub(crate) struct EstopArgs {
    /// Why, in words: said to the agents and written in the record.
    #[arg(long, default_value = "operator e-stop")]
    pub(crate) reason: String,
    #[command(flatten)]
    pub(crate) net: NetArgs,
}

#[derive(clap::Args, Clone)]
pub(crate) struct ResetArgs {
    /// The hand to reset (its agent's name).
    #[arg(long, value_parser = tasks::name::arg)]
    pub(crate) hand: String,
    #[command(flatten)]
    pub(crate) net: NetArgs,
}

/// Runs the deployment's router until SIGINT/SIGTERM. Exits non-zero if it cannot listen.
pub(crate) async fn router(z: &hand_agent::agent::ZenohOptions) -> Result<()> {
    let session = zenoh::open(z.config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh router: {e}"))?;
    out!(
        "router {} listening on {}{}{}",
        session.zid(),
        z.listen.join(", "),
        if z.tls.is_some() { " (mutual TLS)" } else { "" },
        if z.acl.is_some() {
            " (access control on)"
        } else {
            ""
        },
    );
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
    let _ = session.close().await;
    Ok(())
}

/// Puts one message on a key expression and waits a moment so it is delivered.
pub(crate) async fn put_once(
    zenoh: &hand_agent::agent::ZenohOptions,
    key: &str,
    payload: Vec<u8>,
) -> Result<()> {
    let session = zenoh::open(zenoh.config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    // Let the session find its peers before publishing.
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    session
        .put(key, payload)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    let _ = session.close().await;
    Ok(())
}

pub(crate) fn run_control(a: RunControlArgs, action: protocol::RunAction) -> Result<()> {
    let (z, token) = a.net.resolve()?;
    let msg = protocol::RunControl::new(
        &a.run,
        action,
        a.reason,
        Some(subject(&z)),
        hand_agent::agent::clock_s(),
        token.as_ref().map(protocol::secret::Secret::expose),
    );
    let key = protocol::run_control(&a.run, action);
    runtime()?.block_on(put_once(&z, &key, protocol::encode(&msg)))?;
    out!("{action:?} sent to run `{}` on {key}", a.run);
    Ok(())
}

/// `orchestrator view`: the live page of the cell as a separate zenoh client, until Ctrl-C.
pub(crate) fn view(a: ViewArgs) -> Result<()> {
    let ViewArgs {
        net,
        listen,
        control,
        run,
        allow_host,
    } = a;
    let (z, token) = net.resolve_as(super::common::CliRole::Operator)?;
    let hands = load_hands(&net.config_dir)?;
    let role = net
        .role
        .unwrap_or(super::common::CliRole::Operator)
        .name()
        .to_string();
    runtime()?.block_on(async {
        let session = zenoh::open(z.config()?)
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        let v = orchestrator::view::live(
            session.clone(),
            orchestrator::view::LiveOptions {
                listen: &listen,
                control,
                by: &operator_name(&role),
                run: run.as_deref(),
                control_key: token,
                allow_hosts: &allow_host,
                travel: orchestrator::view::travel(&hands),
                title: "Cartesian Hand — live view",
            },
        )
        .await
        .with_context(|| format!("--listen {listen}"))?;
        out!(
            "live view: {} ({})",
            v.url(),
            if control { "control ON" } else { "read-only" }
        );
        shutdown_signal().await;
        let _ = session.close().await;
        anyhow::Ok(())
    })?;
    Ok(())
}

/// `orchestrator router`: the deployment's router until killed, or its config (`--print-config`).
pub(crate) fn router_cmd(a: RouterArgs) -> Result<()> {
    let RouterArgs {
        deployment,
        config_dir,
        print_config,
    } = a;
    let dep = orchestrator::deploy::Deployment::load(&deployment, &config_dir)?;
    let z = agent_runtime::net::options_for(&dep, &protocol::deploy::Role::Router)?;
    if print_config {
        use std::io::Write;
        writeln!(
            std::io::stdout(),
            "{}",
            serde_json::to_string_pretty(&z.json())?
        )
        .context("writing the config")?;
        return Ok(());
    }
    runtime()?.block_on(router(&z))?;
    Ok(())
}

/// `orchestrator agents`: every live hand agent and its state.
pub(crate) fn agents(a: AgentsArgs) -> Result<()> {
    let AgentsArgs { net } = a;
    let (zenoh, token) = net.resolve()?;
    runtime()?.block_on(async {
        let session = zenoh::open(zenoh.config()?)
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        tokio::time::sleep(std::time::Duration::from_millis(300)).await;
        let replies = session
            .liveliness()
            .get(protocol::ALL_HANDS_ALIVE)
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        let mut hands = vec![];
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                let k = s.key_expr().as_str();
                hands.push(
                    k.trim_start_matches("cartesian/v1/hand/")
                        .trim_end_matches("/alive")
                        .to_string(),
                );
            }
        }
        if hands.is_empty() {
            out!("no live hand agents");
        }
        for h in hands {
            let msg = protocol::ToAgent {
                version: protocol::VERSION,
                id: "agents".into(),
                run: None,
                token: token.as_ref().map(|t| t.expose().to_string()),
                run_secret: None,
                force: false,
                command: protocol::Command::Status,
            };
            match orchestrator::exec::command(&session, &h, &msg, std::time::Duration::from_secs(2))
                .await
            {
                Ok(r) => {
                    let st = r
                        .state
                        .map(|s| serde_json::to_string(&s).unwrap_or_default())
                        .unwrap_or_default();
                    out!("{h}: {st}");
                }
                Err(e) => out!("{h}: {e}"),
            }
        }
        // The arm agents, each as `arm <name>: <state>`.
        let replies = session
            .liveliness()
            .get(protocol::arm::ALL_ARMS_ALIVE)
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        let mut arms = vec![];
        while let Ok(r) = replies.recv_async().await {
            if let Some(a) = r
                .result()
                .ok()
                .and_then(|s| protocol::arm::arm_of_key(s.key_expr().as_str(), "alive"))
            {
                arms.push(a.to_string());
            }
        }
        for a in arms {
            let msg = protocol::arm::ToArm {
                token: token.as_ref().map(|t| t.expose().to_string()),
                ..protocol::arm::ToArm::new("agents", protocol::arm::ArmCommand::Status)
            };
            let r = agent_runtime::client::command::<agent_runtime::wire::ArmWire>(
                &session,
                &a,
                &msg,
                std::time::Duration::from_secs(2),
            )
            .await;
            match r {
                Ok(r) => out!(
                    "arm {a}: {}",
                    r.state
                        .map(|s| serde_json::to_string(&s).unwrap_or_default())
                        .unwrap_or_default()
                ),
                Err(e) => out!("arm {a}: {e}"),
            }
        }
        let _ = session.close().await;
        anyhow::Ok(())
    })?;
    Ok(())
}

/// `orchestrator estop`: publishes the e-stop once.
pub(crate) fn estop(a: EstopArgs) -> Result<()> {
    let EstopArgs { reason, net } = a;
    let (z, _) = net.resolve()?;
    let msg = protocol::EStop {
        version: protocol::VERSION,
        reason,
        by: Some(subject(&z)),
    };
    runtime()?.block_on(put_once(&z, protocol::ESTOP, protocol::encode(&msg)))?;
    out!("E-STOP sent on {}", protocol::ESTOP);
    Ok(())
}

/// `orchestrator reset --hand H`: clears a hand's latch; a refusal is an error.
pub(crate) fn reset(a: ResetArgs) -> Result<()> {
    let ResetArgs { hand, net } = a;
    let (z, token) = net.resolve()?;
    runtime()?.block_on(async {
        let session = zenoh::open(z.config()?)
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        tokio::time::sleep(std::time::Duration::from_millis(300)).await;
        let msg = protocol::ToAgent {
            version: protocol::VERSION,
            id: format!("reset-by-{}", subject(&z)),
            run: None,
            token: token.as_ref().map(|t| t.expose().to_string()),
            run_secret: None,
            force: false,
            command: protocol::Command::Reset,
        };
        let r =
            orchestrator::exec::command(&session, &hand, &msg, std::time::Duration::from_secs(3))
                .await
                .map_err(anyhow::Error::msg);
        let _ = session.close().await;
        match r? {
            r if r.ok => {
                out!("hand `{hand}` reset");
                anyhow::Ok(())
            }
            r => bail!(
                "hand `{hand}` refused the reset: {}",
                r.error.unwrap_or_default()
            ),
        }
    })?;
    Ok(())
}
