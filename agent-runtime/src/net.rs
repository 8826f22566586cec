//! zenoh session settings for every process of a deployment: mode, endpoints, lease, mutual TLS
//! and access control. [`ZenohOptions::json`] is the zenoh configuration as JSON (what
//! `orchestrator router --print-config` writes for a stock `zenohd`); [`options_for`] builds a
//! role's options from a deployment, checking its certificate first; [`access_control`] turns
//! the deployment's `[acl]` into zenoh's `access_control` section. Everything here is pure
//! except reading the certificate files.

use protocol::deploy::{AclSpec, Deployment, Role, TlsFiles};
use protocol::ROOT;
use serde_json::{json, Value};

/// Logging for the binaries: `RUST_LOG`, else warnings, plus zenoh's TLS link at debug level
/// (it logs accepted connections with their certificate's common name, and some refusals, there).
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "warn,zenoh_link_tls=debug".into()),
        )
        .with_writer(std::io::stderr)
        // Colour only for a person at a terminal: a log file or a pipe gets plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

/// zenoh refused the configuration these options make.
#[derive(Debug, thiserror::Error)]
#[error("zenoh config: {0}")]
pub struct ZenohConfigError(String);

/// Zenoh session settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ZenohOptions {
    /// "peer" (default), "client" (of a router) or "router".
    pub mode: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub multicast: bool,
    /// zenoh's link lease in ms (keep-alives four times per lease).
    pub lease_ms: u64,
    /// Mutual TLS with these files.
    pub tls: Option<TlsFiles>,
    /// zenoh's `access_control` section, enforced by this session.
    pub acl: Option<Value>,
}

impl Default for ZenohOptions {
    fn default() -> Self {
        ZenohOptions {
            mode: "peer".into(),
            listen: vec![],
            connect: vec![],
            multicast: false,
            lease_ms: protocol::deploy::DEFAULT_LEASE_MS,
            tls: None,
            acl: None,
        }
    }
}

impl ZenohOptions {
    /// The zenoh configuration as JSON.
    pub fn json(&self) -> Value {
        // With no endpoint given, a peer listens on a free loopback port (not on every
        // interface), so local peers that learn of it by gossip (e.g. `orchestrator pause`
        // reaching a running orchestrator through the agents) can connect to it. A client
        // does not listen.
        let listen = match (self.listen.is_empty(), self.mode.as_str()) {
            (true, "client") => vec![],
            (true, _) => vec!["tcp/127.0.0.1:0".to_string()],
            (false, _) => self.listen.clone(),
        };
        let mut c = json!({
            "mode": self.mode,
            "listen": { "endpoints": listen },
            "connect": { "endpoints": self.connect },
            "scouting": { "multicast": { "enabled": self.multicast } },
            "transport": { "link": { "tx": { "lease": self.lease_ms, "keep_alive": 4 } } },
        });
        if let Some(t) = &self.tls {
            let (ca, cert, key) = (
                t.ca.display().to_string(),
                t.cert.display().to_string(),
                t.key.display().to_string(),
            );
            c["transport"]["link"]["tls"] = json!({
                "root_ca_certificate": ca,
                "listen_certificate": cert,
                "listen_private_key": key,
                "connect_certificate": cert,
                "connect_private_key": key,
                "enable_mtls": true,
                // Certificates name roles, not hosts: identity is checked by the CA and the
                // common name (access control), so DHCP-assigned addresses keep working.
                "verify_name_on_connect": false,
                "close_link_on_expiration": true,
            });
        }
        if let Some(acl) = &self.acl {
            c["access_control"] = acl.clone();
        }
        c
    }

    pub fn config(&self) -> Result<zenoh::Config, ZenohConfigError> {
        zenoh::Config::from_json5(&self.json().to_string())
            .map_err(|e| ZenohConfigError(e.to_string()))
    }
}

