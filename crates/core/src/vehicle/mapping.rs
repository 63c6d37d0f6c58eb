//! The vehicle mapping, compiled once: CAN id -> decode plan, and frames -> engine inputs
//! in physical units.
//!
//! [`VehicleMapping::new`] resolves every configured message and signal in the car's DBC
//! ([`DbcFile`]) and builds a table: an 11-bit id indexes a 2048-entry array (one load for
//! any frame, mapped or not); the few mapped 29-bit ids are a short list searched only for
//! extended frames. A mapped id's plan holds the precomputed bit fields ([`BitField`]), the
//! DBC's factor and offset and the unit conversion, so decoding a mapped frame is a few
//! shifts and multiplies, like the contract's own decoder.
//!
//! What a frame becomes ([`Mapped`]):
//! - **yaw rate**: the signal's physical value, converted to deg/s (`unit`), made
//!   positive-left (`positive`): [`Mapped::yaw_rate_deg_s`]; or, for a car without one
//!   (`[vehicle_bus.wheel_yaw_rate]`), the right wheel's speed less the left's over the
//!   track, negated while reversing. Beyond `max_abs_deg_s` or not finite: rejected
//!   (counted as out of range).
//! - **distance, counters**: each counter's raw value through its own
//!   [`CounterTracker`] (wrap at 2^bits, lost frames, late frames, jumps); the mean of the
//!   increments of the counters that advanced, times `metres_per_count`, negative while
//!   reversing: [`Mapped::odometer_m`] (0.0 while standing: that is how a stop is seen).
//! - **distance, speed**: the mean of the speed signals in m/s, integrated over the time
//!   since the previous frame (trapezoid); negative while reversing. A gap over
//!   [`MAX_SPEED_GAP_S`] restarts the integration (that interval's distance is unknown).
//! - **reverse**: the signal's raw value is one of `values`; it applies to the distance of
//!   this and the following frames (before the first frame: forward).
//!
//! A frame shorter than the mapped signals need is rejected (counted as a DLC error);
//! a multiplexed signal absent from a frame (another page) is no error.

use std::path::Path;

use super::config::{
    DistanceConfig, MAX_DISTANCE_SIGNALS, RateUnit, SpeedUnit, VehicleBusConfig,
    WheelYawRateConfig, YawRateConfig,
};
use super::dbc::{DbcError, DbcFile, DbcSignal, EXTENDED_FLAG};
use super::field::{RawKind, Words};
use crate::frames::RawFrame;
use crate::odometer::{CounterStats, CounterTracker, MAX_SPEED_MPS, Step};

/// A speed-signal interval longer than this (s) is not integrated: the distance of a
/// longer silence is unknown.
pub const MAX_SPEED_GAP_S: f64 = 1.0;

/// What is wrong when a speed signal's DBC unit names another unit than the configured one
/// (`None`: they agree, or the DBC names none this knows). A wheel speed read in the wrong
/// unit is a turn rate off by that factor (3.6 for m/s against km/h), a distance from speeds
/// a distance off by it.
pub fn speed_unit_contradiction(dbc_unit: &str, configured: SpeedUnit) -> Option<String> {
    // "km/h or MPH" (Hyundai's cluster speed: the car's market decides): either may be right
    let lower = dbc_unit.to_ascii_lowercase();
    if let Some((a, b)) = lower.split_once(" or ")
        && let (Some(a), Some(b)) = (SpeedUnit::from_dbc(a), SpeedUnit::from_dbc(b))
    {
        return (a != configured && b != configured).then(|| {
            format!(
                "in \"{dbc_unit}\" according to the DBC (which one, the car's market decides), the configuration says unit = \"{}\"",
                configured.name()
            )
        });
    }
    let said = SpeedUnit::from_dbc(dbc_unit)?;
    (said != configured).then(|| {
        format!(
            "in \"{dbc_unit}\" according to the DBC, the configuration says unit = \"{}\" (a factor of {:.2})",
            configured.name(),
            configured.to_mps() / said.to_mps()
        )
    })
}

/// A yaw rate from two wheels is held within their mean speed over this radius (m): no car
/// turns tighter about its axle's middle (a small city car's kerb-to-kerb circle is about
/// 9 m across), so a larger difference is one wheel's sensor dropping to zero before the
/// other's near a standstill, not a turn.
pub const MIN_TURN_RADIUS_M: f64 = 2.5;

/// A counter that stands while the median of all moves this many counts (a wheel sensor
/// that failed, a frozen signal; a turn's inner wheel turns too) is stuck, and left out of
/// the distance until it moves again: 50 counts, 2 m of VW's 48 teeth a turn. (The median:
/// one wheel spinning on ice does not outvote three standing ones.)
pub const STUCK_COUNTS: f64 = 50.0;

/// The narrowest field a yaw-rate signal can be (bits): 256 steps, 0.25 deg/s over
/// +-32 deg/s (the RAV4's is 10 bits of 0.244 deg/s, VW's 14 of 0.01).
pub const MIN_YAW_RATE_BITS: u8 = 8;

/// Why the mapping cannot be built.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum MappingError {
    /// The DBC cannot be read.
    #[error(transparent)]
    Dbc(#[from] DbcError),
    /// A message or signal a section names is not in the DBC; `at` is where the
    /// configuration file names it (`car.toml:25: [vehicle_bus.distance] message`), when
    /// known ([`VehicleMapping::load`]).
    #[error("{}: {error}", at.clone().unwrap_or_else(|| format!("[vehicle_bus.{role}]")))]
    Lookup {
        role: &'static str,
        error: Box<DbcError>,
        at: Option<String>,
    },
    /// The DBC a configuration file names cannot be read: `at` is the key
    /// (`car.toml:14: [vehicle_bus] dbc`).
    #[error("{at}: {error}")]
    ConfiguredDbc { at: String, error: Box<DbcError> },
    /// Not exactly one of `[vehicle_bus.yaw_rate]` and `[vehicle_bus.wheel_yaw_rate]`.
    #[error(
        "[vehicle_bus]: exactly one yaw rate: [vehicle_bus.yaw_rate] or [vehicle_bus.wheel_yaw_rate]"
    )]
    NoYawRate,
    #[error("{path}:{line}: [vehicle_bus.{role}] {signal}: {reason}")]
    Unsuitable {
        path: String,
        line: u64,
        role: &'static str,
        signal: String,
        reason: String,
    },
}

/// The text of the configuration file at `c`, read again to name a line in an error; a
/// regular file only: a pipe (`--config <(...)`) was read once and would block.
fn reread_config(c: &Path) -> Option<String> {
    std::fs::metadata(c)
        .is_ok_and(|m| m.is_file())
        .then(|| crate::config::read_config_text(c).ok())
        .flatten()
}

/// What a mapped frame gave.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Mapped {
    /// Measured yaw rate, deg/s, positive counter-clockwise (the DBC's zero and scale;
    /// the estimator refines both).
    pub yaw_rate_deg_s: Option<f64>,
    /// Distance since the previous odometer value, m, negative while reversing.
    pub odometer_m: Option<f64>,
    /// The frame carried the distance signals (even if it gave no distance: a first
    /// counter value, a late frame).
    pub distance_frame: bool,
    /// The distance since the previous odometer value is lost: a counter restarted (a
    /// jump, a wrap it could not tell), or a speed signal's gap.
    pub odometer_lost: bool,
}

/// What the mapping did with one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// Not a mapped id (the caller may try another decoder).
    Unmapped,
    /// A mapped id, decoded (possibly to nothing: a first counter value, another page).
    Mapped(Mapped),
    /// Shorter than the mapped signals need.
    Dlc,
    /// A value outside what a car can do, or not a number.
    OutOfRange,
}

/// Counters of the mapping.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct VehicleStats {
    /// Frames of a mapped id.
    pub frames: u64,
    pub yaw_rate: u64,
    pub odometer: u64,
    pub reverse: u64,
    pub dlc_errors: u64,
    pub range_errors: u64,
    /// Speed-signal gaps over [`MAX_SPEED_GAP_S`] (not integrated).
    pub speed_gaps: u64,
    /// Every distance counter's tracker, summed.
    pub counters: CounterStats,
    /// Yaw-rate samples not taken: too far from the last one for a car to turn
    /// ([`MAX_YAW_ACCEL_DPS2`]).
    pub yaw_jumps: u64,
    /// Times a wheel counter stood while most moved [`STUCK_COUNTS`] counts (a failed
    /// wheel sensor): it is left out of the distance until it moves again.
    pub stuck_counters: u64,
}

