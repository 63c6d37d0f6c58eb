//! Observations: one function per kind of measurement, each giving the innovation `y`
//! (measured minus predicted), its Jacobian `H` with respect to the error state and its
//! noise `R`; [`Innovation::apply`] is the Kalman update shared by all of them.
//!
//! - [`fix`]: a beacon passage measures the car's position at the cut-off instant, which
//!   lies `DetectionDelay` in the past: `h(x) = p - delta(psi, odo)` with `delta` the
//!   displacement since then. The noise is the paper's error area (Fig. 20) turned with
//!   the car's heading on the map: across the lane `fix_lateral_sigma_m`, along the road
//!   `fix_longitudinal_sigma_m` around a mean offset `fix_longitudinal_offset_m`, and
//!   along the road too the odometer's reading at the cut-off (one count, uniform).
//! - [`zero_rate`]: a standstill's mean yaw rate measures the bias (its temperature term
//!   and, for the batch's mean instant, its drift): every settled sample of the stop,
//!   averaged, one observation per batch. A standing car also has zero velocity; with the
//!   odometer driving the position that holds by construction (no odometer increment, no
//!   motion), so it needs no observation of its own.
//! - [`chord_length`]: the distance between the first two beacons against the dead-reckoned
//!   one, the same in either frame: the gate of the second unit while the heading is still
//!   unknown (`Engine::turn_stretch` then turns the stretch onto the map, and the unit is
//!   an ordinary [`fix`], or [`TrackFix`] on any trajectory).
//!
//! Heading alignment, loop closure (the same beacon twice) and the scale of the gyro and
//! the odometer from successive chords are not separate cases: every fix updates the whole
//! state through the correlations the propagation built (a loop's closure error is
//! correlated with the gyro scale, a chord's with the heading and the bias, its length with
//! the odometer scale).

use super::noise::Noise;
use super::state::{BIAS, DIM, DRIFT, E, Filter, Matrix, N, ODO, PSI, TEMP, Vector};
use nalgebra::{SMatrix, SVector};

/// An innovation ready for the update: `M` measured components.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovation<const M: usize> {
    pub y: SVector<f64, M>,
    pub h: SMatrix<f64, M, DIM>,
    pub r: SMatrix<f64, M, M>,
    /// `H P H^T + R`.
    pub s: SMatrix<f64, M, M>,
    s_inv: SMatrix<f64, M, M>,
    /// Normalised innovation squared, `y^T S^-1 y`: chi-square with `M` degrees of freedom
    /// when the filter is consistent.
    pub nis: f64,
}

impl<const M: usize> Innovation<M> {
    /// The residual measured against the measurement noise alone, `y^T R^-1 y`: evaluated
    /// after an update, how far the estimate still is from explaining the observation
    /// (infinite when `R` is singular).
    pub fn residual_chi2(&self) -> f64 {
        self.r.try_inverse().map_or(f64::INFINITY, |ri| {
            (self.y.transpose() * ri * self.y)[(0, 0)]
        })
    }

    /// `None` when `S` is not invertible or anything is not finite.
    pub fn new(
        p: &Matrix,
        y: SVector<f64, M>,
        h: SMatrix<f64, M, DIM>,
        r: SMatrix<f64, M, M>,
    ) -> Option<Self> {
        let s = h * p * h.transpose() + r;
        let s_inv = s.try_inverse()?;
        let nis = (y.transpose() * s_inv * y)[(0, 0)];
        (nis.is_finite() && y.iter().all(|v| v.is_finite())).then_some(Self {
            y,
            h,
            r,
            s,
            s_inv,
            nis,
        })
    }

    /// The NIS against `S + extra`: the statistic with a spread the linear `H P H^T`
    /// leaves out (see [`fix_spread`]).
    pub fn nis_with(&self, extra: &SMatrix<f64, M, M>) -> f64 {
        (self.s + extra)
            .try_inverse()
            .map_or(self.nis, |si| (self.y.transpose() * si * self.y)[(0, 0)])
    }

    /// The Kalman update of `filter`'s covariance (Joseph form, which stays symmetric and
    /// positive under rounding, and is right for the consider states' zero gain too). Returns the error-state correction `dx` for the caller
    /// to inject into the nominal state.
    pub fn apply(&self, filter: &mut Filter) -> Vector {
        self.apply_about(filter, &Vector::zeros())
    }

