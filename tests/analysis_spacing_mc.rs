//! The spacing model against the simulator and the engine (Monte Carlo, in process).
//!
//! One Monte Carlo (20 seeds x 9 spacings, with and without fix errors) feeds three checks,
//! one per claim of the model in `analysis::spacing`.

use beacon_dr::analysis::spacing_mc::{McConfig, McResult, monte_carlo};
use std::sync::OnceLock;

fn mc() -> &'static McResult {
    static MC: OnceLock<McResult> = OnceLock::new();
    MC.get_or_init(|| {
        monte_carlo(&McConfig {
            runs: 20,
            ..McConfig::default()
        })
    })
}

#[test]
fn every_run_gives_two_fixes_and_a_number() {
    let r = mc();
    println!("{}", r.table());
    for p in &r.points {
        assert_eq!(p.failed, 0, "spacing {}", p.spacing_m);
        assert_eq!(p.runs, 20);
    }
}

#[test]
fn the_fix_error_difference_carries_over_undamped_v_a() {
    // Same seed with and without fix errors: the same gyro noise and bias, so the difference
    // of the lateral error change after #2 is what the two fixes did: by the model, the
    // difference of their lateral errors (the chord tilt 2w/L carried over D = L).
    let r = mc();
    let mut checked = 0;
    let mut within = 0;
    for full in r.runs.iter().filter(|x| x.with_fix_errors) {
        let dr = r
            .runs
            .iter()
            .find(|x| !x.with_fix_errors && x.seed == full.seed && x.spacing_m == full.spacing_m)
            .unwrap();
        let fix_part = full.heading_component_m - dr.heading_component_m;
        let model = full.lateral_2_m - full.lateral_1_m;
        checked += 1;
        if (fix_part - model).abs() <= 0.15 {
            within += 1;
        }
    }
    assert!(checked >= 150);
    assert!(
        within as f64 >= 0.9 * checked as f64,
        "{within} of {checked} runs within 0.15 m of the fix difference"
    );
}

#[test]
fn the_residual_heading_and_the_new_drift_weigh_the_same_v_b_v_c() {
    // Constant drift: the alignment leaves e(L)/L of heading error, which makes e(L) over the
    // next L metres, as much as the new drift v_c = e(L). From 600 m on, where the drift
    // dominates: below, the gyro's white noise (an angle random walk, not a drift) and the
    // 0.01 deg resolution of DR_STATUS.Heading (0.08 m over 450 m) weigh in.
    for p in mc().points.iter().filter(|p| p.spacing_m >= 600.0) {
        let ratio = p.dr_v_b_m / p.dr_v_c_m;
        assert!(
            (0.7..=1.4).contains(&ratio),
            "L {}: v_b {} v_c {}",
            p.spacing_m,
            p.dr_v_b_m,
            p.dr_v_c_m
        );
    }
    // And the DR error grows as the model's physics says (exponent 2 for a constant drift,
    // a little less with the gyro's white noise).
    let p = mc().measured_growth_exponent;
    assert!((1.5..=2.3).contains(&p), "growth exponent {p}");
}

#[test]
fn the_monte_carlo_and_analytic_optima_agree_within_25_percent() {
    // Tolerance: the curve is flat at the bottom (25 % away from the optimum it is only
    // 2.5 % higher), so a 95th-percentile curve from 20 seeds locates the optimum to about
    // that. The analytic side uses the simulated car's own inputs at the same percentile.
    let r = mc();
    assert!(
        r.relative_difference.abs() <= 0.25,
        "Monte Carlo {:.0} m, analytic {:.0} m",
        r.mc_optimal_spacing_m,
        r.analytic_optimal_spacing_m
    );
    // The simulated car's DR error is the paper's order (2.6 m per 1,500 m).
    assert!((1.5..=4.0).contains(&r.measured_dr_error_m_at_1500));
}

#[test]
fn the_spacing_plot_shows_the_monte_carlo_beside_the_model() {
    use beacon_dr::analysis::plot::spacing_plot_with_mc;
    use beacon_dr::analysis::spacing::{SpacingInputs, plan};
    let p = plan(&SpacingInputs::default(), 100.0, 3000.0, 50.0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("spacing.svg");
    spacing_plot_with_mc(&path, &p, Some(mc())).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.trim_start().starts_with("<svg") || text.starts_with("<?xml"));
    assert!(text.contains("simulator + engine, p95 of 20 runs"));
    // One triangle marker per spacing plus the legend's.
    assert!(text.matches("<polygon").count() > mc().points.len());
}
