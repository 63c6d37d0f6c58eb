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
    pub stop: StopConfig,
    pub integration: IntegrationConfig,
    pub beacons: BeaconConfig,
    pub accuracy: AccuracyConfig,
    pub output: OutputConfig,
    /// `[gateway]` and `[nmea]` belong to the live service, which parses them from the same
    /// file (`beacon_dr::gateway`); the core only lets them through.
    #[serde(skip_serializing)]
    pub gateway: serde::de::IgnoredAny,
    #[serde(skip_serializing)]
    pub nmea: serde::de::IgnoredAny,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleConfig {
    /// Distance per speed pulse, pre-calibrated (paper: 70 m / 178 pulses).
    pub distance_per_pulse_m: f64,
}
impl Default for VehicleConfig {
    fn default() -> Self {
        Self {
            distance_per_pulse_m: 70.0 / 178.0,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct GyroConfig {
    /// Nominal zero point, used until the first stop measures it.
    pub zero_point_mv: f64,
    /// Nominal sensitivity, used until a loop calibrates it.
    pub sensitivity_mv_per_dps: f64,
    /// Calibrate the sensitivity when a beacon is passed again (false: keep the nominal).
    pub calibrate_sensitivity: bool,
    /// Sensitivity corrections beyond this fraction of nominal are rejected.
    pub max_sensitivity_correction: f64,
    /// Minimum total turn (degrees, absolute) between two passages of one beacon for a
    /// sensitivity calibration (at least one full turn).
    pub min_calibration_turn_deg: f64,
    /// Bound on the predicted zero-point change while driving, per stop interval (mV).
    pub max_zero_point_prediction_mv: f64,
    /// Prior temperature coefficient of the zero point (mV/degC), used for the prediction
    /// while driving until the stops span enough temperature to fit it (the paper's Fig. 6
    /// gyro: about +0.9 mV/degC). 0 disables the prior.
    pub temperature_coefficient_mv_per_c: f64,
    /// Zero-point uncertainty (1 sigma, mV) of the nominal value, before any stop.
    pub nominal_zero_point_sigma_mv: f64,
    /// Sensitivity uncertainty (1 sigma, fraction) of the nominal value, before calibration.
    pub nominal_sensitivity_sigma: f64,
}
impl Default for GyroConfig {
    fn default() -> Self {
        Self {
            zero_point_mv: 2500.0,
            sensitivity_mv_per_dps: 25.0,
            calibrate_sensitivity: true,
            max_sensitivity_correction: 0.10,
            min_calibration_turn_deg: 330.0,
            max_zero_point_prediction_mv: 10.0,
            temperature_coefficient_mv_per_c: 0.9,
            nominal_zero_point_sigma_mv: 5.0,
            nominal_sensitivity_sigma: 0.03,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct StopConfig {
    /// The car is standing when no pulse has arrived for this long.
    pub no_pulse_time_s: f64,
    /// Gyro samples this long after the stop is detected are discarded (suspension settling).
    pub settling_time_s: f64,
    /// A stop shorter than this (after settling) gives no zero-point measurement.
    pub min_measure_time_s: f64,
    /// Measure the zero point at stops and re-integrate between them (false: keep the
    /// nominal zero point; the uncorrected baseline of `beacon-dr demo`).
    pub zero_point_correction: bool,
}
impl Default for StopConfig {
    fn default() -> Self {
        Self {
            no_pulse_time_s: 0.5,
            settling_time_s: 0.5,
            min_measure_time_s: 1.0,
            zero_point_correction: true,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct IntegrationConfig {
    /// A gap between two samples longer than this ends the integration step (counted warning).
    pub max_gap_s: f64,
    /// Minutes of samples kept for the retrospective re-integration between stops.
    pub buffer_minutes: f64,
}
impl Default for IntegrationConfig {
    fn default() -> Self {
        Self {
            max_gap_s: 1.0,
            buffer_minutes: 30.0,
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
    /// BEACON_INFO pages older than this at the passage are stale and not used.
    pub info_max_age_s: f64,
    /// Minimum beacon-to-beacon baseline for a heading alignment.
    pub min_heading_baseline_m: f64,
    /// A fix implying a jump larger than this multiple of the current ErrorRadius is rejected.
    pub gate_factor: f64,
    /// ... but a jump smaller than this is always accepted (m).
    pub gate_floor_m: f64,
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
            gate_factor: 3.0,
            gate_floor_m: 5.0,
            origin_latitude_deg: None,
            origin_longitude_deg: None,
            table: Vec::new(),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct AccuracyConfig {
    /// Beacon fix error, 1 sigma across the lane (paper: 99 % within +-0.76 m).
    pub fix_lateral_sigma_m: f64,
    /// Beacon fix error, 1 sigma along the road (paper: -0.29..+0.11 m).
    pub fix_longitudinal_sigma_m: f64,
    /// Relative distance-per-pulse uncertainty (1 sigma).
    pub distance_scale_sigma: f64,
    /// Zero-point random walk (mV/sqrt(s)) assumed between stops.
    pub zero_point_random_walk_mv_per_sqrt_s: f64,
    /// Uncertainty of the predicted zero-point drift rate while driving (1 sigma, mV/s):
    /// what the temperature and drift prediction cannot know until the next stop.
    pub zero_point_drift_sigma_mv_per_s: f64,
    /// Zero-point uncertainty (1 sigma, mV) after a stop measurement.
    pub stop_zero_point_sigma_mv: f64,
    /// Sensitivity uncertainty (1 sigma, fraction) after a loop calibration.
    pub calibrated_sensitivity_sigma: f64,
}
impl Default for AccuracyConfig {
    fn default() -> Self {
        Self {
            fix_lateral_sigma_m: 0.30,
            fix_longitudinal_sigma_m: 0.12,
            distance_scale_sigma: 0.001,
            zero_point_random_walk_mv_per_sqrt_s: 0.02,
            zero_point_drift_sigma_mv_per_s: 0.012,
            stop_zero_point_sigma_mv: 0.15,
            calibrated_sensitivity_sigma: 0.002,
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
    /// stop correction, no temperature prediction (beacon fixes still apply).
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
