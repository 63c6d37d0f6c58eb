//! The nominal trajectory: dead reckoning of the pose from the sensor inputs with the
//! calibration the filter currently believes, plus what the filter needs to know about
//! each step (its length, the heading it was taken at, whether the car stood still).
//!
//! This is the "nominal state" of the error-state filter: the filter never integrates the
//! pose itself; it keeps the covariance of this trajectory's errors and corrects it
//! (`east`, `north`, `heading`) when an observation says how wrong it is. Everything here
//! is a deterministic function of the inputs and the calibration, so the retrospective
//! correction can re-run it from a snapshot over the buffered inputs
//! (`super::smoother`).
//!
//! Conventions: east/north metres on the local plane; `heading` clockwise from north in
//! radians, not wrapped; yaw rates counter-clockwise positive (the sensors' convention), so
//! a positive rate turns the heading down.

use super::noise::{self, TEMPERATURE_SETTLED_TAUS, TEMPERATURE_TAU_S};
use super::state::Calibration;
use crate::config::Config;
use std::collections::VecDeque;

/// The reported speed is the distance between odometer changes within this window, over
/// their time difference (a 20 ms frame holds only a fraction of a pulse at low speed).
const SPEED_WINDOW_US: i64 = 1_000_000;
/// Poses kept for the detection-delay correction, at least [`HISTORY_SPACING_US`] apart:
/// 10 s or more whatever the distance signal's rate (up to the 400 per second the engine
/// is sized for: 7.7 s), more than the longest DetectionDelay the contract can carry
/// (6.55 s). Between two poses the track is interpolated: over 10 ms a car's path is a
/// straight line to well under a millimetre.
const HISTORY: usize = 1024;
const HISTORY_SPACING_US: i64 = 10_000;

/// What one yaw-rate sample did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum YawStep {
    /// The first sample, or one that ends no integration step.
    None,
    /// Time ran backwards (counted by the engine).
    Backwards,
    /// A gap of `dt` s, longer than `max_gap_s` (counted; not integrated). The heading's
    /// variance grows by `unseen_turn_var` (rad^2) for the turn the car may have made
    /// meanwhile (its part not already given with the odometer's steps in the gap); the
    /// calibration drifted for all of it, seen or not.
    Gap { dt: f64, unseen_turn_var: f64 },
    /// A non-finite value (counted).
    Invalid,
    /// The moving car turned: `dt` seconds at `rate` rad/s (the corrected, true rate), the
    /// sensor `dtemp` degC from the calibration's reference temperature (or, with a speed
    /// regressor, `dtemp` the signed speed in m/s: [`Kinematics::regressor`]).
    Turn { dt: f64, rate: f64, dtemp: f64 },
    /// The standing car: the heading is frozen. `measured` is the raw rate (rad/s), an
    /// observation of the bias once `settled`.
    Standing {
        dt: f64,
        measured: f64,
        dtemp: f64,
        settled: bool,
    },
}

/// One odometer increment applied to the pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Measured distance (m, signed: negative backwards), before the odometer scale.
    pub measured: f64,
    /// True distance (`(1 + odometer scale) x measured`).
    pub distance: f64,
    /// Sine and cosine of the heading the step was taken at (the middle of the odometer
    /// interval).
    pub heading_sin_cos: (f64, f64),
    /// Where the odometer lost track: 1 sigma (m) of the distance it did not see, in any
    /// direction ([`noise::unseen_travel_sigma`]); 0 for a step it saw.
    pub unseen_m: f64,
    /// Where the yaw rate is silent: what the heading's variance grows by (rad^2) before
    /// this step, for the turn the gyro did not see ([`noise::unseen_turn_sigma`]); 0 while
    /// it speaks.
    pub unseen_turn_var: f64,
}