#[derive(Debug, Clone)]
struct YawPlan {
    source: YawSource,
    max_abs: f64,
    guard: YawJumpGuard,
}

/// A car's yaw rate (its sensor's) cannot jump: from full lock at 10 m/s it changes by a few hundred
/// deg/s per second. A sample further from the last one taken than
/// [`YAW_JUMP_DPS`] + [`MAX_YAW_ACCEL_DPS2`] x the time between them is a corrupted frame (a
/// car's own checksum this gateway does not check, a bit flip) and is not taken; two such
/// samples that agree with each other are the rate that really changed (after a gap).
#[derive(Debug, Clone, Default)]
struct YawJumpGuard {
    /// The last sample taken (us, deg/s).
    last: Option<(i64, f64)>,
    /// The last sample not taken.
    candidate: Option<(i64, f64)>,
}

/// [`YawJumpGuard`]: the change a sample may have beyond the car's yaw acceleration
/// (deg/s: the signal's noise and steps), ...
pub const YAW_JUMP_DPS: f64 = 3.0;
/// ... and the yaw acceleration of a car (deg/s^2): full lock from straight ahead in half a
/// second at 10 m/s is 230; a spin is faster.
pub const MAX_YAW_ACCEL_DPS2: f64 = 500.0;

impl YawJumpGuard {
    /// Is the sample `deg_s` at `t_us` a rate the car can have?
    fn take(&mut self, t_us: i64, deg_s: f64) -> bool {
        let near = |(t0, v0): (i64, f64)| {
            let dt = (t_us - t0).max(0) as f64 * 1e-6;
            (deg_s - v0).abs() <= YAW_JUMP_DPS + MAX_YAW_ACCEL_DPS2 * dt
        };
        let taken = self.last.is_none_or(near) || self.candidate.is_some_and(near);
        if taken {
            self.last = Some((t_us, deg_s));
            self.candidate = None;
        } else {
            self.candidate = Some((t_us, deg_s));
        }
        taken
    }
}

#[derive(Debug, Clone)]
enum YawSource {
    /// The car's yaw-rate signal.
    Signal {
        signal: DbcSignal,
        /// The direction signal of a sign-magnitude encoding, in the same message.
        sign: Option<DbcSignal>,
        /// physical -> deg/s positive-left
        scale: f64,
        /// The DBC's valid range of the signal, where it gives one
        /// ([`DbcSignal::valid_range`]): a value outside it is rejected.
        valid: Option<(f64, f64)>,
    },
    /// Two wheels' speeds: `(|right| - |left|) x scale`, negated while reversing.
    Wheels {
        left: DbcSignal,
        right: DbcSignal,
        /// physical speed difference -> deg/s positive-left (`to_mps / track`, in degrees)
        scale: f64,
        /// physical mean speed -> the largest rate in deg/s ([`MIN_TURN_RADIUS_M`])
        max_per_speed: f64,
        /// `[vehicle_bus.wheel_yaw_rate] tyre_mismatch_sigma_deg_per_m`
        tyre_mismatch_sigma: f64,
    },
}

impl YawPlan {
    fn signals(&self) -> Vec<DbcSignal> {
        match &self.source {
            YawSource::Signal { signal, sign, .. } => [Some(signal.clone()), sign.clone()]
                .into_iter()
                .flatten()
                .collect(),
            YawSource::Wheels { left, right, .. } => vec![left.clone(), right.clone()],
        }
    }

    /// The rate in deg/s positive-left driving forwards, before the range check (a rate
    /// from wheels is turned round while reversing by the caller); `None` if the frame is
    /// another page of a multiplexed message.
    fn decode(&self, w: Words) -> Option<f64> {
        match &self.source {
            YawSource::Signal {
                signal,
                sign,
                scale,
                valid,
            } => {
                let m = signal.decode(w)?;
                let v = DbcSignal::with_sign(m, sign.as_ref(), w)?;
                // the signal's own value outside the DBC's valid range (an "invalid" code)
                // is no rate: NaN, which the range check rejects
                let valid = valid.is_none_or(|(lo, hi)| (lo..=hi).contains(&m));
                Some(if valid { v * scale } else { f64::NAN })
            }
            YawSource::Wheels {
                left,
                right,
                scale,
                max_per_speed,
                ..
            } => {
                // magnitudes: a DBC whose speeds carry a sign would otherwise flip twice
                let l = left.decode_signed(None, w)?.abs();
                let r = right.decode_signed(None, w)?.abs();
                // no car turns tighter than MIN_TURN_RADIUS_M about its axle's middle: a
                // wheel that stops reading before the other near a standstill is not a
                // pivot on the spot
                let max = (l + r) / 2.0 * max_per_speed;
                Some(((r - l) * scale).clamp(-max, max))
            }
        }
    }
}

#[derive(Debug, Clone)]
enum DistancePlan {
    Counter {
        signals: Vec<(DbcSignal, CounterTracker)>,
        metres_per_count: f64,
        /// The counters move in steps of this many raw counts.
        count_step: u64,
        /// Per counter: the counts the others moved while it stood ([`STUCK_COUNTS`]).
        behind: [f64; MAX_DISTANCE_SIGNALS],
    },
    Speed {
        signals: Vec<DbcSignal>,
        to_mps: f64,
        /// (time, speed m/s) of the previous frame.
        last: Option<(i64, f64)>,
    },
}

#[derive(Debug, Clone)]
struct ReversePlan {
    signal: DbcSignal,
    values: Vec<i64>,
}

/// Everything a mapped id does.
#[derive(Debug, Clone)]
struct MessagePlan {
    id: u32,
    /// Payload bytes the mapped signals need.
    min_len: u8,
    reverse: bool,
    distance: bool,
    yaw: bool,
}

/// The compiled mapping. See the module documentation.
#[derive(Debug, Clone)]
pub struct VehicleMapping {
    /// 11-bit id -> plan index + 1 (0: not mapped).
    standard: Box<[u8; 2048]>,
    /// 29-bit ids (with [`EXTENDED_FLAG`]) -> plan index.
    extended: Vec<(u32, u8)>,
    plans: Vec<MessagePlan>,
    yaw: YawPlan,
    distance: DistancePlan,
    reverse_plan: Option<ReversePlan>,
    reversing: bool,
    stats: VehicleStats,
    interface: String,
}

/// A DBC lookup's error with the `[vehicle_bus.ROLE]` section whose key named it.
fn in_role(role: &'static str) -> impl Fn(DbcError) -> MappingError {
    move |error| MappingError::Lookup {
        role,
        error: Box::new(error),
        at: None,
    }
}

impl MappingError {
    /// The error with the line of the configuration `text` (read from `path`) that names
    /// what the DBC lacks: the first line of `[vehicle_bus.ROLE]` that quotes the name, else
    /// the section's header.
    /// [`MappingError::in_config`] of the configuration file at `config_path` (read
    /// moments ago; unreadable now, or none, the error names the section only).
    pub fn located(self, config_path: Option<&Path>) -> Self {
        match config_path.and_then(|c| Some((c, reread_config(c)?))) {
            Some((c, text)) => self.in_config(&c.display().to_string(), &text),
            None => self,
        }
    }

    pub fn in_config(self, path: &str, text: &str) -> Self {
        let MappingError::Lookup { role, error, .. } = self else {
            return self;
        };
        let header = format!("[vehicle_bus.{role}]");
        let name = error.named().map(|n| format!("\"{n}\""));
        // a message is named by a `message` key, a signal by any other (`signal`,
        // `signals`, `left`, ...): a message and its signal often share a name (SPEED)
        let for_message = matches!(
            *error,
            DbcError::NoMessage { .. } | DbcError::AmbiguousMessage { .. }
        );
        let mut at = None;
        let mut inside = false;
        for (i, line) in text.lines().enumerate() {
            let code = line.split('#').next().unwrap_or("").trim();
            if code.starts_with('[') {
                if inside {
                    break;
                }
                inside = code == header;
                if inside {
                    at = Some(format!("{path}:{}: {header}", i + 1));
                }
                continue;
            }
            if let (true, Some(n), Some((key, value))) = (inside, &name, code.split_once('='))
                && value.contains(n.as_str())
                && (key.trim() == "message") == for_message
            {
                at = Some(format!("{path}:{}: {header} {}", i + 1, key.trim()));
                break;
            }
        }
        MappingError::Lookup {
            role,
            error,
            at: at.or_else(|| Some(format!("{path}: {header}"))),
        }
    }
}

