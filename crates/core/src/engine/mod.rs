//! The dead-reckoning estimator: one error-state Kalman filter with a fixed-interval
//! smoother, pure and deterministic.
//!
//! Inputs are physical sensor events ([`Input`]: a yaw rate in deg/s with the sensor's
//! temperature if it has one, odometer increments in metres, beacon pages and passages)
//! with a time in microseconds; the engine has no clock, no I/O and no knowledge of CAN.
//! [`Engine::estimate`] reads the current estimate.
//!
//! One state vector and one covariance (`state`): position, heading, the yaw-rate bias and
//! its drift rate, the bias's temperature coefficient, the yaw-rate scale and the odometer
//! scale. A yaw rate made of two wheels' speeds ([`Engine::set_speed_proportional_bias`])
//! has no temperature: there the coefficient multiplies the signed speed, the turn that
//! unequal tyres read. How a drive is processed:
//! - **Propagation.** Each yaw-rate sample turns the nominal heading by the corrected rate
//!   (`kinematics`), each odometer increment moves the nominal position along it; the
//!   covariance follows with process noise from the physical sensor parameters (`noise`,
//!   `[filter]`).
//! - **Stops** (no odometer motion for `[stop] no_pulse_time_s`): the heading is frozen;
//!   the settled samples observe the bias (`observe::zero_rate`, one observation per
//!   batch of at most `[stop] batch_time_s`). They show the gyro's white noise too: where
//!   it is louder than `[filter] angle_random_walk_deg_per_sqrt_s`, the propagation uses it
//!   from the next stretch on (`noise::StandstillNoise`); one stop after another, their
//!   innovations show how fast the bias wanders, and a walk faster than `[filter]
//!   bias_random_walk_dps_per_sqrt_s` is used likewise (`noise::BiasWalkMatch`; a stop
//!   that shows one ends the stretch, so the next begins with it).
//! - **Beacons.** A passage is a position observation at `frame time - DetectionDelay`
//!   with the paper's error area (`observe::fix`), gated by a chi-square test of its
//!   normalised innovation (with the spread of a heading known to degrees,
//!   `observe::fix_spread`). Through the correlations every fix also corrects the heading,
//!   the bias, the gyro scale (a loop back to the same unit, a turning chord) and the
//!   odometer scale (a chord's length).
//! - **The unaligned start.** Before two beacons the heading is unknown and no linear
//!   filter can start from a uniform heading: the pose is dead-reckoned in a frame of its
//!   own, pivoting about the first fix (Mode 1). The second unit at least
//!   `[beacons] min_heading_baseline_m` away, its chord's length gated, turns the stretch
//!   since the pivot onto the map by the chord's direction, the turn itself a wide prior
//!   (`Engine::turn_stretch`), and is then an ordinary fix. A same-unit passage in Mode 1
//!   is an ordinary observation in the pivoting frame (the pivot does not move when it
//!   turns).
//! - **The learning phase.** While the bias is unknown a fix stays in the stretch, and
//!   every later fix's iterations apply it again about the trajectory they find
//!   (`Engine::update`): the chords are linearised about the bias the latest fix shows,
//!   not about the arc the unknown bias turned.
//! - **Retrospective correction** (`smoother`): the filter records its state over the
//!   stretch since the last fix (or the learning phase's first, or a restart of its
//!   bounded buffer) and keeps the inputs; the stops inside it, and the learning phase's
//!   fixes, stay in it as observations; after a stop or a
//!   fix it smooths the stretch and re-integrates it with the smoothed calibration: the estimate jumps to the corrected one (DR_STATUS.Corrected).
//!   A stop whose correction is small enough that the re-integration would move the
//!   estimate by less than the iterations' tolerances (`smoother::SecondOrder`) keeps the
//!   filter's update.
//! - **ErrorRadius** is the 95 % radius of the position covariance (`radius`) plus the
//!   odometer's reading step along the road and, once aligned, the heading's spread across
//!   the ellipse's long axis (`observe::heading_spread`); in Mode 1 it adds the full swing
//!   of the unknown rotation about the first fix instead (which bounds any spread).
//!
//! Counters ([`EngineCounters`]) live outside the state that is re-integrated.

pub mod beacons;
pub mod kinematics;
pub mod noise;
pub mod observe;
pub mod radius;
pub mod smoother;
pub mod state;

use crate::config::Config;
use crate::geo::LocalFrame;
use beacons::PageStore;
use kinematics::{Kinematics, YawStep};
use nalgebra::SMatrix;
use noise::Noise;
use observe::{CarThen, Innovation, TrackFix, ZeroRateBatch};
use serde::{Deserialize, Serialize};
use smoother::{FixEvent, StopEvent, Stretch};
use state::{
    BIAS, Calibration, DRIFT, E, Filter, Matrix, N, ODO, PSI, SCALE, TEMP, VARIANCE_FLOOR, Vector,
};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// A fix's innovation `y`, its covariance as the gate judges it `s` and the walk's part of
/// it per unit of the walk's density squared `a` (m, m^2, m^2 s^3/rad^2), and the time since
/// its stretch began (s): [`noise::BiasWalkMatch::add_fix`].
struct FixWalkEvidence {
    y: nalgebra::SVector<f64, 2>,
    s: SMatrix<f64, 2, 2>,
    a: SMatrix<f64, 2, 2>,
    since_s: f64,
}

/// Every state of the filter (`Engine::start_stretch_after`: all of them afresh).
const ALL_STATES: [usize; state::DIM] = [E, N, PSI, BIAS, DRIFT, TEMP, SCALE, ODO];
/// Inputs per second the re-integration buffer is sized for (the contract's 150/s, with
/// room for a faster car bus).
const MAX_INPUT_RATE_HZ: f64 = 400.0;
/// An odometer increment beyond this (m) in one frame is not a car moving: no car covers
/// it in the longest step the engine integrates over.
const MAX_SPEED_MPS: f64 = 100.0;
/// The odometer scale error is held within this fraction: a larger one is a wrong
/// `metres_per_count`, not tyre wear (counted like the gyro scale's bound).
const MAX_ODOMETER_SCALE_ERROR: f64 = 0.2;
/// A passage reported more than this after the car passed the unit (s) is not used: the
/// contract's DetectionDelay field ends at 6.55 s, and the pose history reaches further.
const MAX_DETECTION_DELAY_S: f64 = 10.0;
/// Two rejected fixes of different units re-anchor the estimate when their distance on the
/// map and the dead-reckoned one agree within the gate's floor or this fraction of it,
/// whichever is larger: the odometer's scale and a few degrees of heading error shorten a
/// dead-reckoned chord by far less.
const REANCHOR_LENGTH_FRACTION: f64 = 0.05;
/// A saved zero point further than this from the configured one (mV; 8 deg/s at 25 mV per
/// deg/s) is no gyro's at rest: the display values of a file without the filter's
/// calibration are not restored.
const MAX_RESTORED_ZERO_OFFSET_MV: f64 = 200.0;
/// A saved bias beyond this (deg/s) is no yaw-rate sensor's at rest (the contract gyro's
/// tolerance is 0.24 deg/s, an ESC sensor's over life 3.75 deg/s).
const MAX_RESTORED_BIAS_DPS: f64 = 50.0;
/// At most this many standing samples wait to join a stop's batch (`[stop]
/// no_pulse_time_s` of them at up to 400 samples per second, bounded).
const MAX_PENDING_SAMPLES: usize = 4096;
/// A retrospective correction that moves the estimate less than this (m, rad) is not
/// reported as one.
const CORRECTED_EPSILON: f64 = 1e-3;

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
    /// The odometer lost track: the distance since its last input is unknown, and the
    /// next input counts from here. `restarted`: for good (a counter that restarted, a gap
    /// in a speed signal); else a fix found it silent, and its next increment may yet span
    /// the silence (only its part after the fix counts).
    OdometerLost { restarted: bool },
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
    /// Aligned and gyro sensitivity (scale) known within `[filter] scale_valid_sigma`.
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
    /// Position covariance (m^2): east, east-north, north: the filter's own plus the
    /// odometer's reading step along the road ([`noise::Noise::odometer_step`]) and, once
    /// aligned, the heading's spread across the long axis ([`observe::heading_spread`]). In Mode 1
    /// in the unaligned frame (the radius adds the unknown rotation).
    pub covariance_m2: [f64; 3],
    /// Heading 1 sigma (deg); 180 while the heading is unknown.
    pub heading_sigma_deg: f64,
    pub stopped: bool,
    pub zero_point_valid: bool,
    pub sensitivity_valid: bool,
    pub distance_since_fix_m: f64,
    /// The filter's sensor calibration: yaw-rate bias (deg/s, at the current temperature),
    /// scale error (measured = (1 + e) true) and odometer scale error (true = (1 + e)
    /// measured).
    pub yaw_bias_dps: f64,
    pub yaw_scale_error: f64,
    pub odometer_scale_error: f64,
    /// Their 1-sigma uncertainties (deg/s, fraction, fraction); the bias's is that of the
    /// bias at the current temperature (`Filter::total_bias_sigma`).
    pub calibration_sigma: [f64; 3],
    /// The same on the contract gyro's and speed sensor's scales (DR_CALIBRATION).
    pub zero_point_mv: f64,
    pub sensitivity_mv_per_dps: f64,
    pub distance_per_pulse_m: f64,
    /// Normalised innovation squared of the last accepted fix.
    pub last_fix_nis: Option<f64>,
}

