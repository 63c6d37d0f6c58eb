//! The filter's state and its propagation.
//!
//! An error-state Kalman filter: the nominal trajectory ([`super::kinematics`]) and the
//! nominal [`Calibration`] are dead-reckoned from the sensors; the filter keeps the
//! covariance `P` of their errors
//!
//! | index | error state | unit |
//! |---|---|---|
//! | [`E`], [`N`] | position east, north | m |
//! | [`PSI`] | heading (clockwise) | rad |
//! | [`BIAS`] | yaw-rate bias | rad/s |
//! | [`DRIFT`] | bias drift rate | rad/s^2 |
//! | [`TEMP`] | bias temperature coefficient (a yaw rate from wheel speeds: bias per m/s of speed) | rad/s/degC (rad/m) |
//! | [`SCALE`] | yaw-rate scale error | 1 |
//! | [`ODO`] | odometer scale error | 1 |
//!
//! and propagates it with each sensor step. The yaw-rate sensor model is
//! `measured = (1 + scale) x true + bias + temp_coeff x (T - T_ref) + white noise` (for a
//! yaw rate from two wheels' speeds `T - T_ref` is the signed speed: unequal tyres read a
//! turn proportional to it; [`super::Kinematics::regressor`]), the
//! bias an integrated random walk (`d bias/dt = drift`, both with white noise); the
//! odometer `true distance = (1 + odo) x measured + white noise`.
//!
//! Linearised per step (`x' = F x + w`, `Q = E[w w^T]`):
//! - a moving yaw step of `dt` at true rate `w`: `psi' = psi + dt/(1+s) (bias + dT temp +
//!   w scale)`, `bias' = bias + dt drift`; `Q`: angle random walk and the reading's
//!   rounding (`step^2 / 12` per sample, times `dt^2`) on `psi`, random walks on `bias`,
//!   `drift`, `scale`;
//! - a standing yaw step: only the calibration drifts (the heading is frozen);
//! - an odometer step of true length `d` at heading `h`: `e' = e + d cos(h) psi + m sin(h)
//!   odo`, `n' = n - d sin(h) psi + m cos(h) odo` (`m` the measured length); `Q`:
//!   along- and cross-track white noise and the odometer-scale random walk, per metre.
//!
//! Each `F` is the identity plus one or two sparse rows, so `P <- F P F^T + Q` is done as
//! rank-one "shears" in O(n^2) without building `F` (no allocation per step; fixed-size
//! `nalgebra` matrices). The same shears accumulate the transition matrix between the
//! smoother's nodes ([`NodeLog`]).

use super::kinematics::Step;
use super::noise::Noise;
use nalgebra::{SMatrix, SVector};

pub const DIM: usize = 8;
pub const E: usize = 0;
pub const N: usize = 1;
pub const PSI: usize = 2;
pub const BIAS: usize = 3;
pub const DRIFT: usize = 4;
pub const TEMP: usize = 5;
pub const SCALE: usize = 6;
pub const ODO: usize = 7;

pub type Vector = SVector<f64, DIM>;
pub type Matrix = SMatrix<f64, DIM, DIM>;

/// Smallest variance kept on the diagonal (in each state's unit squared): keeps `P`
/// positive definite when a state is pinned (a reset pose, a calibration state the
/// configuration does not learn), so the smoother can always solve with it.
pub const VARIANCE_FLOOR: f64 = 1e-18;

/// The nominal calibration of the sensors (the part of the nominal state that the
/// kinematics does not carry).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Yaw-rate bias (rad/s, in measured units).
    pub bias: f64,
    /// Its drift rate (rad/s^2).
    pub drift: f64,
    /// Temperature coefficient of the bias (rad/s per degC).
    pub temp_coeff: f64,
    /// Yaw-rate scale error: measured = (1 + scale) x true.
    pub scale: f64,
    /// Odometer scale error: true = (1 + odo_scale) x measured.
    pub odo_scale: f64,
    /// The temperature the bias refers to (the first one seen; None without a sensor
    /// temperature).
    pub temp_ref: Option<f64>,
}

impl Calibration {
    /// The nominal calibration: no bias, the prior temperature coefficient, no scale errors.
    pub fn nominal(temp_coeff: f64) -> Self {
        Self {
            bias: 0.0,
            drift: 0.0,
            temp_coeff,
            scale: 0.0,
            odo_scale: 0.0,
            temp_ref: None,
        }
    }

    /// Temperature difference from the reference (0 without a temperature).
    pub fn dtemp(&self, temperature: Option<f64>) -> f64 {
        match (temperature, self.temp_ref) {
            (Some(t), Some(r)) => t - r,
            _ => 0.0,
        }
    }

    /// The true yaw rate (rad/s) of a measured one.
    pub fn true_rate(&self, measured: f64, dtemp: f64) -> f64 {
        (measured - self.bias - self.temp_coeff * dtemp) / (1.0 + self.scale)
    }

