//! The gyro zero point: measured at every stop, interpolated between stops, predicted
//! while driving.
//!
//! A standing car does not rotate, so the gyro voltage during a stop *is* the zero point
//! (paper sec. 3.3 (1)). Between two stops the zero point drifts with temperature and
//! time (paper Fig. 6, 7); the drift is slow and regular, so:
//! - **measure**: the robust mean (interquartile mean) of the voltage while standing,
//!   after a settling time;
//! - **interpolate**: once the next stop is measured, the zero point of the interval
//!   between the two is the temperature term plus a straight line in time through both
//!   measurements (with a zero coefficient: the plain linear interpolation), and the
//!   engine re-integrates that interval with it;
//! - **predict** (live, before the next stop is known): the last measurement moved by the
//!   temperature coefficient fitted to the (temperature, zero point) pairs of all stops,
//!   plus the residual drift rate of the last interval, the change bounded.

/// One zero-point measurement at a stop.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Measurement {
    /// Mid-time of the measuring window (us).
    pub t_us: i64,
    pub mv: f64,
    pub temperature_c: f64,
    /// 1-sigma of the mean (mV), from the spread of the samples.
    pub sigma_mv: f64,
}

/// Samples collected while standing (bounded ring: the newest `CAPACITY` samples).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StopWindow {
    samples: Vec<(i64, f64, f64)>,
    next: usize,
}

impl StopWindow {
    /// 40 s of 100 Hz samples: plenty for a mean, and bounded for any stop length.
    pub const CAPACITY: usize = 4096;

    pub fn clear(&mut self) {
        self.samples.clear();
        self.next = 0;
    }

    pub fn push(&mut self, t_us: i64, mv: f64, temperature_c: f64) {
        if self.samples.len() < Self::CAPACITY {
            self.samples.push((t_us, mv, temperature_c));
        } else {
            self.samples[self.next] = (t_us, mv, temperature_c);
            self.next = (self.next + 1) % Self::CAPACITY;
        }
    }

    pub fn duration_s(&self) -> f64 {
        if self.samples.len() < 2 {
            return 0.0;
        }
        let (lo, hi) = self
            .samples
            .iter()
            .fold((i64::MAX, i64::MIN), |(lo, hi), s| {
                (lo.min(s.0), hi.max(s.0))
            });
        (hi - lo) as f64 * 1e-6
    }

