//! `[vehicle_bus]`, `[beacon_bus]`: where the car's own frames are read and how they map to
//! the engine's inputs, and where the beacon receiver's contract frames come from. The
//! commented example of every key is `config/beacon-dr.toml`; a car's preset lives in
//! `config/vehicles/`.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use super::dbc::MessageRef;
use crate::config::{Problem, shown_number};

/// `[vehicle_bus]`: the car's own bus, read through the car's DBC.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct VehicleBusConfig {
    /// Interface the car's frames arrive on (SocketCAN name; the interface column of a
    /// candump log in replay).
    pub interface: String,
    /// The car's DBC file, relative to the configuration file (or absolute).
    pub dbc: PathBuf,
    /// The car's yaw-rate signal (its ESC's sensor); for a car without one,
    /// `wheel_yaw_rate` instead (exactly one of the two).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_rate: Option<YawRateConfig>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wheel_yaw_rate: Option<WheelYawRateConfig>,
    pub distance: DistanceConfig,
    /// The reverse gear, if the distance signals do not carry the direction.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reverse: Option<ReverseConfig>,
    /// A steering-angle signal, only for `beacon-dr vehicle check` (the yaw-rate sign).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steering: Option<SteeringConfig>,
    /// A speed signal, only for `beacon-dr vehicle check` (distance against speed) when
    /// the distance comes from counters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed: Option<SpeedSignalConfig>,
    /// How old the car's distance signal may be against the beacon receiver's time (s,
    /// 1 sigma): an ECU sends the value it had some tens of milliseconds before, and the
    /// frames of both buses are stamped on arrival. At speed the position read at a fix
    /// and at every output is off along the road by speed times this; the filter counts
    /// it. Default 0.05 (the RAV4 drive of the tests: its SPEED frames lead the reference
    /// track by 0.05 s, its wheel speeds by 0.036 s).
    #[serde(default = "default_signal_age")]
    pub signal_age_sigma_s: f64,
}

