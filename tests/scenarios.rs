//! The paper's experiments as specifications: simulate, replay through the node, evaluate.
//! The numbers asserted are the paper's results (our floor) and the honesty
//! targets for the ErrorRadius.

use beacon_dr::analysis::demo::{ScenarioResult, run_scenario};
use beacon_dr::analysis::evaluate::ModeStats;
use beacon_dr::analysis::sweep::{Drive, Sweep};
use beacon_dr::config::Config;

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
    for (i, e) in laps.iter().enumerate().skip(1) {
        assert!(*e <= 2.6, "lap {} closes with {e:.2} m", i + 1);
    }
    assert_honest_radius(&r, MAX_RATIO);
}

#[test]
fn loop_1800_ends_within_4_5_m_and_the_uncorrected_baseline_is_ten_times_worse() {
    let r = run("loop-1800", None);
    let end = r.claim.corrected_m;
    assert!(end <= 4.5, "error at the end of the 1.8 km loop {end:.2} m");
    assert!(
        r.claim.uncorrected_m >= 10.0 * end,
        "uncorrected {:.1} m vs corrected {end:.2} m",
        r.claim.uncorrected_m
    );
    assert_honest_radius(&r, MAX_RATIO);
}

#[test]
fn three_beacons_error_at_c_is_within_the_papers_21_m() {
    let r = run("three-beacons", None);
    let at_c = r.claim.corrected_m;
    assert!(at_c <= 21.0, "error at C {at_c:.2} m after 1,797 m");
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
/// RMS, mean over seeds 1-40; with it 0.48 deg (`beacon-dr demo --seeds 40`, hdg3).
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
/// stretches. Pooled over seeds the true error is inside it in at least 95 % of outputs
/// (`beacon-dr demo --seeds N` prints the same summary).
#[test]
fn error_radius_covers_95_percent_of_the_outputs_pooled_over_seeds() {
    for name in ["loop-1800", "three-beacons"] {
        let drives: Vec<Drive> = (1..=8)
            .map(|seed| Drive::of(&run(name, Some(seed))))
            .collect();
        let sweep = Sweep::of(name, &drives);
        assert_eq!(sweep.drives, 8);
        assert_eq!(sweep.within_paper, 8, "{name}: {sweep:?}");
        assert!(
            sweep.pooled_coverage >= 0.95,
            "{name}: pooled coverage {:.1} % over seeds 1-8 ({sweep:?})",
            100.0 * sweep.pooled_coverage
        );
    }
}
