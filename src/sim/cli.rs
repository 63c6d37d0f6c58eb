//! `beacon-dr simulate --scenario NAME --out DIR [--seed N] [--force] [--list]`.
//!
//! Writes into DIR:
//! - `input.log`: the sensor frames, `candump -l` format, iface `can0`, on a clock that starts
//!   at an instant of the scenario and seed ([`super::start_instant_us`]), so that one drive's
//!   truth cannot score another drive's outputs;
//! - `truth.csv`: the true track at 20 Hz (see [`super::truth`]);
//! - `beacons.csv`: the roadside units (the spoofer flagged);
//! - `scenario.json`: name, seed, description, origin, route length, duration, the sensor and
//!   fault settings, and every passage with its true errors.

//!
//! A DIR that holds anything is refused unless `--force` (another drive's out.log would be
//! left beside the new drive). The four files are written together ([`crate::outfile`]):
//! each to a temporary file, all renamed into place only when all were written; a failure
//! leaves DIR as it was.

use super::{Scenario, SimRun, scenarios, simulate, truth};
use crate::outfile::{self, Kind, OutFile, OutputError};
use anyhow::Context;
use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
#[command(
    override_usage = "beacon-dr simulate --scenario <SCENARIO> --out <OUT> [OPTIONS]\n       beacon-dr simulate --list"
)]
pub struct SimulateArgs {
    /// Scenario name (see --list).
    #[arg(long, required_unless_present = "list")]
    pub scenario: Option<String>,
    /// Output directory (created if missing); refused if it holds any file, unless
    /// --force.
    #[arg(long, required_unless_present = "list")]
    pub out: Option<PathBuf>,
    /// Write into a directory that is not empty: its input.log, truth.csv, beacons.csv
    /// and scenario.json are replaced, every other file (a replay's out.log) is left as
    /// it is.
    #[arg(long)]
    pub force: bool,
    /// Seed of all random draws (default: the scenario's own).
    #[arg(long)]
    pub seed: Option<u64>,
    /// List the scenarios and exit.
    #[arg(long, conflicts_with = "scenario")]
    pub list: bool,
    /// Turn the scenario's bus faults off (a clean copy of the same drive and noise).
    #[arg(long)]
    pub no_faults: bool,
}

impl SimulateArgs {
    pub fn run(self) -> anyhow::Result<()> {
        if self.list {
            let mut t = format!(
                "{:<14} {:>9} {:>9} {:>6}  description\n",
                "scenario", "route_m", "drive_s", "seed"
            );
            for n in scenarios::NAMES {
                let sc = scenarios::by_name(n)
                    .with_context(|| format!("scenario {n} does not build"))?;
                let dur = super::route::Trajectory::new(&sc.route).duration_s();
                let _ = writeln!(
                    t,
                    "{:<14} {:>9.1} {:>9.1} {:>6}  {}",
                    n,
                    sc.route.length_m(),
                    dur,
                    sc.default_seed,
                    sc.description
                );
            }
            outfile::print(&t)?;
            return Ok(());
        }
        let name = self.scenario.context("--scenario is required")?;
        let out = self.out.context("--out is required")?;
        let mut sc = scenarios::by_name(&name).with_context(|| scenarios::unknown(&name))?;
        if self.no_faults {
            sc.faults = super::faults::Faults::default();
        }
        if !self.force {
            refuse_non_empty(&out, &RUN_FILES)?;
        }
        let seed = self.seed.unwrap_or(sc.default_seed);
        let t = std::time::Instant::now();
        let run = simulate(&sc, seed);
        let sim_time = t.elapsed();
        write_run(&out, &sc, &run)?;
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

/// Refuses `--out DIR` when it holds anything: another drive's files (the ones named in
/// `replaced` would be replaced, and its out.log or plots left beside the new drive, where
/// they would be taken for its own).
pub fn refuse_non_empty(dir: &Path, replaced: &[&str]) -> anyhow::Result<()> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        // missing: created; not a directory: write_run names it
        Err(_) => return Ok(()),
    };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    if names.is_empty() {
        return Ok(());
    }
    names.sort();
    let ours = names
        .iter()
        .filter(|n| replaced.contains(&n.as_str()))
        .count();
    let shown = if names.len() > 5 {
        format!("{}, ... ({} entries)", names[..5].join(", "), names.len())
    } else {
        names.join(", ")
    };
    anyhow::bail!(
        "--out {} is not empty ({shown}){}: choose a new or empty directory, or pass --force to replace {} there (other files are left as they are)",
        dir.display(),
        if ours > 0 { " and holds a drive" } else { "" },
        replaced.join(", ")
    );
}

/// The files [`write_run`] writes into its directory.
pub const RUN_FILES: [&str; 4] = ["input.log", "truth.csv", "beacons.csv", "scenario.json"];

/// Writes a run's four files into `dir` (created if missing), all or none.
pub fn write_run(dir: &Path, sc: &Scenario, run: &SimRun) -> Result<(), OutputError> {
    outfile::commit_all(prepare_run(dir, sc, run, &[])?)
}

/// [`RUN_FILES`] written but not committed (in that order): a caller that writes more
/// files beside them commits all together, or none when one of its own fails. None of them
/// may be one of the caller's `inputs` (a link to `demo --config`'s file).
pub fn prepare_run(
    dir: &Path,
    sc: &Scenario,
    run: &SimRun,
    inputs: &[&Path],
) -> Result<Vec<OutFile>, OutputError> {
    OutFile::create_dir(dir)?;
    let [log, truth_csv, beacons_csv, json] =
        RUN_FILES.map(|n| OutFile::create(&dir.join(n), inputs, Kind::Data, true));
    let (mut log, mut truth_csv, mut beacons_csv, mut json) =
        (log?, truth_csv?, beacons_csv?, json?);
    let mut w = crate::candump::Writer::new(&mut log, "can0");
    let written: std::io::Result<()> = run
        .frames
        .iter()
        .try_for_each(|lf| w.write(lf.t_us, &lf.frame))
        .and_then(|()| w.flush());
    drop(w);
    written.map_err(|e| log.error(e))?;
    truth::write_truth(std::io::BufWriter::new(&mut truth_csv), &run.truth)
        .map_err(|e| truth_csv.error(e))?;
    truth::write_beacons(std::io::BufWriter::new(&mut beacons_csv), &run.beacons)
        .map_err(|e| beacons_csv.error(e))?;
    let doc = scenario_json(sc, run);
    let mut text = serde_json::to_string_pretty(&doc).map_err(|e| json.error(e.into()))?;
    text.push('\n');
    json.write_all(text.as_bytes()).map_err(|e| json.error(e))?;
    Ok(vec![log, truth_csv, beacons_csv, json])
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
