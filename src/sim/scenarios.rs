//! The scenarios: the paper's three experiments and a long mixed drive.
//!
//! All start in Hamamatsu (34.7 N, 137.7 E, near Shizuoka University, the paper's second
//! affiliation) with beacon A at the local origin, the car 15 m before it, heading 60 deg (north-east)
//! and standing still (a cold start: the gyro warms up from here). Loops are built as
//! rounded polygons ([`RouteBuilder::closed_loop`]), so each closes exactly and turns a net
//! 360 deg. Signal stops are 20-40 s. Beacon ids: A = 101, B = 102, C = 103, D = 104.

use super::faults::{Faults, SpoofedBeacon};
use super::route::{Pose, Route, RouteBuilder, RouteError};
use super::sensors::SensorConfig;

/// Names accepted by [`by_name`], in the order `--list` shows them.
pub const NAMES: [&str; 6] = [
    "test-course",
    "loop-1800",
    "three-beacons",
    "long-drive",
    "no-stop-bias",
    "scale-chords",
];

/// The error for a `--scenario` that is none of [`NAMES`] (`simulate` and `demo` alike).
pub fn unknown(name: &str) -> String {
    format!(
        "unknown scenario `{name}`; the scenarios are: {}",
        NAMES.join(", ")
    )
}

pub const BEACON_A: u16 = 101;
pub const BEACON_B: u16 = 102;
pub const BEACON_C: u16 = 103;
pub const BEACON_D: u16 = 104;
/// The spoofed beacon of `long-drive` (an id no real beacon has).
pub const BEACON_SPOOF: u16 = 900;

/// Origin of every scenario's local plane (beacon A stands here).
pub const ORIGIN: (f64, f64) = (34.7, 137.7);

/// A drive to simulate.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: &'static str,
    pub description: &'static str,
    /// Seed used when none is given (`--seed` overrides it).
    pub default_seed: u64,
    /// (latitude, longitude) of the local plane's origin, degrees.
    pub origin: (f64, f64),
    pub route: Route,
    pub sensors: SensorConfig,
    pub faults: Faults,
}

/// The scenario called `name`, or `None` if there is none.
pub fn by_name(name: &str) -> Option<Scenario> {
    let r = match name {
        "test-course" => test_course(),
        "loop-1800" => loop_1800(),
        "three-beacons" => three_beacons(),
        "long-drive" => long_drive(),
        "no-stop-bias" => no_stop_bias(),
        "scale-chords" => scale_chords(),
        _ => return None,
    };
    // The routes are constant; tests build every one, so an error here is a bug caught there.
    r.ok()
}

/// Heading of every scenario's first leg. Not north: the engine knows no heading before
/// two beacons and starts from 0 deg, and a scenario that happened to agree with that
/// guess would flatter the unaligned phase.
const START_HEADING_DEG: f64 = 60.0;

fn start() -> RouteBuilder {
    let h = START_HEADING_DEG.to_radians();
    RouteBuilder::new(Pose::new(
        -15.0 * h.sin(),
        -15.0 * h.cos(),
        START_HEADING_DEG,
    ))
}

fn scenario(
    name: &'static str,
    description: &'static str,
    seed: u64,
    route: Route,
    faults: Faults,
) -> Scenario {
    Scenario {
        name,
        description,
        default_seed: seed,
        origin: ORIGIN,
        route,
        sensors: SensorConfig::default(),
        faults,
    }
}

/// The 300 m lap of the test course (vehicle frame at the start line: x ahead, y left).
/// Mostly left turns, with one right-hand kink in the back straight.
const TEST_COURSE_LAP: [(f64, f64); 7] = [
    (40.0, 0.0),
    (40.0, 60.0),
    (-30.0, 60.0),
    (-30.0, 40.0),
    (-18.0, 28.0),
    (-30.0, 16.0),
    (-30.0, 0.0),
];
const TEST_COURSE_RADII: [f64; 7] = [10.0, 10.0, 10.0, 10.0, 8.0, 10.0, 10.0];

/// Paper sec. 3.3: a 300 m lap driven 5 times at <= 30 km/h, beacon A on the start line.
pub fn test_course() -> Result<Scenario, RouteError> {
    let mut b = start()
        .speed_kmh(28.0)
        .stop(40.0)
        .straight(15.0)
        .beacon(BEACON_A);
    for _ in 0..5 {
        b = b
            .closed_loop(&TEST_COURSE_LAP, &TEST_COURSE_RADII, Some(300.0))
            .beacon(BEACON_A);
    }
    let route = b.straight(10.0).stop(40.0).build()?;
    Ok(scenario(
        "test-course",
        "Paper 3.3: a 300 m test-course lap driven 5 times at <= 28 km/h, beacon A on the start line; \
         stops of 40 s at the start before and after",
        3300,
        route,
        Faults::default(),
    ))
}

