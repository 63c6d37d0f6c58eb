//! `evaluate` on synthetic drives whose errors are known exactly.

mod analysis_common;

use analysis_common::*;
use beacon_dr::analysis::evaluate::{OutputLog, evaluate};
use beacon_dr::candump::Writer;
use beacon_dr::frames::{Encoder, Message};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn an_estimate_offset_by_3_m_east_has_an_error_of_3_m_everywhere() {
    let truth = straight_truth(60.0);
    let outs = periodic(
        1.0,
        59.0,
        |t| (SPEED * t + 3.0, 0.0),
        |t| SPEED * t,
        |_| 5.0,
    );
    let eval = evaluate(&truth, &log_of(&messages(&outs))).unwrap();
    assert_eq!(eval.outputs, outs.len());
    assert!(close(eval.rms_m, 3.0, 1e-3), "rms {}", eval.rms_m);
    assert!(close(eval.max_m, 3.0, 1e-3), "max {}", eval.max_m);
    assert!(
        close(eval.final_error_m, 3.0, 1e-3),
        "final {}",
        eval.final_error_m
    );
    assert!(close(eval.median_error_m, 3.0, 1e-3));
    assert_eq!(eval.coverage, 1.0, "radius 5 m covers a 3 m error");
    assert!(close(eval.radius_ratio, 5.0 / 3.0, 1e-3));
    assert!(close(eval.heading_rms_deg, 0.0, 1e-9));
    assert!(close(eval.distance_m, 580.0, 1e-6));
}

#[test]
fn an_offset_north_is_measured_in_the_truths_plane_not_in_degrees() {
    // 2 m north and 2 m east: 2.828 m, far from the origin too (tangent plane, not a flat
    // lat/lon grid).
    let truth = straight_truth(100.0);
    let outs = periodic(
        1.0,
        99.0,
        |t| (SPEED * t + 2.0, 2.0),
        |t| SPEED * t,
        |_| 5.0,
    );
    let eval = evaluate(&truth, &log_of(&messages(&outs))).unwrap();
    assert!(close(eval.rms_m, 8f64.sqrt(), 1e-3), "{}", eval.rms_m);
    assert!(close(eval.max_m, 8f64.sqrt(), 1e-3));
}

#[test]
fn the_error_before_each_fix_and_its_percentage_of_the_distance() {
    let (truth, msgs) = three_fix_drive();
    let log = log_of(&msgs);
    assert_eq!(
        log.fix_times_us,
        vec![T0 + 10_050_000, T0 + 40_050_000, T0 + 70_050_000],
        "three bursts with DR_DIAG distance 0"
    );
    let eval = evaluate(&truth, &log).unwrap();
    // The first fix has no estimate before it (Mode 0 before), so two errors are reported.
    assert_eq!(eval.fixes.len(), 2);
    for (f, t_fix) in eval.fixes.iter().zip([40_050_000, 70_050_000]) {
        assert_eq!(f.t_us, T0 + t_fix);
        assert_eq!(
            f.output_t_us,
            T0 + t_fix - 50_000,
            "the last output before the burst"
        );
        assert!(close(f.error_m, 2.995, 1e-3), "{}", f.error_m);
        assert!(close(f.distance_since_prev_fix_m, 300.0, 1e-6));
        assert!(
            close(f.percent, 100.0 * 2.995 / 300.0, 1e-3),
            "{}",
            f.percent
        );
        assert_eq!(f.mode, 2);
    }
    assert!(close(eval.max_m, 2.995, 1e-3));
    // Last output at 99.0 s, 289.5 m after the fix at 70.05 s.
    assert!(
        close(eval.final_error_m, 2.895, 1e-3),
        "{}",
        eval.final_error_m
    );
    assert_eq!(eval.coverage, 1.0);
}

#[test]
fn standing_still_after_a_fix_is_one_fix_not_many() {
    // Fix at 10.05 s, then the car stands: DR_DIAG keeps reporting ~0 m every second.
    let fix_at = 10.05;
    let mut outs = periodic(10.1, 29.0, |_| (SPEED * fix_at, 0.0), |_| 0.02, |_| 1.0);
    outs.insert(
        0,
        (
            Out {
                t_us: T0 + 10_050_000,
                east_m: SPEED * fix_at,
                north_m: 0.0,
                heading_deg: 90.0,
                radius_m: 0.5,
                mode: 1,
                distance_since_fix_m: 0.0,
            },
            true,
        ),
    );
    let log = log_of(&messages(&outs));
    assert_eq!(log.fix_times_us, vec![T0 + 10_050_000]);
}

