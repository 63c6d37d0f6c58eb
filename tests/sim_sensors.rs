//! The simulator's sensor frames obey the physics they model: pulses per metre, a full
//! circle of gyro output, the counter wrap, reversing, and reproducibility by seed.

use beacon_dr::frames::{Message, decode_frame};
use beacon_dr::sim::route::{Pose, RouteBuilder};
use beacon_dr::sim::sensors::SensorConfig;
use beacon_dr::sim::{Scenario, SimRun, faults::Faults, scenarios, simulate};

/// A scenario of our own route, with the default sensors changed by `tweak`.
fn custom(route: RouteBuilder, tweak: impl FnOnce(&mut SensorConfig)) -> Scenario {
    let mut sensors = SensorConfig::default();
    tweak(&mut sensors);
    Scenario {
        name: "custom",
        description: "test",
        default_seed: 1,
        origin: scenarios::ORIGIN,
        route: route.build().expect("route builds"),
        sensors,
        faults: Faults::default(),
    }
}

fn decoded(run: &SimRun) -> Vec<(i64, Message)> {
    run.frames
        .iter()
        .filter_map(|f| decode_frame(&f.frame).ok().map(|m| (f.t_us, m)))
        .collect()
}

/// Sum of pulse-count deltas (mod 2^16) over the whole log, and the reverse flags seen.
fn pulse_total(run: &SimRun) -> (u64, Vec<bool>) {
    let mut prev: Option<u16> = None;
    let mut total = 0u64;
    let mut rev = Vec::new();
    for (_, m) in decoded(run) {
        if let Message::VehicleSpeedPulse(p) = m {
            if let Some(q) = prev {
                total += u64::from(p.pulse_count.wrapping_sub(q));
            }
            prev = Some(p.pulse_count);
            rev.push(p.reverse);
        }
    }
    (total, rev)
}

#[test]
fn a_constant_speed_straight_of_700_m_gives_1780_pulses() {
    let route = RouteBuilder::new(Pose::new(0.0, 0.0, 45.0))
        .speed_kmh(36.0)
        .stop(2.0)
        .straight(700.0)
        .stop(2.0);
    let sc = custom(route, |s| {
        s.speed.scale_error = 0.0;
        s.wander.amplitudes_m.clear();
    });
    let run = simulate(&sc, 7);
    let (n, rev) = pulse_total(&run);
    assert!(
        (1779..=1781).contains(&n),
        "{n} pulses over 700 m (178 per 70 m)"
    );
    assert!(rev.iter().all(|r| !r));
    // frames every 20 ms for the whole drive
    let expected = (run.duration_s / 0.020) as usize;
    assert!(
        rev.len().abs_diff(expected) <= 2,
        "{} speed frames, expected ~{expected}",
        rev.len()
    );
}

#[test]
fn the_scale_error_makes_pulses_longer() {
    let route = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
        .speed_kmh(50.0)
        .straight(2000.0)
        .stop(1.0);
    let sc = custom(route, |s| {
        s.speed.scale_error = 0.01;
        s.wander.amplitudes_m.clear();
    });
    let (n, _) = pulse_total(&simulate(&sc, 1));
    let expected = 2000.0 / (70.0 / 178.0 * 1.01);
    assert!((n as f64 - expected).abs() <= 1.0, "{n} vs {expected}");
}

/// Integrates the gyro frames with the true sensitivity and the true zero point.
fn integrated_turn_deg(run: &SimRun) -> f64 {
    let zero_at = |t_us: i64| {
        let g = &run.gyro_truth;
        let i = g.partition_point(|r| r.t_us <= t_us).clamp(1, g.len() - 1);
        let (a, b) = (g[i - 1], g[i]);
        let f = (t_us - a.t_us) as f64 / (b.t_us - a.t_us) as f64;
        a.zero_point_mv + f * (b.zero_point_mv - a.zero_point_mv)
    };
    decoded(run)
        .into_iter()
        .filter_map(|(t, m)| match m {
            Message::GyroYaw(g) => {
                Some((g.rate_voltage_mv - zero_at(t)) / run.true_sensitivity_mv_per_dps * 0.010)
            }
            _ => None,
        })
        .sum()
}

#[test]
fn a_full_left_circle_integrates_to_360_degrees() {
    let route = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
        .speed_kmh(20.0)
        .stop(3.0)
        .arc(25.0, 360.0)
        .stop(3.0);
    let sc = custom(route, |s| s.wander.amplitudes_m.clear());
    let run = simulate(&sc, 11);
    let turn = integrated_turn_deg(&run);
    assert!((turn - 360.0).abs() < 0.1, "integrated {turn} deg");
    // and a right circle integrates to -360
    let route = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
        .speed_kmh(20.0)
        .stop(3.0)
        .arc(25.0, -360.0)
        .stop(3.0);
    let run = simulate(&custom(route, |s| s.wander.amplitudes_m.clear()), 12);
    let turn = integrated_turn_deg(&run);
    assert!((turn + 360.0).abs() < 0.1, "integrated {turn} deg");
}