    /// The same update when the prior's error mean is `m` rather than zero (the
    /// innovation was taken at a linearisation point `m` away from the prior): the
    /// Gauss-Newton step `dx = m + K (y - H m)`.
    pub fn apply_about(&self, filter: &mut Filter, m: &Vector) -> Vector {
        let mut k = filter.p * self.h.transpose() * self.s_inv;
        // consider states: no gain (the Joseph form holds for any gain)
        for (i, &learn) in filter.learn.iter().enumerate() {
            if !learn {
                k.row_mut(i).fill(0.0);
            }
        }
        let ikh = Matrix::identity() - k * self.h;
        filter.p = ikh * filter.p * ikh.transpose() + k * self.r * k.transpose();
        filter.tidy();
        m + k * (self.y - self.h * m)
    }
}

/// The covariance of the fix error for the car at the cut-off (`car.heading`, rad,
/// clockwise from north; `car.speed`, m/s): `lateral` across, `longitudinal` along, and
/// along it too the odometer's reading at the cut-off (the dead-reckoned position the fix
/// is compared with is read to one count, from a signal of uncertain age:
/// [`Noise::reading_variance_at`]).
pub fn fix_noise(noise: &Noise, car: CarThen) -> SMatrix<f64, 2, 2> {
    let (s, c) = car.heading.sin_cos();
    let la = noise.fix_longitudinal.powi(2) + noise.reading_variance_at(car.speed);
    let lo = noise.fix_lateral.powi(2);
    // along u = (s, c), across v = (c, -s): R = la u u^T + lo v v^T
    SMatrix::<f64, 2, 2>::new(
        la * s * s + lo * c * c,
        (la - lo) * s * c,
        (la - lo) * s * c,
        la * c * c + lo * s * s,
    )
}

/// The covariance of the odometer's reading now, for a car heading `heading` at `speed`:
/// along the road only. An output adds it to the filter's own (the position is read to one
/// count, from a signal of uncertain age).
pub fn reading_noise(noise: &Noise, heading: f64, speed: f64) -> [f64; 3] {
    let (s, c) = heading.sin_cos();
    let v = noise.reading_variance_at(speed);
    [v * s * s, v * s * c, v * c * c]
}

/// What the linear covariance leaves out of a heading that is itself uncertain: the
/// position error's ellipse lies along the estimated heading and the directions it came
/// from, but the true ones differ by the heading error `dpsi ~ N(0, heading_var)` (rad^2),
/// so the error turns off the ellipse's long axis. A long axis of `sigma` along a heading
/// error of `dpsi` puts `sigma sin(dpsi)` across it (for a position error made by the heading
/// error itself, `d dpsi` across the road comes with `d dpsi^2 / 2` along it, the same order).
/// Returned: `(lambda_major - lambda_minor) E[sin^2 dpsi]` on the short axis (east-east,
/// east-north, north-north, m^2), with `E[sin^2 dpsi] = (1 - exp(-2 heading_var)) / 2`,
/// which is `heading_var` for a small error and half for a heading not known at all. The
/// long axis keeps its variance, so this only widens the ellipse. It is negligible with a
/// heading known to a fraction of a degree and matters when it is known to degrees (the
/// first leg after the alignment, before a fix has shown the bias).
pub fn heading_spread(cov: [f64; 3], heading_var: f64) -> [f64; 3] {
    let (major, minor) = super::radius::eigenvalues(cov[0], cov[1], cov[2]);
    let sin2 = 0.5 * (1.0 - (-2.0 * heading_var.max(0.0)).exp());
    let extra = (major - minor) * sin2;
    if !(extra.is_finite() && extra > 0.0) {
        return [0.0; 3];
    }
    // the long axis at `phi` from east; the short one across it
    let phi = 0.5 * (2.0 * cov[1]).atan2(cov[0] - cov[2]);
    let (me, mn) = (-phi.sin(), phi.cos());
    [extra * me * me, extra * me * mn, extra * mn * mn]
}

