//! The engine's physics, pinned: integration, stops, the unaligned start and the alignment,
//! what the fixes teach (heading, bias, scales), the gate, the radius, persistence.

use super::*;
use crate::config::Config;

const DPP: f64 = 70.0 / 178.0;

/// Deterministic standard normal draws (xorshift64 and Box-Muller), for a sensor's noise.
pub(super) struct Normal(pub(super) u64);

impl Normal {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    pub(super) fn draw(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// A noiseless test vehicle: drives at `speed` with yaw rate `rate_dps` (ccw), feeding the
/// engine 100 Hz yaw-rate and 50 Hz odometer inputs from the contract gyro (true zero point
/// `zero_mv`, true sensitivity `sens`).
struct Car {
    engine: Engine,
    t_us: i64,
    distance: f64,
    pulses: u64,
    zero_mv: f64,
    sens: f64,
    /// True distance per pulse (the engine assumes the nominal `DPP`).
    dpp: f64,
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
            dpp: DPP,
            temperature: 25.0,
            reverse: false,
        }
    }

    /// Drive for `secs` at `speed` m/s turning at `rate_dps` (positive = left).
    fn drive(&mut self, secs: f64, speed: f64, rate_dps: f64) {
        self.drive_reading(secs, speed, || rate_dps);
    }

    /// [`Car::drive`] with the gyro reading `rate_dps()` (deg/s) at each 100 Hz sample.
    fn drive_reading(&mut self, secs: f64, speed: f64, mut rate_dps: impl FnMut() -> f64) {
        let steps = (secs * 100.0).round() as i64;
        for i in 0..steps {
            self.t_us += 10_000;
            let mv = self.zero_mv + self.sens * rate_dps();
            self.engine.handle(self.t_us, gyro(mv, self.temperature));
            self.distance += speed * 0.01;
            if i % 2 == 1 {
                let before = self.pulses;
                self.pulses = (self.distance / self.dpp).floor() as u64;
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

    /// Stand for `secs` with the gyro's white noise of `sigma_dps` per 100 Hz sample.
    fn stand_noisy(&mut self, secs: f64, sigma_dps: f64, noise: &mut Normal) {
        self.drive_reading(secs, 0.0, || sigma_dps * noise.draw());
    }

    /// Stand for `secs` with a car's yaw-rate signal (100 Hz) reading `deg_s` throughout.
    fn stand_reading(&mut self, deg_s: f64, secs: f64) {
        for _ in 0..(secs * 100.0).round() as i64 {
            self.t_us += 10_000;
            self.engine.handle(
                self.t_us,
                Input::YawRate {
                    deg_s,
                    temperature_c: None,
                },
            );
            self.engine
                .handle(self.t_us + 1, Input::Odometer { metres: 0.0 });
        }
    }

    /// The car passes unit `id` at (`lat`, `lon`) now (pages first, no detection delay).
    fn beacon(&mut self, id: u16, lat: f64, lon: f64) -> Outcome {
        self.beacon_delayed(id, lat, lon, 0.0)
    }

    fn beacon_delayed(&mut self, id: u16, lat: f64, lon: f64, delay_s: f64) -> Outcome {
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
                detection_delay_s: delay_s,
            },
        )
    }

    /// The car passes a unit at `east`, `north` m of the first one.
    fn beacon_at(&mut self, id: u16, east: f64, north: f64) -> Outcome {
        let (lat, lon) = at(east, north);
        self.beacon(id, lat, lon)
    }

    fn est(&self) -> Estimate {
        self.engine.estimate()
    }

    /// `secs` with yaw-rate samples only (turning at `rate_dps`), the car rolling on at
    /// `speed` m/s unseen: the odometer silent (its counter goes on counting).
    fn silent_odometer(&mut self, secs: f64, speed: f64, rate_dps: f64) {
        for _ in 0..(secs * 100.0).round() as i64 {
            self.t_us += 10_000;
            self.engine.handle(
                self.t_us,
                gyro(self.zero_mv + self.sens * rate_dps, self.temperature),
            );
            self.distance += speed * 0.01;
        }
    }

    /// `secs` with odometer inputs only (50 Hz), the car at `speed` m/s: the yaw rate
    /// silent (its frames lost, its bus down), whatever the car turns.
    fn silent_gyro(&mut self, secs: f64, speed: f64) {
        for _ in 0..(secs * 50.0).round() as i64 {
            self.t_us += 20_000;
            self.distance += speed * 0.02;
            let before = self.pulses;
            self.pulses = (self.distance / self.dpp).floor() as u64;
            let metres = (self.pulses - before) as f64 * DPP;
            self.engine
                .handle(self.t_us + 1, Input::Odometer { metres });
        }
    }

    /// `secs` with no input at all (the whole bus silent), the car rolling on at `speed`
    /// m/s unseen (its counter goes on counting).
    fn silent_bus(&mut self, secs: f64, speed: f64) {
        self.t_us += (secs * 1e6).round() as i64;
        self.distance += speed * secs;
    }

    /// The odometer speaks again: one increment with every count since its last frame.
    fn bridging_increment(&mut self) {
        let before = self.pulses;
        self.pulses = (self.distance / self.dpp).floor() as u64;
        let metres = (self.pulses - before) as f64 * DPP;
        self.engine
            .handle(self.t_us + 1, Input::Odometer { metres });
    }

    /// A car that passed unit 1, drove 30 s east at 10 m/s and passed unit 2 there (`d` m
    /// on): its heading aligned, its bias not known (it never stood).
    fn aligned_east() -> (Self, f64) {
        let mut car = Car::new(&cfg());
        car.beacon(1, LAT0, LON0);
        car.drive(30.0, 10.0, 0.0);
        let d = car.pulses as f64 * DPP;
        car.beacon_at(2, d, 0.0);
        (car, d)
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
/// The fix's mean longitudinal offset (the car is this far ahead of the unit on average).
const OFFSET: f64 = -0.09;

/// The distance (m) of an estimate from the point `east`, `north` metres from the origin
/// beacon.
fn error_m(e: &Estimate, [east, north]: [f64; 2]) -> f64 {
    let (ee, en) = LocalFrame::new(LAT0, LON0).to_local(e.latitude_deg, e.longitude_deg);
    (ee - east).hypot(en - north)
}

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
    assert!((e.north_m - OFFSET - r).abs() < 0.5, "north {}", e.north_m);
}

#[test]
fn straight_distance_is_counts_times_distance_per_count() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(10.0, 7.0, 0.0);
    let e = car.est();
    let expected = OFFSET + car.pulses as f64 * DPP;
    assert!(
        (e.north_m - expected).abs() < 1e-6,
        "{} vs {expected}",
        e.north_m
    );
    assert!(e.east_m.abs() < 1e-9);
    assert!((e.speed_mps - 7.0).abs() < 0.3, "speed {}", e.speed_mps);
}

#[test]
fn an_output_between_odometer_frames_is_where_the_car_is_then() {
    // the position at an output's deadline has moved on from the last odometer frame at
    // the car's speed, forwards or backwards; a standing car stays where it stood
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(10.0, 7.0, 0.0);
    let last = car.engine.estimate();
    let later = car.engine.estimate_at(car.t_us + 15_000);
    let moved = later.north_m - last.north_m;
    // at 7 m/s a count (0.39 m) takes 56 ms: 15 ms after the last odometer frame the car
    // has moved on at its speed for at least those 15 ms (more if that frame held no count)
    assert!(
        moved >= last.speed_mps * 0.014_999 - 1e-9 && moved <= DPP + 1e-9,
        "moved {moved} m at {} m/s",
        last.speed_mps
    );
    assert!((later.east_m - last.east_m).abs() < 1e-9);
    // a bus that falls silent does not run on: at most one count (the next is due)
    let far = car.engine.estimate_at(car.t_us + 60_000_000);
    let ahead = far.north_m - last.north_m;
    assert!(ahead > 0.0 && ahead <= DPP + 1e-9, "{ahead}");
    car.reverse = true;
    car.drive(2.0, 2.0, 0.0);
    let back = car.engine.estimate_at(car.t_us + 10_000).north_m - car.est().north_m;
    assert!((-DPP - 1e-9..0.0).contains(&back), "{back}");
    car.stand(3.0);
    let e = car.est();
    assert!(e.stopped);
    assert_eq!(
        car.engine.estimate_at(car.t_us + 500_000).north_m,
        e.north_m
    );
}

#[test]
fn a_cut_off_after_the_last_odometer_frame_is_where_the_car_had_gone_on_to() {
    // A beacon's cut-off between two odometer frames: the car has gone on from the pose of
    // the last frame at its speed, as an output there says. (Read as the pose of the last
    // frame, every fix was behind the car by up to one odometer period at its speed: 1.4 m
    // at 50 km/h with a 10 Hz odometer, a systematic error the fix noise does not have.)
    let v = DPP / 0.02 * 1.000_001; // one count per 20 ms frame: the pose is exact at each
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(5.0, v, 0.0);
    let last_frame = car.t_us + 1;
    car.t_us += 10_000;
    car.engine.handle(car.t_us, gyro(2500.0, 25.0));
    let cut_off = last_frame + 15_000;
    let (delta, heading) = car.engine.kin.since(1.0, cut_off);
    // driving north: the displacement from the cut-off to the pose is 15 ms of travel back
    assert!(
        (delta[1] + v * 0.015).abs() < 0.01 && delta[0].abs() < 1e-9 && heading.abs() < 1e-6,
        "{delta:?} {heading}"
    );
    // an output at the cut-off says the same
    let output = car.engine.estimate_at(cut_off).north_m - car.est().north_m;
    assert!((output + delta[1]).abs() < 1e-9, "{output} {delta:?}");
    // and an instant between two frames is interpolated, as before
    let (mid, _) = car.engine.kin.since(1.0, last_frame - 30_000);
    assert!((mid[1] - v * 0.03).abs() < 0.01, "{mid:?}");
    // a fix there: the distance since it counts from the cut-off, which the pose has not
    // reached yet (DR_DIAG says 0, not the 0.29 m back to it)
    car.t_us = cut_off;
    let (lat, lon) = at(0.0, car.distance + v * 0.015 - OFFSET);
    assert!(car.beacon(2, lat, lon).fixed);
    assert_eq!(car.est().distance_since_fix_m, 0.0);
    car.drive(1.0, v, 0.0);
    let since = car.est().distance_since_fix_m;
    assert!((since - v * (1.0 - 0.015)).abs() < DPP, "{since}");
}

#[test]
fn outputs_advance_smoothly_between_the_counts_of_a_pulse_counter() {
    // At 3 m/s the contract's counter (0.39 m a count, read every 20 ms) changes every
    // 131 ms: six frames of seven carry no motion. An output moves on from the last count
    // at the car's speed, so it is off the true position only by where the count fell in
    // its frame (up to 3 m/s x 20 ms = 0.06 m), not by the distance since the count (a
    // sawtooth of up to 0.33 m when extrapolating from the last frame).
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(10.0, 3.0, 0.0);
    let mut off = Vec::new();
    for _ in 0..100 {
        car.drive(0.02, 3.0, 0.0);
        let deadline = car.t_us + 10_000;
        let truth = car.distance + 3.0 * 0.01;
        off.push(car.engine.estimate_at(deadline).north_m - truth);
    }
    let spread =
        off.iter().cloned().fold(f64::MIN, f64::max) - off.iter().cloned().fold(f64::MAX, f64::min);
    assert!(
        spread < 0.08,
        "the outputs' offset from the truth varies by {spread} m"
    );
}

#[test]
fn reverse_counts_distance_backwards_without_turning_the_car() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(5.0, 5.0, 0.0);
    let forward = car.est().north_m;
    car.reverse = true;
    car.drive(2.0, 2.0, 0.0);
    let back = forward - car.est().north_m;
    assert!((back - 4.0).abs() < 0.5, "reversed {back} m");
    let h = car.est().heading_deg;
    assert!(h.abs() < 1e-6 || (h - 360.0).abs() < 1e-6, "{h}");
}