#[test]
fn a_passage_reported_late_is_a_fix_too() {
    // A receiver that reports a passage late (its DetectionDelay): at the burst DR_DIAG
    // already counts what the car drove since the cut-off, 5 m here (half a second at
    // 10 m/s), not about zero.
    let (_, mut msgs) = three_fix_drive();
    let bursts = [T0 + 10_050_000, T0 + 40_050_000, T0 + 70_050_000];
    for (t, m) in msgs.iter_mut() {
        if let Message::DrDiag(d) = m
            && bursts.contains(t)
        {
            d.distance_since_fix_m = 5.0;
        }
    }
    let log = log_of(&msgs);
    assert_eq!(log.fix_times_us, bursts.to_vec());
}

#[test]
fn coverage_counts_the_outputs_inside_their_error_radius() {
    let truth = straight_truth(40.0);
    // Error 3 m everywhere; radius 3.5 m for t < 20 s, 2.5 m after: half covered.
    let outs = periodic(
        0.1,
        40.0,
        |t| (SPEED * t, 3.0),
        |t| SPEED * t,
        |t| if t < 20.0 { 3.5 } else { 2.5 },
    );
    let eval = evaluate(&truth, &log_of(&messages(&outs))).unwrap();
    assert_eq!(eval.outputs, 400);
    assert!(
        close(eval.coverage, 199.0 / 400.0, 1e-12),
        "{}",
        eval.coverage
    );
    // Median radius of 199 x 3.5 and 201 x 2.5 is 2.5.
    assert!(close(eval.median_radius_m, 2.5, 1e-12));
    assert!(close(eval.radius_ratio, 2.5 / 3.0, 1e-3));
    assert_eq!(eval.per_mode.len(), 1);
    assert_eq!(eval.per_mode[0].mode, 2);
    assert_eq!(eval.per_mode[0].outputs, 400);
}

#[test]
fn heading_error_is_wrapped_to_plus_minus_180() {
    // Truth heading 90; estimate 92 and 88 alternately: rms 2 deg; and one at 89.5 +- 360.
    let truth = straight_truth(20.0);
    let mut outs = periodic(1.0, 10.9, |t| (SPEED * t, 0.0), |t| SPEED * t, |_| 1.0);
    for (i, (o, _)) in outs.iter_mut().enumerate() {
        o.heading_deg = if i % 2 == 0 { 92.0 } else { 88.0 - 360.0 };
    }
    let eval = evaluate(&truth, &log_of(&messages(&outs))).unwrap();
    assert!(
        close(eval.heading_rms_deg, 2.0, 1e-9),
        "{}",
        eval.heading_rms_deg
    );
    assert!(close(eval.heading_max_deg, 2.0, 1e-9));

    // North-going truth across 0/360: heading 359 estimated as 1 is a 2 degree error.
    let mut t2 = straight_truth(20.0);
    for r in &mut t2 {
        r.heading_deg = 359.0;
    }
    for (o, _) in &mut outs {
        o.heading_deg = 1.0;
    }
    let eval = evaluate(&t2, &log_of(&messages(&outs))).unwrap();
    assert!(
        close(eval.heading_rms_deg, 2.0, 1e-9),
        "{}",
        eval.heading_rms_deg
    );
}

#[test]
fn outputs_outside_the_truth_are_counted_not_scored() {
    let truth = straight_truth(10.0);
    let outs = periodic(5.0, 15.0, |t| (SPEED * t, 1.0), |t| SPEED * t, |_| 2.0);
    let eval = evaluate(&truth, &log_of(&messages(&outs))).unwrap();
    assert_eq!(eval.outputs, 51);
    assert_eq!(eval.outputs_outside_truth, 50);
    assert!(close(eval.rms_m, 1.0, 1e-3));

    let none = periodic(20.0, 25.0, |t| (SPEED * t, 1.0), |t| SPEED * t, |_| 2.0);
    assert!(evaluate(&truth, &log_of(&messages(&none))).is_err());
}

fn encode_all(msgs: &[(i64, Message)]) -> Vec<(i64, beacon_dr::frames::RawFrame)> {
    let mut enc = Encoder::new();
    msgs.iter().map(|(t, m)| (*t, enc.encode(m))).collect()
}

#[test]
fn frames_on_the_wire_give_the_same_evaluation_and_bad_frames_are_counted() {
    let (truth, msgs) = three_fix_drive();
    let mut frames = encode_all(&msgs);
    let direct = evaluate(&truth, &log_of(&msgs)).unwrap();

    // A corrupted DR_STATUS (CRC) in the middle: skipped and counted. (DR_POSITION has no
    // CRC: all 64 bits are latitude and longitude.)
    let k = (100..frames.len())
        .find(|&i| frames[i].1.id == beacon_dr::frames::ID_DR_STATUS)
        .unwrap();
    let mut bad = frames[k].1;
    bad.data[0] ^= 0xFF;
    frames.insert(k + 1, (frames[k].0, bad));
    let log = OutputLog::from_frames(frames.iter());
    assert_eq!(log.decode_errors, 1);
    assert_eq!(log.fix_times_us, direct.fix_times_us);
    let wire = evaluate(&truth, &log).unwrap();
    // Quantisation: 1e-7 deg (~1 cm), ErrorRadius 0.1 m, distance per the DBC.
    assert_eq!(wire.outputs, direct.outputs);
    assert!(
        close(wire.rms_m, direct.rms_m, 0.02),
        "{} vs {}",
        wire.rms_m,
        direct.rms_m
    );
    assert_eq!(wire.fixes.len(), 2);
    for (a, b) in wire.fixes.iter().zip(&direct.fixes) {
        assert!(close(a.error_m, b.error_m, 0.02));
    }
}

