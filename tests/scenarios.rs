//! The paper's experiments and the filter's scenarios as specifications: simulate, replay
//! through the node, evaluate. The numbers asserted are the paper's results (our floor),
//! the filter issue's targets where the engine meets them, and, where it does not yet, the
//! level it holds today with the number beside it in the test's comment (the README
//! and the closing note say the same).

use beacon_dr::analysis::demo::{ScenarioResult, replay_and_evaluate, run_scenario, sweep_drives};
use beacon_dr::analysis::evaluate::ModeStats;
use beacon_dr::analysis::sweep::{Drive, Sweep, suite_nees_in_band};
use beacon_dr::bus::Port;
use beacon_dr::config::Config;
use beacon_dr::engine::Estimate;
use beacon_dr::node::Node;
use beacon_dr::sim::{SimRun, scenarios, simulate};

mod log_common;
use log_common::Logs;

fn run(name: &str, seed: Option<u64>) -> ScenarioResult {
    run_scenario(&Config::default(), name, seed)
        .expect("scenario runs")
        .0
}

/// The target: a median ErrorRadius at most 5x the median true error.
const MAX_RATIO: f64 = 5.0;

/// The outputs in Mode 3 (heading aligned, gyro calibrated).
fn calibrated_phase(r: &ScenarioResult) -> &ModeStats {
    r.corrected
        .per_mode
        .iter()
        .find(|m| m.mode == 3)
        .expect("mode 3 reached")
}

fn assert_honest_radius(r: &ScenarioResult, max_ratio: f64) {
    let e = &r.corrected;
    assert!(
        e.coverage >= 0.95,
        "{}: ErrorRadius covers only {:.1} % of the outputs",
        r.scenario,
        100.0 * e.coverage
    );
    assert!(
        e.radius_ratio <= max_ratio,
        "{}: median ErrorRadius {:.2} m is {:.2}x the median error {:.2} m",
        r.scenario,
        e.median_radius_m,
        e.radius_ratio,
        e.median_error_m
    );
}

#[test]
fn test_course_every_lap_closes_within_the_papers_2_6_m_after_calibration() {
    let r = run("test-course", None);
    let laps: Vec<f64> = r.corrected.fixes.iter().map(|f| f.error_m).collect();
    assert_eq!(
        laps.len(),
        5,
        "five lap closures at the start-line beacon: {laps:?}"
    );
    // the paper's 2.6 m; the filter issue asks 1.0 m, which the engine misses today
    // (1.42 m on this seed, median 0.87 m and max 1.95 m over seeds 1-40): held at 1.6 m
    for (i, e) in laps.iter().enumerate().skip(1) {
        assert!(*e <= 1.6, "lap {} closes with {e:.2} m", i + 1);
    }
    assert_honest_radius(&r, MAX_RATIO);
}

#[test]
fn loop_1800_ends_within_2_m_and_the_uncorrected_baseline_is_ten_times_worse() {
    let r = run("loop-1800", None);
    let end = r.claim.corrected_m;
    // the paper: 4.5 m; the filter issue: 2.0 m
    assert!(end <= 2.0, "error at the end of the 1.8 km loop {end:.2} m");
    assert!(
        r.claim.uncorrected_m >= 10.0 * end,
        "uncorrected {:.1} m vs corrected {end:.2} m",
        r.claim.uncorrected_m
    );
    assert_honest_radius(&r, MAX_RATIO);
}

#[test]
fn three_beacons_error_at_c_is_within_5_m() {
    let r = run("three-beacons", None);
    let at_c = r.claim.corrected_m;
    // the paper: 21 m; the filter issue: 5 m
    assert!(at_c <= 5.0, "error at C {at_c:.2} m after 1,797 m");
    assert_honest_radius(&r, MAX_RATIO);
}

#[test]
fn the_paper_results_hold_on_other_seeds_too() {
    for seed in [11, 12] {
        let tc = run("test-course", Some(seed));
        let worst = tc.claim.corrected_m;
        assert!(worst <= 2.6, "seed {seed}: worst lap closure {worst:.2} m");
        let lp = run("loop-1800", Some(seed));
        assert!(
            lp.claim.corrected_m <= 4.5,
            "seed {seed}: 1.8 km loop end {:.2} m",
            lp.claim.corrected_m
        );
        let tb = run("three-beacons", Some(seed));
        assert!(
            tb.claim.corrected_m <= 21.0,
            "seed {seed}: at C {:.2} m",
            tb.claim.corrected_m
        );
    }
}