#[test]
fn a_stop_observes_the_bias_and_corrects_the_path_before_it() {
    let mut car = Car::new(&cfg());
    car.zero_mv = 2503.0; // 3 mV = 0.12 deg/s of false turn
    car.beacon(1, LAT0, LON0);
    car.drive(30.0, 10.0, 0.0);
    let before = car.est();
    assert!(
        before.east_m.abs() > 5.0,
        "the bias bends the path: {}",
        before.east_m
    );
    assert!(!before.zero_point_valid);
    car.stand(5.0);
    assert!(car.est().stopped);
    car.drive(0.1, 10.0, 0.0);
    let after = car.est();
    assert!(after.zero_point_valid);
    assert!(
        (after.zero_point_mv - 2503.0).abs() < 0.02,
        "{}",
        after.zero_point_mv
    );
    assert!(
        (after.yaw_bias_dps - 0.12).abs() < 1e-3,
        "{}",
        after.yaw_bias_dps
    );
    // smoothed and re-integrated with the observed bias, the straight is straight again
    assert!(
        after.east_m.abs() < 0.05,
        "east after correction {}",
        after.east_m
    );
    assert!(car.engine.take_corrected());
    assert!(!car.engine.take_corrected(), "Corrected is reported once");
    assert!(car.engine.counters().zero_point_measurements >= 1);
}

#[test]
fn between_two_stops_a_drifting_bias_is_smoothed_out() {
    let mut car = Car::new(&cfg());
    car.zero_mv = 2502.0;
    car.beacon(1, LAT0, LON0);
    car.stand(5.0);
    car.drive(0.5, 10.0, 0.0);
    assert!(car.est().zero_point_valid);
    // the zero point drifts 2 mV over a 60 s straight, linearly in time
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
    // the paper's interpolated zero point, as the smoother's special case
    assert!(
        corrected.abs() < 0.3,
        "smoothed bias keeps it straight: {corrected}"
    );
}

#[test]
fn a_gyro_louder_at_a_stop_than_configured_sets_the_angle_random_walk() {
    // configured: 0.005 deg/sqrt(s). This gyro's samples spread by 0.1 deg/s at 100 Hz
    // while the car stands: 0.1 x sqrt(0.01 s) = 0.01 deg/sqrt(s), and a moving car is no
    // quieter than a standing one
    let configured = cfg().filter.angle_random_walk_deg_per_sqrt_s;
    let (mut car, _) = Car::aligned_east();
    assert_eq!(car.engine.angle_random_walk(), (None, configured));
    car.stand_noisy(40.0, 0.1, &mut Normal(5));
    car.drive(10.0, 10.0, 0.0);
    let (measured, in_use) = car.engine.angle_random_walk();
    let measured = measured.expect("a 40 s stop measures the noise");
    assert!((measured / 0.01 - 1.0).abs() < 0.15, "{measured}");
    // the stretch since the last fix goes on with what it was integrated with (its
    // re-runs agree with it); the next fix starts one with the stops' noise
    assert_eq!(in_use, configured);
    car.beacon_at(3, car.pulses as f64 * DPP, 0.0);
    assert_eq!(car.engine.angle_random_walk().1, measured);
    assert!((car.engine.noise.arw - measured * DEG).abs() < 1e-12);
    // a quiet gyro (this test's readings are exact) leaves the configured value in use:
    // a moving car's road and drivetrain can only add to it
    let (mut quiet, _) = Car::aligned_east();
    quiet.stand(40.0);
    quiet.drive(10.0, 10.0, 0.0);
    quiet.beacon_at(3, quiet.pulses as f64 * DPP, 0.0);
    assert_eq!(quiet.engine.angle_random_walk(), (None, configured));
}