    /// The bias the sensor has now at `dtemp` (rad/s), temperature term included.
    pub fn total_bias(&self, dtemp: f64) -> f64 {
        self.bias + self.temp_coeff * dtemp
    }

    /// Add an error-state correction.
    pub fn inject(&mut self, dx: &Vector) {
        self.bias += dx[BIAS];
        self.drift += dx[DRIFT];
        self.temp_coeff += dx[TEMP];
        self.scale += dx[SCALE];
        self.odo_scale += dx[ODO];
    }

    /// The calibration `dx` moves this one to.
    pub fn injected(&self, dx: &Vector) -> Self {
        let mut c = *self;
        c.inject(dx);
        c
    }

    /// Linear interpolation between two calibrations (`w` = 0: `self`).
    pub fn lerp(&self, other: &Calibration, w: f64) -> Calibration {
        let l = |a: f64, b: f64| a + (b - a) * w;
        Calibration {
            bias: l(self.bias, other.bias),
            drift: l(self.drift, other.drift),
            temp_coeff: l(self.temp_coeff, other.temp_coeff),
            scale: l(self.scale, other.scale),
            odo_scale: l(self.odo_scale, other.odo_scale),
            temp_ref: self.temp_ref.or(other.temp_ref),
        }
    }
}

/// `M <- (I + e_i a^T) M (I + a e_i^T)` for a sparse row `a` (without entry `i`): the
/// covariance after a transition whose row `i` is the identity's plus `a`.
#[inline]
fn shear<const K: usize>(p: &mut Matrix, i: usize, a: &[(usize, f64); K]) {
    // the matrix's columns (nalgebra stores it column by column)
    let cols = &mut p.data.0;
    // w = P a
    let mut w = [0.0; DIM];
    for &(j, aj) in a {
        for (wr, pr) in w.iter_mut().zip(&cols[j]) {
            *wr += pr * aj;
        }
    }
    let awa: f64 = a.iter().map(|&(j, aj)| aj * w[j]).sum();
    // row i and column i (P is symmetric, so is the result)
    for (r, &wr) in w.iter().enumerate() {
        cols[r][i] += wr;
    }
    for (pr, &wr) in cols[i].iter_mut().zip(&w) {
        *pr += wr;
    }
    cols[i][i] += awa;
}

/// `v <- (I + e_i a^T) v`: the same transition applied to a vector (the error mean).
#[inline]
fn shear_vec<const K: usize>(v: &mut Vector, i: usize, a: &[(usize, f64); K]) {
    v[i] += a.iter().map(|&(j, aj)| aj * v[j]).sum::<f64>();
}

/// `Phi <- (I + e_i a^T) Phi`: the same transition, accumulated.
#[inline]
fn shear_left<const K: usize>(phi: &mut Matrix, i: usize, a: &[(usize, f64); K]) {
    for col in phi.data.0.iter_mut() {
        col[i] += a.iter().map(|&(j, aj)| aj * col[j]).sum::<f64>();
    }
}

/// The covariance, the nominal calibration and the smoother's record of both.
#[derive(Debug, Clone, PartialEq)]
pub struct Filter {
    pub cal: Calibration,
    pub p: Matrix,
    pub log: NodeLog,
    /// The states observations may correct. A state not learnt is a "consider" state
    /// (Schmidt-Kalman): its uncertainty is carried in `P` and widens everything it
    /// affects, but no update moves it (the uncorrected baseline: the gyro's zero point and
    /// sensitivity stay nominal, and the covariance stays honest about it).
    pub learn: [bool; DIM],
    /// The mean of the error state. Zero in the running filter (every correction is put
    /// into the nominal state at once); the smoother's re-linearised pass carries the
    /// difference between the prior and its linearisation point here
    /// (`super::smoother::rerun`).
    pub dx: Vector,
}

impl Filter {
    /// The prior: the nominal calibration with the configured uncertainties; the pose
    /// unknown until the first fix resets it.
    pub fn new(cal: Calibration, noise: &Noise) -> Self {
        let mut p = Matrix::zeros();
        p[(E, E)] = VARIANCE_FLOOR;
        p[(N, N)] = VARIANCE_FLOOR;
        p[(PSI, PSI)] = VARIANCE_FLOOR;
        p[(BIAS, BIAS)] = noise.bias0.powi(2);
        p[(DRIFT, DRIFT)] = noise.drift0.powi(2);
        p[(TEMP, TEMP)] = noise.temp_coeff0.powi(2);
        p[(SCALE, SCALE)] = noise.scale0.powi(2);
        p[(ODO, ODO)] = noise.odo_scale0.powi(2);
        for i in 0..DIM {
            p[(i, i)] = p[(i, i)].max(VARIANCE_FLOOR);
        }
        Self {
            cal,
            p,
            log: NodeLog::default(),
            learn: [true; DIM],
            dx: Vector::zeros(),
        }
    }