/// [`heading_spread`] of a fix's predicted position (`S - R` of its innovation, so
/// `H P H^T`) for a heading variance `heading_var`, as a matrix to add to `S`: what the
/// tests of a fix (the gate, the covariance matching, DR_FILTER's FixNis) judge it by. The
/// update itself keeps the linear `S` (the smoother's iterations re-linearise it).
pub fn fix_spread(inn: &Innovation<2>, heading_var: f64) -> SMatrix<f64, 2, 2> {
    let hph = inn.s - inn.r;
    let [a, b, d] = heading_spread([hph[(0, 0)], hph[(0, 1)], hph[(1, 1)]], heading_var);
    SMatrix::<f64, 2, 2>::new(a, b, b, d)
}

/// The car at a fix's cut-off: its heading (rad, clockwise from north) and speed (m/s),
/// which turn and stretch the fix's error area ([`fix_noise`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CarThen {
    pub heading: f64,
    pub speed: f64,
}

/// Where the car was at the cut-off, as the beacon says: the unit's point plus the mean
/// longitudinal offset along the heading then.
pub fn fix_point(noise: &Noise, beacon: [f64; 2], heading: f64) -> [f64; 2] {
    let (s, c) = heading.sin_cos();
    [
        beacon[0] + noise.fix_offset * s,
        beacon[1] + noise.fix_offset * c,
    ]
}

/// `dp / dx` of the position at the cut-off, `p - delta`, where `delta` (nominal) is the
/// displacement since then: a heading error turns it, an odometer scale error stretches it.
pub fn position_then_jacobian(filter: &Filter, delta: [f64; 2]) -> SMatrix<f64, 2, DIM> {
    let mut h = SMatrix::<f64, 2, DIM>::zeros();
    h[(0, E)] = 1.0;
    h[(1, N)] = 1.0;
    // d delta / d psi = (delta_n, -delta_e); the observation is p - delta
    h[(0, PSI)] = -delta[1];
    h[(1, PSI)] = delta[0];
    let g = 1.0 / (1.0 + filter.cal.odo_scale);
    h[(0, ODO)] = -delta[0] * g;
    h[(1, ODO)] = -delta[1] * g;
    h
}

/// A beacon fix: the car was at `z` (see [`fix_point`]) when the pose was `p_then =
/// p_now - delta` with heading `heading_then`.
pub fn fix(
    noise: &Noise,
    filter: &Filter,
    p_now: [f64; 2],
    delta: [f64; 2],
    z: [f64; 2],
    car: CarThen,
) -> Option<Innovation<2>> {
    let y = SVector::<f64, 2>::new(z[0] - (p_now[0] - delta[0]), z[1] - (p_now[1] - delta[1]));
    Innovation::new(
        &filter.p,
        y,
        position_then_jacobian(filter, delta),
        fix_noise(noise, car),
    )
}

/// A passage as the fix it makes on a track: the unit's point, the cut-off instant and the
/// car's speed then. [`TrackFix::on`] evaluates it on any trajectory (the live one, or a
/// smoother's re-run), with the displacement since the cut-off and the heading then as
/// that trajectory has them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackFix {
    pub beacon: [f64; 2],
    pub t_fix: i64,
    pub speed: f64,
}

impl TrackFix {
    pub fn on(
        &self,
        noise: &Noise,
        filter: &Filter,
        kin: &super::kinematics::Kinematics,
        max_gap_s: f64,
    ) -> Option<Innovation<2>> {
        let (delta, heading) = kin.since(max_gap_s, self.t_fix);
        let z = fix_point(noise, self.beacon, heading);
        fix(
            noise,
            filter,
            [kin.east, kin.north],
            delta,
            z,
            CarThen {
                heading,
                speed: self.speed,
            },
        )
    }
}

/// What a standstill measured: the settled samples, accumulated.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ZeroRateBatch {
    pub n: u64,
    sum: f64,
    sum_sq: f64,
    sum_dtemp: f64,
    /// Sum of (t - first) in seconds, for the mean instant.
    sum_t: f64,
    pub first_us: Option<i64>,
    pub last_us: i64,
    /// The samples in blocks of [`super::noise::STANDSTILL_BLOCK_S`], for the white noise.
    blocks: Blocks,
}

/// Consecutive blocks of a standstill's samples: the differences of their means measure
/// the white noise the way an Allan variance does ([`ZeroRateBatch::white_noise`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Blocks {
    /// The block being filled: its samples' sum and count, its first and last instants.
    sum: f64,
    n: u64,
    first_us: i64,
    last_us: i64,
    /// The last closed block's mean and length (`n dt`, s).
    previous: Option<(f64, f64)>,
    /// Sum of `(m_k+1 - m_k)^2 / (1 / T_k + 1 / T_k+1)` (rad^2/s) and their count, less
    /// the reading step's part.
    sum_arw2: f64,
    differences: u64,
}