#[test]
fn a_stop_whose_correction_is_small_needs_no_re_run_and_lands_where_one_would() {
    // The same drive twice: two beacons align the heading, then turns both ways, a zero
    // point drifting with the warming case and six stops, and a third beacon at the end.
    // Once as the engine runs, once with the stretch re-run at every stop. The first stop
    // after the alignment corrects much and is re-run; the later ones barely move the
    // estimate and keep their first-order update. The two estimates agree to the
    // millimetre each such stop may leave, at the last stop and after the fix that re-runs
    // the whole stretch with every stop in it.
    let drive = |rerun_always: bool| {
        let mut car = Car::new(&cfg());
        if rerun_always {
            car.engine.noise.linear_update_m = 0.0;
        }
        car.zero_mv = 2502.0;
        car.beacon(1, LAT0, LON0);
        car.drive(20.0, 10.0, 0.0);
        car.beacon_at(2, 0.0, car.distance);
        for k in 0..6 {
            car.zero_mv += 0.3;
            car.temperature += 0.2;
            car.drive(15.0, 10.0, if k % 2 == 0 { 6.0 } else { -6.0 });
            car.stand(20.0);
        }
        car.drive(2.0, 10.0, 0.0);
        let at_stop = car.est();
        let c = car.engine.counters();
        let (linear, stops) = (c.linear_updates, c.zero_point_measurements);
        // the third unit, where the dead reckoning puts the car (the test compares the two
        // runs, not their accuracy)
        car.beacon_at(3, at_stop.east_m, at_stop.north_m);
        car.drive(0.5, 10.0, 0.0);
        (at_stop, car.est(), linear, stops)
    };
    let (fast, fast_fixed, linear, stops) = drive(false);
    let (exact, exact_fixed, none, _) = drive(true);
    assert_eq!(none, 0);
    assert!(
        linear >= 3 && linear < stops,
        "{linear} of {stops} stop observations without a re-run"
    );
    let allowed = 1e-3 * linear as f64;
    for (a, b) in [(&fast, &exact), (&fast_fixed, &exact_fixed)] {
        let moved = (a.east_m - b.east_m).hypot(a.north_m - b.north_m);
        assert!(moved < allowed, "{moved} m from the re-run's estimate");
        assert!((a.heading_deg - b.heading_deg).abs() < 1e-3);
        assert!((a.yaw_bias_dps - b.yaw_bias_dps).abs() < 1e-5);
        // (the radius to two thousandths: a first-order update's covariance was propagated
        // along the trajectory before it; 66.24 against 66.18 m at the last stop at
        // 86807b3, 65.10 against 65.02 m now that the fix at the second unit stays in the
        // stretch to the first stop)
        assert!(
            (a.error_radius_m - b.error_radius_m).abs() < 2e-3 * b.error_radius_m,
            "{} against {}",
            a.error_radius_m,
            b.error_radius_m
        );
    }
}

#[test]
fn a_standing_car_keeps_its_heading_and_its_buffers_bounded() {
    // a buffer of one minute (24,000 inputs at the 400 per second it is sized for) and
    // ten minutes of standing at 150 inputs per second: 90,000 would not fit
    let mut c = cfg();
    c.integration.buffer_minutes = 1.0;
    let mut car = Car::new(&c);
    car.zero_mv = 2510.0; // 10 mV off: 0.4 deg/s if it were integrated
    car.beacon(1, LAT0, LON0);
    car.stand(1.0);
    let h0 = car.est().heading_deg;
    car.stand(600.0);
    // frozen, but for the turn the bias made before the stop was seen (0.5 s without
    // pulses), which the stop's observation takes back
    let h = car.est().heading_deg;
    assert!(
        (h0 - 360.0).abs() < 0.3 && (h - 360.0).abs().min(h) < 0.001,
        "{h0} -> {h}"
    );
    // a standstill is observed in batches: the bias is known, the buffer bounded
    assert!(car.est().zero_point_valid);
    let buffered = car.engine.buffered_inputs();
    assert!(buffered > 0 && buffered <= 24_000, "{buffered}");
}

#[test]
fn two_beacons_align_the_heading() {
    // the engine starts believing north; the road really goes east. The car has stood
    // first: with the bias known, the chord is what limits the heading
    let mut car = Car::new(&cfg());
    car.stand(5.0);
    car.beacon(1, LAT0, LON0);
    car.drive(30.0, 10.0, 0.0);
    // the unit where the car is at the passage (the last count is up to one count behind)
    let travelled = car.distance;
    assert!(car.beacon_at(2, travelled, 0.0).fixed);
    let e = car.est();
    assert_eq!(e.mode, Mode::Aligned);
    assert!((e.heading_deg - 90.0).abs() < 0.05, "{}", e.heading_deg);
    let then = car.engine.estimate_at(car.t_us);
    assert!(
        (then.east_m - travelled - OFFSET).abs() < 0.05 && then.north_m.abs() < 0.05,
        "{} {}",
        then.east_m - travelled,
        then.north_m
    );
    // a 300 m chord between two 0.3 m fixes: the heading is known to about 0.1 deg
    assert!(e.heading_sigma_deg < 0.2, "{}", e.heading_sigma_deg);
    // the second fix's error area lies across and along the road on the map, not across
    // and along the heading the engine believed: across the road (north) the position is
    // as uncertain as the fix across the lane, along it (east) less
    let [ee, _, nn] = e.covariance_m2;
    assert!((nn.sqrt() - 0.3).abs() < 0.03, "{}", nn.sqrt());
    assert!(ee < 0.7 * nn, "{} {}", ee.sqrt(), nn.sqrt());
    // heading aligned: driving on goes east
    car.drive(10.0, 10.0, 0.0);
    assert!(car.est().north_m.abs() < 0.05);
    assert_eq!(car.engine.counters().heading_alignments, 1);
}

#[test]
fn a_counted_distance_is_read_to_one_count_along_the_road() {
    // the same drive east, its distance from a counter of DPP per pulse (the contract's)
    // and from a speed signal (no step)
    let drive = |step: Option<f64>| {
        let mut car = Car::new(&cfg());
        if let Some(s) = step {
            car.engine.set_odometer_step(s);
        }
        car.stand(5.0);
        car.beacon(1, LAT0, LON0);
        car.drive(30.0, 10.0, 0.0);
        let travelled = car.pulses as f64 * DPP;
        assert!(car.beacon_at(2, travelled, 0.0).fixed);
        car.drive(2.0, 10.0, 0.0);
        car.est().covariance_m2
    };
    let counted = drive(None);
    let integrated = drive(Some(0.0));
    // where the car is inside the pulse it is on is uniform: DPP^2 / 12 more along the
    // road (east) in the output, and at least as much again at the fix's cut-off
    let step = DPP * DPP / 12.0;
    assert!(
        counted[0] - integrated[0] >= step,
        "{counted:?} {integrated:?}"
    );
    assert!(
        counted[0] - integrated[0] < 3.0 * step,
        "{counted:?} {integrated:?}"
    );
    // across the road a count changes nothing
    assert!(
        (counted[2] - integrated[2]).abs() < 0.1 * step,
        "{counted:?} {integrated:?}"
    );
}

#[test]
fn a_short_baseline_starts_the_unaligned_frame_afresh() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(5.0, 10.0, 0.0);
    assert!(car.beacon_at(2, 50.0, 0.0).fixed);
    assert_eq!(car.est().mode, Mode::Fixed);
    assert_eq!(car.engine.counters().short_baselines, 1);
}

#[test]
fn a_loop_back_to_the_same_beacon_calibrates_the_sensitivity() {
    // unaligned, one unit: a full circle (12 deg/s for 30 s) comes back to it heading as it
    // left; a gyro 2.3 % less sensitive than nominal turned the estimate 8 deg short
    let mut car = Car::new(&cfg());
    car.sens = 24.434;
    car.stand(5.0); // the bias is observed first: only the scale is left for the loop
    car.drive(1.0, 8.0, 0.0);
    car.beacon(1, LAT0, LON0);
    car.drive(30.0, 8.0, 12.0);
    assert!(
        (car.est().heading_deg - 8.0).abs() < 0.3,
        "{}",
        car.est().heading_deg
    );
    car.beacon(1, LAT0, LON0);
    let e = car.est();
    let truth = 24.434 / 25.0 - 1.0;
    assert!(
        (e.yaw_scale_error - truth).abs() < 0.002,
        "scale {} vs {truth}",
        e.yaw_scale_error
    );
    assert!(
        (e.sensitivity_mv_per_dps - 24.434).abs() < 0.05,
        "{}",
        e.sensitivity_mv_per_dps
    );
    // the heading error the uncalibrated loop built up is taken out with it
    assert!(
        e.heading_deg < 0.3 || e.heading_deg > 359.7,
        "{}",
        e.heading_deg
    );
}

#[test]
fn successive_chords_teach_the_odometer_scale() {
    let mut car = Car::new(&cfg());
    car.dpp = DPP * 1.03; // the pulses are 3 % longer than configured
    car.beacon(1, LAT0, LON0);
    car.drive(40.0, 10.0, 0.0);
    // the map says 3 % farther than the pulses counted (the road goes east)
    let travelled = car.pulses as f64 * DPP * 1.03;
    assert!(car.beacon_at(2, travelled, 0.0).fixed);
    let e = car.est();
    assert!(
        (e.odometer_scale_error - 0.03).abs() < 0.002,
        "{}",
        e.odometer_scale_error
    );
    assert!((e.distance_per_pulse_m / DPP - 1.03).abs() < 0.002);
}