fn default_signal_age() -> f64 {
    0.05
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
pub enum RateUnit {
    #[serde(rename = "deg/s")]
    DegPerS,
    #[serde(rename = "rad/s")]
    RadPerS,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Positive {
    /// Positive = counter-clockwise seen from above (turning left).
    Left,
    /// Positive = clockwise (turning right).
    Right,
}

impl Positive {
    /// The factor that makes a value positive-left.
    pub fn to_left(self) -> f64 {
        match self {
            Positive::Left => 1.0,
            Positive::Right => -1.0,
        }
    }
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
pub enum SpeedUnit {
    /// (also written "kph", as Honda's DBCs do)
    #[serde(rename = "km/h", alias = "kph")]
    KmPerH,
    #[serde(rename = "m/s")]
    MPerS,
    #[serde(rename = "mph")]
    Mph,
}

impl SpeedUnit {
    /// The unit a DBC's unit string names, if it names one of these (case-insensitive,
    /// blanks ignored: "km/h", "kph", "kmh", "km/hr", "km^h", "m/s", "mps", "meters/sec",
    /// "mph", and VW's "Unit_KiloMeterPerHour", "Unit_MeterPerSecon", "Unit_MilePerHour").
    pub fn from_dbc(unit: &str) -> Option<Self> {
        // the spellings opendbc's files use ("km / h": Ford, "km^h": Hyundai CAN FD, VW's
        // words truncated to five letters: "Unit_MeterPerSeconSquar")
        let u: String = unit.chars().filter(|c| !c.is_whitespace()).collect();
        let u = u.to_ascii_lowercase();
        match u.strip_prefix("unit_").unwrap_or(&u) {
            "km/h" | "kph" | "kmh" | "km/hr" | "km^h" | "kilometerperhour" => {
                Some(SpeedUnit::KmPerH)
            }
            "m/s" | "mps" | "meters/sec" | "meterpersecon" | "meterpersecond" => {
                Some(SpeedUnit::MPerS)
            }
            "mph" | "mileperhour" => Some(SpeedUnit::Mph),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            SpeedUnit::KmPerH => "km/h",
            SpeedUnit::MPerS => "m/s",
            SpeedUnit::Mph => "mph",
        }
    }

    pub fn to_mps(self) -> f64 {
        match self {
            SpeedUnit::KmPerH => 1.0 / 3.6,
            SpeedUnit::MPerS => 1.0,
            SpeedUnit::Mph => 0.44704,
        }
    }
}

/// `[vehicle_bus.yaw_rate]`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct YawRateConfig {
    /// DBC message name (or numeric id).
    pub message: MessageRef,
    pub signal: String,
    /// Unit of the signal after the DBC's factor and offset.
    pub unit: RateUnit,
    /// Which way the signal is positive.
    pub positive: Positive,
    /// A direction signal in the same message, for a sign-magnitude encoding (VW's
    /// ESP_02: the magnitude ESP_Gierrate and the direction ESP_VZ_Gierrate): the value is
    /// negated while this signal's raw value is not 0. Absent: the value carries its sign.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sign_signal: Option<String>,
    /// Frames reading beyond this magnitude (deg/s) are rejected and counted (a car does
    /// not yaw faster; an "invalid" raw pattern usually does).
    #[serde(default = "default_max_yaw_rate")]
    pub max_abs_deg_s: f64,
}

fn default_max_yaw_rate() -> f64 {
    180.0
}

/// `[vehicle_bus.wheel_yaw_rate]`: a car without a yaw-rate signal turns at the difference
/// of the speeds of the two wheels of one axle over the axle's track, `(right - left) /
/// track_m`, positive left. Use the rear axle of a front-steered car: its wheels roll
/// along the car. The speeds are taken as magnitudes: while `[vehicle_bus.reverse]`
/// (required with this table) says reverse, the rate's sign is flipped; it is held within
/// the mean speed over [`super::mapping::MIN_TURN_RADIUS_M`]. The estimator learns
/// the track's error as the yaw-rate scale and unequal tyres (a rate proportional to the
/// speed; a standing car reads exactly zero) as the bias per m/s.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct WheelYawRateConfig {
    /// The message carrying both wheels' speeds (one frame, one instant).
    pub message: MessageRef,
    /// The left and the right wheel's speed signals.
    pub left: String,
    pub right: String,
    /// Unit of the speeds after the DBC's factor and offset.
    pub unit: SpeedUnit,
    /// Distance between the two wheels' centres across the car (m): the axle's track
    /// from the car's data sheet.
    pub track_m: f64,
    /// Prior 1 sigma of the rate unequal tyres read per m/s of speed (deg/s per m/s, =
    /// deg/m): tyres `d` apart in rolling radius read `d / track` rad per metre driven;
    /// 0.1 covers `d` of about 0.3 % on a 1.6 m track (wear, pressure, load).
    #[serde(default = "default_tyre_mismatch")]
    pub tyre_mismatch_sigma_deg_per_m: f64,
    /// Frames reading beyond this magnitude (deg/s) are rejected and counted.
    #[serde(default = "default_max_yaw_rate")]
    pub max_abs_deg_s: f64,
}

fn default_tyre_mismatch() -> f64 {
    0.1
}

/// `[vehicle_bus.distance]`: `kind = "counter"` or `kind = "speed"`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum DistanceConfig {
    /// Free-running pulse counters (wheel or transmission encoders).
    Counter {
        message: MessageRef,
        /// Several: the mean of their increments (e.g. the four wheels).
        signals: Vec<String>,
        /// Counter width: the raw value wraps at 2^bits (raw counts, before the DBC's factor).
        bits: u8,
        /// Nominal distance per raw count (m); the estimator refines the scale.
        metres_per_count: f64,
        /// The counter moves in steps of this many raw counts (`vehicle check` checks it);
        /// the estimator counts the distance as read to `step x metres_per_count`.
        #[serde(default = "one")]
        step: u64,
    },
    /// Speed signals, integrated over the time between frames.
    Speed {
        message: MessageRef,
        /// Several: their mean (e.g. the four wheel speeds).
        signals: Vec<String>,
        /// Unit after the DBC's factor and offset.
        unit: SpeedUnit,
    },
}

fn one() -> u64 {
    1
}