/// The turn (1 sigma, rad) a car may have made unseen over `silent_s` having driven
/// `driven_m` ([`noise::unseen_turn_sigma`]), or over the time alone where the distance
/// was not seen either (`distance_unseen`: [`noise::unseen_turn_sigma_in`]).
fn unseen_turn_bound(driven_m: f64, silent_s: f64, distance_unseen: bool) -> f64 {
    if distance_unseen {
        noise::unseen_turn_sigma_in(silent_s)
    } else {
        noise::unseen_turn_sigma(driven_m, silent_s)
    }
}

/// The nominal pose and the sensors' running state.
#[derive(Debug, Clone, PartialEq)]
pub struct Kinematics {
    pub east: f64,
    pub north: f64,
    pub heading: f64,
    pub speed: f64,
    pub stopped: bool,
    pub distance_since_fix: f64,
    /// The sum of every step (never reset, never corrected): the displacement between two
    /// instants is the difference of its values, whatever corrections happened meanwhile.
    track: [f64; 2],
    /// Sums over the moving yaw steps (never reset), as [`Kinematics::travelled`] is of the
    /// distances: of the heading's absolute changes (rad), and of the bias regressor's
    /// absolute value times the step (degC s, or m for the speed regressor). Between two
    /// instants: how much the car turned, and how much a temperature coefficient's error
    /// could turn it ([`super::smoother::SecondOrder`]).
    turned: f64,
    regressed: f64,
    /// (time, track, heading) of recent steps.
    history: VecDeque<(i64, [f64; 2], f64)>,
    odometer_m: f64,
    motion: VecDeque<(i64, f64)>,
    last_yaw_us: Option<i64>,
    /// Since the last yaw-rate sample (or the first input, if none came), or since a fix
    /// started the heading afresh in that silence: the distance driven (m) and the 1 sigma
    /// of the unseen turn given to the filter so far (rad).
    unseen_turn: (f64, f64),
    /// ... and when that fix was (us).
    heading_found_us: Option<i64>,
    /// The odometer lost track since the last yaw-rate sample (or that fix): the distance
    /// of the silence is unknown, and the unseen turn is bounded by its time alone.
    distance_unseen_since_yaw: bool,
    /// The unseen turn grew past what a linear update can take
    /// ([`noise::HEADING_LOST_SIGMA_RAD`]): the heading is lost until a fix starts afresh.
    heading_lost: bool,
    /// Clockwise rate of the last moving sample (rad/s), for the mid-interval heading.
    rate_cw: f64,
    temperature: Option<f64>,
    first_temperature_us: Option<i64>,
    /// The bias's regressor is the signed speed, not the temperature
    /// ([`super::Engine::set_speed_proportional_bias`]).
    pub speed_regressor: bool,
    last_odometer_us: Option<i64>,
    /// The last odometer step went backwards.
    reversing: bool,
    /// Time between the last two odometer frames (us): the odometer's period.
    odometer_period_us: i64,
    last_motion_us: Option<i64>,
    /// The first input's time: without any odometer input since, the odometer is silent
    /// since then.
    started_us: Option<i64>,
    /// An odometer input has arrived (its speed is known, if stale).
    odometer_seen: bool,
    /// The odometer lost track, and no input has come since.
    odometer_lost: bool,
    /// The odometer's last input before a fix found it silent: its next increment may
    /// reach back to it ([`Self::odometer_lost`]).
    bridged_from_us: Option<i64>,
    /// Length of the last odometer step that moved (m, as corrected, unsigned).
    last_step_m: f64,
    stop_detected_us: i64,
}

impl Default for Kinematics {
    fn default() -> Self {
        Self::new()
    }
}

impl Kinematics {
    pub fn new() -> Self {
        Self {
            east: 0.0,
            north: 0.0,
            heading: 0.0,
            speed: 0.0,
            stopped: false,
            distance_since_fix: 0.0,
            track: [0.0; 2],
            turned: 0.0,
            regressed: 0.0,
            history: VecDeque::with_capacity(HISTORY),
            odometer_m: 0.0,
            motion: VecDeque::with_capacity(64),
            last_yaw_us: None,
            unseen_turn: (0.0, 0.0),
            heading_found_us: None,
            distance_unseen_since_yaw: false,
            heading_lost: false,
            rate_cw: 0.0,
            temperature: None,
            first_temperature_us: None,
            speed_regressor: false,
            last_odometer_us: None,
            reversing: false,
            odometer_period_us: 0,
            last_motion_us: None,
            started_us: None,
            odometer_seen: false,
            odometer_lost: false,
            bridged_from_us: None,
            last_step_m: 0.0,
            stop_detected_us: 0,
        }
    }

