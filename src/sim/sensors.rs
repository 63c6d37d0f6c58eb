//! Sensor models: speed pulses, the yaw-rate gyro with its temperature, the IR beacon
//! receiver, the bus timing, and the driver's lane wander.
//!
//! Every parameter is a field with the default from issue 3 and the paper; scenarios
//! override what they need. The models are deliberately at least as hard as the paper's
//! hardware (Fujitsu FAR-S1BG piezo gyro, sec. 3.3), so an engine that meets the paper's
//! numbers here is not flattered by the simulator.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

/// All sensor settings of one simulated vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct SensorConfig {
    pub speed: SpeedPulseConfig,
    pub gyro: GyroConfig,
    pub temperature: TemperatureConfig,
    pub beacon: BeaconReceiverConfig,
    pub bus: BusConfig,
    pub wander: LaneWanderConfig,
}

/// 0x120 VEHICLE_SPEED_PULSE.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpeedPulseConfig {
    /// Nominal pulses per 70 m (paper table 2: 178).
    pub pulses_per_70m: f64,
    /// True distance per pulse = nominal x (1 + scale_error): tyre wear, pressure.
    pub scale_error: f64,
    pub period_ms: u32,
    /// Counter value at power-up; `None` draws it from the seed.
    pub initial_count: Option<u16>,
}

impl Default for SpeedPulseConfig {
    fn default() -> Self {
        Self {
            pulses_per_70m: 178.0,
            scale_error: 0.0005,
            period_ms: 20,
            initial_count: None,
        }
    }
}

impl SpeedPulseConfig {
    /// The true distance per pulse (m).
    pub fn true_distance_per_pulse_m(&self) -> f64 {
        70.0 / self.pulses_per_70m * (1.0 + self.scale_error)
    }
}

/// 0x121 GYRO_YAW: voltage = zero_point(t, T) + sensitivity x yaw rate (deg/s, left +).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GyroConfig {
    pub period_ms: u32,
    /// Nominal zero point (mV).
    pub nominal_zero_mv: f64,
    /// The unit's own zero point is nominal + this + U(-max, +max) (mV).
    pub zero_offset_mv: f64,
    pub zero_offset_max_mv: f64,
    /// Zero point temperature coefficient (mV/degC), relative to the power-up temperature.
    pub temp_coeff_mv_per_c: f64,
    /// Slow ageing-like drift: a raised cosine of this amplitude (mV, sign from the seed)...
    pub drift_mv: f64,
    /// ...rising from 0 to its amplitude over this time (s), and back over the next.
    pub drift_rise_s: f64,
    /// Random walk of the zero point (mV per sqrt(s)).
    pub random_walk_mv_per_sqrt_s: f64,
    /// White noise per sample (mV rms).
    pub white_noise_mv: f64,
    /// Output quantisation (mV).
    pub quantum_mv: f64,
    /// True sensitivity (mV per deg/s); the engine's nominal is 25.0.
    pub sensitivity_mv_per_dps: f64,
    /// Output saturation (supply rails, mV).
    pub min_mv: f64,
    pub max_mv: f64,
}

impl Default for GyroConfig {
    fn default() -> Self {
        Self {
            period_ms: 10,
            nominal_zero_mv: 2500.0,
            zero_offset_mv: 0.0,
            zero_offset_max_mv: 4.0,
            temp_coeff_mv_per_c: 0.9,
            drift_mv: 6.0,
            drift_rise_s: 1200.0,
            random_walk_mv_per_sqrt_s: 0.02,
            white_noise_mv: 0.8,
            quantum_mv: 0.1,
            sensitivity_mv_per_dps: 24.434,
            min_mv: 0.0,
            max_mv: 5000.0,
        }
    }
}

/// Gyro case temperature: exponential warm-up after power-up.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TemperatureConfig {
    pub ambient_c: f64,
    /// Total rise of the warm-up (degC).
    pub warmup_c: f64,
    /// Time constant of the warm-up (s); 300 s puts 95 % of it within 15 min.
    pub time_constant_s: f64,
    /// Noise of the reported temperature (degC rms); the zero point follows the true one.
    pub noise_c: f64,
}

