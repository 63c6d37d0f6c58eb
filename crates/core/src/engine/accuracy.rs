//! Known accuracy: the 95 % error radius reported in DR_STATUS.ErrorRadius.
//!
//! The position error of dead reckoning is driven by a handful of error sources, each
//! with a known 1-sigma size and a known way of turning into a position error:
//!
//! | source | sigma | position error it causes |
//! |---|---|---|
//! | beacon fix | lateral / longitudinal (paper sec. 4.4) | itself, in the lane frame |
//! | heading offset `d0` at the last boundary | `sigma_h0` | `d0 * J * D` (a rotation of the path) |
//! | zero-point bias `b` (mV) since the last boundary | stop or nominal sigma | `b/S * integral(tau * J dD)` |
//! | zero-point random walk | `q` mV/sqrt(s) | accumulated `q/S*sqrt(tau^3/3) * |dD|` |
//! | unpredicted zero-point drift rate `r` (mV/s, live only) | `zero_point_drift_sigma` | `r/S * integral(tau^2/2 * J dD)` |
//! | sensitivity error `e` (fraction) | nominal or calibrated sigma | `e * integral(psi * J dD)` |
//! | distance-per-pulse error `k` | `distance_scale_sigma` | `k * D` |
//!
//! where `D` is the displacement, `J` turns a vector by 90 degrees, `tau` the time and
//! `psi` the net turn since the last boundary. Each source is a random variable times a
//! known vector, so the covariance is the sum of `sigma^2 * g * g^T`; the vectors are
//! updated per distance step in O(1). A "boundary" is a stop measurement or a fix: the
//! heading error accumulated so far is folded into `sigma_h0` and the vectors restart.
//! Before the heading is aligned by two beacons the heading is unknown: the error can be
//! anything up to twice the displacement since the fix, and the radius says so.
//!
//! The 95 % radius of the resulting 2-D Gaussian is `sqrt(l1 + l2) * (1.96 - 0.23 * s2/s1)`
//! (exact at both ends: 1.96 sigma for a 1-D error, 2.45 sigma for a circular one).

use crate::config::AccuracyConfig;

const DEG: f64 = std::f64::consts::PI / 180.0;
/// Floor of the learnt drift-rate sigma (mV/s).
const MIN_DRIFT_RATE_MV_PER_S: f64 = 0.003;

/// A symmetric 2x2 covariance (east/north), m^2.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Cov {
    pub ee: f64,
    pub en: f64,
    pub nn: f64,
}

impl Cov {
    fn outer(g: [f64; 2], var: f64) -> Cov {
        Cov {
            ee: var * g[0] * g[0],
            en: var * g[0] * g[1],
            nn: var * g[1] * g[1],
        }
    }
    fn add(self, o: Cov) -> Cov {
        Cov {
            ee: self.ee + o.ee,
            en: self.en + o.en,
            nn: self.nn + o.nn,
        }
    }
    fn iso(var: f64) -> Cov {
        Cov {
            ee: var,
            en: 0.0,
            nn: var,
        }
    }
    /// Variance along the unit vector `u`.
    pub fn along(&self, u: [f64; 2]) -> f64 {
        self.ee * u[0] * u[0] + 2.0 * self.en * u[0] * u[1] + self.nn * u[1] * u[1]
    }
    /// Radius containing 95 % of a zero-mean Gaussian with this covariance.
    pub fn radius95(&self) -> f64 {
        let tr = (self.ee + self.nn).max(0.0);
        let half_diff = 0.5 * (self.ee - self.nn);
        let root = (half_diff * half_diff + self.en * self.en).sqrt();
        let l1 = (0.5 * tr + root).max(0.0);
        let l2 = (0.5 * tr - root).max(0.0);
        if l1 <= 0.0 {
            return 0.0;
        }
        let ratio = (l2 / l1).sqrt();
        (l1 + l2).sqrt() * (1.96 - 0.23 * ratio)
    }
}

/// Perpendicular of a displacement: the position change per radian of heading error.
fn perp(d: [f64; 2]) -> [f64; 2] {
    [d[1], -d[0]]
}

fn add2(a: &mut [f64; 2], b: [f64; 2], k: f64) {
    a[0] += k * b[0];
    a[1] += k * b[1];
}

