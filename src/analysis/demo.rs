//! `beacon-dr demo`: the main job without hardware. For each of the paper's experiments
//! (and a long mixed drive): simulate -> replay through the node -> evaluate, beside the
//! paper's number and beside the uncorrected baseline (nominal zero point and
//! sensitivity, no stop correction), so a reader sees what each correction buys.
//!
//! Everything runs in process on the same code path as `simulate`, `replay` and
//! `evaluate`; `--out DIR` also writes each scenario's files (input log, truth, outputs,
//! plot) so the numbers can be reproduced with those commands.

use crate::analysis::evaluate::{Evaluation, OutputLog, evaluate};
use crate::analysis::stats::cell;
use crate::analysis::sweep::{Drive, Sweep};
use crate::config::Config;
use crate::gateway::replay::run_frames;
use crate::node::Node;
use crate::outfile::{self, Kind, OutFile};
use crate::sim::{self, SimRun};
use anyhow::Context;
use serde::Serialize;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DemoArgs {
    /// Scenarios to run (default: every one; `simulate --list` names them).
    #[arg(long)]
    pub scenario: Vec<String>,
    /// Seed for every scenario (default: each scenario's own); not with --seeds.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run every scenario on seeds 1..=N (N at most 10000) and summarise per scenario: how
    /// many drives meet the paper's number and the ErrorRadius targets, and the pooled
    /// coverage; not with --seed or --out.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=MAX_SEEDS))]
    pub seeds: Option<u64>,
    /// Configuration (TOML) of the corrected engine; the baseline is derived from it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print the results as JSON.
    #[arg(long)]
    pub json: bool,
    /// Also write each scenario's input log, truth, output log and plot here, one
    /// directory per scenario (DIR/NAME); a DIR/NAME that holds anything is refused unless
    /// --force.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// With --out: write into scenario directories that are not empty (the demo's files
    /// there are replaced, every other file is left as it is).
    #[arg(long, requires = "out")]
    pub force: bool,
}

/// The files a scenario's `--out` directory receives besides the simulated drive's
/// ([`sim::cli::RUN_FILES`]).
const DEMO_FILES: [&str; 2] = ["output.log", "drive.svg"];

/// The most seeds `--seeds` runs (10,000 drives of each scenario: hours on two cores).
pub const MAX_SEEDS: u64 = 10_000;

/// The headline of one experiment, as the paper states it.
#[derive(Debug, Clone, Serialize)]
pub struct Claim {
    pub what: &'static str,
    /// "m", or "%" (of the distance driven since the previous fix).
    pub unit: &'static str,
    pub paper_m: Option<f64>,
    pub corrected_m: f64,
    pub uncorrected_m: f64,
}

/// One scenario's results.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioResult {
    pub scenario: String,
    pub seed: u64,
    pub distance_m: f64,
    pub duration_s: f64,
    pub claim: Claim,
    pub corrected: Evaluation,
    pub uncorrected: Evaluation,
    pub rejected_fixes: u64,
    pub rejected_frames: u64,
}

/// Why a scenario could not be run.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("{}", unknown_scenario(.0))]
    UnknownScenario(String),
    #[error("evaluating the replay")]
    Evaluate(#[from] crate::analysis::evaluate::EvaluateError),
}

/// Replay `run` through a node with `cfg` and evaluate it against the truth.
pub fn replay_and_evaluate(cfg: &Config, run: &SimRun) -> Result<(Evaluation, Node), DemoError> {
    let mut node = Node::new(cfg);
    let mut out = Vec::new();
    run_frames(&mut node, run.frames.iter().copied(), |t, f| {
        out.push((t, *f))
    });
    let outputs = OutputLog::from_frames(out.iter());
    let ev = evaluate(&run.truth, &outputs)?;
    Ok((ev, node))
}

