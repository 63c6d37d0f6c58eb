//! `beacon-dr demo --seeds N`: the scenarios over seeds 1..=N, summarised per scenario.

use std::process::Command;

#[test]
fn demo_over_seeds_summarises_each_scenario_from_its_drives() {
    let out = Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .args(["demo", "--scenario", "loop-1800", "--seeds", "3", "--json"])
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let s = &v.as_array().expect("one summary per scenario")[0];
    assert_eq!(s["scenario"], "loop-1800");
    assert_eq!(s["drives"], 3);
    assert_eq!(s["paper_m"], 4.5);
    for key in ["within_paper", "drives_covered", "drives_ratio_ok"] {
        let n = s[key].as_u64().expect(key);
        assert!(n <= 3, "{key} = {n}");
    }
    let pooled = s["pooled_coverage"].as_f64().expect("pooled coverage");
    assert!((0.0..=1.0).contains(&pooled), "{pooled}");
    let (median, max) = (
        s["claim_median_m"].as_f64().unwrap(),
        s["claim_max_m"].as_f64().unwrap(),
    );
    assert!(median > 0.0 && median <= max, "median {median}, max {max}");
}

#[test]
fn seeds_and_seed_or_out_do_not_mix() {
    for extra in [["--seed", "4"], ["--out", "/tmp/never-written"]] {
        let out = Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
            .args(["demo", "--seeds", "2"])
            .args(extra)
            .output()
            .expect("runs");
        assert!(
            !out.status.success(),
            "--seeds with {extra:?} must be refused"
        );
    }
}