/// The error state of the estimate. Cloned with the engine state, so a retrospective
/// re-integration recomputes it too.
#[derive(Debug, Clone, PartialEq)]
pub struct Accuracy {
    cfg: AccuracyConfig,
    /// Covariance frozen at earlier boundaries (starts as the fix error).
    carry: Cov,
    /// Heading-offset variance at the last boundary (rad^2); `None` = heading unknown.
    sigma_h0_sq: Option<f64>,
    g0: [f64; 2],
    gb: [f64; 2],
    gr: [f64; 2],
    gs: [f64; 2],
    gk: [f64; 2],
    rw_perp: f64,
    tau_s: f64,
    psi_rad: f64,
    /// Displacement since the last fix.
    disp: [f64; 2],
    /// Zero-point sigma (mV) in force now, and the random walk (mV/sqrt(s)).
    zero_sigma_mv: f64,
    random_walk: f64,
    /// Drift-rate sigma (mV/s) in force now: 0 while re-integrating between two stops.
    drift_rate: f64,
    /// The live drift-rate sigma, learnt from how far each stop's measurement was from the
    /// prediction (starts at the configured value).
    drift_rate_live: f64,
    /// Sensitivity sigma (fraction) and value (mV per deg/s).
    sens_sigma: f64,
    sens_mv_per_dps: f64,
    /// False until the first fix: no position at all.
    fixed: bool,
}

impl Accuracy {
    pub fn new(cfg: &AccuracyConfig, zero_sigma_mv: f64, sens_sigma: f64, sens: f64) -> Self {
        Self {
            cfg: cfg.clone(),
            carry: Cov::default(),
            sigma_h0_sq: None,
            g0: [0.0; 2],
            gb: [0.0; 2],
            gr: [0.0; 2],
            gs: [0.0; 2],
            gk: [0.0; 2],
            rw_perp: 0.0,
            tau_s: 0.0,
            psi_rad: 0.0,
            disp: [0.0; 2],
            zero_sigma_mv,
            random_walk: cfg.zero_point_random_walk_mv_per_sqrt_s,
            drift_rate: cfg.zero_point_drift_sigma_mv_per_s,
            drift_rate_live: cfg.zero_point_drift_sigma_mv_per_s,
            sens_sigma,
            sens_mv_per_dps: sens,
            fixed: false,
        }
    }

    /// Heading rate error (rad/s) per mV of zero-point error.
    fn rad_per_mv_s(&self) -> f64 {
        DEG / self.sens_mv_per_dps
    }

    /// Time passes (driving or standing): the zero-point terms grow with time.
    pub fn on_time(&mut self, dt_s: f64) {
        self.tau_s += dt_s.max(0.0);
    }

    /// The vehicle turned by `dpsi` (rad, signed) as integrated.
    pub fn on_turn(&mut self, dpsi: f64) {
        self.psi_rad += dpsi;
    }

    /// A distance step `d` (east, north metres).
    pub fn on_step(&mut self, d: [f64; 2]) {
        let j = perp(d);
        let ds = (d[0] * d[0] + d[1] * d[1]).sqrt();
        add2(&mut self.g0, j, 1.0);
        let k = self.tau_s * self.rad_per_mv_s();
        add2(&mut self.gb, j, k);
        add2(&mut self.gr, j, 0.5 * self.tau_s * k);
        add2(&mut self.gs, j, self.psi_rad);
        add2(&mut self.gk, d, 1.0);
        add2(&mut self.disp, d, 1.0);
        let rw_heading = self.random_walk * self.rad_per_mv_s() * (self.tau_s.powi(3) / 3.0).sqrt();
        self.rw_perp += rw_heading * ds;
    }

    /// Heading variance accumulated since the last boundary (rad^2), excluding `sigma_h0`.
    pub fn heading_growth_sq(&self) -> f64 {
        let (other, sensitivity) = self.heading_growth_sq_parts();
        other + sensitivity
    }

    /// [`Self::heading_growth_sq`] as (zero-point terms, sensitivity term).
    pub fn heading_growth_sq_parts(&self) -> (f64, f64) {
        let k = self.rad_per_mv_s();
        let bias = self.zero_sigma_mv * k * self.tau_s;
        let rw_sq = (self.random_walk * k).powi(2) * self.tau_s.powi(3) / 3.0;
        let sens = self.sens_sigma * self.psi_rad;
        let drift = self.drift_rate * k * 0.5 * self.tau_s * self.tau_s;
        (bias * bias + rw_sq + drift * drift, sens * sens)
    }

    /// Heading 1-sigma now (rad), `None` while the heading is unaligned.
    pub fn heading_sigma(&self) -> Option<f64> {
        self.sigma_h0_sq
            .map(|h0| (h0 + self.heading_growth_sq()).sqrt())
    }