/// The error of the last output before each real passage (the drive's truth, so that an
/// engine that rejected a fix is measured where the fix was), and the truth distance since
/// the previous passage.
fn errors_at_passages(ev: &Evaluation, run: &SimRun) -> Vec<(f64, f64)> {
    let distance_at = |t: i64| {
        let k = run
            .truth
            .partition_point(|r| r.t_us < t)
            .min(run.truth.len().saturating_sub(1));
        run.truth.get(k).map_or(f64::NAN, |r| r.distance_m)
    };
    let real: Vec<_> = run.passages.iter().filter(|p| !p.spoofed).collect();
    real.iter()
        .enumerate()
        .map(|(i, p)| {
            let k = ev.samples.partition_point(|s| s.t_us < p.t_frame_us);
            let err = k.checked_sub(1).map_or(f64::NAN, |k| ev.samples[k].error_m);
            let leg = i.checked_sub(1).map_or(f64::NAN, |j| {
                distance_at(p.t_cutoff_us) - distance_at(real[j].t_cutoff_us)
            });
            (err, leg)
        })
        .collect()
}

/// The paper's headline number for `scenario` (what, the paper's value, the unit), and
/// its value for an evaluation of the drive `run`.
fn headline(
    scenario: &str,
    ev: &Evaluation,
    run: &SimRun,
) -> (&'static str, Option<f64>, &'static str, f64) {
    let at = errors_at_passages(ev, run);
    let max = |it: &mut dyn Iterator<Item = f64>| it.fold(f64::NAN, f64::max);
    let last = at.last().map_or(f64::NAN, |p| p.0);
    match scenario {
        "test-course" => (
            "max lap closure after calibration (laps 2-5)",
            Some(2.6),
            "m",
            max(&mut at.iter().skip(2).map(|p| p.0)),
        ),
        "loop-1800" => ("error at the end of the 1.8 km loop", Some(4.5), "m", last),
        "three-beacons" => ("error at C, 1,797 m after B", Some(21.0), "m", last),
        "no-stop-bias" | "scale-chords" => (
            "max error before fixes 4-10 (% of the leg)",
            None,
            "%",
            max(&mut at.iter().skip(3).map(|p| 100.0 * p.0 / p.1)),
        ),
        _ => (
            "max error before a fix",
            None,
            "m",
            max(&mut at.iter().skip(1).map(|p| p.0)),
        ),
    }
}

/// Run one scenario corrected and uncorrected.
pub fn run_scenario(
    cfg: &Config,
    name: &str,
    seed: Option<u64>,
) -> Result<(ScenarioResult, SimRun), DemoError> {
    let sc =
        sim::scenarios::by_name(name).ok_or_else(|| DemoError::UnknownScenario(name.into()))?;
    let seed = seed.unwrap_or(sc.default_seed);
    let run = sim::simulate(&sc, seed);
    let (corrected, node) = replay_and_evaluate(cfg, &run)?;
    let (uncorrected, _) = replay_and_evaluate(&cfg.uncorrected(), &run)?;
    let (what, paper_m, unit, corrected_m) = headline(name, &corrected, &run);
    let (_, _, _, uncorrected_m) = headline(name, &uncorrected, &run);
    let s = node.stats();
    Ok((
        ScenarioResult {
            scenario: name.to_string(),
            seed,
            distance_m: run.distance_m,
            duration_s: run.duration_s,
            claim: Claim {
                what,
                unit,
                paper_m,
                corrected_m,
                uncorrected_m,
            },
            corrected,
            uncorrected,
            rejected_fixes: s.rejected_fixes,
            rejected_frames: s.unknown_id + s.crc_errors + s.dlc_errors + s.range_errors,
        },
        run,
    ))
}

pub const SCENARIOS: [&str; 6] = sim::scenarios::NAMES;

/// The message for a scenario name that is not one, with the names that are.
pub fn unknown_scenario(name: &str) -> String {
    sim::scenarios::unknown(name)
}

