//! The dead-reckoning engine: the paper's method as a pure, deterministic state machine.
//!
//! Inputs are layout-free sensor events ([`Input`]: pulse counter, gyro voltage and
//! temperature, beacon pages and passages) with a time in microseconds; the engine has no
//! clock, no I/O and no knowledge of CAN. [`Engine::estimate`] reads the current estimate.
//!
//! How a drive is processed:
//! - **Integration** ([`State::apply`]): heading from the gyro rate
//!   `(voltage - zero point) / sensitivity` over the time between samples; position from
//!   the pulse-count delta (16-bit wrap, reverse counts backwards) times the distance per
//!   pulse, along the heading at the middle of the pulse interval.
//! - **Stops** (`stopped`): no pulse for `stop.no_pulse_time_s`. While standing the
//!   heading is frozen (a standing car does not turn) and the gyro samples after the
//!   settling time are collected; when the car moves again they give a zero-point
//!   measurement.
//! - **Retrospective correction** (event sourcing): the engine keeps a snapshot of its
//!   state at the end of the previous stop and every input since (bounded by
//!   `integration.buffer_minutes`). When a new stop is measured it rewinds to the snapshot
//!   and re-applies the inputs with the zero point interpolated linearly between the two
//!   measurements: the estimate jumps to the corrected one (DR_STATUS.Corrected).
//! - **Beacons** (`State::passage`): fix, plausibility gate, sensitivity calibration on
//!   a second passage of the same unit, heading alignment from two different units.
//! - **Accuracy** ([`accuracy`]): a small error-propagation model gives the 95 % radius.

pub mod accuracy;
pub mod beacons;
pub mod zero_point;

use crate::config::Config;
use crate::geo::LocalFrame;
use accuracy::Accuracy;
use beacons::{PageStore, Passage, Passages};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};
use zero_point::{Measurement, StopWindow, ZeroPoint};

const DEG: f64 = PI / 180.0;
/// No car is faster: a larger pulse delta per time is a sensor reset, not distance.
const MAX_SPEED_MPS: f64 = 100.0;
/// Time constant of the temperature smoothing (the sensor has 0.01 degC steps and noise).
const TEMPERATURE_TAU_S: f64 = 2.0;
/// The reported speed is the distance between the pulse-count changes of this window,
/// over their time difference (a 20 ms frame holds only a fraction of a pulse at low speed).
const SPEED_WINDOW_US: i64 = 1_000_000;
/// Heading of the car in its lane at a passage, 1 sigma (rad): the lane wander that makes
/// the heading closure of a loop noisy.
const PASSAGE_HEADING_SIGMA_RAD: f64 = 0.6 * DEG;
/// Heading-alignment model error per 180 deg of turn on the chord path (1 sigma, rad).
const CURVED_CHORD_SIGMA_RAD: f64 = 0.6 * DEG;
/// Positions kept for the detection-delay correction (50 Hz pulses: 10 s, more than the
/// longest DetectionDelay of 6.55 s).
const HISTORY: usize = 512;
/// Inputs per second the re-integration buffer is sized for (the contract's 150/s, with
/// room for beacon pages and a faster bus).
const MAX_INPUT_RATE_HZ: f64 = 400.0;

/// One sensor event, independent of any frame layout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Input {
    /// Measured yaw rate, deg/s, positive counter-clockwise (left), before the
    /// estimator's bias and scale; the sensor temperature if it reports one.
    YawRate {
        deg_s: f64,
        temperature_c: Option<f64>,
    },
    /// Distance travelled since the previous odometer input, metres, measured with the
    /// nominal distance per count (before the estimator's scale); negative while
    /// reversing. Sent for every odometer frame, 0.0 while standing (that is how a stop
    /// is seen).
    Odometer { metres: f64 },
    /// A roadside unit's surveyed latitude (BEACON_INFO page 0).
    BeaconLatitude { beacon_id: u16, latitude_deg: f64 },
    /// ... and longitude (page 1).
    BeaconLongitude { beacon_id: u16, longitude_deg: f64 },
    /// The receiver passed directly below a unit `detection_delay_s` before this event.
    BeaconPassage {
        beacon_id: u16,
        detection_delay_s: f64,
    },
}

/// DR_STATUS.Mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Serialize, Deserialize)]
pub enum Mode {
    #[default]
    NoPosition = 0,
    /// Position fixed by one beacon, heading not yet aligned.
    Fixed = 1,
    /// Heading aligned by two beacons.
    Aligned = 2,
    /// Aligned and gyro sensitivity calibrated.
    Calibrated = 3,
}

/// What one input changed, for the output schedule.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Outcome {
    /// A beacon fix was applied: outputs go out at once.
    pub fixed: bool,
}

/// The current estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub mode: Mode,
    pub east_m: f64,
    pub north_m: f64,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    /// Clockwise from true north, [0, 360).
    pub heading_deg: f64,
    pub speed_mps: f64,
    /// 95 % radius (m); infinite without a position.
    pub error_radius_m: f64,
    pub stopped: bool,
    pub zero_point_valid: bool,
    pub sensitivity_valid: bool,
    pub distance_since_fix_m: f64,
    pub zero_point_mv: f64,
    pub sensitivity_mv_per_dps: f64,
    pub distance_per_pulse_m: f64,
}

/// What the engine rejected, corrected or noticed (all visible in diagnostics).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EngineCounters {
    pub fixes: u64,
    pub rejected_fixes: u64,
    pub unusable_passages: u64,
    pub reanchors: u64,
    pub heading_alignments: u64,
    pub short_baselines: u64,
    pub sensitivity_calibrations: u64,
    pub sensitivity_rejected: u64,
    pub zero_point_measurements: u64,
    pub zero_point_rejected: u64,
    pub retro_corrections: u64,
    pub buffer_restarts: u64,
    pub time_backwards: u64,
    pub time_gaps: u64,
    pub invalid_inputs: u64,
    pub restored_positions_discarded: u64,
}

