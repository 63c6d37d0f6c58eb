//! Monte Carlo check of the spacing model: the simulator and the engine, in process.
//!
//! For each spacing `L` and seed: a straight road north; beacon #1 100 m after the start,
//! beacon #2 `L` after it, then `L` more road (to where the next beacon would be). The
//! simulator makes the sensor frames (lane wander gives the paper's lateral fix errors, the
//! receiver its longitudinal error area and detection delay), the node estimates, and we
//! measure what the model calls the heading-error component of `v_e`:
//! `h = |e(#2 + L) - e(#2)|`, the change of the estimate's error vector over the `L` metres
//! after the second fix (the fix's own offset `e(#2)` cancels), and `psi = atan(h / L)`.
//!
//! **The simulated car.** The spacing question is about a warmed-up car between stops, the
//! regime of the paper's 2.6 m / 1,500 m loop figure. So the car's gyro has no warm-up, no
//! slow drift and no random walk; what is left is white noise, quantisation and a residual
//! zero-point error: the engine starts from the nominal 2500 mV and the unit's true zero
//! point is `2500 + U(-b, +b)` mV, constant (no stop: nothing measures it). That is a
//! constant heading drift, the physics behind the planner's growth exponent 2. The default
//! `b` = 0.047 mV makes the 95th percentile of the DR error after 1,500 m about the paper's
//! 2.6 m at 50 km/h; the check does not rely on that: it measures the inputs.
//!
//! **The check.** Two independent routes to the optimum:
//! 1. *Monte Carlo*: the 95th percentile of `psi` over the seeds, at each `L`, fitted by the
//!    model's shape `A / L + B L^(p-1)` (least squares; the fit smooths the sampling noise of
//!    a percentile), minimum at `L = (A / ((p - 1) B))^(1/p)`.
//! 2. *Analytic with measured inputs*: the planner's model fed with the simulated car's
//!    own numbers at the same percentile: `2w` = the 95th percentile of the fix difference
//!    `|lateral #2 - lateral #1|` (the paper's worst case takes `2 x 0.76`; a percentile of
//!    the *difference* is what a percentile curve contains), and the DR growth
//!    `e(d) = E0 (d / D0)^p` fitted (log-log) to the 95th percentile of the new DR error
//!    after #2, `v_c = h - tan(theta_2) L` (theta_2: the engine's heading error just after
//!    the fix, from the truth), in runs *without* fix errors (no lane wander, no
//!    longitudinal error). The same runs give the v_b term, `tan(theta_2) L`, which the
//!    model says equals `v_c` under a constant drift: the table shows both.
//!
//! They agree when the model's way of combining the terms is right.
//!
//! **The engine.** The paper's model has the drift unknown between beacons: nothing measures
//! it. The project's filter would learn a constant drift from the chords themselves (a
//! heading error that grows along a chord bends it), which is a better system but not the
//! one the planner models; so the check runs the engine uncorrected ([`mc_engine_config`]:
//! the gyro's calibration a consider state, its uncertainty in the covariance but never
//! updated), the paper's dead reckoning between beacons.

use super::evaluate::{OutputLog, evaluate};
use super::spacing::{self, SpacingInputs};
use super::stats;
use crate::config::Config;
use crate::gateway::replay::run_frames;
use crate::node::Node;
use crate::sim::route::{Pose, RouteBuilder};
use crate::sim::{self, Scenario};
use serde::Serialize;
use std::fmt::Write as _;

/// How the Monte Carlo runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct McConfig {
    pub spacings_m: Vec<f64>,
    /// Seeded runs per spacing (and as many without fix errors for the DR fit).
    pub runs: usize,
    pub first_seed: u64,
    pub speed_kmh: f64,
    /// Half-width `b` of the residual zero-point error U(-b, b), mV.
    pub zero_point_residual_mv: f64,
    /// The percentile the curves are compared at.
    pub quantile: f64,
    /// Worker threads.
    pub threads: usize,
}