    /// The transition `I + e_i a^T` (`a`: the few states row `i` depends on, a constant
    /// number of them, so that the loops unroll) applied to the covariance, the smoother's
    /// accumulated transition and the error mean.
    #[inline]
    fn apply<const K: usize>(&mut self, i: usize, a: &[(usize, f64); K]) {
        shear(&mut self.p, i, a);
        shear_left(&mut self.log.phi, i, a);
        shear_vec(&mut self.dx, i, a);
    }

    /// A moving yaw step: `dt` s at true rate `rate` (rad/s ccw), `dtemp` degC from the
    /// reference.
    pub fn predict_turn(&mut self, noise: &Noise, dt: f64, rate: f64, dtemp: f64) {
        let g = dt / (1.0 + self.cal.scale);
        self.apply(PSI, &[(BIAS, g), (TEMP, g * dtemp), (SCALE, g * rate)]);
        // the sensor's white noise, and the reading's step: each sample is off by a
        // rounding error uniform over one step (`q^2 / 12`), independent while the rate
        // varies (a constant part is the bias's), turning the heading by it times `dt`
        let q = noise.yaw_rate_step;
        self.p[(PSI, PSI)] += noise.arw.powi(2) * dt + q * q / 12.0 * g * g;
        self.predict_calibration(noise, dt);
    }

    /// A standing yaw step: the heading is frozen; only the calibration drifts.
    pub fn predict_idle(&mut self, noise: &Noise, dt: f64) {
        self.predict_calibration(noise, dt);
    }

    fn predict_calibration(&mut self, noise: &Noise, dt: f64) {
        self.apply(BIAS, &[(DRIFT, dt)]);
        self.p[(BIAS, BIAS)] += noise.bias_rw.powi(2) * dt;
        self.p[(DRIFT, DRIFT)] += noise.drift_rw.powi(2) * dt;
        self.p[(SCALE, SCALE)] += noise.scale_rw.powi(2) * dt;
        self.cal.bias += self.cal.drift * dt;
    }

    /// An odometer step of `measured` m (true `distance`) at the heading whose sine and
    /// cosine are `(s, c)`, after the heading's unseen turn (where the gyro was silent) and
    /// with the distance the odometer did not see ([`Step`]).
    pub fn predict_step(&mut self, noise: &Noise, step: &Step) {
        let Step {
            measured,
            distance,
            heading_sin_cos: (s, c),
            unseen_m,
            unseen_turn_var,
        } = *step;
        self.predict_unseen_turn(unseen_turn_var);
        self.apply(E, &[(PSI, distance * c), (ODO, measured * s)]);
        self.apply(N, &[(PSI, -distance * s), (ODO, measured * c)]);
        let len = distance.abs();
        let (qa, qc) = (noise.along.powi(2) * len, noise.cross.powi(2) * len);
        // along u = (s, c), across v = (c, -s)
        self.p[(E, E)] += qa * s * s + qc * c * c;
        self.p[(N, N)] += qa * c * c + qc * s * s;
        self.p[(E, N)] += (qa - qc) * s * c;
        self.p[(N, E)] += (qa - qc) * s * c;
        self.p[(ODO, ODO)] += noise.odo_scale_rw.powi(2) * len;
        // a distance the odometer did not see, in any direction
        self.p[(E, E)] += unseen_m * unseen_m;
        self.p[(N, N)] += unseen_m * unseen_m;
    }

    /// A turn the gyro did not see (it was silent): the heading's variance grows by `var`
    /// (rad^2; [`Step::unseen_turn_var`], [`super::kinematics::YawStep::Gap`]).
    pub fn predict_unseen_turn(&mut self, var: f64) {
        self.p[(PSI, PSI)] += var;
    }

    /// Forget the pose: position known to `r` (the fix noise), heading exactly in a frame of
    /// its own (the unaligned frame), no correlation with the calibration.
    pub fn reset_pose(&mut self, r: &SMatrix<f64, 2, 2>) {
        for i in [E, N, PSI] {
            for j in 0..DIM {
                self.p[(i, j)] = 0.0;
                self.p[(j, i)] = 0.0;
            }
        }
        self.p[(E, E)] = r[(0, 0)].max(VARIANCE_FLOOR);
        self.p[(E, N)] = r[(0, 1)];
        self.p[(N, E)] = r[(1, 0)];
        self.p[(N, N)] = r[(1, 1)].max(VARIANCE_FLOOR);
        self.p[(PSI, PSI)] = VARIANCE_FLOOR;
    }

    /// State `i` uncorrelated with the others, with variance `var` (a prior restored).
    pub fn reset_state(&mut self, i: usize, var: f64) {
        for j in 0..DIM {
            self.p[(i, j)] = 0.0;
            self.p[(j, i)] = 0.0;
        }
        self.p[(i, i)] = var.max(VARIANCE_FLOOR);
    }

    /// Keep `P` symmetric and its diagonal at or above the floor.
    pub fn tidy(&mut self) {
        self.p = (self.p + self.p.transpose()) * 0.5;
        for i in 0..DIM {
            // NaN included
            if self.p[(i, i)].is_nan() || self.p[(i, i)] < VARIANCE_FLOOR {
                self.p[(i, i)] = VARIANCE_FLOOR;
            }
        }
    }

