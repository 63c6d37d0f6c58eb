//! The filter with sensors that are not what its configuration assumes: every scenario,
//! with the simulator's gyro, odometer or receiver moved off the default configuration's
//! prior or off the contract's frame rates (odometer 50 Hz, gyro 100 Hz), on seeds 1..=N.
//! Prints, per variant and scenario, the ErrorRadius coverage pooled over the drives and
//! that of the worst drive, the worst error before a fix from the fourth on (% of the leg;
//! `-` where a scenario has fewer fixes) and the fixes rejected (the long drive's spoofed
//! beacon and bus faults are rejected on every variant).
//!
//! ```text
//! cargo run --release --example off_prior -- [SEEDS] [VARIANT-SUBSTRING]
//! ```
//!
//! `SCENARIO=loop-1800` runs one scenario; `PER_SEED=1` prints each drive's coverage and
//! its errors / radii before each fix; `WRITE_SEED=K` writes drive K of each variant and
//! scenario run as `simulate` would (input.log, truth.csv, ...), into
//! `WRITE_DIR/<variant>-<scenario>/` (`WRITE_DIR` defaults to `off-prior`), for
//! `beacon-dr replay DIR/input.log -o DIR/out.log` and `beacon-dr evaluate --truth
//! DIR/truth.csv DIR/out.log`. `CONFIG=FILE.toml` runs the engine with that configuration
//! instead of the default one (as `replay --config` would).
//! A variant's numbers against the `default` line say how honest the radius stays when
//! a car's sensors differ from the configuration; the configuration's `[filter]` keys
//! are the way to tell the filter about another sensor.

use beacon_dr::analysis::demo::{SCENARIOS, replay_and_evaluate};
use beacon_dr::config::Config;
use beacon_dr::outfile;
use beacon_dr::sim::{self, sensors::SensorConfig};

type Tweak = fn(&mut SensorConfig);

const VARIANTS: [(&str, Tweak); 14] = [
    ("default", |_| {}),
    ("gyro 8 % below nominal", |s| {
        s.gyro.sensitivity_mv_per_dps = 25.0 * 0.92
    }),
    ("gyro 6 % above nominal", |s| {
        s.gyro.sensitivity_mv_per_dps = 25.0 * 1.06
    }),
    ("pulses 3 % short", |s| s.speed.scale_error = -0.03),
    ("bias 0.6 deg/s", |s| {
        s.gyro.zero_offset_mv = 15.0;
        s.gyro.zero_offset_max_mv = 0.0
    }),
    ("bias 0.8 deg/s", |s| {
        s.gyro.zero_offset_mv = 20.0;
        s.gyro.zero_offset_max_mv = 0.0
    }),
    ("bias random walk x3", |s| {
        s.gyro.random_walk_mv_per_sqrt_s *= 3.0
    }),
    ("white noise x3", |s| s.gyro.white_noise_mv *= 3.0),
    ("temperature coefficient x2", |s| {
        s.gyro.temp_coeff_mv_per_c *= 2.0
    }),
    ("temperature coefficient -1x", |s| {
        s.gyro.temp_coeff_mv_per_c *= -1.0
    }),
    ("slow drift 20 mV", |s| s.gyro.drift_mv = 20.0),
    ("odometer frames at 10 Hz", |s| s.speed.period_ms = 100),
    ("gyro frames at 20 Hz", |s| s.gyro.period_ms = 50),
    ("passages up to 2 s late", |s| {
        s.beacon.max_detection_delay_s = 2.0
    }),
];

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        // `| head`: a closed pipe ends the sweep, it is not an error
        Err(e) if outfile::is_broken_pipe(e.as_ref()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            outfile::eprint(&format!("off_prior: {e:#}\n"));
            std::process::ExitCode::from(2)
        }
    }
}