/// A role's session in a deployment: its mode and endpoints, its certificate (checked now) and,
/// for the router and the agents, the access control they enforce.
pub fn options_for(
    dep: &Deployment,
    role: &Role,
) -> Result<ZenohOptions, tasks::config::ConfigError> {
    // The certificates are checked against this computer's clock, read here (the deployment's
    // crate reads none).
    let now_unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_secs()).unwrap_or(i64::MAX));
    let tls = dep.tls_files(role, now_unix)?;
    let (mode, listen, connect) = match (role, &dep.router) {
        (Role::Router, Some(r)) => ("router".to_string(), r.listen.clone(), vec![]),
        (Role::Router, None) => ("router".to_string(), dep.zenoh.listen.clone(), vec![]),
        (Role::Agent(h), Some(r)) => {
            let _ = h;
            ("client".to_string(), vec![], r.connect.clone())
        }
        (Role::Agent(h), None) => (
            dep.zenoh.mode.clone(),
            dep.agent(h).map(|a| a.listen.clone()).unwrap_or_default(),
            vec![],
        ),
        (Role::Arm(_), Some(r)) => ("client".to_string(), vec![], r.connect.clone()),
        (Role::Arm(a), None) => (
            dep.zenoh.mode.clone(),
            dep.arm(a).map(|a| a.listen.clone()).unwrap_or_default(),
            vec![],
        ),
        (Role::Operator, _) => (dep.zenoh.mode.clone(), vec![], dep.zenoh.connect.clone()),
        (Role::Orchestrator, _) => (
            dep.zenoh.mode.clone(),
            dep.zenoh.listen.clone(),
            dep.zenoh.connect.clone(),
        ),
    };
    // Everyone who acts on what it receives enforces the rules itself: a peer-mode deployment
    // has no router to do it for them.
    let enforces = matches!(
        role,
        Role::Router | Role::Agent(_) | Role::Arm(_) | Role::Orchestrator
    );
    Ok(ZenohOptions {
        mode,
        listen,
        connect,
        multicast: dep.zenoh.multicast,
        lease_ms: dep.lease_ms,
        tls,
        acl: match (&dep.acl, enforces) {
            (Some(a), true) => Some(access_control(dep, a)),
            _ => None,
        },
    })
}

const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

fn rule(id: &str, messages: &[&str], flow: &str, keys: &[String]) -> Value {
    json!({ "id": id, "messages": messages, "flows": [flow], "permission": "allow", "key_exprs": keys })
}

fn subject(id: &str, roles: &[Role]) -> Value {
    let cns: Vec<String> = roles.iter().map(Role::cn).collect();
    json!({ "id": id, "cert_common_names": cns })
}

