//! The engine's physics, pinned: turns, stops, the counter wrap, reverse, beacons.

use super::*;
use crate::config::Config;

const S_TRUE: f64 = 24.434;
const DPP: f64 = 70.0 / 178.0;

/// A noiseless test vehicle: drives at `speed` with yaw rate `rate_dps` (ccw), feeding the
/// engine 100 Hz gyro and 50 Hz pulse inputs with a true zero point `zero_mv`.
struct Car {
    engine: Engine,
    t_us: i64,
    distance: f64,
    pulses: u64,
    zero_mv: f64,
    sens: f64,
    temperature: f64,
    reverse: bool,
}

impl Car {
    fn new(cfg: &Config) -> Self {
        Self {
            engine: Engine::new(cfg),
            t_us: 1_000_000,
            distance: 0.0,
            pulses: 0,
            zero_mv: 2500.0,
            sens: 25.0,
            temperature: 25.0,
            reverse: false,
        }
    }

    /// Drive for `secs` at `speed` m/s turning at `rate_dps` (positive = left).
    fn drive(&mut self, secs: f64, speed: f64, rate_dps: f64) {
        let steps = (secs * 100.0).round() as i64;
        for i in 0..steps {
            self.t_us += 10_000;
            self.engine.handle(
                self.t_us,
                gyro(self.zero_mv + self.sens * rate_dps, self.temperature),
            );
            self.distance += speed * 0.01;
            if i % 2 == 1 {
                let before = self.pulses;
                self.pulses = (self.distance / DPP).floor() as u64;
                let m = (self.pulses - before) as f64 * DPP;
                self.engine.handle(
                    self.t_us + 1,
                    Input::Odometer {
                        metres: if self.reverse { -m } else { m },
                    },
                );
            }
        }
    }

    fn stand(&mut self, secs: f64) {
        self.drive(secs, 0.0, 0.0);
    }

    fn beacon(&mut self, id: u16, lat: f64, lon: f64) -> Outcome {
        self.engine.handle(
            self.t_us,
            Input::BeaconLatitude {
                beacon_id: id,
                latitude_deg: lat,
            },
        );
        self.engine.handle(
            self.t_us,
            Input::BeaconLongitude {
                beacon_id: id,
                longitude_deg: lon,
            },
        );
        self.engine.handle(
            self.t_us,
            Input::BeaconPassage {
                beacon_id: id,
                detection_delay_s: 0.0,
            },
        )
    }

    fn est(&self) -> Estimate {
        self.engine.estimate()
    }
}

/// The contract gyro's voltage as the engine's input (nominal zero point and sensitivity).
fn gyro(mv: f64, temperature_c: f64) -> Input {
    Input::YawRate {
        deg_s: (mv - 2500.0) / 25.0,
        temperature_c: Some(temperature_c),
    }
}

fn cfg() -> Config {
    Config::default()
}

const LAT0: f64 = 34.7;
const LON0: f64 = 137.7;

/// A point `east`, `north` metres from the origin beacon.
fn at(east: f64, north: f64) -> (f64, f64) {
    LocalFrame::new(LAT0, LON0).to_wgs84(east, north)
}

#[test]
fn no_position_before_the_first_beacon() {
    let mut car = Car::new(&cfg());
    car.drive(5.0, 10.0, 0.0);
    let e = car.est();
    assert_eq!(e.mode, Mode::NoPosition);
    assert!(e.error_radius_m.is_infinite());
}

#[test]
fn a_constant_rate_turn_integrates_to_the_right_heading() {
    // 10 deg/s to the left for 9 s: heading 0 (north) -> 270 (west)
    let mut car = Car::new(&cfg());
    car.drive(0.5, 5.0, 0.0);
    car.beacon(1, LAT0, LON0);
    car.drive(9.0, 5.0, 10.0);
    let e = car.est();
    assert!((e.heading_deg - 270.0).abs() < 0.05, "{}", e.heading_deg);
    // a quarter circle of radius v/omega = 5 / (10 deg/s) = 28.65 m to the left of north
    let r = 5.0 / 10f64.to_radians();
    assert!((e.east_m + r).abs() < 0.5, "east {}", e.east_m);
    assert!((e.north_m - r).abs() < 0.5, "north {}", e.north_m);
}

#[test]
fn straight_distance_is_pulses_times_distance_per_pulse() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(10.0, 7.0, 0.0);
    let e = car.est();
    let expected = car.pulses as f64 * DPP;
    assert!(
        (e.north_m - expected).abs() < 1e-6,
        "{} vs {expected}",
        e.north_m
    );
    assert!(e.east_m.abs() < 1e-9);
    assert!((e.speed_mps - 7.0).abs() < 0.3, "speed {}", e.speed_mps);
}