/// A ~400 m block loop from A (B on its west side).
const SMALL_LOOP: [(f64, f64); 4] = [(80.0, 0.0), (80.0, 60.0), (-40.0, 60.0), (-40.0, 0.0)];
/// A ~1.8 km city loop from A: two right turns, six left, one wide sweeping corner.
const CITY_LOOP: [(f64, f64); 8] = [
    (200.0, 0.0),
    (200.0, -150.0),
    (450.0, -150.0),
    (450.0, 100.0),
    (300.0, 100.0),
    (300.0, 250.0),
    (-100.0, 250.0),
    (-100.0, 0.0),
];
const CITY_RADII: [f64; 8] = [15.0, 15.0, 15.0, 15.0, 15.0, 15.0, 60.0, 15.0];

/// Paper sec. 4.2: a 400 m loop back to A and a stop there, then a 1.8 km loop with signal
/// stops back to A. B, 170 m after A on the first loop, lets the heading be aligned.
pub fn loop_1800() -> Result<Scenario, RouteError> {
    let b = start()
        .speed_kmh(30.0)
        .stop(40.0)
        .straight(15.0)
        .beacon(BEACON_A);
    let s_a1 = b.s();
    let b = b
        .closed_loop(&SMALL_LOOP, &[12.0; 4], Some(400.0))
        .beacon(BEACON_A)
        .beacon_at(BEACON_B, s_a1 + 170.0);
    let s_a2 = b.s();
    let b = b
        .speed_kmh(40.0)
        .closed_loop(&CITY_LOOP, &CITY_RADII, Some(1800.0))
        .beacon(BEACON_A);
    let b = b
        .insert_stop(s_a2 + 10.0, 40.0) // the stop at A: zero point (and sensitivity) correction
        .insert_stop(s_a2 + 350.0, 25.0)
        .insert_stop(s_a2 + 760.0, 35.0)
        .insert_stop(s_a2 + 1150.0, 20.0)
        .insert_stop(s_a2 + 1380.0, 30.0);
    let route = b.straight(20.0).stop(30.0).build()?;
    Ok(scenario(
        "loop-1800",
        "Paper 4.2: from beacon A a 400 m loop (beacon B 170 m after A) back to A and a 40 s stop there, \
         then a 1.8 km city loop at <= 40 km/h with 4 signal stops (20-35 s) back to A",
        4200,
        route,
        Faults::default(),
    ))
}

/// The ~1.3 km loop of the three-beacon run (leaves A's road after 60 m, comes back to it).
const LOOP_1300: [(f64, f64); 6] = [
    (60.0, 0.0),
    (60.0, 300.0),
    (-250.0, 300.0),
    (-250.0, -50.0),
    (-80.0, -50.0),
    (-80.0, 0.0),
];
/// The road from A through B to C (vehicle frame at A).
const ROAD_TO_C: [(f64, f64); 5] = [
    (400.0, 0.0),
    (400.0, -350.0),
    (900.0, -350.0),
    (900.0, -700.0),
    (1400.0, -700.0),
];

/// Paper sec. 4.3: beacon A passed twice on a 1.3 km loop with signal stops (sensitivity),
/// then B 215 m after A (heading), then C 1,797 m after B along a road with turns and stops.
pub fn three_beacons() -> Result<Scenario, RouteError> {
    let b = start()
        .speed_kmh(40.0)
        .stop(40.0)
        .straight(15.0)
        .beacon(BEACON_A);
    let s_a1 = b.s();
    let b = b
        .closed_loop(&LOOP_1300, &[15.0; 6], Some(1300.0))
        .beacon(BEACON_A);
    let s_a2 = b.s();
    let b = b.polyline(&ROAD_TO_C, &[15.0; 4]);
    let s_b = s_a2 + 215.0;
    let s_c = s_b + 1797.0;
    let b = b
        .beacon_at(BEACON_B, s_b)
        .beacon_at(BEACON_C, s_c)
        .insert_stop(s_a1 + 330.0, 30.0)
        .insert_stop(s_a1 + 700.0, 25.0)
        .insert_stop(s_a1 + 1050.0, 35.0)
        .insert_stop(s_b + 420.0, 30.0)
        .insert_stop(s_b + 800.0, 20.0)
        .insert_stop(s_b + 1250.0, 40.0)
        .insert_stop(s_b + 1600.0, 25.0);
    let route = b.straight(20.0).stop(30.0).build()?;
    Ok(scenario(
        "three-beacons",
        "Paper 4.3: beacon A passed twice on a 1.3 km loop with 3 signal stops, B 215 m after A, \
         C 1,797 m after B along a road with 4 turns and 4 signal stops, at <= 40 km/h",
        4300,
        route,
        Faults::default(),
    ))
}