impl Default for McConfig {
    fn default() -> Self {
        Self {
            spacings_m: vec![
                200.0, 300.0, 450.0, 600.0, 800.0, 1000.0, 1300.0, 1700.0, 2200.0,
            ],
            runs: 24,
            first_seed: 1,
            speed_kmh: 50.0,
            zero_point_residual_mv: 0.047,
            quantile: 0.95,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get().min(4)),
        }
    }
}

/// One simulated drive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct McRun {
    pub spacing_m: f64,
    pub seed: u64,
    pub with_fix_errors: bool,
    /// Heading-error component of v_e after L more metres: the change of the estimate's
    /// lateral (east: the road runs north) error since fix #2, signed (m), and the angle
    /// of its magnitude seen from #2 (deg).
    pub heading_component_m: f64,
    pub direction_error_deg: f64,
    /// The engine's heading error just after fix #2 (deg, clockwise positive).
    pub heading_error_2_deg: f64,
    /// The part of the lateral change not explained by that heading: the new DR error v_c.
    pub drift_after_m: f64,
    /// The true lateral fix errors at #1 and #2 (m, to the left).
    pub lateral_1_m: f64,
    pub lateral_2_m: f64,
}

/// The spread at one spacing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct McPoint {
    pub spacing_m: f64,
    pub runs: usize,
    /// Runs that did not give a number (the engine did not fix twice, the log was short).
    pub failed: usize,
    /// Direction error of v_e's heading component, over the runs with fix errors (deg).
    pub median_deg: f64,
    pub quantile_deg: f64,
    pub max_deg: f64,
    /// Runs without fix errors, at the quantile: the new DR error after #2 (v_c, m) and the
    /// error the residual heading at #2 makes over L (the v_b term, m). The model says equal.
    pub dr_v_c_m: f64,
    pub dr_v_b_m: f64,
    /// The quantile of |lateral #2 - lateral #1| (m).
    pub fix_difference_m: f64,
    /// The planner's curve with the measured inputs, at this spacing (deg).
    pub analytic_measured_deg: f64,
}

/// The Monte Carlo result.
#[derive(Debug, Clone, Serialize)]
pub struct McResult {
    pub config: McConfig,
    pub points: Vec<McPoint>,
    /// The 99th percentile of |lateral fix error| (the paper's 0.76 m definition).
    pub lateral_p99_m: f64,
    /// Inputs measured at the comparison quantile: half the fix difference (the model's `w`,
    /// whose `2w` is the worst-case difference), the DR growth fitted to v_c.
    pub measured_lateral_m: f64,
    pub measured_dr_error_m_at_1500: f64,
    pub measured_growth_exponent: f64,
    /// Fitted Monte Carlo optimum and the raw best grid spacing.
    pub mc_optimal_spacing_m: f64,
    pub mc_best_grid_spacing_m: f64,
    /// The planner's optimum with the measured inputs.
    pub analytic_optimal_spacing_m: f64,
    /// mc / analytic - 1.
    pub relative_difference: f64,
    pub runs: Vec<McRun>,
}

/// The scenario of one run (see the module docs).
pub fn scenario(spacing_m: f64, cfg: &McConfig, with_fix_errors: bool) -> Scenario {
    let route = RouteBuilder::new(Pose::new(0.0, -100.0, 0.0))
        .speed_kmh(cfg.speed_kmh)
        .straight(100.0)
        .beacon(1)
        .straight(spacing_m)
        .beacon(2)
        .straight(spacing_m + 80.0)
        .build()
        .expect("a straight road with two beacons is a valid route");
    let mut sensors = sim::sensors::SensorConfig::default();
    sensors.temperature.warmup_c = 0.0;
    sensors.gyro.drift_mv = 0.0;
    sensors.gyro.random_walk_mv_per_sqrt_s = 0.0;
    sensors.gyro.zero_offset_max_mv = cfg.zero_point_residual_mv;
    if !with_fix_errors {
        sensors.wander.amplitudes_m.clear();
        sensors.beacon.longitudinal_min_m = 0.0;
        sensors.beacon.longitudinal_max_m = 0.0;
    }
    Scenario {
        name: "spacing-mc",
        description: "straight road, two beacons L apart, then L more",
        default_seed: 1,
        origin: sim::scenarios::ORIGIN,
        route,
        sensors,
        faults: Default::default(),
    }
}