impl Blocks {
    fn push(&mut self, t_us: i64, measured: f64, step: f64) {
        let block_us = (super::noise::STANDSTILL_BLOCK_S * 1e6) as i64;
        if self.n > 0 && t_us - self.last_us > block_us {
            // a gap: no difference across it
            self.n = 0;
            self.previous = None;
        }
        if self.n == 0 {
            (self.sum, self.first_us) = (0.0, t_us);
        }
        self.sum += measured;
        self.n += 1;
        self.last_us = t_us;
        if self.n >= 2 && t_us - self.first_us >= block_us {
            let n = self.n as f64;
            let dt = (t_us - self.first_us) as f64 * 1e-6 / (n - 1.0);
            let (mean, length) = (self.sum / n, n * dt);
            if let Some((m, l)) = self.previous {
                // white noise of angle random walk `a` gives a mean over `T` s a variance
                // `a^2 / T`; a dithered reading step adds `q^2 / 12` per sample, which the
                // propagation counts apart
                let arw2 = (mean - m).powi(2) / (1.0 / l + 1.0 / length) - step * step / 12.0 * dt;
                if arw2.is_finite() {
                    self.sum_arw2 += arw2;
                    self.differences += 1;
                }
            }
            self.previous = Some((mean, length));
            self.n = 0;
        }
    }
}

impl ZeroRateBatch {
    /// A standing sample: `measured` rad/s at `t_us`, `dtemp` degC from the reference; the
    /// reading's step is `step` rad/s.
    pub fn push(&mut self, t_us: i64, measured: f64, dtemp: f64, step: f64) {
        let first = *self.first_us.get_or_insert(t_us);
        self.n += 1;
        self.sum += measured;
        self.sum_sq += measured * measured;
        self.sum_dtemp += dtemp;
        self.sum_t += (t_us - first) as f64 * 1e-6;
        self.last_us = t_us;
        self.blocks.push(t_us, measured, step);
    }

    pub fn duration_s(&self) -> f64 {
        self.first_us
            .map_or(0.0, |f| (self.last_us - f) as f64 * 1e-6)
    }

    pub fn clear(&mut self) {
        *self = Self::default();
    }

    /// The samples' variance about their mean ((rad/s)^2, `n - 1` degrees of freedom).
    pub fn variance(&self) -> Option<f64> {
        if self.n < 2 {
            return None;
        }
        let n = self.n as f64;
        let mean = self.sum / n;
        Some(((self.sum_sq - n * mean * mean) / (n - 1.0)).max(0.0))
    }

    /// The gyro's white noise as these samples show it: the sum of the blocks' estimates
    /// of `arw^2` (rad^2/s) and their number (see [`super::noise::StandstillNoise`]).
    /// `None` where the readings do not dither (their spread, less the step's `q^2 / 12`,
    /// under half a step `q`): a constant read in steps shows the step, not the sensor.
    pub fn white_noise(&self, step: f64) -> Option<(f64, u64)> {
        let spread2 = self.variance()? - step * step / 12.0;
        let dithered = spread2 >= (0.5 * step).powi(2);
        (dithered && self.blocks.differences > 0)
            .then_some((self.blocks.sum_arw2, self.blocks.differences))
    }
}

/// A stop's mean rate as an observation of the bias at `now_us`: measured mean minus
/// `bias + temp_coeff dT - drift (now - t_mean)` (the bias drifts on after the mean
/// instant). The noise is the samples' own spread over `sqrt(n)`, floored
/// ([`super::noise::ZERO_RATE_FLOOR_RAD_S`]), plus what the reading's step leaves in the
/// mean ([`Noise::zero_rate_quantisation`], `Q`): this innovation's NIS is the stop's
/// test (is the bias what the filter expects?). For the update see [`zero_rate`].
pub fn zero_rate_test(
    noise: &Noise,
    filter: &Filter,
    batch: &ZeroRateBatch,
    now_us: i64,
) -> Option<Innovation<1>> {
    zero_rate_with(noise, filter, batch, now_us, false)
}

