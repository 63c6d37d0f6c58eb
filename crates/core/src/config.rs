//! Configuration, read from TOML. Every key has a default, so an empty file (or none)
//! is a working configuration; unknown keys are an error (`deny_unknown_fields`).
//! The commented example with every key is `config/beacon-dr.toml`.

use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read configuration {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("invalid configuration {path}: {source}")]
    Parse {
        path: String,
        source: Box<toml::de::Error>,
    },
    #[error("invalid configuration: {0}")]
    Invalid(String),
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
    /// White rate noise of the yaw-rate sensor (deg/sqrt(s), i.e. deg/s/sqrt(Hz)).
    pub angle_random_walk_deg_per_sqrt_s: f64,
    /// Initial bias uncertainty of the nominal zero point (deg/s, 1 sigma).
    pub bias_sigma_dps: f64,
    /// Bias random walk (deg/s per sqrt(s)).
    pub bias_random_walk_dps_per_sqrt_s: f64,
    /// Initial uncertainty of the bias drift rate (deg/s per s, 1 sigma).
    pub bias_drift_sigma_dps_per_s: f64,
    /// Random walk of the bias drift rate (deg/s per s per sqrt(s)): how fast the drift
    /// itself may change (warm-up, ageing).
    pub bias_drift_random_walk_dps_per_s_per_sqrt_s: f64,
    /// Uncertainty of the bias temperature coefficient around `[gyro]
    /// temperature_coefficient_mv_per_c` (deg/s per degC, 1 sigma); used only with a sensor
    /// that reports its temperature.
    pub temperature_coefficient_sigma_dps_per_c: f64,
    /// Initial uncertainty of the yaw-rate scale (fraction, 1 sigma).
    pub scale_sigma: f64,
    /// Scale random walk (fraction per sqrt(s)).
    pub scale_random_walk_per_sqrt_s: f64,
    /// Initial uncertainty of the odometer scale (fraction, 1 sigma): tyre wear, pressure.
    pub odometer_scale_sigma: f64,
    /// Odometer scale random walk (fraction per sqrt(m)).
    pub odometer_scale_random_walk_per_sqrt_m: f64,
    /// White along-track odometer noise: quantisation, wheel slip (m per sqrt(m)).
    pub odometer_noise_m_per_sqrt_m: f64,
    /// White cross-track noise: side slip, the heading's sampling between yaw frames
    /// (m per sqrt(m)).
    pub lateral_noise_m_per_sqrt_m: f64,
    /// DR_STATUS.ZeroPointValid once the bias is known within this (deg/s, 1 sigma).
    pub bias_valid_sigma_dps: f64,
    /// DR_STATUS.SensitivityValid (and Mode 3) once the scale is known within this
    /// (fraction, 1 sigma).
    pub scale_valid_sigma: f64,
}
impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            angle_random_walk_deg_per_sqrt_s: 0.02,
            bias_sigma_dps: 0.2,
            bias_random_walk_dps_per_sqrt_s: 0.001,
            bias_drift_sigma_dps_per_s: 0.0005,
            bias_drift_random_walk_dps_per_s_per_sqrt_s: 2e-5,
            temperature_coefficient_sigma_dps_per_c: 0.01,
            scale_sigma: 0.05,
            scale_random_walk_per_sqrt_s: 1e-5,
            odometer_scale_sigma: 0.03,
            odometer_scale_random_walk_per_sqrt_m: 1e-5,
            odometer_noise_m_per_sqrt_m: 0.02,
            lateral_noise_m_per_sqrt_m: 0.01,
            bias_valid_sigma_dps: 0.02,
            scale_valid_sigma: 0.005,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct StopConfig {
    /// The car is standing when the odometer has not moved for this long (s).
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
    /// A gap between two samples longer than this ends the integration step (counted).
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
            buffer_minutes: 30.0,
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
            gate_probability: 0.9999,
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
}
impl Default for OutputConfig {
    fn default() -> Self {
        Self {
            period_ms: 100,
            slow_period_ms: 1000,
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

    pub fn from_toml_str(text: &str, path: &str) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_string(),
            source: Box::new(e),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.display().to_string(),
            source: e,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Load `path` if given, else the defaults.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        match path {
            Some(p) => Self::from_file(p),
            None => Ok(Self::default()),
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let pos = |v: f64, name: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ConfigError::Invalid(format!(
                    "{name} must be a positive number, got {v}"
                )))
            }
        };
        pos(
            self.vehicle.distance_per_pulse_m,
            "vehicle.distance_per_pulse_m",
        )?;
        pos(
            self.gyro.sensitivity_mv_per_dps,
            "gyro.sensitivity_mv_per_dps",
        )?;
        pos(self.gyro.zero_point_mv, "gyro.zero_point_mv")?;
        pos(self.stop.no_pulse_time_s, "stop.no_pulse_time_s")?;
        pos(self.integration.max_gap_s, "integration.max_gap_s")?;
        pos(
            self.integration.buffer_minutes,
            "integration.buffer_minutes",
        )?;
        if self.output.period_ms == 0 || self.output.slow_period_ms == 0 {
            return Err(ConfigError::Invalid("output periods must be > 0".into()));
        }
        if self.beacons.origin_latitude_deg.is_some() != self.beacons.origin_longitude_deg.is_some()
        {
            return Err(ConfigError::Invalid(
                "beacons.origin_latitude_deg and origin_longitude_deg go together".into(),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_commented_example_is_the_defaults() {
        let text = include_str!("../../../config/beacon-dr.toml");
        let cfg = Config::from_toml_str(text, "config/beacon-dr.toml").expect("example parses");
        assert_eq!(cfg, Config::default());
    }

    #[test]
    fn an_empty_file_is_the_defaults_and_unknown_keys_are_errors() {
        assert_eq!(Config::from_toml_str("", "x").unwrap(), Config::default());
        assert!(Config::from_toml_str("[gyro]\nzero_pint_mv = 1.0\n", "x").is_err());
        assert!(Config::from_toml_str("[vehicle]\ndistance_per_pulse_m = -1.0\n", "x").is_err());
    }
}