    pub fn sigma(&self, i: usize) -> f64 {
        self.p[(i, i)].max(0.0).sqrt()
    }

    /// 1 sigma of the total bias `bias + temp_coeff x dtemp` (rad/s): the bias state and the
    /// temperature coefficient are learnt together and their errors are correlated, so the
    /// bias at the current temperature is known better (or worse) than either alone.
    pub fn total_bias_sigma(&self, dtemp: f64) -> f64 {
        let v = self.p[(BIAS, BIAS)]
            + 2.0 * dtemp * self.p[(BIAS, TEMP)]
            + dtemp * dtemp * self.p[(TEMP, TEMP)];
        v.max(0.0).sqrt()
    }
}

/// `p` in a frame turned counter-clockwise by `theta` (rad) about a point, with the turn
/// itself known only to `var` (rad^2): the position's rows and columns turned, and an
/// error `d` of the turn moving the heading (clockwise from north) by `-d` and the
/// position, `lever` (m) from the point in the new frame, by `d` about it.
pub fn turned_covariance(p: &Matrix, theta: f64, lever: [f64; 2], var: f64) -> Matrix {
    let mut g = Vector::zeros();
    g[E] = -lever[1];
    g[N] = lever[0];
    g[PSI] = -1.0;
    turned(p, theta) + g * g.transpose() * var
}

/// `p` (a covariance, or a derivative of one) with its position rows and columns turned
/// counter-clockwise by `theta` (rad): `J p J^T`.
pub fn turned(p: &Matrix, theta: f64) -> Matrix {
    let (s, c) = theta.sin_cos();
    let mut j = Matrix::identity();
    j[(E, E)] = c;
    j[(E, N)] = -s;
    j[(N, E)] = s;
    j[(N, N)] = c;
    j * p * j.transpose()
}

/// One node of the smoother's record: the filter at `t_us` and the transition to the next.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub t_us: i64,
    pub cal: Calibration,
    /// The error means at the node, filtered and predicted (before an observation at the
    /// node), relative to its `cal` and the trajectory's pose there: zero in the running
    /// filter but at an observation inside a stretch (the prediction was `-u` from the
    /// corrected nominal); the estimate's offset from the linearisation point in a
    /// re-linearised pass.
    pub dx: Vector,
    pub dx_pred: Vector,
    /// Filtered covariance at the node.
    pub p: Matrix,
    /// Transition to the next node, and the covariance predicted there (before any update
    /// at it).
    pub phi: Matrix,
    pub p_next: Matrix,
}

/// The filter's states since the start of the buffered stretch, one node every
/// `interval_us` (and one at the stretch's end), for the fixed-interval smoother.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeLog {
    nodes: Vec<Node>,
    /// Transition accumulated since the last node.
    phi: Matrix,
    interval_us: i64,
    max_nodes: usize,
}

impl Default for NodeLog {
    fn default() -> Self {
        Self {
            nodes: Vec::new(),
            phi: Matrix::identity(),
            interval_us: 1_000_000,
            max_nodes: 1,
        }
    }
}

impl NodeLog {
    pub fn configure(&mut self, interval_us: i64, max_nodes: usize) {
        self.interval_us = interval_us.max(1);
        self.max_nodes = max_nodes.max(2);
    }

    /// Scale every recorded covariance by `factor` (covariance matching after an
    /// improbable innovation: the whole stretch was too confident).
    pub fn inflate(&mut self, factor: f64) {
        for n in &mut self.nodes {
            n.p *= factor;
            n.p_next *= factor;
        }
    }

    /// An observation was applied at the last node (closed before it): the node holds the
    /// filtered covariance `p` and, relative to its new reference `cal`, the filtered mean
    /// `dx_after` and the predicted one (`dx_before - delta`, the correction `delta` having
    /// moved the reference by its calibration part).
    pub fn settle_last(
        &mut self,
        p: &Matrix,
        delta: &Vector,
        dx_before: &Vector,
        cal: &Calibration,
    ) {
        if let Some(n) = self.nodes.last_mut() {
            n.p = *p;
            n.dx_pred = dx_before - delta;
            n.dx = Vector::zeros();
            n.cal = *cal;
            n.cal.inject(delta);
        }
    }

    /// An empty log with the same interval and bound.
    pub fn empty_like(&self) -> Self {
        Self {
            nodes: Vec::new(),
            phi: Matrix::identity(),
            ..*self
        }
    }

    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    pub fn is_full(&self) -> bool {
        self.nodes.len() >= self.max_nodes
    }
}

impl Filter {
    /// Start a new stretch at `t_us` with the filter as it is now.
    pub fn start_stretch(&mut self, t_us: i64) {
        self.log.nodes.clear();
        self.log.phi = Matrix::identity();
        self.log.nodes.push(Node {
            t_us,
            cal: self.cal,
            dx: self.dx,
            dx_pred: self.dx,
            p: self.p,
            phi: Matrix::identity(),
            p_next: self.p,
        });
    }

