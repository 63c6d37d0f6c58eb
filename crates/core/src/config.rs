//! Configuration, read from TOML. Every key has a default, so an empty file (or none)
//! is a working configuration; unknown keys are an error (`deny_unknown_fields`).
//! The commented example with every key is `config/beacon-dr.toml`.
//!
//! Every numeric key is checked after parsing ([`Config::validate`]): finite, and in its
//! range, which is one line of the table [`CHECKS`] (a key without a line there fails the
//! test `every_numeric_key_has_a_check`); rules between keys are [`CROSS_CHECKS`]; the beacon
//! table's entries are checked in [`Config::validate`]. Each problem names the file, the key
//! as `[section] key`, the value and what is allowed; all of them are reported at once.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read configuration {path}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    /// Not TOML, a key of the wrong type, an unknown key: the line and the key when known.
    #[error("invalid configuration {path}{}: {}{message}", line.map(|l| format!(":{l}")).unwrap_or_default(), key.as_ref().map(|k| format!("{k}: ")).unwrap_or_default())]
    Parse {
        path: String,
        line: Option<usize>,
        key: Option<String>,
        message: String,
    },
    /// Values out of their range (every one found), each with the line that sets it
    /// (none for a default that breaks a rule between keys).
    #[error("invalid configuration {path}{}", list(problems, lines))]
    Invalid {
        path: String,
        problems: Vec<Problem>,
        lines: Vec<Option<usize>>,
    },
}

fn list(problems: &[Problem], lines: &[Option<usize>]) -> String {
    let line = |i: usize| lines.get(i).copied().flatten();
    match problems {
        [one] => match line(0) {
            Some(l) => format!(":{l}: {one}"),
            None => format!(": {one}"),
        },
        many => {
            let mut s = String::from(":");
            for (i, p) in many.iter().enumerate() {
                match line(i) {
                    Some(l) => s.push_str(&format!("\n  line {l}: {p}")),
                    None => s.push_str(&format!("\n  {p}")),
                }
            }
            s
        }
    }
}

impl ConfigError {
    /// [`ConfigError::Invalid`] of `problems` found in `text` (read from `path`).
    pub fn invalid(text: &str, path: &str, problems: Vec<Problem>) -> Self {
        let lines = problems.iter().map(|p| line_of_key(text, &p.key)).collect();
        ConfigError::Invalid {
            path: path.to_string(),
            problems,
            lines,
        }
    }
}

/// The line of `text` that sets a problem's key (`[section] key`, `[section] a, b` for a
/// rule between keys: the first; `[[table]] entry N (id x) key`), if the file sets it.
pub(crate) fn line_of_key(text: &str, key: &str) -> Option<usize> {
    let (header, rest) = if let Some(r) = key.strip_prefix("[[") {
        let (name, rest) = r.split_once("]]")?;
        (format!("[[{name}]]"), rest.trim())
    } else {
        let r = key.strip_prefix('[')?;
        let (name, rest) = r.split_once(']')?;
        (format!("[{name}]"), rest.trim())
    };
    // `entry N (id x) key`: the N-th table of that name
    let (nth, name) = match rest.strip_prefix("entry ") {
        Some(r) => {
            let (n, after) = r.split_once(' ')?;
            let after = after.rsplit_once(") ").map_or(after, |(_, k)| k);
            (n.parse::<usize>().ok()?, after)
        }
        None => (1, rest),
    };
    let name = name.split(',').next()?.trim();
    let mut seen = 0;
    let mut inside = false;
    for (i, line) in text.lines().enumerate() {
        let t = line.split('#').next().unwrap_or("").trim();
        if t.starts_with('[') {
            inside = t == header && {
                seen += 1;
                seen == nth
            };
            continue;
        }
        if inside && t.split_once('=').map(|(k, _)| k.trim()) == Some(name) {
            return Some(i + 1);
        }
    }
    None
}

impl ConfigError {
    /// The problems of an [`ConfigError::Invalid`] (none for the other variants).
    pub fn problems(&self) -> &[Problem] {
        match self {
            ConfigError::Invalid { problems, .. } => problems,
            _ => &[],
        }
    }
}

/// One value the configuration must not have.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// `[section] key` (`[[beacons.table]] entry 2 latitude_deg` for a table entry).
    pub key: String,
    /// The value as written back (`NaN`, `inf`, `-3`).
    pub value: String,
    /// What is allowed instead.
    pub allowed: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {}: allowed {}", self.key, self.value, self.allowed)
    }
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub vehicle: VehicleConfig,
    pub gyro: GyroConfig,
    pub filter: FilterConfig,
    pub stop: StopConfig,
    pub integration: IntegrationConfig,
    pub beacons: BeaconConfig,
    pub output: OutputConfig,
    /// `[gateway]` and `[nmea]` belong to the live service, which parses them from the same
    /// file (`beacon_dr::gateway`); the core only lets them through.
    #[serde(skip_serializing)]
    pub gateway: serde::de::IgnoredAny,
    #[serde(skip_serializing)]
    pub nmea: serde::de::IgnoredAny,
    /// The car's own bus and its DBC mapping; without it the yaw rate and distance come
    /// from the contract's GYRO_YAW and VEHICLE_SPEED_PULSE.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vehicle_bus: Option<crate::vehicle::VehicleBusConfig>,
    pub beacon_bus: crate::vehicle::BeaconBusConfig,
}

/// The contract's speed sensor (0x120 VEHICLE_SPEED_PULSE).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleConfig {
    /// Nominal distance per speed pulse (m), pre-calibrated (paper: 70 m / 178 pulses); the
    /// estimator refines it (its odometer scale state).
    pub distance_per_pulse_m: f64,
}
impl Default for VehicleConfig {
    fn default() -> Self {
        Self {
            distance_per_pulse_m: 70.0 / 178.0,
        }
    }
}

/// The contract's yaw-rate gyro (0x121 GYRO_YAW): its voltage becomes a yaw rate
/// `(V - zero_point_mv) / sensitivity_mv_per_dps` deg/s, whose bias and scale the estimator
/// then learns; and what the estimator may assume about it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct GyroConfig {
    /// Nominal zero point (mV): the yaw rate is 0 deg/s at this voltage until the filter
    /// learns the bias.
    pub zero_point_mv: f64,
    /// Nominal sensitivity (mV per deg/s), until the filter learns the scale.
    pub sensitivity_mv_per_dps: f64,
    /// Learn the gyro scale (sensitivity) from the fixes (false: keep the nominal; the
    /// uncorrected baseline of `beacon-dr demo`).
    pub calibrate_sensitivity: bool,
    /// A learnt scale beyond +- this fraction of nominal is not believed: the estimate is
    /// held at the bound and the event counted.
    pub max_sensitivity_correction: f64,
    /// Prior mean of the zero point's temperature coefficient (mV/degC; the paper's Fig. 6
    /// gyro: about +0.9). Its uncertainty is `[filter] temperature_coefficient_sigma_dps_per_c`.
    pub temperature_coefficient_mv_per_c: f64,
}
impl Default for GyroConfig {
    fn default() -> Self {
        Self {
            zero_point_mv: 2500.0,
            sensitivity_mv_per_dps: 25.0,
            calibrate_sensitivity: true,
            max_sensitivity_correction: 0.10,
            temperature_coefficient_mv_per_c: 0.9,
        }
    }
}