    /// What the bias's coefficient state (`TEMP`) multiplies: the smoothed sensor
    /// temperature, if the sensor reports one (against the calibration's reference), or, for a yaw rate from wheel
    /// speeds, the signed speed (m/s, reference 0): unequal tyres read as a rate
    /// proportional to it.
    pub fn regressor(&self) -> Option<f64> {
        if self.speed_regressor {
            Some(if self.reversing {
                -self.speed
            } else {
                self.speed
            })
        } else {
            self.temperature
        }
    }

    /// Has the standing car been still long enough, or has a standing car's odometer gone
    /// silent? Returns true when it just stopped, or is no longer known to stand (then
    /// the samples of the stop say nothing). Standing is what the odometer reports (frames
    /// without motion for `[stop] no_pulse_time_s`), never its silence: a bus that falls
    /// silent is not a stop, and a car that stood may have driven off since.
    pub fn update_stopped(&mut self, cfg: &Config, t_us: i64) -> bool {
        if self.stopped {
            if self.odometer_silent_s(cfg, t_us).is_some() {
                self.stopped = false;
                return true;
            }
            return false;
        }
        match (self.last_motion_us, self.last_odometer_us) {
            (Some(moved), Some(reported))
                if (reported - moved) as f64 * 1e-6 >= cfg.stop.no_pulse_time_s
                    && self.odometer_silent_s(cfg, t_us).is_none() =>
            {
                self.stopped = true;
                self.stop_detected_us = t_us;
                self.speed = 0.0;
                self.motion.clear();
                true
            }
            _ => false,
        }
    }

    /// A yaw-rate sample: `rate` rad/s counter-clockwise as measured, the sensor's
    /// temperature if known. Integrates the heading with `cal` while moving.
    pub fn yaw(
        &mut self,
        cfg: &Config,
        cal: &mut Calibration,
        t_us: i64,
        rate: f64,
        temperature_c: Option<f64>,
    ) -> YawStep {
        if !rate.is_finite() || temperature_c.is_some_and(|t| !t.is_finite()) {
            return YawStep::Invalid;
        }
        self.started_us.get_or_insert(t_us);
        // a sample ends any silence of the gyro
        let unseen_turn = std::mem::take(&mut self.unseen_turn);
        let distance_unseen = std::mem::take(&mut self.distance_unseen_since_yaw);
        let Some(prev) = self.last_yaw_us.replace(t_us) else {
            self.temperature = temperature_c;
            self.first_temperature_us = temperature_c.map(|_| t_us);
            return YawStep::None;
        };
        let dt = (t_us - prev) as f64 * 1e-6;
        if dt < 0.0 {
            self.last_yaw_us = Some(prev);
            return YawStep::Backwards;
        }
        if dt == 0.0 {
            return YawStep::None;
        }
        if let Some(t) = temperature_c {
            let smoothed = match self.temperature {
                Some(t0) => t0 + (t - t0) * dt / (TEMPERATURE_TAU_S + dt),
                None => t,
            };
            self.temperature = Some(smoothed);
            let first = *self.first_temperature_us.get_or_insert(t_us);
            // the reference is the smoothed temperature once the smoothing has settled (a
            // single reading's noise would otherwise become a bias)
            if cal.temp_ref.is_none()
                && (t_us - first) as f64 * 1e-6 >= TEMPERATURE_SETTLED_TAUS * TEMPERATURE_TAU_S
            {
                cal.temp_ref = Some(smoothed);
            }
        }
        if dt > cfg.integration.max_gap_s {
            return YawStep::Gap {
                dt,
                unseen_turn_var: self.gap_turn_var(cfg, t_us, dt, unseen_turn, distance_unseen),
            };
        }
        let dtemp = cal.dtemp(self.regressor());
        if self.stopped {
            // a standing car does not turn: the heading is frozen and the sample observes
            // the bias once the car has settled
            self.rate_cw = 0.0;
            let settled = (t_us - self.stop_detected_us) as f64 * 1e-6 >= cfg.stop.settling_time_s;
            return YawStep::Standing {
                dt,
                measured: rate,
                dtemp,
                settled,
            };
        }
        let true_rate = cal.true_rate(rate, dtemp);
        self.heading -= true_rate * dt;
        self.turned += (true_rate * dt).abs();
        self.regressed += (dtemp * dt).abs();
        self.rate_cw = -true_rate;
        YawStep::Turn {
            dt,
            rate: true_rate,
            dtemp,
        }
    }