#[test]
fn long_drive_with_faults_counts_what_it_rejects_and_refuses_the_spoofed_beacon() {
    let r = run("long-drive", None);
    assert!(
        r.rejected_frames > 0,
        "the bus faults must be rejected and counted"
    );
    assert!(r.rejected_fixes >= 1, "the spoofed beacon must be rejected");
    // even the uncorrected baseline (consider states, heading errors of 100 deg and more)
    // stays within the distance driven: an accepted fix whose update cannot explain it
    // restarts the estimate from the fix instead of moving it away (it once ended 170 km
    // off with a 1 m radius)
    assert!(
        r.uncorrected.max_m < r.distance_m,
        "uncorrected max error {:.0} m over {:.0} m driven",
        r.uncorrected.max_m,
        r.distance_m
    );
    // the spoofer sits ~2 km away: had it been accepted the estimate would have jumped
    assert!(
        r.corrected.max_m < 250.0,
        "max error {:.1} m",
        r.corrected.max_m
    );
    // after the heading is aligned and the gyro calibrated the estimate stays tight
    let calibrated = calibrated_phase(&r);
    assert!(
        calibrated.max_m < 10.0,
        "mode 3 max error {:.1} m",
        calibrated.max_m
    );
    assert_honest_radius(&r, MAX_RATIO);
}

/// The fix at A that closes the 400 m loop also ends the chord from B: the chord is
/// corrected by the sensitivity the loop measured before it aligns the heading. Without
/// that correction (commit ba5e221) the calibrated phase kept a heading error of 1.45 deg
/// RMS, mean over seeds 1-40; with it 0.48 deg, and 0.42 deg on the filter (`beacon-dr demo
/// --seeds 40`, hdg3).
#[test]
fn loop_1800_heading_stays_within_a_degree_after_the_loop_and_the_chord_share_a_fix() {
    for seed in [None, Some(11), Some(12)] {
        let r = run("loop-1800", seed);
        let calibrated = calibrated_phase(&r);
        assert!(
            calibrated.heading_rms_deg <= 1.0,
            "seed {seed:?}: heading error {:.2} deg RMS once calibrated",
            calibrated.heading_rms_deg
        );
    }
}

/// The ErrorRadius is a 95 % bound over drives: one drive is one draw of the fix errors
/// and the calibration errors they cause, so its own coverage is all or nothing for long
/// stretches. Over seeds 1-40 of every scenario (`beacon-dr demo --seeds 40` prints the
/// same table), pooled: the true error is inside the radius in >= 95 % of the outputs
/// (Mode >= 1), the NEES is inside its 95 % band for >= 90 % of the suite's outputs, every
/// drive meets the paper's number, and the paper's scenarios are no worse than the engine
/// before the filter (medians 1.78 m at the loop's end, 4.64 m at C). The median radius
/// over the median error (Mode >= 2) is at most 3 on the long drive, as the issue asks; on
/// the other scenarios it is 3.32-4.06 today (the radius counts the odometer's reading
/// step: every fix and every output include it), held at 4.1. (Three-beacons' rose from
/// 3.64 to 4.06 when a fix began to be read where the car was at its cut-off, not at the
/// last odometer frame: its median error fell from 1.35 to 1.21 m and its median radius
/// stayed at 4.9 m; the covariance there is wider than its errors.) The same radii over errors
/// drawn from each output's own covariance (`pooled_consistent_ratio`: what this filter
/// would show if its errors were what its covariance says) give 3.16 on the loop and 3.15
/// without stops: there making the radius honest cannot reach the target of 3.
#[test]
fn over_forty_seeds_the_radius_covers_95_percent_and_the_nees_is_consistent() {
    let cfg = Config::default();
    let mut sweeps = Vec::new();
    for name in scenarios::NAMES {
        let drives: Vec<Drive> = sweep_drives(&cfg, name, 40).expect("scenario runs");
        let sweep = Sweep::of(name, &drives);
        eprintln!("{sweep:?}");
        assert_eq!(sweep.drives, 40);
        if sweep.paper_m.is_some() {
            assert_eq!(sweep.within_paper, 40, "{name}: {sweep:?}");
        }
        assert!(
            sweep.pooled_coverage >= 0.95,
            "{name}: pooled coverage {:.1} % over seeds 1-40",
            100.0 * sweep.pooled_coverage
        );
        if sweep.pooled_aligned_ratio.is_finite() {
            assert!(
                sweep.pooled_consistent_ratio.is_finite(),
                "{name}: {sweep:?}"
            );
            let max = if name == "long-drive" { 3.0 } else { 4.1 };
            assert!(
                sweep.pooled_aligned_ratio <= max,
                "{name}: median radius / median error {:.2} (Mode >= 2) over seeds 1-40",
                sweep.pooled_aligned_ratio
            );
        }
        sweeps.push(sweep);
    }
    let median = |name: &str| {
        sweeps
            .iter()
            .find(|s| s.scenario == name)
            .unwrap()
            .claim_median_m
    };
    assert!(median("loop-1800") <= 1.78, "{}", median("loop-1800"));
    assert!(
        median("three-beacons") <= 4.64,
        "{}",
        median("three-beacons")
    );
    let nees = suite_nees_in_band(&sweeps);
    assert!(
        nees >= 0.90,
        "NEES inside its 95 % band for {:.1} % of the suite's outputs",
        100.0 * nees
    );
}