#[test]
fn with_lane_wander_the_gyro_still_sees_exactly_the_true_heading_change() {
    let route = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
        .speed_kmh(40.0)
        .stop(3.0)
        .straight(300.0)
        .arc(30.0, 90.0)
        .straight(300.0)
        .stop(3.0);
    let run = simulate(&custom(route, |_| {}), 13);
    let truth_turn: f64 = run
        .truth
        .windows(2)
        .map(|w| (w[1].heading_deg - w[0].heading_deg + 540.0).rem_euclid(360.0) - 180.0)
        .sum();
    // heading is clockwise from north: a left turn decreases it
    let turn = integrated_turn_deg(&run);
    assert!(
        (turn + truth_turn).abs() < 0.1,
        "gyro {turn} vs truth {}",
        -truth_turn
    );
    // the wander made the heading wiggle on the straights (not a perfect 90 deg)
    assert!((turn - 90.0).abs() > 1e-4);
}

#[test]
fn the_pulse_counter_wraps_and_keeps_counting_distance() {
    let route = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
        .speed_kmh(50.0)
        .straight(500.0)
        .stop(1.0);
    let sc = custom(route, |s| s.speed.initial_count = Some(65_300));
    let run = simulate(&sc, 3);
    let counts: Vec<u16> = decoded(&run)
        .into_iter()
        .filter_map(|(_, m)| match m {
            Message::VehicleSpeedPulse(p) => Some(p.pulse_count),
            _ => None,
        })
        .collect();
    assert_eq!(counts[0], 65_300);
    assert!(
        counts.windows(2).any(|w| w[1] < w[0]),
        "the counter never wrapped"
    );
    let (n, _) = pulse_total(&run);
    let expected = run.distance_m / run.true_distance_per_pulse_m;
    assert!((n as f64 - expected).abs() <= 1.0, "{n} vs {expected}");
}

#[test]
fn reversing_sets_the_flag_and_the_counter_keeps_counting_up() {
    let route = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
        .speed_kmh(20.0)
        .straight(50.0)
        .insert_reverse(50.0, 10.0)
        .stop(1.0);
    let sc = custom(route, |s| s.wander.amplitudes_m.clear());
    let run = simulate(&sc, 4);
    let (n, rev) = pulse_total(&run);
    // 50 m forward + 10 m back + 10 m forward = 70 m rolled = ~178 pulses
    let expected = 70.0 / run.true_distance_per_pulse_m;
    assert!((n as f64 - expected).abs() <= 1.0, "{n} vs {expected}");
    let reversing = rev.iter().filter(|r| **r).count() as f64 * 0.020;
    // 10 m at <= 1.5 m/s with 1.0 / 1.5 m/s^2 ramps takes ~7.9 s
    assert!(
        (7.0..9.0).contains(&reversing),
        "reverse flag for {reversing} s"
    );
    // while reversing the truth moves against its heading
    let back = run
        .truth
        .windows(2)
        .find(|w| w[1].north_m - w[0].north_m < -0.01);
    let w = back.expect("the car moved south at some point");
    assert!(
        w[0].heading_deg < 1.0 || w[0].heading_deg > 359.0,
        "nose north while backing south: {}",
        w[0].heading_deg
    );
}

/// The lane wander is the road's, not the drive's: a car that backs up along a straight
/// retraces the ground it drove over, so its nose never jumps (a car cannot turn standing)
/// and where it passes a point again it is where it was the first time.
#[test]
fn backing_up_retraces_the_lane_wander() {
    for seed in 1..=8 {
        let route = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
            .speed_kmh(20.0)
            .straight(120.0)
            .insert_reverse(100.0, 12.0)
            .stop(1.0);
        let run = simulate(&custom(route, |_| {}), seed);
        // truth rows come every 50 ms: at <= 5.6 m/s the wander's slope turns the nose by
        // well under a tenth of a degree between two of them
        let jump = run
            .truth
            .windows(2)
            .map(|w| ((w[1].heading_deg - w[0].heading_deg + 540.0) % 360.0 - 180.0).abs())
            .fold(0.0, f64::max);
        assert!(
            jump < 0.1,
            "seed {seed}: the nose turned {jump} deg in 50 ms"
        );
        // the point 95 m along the road (north), passed forwards, backwards, forwards
        let across: Vec<f64> = run
            .truth
            .windows(2)
            .filter(|w| (w[0].north_m - 95.0) * (w[1].north_m - 95.0) <= 0.0)
            .map(|w| w[0].east_m)
            .collect();
        assert_eq!(across.len(), 3, "seed {seed}: {across:?}");
        let spread = across.iter().fold(f64::MIN, |a, &b| a.max(b))
            - across.iter().fold(f64::MAX, |a, &b| a.min(b));
        assert!(
            spread < 0.01,
            "seed {seed}: across the road at 95 m {across:?}"
        );
    }
}