#[test]
fn an_implausible_beacon_is_rejected_and_two_that_agree_re_anchor() {
    let (mut car, _) = Car::aligned_east();
    car.drive(20.0, 10.0, 0.0);
    let before = car.est();
    // a unit 2 km away cannot be where the car is
    assert!(!car.beacon_at(99, 2000.0, 1500.0).fixed);
    assert_eq!(car.engine.counters().rejected_fixes, 1);
    let after = car.est();
    assert!((after.east_m - before.east_m).abs() < 1.0);
    // ... but if the next unit agrees with that one (its distance from it is what the car
    // drove), the estimate was wrong, not the beacons: start afresh there
    car.drive(20.0, 10.0, 0.0);
    assert!(car.beacon_at(98, 2000.0 + 200.0, 1500.0).fixed);
    assert_eq!(car.engine.counters().reanchors, 1);
    let e = car.est();
    assert_eq!(e.mode, Mode::Fixed);
    assert!((e.east_m - 2200.0).abs() < 1.0, "{}", e.east_m);
}

/// The gyro runs on, the odometer falls silent (its bus, its counter): the car is not taken
/// for standing, the radius takes the distance it may have gone, and the next fix is
/// accepted where the car is.
#[test]
fn a_silent_odometer_is_no_stop_and_its_unseen_distance_is_in_the_radius() {
    let (mut car, d) = Car::aligned_east();
    // a stop shows the bias: before the silence the radius is the fixes' and the heading's
    car.stand(5.0);
    car.drive(10.0, 10.0, 0.0);
    let before = car.est();
    let stops = car.engine.counters().zero_point_measurements;
    // 20 s of yaw rate alone (a gentle turn the odometer never sees), the car at 10 m/s
    for _ in 0..2000 {
        car.t_us += 10_000;
        car.engine.handle(car.t_us, gyro(2500.0 + 25.0 * 1.0, 25.0));
    }
    let e = car.engine.estimate_at(car.t_us);
    assert!(!e.stopped, "a silent odometer is no standstill");
    assert_eq!(car.engine.counters().zero_point_measurements, stops);
    // 20 s at 10 m/s and faster: 200 m at least, and the radius says so; so does the
    // state a gateway saves now
    assert!(e.error_radius_m > 200.0, "{}", e.error_radius_m);
    let saved = car.engine.persisted_state().position.unwrap();
    assert!(saved.error_radius_m > 200.0, "{}", saved.error_radius_m);
    assert!(before.error_radius_m < 50.0, "{}", before.error_radius_m);
    // a unit where the car really is (300 m on) is a fix, not an implausible one
    let east = d + 100.0 + 200.0;
    assert!(car.beacon_at(3, east, 0.0).fixed);
    assert_eq!(car.engine.counters().rejected_fixes, 0);
    assert_eq!(car.engine.counters().odometer_losses, 1);
    // the counter's restart when its frames resume is the same silence: one loss
    car.engine
        .handle(car.t_us, Input::OdometerLost { restarted: true });
    assert_eq!(car.engine.counters().odometer_losses, 1);
    let e = car.est();
    assert!((e.east_m - east).abs() < 2.0, "{}", e.east_m);
    // and when the odometer speaks again it counts from there: the radius is the heading's,
    // not the silence's
    let silent = car.engine.estimate_at(car.t_us).error_radius_m;
    car.drive(10.0, 10.0, 0.0);
    let e = car.engine.estimate_at(car.t_us);
    assert!(e.error_radius_m < 100.0, "{} {silent}", e.error_radius_m);
}

/// The yaw rate falls silent for 10 s while the car turns 90 deg left unseen: the heading's
/// uncertainty grows with the turn a car can make meanwhile, the radius covers the error
/// it leaves, and the next unit, where the car really is, is a fix.
#[test]
fn a_silent_yaw_rate_is_an_unknown_turn_in_the_heading_and_the_radius() {
    let (mut car, d) = Car::aligned_east();
    // a stop shows the bias: before the silence the heading is known to a few degrees
    car.stand(5.0);
    car.drive(10.0, 10.0, 0.0);
    let before = car.est();
    assert!(
        before.heading_sigma_deg < 5.0,
        "{}",
        before.heading_sigma_deg
    );
    // 10 s at 10 m/s turning 9 deg/s: a quarter circle of radius 63.7 m, the gyro silent
    car.silent_gyro(10.0, 10.0);
    let r = 10.0 / 9f64.to_radians();
    // the heading is lost: the gateway says it is not aligned, and its radius bounds any
    // turn about the last fix
    let during = car.est();
    assert_eq!(during.mode, Mode::Fixed);
    let sigma = car.engine.filter.sigma(PSI) / DEG;
    assert!(sigma > 90.0, "the filter's own heading sigma {sigma}");
    // then 10 s north, the gyro back (the engine still heads east)
    car.drive(10.0, 10.0, 0.0);
    let truth = [d + 100.0 + r, r + 100.0];
    let e = car.est();
    let error = error_m(&e, truth);
    assert!(error > 100.0, "the turn was unseen: {error}");
    assert!(e.error_radius_m > error, "{} <= {error}", e.error_radius_m);
    assert!(car.beacon_at(3, truth[0], truth[1]).fixed);
    assert_eq!(car.engine.counters().rejected_fixes, 0);
    assert_eq!(car.engine.counters().time_gaps, 1);
    // that fix started the unaligned frame afresh; the next unit aligns the heading
    assert_eq!(car.engine.counters().headings_lost, 1);
    assert_eq!(car.est().mode, Mode::Fixed);
    for k in 1..=2 {
        car.drive(20.0, 10.0, 0.0);
        let north = truth[1] + 200.0 * k as f64;
        let e = car.est();
        let error = error_m(&e, [truth[0], north]);
        assert!(error < e.error_radius_m, "{error} {}", e.error_radius_m);
        assert!(car.beacon_at(3 + k, truth[0], north).fixed);
    }
    let e = car.est();
    assert!(e.mode >= Mode::Aligned);
    let off = (e.heading_deg + 180.0).rem_euclid(360.0) - 180.0;
    assert!(off.abs() < 2.0, "heading {}", e.heading_deg);
    assert_eq!(car.engine.counters().rejected_fixes, 0);
}

/// The yaw rate falls silent for 20 s: the sensor's calibration walked and drifted all the
/// same, so when it speaks again the bias, its drift rate and the scale are as uncertain as
/// if every sample had been heard (to the drift rate's own walk within the silence, a
/// percent here).
#[test]
fn a_silent_yaw_rate_still_walks_the_calibration() {
    let (mut heard, _) = Car::aligned_east();
    let (mut unheard, _) = Car::aligned_east();
    // a stop shows the bias to a few thousandths of a deg/s: the walk is most of what follows
    for car in [&mut heard, &mut unheard] {
        car.stand(5.0);
        car.drive(1.0, 10.0, 0.0);
    }
    let known = heard.engine.filter.sigma(BIAS);
    heard.drive(20.01, 10.0, 0.0);
    unheard.silent_gyro(20.0, 10.0);
    unheard.drive(0.01, 10.0, 0.0);
    assert_eq!(heard.t_us, unheard.t_us);
    assert_eq!(unheard.engine.counters().time_gaps, 1);
    for (i, name) in [(BIAS, "bias"), (DRIFT, "drift rate"), (SCALE, "scale")] {
        let (h, u) = (heard.engine.filter.sigma(i), unheard.engine.filter.sigma(i));
        assert!(
            (u / h - 1.0).abs() < 0.02,
            "{name}: sigma {u} unheard, {h} heard"
        );
    }
    let walked = heard.engine.filter.sigma(BIAS);
    assert!(
        walked > 1.5 * known,
        "the bias sigma {walked} after the stop's {known}"
    );
}

/// The engine has no clock of its own: a drive is the same drive whenever its clock
/// started (a log's times are Unix ones, 1.7e15 us; a test's start at 1 s). A car that
/// never stops, its bias 0.2 deg/s off, east past a unit every 300 m: the walk's
/// sensitivity `dP/dq^2` of the bias is of the order of the time walked (an update or an
/// inflation may raise it a few times; it was the time since 1970 in a log, which a raised
/// walk then added to the covariance: a bias sigma of 9.5 deg/s after a fix).
#[test]
fn a_drive_is_the_same_whenever_its_clock_started() {
    let drive = |t0_us: i64| {
        let mut car = Car::new(&cfg());
        car.t_us = t0_us;
        car.zero_mv += 5.0;
        car.beacon(1, LAT0, LON0);
        for id in 2..=8 {
            car.drive(30.0, 10.0, 0.0);
            assert!(car.beacon_at(id, car.distance, 0.0).fixed, "unit {id}");
        }
        car.drive(10.0, 10.0, 0.0);
        let walked_s = (car.t_us - t0_us) as f64 * 1e-6;
        let d = car
            .engine
            .filter
            .walk_sensitivity(&car.engine.walk_sens, car.t_us);
        assert!(
            (0.0..=10.0 * walked_s).contains(&d[(BIAS, BIAS)]),
            "dP/dq^2 of the bias {} s after {walked_s} s",
            d[(BIAS, BIAS)]
        );
        car.est()
    };
    let (early, late) = (drive(1_000_000), drive(1_700_000_000_000_000));
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0);
    assert!(close(early.latitude_deg, late.latitude_deg));
    assert!(close(early.longitude_deg, late.longitude_deg));
    assert!(close(early.heading_deg, late.heading_deg));
    assert!(close(early.error_radius_m, late.error_radius_m));
    for (a, b) in early.calibration_sigma.iter().zip(&late.calibration_sigma) {
        assert!(close(*a, *b), "calibration sigma {a} early, {b} late");
    }
}