/// What survives a restart (serialised by the gateway's persistence).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PersistedState {
    /// The zero point in use at save time (as in DR_CALIBRATION) ...
    pub zero_point_mv: f64,
    /// ... and the gyro temperature it holds at (the restore predicts from there).
    #[serde(default)]
    pub zero_point_temperature_c: Option<f64>,
    pub zero_point_valid: bool,
    /// (temperature degC, zero point mV) pairs measured at stops, oldest first.
    pub temperature_zero_points: Vec<(f64, f64)>,
    pub sensitivity_mv_per_dps: f64,
    pub sensitivity_valid: bool,
    pub distance_per_pulse_m: f64,
    /// Last position; `None` when no position was known.
    pub position: Option<PersistedPosition>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PersistedPosition {
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub origin_latitude_deg: f64,
    pub origin_longitude_deg: f64,
    pub heading_deg: f64,
    pub mode: u8,
    pub error_radius_m: f64,
    /// Heading 1-sigma (deg) when aligned.
    #[serde(default)]
    pub heading_sigma_deg: Option<f64>,
    /// Cumulative pulse counter at save time: if the first pulse frame after the restart
    /// shows another count, the car moved while the gateway was off.
    pub pulse_count: Option<u16>,
}

/// The last accepted fix.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Fix {
    /// Beacon position (local plane).
    pos: [f64; 2],
    /// The engine's integrals at the fix: the turn and the gyro-only path along the chord
    /// to the next one start here.
    at: Passage,
}

/// What a second passage of the same unit says about the sensitivity, before anything
/// is changed (the heading alignment of the same fix uses it to correct its chord).
#[derive(Debug, Clone, Copy, PartialEq)]
struct LoopClosure {
    prev: Passage,
    /// The sensitivity the loop measured (mV per deg/s).
    s_new: f64,
    /// Whole turns of the loop.
    turns: f64,
}

impl LoopClosure {
    /// Relative turn error of what was integrated with `sensitivity` (integrated = true
    /// x (1 + error)). For a loop integrated with one sensitivity this is the loop's own
    /// `e`; it is right also for the part of a loop after a calibration changed the
    /// sensitivity, where the loop's `e` is a mixture of two.
    fn error_with(&self, sensitivity: f64) -> f64 {
        self.s_new / sensitivity - 1.0
    }
}

/// A rejected fix, kept to recognise a consistent pair (the estimate was wrong, not the
/// beacons).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rejected {
    beacon_id: u16,
    pos: [f64; 2],
    dr: [f64; 2],
}

/// Everything the engine integrates. `Clone` is the snapshot of the retrospective
/// correction, so everything that a re-integration must recompute lives here.
#[derive(Debug, Clone, PartialEq)]
struct State {
    // pose in the local plane; heading clockwise from north (rad)
    east: f64,
    north: f64,
    heading: f64,
    speed: f64,
    /// (time, cumulative distance) of the recent pulse-count changes, for the speed.
    motion: std::collections::VecDeque<(i64, f64)>,
    odometer_m: f64,
    // sensors
    /// Time of the last odometer input.
    last_pulse: Option<i64>,
    last_motion_us: Option<i64>,
    stopped: bool,
    stop_detected_us: i64,
    last_gyro_us: Option<i64>,
    /// Clockwise yaw rate (rad/s) of the last gyro sample, for the mid-interval heading.
    yaw_rate_cw: f64,
    temperature_c: Option<f64>,
    window: StopWindow,
    // calibration
    zero: ZeroPoint,
    zero_point_valid: bool,
    sensitivity: f64,
    sensitivity_valid: bool,
    /// Turns (weight) behind the current sensitivity.
    sensitivity_weight: f64,
    dpp: f64,
    // integrals for the sensitivity calibration
    turn_rad: f64,
    turn_mv_s: f64,
    track: beacons::LoopTrack,
    /// (time, `turn_rad`) of the last heading alignment: the heading error integrated
    /// before it was removed by it.
    turn_at_alignment: Option<(i64, f64)>,
    // beacons
    pages: PageStore,
    passages: Passages,
    frame: Option<LocalFrame>,
    mode: Mode,
    aligned: bool,
    last_fix: Option<Fix>,
    rejected: Option<Rejected>,
    history: Vec<(i64, f64, f64)>,
    accuracy: Accuracy,
    distance_since_fix: f64,
    corrected: bool,
    counters: EngineCounters,
}

/// The engine: the integrated state plus the inputs since the last stop.
#[derive(Debug, Clone)]
pub struct Engine {
    cfg: Config,
    state: State,
    /// State at the start of the buffered interval, and the zero point that held then.
    snapshot: State,
    bridge_start: Option<Measurement>,
    buffer: Vec<(i64, Input)>,
    buffer_start_us: Option<i64>,
}

impl Engine {
    pub fn new(cfg: &Config) -> Self {
        let state = State::new(cfg);
        Self {
            cfg: cfg.clone(),
            snapshot: state.clone(),
            state,
            bridge_start: None,
            buffer: Vec::new(),
            buffer_start_us: None,
        }
    }

    /// Process one input at time `t_us`.
    pub fn handle(&mut self, t_us: i64, input: Input) -> Outcome {
        if let Input::Odometer { metres } = input
            && self.state.starts_moving(metres)
        {
            self.finish_stop();
        }
        self.bound_buffer(t_us);
        self.buffer.push((t_us, input));
        self.state.apply(&self.cfg, t_us, input)
    }

    /// Let the time pass without input (live: stop detection while the bus is quiet).
    pub fn tick(&mut self, t_us: i64) {
        self.state.update_stopped(&self.cfg, t_us);
    }