/// [`zero_rate_test`] as the update applies it. The step's part `Q` is not independent
/// from one batch or stop to the next: a constant bias read in coarse steps reads the
/// same value at every stop, and its mean stays off by the same amount. So the update
/// may take the bias's variance down to `Q` and no further: with `HPH` the predicted
/// variance of the observed combination, `r = max(white + Q, HPH Q / (HPH - Q))` (the
/// second makes the posterior exactly `Q`), and no information (`r` a million times
/// `HPH`) once `HPH` is at `Q`. With a dithered or fine reading `Q` is 0 and both are the
/// plain observation.
pub fn zero_rate(
    noise: &Noise,
    filter: &Filter,
    batch: &ZeroRateBatch,
    now_us: i64,
) -> Option<Innovation<1>> {
    zero_rate_with(noise, filter, batch, now_us, true)
}

fn zero_rate_with(
    noise: &Noise,
    filter: &Filter,
    batch: &ZeroRateBatch,
    now_us: i64,
    floored: bool,
) -> Option<Innovation<1>> {
    let floor = super::noise::ZERO_RATE_FLOOR_RAD_S;
    let first = batch.first_us?;
    let var = batch.variance()?;
    let n = batch.n as f64;
    let mean = batch.sum / n;
    let dtemp = batch.sum_dtemp / n;
    let tau = (now_us - first) as f64 * 1e-6 - batch.sum_t / n;
    let cal = &filter.cal;
    let predicted = cal.bias + cal.temp_coeff * dtemp - cal.drift * tau;
    let mut h = SMatrix::<f64, 1, DIM>::zeros();
    h[(0, BIAS)] = 1.0;
    h[(0, TEMP)] = dtemp;
    h[(0, DRIFT)] = -tau;
    let white = (var / n).max(floor * floor);
    // the readings' spread less what the step itself adds (Sheppard's correction): the
    // noise that dithers them
    let step = noise.yaw_rate_step;
    let dither = (var - step * step / 12.0).max(0.0).sqrt();
    let q = noise.zero_rate_quantisation(dither);
    let hph = (h * filter.p * h.transpose())[(0, 0)];
    let r = if q <= 0.0 || !floored {
        white + q
    } else if hph > q * (1.0 + 1e-6) {
        (white + q).max(hph * q / (hph - q))
    } else {
        (white + q).max(1e6 * hph)
    };
    Innovation::new(
        &filter.p,
        SVector::<f64, 1>::new(mean - predicted),
        h,
        SMatrix::<f64, 1, 1>::new(r),
    )
}

