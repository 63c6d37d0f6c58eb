//! The filter with sensors that are not what its configuration assumes: every scenario,
//! with the simulator's gyro, odometer or receiver moved off the default configuration's
//! prior or off the contract's frame rates, on
//! seeds 1..=N. Prints, per variant and scenario, the pooled ErrorRadius coverage, the
//! worst drive's, the worst error before a fix from the fourth on (% of the leg) and the
//! fixes rejected.
//!
//! ```text
//! cargo run --release --example off_prior -- [SEEDS] [VARIANT-SUBSTRING]
//! ```
//!
//! `SCENARIO=loop-1800` runs one scenario; `PER_SEED=1` prints each drive's coverage and
//! its errors / radii before each fix; `WRITE_SEED=K WRITE_DIR=D` writes drive K of the
//! variant as `simulate` would (input.log, truth.csv, ...) for `replay` and `evaluate`.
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

fn main() -> anyhow::Result<()> {
    match run() {
        // `| head`: a closed pipe ends the sweep, it is not an error
        Err(e) if outfile::is_broken_pipe(e.as_ref()) => Ok(()),
        r => r,
    }
}

fn run() -> anyhow::Result<()> {
    let seeds: u64 = std::env::args().nth(1).map_or(Ok(8), |s| s.parse())?;
    let only = std::env::args().nth(2);
    let one_scenario = std::env::var("SCENARIO").ok();
    let per_seed = std::env::var("PER_SEED").is_ok();
    let write_seed: Option<u64> = std::env::var("WRITE_SEED")
        .ok()
        .and_then(|s| s.parse().ok());
    let cfg = Config::default();
    for (variant, tweak) in VARIANTS {
        if only.as_ref().is_some_and(|o| !variant.contains(o.as_str())) {
            continue;
        }
        for name in SCENARIOS {
            if one_scenario.as_ref().is_some_and(|s| s != name) {
                continue;
            }
            let mut sc = sim::scenarios::by_name(name).expect("a scenario of the list");
            tweak(&mut sc.sensors);
            let (mut inside, mut outputs, mut worst_drive) = (0.0, 0.0, 1.0f64);
            let (mut worst_leg, mut rejected) = (None::<f64>, 0);
            for seed in 1..=seeds {
                let run = sim::simulate(&sc, seed);
                if write_seed == Some(seed) {
                    let dir = std::env::var("WRITE_DIR").unwrap_or_else(|_| "off-prior".into());
                    std::fs::create_dir_all(&dir)?;
                    sim::cli::write_run(std::path::Path::new(&dir), &sc, &run)?;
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