/// Simulates and evaluates one run; `None` when the engine did not give the two fixes or
/// the drive ended before `L` past #2.
pub fn run_one(spacing_m: f64, seed: u64, cfg: &McConfig, with_fix_errors: bool) -> Option<McRun> {
    let sc = scenario(spacing_m, cfg, with_fix_errors);
    let run = sim::simulate(&sc, seed);
    let mut node = Node::new(&mc_engine_config(cfg));
    let mut outs = Vec::new();
    run_frames(&mut node, run.frames.iter().copied(), |t, f| {
        outs.push((t, *f))
    });
    let eval = evaluate(&run.truth, &OutputLog::from_frames(outs.iter())).ok()?;
    let t2 = *eval.fix_times_us.get(1)?;
    let k0 = eval.samples.iter().position(|s| s.t_us == t2)?;
    let s0 = eval.samples[k0];
    let target = s0.distance_m + spacing_m;
    let s1 = eval.samples[k0..].iter().find(|s| s.distance_m >= target)?;
    // The road runs north: east is the lateral direction.
    let h = (s1.east_m - s1.truth_east_m) - (s0.east_m - s0.truth_east_m);
    let theta = s0.heading_error_deg?.to_radians();
    let lateral = |id: u16| {
        run.passages
            .iter()
            .find(|p| p.beacon_id == id)
            .map_or(f64::NAN, |p| p.lateral_error_m)
    };
    Some(McRun {
        spacing_m,
        seed,
        with_fix_errors,
        heading_component_m: h,
        direction_error_deg: (h.abs() / spacing_m).atan().to_degrees(),
        heading_error_2_deg: theta.to_degrees(),
        drift_after_m: h - theta.tan() * spacing_m,
        lateral_1_m: lateral(1),
        lateral_2_m: lateral(2),
    })
}

/// Least squares of `y = A / x + B x^(p-1)`; returns (A, B).
fn fit_shape(xs: &[f64], ys: &[f64], p: f64) -> (f64, f64) {
    let (mut s11, mut s12, mut s22, mut s1y, mut s2y) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (&x, &y) in xs.iter().zip(ys) {
        let (f1, f2) = (1.0 / x, x.powf(p - 1.0));
        s11 += f1 * f1;
        s12 += f1 * f2;
        s22 += f2 * f2;
        s1y += f1 * y;
        s2y += f2 * y;
    }
    let det = s11 * s22 - s12 * s12;
    ((s1y * s22 - s2y * s12) / det, (s2y * s11 - s1y * s12) / det)
}

/// Runs the whole Monte Carlo (both kinds of runs for every spacing and seed).
pub fn monte_carlo(cfg: &McConfig) -> McResult {
    let mut jobs: Vec<(f64, u64, bool)> = Vec::new();
    for &l in &cfg.spacings_m {
        for k in 0..cfg.runs as u64 {
            jobs.push((l, cfg.first_seed + k, true));
            jobs.push((l, cfg.first_seed + k, false));
        }
    }
    let threads = cfg.threads.max(1);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut results: Vec<(usize, Option<McRun>)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&(l, seed, fe)) = jobs.get(i) else {
                            break;
                        };
                        mine.push((i, run_one(l, seed, cfg, fe)));
                    }
                    mine
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().expect("a Monte Carlo worker panicked"))
            .collect()
    });
    results.sort_by_key(|(i, _)| *i);
    let runs: Vec<McRun> = results.iter().filter_map(|(_, r)| *r).collect();
    summarise(cfg, runs)
}