impl Default for TemperatureConfig {
    fn default() -> Self {
        Self {
            ambient_c: 20.0,
            warmup_c: 15.0,
            time_constant_s: 300.0,
            noise_c: 0.05,
        }
    }
}

impl TemperatureConfig {
    /// True case temperature at `t_s` after power-up.
    pub fn true_c(&self, t_s: f64) -> f64 {
        self.ambient_c + self.warmup_c * (1.0 - (-t_s / self.time_constant_s).exp())
    }
}

/// The IR beacon receiver (paper sec. 3.2 and 4.4, Fig. 20).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BeaconReceiverConfig {
    /// The communication area starts this far before the roadside unit (m).
    pub area_before_m: f64,
    /// BEACON_INFO page period (lat and lon pages alternate).
    pub info_period_ms: u32,
    /// Longitudinal fix error: the cut-off is seen when the car is at beacon + U(min, max).
    pub longitudinal_min_m: f64,
    pub longitudinal_max_m: f64,
    /// DetectionDelay is U(0, max) (s), quantised to the signal's 0.1 ms.
    pub max_detection_delay_s: f64,
}

impl Default for BeaconReceiverConfig {
    fn default() -> Self {
        Self {
            area_before_m: 30.0,
            info_period_ms: 50,
            longitudinal_min_m: -0.29,
            longitudinal_max_m: 0.11,
            max_detection_delay_s: 0.020,
        }
    }
}

/// Bus timing.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BusConfig {
    /// Each frame is stamped U(0, max) after its nominal instant (arbitration, queueing).
    pub jitter_max_us: u32,
    /// The base of the log clock (microseconds since the Unix epoch): a drive starts at
    /// this plus an offset of its scenario and seed ([`crate::sim::start_instant_us`]).
    pub t0_us: i64,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            jitter_max_us: 200,
            t0_us: 1_700_000_000_000_000,
        }
    }
}

/// The driver does not follow the lane centre exactly: the lateral offset is a sum of
/// sinusoids in distance. With the default amplitudes the offset's standard deviation is
/// 0.29 m and 99 % of the time it is within +-0.76 m (paper Fig. 19).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LaneWanderConfig {
    pub amplitudes_m: Vec<f64>,
    pub min_wavelength_m: f64,
    pub max_wavelength_m: f64,
}

impl Default for LaneWanderConfig {
    fn default() -> Self {
        Self {
            amplitudes_m: vec![0.22, 0.20, 0.18, 0.16, 0.14],
            min_wavelength_m: 80.0,
            max_wavelength_m: 400.0,
        }
    }
}

/// A seeded lane wander: offset d(s) to the left of the car, and its slope d'(s).
#[derive(Debug, Clone, PartialEq)]
pub struct LaneWander {
    /// (amplitude m, wavenumber rad/m, phase rad)
    comps: Vec<(f64, f64, f64)>,
}

impl LaneWander {
    pub fn new(cfg: &LaneWanderConfig, rng: &mut ChaCha8Rng) -> Self {
        let comps = cfg
            .amplitudes_m
            .iter()
            .map(|&a| {
                let lambda = rng.random_range(cfg.min_wavelength_m..=cfg.max_wavelength_m);
                let phase = rng.random_range(0.0..std::f64::consts::TAU);
                (a, std::f64::consts::TAU / lambda, phase)
            })
            .collect();
        Self { comps }
    }

    /// (offset to the left of the car in m, d offset / d s).
    #[inline]
    pub fn at(&self, s: f64) -> (f64, f64) {
        let mut d = 0.0;
        let mut dd = 0.0;
        for &(a, k, ph) in &self.comps {
            let (sn, cs) = (k * s + ph).sin_cos();
            d += a * sn;
            dd += a * k * cs;
        }
        (d, dd)
    }
}

/// [`LaneWander`] tabulated on a 0.5 m grid of route coordinate and evaluated by cubic
/// Hermite interpolation of the offset and its slope: the 1 kHz truth loop then needs no
/// trigonometry for the wander. With wavelengths >= 80 m the interpolation error is below
/// a micrometre, and the slope is the interpolant's own derivative, so the heading stays
/// exactly consistent with the position.
#[derive(Debug, Clone, PartialEq)]
pub struct WanderTable {
    h: f64,
    d: Vec<f64>,
    dd: Vec<f64>,
}