    /// Keep the re-integration buffer within `buffer_minutes`: past it, restart the
    /// buffered interval from now (the correction then covers the newest part only).
    fn bound_buffer(&mut self, t_us: i64) {
        let limit_us = (self.cfg.integration.buffer_minutes * 60e6) as i64;
        // by count too: inputs whose time does not advance must not grow it forever
        let limit_len = (self.cfg.integration.buffer_minutes * 60.0 * MAX_INPUT_RATE_HZ) as usize;
        match self.buffer_start_us {
            None => self.buffer_start_us = Some(t_us),
            Some(start)
                if t_us.saturating_sub(start) > limit_us || self.buffer.len() >= limit_len =>
            {
                let temp = self.state.temperature_now();
                self.bridge_start = Some(Measurement {
                    t_us,
                    mv: self.state.zero.at(t_us, temp),
                    temperature_c: temp,
                    sigma_mv: 0.0,
                });
                self.state.counters.buffer_restarts += 1;
                self.snapshot = self.state.clone();
                self.buffer.clear();
                self.buffer_start_us = Some(t_us);
            }
            Some(_) => {}
        }
    }

    /// The car moves again after a stop: measure the zero point, re-integrate the
    /// interval since the previous stop with the interpolated zero point, and start a
    /// new interval.
    fn finish_stop(&mut self) {
        let measured = if self.cfg.stop.zero_point_correction {
            self.state.measure_stop(&self.cfg)
        } else {
            None
        };
        self.state.window.clear();
        let Some(m) = measured else { return };

        let a = self.bridge_start.unwrap_or(m);
        let before = [self.state.east, self.state.north, self.state.heading];
        let mut st = self.snapshot.clone();
        // re-integrate with the newest sensitivity too: a loop closed in this interval
        // calibrated it, and the path before that loop (a heading alignment on it) is
        // better integrated with the calibrated value than with the nominal one. Not if a
        // loop still open at the snapshot began under another sensitivity: its closure
        // would then mix two sensitivities (and lose the position closure).
        if self.state.sensitivity_valid && st.passages.all_recorded_with(self.state.sensitivity) {
            st.sensitivity = self.state.sensitivity;
            st.accuracy.on_sensitivity(
                st.sensitivity,
                self.cfg.accuracy.calibrated_sensitivity_sigma,
            );
        }
        st.zero.set_bridge(Some((a, m)));
        st.accuracy.set_bridged(true);
        for &(t, input) in &self.buffer {
            st.apply(&self.cfg, t, input);
        }
        st.zero.set_bridge(None);
        st.accuracy.set_bridged(false);
        st.window.clear();
        let after = [st.east, st.north, st.heading];
        st.corrected |= self.state.corrected || before != after;
        // counted outside the replayed inputs: carry them over
        st.counters.zero_point_rejected = self.state.counters.zero_point_rejected;
        st.counters.buffer_restarts = self.state.counters.buffer_restarts;
        st.counters.retro_corrections += 1;
        self.state = st;

        if let Some(prev) = self.state.zero.last() {
            let predicted = self.state.zero.at(m.t_us, m.temperature_c);
            let tau = (m.t_us - prev.t_us) as f64 * 1e-6;
            self.state
                .accuracy
                .on_prediction_error(m.mv - predicted, tau);
            tracing::debug!(
                err_mv = m.mv - predicted,
                tau,
                "zero-point prediction error"
            );
        }
        self.state.zero.add_measurement(m);
        self.state.zero_point_valid = true;
        self.state.counters.zero_point_measurements += 1;
        let sigma = m.sigma_mv.max(self.cfg.accuracy.stop_zero_point_sigma_mv);
        self.state.accuracy.on_zero_point(sigma);
        tracing::debug!(
            zero_mv = m.mv,
            temp_c = m.temperature_c,
            "zero point measured at stop"
        );

        self.bridge_start = Some(m);
        self.snapshot = self.state.clone();
        self.buffer.clear();
        self.buffer_start_us = None;
    }

    pub fn estimate(&self) -> Estimate {
        let s = &self.state;
        let (lat, lon) = match (&s.frame, s.mode) {
            (Some(f), m) if m != Mode::NoPosition => f.to_wgs84(s.east, s.north),
            _ => (0.0, 0.0),
        };
        let t = s.last_gyro_us.unwrap_or(0);
        Estimate {
            mode: s.mode,
            east_m: s.east,
            north_m: s.north,
            latitude_deg: lat,
            longitude_deg: lon,
            heading_deg: s.heading.to_degrees().rem_euclid(360.0),
            speed_mps: s.speed,
            error_radius_m: if s.mode == Mode::NoPosition {
                f64::INFINITY
            } else {
                s.accuracy.radius95()
            },
            stopped: s.stopped,
            zero_point_valid: s.zero_point_valid,
            sensitivity_valid: s.sensitivity_valid,
            distance_since_fix_m: s.distance_since_fix,
            zero_point_mv: s.zero.at(t, s.temperature_now()),
            sensitivity_mv_per_dps: s.sensitivity,
            distance_per_pulse_m: s.dpp,
        }
    }

    /// The car moved while the gateway was off (the node's odometer proof failed): a
    /// restored position is void; the gateway waits for a beacon.
    pub fn discard_restored_position(&mut self) {
        if self.state.mode != Mode::NoPosition {
            self.state.frame_forget();
            self.state.counters.restored_positions_discarded += 1;
            self.snapshot = self.state.clone();
        }
    }

    /// True once after a retrospective correction changed the estimate.
    pub fn take_corrected(&mut self) -> bool {
        std::mem::take(&mut self.state.corrected)
    }