impl DistanceConfig {
    pub fn message(&self) -> &MessageRef {
        match self {
            DistanceConfig::Counter { message, .. } | DistanceConfig::Speed { message, .. } => {
                message
            }
        }
    }
    pub fn signals(&self) -> &[String] {
        match self {
            DistanceConfig::Counter { signals, .. } | DistanceConfig::Speed { signals, .. } => {
                signals
            }
        }
    }
}

/// `[vehicle_bus.reverse]`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReverseConfig {
    pub message: MessageRef,
    pub signal: String,
    /// Raw values meaning reverse (the DBC's value table, e.g. `VAL_ ... 16 "R"`).
    pub values: Vec<i64>,
}

/// `[vehicle_bus.steering]`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SteeringConfig {
    pub message: MessageRef,
    pub signal: String,
    /// Which way the angle is positive.
    pub positive: Positive,
    /// A direction signal in the same message (sign-magnitude, as VW's LWI_01
    /// LWI_VZ_Lenkradwinkel): see [`YawRateConfig::sign_signal`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sign_signal: Option<String>,
}

/// `[vehicle_bus.speed]`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SpeedSignalConfig {
    pub message: MessageRef,
    pub signals: Vec<String>,
    pub unit: SpeedUnit,
}

/// `[beacon_bus]`: where the beacon receiver's contract frames (BEACON_INFO,
/// BEACON_PASSAGE; and 0x120/0x121 when there is no `[vehicle_bus]`) come.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct BeaconBusConfig {
    /// Default: with a `[vehicle_bus]`, its interface (the receiver on the car's bus);
    /// without one, every interface (the gateway's one bus).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interface: Option<String>,
}

/// What a network interface name may be (for messages).
pub const INTERFACE_NAME: &str =
    "a network interface name: 1..15 characters, no '/', ':' or spaces";

/// A Linux network interface name: 1..=15 bytes, no '/', ':' or whitespace, not "." or "..".
pub fn check_interface_name(s: &str) -> Result<(), String> {
    let bad = s.is_empty()
        || s.len() > 15
        || s == "."
        || s == ".."
        || s.chars().any(|c| c == '/' || c == ':' || c.is_whitespace());
    if bad {
        Err(format!("not {INTERFACE_NAME}: {s:?}"))
    } else {
        Ok(())
    }
}

/// What `[vehicle_bus.distance]`'s integers allow.
/// At most this many distance (or speed) signals, averaged: four wheels, twice over.
pub const MAX_DISTANCE_SIGNALS: usize = 8;

const COUNTER_BITS: &str = "1 to 32";
const COUNTER_STEP: &str = "1 or more, below half the counter's range";

/// What an integer key of `[vehicle_bus]` allows (`[section] key`), for a value its type
/// cannot hold (`bits = 8.5`).
pub fn allowed_integer(key: &str) -> Option<String> {
    match key {
        "[vehicle_bus.distance] bits" => Some(COUNTER_BITS.into()),
        "[vehicle_bus.distance] step" => Some(COUNTER_STEP.into()),
        _ => None,
    }
}