impl WanderTable {
    pub fn new(w: &LaneWander, length_m: f64) -> Self {
        let h = 0.5;
        let n = (length_m.max(0.0) / h).ceil() as usize + 2;
        let (d, dd) = (0..n).map(|i| w.at(i as f64 * h)).unzip();
        Self { h, d, dd }
    }

    /// (offset, slope) at `s` (clamped to the table).
    #[inline]
    pub fn at(&self, s: f64) -> (f64, f64) {
        let x = (s / self.h).max(0.0);
        let i = (x.floor() as usize).min(self.d.len() - 2);
        let t = (x - i as f64).min(1.0);
        let (p0, p1) = (self.d[i], self.d[i + 1]);
        let (m0, m1) = (self.dd[i] * self.h, self.dd[i + 1] * self.h);
        let (t2, t3) = (t * t, t * t * t);
        let d = (2.0 * t3 - 3.0 * t2 + 1.0) * p0
            + (t3 - 2.0 * t2 + t) * m0
            + (-2.0 * t3 + 3.0 * t2) * p1
            + (t3 - t2) * m1;
        let dt = (6.0 * t2 - 6.0 * t) * p0
            + (3.0 * t2 - 4.0 * t + 1.0) * m0
            + (-6.0 * t2 + 6.0 * t) * p1
            + (3.0 * t2 - 2.0 * t) * m1;
        (d, dt / self.h)
    }
}

/// The gyro's zero point and output, with its random state.
#[derive(Debug, Clone)]
pub struct GyroModel {
    cfg: GyroConfig,
    ambient_c: f64,
    offset_mv: f64,
    drift_sign: f64,
    walk_mv: f64,
}

impl GyroModel {
    pub fn new(cfg: &GyroConfig, ambient_c: f64, rng: &mut ChaCha8Rng) -> Self {
        let m = cfg.zero_offset_max_mv;
        let offset_mv = cfg.zero_offset_mv
            + if m > 0.0 {
                rng.random_range(-m..=m)
            } else {
                0.0
            };
        let drift_sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
        Self {
            cfg: cfg.clone(),
            ambient_c,
            offset_mv,
            drift_sign,
            walk_mv: 0.0,
        }
    }

    /// The true zero point now (mV), without the white noise: what a perfect stop measures.
    pub fn zero_point_mv(&self, t_s: f64, true_temp_c: f64) -> f64 {
        let c = &self.cfg;
        let drift = if c.drift_rise_s > 0.0 {
            self.drift_sign
                * c.drift_mv
                * 0.5
                * (1.0 - (std::f64::consts::PI * t_s / c.drift_rise_s).cos())
        } else {
            0.0
        };
        c.nominal_zero_mv
            + self.offset_mv
            + c.temp_coeff_mv_per_c * (true_temp_c - self.ambient_c)
            + drift
            + self.walk_mv
    }

    /// One output sample at `t_s`: `yaw_dps` is the true yaw rate averaged over the sample
    /// interval (the anti-alias filter). Advances the random walk by one period.
    pub fn sample(
        &mut self,
        t_s: f64,
        true_temp_c: f64,
        yaw_dps: f64,
        rng: &mut ChaCha8Rng,
    ) -> f64 {
        let c = &self.cfg;
        let dt = f64::from(c.period_ms) / 1000.0;
        let n1: f64 = StandardNormal.sample(rng);
        let n2: f64 = StandardNormal.sample(rng);
        self.walk_mv += c.random_walk_mv_per_sqrt_s * dt.sqrt() * n1;
        let v = self.zero_point_mv(t_s, true_temp_c)
            + c.sensitivity_mv_per_dps * yaw_dps
            + c.white_noise_mv * n2;
        let v = v.clamp(c.min_mv, c.max_mv);
        if c.quantum_mv > 0.0 {
            (v / c.quantum_mv).round() * c.quantum_mv
        } else {
            v
        }
    }

    /// The unit's fixed offset from nominal (mV).
    pub fn offset_mv(&self) -> f64 {
        self.offset_mv
    }
}

/// The pulse generator: a cumulative 16-bit count of the distance the wheels rolled,
/// forwards or backwards alike.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedPulseModel {
    dpp_m: f64,
    phase: f64,
    initial: u16,
}