    pub fn counters(&self) -> &EngineCounters {
        &self.state.counters
    }

    /// Inputs held for the retrospective correction now (bounded by configuration).
    pub fn buffered_inputs(&self) -> usize {
        self.buffer.len()
    }

    pub fn persisted_state(&self) -> PersistedState {
        let s = &self.state;
        let e = self.estimate();
        PersistedState {
            zero_point_mv: e.zero_point_mv,
            zero_point_temperature_c: Some(s.temperature_now()),
            zero_point_valid: s.zero_point_valid,
            temperature_zero_points: s.zero.temperature_pairs().to_vec(),
            sensitivity_mv_per_dps: s.sensitivity,
            sensitivity_valid: s.sensitivity_valid,
            distance_per_pulse_m: s.dpp,
            position: match (&s.frame, s.mode) {
                (Some(f), m) if m != Mode::NoPosition => {
                    let (olat, olon) = f.origin_deg();
                    Some(PersistedPosition {
                        latitude_deg: e.latitude_deg,
                        longitude_deg: e.longitude_deg,
                        origin_latitude_deg: olat,
                        origin_longitude_deg: olon,
                        heading_deg: e.heading_deg,
                        mode: m as u8,
                        error_radius_m: e.error_radius_m,
                        heading_sigma_deg: s.accuracy.heading_sigma().map(f64::to_degrees),
                        // the node fills in its odometer counter (the proof of no motion)
                        pulse_count: None,
                    })
                }
                _ => None,
            },
        }
    }

    /// Restore persisted calibration and position at time `t_us`.
    ///
    /// The rule for the position: a parked car has not moved, and the speed sensor's
    /// cumulative counter proves it. The restored position is kept only if the first
    /// pulse frame after the restart carries the saved count; otherwise (or if no count
    /// was saved) it is discarded at that frame and the gateway waits for a beacon.
    /// The zero point is restored as the prediction base but flagged not valid until the
    /// next stop measures it (time and temperature passed while off).
    pub fn restore(&mut self, p: &PersistedState, t_us: i64) {
        let cfg = &self.cfg;
        let plausible =
            |v: f64, nominal: f64, frac: f64| v.is_finite() && (v / nominal - 1.0).abs() <= frac;
        let s = &mut self.state;
        if plausible(
            p.sensitivity_mv_per_dps,
            cfg.gyro.sensitivity_mv_per_dps,
            cfg.gyro.max_sensitivity_correction,
        ) {
            s.sensitivity = p.sensitivity_mv_per_dps;
            s.sensitivity_valid = p.sensitivity_valid;
            s.sensitivity_weight = if p.sensitivity_valid { 2.0 } else { 0.0 };
            let sigma = if p.sensitivity_valid {
                cfg.accuracy.calibrated_sensitivity_sigma
            } else {
                cfg.gyro.nominal_sensitivity_sigma
            };
            s.accuracy.on_sensitivity(s.sensitivity, sigma);
        }
        if plausible(
            p.distance_per_pulse_m,
            cfg.vehicle.distance_per_pulse_m,
            0.2,
        ) {
            s.dpp = p.distance_per_pulse_m;
        }
        if p.zero_point_mv.is_finite() && (p.zero_point_mv - cfg.gyro.zero_point_mv).abs() < 200.0 {
            let temp = p
                .zero_point_temperature_c
                .filter(|t| t.is_finite())
                .or(p.temperature_zero_points.last().map(|q| q.0))
                .unwrap_or(20.0);
            let pairs: Vec<(f64, f64)> = p
                .temperature_zero_points
                .iter()
                .copied()
                .filter(|q| q.0.is_finite() && q.1.is_finite())
                .collect();
            s.zero.restore(p.zero_point_mv, temp, &pairs, t_us);
        }
        if let Some(pos) = &p.position {
            let ok = [
                pos.latitude_deg,
                pos.longitude_deg,
                pos.origin_latitude_deg,
                pos.origin_longitude_deg,
                pos.heading_deg,
            ]
            .iter()
            .all(|v| v.is_finite())
                && pos.latitude_deg.abs() <= 90.0
                && pos.origin_latitude_deg.abs() <= 90.0
                && (1..=3).contains(&pos.mode);
            if ok {
                let frame = LocalFrame::new(pos.origin_latitude_deg, pos.origin_longitude_deg);
                let (e, n) = frame.to_local(pos.latitude_deg, pos.longitude_deg);
                s.frame = Some(frame);
                s.east = e;
                s.north = n;
                s.heading = pos.heading_deg.to_radians();
                s.aligned = pos.mode >= 2;
                s.mode = s.mode_now();
                let heading_sigma = pos
                    .heading_sigma_deg
                    .filter(|v| v.is_finite() && *v > 0.0 && *v <= 180.0)
                    .unwrap_or(1.0)
                    .to_radians();
                let radius = if pos.error_radius_m.is_finite() {
                    pos.error_radius_m
                } else {
                    409.5
                };
                s.accuracy
                    .restart_from_radius(radius, s.aligned, heading_sigma);
            }
        }
        self.snapshot = self.state.clone();
        self.buffer.clear();
        self.buffer_start_us = None;
        self.bridge_start = None;
    }
}

