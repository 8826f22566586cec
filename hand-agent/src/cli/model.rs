//! `hand-agent urdf`, `model`, `primitives` and `completions`: what the hand model says.

use super::*;

pub(super) fn urdf(config: Option<&Path>, mount: Option<&str>, config_dir: &Path) -> Result<()> {
    let (cfg, _) = load(config)?;
    let m = match mount {
        None => None,
        Some(m) => Some(mount_of(m, &cfg.spec.name, config_dir)?),
    };
    out_part!("{}", tasks::urdf::urdf(&cfg.spec, m.as_ref()));
    Ok(())
}

/// The fixed mount of the hand on an embodiment's flange (`panda`: `embodiments/panda.toml`).
pub(super) fn mount_of(which: &str, hand: &str, config_dir: &Path) -> Result<tasks::urdf::Mount> {
    let (file, parent) = match which {
        "panda" => (config_dir.join("embodiments/panda.toml"), "panda_link8"),
        f => (PathBuf::from(f), "flange"),
    };
    let emb = arm_adapters::Embodiment::load(&file, &[hand.to_string()])
        .with_context(|| format!("--mount {which}"))?;
    let arm = emb.arms.iter().find(|a| a.hand == hand).with_context(|| {
        format!(
            "--mount {which}: no arm of `{}` carries hand `{hand}`",
            emb.name
        )
    })?;
    let t = arm.mount.translation.vector;
    let (r, p, y) = arm.mount.rotation.euler_angles();
    Ok(tasks::urdf::Mount {
        parent: parent.into(),
        xyz: [t.x, t.y, t.z],
        rpy: [r, p, y],
    })
}

pub(super) fn model(config: Option<&Path>) -> Result<()> {
    let (cfg, _) = load(config)?;
    let s = &cfg.spec;
    out!(
        "hand `{}` ({} servos, IDs {}..={})",
        s.name,
        s.servo_model,
        s.first_id,
        s.first_id + 6
    );
    out!("joint  role            axis  travel   limits         max speed  effort floor  home");
    for j in &s.joints {
        out!(
            "{:<6} {:<15} {:<5} {:>5.1} mm [{:>4.1}, {:>4.1}] mm  {:>5.1} mm/s  {:>12}  {:?}",
            j.name,
            j.role.key(),
            j.role.axis(),
            j.travel_mm,
            j.min_mm,
            j.max_mm,
            j.max_speed_mm_s,
            j.effort_floor,
            j.home
        );
    }
    let jac = tasks::hand::jacobian();
    out!(
        "fingertip Jacobian p = J q (12x7), rank {}:{}",
        jac.rank(1e-9),
        jac
    );
    let (b, a) = s.workspace_boxes();
    let (bs, as_) = (b.size(), a.size());
    out!(
        "fingertip workspace: base {:.0} x {:.0} x {:.0} mm, aux {:.0} x {:.0} x {:.0} mm",
        bs.x,
        bs.y,
        bs.z,
        as_.x,
        as_.y,
        as_.z
    );
    out!(
        "transmission: {:.2} counts/mm; rack force at stall {:.0} N; no-load speed {:.1} mm/s",
        s.counts_per_mm,
        s.rack_force_n(),
        s.no_load_speed_mm_s
    );
    Ok(())
}

/// A shell's completion script on stdout (a closed stdout is an error, never a panic).
pub(super) fn completions(shell: clap_complete::Shell) -> Result<()> {
    use clap::CommandFactory;
    use std::io::Write;
    let mut script = vec![];
    clap_complete::generate(shell, &mut Cli::command(), "hand-agent", &mut script);
    std::io::stdout().write_all(&script)?;
    Ok(())
}

pub(super) fn primitives() -> Result<()> {
    use tasks::primitive::{enumerate_patterns, Gripper, Primitive};
    out!(
        "{:<6} {:<26} {:<24} {:<24}",
        "Prim.",
        "Function",
        "DoFs (base role)",
        "DoFs (aux role)"
    );
    for p in Primitive::ALL {
        let q = |g| {
            let v: Vec<String> = p
                .representative_dofs(g)
                .iter()
                .map(|j| format!("q{j}"))
                .collect();
            if v.is_empty() {
                "-".to_string()
            } else {
                v.join(",")
            }
        };
        out!(
            "{:<6} {:<26} {:<24} {:<24}",
            p.label(),
            p.function(),
            q(Gripper::Base),
            q(Gripper::Aux)
        );
    }
    let c = enumerate_patterns();
    out!();
    out!(
        "binary actuation states (2^7):              {}",
        c.binary_states
    );
    out!(
        "paired-motion states (5 groups, 2^5):       {}",
        c.paired_states
    );
    out!(
        "with the 4 single-fingertip cases:          {}",
        c.candidate_states
    );
    out!(
        "unchanged by the base/aux exchange:         {}",
        c.exchange_invariant
    );
    out!(
        "symmetric pairs of the other paired states: {}",
        c.symmetric_pairs
    );
    out!(
        "classes ({} + {}):                          {}",
        c.exchange_invariant,
        c.symmetric_pairs,
        c.classes
    );
    out!("patterns (+1 single-fingertip class):       {}", c.patterns);
    Ok(())
}