/// A ~3 km circuit with A, B, C, D on it.
const CIRCUIT: [(f64, f64); 8] = [
    (500.0, 0.0),
    (500.0, 400.0),
    (150.0, 400.0),
    (150.0, 700.0),
    (-300.0, 700.0),
    (-300.0, -200.0),
    (-100.0, -200.0),
    (-100.0, 0.0),
];
const CIRCUIT_RADII: [f64; 8] = [15.0, 40.0, 15.0, 15.0, 80.0, 15.0, 15.0, 15.0];
/// Signal stops on each lap: (distance into the lap m, duration s).
const CIRCUIT_STOPS: [(f64, f64); 6] = [
    (420.0, 25.0),
    (900.0, 35.0),
    (1400.0, 20.0),
    (1900.0, 40.0),
    (2450.0, 30.0),
    (2850.0, 25.0),
];

/// A long mixed drive: 4 laps of a 3 km circuit (four beacons on it), 24 signal stops, a
/// parking manoeuvre with reversing, the full temperature warm-up, and bus faults: dropped
/// frames, corrupted CRCs, wrong DLCs, out-of-range values, foreign ids, a spoofed beacon.
pub fn long_drive() -> Result<Scenario, RouteError> {
    let mut b = start()
        .speed_kmh(40.0)
        .stop(60.0)
        .straight(15.0)
        .beacon(BEACON_A);
    let mut lap_starts = Vec::new();
    for (lap, kmh) in [40.0, 50.0, 45.0, 35.0].into_iter().enumerate() {
        let s0 = b.s();
        lap_starts.push(s0);
        b = b
            .speed_kmh(kmh)
            .closed_loop(&CIRCUIT, &CIRCUIT_RADII, Some(3000.0))
            .beacon(BEACON_A)
            .beacon_at(BEACON_B, s0 + 200.0)
            .beacon_at(BEACON_C, s0 + 1300.0)
            .beacon_at(BEACON_D, s0 + 2300.0);
        for &(at, dur) in &CIRCUIT_STOPS {
            // vary the signal timing from lap to lap
            b = b.insert_stop(s0 + at, dur + 5.0 * lap as f64 - 7.5);
        }
    }
    let mut sensors = SensorConfig::default();
    // start the pulse counter close to its top so it wraps early in the drive
    sensors.speed.initial_count = Some(64_000);
    // parking on lap 2: back 12 m into a bay, wait a minute, drive on
    let s_park = lap_starts[1] + 2700.0;
    let b = b
        .insert_reverse(s_park, 12.0)
        .insert_stop(s_park + 12.0, 60.0);
    let route = b.straight(20.0).stop(40.0).build()?;
    let faults = Faults {
        drop_fraction: 0.005,
        crc_fraction: 0.002,
        wrong_dlc_count: 6,
        unknown_id_rate_hz: 2.0,
        out_of_range_count: 4,
        extra_jitter_us: 300,
        spoofed_beacon: Some(SpoofedBeacon {
            id: BEACON_SPOOF,
            at_s_m: lap_starts[2] + 1000.0,
            offset_east_m: 1500.0,
            offset_north_m: -1300.0,
        }),
        include_passages: false,
    };
    Ok(Scenario {
        name: "long-drive",
        description: "A 38 min mixed drive: 4 laps of a 3 km circuit with beacons A-D, 24 signal stops, \
                      a reversing/parking manoeuvre, the gyro warm-up, and bus faults (0.5 % dropped, \
                      0.2 % bad CRC, wrong DLCs, out-of-range pages, foreign ids, a spoofed beacon 2 km away)",
        default_seed: 3000,
        origin: ORIGIN,
        route,
        sensors,
        faults,
    })
}

/// A 5.3 km road through a grid, turning both ways (vehicle frame at the start).
const ZIGZAG: [(f64, f64); 9] = [
    (600.0, 0.0),
    (600.0, -400.0),
    (1100.0, -400.0),
    (1100.0, 300.0),
    (1700.0, 300.0),
    (1700.0, -200.0),
    (2300.0, -200.0),
    (2300.0, 500.0),
    (3000.0, 500.0),
];
/// Where the units stand on [`ZIGZAG`] (m along the road from the start): every 330 to
/// 790 m, in no regular pattern.
const ZIGZAG_BEACONS: [f64; 10] = [
    30.0, 480.0, 1200.0, 1580.0, 2190.0, 2710.0, 3500.0, 3830.0, 4390.0, 5070.0,
];