fn summarise(cfg: &McConfig, runs: Vec<McRun>) -> McResult {
    let q = cfg.quantile;
    let of = |l: f64, fe: bool| -> Vec<McRun> {
        runs.iter()
            .copied()
            .filter(|r| r.spacing_m == l && r.with_fix_errors == fe)
            .collect()
    };
    let full_runs: Vec<McRun> = runs.iter().copied().filter(|r| r.with_fix_errors).collect();
    let laterals: Vec<f64> = full_runs
        .iter()
        .flat_map(|r| [r.lateral_1_m.abs(), r.lateral_2_m.abs()])
        .filter(|x| x.is_finite())
        .collect();
    let lateral_p99 = stats::quantile(&laterals, 0.99);
    let fix_diff = |rs: &[McRun]| {
        let d: Vec<f64> = rs
            .iter()
            .map(|r| (r.lateral_2_m - r.lateral_1_m).abs())
            .filter(|x| x.is_finite())
            .collect();
        stats::quantile(&d, q)
    };
    let w = fix_diff(&full_runs) / 2.0;

    // DR growth: log-log fit of the quantile of |v_c| (runs without fix errors) against L.
    let dr: Vec<(f64, f64)> = cfg
        .spacings_m
        .iter()
        .map(|&l| {
            let v: Vec<f64> = of(l, false).iter().map(|r| r.drift_after_m.abs()).collect();
            (l, stats::quantile(&v, q))
        })
        .filter(|(_, e)| e.is_finite() && *e > 0.0)
        .collect();
    let n = dr.len() as f64;
    let mx = dr.iter().map(|p| p.0.ln()).sum::<f64>() / n;
    let my = dr.iter().map(|p| p.1.ln()).sum::<f64>() / n;
    let sxy: f64 = dr.iter().map(|p| (p.0.ln() - mx) * (p.1.ln() - my)).sum();
    let sxx: f64 = dr.iter().map(|p| (p.0.ln() - mx).powi(2)).sum();
    let p = sxy / sxx;
    let e1500 = (my + p * (1500f64.ln() - mx)).exp();

    let measured = measured_inputs(w, e1500, p);
    let lo = cfg.spacings_m.iter().copied().fold(f64::MAX, f64::min);
    let hi = cfg.spacings_m.iter().copied().fold(f64::MIN, f64::max);
    let analytic = spacing::plan(&measured, lo, hi, (hi - lo) / 100.0)
        .map(|pl| pl.optimal_spacing_m)
        .unwrap_or(f64::NAN);

    let points: Vec<McPoint> = cfg
        .spacings_m
        .iter()
        .map(|&l| {
            let full = of(l, true);
            let deg: Vec<f64> = full.iter().map(|r| r.direction_error_deg).collect();
            let dr = of(l, false);
            let v_c: Vec<f64> = dr.iter().map(|r| r.drift_after_m.abs()).collect();
            let v_b: Vec<f64> = dr
                .iter()
                .map(|r| (r.heading_error_2_deg.to_radians().tan() * l).abs())
                .collect();
            McPoint {
                spacing_m: l,
                runs: full.len(),
                failed: cfg.runs - full.len(),
                median_deg: stats::median(&deg),
                quantile_deg: stats::quantile(&deg, q),
                max_deg: stats::max(&deg),
                dr_v_c_m: stats::quantile(&v_c, q),
                dr_v_b_m: stats::quantile(&v_b, q),
                fix_difference_m: fix_diff(&full),
                analytic_measured_deg: measured.point(l).direction_error_deg,
            }
        })
        .collect();

    // The Monte Carlo optimum: the model's shape fitted to the quantile curve.
    let good: Vec<&McPoint> = points
        .iter()
        .filter(|p| p.quantile_deg.is_finite())
        .collect();
    let xs: Vec<f64> = good.iter().map(|p| p.spacing_m).collect();
    let ys: Vec<f64> = good
        .iter()
        .map(|p| p.quantile_deg.to_radians().tan())
        .collect();
    let (a, b) = fit_shape(&xs, &ys, p);
    let mc_opt = if a > 0.0 && b > 0.0 && p > 1.0 {
        (a / ((p - 1.0) * b)).powf(1.0 / p)
    } else {
        f64::NAN
    };
    let best_grid = good
        .iter()
        .min_by(|x, y| x.quantile_deg.total_cmp(&y.quantile_deg))
        .map_or(f64::NAN, |p| p.spacing_m);
    McResult {
        config: cfg.clone(),
        points,
        lateral_p99_m: lateral_p99,
        measured_lateral_m: w,
        measured_dr_error_m_at_1500: e1500,
        measured_growth_exponent: p,
        mc_optimal_spacing_m: mc_opt,
        mc_best_grid_spacing_m: best_grid,
        analytic_optimal_spacing_m: analytic,
        relative_difference: mc_opt / analytic - 1.0,
        runs,
    }
}