/// What the engine rejected, corrected or noticed (all visible in diagnostics).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EngineCounters {
    pub fixes: u64,
    pub rejected_fixes: u64,
    pub unusable_passages: u64,
    pub reanchors: u64,
    /// Accepted fixes that the updated estimate still could not explain (its residual
    /// beyond the gate against the fix's own noise: the linearisation failed, as with a
    /// heading error of tens of degrees): the estimate restarts from the fix (Mode 1).
    pub unexplained_fixes: u64,
    pub heading_alignments: u64,
    pub short_baselines: u64,
    /// Times the yaw-rate scale or the odometer scale estimate reached its bound.
    pub scale_limited: u64,
    /// Stop (zero-rate) observations applied, and rejected by their gate.
    pub zero_point_measurements: u64,
    pub zero_point_rejected: u64,
    pub retro_corrections: u64,
    /// Stops' updates exact to a millimetre as they were (no re-run of the stretch; counted
    /// in `retro_corrections` too).
    pub linear_updates: u64,
    /// Fixes and stops whose innovation said the covariance had become too confident (the
    /// covariance over the stretch scaled up: `Engine::inflate`).
    pub covariance_inflations: u64,
    /// Smoother passes that could not factor a covariance (the filter's result stands).
    pub smoother_failures: u64,
    pub buffer_restarts: u64,
    pub time_backwards: u64,
    pub time_gaps: u64,
    pub invalid_inputs: u64,
    pub restored_positions_discarded: u64,
    /// The odometer lost track: a counter that restarted, a gap in a speed signal, a fix
    /// while it was silent for over `[integration] max_gap_s`.
    pub odometer_losses: u64,
    /// Fixes that found the heading lost (the yaw rate silent while the car may have
    /// turned more than a linear update can take): the unaligned frame started there.
    pub headings_lost: u64,
}

/// What survives a restart (serialised by the gateway's persistence).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PersistedState {
    /// The zero point in use at save time (as DR_CALIBRATION shows it) ...
    pub zero_point_mv: f64,
    pub zero_point_valid: bool,
    pub sensitivity_mv_per_dps: f64,
    pub sensitivity_valid: bool,
    pub distance_per_pulse_m: f64,
    /// The filter's calibration and its uncertainty: what a restart resumes from (the
    /// fields above are its display, and the fallback for files without it).
    #[serde(default)]
    pub calibration: Option<PersistedCalibration>,
    /// Last position; `None` when no position was known.
    pub position: Option<PersistedPosition>,
}

/// The filter's calibration states in physical units.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PersistedCalibration {
    pub yaw_bias_dps: f64,
    pub bias_drift_dps_per_s: f64,
    pub temperature_coefficient_dps_per_c: f64,
    pub reference_temperature_c: Option<f64>,
    pub yaw_scale_error: f64,
    pub odometer_scale_error: f64,
    /// Covariance of (bias deg/s, drift deg/s^2, temperature coefficient deg/s/degC,
    /// scale, odometer scale), row-major 5 x 5.
    pub covariance: Vec<f64>,
    /// The "temperature coefficient" is the bias per m/s of speed of a yaw rate from
    /// wheel speeds ([`Engine::set_speed_proportional_bias`]; its reference is 0 m/s). A
    /// state saved with the other meaning restores that coefficient to its prior.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub bias_per_speed: bool,
    /// The gyro's white noise the stops measured ([`noise::StandstillNoise`]): a drive
    /// without stops keeps what the last one with stops measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub standstill_noise: Option<PersistedNoise>,
    /// The stops' evidence on the bias random walk ([`noise::BiasWalkMatch::evidence`]),
    /// oldest first: each stop's `[S - w, g, y^2]`, the variance of its innovation the
    /// model had right ((deg/s)^2), the time walked since the bias was last seen (s) and
    /// the innovation's square ((deg/s)^2). The next drive's stops add to it. What is not
    /// three numbers (a hand-edited file) is left out, not a reason to set the file aside.
    #[serde(
        default,
        skip_serializing_if = "Vec::is_empty",
        deserialize_with = "stops_that_read"
    )]
    pub bias_walk_stops: Vec<[f64; 3]>,
}

/// `bias_walk_stops` as saved, less what cannot be a stop's `[S - w, g, y^2]`
/// ([`noise::BiasWalkMatch::restored`] checks the numbers).
fn stops_that_read<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<[f64; 3]>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Entry {
        Stop([f64; 3]),
        Other(serde::de::IgnoredAny),
    }
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum List {
        Stops(Vec<Entry>),
        Other(serde::de::IgnoredAny),
    }
    Ok(match List::deserialize(d)? {
        List::Stops(entries) => entries
            .into_iter()
            .filter_map(|e| match e {
                Entry::Stop(s) => Some(s),
                Entry::Other(_) => None,
            })
            .collect(),
        List::Other(_) => Vec::new(),
    })
}

/// Say where the filter goes from the configured `[filter] key` to what `source` (the stops,
/// or the stops and fixes) showed, or back (`(before, now, configured)`, SI units; shown per
/// degree); not each time the value shown moves.
fn log_noise_change(
    what: &str,
    key: &str,
    source: &str,
    (before, now, configured): (f64, f64, f64),
) {
    if (now == configured) == (before == configured) {
        return;
    }
    if now == configured {
        tracing::info!(
            "{what}: the filter uses [filter] {key} = {:.5} again from here on ({source} no longer show more)",
            configured / DEG
        );
    } else {
        tracing::info!(
            "{what}: the filter uses what {source} show, {:.5} so far, instead of [filter] {key} = {:.5}",
            now / DEG,
            configured / DEG
        );
    }
}

/// [`noise::StandstillNoise`] in physical units.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PersistedNoise {
    /// The pooled angle random walk (deg/sqrt(s)) ...
    pub angle_random_walk_deg_per_sqrt_s: f64,
    /// ... over this many block differences.
    pub blocks: u64,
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

/// The pivot of the unaligned frame: where the first fix put the car (Mode 1).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Anchor {
    /// The unit that gave it (`None` for a restored position).
    beacon_id: Option<u16>,
    pos: [f64; 2],
}

/// A rejected fix, kept to recognise a consistent pair (the estimate was wrong, not the
/// beacons).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rejected {
    beacon_id: u16,
    pos: [f64; 2],
    dr: [f64; 2],
}

/// The engine.
#[derive(Debug, Clone)]
pub struct Engine {
    cfg: Config,
    noise: Noise,
    kin: Kinematics,
    filter: Filter,
    mode: Mode,
    frame: Option<LocalFrame>,
    anchor: Option<Anchor>,
    rejected: Option<Rejected>,
    pages: PageStore,
    batch: ZeroRateBatch,
    /// The gyro's white noise as the stops showed it (`noise::StandstillNoise`).
    standstill: noise::StandstillNoise,
    /// The bias random walk as the stops and fixes showed it (`noise::BiasWalkMatch`).
    bias_walk: noise::BiasWalkMatch,
    /// How the covariance at the stretch's start depended on the bias walk's density
    /// (`Filter::walk_sensitivity`): what lets a fix show the walk too.
    walk_sens: Matrix,
    /// Standing samples waiting to join the batch (see `yaw`).
    pending: std::collections::VecDeque<(i64, f64, f64)>,
    stretch: Stretch,
    /// Reused buffer of the smoother's output.
    smoothed: Vec<(i64, Calibration)>,
    counters: EngineCounters,
    corrected: bool,
    last_fix_nis: Option<f64>,
    /// The latest time an input or a tick brought (us).
    now_us: Option<i64>,
}

impl Engine {
    pub fn new(cfg: &Config) -> Self {
        let noise = Noise::from_config(cfg);
        let mut filter = Filter::new(Calibration::nominal(gyro_temp_coeff(cfg)), &noise);
        // the uncorrected baseline: the gyro's calibration is considered, not learnt
        for i in [BIAS, DRIFT, TEMP] {
            filter.learn[i] = cfg.stop.zero_point_correction;
        }
        filter.learn[SCALE] = cfg.gyro.calibrate_sensitivity;
        let interval_s = cfg.integration.smoother_interval_s;
        let minutes = cfg.integration.buffer_minutes;
        filter.log.configure(
            (interval_s * 1e6) as i64,
            (minutes * 60.0 / interval_s) as usize + 2,
        );
        let kin = Kinematics::new();
        let mut e = Self {
            cfg: cfg.clone(),
            noise,
            stretch: Stretch {
                start: kin.clone(),
                lin_offset: Vector::zeros(),
                inputs: Vec::new(),
                stops: Vec::new(),
                fixes: Vec::new(),
                max_inputs: (minutes * 60.0 * MAX_INPUT_RATE_HZ) as usize,
            },
            kin,
            filter,
            mode: Mode::NoPosition,
            frame: None,
            anchor: None,
            rejected: None,
            pages: PageStore::default(),
            batch: ZeroRateBatch::default(),
            standstill: noise::StandstillNoise::default(),
            bias_walk: noise::BiasWalkMatch::default(),
            walk_sens: Matrix::zeros(),
            pending: std::collections::VecDeque::new(),
            smoothed: Vec::new(),
            counters: EngineCounters::default(),
            corrected: false,
            last_fix_nis: None,
            now_us: None,
        };
        e.start_stretch(0);
        e
    }

    /// Process one input at time `t_us`.
    pub fn handle(&mut self, t_us: i64, input: Input) -> Outcome {
        self.tick(t_us);
        match input {
            Input::YawRate {
                deg_s,
                temperature_c,
            } => {
                if self.batch.duration_s() >= self.cfg.stop.batch_time_s {
                    self.observe_stop(t_us);
                }
                self.yaw(t_us, deg_s * DEG, temperature_c);
                self.buffer(t_us, input);
            }
            Input::Odometer { metres } => {
                // what the car can cover in the time the increment spans (a counter may
                // bridge a silence), and in any case in `max_gap_s`
                let span = self.kin.odometer_span_s(t_us).unwrap_or(0.0);
                let most = MAX_SPEED_MPS
                    * (span + crate::odometer::TIME_SLACK_S).max(self.cfg.integration.max_gap_s);
                if !metres.is_finite() || metres.abs() > most {
                    self.counters.invalid_inputs += 1;
                    // its distance is lost
                    if metres.is_finite() {
                        self.lose_odometer(t_us, true);
                    }
                    return Outcome::default();
                }
                if self.kin.starts_moving(metres) {
                    // the samples still pending may be of the car starting off
                    self.pending.clear();
                    self.observe_stop(t_us);
                    self.batch.clear();
                }
                if let Some(step) = self.kin.odometer(&self.cfg, &self.filter.cal, t_us, metres) {
                    self.filter.predict_step(&self.noise, &step);
                }
                self.filter.record(t_us);
                self.buffer(t_us, input);
            }
            Input::OdometerLost { restarted } => self.lose_odometer(t_us, restarted),
            Input::BeaconLatitude {
                beacon_id,
                latitude_deg,
            } => {
                if latitude_deg.is_finite() && latitude_deg.abs() <= 90.0 {
                    self.pages.set_latitude(beacon_id, t_us, latitude_deg);
                } else {
                    self.counters.invalid_inputs += 1;
                }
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
            }
            Input::BeaconPassage {
                beacon_id,
                detection_delay_s,
            } => return self.passage(t_us, beacon_id, detection_delay_s),
        }
        Outcome::default()
    }