/// The whole bus falls silent for 10 s in a turn (neither yaw rate nor odometer): when the
/// gyro speaks again the heading has lost what a car can turn in 10 s, and the next fix
/// starts afresh.
#[test]
fn a_silent_bus_in_a_turn_loses_the_heading() {
    let (mut car, d) = Car::aligned_east();
    car.drive(10.0, 10.0, 0.0);
    // 10 s unseen: the quarter circle of radius 63.7 m
    car.silent_bus(10.0, 10.0);
    let r = 10.0 / 9f64.to_radians();
    car.drive(10.0, 10.0, 0.0);
    let e = car.est();
    assert_eq!(e.mode, Mode::Fixed, "the heading is lost");
    assert_eq!(car.engine.counters().time_gaps, 1);
    let truth = [d + 100.0 + r, r + 100.0];
    let error = error_m(&e, truth);
    assert!(e.error_radius_m > error, "{} <= {error}", e.error_radius_m);
    assert!(car.beacon_at(3, truth[0], truth[1]).fixed);
    assert_eq!(car.engine.counters().headings_lost, 1);
}

/// The bus silent for 10 s in a turn, and the odometer's frames come back before the
/// gyro's (a faster message, a yaw sensor still starting): the distance of the silence was
/// not seen, so the turn is bounded by its time, and the heading is lost all the same.
#[test]
fn a_silence_whose_odometer_resumes_first_still_loses_the_heading() {
    let (mut car, _) = Car::aligned_east();
    car.drive(10.0, 10.0, 0.0);
    car.silent_bus(10.0, 10.0);
    car.engine
        .handle(car.t_us, Input::OdometerLost { restarted: true });
    car.engine
        .handle(car.t_us + 1, Input::Odometer { metres: 0.1 });
    car.drive(1.0, 10.0, 0.0);
    assert!(car.engine.kin.heading_lost());
    assert_eq!(car.est().mode, Mode::Fixed);
}

/// A unit passed inside a silence of the whole bus (the receiver on a bus of its own): the
/// heading is lost then, and that fix starts afresh rather than update a heading that may
/// have turned round.
#[test]
fn a_fix_inside_a_silence_of_yaw_rate_and_odometer_starts_afresh() {
    let (mut car, d) = Car::aligned_east();
    car.drive(10.0, 10.0, 0.0);
    let r = 10.0 / 9f64.to_radians();
    car.silent_bus(10.0, 10.0);
    // the outputs in the silence say so already
    assert_eq!(car.engine.estimate_at(car.t_us).mode, Mode::Fixed);
    assert!(car.beacon_at(3, d + 100.0 + r, r).fixed);
    assert_eq!(car.engine.counters().headings_lost, 1);
    assert_eq!(car.est().mode, Mode::Fixed);
    assert_eq!(car.engine.counters().rejected_fixes, 0);
}

/// A heading lost far from where the frame began is bounded about the last fix, not about
/// the unit where the frame started kilometres back.
#[test]
fn a_lost_heading_is_bounded_about_the_last_fix() {
    let (mut car, d) = Car::aligned_east();
    for k in 1..=10 {
        car.drive(20.0, 10.0, 0.0);
        let east = d + car.pulses as f64 * DPP - d;
        assert!(car.beacon_at(2 + k, east, 0.0).fixed, "{k}");
    }
    car.silent_gyro(3.0, 10.0);
    let e = car.est();
    assert_eq!(e.mode, Mode::Fixed);
    // 30 m since the last fix: twice that, and the covariance's own
    assert!(e.error_radius_m < 200.0, "{}", e.error_radius_m);
    assert!(e.error_radius_m > 60.0, "{}", e.error_radius_m);
    // a state saved now says the same, and a gateway restarted from it resumes unaligned
    let saved = car.engine.persisted_state();
    let pos = saved.position.clone().unwrap();
    assert_eq!(pos.mode, 1);
    assert_eq!(pos.heading_sigma_deg, None);
    assert!((pos.error_radius_m - e.error_radius_m).abs() < 1e-9);
    let mut restarted = Engine::new(&cfg());
    restarted.restore(&saved, car.t_us);
    let back = restarted.estimate();
    assert_eq!(back.mode, Mode::Fixed);
    assert!(
        back.error_radius_m >= 0.99 * e.error_radius_m,
        "{}",
        back.error_radius_m
    );
}

/// A car that stood, then its odometer falls silent: it is no longer taken for standing
/// (it may have driven off), its yaw rate turns it again, and no stop is observed from a
/// car that may be turning.
#[test]
fn a_standing_car_whose_odometer_falls_silent_is_no_longer_standing() {
    let (mut car, _) = Car::aligned_east();
    car.stand(3.0);
    assert!(car.est().stopped);
    let heading = car.est().heading_deg;
    // 1 s of silence (max_gap_s), then 29 s more, turning left at 0.4 deg/s
    car.silent_odometer(1.2, 10.0, 0.4);
    let stops = car.engine.counters().zero_point_measurements;
    car.silent_odometer(28.8, 10.0, 0.4);
    assert!(!car.est().stopped);
    assert_eq!(car.engine.counters().zero_point_measurements, stops);
    // it turned 12 deg (left: the heading decreases), less the first second's
    let turned = (heading - car.est().heading_deg + 360.0) % 360.0;
    assert!((11.0..12.5).contains(&turned), "{turned}");
}

/// No motion input at all (the car's bus on another interface than configured): the
/// position is the last fix's, the radius grows at the top speed of any car, and every
/// unit passed is a fix.
#[test]
fn without_any_motion_input_every_beacon_is_a_fix_and_the_radius_grows() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.t_us += 14_000_000;
    let e = car.engine.estimate_at(car.t_us);
    // 14 s at up to 100 m/s: 1.4 km, and the radius says so
    assert!(e.error_radius_m > 1400.0, "{}", e.error_radius_m);
    assert!(car.beacon_at(2, 150.0, 60.0).fixed);
    car.t_us += 14_000_000;
    assert!(car.beacon_at(3, 300.0, 0.0).fixed);
    assert_eq!(car.engine.counters().rejected_fixes, 0);
}

/// A counter that bridges a silence (the contract's 16 bits do for minutes) gives the
/// distance back: it is taken, not refused as too long for one step.
#[test]
fn a_counter_that_bridges_a_silence_gives_its_distance_back() {
    let (mut car, d) = Car::aligned_east();
    car.drive(2.0, 20.0, 0.0);
    car.silent_odometer(8.0, 20.0, 0.0);
    car.bridging_increment();
    let e = car.est();
    let east = d + car.distance - 30.0 * 10.0;
    assert!((e.east_m - east).abs() < 2.0, "{} {east}", e.east_m);
    assert_eq!(car.engine.counters().invalid_inputs, 0);
    assert_eq!(car.engine.counters().odometer_losses, 0);
}

/// A fix finds the odometer silent, then the counter bridges the silence: only the part
/// of its increment after the fix is new (the fix already put the car where it was).
#[test]
fn after_a_fix_in_a_silence_a_bridging_increment_counts_only_its_part_after_it() {
    let (mut car, d) = Car::aligned_east();
    car.drive(2.0, 10.0, 0.0);
    car.silent_odometer(6.0, 10.0, 0.0);
    let at_fix = d + car.distance - 300.0;
    assert!(car.beacon_at(3, at_fix, 0.0).fixed);
    car.silent_odometer(0.5, 10.0, 0.0);
    car.bridging_increment();
    let e = car.est();
    // 5 m on from the unit, not the whole silence's 65 m
    assert!(
        (e.east_m - (at_fix + 5.0)).abs() < 1.5,
        "{}",
        e.east_m - at_fix
    );
}