/// Replays a simulated drive frame by frame and keeps the estimate right after each
/// accepted fix.
fn estimates_after_each_fix(run: &SimRun) -> Vec<Estimate> {
    estimates_and_times_after_each_fix(run)
        .into_iter()
        .map(|(_, e)| e)
        .collect()
}

/// ... with the log time (us) of each.
fn estimates_and_times_after_each_fix(run: &SimRun) -> Vec<(i64, Estimate)> {
    let mut node = Node::new(&Config::default());
    let mut out = Vec::new();
    let mut after = Vec::new();
    for f in &run.frames {
        let before = node.engine_counters().fixes;
        out.clear();
        node.handle_frame(f.t_us, Port::Beacon, &f.frame, &mut out);
        if node.engine_counters().fixes > before {
            after.push((f.t_us, node.estimate()));
        }
    }
    after
}

/// The true zero point at `t_us` as a rate error of the nominal gyro (deg/s, in the
/// measured units the engine's bias is in).
fn true_bias_at(run: &SimRun, cfg: &Config, t_us: i64) -> f64 {
    let k = run.gyro_truth.partition_point(|g| g.t_us <= t_us).max(1) - 1;
    let g = &run.gyro_truth[k];
    (g.zero_point_mv - cfg.gyro.zero_point_mv) / cfg.gyro.sensitivity_mv_per_dps
}

/// The errors before the fixes from the `first`-th on, in % of the distance since the
/// previous one.
fn percent_before_fixes_from(r: &ScenarioResult, first: usize) -> Vec<f64> {
    r.corrected
        .fixes
        .iter()
        .skip(first - 2) // the evaluation's first entry is the error before fix 2
        .map(|f| f.percent)
        .collect()
}

/// No stop at all and a 0.4 deg/s bias: only the fixes can tell the bias. Three fixes make
/// it observable; from the fourth on, each arrives with the estimate within 2 % of the leg
/// (the issue asks 1 %: 1.63 % on this seed, median 0.82 % and max 1.31 % over seeds 1-40),
/// and the bias at the gyro's temperature is known to a few hundredths of a deg/s from the
/// third fix on (two from the fourth), within three of the sigmas the estimate reports
/// (`Estimate::calibration_sigma`, the one ZeroPointValid tests).
#[test]
fn no_stop_bias_is_learnt_from_the_fixes() {
    let r = run("no-stop-bias", None);
    let before = percent_before_fixes_from(&r, 4);
    assert!(before.len() >= 6, "{before:?}");
    for (i, p) in before.iter().enumerate() {
        assert!(*p <= 2.0, "fix {}: {p:.2} % of the leg ({before:?})", i + 4);
    }
    let sc = scenarios::by_name("no-stop-bias").unwrap();
    let run = simulate(&sc, sc.default_seed);
    let cfg = Config::default();
    let after = estimates_and_times_after_each_fix(&run);
    // the true zero point at the drive's end, as a rate error of the nominal gyro
    let g = run.gyro_truth.last().unwrap();
    let true_bias = (g.zero_point_mv - cfg.gyro.zero_point_mv) / cfg.gyro.sensitivity_mv_per_dps;
    // 0.4 deg/s of offset and what the warm-up adds through the temperature coefficient
    assert!(true_bias > 0.4, "the scenario's bias {true_bias}");
    let (_, last) = after.last().unwrap();
    assert!(
        (last.yaw_bias_dps - true_bias).abs() <= 0.05,
        "bias learnt {:.3} deg/s, true {true_bias:.3}",
        last.yaw_bias_dps
    );
    // The sigma is that of the bias at the current temperature: the bias state and the
    // temperature coefficient are learnt together, with correlated errors, so the bias
    // state's own sigma (up to 0.05 deg/s on this drive) would overstate it fourfold.
    for (i, (t_us, e)) in after.iter().enumerate().skip(2) {
        let sigma = e.calibration_sigma[0];
        let error = (e.yaw_bias_dps - true_bias_at(&run, &cfg, *t_us)).abs();
        let bound = if i >= 3 { 0.02 } else { 0.05 };
        assert!(
            sigma <= bound && error <= 3.0 * sigma,
            "after fix {}: bias off by {error:.4} deg/s, sigma {sigma:.4}",
            i + 1,
        );
    }
}