/// The length of the chord from the anchor `a` to the fix point `z` against the
/// dead-reckoned one (from `a` to `p_then = p_now - delta`): the part of the second unit's
/// fix the same in the unaligned frame and on the map, which gates it before the stretch
/// is turned onto the map (`Engine::first_chord`).
pub fn chord_length(
    noise: &Noise,
    filter: &Filter,
    a: [f64; 2],
    p_now: [f64; 2],
    delta: [f64; 2],
    z: [f64; 2],
    car: CarThen,
) -> Option<Innovation<1>> {
    let d = [p_now[0] - delta[0] - a[0], p_now[1] - delta[1] - a[1]];
    let len = d[0].hypot(d[1]);
    if len <= 0.0 {
        return None;
    }
    let u = SMatrix::<f64, 1, 2>::new(d[0] / len, d[1] / len);
    let h = u * position_then_jacobian(filter, delta);
    let r = u * fix_noise(noise, car) * u.transpose();
    let m = (z[0] - a[0]).hypot(z[1] - a[1]);
    Innovation::new(&filter.p, SVector::<f64, 1>::new(m - len), h, r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::engine::DEG;
    use crate::engine::noise::StandstillNoise;
    use crate::engine::state::{Calibration, SCALE};
    use crate::engine::tests::Normal;

    fn filter() -> (Noise, Filter) {
        let noise = Noise::from_config(&Config::default());
        let f = Filter::new(Calibration::nominal(0.0), &noise);
        (noise, f)
    }

    /// The variance across a long axis turned by `dpsi ~ N(0, sigma^2)`, by quadrature:
    /// `major E[sin^2] + minor E[cos^2]`.
    fn turned_variance_across(major: f64, minor: f64, sigma: f64) -> f64 {
        let steps = 4000;
        let h = 16.0 * sigma / steps as f64;
        let (mut sum, mut weight) = (0.0, 0.0);
        for k in 0..=steps {
            let x = -8.0 * sigma + k as f64 * h;
            let w = (-0.5 * (x / sigma).powi(2)).exp();
            sum += w * (major * x.sin().powi(2) + minor * x.cos().powi(2));
            weight += w;
        }
        sum / weight
    }

    /// A standstill of `secs` at 100 Hz whose readings are `rate(k)` (rad/s), read in steps
    /// of `step`.
    fn standstill(secs: f64, step: f64, mut rate: impl FnMut(usize) -> f64) -> ZeroRateBatch {
        let mut b = ZeroRateBatch::default();
        for k in 0..(secs * 100.0) as usize {
            let r = rate(k);
            let read = if step > 0.0 {
                (r / step).round() * step
            } else {
                r
            };
            b.push(10_000 * k as i64, read, 0.0, step);
        }
        b
    }

    /// What the stops would pool of this one standstill alone.
    fn arw_of(b: &ZeroRateBatch, step: f64) -> Option<f64> {
        let (sum, differences) = b.white_noise(step)?;
        let mut pooled = StandstillNoise::default();
        pooled.add(sum, differences);
        pooled.pooled().map(|(arw, _)| arw)
    }

    #[test]
    fn a_standstill_shows_the_white_noise_and_not_what_averages_out_or_drifts() {
        let sigma = 0.1 * DEG; // per sample at 100 Hz: 0.01 deg/sqrt(s)
        let want = sigma * 0.01f64.sqrt();
        let mut n = Normal(0x9E37_79B9_7F4A_7C15);
        let white = standstill(60.0, 0.0, |_| 0.02 + sigma * n.draw());
        let got = arw_of(&white, 0.0).unwrap();
        assert!(
            (got / want - 1.0).abs() < 0.15,
            "{} against {}",
            got / DEG,
            want / DEG
        );
        // read in steps of a fifth of the noise (dithered): the step's own part is left out
        let step = 0.2 * sigma;
        let mut n = Normal(7);
        let stepped = standstill(60.0, step, |_| 0.02 + sigma * n.draw());
        let got = arw_of(&stepped, step).unwrap();
        assert!((got / want - 1.0).abs() < 0.15, "{}", got / DEG);
        // the car shaking at idle (a 25 Hz swing of three times that spread) and a bias
        // drifting by 0.05 deg/s over the stop integrate to nothing a heading keeps
        let shake = standstill(30.0, 0.0, |k| {
            3.0 * sigma * (k as f64 * 0.5 * std::f64::consts::PI).sin()
        });
        // (counted as white noise, its spread would read 2.1 times `want`; what a block's
        // mean keeps of a swing falls as one over the block's samples)
        let got = arw_of(&shake, 0.0).unwrap();
        assert!(got < 0.5 * want, "{}", got / DEG);
        let drift = standstill(30.0, 0.0, |k| 0.05 * DEG * k as f64 / 3000.0);
        assert!(arw_of(&drift, 0.0).unwrap() < 0.05 * want);
        // a quiet sensor read in coarse steps toggles between two of them: that is the
        // step, not the sensor, and says nothing
        let coarse = 0.244 * DEG;
        let mut n = Normal(11);
        let toggling = standstill(30.0, coarse, |_| 0.5 * coarse + 0.01 * DEG * n.draw());
        assert!(toggling.variance().unwrap() > 0.2 * coarse * coarse);
        assert_eq!(toggling.white_noise(coarse), None);
    }

    #[test]
    fn a_gap_in_a_standstill_is_not_read_as_noise() {
        // two halves of white noise with a 3 s gap between them: the same estimate as
        // without the gap (no block difference spans it)
        let sigma = 0.1 * DEG;
        let mut n = Normal(3);
        let mut b = ZeroRateBatch::default();
        for k in 0..3000i64 {
            let t = 10_000 * k + if k >= 1500 { 3_000_000 } else { 0 };
            b.push(t, sigma * n.draw(), 0.0, 0.0);
        }
        // blocks of 51 samples (the first and the one 500 ms on), 29 to a half, and the
        // partial block before the gap dropped: 28 differences each side
        let (_, differences) = b.white_noise(0.0).unwrap();
        assert_eq!(differences, 2 * 28);
        let got = arw_of(&b, 0.0).unwrap();
        let want = sigma * 0.01f64.sqrt();
        assert!((got / want - 1.0).abs() < 0.15, "{}", got / DEG);
    }

    #[test]
    fn an_uncertain_heading_turns_the_long_axis_onto_the_short_one() {
        // 10 m x 0.2 m (1 sigma), the long axis at `phi_deg` from east
        let (major, minor) = (100.0, 0.04);
        let turned = |phi_deg: f64| {
            let (s, c) = f64::to_radians(phi_deg).sin_cos();
            let cov = [
                major * c * c + minor * s * s,
                (major - minor) * c * s,
                major * s * s + minor * c * c,
            ];
            (cov, c, s)
        };
        for (phi_deg, sigma_deg) in [
            (60.0, 0.5),
            (60.0, 3.0),
            (60.0, 10.0),
            (60.0, 40.0),
            (-35.0, 3.0),
            (0.0, 3.0),
            (90.0, 3.0),
            (135.0, 10.0),
        ] {
            let (cov, c, s) = turned(phi_deg);
            let sigma = f64::to_radians(sigma_deg);
            let extra = heading_spread(cov, sigma * sigma);
            let total = [cov[0] + extra[0], cov[1] + extra[1], cov[2] + extra[2]];
            // across the long axis: what the turned ellipse has there
            let (ae, an) = (-s, c);
            let across = ae * ae * total[0] + 2.0 * ae * an * total[1] + an * an * total[2];
            let want = turned_variance_across(major, minor, sigma);
            assert!(
                (across - want).abs() <= 1e-6 * want.max(1.0),
                "{phi_deg} / {sigma_deg} deg: {across} vs {want}"
            );
            // along it: unchanged (the spread only widens)
            let along = c * c * total[0] + 2.0 * c * s * total[1] + s * s * total[2];
            assert!((along - major).abs() < 1e-9, "{along}");
        }
        // a heading known to 0.5 deg adds (10 m x 0.0087)^2 = 0.0076 m^2: a 0.2 m axis
        // becomes 0.22 m; known to 3 deg it becomes 0.56 m
        let (cov, _, _) = turned(60.0);
        let small = heading_spread(cov, 0.5f64.to_radians().powi(2));
        assert!((small[0] + small[2] - 0.0076).abs() < 2e-4, "{small:?}");
        // no heading uncertainty, a circle, or a covariance that is not finite: nothing
        assert_eq!(heading_spread(cov, 0.0), [0.0; 3]);
        assert_eq!(heading_spread([4.0, 0.0, 4.0], 0.1), [0.0; 3]);
        assert_eq!(heading_spread([f64::NAN, 0.0, 1.0], 0.1), [0.0; 3]);
        assert_eq!(
            heading_spread(cov, f64::INFINITY).map(f64::is_finite),
            [true; 3]
        );
    }

    #[test]
    fn a_signal_of_uncertain_age_widens_the_fix_along_the_road_with_the_speed() {
        let (mut noise, _) = filter();
        let north_at = |speed: f64| CarThen {
            heading: 0.0,
            speed,
        };
        let along = |noise: &Noise, speed: f64| fix_noise(noise, north_at(speed))[(1, 1)];
        // the contract's sensors: no age, the speed changes nothing
        assert_eq!(along(&noise, 0.0), along(&noise, 20.0));
        // a car's signal 0.05 s old (1 sigma) at 17 m/s: 0.85 m more along the road
        noise.signal_age = 0.05;
        let extra = along(&noise, 17.0) - along(&noise, 0.0);
        assert!((extra - 0.85f64.powi(2)).abs() < 1e-12, "{extra}");
        // across the road (east, heading north) nothing changes
        assert_eq!(
            fix_noise(&noise, north_at(17.0))[(0, 0)],
            fix_noise(&noise, north_at(0.0))[(0, 0)]
        );
        // and an output is read the same way
        let out = reading_noise(&noise, 0.0, 17.0)[2] - reading_noise(&noise, 0.0, 0.0)[2];
        assert!((out - 0.85f64.powi(2)).abs() < 1e-12, "{out}");
    }

    #[test]
    fn the_fix_noise_is_the_error_area_turned_with_the_heading() {
        let (noise, _) = filter();
        // heading east: along the road = east, where the contract's pulse counter adds
        // its reading step (uniform over one pulse)
        let r = fix_noise(
            &noise,
            CarThen {
                heading: std::f64::consts::FRAC_PI_2,
                speed: 0.0,
            },
        );
        let step = (70.0f64 / 178.0).powi(2) / 12.0;
        assert!((r[(0, 0)] - 0.12f64.powi(2) - step).abs() < 1e-12);
        assert!((r[(1, 1)] - 0.30f64.powi(2)).abs() < 1e-12);
        assert!(r[(0, 1)].abs() < 1e-12);
        // the mean offset is behind the unit (negative: before it) along the heading
        let z = fix_point(&noise, [0.0, 0.0], 0.0);
        assert!((z[1] + 0.09).abs() < 1e-12 && z[0].abs() < 1e-12);
    }

    #[test]
    fn a_fix_pulls_the_position_by_the_ratio_of_the_variances() {
        let (noise, mut f) = filter();
        f.p[(E, E)] = 1.0;
        f.p[(N, N)] = 1.0;
        // heading north: the fix's east sigma is the lateral 0.3 m
        let north = CarThen {
            heading: 0.0,
            speed: 10.0,
        };
        let inn = fix(&noise, &f, [0.0, 0.0], [0.0, 0.0], [1.0, 0.0], north).unwrap();
        let dx = inn.apply(&mut f);
        let w = 1.0 / (1.0 + 0.09);
        assert!((dx[E] - w).abs() < 1e-9, "{}", dx[E]);
        assert!((f.p[(E, E)] - 0.09 * w).abs() < 1e-9);
        assert!((inn.nis - 1.0 / 1.09).abs() < 1e-9);
    }

    #[test]
    fn a_stop_measures_the_bias_and_corrects_the_heading_it_turned() {
        let (noise, mut f) = filter();
        // 60 s of driving: the heading is correlated with the bias
        for _ in 0..6000 {
            f.predict_turn(&noise, 0.01, 0.0, 0.0);
        }
        let mut b = ZeroRateBatch::default();
        let true_bias = 0.1f64.to_radians();
        for i in 0..500 {
            b.push(i * 10_000, true_bias, 0.0, noise.yaw_rate_step);
        }
        let inn = zero_rate(&noise, &f, &b, 5_000_000).unwrap();
        let dx = inn.apply(&mut f);
        assert!(
            (dx[BIAS] - true_bias).abs() < 0.01 * true_bias,
            "{}",
            dx[BIAS]
        );
        // the heading error the bias caused: 60 s x 0.1 deg/s = 6 deg (heading clockwise:
        // a positive bias turned the estimate too far left, the correction turns it right)
        assert!(
            (dx[PSI].to_degrees() - 6.0).abs() < 0.2,
            "{}",
            dx[PSI].to_degrees()
        );
        assert!(f.sigma(SCALE) > 0.0);
    }

    #[test]
    fn a_stop_read_in_coarse_steps_knows_the_bias_only_to_half_a_step() {
        // the RAV4's YAW_RATE reads in steps of 0.244 deg/s
        let (mut noise, f) = filter();
        noise.yaw_rate_step = 0.244f64.to_radians();
        let sigma_dps = |noise: &Noise, values: &dyn Fn(i64) -> f64| {
            let mut b = ZeroRateBatch::default();
            for i in 0..1000 {
                b.push(i * 10_000, values(i).to_radians(), 0.0, noise.yaw_rate_step);
            }
            zero_rate(noise, &f, &b, 10_000_000).unwrap().r[(0, 0)]
                .sqrt()
                .to_degrees()
        };
        // 10 s of one value: the true bias is anywhere within half a step of it, a
        // uniform error of 0.244 / sqrt(12) = 0.070 deg/s that no averaging removes
        // (a little more: this first observation may take the bias's variance from its
        // prior down to the step's, no further)
        let one_value = sigma_dps(&noise, &|_| 0.244);
        assert!((0.0704..0.072).contains(&one_value), "{one_value}");
        // readings that toggle between two steps are dithered: the mean is good to their
        // spread over sqrt(n), a few thousandths
        let toggling = sigma_dps(&noise, &|i| if i % 3 == 0 { 0.244 } else { 0.0 });
        assert!(toggling < 0.01, "{toggling}");
        // the contract's gyro (0.004 deg/s steps): the floor as before
        noise.yaw_rate_step = 0.004f64.to_radians();
        let fine = sigma_dps(&noise, &|_| 0.1);
        assert!((fine - 0.0023).abs() < 2e-4, "{fine}");
    }
}