/// A counter that restarted (or a speed signal's gap) loses the distance since its last
/// value: the position's uncertainty takes what the car may have gone meanwhile.
#[test]
fn a_lost_odometer_reading_widens_the_position_by_what_the_car_may_have_gone() {
    let (mut car, _) = Car::aligned_east();
    car.drive(5.0, 10.0, 0.0);
    let before = car.engine.filter.p[(E, E)] + car.engine.filter.p[(N, N)];
    // 3 s after the last odometer input: 10 m/s x 3 s + 10 m/s^2 x 9 s^2 / 2 = 75 m (2 sigma)
    car.t_us += 3_000_000;
    car.engine
        .handle(car.t_us, Input::OdometerLost { restarted: true });
    let after = car.engine.filter.p[(E, E)] + car.engine.filter.p[(N, N)];
    let sigma = noise::unseen_travel_sigma(10.0, 3.0);
    assert!((sigma - 37.5).abs() < 0.5, "{sigma}");
    let added = after - before;
    assert!(
        (added / (2.0 * sigma * sigma) - 1.0).abs() < 0.01,
        "{added}"
    );
}

#[test]
fn a_passage_without_position_is_unusable_and_the_table_stands_in() {
    let mut car = Car::new(&cfg());
    let passage = Input::BeaconPassage {
        beacon_id: 5,
        detection_delay_s: 0.01,
    };
    assert!(!car.engine.handle(car.t_us, passage).fixed);
    assert_eq!(car.engine.counters().unusable_passages, 1);
    let mut c = cfg();
    c.beacons.table.push(crate::config::BeaconEntry {
        id: 5,
        latitude_deg: LAT0,
        longitude_deg: LON0,
    });
    let mut car = Car::new(&c);
    assert!(car.engine.handle(car.t_us, passage).fixed);
    assert_eq!(car.est().mode, Mode::Fixed);
}

#[test]
fn the_detection_delay_places_the_fix_in_the_past() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(2.0, 10.0, 0.0);
    // straight north, 98 m in: the car passed a unit at 100 m half a second ago (5 m back)
    car.drive(8.3, 10.0, 0.0);
    let (lat, lon) = at(0.0, 100.0);
    car.beacon_delayed(2, lat, lon, 0.5);
    let e = car.est();
    // unaligned (the chord is straight north, the frame's own guess): 100 + 5 m
    assert!((e.north_m - (105.0 + OFFSET)).abs() < 0.3, "{}", e.north_m);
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
fn non_finite_and_absurd_inputs_are_counted_and_change_nothing() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    car.drive(5.0, 10.0, 0.0);
    let before = car.est();
    for input in [
        Input::YawRate {
            deg_s: f64::NAN,
            temperature_c: Some(25.0),
        },
        Input::YawRate {
            deg_s: 0.0,
            temperature_c: Some(f64::INFINITY),
        },
        Input::Odometer { metres: f64::NAN },
        Input::Odometer { metres: 1e9 },
        Input::BeaconLatitude {
            beacon_id: 3,
            latitude_deg: 91.0,
        },
        Input::BeaconPassage {
            beacon_id: 1,
            detection_delay_s: f64::NAN,
        },
    ] {
        car.engine.handle(car.t_us, input);
    }
    assert_eq!(car.engine.counters().invalid_inputs, 6);
    assert_eq!(car.est(), before);
}

#[test]
fn the_radius_is_the_covariance_s_once_aligned_and_a_bound_before() {
    let mut car = Car::new(&cfg());
    car.beacon(1, LAT0, LON0);
    let r0 = car.est().error_radius_m;
    // the fix's own error: 0.3 m across, 0.12 m along
    assert!((0.5..0.9).contains(&r0), "{r0}");
    car.drive(10.0, 10.0, 0.0);
    // unaligned: the chord may point anywhere, up to twice the distance off
    let e = car.est();
    let d = e.north_m - OFFSET;
    assert!(e.error_radius_m >= 2.0 * d, "{} vs {d}", e.error_radius_m);
    car.drive(20.0, 10.0, 0.0);
    let travelled = car.pulses as f64 * DPP;
    car.beacon_at(2, 0.0, travelled);
    let e = car.est();
    let [pee, pen, pnn] = e.covariance_m2;
    assert!((e.error_radius_m - radius::radius95(pee, pen, pnn)).abs() < 1e-12);
    let r1 = e.error_radius_m;
    car.drive(30.0, 10.0, 0.0);
    let r2 = car.est().error_radius_m;
    assert!(r1 < 1.0 && r2 > r1, "{r1} {r2}");
}

#[test]
fn the_uncorrected_baseline_keeps_its_calibration_and_its_honesty() {
    let c = cfg().uncorrected();
    let mut car = Car::new(&c);
    car.zero_mv = 2503.0;
    car.beacon(1, LAT0, LON0);
    car.stand(5.0);
    car.drive(30.0, 10.0, 0.0);
    let e = car.est();
    // no stop correction, no learning: the nominal zero point ...
    assert_eq!(e.zero_point_mv, 2500.0);
    assert!(!e.zero_point_valid);
    // ... but its uncertainty is in the covariance (a consider state)
    let mut learnt = Car::new(&cfg());
    learnt.beacon(1, LAT0, LON0);
    learnt.drive(30.0, 10.0, 0.0);
    assert!(e.error_radius_m >= 0.99 * learnt.est().error_radius_m);
}

/// A yaw rate from two wheels' speeds: tyres of unequal size read a turn proportional to
/// the speed (here 0.014 deg/s per m/s; the RAV4's rear wheels read -0.014), and exactly
/// zero at rest.
/// With the speed as the bias's regressor the filter learns that coefficient from the fixes
/// on a straight road driven at two speeds; a constant bias cannot follow it.
#[test]
fn unequal_tyres_are_learnt_as_a_bias_per_unit_of_speed() {
    const KAPPA: f64 = 0.014; // deg/s per m/s
    // east along a straight road: 10 m/s, then 20, then 10 again, a unit every leg
    let legs = [
        (30.0, 10.0),
        (20.0, 20.0),
        (30.0, 10.0),
        (20.0, 20.0),
        (30.0, 10.0),
    ];
    let run = |per_speed: bool| {
        let mut engine = Engine::new(&cfg());
        if per_speed {
            engine.set_speed_proportional_bias(0.1);
        }
        let (mut t, mut east) = (1_000_000i64, 0.0);
        let feed = |engine: &mut Engine, secs: f64, speed: f64, t: &mut i64, east: &mut f64| {
            for _ in 0..(secs * 100.0).round() as i64 {
                *t += 10_000;
                let yaw = Input::YawRate {
                    deg_s: KAPPA * speed,
                    temperature_c: None,
                };
                engine.handle(*t, yaw);
                engine.handle(
                    *t + 1,
                    Input::Odometer {
                        metres: speed * 0.01,
                    },
                );
                *east += speed * 0.01;
            }
        };
        // at rest the wheels read no turn: the zero point is 0
        feed(&mut engine, 5.0, 0.0, &mut t, &mut east);
        let fix = |engine: &mut Engine, id: u16, t: i64, east: f64| {
            let (lat, lon) = at(east - OFFSET, 0.0);
            engine.handle(
                t,
                Input::BeaconLatitude {
                    beacon_id: id,
                    latitude_deg: lat,
                },
            );
            engine.handle(
                t,
                Input::BeaconLongitude {
                    beacon_id: id,
                    longitude_deg: lon,
                },
            );
            engine.handle(
                t,
                Input::BeaconPassage {
                    beacon_id: id,
                    detection_delay_s: 0.0,
                },
            );
        };
        fix(&mut engine, 1, t, east);
        let mut before = Vec::new();
        for (k, &(secs, speed)) in legs.iter().enumerate() {
            feed(&mut engine, secs, speed, &mut t, &mut east);
            let e = engine.estimate();
            let (te, tn) = (east, 0.0);
            before.push((e.east_m - te).hypot(e.north_m - tn));
            fix(&mut engine, 2 + k as u16, t, east);
        }
        (before, engine)
    };
    let (learnt, mut engine) = run(true);
    let e = engine.estimate();
    // after the fixes the yaw rate's "bias" is the coefficient times the speed now (10 m/s)
    assert!(
        (e.yaw_bias_dps - KAPPA * 10.0).abs() < 0.01,
        "bias at 10 m/s {:.4} deg/s",
        e.yaw_bias_dps
    );
    let (constant, _) = run(false);
    // the legs after the speed changed twice: the coefficient is known
    for k in 3..legs.len() {
        assert!(
            learnt[k] < 1.0 && learnt[k] < 0.5 * constant[k],
            "leg {k}: {:.2} m with the speed regressor, {:.2} m with a constant bias ({learnt:?} / {constant:?})",
            learnt[k],
            constant[k]
        );
    }
    // backing out at 2 m/s, the wheels' rate (turned round by the mapping) reads the tyres'
    // turn for a speed of -2 m/s: the regressor is the signed speed
    let t0 = 1_000_000_000;
    for k in 0..300 {
        let t = t0 + k * 10_000;
        let yaw = Input::YawRate {
            deg_s: -KAPPA * 2.0,
            temperature_c: None,
        };
        engine.handle(t, yaw);
        engine.handle(t + 1, Input::Odometer { metres: -0.02 });
    }
    let back = engine.estimate();
    assert!(
        (back.yaw_bias_dps + KAPPA * 2.0).abs() < 0.005,
        "bias backing out at 2 m/s {:.4} deg/s",
        back.yaw_bias_dps
    );
    // saved and restored with the same meaning; a gateway whose yaw rate has another
    // source starts that coefficient from its own prior
    let saved = engine.persisted_state();
    let c = saved.calibration.as_ref().unwrap();
    assert!(c.bias_per_speed && (c.temperature_coefficient_dps_per_c - KAPPA).abs() < 0.002);
    let mut wheels = Engine::new(&cfg());
    wheels.set_speed_proportional_bias(0.1);
    wheels.restore(&saved, 0);
    let kept = wheels.persisted_state().calibration.unwrap();
    assert_eq!(
        kept.temperature_coefficient_dps_per_c,
        c.temperature_coefficient_dps_per_c
    );
    let mut gyro_car = Engine::new(&cfg());
    gyro_car.restore(&saved, 0);
    let other = gyro_car.persisted_state().calibration.unwrap();
    assert!(!other.bias_per_speed && other.reference_temperature_c.is_none());
    assert!((other.temperature_coefficient_dps_per_c - 0.9 / 25.0).abs() < 1e-9);
    // the zero point and scale learnt of the wheels are not the gyro's either
    assert_eq!((other.yaw_bias_dps, other.yaw_scale_error), (0.0, 0.0));
    assert!(
        (other.covariance[0].sqrt() - cfg().filter.bias_sigma_dps).abs() < 1e-9,
        "the bias starts from its prior: {}",
        other.covariance[0].sqrt()
    );
    wheels.restore(&gyro_car.persisted_state(), 0);
    let back = wheels.persisted_state().calibration.unwrap();
    assert!(back.bias_per_speed && back.temperature_coefficient_dps_per_c == 0.0);
}