/// The estimator's model of the yaw-rate sensor and the odometer, in physical units,
/// whichever sensors feed it (the contract's or a car's own through `[vehicle_bus]`):
/// initial uncertainties of the calibration states and the process noise that lets them
/// (and the pose) drift. Defaults describe a typical automotive yaw-rate sensor and a
/// wheel odometer; none is fitted to a particular drive. See `engine::noise`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct FilterConfig {
    /// White rate noise of the yaw-rate sensor (deg/sqrt(s), i.e. deg/s/sqrt(Hz)). A floor:
    /// where the stops show a louder sensor (its samples at standstill), the filter uses
    /// theirs from the next fix on (`engine::noise::StandstillNoise`; `replay` prints both).
    /// Without stop correction (`[stop] zero_point_correction = false`) nothing is measured.
    pub angle_random_walk_deg_per_sqrt_s: f64,
    /// Initial bias uncertainty of the nominal zero point (deg/s, 1 sigma): the filter is for
    /// any yaw-rate sensor. The contract gyro's tolerance is 6 mV (0.24 deg/s); a car's own
    /// yaw-rate signal carries whatever offset its sensor has at rest, tenths of a degree per
    /// second (the RAV4 of the tests reads 0.41 deg/s, under two steps of its 0.244 deg/s
    /// signal). 0.5 puts 1 deg/s at 2 sigma. A stop measures the bias in seconds; without
    /// stops only the fixes show it, and until they do this is the heading's drift rate.
    /// Set it from the sensor's data sheet where the signal may read more at rest (an ESC
    /// sensor's allows 3.75 deg/s over life and temperature): a prior this small is trusted
    /// over the fixes, and the RAV4's drive with its yaw rate moved by -1.95 deg/s covers
    /// 38-90 % of its outputs with 0.5 and 100 % with 1.25 (`tests/vehicle_rav4.rs` prints
    /// both). Not the default, because a wide prior costs drives without stops: there the
    /// first chord's length, shortened by a bend or by the odometer alike, cannot tell the
    /// two apart, and with 1.25 the simulated drive without stops whose pulses are 3 % short
    /// takes the bend and covers 59 % (`CONFIG=... off_prior`).
    pub bias_sigma_dps: f64,
    /// Bias random walk (deg/s per sqrt(s)). A floor: where the stops' bias observations, or
    /// the fixes' innovations once the bias is known, show a faster walk, the filter uses
    /// theirs (`engine::noise::BiasWalkMatch`).
    pub bias_random_walk_dps_per_sqrt_s: f64,
    /// Initial uncertainty of the bias drift rate (deg/s per s, 1 sigma).
    pub bias_drift_sigma_dps_per_s: f64,
    /// Random walk of the bias drift rate (deg/s per s per sqrt(s)): how fast the drift
    /// itself may change (warm-up, ageing).
    pub bias_drift_random_walk_dps_per_s_per_sqrt_s: f64,
    /// Uncertainty of the bias temperature coefficient around `[gyro]
    /// temperature_coefficient_mv_per_c` (deg/s per degC, 1 sigma); used only with a sensor
    /// that reports its temperature. The default, 0.02, is about half the paper's gyro's
    /// coefficient (0.9 mV/degC at 25 mV per deg/s = 0.036 deg/s per degC): the prior mean
    /// is one sensor's, and a gyro without that coefficient (or with twice it) must still be
    /// learnt rather than trusted (with 0.005 such a gyro warming up by 15 degC made the
    /// filter confidently wrong about its bias and the gate refuse real beacons).
    pub temperature_coefficient_sigma_dps_per_c: f64,
    /// Initial uncertainty of the yaw-rate scale (fraction, 1 sigma).
    pub scale_sigma: f64,
    /// Scale random walk (fraction per sqrt(s)).
    pub scale_random_walk_per_sqrt_s: f64,
    /// Initial uncertainty of the odometer scale (fraction, 1 sigma): tyre wear, pressure.
    pub odometer_scale_sigma: f64,
    /// Odometer scale random walk (fraction per sqrt(m)).
    pub odometer_scale_random_walk_per_sqrt_m: f64,
    /// White along-track odometer noise that accumulates: wheel slip, tyre deformation (m
    /// per sqrt(m)). The reading step of a counter does not accumulate and is modelled
    /// apart (the engine's noise model: `odometer_step`).
    pub odometer_noise_m_per_sqrt_m: f64,
    /// White cross-track noise: side slip, the heading's sampling between yaw frames
    /// (m per sqrt(m)).
    pub lateral_noise_m_per_sqrt_m: f64,
    /// DR_STATUS.ZeroPointValid once the bias is known within this (deg/s, 1 sigma), or
    /// as well as a stop can know it through a yaw-rate signal read in coarse steps (1.1 x
    /// step / sqrt(12): 0.077 deg/s for a 0.244 deg/s step).
    pub bias_valid_sigma_dps: f64,
    /// DR_STATUS.SensitivityValid (and Mode 3) once the scale is known within this
    /// (fraction, 1 sigma).
    pub scale_valid_sigma: f64,
}
impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            angle_random_walk_deg_per_sqrt_s: 0.005,
            bias_sigma_dps: 0.5,
            bias_random_walk_dps_per_sqrt_s: 0.001,
            bias_drift_sigma_dps_per_s: 0.0001,
            bias_drift_random_walk_dps_per_s_per_sqrt_s: 1e-5,
            temperature_coefficient_sigma_dps_per_c: 0.02,
            scale_sigma: 0.05,
            scale_random_walk_per_sqrt_s: 1e-5,
            odometer_scale_sigma: 0.03,
            odometer_scale_random_walk_per_sqrt_m: 1e-5,
            odometer_noise_m_per_sqrt_m: 0.005,
            lateral_noise_m_per_sqrt_m: 0.003,
            bias_valid_sigma_dps: 0.05,
            scale_valid_sigma: 0.005,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct StopConfig {
    /// The car is standing when the odometer's frames have shown no motion for this long (s).
    /// A silent odometer (no frames) is no stop: the radius takes the distance the car may
    /// have gone (`max_gap_s`).
    pub no_pulse_time_s: f64,
    /// Yaw-rate samples this long after the stop is detected are not used (s):
    /// suspension settling.
    pub settling_time_s: f64,
    /// A standstill shorter than this (after settling) gives no bias observation (s).
    pub min_measure_time_s: f64,
    /// A long standstill is observed in batches of at most this long (s): each batch's mean
    /// rate is one observation of the bias, so a bias that drifts while the car waits is
    /// followed.
    pub batch_time_s: f64,
    /// Observe the bias at stops (false: no stop correction at all; with
    /// `[gyro] calibrate_sensitivity = false` the uncorrected baseline of `beacon-dr demo`).
    pub zero_point_correction: bool,
}
impl Default for StopConfig {
    fn default() -> Self {
        Self {
            no_pulse_time_s: 0.5,
            settling_time_s: 0.5,
            min_measure_time_s: 1.0,
            batch_time_s: 10.0,
            zero_point_correction: true,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct IntegrationConfig {
    /// A gap between two samples longer than this ends the integration step (counted); an
    /// odometer silent for longer has lost track: the distance the car may have gone since
    /// is in the position's covariance.
    pub max_gap_s: f64,
    /// Minutes of inputs kept for the retrospective correction (bounded memory).
    pub buffer_minutes: f64,
    /// The smoother keeps the filter's state this often (s of input time) over the
    /// buffered stretch.
    pub smoother_interval_s: f64,
}
impl Default for IntegrationConfig {
    fn default() -> Self {
        Self {
            max_gap_s: 1.0,
            buffer_minutes: 10.0,
            smoother_interval_s: 1.0,
        }
    }
}

/// A surveyed roadside unit, for receivers that send no BEACON_INFO pages.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BeaconEntry {
    pub id: u16,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct BeaconConfig {
    /// BEACON_INFO pages older than this at the passage are stale and not used (s).
    pub info_max_age_s: f64,
    /// Shortest beacon-to-beacon baseline for the first heading alignment (m).
    pub min_heading_baseline_m: f64,
    /// A fix is rejected when its innovation is this improbable under the filter's own
    /// covariance (chi-square test of the normalised innovation squared, 2 degrees of
    /// freedom): probability of the acceptance region.
    pub gate_probability: f64,
    /// ... but a fix within this distance of the estimate is never rejected (m): protects
    /// against a covariance that has become too confident.
    pub gate_floor_m: f64,
    /// Fix error across the lane, 1 sigma (m; paper Fig. 19: 99 % within +-0.76 m).
    pub fix_lateral_sigma_m: f64,
    /// Fix error along the road, 1 sigma (m; paper: -0.29..+0.11 m, a uniform spread).
    pub fix_longitudinal_sigma_m: f64,
    /// Mean of the fix error along the road (m, positive ahead of the unit; paper: the
    /// middle of -0.29..+0.11 m).
    pub fix_longitudinal_offset_m: f64,
    /// Local origin (lat, lon); default: the first beacon fixed.
    pub origin_latitude_deg: Option<f64>,
    pub origin_longitude_deg: Option<f64>,
    /// Optional beacon table; BEACON_INFO pages take precedence when both exist.
    pub table: Vec<BeaconEntry>,
}
impl Default for BeaconConfig {
    fn default() -> Self {
        Self {
            info_max_age_s: 5.0,
            min_heading_baseline_m: 100.0,
            gate_probability: 0.999999,
            gate_floor_m: 5.0,
            fix_lateral_sigma_m: 0.30,
            fix_longitudinal_sigma_m: 0.12,
            fix_longitudinal_offset_m: -0.09,
            origin_latitude_deg: None,
            origin_longitude_deg: None,
            table: Vec::new(),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct OutputConfig {
    /// DR_POSITION, DR_STATUS, DR_LOCAL period.
    pub period_ms: u32,
    /// DR_CALIBRATION, DR_DIAG period.
    pub slow_period_ms: u32,
    /// Where the DR_* frames are sent; default: the beacon bus (see [`crate::bus`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interface: Option<String>,
}
impl Default for OutputConfig {
    fn default() -> Self {
        Self {
            period_ms: 100,
            slow_period_ms: 1000,
            interface: None,
        }
    }
}

impl Config {
    /// The paper's "uncorrected" dead reckoning: nominal zero point and sensitivity, no
    /// stop correction, no temperature prediction (beacon fixes still apply; the filter
    /// learns nothing about the gyro).
    pub fn uncorrected(&self) -> Config {
        let mut c = self.clone();
        c.stop.zero_point_correction = false;
        c.gyro.calibrate_sensitivity = false;
        c.gyro.temperature_coefficient_mv_per_c = 0.0;
        c
    }

    /// Parses and checks `text`; `path` names it in the errors.
    pub fn from_toml_str(text: &str, path: &str) -> Result<Self, ConfigError> {
        let cfg = Self::from_toml_str_unchecked(text, path)?;
        cfg.validate()
            .map_err(|problems| ConfigError::invalid(text, path, problems))?;
        Ok(cfg)
    }

    /// Parses `text` without [`Config::validate`] (for a caller that checks more sections
    /// and reports every problem at once).
    pub fn from_toml_str_unchecked(text: &str, path: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| {
            ConfigError::toml(text, path, &e, &|k| {
                whole_numbers_in(CHECKS, k).or_else(|| crate::vehicle::config::allowed_integer(k))
            })
        })
    }

    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = read_config_text(path)?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Load `path` if given, else the defaults.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        match path {
            Some(p) => Self::from_file(p),
            None => Ok(Self::default()),
        }
    }

    /// Every problem of the values: [`CHECKS`], [`CROSS_CHECKS`] and the beacon table.
    pub fn validate(&self) -> Result<(), Vec<Problem>> {
        let mut problems = problems(self, CHECKS, CROSS_CHECKS);
        for (i, b) in self.beacons.table.iter().enumerate() {
            let key = |k: &str| format!("[[beacons.table]] entry {} (id {}) {k}", i + 1, b.id);
            for (k, v, r) in [
                ("latitude_deg", b.latitude_deg, LATITUDE),
                ("longitude_deg", b.longitude_deg, LONGITUDE),
            ] {
                if !r.contains(v) {
                    problems.push(Problem {
                        key: key(k),
                        value: shown_number(v),
                        allowed: r.to_string(),
                    });
                }
            }
            if self.beacons.table[..i].iter().any(|o| o.id == b.id) {
                problems.push(Problem {
                    key: key("id"),
                    value: b.id.to_string(),
                    allowed: "once: another entry has this id".into(),
                });
            }
        }
        if let Some(v) = &self.vehicle_bus {
            problems.extend(v.problems());
        }
        for (key, iface) in [
            ("[beacon_bus] interface", &self.beacon_bus.interface),
            ("[output] interface", &self.output.interface),
        ] {
            if let Some(i) = iface
                && crate::vehicle::config::check_interface_name(i).is_err()
            {
                problems.push(Problem {
                    key: key.into(),
                    value: format!("{i:?}"),
                    allowed: crate::vehicle::config::INTERFACE_NAME.into(),
                });
            }
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(problems)
        }
    }
}

impl ConfigError {
    /// A toml error of `text` (read from `path`), with its line and `[section] key`; a
    /// number that does not fit an integer key is told with what the key allows
    /// (`allowed_of` `[section] key`, e.g. by [`whole_numbers_in`]), as a value out of its
    /// range is.
    pub fn toml(
        text: &str,
        path: &str,
        e: &toml::de::Error,
        allowed_of: &dyn Fn(&str) -> Option<String>,
    ) -> Self {
        let error = parse_error(text, path, e);
        let ConfigError::Parse {
            path,
            line,
            key: Some(key),
            message,
        } = &error
        else {
            return error;
        };
        // a key, not a table's header (where the key could not be told apart)
        if !key.contains("] ") {
            return error;
        }
        // the value as the line writes it (toml shows `100.0` as `100`)
        let written = line
            .and_then(|l| text.lines().nth(l.checked_sub(1)?))
            .and_then(|l| l.split('#').next()?.split_once('='))
            .map(|(_, v)| v.trim().to_string())
            .filter(|v| !v.is_empty());
        match not_an_integer(message, allowed_of(key)) {
            Some((shown, allowed)) => {
                let value = written.unwrap_or(shown);
                // a whole number written as a float is refused for its form
                let allowed = match value.parse::<f64>() {
                    Ok(v)
                        if v.fract() == 0.0
                            && v.abs() < 1e15
                            && value.contains(['.', 'e', 'E']) =>
                    {
                        format!("{allowed}, written as an integer")
                    }
                    _ => allowed,
                };
                ConfigError::Invalid {
                    path: path.clone(),
                    problems: vec![Problem {
                        key: key.clone(),
                        value,
                        allowed,
                    }],
                    lines: vec![*line],
                }
            }
            None => error,
        }
    }
}

/// The range of `key` (`[section] key`) among `checks`, in whole numbers.
pub fn whole_numbers_in<C>(checks: &[Check<C>], key: &str) -> Option<String> {
    let (section, name) = key.strip_prefix('[')?.split_once("] ")?;
    checks
        .iter()
        .find(|c| c.section == section && c.key == name)
        .map(|c| whole_numbers(c.range))
}

fn whole_numbers(r: Range) -> String {
    r.to_string().replacen("a number", "a whole number", 1)
}

/// serde's message for a number that an integer key cannot take (`invalid type: floating
/// point `100.5`, expected u32`, `invalid value: integer `-5`, expected u32`), as the value
/// and what is allowed: `allowed`, or the type's own bounds.
fn not_an_integer(message: &str, allowed: Option<String>) -> Option<(String, String)> {
    let (head, ty) = message.rsplit_once(", expected ")?;
    let (signed, bits) = match ty.split_at_checked(1)? {
        ("u", b) => (false, b.parse::<u32>().ok()?),
        ("i", b) => (true, b.parse::<u32>().ok()?),
        _ => return None,
    };
    if !(head.starts_with("invalid type: floating point `")
        || head.starts_with("invalid value: integer `"))
    {
        return None;
    }
    let value = head.split_once('`')?.1.split_once('`')?.0;
    let shown = value.parse::<f64>().map_or(value.to_string(), shown_number);
    let allowed = match allowed {
        Some(a) => a,
        // a 64-bit type's bounds say nothing a user needs
        None if bits >= 53 && signed => "a whole number".into(),
        None if bits >= 53 => "a whole number >= 0".into(),
        None => {
            let max = 2f64.powi(bits as i32 - i32::from(signed)) - 1.0;
            whole_numbers(Range::from(if signed { -max - 1.0 } else { 0.0 }).to(max))
        }
    };
    Some((shown, allowed))
}

/// A toml error with the file, line and `[section] key` it is about.
fn parse_error(text: &str, path: &str, e: &toml::de::Error) -> ConfigError {
    let located = e.span().filter(|s| s.start <= text.len()).map(|span| {
        let start = unknown_key_in(text, span.clone(), e.message())
            .or_else(|| key_with_value_in(text, span.clone(), e.message()))
            .unwrap_or(span.start);
        let before = &text[..start];
        let line_no = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        let line = text[line_start..].lines().next().unwrap_or("");
        let section = before[..line_start]
            .lines()
            .rev()
            .map(str::trim)
            .find(|l| l.starts_with('['))
            .and_then(|l| l.split('#').next())
            .map(|l| l.trim().to_string());
        let header = line.trim().split('#').next().map(str::trim).unwrap_or("");
        let key = line
            .split_once('=')
            .map(|(k, _)| k.trim())
            .filter(|k| !k.is_empty() && !k.starts_with('['))
            .map(|k| match &section {
                Some(s) => format!("{s} {k}"),
                None => k.to_string(),
            })
            // an error about a whole table (a key it lacks): the table's name, unless its
            // parent table is not written (`[vehicle_bus.yaw_rate]` alone: the key may be
            // the parent's, toml points at the first line that opens either)
            .or_else(|| {
                // an entry of an array of tables (`[[beacons.table]]`): which one
                let array = header.strip_prefix("[[")?.strip_suffix("]]")?;
                let nth = text[..line_start + line.len()]
                    .lines()
                    .filter(|l| l.split('#').next().map(str::trim) == Some(header))
                    .count();
                Some(format!("[[{array}]] entry {nth}"))
            })
            .or_else(|| {
                let name = header.strip_prefix('[')?.strip_suffix(']')?;
                let parent_written = match name.rsplit_once('.') {
                    None => true,
                    Some((parent, _)) => {
                        let parent = format!("[{parent}]");
                        text.lines()
                            .any(|l| l.split('#').next().map(str::trim) == Some(parent.as_str()))
                    }
                };
                parent_written.then(|| header.to_string())
            });
        (line_no, key)
    });
    ConfigError::Parse {
        path: path.to_string(),
        line: located.as_ref().map(|l| l.0),
        key: located.and_then(|l| l.1),
        message: e
            .message()
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect::<Vec<_>>()
            .join(", "),
    }
}

/// Where the unknown key of an "unknown field `x`" error is, when the error's span is
/// its whole table: a table read as a tagged enum (`[vehicle_bus.distance]`, whose `kind`
/// picks the variant) is buffered before it is checked, so toml can only point at the
/// table. The first line inside the span that sets `x` is the one to name.
fn unknown_key_in(text: &str, span: std::ops::Range<usize>, message: &str) -> Option<usize> {
    let key = message
        .strip_prefix("unknown field `")?
        .split_once('`')
        .map(|(k, _)| k)?;
    let inside = text.get(span.start..span.end.min(text.len()))?;
    let mut offset = span.start;
    for line in inside.split_inclusive('\n') {
        if line.split_once('=').map(|(k, _)| k.trim()) == Some(key) {
            return Some(offset + (line.len() - line.trim_start().len()));
        }
        offset += line.len();
    }
    None
}

/// Where the one key inside `span` sets the value an error `message` quotes (`unknown
/// variant `mph2``, `invalid type: string "8"`): toml points a table that serde reads as a
/// whole (`[vehicle_bus.distance]`, whose `kind` picks its keys) at its header, and the
/// key whose value is wrong is found by that value. None when no key or several set it.
fn key_with_value_in(text: &str, span: std::ops::Range<usize>, message: &str) -> Option<usize> {
    let quoted = |open: &str, close: char| -> Option<String> {
        let (_, rest) = message.split_once(open)?;
        rest.split_once(close).map(|(v, _)| v.to_string())
    };
    let value = quoted("unknown variant `", '`')
        .or_else(|| quoted("invalid type: string \"", '"'))
        .or_else(|| quoted("invalid value: string \"", '"'))
        .or_else(|| {
            // `invalid type: integer `8``, `invalid value: floating point `1.5``
            let (_, rest) = message.split_once("invalid ")?;
            let (_, v) = rest.split_once('`')?;
            v.split_once('`').map(|(v, _)| v.to_string())
        })?;
    let inside = text.get(span.start..span.end.min(text.len()))?;
    let mut offset = span.start;
    let mut found = None;
    for line in inside.split_inclusive('\n') {
        let set = line.split('#').next().and_then(|l| l.split_once('='));
        if let Some((k, v)) = set {
            let v = v.trim();
            let v = v
                .strip_prefix('"')
                .and_then(|v| v.strip_suffix('"'))
                .unwrap_or(v);
            // `1e300` is shown as its 301 digits
            let same = v == value
                || matches!((v.parse::<f64>(), value.parse::<f64>()), (Ok(a), Ok(b)) if a == b);
            if !k.trim().is_empty() && same {
                if found.is_some() {
                    return None;
                }
                found = Some(offset + (line.len() - line.trim_start().len()));
            }
        }
        offset += line.len();
    }
    found
}

/// A configuration is a few kilobytes; a file larger than this (a log given as `--config`,
/// `/dev/zero`) is refused, not read whole.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The text of the configuration file at `path`, at most [`MAX_CONFIG_BYTES`].
pub fn read_config_text(path: &Path) -> Result<String, ConfigError> {
    use std::io::Read;
    let err = |source| ConfigError::Read {
        path: path.display().to_string(),
        source,
    };
    let mut text = String::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_CONFIG_BYTES + 1).read_to_string(&mut text))
        .map_err(err)?;
    if text.len() as u64 > MAX_CONFIG_BYTES {
        return Err(err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("more than {MAX_CONFIG_BYTES} bytes: not a configuration"),
        )));
    }
    Ok(text)
}

