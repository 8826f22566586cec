//! `cargo bench -p cell-sim --bench cell_sim`: seeded runs of the whole cell, with their figures
//! (`CELL_SIM_RUNS`, default 200; 10 000 for the campaign the README reports).

use std::time::Duration;

fn main() {
    let runs: u64 = std::env::var("CELL_SIM_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let dir = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"));
    let setup = match cell_sim::setup::Setup::load(
        &dir,
        &dir.join("embodiments/humanoid.toml"),
        &dir.join("protocols/bimanual-transfer.toml"),
        Duration::from_millis(300),
        Duration::from_millis(5),
    ) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("cell_sim bench: {e}");
            std::process::exit(2);
        }
    };
    let jobs = std::thread::available_parallelism().map_or(1, |n| n.get());
    let seeds: Vec<u64> = (1..=runs).collect();
    let f = cell_sim::campaign::campaign(
        &setup,
        &seeds,
        cell_sim::faults::Mix::All,
        jobs,
        None,
        "--mix all",
    );
    println!(
        "cell_sim: {} runs in {:.1} s on {jobs} workers = {:.2} runs/s; {:.0} s virtual; {} checks; failures {}",
        f.runs, f.wall_s, f.runs_per_s, f.virtual_s, f.checks, f.failures.len()
    );
    println!("faults: {:?}", f.faults);
    println!("outcomes: {:?}", f.outcomes);
}