    /// A node at `t_us` if the interval has passed since the last one (and the log has
    /// room: a full log stops recording until the engine restarts the stretch).
    pub fn record(&mut self, t_us: i64) {
        let due = self
            .log
            .nodes
            .last()
            .is_some_and(|n| t_us - n.t_us >= self.log.interval_us);
        if due && !self.log.is_full() {
            self.close_node(t_us);
        }
    }

    /// Close the interval at `t_us` (the predicted covariance there is `P` now) and open a
    /// node with the filter as it is.
    pub fn close_node(&mut self, t_us: i64) {
        let p = self.p;
        if let Some(last) = self.log.nodes.last_mut() {
            last.phi = self.log.phi;
            last.p_next = p;
        }
        self.log.phi = Matrix::identity();
        self.log.nodes.push(Node {
            t_us,
            cal: self.cal,
            dx: self.dx,
            dx_pred: self.dx,
            p,
            phi: Matrix::identity(),
            p_next: p,
        });
    }
}

impl Filter {
    /// How the covariance now depends on the bias random walk: `dP / d(q^2)` at `t_us`
    /// (`q` the walk's density, rad/s/sqrt(s)), from `d0`, the same at the stretch's start,
    /// carried through its nodes. `P` is linear in `q^2` between updates (`P' = F P F^T +
    /// q^2 dt e e^T` for the bias's unit vector `e`), so `D' = F D F^T + dt e e^T`, each
    /// interval's walk by the trapezoid rule (`(Phi E Phi^T + E) dt / 2`); an update leaves
    /// `D+ = M D M^T` with `M = I - K H = P+ (P-)^-1` in the rows of the learnt states (those
    /// of a consider state stay zero), read from the node's covariances (a node without an
    /// update has `P+ = P-`). With it a fix tells how fast the bias really
    /// walked ([`super::noise::BiasWalkMatch::add_fix`]), and a stop too. Cost: a few 8 x 8
    /// products per node of the stretch, at a fix, a stop's batch or a new stretch only.
    pub fn walk_sensitivity(&self, d0: &Matrix, t_us: i64) -> Matrix {
        // Nodes close every interval while inputs arrive; the filter walks over all of a
        // longer one too (a silence: the yaw rate's gap; a full log), at its end or in
        // its steps.
        let walk = |d: &mut Matrix, phi: &Matrix, dt: f64| {
            if !(dt.is_finite() && dt > 0.0) {
                return;
            }
            let c = phi.column(BIAS);
            let mut e = c * c.transpose();
            e[(BIAS, BIAS)] += 1.0;
            *d = phi * *d * phi.transpose() + e * (0.5 * dt);
        };
        let nodes = &self.log.nodes;
        let mut d = *d0;
        for (k, n) in nodes.iter().enumerate() {
            match nodes.get(k + 1) {
                Some(next) => {
                    walk(&mut d, &n.phi, (next.t_us - n.t_us) as f64 * 1e-6);
                    if next.p != n.p_next {
                        d = through_update(&n.p_next, &next.p, &d).unwrap_or(d);
                        // a state not learnt has no gain: its rows of `M` are the
                        // identity's, not those of `P+ (P-)^-1`, and the walk never
                        // reaches it (its rows of `D` stay zero, as the transitions
                        // keep them)
                        for (i, _) in self.learn.iter().enumerate().filter(|(_, l)| !**l) {
                            d.row_mut(i).fill(0.0);
                            d.column_mut(i).fill(0.0);
                        }
                    }
                }
                // the interval still open
                None => walk(&mut d, &self.log.phi, (t_us - n.t_us) as f64 * 1e-6),
            }
        }
        d
    }
}

/// `A^-1 B` for a symmetric positive definite `A`, by Cholesky on `D A D` with `D` the
/// inverse square roots of `A`'s diagonal: the states' units differ by many orders of
/// magnitude (m^2 against (rad/s^2)^2), their correlations do not. (The smoother's gains,
/// `B` a vector; [`through_update`], a matrix.)
pub fn solve_scaled<const C: usize>(
    a: &Matrix,
    b: &SMatrix<f64, DIM, C>,
) -> Option<SMatrix<f64, DIM, C>> {
    let mut d = Vector::zeros();
    for i in 0..DIM {
        let v = a[(i, i)];
        if !v.is_finite() || v <= 0.0 {
            return None;
        }
        d[i] = 1.0 / v.sqrt();
    }
    let scaled = Matrix::from_fn(|r, c| a[(r, c)] * d[r] * d[c]);
    let chol = scaled.cholesky()?;
    let scale = Matrix::from_diagonal(&d);
    Some(scale * chol.solve(&(scale * b)))
}