    /// The odometer saw nothing since its last input: the position's covariance takes the
    /// distance the car may have gone ([`Kinematics::odometer_lost`]); buffered, so that a
    /// re-run of the stretch takes it too.
    fn lose_odometer(&mut self, t_us: i64, restarted: bool) {
        // one silence is one loss, however many fixes and restarts it holds
        self.counters.odometer_losses += u64::from(!self.kin.odometer_is_lost());
        let step = self.kin.odometer_lost(t_us, !restarted);
        self.filter.predict_step(&self.noise, &step);
        self.filter.record(t_us);
        self.buffer(t_us, Input::OdometerLost { restarted });
    }

    /// Let the time pass without input (live: a quiet bus). A standing car whose odometer
    /// falls silent is no longer known to stand ([`Kinematics::update_stopped`]).
    pub fn tick(&mut self, t_us: i64) {
        if self.now_us.is_none() {
            // the engine's clock starts at the first time it is told: the stretch it was
            // created with begins here, not at time zero (a log's times are Unix ones, and
            // the walk's sensitivity would take the decades before as walked)
            self.filter.start_stretch(t_us);
        }
        self.now_us = Some(self.now_us.map_or(t_us, |n| n.max(t_us)));
        if self.kin.update_stopped(&self.cfg, t_us) {
            self.batch.clear();
            self.pending.clear();
        }
    }

    fn yaw(&mut self, t_us: i64, rate: f64, temperature_c: Option<f64>) {
        match self
            .kin
            .yaw(&self.cfg, &mut self.filter.cal, t_us, rate, temperature_c)
        {
            YawStep::None => {}
            YawStep::Backwards => self.counters.time_backwards += 1,
            YawStep::Gap {
                dt,
                unseen_turn_var,
            } => {
                self.counters.time_gaps += 1;
                self.filter.predict_unseen_turn(unseen_turn_var);
                // the sensor's bias walked and drifted while nobody heard it
                self.filter.predict_idle(&self.noise, dt);
            }
            YawStep::Invalid => self.counters.invalid_inputs += 1,
            YawStep::Turn { dt, rate, dtemp } => {
                self.filter.predict_turn(&self.noise, dt, rate, dtemp);
            }
            YawStep::Standing {
                dt,
                measured,
                dtemp,
                settled,
            } => {
                self.filter.predict_idle(&self.noise, dt);
                if settled && self.cfg.stop.zero_point_correction {
                    // a sample joins the batch only once the odometer has had the time to
                    // show that the car did not move meanwhile (a car starting off turns
                    // before its first count arrives)
                    if self.pending.len() == MAX_PENDING_SAMPLES {
                        self.pending.pop_front();
                    }
                    self.pending.push_back((t_us, measured, dtemp));
                    let wait = (self.cfg.stop.no_pulse_time_s * 1e6) as i64;
                    while let Some(&(t, m, d)) = self.pending.front().filter(|p| t_us - p.0 >= wait)
                    {
                        self.batch.push(t, m, d, self.noise.yaw_rate_step);
                        self.pending.pop_front();
                    }
                }
            }
        }
        self.filter.record(t_us);
    }

    /// Keep a motion input for the re-integration; a stretch too long for the buffer
    /// starts afresh from now (the correction then covers the newest part only).
    fn buffer(&mut self, t_us: i64, input: Input) {
        if self.stretch.inputs.len() >= self.stretch.max_inputs || self.filter.log.is_full() {
            self.counters.buffer_restarts += 1;
            self.start_stretch(t_us);
            return;
        }
        self.stretch.inputs.push((t_us, input));
    }

    fn start_stretch(&mut self, t_us: i64) {
        self.start_stretch_after(t_us, &[]);
    }

    /// [`Engine::start_stretch`] where the states `afresh` were just reset (their errors
    /// owe nothing to the walk before).
    fn start_stretch_after(&mut self, t_us: i64, afresh: &[usize]) {
        let configured = self.cfg.filter.angle_random_walk_deg_per_sqrt_s * DEG;
        let arw = self.standstill.arw_in_use(configured);
        log_noise_change(
            "gyro white noise",
            "angle_random_walk_deg_per_sqrt_s",
            "the stops",
            (self.noise.arw, arw, configured),
        );
        self.noise.arw = arw;
        let configured = self.configured_bias_walk();
        let bias_rw = self.bias_walk.in_use(configured);
        log_noise_change(
            "bias random walk",
            "bias_random_walk_dps_per_sqrt_s",
            "the stops and fixes",
            (self.noise.bias_rw, bias_rw, configured),
        );
        self.walk_sens = self.filter.walk_sensitivity(&self.walk_sens, t_us);
        for &i in afresh {
            self.walk_sens.row_mut(i).fill(0.0);
            self.walk_sens.column_mut(i).fill(0.0);
        }
        // a walk found faster than the one filtered with: the covariance now is what it
        // would be had the filter walked so, to first order (`P + (q'^2 - q^2) dP/dq^2`; the
        // first order overstates it, as an update weighs the fixes more as the walk grows),
        // not only from here on
        let (was, now) = (self.noise.bias_rw, bias_rw);
        if now > was {
            let k = now * now - was * was;
            self.filter.p += self.walk_sens * k;
            self.filter.tidy();
        }
        self.noise.bias_rw = bias_rw;
        self.stretch.start = self.kin.clone();
        self.stretch.lin_offset = Vector::zeros();
        self.stretch.inputs.clear();
        self.stretch.stops.clear();
        self.stretch.fixes.clear();
        self.filter.start_stretch(t_us);
    }

    /// The stop's settled samples observe the bias; the stretch since the last anchor is
    /// smoothed and re-integrated with what they say.
    fn observe_stop(&mut self, t_us: i64) {
        let long_enough = self.batch.duration_s() >= self.cfg.stop.min_measure_time_s;
        // tested with the reading's own noise, applied with what it can add to the last
        // stops (a coarse reading's step: `observe::zero_rate`)
        let test = long_enough
            .then(|| observe::zero_rate_test(&self.noise, &self.filter, &self.batch, t_us))
            .flatten();
        let batch = std::mem::take(&mut self.batch);
        let Some(test) = test else { return };
        let inflated = test.nis > noise::ZERO_RATE_GATE_CHI2;
        if inflated && test.y[0].abs() > noise::ZERO_RATE_MAX_CHANGE_RAD_S {
            self.counters.zero_point_rejected += 1;
            tracing::debug!(nis = test.nis, "stop observation rejected");
            return;
        }
        // the walk's part of the test's variance per unit of q^2, `H D H^T` (s), read before
        // an inflation below scales the covariance it comes from
        let walked_s = {
            let d = self.filter.walk_sensitivity(&self.walk_sens, t_us);
            (test.h * d * test.h.transpose())[(0, 0)]
        };
        if inflated {
            // a real change of the bias, larger than the model allowed for
            let factor = self.inflate(&test, |_| SMatrix::zeros());
            tracing::debug!(
                nis = test.nis,
                factor,
                "the stop's bias is further than the covariance allowed: covariance inflated"
            );
        }
        // the car stood still: its samples show the gyro's white noise (used from the next
        // stretch on, so that every re-run of this one integrates it as it was)
        if let Some((sum, differences)) = batch.white_noise(self.noise.yaw_rate_step) {
            self.standstill.add(sum, differences);
        }
        let Some(inn) = observe::zero_rate(&self.noise, &self.filter, &batch, t_us) else {
            return;
        };
        tracing::debug!(
            innovation_dps = inn.y[0] / DEG,
            sigma_dps = inn.r[(0, 0)].sqrt() / DEG,
            "bias observed at a stop"
        );
        self.counters.zero_point_measurements += 1;
        // how far the bias went since it was last seen, against how far the model let it go
        // (used from the next stretch on, as the white noise above)
        tracing::debug!(
            innovation_dps = test.y[0] / DEG,
            predicted_sigma_dps = test.s[(0, 0)].sqrt() / DEG,
            walked_s,
            inflated,
            "bias walk evidence"
        );
        self.bias_walk.add(
            test.y[0],
            test.s[(0, 0)],
            walked_s,
            self.noise.bias_rw.powi(2) * walked_s,
        );
        self.update(t_us, &inn, Event::Stop(batch), |noise, _, f| {
            observe::zero_rate(noise, f, &batch, t_us)
        });
    }