/// Before the heading is aligned the radius is a bound from the distance since the fix, and
/// on no-stop-bias's first leg it passes the 409.5 m that DR_STATUS.ErrorRadius can carry:
/// the field saturates ("this or more") and DR_ACCURACY's circle goes on carrying the
/// radius, which still covers the error (520 m at the end of that leg).
#[test]
fn a_radius_beyond_the_error_radius_field_is_carried_by_dr_accuracy() {
    let r = run("no-stop-bias", None);
    let ev = &r.corrected;
    assert!(
        ev.saturated_radius_outputs > 50,
        "{}",
        ev.saturated_radius_outputs
    );
    let beyond: Vec<_> = ev.samples.iter().filter(|s| s.radius_saturated()).collect();
    assert!(
        beyond
            .iter()
            .all(|s| s.status.unwrap().error_radius_m >= 409.5)
    );
    assert_eq!(beyond.len(), ev.saturated_radius_outputs);
    for s in &beyond {
        let claim = s.claimed_radius_m.expect("a DR_STATUS");
        assert!(claim.is_finite() && claim > 409.5, "{claim}");
    }
    let far = beyond.iter().filter(|s| s.error_m > 409.5).count();
    assert!(far > 0, "the first leg's error passes the field's range");
    assert!(beyond.iter().all(|s| s.covered() == Some(true)));
}

/// A gyro 8 % less sensitive than nominal and pulses 3 % longer, no loop: the scales are
/// learnt from the chords, within 1 % of the truth from the fifth fix on (the issue's
/// number; today within 0.2 %), and from the fourth fix on the estimate arrives within 2 %
/// of the leg (the issue asks 1 %: 1.55 % on this seed, median 0.77 % and max 1.45 % over
/// seeds 1-40).
#[test]
fn scale_chords_learn_both_scales_from_the_chords() {
    let sc = scenarios::by_name("scale-chords").unwrap();
    let run = simulate(&sc, sc.default_seed);
    let cfg = Config::default();
    let true_scale = run.true_sensitivity_mv_per_dps / cfg.gyro.sensitivity_mv_per_dps - 1.0;
    let true_odo = run.true_distance_per_pulse_m / cfg.vehicle.distance_per_pulse_m - 1.0;
    assert!((true_scale + 0.08).abs() < 0.005 && (true_odo - 0.03).abs() < 0.005);
    let after = estimates_after_each_fix(&run);
    assert!(after.len() >= 8, "{} fixes", after.len());
    for (i, e) in after.iter().enumerate().skip(4) {
        assert!(
            (e.yaw_scale_error - true_scale).abs() <= 0.01
                && (e.odometer_scale_error - true_odo).abs() <= 0.01,
            "after fix {}: yaw scale {:+.4} (true {true_scale:+.4}), odometer {:+.4} (true {true_odo:+.4})",
            i + 1,
            e.yaw_scale_error,
            e.odometer_scale_error
        );
    }
    let r = run_scenario(&cfg, "scale-chords", None).unwrap().0;
    let before = percent_before_fixes_from(&r, 4);
    assert!(before.len() >= 6, "{before:?}");
    for (i, p) in before.iter().enumerate() {
        assert!(*p <= 2.0, "fix {}: {p:.2} % of the leg ({before:?})", i + 4);
    }
}