impl State {
    fn new(cfg: &Config) -> Self {
        Self {
            east: 0.0,
            north: 0.0,
            heading: 0.0,
            speed: 0.0,
            motion: std::collections::VecDeque::with_capacity(64),
            odometer_m: 0.0,
            last_pulse: None,
            last_motion_us: None,
            stopped: false,
            stop_detected_us: 0,
            last_gyro_us: None,
            yaw_rate_cw: 0.0,
            temperature_c: None,
            window: StopWindow::default(),
            zero: ZeroPoint::new(
                cfg.gyro.zero_point_mv,
                cfg.gyro.max_zero_point_prediction_mv,
                cfg.gyro.temperature_coefficient_mv_per_c,
            ),
            zero_point_valid: false,
            sensitivity: cfg.gyro.sensitivity_mv_per_dps,
            sensitivity_valid: false,
            sensitivity_weight: 0.0,
            dpp: cfg.vehicle.distance_per_pulse_m,
            turn_rad: 0.0,
            turn_mv_s: 0.0,
            track: beacons::LoopTrack::default(),
            turn_at_alignment: None,
            pages: PageStore::default(),
            passages: Passages::default(),
            frame: None,
            mode: Mode::NoPosition,
            aligned: false,
            last_fix: None,
            rejected: None,
            history: Vec::with_capacity(HISTORY),
            accuracy: Accuracy::new(
                &cfg.accuracy,
                cfg.gyro.nominal_zero_point_sigma_mv,
                cfg.gyro.nominal_sensitivity_sigma,
                cfg.gyro.sensitivity_mv_per_dps,
            ),
            distance_since_fix: 0.0,
            corrected: false,
            counters: EngineCounters::default(),
        }
    }

    /// The gyro temperature now; before the first sample, that of the last measurement.
    fn temperature_now(&self) -> f64 {
        self.temperature_c
            .or(self.zero.last().map(|m| m.temperature_c))
            .unwrap_or(20.0)
    }

    fn mode_now(&self) -> Mode {
        match (self.frame.is_some(), self.aligned, self.sensitivity_valid) {
            (false, _, _) => Mode::NoPosition,
            (true, false, _) => Mode::Fixed,
            (true, true, false) => Mode::Aligned,
            (true, true, true) => Mode::Calibrated,
        }
    }

    /// True if this odometer increment means the standing car moves again.
    fn starts_moving(&self, metres: f64) -> bool {
        self.stopped && self.last_pulse.is_some() && metres != 0.0 && metres.is_finite()
    }

    fn update_stopped(&mut self, cfg: &Config, t_us: i64) {
        if self.stopped {
            return;
        }
        if let Some(last) = self.last_motion_us
            && (t_us - last) as f64 * 1e-6 >= cfg.stop.no_pulse_time_s
        {
            self.stopped = true;
            self.stop_detected_us = t_us;
            self.speed = 0.0;
            self.motion.clear();
            self.window.clear();
        }
    }

    /// The zero point measured during the stop that ends now, if the stop was long and
    /// quiet enough and the value is plausible.
    fn measure_stop(&mut self, cfg: &Config) -> Option<Measurement> {
        if self.window.duration_s() < cfg.stop.min_measure_time_s {
            return None;
        }
        let m = self.window.measure()?;
        let expected = self.zero.at(m.t_us, m.temperature_c);
        let tolerance = if self.zero.measured() {
            cfg.gyro.max_zero_point_prediction_mv
        } else {
            4.0 * cfg.gyro.nominal_zero_point_sigma_mv
        };
        if (m.mv - expected).abs() > tolerance || !m.mv.is_finite() {
            self.counters.zero_point_rejected += 1;
            return None;
        }
        Some(m)
    }

    fn apply(&mut self, cfg: &Config, t_us: i64, input: Input) -> Outcome {
        self.update_stopped(cfg, t_us);
        match input {
            Input::YawRate {
                deg_s,
                temperature_c,
            } => {
                // this engine works on the contract gyro's voltage scale
                let mv = cfg.gyro.zero_point_mv + cfg.gyro.sensitivity_mv_per_dps * deg_s;
                let temp = temperature_c.unwrap_or_else(|| self.temperature_now());
                self.gyro(cfg, t_us, mv, temp);
                Outcome::default()
            }
            Input::Odometer { metres } => {
                self.odometer(cfg, t_us, metres);
                Outcome::default()
            }
            Input::BeaconLatitude {
                beacon_id,
                latitude_deg,
            } => {
                if latitude_deg.is_finite() && latitude_deg.abs() <= 90.0 {
                    self.pages.set_latitude(beacon_id, t_us, latitude_deg);
                } else {
                    self.counters.invalid_inputs += 1;
                }
                Outcome::default()
            }
            Input::BeaconLongitude {
                beacon_id,
                longitude_deg,
            } => {
                if longitude_deg.is_finite() && longitude_deg.abs() <= 180.0 {
                    self.pages.set_longitude(beacon_id, t_us, longitude_deg);
                } else {
                    self.counters.invalid_inputs += 1;
                }
                Outcome::default()
            }
            Input::BeaconPassage {
                beacon_id,
                detection_delay_s,
            } => self.passage(cfg, t_us, beacon_id, detection_delay_s),
        }
    }

    fn gyro(&mut self, cfg: &Config, t_us: i64, mv: f64, temp: f64) {
        if !mv.is_finite() || !temp.is_finite() {
            self.counters.invalid_inputs += 1;
            return;
        }
        let prev = self.last_gyro_us.replace(t_us);
        let Some(prev) = prev else {
            self.temperature_c = Some(temp);
            return;
        };
        let dt = (t_us - prev) as f64 * 1e-6;
        if dt <= 0.0 {
            if dt < 0.0 {
                self.counters.time_backwards += 1;
            }
            return;
        }
        let smoothed = match self.temperature_c {
            Some(t0) => t0 + (temp - t0) * dt / (TEMPERATURE_TAU_S + dt),
            None => temp,
        };
        self.temperature_c = Some(smoothed);
        if dt > cfg.integration.max_gap_s {
            self.counters.time_gaps += 1;
            return;
        }
        if self.stopped {
            // A standing car does not turn: the heading is frozen and the sample measures
            // the zero point once the car has settled.
            self.yaw_rate_cw = 0.0;
            if (t_us - self.stop_detected_us) as f64 * 1e-6 >= cfg.stop.settling_time_s {
                self.window.push(t_us, mv, temp);
            }
            return;
        }
        let dv = mv - self.zero.at(t_us, smoothed);
        let rate_ccw = dv / self.sensitivity * DEG;
        let dpsi = rate_ccw * dt;
        self.heading -= dpsi;
        self.yaw_rate_cw = -rate_ccw;
        self.turn_rad += dpsi;
        self.turn_mv_s += dv * dt;
        self.accuracy.on_time(dt);
        self.accuracy.on_turn(dpsi);
    }