    /// The distance travelled, forwards or backwards (m; never reset, the odometer scale
    /// applied as it was at each step).
    pub fn travelled(&self) -> f64 {
        self.odometer_m
    }

    /// The sum of the heading's absolute changes while moving (rad; never reset).
    pub fn turned(&self) -> f64 {
        self.turned
    }

    /// The sum of the bias regressor's absolute value over the moving yaw steps, times
    /// their length (degC s, or m for the speed regressor; never reset).
    pub fn regressed(&self) -> f64 {
        self.regressed
    }

    /// True if this odometer increment means the standing car moves again.
    pub fn starts_moving(&self, metres: f64) -> bool {
        self.stopped && metres != 0.0 && metres.is_finite()
    }

    /// An odometer increment (`metres` as measured, signed). Moves the pose along the
    /// heading at the middle of the odometer interval.
    pub fn odometer(
        &mut self,
        cfg: &Config,
        cal: &Calibration,
        t_us: i64,
        metres: f64,
    ) -> Option<Step> {
        self.started_us.get_or_insert(t_us);
        self.odometer_seen = true;
        self.odometer_lost = false;
        // the first increment after a fix that found the odometer silent may span the
        // silence (a counter that bridged it): only its part after the fix is new
        let metres = match (self.bridged_from_us.take(), self.last_odometer_us) {
            (Some(from), Some(lost_at)) if t_us > from => {
                metres * ((t_us - lost_at.max(from)) as f64 / (t_us - from) as f64)
            }
            _ => metres,
        };
        let Some(tp) = self.last_odometer_us.replace(t_us) else {
            self.last_motion_us = Some(t_us);
            return None;
        };
        let t_us = t_us.max(tp);
        self.last_odometer_us = Some(t_us);
        self.odometer_period_us = t_us - tp;
        if metres == 0.0 {
            return None;
        }
        self.reversing = metres < 0.0;
        let distance = metres * (1.0 + cal.odo_scale);
        self.odometer_m += distance.abs();
        self.last_step_m = distance.abs();
        self.update_speed(t_us);
        self.last_motion_us = Some(t_us);
        self.stopped = false;
        // heading at the middle of the odometer interval (the gyro ran ahead of it)
        let t_mid = tp + (t_us - tp) / 2;
        let back = (self.last_yaw_us.unwrap_or(t_us) - t_mid) as f64 * 1e-6;
        let heading = self.heading - self.rate_cw * back.clamp(0.0, cfg.integration.max_gap_s);
        let (sin, cos) = heading.sin_cos();
        let d = [distance * sin, distance * cos];
        self.east += d[0];
        self.north += d[1];
        self.track[0] += d[0];
        self.track[1] += d[1];
        self.distance_since_fix += distance.abs();
        self.push_history(t_us);
        Some(Step {
            measured: metres,
            distance,
            heading_sin_cos: (sin, cos),
            unseen_m: 0.0,
            unseen_turn_var: self.unseen_turn_var(cfg, t_us, distance.abs()),
        })
    }