impl SpeedPulseModel {
    pub fn new(cfg: &SpeedPulseConfig, rng: &mut ChaCha8Rng) -> Self {
        let phase = rng.random_range(0.0..1.0);
        let drawn: u16 = rng.random();
        Self {
            dpp_m: cfg.true_distance_per_pulse_m(),
            phase,
            initial: cfg.initial_count.unwrap_or(drawn),
        }
    }

    /// Counter value after the wheels rolled `odometer_m` since power-up.
    pub fn count(&self, odometer_m: f64) -> u16 {
        let pulses = (odometer_m / self.dpp_m + self.phase).floor() as u64;
        (u64::from(self.initial).wrapping_add(pulses) & 0xFFFF) as u16
    }

    pub fn initial(&self) -> u16 {
        self.initial
    }
}

/// One draw of the beacon receiver's errors for one passage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PassageDraw {
    pub longitudinal_m: f64,
    /// Quantised to 0.1 ms.
    pub delay_s: f64,
}

impl BeaconReceiverConfig {
    pub fn draw(&self, rng: &mut ChaCha8Rng) -> PassageDraw {
        let longitudinal_m = rng.random_range(self.longitudinal_min_m..=self.longitudinal_max_m);
        let d = rng.random_range(0.0..=self.max_detection_delay_s);
        PassageDraw {
            longitudinal_m,
            delay_s: (d * 1e4).round() / 1e4,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rng(seed: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(seed)
    }

    #[test]
    fn pulse_counter_counts_178_per_70_m_and_wraps() {
        let cfg = SpeedPulseConfig {
            scale_error: 0.0,
            initial_count: Some(65_500),
            ..Default::default()
        };
        let m = SpeedPulseModel::new(&cfg, &mut rng(1));
        let n = (u32::from(m.count(700.0)) + 65_536 - u32::from(m.count(0.0))) % 65_536;
        assert!((1779..=1781).contains(&n), "{n} pulses in 700 m");
        // 36 pulses after 65,500 it has wrapped through 0
        assert!(m.count(40.0) < 100, "{}", m.count(40.0));
    }

    #[test]
    fn the_scale_error_lengthens_each_pulse() {
        let cfg = SpeedPulseConfig::default();
        assert!((cfg.true_distance_per_pulse_m() / (70.0 / 178.0) - 1.0005).abs() < 1e-12);
    }

    #[test]
    fn temperature_warms_up_by_95_percent_in_15_minutes() {
        let t = TemperatureConfig::default();
        assert_eq!(t.true_c(0.0), 20.0);
        let rise = t.true_c(900.0) - 20.0;
        assert!((14.2..15.0).contains(&rise), "{rise}");
    }

    #[test]
    fn gyro_zero_point_follows_temperature_and_drift() {
        let cfg = GyroConfig {
            random_walk_mv_per_sqrt_s: 0.0,
            white_noise_mv: 0.0,
            ..Default::default()
        };
        let g = GyroModel::new(&cfg, 20.0, &mut rng(3));
        assert!(g.offset_mv().abs() <= 4.0);
        let z0 = g.zero_point_mv(0.0, 20.0);
        assert!((z0 - 2500.0 - g.offset_mv()).abs() < 1e-9);
        // +10 degC -> +9 mV, at t = 0 (no drift yet)
        assert!((g.zero_point_mv(0.0, 30.0) - z0 - 9.0).abs() < 1e-9);
        // the drift reaches its full 6 mV after 20 min
        assert!(((g.zero_point_mv(1200.0, 20.0) - z0).abs() - 6.0).abs() < 1e-9);
    }

    #[test]
    fn gyro_output_is_zero_point_plus_sensitivity_times_rate_quantised() {
        let cfg = GyroConfig {
            random_walk_mv_per_sqrt_s: 0.0,
            white_noise_mv: 0.0,
            ..Default::default()
        };
        let mut r = rng(4);
        let mut g = GyroModel::new(&cfg, 20.0, &mut r);
        let z = g.zero_point_mv(0.0, 20.0);
        let v = g.sample(0.0, 20.0, 10.0, &mut r);
        assert!(
            (v - (z + 244.34)).abs() <= 0.05 + 1e-9,
            "{v} vs {}",
            z + 244.34
        );
        assert!(
            ((v * 10.0).round() - v * 10.0).abs() < 1e-6,
            "quantised to 0.1 mV: {v}"
        );
    }

    #[test]
    fn gyro_noise_has_the_configured_rms() {
        let cfg = GyroConfig {
            random_walk_mv_per_sqrt_s: 0.0,
            drift_mv: 0.0,
            ..Default::default()
        };
        let mut r = rng(5);
        let mut g = GyroModel::new(&cfg, 20.0, &mut r);
        let z = g.zero_point_mv(0.0, 20.0);
        let n = 20_000;
        let ss: f64 = (0..n)
            .map(|_| (g.sample(0.0, 20.0, 0.0, &mut r) - z).powi(2))
            .sum();
        let rms = (ss / n as f64).sqrt();
        assert!((0.77..0.83).contains(&rms), "rms {rms}");
    }

    #[test]
    fn gyro_random_walk_grows_with_the_square_root_of_time() {
        let cfg = GyroConfig {
            white_noise_mv: 0.0,
            drift_mv: 0.0,
            quantum_mv: 0.0,
            ..Default::default()
        };
        // spread of the walk after 400 s over many units: 0.02 * sqrt(400) = 0.4 mV
        let mut ss = 0.0;
        let units = 200;
        for seed in 0..units {
            let mut r = rng(100 + seed);
            let mut g = GyroModel::new(&cfg, 20.0, &mut r);
            let z0 = g.zero_point_mv(0.0, 20.0);
            for _ in 0..40_000 {
                g.sample(0.0, 20.0, 0.0, &mut r);
            }
            ss += (g.zero_point_mv(0.0, 20.0) - z0).powi(2);
        }
        let sd = (ss / units as f64).sqrt();
        assert!((0.33..0.47).contains(&sd), "walk sd {sd}");
    }

    #[test]
    fn lane_wander_stays_within_0_76_m_99_percent_of_the_time() {
        for seed in 0..20 {
            let w = LaneWander::new(&LaneWanderConfig::default(), &mut rng(seed));
            let n = 100_000;
            let outside = (0..n)
                .filter(|i| w.at(*i as f64 * 0.5).0.abs() > 0.76)
                .count();
            assert!(
                (outside as f64) < 0.01 * n as f64,
                "seed {seed}: {outside} of {n} outside"
            );
            // and it does use the lane: a standard deviation of a few decimetres
            let sd =
                ((0..n).map(|i| w.at(i as f64 * 0.5).0.powi(2)).sum::<f64>() / n as f64).sqrt();
            assert!((0.2..0.4).contains(&sd), "seed {seed}: sd {sd}");
        }
    }

    #[test]
    fn lane_wander_slope_is_the_derivative_of_the_offset() {
        let w = LaneWander::new(&LaneWanderConfig::default(), &mut rng(9));
        for s in [0.0, 17.0, 123.4, 999.0] {
            let h = 1e-4;
            let num = (w.at(s + h).0 - w.at(s - h).0) / (2.0 * h);
            assert!((num - w.at(s).1).abs() < 1e-6);
        }
    }

    #[test]
    fn beacon_draws_are_within_the_paper_error_area() {
        let cfg = BeaconReceiverConfig::default();
        let mut r = rng(11);
        for _ in 0..10_000 {
            let d = cfg.draw(&mut r);
            assert!((-0.29..=0.11).contains(&d.longitudinal_m));
            assert!((0.0..=0.020).contains(&d.delay_s));
            assert!(((d.delay_s * 1e4).round() - d.delay_s * 1e4).abs() < 1e-6);
        }
    }

    #[test]
    fn the_wander_table_matches_the_sinusoids() {
        let w = LaneWander::new(&LaneWanderConfig::default(), &mut rng(21));
        let t = WanderTable::new(&w, 5000.0);
        for i in 0..50_000 {
            let s = i as f64 * 0.0997;
            let (a, b) = (w.at(s), t.at(s));
            assert!(
                (a.0 - b.0).abs() < 1e-6 && (a.1 - b.1).abs() < 1e-6,
                "at {s}: {a:?} vs {b:?}"
            );
        }
    }
}