    /// Apply an observation at `t_us`, the end of the stretch so far, as an iterated
    /// smoother: the filter's update (`inn`, linearised along the nominal trajectory), then
    /// Gauss-Newton iterations of the smoother over the stretch with the same observation
    /// (`observe`, evaluated on each re-run). A stop's observation stays in the stretch, to
    /// be re-applied by later iterations, and a pose change it makes is a retrospective
    /// correction (DR_STATUS.Corrected). A fix ends the stretch once the bias is known
    /// ([`Engine::learning`]); before, it stays in it too: the next fix's iterations
    /// linearise it again about the bias that fix shows (a chord linearised about the arc
    /// an unknown bias turns learns the odometer scale from the arc's tangent, and keeps
    /// that error once the bias is known).
    fn update<const M: usize>(
        &mut self,
        t_us: i64,
        inn: &Innovation<M>,
        event: Event,
        observe: impl Fn(&Noise, &Kinematics, &Filter) -> Option<Innovation<M>>,
    ) {
        self.filter.close_node(t_us);
        let before = [self.kin.east, self.kin.north, self.kin.heading];
        let dx = inn.apply(&mut self.filter);
        let linear = matches!(event, Event::Stop(_));
        match self.relinearise(&dx, linear, &observe) {
            Relinearised::Rerun(r, offset, m, delta) => {
                self.adopt(r, offset, &m, &delta);
                self.counters.retro_corrections += 1;
            }
            outcome @ (Relinearised::Linear | Relinearised::Failed) => {
                if matches!(outcome, Relinearised::Linear) {
                    self.counters.retro_corrections += 1;
                    self.counters.linear_updates += 1;
                } else {
                    self.counters.smoother_failures += 1;
                }
                let pre = self.filter.cal;
                self.inject(&dx);
                self.filter
                    .log
                    .settle_last(&self.filter.p, &dx, &Vector::zeros(), &pre);
            }
        }
        tracing::trace!(
            y = ?inn.y.as_slice(),
            nis = inn.nis,
            de = self.kin.east - before[0],
            dn = self.kin.north - before[1],
            dpsi_deg = (self.kin.heading - before[2]) / DEG,
            bias_dps = self.filter.cal.bias / DEG,
            drift_dps_per_s = self.filter.cal.drift / DEG,
            temp_dps_per_c = self.filter.cal.temp_coeff / DEG,
            scale = self.filter.cal.scale,
            odo = self.filter.cal.odo_scale,
            sigma = ?self.filter.p.diagonal().map(f64::sqrt).as_slice(),
            "update"
        );
        match event {
            Event::Stop(batch) => {
                let moved = (self.kin.east - before[0])
                    .hypot(self.kin.north - before[1])
                    .max((self.kin.heading - before[2]).abs());
                self.corrected |= moved > CORRECTED_EPSILON;
                self.stretch.stops.push(StopEvent {
                    at: self.stretch.inputs.len(),
                    t_us,
                    batch,
                });
                // a stop that shows the bias walking faster than the filter walks it ends
                // the stretch, so that the walk it shows is taken up now (the covariance
                // raised to it) rather than at the next fix, a loop of signal stops later
                // ... and so does one that shows the bias the stretch's fixes were kept
                // for
                let walk_faster =
                    self.bias_walk.in_use(self.configured_bias_walk()) > self.noise.bias_rw;
                // (known where the fixes learnt it: a standing car's wheels read no tyre
                // mismatch, so a wheel rate's bias is judged at the last fix's speed)
                let fixes_done = self
                    .stretch
                    .fixes
                    .last()
                    .is_some_and(|f| self.bias_known_at(f.regressor));
                if walk_faster || fixes_done {
                    self.start_stretch(t_us);
                }
            }
            Event::Fix(fix) if self.learning() => self.stretch.fixes.push(FixEvent {
                at: self.stretch.inputs.len(),
                t_us,
                fix,
                regressor: self.kin.regressor(),
            }),
            Event::Fix(_) => self.start_stretch(t_us),
        }
    }

    /// The heading's rate error is still being learnt: the bias at the current temperature
    /// not yet known within `[filter] bias_valid_sigma_dps` (a chord's bend grows with the
    /// square of the rate error's turn over it; at that bound it is 3 deg a minute, a
    /// hundredth of a percent of the chord).
    fn learning(&self) -> bool {
        self.filter.learn[BIAS] && !self.bias_known()
    }

    /// Take a re-run of the stretch (linearised `offset` from its start) as the estimate,
    /// moved by `delta` from that linearisation, whose prior's mean there was `m`.
    fn adopt(&mut self, r: smoother::Rerun, offset: Vector, m: &Vector, delta: &Vector) {
        // the distance since the last fix is the live one (the re-run started mid-way)
        let distance_since_fix = self.kin.distance_since_fix;
        self.kin = r.kin;
        self.kin.distance_since_fix = distance_since_fix;
        let lin = r.filter.cal;
        self.filter.cal = lin;
        self.filter.p = r.filter.p;
        self.filter.log = r.filter.log;
        self.stretch.lin_offset = offset;
        self.inject(delta);
        self.filter.log.settle_last(&self.filter.p, delta, m, &lin);
    }

    /// Gauss-Newton iterations of the smoother about the trajectory the last one found,
    /// from the filter's update `dx` (see `smoother`). No re-run for an observation linear
    /// in the state (`linear_observation`: a stop's bias) whose update is already exact to
    /// the iterations' tolerances, a millimetre at the stretch's end and
    /// `SMOOTHER_CONVERGED_RAD` in the heading ([`smoother::SecondOrder`]: most stops,
    /// whose corrections are small); a fix's or a chord's depends on the heading and is
    /// always iterated.
    fn relinearise<const M: usize>(
        &mut self,
        dx: &Vector,
        linear_observation: bool,
        observe: &impl Fn(&Noise, &Kinematics, &Filter) -> Option<Innovation<M>>,
    ) -> Relinearised {
        let learn = self.filter.learn;
        let nodes = self.filter.log.nodes();
        let (Some(node0), Some(node_end)) = (nodes.first().cloned(), nodes.last()) else {
            return Relinearised::Failed;
        };
        let (k, k0) = (&self.kin, &self.stretch.start);
        let shape = smoother::StretchShape {
            travelled_m: k.travelled() - k0.travelled(),
            turned_rad: k.turned() - k0.turned(),
            regressed: k.regressed() - k0.regressed(),
            duration_s: (node_end.t_us - node0.t_us) as f64 * 1e-6,
            scale: self.filter.cal.scale,
        };
        let mut end_dx = *dx;
        let mut offset = self.stretch.lin_offset;
        let mut last: Option<(smoother::Rerun, Vector, Vector, Vector)> = None;
        for _ in 0..noise::SMOOTHER_ITERATIONS {
            let nodes = last.as_ref().map_or(nodes, |(r, ..)| r.filter.log.nodes());
            let Some(smoothed) = smoother::smooth(nodes, &end_dx, &learn, &mut self.smoothed)
            else {
                return Relinearised::Failed;
            };
            if linear_observation && last.is_none() {
                let left_out = smoother::SecondOrder::of(&smoothed.largest, &shape);
                if left_out.position_m < self.noise.linear_update_m
                    && left_out.heading_rad < noise::SMOOTHER_CONVERGED_RAD
                {
                    return Relinearised::Linear;
                }
            }
            let start = smoothed.start;
            // the last re-run's linearisation point is where the estimate is: another
            // would re-integrate the same trajectory
            let converged = start[E].hypot(start[N]) < noise::SMOOTHER_CONVERGED_M
                && start[PSI].abs() < noise::SMOOTHER_CONVERGED_RAD;
            if converged && last.is_some() {
                break;
            }
            offset += start;
            let Some(mut r) = smoother::rerun(
                &self.cfg,
                &self.noise,
                &self.stretch,
                &node0,
                &self.filter.log,
                &learn,
                &offset,
                &self.smoothed,
            ) else {
                return Relinearised::Failed;
            };
            let Some(again) = observe(&self.noise, &r.kin, &r.filter) else {
                return Relinearised::Failed;
            };
            let m = r.filter.dx;
            end_dx = again.apply_about(&mut r.filter, &m);
            last = Some((r, offset, m, end_dx));
            if converged {
                break;
            }
        }
        match last {
            Some((r, offset, m, delta)) if self.plausible(&r.filter.cal.injected(&delta)) => {
                Relinearised::Rerun(r, offset, m, delta)
            }
            _ => Relinearised::Failed,
        }
    }

    /// Add an error-state correction to the nominal state (pose and calibration), holding
    /// the scales within their bounds.
    fn inject(&mut self, dx: &Vector) {
        self.kin.east += dx[E];
        self.kin.north += dx[N];
        self.kin.heading += dx[PSI];
        let cal = &mut self.filter.cal;
        cal.inject(dx);
        let bound = self.cfg.gyro.max_sensitivity_correction;
        if cal.scale.abs() > bound {
            cal.scale = cal.scale.clamp(-bound, bound);
            self.counters.scale_limited += 1;
        }
        if cal.odo_scale.abs() > MAX_ODOMETER_SCALE_ERROR {
            cal.odo_scale = cal
                .odo_scale
                .clamp(-MAX_ODOMETER_SCALE_ERROR, MAX_ODOMETER_SCALE_ERROR);
            self.counters.scale_limited += 1;
        }
    }

    /// A passage below roadside unit `beacon_id`.
    fn passage(&mut self, t_us: i64, beacon_id: u16, delay_s: f64) -> Outcome {
        if !delay_s.is_finite() || !(0.0..=MAX_DETECTION_DELAY_S).contains(&delay_s) {
            self.counters.invalid_inputs += 1;
            return Outcome::default();
        }
        let t_fix = t_us.saturating_sub((delay_s * 1e6).round() as i64);
        // a fix while the odometer is silent: the car may be anywhere it could have gone
        self.kin.note_input(t_us);
        if self
            .kin
            .odometer_silent_s(&self.cfg, t_us)
            .is_some_and(|s| s > 0.0)
        {
            self.lose_odometer(t_us, false);
        }
        // ... and with the yaw rate silent as well, the heading may be lost
        self.kin.check_yaw_silence(&self.cfg, t_us);
        let max_age = (self.cfg.beacons.info_max_age_s * 1e6) as i64;
        let Some((lat, lon)) = self
            .pages
            .position(beacon_id, t_fix, max_age)
            .or_else(|| beacons::from_table(&self.cfg.beacons.table, beacon_id))
        else {
            self.counters.unusable_passages += 1;
            return Outcome::default();
        };
        let b = &self.cfg.beacons;
        let frame = *self.frame.get_or_insert_with(|| {
            match (b.origin_latitude_deg, b.origin_longitude_deg) {
                (Some(a), Some(o)) => LocalFrame::new(a, o),
                _ => LocalFrame::new(lat, lon),
            }
        });
        let (be, bn) = frame.to_local(lat, lon);
        let (delta, heading_then) = self.kin.since(self.cfg.integration.max_gap_s, t_fix);
        let z = observe::fix_point(&self.noise, [be, bn], heading_then);
        let p_now = [self.kin.east, self.kin.north];
        let p_then = [p_now[0] - delta[0], p_now[1] - delta[1]];
        let fix = Fix {
            t_us,
            t_fix,
            beacon_id,
            beacon: [be, bn],
            z,
            delta,
            heading_then,
            speed: self.kin.speed,
            p_then,
        };
        let accepted = match (self.mode, self.anchor) {
            (Mode::NoPosition, _) | (_, None) => {
                self.start_frame(&fix);
                true
            }
            (Mode::Fixed, Some(a)) if a.beacon_id != Some(beacon_id) => {
                if self.kin.heading_lost() {
                    // the frame's heading is lost: no chord from its pivot, a new pivot
                    self.start_afresh(&fix)
                } else {
                    self.first_chord(&fix, a)
                }
            }
            _ => self.position_fix(&fix),
        };
        if !accepted {
            return Outcome::default();
        }
        self.rejected = None;
        self.mode = self.mode_now();
        if self.mode >= Mode::Aligned {
            // the last fix: a heading lost from here on turns the track about it
            self.anchor = Some(Anchor {
                beacon_id: Some(beacon_id),
                pos: [be, bn],
            });
        }
        // (negative while the pose, at the last odometer frame, has not reached the cut-off)
        let behind = self.kin.after_last_step(t_fix);
        self.kin.distance_since_fix = delta[0].hypot(delta[1]) * if behind { -1.0 } else { 1.0 };
        self.kin.restart_history(t_us);
        self.counters.fixes += 1;
        Outcome { fixed: true }
    }