    /// A step of `length` m at `t_us`: while the yaw rate has been silent for over
    /// `[integration] max_gap_s` (or never spoke), the variance the heading grows by, so
    /// that its sigma is that of the turn a car can make over the silence's distance and
    /// time ([`noise::unseen_turn_sigma`]).
    fn unseen_turn_var(&mut self, cfg: &Config, t_us: i64, length: f64) -> f64 {
        let Some(since) = self.last_yaw_us.or(self.started_us) else {
            return 0.0;
        };
        self.unseen_turn.0 += length;
        let silent_s = (t_us - since) as f64 * 1e-6;
        if silent_s <= cfg.integration.max_gap_s {
            return 0.0;
        }
        let (driven, given) = self.unseen_turn;
        let unseen_s = (t_us - since.max(self.heading_found_us.unwrap_or(since))) as f64 * 1e-6;
        let sigma = unseen_turn_bound(driven, unseen_s, self.distance_unseen_since_yaw);
        self.unseen_turn.1 = sigma.max(given);
        self.give_unseen_turn(sigma, given)
    }

    /// The filter has an unseen turn of `given` (1 sigma, rad) and the silence now allows
    /// `sigma`: the variance the heading grows by; past
    /// [`noise::HEADING_LOST_SIGMA_RAD`] the heading is lost.
    fn give_unseen_turn(&mut self, sigma: f64, given: f64) -> f64 {
        let sigma = sigma.max(given);
        self.heading_lost |= sigma > noise::HEADING_LOST_SIGMA_RAD;
        sigma * sigma - given * given
    }

    /// A gap of `dt` s in the yaw rate ending at `t_us`, in which the odometer's steps
    /// drove `driven` m and gave the filter an unseen turn of `given` rad (1 sigma): what the
    /// heading's variance grows by now. A car the odometer showed standing did not turn;
    /// where the odometer was silent too, or lost track in the gap (`distance_unseen`), the
    /// distance is unknown and the turn is bounded by the time alone
    /// ([`noise::unseen_turn_sigma_in`]).
    fn gap_turn_var(
        &mut self,
        cfg: &Config,
        t_us: i64,
        dt: f64,
        (driven, given): (f64, f64),
        distance_unseen: bool,
    ) -> f64 {
        if self.stopped {
            return 0.0;
        }
        // (since a fix that started the heading afresh in the gap, if one did)
        let found = self
            .heading_found_us
            .map_or(0.0, |f| (t_us - f) as f64 * 1e-6);
        let dt = if found > 0.0 { dt.min(found) } else { dt };
        let distance_unseen = distance_unseen || self.odometer_silent_s(cfg, t_us).is_some();
        self.give_unseen_turn(unseen_turn_bound(driven, dt, distance_unseen), given)
    }

    /// The gyro was silent while the car may have turned more than a linear update can
    /// take: the heading is lost ([`noise::HEADING_LOST_SIGMA_RAD`]).
    pub fn heading_lost(&self) -> bool {
        self.heading_lost
    }

    /// An input at `t_us` that is not motion (a fix) while the yaw rate has been silent for
    /// over `max_gap_s` and the odometer too (or it lost track meanwhile): the car may have
    /// turned as fast as a car can for all that time, and the heading is lost if that is
    /// past [`noise::HEADING_LOST_SIGMA_RAD`]. (With the odometer speaking, its steps have
    /// grown the heading's variance already.)
    pub fn check_yaw_silence(&mut self, cfg: &Config, t_us: i64) {
        self.heading_lost = self.heading_lost_at(cfg, t_us);
    }