/// A gyro whose sensitivity is some percent off nominal (real yaw-rate sensors are, and
/// the prior's sigma is 5 %): on the 1.8 km loop the calibration from the first chord and
/// the first loop must carry the estimate 1.8 km with no fix, so a scale learnt wrongly
/// there shows. The first chord's length bends with the scale through every turn since
/// the pivot; it is applied iterated over that stretch, with the fix at the second unit.
/// (Applied once, linearised about the nominal scale, it left the scale 0.5 % off with a
/// sigma of 0.13 %: 34 % of the outputs inside the radius at 8 % below nominal, 65 % at
/// 6 % above.)
/// A receiver that reports its passages up to 2 s late (the contract's DetectionDelay goes
/// to 6.55 s) does too: the iterations re-read the cut-off on each re-run's track.
#[test]
fn a_gyro_scale_several_percent_off_nominal_keeps_the_radius_honest_on_the_loop() {
    let cfg = Config::default();
    for (factor, delay_s) in [(0.92, 0.02), (0.96, 0.02), (1.06, 0.02), (0.92, 2.0)] {
        let mut sc = scenarios::by_name("loop-1800").unwrap();
        sc.sensors.gyro.sensitivity_mv_per_dps = cfg.gyro.sensitivity_mv_per_dps * factor;
        sc.sensors.beacon.max_detection_delay_s = delay_s;
        assert_honest_on_seeds_1_to_4(
            &cfg,
            &sc,
            &format!("sensitivity x{factor}, delays to {delay_s} s"),
        );
    }
}

/// A gyro whose bias wanders three times as fast as the simulator's (2.46 times `[filter]
/// bias_random_walk_dps_per_sqrt_s`): the stops' bias observations show it, and the fixes'
/// innovations (`noise::BiasWalkMatch`), and the filter uses the walk they show from then
/// on. Seeds 1-8: 94.9 % of the long drive's outputs inside ErrorRadius, 98.9 % on
/// three-beacons (`cargo run --release --example off_prior -- 8 "bias random walk"`; 94.2 %
/// and 99.1 % at e5acc2e, before a stop that shows the walk took it up at once).
/// Before the simulated car backed up over its own track: with the walk as configured
/// 79.4 % and 87.5 %, learnt at the stops 91.8 % and 96.8 % (the same command at 75893f4),
/// and with the fixes too 93.9 % and 99.1 % (at 6bdad00).
/// Where the walk is as configured or slower (the default drives), it is left alone.
#[test]
fn a_bias_that_wanders_faster_than_configured_is_learnt_at_the_stops() {
    let cfg = Config::default();
    let configured = cfg.filter.bias_random_walk_dps_per_sqrt_s;
    let mut sc = scenarios::by_name("long-drive").unwrap();
    let default_walk = sc.sensors.gyro.random_walk_mv_per_sqrt_s;
    let (mut inside, mut outputs) = (0.0, 0.0);
    for seed in 1..=4 {
        sc.sensors.gyro.random_walk_mv_per_sqrt_s = 3.0 * default_walk;
        let run = simulate(&sc, seed);
        let truth = 3.0 * default_walk / run.true_sensitivity_mv_per_dps;
        let (result, log) = logged(|| replay_and_evaluate(&cfg, &run));
        let (ev, node) = result.expect("evaluates");
        let (shown, in_use) = node.bias_random_walk();
        let shown = shown.expect("the stops show the faster walk");
        // the service's journal says so, with the key to set
        assert!(
            log.contains("bias random walk: the filter uses")
                && log.contains("bias_random_walk_dps_per_sqrt_s = 0.00100"),
            "{log}"
        );
        eprintln!(
            "walk 3x, seed {seed}: shown {shown:.5} deg/s/sqrt(s) (true {truth:.5}), used {in_use:.5}; coverage {:.1} %",
            100.0 * ev.coverage
        );
        assert!(
            // within 30 % below and half above (the drive's 29 stops know the walk's
            // variance to some 26 %, the walk to 13 %, and a bias change the temperature
            // model misses looks like walk too);
            // used from the stretch after the stop that showed it (the last stop's is not
            // in use yet)
            (0.7..1.5).contains(&(shown / truth)) && (in_use / shown - 1.0).abs() < 0.1,
            "seed {seed}: shown {shown:.5} deg/s/sqrt(s), used {in_use:.5}, true {truth:.5}"
        );
        inside += ev.coverage * ev.outputs as f64;
        outputs += ev.outputs as f64;
        // the sensor as the simulator's default (slower than configured), and exactly as
        // configured: left alone
        for walk in [default_walk, configured * run.true_sensitivity_mv_per_dps] {
            sc.sensors.gyro.random_walk_mv_per_sqrt_s = walk;
            let run = simulate(&sc, seed);
            let (result, log) = logged(|| replay_and_evaluate(&cfg, &run));
            let (_, node) = result.expect("evaluates");
            assert_eq!(
                node.bias_random_walk(),
                (None, configured),
                "seed {seed}, walk {walk}"
            );
            assert!(!log.contains("bias random walk"), "{log}");
        }
    }
    assert!(
        inside / outputs >= 0.9,
        "the walk 3x: ErrorRadius covers {:.1} % over seeds 1-4",
        100.0 * inside / outputs
    );
}