#[test]
fn the_same_seed_gives_the_same_log_and_another_seed_other_noise() {
    let sc = scenarios::by_name("test-course").unwrap();
    let a = simulate(&sc, 42);
    let b = simulate(&sc, 42);
    assert_eq!(a.frames, b.frames);
    assert_eq!(a.truth, b.truth);
    let c = simulate(&sc, 43);
    let gyro = |r: &SimRun| -> Vec<f64> {
        decoded(r)
            .into_iter()
            .filter_map(|(_, m)| match m {
                Message::GyroYaw(g) => Some(g.rate_voltage_mv),
                _ => None,
            })
            .take(2000)
            .collect()
    };
    let (ga, gc) = (gyro(&a), gyro(&c));
    let differing = ga.iter().zip(&gc).filter(|(x, y)| x != y).count();
    assert!(
        differing > 1900,
        "only {differing} of 2000 gyro samples differ between seeds"
    );
    assert_ne!(
        a.truth[3000].east_m, c.truth[3000].east_m,
        "the lane wander is seeded too"
    );
}

#[test]
fn frames_are_in_strictly_increasing_time_from_the_drive_start() {
    for name in ["test-course", "long-drive"] {
        let run = simulate(&scenarios::by_name(name).unwrap(), 5);
        assert!(
            run.frames.windows(2).all(|w| w[0].t_us < w[1].t_us),
            "{name}"
        );
        let t0 = beacon_dr::sim::start_instant_us(1_700_000_000_000_000, name, 5);
        assert_eq!(run.t0_us, t0);
        assert!(run.frames[0].t_us >= t0 && run.frames[0].t_us < t0 + 100_000);
        assert_eq!(run.truth[0].t_us, t0);
        // gyro every 10 ms: about 100 per second of drive
        let gyros = run.frames.iter().filter(|f| f.frame.id == 0x121).count() as f64;
        assert!(
            (gyros / run.duration_s - 100.0).abs() < 1.0,
            "{name}: {} gyro frames/s",
            gyros / run.duration_s
        );
    }
}

#[test]
fn a_parked_car_sends_a_flat_gyro_and_a_constant_count() {
    let route = RouteBuilder::new(Pose::new(0.0, 0.0, 123.0)).stop(60.0);
    let sc = custom(route, |s| s.speed.initial_count = Some(5));
    let run = simulate(&sc, 8);
    let (n, _) = pulse_total(&run);
    assert_eq!(n, 0);
    assert!(
        integrated_turn_deg(&run).abs() < 0.05,
        "{}",
        integrated_turn_deg(&run)
    );
    // it stands still, pointing (up to the lane wander's slope) where it was parked
    let h0 = run.truth[0].heading_deg;
    assert!(
        run.truth
            .iter()
            .all(|r| r.speed_mps == 0.0 && r.heading_deg == h0)
    );
    assert!((h0 - 123.0).abs() < 5.0, "{h0}");
    // an empty route is a zero-length drive, not a panic
    let empty = custom(RouteBuilder::new(Pose::new(0.0, 0.0, 0.0)), |_| {});
    let run = simulate(&empty, 1);
    assert!(run.duration_s == 0.0 && run.truth.len() == 1);
}

#[test]
fn each_scenario_and_seed_starts_at_its_own_instant() {
    let mut starts = Vec::new();
    for name in scenarios::NAMES {
        for seed in 1..=20 {
            let t0 = beacon_dr::sim::start_instant_us(1_700_000_000_000_000, name, seed);
            assert!(
                (1_700_000_000_000_000..1_700_000_000_000_000 + 10 * 365 * 86_400_000_000)
                    .contains(&t0)
            );
            assert_eq!(t0 % 1000, 0, "whole milliseconds");
            starts.push(t0);
        }
    }
    starts.sort_unstable();
    // the longest drive is under an hour: no two of these drives overlap in time
    assert!(
        starts.windows(2).all(|w| w[1] - w[0] > 3_600_000_000),
        "{starts:?}"
    );
}