fn unsuitable(s: &DbcSignal, path: &str, role: &'static str, reason: String) -> MappingError {
    MappingError::Unsuitable {
        path: path.to_string(),
        line: s.line,
        role,
        signal: format!("{}.{}", s.message, s.name),
        reason,
    }
}

impl VehicleMapping {
    /// Reads the DBC `cfg.dbc` (relative to `config_path`'s directory) and compiles.
    pub fn load(cfg: &VehicleBusConfig, config_path: Option<&Path>) -> Result<Self, MappingError> {
        let path = super::dbc::resolve(config_path, &cfg.dbc);
        let dbc = DbcFile::load(&path).map_err(|error| match config_path {
            Some(c) => {
                let line = reread_config(c)
                    .and_then(|text| crate::config::line_of_key(&text, "[vehicle_bus] dbc"));
                MappingError::ConfiguredDbc {
                    at: match line {
                        Some(l) => format!("{}:{l}: [vehicle_bus] dbc", c.display()),
                        None => format!("{}: [vehicle_bus] dbc", c.display()),
                    },
                    error: Box::new(error),
                }
            }
            None => MappingError::Dbc(error),
        })?;
        Self::new(cfg, &dbc).map_err(|e| e.located(config_path))
    }

    /// Compiles `cfg` against `dbc`.
    pub fn new(cfg: &VehicleBusConfig, dbc: &DbcFile) -> Result<Self, MappingError> {
        let path = dbc.path();
        let yaw = match (&cfg.yaw_rate, &cfg.wheel_yaw_rate) {
            (Some(y), None) => Self::yaw_signal(y, dbc)?,
            (None, Some(wy)) => Self::wheel_yaw(wy, dbc)?,
            _ => return Err(MappingError::NoYawRate),
        };
        Self::compile(cfg, dbc, path, yaw)
    }

    /// `[vehicle_bus.wheel_yaw_rate]`: both speeds in one message, on one page.
    fn wheel_yaw(wy: &WheelYawRateConfig, dbc: &DbcFile) -> Result<YawPlan, MappingError> {
        let left = dbc
            .signal(&wy.message, &wy.left)
            .map_err(in_role("wheel_yaw_rate"))?;
        let right = dbc
            .signal(&wy.message, &wy.right)
            .map_err(in_role("wheel_yaw_rate"))?;
        for s in [&left, &right] {
            if let Some(said) = speed_unit_contradiction(&s.unit, wy.unit) {
                tracing::warn!("{}:{}: {}: {said}", dbc.path(), s.line, s.name);
            }
        }
        if left.conditions != right.conditions {
            return Err(unsuitable(
                &right,
                dbc.path(),
                "wheel_yaw_rate",
                format!(
                    "multiplexed differently from {}: no frame carries both",
                    left.name
                ),
            ));
        }
        Ok(YawPlan {
            source: YawSource::Wheels {
                left,
                right,
                scale: (wy.unit.to_mps() / wy.track_m).to_degrees(),
                max_per_speed: (wy.unit.to_mps() / MIN_TURN_RADIUS_M).to_degrees(),
                tyre_mismatch_sigma: wy.tyre_mismatch_sigma_deg_per_m,
            },
            max_abs: wy.max_abs_deg_s,
            guard: YawJumpGuard::default(),
        })
    }

    fn yaw_signal(y: &YawRateConfig, dbc: &DbcFile) -> Result<YawPlan, MappingError> {
        let path = dbc.path();
        let yaw_signal = dbc
            .signal(&y.message, &y.signal)
            .map_err(in_role("yaw_rate"))?;
        // a rate of tens of deg/s read to a fraction of one needs a few hundred steps: a
        // field narrower than that is a flag (a direction bit, a validity bit)
        if yaw_signal.field.len < MIN_YAW_RATE_BITS {
            return Err(unsuitable(
                &yaw_signal,
                path,
                "yaw_rate",
                format!(
                    "{} bits wide: a yaw rate needs {MIN_YAW_RATE_BITS} at least (a direction bit belongs in `sign_signal`)",
                    yaw_signal.field.len
                ),
            ));
        }
        let unit_scale = match y.unit {
            RateUnit::DegPerS => 1.0,
            RateUnit::RadPerS => 180.0 / std::f64::consts::PI,
        };
        let dbc_unit = yaw_signal.unit.to_ascii_lowercase();
        let says_rad = dbc_unit.contains("rad");
        let says_deg = dbc_unit.contains("deg") || dbc_unit.contains('°');
        if (says_rad && y.unit == RateUnit::DegPerS) || (says_deg && y.unit == RateUnit::RadPerS) {
            tracing::warn!(
                "{path}:{}: {} is in \"{}\" according to the DBC, the configuration says unit = \"{}\"",
                yaw_signal.line,
                yaw_signal.name,
                yaw_signal.unit,
                match y.unit {
                    RateUnit::DegPerS => "deg/s",
                    RateUnit::RadPerS => "rad/s",
                }
            );
        }
        let sign = match &y.sign_signal {
            Some(name) => {
                let s = dbc.signal(&y.message, name).map_err(in_role("yaw_rate"))?;
                // on another multiplexed page than the rate, no frame would carry both
                if s.conditions != yaw_signal.conditions {
                    return Err(unsuitable(
                        &s,
                        path,
                        "yaw_rate",
                        format!(
                            "sign_signal is multiplexed differently from {}: no frame carries both",
                            yaw_signal.name
                        ),
                    ));
                }
                Some(s)
            }
            None => None,
        };
        Ok(YawPlan {
            source: YawSource::Signal {
                scale: unit_scale * y.positive.to_left(),
                valid: yaw_signal.valid_range(),
                signal: yaw_signal,
                sign,
            },
            max_abs: y.max_abs_deg_s,
            guard: YawJumpGuard::default(),
        })
    }

    fn compile(
        cfg: &VehicleBusConfig,
        dbc: &DbcFile,
        path: &str,
        yaw: YawPlan,
    ) -> Result<Self, MappingError> {
        let distance = match &cfg.distance {
            DistanceConfig::Counter {
                message,
                signals,
                bits,
                metres_per_count,
                step,
            } => {
                let mut out = Vec::new();
                for name in signals {
                    let s = dbc.signal(message, name).map_err(in_role("distance"))?;
                    if !matches!(s.field.kind, RawKind::Unsigned | RawKind::Signed) {
                        return Err(unsuitable(
                            &s,
                            path,
                            "distance",
                            "a float is not a counter".into(),
                        ));
                    }
                    if s.field.len < *bits {
                        return Err(unsuitable(
                            &s,
                            path,
                            "distance",
                            format!(
                                "bits = {bits}, but the signal has only {} bits",
                                s.field.len
                            ),
                        ));
                    }
                    out.push((s, CounterTracker::new(*bits, *metres_per_count)));
                }
                DistancePlan::Counter {
                    signals: out,
                    metres_per_count: *metres_per_count,
                    count_step: *step,
                    behind: [0.0; MAX_DISTANCE_SIGNALS],
                }
            }
            DistanceConfig::Speed {
                message,
                signals,
                unit,
            } => {
                let out = signals
                    .iter()
                    .map(|n| dbc.signal(message, n).map_err(in_role("distance")))
                    .collect::<Result<Vec<_>, _>>()?;
                for s in &out {
                    if let Some(said) = speed_unit_contradiction(&s.unit, *unit) {
                        tracing::warn!("{}:{}: {}: {said}", dbc.path(), s.line, s.name);
                    }
                }
                DistancePlan::Speed {
                    signals: out,
                    to_mps: unit.to_mps(),
                    last: None,
                }
            }
        };
        let reverse_plan = match &cfg.reverse {
            Some(r) => {
                let signal = dbc
                    .signal(&r.message, &r.signal)
                    .map_err(in_role("reverse"))?;
                // a value the field cannot hold would never say reverse
                let len = u32::from(signal.field.len.min(63));
                let range = match signal.field.kind {
                    RawKind::Unsigned => Some((0, (1i64 << len) - 1)),
                    RawKind::Signed => Some((-(1i64 << (len - 1)), (1i64 << (len - 1)) - 1)),
                    RawKind::Float32 | RawKind::Float64 => None,
                };
                if let Some((lo, hi)) = range
                    && let Some(v) = r.values.iter().find(|v| !(lo..=hi).contains(*v))
                {
                    return Err(unsuitable(
                        &signal,
                        path,
                        "reverse",
                        format!("values: {v} is never read: its raw values are {lo}..={hi}"),
                    ));
                }
                Some(ReversePlan {
                    signal,
                    values: r.values.clone(),
                })
            }
            None => None,
        };
        let mut m = VehicleMapping {
            standard: Box::new([0u8; 2048]),
            extended: Vec::new(),
            plans: Vec::new(),
            yaw,
            distance,
            reverse_plan,
            reversing: false,
            stats: VehicleStats::default(),
            interface: cfg.interface.clone(),
        };
        for s in &m.yaw.signals() {
            m.add(s, |p| p.yaw = true);
        }
        let dist: Vec<DbcSignal> = match &m.distance {
            DistancePlan::Counter { signals, .. } => {
                signals.iter().map(|(s, _)| s.clone()).collect()
            }
            DistancePlan::Speed { signals, .. } => signals.clone(),
        };
        for s in &dist {
            m.add(s, |p| p.distance = true);
        }
        if let Some(r) = m.reverse_plan.as_ref().map(|r| r.signal.clone()) {
            m.add(&r, |p| p.reverse = true);
        }
        Ok(m)
    }

