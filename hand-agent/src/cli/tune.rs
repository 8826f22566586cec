//! `hand-agent tune`: the tuner's command line (search, report, the copy it writes, `--write`).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use hand_agent::eval::Perturb;
use hand_agent::tune::{self, write, TuneOptions};

/// `hand-agent tune`'s arguments.
#[derive(clap::Args)]
pub struct TuneArgs {
    /// The object to tune (its file under <config-dir>/objects/).
    #[arg(long)]
    object: String,
    /// Folder with hands/, procedures/, objects/ and templates/.
    ///
    /// Default: the folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else
    /// the checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(super::DEFAULT_CONFIG_DIR), hide_default_value = true)]
    config_dir: PathBuf,
    /// Hand file (default: <config-dir>/hands/left.toml).
    #[arg(long)]
    hand: Option<PathBuf>,
    /// Variation each candidate is scored under (default pose=2,size=5, and the holder's
    /// lean of 1 deg and sensor noise of 1 count).
    #[arg(long, value_parser = parse)]
    perturb: Option<Perturb>,
    /// Trials per candidate, and for the final check on fresh seeds.
    #[arg(long, default_value_t = 10)]
    trials: usize,
    /// Simulated trials the search may spend (the final check not counted).
    #[arg(long, default_value_t = 1500)]
    budget: usize,
    /// Seed of the random draws: the same seed gives the same trials.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads for a candidate's trials.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Where to write the tuned copy of the object file (default runs/tune/<object>.toml).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also overwrite the object file itself (only if the result succeeds in 9 of 10).
    #[arg(long)]
    write: bool,
    /// Write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

fn parse(s: &str) -> Result<Perturb, String> {
    // Keys not given keep the tuner's defaults, not the evaluation's.
    super::parse_perturb_over(s, TuneOptions::default().perturb)
}

pub fn run(a: TuneArgs) -> Result<std::process::ExitCode> {
    if a.trials == 0 || a.threads == 0 {
        bail!("--trials and --threads must be at least 1");
    }
    if a.budget < a.trials {
        bail!(
            "--budget {} is less than one candidate's --trials {}",
            a.budget,
            a.trials
        );
    }
    let (cfg, lib) = super::hand_and_library(&a.config_dir, a.hand.as_deref())?;
    let Some(obj) = lib.objects.iter().find(|o| o.name == a.object) else {
        bail!(
            "no object named `{}` in {}",
            a.object,
            a.config_dir.join("objects").display()
        );
    };
    let opt = TuneOptions {
        perturb: a.perturb.unwrap_or(TuneOptions::default().perturb),
        trials: a.trials,
        budget: a.budget,
        seed: a.seed,
        threads: a.threads,
        ..TuneOptions::default()
    };
    let r = tune::tune(&cfg, &lib, &a.config_dir, &a.object, &opt)?;
    out_part!("{}", tune::text(&r));
    out!("perturbation: {}", hand_agent::eval::describe(&opt.perturb));
    let text = std::fs::read_to_string(&obj.file)
        .with_context(|| format!("reading {}", obj.file.display()))?;
    let tuned = write::rewrite_params(&text, &r.params)
        .and_then(|t| write::rewrite_grasp(&t, r.grasp_shift_mm))
        .map_err(|e| anyhow::anyhow!("{}: {e}", obj.file.display()))?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs/tune").join(format!("{}.toml", r.object)));
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(&out, &tuned).with_context(|| format!("writing {}", out.display()))?;
    out!("tuned copy: {}", out.display());
    if let Some(j) = &a.json {
        std::fs::write(j, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("writing {}", j.display()))?;
    }
    if !r.good() {
        eprintln!(
            "tune: `{}` does not reach 9 of 10 under this perturbation; the object file is unchanged",
            r.object
        );
        return Ok(std::process::ExitCode::from(1));
    }
    if a.write {
        std::fs::write(&obj.file, &tuned)
            .with_context(|| format!("writing {}", obj.file.display()))?;
        out!("wrote {}", obj.file.display());
    } else {
        out!("object file unchanged (add --write to replace its [params] and grasp height)");
    }
    Ok(std::process::ExitCode::SUCCESS)
}