/// The values a numeric key may take: a finite number between two bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub min: f64,
    /// `min` itself is allowed.
    pub min_inclusive: bool,
    pub max: f64,
    pub max_inclusive: bool,
}

impl Range {
    /// `min <= v <= max`.
    pub const fn from(min: f64) -> RangeFrom {
        RangeFrom(min, true)
    }
    /// `min < v <= max`.
    pub const fn above(min: f64) -> RangeFrom {
        RangeFrom(min, false)
    }
    pub fn contains(&self, v: f64) -> bool {
        v.is_finite()
            && if self.min_inclusive {
                v >= self.min
            } else {
                v > self.min
            }
            && if self.max_inclusive {
                v <= self.max
            } else {
                v < self.max
            }
    }
}

/// The lower half of a [`Range`]: `Range::above(0.0).to(10.0)`.
pub struct RangeFrom(f64, bool);

impl RangeFrom {
    /// ... `<= max`.
    pub const fn to(self, max: f64) -> Range {
        Range {
            min: self.0,
            min_inclusive: self.1,
            max,
            max_inclusive: true,
        }
    }
    /// ... `< max`.
    pub const fn below(self, max: f64) -> Range {
        Range {
            min: self.0,
            min_inclusive: self.1,
            max,
            max_inclusive: false,
        }
    }
}