    /// An ordinary fix (aligned, or the pivot unit again while unaligned): gated by its
    /// normalised innovation.
    fn position_fix(&mut self, f: &Fix) -> bool {
        let p_now = [self.kin.east, self.kin.north];
        let Some(inn) = observe::fix(
            &self.noise,
            &self.filter,
            p_now,
            f.delta,
            f.z,
            CarThen {
                heading: f.heading_then,
                speed: f.speed,
            },
        ) else {
            self.counters.invalid_inputs += 1;
            return false;
        };
        let jump = inn.y[0].hypot(inn.y[1]);
        // the fix is judged with the spread of a heading known to degrees, not only the
        // linear covariance (`observe::heading_spread`)
        let heading_var = self.filter.p[(PSI, PSI)];
        let nis = inn.nis_with(&observe::fix_spread(&inn, heading_var));
        if nis > self.noise.gate_chi2 && jump > self.cfg.beacons.gate_floor_m {
            tracing::debug!(
                beacon_id = f.beacon_id,
                nis,
                jump,
                "implausible beacon fix rejected"
            );
            return self.reject(f);
        }
        if self.kin.heading_lost() {
            // the gyro missed a turn a linear update cannot mend
            return self.start_afresh(f);
        }
        self.last_fix_nis = Some(nis);
        // (read before the update, which ends the stretch its share of the walk is read from)
        let walk_evidence = self.fix_walk_evidence(f.t_us, &inn, heading_var);
        let fix = f.on_track();
        let max_gap_s = self.cfg.integration.max_gap_s;
        let observe = |noise: &Noise, kin: &Kinematics, filter: &Filter| {
            fix.on(noise, filter, kin, max_gap_s)
        };
        let inn = if nis > noise::INFLATE_ABOVE_CHI2 {
            let factor = self.inflate(&inn, |l| observe::fix_spread(&inn, heading_var * l) * l);
            tracing::debug!(
                beacon_id = f.beacon_id,
                nis,
                factor,
                "covariance too confident: inflated"
            );
            observe(&self.noise, &self.kin, &self.filter).unwrap_or(inn)
        } else {
            inn
        };
        self.update(f.t_us, &inn, Event::Fix(fix), observe);
        let (cal, p) = (&self.filter.cal, &self.filter.p);
        tracing::debug!(
            beacon_id = f.beacon_id,
            nis,
            bias_dps = cal.bias / DEG,
            total_bias_dps = cal.total_bias(cal.dtemp(self.kin.regressor())) / DEG,
            total_bias_sigma_dps = self
                .filter
                .total_bias_sigma(cal.dtemp(self.kin.regressor()))
                / DEG,
            heading_sigma_deg = p[(PSI, PSI)].sqrt() / DEG,
            drift_dps_per_s = cal.drift / DEG,
            temp_coeff_dps_per_c = cal.temp_coeff / DEG,
            scale = cal.scale,
            scale_sigma = p[(SCALE, SCALE)].sqrt(),
            odo_scale = cal.odo_scale,
            odo_sigma = p[(ODO, ODO)].sqrt(),
            "fix applied"
        );
        // an update that leaves the fix unexplained (its residual beyond the gate against
        // the fix's own noise) did not converge to an estimate the fix allows
        let explained = observe(&self.noise, &self.kin, &self.filter)
            .is_some_and(|post| post.residual_chi2() <= self.noise.gate_chi2);
        if !explained {
            self.counters.unexplained_fixes += 1;
            tracing::debug!(
                beacon_id = f.beacon_id,
                nis,
                "the updated estimate does not explain an accepted fix: restarting from it"
            );
            self.start_frame(f);
        } else if let Some(w) = walk_evidence {
            // (a fix the linear update could not explain says that, not how the bias walked)
            self.bias_walk
                .add_fix(&w.y, &w.s, &w.a, self.noise.bias_rw, w.since_s);
            tracing::debug!(
                since_s = w.since_s,
                z = self.bias_walk.z(self.configured_bias_walk()),
                "bias walk evidence from a fix"
            );
        }
        true
    }

    /// An accepted fix's innovation, judged as the gate judges it, as evidence on the bias
    /// random walk ([`noise::BiasWalkMatch::add_fix`]): a bias that walks faster than the
    /// model turns the heading, and moves the fixes, further than it says, also where the
    /// car never stops. Once the bias and the scale are known (ZeroPointValid's and
    /// SensitivityValid's bounds), and counted once the update has explained the fix; used
    /// from the next stretch on, as the stops' evidence.
    fn fix_walk_evidence(
        &self,
        t_us: i64,
        inn: &Innovation<2>,
        heading_var: f64,
    ) -> Option<FixWalkEvidence> {
        // while the bias or the yaw-rate scale is being learnt the heading may be off by
        // degrees, and what the linearisation leaves out shows in the innovation as a walk
        // would (a scale not learnt is no phase of learning)
        let scale_known = !self.filter.learn[SCALE] || self.sensitivity_valid();
        if !(self.bias_known() && scale_known) {
            return None;
        }
        let start = self.filter.log.nodes().first()?.t_us;
        let d = self.filter.walk_sensitivity(&self.walk_sens, t_us);
        Some(FixWalkEvidence {
            y: inn.y,
            s: inn.s + observe::fix_spread(inn, heading_var),
            a: inn.h * d * inn.h.transpose(),
            since_s: (t_us - start) as f64 * 1e-6,
        })
    }

