//! The beacon spacing planner (paper sec. 4.4, Fig. 22).

use beacon_dr::analysis::spacing::{ModelVariant, SpacingInputs, plan};

fn plan_json(extra: &[&str]) -> serde_json::Value {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .arg("plan-spacing")
        .arg("--json")
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn with_the_papers_inputs_the_optimum_lies_between_800_and_1000_m() {
    let v = plan_json(&[]);
    let opt = v["optimal_spacing_m"].as_f64().unwrap();
    assert!((800.0..=1000.0).contains(&opt), "optimum {opt} m");
    assert_eq!(v["interior"], true);
    // The default sweep 100..3000 every 50 m, with the curve's terms.
    let curve = v["curve"].as_array().unwrap();
    assert_eq!(curve.len(), 59);
    assert_eq!(curve[0]["spacing_m"], 100.0);
    assert_eq!(curve[58]["spacing_m"], 3000.0);
    let grid = v["optimal_grid_spacing_m"].as_f64().unwrap();
    assert!((grid - opt).abs() <= 50.0);
    // The optimum is the curve's minimum.
    let best = v["optimal"]["direction_error_deg"].as_f64().unwrap();
    for p in curve {
        assert!(p["direction_error_deg"].as_f64().unwrap() >= best - 1e-12);
    }
}

#[test]
fn the_curve_falls_then_rises_around_the_optimum() {
    let p = plan(&SpacingInputs::default(), 100.0, 3000.0, 50.0).unwrap();
    let y: Vec<f64> = p.curve.iter().map(|c| c.direction_error_deg).collect();
    for (c, w) in p.curve.iter().zip(y.windows(2)) {
        if c.spacing_m + 50.0 <= p.optimal_spacing_m {
            assert!(w[1] < w[0], "falls before the optimum at {}", c.spacing_m);
        } else if c.spacing_m >= p.optimal_spacing_m {
            assert!(w[1] > w[0], "rises after the optimum at {}", c.spacing_m);
        }
    }
    // At the optimum the two error sources weigh the same (d/dL of a/L + bL is 0 at a/L = bL).
    let o = &p.optimal;
    let dr = o.heading_dr_part_deg.to_radians() + o.v_c_m / o.drive_on_m;
    let fix = o.heading_fix_part_deg.to_radians();
    assert!((dr - fix).abs() / fix < 0.01, "fix {fix} dr {dr}");
}

#[test]
fn the_optimum_follows_the_square_root_law_of_the_inputs() {
    // L* = D0 sqrt(w / E0): four times the DR error halves the spacing.
    let base = plan(&SpacingInputs::default(), 100.0, 3000.0, 10.0).unwrap();
    let worse = SpacingInputs {
        dr_error_m: 4.0 * 2.6,
        ..Default::default()
    };
    let p = plan(&worse, 100.0, 3000.0, 10.0).unwrap();
    assert!(
        (p.optimal_spacing_m - base.optimal_spacing_m / 2.0).abs() < 3.0,
        "{} vs {}",
        p.optimal_spacing_m,
        base.optimal_spacing_m
    );
    // Options reach the model through the command line too.
    let v = plan_json(&[
        "--dr-error-m",
        "10.4",
        "--from",
        "100",
        "--to",
        "2000",
        "--step",
        "10",
    ]);
    let opt = v["optimal_spacing_m"].as_f64().unwrap();
    assert!((opt - p.optimal_spacing_m).abs() < 1.0, "{opt}");
    assert_eq!(v["curve"].as_array().unwrap().len(), 191);
}

#[test]
fn a_linear_dr_error_growth_has_no_optimum_inside_the_range() {
    let v = plan_json(&["--growth-exponent", "1"]);
    assert_eq!(v["interior"], false);
    assert!(v["optimal_spacing_m"].as_f64().unwrap() > 2990.0);
}

#[test]
fn the_variants_bracket_the_papers_900_m() {
    let p = plan(&SpacingInputs::default(), 100.0, 3000.0, 50.0).unwrap();
    let opt = |v: ModelVariant| {
        p.variants
            .iter()
            .find(|x| x.variant == v)
            .unwrap()
            .optimal_spacing_m
    };
    let worst = opt(ModelVariant::WorstCase);
    assert_eq!(worst, p.optimal_spacing_m);
    assert!(worst < 900.0 && opt(ModelVariant::WithFixOffset) > 900.0);
    assert!(opt(ModelVariant::HeadingAtSecondBeacon) > opt(ModelVariant::WithFixOffset));
    assert!(opt(ModelVariant::Rms) < worst);
    // Within 1 % of the optimum's error the spacing may vary widely: the bottom is flat.
    // psi(L) / psi* = (x + 1/x) / 2 with x = L / L*: 1 % above at x = 0.868 and 1.152.
    let (lo, hi) = p.within_1_percent_m;
    assert!((lo / worst - 0.868).abs() < 0.005, "{lo}");
    assert!((hi / worst - 1.152).abs() < 0.005, "{hi}");
    assert!(
        hi > 900.0,
        "the paper's 900 m is on the flat bottom of this curve"
    );
}

#[test]
fn impossible_inputs_are_rejected_not_plotted() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .args(["plan-spacing", "--from", "500", "--to", "100"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("invalid range"));
}