    fn odometer(&mut self, cfg: &Config, t_us: i64, metres: f64) {
        if !metres.is_finite() || metres.abs() > MAX_SPEED_MPS * cfg.integration.max_gap_s {
            self.counters.invalid_inputs += 1;
            return;
        }
        let Some(tp) = self.last_pulse else {
            self.last_pulse = Some(t_us);
            self.last_motion_us = Some(t_us);
            return;
        };
        if t_us < tp {
            self.counters.time_backwards += 1;
        }
        let t_us = t_us.max(tp);
        self.last_pulse = Some(t_us);
        if metres == 0.0 {
            return;
        }
        let reverse = metres < 0.0;
        let ds = metres.abs() * self.dpp / cfg.vehicle.distance_per_pulse_m;
        self.odometer_m += ds;
        self.update_speed(t_us);
        self.last_motion_us = Some(t_us);
        self.stopped = false;
        let signed = if reverse { -ds } else { ds };
        // heading at the middle of the pulse interval
        let t_mid = tp + (t_us - tp) / 2;
        let back = (self.last_gyro_us.unwrap_or(t_us) - t_mid) as f64 * 1e-6;
        let h = self.heading - self.yaw_rate_cw * back.clamp(0.0, cfg.integration.max_gap_s);
        let d = [signed * h.sin(), signed * h.cos()];
        // the same step in the gyro-only frame, for the loop-closure calibration
        let psi = self.turn_rad + self.yaw_rate_cw * back.clamp(0.0, cfg.integration.max_gap_s);
        self.track
            .step([-signed * psi.sin(), signed * psi.cos()], psi);
        self.east += d[0];
        self.north += d[1];
        self.distance_since_fix += ds;
        self.accuracy.on_step(d);
        self.push_history(t_us);
    }

    fn update_speed(&mut self, t_us: i64) {
        if self.motion.len() == 64 {
            self.motion.pop_front();
        }
        self.motion.push_back((t_us, self.odometer_m));
        while self.motion.len() > 2
            && self
                .motion
                .front()
                .is_some_and(|m| t_us - m.0 > SPEED_WINDOW_US)
        {
            self.motion.pop_front();
        }
        if let (Some(a), Some(b)) = (self.motion.front(), self.motion.back())
            && b.0 > a.0
        {
            self.speed = (b.1 - a.1) / ((b.0 - a.0) as f64 * 1e-6);
        }
    }

    fn push_history(&mut self, t_us: i64) {
        if self.history.len() == HISTORY {
            self.history.remove(0);
        }
        self.history.push((t_us, self.east, self.north));
    }

    /// Dead-reckoned position at `t_us` (interpolated in the recent history).
    fn position_at(&self, t_us: i64) -> [f64; 2] {
        let h = &self.history;
        match h.iter().rposition(|p| p.0 <= t_us) {
            None => h.first().map_or([self.east, self.north], |p| [p.1, p.2]),
            Some(i) if i + 1 == h.len() => [self.east, self.north],
            Some(i) => {
                let (a, b) = (h[i], h[i + 1]);
                let f = (t_us - a.0) as f64 / (b.0 - a.0).max(1) as f64;
                [a.1 + f * (b.1 - a.1), a.2 + f * (b.2 - a.2)]
            }
        }
    }

    fn frame_forget(&mut self) {
        self.mode = Mode::NoPosition;
        self.aligned = false;
        self.last_fix = None;
        self.frame = None;
        self.accuracy.forget_position();
    }