    fn add(&mut self, s: &DbcSignal, set: impl FnOnce(&mut MessagePlan)) {
        let need = s.bytes_needed();
        let idx = match self.plans.iter().position(|p| p.id == s.id) {
            Some(i) => i,
            None => {
                self.plans.push(MessagePlan {
                    id: s.id,
                    min_len: 0,
                    reverse: false,
                    distance: false,
                    yaw: false,
                });
                let i = self.plans.len() - 1;
                if s.id & EXTENDED_FLAG != 0 {
                    self.extended.push((s.id, i as u8));
                } else {
                    self.standard[s.id as usize & 0x7FF] = i as u8 + 1;
                }
                i
            }
        };
        let p = &mut self.plans[idx];
        p.min_len = p.min_len.max(need);
        set(p);
    }

    /// The interface the car's frames come on.
    pub fn interface(&self) -> &str {
        &self.interface
    }

    /// The mapped frame ids ([`EXTENDED_FLAG`] set for 29-bit ones): what a kernel filter
    /// on the vehicle interface lets through.
    pub fn ids(&self) -> Vec<u32> {
        self.plans.iter().map(|p| p.id).collect()
    }

    /// Whether `id` is mapped (one table load for 11-bit ids).
    #[inline]
    pub fn is_mapped(&self, id: u32) -> bool {
        self.plan_index(id).is_some()
    }

    #[inline(always)]
    fn plan_index(&self, id: u32) -> Option<usize> {
        if id <= 0x7FF {
            let i = self.standard[id as usize];
            (i != 0).then(|| usize::from(i - 1))
        } else if id & EXTENDED_FLAG != 0 && id & 0x4000_0000 == 0 {
            self.extended
                .iter()
                .find(|(x, _)| *x == id)
                .map(|&(_, i)| usize::from(i))
        } else {
            // remote or error frames
            None
        }
    }

    pub fn stats(&self) -> &VehicleStats {
        &self.stats
    }

    /// Whether the last reverse frame said reverse.
    pub fn reversing(&self) -> bool {
        self.reversing
    }

    /// Forget every counter's previous value and the speed integration (after a restart
    /// of the bus or a jump in a log): the next frames are references again.
    pub fn reset(&mut self) {
        match &mut self.distance {
            DistancePlan::Counter {
                signals, behind, ..
            } => {
                for (_, t) in signals {
                    t.reset();
                }
                *behind = [0.0; MAX_DISTANCE_SIGNALS];
            }
            DistancePlan::Speed { last, .. } => *last = None,
        }
        self.yaw.guard = YawJumpGuard::default();
    }

    /// One frame stamped `t_us` (the caller's clock, never going backwards).
    #[inline]
    pub fn handle(&mut self, t_us: i64, frame: &RawFrame) -> Outcome {
        let Some(idx) = self.plan_index(frame.id) else {
            return Outcome::Unmapped;
        };
        let plan = &self.plans[idx];
        self.stats.frames += 1;
        if frame.len < plan.min_len {
            self.stats.dlc_errors += 1;
            return Outcome::Dlc;
        }
        let (do_rev, do_dist, do_yaw) = (plan.reverse, plan.distance, plan.yaw);
        let w = Words::new(&frame.data);
        // check everything first: a rejected frame changes no state
        let mut yaw = if do_yaw {
            match self.yaw.decode(w) {
                Some(d) => {
                    if !(d.is_finite() && d.abs() <= self.yaw.max_abs) {
                        self.stats.range_errors += 1;
                        return Outcome::OutOfRange;
                    }
                    Some(d)
                }
                None => None,
            }
        } else {
            None
        };
        let speed = if do_dist {
            match self.speed_of(w) {
                Ok(v) => v,
                Err(()) => {
                    self.stats.range_errors += 1;
                    return Outcome::OutOfRange;
                }
            }
        } else {
            None
        };
        if do_rev
            && let Some(r) = &self.reverse_plan
            && r.signal.conditions.iter().all(|c| c.holds(w))
        {
            let raw = r.signal.field.raw(w);
            self.reversing = r.values.iter().any(|&v| i128::from(v) == raw);
            self.stats.reverse += 1;
        }
        let lost_before = self.lost_count();
        let odometer = if do_dist {
            self.distance_of(t_us, w, speed)
        } else {
            None
        };
        let odometer_lost = self.lost_count() > lost_before;
        // a rate from wheels turns round in reverse (the gear of this frame counts)
        if self.reversing && matches!(self.yaw.source, YawSource::Wheels { .. }) {
            yaw = yaw.map(|v| -v);
        }
        // a sensor's rate the car cannot have turned to since the last one: the frame's yaw
        // rate is not taken (its distance is). (A rate from two wheels is their noisy
        // difference, bounded by the tightest turn already: its spikes are noise both ways.)
        if let Some(v) = yaw
            && matches!(self.yaw.source, YawSource::Signal { .. })
            && !self.yaw.guard.take(t_us, v)
        {
            self.stats.yaw_jumps += 1;
            yaw = None;
        }
        if yaw.is_some() {
            self.stats.yaw_rate += 1;
        }
        if odometer.is_some() {
            self.stats.odometer += 1;
        }
        Outcome::Mapped(Mapped {
            yaw_rate_deg_s: yaw,
            odometer_m: odometer,
            distance_frame: do_dist,
            odometer_lost,
        })
    }

    /// Restarts of the counters and gaps of the speed signal so far: the distance lost.
    fn lost_count(&self) -> u64 {
        let c = &self.stats.counters;
        c.jumps + c.unresolved + self.stats.speed_gaps
    }

    /// The most payload bytes a mapped frame must have (more than 8: CAN FD frames).
    pub fn largest_frame(&self) -> u8 {
        self.plans.iter().map(|p| p.min_len).max().unwrap_or(0)
    }

    /// The nominal metres per count of a counter mapping (`None` for speed signals).
    pub fn metres_per_count(&self) -> Option<f64> {
        match &self.distance {
            DistancePlan::Counter {
                metres_per_count, ..
            } => Some(*metres_per_count),
            DistancePlan::Speed { .. } => None,
        }
    }

    /// The yaw rate's reading step (deg/s), for the estimator's noise model: the DBC's
    /// factor in deg/s (0 for a float signal, which has no fixed step).
    pub fn yaw_rate_step_deg_s(&self) -> f64 {
        let (signal, scale) = match &self.yaw.source {
            YawSource::Signal { signal, scale, .. } => (signal, scale),
            // a difference of two readings in the same steps moves in those steps
            YawSource::Wheels { right, scale, .. } => (right, scale),
        };
        match signal.field.kind {
            RawKind::Unsigned | RawKind::Signed => (signal.factor * scale).abs(),
            _ => 0.0,
        }
    }