#[test]
fn persisted_state_round_trips_and_a_discarded_position_waits_for_a_beacon() {
    let mut car = Car::new(&cfg());
    car.zero_mv = 2503.0;
    car.beacon(1, LAT0, LON0);
    car.stand(5.0);
    car.drive(10.0, 10.0, 0.0);
    let saved = car.engine.persisted_state();
    assert!((saved.zero_point_mv - 2503.0).abs() < 0.02);
    let c = saved
        .calibration
        .as_ref()
        .expect("the filter's calibration");
    assert!((c.yaw_bias_dps - 0.12).abs() < 1e-3 && c.covariance.len() == 25);
    // through its serialisation, as the gateway saves it
    let text = serialised(&saved);
    assert!(text.contains("yaw_bias_dps"));
    let saved: PersistedState = toml::from_str(&text).expect("what was written reads back");

    // parked: kept
    let mut e = Engine::new(&cfg());
    e.restore(&saved, 0);
    e.handle(10_000, Input::Odometer { metres: 0.0 });
    let est = e.estimate();
    assert_eq!(est.mode, Mode::Fixed);
    assert!((est.north_m - car.est().north_m).abs() < 0.01);
    assert!(
        (est.zero_point_mv - 2503.0).abs() < 0.02,
        "{}",
        est.zero_point_mv
    );
    // time passed while off: the bias is a prediction base, not a measurement
    assert!(!est.zero_point_valid);

    // moved while off (the node's odometer proof failed): discarded
    let mut e = Engine::new(&cfg());
    e.restore(&saved, 0);
    e.discard_restored_position();
    assert_eq!(e.estimate().mode, Mode::NoPosition);
    assert_eq!(e.counters().restored_positions_discarded, 1);
}

/// The gyro's noise the stops measured survives a restart (a drive without stops would
/// never measure it again), and goes with its yaw-rate source.
#[test]
fn the_measured_noise_survives_a_restart() {
    let (mut car, _) = Car::aligned_east();
    car.stand_noisy(40.0, 0.1, &mut Normal(9));
    car.drive(1.0, 10.0, 0.0);
    let (measured, _) = car.engine.angle_random_walk();
    let measured = measured.expect("measured");
    let saved = car.engine.persisted_state();
    let (back, e) = saved_and_restored(&saved, "angle_random_walk_deg_per_sqrt_s");
    let (restored, in_use) = e.angle_random_walk();
    assert!((restored.unwrap() - measured).abs() < 1e-9);
    assert!((in_use - measured).abs() < 1e-9, "used from the restart on");
    // another yaw-rate source (two wheels' speeds) starts from the configuration
    let configured = cfg().filter.angle_random_walk_deg_per_sqrt_s;
    assert_eq!(
        restored_from_wheels(&back).angle_random_walk(),
        (None, configured)
    );
}

/// A state file whose numbers are finite but no filter's (written by something else, or
/// damaged) leaves the calibration at its priors rather than in the filter: the estimate
/// and its covariance stay finite and the stops and fixes still work.
#[test]
fn an_implausible_saved_calibration_is_not_restored() {
    let (mut car, _) = Car::aligned_east();
    car.stand(20.0);
    car.drive(10.0, 10.0, 0.0);
    let good = car.engine.persisted_state();
    let prior = Engine::new(&cfg()).persisted_state().calibration.unwrap();
    type Spoil = fn(&mut PersistedCalibration);
    let cases: [(&str, Spoil); 6] = [
        ("a sensor at 1e300 degC", |c| {
            c.reference_temperature_c = Some(1e300)
        }),
        ("a drift of 0.01 deg/s per s (100 sigma)", |c| {
            c.bias_drift_dps_per_s = 0.01
        }),
        ("a temperature coefficient 1 deg/s per degC", |c| {
            c.temperature_coefficient_dps_per_c = 1.0
        }),
        ("a bias of 60 deg/s", |c| c.yaw_bias_dps = 60.0),
        ("a covariance that is not positive definite", |c| {
            c.covariance[1] = 1e3;
            c.covariance[5] = 1e3;
        }),
        ("an asymmetric covariance", |c| c.covariance[1] += 1e-3),
    ];
    for (what, spoil) in cases {
        let mut bad = good.clone();
        spoil(bad.calibration.as_mut().unwrap());
        let mut e = Engine::new(&cfg());
        e.restore(&bad, 0);
        let c = e.persisted_state().calibration.unwrap();
        assert!(
            c.covariance.iter().all(|v| v.is_finite()),
            "{what}: {:?}",
            c.covariance
        );
        let covariance_case = what.contains("covariance");
        if covariance_case {
            // the means are plausible: kept, with the prior's uncertainty
            assert_eq!(
                c.yaw_bias_dps,
                good.calibration.as_ref().unwrap().yaw_bias_dps
            );
            assert!(
                (c.covariance[6] - prior.covariance[6]).abs() < 1e-12,
                "{what}: the drift's prior variance"
            );
        } else {
            assert!(
                (c.bias_drift_dps_per_s, c.temperature_coefficient_dps_per_c)
                    == (
                        prior.bias_drift_dps_per_s,
                        prior.temperature_coefficient_dps_per_c
                    )
                    && c.reference_temperature_c.is_none_or(|t| t.abs() < 1e3),
                "{what}: {c:?}"
            );
        }
    }
    // a gyro's learnt drift is far out of the prior of two wheels (none): the file is
    // still the gyro's, and its yaw-rate calibration is reset as another source's
    let mut drifting = good.clone();
    let sigma = cfg().filter.bias_drift_sigma_dps_per_s;
    drifting.calibration.as_mut().unwrap().bias_drift_dps_per_s = 3.0 * sigma;
    let mut gyro = Engine::new(&cfg());
    gyro.restore(&drifting, 0);
    let restored = gyro.persisted_state().calibration.unwrap();
    assert_eq!(
        restored.bias_drift_dps_per_s,
        3.0 * sigma,
        "3 sigma: the gyro's"
    );
    let wheels = restored_from_wheels(&drifting)
        .persisted_state()
        .calibration
        .unwrap();
    assert!(wheels.bias_per_speed);
    assert_eq!(
        (wheels.yaw_bias_dps, wheels.bias_drift_dps_per_s),
        (0.0, 0.0)
    );
    assert_eq!(
        wheels.odometer_scale_error,
        good.calibration.as_ref().unwrap().odometer_scale_error,
        "the odometer is the same"
    );
    // the good one is restored as saved
    let mut e = Engine::new(&cfg());
    e.restore(&good, 0);
    let c = e.persisted_state().calibration.unwrap();
    let g = good.calibration.as_ref().unwrap();
    assert_eq!(
        (c.yaw_bias_dps, c.bias_drift_dps_per_s, c.yaw_scale_error),
        (g.yaw_bias_dps, g.bias_drift_dps_per_s, g.yaw_scale_error)
    );
}

