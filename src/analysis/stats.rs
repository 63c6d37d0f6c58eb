//! Small statistics helpers shared by evaluation and the spacing planner.

/// Root mean square; NaN for an empty slice (there is no error to report, and NaN makes any
/// threshold comparison in a test fail instead of passing vacuously).
pub fn rms(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt()
}

/// `v` with `decimals` decimals for a table; "-" where it is not a number (no data).
pub fn cell(v: f64, decimals: usize) -> String {
    if v.is_finite() {
        format!("{v:.decimals$}")
    } else {
        "-".to_string()
    }
}

/// Largest value; NaN for an empty slice.
pub fn max(xs: &[f64]) -> f64 {
    xs.iter().copied().fold(f64::NAN, f64::max)
}

/// Median (mean of the two middle values for an even count); NaN for an empty slice.
pub fn median(xs: &[f64]) -> f64 {
    quantile(xs, 0.5)
}

/// Quantile `q` in [0, 1] with linear interpolation between order statistics; NaN when empty.
pub fn quantile(xs: &[f64], q: f64) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    let mut v: Vec<f64> = xs.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// A fixed log-spaced histogram of positive values (1 mm .. 10 km, 0.5 % bins): quantiles
/// pooled over many drives in constant memory, to half a bin (0.25 %).
#[derive(Debug, Clone, PartialEq)]
pub struct LogHistogram {
    bins: Vec<u64>,
    count: u64,
}

const LOG_MIN: f64 = 1e-3;
const LOG_BINS_PER_DECADE: f64 = 460.0;
const LOG_DECADES: f64 = 7.0;

impl Default for LogHistogram {
    fn default() -> Self {
        Self {
            bins: vec![0; (LOG_BINS_PER_DECADE * LOG_DECADES) as usize + 2],
            count: 0,
        }
    }
}

impl LogHistogram {
    /// Count `v` (values at or below 1 mm go to the first bin; non-finite ones are skipped).
    pub fn add(&mut self, v: f64) {
        if !v.is_finite() {
            return;
        }
        let x = ((v.max(LOG_MIN) / LOG_MIN).log10() * LOG_BINS_PER_DECADE).floor();
        let i = (x.max(0.0) as usize).min(self.bins.len() - 1);
        self.bins[i] += 1;
        self.count += 1;
    }

    pub fn merge(&mut self, other: &LogHistogram) {
        for (a, b) in self.bins.iter_mut().zip(&other.bins) {
            *a += b;
        }
        self.count += other.count;
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// Quantile `q` (the centre of its bin); NaN when empty.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.count == 0 {
            return f64::NAN;
        }
        let target = (q.clamp(0.0, 1.0) * self.count as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (i, &c) in self.bins.iter().enumerate() {
            seen += c;
            if seen >= target {
                return LOG_MIN * 10f64.powf((i as f64 + 0.5) / LOG_BINS_PER_DECADE);
            }
        }
        f64::NAN
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_log_histogram_finds_the_median_to_a_quarter_percent() {
        let mut h = LogHistogram::default();
        for i in 1..=1001 {
            h.add(f64::from(i) * 0.01);
        }
        let m = h.quantile(0.5);
        assert!((m / 5.01 - 1.0).abs() < 0.003, "{m}");
        let mut g = LogHistogram::default();
        g.add(f64::NAN);
        assert!(g.quantile(0.5).is_nan() && g.count() == 0);
        g.merge(&h);
        assert_eq!(g.count(), 1001);
    }

    use super::*;

    #[test]
    fn statistics_of_a_small_sample() {
        assert_eq!(rms(&[3.0, 4.0]), (12.5f64).sqrt());
        assert_eq!(max(&[1.0, 5.0, 2.0]), 5.0);
        assert_eq!(median(&[5.0, 1.0, 3.0]), 3.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(quantile(&[0.0, 10.0], 0.95), 9.5);
        assert!(rms(&[]).is_nan() && median(&[]).is_nan() && max(&[]).is_nan());
    }
}