    /// For a yaw rate from wheel speeds, the prior sigma of the bias per m/s that unequal
    /// tyres read (deg/m): the estimator learns it ([`crate::engine::Engine::set_speed_proportional_bias`]).
    pub fn speed_proportional_bias_sigma(&self) -> Option<f64> {
        match self.yaw.source {
            YawSource::Signal { .. } => None,
            YawSource::Wheels {
                tyre_mismatch_sigma,
                ..
            } => Some(tyre_mismatch_sigma),
        }
    }

    /// What one reading of the distance is worth (m), for the estimator's noise model: a
    /// counter moving in steps of `step` raw counts of `metres_per_count` is read to
    /// `step x metres_per_count`, the mean of `n` such counters to that over `sqrt(n)`
    /// (their count phases are independent; a frame in which some did not advance reads
    /// coarser, which this does not count); a speed integrated over time reads no counts
    /// (0).
    pub fn odometer_step(&self) -> f64 {
        match &self.distance {
            DistancePlan::Counter {
                signals,
                metres_per_count,
                count_step,
                ..
            } => *count_step as f64 * *metres_per_count / (signals.len().max(1) as f64).sqrt(),
            DistancePlan::Speed { .. } => 0.0,
        }
    }

    /// The first distance counter's last value (`None` for speed signals or before the
    /// first frame): what the persisted state keeps to prove the car has not moved.
    pub fn counter_value(&self) -> Option<u64> {
        match &self.distance {
            DistancePlan::Counter { signals, .. } => {
                signals.first().and_then(|(_, t)| t.last_value())
            }
            DistancePlan::Speed { .. } => None,
        }
    }

    /// The mean speed of a speed plan's signals (m/s), checked; `Ok(None)` for counters or a
    /// frame that carries none of them.
    #[inline]
    fn speed_of(&self, w: Words) -> Result<Option<f64>, ()> {
        let DistancePlan::Speed {
            signals, to_mps, ..
        } = &self.distance
        else {
            return Ok(None);
        };
        let mut sum = 0.0;
        let mut n = 0u32;
        for s in signals {
            if let Some(v) = s.decode(w) {
                let v = v * to_mps;
                if !(v.is_finite() && v.abs() <= MAX_SPEED_MPS) {
                    return Err(());
                }
                sum += v;
                n += 1;
            }
        }
        Ok((n > 0).then(|| sum / f64::from(n)))
    }

    #[inline]
    fn distance_of(&mut self, t_us: i64, w: Words, speed: Option<f64>) -> Option<f64> {
        let sign = if self.reversing { -1.0 } else { 1.0 };
        match &mut self.distance {
            DistancePlan::Counter {
                signals,
                metres_per_count,
                behind,
                ..
            } => {
                let mut steps = [None; MAX_DISTANCE_SIGNALS];
                for ((s, tracker), step) in signals.iter_mut().zip(&mut steps) {
                    if !s.conditions.iter().all(|c| c.holds(w)) {
                        continue;
                    }
                    let before = *tracker.stats();
                    if let Step::Advance(k) = tracker.update(s.field.bits(w), t_us) {
                        *step = Some(k);
                    }
                    let after = *tracker.stats();
                    add_counter_stats(&mut self.stats.counters, &before, &after);
                }
                let (sum, n) = unstuck_increments(&steps, behind, &mut self.stats.stuck_counters);
                (n > 0).then(|| sign * (sum as f64 / n as f64) * *metres_per_count)
            }
            DistancePlan::Speed { last, .. } => {
                let v = speed?;
                let prev = last.replace((t_us, v));
                let (t0, v0) = prev?;
                let dt = (t_us - t0).max(0) as f64 * 1e-6;
                if dt > MAX_SPEED_GAP_S {
                    self.stats.speed_gaps += 1;
                    return None;
                }
                let d = 0.5 * (v0 + v) * dt;
                Some(if self.reversing { -d.abs() } else { d })
            }
        }
    }
}

/// The counters' increments of one frame (`None`: not in it) summed over those not stuck,
/// and how many: a counter that stands while the median of all moves is `behind` by that,
/// and stuck past [`STUCK_COUNTS`] (counted in `stuck`) until it moves again. The median,
/// so that one spinning wheel does not outvote three standing; never all of them left out.
fn unstuck_increments(
    steps: &[Option<u64>; MAX_DISTANCE_SIGNALS],
    behind: &mut [f64; MAX_DISTANCE_SIGNALS],
    stuck: &mut u64,
) -> (u64, u64) {
    let mut moved = [0u64; MAX_DISTANCE_SIGNALS];
    let mut n = 0;
    for &k in steps.iter().flatten() {
        moved[n] = k;
        n += 1;
    }
    let moved = &mut moved[..n];
    moved.sort_unstable();
    let median = match n {
        0 => 0.0,
        _ if n % 2 == 1 => moved[n / 2] as f64,
        _ => 0.5 * (moved[n / 2 - 1] + moved[n / 2]) as f64,
    };
    let mut kept = (0u64, 0u64);
    for (step, behind) in steps.iter().zip(behind.iter_mut()) {
        let Some(k) = *step else { continue };
        if k > 0 || n < 2 {
            *behind = 0.0;
        } else {
            let was = *behind;
            *behind += median;
            if was < STUCK_COUNTS && *behind >= STUCK_COUNTS {
                *stuck += 1;
            }
        }
        if *behind < STUCK_COUNTS {
            kept = (kept.0 + k, kept.1 + 1);
        }
    }
    if kept.1 == 0 {
        kept = (moved.iter().sum(), n as u64);
    }
    kept
}