/// Units 301.. on the road at `ZIGZAG_BEACONS`.
fn zigzag_beacons(mut b: RouteBuilder, s0: f64) -> RouteBuilder {
    for (k, s) in ZIGZAG_BEACONS.iter().enumerate() {
        b = b.beacon_at(301 + k as u16, s0 + s);
    }
    b
}

/// No stop at all (the gateway starts with the car already rolling) and a gyro whose zero
/// point is 10 mV (0.4 deg/s) off nominal: nothing but the fixes can tell the bias. Ten
/// units 330-790 m apart on a road that turns both ways, at 50 km/h.
pub fn no_stop_bias() -> Result<Scenario, RouteError> {
    let b = start().speed_kmh(50.0);
    let s0 = b.s();
    let b = zigzag_beacons(b.polyline(&ZIGZAG, &[20.0; 8]), s0);
    let route = b.straight(60.0).build()?;
    let mut sensors = SensorConfig::default();
    sensors.gyro.zero_offset_mv = 10.0;
    sensors.gyro.zero_offset_max_mv = 0.0;
    Ok(Scenario {
        name: "no-stop-bias",
        description: "No stop at all and a 0.4 deg/s gyro bias (10 mV): 5.3 km at 50 km/h on a road that \
                      turns both ways, ten beacons 330-790 m apart; only the fixes can tell the bias",
        default_seed: 5100,
        origin: ORIGIN,
        route,
        sensors,
        faults: Faults::default(),
    })
}

/// A gyro 8 % less sensitive than nominal and pulses 3 % longer, and no loop (no unit is
/// passed twice): the scales can only be learnt from the chords between units. The road
/// turns both ways, with three signal stops, ten units 330-790 m apart, at 40 km/h.
pub fn scale_chords() -> Result<Scenario, RouteError> {
    let b = start().speed_kmh(40.0).stop(30.0).straight(10.0);
    let s0 = b.s();
    let b = zigzag_beacons(b.polyline(&ZIGZAG, &[20.0; 8]), s0)
        .insert_stop(s0 + 900.0, 25.0)
        .insert_stop(s0 + 2500.0, 30.0)
        .insert_stop(s0 + 4100.0, 20.0);
    let route = b.straight(60.0).stop(20.0).build()?;
    let mut sensors = SensorConfig::default();
    sensors.gyro.sensitivity_mv_per_dps = 25.0 * 0.92;
    sensors.speed.scale_error = 0.03;
    Ok(Scenario {
        name: "scale-chords",
        description: "Gyro sensitivity 8 % below nominal, distance per pulse 3 % long, no unit passed twice: \
                      5.3 km at 40 km/h on a road that turns both ways with 3 signal stops, ten beacons \
                      330-790 m apart; the scales can only be learnt from the chords",
        default_seed: 5200,
        origin: ORIGIN,
        route,
        sensors,
        faults: Faults::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::route::{SegmentKind, Trajectory};

    #[test]
    fn every_named_scenario_builds() {
        for n in NAMES {
            let s =
                by_name(n).unwrap_or_else(|| panic!("{n} does not build: {:?}", build(n).err()));
            assert_eq!(s.name, n);
        }
        assert!(by_name("nope").is_none());
    }

    fn build(n: &str) -> Result<Scenario, RouteError> {
        match n {
            "test-course" => test_course(),
            "loop-1800" => loop_1800(),
            "three-beacons" => three_beacons(),
            "no-stop-bias" => no_stop_bias(),
            "scale-chords" => scale_chords(),
            _ => long_drive(),
        }
    }

    #[test]
    fn signal_stops_are_on_straights() {
        for n in NAMES {
            let s = by_name(n).unwrap();
            let segs = &s.route.segments;
            for (i, seg) in segs.iter().enumerate() {
                if let SegmentKind::Stop { .. } = seg.kind {
                    for nb in [i.checked_sub(1), Some(i + 1)].into_iter().flatten() {
                        if let Some(x) = segs.get(nb) {
                            assert!(
                                !matches!(x.kind, SegmentKind::Arc { .. }),
                                "{n}: stop {i} next to an arc"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_paper_distances_hold() {
        let s = by_name("three-beacons").unwrap();
        let at = |id| {
            s.route
                .passes
                .iter()
                .filter(|p| p.id == id)
                .map(|p| p.s_m)
                .collect::<Vec<_>>()
        };
        let (a, b, c) = (at(BEACON_A), at(BEACON_B), at(BEACON_C));
        assert_eq!(a.len(), 2);
        assert!((a[1] - a[0] - 1300.0).abs() < 1e-6);
        assert!((b[0] - a[1] - 215.0).abs() < 1e-6);
        assert!((c[0] - b[0] - 1797.0).abs() < 1e-6);
        let tr = Trajectory::new(&s.route);
        assert!(tr.duration_s() > 300.0);
    }
}
