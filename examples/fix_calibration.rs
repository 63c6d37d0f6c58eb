//! What the filter believes after each fix, against the simulator's truth: for every fix
//! (and rejected passage) of a scenario's drives, the mode, the ErrorRadius, the fix's NIS
//! and the errors of the heading, the bias, the bias's temperature coefficient and the yaw
//! scale in their own sigmas (`z`), and the odometer scale's error with its sigma (%).
//! A `z` far beyond 2 on every seed at the same fix is the model's, not the noise's.
//!
//! ```text
//! cargo run --release --example fix_calibration -- [SEEDS] [SCENARIO]
//! ```
//!
//! Seeds 1..=SEEDS (default 8) of SCENARIO (default `no-stop-bias`). `BIAS_MV=20` sets the
//! gyro's zero point that many mV off nominal, exactly (0.8 deg/s at 25 mV per deg/s);
//! `GYRO_MS=100` its frame period; `QUIET=1` turns off every noise of the simulator (the
//! gyro's white noise, walk, drift, temperature coefficient and step, the lane wander, the
//! receiver's errors and delays, the bus jitter), so what is left is the model's;
//! `SECOND_UNIT_M=270` moves the drive's second unit to that many metres after the first.

use beacon_dr::analysis::truth::wrap_deg;
use beacon_dr::bus::Port;
use beacon_dr::config::Config;
use beacon_dr::node::Node;
use beacon_dr::outfile;
use beacon_dr::sim::{self, Scenario};

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) if outfile::is_broken_pipe(e.as_ref()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            outfile::eprint(&format!("fix_calibration: {e:#}\n"));
            std::process::ExitCode::from(2)
        }
    }
}

/// `name`'s value parsed, if it is set.
fn env<T: std::str::FromStr>(name: &str) -> anyhow::Result<Option<T>> {
    match std::env::var(name) {
        Ok(v) => v
            .parse()
            .map(Some)
            .map_err(|_| anyhow::anyhow!("{name}: not a number: {v:?}")),
        Err(_) => Ok(None),
    }
}

fn scenario(name: &str) -> anyhow::Result<Scenario> {
    let mut sc = sim::scenarios::by_name(name).ok_or_else(|| {
        anyhow::anyhow!(
            "no scenario {name:?}; the scenarios: {}",
            sim::scenarios::NAMES.join(", ")
        )
    })?;
    let s = &mut sc.sensors;
    if let Some(mv) = env::<f64>("BIAS_MV")? {
        s.gyro.zero_offset_mv = mv;
        s.gyro.zero_offset_max_mv = 0.0;
    }
    if let Some(ms) = env::<u32>("GYRO_MS")? {
        s.gyro.period_ms = ms;
    }
    if std::env::var_os("QUIET").is_some() {
        s.gyro.white_noise_mv = 0.0;
        s.gyro.random_walk_mv_per_sqrt_s = 0.0;
        s.gyro.drift_mv = 0.0;
        s.gyro.temp_coeff_mv_per_c = 0.0;
        s.gyro.quantum_mv = 0.0;
        s.wander.amplitudes_m.clear();
        s.beacon.longitudinal_min_m = 0.0;
        s.beacon.longitudinal_max_m = 0.0;
        s.beacon.max_detection_delay_s = 0.0;
        s.bus.jitter_max_us = 0;
    }
    if let Some(m) = env::<f64>("SECOND_UNIT_M")? {
        let mut passes = sc.route.passes.clone();
        anyhow::ensure!(passes.len() >= 2, "SECOND_UNIT_M: {name} has one unit");
        passes[1].s_m = passes[0].s_m + m;
        sc.route.passes = passes;
    }
    Ok(sc)
}

fn run() -> anyhow::Result<()> {
    let seeds: u64 =
        match std::env::args().nth(1) {
            None => 8,
            Some(s) => s.parse().ok().filter(|&n| n >= 1).ok_or_else(|| {
                anyhow::anyhow!("SEEDS: a whole number of seeds, 1 or more: {s:?}")
            })?,
        };
    let name = std::env::args()
        .nth(2)
        .unwrap_or_else(|| "no-stop-bias".into());
    let sc = scenario(&name)?;
    let cfg = Config::default();
    let g = &cfg.gyro;
    let true_temp_coeff = sc.sensors.gyro.temp_coeff_mv_per_c / g.sensitivity_mv_per_dps;
    let true_odo = sc.sensors.speed.scale_error;
    outfile::print(&format!(
        "{name}: per fix: time s, mode, ErrorRadius m, NIS; z of heading, bias, temperature coefficient, yaw scale; odometer scale error +- sigma (%)\n"
    ))?;
    for seed in 1..=seeds {
        let run = sim::simulate(&sc, seed);
        let true_scale = run.true_sensitivity_mv_per_dps / g.sensitivity_mv_per_dps - 1.0;
        let mut node = Node::new(&cfg);
        let mut out = Vec::new();
        let mut passages = 0;
        let mut line = format!("seed {seed}:");
        for f in &run.frames {
            out.clear();
            node.handle_frame(f.t_us, Port::Beacon, &f.frame, &mut out);
            let c = node.engine_counters();
            if c.fixes + c.rejected_fixes == passages {
                continue;
            }
            passages = c.fixes + c.rejected_fixes;
            let e = node.estimate();
            let Some(cal) = node.persisted_state().calibration else {
                continue;
            };
            let k = run.truth.partition_point(|r| r.t_us <= f.t_us).max(1) - 1;
            let heading_err = wrap_deg(e.heading_deg - run.truth[k].heading_deg);
            let k = run.gyro_truth.partition_point(|r| r.t_us <= f.t_us).max(1) - 1;
            let true_bias =
                (run.gyro_truth[k].zero_point_mv - g.zero_point_mv) / g.sensitivity_mv_per_dps;
            line += &format!(
                " | {:.0} m{} r{:.2} nis{:.1} h{:+.1} b{:+.1} k{:+.1} s{:+.1} o{:+.2}+-{:.2}",
                (f.t_us - run.t0_us) as f64 * 1e-6,
                e.mode as u8,
                e.error_radius_m,
                e.last_fix_nis.unwrap_or(f64::NAN),
                heading_err / e.heading_sigma_deg,
                (e.yaw_bias_dps - true_bias) / e.calibration_sigma[0],
                (cal.temperature_coefficient_dps_per_c - true_temp_coeff)
                    / cal.covariance[12].sqrt(),
                (e.yaw_scale_error - true_scale) / e.calibration_sigma[1],
                100.0 * (e.odometer_scale_error - true_odo),
                100.0 * e.calibration_sigma[2],
            );
        }
        outfile::print(&format!("{line}\n"))?;
    }
    Ok(())
}