/// `saved` through its serialisation (which names `key`) and restored into a new engine.
fn saved_and_restored(saved: &PersistedState, key: &str) -> (PersistedState, Engine) {
    let text = serialised(saved);
    assert!(text.contains(key), "{text}");
    let back: PersistedState = toml::from_str(&text).unwrap();
    let mut e = Engine::new(&cfg());
    e.restore(&back, 0);
    (back, e)
}

/// `saved` restored into an engine whose yaw rate comes from two wheels' speeds.
fn restored_from_wheels(saved: &PersistedState) -> Engine {
    let mut wheels = Engine::new(&cfg());
    wheels.set_speed_proportional_bias(0.1);
    wheels.restore(saved, 0);
    wheels
}

/// A car whose gyro bias wanders `times` as fast as configured (at every 100 Hz sample),
/// driving a minute and standing 20 s, `stops` times; the white noise 0.05 deg/s a sample.
fn wandering(car: &mut Car, times: f64, stops: usize, seed: u64) {
    let step = times * cfg().filter.bias_random_walk_dps_per_sqrt_s * 0.01_f64.sqrt();
    let (mut walk, mut white) = (Normal(seed), Normal(seed + 1000));
    let mut bias = 0.0;
    let mut reading = || {
        bias += step * walk.draw();
        bias + 0.05 * white.draw()
    };
    for _ in 0..stops {
        car.drive_reading(60.0, 10.0, &mut reading);
        car.drive_reading(20.0, 0.0, &mut reading);
    }
}

/// The stops show a walk five times the configured one: the filter takes it up at the stop
/// that shows it (the stretch ends there), not at the next fix, which may be a loop of
/// signal stops away: here there is none in the 400 s, and no stretch ended otherwise.
#[test]
fn a_faster_walk_is_taken_up_at_the_stop_that_shows_it() {
    let configured = cfg().filter.bias_random_walk_dps_per_sqrt_s;
    let (mut car, _) = Car::aligned_east();
    let fixes = car.engine.counters().fixes;
    wandering(&mut car, 5.0, 5, 3);
    assert_eq!(car.engine.counters().fixes, fixes);
    assert_eq!(car.engine.counters().buffer_restarts, 0);
    let (shown, in_use) = car.engine.bias_random_walk();
    assert!(shown.is_some(), "the stops showed a faster walk");
    assert!(
        in_use > 2.0 * configured,
        "{} x configured",
        in_use / configured
    );
}

#[test]
fn a_bias_walk_the_stops_showed_survives_a_restart() {
    let configured = cfg().filter.bias_random_walk_dps_per_sqrt_s;
    let (mut car, _) = Car::aligned_east();
    wandering(&mut car, 5.0, 12, 3);
    let (shown, in_use) = car.engine.bias_random_walk();
    let shown = shown.expect("the stops showed a faster walk");
    // twelve stops know the walk to some 20 %
    assert!(
        (0.6..1.6).contains(&(shown / (5.0 * configured))),
        "{} x configured",
        shown / configured
    );
    // what the stops before the last showed is in use (the last one's from the next stretch)
    assert!(
        in_use > 2.5 * configured,
        "{} x configured",
        in_use / configured
    );
    let saved = car.engine.persisted_state();
    let (back, e) = saved_and_restored(&saved, "bias_walk_stops");
    let saved_stops = &back.calibration.as_ref().unwrap().bias_walk_stops;
    assert_eq!(saved_stops.len(), 12, "every stop's evidence");
    // in (deg/s)^2 and s
    let (a, g, y2) = car.engine.bias_walk.evidence().last().unwrap();
    let [sa, sg, sy2] = saved_stops[11];
    assert!((sa / (a / (DEG * DEG)) - 1.0).abs() < 1e-12);
    assert!((sy2 / (y2 / (DEG * DEG)) - 1.0).abs() < 1e-12);
    assert_eq!(sg, g);
    let (restored, in_use) = e.bias_random_walk();
    assert!((restored.unwrap() / shown - 1.0).abs() < 1e-9);
    assert!(
        (in_use / shown - 1.0).abs() < 1e-9,
        "used from the restart on"
    );
    // the next drive's stops add to them: a bias that wanders as configured (here a
    // little slower) keeps the saved walk while the saved stops are among the latest 64,
    // and the configured one is back once the latest are all this drive's. (Its true bias
    // starts again from 0, some 0.15 deg/s from where the first drive's ended: the restart's
    // bias uncertainty, noise::RESTART_BIAS_SIGMA_RAD_S, takes it, and that first stop
    // counts as little as that variance says.)
    let mut next = Car::new(&cfg());
    next.engine = e;
    wandering(&mut next, 0.8, 20, 4);
    assert!(next.engine.bias_random_walk().0.is_some());
    wandering(&mut next, 0.8, 44, 5);
    assert_eq!(next.engine.bias_random_walk(), (None, configured));
    // another yaw-rate source (two wheels' speeds) starts from the configuration
    assert_eq!(
        restored_from_wheels(&back).bias_random_walk(),
        (None, configured)
    );
}

/// The persisted state as the gateway serialises it (serde through `toml`, the core's one
/// serialisation dependency, proves the derive without pulling in `serde_json`).
/// The persisted state as text, through its serde form (TOML here; the gateway writes the
/// same form as JSON).
fn serialised(p: &PersistedState) -> String {
    toml::to_string(p).expect("the persisted state serialises")
}

#[test]
fn a_coarse_yaw_rate_signal_at_a_stop_claims_no_more_than_its_step() {
    // a car's yaw-rate signal in steps of 0.244 deg/s (the RAV4's), noise-free at rest:
    // a true bias of 0.35 deg/s reads 0.244 in every sample of the stop
    let stop = |step_known: bool| {
        let mut car = Car::new(&cfg());
        let q = 0.244;
        if step_known {
            car.engine.set_yaw_rate_step(q);
        }
        let bias = 0.35;
        // 30 s: observed in batches of 10 s
        car.stand_reading((bias / q).floor() * q, 30.0);
        let e = car.est();
        assert!(car.engine.counters().zero_point_measurements >= 2);
        assert!(!step_known || car.est().zero_point_valid);
        ((e.yaw_bias_dps - bias).abs(), e.calibration_sigma[0])
    };
    // (with the step known, such a zero point is as valid as it gets: ZeroPointValid)
    let (error, sigma) = stop(true);
    // the mean is 0.106 deg/s off; the step's uniform error is 0.244 / sqrt(12) = 0.070
    assert!(error > 0.1, "{error}");
    assert!(
        sigma > 0.06 && error < 2.0 * sigma,
        "{error} vs sigma {sigma}"
    );
    // had the filter believed the samples' spread (none) it would claim the floor
    let (_, blind) = stop(false);
    assert!(blind < 0.01, "{blind}");
}

#[test]
fn a_coarse_signal_still_rejects_a_stop_that_reads_far_from_the_bias() {
    // once stops have taken the bias to the step's floor they add no information, but
    // they are still tested with the reading's own noise: a stop 1.5 deg/s off (a ferry,
    // a sensor fault) is rejected, not absorbed
    let mut car = Car::new(&cfg());
    car.engine.set_yaw_rate_step(0.244);
    car.stand_reading(0.244, 30.0);
    assert_eq!(car.engine.counters().zero_point_rejected, 0);
    // drive on a little (the gyro reading its bias), then stand again
    car.zero_mv = 2500.0 + 0.244 * car.sens;
    car.drive(5.0, 10.0, 0.0);
    car.stand_reading(0.244 + 1.5, 12.0);
    assert!(car.engine.counters().zero_point_rejected >= 1);
    assert!(
        (car.est().yaw_bias_dps - 0.244).abs() < 0.05,
        "{}",
        car.est().yaw_bias_dps
    );
}