/// Where the car never stops, the fixes alone show a bias that wanders faster than
/// configured: each accepted fix's innovation against the part of its covariance the walk
/// made (`noise::BiasWalkMatch::add_fix`, `Filter::walk_sensitivity`), once the bias is
/// known. No-stop-bias with five times the simulator's walk (4.1 times `[filter]
/// bias_random_walk_dps_per_sqrt_s`), seeds 1-8; the default sensor is left alone.
#[test]
fn a_bias_that_wanders_faster_than_configured_is_learnt_from_the_fixes_without_stops() {
    let cfg = Config::default();
    let configured = cfg.filter.bias_random_walk_dps_per_sqrt_s;
    let mut sc = scenarios::by_name("no-stop-bias").unwrap();
    let default_walk = sc.sensors.gyro.random_walk_mv_per_sqrt_s;
    let mut found = 0;
    for seed in 1..=8 {
        sc.sensors.gyro.random_walk_mv_per_sqrt_s = 5.0 * default_walk;
        let run = simulate(&sc, seed);
        assert!(run.stops.len() <= 1, "{} stops", run.stops.len());
        let truth = 5.0 * default_walk / run.true_sensitivity_mv_per_dps;
        // (the journal read on this thread, as the stops' test reads it on its own: a
        // callsite first met on a thread without a subscriber is not one another test's
        // capture can miss)
        let (result, log) = logged(|| replay_and_evaluate(&cfg, &run));
        let (_, node) = result.expect("evaluates");
        if let (Some(shown), in_use) = node.bias_random_walk() {
            found += 1;
            // taken up from the stretch after the fix that showed it (not yet, where that
            // was the last fix), and then the journal says so
            assert_eq!(
                in_use > configured,
                log.contains("bias random walk: the filter uses what the stops and fixes show"),
                "seed {seed}, in use {in_use}: {log}"
            );
            eprintln!("walk 5x, seed {seed}: shown {shown:.5} deg/s/sqrt(s) (true {truth:.5})");
            // six fixes, two directions each, know the walk's variance to some 40 % at best,
            // and the first of them after the bias is known still carry the learning's own
            // errors: the walk to a factor of two either way (0.50-1.39 times on the five
            // drives of seeds 1-8 that find it; the stops' estimate above has 29 stops)
            assert!(
                (0.4..2.5).contains(&(shown / truth)),
                "seed {seed}: shown {shown:.5}, true {truth:.5}"
            );
        }
        sc.sensors.gyro.random_walk_mv_per_sqrt_s = default_walk;
        let run = simulate(&sc, seed);
        let (result, log) = logged(|| replay_and_evaluate(&cfg, &run));
        let (_, node) = result.expect("evaluates");
        assert_eq!(node.bias_random_walk(), (None, configured), "seed {seed}");
        assert!(!log.contains("bias random walk"), "{log}");
    }
    // the evidence counts from the fix that makes the bias known (the fourth or so), so a
    // drive of ten fixes has six: where the walk found stands at three sigmas at the
    // drive's end on half of them
    assert!(found >= 3, "the walk was found on {found} of 8 drives");
}

/// `f`'s result, and the lines it logged at info level or above (as the service's journal
/// would have them).
fn logged<T>(f: impl FnOnce() -> T) -> (T, String) {
    let (logs, guard) = Logs::capture();
    let out = f();
    drop(guard);
    (out, logs.text())
}

/// Every drive of `sc` on seeds 1-4 has >= 90 % of its outputs inside ErrorRadius, and
/// >= 95 % of them all are.
fn assert_honest_on_seeds_1_to_4(cfg: &Config, sc: &scenarios::Scenario, what: &str) {
    let (mut inside, mut outputs) = (0.0, 0.0);
    for seed in 1..=4 {
        let run = simulate(sc, seed);
        let (ev, _) = replay_and_evaluate(cfg, &run).expect("evaluates");
        assert!(
            ev.coverage >= 0.9,
            "{} {what}, seed {seed}: ErrorRadius covers {:.1} %",
            sc.name,
            100.0 * ev.coverage
        );
        inside += ev.coverage * ev.outputs as f64;
        outputs += ev.outputs as f64;
    }
    assert!(
        inside / outputs >= 0.95,
        "{} {what}: ErrorRadius covers {:.1} % over seeds 1-4",
        sc.name,
        100.0 * inside / outputs
    );
}