/// The planner's inputs as the simulated car measured them.
fn measured_inputs(lateral_m: f64, dr_error_m_at_1500: f64, growth_exponent: f64) -> SpacingInputs {
    SpacingInputs {
        lateral_m,
        dr_error_m: dr_error_m_at_1500,
        dr_distance_m: 1500.0,
        growth_exponent,
        ..SpacingInputs::default()
    }
}

impl McResult {
    /// The planner's inputs measured in the Monte Carlo (see the module docs).
    pub fn measured_inputs(&self) -> SpacingInputs {
        measured_inputs(
            self.measured_lateral_m,
            self.measured_dr_error_m_at_1500,
            self.measured_growth_exponent,
        )
    }

    pub fn table(&self) -> String {
        let mut s = String::new();
        let q = (self.config.quantile * 100.0).round();
        let _ = writeln!(
            s,
            "Monte Carlo: {} seeded runs per spacing with fix errors + {} without, {} km/h, residual zero point U(+-{} mV)",
            self.config.runs,
            self.config.runs,
            self.config.speed_kmh,
            self.config.zero_point_residual_mv
        );
        let _ = writeln!(
            s,
            "{:>7} {:>5} {:>6} {:>10} {:>10} {:>10} {:>11} {:>11} {:>11} {:>10}",
            "L m",
            "runs",
            "failed",
            "median deg",
            format!("p{q} deg"),
            "max deg",
            format!("p{q} dy m"),
            format!("DR v_b m"),
            format!("DR v_c m"),
            "model deg"
        );
        for p in &self.points {
            let _ = writeln!(
                s,
                "{:>7.0} {:>5} {:>6} {:>10.4} {:>10.4} {:>10.4} {:>11.3} {:>11.3} {:>11.3} {:>10.4}",
                p.spacing_m,
                p.runs,
                p.failed,
                p.median_deg,
                p.quantile_deg,
                p.max_deg,
                p.fix_difference_m,
                p.dr_v_b_m,
                p.dr_v_c_m,
                p.analytic_measured_deg
            );
        }
        let _ = writeln!(
            s,
            "simulated car: lateral fix error p99 {:.3} m (paper 0.76 m); at p{q}: fix difference 2w = {:.3} m, DR error {:.2} m at 1500 m, growth exponent {:.2}",
            self.lateral_p99_m,
            2.0 * self.measured_lateral_m,
            self.measured_dr_error_m_at_1500,
            self.measured_growth_exponent
        );
        let _ = writeln!(
            s,
            "optimum: Monte Carlo {:.0} m (model shape fitted to the p{q} curve; best grid point {:.0} m), analytic with the measured inputs {:.0} m: {:+.1} %",
            self.mc_optimal_spacing_m,
            self.mc_best_grid_spacing_m,
            self.analytic_optimal_spacing_m,
            100.0 * self.relative_difference
        );
        s
    }
}

/// The engine of the Monte Carlo: the paper's uncorrected dead reckoning between beacons
/// (the gyro's zero point and sensitivity consider states, never updated; no temperature
/// model: the simulated car does not warm up), as the spacing model assumes. The zero
/// point's uncertainty is this car's: its residual `U(-b, b)` (`b / sqrt(3)` mV, 1 sigma,
/// over the nominal sensitivity), not the default prior of a sensor never calibrated.
pub fn mc_engine_config(cfg: &McConfig) -> Config {
    let mut c = Config::default().uncorrected();
    c.filter.bias_sigma_dps =
        cfg.zero_point_residual_mv / 3f64.sqrt() / c.gyro.sensitivity_mv_per_dps;
    c
}