fn run() -> anyhow::Result<()> {
    let seeds: u64 =
        match std::env::args().nth(1) {
            None => 8,
            Some(s) => s.parse().ok().filter(|&n| n >= 1).ok_or_else(|| {
                anyhow::anyhow!("SEEDS: a whole number of seeds, 1 or more: {s:?}")
            })?,
        };
    let only = std::env::args().nth(2);
    let variants: Vec<_> = VARIANTS
        .iter()
        .filter(|(v, _)| only.as_ref().is_none_or(|o| v.contains(o.as_str())))
        .collect();
    let names = |it: &mut dyn Iterator<Item = &str>| it.collect::<Vec<_>>().join(", ");
    if variants.is_empty() {
        anyhow::bail!(
            "no variant contains {:?}; the variants: {}",
            only.unwrap_or_default(),
            names(&mut VARIANTS.iter().map(|v| v.0))
        );
    }
    let scenarios: Vec<&str> = match std::env::var("SCENARIO") {
        Ok(s) => match SCENARIOS.iter().find(|n| **n == s) {
            Some(n) => vec![*n],
            None => anyhow::bail!(
                "SCENARIO: no scenario {s:?}; the scenarios: {}",
                names(&mut SCENARIOS.iter().copied())
            ),
        },
        Err(_) => SCENARIOS.to_vec(),
    };
    let per_seed = std::env::var("PER_SEED").is_ok();
    let write_seed: Option<u64> = match std::env::var("WRITE_SEED") {
        Ok(s) => Some(
            s.parse()
                .ok()
                .filter(|k| (1..=seeds).contains(k))
                .ok_or_else(|| {
                    anyhow::anyhow!("WRITE_SEED: one of the seeds run, 1-{seeds}: {s:?}")
                })?,
        ),
        Err(_) => None,
    };
    let write_dir = std::env::var("WRITE_DIR").unwrap_or_else(|_| "off-prior".into());
    let config = std::env::var_os("CONFIG").map(std::path::PathBuf::from);
    let cfg = Config::load(config.as_deref())?;
    for (variant, tweak) in variants {
        for name in &scenarios {
            let mut sc = sim::scenarios::by_name(name).expect("a scenario of the list");
            tweak(&mut sc.sensors);
            let (mut inside, mut outputs, mut worst_drive) = (0.0, 0.0, 1.0f64);
            let (mut worst_leg, mut rejected) = (None::<f64>, 0);
            for seed in 1..=seeds {
                let run = sim::simulate(&sc, seed);
                if write_seed == Some(seed) {
                    let slug: String = variant
                        .chars()
                        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
                        .collect();
                    let dir = std::path::Path::new(&write_dir).join(format!("{slug}-{name}"));
                    std::fs::create_dir_all(&dir)?;
                    sim::cli::write_run(&dir, &sc, &run)?;
                    outfile::eprint(&format!("wrote seed {seed} to {}\n", dir.display()));
                }
                let (ev, node) = replay_and_evaluate(&cfg, &run)?;
                inside += ev.coverage * ev.outputs as f64;
                outputs += ev.outputs as f64;
                worst_drive = worst_drive.min(ev.coverage);
                for f in ev.fixes.iter().skip(3) {
                    worst_leg = Some(worst_leg.map_or(f.percent, |w| w.max(f.percent)));
                }
                rejected += node.stats().rejected_fixes;
                if per_seed {
                    let fixes: Vec<String> = ev
                        .fixes
                        .iter()
                        .map(|f| format!("{:.1}/{:.1}", f.error_m, f.radius_m))
                        .collect();
                    outfile::print(&format!(
                        "  seed {seed}: coverage {:.1} %, rejected {}, error/radius before each fix (m) {}\n",
                        100.0 * ev.coverage,
                        node.stats().rejected_fixes,
                        fixes.join(" ")
                    ))?;
                }
            }
            outfile::print(&format!(
                "{variant:28} {name:14} coverage {:5.1} % (worst drive {:5.1} %), worst error before fixes 4- {} of the leg, {rejected} fixes rejected\n",
                100.0 * inside / outputs,
                100.0 * worst_drive,
                worst_leg.map_or("    -  ".to_string(), |w| format!("{w:5.2} %"))
            ))?;
        }
    }
    Ok(())
}