#[test]
fn reverse_counts_distance_backwards() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(5.0, 5.0, 0.0);
    let forward = car.est().north_m;
    car.reverse = true;
    car.drive(2.0, 2.0, 0.0);
    let back = forward - car.est().north_m;
    assert!((back - 4.0).abs() < 0.5, "reversed {back} m");
    // heading stays: reversing does not turn the car round
    assert!(car.est().heading_deg.abs() < 1e-6 || (car.est().heading_deg - 360.0).abs() < 1e-6);
}

#[test]
fn a_stop_measures_the_zero_point_and_corrects_the_past() {
    let mut car = Car::new(&cfg());
    car.zero_mv = 2503.0; // nominal 2500: 3 mV = 0.12 deg/s of false turn
    car.beacon(1, LAT0, LON0);
    car.drive(30.0, 10.0, 0.0);
    let before = car.est();
    assert!(
        before.east_m.abs() > 5.0,
        "the wrong zero point bends the path: {}",
        before.east_m
    );
    assert!(!before.zero_point_valid);
    car.stand(5.0);
    assert!(car.est().stopped);
    car.drive(0.1, 10.0, 0.0);
    let after = car.est();
    assert!(after.zero_point_valid);
    assert!(
        (after.zero_point_mv - 2503.0).abs() < 0.01,
        "{}",
        after.zero_point_mv
    );
    // re-integrated with the measured zero point, the straight is straight
    assert!(
        after.east_m.abs() < 0.05,
        "east after correction {}",
        after.east_m
    );
    assert!(car.engine.take_corrected());
    assert!(!car.engine.take_corrected(), "Corrected is reported once");
    assert_eq!(car.engine.counters().retro_corrections, 1);
}

#[test]
fn the_zero_point_drift_between_two_stops_is_interpolated() {
    let mut car = Car::new(&cfg());
    car.zero_mv = 2502.0;
    car.beacon(1, LAT0, LON0);
    car.stand(5.0);
    car.drive(0.5, 10.0, 0.0);
    assert!(car.est().zero_point_valid);
    // drift 2 mV over a 60 s straight, linearly in time
    let start = car.est().east_m;
    for _ in 0..60 {
        car.zero_mv += 2.0 / 60.0;
        car.drive(1.0, 10.0, 0.0);
    }
    let live = car.est().east_m - start;
    car.stand(5.0);
    car.drive(0.5, 10.0, 0.0);
    let corrected = car.est().east_m - start;
    assert!(live.abs() > 5.0, "uncorrected drift bends the path: {live}");
    assert!(
        corrected.abs() < 0.2,
        "interpolated zero point keeps it straight: {corrected}"
    );
}

#[test]
fn a_car_standing_still_keeps_its_heading() {
    let mut car = Car::new(&cfg());
    car.zero_mv = 2510.0; // 10 mV off: 0.4 deg/s if it were integrated
    car.beacon(1, LAT0, LON0);
    car.stand(1.0);
    let h0 = car.est().heading_deg;
    car.stand(600.0);
    assert_eq!(car.est().heading_deg, h0);
    assert!(car.engine.buffered_inputs() < 200_000);
}

#[test]
fn two_beacons_align_the_heading() {
    // the engine starts believing north; the road really goes east
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(30.0, 10.0, 0.0);
    let travelled = car.pulses as f64 * DPP;
    let (lat, lon) = at(travelled, 0.0);
    assert!(car.beacon(2, lat, lon).fixed);
    let e = car.est();
    assert_eq!(e.mode, Mode::Aligned);
    assert!((e.heading_deg - 90.0).abs() < 0.01, "{}", e.heading_deg);
    assert!((e.east_m - travelled).abs() < 0.01 && e.north_m.abs() < 0.01);
    // heading aligned: driving on goes east
    car.drive(10.0, 10.0, 0.0);
    assert!(car.est().north_m.abs() < 0.01);
}

#[test]
fn a_short_baseline_does_not_align() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(5.0, 10.0, 0.0);
    let (lat, lon) = at(50.0, 0.0);
    car.beacon(2, lat, lon);
    assert_eq!(car.est().mode, Mode::Fixed);
    assert_eq!(car.engine.counters().short_baselines, 1);
}

#[test]
fn a_loop_through_the_same_beacon_calibrates_the_sensitivity() {
    let mut car = Car::new(&cfg());
    car.sens = S_TRUE; // nominal 25.0
    car.beacon(1, LAT0, LON0);
    // a circle: 36 deg/s... slower: 12 deg/s for 30 s = 360 deg
    car.drive(30.0, 8.0, 12.0);
    car.beacon(1, LAT0, LON0);
    let e = car.est();
    assert!(e.sensitivity_valid);
    assert!(
        (e.sensitivity_mv_per_dps - S_TRUE).abs() < 0.01,
        "{}",
        e.sensitivity_mv_per_dps
    );
    // the heading error of the uncalibrated loop is removed too
    assert!(
        e.heading_deg < 0.05 || e.heading_deg > 359.95,
        "{}",
        e.heading_deg
    );
}