/// A car's odometer frames come at 10 Hz as often as at 50 (the contract's): 1.4 m apart
/// at 50 km/h. A beacon's cut-off falls between two of them, and the car has gone on from
/// the last one at its speed. (Read at the last frame's pose, every fix was behind the car
/// by up to a frame's travel: 84 % of the outputs inside the radius on loop-1800 over seeds
/// 1-6, 24 % on seed 2; 85 % without stops.)
#[test]
fn an_odometer_read_at_10_hz_keeps_the_radius_honest() {
    let cfg = Config::default();
    for name in ["loop-1800", "no-stop-bias"] {
        let mut sc = scenarios::by_name(name).unwrap();
        sc.sensors.speed.period_ms = 100;
        assert_honest_on_seeds_1_to_4(&cfg, &sc, "with a 10 Hz odometer");
    }
}

/// The filter does not know which way is north: the same road, turned on the map, is the
/// same drive once the heading is aligned. Every heading the engine uses (the fixes' error
/// areas across and along the car, the chords' directions, the alignment, the odometer's
/// reading step along the road) turns with it. Before the second unit the estimate lies in
/// a frame that starts heading north, so its errors there depend on the angle (README:
/// the test course); from the first fix reached aligned (Mode >= 2 before it) the errors
/// before each fix agree within 0.05 m + 3 % as built and turned by 90, 200 and 305 deg,
/// and the coverage within a point. Today three-beacons' error at C is 3.82-3.86 m and
/// no-stop-bias's errors before fixes 3-10 agree within 0.04 m, its coverage 93.4-93.7 %;
/// with the fix's error area turned the wrong way (along and across swapped) it failed at
/// 86807b3: no-stop-bias turned 200 deg was 7.65 m against 7.36 m before fix 6, turned
/// 305 deg 3.08 m against 2.78 m before fix 9.
#[test]
fn a_drive_is_the_same_whichever_way_its_road_runs() {
    let cfg = Config::default();
    for name in ["three-beacons", "no-stop-bias"] {
        let sc = scenarios::by_name(name).unwrap();
        let drive = |angle_deg: f64| {
            let mut turned = sc.clone();
            turned.route = sc.route.turned(angle_deg);
            let (ev, _) =
                replay_and_evaluate(&cfg, &simulate(&turned, sc.default_seed)).expect("evaluates");
            let errors: Vec<(u8, f64)> = ev
                .fixes
                .iter()
                .filter(|f| f.mode >= 2)
                .map(|f| (f.mode, f.error_m))
                .collect();
            (errors, ev.coverage)
        };
        let built = drive(0.0);
        assert!(!built.0.is_empty(), "{name}: no fix reached aligned");
        for angle in [90.0, 200.0, 305.0] {
            let what = format!("{name} turned {angle} deg, aligned fix");
            assert_same_drive(&what, 1, &built, &drive(angle), 0.05);
        }
    }
}

/// A drive's (mode, error before each fix in m) and coverage.
type DriveFixes = (Vec<(u8, f64)>, f64);

/// Two drives that must be the same: fix by fix (numbered from `first`) the same mode and
/// errors within `tol_m` + 3 %, and coverage within a point; `what` names the fixes.
fn assert_same_drive(what: &str, first: usize, built: &DriveFixes, other: &DriveFixes, tol_m: f64) {
    let ((errors, coverage), (others, other_coverage)) = (built, other);
    println!(
        "{what}s: (mode, error m) {others:.2?}, coverage {:.1} % (as built: {errors:.2?}, {:.1} %)",
        100.0 * other_coverage,
        100.0 * coverage
    );
    assert_eq!(others.len(), errors.len(), "{what}s");
    for (k, ((mode_a, a), (mode_b, b))) in errors.iter().zip(others).enumerate() {
        assert_eq!(mode_a, mode_b, "{what} {}", k + first);
        assert!(
            (a - b).abs() <= tol_m + 0.03 * a.max(*b),
            "{what} {}: error before it {b:.2} m, {a:.2} m as built",
            k + first
        );
    }
    assert!(
        (coverage - other_coverage).abs() <= 0.01,
        "{what}s: coverage {:.1} %, {:.1} % as built",
        100.0 * other_coverage,
        100.0 * coverage
    );
}