    /// Is the heading lost at `t_us`: lost already, or by a silence of the yaw rate and the
    /// odometer until then ([`Self::check_yaw_silence`])? (The outputs during a silence.)
    pub fn heading_lost_at(&self, cfg: &Config, t_us: i64) -> bool {
        let Some(since) = self.last_yaw_us.or(self.started_us) else {
            return self.heading_lost;
        };
        let since = since.max(self.heading_found_us.unwrap_or(since));
        let silent_s = (t_us - since) as f64 * 1e-6;
        let distance_unseen =
            self.distance_unseen_since_yaw || self.odometer_silent_s(cfg, t_us).is_some();
        self.heading_lost
            || (!self.stopped
                && silent_s > cfg.integration.max_gap_s
                && distance_unseen
                && unseen_turn_bound(0.0, silent_s, true) > noise::HEADING_LOST_SIGMA_RAD)
    }

    /// A fix at `t_us` starts the heading afresh (the unaligned frame).
    pub fn heading_found(&mut self, t_us: i64) {
        self.heading_lost = false;
        // the unseen turn counts afresh from here
        self.unseen_turn = (0.0, 0.0);
        self.distance_unseen_since_yaw = false;
        self.heading_found_us = Some(t_us);
    }

    /// How long (s) the odometer has been silent at `t_us`: since its last input, or since
    /// the first input of any kind. `None` while it speaks: a silence up to `[integration]
    /// max_gap_s` is a frame late, unless it has lost track or never spoke.
    pub fn odometer_silent_s(&self, cfg: &Config, t_us: i64) -> Option<f64> {
        let since = self.last_odometer_us.or(self.started_us)?;
        let s = ((t_us - since) as f64 * 1e-6).max(0.0);
        let speaking = self.odometer_seen && !self.odometer_lost;
        (!speaking || s > cfg.integration.max_gap_s).then_some(s)
    }

    /// An input at `t_us` that is not motion (a fix): without any motion input yet, the
    /// odometer is silent from here.
    pub fn note_input(&mut self, t_us: i64) {
        self.started_us.get_or_insert(t_us);
    }

    /// The time (s) the next odometer increment at `t_us` spans: since the last input, or
    /// since the one before a fix that found the odometer silent (a bridging increment).
    pub fn odometer_span_s(&self, t_us: i64) -> Option<f64> {
        let from = self.bridged_from_us.or(self.last_odometer_us)?;
        Some(((t_us - from) as f64 * 1e-6).max(0.0))
    }

    /// 1 sigma (m) of the distance the car may have gone in `silent_s` without odometer
    /// input ([`noise::unseen_travel_sigma`]): from its last speed, or from the top speed
    /// of any car if the odometer never spoke (its speed is unknown, not zero).
    pub fn unseen_sigma(&self, silent_s: f64) -> f64 {
        let speed = if self.odometer_seen {
            self.speed
        } else {
            crate::odometer::MAX_SPEED_MPS
        };
        noise::unseen_travel_sigma(speed, silent_s)
    }

    /// The odometer has lost track (a restart, a gap, a fix in its silence) and no input
    /// has come since: a further loss is the same silence.
    pub fn odometer_is_lost(&self) -> bool {
        self.odometer_lost
    }

    /// The odometer lost track at `t_us` (a counter restarted, a gap in a speed signal, a
    /// fix while it is silent: `bridgeable`, the counter may yet deliver the distance):
    /// the distance since its last input is unseen. The pose stays; the step carries the
    /// distance the car may have gone meanwhile, and the odometer starts again from here.
    pub fn odometer_lost(&mut self, t_us: i64, bridgeable: bool) -> Step {
        self.started_us.get_or_insert(t_us);
        let since = self.last_odometer_us.or(self.started_us).unwrap_or(t_us);
        // a restart's next increment starts at the restart; a bridging one at the last input
        self.bridged_from_us = if bridgeable {
            self.bridged_from_us.or(self.last_odometer_us)
        } else {
            None
        };
        let silent_s = ((t_us - since) as f64 * 1e-6).max(0.0);
        let unseen_m = self.unseen_sigma(silent_s);
        // it starts again from here, as if it had just seen motion: silence is no stop
        self.last_odometer_us = Some(t_us.max(since));
        self.last_motion_us = self.last_odometer_us;
        self.odometer_lost = true;
        self.distance_unseen_since_yaw = true;
        self.motion.clear();
        let (sin, cos) = self.heading.sin_cos();
        Step {
            measured: 0.0,
            distance: 0.0,
            heading_sin_cos: (sin, cos),
            unseen_m,
            unseen_turn_var: 0.0,
        }
    }

