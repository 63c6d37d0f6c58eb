//! `beacon-dr simulate --scenario NAME --out DIR [--seed N] [--list]`.
//!
//! Writes into DIR:
//! - `input.log`: the sensor frames, `candump -l` format, iface `can0`, clock from 1700000000.000000;
//! - `truth.csv`: the true track at 20 Hz (see [`super::truth`]);
//! - `beacons.csv`: the roadside units (the spoofer flagged);
//! - `scenario.json`: name, seed, description, origin, route length, duration, the sensor and
//!   fault settings, and every passage with its true errors.

use super::{Scenario, SimRun, scenarios, simulate, truth};
use anyhow::Context;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct SimulateArgs {
    /// Scenario name (see --list).
    #[arg(long, required_unless_present = "list")]
    pub scenario: Option<String>,
    /// Output directory (created if missing).
    #[arg(long, required_unless_present = "list")]
    pub out: Option<PathBuf>,
    /// Seed of all random draws (default: the scenario's own).
    #[arg(long)]
    pub seed: Option<u64>,
    /// List the scenarios and exit.
    #[arg(long)]
    pub list: bool,
    /// Turn the scenario's bus faults off (a clean copy of the same drive and noise).
    #[arg(long)]
    pub no_faults: bool,
}

impl SimulateArgs {
    pub fn run(self) -> anyhow::Result<()> {
        if self.list {
            println!(
                "{:<14} {:>9} {:>9} {:>6}  description",
                "scenario", "route_m", "drive_s", "seed"
            );
            for n in scenarios::NAMES {
                let sc = scenarios::by_name(n)
                    .with_context(|| format!("scenario {n} does not build"))?;
                let dur = super::route::Trajectory::new(&sc.route).duration_s();
                println!(
                    "{:<14} {:>9.1} {:>9.1} {:>6}  {}",
                    n,
                    sc.route.length_m(),
                    dur,
                    sc.default_seed,
                    sc.description
                );
            }
            return Ok(());
        }
        let name = self.scenario.context("--scenario is required")?;
        let out = self.out.context("--out is required")?;
        let mut sc = scenarios::by_name(&name).with_context(|| {
            format!(
                "unknown scenario `{name}`; known: {}",
                scenarios::NAMES.join(", ")
            )
        })?;
        if self.no_faults {
            sc.faults = super::faults::Faults::default();
        }
        let seed = self.seed.unwrap_or(sc.default_seed);
        let t = std::time::Instant::now();
        let run = simulate(&sc, seed);
        let sim_time = t.elapsed();
        write_run(&out, &sc, &run).with_context(|| format!("writing {}", out.display()))?;
        tracing::info!(
            scenario = %name,
            seed,
            frames = run.frames.len(),
            duration_s = format!("{:.1}", run.duration_s),
            distance_m = format!("{:.1}", run.distance_m),
            passages = run.passages.len(),
            simulate_ms = sim_time.as_millis() as u64,
            "simulated; wrote {}",
            out.display()
        );
        Ok(())
    }
}

/// Writes a run's four files into `dir` (created if missing).
pub fn write_run(dir: &Path, sc: &Scenario, run: &SimRun) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let f = std::fs::File::create(dir.join("input.log"))?;
    let mut w = crate::candump::Writer::new(f, "can0");
    for lf in &run.frames {
        w.write(lf.t_us, &lf.frame)?;
    }
    w.flush()?;
    let to_io = |e: truth::TruthFileError| std::io::Error::other(e.to_string());
    truth::write_truth_csv(&dir.join("truth.csv"), &run.truth).map_err(to_io)?;
    truth::write_beacons_csv(&dir.join("beacons.csv"), &run.beacons).map_err(to_io)?;
    let json = scenario_json(sc, run);
    let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join("scenario.json"))?);
    serde_json::to_writer_pretty(&mut f, &json).map_err(std::io::Error::other)?;
    writeln!(f)?;
    f.flush()
}

/// The content of `scenario.json`.
pub fn scenario_json(sc: &Scenario, run: &SimRun) -> serde_json::Value {
    serde_json::json!({
        "name": sc.name,
        "seed": run.seed,
        "description": sc.description,
        "origin": { "latitude_deg": run.origin.0, "longitude_deg": run.origin.1 },
        "route_length_m": run.route_length_m,
        "distance_m": run.distance_m,
        "duration_s": run.duration_s,
        "log_start_s": truth::format_time_us(run.t0_us),
        "frames": run.frames.len(),
        "true_sensitivity_mv_per_dps": run.true_sensitivity_mv_per_dps,
        "true_distance_per_pulse_m": run.true_distance_per_pulse_m,
        "initial_pulse_count": run.initial_pulse_count,
        "drive_limits": sc.route.limits,
        "sensors": sc.sensors,
        "faults": sc.faults,
        "injected": run.faults,
        "stops": run.stops,
        "passages": run.passages,
    })
}