    /// Covariance of everything except the heading offset `d0` (which a two-beacon
    /// alignment measures).
    pub fn cov_without_heading_offset(&self) -> Cov {
        self.cov_without_heading_offset_with_sensitivity(self.sens_sigma)
    }

    /// The same, as if the sensitivity since the last boundary had been known to
    /// `sens_sigma` (a loop calibrated it and the path is corrected with it).
    pub fn cov_without_heading_offset_with_sensitivity(&self, sens_sigma: f64) -> Cov {
        self.carry
            .add(Cov::outer(self.gb, self.zero_sigma_mv.powi(2)))
            .add(Cov::outer(self.gr, self.drift_rate.powi(2)))
            .add(Cov::outer(self.gs, sens_sigma.powi(2)))
            .add(Cov::outer(self.gk, self.cfg.distance_scale_sigma.powi(2)))
            .add(Cov::iso(0.5 * self.rw_perp * self.rw_perp))
    }

    pub fn cov(&self) -> Cov {
        let c = self.cov_without_heading_offset();
        match self.sigma_h0_sq {
            Some(h0) => c.add(Cov::outer(self.g0, h0)),
            None => c,
        }
    }

    /// The 95 % radius (m). Infinite before the first fix.
    pub fn radius95(&self) -> f64 {
        if !self.fixed {
            return f64::INFINITY;
        }
        match self.sigma_h0_sq {
            Some(_) => self.cov().radius95(),
            None => {
                let d = (self.disp[0].powi(2) + self.disp[1].powi(2)).sqrt();
                self.cov_without_heading_offset().radius95() + 2.0 * d
            }
        }
    }

    /// Fold the heading error grown since the last boundary into `sigma_h0` and freeze
    /// the position error so far into the carried covariance.
    fn boundary(&mut self) {
        self.carry = self.cov();
        let growth = self.heading_growth_sq();
        if let Some(h0) = self.sigma_h0_sq.as_mut() {
            *h0 += growth;
        }
        self.g0 = [0.0; 2];
        self.gb = [0.0; 2];
        self.gr = [0.0; 2];
        self.gs = [0.0; 2];
        self.rw_perp = 0.0;
        self.tau_s = 0.0;
        self.psi_rad = 0.0;
    }

    /// A zero point was measured at a stop; `bridged` when the interval before it was
    /// re-integrated with the interpolated zero point (smaller random-walk error).
    pub fn on_zero_point(&mut self, sigma_mv: f64) {
        self.boundary();
        self.zero_sigma_mv = sigma_mv;
    }

    /// A stop measured the zero point `error_mv` away from what was predicted `tau_s`
    /// after the previous stop: learn how well the drift is predicted (a slowly forgetting
    /// RMS of the rate error, floored: the warm-up drifts fast, a warm gyro slowly).
    pub fn on_prediction_error(&mut self, error_mv: f64, tau_s: f64) {
        if tau_s.is_nan() || tau_s <= 5.0 || !error_mv.is_finite() {
            return;
        }
        // the random walk explains part of any error (its variance q^2 tau); the rest is drift
        let q = self.cfg.zero_point_random_walk_mv_per_sqrt_s;
        let rate_sq = (error_mv * error_mv - q * q * tau_s).max(0.0) / (tau_s * tau_s);
        let var = 0.7 * self.drift_rate_live.powi(2) + 0.3 * rate_sq;
        self.drift_rate_live = var.sqrt().max(MIN_DRIFT_RATE_MV_PER_S);
        self.drift_rate = self.drift_rate_live;
    }

    /// Re-integration mode: the zero point is interpolated between two measurements, so
    /// the random walk is pinned at both ends (a Brownian bridge has half the spread).
    pub fn set_bridged(&mut self, bridged: bool) {
        self.random_walk = if bridged {
            0.5 * self.cfg.zero_point_random_walk_mv_per_sqrt_s
        } else {
            self.cfg.zero_point_random_walk_mv_per_sqrt_s
        };
        // the interpolation knows the drift between the two stops
        self.drift_rate = if bridged { 0.0 } else { self.drift_rate_live };
    }

    /// A loop calibrated the sensitivity and removed the heading error the old one caused:
    /// that part of the heading growth goes, the rest (zero point, alignment) stays.
    pub fn on_sensitivity_calibrated(&mut self, sens: f64, sigma: f64) {
        self.psi_rad = 0.0;
        self.gs = [0.0; 2];
        self.on_sensitivity(sens, sigma);
    }