    /// The position at `t_us`, at or after the last odometer frame. The pose is that of
    /// the last frame that moved it (a counter reads its count there; frames between two
    /// counts carry no motion), and the car has moved on since at its speed, along its
    /// heading: for at most the time the next count takes at this speed, and at least one
    /// odometer period (a bus that falls silent leaves the estimate one count or one
    /// period ahead, not running on), and at most `[integration] max_gap_s`; none while
    /// standing. An output stamped `t_us` carries this, not the position at the last count
    /// (a pulse counter read every 20 ms at 6 m/s lags by up to its 0.39 m between counts).
    pub fn position_at(&self, cfg: &Config, t_us: i64) -> [f64; 2] {
        self.extrapolated(cfg.integration.max_gap_s, t_us)
    }

    /// [`Kinematics::position_at`], an odometer silence of over `max_gap_s` standing still.
    fn extrapolated(&self, max_gap_s: f64, t_us: i64) -> [f64; 2] {
        let Some(last) = self.last_motion_us.filter(|_| !self.stopped) else {
            return [self.east, self.north];
        };
        let period = self.odometer_period_us as f64 * 1e-6;
        let next_count = if self.speed > 0.0 {
            self.last_step_m / self.speed
        } else {
            0.0
        };
        let dt = ((t_us - last) as f64 * 1e-6)
            .min(period.max(next_count))
            .clamp(0.0, max_gap_s);
        let v = if self.reversing {
            -self.speed
        } else {
            self.speed
        };
        let (sin, cos) = self.heading.sin_cos();
        [self.east + v * dt * sin, self.north + v * dt * cos]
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
        // the last pose is always the current one; it replaces the one before while that
        // is within HISTORY_SPACING_US of the pose before it
        let n = self.history.len();
        if n >= 2 && t_us - self.history[n - 2].0 < HISTORY_SPACING_US {
            self.history.pop_back();
        } else if n == HISTORY {
            self.history.pop_front();
        }
        self.history.push_back((t_us, self.track, self.heading));
    }

    /// The same motion in a frame turned counter-clockwise by `theta` (rad) about `pivot`:
    /// the position turned about it, the heading (clockwise from north) less `theta`, and
    /// the recent steps turned with them (so that [`Kinematics::since`] gives the
    /// displacement in the new frame).
    pub fn turn_about(&mut self, pivot: [f64; 2], theta: f64) {
        let q = super::beacons::rotate([self.east - pivot[0], self.north - pivot[1]], theta);
        self.east = pivot[0] + q[0];
        self.north = pivot[1] + q[1];
        self.heading -= theta;
        self.track = super::beacons::rotate(self.track, theta);
        for (_, track, heading) in &mut self.history {
            *track = super::beacons::rotate(*track, theta);
            *heading -= theta;
        }
    }

    /// Forget the recent steps (after the pose was reset or rotated: displacements
    /// across that instant mean nothing). The current pose starts the history.
    pub fn restart_history(&mut self, t_us: i64) {
        self.history.clear();
        self.push_history(t_us);
    }

    /// Is `t_us` at or after the last step the pose took (so that [`Kinematics::since`]
    /// extrapolates to it)?
    pub fn after_last_step(&self, t_us: i64) -> bool {
        self.history.back().is_none_or(|p| p.0 <= t_us)
    }