/// Without stops the bias is learnt from the fixes alone, and what is learnt does not
/// depend on the bias's size: the first chords, linearised about the arc an unknown bias
/// turns, are linearised again at every later fix of the learning phase about the bias
/// that fix shows (`smoother::FixEvent`), so the dead reckoning's bend is taken out
/// wherever it came from. No-stop-bias with its gyro's offset at -15, 0 and +20 mV (-0.6,
/// 0 and +0.8 deg/s; +10, 0.4 deg/s, as built) on its own seed and seeds 1 and 2: from the
/// sixth fix on (once the prior's pull towards zero no longer counts: before the fifth it
/// is 0.15 m on seed 1) the errors before each fix agree within 0.1 m + 3 % of the one as
/// built, and the coverage within a point. Today they agree within 0.09 m. (With the first
/// chord linearised once, 0.8 deg/s moved the odometer scale by -0.8 %, 7-9 sigma, after
/// the third fix: before the sixth fix on the scenario's seed 9.41 m against 5.61 m as
/// built, and seed 2 covered 65.2 % against 99.8 %, at 86807b3; now 8.42-8.53 m at every
/// offset, as built included.) A bias beyond the prior's two sigmas (+30 mV, 1.2 deg/s
/// against `bias_sigma_dps = 0.5`) is what the README says to configure from the data
/// sheet.
#[test]
fn a_bias_is_learnt_without_stops_whatever_its_size() {
    let cfg = Config::default();
    let sc = scenarios::by_name("no-stop-bias").unwrap();
    let drive = |offset_mv: f64, seed: u64| {
        let mut s = sc.clone();
        s.sensors.gyro.zero_offset_mv = offset_mv;
        let (ev, _) = replay_and_evaluate(&cfg, &simulate(&s, seed)).expect("evaluates");
        // (`fixes` lists the error before every fix but the first)
        let errors: Vec<(u8, f64)> = ev
            .fixes
            .iter()
            .skip(4)
            .map(|f| (f.mode, f.error_m))
            .collect();
        (errors, ev.coverage)
    };
    for seed in [sc.default_seed, 1, 2] {
        let built = drive(sc.sensors.gyro.zero_offset_mv, seed);
        assert!(built.0.len() >= 4, "seed {seed}: {:?}", built.0);
        for offset_mv in [-15.0, 0.0, 20.0] {
            let what = format!("seed {seed}, offset {offset_mv:+} mV, fix");
            assert_same_drive(&what, 6, &built, &drive(offset_mv, seed), 0.1);
        }
    }
}

/// A prior wide enough to take the first chord's shortening for the bend of a bias (`[filter]
/// bias_sigma_dps = 1.25` where the pulses are 3 % short and the car never stops) can send
/// the smoother's iterations far from any gyro: they ended on a bias of 758 deg/s and a
/// scale past its bound at the third fix, and every fix after it was rejected. Iterations
/// that end on a calibration no yaw-rate sensor has give way to the filter's first-order
/// update (`Engine::plausible`), so the estimate never holds one. (The drive is still poor,
/// 51-59 % inside the radius: the README says what such a prior costs.)
#[test]
fn the_smoother_never_lands_on_a_calibration_no_gyro_has() {
    let mut cfg = Config::default();
    cfg.filter.bias_sigma_dps = 1.25;
    let mut sc = scenarios::by_name("no-stop-bias").unwrap();
    sc.sensors.speed.scale_error = -0.03;
    for seed in 1..=2 {
        let run = simulate(&sc, seed);
        let mut node = Node::new(&cfg);
        let mut out = Vec::new();
        let mut worst: (f64, f64) = (0.0, 0.0);
        for f in &run.frames {
            out.clear();
            node.handle_frame(f.t_us, Port::Beacon, &f.frame, &mut out);
            let e = node.estimate();
            worst.0 = worst.0.max(e.yaw_bias_dps.abs());
            worst.1 = worst.1.max(e.yaw_scale_error.abs());
        }
        assert!(
            worst.0 < 5.0 && worst.1 <= cfg.gyro.max_sensitivity_correction + 1e-9,
            "seed {seed}: bias up to {:.1} deg/s, scale up to {:.3}",
            worst.0,
            worst.1
        );
    }
}