#[test]
fn the_command_reads_a_candump_log_and_prints_json() {
    let (truth, msgs) = three_fix_drive();
    let dir = tempfile::tempdir().unwrap();
    let truth_path = dir.path().join("truth.csv");
    beacon_dr::sim::truth::write_truth_csv(&truth_path, &truth).unwrap();
    let log_path = dir.path().join("out.log");
    {
        let file = std::fs::File::create(&log_path).unwrap();
        let mut w = Writer::new(file, "can0");
        for (t, f) in encode_all(&msgs) {
            w.write(t, &f).unwrap();
        }
        w.flush().unwrap();
    }
    // A line of garbage is counted, not fatal.
    let mut text = std::fs::read_to_string(&log_path).unwrap();
    text.insert_str(0, "this is not candump\n");
    std::fs::write(&log_path, text).unwrap();

    let out = std::process::Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .args(["evaluate", "--truth"])
        .arg(&truth_path)
        .arg(&log_path)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["parse_errors"], 1);
    assert_eq!(v["fixes"].as_array().unwrap().len(), 2);
    let e = v["fixes"][0]["error_m"].as_f64().unwrap();
    assert!(close(e, 2.995, 0.02), "{e}");
    let p = v["fixes"][1]["percent"].as_f64().unwrap();
    assert!(close(p, 0.998, 0.01), "{p}");
    assert_eq!(v["coverage"], 1.0);

    // And the table.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_beacon-dr"))
        .args(["evaluate", "--truth"])
        .arg(&truth_path)
        .arg(&log_path)
        .output()
        .unwrap();
    assert!(out.status.success());
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(table.contains("error before each fix"), "{table}");
    assert!(table.contains("coverage 100.0 %"), "{table}");
}

#[test]
fn dr_accuracy_gives_each_aligned_output_its_covariance_and_the_consistent_ratio() {
    use beacon_dr::engine::radius::radius95;
    use beacon_dr::frames::DrAccuracy;
    // sigma east 3 m, north 0.5 m, correlation 0.3: a thin ellipse, whose consistent ratio
    // is near the thin limit 1.96 / 0.674 = 2.91 when the radius is its own 95 % radius
    let (se, sn, r) = (3.0, 0.5, 0.3);
    let cov = [se * se, r * se * sn, sn * sn];
    let radius = radius95(cov[0], cov[1], cov[2]);
    let truth = straight_truth(60.0);
    let outs = periodic(
        1.0,
        59.0,
        |t| (SPEED * t + 1.0, 0.0),
        |t| SPEED * t,
        |_| radius,
    );
    let mut msgs = messages(&outs);
    for (o, _) in &outs {
        msgs.push((
            o.t_us,
            Message::DrAccuracy(DrAccuracy {
                sigma_east_m: se,
                sigma_north_m: sn,
                correlation: r,
                heading_sigma_deg: 0.5,
            }),
        ));
    }
    msgs.sort_by_key(|m| m.0);
    let eval = evaluate(&truth, &log_of(&msgs)).unwrap();
    for s in &eval.samples {
        let c = s
            .covariance_m2
            .expect("a Mode 2 output with DR_ACCURACY has a covariance");
        assert!(
            close(c[0], 9.0, 1e-6) && close(c[1], 0.45, 1e-6) && close(c[2], 0.25, 1e-6),
            "{c:?}"
        );
        // a 1 m error east: NEES 1 / (9 (1 - r^2))
        assert!(close(s.nees.unwrap(), 1.0 / (9.0 * (1.0 - r * r)), 1e-6));
    }
    let aligned = eval.aligned.unwrap();
    assert!(
        close(aligned.consistent_ratio, 2.88, 0.12),
        "{}",
        aligned.consistent_ratio
    );
    // the outputs without DR_ACCURACY have none, and no consistent ratio
    let plain = evaluate(&truth, &log_of(&messages(&outs))).unwrap();
    assert!(plain.samples.iter().all(|s| s.covariance_m2.is_none()));
    assert!(plain.aligned.unwrap().consistent_ratio.is_nan());
}