impl VehicleBusConfig {
    /// Range and consistency checks, every problem found (the DBC itself is checked when
    /// the mapping is built).
    pub fn problems(&self) -> Vec<Problem> {
        let mut out = Vec::new();
        let mut bad = |key: &str, value: String, allowed: &str| {
            out.push(Problem {
                key: key.to_string(),
                value,
                allowed: allowed.to_string(),
            })
        };
        if check_interface_name(&self.interface).is_err() {
            bad(
                "[vehicle_bus] interface",
                format!("{:?}", self.interface),
                INTERFACE_NAME,
            );
        }
        if self.dbc.as_os_str().is_empty() {
            bad("[vehicle_bus] dbc", "\"\"".into(), "a DBC file's path");
        }
        match (&self.yaw_rate, &self.wheel_yaw_rate) {
            (Some(y), None) => {
                if y.signal.is_empty() {
                    bad(
                        "[vehicle_bus.yaw_rate] signal",
                        "\"\"".into(),
                        "a signal name",
                    );
                }
                if !(y.max_abs_deg_s.is_finite() && y.max_abs_deg_s > 0.0) {
                    bad(
                        "[vehicle_bus.yaw_rate] max_abs_deg_s",
                        shown_number(y.max_abs_deg_s),
                        "> 0",
                    );
                }
            }
            (None, Some(w)) => {
                if self.reverse.is_none() {
                    bad(
                        "[vehicle_bus.wheel_yaw_rate]",
                        "without [vehicle_bus.reverse]".into(),
                        "a [vehicle_bus.reverse] section: wheel speeds are magnitudes, and \
                         only the gear tells the turn's sign while reversing",
                    );
                }
                if w.left.is_empty() || w.right.is_empty() || w.left == w.right {
                    bad(
                        "[vehicle_bus.wheel_yaw_rate] left, right",
                        format!("{:?}, {:?}", w.left, w.right),
                        "two different signal names",
                    );
                }
                if !(w.track_m.is_finite() && (0.5..=3.0).contains(&w.track_m)) {
                    bad(
                        "[vehicle_bus.wheel_yaw_rate] track_m",
                        shown_number(w.track_m),
                        "a number >= 0.5 and <= 3 (m)",
                    );
                }
                let t = w.tyre_mismatch_sigma_deg_per_m;
                if !(t.is_finite() && (0.0..=5.0).contains(&t)) {
                    bad(
                        "[vehicle_bus.wheel_yaw_rate] tyre_mismatch_sigma_deg_per_m",
                        shown_number(t),
                        "a number >= 0 and <= 5",
                    );
                }
                if !(w.max_abs_deg_s.is_finite() && w.max_abs_deg_s > 0.0) {
                    bad(
                        "[vehicle_bus.wheel_yaw_rate] max_abs_deg_s",
                        shown_number(w.max_abs_deg_s),
                        "> 0",
                    );
                }
            }
            (y, _) => bad(
                "[vehicle_bus] yaw_rate, wheel_yaw_rate",
                if y.is_some() { "both" } else { "neither" }.into(),
                "exactly one: [vehicle_bus.yaw_rate] (the car's yaw-rate signal) or \
                 [vehicle_bus.wheel_yaw_rate] (from two wheels' speeds)",
            ),
        }
        if !(self.signal_age_sigma_s.is_finite() && (0.0..=1.0).contains(&self.signal_age_sigma_s))
        {
            bad(
                "[vehicle_bus] signal_age_sigma_s",
                shown_number(self.signal_age_sigma_s),
                "a number >= 0 and <= 1",
            );
        }
        let signals = self.distance.signals();
        if signals.is_empty()
            || signals.len() > MAX_DISTANCE_SIGNALS
            || signals.iter().any(String::is_empty)
        {
            bad(
                "[vehicle_bus.distance] signals",
                format!("{signals:?}"),
                "1 to 8 signal names",
            );
        }
        if let DistanceConfig::Counter {
            bits,
            metres_per_count,
            step,
            ..
        } = &self.distance
        {
            if !(1..=32).contains(bits) {
                bad(
                    "[vehicle_bus.distance] bits",
                    bits.to_string(),
                    COUNTER_BITS,
                );
            }
            if !(metres_per_count.is_finite()
                && *metres_per_count > 0.0
                && *metres_per_count < 100.0)
            {
                bad(
                    "[vehicle_bus.distance] metres_per_count",
                    shown_number(*metres_per_count),
                    "> 0 and < 100",
                );
            }
            let half = 1u64 << (bits.clamp(&1, &32) - 1).max(1);
            if *step == 0 || *step >= half {
                bad(
                    "[vehicle_bus.distance] step",
                    step.to_string(),
                    COUNTER_STEP,
                );
            }
        }
        if self.reverse.as_ref().is_some_and(|r| r.values.is_empty()) {
            bad(
                "[vehicle_bus.reverse] values",
                "[]".into(),
                "at least one raw value",
            );
        }
        if let Some(s) = &self.speed
            && (s.signals.is_empty() || s.signals.len() > MAX_DISTANCE_SIGNALS)
        {
            bad(
                "[vehicle_bus.speed] signals",
                format!("{:?}", s.signals),
                "1 to 8 signal names",
            );
        }
        out
    }
}
