//! `orchestrator arm fk|ik|check`: the arm adapters from the command line.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use arm_adapters::pose::{parse_pose, PoseOut};
use arm_adapters::workstation::{plan_holder, plan_pair, Workstation};
use arm_adapters::IkOptions;
use clap::Subcommand;
use tasks::object::Library;
use tasks::HandConfig;

use super::common::DEFAULT_CONFIG_DIR;
use super::load::{arm_of, embodiment, parse_joints};

#[derive(Subcommand)]
pub(crate) enum ArmCmd {
    /// Forward kinematics: flange and hand poses (JSON, metres, quaternion w,x,y,z).
    Fk {
        /// Embodiment file: the arms' kinematics, limits and home (e.g. config/embodiments/humanoid.toml).
        #[arg(long)]
        embodiment: PathBuf,
        /// The arm's name (an arm of the embodiment).
        #[arg(long)]
        arm: String,
        /// Joint angles in radians: q1,...,q7.
        #[arg(long, allow_hyphen_values = true)]
        joints: String,
        /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
        /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
        /// checkout the binary was built from (the first of these that has hands/).
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
        config_dir: PathBuf,
    },
    /// Inverse kinematics for a hand pose in the workstation frame (x,y,z,qw,qx,qy,qz).
    Ik {
        /// Embodiment file: the arms' kinematics, limits and home (e.g. config/embodiments/humanoid.toml).
        #[arg(long)]
        embodiment: PathBuf,
        /// The arm's name (an arm of the embodiment).
        #[arg(long)]
        arm: String,
        /// The pose: x,y,z in metres and the orientation as a unit quaternion qw,qx,qy,qz.
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        /// The pose is the flange's in the arm's base frame instead of the hand's in the workstation.
        #[arg(long)]
        flange: bool,
        /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
        /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
        /// checkout the binary was built from (the first of these that has hands/).
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
        config_dir: PathBuf,
    },
    /// Checks every object's pre-grasp, grasp and lift (and two-hand poses) on the embodiment.
    Check {
        /// Embodiment file: the arms' kinematics, limits and home (e.g. config/embodiments/humanoid.toml).
        #[arg(long)]
        embodiment: PathBuf,
        /// Workstation file: where the bench and its holders stand (default: the one the embodiment
        /// names, else workstations/<embodiment>-bench.toml).
        #[arg(long)]
        workstation: PathBuf,
        /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
        /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
        /// checkout the binary was built from (the first of these that has hands/).
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
        config_dir: PathBuf,
        /// Also write the plans as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

/// `orchestrator arm fk|ik|check`.
pub(crate) fn arm(cmd: ArmCmd) -> Result<()> {
    match cmd {
        ArmCmd::Fk {
            embodiment: e,
            arm,
            joints,
            config_dir,
        } => {
            let emb = embodiment(&e, &config_dir)?;
            let a = arm_of(&emb, &arm)?;
            let q = parse_joints(&joints)?;
            if q.len() != a.chain.dof() {
                bail!(
                    "arm `{arm}` has {} joints, got {} values",
                    a.chain.dof(),
                    q.len()
                );
            }
            if let Some((j, v)) = a
                .chain
                .joints
                .iter()
                .zip(&q)
                .find(|(j, &v)| v < j.min || v > j.max)
            {
                bail!(
                    "joint `{}`: {v} rad is outside [{}, {}]",
                    j.name,
                    j.min,
                    j.max
                );
            }
            let flange = a.chain.fk(&q);
            let out = serde_json::json!({
                "embodiment": emb.name,
                "arm": arm,
                "joints": q,
                "flange_in_base": PoseOut::from(&flange),
                "flange_in_workstation": PoseOut::from(&(a.base * flange)),
                "hand_in_workstation": PoseOut::from(&a.hand_pose(&q)),
            });
            out!("{}", serde_json::to_string_pretty(&out)?);
        }
        ArmCmd::Ik {
            embodiment: e,
            arm,
            pose,
            flange,
            config_dir,
        } => {
            let emb = embodiment(&e, &config_dir)?;
            let a = arm_of(&emb, &arm)?;
            let p = parse_pose(&pose)
                .map_err(anyhow::Error::msg)
                .context("--pose")?;
            let target = if flange { p } else { a.flange_target(&p) };
            match a.chain.ik(&target, &a.home, &a.home, &IkOptions::default()) {
                Ok(s) => {
                    let out = serde_json::json!({
                        "embodiment": emb.name,
                        "arm": arm,
                        "reachable": true,
                        "joints": s.q,
                        "position_error_mm": s.pos_err_m * 1000.0,
                        "orientation_error_deg": s.rot_err_rad.to_degrees(),
                        "hand_in_workstation": PoseOut::from(&a.hand_pose(&s.q)),
                    });
                    out!("{}", serde_json::to_string_pretty(&out)?);
                }
                Err(err) => bail!("arm `{arm}` of `{}`: {err}", emb.name),
            }
        }
        ArmCmd::Check {
            embodiment: e,
            workstation,
            config_dir,
            json,
        } => {
            let emb = embodiment(&e, &config_dir)?;
            let hand = HandConfig::load(config_dir.join("hands/left.toml"))?;
            let lib = Library::load(&config_dir, &hand.spec)?;
            let ws = Workstation::load(&workstation, &emb, &lib.objects)?;
            out!(
                "{:<28} {:<8} {:>10} {:>10} {:>10} {:>9}  status",
                "object",
                "arm",
                "pre s",
                "grasp s",
                "lift s",
                "total s"
            );
            let mut failures = vec![];
            let mut plans = vec![];
            for h in &ws.holders {
                let obj = lib
                    .objects
                    .iter()
                    .find(|o| o.name == h.object)
                    .with_context(|| format!("holder of `{}`: no such object", h.object))?;
                match plan_holder(&ws, &emb, h, obj) {
                    Ok(p) => {
                        let d: Vec<f64> = p.waypoints.iter().map(|w| w.duration_s).collect();
                        out!(
                            "{:<28} {:<8} {:>10.2} {:>10.2} {:>10.2} {:>9.2}  ok",
                            p.object,
                            p.arm,
                            d[0],
                            d[1],
                            d[2],
                            p.total_s
                        );
                        plans.push(serde_json::to_value(&p)?);
                    }
                    Err(errs) => {
                        out!(
                            "{:<28} {:<8} {:>10} {:>10} {:>10} {:>9}  UNREACHABLE",
                            h.object,
                            h.arm.as_deref().unwrap_or("any"),
                            "-",
                            "-",
                            "-",
                            "-"
                        );
                        failures.extend(errs.into_iter().map(|e| e.to_string()));
                    }
                }
            }
            for p in &ws.pairs {
                match plan_pair(&ws, &emb, p) {
                    Ok(pp) => {
                        out!(
                            "pair {:<23} {}+{}  {:.2} s / {:.2} s  ok",
                            pp.name,
                            p.first_arm,
                            p.second_arm,
                            pp.first.duration_s,
                            pp.second.duration_s
                        );
                        plans.push(serde_json::to_value(&pp)?);
                    }
                    Err(e) => {
                        out!("pair {:<23} UNREACHABLE", p.name);
                        failures.push(e.to_string());
                    }
                }
            }
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&plans)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            if !failures.is_empty() {
                bail!(
                    "{} approach(es) cannot be planned:\n  {}",
                    failures.len(),
                    failures.join("\n  ")
                );
            }
            out!(
                "all {} objects and {} two-hand poses reachable on `{}`",
                ws.holders.len(),
                ws.pairs.len(),
                emb.name
            );
        }
    }
    Ok(())
}