impl fmt::Display for Range {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let lo = if self.min_inclusive { ">=" } else { ">" };
        let hi = if self.max_inclusive { "<=" } else { "<" };
        write!(f, "a number {lo} {} and {hi} {}", self.min, self.max)
    }
}

/// A configured number as an error message shows it: as written for everyday values, in
/// exponent form beyond 1e15 or below 1e-6 (`1e308` is not echoed as 309 digits).
pub fn shown_number(v: f64) -> String {
    let a = v.abs();
    if v.is_finite() && a != 0.0 && !(1e-6..1e15).contains(&a) {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

/// The range of one numeric key of a `C` (the configuration, or a section a service parses).
pub struct Check<C = Config> {
    pub section: &'static str,
    pub key: &'static str,
    /// The value, `None` when an optional key is not set.
    pub get: fn(&C) -> Option<f64>,
    pub range: Range,
}

/// Every problem of `c` by `checks` and `cross`.
pub fn problems<C>(c: &C, checks: &[Check<C>], cross: &[CrossCheck<C>]) -> Vec<Problem> {
    let mut out: Vec<Problem> = checks.iter().filter_map(|k| k.check(c)).collect();
    // a rule between keys is judged once each key is in its own range (one problem per
    // mistake: `min = inf` is out of range, not also above its max)
    // (`[section] a, b`: each is `[section] a` as its own check names it)
    let out_of_range: Vec<String> = out.iter().map(|p| p.key.clone()).collect();
    let in_range = |keys: &str| match keys.split_once("] ") {
        Some((section, names)) => names
            .split(", ")
            .all(|k| !out_of_range.contains(&format!("{section}] {k}"))),
        None => true,
    };
    for x in cross {
        if in_range(x.keys) && !(x.holds)(c) {
            out.push(Problem {
                key: x.keys.to_string(),
                value: (x.values)(c),
                allowed: x.rule.to_string(),
            });
        }
    }
    out
}

impl<C> Check<C> {
    /// `[section] key`.
    pub fn name(&self) -> String {
        format!("[{}] {}", self.section, self.key)
    }

    /// The problem of `cfg`'s value, if it has one.
    pub fn check(&self, cfg: &C) -> Option<Problem> {
        let v = (self.get)(cfg)?;
        (!self.range.contains(v)).then(|| Problem {
            key: self.name(),
            value: shown_number(v),
            allowed: self.range.to_string(),
        })
    }
}

/// A rule between keys.
pub struct CrossCheck<C = Config> {
    /// The keys, as the message shows them.
    pub keys: &'static str,
    /// What must hold, in words.
    pub rule: &'static str,
    pub holds: fn(&C) -> bool,
    /// The values, as the message shows them.
    pub values: fn(&C) -> String,
}

/// One line of a table of [`Check`]s:
/// - `config_check!(section.key, range)`: the key `key` of the field `section` of the checked
///   struct (`[section] key`); `config_check!(section.key?, range)` for an `Option` (checked
///   when set);
/// - `config_check!([section] key, range)`: the field `key` of the checked struct, which is
///   the section itself (how a service checks its own section).
///
/// The value is read `as f64` (integers too).
#[macro_export]
macro_rules! config_check {
    ($section:ident . $key:ident ?, $range:expr) => {
        $crate::config::Check {
            section: stringify!($section),
            key: stringify!($key),
            get: |c| c.$section.$key.map(|v| v as f64),
            range: $range,
        }
    };
    ($section:ident . $key:ident, $range:expr) => {
        $crate::config::Check {
            section: stringify!($section),
            key: stringify!($key),
            get: |c| Some(c.$section.$key as f64),
            range: $range,
        }
    };
    ([$section:ident] $key:ident, $range:expr) => {
        $crate::config::Check {
            section: stringify!($section),
            key: stringify!($key),
            get: |c| Some(c.$key as f64),
            range: $range,
        }
    };
}
use crate::config_check as check;

/// WGS84 latitude and longitude, degrees.
pub const LATITUDE: Range = Range::from(-90.0).to(90.0);
pub const LONGITUDE: Range = Range::from(-180.0).to(180.0);

use crate::frames::sig::{dr_calibration as cal, gyro_yaw as gyro};

/// Every numeric key and its range. The bounds are what the engine and the bus can carry
/// (the DBC's signal ranges where a key ends up in a frame), not what is typical.
pub const CHECKS: &[Check] = &[
    // the value is sent in DR_CALIBRATION.DistancePerPulse, to its resolution (a smaller
    // one reads as no distance there)
    check!(
        vehicle.distance_per_pulse_m,
        Range::from(cal::DISTANCE_PER_PULSE.factor).to(cal::DISTANCE_PER_PULSE.max)
    ),
    // a GYRO_YAW.RateVoltage, sent in DR_CALIBRATION.ZeroPoint
    check!(
        gyro.zero_point_mv,
        Range::above(0.0).to(gyro::RATE_VOLTAGE.max)
    ),
    // a gyro below 0.1 mV per deg/s cannot be read at RateVoltage's 0.1 mV resolution
    // (and a near-zero one turns every sample into an infinite rate)
    check!(
        gyro.sensitivity_mv_per_dps,
        Range::from(0.1).to(cal::SENSITIVITY.max)
    ),
    // a fraction of the nominal; 1 would allow a sensitivity of 0
    check!(gyro.max_sensitivity_correction, Range::above(0.0).to(0.5)),
    check!(
        gyro.temperature_coefficient_mv_per_c,
        Range::from(-100.0).to(100.0)
    ),
    // the noise model: rates in deg/s, a scale as a fraction. Zero is allowed where a
    // sensor can truly lack the effect (a perfect gyro has no random walk); the bounds are
    // far beyond any real sensor, so that a typo is caught, not a sensor.
    check!(
        filter.angle_random_walk_deg_per_sqrt_s,
        Range::above(0.0).to(10.0)
    ),
    check!(filter.bias_sigma_dps, Range::from(0.0).to(20.0)),
    check!(
        filter.bias_random_walk_dps_per_sqrt_s,
        Range::from(0.0).to(1.0)
    ),
    check!(filter.bias_drift_sigma_dps_per_s, Range::from(0.0).to(1.0)),
    check!(
        filter.bias_drift_random_walk_dps_per_s_per_sqrt_s,
        Range::from(0.0).to(0.1)
    ),
    check!(
        filter.temperature_coefficient_sigma_dps_per_c,
        Range::from(0.0).to(1.0)
    ),
    check!(filter.scale_sigma, Range::from(0.0).to(0.5)),
    check!(
        filter.scale_random_walk_per_sqrt_s,
        Range::from(0.0).to(0.01)
    ),
    check!(filter.odometer_scale_sigma, Range::from(0.0).to(0.5)),
    check!(
        filter.odometer_scale_random_walk_per_sqrt_m,
        Range::from(0.0).to(0.01)
    ),
    check!(
        filter.odometer_noise_m_per_sqrt_m,
        Range::from(0.0).to(10.0)
    ),
    check!(filter.lateral_noise_m_per_sqrt_m, Range::from(0.0).to(10.0)),
    check!(filter.bias_valid_sigma_dps, Range::above(0.0).to(20.0)),
    check!(filter.scale_valid_sigma, Range::above(0.0).to(0.5)),
    // pulse frames come every 20 ms: a shorter time would see a stop between two frames;
    // the standing samples wait this long to join a batch, and the engine holds 10 s of
    // them at the fastest rate it is sized for (400 per second)
    check!(stop.no_pulse_time_s, Range::from(0.05).to(10.0)),
    check!(stop.settling_time_s, Range::from(0.0).to(60.0)),
    check!(stop.min_measure_time_s, Range::from(0.0).to(3600.0)),
    // at least a few gyro samples per batch (10 ms each)
    check!(stop.batch_time_s, Range::from(0.1).to(3600.0)),
    // gyro frames come every 10 ms, pulse frames every 20 ms
    check!(integration.max_gap_s, Range::from(0.05).to(60.0)),
    // memory: up to 400 inputs per second are kept
    check!(integration.buffer_minutes, Range::above(0.0).to(120.0)),
    // a node per step at the finest (10 ms), one per minute at the coarsest
    check!(integration.smoother_interval_s, Range::from(0.01).to(60.0)),
    check!(beacons.info_max_age_s, Range::above(0.0).to(3600.0)),
    check!(
        beacons.min_heading_baseline_m,
        Range::from(1.0).to(100_000.0)
    ),
    // a probability of the chi-square acceptance region: below 0.5 half of the good fixes
    // would be rejected; 1 would accept everything
    check!(beacons.gate_probability, Range::from(0.5).to(0.999_999_999)),
    check!(beacons.gate_floor_m, Range::from(0.0).to(100_000.0)),
    check!(beacons.origin_latitude_deg?, LATITUDE),
    check!(beacons.origin_longitude_deg?, LONGITUDE),
    // fix noise: a zero sigma makes the innovation covariance singular
    check!(beacons.fix_lateral_sigma_m, Range::above(0.0).to(100.0)),
    check!(
        beacons.fix_longitudinal_sigma_m,
        Range::above(0.0).to(100.0)
    ),
    check!(
        beacons.fix_longitudinal_offset_m,
        Range::from(-100.0).to(100.0)
    ),
    // no faster than the gyro's 10 ms
    check!(output.period_ms, Range::from(10.0).to(60_000.0)),
    check!(output.slow_period_ms, Range::from(10.0).to(60_000.0)),
];

/// The most filter states the smoother may keep over its buffer (`[integration]`
/// `buffer_minutes x 60 / smoother_interval_s`): memory, and the work of each re-run.
const MAX_SMOOTHER_NODES: f64 = 10_000.0;

/// Rules between keys.
pub const CROSS_CHECKS: &[CrossCheck] = &[
    CrossCheck {
        keys: "[beacons] origin_latitude_deg, origin_longitude_deg",
        rule: "both set or neither",
        holds: |c| {
            c.beacons.origin_latitude_deg.is_some() == c.beacons.origin_longitude_deg.is_some()
        },
        values: |c| {
            let shown = |v: Option<f64>| v.map_or("not set".to_string(), |v| v.to_string());
            format!(
                "{}, {}",
                shown(c.beacons.origin_latitude_deg),
                shown(c.beacons.origin_longitude_deg)
            )
        },
    },
    CrossCheck {
        keys: "[stop] min_measure_time_s, batch_time_s",
        rule: "min_measure_time_s <= batch_time_s (a standstill is observed in batches of batch_time_s, and a batch shorter than min_measure_time_s is no observation: no stop would ever be)",
        holds: |c| c.stop.min_measure_time_s <= c.stop.batch_time_s,
        values: |c| format!("{}, {}", c.stop.min_measure_time_s, c.stop.batch_time_s),
    },
    CrossCheck {
        keys: "[integration] buffer_minutes, smoother_interval_s",
        rule: "buffer_minutes x 60 / smoother_interval_s <= 10000 (the smoother keeps the filter's state, about 1.8 kB, once per interval over the buffer, and a re-run a second copy: at most about 36 MB; the defaults keep 600)",
        holds: |c| {
            c.integration.buffer_minutes * 60.0 / c.integration.smoother_interval_s
                <= MAX_SMOOTHER_NODES
        },
        values: |c| {
            format!(
                "{}, {} ({:.0} states)",
                c.integration.buffer_minutes,
                c.integration.smoother_interval_s,
                c.integration.buffer_minutes * 60.0 / c.integration.smoother_interval_s
            )
        },
    },
    CrossCheck {
        keys: "[output] period_ms, slow_period_ms",
        rule: "period_ms <= slow_period_ms (DR_CALIBRATION and DR_DIAG are the slow outputs)",
        holds: |c| c.output.period_ms <= c.output.slow_period_ms,
        values: |c| format!("{}, {}", c.output.period_ms, c.output.slow_period_ms),
    },
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_commented_example_is_the_defaults() {
        let text = include_str!("../../../config/beacon-dr.toml");
        let cfg = Config::from_toml_str(text, "config/beacon-dr.toml").expect("example parses");
        assert_eq!(cfg, Config::default());
    }

    /// The example's commented-out `[vehicle_bus]` block, uncommented, is a valid mapping.
    #[test]
    fn the_commented_vehicle_bus_example_parses() {
        let text = include_str!("../../../config/beacon-dr.toml");
        let start = text
            .find("\n# [vehicle_bus]\n")
            .expect("the example documents [vehicle_bus]")
            + 1;
        let block: String = text[start..]
            .lines()
            .take_while(|l| l.starts_with('#'))
            .map(|l| l.strip_prefix("# ").unwrap_or(l.trim_start_matches('#')))
            .map(|l| format!("{l}\n"))
            .collect();
        let cfg = Config::from_toml_str(&block, "example [vehicle_bus]")
            .unwrap_or_else(|e| panic!("{e}\n{block}"));
        let v = cfg.vehicle_bus.expect("a vehicle bus");
        assert_eq!(v.interface, "can0");
        assert!(v.reverse.is_some() && v.steering.is_some() && v.speed.is_some());
        assert_eq!(cfg.beacon_bus.interface.as_deref(), Some("can1"));
        assert_eq!(cfg.output.interface.as_deref(), Some("can1"));
        // its commented [vehicle_bus.wheel_yaw_rate], uncommented in place of the yaw rate
        let mut wheels = String::new();
        let mut table = "";
        for l in block.lines() {
            if l.starts_with('[') {
                table = l.split_whitespace().next().unwrap_or("");
            }
            let l = match l.strip_prefix("# [vehicle_bus.wheel_yaw_rate]") {
                Some(_) => {
                    table = "[vehicle_bus.wheel_yaw_rate]";
                    "[vehicle_bus.wheel_yaw_rate]"
                }
                None if table == "[vehicle_bus.wheel_yaw_rate]" => {
                    l.strip_prefix("# ").unwrap_or(l)
                }
                None => l,
            };
            if table != "[vehicle_bus.yaw_rate]" {
                wheels.push_str(l);
                wheels.push('\n');
            }
        }
        let cfg = Config::from_toml_str(&wheels, "example [vehicle_bus.wheel_yaw_rate]")
            .unwrap_or_else(|e| panic!("{e}\n{wheels}"));
        let v = cfg.vehicle_bus.expect("a vehicle bus");
        let w = v.wheel_yaw_rate.as_ref().expect("the wheels' yaw rate");
        assert!(
            v.yaw_rate.is_none() && v.problems().is_empty(),
            "{:?}",
            v.problems()
        );
        assert_eq!((w.left.as_str(), w.track_m), ("WHEEL_SPEED_RL", 1.57));
        assert_eq!(w.tyre_mismatch_sigma_deg_per_m, 0.1);
    }

    #[test]
    fn vehicle_bus_keys_are_checked() {
        let base = r#"
[vehicle_bus]
interface = "can0"
dbc = "car.dbc"
[vehicle_bus.yaw_rate]
message = 36
signal = "YAW_RATE"
unit = "deg/s"
positive = "left"
[vehicle_bus.distance]
kind = "speed"
message = "0xAA"
signals = ["FL", "FR"]
unit = "km/h"
"#;
        let cfg = Config::from_toml_str(base, "x").unwrap();
        assert_eq!(
            cfg.vehicle_bus.unwrap().yaw_rate.unwrap().message,
            crate::vehicle::MessageRef::Id(36)
        );
        let bad = [
            ("unit = \"deg/s\"", "unit = \"degrees\""),
            ("kind = \"speed\"", "kind = \"counter\""),
            ("interface = \"can0\"", "interface = \"can/0\""),
            ("signals = [\"FL\", \"FR\"]", "signals = []"),
            ("positive = \"left\"", "positive = \"up\""),
            ("unit = \"km/h\"", "unit = \"km/h\"\nbits = 8"),
        ];
        for (from, to) in bad {
            let text = base.replacen(from, to, 1);
            assert!(Config::from_toml_str(&text, "x").is_err(), "accepted: {to}");
        }
        let counter = base
            .replace("kind = \"speed\"", "kind = \"counter\"")
            .replace("unit = \"km/h\"", "bits = 8\nmetres_per_count = 0.05");
        assert!(Config::from_toml_str(&counter, "x").is_ok());
        for (from, to) in [
            ("bits = 8", "bits = 0"),
            ("0.05", "-0.05"),
            ("bits = 8", "bits = 40"),
        ] {
            let text = counter.replacen(from, to, 1);
            assert!(Config::from_toml_str(&text, "x").is_err(), "accepted: {to}");
        }
    }

    #[test]
    fn an_empty_file_is_the_defaults_and_unknown_keys_are_errors() {
        assert_eq!(Config::from_toml_str("", "x").unwrap(), Config::default());
        assert!(Config::from_toml_str("[gyro]\nzero_pint_mv = 1.0\n", "x").is_err());
        assert!(Config::from_toml_str("[vehicle]\ndistance_per_pulse_m = -1.0\n", "x").is_err());
    }

    fn error(text: &str) -> String {
        Config::from_toml_str(text, "cfg.toml")
            .expect_err(text)
            .to_string()
    }

    #[test]
    fn a_value_out_of_range_names_the_file_the_key_the_value_and_the_range() {
        for (v, shown) in [
            ("nan", "NaN"),
            ("inf", "inf"),
            ("-3.0", "-3"),
            ("0.4", "0.4"),
            // extremes in exponent form, not hundreds of digits
            ("1e-9", "1e-9"),
            ("-2.5e300", "-2.5e300"),
        ] {
            assert_eq!(
                error(&format!("[beacons]\ngate_probability = {v}\n")),
                format!(
                    "invalid configuration cfg.toml:2: [beacons] gate_probability = {shown}: allowed a number >= 0.5 and <= 0.999999999"
                )
            );
        }
        let e = error("[beacons]\norigin_latitude_deg = 200.0\norigin_longitude_deg = 900.0\n");
        assert!(
            e.contains("[beacons] origin_latitude_deg = 200: allowed a number >= -90 and <= 90"),
            "{e}"
        );
        assert!(e.contains("[beacons] origin_longitude_deg = 900"), "{e}");
        let e = error(
            "[stop]\nsettling_time_s = nan\nmin_measure_time_s = inf\n[gyro]\nmax_sensitivity_correction = -1\ntemperature_coefficient_mv_per_c = 1e300\n[beacons]\nfix_lateral_sigma_m = nan\ninfo_max_age_s = nan\n",
        );
        for key in [
            "[stop] settling_time_s = NaN",
            "[stop] min_measure_time_s = inf",
            "[gyro] max_sensitivity_correction = -1",
            "[gyro] temperature_coefficient_mv_per_c = 1e300:",
            "[beacons] fix_lateral_sigma_m = NaN",
            "[beacons] info_max_age_s = NaN",
        ] {
            assert!(e.contains(key), "{key} in {e}");
        }
        assert_eq!(e.lines().count(), 7, "every problem on its own line: {e}");
    }

    #[test]
    fn negative_zero_is_zero_and_where_zero_is_not_allowed_it_is_refused() {
        let c = Config::from_toml_str("[stop]\nsettling_time_s = -0.0\n", "x").unwrap();
        assert_eq!(c.stop.settling_time_s, 0.0);
        assert!(
            error("[vehicle]\ndistance_per_pulse_m = -0.0\n")
                .contains("= -0: allowed a number >= 0.00001")
        );
    }

    #[test]
    fn cross_key_rules_and_table_entries_are_checked() {
        let e = error("[beacons]\norigin_latitude_deg = 34.7\n");
        assert!(e.starts_with("invalid configuration cfg.toml:2: "), "{e}");
        assert!(e.contains("[beacons] origin_latitude_deg, origin_longitude_deg = 34.7, not set: allowed both set or neither"), "{e}");
        // a minimum above the batch would take every stop's observation away
        let e = error("[stop]\nmin_measure_time_s = 20\nbatch_time_s = 10\n");
        assert!(
            e.contains("[stop] min_measure_time_s, batch_time_s = 20, 10: allowed min_measure_time_s <= batch_time_s"),
            "{e}"
        );
        // the smoother's states over the buffer: memory and the re-runs' work are bounded
        let e = error("[integration]\nbuffer_minutes = 120\nsmoother_interval_s = 0.01\n");
        assert!(
            e.contains("[integration] buffer_minutes, smoother_interval_s = 120, 0.01 (720000 states): allowed buffer_minutes x 60 / smoother_interval_s <= 10000"),
            "{e}"
        );
        Config::from_toml_str(
            "[integration]\nbuffer_minutes = 10\nsmoother_interval_s = 0.06\n",
            "x",
        )
        .expect("10,000 states are allowed");
        // a standing sample waits no_pulse_time_s for its batch: 10 s are held
        assert!(error("[stop]\nno_pulse_time_s = 30\n").contains("[stop] no_pulse_time_s = 30"));
        let e = error("[output]\nperiod_ms = 2000\nslow_period_ms = 1000\n");
        assert!(
            e.contains("[output] period_ms, slow_period_ms = 2000, 1000"),
            "{e}"
        );
        let e = error(
            "[[beacons.table]]\nid = 7\nlatitude_deg = 91.0\nlongitude_deg = nan\n[[beacons.table]]\nid = 7\nlatitude_deg = 1.0\nlongitude_deg = 2.0\n",
        );
        assert!(
            e.contains("[[beacons.table]] entry 1 (id 7) latitude_deg = 91"),
            "{e}"
        );
        assert!(
            e.contains("[[beacons.table]] entry 1 (id 7) longitude_deg = NaN"),
            "{e}"
        );
        assert!(
            e.contains("[[beacons.table]] entry 2 (id 7) id = 7: allowed once"),
            "{e}"
        );
        // each with the line that sets it
        assert!(
            e.contains("line 3: [[beacons.table]] entry 1 (id 7) latitude_deg"),
            "{e}"
        );
        assert!(
            e.contains("line 4: [[beacons.table]] entry 1 (id 7) longitude_deg"),
            "{e}"
        );
        assert!(
            e.contains("line 6: [[beacons.table]] entry 2 (id 7) id"),
            "{e}"
        );
    }

    #[test]
    fn wrong_types_and_unknown_keys_name_the_line_and_the_key() {
        let e = error("# c\n[beacons]\ngate_probability = \"3\"\n");
        assert!(e.starts_with("invalid configuration cfg.toml:3: [beacons] gate_probability: invalid type: string \"3\""), "{e}");
        let e = error("[gyro]\nzero_pint_mv = 1.0\n");
        assert!(e.starts_with("invalid configuration cfg.toml:2: [gyro] zero_pint_mv: unknown field `zero_pint_mv`"), "{e}");
        // a number an integer key cannot hold is told as a value out of its range is
        for (value, shown) in [("-5", "-5"), ("100.5", "100.5"), ("1e300", "1e300")] {
            let e = error(&format!("[output]\nperiod_ms = {value}\n"));
            assert_eq!(
                e,
                format!(
                    "invalid configuration cfg.toml:2: [output] period_ms = {shown}: allowed a whole number >= 10 and <= 60000"
                )
            );
        }
        // ... and a whole number written as a float, for its form (toml shows it as `100`)
        let e = error("[output]\nperiod_ms = 100.0  # ms\n");
        assert_eq!(
            e,
            "invalid configuration cfg.toml:2: [output] period_ms = 100.0: allowed a whole number >= 10 and <= 60000, written as an integer"
        );
        // a table read as a tagged enum (its `kind` picks the variant): toml points at the
        // table, the error names the key's own line
        let e = error(
            "[vehicle_bus]\ninterface = \"can0\"\ndbc = \"car.dbc\"\n[vehicle_bus.yaw_rate]\nmessage = \"K\"\nsignal = \"Y\"\nunit = \"deg/s\"\npositive = \"left\"\n[vehicle_bus.distance]\nkind = \"counter\"\nmessage = \"S\"\n  bogus = 1\n",
        );
        assert!(
            e.starts_with(
                "invalid configuration cfg.toml:12: [vehicle_bus.distance] bogus: unknown field `bogus`"
            ),
            "{e}"
        );
        // ... and a value of the wrong kind or type there names its key by that value
        let table = "[vehicle_bus]\ninterface = \"can0\"\ndbc = \"car.dbc\"\n[vehicle_bus.yaw_rate]\nmessage = \"K\"\nsignal = \"Y\"\nunit = \"deg/s\"\npositive = \"left\"\n[vehicle_bus.distance]\nkind = \"speed\"\nmessage = \"S\"\nsignals = [\"V\"]\n";
        let e = error(&format!("{table}unit = \"mph2\"   # typo\n"));
        assert!(
            e.starts_with(
                "invalid configuration cfg.toml:13: [vehicle_bus.distance] unit: unknown variant `mph2`"
            ),
            "{e}"
        );
        let counter = table.replace("kind = \"speed\"", "kind = \"counter\"");
        let e = error(&format!("{counter}metres_per_count = 0.05\nbits = \"8\"\n"));
        assert!(
            e.starts_with("invalid configuration cfg.toml:14: [vehicle_bus.distance] bits: invalid type: string \"8\""),
            "{e}"
        );
        // ... a number there, by its value even where toml shows it in another form
        let e = error(&format!(
            "{counter}metres_per_count = 0.05\nbits = 8\nstep = 1e300\n"
        ));
        assert_eq!(
            e,
            "invalid configuration cfg.toml:15: [vehicle_bus.distance] step = 1e300: allowed 1 or more, below half the counter's range"
        );
        let e = error(&format!("{counter}metres_per_count = 0.05\nbits = 8.5\n"));
        assert_eq!(
            e,
            "invalid configuration cfg.toml:14: [vehicle_bus.distance] bits = 8.5: allowed 1 to 32"
        );
        // an integer key without a range check: its type's bounds
        let e =
            error("[[beacons.table]]\nid = 70000\nlatitude_deg = 35.0\nlongitude_deg = 139.0\n");
        assert_eq!(
            e,
            "invalid configuration cfg.toml:2: [[beacons.table]] id = 70000: allowed a whole number >= 0 and <= 65535"
        );
        let e = error("[output\n");
        assert!(e.starts_with("invalid configuration cfg.toml:1: "), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
        // a key a table lacks: the table's line and name
        let e = error("[beacons]\ngate_floor_m = 5.0\n[vehicle_bus]\ninterface = \"can0\"\n");
        assert!(
            e.starts_with("invalid configuration cfg.toml:3: [vehicle_bus]: missing field `dbc`"),
            "{e}"
        );
        // an entry of a table array that lacks a key: which entry
        let e = error(
            "[[beacons.table]]\nid = 1\nlatitude_deg = 35.0\nlongitude_deg = 139.0\n\n[[beacons.table]]\nid = 2\nlatitude_deg = 35.0\n",
        );
        assert!(
            e.starts_with(
                "invalid configuration cfg.toml:6: [[beacons.table]] entry 2: missing field `longitude_deg`"
            ),
            "{e}"
        );
        // a message named by neither a name nor a whole number: what is expected
        let e = error(
            "[vehicle_bus]\ninterface = \"can0\"\ndbc = \"x.dbc\"\n[vehicle_bus.yaw_rate]\nmessage = 36.5\nsignal = \"Y\"\n",
        );
        assert!(
            e.starts_with("invalid configuration cfg.toml:5: [vehicle_bus.yaw_rate] message: ")
                && e.contains("DBC name (\"KINEMATICS\") or its id as a whole number"),
            "{e}"
        );
        // a child table without its parent: the line, not a table that may be the wrong one
        let e = error("[vehicle_bus.yaw_rate]\nmessage = \"K\"\n");
        assert!(
            e.starts_with("invalid configuration cfg.toml:1: missing field"),
            "{e}"
        );
    }

    #[test]
    fn every_check_reads_a_key_that_exists() {
        let text = toml::to_string(&Config::default()).unwrap();
        let doc: toml::Table = text.parse().unwrap();
        for c in CHECKS {
            let section = doc[c.section].as_table().expect(c.section);
            let optional = (c.get)(&Config::default()).is_none();
            assert!(optional || section.contains_key(c.key), "{}", c.name());
        }
    }
}