    /// Sensitivity changed (value and 1-sigma fraction).
    pub fn on_sensitivity(&mut self, sens: f64, sigma: f64) {
        self.boundary();
        self.sens_mv_per_dps = sens;
        self.sens_sigma = sigma;
    }

    /// A beacon fix at heading `heading_cw` (rad): the position error restarts as the
    /// fix error in the lane frame.
    pub fn on_fix(&mut self, heading_cw: f64) {
        self.boundary();
        let (s, c) = heading_cw.sin_cos();
        let along = [s, c];
        let across = [c, -s];
        self.carry = Cov::outer(across, self.cfg.fix_lateral_sigma_m.powi(2))
            .add(Cov::outer(along, self.cfg.fix_longitudinal_sigma_m.powi(2)));
        self.gk = [0.0; 2];
        self.disp = [0.0; 2];
        self.fixed = true;
    }

    /// Lateral 1-sigma of a beacon fix (m).
    pub fn fix_lateral_sigma(&self) -> f64 {
        self.cfg.fix_lateral_sigma_m
    }

    /// The heading became known with 1-sigma `sigma` (rad).
    pub fn set_heading_sigma(&mut self, sigma: f64) {
        self.boundary();
        self.sigma_h0_sq = Some(sigma * sigma);
    }

    /// Heading unknown again (e.g. a re-anchor after inconsistent fixes).
    pub fn forget_heading(&mut self) {
        self.sigma_h0_sq = None;
    }

    /// No position any more.
    pub fn forget_position(&mut self) {
        self.fixed = false;
        self.sigma_h0_sq = None;
    }

    /// Restart from a known 95 % radius (a restored position).
    pub fn restart_from_radius(&mut self, radius_m: f64, heading_known: bool, heading_sigma: f64) {
        self.boundary();
        let sigma = (radius_m / 2.45).max(0.0);
        self.carry = Cov::iso(sigma * sigma);
        self.gk = [0.0; 2];
        self.disp = [0.0; 2];
        self.fixed = true;
        self.sigma_h0_sq = heading_known.then_some(heading_sigma * heading_sigma);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn acc() -> Accuracy {
        let mut a = Accuracy::new(&AccuracyConfig::default(), 0.15, 0.002, 24.434);
        a.on_fix(0.0);
        a
    }

    #[test]
    fn radius_of_a_1d_and_a_circular_gaussian() {
        let one_d = Cov {
            ee: 1.0,
            en: 0.0,
            nn: 0.0,
        };
        assert!((one_d.radius95() - 1.96).abs() < 1e-9);
        let circ = Cov::iso(1.0);
        assert!((circ.radius95() - 2.4477).abs() < 0.01);
    }

    #[test]
    fn radius_right_after_a_fix_is_the_fix_error() {
        let a = acc();
        let r = a.radius95();
        // lateral 0.30 m dominates: about 2 sigma of it
        assert!(r > 0.55 && r < 0.8, "{r}");
    }

    #[test]
    fn unaligned_heading_grows_as_twice_the_displacement() {
        let mut a = acc();
        for _ in 0..100 {
            a.on_time(0.1);
            a.on_step([0.0, 1.0]);
        }
        let r = a.radius95();
        assert!(r > 200.0 && r < 201.5, "{r}");
    }

    #[test]
    fn aligned_heading_error_rotates_the_path() {
        let mut a = acc();
        a.set_heading_sigma(0.002);
        for _ in 0..1000 {
            a.on_time(0.02); // 50 m/s: 20 s, so the zero-point terms stay small
            a.on_step([0.0, 1.0]);
        }
        // 1 km at 2 mrad = 2 m (1 sigma), across the path; plus the random walk and bias
        let c = a.cov();
        // across the path (east) more than along it (distance scale, random walk)
        assert!(c.ee > c.nn * 1.5, "error should be across the path: {c:?}");
        let r = a.radius95();
        assert!(r > 1.96 * 2.0 && r < 20.0, "{r}");
    }

    #[test]
    fn driving_a_loop_back_to_the_start_shrinks_the_heading_offset_term() {
        // a constant heading offset rotates the path about the fix: back at the start the
        // offset causes no error.
        let mut a = acc();
        a.set_heading_sigma(0.01);
        let n = 400;
        for i in 0..n {
            let h = i as f64 / n as f64 * std::f64::consts::TAU;
            a.on_step([h.sin() * 1.0, h.cos() * 1.0]);
        }
        assert!(a.g0[0].hypot(a.g0[1]) < 1e-6);
    }
}