/// The demo's table.
pub fn table(results: &[ScenarioResult]) -> String {
    use std::fmt::Write;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{:<14} {:<46} {:>8} {:>10} {:>12} {:>8} {:>9}",
        "scenario",
        "the paper's measure",
        "paper",
        "beacon-dr",
        "uncorrected",
        "cover %",
        "rad/err"
    );
    for r in results {
        let c = &r.claim;
        // each value with its unit: the rows mix metres and % of the leg
        let with_unit = |v: String| {
            if v == "-" {
                v
            } else {
                format!("{v} {}", c.unit)
            }
        };
        let paper = c
            .paper_m
            .map_or("-".to_string(), |v| with_unit(format!("{v:.1}")));
        let _ = writeln!(
            t,
            "{:<14} {:<46} {:>8} {:>10} {:>12} {:>8} {:>9}",
            r.scenario,
            c.what,
            paper,
            with_unit(cell(c.corrected_m, 2)),
            with_unit(cell(c.uncorrected_m, 1)),
            cell(100.0 * r.corrected.coverage, 1),
            cell(r.corrected.radius_ratio, 2)
        );
    }
    let _ = writeln!(t);
    for r in results {
        let fixes: Vec<String> = r
            .corrected
            .fixes
            .iter()
            .map(|f| cell(f.error_m, 2))
            .collect();
        let _ = writeln!(
            t,
            "{:<14} {:.0} m in {:.0} s; error before each fix (m): {}; rms {} m; rejected: implausible fixes {}, bad frames {}",
            r.scenario,
            r.distance_m,
            r.duration_s,
            fixes.join(" "),
            cell(r.corrected.rms_m, 2),
            r.rejected_fixes,
            r.rejected_frames
        );
    }
    t
}

/// Two arguments that do not go together: a wrong argument, so the command exits with
/// clap's status for one (2), though the message is this one (clap's usage line after a
/// conflict shows the command with one of the two and misleads).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct ArgumentConflict(pub String);

/// The exit status of a wrong argument (clap's).
pub const EXIT_USAGE: u8 = 2;

impl DemoArgs {
    pub fn run(self) -> anyhow::Result<()> {
        if let (Some(seed), Some(n)) = (self.seed, self.seeds) {
            return Err(ArgumentConflict(format!(
                "--seed {seed} and --seeds {n} do not mix: --seed runs each scenario once on that seed, --seeds N runs seeds 1..=N and summarises them; give one of the two"
            ))
            .into());
        }
        if let (Some(dir), Some(n)) = (&self.out, self.seeds) {
            return Err(ArgumentConflict(format!(
                "--out {} and --seeds {n} do not mix: --out writes the files of one drive per scenario; run `demo --seed N --out DIR` for the drive of one seed",
                dir.display()
            ))
            .into());
        }
        let mut cfg = crate::gateway::load_config(self.config.as_deref())?;
        if let (Some(path), Some(_)) = (&self.config, cfg.vehicle_bus.take()) {
            // the drives are the contract's frames: a car's mapping (and its signal-age
            // noise) would only change the numbers
            tracing::warn!(
                "{}: [vehicle_bus] is ignored by demo: its drives are simulated in the contract's frames (GYRO_YAW, VEHICLE_SPEED_PULSE); the file's other sections apply. `replay --config` reads a car's frames",
                path.display()
            );
        }
        let names: Vec<String> = if self.scenario.is_empty() {
            SCENARIOS.iter().map(|s| s.to_string()).collect()
        } else {
            self.scenario.clone()
        };
        // Refused before minutes of work: a name that is not a scenario, an output
        // directory that cannot be one.
        if let Some(bad) = names.iter().find(|n| !SCENARIOS.contains(&n.as_str())) {
            anyhow::bail!(unknown_scenario(bad));
        }
        if let Some(dir) = &self.out
            && dir.exists()
            && !dir.is_dir()
        {
            anyhow::bail!("--out {}: not a directory", dir.display());
        }
        if let Some(dir) = &self.out
            && !self.force
        {
            let replaced: Vec<&str> = sim::cli::RUN_FILES
                .iter()
                .chain(DEMO_FILES.iter())
                .copied()
                .collect();
            for name in &names {
                sim::cli::refuse_non_empty(&dir.join(name), &replaced)?;
            }
        }
        if let Some(n) = self.seeds {
            return sweep(&cfg, &names, n, self.json);
        }
        let mut results = Vec::new();
        for name in &names {
            let (r, run) = run_scenario(&cfg, name, self.seed)?;
            if let Some(dir) = &self.out {
                let dir = dir.join(name);
                write_files(&dir, self.config.as_deref(), &cfg, name, &run, &r)?;
            }
            results.push(r);
        }
        if self.json {
            outfile::print(&format!("{}\n", serde_json::to_string_pretty(&results)?))?;
        } else {
            outfile::print(&format!(
                "{}\n(beacon-dr: the corrected engine; uncorrected: nominal zero point and sensitivity, no stop correction;\n cover %: outputs whose true error is inside ErrorRadius (DR_ACCURACY's radius where that field is saturated);\n rad/err: median ErrorRadius / median true error)\n",
                table(&results)
            ))?;
        }
        Ok(())
    }
}