    /// The displacement from `t_us` to now and the heading at `t_us` (interpolated in the
    /// recent history; before it, the oldest entry). "Now" is the pose, which the last
    /// odometer frame moved: an instant after that frame (a beacon's cut-off between two
    /// frames of a 10 Hz odometer, 1.4 m apart at 50 km/h) is where the car had gone on at
    /// its speed since, as an output there says ([`Kinematics::position_at`]); the
    /// displacement to it is negative.
    pub fn since(&self, max_gap_s: f64, t_us: i64) -> ([f64; 2], f64) {
        let h = &self.history;
        let ahead = || {
            let p = self.extrapolated(max_gap_s, t_us);
            [
                self.track[0] + p[0] - self.east,
                self.track[1] + p[1] - self.north,
            ]
        };
        let (track, heading) = match h.iter().rposition(|p| p.0 <= t_us) {
            None => h
                .front()
                .map_or_else(|| (ahead(), self.heading), |p| (p.1, p.2)),
            Some(i) if i + 1 == h.len() => (ahead(), self.heading),
            Some(i) => {
                let (a, b) = (h[i], h[i + 1]);
                let f = (t_us - a.0) as f64 / (b.0 - a.0).max(1) as f64;
                (
                    [
                        a.1[0] + f * (b.1[0] - a.1[0]),
                        a.1[1] + f * (b.1[1] - a.1[1]),
                    ],
                    a.2 + f * (b.2 - a.2),
                )
            }
        };
        (
            [self.track[0] - track[0], self.track[1] - track[1]],
            heading,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The car's displacement since a passage 6.5 s back (the contract's longest
    /// DetectionDelay is 6.55 s) is the distance driven since, whatever the distance
    /// signal's rate: at 100 and 400 increments per second too, not only the contract's 50.
    #[test]
    fn the_pose_history_reaches_past_the_longest_detection_delay_at_any_rate() {
        let cfg = Config::default();
        let cal = Calibration::nominal(0.0);
        for hz in [50, 100, 400] {
            let mut k = Kinematics::new();
            let period = 1_000_000 / hz;
            let step_m = 10.0 / f64::from(u32::try_from(hz).unwrap()); // 10 m/s
            let mut t = 0;
            k.odometer(&cfg, &cal, t, 0.0);
            for _ in 0..(12 * hz) {
                t += period;
                k.odometer(&cfg, &cal, t, step_m);
            }
            let (delta, _) = k.since(cfg.integration.max_gap_s, t - 6_500_000);
            let driven = delta[0].hypot(delta[1]);
            assert!((driven - 65.0).abs() < 1e-6, "{hz} Hz: {driven} m");
        }
    }

    /// A drive turned onto the map about a point: the car 100 m north of the origin heading
    /// north, turned a quarter turn clockwise about (50, 20), is at (130, 70) heading east,
    /// and the last seconds' displacement (what a fix's cut-off reads) turns with it.
    #[test]
    fn a_track_turned_about_a_point_keeps_its_shape() {
        let cfg = Config::default();
        let cal = Calibration::nominal(0.0);
        let mut k = Kinematics::new();
        let mut t = 0;
        k.odometer(&cfg, &cal, t, 0.0);
        for _ in 0..500 {
            t += 20_000;
            k.odometer(&cfg, &cal, t, 0.2); // 10 m/s north
        }
        let (before, heading_before) = k.since(cfg.integration.max_gap_s, t - 2_000_000);
        assert!((k.north - 100.0).abs() < 1e-9 && k.east.abs() < 1e-9);
        assert!(before[0].abs() < 1e-9 && (before[1] - 20.0).abs() < 1e-9);
        k.turn_about([50.0, 20.0], -std::f64::consts::FRAC_PI_2);
        assert!(
            (k.east - 130.0).abs() < 1e-9 && (k.north - 70.0).abs() < 1e-9,
            "{} {}",
            k.east,
            k.north
        );
        assert!((k.heading - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let (after, heading_after) = k.since(cfg.integration.max_gap_s, t - 2_000_000);
        assert!(
            (after[0] - 20.0).abs() < 1e-9 && after[1].abs() < 1e-9,
            "{after:?}"
        );
        assert!((heading_after - heading_before - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // the next step goes east
        t += 20_000;
        k.odometer(&cfg, &cal, t, 0.2);
        assert!((k.east - 130.2).abs() < 1e-9 && (k.north - 70.0).abs() < 1e-9);
    }
}