fn add_counter_stats(total: &mut CounterStats, before: &CounterStats, after: &CounterStats) {
    total.values += after.values - before.values;
    total.starts += after.starts - before.starts;
    total.wraps_resolved += after.wraps_resolved - before.wraps_resolved;
    total.stale += after.stale - before.stale;
    total.jumps += after.jumps - before.jumps;
    total.unresolved += after.unresolved - before.unresolved;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::config::*;
    use crate::vehicle::dbc::MessageRef;

    const DBC: &str = r#"
BO_ 36 KINEMATICS: 8 XXX
 SG_ YAW_RATE : 1|10@0+ (0.244,-125) [0|65535] "deg/s" XXX
BO_ 170 WHEEL_SPEEDS: 8 XXX
 SG_ WHEEL_SPEED_FR : 6|15@0+ (0.01,-67.67) [0|0] "km/h" XXX
 SG_ WHEEL_SPEED_FL : 22|15@0+ (0.01,-67.67) [0|0] "km/h" XXX
BO_ 180 SPEED: 8 XXX
 SG_ ENCODER : 39|8@0+ (1,0) [0|255] "" XXX
 SG_ SPEED : 47|16@0+ (0.01,0) [0|250] "km/h" XXX
BO_ 956 GEAR_PACKET: 8 XXX
 SG_ GEAR : 13|6@0+ (1,0) [0|63] "" XXX
BO_ 2566844926 EXT_YAW: 8 XXX
 SG_ YAW : 0|16@1- (0.001,0) [0|0] "rad/s" XXX
BO_ 257 ESP_02: 8 XXX
 SG_ ESP_Gierrate : 40|14@1+ (0.01,0) [0|163.82] "Unit_DegreOfArcPerSecon" XXX
 SG_ ESP_VZ_Gierrate : 54|1@1+ (1,0) [0|1] "" XXX
BO_ 190 PULSES: 8 XXX
 SG_ FL : 0|8@1+ (1,0) [0|255] "" XXX
 SG_ FR : 8|8@1+ (1,0) [0|255] "" XXX
 SG_ RL : 16|8@1+ (1,0) [0|255] "" XXX
 SG_ RR : 24|8@1+ (1,0) [0|255] "" XXX
BO_ 300 MUXED: 8 XXX
 SG_ PAGE M : 0|2@1+ (1,0) [0|3] "" XXX
 SG_ RATE m0 : 8|16@1+ (0.01,0) [0|0] "deg/s" XXX
 SG_ DIR m1 : 24|1@1+ (1,0) [0|1] "" XXX
"#;

    fn cfg(distance: DistanceConfig) -> VehicleBusConfig {
        VehicleBusConfig {
            interface: "can0".into(),
            dbc: "toyota.dbc".into(),
            yaw_rate: Some(YawRateConfig {
                message: MessageRef::Name("KINEMATICS".into()),
                signal: "YAW_RATE".into(),
                unit: RateUnit::DegPerS,
                positive: Positive::Left,
                sign_signal: None,
                max_abs_deg_s: 180.0,
            }),
            wheel_yaw_rate: None,
            distance,
            reverse: Some(ReverseConfig {
                message: MessageRef::Name("GEAR_PACKET".into()),
                signal: "GEAR".into(),
                values: vec![16],
            }),
            steering: None,
            speed: None,
            signal_age_sigma_s: 0.05,
        }
    }

    fn encoder() -> DistanceConfig {
        DistanceConfig::Counter {
            message: MessageRef::Name("SPEED".into()),
            signals: vec!["ENCODER".into()],
            bits: 8,
            metres_per_count: 0.05,
            step: 4,
        }
    }

    fn mapping(d: DistanceConfig) -> VehicleMapping {
        VehicleMapping::new(&cfg(d), &DbcFile::index(DBC, "toyota.dbc")).unwrap()
    }

    fn frame(id: u32, fill: impl FnOnce(&mut [u8; 8])) -> RawFrame {
        let mut data = [0u8; 8];
        fill(&mut data);
        RawFrame::classic(id, data)
    }

    fn speed_frame(encoder: u8) -> RawFrame {
        frame(180, |d| d[4] = encoder)
    }

    fn gear(v: u64) -> RawFrame {
        let f = super::super::field::BitField::new(13, 6, true, RawKind::Unsigned).unwrap();
        frame(956, |d| f.insert(d, v))
    }

    /// A car without a yaw-rate signal: the right wheel's speed less the left's over the
    /// track, positive left, turned round while reversing (the speeds are magnitudes).
    #[test]
    fn a_yaw_rate_from_two_wheels_is_their_speed_difference_over_the_track() {
        let mut c = cfg(encoder());
        c.yaw_rate = None;
        c.wheel_yaw_rate = Some(WheelYawRateConfig {
            message: MessageRef::Name("WHEEL_SPEEDS".into()),
            left: "WHEEL_SPEED_FL".into(),
            right: "WHEEL_SPEED_FR".into(),
            unit: super::super::config::SpeedUnit::KmPerH,
            track_m: 1.6,
            tyre_mismatch_sigma_deg_per_m: 0.1,
            max_abs_deg_s: 180.0,
        });
        assert!(c.problems().is_empty(), "{:?}", c.problems());
        let mut m = VehicleMapping::new(&c, &DbcFile::index(DBC, "t")).unwrap();
        let field =
            |start| super::super::field::BitField::new(start, 15, true, RawKind::Unsigned).unwrap();
        // raw = (km/h + 67.67) / 0.01
        let wheels = |left_kmh: f64, right_kmh: f64| {
            frame(170, |d| {
                field(22).insert(d, ((left_kmh + 67.67) / 0.01).round() as u64);
                field(6).insert(d, ((right_kmh + 67.67) / 0.01).round() as u64);
            })
        };
        // (a second apart: any rate a car can turn to in that time is taken)
        let t = std::cell::Cell::new(0);
        let rate = |m: &mut VehicleMapping, f: &RawFrame| match m
            .handle(t.replace(t.get() + 1_000_000), f)
        {
            Outcome::Mapped(o) => o.yaw_rate_deg_s.unwrap(),
            o => panic!("{o:?}"),
        };
        // 0.36 km/h = 0.1 m/s faster on the right: 0.1 / 1.6 rad/s to the left
        let left_turn = (0.1f64 / 1.6).to_degrees();
        assert!((rate(&mut m, &wheels(36.0, 36.36)) - left_turn).abs() < 1e-9);
        assert!((rate(&mut m, &wheels(36.36, 36.0)) + left_turn).abs() < 1e-9);
        assert_eq!(rate(&mut m, &wheels(0.0, 0.0)), 0.0);
        // reversing, the same speeds turn the other way
        m.handle(0, &gear(16));
        assert!((rate(&mut m, &wheels(36.0, 36.36)) + left_turn).abs() < 1e-9);
        m.handle(0, &gear(0));
        // a difference of two 0.01 km/h readings moves in 0.01 km/h over the track
        assert!((m.yaw_rate_step_deg_s() - (0.01f64 / 3.6 / 1.6).to_degrees()).abs() < 1e-12);
        // the estimator learns unequal tyres as a bias per m/s, from this prior
        assert_eq!(m.speed_proportional_bias_sigma(), Some(0.1));
        assert_eq!(mapping(encoder()).speed_proportional_bias_sigma(), None);
        // no car turns tighter than MIN_TURN_RADIUS_M: one wheel still reading 3 km/h as
        // the other drops to 0 is held at the mean speed over that radius
        let held = (1.5f64 / 3.6 / MIN_TURN_RADIUS_M).to_degrees();
        assert!((rate(&mut m, &wheels(0.0, 3.0)) - held).abs() < 1e-9);
        assert!((rate(&mut m, &wheels(3.0, 0.0)) + held).abs() < 1e-9);
        // beyond max_abs_deg_s: rejected
        assert_eq!(m.handle(0, &wheels(0.0, 200.0)), Outcome::OutOfRange);
        // a wheel speed read in another unit than its DBC's is a turn off by that factor:
        // said (a warning here, a `check` verdict in `vehicle check`)
        let said = speed_unit_contradiction("km/h", SpeedUnit::MPerS).unwrap();
        assert!(said.contains("3.60"), "{said}");
        assert_eq!(speed_unit_contradiction("kph", SpeedUnit::KmPerH), None);
        // a DBC that names two: either is right, another is not
        assert_eq!(
            speed_unit_contradiction("km/h or MPH", SpeedUnit::Mph),
            None
        );
        let said = speed_unit_contradiction("km/h or MPH", SpeedUnit::MPerS).unwrap();
        assert!(
            said.starts_with("in \"km/h or MPH\" according to the DBC"),
            "{said}"
        );
        assert_eq!(speed_unit_contradiction("", SpeedUnit::Mph), None);
        // VW's unit words
        assert!(speed_unit_contradiction("Unit_KiloMeterPerHour", SpeedUnit::MPerS).is_some());
        assert_eq!(
            speed_unit_contradiction("Unit_KiloMeterPerHour", SpeedUnit::KmPerH),
            None
        );
        assert_eq!(
            SpeedUnit::from_dbc("Unit_MeterPerSeconSquar"),
            None,
            "an acceleration"
        );
        let kph: super::super::config::SpeedSignalConfig =
            toml::from_str("message = 1\nsignals = [\"S\"]\nunit = \"kph\"").unwrap();
        assert_eq!(kph.unit, SpeedUnit::KmPerH);
        // only the gear tells the turn's sign in reverse: the section is required
        let mut no_gear = c.clone();
        no_gear.reverse = None;
        assert_eq!(no_gear.problems()[0].key, "[vehicle_bus.wheel_yaw_rate]");
        // exactly one yaw source
        let mut both = c.clone();
        both.yaw_rate = cfg(encoder()).yaw_rate;
        let mut neither = c.clone();
        neither.wheel_yaw_rate = None;
        for bad in [both, neither] {
            let p = bad.problems();
            assert!(
                p.iter()
                    .any(|p| p.key == "[vehicle_bus] yaw_rate, wheel_yaw_rate"),
                "{p:?}"
            );
        }
        let mut same = c.clone();
        same.wheel_yaw_rate.as_mut().unwrap().right = "WHEEL_SPEED_FL".into();
        assert_eq!(
            same.problems()[0].key,
            "[vehicle_bus.wheel_yaw_rate] left, right"
        );
        let mut no_track = c.clone();
        no_track.wheel_yaw_rate.as_mut().unwrap().track_m = 0.0;
        assert_eq!(
            no_track.problems()[0].key,
            "[vehicle_bus.wheel_yaw_rate] track_m"
        );
        // a signal the DBC lacks names the section
        let mut typo = c;
        typo.wheel_yaw_rate.as_mut().unwrap().left = "WHEEL_SPEED_XX".into();
        let e = VehicleMapping::new(&typo, &DbcFile::index(DBC, "t")).unwrap_err();
        assert!(
            e.to_string().contains("[vehicle_bus.wheel_yaw_rate]"),
            "{e}"
        );
    }

    #[test]
    fn yaw_rate_is_the_dbc_value_in_deg_s_positive_left() {
        let mut m = mapping(encoder());
        // raw 514 -> 514 * 0.244 - 125
        let f = frame(36, |d| {
            d[0] = 0x02;
            d[1] = 0x02
        });
        let Outcome::Mapped(o) = m.handle(0, &f) else {
            panic!()
        };
        assert_eq!(o.yaw_rate_deg_s, Some(514.0 * 0.244 - 125.0));
        assert_eq!(o.odometer_m, None);
        // positive = right flips it
        let mut c = cfg(encoder());
        c.yaw_rate.as_mut().unwrap().positive = Positive::Right;
        let mut m = VehicleMapping::new(&c, &DbcFile::index(DBC, "t")).unwrap();
        let Outcome::Mapped(o) = m.handle(0, &f) else {
            panic!()
        };
        assert_eq!(o.yaw_rate_deg_s, Some(-(514.0 * 0.244 - 125.0)));
    }

    #[test]
    fn a_sign_magnitude_yaw_rate_takes_its_direction_from_the_sign_signal() {
        // VW's ESP_02: magnitude ESP_Gierrate (0.01 deg/s), direction ESP_VZ_Gierrate
        // (1: negative), as openpilot reads it
        let mut c = cfg(encoder());
        c.yaw_rate = Some(YawRateConfig {
            message: MessageRef::Name("ESP_02".into()),
            signal: "ESP_Gierrate".into(),
            unit: RateUnit::DegPerS,
            positive: Positive::Left,
            sign_signal: Some("ESP_VZ_Gierrate".into()),
            max_abs_deg_s: 180.0,
        });
        let mut m = VehicleMapping::new(&c, &DbcFile::index(DBC, "vw.dbc")).unwrap();
        let magnitude =
            super::super::field::BitField::new(40, 14, false, RawKind::Unsigned).unwrap();
        let sign = super::super::field::BitField::new(54, 1, false, RawKind::Unsigned).unwrap();
        let esp = |raw: u64, negative: u64| {
            frame(257, |d| {
                magnitude.insert(d, raw);
                sign.insert(d, negative);
            })
        };
        // (a second apart: any rate a car can turn to in that time is taken)
        let t = std::cell::Cell::new(0);
        let rate = |m: &mut VehicleMapping, f: &RawFrame| match m
            .handle(t.replace(t.get() + 1_000_000), f)
        {
            Outcome::Mapped(o) => o.yaw_rate_deg_s.unwrap(),
            other => panic!("{other:?}"),
        };
        assert!((rate(&mut m, &esp(1234, 0)) - 12.34).abs() < 1e-9);
        assert!((rate(&mut m, &esp(1234, 1)) + 12.34).abs() < 1e-9);
        // the DBC's range [0|163.82] is narrower than 14 bits of 0.01: 163.83 (0x3FFF, VW's
        // "invalid") is no rate, either way round; 163.82 is
        assert!((rate(&mut m, &esp(16382, 1)) + 163.82).abs() < 1e-9);
        for negative in [0, 1] {
            assert_eq!(m.handle(0, &esp(0x3FFF, negative)), Outcome::OutOfRange);
        }
        // (Toyota's [0|65535] on a field of -125..+124.6 deg/s, the raw counts, says nothing)
        let dbc = DbcFile::index(DBC, "t.dbc");
        let toyota = dbc
            .signal(&MessageRef::Name("KINEMATICS".into()), "YAW_RATE")
            .unwrap();
        assert_eq!(toyota.valid_range(), None);
        // positive = "right" flips both
        c.yaw_rate.as_mut().unwrap().positive = Positive::Right;
        let mut m = VehicleMapping::new(&c, &DbcFile::index(DBC, "vw.dbc")).unwrap();
        assert!((rate(&mut m, &esp(1234, 1)) - 12.34).abs() < 1e-9);
        // the direction bit is no yaw rate
        let mut swapped = c.clone();
        let y = swapped.yaw_rate.as_mut().unwrap();
        (y.signal, y.sign_signal) = ("ESP_VZ_Gierrate".into(), Some("ESP_Gierrate".into()));
        let e = VehicleMapping::new(&swapped, &DbcFile::index(DBC, "vw.dbc")).unwrap_err();
        assert!(
            e.to_string()
                .contains("ESP_02.ESP_VZ_Gierrate: 1 bits wide: a yaw rate needs 8 at least"),
            "{e}"
        );
        // the direction signal must be in the yaw-rate message: a name it lacks is refused
        c.yaw_rate.as_mut().unwrap().sign_signal = Some("YAW_RATE".into());
        let e = VehicleMapping::new(&c, &DbcFile::index(DBC, "vw.dbc")).unwrap_err();
        assert!(e.to_string().contains("YAW_RATE"), "{e}");
        // ... and one on another multiplexed page than the rate would never be read
        c.yaw_rate.as_mut().unwrap().message = MessageRef::Name("MUXED".into());
        c.yaw_rate.as_mut().unwrap().signal = "RATE".into();
        c.yaw_rate.as_mut().unwrap().sign_signal = Some("DIR".into());
        let e = VehicleMapping::new(&c, &DbcFile::index(DBC, "vw.dbc")).unwrap_err();
        assert!(e.to_string().contains("multiplexed differently"), "{e}");
    }

    /// Four wheel counters, one of which stops counting (a failed sensor): once the others
    /// have gone `STUCK_COUNTS` without it, it is left out, and back in when it moves.
    #[test]
    fn a_wheel_counter_that_stands_while_the_others_move_is_left_out() {
        let mut m = mapping(DistanceConfig::Counter {
            message: MessageRef::Name("PULSES".into()),
            signals: ["FL", "FR", "RL", "RR"].map(String::from).to_vec(),
            bits: 8,
            metres_per_count: 0.04,
            step: 1,
        });
        let mut counts = [0u8; 4];
        let mut t = 0;
        let mut step = |m: &mut VehicleMapping, moving: [bool; 4]| {
            for (c, &on) in counts.iter_mut().zip(&moving) {
                if on {
                    *c = c.wrapping_add(2);
                }
            }
            t += 20_000;
            let f = frame(190, |d| d[..4].copy_from_slice(&counts));
            match m.handle(t, &f) {
                Outcome::Mapped(o) => o.odometer_m,
                other => panic!("{other:?}"),
            }
        };
        for _ in 0..20 {
            step(&mut m, [true; 4]);
        }
        assert!((step(&mut m, [true; 4]).unwrap() - 0.08).abs() < 1e-12);
        // RL freezes: a quarter short at first ...
        let frozen = [true, true, false, true];
        assert!((step(&mut m, frozen).unwrap() - 0.06).abs() < 1e-12);
        assert_eq!(m.stats().stuck_counters, 0);
        // ... until the others have gone 50 counts without it
        let later: Vec<f64> = (0..30).map(|_| step(&mut m, frozen).unwrap()).collect();
        assert!((later[29] - 0.08).abs() < 1e-12, "{later:?}");
        assert_eq!(m.stats().stuck_counters, 1);
        // it moves again: counted again
        assert!((step(&mut m, [true; 4]).unwrap() - 0.08).abs() < 1e-12);
        // standing, all four: nothing is stuck
        for _ in 0..100 {
            step(&mut m, [false; 4]);
        }
        assert_eq!(m.stats().stuck_counters, 1);
        // one wheel spinning while three stand does not outvote them
        for _ in 0..200 {
            step(&mut m, [true, false, false, false]);
        }
        assert_eq!(m.stats().stuck_counters, 1);
        assert!((step(&mut m, [true, false, false, false]).unwrap() - 0.02).abs() < 1e-12);
    }

    /// One corrupted sample (a frame whose own checksum is not checked) is not a turn; a
    /// rate that changed while the frames were away, or that two samples agree on, is.
    #[test]
    fn a_yaw_rate_the_car_cannot_jump_to_is_not_taken() {
        let mut m = mapping(encoder());
        let yaw = |m: &mut VehicleMapping, t_ms: i64, raw: u64| {
            let f = super::super::field::BitField::new(1, 10, true, RawKind::Unsigned).unwrap();
            match m.handle(t_ms * 1000, &frame(36, |d| f.insert(d, raw))) {
                Outcome::Mapped(o) => o.yaw_rate_deg_s,
                other => panic!("{other:?}"),
            }
        };
        // raw 512: +0 deg/s (0.244 a count, -125), every 10 ms
        for t in 0..10 {
            assert!(yaw(&mut m, t * 10, 512).is_some());
        }
        // one sample at +94 deg/s: not taken; the next at the old rate is
        assert_eq!(yaw(&mut m, 100, 900), None);
        assert_eq!(m.stats().yaw_jumps, 1);
        assert!(yaw(&mut m, 110, 513).is_some());
        // a turn builds up within the car's yaw acceleration: taken
        assert!(yaw(&mut m, 120, 530).is_some(), "+4.1 deg/s in 10 ms");
        // two samples that agree are the rate (it changed where the frames were lost)
        assert_eq!(yaw(&mut m, 130, 900), None);
        assert!(yaw(&mut m, 140, 901).is_some());
        // after two seconds without frames anything a car can do is taken
        assert!(yaw(&mut m, 2140, 512).is_some());
        assert_eq!(m.stats().yaw_jumps, 2);
    }

    #[test]
    fn an_implausible_yaw_rate_is_rejected_and_changes_nothing() {
        let mut m = mapping(encoder());
        // raw 0 -> -125 deg/s is plausible; max raw 1023 -> 124.6; shrink the bound
        m.yaw.max_abs = 100.0;
        assert_eq!(m.handle(0, &frame(36, |_| {})), Outcome::OutOfRange);
        assert_eq!(m.stats().range_errors, 1);
    }

    /// A reverse value the gear signal cannot hold (6 bits, unsigned: 0..=63) would never
    /// say reverse: refused with the signal's line and range.
    #[test]
    fn a_reverse_value_the_signal_cannot_hold_is_refused() {
        for bad in [-1, 64] {
            let mut c = cfg(encoder());
            c.reverse.as_mut().unwrap().values = vec![16, bad];
            let e = VehicleMapping::new(&c, &DbcFile::index(DBC, "toyota.dbc"))
                .unwrap_err()
                .to_string();
            assert_eq!(
                e,
                format!(
                    "toyota.dbc:11: [vehicle_bus.reverse] GEAR_PACKET.GEAR: values: {bad} is never read: its raw values are 0..=63"
                )
            );
        }
        let mut c = cfg(encoder());
        c.reverse.as_mut().unwrap().values = vec![0, 63];
        VehicleMapping::new(&c, &DbcFile::index(DBC, "toyota.dbc")).unwrap();
    }

    #[test]
    fn counters_give_distance_with_wrap_and_reverse() {
        let mut m = mapping(encoder());
        // one counter moving 4 counts at a time: read to 4 counts
        assert!((m.odometer_step() - 0.2).abs() < 1e-12);
        // the yaw rate reads in its DBC factor's steps
        assert!((m.yaw_rate_step_deg_s() - 0.244).abs() < 1e-12);
        let t = |i: i64| i * 24_000;
        assert_eq!(
            m.handle(t(0), &speed_frame(248)),
            Outcome::Mapped(Mapped {
                distance_frame: true,
                ..Mapped::default()
            })
        );
        let o = m.handle(t(1), &speed_frame(252));
        assert_eq!(
            o,
            Outcome::Mapped(Mapped {
                yaw_rate_deg_s: None,
                odometer_m: Some(4.0 * 0.05),
                distance_frame: true,
                odometer_lost: false,
            })
        );
        let Outcome::Mapped(o) = m.handle(t(2), &speed_frame(4)) else {
            panic!()
        };
        assert!((o.odometer_m.unwrap() - 0.4).abs() < 1e-12);
        // reverse engaged: the same counter counts backwards
        m.handle(t(3), &gear(16));
        assert!(m.reversing());
        let Outcome::Mapped(o) = m.handle(t(4), &speed_frame(8)) else {
            panic!()
        };
        assert!((o.odometer_m.unwrap() + 0.2).abs() < 1e-12);
        m.handle(t(5), &gear(3));
        let Outcome::Mapped(o) = m.handle(t(6), &speed_frame(8)) else {
            panic!()
        };
        assert_eq!(o.odometer_m, Some(0.0));
    }

    #[test]
    fn speed_signals_are_averaged_and_integrated() {
        let mut m = mapping(DistanceConfig::Speed {
            message: MessageRef::Name("WHEEL_SPEEDS".into()),
            signals: vec!["WHEEL_SPEED_FR".into(), "WHEEL_SPEED_FL".into()],
            unit: SpeedUnit::KmPerH,
        });
        let fr = super::super::field::BitField::new(6, 15, true, RawKind::Unsigned).unwrap();
        let fl = super::super::field::BitField::new(22, 15, true, RawKind::Unsigned).unwrap();
        // 36 km/h and 36.72 km/h: raw = (v + 67.67) / 0.01
        let w = |a: f64, b: f64| {
            frame(170, |d| {
                fr.insert(d, ((a + 67.67) / 0.01).round() as u64);
                fl.insert(d, ((b + 67.67) / 0.01).round() as u64);
            })
        };
        assert_eq!(
            m.handle(0, &w(36.0, 36.72)),
            Outcome::Mapped(Mapped {
                distance_frame: true,
                ..Mapped::default()
            })
        );
        let Outcome::Mapped(o) = m.handle(100_000, &w(36.0, 36.72)) else {
            panic!()
        };
        // 10.1 m/s for 0.1 s
        assert!((o.odometer_m.unwrap() - 1.01).abs() < 1e-9, "{o:?}");
        // an integrated speed has no reading step
        assert_eq!(m.odometer_step(), 0.0);
        // a 2 s silence is not integrated: its distance is lost
        assert_eq!(
            m.handle(2_100_000, &w(36.0, 36.0)),
            Outcome::Mapped(Mapped {
                distance_frame: true,
                odometer_lost: true,
                ..Mapped::default()
            })
        );
        assert_eq!(m.stats().speed_gaps, 1);
    }

    #[test]
    fn unmapped_ids_short_frames_and_extended_ids() {
        let mut m = mapping(encoder());
        assert_eq!(m.handle(0, &frame(0x130, |_| {})), Outcome::Unmapped);
        assert_eq!(m.handle(0, &frame(0x7FF, |_| {})), Outcome::Unmapped);
        assert_eq!(
            m.handle(0, &frame(36 | EXTENDED_FLAG, |_| {})),
            Outcome::Unmapped
        );
        let short = RawFrame::new(180, &[0; 4]);
        assert_eq!(m.handle(0, &short), Outcome::Dlc);
        let mut ids = m.ids();
        ids.sort_unstable();
        assert_eq!(ids, vec![36, 180, 956]);
        // a 29-bit yaw-rate message in rad/s
        let mut c = cfg(encoder());
        c.yaw_rate = Some(YawRateConfig {
            message: MessageRef::Name("EXT_YAW".into()),
            signal: "YAW".into(),
            unit: RateUnit::RadPerS,
            positive: Positive::Left,
            sign_signal: None,
            max_abs_deg_s: 180.0,
        });
        let mut m = VehicleMapping::new(&c, &DbcFile::index(DBC, "t")).unwrap();
        let id = (2566844926u32 & 0x1FFF_FFFF) | EXTENDED_FLAG;
        let f = frame(id, |d| d[..2].copy_from_slice(&(-100i16).to_le_bytes()));
        let Outcome::Mapped(o) = m.handle(0, &f) else {
            panic!()
        };
        assert!((o.yaw_rate_deg_s.unwrap() + 0.1_f64.to_degrees()).abs() < 1e-12);
    }

    #[test]
    fn a_counter_narrower_than_its_bits_is_refused_with_its_line() {
        let mut c = cfg(encoder());
        if let DistanceConfig::Counter { bits, .. } = &mut c.distance {
            *bits = 12;
        }
        let e = VehicleMapping::new(&c, &DbcFile::index(DBC, "toyota.dbc")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "toyota.dbc:8: [vehicle_bus.distance] SPEED.ENCODER: bits = 12, but the signal has only 8 bits"
        );
    }
}