    /// The interquartile mean of the voltage, its standard error, the mid-time and the
    /// mean temperature; `None` when there are too few samples.
    pub fn measure(&self) -> Option<Measurement> {
        let n = self.samples.len();
        if n < 20 {
            return None;
        }
        let mut v: Vec<f64> = self.samples.iter().map(|s| s.1).collect();
        v.sort_by(f64::total_cmp);
        let core = &v[n / 4..n - n / 4];
        let mean = core.iter().sum::<f64>() / core.len() as f64;
        // the full-sample spread gives an honest standard error of the mean
        let all_mean = v.iter().sum::<f64>() / n as f64;
        let var = v.iter().map(|x| (x - all_mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let (lo, hi) = self
            .samples
            .iter()
            .fold((i64::MAX, i64::MIN), |(lo, hi), s| {
                (lo.min(s.0), hi.max(s.0))
            });
        let temp = self.samples.iter().map(|s| s.2).sum::<f64>() / n as f64;
        Some(Measurement {
            t_us: lo + (hi - lo) / 2,
            mv: mean,
            temperature_c: temp,
            sigma_mv: (var / n as f64).sqrt(),
        })
    }
}

/// The zero-point model of the engine.
#[derive(Debug, Clone, PartialEq)]
pub struct ZeroPoint {
    nominal_mv: f64,
    max_prediction_mv: f64,
    last: Option<Measurement>,
    /// (temperature, zero point) pairs of all stops (bounded: the newest `MAX_PAIRS`).
    pairs: Vec<(f64, f64)>,
    /// Temperature coefficient (mV/degC): the prior, pulled toward the stops' fit.
    slope_mv_per_c: f64,
    prior_slope_mv_per_c: f64,
    /// Drift not explained by temperature, from the last two stops (mV/s).
    drift_mv_per_s: f64,
    /// During a re-integration: the two measurements to interpolate between.
    bridge: Option<(Measurement, Measurement)>,
}

const MAX_PAIRS: usize = 64;
/// Weight of the prior coefficient in the fit, as a temperature spread (degC^2): stops
/// spanning much more than 2 degC outweigh it.
const PRIOR_WEIGHT_C2: f64 = 4.0;
/// Physically plausible bound of the temperature coefficient (paper Fig. 6: ~1 mV/degC).
const MAX_SLOPE_MV_PER_C: f64 = 3.0;
/// Bound of the residual drift rate used for prediction.
const MAX_DRIFT_MV_PER_S: f64 = 0.02;

impl ZeroPoint {
    pub fn new(nominal_mv: f64, max_prediction_mv: f64, prior_slope_mv_per_c: f64) -> Self {
        Self {
            nominal_mv,
            max_prediction_mv,
            last: None,
            pairs: Vec::new(),
            slope_mv_per_c: prior_slope_mv_per_c,
            prior_slope_mv_per_c,
            drift_mv_per_s: 0.0,
            bridge: None,
        }
    }

    /// True once a stop has measured the zero point.
    pub fn measured(&self) -> bool {
        self.last.is_some()
    }

    pub fn last(&self) -> Option<Measurement> {
        self.last
    }

    pub fn temperature_pairs(&self) -> &[(f64, f64)] {
        &self.pairs
    }

    pub fn slope_mv_per_c(&self) -> f64 {
        self.slope_mv_per_c
    }

    /// The zero point to use at time `t_us` with gyro temperature `temperature_c`.
    pub fn at(&self, t_us: i64, temperature_c: f64) -> f64 {
        if let Some((a, b)) = self.bridge {
            // the temperature term, plus the rest interpolated linearly in time so that the
            // line passes through both measurements
            let k = self.slope_mv_per_c;
            let thermal = |temp: f64| {
                if temp.is_finite() {
                    k * (temp - a.temperature_c)
                } else {
                    0.0
                }
            };
            let rest_at_b = b.mv - a.mv - thermal(b.temperature_c);
            let f = if b.t_us > a.t_us {
                ((t_us - a.t_us) as f64 / (b.t_us - a.t_us) as f64).clamp(0.0, 1.0)
            } else {
                1.0
            };
            let change = (thermal(temperature_c) + f * rest_at_b).clamp(
                -self.max_prediction_mv - (b.mv - a.mv).abs(),
                self.max_prediction_mv + (b.mv - a.mv).abs(),
            );
            return a.mv + change;
        }
        match self.last {
            None => self.nominal_mv,
            Some(m) => {
                let dt = (t_us - m.t_us).max(0) as f64 * 1e-6;
                let mut change = self.slope_mv_per_c * (temperature_c - m.temperature_c)
                    + self.drift_mv_per_s * dt;
                if !change.is_finite() {
                    change = 0.0;
                }
                m.mv + change.clamp(-self.max_prediction_mv, self.max_prediction_mv)
            }
        }
    }

    /// Interpolate between `a` and `b` (re-integration), or stop doing so (`None`).
    pub fn set_bridge(&mut self, bridge: Option<(Measurement, Measurement)>) {
        self.bridge = bridge;
    }

    /// A new measurement at a stop: update the temperature fit and the drift rate.
    pub fn add_measurement(&mut self, m: Measurement) {
        if self.pairs.len() == MAX_PAIRS {
            self.pairs.remove(0);
        }
        self.pairs.push((m.temperature_c, m.mv));
        self.fit_slope();
        if let Some(prev) = self.last {
            let dt = (m.t_us - prev.t_us) as f64 * 1e-6;
            if dt > 1.0 {
                let residual =
                    (m.mv - prev.mv) - self.slope_mv_per_c * (m.temperature_c - prev.temperature_c);
                self.drift_mv_per_s =
                    (residual / dt).clamp(-MAX_DRIFT_MV_PER_S, MAX_DRIFT_MV_PER_S);
            }
        }
        self.last = Some(m);
    }

    /// Least squares of zero point on temperature over the stops, regularised toward the
    /// prior: `(Sxy + W * prior) / (Sxx + W)`.
    fn fit_slope(&mut self) {
        let n = self.pairs.len() as f64;
        if self.pairs.is_empty() {
            return;
        }
        let mt = self.pairs.iter().map(|p| p.0).sum::<f64>() / n;
        let mz = self.pairs.iter().map(|p| p.1).sum::<f64>() / n;
        let sxy: f64 = self.pairs.iter().map(|p| (p.0 - mt) * (p.1 - mz)).sum();
        let sxx: f64 = self.pairs.iter().map(|p| (p.0 - mt).powi(2)).sum();
        let slope = (sxy + PRIOR_WEIGHT_C2 * self.prior_slope_mv_per_c) / (sxx + PRIOR_WEIGHT_C2);
        if slope.is_finite() {
            self.slope_mv_per_c = slope.clamp(-MAX_SLOPE_MV_PER_C, MAX_SLOPE_MV_PER_C);
        }
    }

    /// Restore persisted calibration: the last zero point (as a prediction base, its time
    /// unknown to this run) and the temperature pairs.
    pub fn restore(&mut self, zero_mv: f64, temperature_c: f64, pairs: &[(f64, f64)], t_us: i64) {
        self.pairs = pairs.iter().rev().take(MAX_PAIRS).rev().copied().collect();
        self.fit_slope();
        self.last = Some(Measurement {
            t_us,
            mv: zero_mv,
            temperature_c,
            sigma_mv: 1.0,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stop_measures_the_voltage_robustly() {
        let mut w = StopWindow::default();
        for i in 0..500 {
            // 2503.0 mV with +-0.8 mV alternating noise and one wild outlier
            let v = if i == 100 {
                2600.0
            } else {
                2503.0 + if i % 2 == 0 { 0.8 } else { -0.8 }
            };
            w.push(i * 10_000, v, 30.0);
        }
        let m = w.measure().unwrap();
        assert!((m.mv - 2503.0).abs() < 0.05, "{m:?}");
        assert_eq!(m.t_us, 2_495_000);
        assert!((m.temperature_c - 30.0).abs() < 1e-9);
    }

    #[test]
    fn the_window_is_bounded() {
        let mut w = StopWindow::default();
        for i in 0..100_000 {
            w.push(i, 2500.0, 20.0);
        }
        assert_eq!(w.samples.len(), StopWindow::CAPACITY);
    }

    #[test]
    fn nominal_until_measured_then_interpolated_then_predicted() {
        let mut z = ZeroPoint::new(2500.0, 10.0, 0.0);
        assert_eq!(z.at(0, 20.0), 2500.0);
        let a = Measurement {
            t_us: 0,
            mv: 2502.0,
            temperature_c: 20.0,
            sigma_mv: 0.05,
        };
        let b = Measurement {
            t_us: 100_000_000,
            mv: 2504.0,
            temperature_c: 22.0,
            sigma_mv: 0.05,
        };
        z.set_bridge(Some((a, b)));
        // no temperature coefficient yet: linear in time between the two measurements
        assert!((z.at(50_000_000, 21.0) - 2503.0).abs() < 1e-9);
        assert!(
            (z.at(0, 20.0) - 2502.0).abs() < 1e-9
                && (z.at(100_000_000, 22.0) - 2504.0).abs() < 1e-9
        );
        z.set_bridge(None);
        z.add_measurement(a);
        z.add_measurement(b);
        // a 2 degC span at 1 mV/degC against a prior of 0 with weight 4 degC^2:
        // slope (2 + 0) / (2 + 4) = 1/3, the rest is residual drift
        assert!((z.slope_mv_per_c() - 1.0 / 3.0).abs() < 1e-9);
        let drift = (2.0 - 2.0 / 3.0) / 100.0;
        let expected = 2504.0 + 1.0 / 3.0 + drift * 10.0;
        assert!((z.at(110_000_000, 23.0) - expected).abs() < 1e-9);
        // the prediction is bounded
        assert!((z.at(110_000_000, 80.0) - 2514.0).abs() < 1e-9);
    }

    #[test]
    fn the_prior_temperature_coefficient_predicts_after_the_first_stop() {
        let mut z = ZeroPoint::new(2500.0, 10.0, 0.9);
        z.add_measurement(Measurement {
            t_us: 0,
            mv: 2503.0,
            temperature_c: 20.0,
            sigma_mv: 0.05,
        });
        assert!((z.at(60_000_000, 25.0) - (2503.0 + 4.5)).abs() < 1e-9);
    }
}