/// zenoh's `access_control` for a deployment. Default deny: a peer whose certificate names no
/// role of the deployment gets nothing at all. Every role may observe (subscribe to state and
/// events, query liveliness, ping, read event logs) and receive anything; an agent may publish
/// and serve only its own hand's keys; only the `command` roles may query `…/hand/*/cmd`,
/// declare `…/orchestrator/*/alive`, publish heartbeats, status and the cell's 3D state, and ask a run to resume;
/// the `estop` roles (and the `command` roles) may publish the e-stop and ask a run to pause or
/// abort. Messages arriving from the router are allowed (the router enforces the same rules on
/// everyone it forwards for).
pub fn access_control(dep: &Deployment, acl: &AclSpec) -> Value {
    let k = |s: &str| format!("{ROOT}/{s}");
    let mut rules = vec![
        rule("receive", &ALL_MESSAGES, "egress", &["**".into()]),
        rule(
            "observe",
            &[
                "declare_subscriber",
                "declare_liveliness_subscriber",
                "liveliness_query",
                "reply",
            ],
            "ingress",
            &[k("**")],
        ),
        rule(
            "ask",
            &["query"],
            "ingress",
            &[
                k("hand/*/ping"),
                k("hand/*/events"),
                k("arm/*/ping"),
                k("arm/*/events"),
            ],
        ),
        rule(
            "command",
            &["query", "liveliness_token", "put"],
            "ingress",
            &[
                k("hand/*/cmd"),
                k("arm/*/cmd"),
                k("orchestrator/*/alive"),
                k("orchestrator/*/heartbeat"),
                k("orchestrator/*/status"),
                k("orchestrator/*/geometry"),
                k("orchestrator/*/cell"),
                k("orchestrator/*/control/resume"),
            ],
        ),
        rule(
            "estop",
            &["put"],
            "ingress",
            &[
                k("estop"),
                k("orchestrator/*/control/pause"),
                k("orchestrator/*/control/abort"),
            ],
        ),
        rule("forward", &ALL_MESSAGES, "ingress", &[k("**")]),
    ];
    let all = dep.roles();
    let mut subjects = vec![
        subject("all", &all),
        subject("router", &[Role::Router]),
        subject("command", &acl.command),
    ];
    let mut estop = acl.estop.clone();
    estop.extend(acl.command.iter().cloned());
    subjects.push(subject("estop", &estop));
    let mut policies = vec![
        json!({ "id": "everyone", "rules": ["receive", "observe", "ask"], "subjects": ["all"] }),
        json!({ "id": "router", "rules": ["forward"], "subjects": ["router"] }),
        json!({ "id": "command", "rules": ["command"], "subjects": ["command"] }),
        json!({ "id": "estop", "rules": ["estop"], "subjects": ["estop"] }),
    ];
    for a in &dep.agents {
        let id = Role::Agent(a.hand.clone()).cn();
        let own = |s: &str| k(&format!("hand/{}/{s}", a.hand));
        rules.push(rule(
            &id,
            &["put", "declare_queryable", "liveliness_token"],
            "ingress",
            &[own("**")],
        ));
        let _ = own;
        subjects.push(subject(&id, &[Role::Agent(a.hand.clone())]));
        policies.push(json!({ "id": id, "rules": [id], "subjects": [id] }));
    }
    // An arm agent may publish and serve only under its own arm's keys.
    for a in &dep.arms {
        let id = Role::Arm(a.arm.clone()).cn();
        rules.push(rule(
            &id,
            &["put", "declare_queryable", "liveliness_token"],
            "ingress",
            &[k(&format!("arm/{}/**", a.arm))],
        ));
        subjects.push(subject(&id, &[Role::Arm(a.arm.clone())]));
        policies.push(json!({ "id": id, "rules": [id], "subjects": [id] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn the_lab_access_control_is_a_valid_zenoh_config_and_grants_what_the_file_says() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let dep = Deployment::load(&root.join("deployments/lab-router.toml"), &root).unwrap();
        let acl = access_control(&dep, dep.acl.as_ref().unwrap());
        let opts = ZenohOptions {
            mode: "router".into(),
            listen: vec!["tls/127.0.0.1:0".into()],
            acl: Some(acl.clone()),
            ..Default::default()
        };
        opts.config().expect("zenoh accepts the access control");
        assert_eq!(acl["default_permission"], "deny");
        let subject = |id: &str| {
            acl["subjects"]
                .as_array()
                .unwrap()
                .iter()
                .find(|s| s["id"] == id)
                .unwrap()["cert_common_names"]
                .clone()
        };
        assert_eq!(subject("command"), json!(["orchestrator"]));
        assert_eq!(subject("estop"), json!(["operator", "orchestrator"]));
        assert_eq!(subject("agent-left"), json!(["agent-left"]));
        let all = subject("all");
        for cn in [
            "router",
            "orchestrator",
            "operator",
            "agent-left",
            "agent-right",
        ] {
            assert!(all.as_array().unwrap().contains(&json!(cn)), "{all}");
        }
        // An agent may serve only its own hand's keys.
        let rule = acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["id"] == "agent-left")
            .unwrap()
            .clone();
        assert_eq!(rule["key_exprs"], json!(["cartesian/v1/hand/left/**"]));
        // Resume is the command roles'; pause, abort and the e-stop the estop roles' too.
        let keys = |id: &str| {
            acl["rules"]
                .as_array()
                .unwrap()
                .iter()
                .find(|r| r["id"] == id)
                .unwrap()["key_exprs"]
                .as_array()
                .unwrap()
                .iter()
                .map(|k| k.as_str().unwrap().to_string())
                .collect::<Vec<_>>()
        };
        let resume = "cartesian/v1/orchestrator/*/control/resume".to_string();
        assert!(keys("command").contains(&resume));
        assert!(!keys("estop").contains(&resume));
        assert!(keys("estop").contains(&"cartesian/v1/orchestrator/*/control/pause".to_string()));
        // Without `[tls]` there are no certificates, and the agent's session is plain.
        let local = Deployment::load(&root.join("deployments/local.toml"), &root).unwrap();
        let z = options_for(&local, &Role::Agent("left".into())).unwrap();
        assert!(z.tls.is_none() && z.acl.is_none());
        assert_eq!(z.listen, ["tcp/127.0.0.1:7451"]);
    }
}