#[test]
fn an_implausible_beacon_is_rejected_and_counted() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(20.0, 10.0, 0.0);
    let before = car.est();
    let (lat, lon) = at(2000.0, 1500.0);
    assert!(!car.beacon(99, lat, lon).fixed);
    let after = car.est();
    assert_eq!(car.engine.counters().rejected_fixes, 1);
    assert!((after.north_m - before.north_m).abs() < 1.0);
}

#[test]
fn a_passage_without_position_is_unusable() {
    let mut car = Car::new(&cfg());
    let o = car.engine.handle(
        car.t_us,
        Input::BeaconPassage {
            beacon_id: 5,
            detection_delay_s: 0.01,
        },
    );
    assert!(!o.fixed);
    assert_eq!(car.engine.counters().unusable_passages, 1);
}

#[test]
fn the_beacon_table_stands_in_for_missing_pages() {
    let mut c = cfg();
    c.beacons.table.push(crate::config::BeaconEntry {
        id: 5,
        latitude_deg: LAT0,
        longitude_deg: LON0,
    });
    let mut car = Car::new(&c);
    let o = car.engine.handle(
        car.t_us,
        Input::BeaconPassage {
            beacon_id: 5,
            detection_delay_s: 0.0,
        },
    );
    assert!(o.fixed);
    assert_eq!(car.est().mode, Mode::Fixed);
}

#[test]
fn the_detection_delay_places_the_fix_in_the_past() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(2.0, 10.0, 0.0);
    // the passage was detected 0.5 s before the frame: the car is 5 m past the beacon
    let (lat, lon) = at(0.0, 100.0);
    car.engine.handle(
        car.t_us,
        Input::BeaconLatitude {
            beacon_id: 2,
            latitude_deg: lat,
        },
    );
    car.engine.handle(
        car.t_us,
        Input::BeaconLongitude {
            beacon_id: 2,
            longitude_deg: lon,
        },
    );
    car.engine.handle(
        car.t_us,
        Input::BeaconPassage {
            beacon_id: 2,
            detection_delay_s: 0.5,
        },
    );
    let e = car.est();
    assert!((e.north_m - 105.0).abs() < 0.3, "{}", e.north_m);
}

#[test]
fn time_going_backwards_or_jumping_is_counted_and_harmless() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(1.0, 10.0, 0.0);
    let t = car.t_us;
    car.engine.handle(t - 5_000_000, gyro(2500.0, 25.0));
    car.engine.handle(t + 60_000_000, gyro(2600.0, 25.0));
    car.t_us += 60_000_000;
    car.drive(1.0, 10.0, 0.0);
    let c = car.engine.counters();
    assert!(c.time_backwards >= 1 && c.time_gaps >= 1, "{c:?}");
    let e = car.est();
    assert!(e.east_m.is_finite() && e.north_m.is_finite() && e.heading_deg.is_finite());
}

#[test]
fn the_error_radius_grows_with_distance_and_resets_at_a_fix() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    let r0 = car.est().error_radius_m;
    car.drive(10.0, 10.0, 0.0);
    let r1 = car.est().error_radius_m;
    car.drive(10.0, 10.0, 0.0);
    let r2 = car.est().error_radius_m;
    assert!(r0 < 1.0 && r0 < r1 && r1 < r2, "{r0} {r1} {r2}");
    let (lat, lon) = at(0.0, car.pulses as f64 * DPP);
    car.beacon(2, lat, lon);
    assert!(car.est().error_radius_m < 1.0);
}

#[test]
fn persisted_state_round_trips_and_a_discarded_position_waits_for_a_beacon() {
    let mut car = Car::new(&cfg());
    car.zero_mv = 2503.0;
    car.beacon(1, LAT0, LON0);
    car.stand(5.0);
    car.drive(10.0, 10.0, 0.0);
    let saved = car.engine.persisted_state();
    assert!((saved.zero_point_mv - 2503.0).abs() < 0.01);

    // parked: kept
    let mut e = Engine::new(&cfg());
    e.restore(&saved, 0);
    e.handle(10_000, Input::Odometer { metres: 0.0 });
    let est = e.estimate();
    assert_eq!(est.mode, Mode::Fixed);
    assert!((est.north_m - car.est().north_m).abs() < 0.01);
    assert!(!est.zero_point_valid && (est.zero_point_mv - 2503.0).abs() < 0.01);

    // moved while off (the node's odometer proof failed): discarded
    let mut e = Engine::new(&cfg());
    e.restore(&saved, 0);
    e.discard_restored_position();
    assert_eq!(e.estimate().mode, Mode::NoPosition);
    assert_eq!(e.counters().restored_positions_discarded, 1);
}