/// `M D M^T` for the update that took the covariance from `prior` to `post`, `M = post
/// prior^-1`; `None` where `prior` cannot be factored.
fn through_update(prior: &Matrix, post: &Matrix, d: &Matrix) -> Option<Matrix> {
    // prior^-1 d prior^-1 (d symmetric): B = prior^-1 d, then prior^-1 B^T
    let b = solve_scaled(prior, d)?;
    let x = solve_scaled(prior, &b.transpose())?;
    let out = post * x * post.transpose();
    out.iter()
        .all(|v| v.is_finite())
        .then(|| (out + out.transpose()) * 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    /// Turning the frame a quarter turn counter-clockwise swaps the position's east and
    /// north variances; the turn's own uncertainty moves the heading one for one and a
    /// position 100 m north of the point 100 m per radian westwards, correlated with it.
    #[test]
    fn a_covariance_turned_with_its_frame() {
        let mut p = Matrix::zeros();
        p[(E, E)] = 4.0;
        p[(N, N)] = 1.0;
        p[(PSI, PSI)] = 1e-6;
        p[(BIAS, BIAS)] = 1e-8;
        p[(PSI, BIAS)] = 5e-8;
        p[(BIAS, PSI)] = 5e-8;
        let var = 0.01;
        // the position after the turn: 100 m north of the point
        let t = turned_covariance(&p, std::f64::consts::FRAC_PI_2, [0.0, 100.0], var);
        assert!(
            (t[(E, E)] - (1.0 + 1e4 * var)).abs() < 1e-9,
            "{}",
            t[(E, E)]
        );
        assert!((t[(N, N)] - 4.0).abs() < 1e-9);
        assert!(t[(E, N)].abs() < 1e-9);
        assert!((t[(PSI, PSI)] - (1e-6 + var)).abs() < 1e-15);
        // a turn d ccw moves the point 100 m north by -100 d east and the heading by -d
        assert!((t[(E, PSI)] - 100.0 * var).abs() < 1e-9);
        // the heading's correlation with the bias, from before the turn, stays
        assert_eq!(t[(PSI, BIAS)], 5e-8);
        assert_eq!(t[(BIAS, BIAS)], 1e-8);
        assert_eq!(t, t.transpose());
    }

    /// ... and at any angle it is the exact turn's covariance to first order: with a full
    /// covariance, a turn of 0.7 rad about a point 60 m east and 30 m south of the car,
    /// `J P J^T + g var g^T` with `J` and `g` central differences of the turn itself.
    #[test]
    fn a_covariance_turned_is_the_turn_s_first_order_covariance() {
        let mut a = Matrix::zeros();
        for i in 0..DIM {
            for j in 0..DIM {
                a[(i, j)] = ((i * 7 + j * 3) % 11) as f64 * 0.1 - 0.5;
            }
        }
        let p = a * a.transpose() + Matrix::identity() * 0.5;
        let (theta, var) = (0.7, 0.02);
        let (x0, pivot) = ([100.0, 50.0, 0.3], [160.0, 20.0]);
        // the exact turn of the pose (east, north, heading) by theta + d about the pivot
        let turn = |x: [f64; 3], d: f64| {
            let q = crate::engine::beacons::rotate([x[0] - pivot[0], x[1] - pivot[1]], theta + d);
            [pivot[0] + q[0], pivot[1] + q[1], x[2] - theta - d]
        };
        let h = 1e-6;
        let mut j = Matrix::identity();
        for (c, state) in [E, N, PSI].into_iter().enumerate() {
            let (mut plus, mut minus) = (x0, x0);
            plus[c] += h;
            minus[c] -= h;
            let (tp, tm) = (turn(plus, 0.0), turn(minus, 0.0));
            for (r, row) in [E, N, PSI].into_iter().enumerate() {
                j[(row, state)] = (tp[r] - tm[r]) / (2.0 * h);
            }
        }
        let (tp, tm) = (turn(x0, h), turn(x0, -h));
        let mut g = Vector::zeros();
        for (r, row) in [E, N, PSI].into_iter().enumerate() {
            g[row] = (tp[r] - tm[r]) / (2.0 * h);
        }
        let expected = j * p * j.transpose() + g * g.transpose() * var;
        let t0 = turn(x0, 0.0);
        let lever = [t0[0] - pivot[0], t0[1] - pivot[1]];
        let got = turned_covariance(&p, theta, lever, var);
        let scale = expected.abs().max();
        assert!(
            (got - expected).abs().max() < 1e-6 * scale,
            "{got} against {expected}"
        );
        // the other way round it is not (the position's block turned the wrong way)
        let wrong = turned(&p, -theta) - j * p * j.transpose();
        assert!(wrong.abs().max() > 0.1, "{wrong}");
    }

    /// The dense `F P F^T` of the same transition.
    fn dense(p: &Matrix, i: usize, a: &[(usize, f64)]) -> Matrix {
        let mut f = Matrix::identity();
        for &(j, aj) in a {
            f[(i, j)] += aj;
        }
        f * p * f.transpose()
    }

    fn some_covariance() -> Matrix {
        let mut l = Matrix::zeros();
        for r in 0..DIM {
            for c in 0..=r {
                l[(r, c)] = ((r * 7 + c * 3) % 5) as f64 * 0.1 + if r == c { 1.0 } else { 0.0 };
            }
        }
        l * l.transpose()
    }

    /// The bias the sensor has now is `bias + temp_coeff x dtemp`: its variance is
    /// `J P J^T` with `J = [.., 1 at BIAS, .., dtemp at TEMP, ..]`, not the bias state's alone.
    #[test]
    fn the_bias_at_a_temperature_has_the_variance_of_the_sum() {
        let mut f = Filter::new(
            Calibration::nominal(0.0),
            &Noise::from_config(&Config::default()),
        );
        f.p = some_covariance();
        for dtemp in [-7.5, 0.0, 3.0, 12.0] {
            let mut j = SMatrix::<f64, 1, DIM>::zeros();
            j[BIAS] = 1.0;
            j[TEMP] = dtemp;
            let dense = (j * f.p * j.transpose())[(0, 0)].sqrt();
            assert!((f.total_bias_sigma(dtemp) - dense).abs() < 1e-12, "{dtemp}");
        }
        assert_eq!(f.total_bias_sigma(0.0), f.sigma(BIAS));
        // negatively correlated errors: the sum is known better than the bias state
        f.p[(BIAS, TEMP)] = -0.9 * f.sigma(BIAS) * f.sigma(TEMP);
        f.p[(TEMP, BIAS)] = f.p[(BIAS, TEMP)];
        let dtemp = f.sigma(BIAS) / f.sigma(TEMP);
        assert!(f.total_bias_sigma(dtemp) < 0.5 * f.sigma(BIAS));
    }

    #[test]
    fn a_shear_is_the_dense_transition() {
        let p0 = some_covariance();
        let a = [(BIAS, 0.01), (TEMP, -0.3), (SCALE, 0.2)];
        let mut p = p0;
        shear(&mut p, PSI, &a);
        assert!((p - dense(&p0, PSI, &a)).abs().max() < 1e-12);
        let mut phi = Matrix::identity();
        shear_left(&mut phi, PSI, &a);
        assert!((phi * p0 * phi.transpose() - p).abs().max() < 1e-12);
    }

    /// A gyro whose only uncertainty is an initial bias of `bias_sigma_dps`: no random
    /// walks, no drift, no angle random walk.
    fn gyro_with_bias_sigma(bias_sigma_dps: f64) -> Config {
        let mut cfg = Config::default();
        cfg.filter.bias_sigma_dps = bias_sigma_dps;
        cfg.filter.bias_random_walk_dps_per_sqrt_s = 0.0;
        cfg.filter.bias_drift_sigma_dps_per_s = 0.0;
        cfg.filter.bias_drift_random_walk_dps_per_s_per_sqrt_s = 0.0;
        cfg.filter.angle_random_walk_deg_per_sqrt_s = 0.0;
        cfg
    }

    #[test]
    fn a_bias_error_turns_the_heading_by_its_integral() {
        // 100 s at 0.1 deg/s of bias uncertainty: heading sigma 10 deg, fully correlated
        let cfg = gyro_with_bias_sigma(0.1);
        let noise = Noise::from_config(&cfg);
        let mut f = Filter::new(Calibration::nominal(0.0), &noise);
        for _ in 0..10_000 {
            f.predict_turn(&noise, 0.01, 0.0, 0.0);
        }
        assert!(
            (f.sigma(PSI).to_degrees() - 10.0).abs() < 1e-3,
            "{}",
            f.sigma(PSI).to_degrees()
        );
        let rho = f.p[(PSI, BIAS)] / (f.sigma(PSI) * f.sigma(BIAS));
        assert!((rho - 1.0).abs() < 1e-6, "{rho}");
    }

    #[test]
    fn a_coarse_reading_adds_its_rounding_to_the_heading_per_sample() {
        // 0.244 deg/s steps at 80 Hz for 100 s, no other uncertainty: each sample's
        // rounding error (0.244 / sqrt(12) deg/s) over 12.5 ms, independent: the heading
        // sigma is 0.0704 x 0.0125 x sqrt(8000) = 0.0787 deg, an angle random walk of
        // 0.0079 deg/sqrt(s)
        let mut cfg = gyro_with_bias_sigma(0.0);
        cfg.filter.scale_sigma = 0.0;
        let mut noise = Noise::from_config(&cfg);
        noise.yaw_rate_step = 0.244f64.to_radians();
        let mut f = Filter::new(Calibration::nominal(0.0), &noise);
        for _ in 0..8000 {
            f.predict_turn(&noise, 0.0125, 0.0, 0.0);
        }
        let want = 0.244 / 12f64.sqrt() * 0.0125 * 8000f64.sqrt();
        assert!(
            (f.sigma(PSI).to_degrees() - want).abs() < 1e-3 * want,
            "{} vs {want}",
            f.sigma(PSI).to_degrees()
        );
    }

    /// A step of one metre, seen by the odometer and the gyro, at the heading whose sine
    /// and cosine are these.
    fn metre(heading_sin_cos: (f64, f64)) -> Step {
        Step {
            measured: 1.0,
            distance: 1.0,
            heading_sin_cos,
            unseen_m: 0.0,
            unseen_turn_var: 0.0,
        }
    }

    #[test]
    fn a_heading_error_moves_the_position_across_the_track() {
        // 1 deg of heading sigma, then 100 m north: 1.745 m of east sigma, no north
        let mut cfg = Config::default();
        cfg.filter.odometer_noise_m_per_sqrt_m = 0.0;
        cfg.filter.lateral_noise_m_per_sqrt_m = 0.0;
        cfg.filter.odometer_scale_sigma = 0.0;
        cfg.filter.odometer_scale_random_walk_per_sqrt_m = 0.0;
        let noise = Noise::from_config(&cfg);
        let mut f = Filter::new(Calibration::nominal(0.0), &noise);
        f.p[(PSI, PSI)] = 1f64.to_radians().powi(2);
        for _ in 0..100 {
            f.predict_step(&noise, &metre((0.0, 1.0))); // north
        }
        assert!(
            (f.sigma(E) - 100.0 * 1f64.to_radians()).abs() < 1e-6,
            "{}",
            f.sigma(E)
        );
        assert!(f.sigma(N) < 1e-6);
    }

    /// 30 s of driving at 20 m/s (a yaw step every 10 ms, a metre of odometer every
    /// 50 ms) through a left turn, with a position fix at 15 s, on a log of 1 s nodes; the
    /// bias walk's density scaled by `walk`.
    fn drive_with_a_fix(walk: f64) -> Filter {
        let cfg = Config::default();
        let mut noise = Noise::from_config(&cfg);
        noise.bias_rw *= walk;
        let mut f = Filter::new(Calibration::nominal(0.0), &noise);
        f.log.configure(1_000_000, 1_000);
        f.p[(E, E)] = 0.25;
        f.p[(N, N)] = 0.25;
        f.p[(PSI, PSI)] = 0.3f64.to_radians().powi(2);
        f.start_stretch(0);
        let mut heading = 0.0f64;
        for k in 1..=3000i64 {
            let t_us = k * 10_000;
            let rate = if (1000..1600).contains(&k) { 0.15 } else { 0.0 };
            f.predict_turn(&noise, 0.01, rate, 0.0);
            heading += rate * 0.01;
            if k % 5 == 0 {
                f.predict_step(&noise, &metre(heading.sin_cos()));
            }
            if k == 1500 {
                f.close_node(t_us);
                let mut h = SMatrix::<f64, 2, DIM>::zeros();
                h[(0, E)] = 1.0;
                h[(1, N)] = 1.0;
                let r = SMatrix::<f64, 2, 2>::new(0.09, 0.0, 0.0, 0.0144);
                let inn = super::super::observe::Innovation::new(&f.p, SVector::zeros(), h, r)
                    .expect("an innovation");
                let dx = inn.apply(&mut f);
                let cal = f.cal;
                f.log.settle_last(&f.p, &dx, &Vector::zeros(), &cal);
            }
            f.record(t_us);
        }
        f
    }

    #[test]
    fn the_walk_sensitivity_is_the_derivative_of_the_covariance() {
        // dP/dq^2 through the nodes' transitions and the fix's update, against the
        // covariance filtered with the walk 1 % slower and 1 % faster
        let f = drive_with_a_fix(1.0);
        let q2 = Noise::from_config(&Config::default()).bias_rw.powi(2);
        let d = f.walk_sensitivity(&Matrix::zeros(), 30_000_000);
        let (lo, hi) = (drive_with_a_fix(0.99), drive_with_a_fix(1.01));
        let fd = (hi.p - lo.p) / (q2 * (1.01f64.powi(2) - 0.99f64.powi(2)));
        for i in [E, N, PSI, BIAS] {
            for j in [E, N, PSI, BIAS] {
                let scale = (fd[(i, i)] * fd[(j, j)]).sqrt();
                assert!(
                    (d[(i, j)] - fd[(i, j)]).abs() <= 0.02 * scale,
                    "({i}, {j}): {} against {}",
                    d[(i, j)],
                    fd[(i, j)]
                );
            }
        }
        // the bias walked for 30 s, and the fix halfway saw part of it through the turn
        // the bias gave the heading
        assert!(
            (15.0..30.0).contains(&d[(BIAS, BIAS)]),
            "{}",
            d[(BIAS, BIAS)]
        );
    }

    #[test]
    fn odometer_noise_grows_with_the_square_root_of_distance_along_the_track() {
        let mut cfg = Config::default();
        cfg.filter.odometer_scale_random_walk_per_sqrt_m = 0.0;
        let noise = Noise::from_config(&cfg);
        let mut f = Filter::new(Calibration::nominal(0.0), &noise);
        f.p[(ODO, ODO)] = 0.0;
        for _ in 0..400 {
            f.predict_step(&noise, &metre((1.0, 0.0))); // east
        }
        assert!((f.sigma(E) - noise.along * 20.0).abs() < 1e-9);
        assert!((f.sigma(N) - noise.cross * 20.0).abs() < 1e-9);
    }
}