    /// Covariance matching: an accepted observation whose innovation is improbable under
    /// the filter's own covariance says the covariance has become too confident (a sensor
    /// further from nominal than the prior allowed, an unmodelled effect). The covariance,
    /// over the whole stretch (so that the smoother's recursion still holds), is scaled up by
    /// the factor that makes this innovation typical (its NIS the chi-square mean `M`); the
    /// caller re-evaluates the observation. `extra(l)` is what the test adds to `S` with the
    /// covariance scaled by `l` (a fix's [`observe::fix_spread`]). Returns the factor.
    fn inflate<const M: usize>(
        &mut self,
        inn: &Innovation<M>,
        extra: impl Fn(f64) -> SMatrix<f64, M, M>,
    ) -> f64 {
        let hph = inn.s - inn.r;
        let target = M as f64;
        let nis = |l: f64| {
            (hph * l + extra(l) + inn.r)
                .try_inverse()
                .map_or(0.0, |si| (inn.y.transpose() * si * inn.y)[(0, 0)])
        };
        // NIS falls with the factor: bisect in log space between 1 and the largest allowed
        let (mut lo, mut hi) = (1.0f64, noise::INFLATE_MAX_FACTOR);
        if nis(hi) > target {
            lo = hi;
        } else {
            for _ in 0..40 {
                let mid = (lo * hi).sqrt();
                if nis(mid) > target {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
        }
        self.filter.p *= lo;
        self.filter.log.inflate(lo);
        // the walk's part of it with the rest
        self.walk_sens *= lo;
        self.counters.covariance_inflations += 1;
        lo
    }

    /// Unaligned, a second unit: if the chord from the pivot is long enough and its length
    /// agrees with the dead reckoning, turn the stretch since the pivot onto the map by the
    /// chord's direction ([`Engine::turn_stretch`]) and apply the fix there as any other
    /// (iterated over the stretch); else start the unaligned frame afresh here.
    fn first_chord(&mut self, f: &Fix, a: Anchor) -> bool {
        let map = (f.beacon[0] - a.pos[0]).hypot(f.beacon[1] - a.pos[1]);
        if map < self.cfg.beacons.min_heading_baseline_m {
            self.counters.short_baselines += 1;
            self.start_frame(f);
            return true;
        }
        // the car's offset from the unit, and the fix's error area across and along the
        // car, lie along its heading on the map: the unaligned heading at the cut-off
        // turned by the angle from the dead-reckoned chord to the map's
        let chord = [f.p_then[0] - a.pos[0], f.p_then[1] - a.pos[1]];
        let heading_on_map = f.heading_then
            - beacons::rotation(chord, [f.beacon[0] - a.pos[0], f.beacon[1] - a.pos[1]]);
        // (a frame started afresh here keeps the unaligned heading and the fix as it came)
        let unaligned = f;
        let f = &Fix {
            z: observe::fix_point(&self.noise, f.beacon, heading_on_map),
            ..*f
        };
        let p_now = [self.kin.east, self.kin.north];
        // the gate on the chord's length: the chord and the car's heading are both still
        // in the unaligned frame, and the fix's error area turns with them
        let Some(length) = observe::chord_length(
            &self.noise,
            &self.filter,
            a.pos,
            p_now,
            f.delta,
            f.z,
            CarThen {
                heading: f.heading_then,
                speed: f.speed,
            },
        ) else {
            self.start_frame(unaligned);
            return true;
        };
        if length.nis > self.noise.gate_chi2_1d && length.y[0].abs() > self.cfg.beacons.gate_floor_m
        {
            tracing::debug!(
                beacon_id = f.beacon_id,
                nis = length.nis,
                "chord length disagrees: fix rejected"
            );
            return self.reject(f);
        }
        let theta = beacons::rotation(chord, [f.z[0] - a.pos[0], f.z[1] - a.pos[1]]);
        // (the unaligned frame as it was, should the turned one fail: a frame started
        // afresh at this fix needs the displacement since the cut-off in its own frame)
        let before = (
            self.kin.clone(),
            self.filter.clone(),
            self.stretch.clone(),
            self.walk_sens,
        );
        let fix = f.on_track();
        let max_gap_s = self.cfg.integration.max_gap_s;
        let observe = |noise: &Noise, kin: &Kinematics, filter: &Filter| {
            fix.on(noise, filter, kin, max_gap_s)
        };
        let inn = self
            .turn_stretch(a.pos, theta, f.t_us)
            .then(|| observe(&self.noise, &self.kin, &self.filter))
            .flatten();
        let Some(inn) = inn else {
            (self.kin, self.filter, self.stretch, self.walk_sens) = before;
            self.start_frame(unaligned);
            return true;
        };
        self.last_fix_nis = Some(length.nis);
        self.counters.heading_alignments += 1;
        self.mode = Mode::Aligned;
        tracing::debug!(
            theta_deg = theta / DEG,
            chord_m = map,
            "heading aligned by two beacons"
        );
        self.update(f.t_us, &inn, Event::Fix(fix), observe);
        true
    }

    /// Turn the stretch so far onto the map: its start's pose by `theta` (rad,
    /// counter-clockwise) about `pivot`, with the turn known only to
    /// [`noise::ALIGNMENT_TURN_SIGMA_RAD`] ([`state::turned_covariance`]), and re-run it
    /// from there with the calibration its stops have shown, up to `t_us` (now). False
    /// where the re-run fails (the estimate is then left as it was).
    fn turn_stretch(&mut self, pivot: [f64; 2], theta: f64, t_us: i64) -> bool {
        self.filter.close_node(t_us);
        let learn = self.filter.learn;
        let nodes = self.filter.log.nodes();
        let Some(first) = nodes.first() else {
            return false;
        };
        let Some(smoothed) = smoother::smooth(nodes, &Vector::zeros(), &learn, &mut self.smoothed)
        else {
            return false;
        };
        let mut start = self.stretch.start.clone();
        start.turn_about(pivot, theta);
        let mut offset = self.stretch.lin_offset + smoothed.start;
        [offset[E], offset[N]] = beacons::rotate([offset[E], offset[N]], theta);
        let lever = [start.east - pivot[0], start.north - pivot[1]];
        let node0 = state::Node {
            p: state::turned_covariance(
                &first.p,
                theta,
                lever,
                noise::ALIGNMENT_TURN_SIGMA_RAD.powi(2),
            ),
            ..first.clone()
        };
        let stretch = Stretch {
            start,
            ..self.stretch.clone()
        };
        let Some(r) = smoother::rerun(
            &self.cfg,
            &self.noise,
            &stretch,
            &node0,
            &self.filter.log,
            &learn,
            &offset,
            &self.smoothed,
        ) else {
            return false;
        };
        self.stretch = stretch;
        // the walk's share of the start's covariance turns with it (the turn's prior owes
        // nothing to the walk)
        self.walk_sens = state::turned(&self.walk_sens, theta);
        // (no observation yet: the estimate is the re-run's prior mean)
        let m = r.filter.dx;
        self.adopt(r, offset, &m, &m);
        true
    }

    /// A fix rejected by the gate: counted and remembered; if it agrees with the last
    /// rejected fix of another unit, the beacons are right and the estimate wrong: start
    /// afresh from this unit (Mode 1).
    fn reject(&mut self, f: &Fix) -> bool {
        self.counters.rejected_fixes += 1;
        if self.consistent_with_rejected(f) {
            self.counters.reanchors += 1;
            self.start_frame(f);
            return true;
        }
        self.rejected = Some(Rejected {
            beacon_id: f.beacon_id,
            pos: f.z,
            dr: f.p_then,
        });
        false
    }

    /// Does a fix agree with the last rejected fix of another unit? Compare the map
    /// distance between the two with the dead-reckoned one (the heading may be off, the
    /// length may not), over a real baseline.
    fn consistent_with_rejected(&self, f: &Fix) -> bool {
        let Some(r) = self.rejected.filter(|r| r.beacon_id != f.beacon_id) else {
            return false;
        };
        let map = (f.z[0] - r.pos[0]).hypot(f.z[1] - r.pos[1]);
        let travelled = (f.p_then[0] - r.dr[0]).hypot(f.p_then[1] - r.dr[1]);
        let b = &self.cfg.beacons;
        travelled >= b.min_heading_baseline_m
            && (map - travelled).abs() <= b.gate_floor_m.max(REANCHOR_LENGTH_FRACTION * travelled)
    }

    /// A fix that found the heading lost: the unaligned frame starts afresh at it (counted).
    /// Always accepted.
    fn start_afresh(&mut self, f: &Fix) -> bool {
        self.counters.headings_lost += 1;
        self.start_frame(f);
        true
    }

    /// Start the unaligned frame at a fix: the position is the fix's, the heading
    /// continues in a frame of its own that pivots about this point.
    fn start_frame(&mut self, f: &Fix) {
        tracing::trace!(z = ?f.z, delta = ?f.delta, p_then = ?f.p_then, "unaligned frame starts at a fix");
        self.kin.east = f.z[0] + f.delta[0];
        self.kin.north = f.z[1] + f.delta[1];
        self.kin.heading_found(f.t_us);
        self.filter.reset_pose(&observe::fix_noise(
            &self.noise,
            CarThen {
                heading: f.heading_then,
                speed: f.speed,
            },
        ));
        // the frame pivots about the unit's point: the car's offset from it turns with
        // the frame (it is along the car's heading in either frame)
        self.anchor = Some(Anchor {
            beacon_id: Some(f.beacon_id),
            pos: f.beacon,
        });
        self.mode = Mode::Fixed;
        self.last_fix_nis = None;
        self.start_stretch_after(f.t_us, &[E, N, PSI]);
    }

    fn mode_now(&self) -> Mode {
        match self.mode {
            Mode::NoPosition | Mode::Fixed => self.mode,
            Mode::Aligned | Mode::Calibrated => {
                if self.sensitivity_valid() {
                    Mode::Calibrated
                } else {
                    Mode::Aligned
                }
            }
        }
    }

    fn sensitivity_valid(&self) -> bool {
        self.cfg.gyro.calibrate_sensitivity
            && self.filter.sigma(SCALE) <= self.cfg.filter.scale_valid_sigma
    }

    /// The bias at the current temperature (`Filter::total_bias_sigma`) is known to
    /// `[filter] bias_valid_sigma_dps`, or as well as a stop can know it through a coarse
    /// reading (a tenth above its step's `q / sqrt(12)`: the RAV4's 0.077 deg/s).
    fn zero_point_valid(&self) -> bool {
        self.cfg.stop.zero_point_correction && self.bias_known()
    }

    /// The bias's sigma within ZeroPointValid's bound, whether or not stops correct it.
    fn bias_known(&self) -> bool {
        self.bias_known_at(self.kin.regressor())
    }

    /// A calibration a yaw-rate sensor can have: a bias within `MAX_RESTORED_BIAS_DPS` (as a
    /// restored one must be), a scale within `[gyro] max_sensitivity_correction` and a
    /// coefficient within `noise::RESTORE_MAX_PRIOR_SIGMAS` of its prior. Smoother
    /// iterations that end outside did not converge (a fix far from the trajectory
    /// linearised about, with a prior wide enough to take a chord's shortening for the bend
    /// of a bias: on no-stop-bias with pulses 3 % short and `bias_sigma_dps = 1.25` they
    /// once ended on 758 deg/s), and the update falls back to the filter's first-order one.
    /// (Judged where they end: one on the way may pass outside, as at 0.8 deg/s without
    /// stops.)
    fn plausible(&self, cal: &Calibration) -> bool {
        let coefficient = if self.kin.speed_regressor {
            0.0
        } else {
            gyro_temp_coeff(&self.cfg)
        };
        cal.bias.abs() <= MAX_RESTORED_BIAS_DPS * DEG
            && cal.scale.abs() <= self.cfg.gyro.max_sensitivity_correction
            && (cal.temp_coeff - coefficient).abs()
                <= noise::RESTORE_MAX_PRIOR_SIGMAS
                    * self.noise.temp_coeff0.max(VARIANCE_FLOOR.sqrt())
    }

    /// [`Engine::bias_known`] at the regressor `regressor` (a temperature, or a speed).
    fn bias_known_at(&self, regressor: Option<f64>) -> bool {
        let coarse = 1.1 * self.noise.yaw_rate_step / 12f64.sqrt();
        let dtemp = self.filter.cal.dtemp(regressor);
        self.filter.total_bias_sigma(dtemp)
            <= (self.cfg.filter.bias_valid_sigma_dps * DEG).max(coarse)
    }

    /// The angle random walk the stops have measured (deg/sqrt(s); `None` before
    /// [`noise::STANDSTILL_NOISE_MIN_BLOCKS`]), and the one the filter uses: the configured
    /// one or, if louder, the stops', from the stretch after they measured it.
    pub fn angle_random_walk(&self) -> (Option<f64>, f64) {
        (self.standstill.arw().map(|a| a / DEG), self.noise.arw / DEG)
    }

    /// The bias random walk the configuration gives (rad/s/sqrt(s)).
    fn configured_bias_walk(&self) -> f64 {
        self.cfg.filter.bias_random_walk_dps_per_sqrt_s * DEG
    }

    /// The bias random walk the stops (of this drive and of those a restart resumed) have
    /// shown to be faster than the configured one (deg/s/sqrt(s); `None` until they have:
    /// [`noise::BiasWalkMatch`]), and the one the filter uses, from the stretch after they
    /// showed it.
    pub fn bias_random_walk(&self) -> (Option<f64>, f64) {
        (
            self.bias_walk
                .shown(self.configured_bias_walk())
                .map(|q| q / DEG),
            self.noise.bias_rw / DEG,
        )
    }

    /// The odometer reads in steps of `metres` (what one count is worth; 0 for a distance
    /// integrated from a speed signal): see [`Noise::odometer_step`]. Negative or not
    /// finite: ignored.
    pub fn set_odometer_step(&mut self, metres: f64) {
        if metres.is_finite() && metres >= 0.0 {
            self.noise.odometer_step = metres;
        }
    }

    /// The yaw rate reads in steps of `deg_s` (the signal's resolution): see
    /// [`Noise::yaw_rate_step`]. Negative or not finite: ignored.
    pub fn set_yaw_rate_step(&mut self, deg_s: f64) {
        if deg_s.is_finite() && deg_s >= 0.0 {
            self.noise.yaw_rate_step = deg_s * DEG;
        }
    }

    /// The yaw rate is the difference of two wheels' speeds over the track (a car without a
    /// yaw-rate sensor): unequal tyre radii, `d` apart in relative size, read as a rate
    /// `d / track` times the speed, not as a constant bias, and a standing car reads exactly
    /// zero. The bias's coefficient state then multiplies the signed speed instead of the
    /// temperature ([`Kinematics::regressor`]): prior mean 0, prior sigma
    /// `sigma_deg_per_m` (deg/s per m/s). Call before the first input; negative or not
    /// finite: ignored.
    pub fn set_speed_proportional_bias(&mut self, sigma_deg_per_m: f64) {
        if !(sigma_deg_per_m.is_finite() && sigma_deg_per_m >= 0.0) {
            return;
        }
        self.kin.speed_regressor = true;
        self.noise.temp_coeff0 = sigma_deg_per_m * DEG;
        // no zero point of its own, so none that drifts (`noise::WHEEL_ZERO_SIGMA_RAD_S`)
        self.noise.bias0 = noise::WHEEL_ZERO_SIGMA_RAD_S;
        self.noise.drift0 = 0.0;
        self.noise.drift_rw = 0.0;
        self.reset_yaw_calibration();
        // (at the engine's time: a node at 0 would take the years since 1970 as walked)
        self.start_stretch_after(self.now_us.unwrap_or(0), &ALL_STATES);
    }

    /// The yaw-rate calibration back to nominal with its priors (a new yaw-rate source):
    /// bias, drift, the bias's coefficient and the scale; the odometer's is kept.
    fn reset_yaw_calibration(&mut self) {
        let f = &mut self.filter;
        f.cal.bias = 0.0;
        f.cal.drift = 0.0;
        f.cal.scale = 0.0;
        (f.cal.temp_coeff, f.cal.temp_ref) = if self.kin.speed_regressor {
            (0.0, Some(0.0))
        } else {
            (gyro_temp_coeff(&self.cfg), None)
        };
        let n = &self.noise;
        for (i, sigma) in [
            (BIAS, n.bias0),
            (DRIFT, n.drift0),
            (TEMP, n.temp_coeff0),
            (SCALE, n.scale0),
        ] {
            f.reset_state(i, sigma * sigma);
        }
    }

    /// The estimate as of the last input or tick: the pose of the last odometer frame,
    /// the radius with any silence of the odometer until then (what a saved state keeps).
    pub fn estimate(&self) -> Estimate {
        self.estimate_with([self.kin.east, self.kin.north], self.now_us)
    }

    /// The estimate at `t_us`, at or after the last input (an output's deadline): the
    /// position moved on from the last odometer frame ([`Kinematics::position_at`]).
    pub fn estimate_at(&self, t_us: i64) -> Estimate {
        self.estimate_with(self.kin.position_at(&self.cfg, t_us), Some(t_us))
    }

    /// The estimate with the pose at `[east, north]`; at `t_us`, where the odometer has
    /// been silent too long, the position's covariance takes the distance the car may have
    /// gone since ([`noise::unseen_travel_sigma`]).
    fn estimate_with(&self, [east, north]: [f64; 2], t_us: Option<i64>) -> Estimate {
        let k = &self.kin;
        // a lost heading is not aligned: the radius is the unaligned frame's bound
        let lost = t_us.map_or(k.heading_lost(), |t| k.heading_lost_at(&self.cfg, t));
        let mode = if lost {
            self.mode_now().min(Mode::Fixed)
        } else {
            self.mode_now()
        };
        let (lat, lon) = match (&self.frame, mode) {
            (Some(f), m) if m != Mode::NoPosition => f.to_wgs84(east, north),
            _ => (0.0, 0.0),
        };
        let p = &self.filter.p;
        let read = observe::reading_noise(&self.noise, k.heading, k.speed);
        let unseen = t_us
            .and_then(|t| k.odometer_silent_s(&self.cfg, t))
            .map_or(0.0, |s| k.unseen_sigma(s).powi(2));
        let mut cov = [
            p[(E, E)] + read[0] + unseen,
            p[(E, N)] + read[1],
            p[(N, N)] + read[2] + unseen,
        ];
        if mode >= Mode::Aligned {
            let spread = observe::heading_spread(cov, p[(PSI, PSI)]);
            cov = [cov[0] + spread[0], cov[1] + spread[1], cov[2] + spread[2]];
        }
        let own = radius::radius95(cov[0], cov[1], cov[2]);
        let error_radius_m = match (mode, self.anchor) {
            (Mode::NoPosition, _) => f64::INFINITY,
            (Mode::Fixed, Some(a)) => {
                noise::UNALIGNED_RADIUS_FACTOR * (east - a.pos[0]).hypot(north - a.pos[1]) + own
            }
            _ => own,
        };
        let heading_sigma = if mode >= Mode::Aligned {
            self.filter.sigma(PSI)
        } else {
            noise::UNKNOWN_HEADING_SIGMA_RAD
        };
        let cal = &self.filter.cal;
        let dtemp = cal.dtemp(k.regressor());
        let bias_dps = cal.total_bias(dtemp) / DEG;
        let g = &self.cfg.gyro;
        Estimate {
            mode,
            east_m: east,
            north_m: north,
            latitude_deg: lat,
            longitude_deg: lon,
            heading_deg: k.heading.to_degrees().rem_euclid(360.0),
            speed_mps: k.speed,
            error_radius_m,
            covariance_m2: cov,
            heading_sigma_deg: heading_sigma / DEG,
            stopped: k.stopped,
            zero_point_valid: self.zero_point_valid(),
            sensitivity_valid: self.sensitivity_valid(),
            distance_since_fix_m: k.distance_since_fix.max(0.0),
            yaw_bias_dps: bias_dps,
            yaw_scale_error: cal.scale,
            odometer_scale_error: cal.odo_scale,
            calibration_sigma: [
                self.filter.total_bias_sigma(dtemp) / DEG,
                self.filter.sigma(SCALE),
                self.filter.sigma(ODO),
            ],
            zero_point_mv: g.zero_point_mv + g.sensitivity_mv_per_dps * bias_dps,
            sensitivity_mv_per_dps: g.sensitivity_mv_per_dps * (1.0 + cal.scale),
            distance_per_pulse_m: self.cfg.vehicle.distance_per_pulse_m * (1.0 + cal.odo_scale),
            last_fix_nis: self.last_fix_nis,
        }
    }

    /// True once after a retrospective correction changed the estimate.
    pub fn take_corrected(&mut self) -> bool {
        std::mem::take(&mut self.corrected)
    }

    pub fn counters(&self) -> &EngineCounters {
        &self.counters
    }

    /// Inputs held for the retrospective correction now (bounded by configuration).
    pub fn buffered_inputs(&self) -> usize {
        self.stretch.inputs.len()
    }

    /// The car moved while the gateway was off (the node's odometer proof failed): a
    /// restored position is void; the gateway waits for a beacon.
    pub fn discard_restored_position(&mut self) {
        if self.mode != Mode::NoPosition {
            self.mode = Mode::NoPosition;
            self.anchor = None;
            self.frame = None;
            self.counters.restored_positions_discarded += 1;
        }
    }

    pub fn persisted_state(&self) -> PersistedState {
        let e = self.estimate();
        let cal = &self.filter.cal;
        let idx = [BIAS, DRIFT, TEMP, SCALE, ODO];
        // physical units: deg for the rate states
        let unit = [1.0 / DEG, 1.0 / DEG, 1.0 / DEG, 1.0, 1.0];
        let mut covariance = Vec::with_capacity(25);
        for (r, &i) in idx.iter().enumerate() {
            for (c, &j) in idx.iter().enumerate() {
                covariance.push(self.filter.p[(i, j)] * unit[r] * unit[c]);
            }
        }
        PersistedState {
            zero_point_mv: e.zero_point_mv,
            zero_point_valid: e.zero_point_valid,
            sensitivity_mv_per_dps: e.sensitivity_mv_per_dps,
            sensitivity_valid: e.sensitivity_valid,
            distance_per_pulse_m: e.distance_per_pulse_m,
            calibration: Some(PersistedCalibration {
                yaw_bias_dps: cal.bias / DEG,
                bias_drift_dps_per_s: cal.drift / DEG,
                temperature_coefficient_dps_per_c: cal.temp_coeff / DEG,
                reference_temperature_c: cal.temp_ref,
                yaw_scale_error: cal.scale,
                odometer_scale_error: cal.odo_scale,
                covariance,
                bias_per_speed: self.kin.speed_regressor,
                standstill_noise: self
                    .standstill
                    .pooled()
                    .map(|(arw, blocks)| PersistedNoise {
                        angle_random_walk_deg_per_sqrt_s: arw / DEG,
                        blocks,
                    }),
                bias_walk_stops: self
                    .bias_walk
                    .evidence()
                    .map(|(a, g, y2)| [a / (DEG * DEG), g, y2 / (DEG * DEG)])
                    .collect(),
            }),
            position: match (&self.frame, e.mode) {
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
                        heading_sigma_deg: (m >= Mode::Aligned).then_some(e.heading_sigma_deg),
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
    /// The calibration resumes with its uncertainty, the bias's grown by
    /// [`noise::RESTART_BIAS_SIGMA_RAD_S`] (time and temperature passed while off; for a yaw
    /// rate from wheels the tyres' coefficient by [`noise::RESTART_TYRE_FRACTION`] of its
    /// prior instead); one saved from another yaw-rate source starts from its priors (and
    /// from the configured angle random walk and bias random walk, not what its stops
    /// showed). The
    /// position is restored as saved; the node discards it
    /// ([`Engine::discard_restored_position`]) if the odometer proves the car moved.
    pub fn restore(&mut self, p: &PersistedState, t_us: i64) {
        self.restore_calibration(p);
        if let Some(pos) = &p.position {
            self.restore_position(pos);
        }
        self.kin.restart_history(t_us);
        // the saved covariance is the prior: nothing of it the walk's of the log before
        self.start_stretch_after(t_us, &ALL_STATES);
    }

    fn restore_calibration(&mut self, p: &PersistedState) {
        let bound = self.cfg.gyro.max_sensitivity_correction;
        let g = &self.cfg.gyro;
        let per_speed = self.kin.speed_regressor;
        let mut source_changed = false;
        let f = &mut self.filter;
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        // within RESTORE_MAX_PRIOR_SIGMAS of the prior (the nominal calibration's, before
        // anything is restored; a state held at the variance floor, not learnt, moves by
        // about its square root)
        let near_prior = |v: f64, mean: f64, sigma: f64| {
            (v - mean).abs() <= noise::RESTORE_MAX_PRIOR_SIGMAS * sigma.max(VARIANCE_FLOOR.sqrt())
        };
        let (t_lo, t_hi) = noise::RESTORE_TEMPERATURE_RANGE_C;
        match &p.calibration {
            Some(c)
                if finite(&[
                    c.yaw_bias_dps,
                    c.bias_drift_dps_per_s,
                    c.temperature_coefficient_dps_per_c,
                    c.yaw_scale_error,
                    c.odometer_scale_error,
                ]) && c.yaw_bias_dps.abs() < MAX_RESTORED_BIAS_DPS
                    && c.yaw_scale_error.abs() <= bound
                    && c.odometer_scale_error.abs() <= MAX_ODOMETER_SCALE_ERROR
                    // (another yaw-rate source's are not restored anyway)
                    && (c.bias_per_speed != per_speed
                        || near_prior(c.bias_drift_dps_per_s * DEG, 0.0, self.noise.drift0)
                            && near_prior(
                                c.temperature_coefficient_dps_per_c * DEG,
                                f.cal.temp_coeff,
                                self.noise.temp_coeff0,
                            ))
                    && c.reference_temperature_c
                        .is_none_or(|t| (t_lo..=t_hi).contains(&t)) =>
            {
                f.cal = Calibration {
                    bias: c.yaw_bias_dps * DEG,
                    drift: c.bias_drift_dps_per_s * DEG,
                    temp_coeff: c.temperature_coefficient_dps_per_c * DEG,
                    scale: c.yaw_scale_error,
                    odo_scale: c.odometer_scale_error,
                    temp_ref: c.reference_temperature_c,
                };
                let idx = [BIAS, DRIFT, TEMP, SCALE, ODO];
                let unit = [DEG, DEG, DEG, 1.0, 1.0];
                if covariance_ok(&c.covariance) {
                    for (r, &i) in idx.iter().enumerate() {
                        for (cc, &j) in idx.iter().enumerate() {
                            f.p[(i, j)] = c.covariance[r * 5 + cc] * unit[r] * unit[cc];
                        }
                    }
                }
                source_changed = c.bias_per_speed != per_speed;
                if let Some(n) = c.standstill_noise.filter(|_| !source_changed) {
                    self.standstill = noise::StandstillNoise::restored(
                        n.angle_random_walk_deg_per_sqrt_s * DEG,
                        n.blocks,
                    );
                }
                if !source_changed {
                    self.bias_walk = noise::BiasWalkMatch::restored(
                        c.bias_walk_stops
                            .iter()
                            .map(|&[a, g, y2]| (a * DEG * DEG, g, y2 * DEG * DEG)),
                    );
                }
            }
            _ => {
                // a file without the filter's calibration: its display values
                let plausible = |v: f64, nominal: f64, frac: f64| {
                    v.is_finite() && (v / nominal - 1.0).abs() <= frac
                };
                if p.zero_point_mv.is_finite()
                    && (p.zero_point_mv - g.zero_point_mv).abs() < MAX_RESTORED_ZERO_OFFSET_MV
                {
                    f.cal.bias =
                        (p.zero_point_mv - g.zero_point_mv) / g.sensitivity_mv_per_dps * DEG;
                }
                if plausible(p.sensitivity_mv_per_dps, g.sensitivity_mv_per_dps, bound) {
                    f.cal.scale = p.sensitivity_mv_per_dps / g.sensitivity_mv_per_dps - 1.0;
                }
                let dpp = self.cfg.vehicle.distance_per_pulse_m;
                if plausible(p.distance_per_pulse_m, dpp, MAX_ODOMETER_SCALE_ERROR) {
                    f.cal.odo_scale = p.distance_per_pulse_m / dpp - 1.0;
                }
            }
        }
        // (two wheels have no zero point of their own to wander while the car is off)
        f.p[(BIAS, BIAS)] += noise::RESTART_BIAS_SIGMA_RAD_S.powi(2)
            * if self.cfg.stop.zero_point_correction && !per_speed {
                1.0
            } else {
                0.0
            };
        if per_speed {
            f.p[(TEMP, TEMP)] += (noise::RESTART_TYRE_FRACTION * self.noise.temp_coeff0).powi(2);
        }
        f.tidy();
        if source_changed {
            // saved from another yaw-rate source (a gyro, a car's sensor, wheels): its
            // zero point, coefficient and scale mean nothing for this one
            self.reset_yaw_calibration();
        }
        if per_speed {
            self.filter.cal.temp_ref = Some(0.0);
        }
    }

    fn restore_position(&mut self, pos: &PersistedPosition) {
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
            && pos.longitude_deg.abs() <= 180.0
            && pos.origin_longitude_deg.abs() <= 180.0
            && (1..=3).contains(&pos.mode);
        if !ok {
            return;
        }
        let frame = LocalFrame::new(pos.origin_latitude_deg, pos.origin_longitude_deg);
        let (e, n) = frame.to_local(pos.latitude_deg, pos.longitude_deg);
        self.frame = Some(frame);
        self.kin.east = e;
        self.kin.north = n;
        self.kin.heading = pos.heading_deg.to_radians();
        // (the largest ErrorRadius the frame carries: what a saved radius means at most)
        let most = crate::frames::sig::dr_status::ERROR_RADIUS.max;
        let radius = if pos.error_radius_m.is_finite() && pos.error_radius_m >= 0.0 {
            pos.error_radius_m.min(most)
        } else {
            most
        };
        // a circular error with that radius, less the odometer's reading that every output
        // adds again
        let var =
            ((radius / radius::CIRCULAR_FACTOR).powi(2) - self.noise.reading_variance()).max(0.0);
        self.filter
            .reset_pose(&SMatrix::<f64, 2, 2>::new(var, 0.0, 0.0, var));
        if pos.mode >= 2 {
            let sigma = pos
                .heading_sigma_deg
                .filter(|v| v.is_finite() && *v > 0.0 && *v <= 180.0)
                .unwrap_or(1.0)
                * DEG;
            self.filter.p[(PSI, PSI)] = sigma * sigma;
            self.mode = Mode::Aligned;
            self.anchor = Some(Anchor {
                beacon_id: None,
                pos: [e, n],
            });
        } else {
            self.mode = Mode::Fixed;
            self.anchor = Some(Anchor {
                beacon_id: None,
                pos: [e, n],
            });
        }
    }
}

/// A passage being applied.
#[derive(Debug, Clone, Copy)]
struct Fix {
    t_us: i64,
    /// The cut-off instant.
    t_fix: i64,
    beacon_id: u16,
    /// The unit's point on the local plane.
    beacon: [f64; 2],
    /// Where the car was at the cut-off, as the beacon says.
    z: [f64; 2],
    /// Displacement from the cut-off to now, and the heading then.
    delta: [f64; 2],
    heading_then: f64,
    /// The speed now (m/s; the fix is read a few milliseconds after its cut-off).
    speed: f64,
    /// The dead-reckoned position at the cut-off.
    p_then: [f64; 2],
}

impl Fix {
    /// The fix as any trajectory sees it (a re-run's too).
    fn on_track(&self) -> TrackFix {
        TrackFix {
            beacon: self.beacon,
            t_fix: self.t_fix,
            speed: self.speed,
        }
    }
}

/// What an update observed: a stop's batch or a fix ([`Engine::update`]).
#[derive(Debug, Clone, Copy)]
enum Event {
    Stop(ZeroRateBatch),
    Fix(TrackFix),
}

/// What [`Engine::relinearise`] made of an observation. (Returned once per observation and
/// moved straight into the engine: the large variant is not worth a box.)
#[allow(clippy::large_enum_variant)]
enum Relinearised {
    /// The last re-run, its start offset from the stretch's start, the estimate's offset
    /// from it at the end before the observation, and the correction the observation makes
    /// there.
    Rerun(smoother::Rerun, Vector, Vector, Vector),
    /// The filter's first-order update is exact to the iterations' tolerances: no re-run.
    Linear,
    /// A covariance could not be factored: the filter's first-order update stands.
    Failed,
}

/// A saved 5 x 5 covariance of the calibration (bias, drift, coefficient, scale, odometer
/// scale, row by row) that can be one: finite, symmetric and positive definite (a
/// Cholesky factor exists once each variance is raised by a part in 1e9, so a state held
/// at the variance floor does not count against it).
/// The configured gyro's bias temperature coefficient (rad/s per degC): the prior's mean.
fn gyro_temp_coeff(cfg: &Config) -> f64 {
    cfg.gyro.temperature_coefficient_mv_per_c / cfg.gyro.sensitivity_mv_per_dps * DEG
}

fn covariance_ok(c: &[f64]) -> bool {
    if c.len() != 25 || !c.iter().all(|v| v.is_finite()) {
        return false;
    }
    let m = SMatrix::<f64, 5, 5>::from_row_slice(c);
    let scale = m.diagonal().amax();
    if (m - m.transpose()).amax() > 1e-9 * scale {
        return false;
    }
    let jitter = SMatrix::<f64, 5, 5>::from_diagonal(&(m.diagonal() * 1e-9));
    (m + jitter).cholesky().is_some()
}

#[cfg(test)]
mod tests;