    /// A passage below roadside unit `beacon_id`.
    fn passage(&mut self, cfg: &Config, t_us: i64, beacon_id: u16, delay_s: f64) -> Outcome {
        if !delay_s.is_finite() || !(0.0..=10.0).contains(&delay_s) {
            self.counters.invalid_inputs += 1;
            return Outcome::default();
        }
        let t_fix = t_us.saturating_sub((delay_s * 1e6).round() as i64);
        let max_age = (cfg.beacons.info_max_age_s * 1e6) as i64;
        let Some((lat, lon)) = self
            .pages
            .position(beacon_id, t_fix, max_age)
            .or_else(|| beacons::from_table(&cfg.beacons.table, beacon_id))
        else {
            self.counters.unusable_passages += 1;
            return Outcome::default();
        };
        let frame = *self.frame.get_or_insert_with(|| {
            match (
                cfg.beacons.origin_latitude_deg,
                cfg.beacons.origin_longitude_deg,
            ) {
                (Some(a), Some(b)) => LocalFrame::new(a, b),
                _ => LocalFrame::new(lat, lon),
            }
        });
        let (be, bn) = frame.to_local(lat, lon);
        let bpos = [be, bn];
        let dr = self.position_at(t_fix);
        let moved = [self.east - dr[0], self.north - dr[1]];

        if self.mode != Mode::NoPosition {
            let jump = (bpos[0] - dr[0]).hypot(bpos[1] - dr[1]);
            let gate = cfg
                .beacons
                .gate_floor_m
                .max(cfg.beacons.gate_factor * self.accuracy.radius95());
            if jump > gate {
                if !self.consistent_with_rejected(cfg, beacon_id, bpos, dr) {
                    self.counters.rejected_fixes += 1;
                    self.rejected = Some(Rejected {
                        beacon_id,
                        pos: bpos,
                        dr,
                    });
                    tracing::debug!(beacon_id, jump, gate, "implausible beacon fix rejected");
                    return Outcome::default();
                }
                // two units agree with each other and not with the estimate: the estimate
                // was wrong (e.g. a restored position). Start afresh from this unit.
                self.counters.reanchors += 1;
                self.aligned = false;
                self.last_fix = None;
                self.accuracy.forget_heading();
            }
        }
        self.rejected = None;

        // Two different units in a row align the heading; a second passage of the same
        // unit calibrates the sensitivity (its heading correction covers only what was
        // integrated after the last alignment, so it never repeats an alignment's).
        // The loop is measured first: when the same fix also ends a chord from another
        // unit, the chord is corrected by it before it aligns the heading.
        let mut heading_sigma = self.accuracy.heading_sigma();
        let closure = self
            .passages
            .get(beacon_id)
            .and_then(|prev| self.loop_closure(cfg, prev));
        if let Some(last) = self.last_fix
            && last.at.beacon_id != beacon_id
        {
            heading_sigma = self.align_heading(cfg, last, bpos, dr, heading_sigma, closure);
        }
        if let Some(c) = closure {
            self.calibrate_sensitivity(cfg, c);
        }

        self.east = bpos[0] + moved[0];
        self.north = bpos[1] + moved[1];
        self.accuracy.on_fix(self.heading);
        if let Some(sigma) = heading_sigma.filter(|_| self.aligned) {
            self.accuracy.set_heading_sigma(sigma);
        }
        self.mode = self.mode_now();
        self.distance_since_fix = moved[0].hypot(moved[1]);
        self.history.clear();
        self.push_history(t_us);
        let at = Passage {
            beacon_id,
            t_us: t_fix,
            turn_rad: self.turn_rad,
            turn_mv_s: self.turn_mv_s,
            track: self.track,
            sensitivity: self.sensitivity,
        };
        self.last_fix = Some(Fix { pos: bpos, at });
        self.passages.record(at);
        self.counters.fixes += 1;
        Outcome { fixed: true }
    }

    /// Does a fix at `pos` (dead reckoning says `dr`) agree with the last rejected fix of
    /// another unit? Then the two beacons are right and the estimate is wrong.
    fn consistent_with_rejected(
        &self,
        cfg: &Config,
        beacon_id: u16,
        pos: [f64; 2],
        dr: [f64; 2],
    ) -> bool {
        let Some(r) = self.rejected.filter(|r| r.beacon_id != beacon_id) else {
            return false;
        };
        let map = [pos[0] - r.pos[0], pos[1] - r.pos[1]];
        let drv = [dr[0] - r.dr[0], dr[1] - r.dr[1]];
        let travelled = drv[0].hypot(drv[1]);
        let map_len = map[0].hypot(map[1]);
        // the heading may be off, the length may not: compare lengths and require a
        // real baseline
        travelled >= cfg.beacons.min_heading_baseline_m
            && (map_len - travelled).abs() <= cfg.beacons.gate_floor_m.max(0.05 * travelled)
    }

    /// Second passage of the same unit: the heading change between the two passages is a
    /// whole number of turns. The gyro's integral over that loop gives the sensitivity
    /// (closed form of the paper's closure-error minimisation). `None` if the loop is too
    /// short or the correction beyond the guard (counted).
    fn loop_closure(&mut self, cfg: &Config, prev: Passage) -> Option<LoopClosure> {
        if !cfg.gyro.calibrate_sensitivity {
            return None;
        }
        let dpsi = self.turn_rad - prev.turn_rad;
        let turns = (dpsi / TAU).round();
        if dpsi.abs() < cfg.gyro.min_calibration_turn_deg.to_radians() || turns == 0.0 {
            return None;
        }
        // two views of the same sensitivity error e: the heading closure (the integrated
        // turn should be whole turns; noisy by the heading in the lane at each passage)
        // and the position closure (noisy by the fix errors over |G|)
        let e_heading = (dpsi - turns * TAU) / (turns * TAU);
        let var_heading = 2.0 * PASSAGE_HEADING_SIGMA_RAD.powi(2) / (turns * TAU).powi(2);
        let (c0, g) = self.track.closure_since(&prev.track, prev.turn_rad);
        let g2 = g[0] * g[0] + g[1] * g[1];
        let one_sensitivity = prev.sensitivity == self.sensitivity;
        let e = if g2 > 1.0 && one_sensitivity {
            let e_pos = -(c0[0] * g[0] + c0[1] * g[1]) / g2;
            let var_pos = 2.0 * self.accuracy.fix_lateral_sigma().powi(2) / g2;
            (e_heading / var_heading + e_pos / var_pos) / (1.0 / var_heading + 1.0 / var_pos)
        } else {
            e_heading
        };
        tracing::debug!(e_heading, e, c0 = ?c0, g = ?g, "loop closure");
        // the loop's true turn is the integrated one corrected by e; the sensitivity is the
        // voltage integral over it (independent of the sensitivities used on the way)
        let true_turn = dpsi / (1.0 + e);
        let s_new = (self.turn_mv_s - prev.turn_mv_s) / true_turn.to_degrees();
        let nominal = cfg.gyro.sensitivity_mv_per_dps;
        if !s_new.is_finite() || (s_new / nominal - 1.0).abs() > cfg.gyro.max_sensitivity_correction
        {
            self.counters.sensitivity_rejected += 1;
            return None;
        }
        Some(LoopClosure { prev, s_new, turns })
    }