/// Scenario `name` on seeds 1..=n, the drives in parallel (each thread taking every
/// `threads`-th seed), in the order of their seeds.
pub fn sweep_drives(cfg: &Config, name: &str, n: u64) -> Result<Vec<Drive>, DemoError> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |t| t.get())
        .min(8) as u64;
    let mut drives: Vec<(u64, Drive)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|k| {
                scope.spawn(move || {
                    ((1 + k)..=n)
                        .step_by(threads as usize)
                        .map(|seed| {
                            run_scenario(cfg, name, Some(seed)).map(|(r, _)| (seed, Drive::of(&r)))
                        })
                        .collect::<Result<Vec<_>, _>>()
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().expect("a sweep worker panicked"))
            .collect::<Result<Vec<Vec<_>>, _>>()
            .map(|v| v.into_iter().flatten().collect())
    })?;
    drives.sort_by_key(|d| d.0);
    Ok(drives.into_iter().map(|d| d.1).collect())
}

/// `--seeds N`: every scenario on seeds 1..=N, summarised.
fn sweep(cfg: &Config, names: &[String], n: u64, json: bool) -> anyhow::Result<()> {
    let mut sweeps = Vec::new();
    for name in names {
        sweeps.push(Sweep::of(name, &sweep_drives(cfg, name, n)?));
    }
    if json {
        outfile::print(&format!("{}\n", serde_json::to_string_pretty(&sweeps)?))?;
    } else {
        outfile::print(&format!(
            "{}\n(seeds 1-{n}; within paper: drives whose headline number meets the paper's; median, max: of that number\n (m; % of the leg on no-stop-bias and scale-chords; the first leg on long-drive); pooled over all drives:\n cover %: outputs inside ErrorRadius, rad/err: median ErrorRadius / median error with the heading aligned\n (Mode >= 2), if cons.: the same radii over errors drawn from each output's own covariance (an exactly\n consistent filter's rad/err), NEES %: outputs whose NEES is inside its 95 % band; cover>=95 and\n rad/err<=3: drives that meet the targets on their own; hdg3 deg: heading error RMS in Mode 3 (aligned and\n calibrated), mean over the drives; -: no value)\n",
            crate::analysis::sweep::table(&sweeps)
        ))?;
    }
    Ok(())
}

/// The scenario's files, reproducible with `simulate`, `replay` and `evaluate`.
fn write_files(
    dir: &std::path::Path,
    config: Option<&std::path::Path>,
    cfg: &Config,
    name: &str,
    run: &SimRun,
    r: &ScenarioResult,
) -> anyhow::Result<()> {
    let sc = sim::scenarios::by_name(name).with_context(|| unknown_scenario(name))?;
    // all six files or none: the simulator's written first (not yet in place), then the
    // replay of its log and the plot; one that cannot be written leaves the directory as
    // it was
    let mut files = sim::cli::prepare_run(dir, &sc, run, config.as_slice())?;
    let input_path = dir.join("input.log");
    let mut inputs = vec![input_path.as_path()];
    inputs.extend(config);
    let [output_log, drive_svg] = DEMO_FILES;
    let mut output = OutFile::create(&dir.join(output_log), &inputs, Kind::OutputLog, true)?;
    let plot = OutFile::create(&dir.join(drive_svg), &inputs, Kind::Plot, true)?;
    let written = files[0].write_path();
    let input = std::io::BufReader::new(
        std::fs::File::open(written)
            .with_context(|| format!("cannot open {}", written.display()))?,
    );
    crate::gateway::replay::replay_stream(cfg, input, &mut output, "can0", |_| {})?;
    crate::analysis::plot::drive_plot(plot.write_path(), &r.corrected, &run.truth, &run.beacons)
        .with_context(|| format!("cannot draw {}", plot.path().display()))?;
    files.extend([output, plot]);
    outfile::commit_all(files)?;
    Ok(())
}