    /// Take a loop's sensitivity and remove the heading error the old one caused.
    fn calibrate_sensitivity(&mut self, cfg: &Config, c: LoopClosure) {
        let LoopClosure { prev, s_new, turns } = c;
        // the heading error the old sensitivity caused over the loop goes
        // (only what was integrated since the later of the first passage and the last
        // heading alignment: an alignment already removed the error before it)
        let since = match self.turn_at_alignment {
            Some((t_us, turn)) if t_us > prev.t_us => self.turn_rad - turn,
            _ => self.turn_rad - prev.turn_rad,
        };
        // (integrated with the sensitivity in use now: what the alignment left, or the loop
        // since its start)
        let e = c.error_with(self.sensitivity);
        self.heading += since * (1.0 - 1.0 / (1.0 + e));
        // average with earlier loops, weighted by turns (capped so drift is followed)
        let w = turns.abs();
        let w_prev = self.sensitivity_weight.min(4.0);
        self.sensitivity = if self.sensitivity_valid {
            (self.sensitivity * w_prev + s_new * w) / (w_prev + w)
        } else {
            s_new
        };
        self.sensitivity_weight = w_prev + w;
        self.sensitivity_valid = true;
        self.accuracy
            .on_sensitivity_calibrated(self.sensitivity, cfg.accuracy.calibrated_sensitivity_sigma);
        self.counters.sensitivity_calibrations += 1;
        tracing::debug!(
            s_new,
            sensitivity = self.sensitivity,
            "gyro sensitivity calibrated"
        );
    }

    /// Heading from two units: rotate the heading by the angle from A (dead-reckoned
    /// displacement last -> this) to B (map vector last -> this), weighted by how much
    /// better that angle is known than the current heading. Returns the heading sigma.
    ///
    /// When the same fix closes a loop (`closure`), A is first corrected for the
    /// sensitivity error the loop measured: a sensitivity error bends a curved chord, and
    /// an alignment by the bent chord leaves a heading error of up to a degree after a
    /// U-turn. The sensitivity error integrated along the chord is then removed by the
    /// calibration (the alignment counts as made at the chord's start).
    fn align_heading(
        &mut self,
        cfg: &Config,
        last: Fix,
        bpos: [f64; 2],
        dr: [f64; 2],
        heading_sigma: Option<f64>,
        closure: Option<LoopClosure>,
    ) -> Option<f64> {
        let mut a = [dr[0] - last.pos[0], dr[1] - last.pos[1]];
        let b = [bpos[0] - last.pos[0], bpos[1] - last.pos[1]];
        // the chord's correction applies only if it was integrated with one sensitivity
        let chord_e = closure
            .filter(|_| last.at.sensitivity == self.sensitivity)
            .map(|c| c.error_with(self.sensitivity));
        if let Some(e) = chord_e {
            let (ag, g) = self.track.closure_since(&last.at.track, last.at.turn_rad);
            let phi = beacons::rotation(ag, [ag[0] + e * g[0], ag[1] + e * g[1]]);
            a = beacons::rotate(a, phi);
        }
        let (la, lb) = (a[0].hypot(a[1]), b[0].hypot(b[1]));
        if lb < cfg.beacons.min_heading_baseline_m || la < 0.5 * lb || la > 2.0 * lb {
            self.counters.short_baselines += 1;
            return heading_sigma;
        }
        let theta = beacons::rotation(a, b);
        let across = [b[1] / lb, -b[0] / lb];
        let cal_sigma = cfg.accuracy.calibrated_sensitivity_sigma;
        let dr_cov = match chord_e {
            Some(_) => self
                .accuracy
                .cov_without_heading_offset_with_sensitivity(cal_sigma),
            None => self.accuracy.cov_without_heading_offset(),
        };
        let var_theta =
            (dr_cov.along(across) + self.accuracy.fix_lateral_sigma().powi(2)) / (lb * lb);
        let (w, var_new) = match heading_sigma.filter(|_| self.aligned) {
            None => (1.0, var_theta),
            Some(s) => {
                let var_h = s * s;
                (
                    var_h / (var_h + var_theta),
                    var_h * var_theta / (var_h + var_theta),
                )
            }
        };
        // The chord gives the mean heading error along the path; the heading error at its
        // end differs from it by what grew along the way (a zero-point bias grows in time,
        // a sensitivity error with the turn: on a curved path they do not average out).
        let chord_turn = self.turn_rad - last.at.turn_rad;
        let (growth_other, growth_sensitivity) = self.accuracy.heading_growth_sq_parts();
        let model = match chord_e {
            // what is left of the sensitivity error after the calibration, over the chord
            Some(_) => growth_other + (cal_sigma * chord_turn).powi(2),
            // Model error of a curved chord: the alignment treats the heading error as
            // constant along the path; errors that vary along a turning path are
            // mis-attributed (seen in simulation as up to ~1 deg after a U-turn between
            // the two units with an uncalibrated sensitivity; after a calibration the
            // sensitivity term of the growth covers it).
            None if self.sensitivity_valid => growth_other + growth_sensitivity,
            None => {
                let curve = CURVED_CHORD_SIGMA_RAD * (chord_turn.abs() / PI);
                growth_other + growth_sensitivity + curve * curve
            }
        };
        self.heading -= w * theta;
        self.turn_at_alignment = Some(match chord_e {
            Some(_) => (last.at.t_us, last.at.turn_rad),
            None => (self.last_gyro_us.unwrap_or(0), self.turn_rad),
        });
        self.aligned = true;
        self.counters.heading_alignments += 1;
        tracing::debug!(
            theta_deg = theta.to_degrees(),
            w,
            sigma_deg = var_theta.sqrt().to_degrees(),
            chord_turn_deg = chord_turn.to_degrees(),
            chord_corrected = chord_e.is_some(),
            "heading aligned by two beacons"
        );
        Some((var_new + model).sqrt())
    }
}

#[cfg(test)]
mod tests;
