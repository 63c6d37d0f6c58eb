//! The noise model: every number the filter assumes about its sensors and the world, in
//! one place. What a user may want to change for another sensor or car is configuration
//! (`[filter]`, `[beacons]`, `[stop]`; `config/beacon-dr.toml` documents each key with its
//! unit); what follows from physics or from the way the filter is built is a constant
//! here, with its unit and its reason.
//!
//! Internally the filter works in SI: metres, seconds, radians.

use crate::config::Config;
use nalgebra::{SMatrix, SVector};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// Time constant of the temperature smoothing (s): the contract's sensor has 0.01 degC
/// steps and reading noise, the gyro case warms over minutes.
pub const TEMPERATURE_TAU_S: f64 = 2.0;
/// The bias's reference temperature is the smoothed one this many time constants after
/// the first reading (by then the smoothing averages about 20 readings' noise away).
pub const TEMPERATURE_SETTLED_TAUS: f64 = 3.0;

/// Floor of a stop's bias observation noise (rad/s, 1 sigma): however many samples a
/// standstill averages, a bias is not known better than a few thousandths of a degree per
/// second (the contract gyro's 0.1 mV step is 0.004 deg/s; the bias drifts while the car
/// waits; engine and passengers shake the car).
pub const ZERO_RATE_FLOOR_RAD_S: f64 = 0.002 * DEG;

/// A stop's mean rate whose normalised innovation exceeds this (chi-square, 1 degree of
/// freedom, probability 1e-6) is not what the filter expected: ...
pub const ZERO_RATE_GATE_CHI2: f64 = 23.9;
/// ... if it is within this of the prediction (rad/s) the bias really changed by more than
/// the model allowed, and the filter's covariance over the stretch is scaled up until the
/// innovation is typical (covariance matching, as for a fix: a bias that was off by more
/// than the model said turned the heading, and moved the position, by more than it said
/// too); beyond it the car was not standing still (ferry, turntable, a tow) or the
/// sensor failed, and the stop is rejected. Half a degree per second: ten times the bias
/// change of the contract gyro's full warm-up without a temperature model.
pub const ZERO_RATE_MAX_CHANGE_RAD_S: f64 = 0.5 * DEG;

/// At a restart, time and temperature have passed while the gateway was off: the saved
/// bias is a prediction base, not a measurement. Its uncertainty grows by this (rad/s,
/// 1 sigma), half the nominal tolerance of the contract gyro.
pub const RESTART_BIAS_SIGMA_RAD_S: f64 = 0.1 * DEG;

/// A yaw rate from two wheels' speeds ([`super::Engine::set_speed_proportional_bias`]) has
/// no zero point of its own: a standing car's wheels both read zero, and a moving car's
/// error is the tyres' (per m/s). What remains is an offset between the two wheels'
/// readings, a few hundredths of a deg/s at most: the bias's prior (rad/s, 1 sigma), with
/// no drift rate.
pub const WHEEL_ZERO_SIGMA_RAD_S: f64 = 0.02 * DEG;

/// ... and between two drives the tyres' difference changes (pressure, temperature, load, a
/// tyre changed): at a restart the learnt bias per m/s is widened by this fraction of its
/// prior sigma.
pub const RESTART_TYRE_FRACTION: f64 = 0.25;

/// A saved calibration is restored only where each of its states lies within this many of
/// the configured prior's standard deviations from the prior's mean (the bias drift rate
/// and the temperature coefficient; the bias and the scales have bounds of their own): a
/// filter that learnt its sensor does not end ten sigmas out, and a state file that says
/// so was written by something else or damaged (a drift far out would walk the bias past
/// every stop's gate; a coefficient far out, the heading off at the first warm-up).
pub const RESTORE_MAX_PRIOR_SIGMAS: f64 = 10.0;
/// ... and a sensor temperature the bias refers to outside this range (degC) is no sensor's.
pub const RESTORE_TEMPERATURE_RANGE_C: (f64, f64) = (-60.0, 150.0);
/// A restored standstill-noise estimate counts as at most this many block differences
/// (hours of standstill: more would add nothing but the risk of an overflow), and one
/// louder than this angle random walk (rad/sqrt(s); the configuration's own bound) is no
/// estimate.
pub const STANDSTILL_NOISE_MAX_BLOCKS: u64 = 1_000_000;
pub const STANDSTILL_NOISE_MAX_ARW: f64 = 10.0 * DEG;

/// Before two beacons the heading is unknown: the position is only known up to a rotation
/// about the first fix. The 95 % radius is then bounded by the chord's full swing
/// (`2 x` the distance from that fix, the largest a rotation can move it) plus the
/// covariance's own radius.
pub const UNALIGNED_RADIUS_FACTOR: f64 = 2.0;

/// Where the odometer saw nothing for `silent_s` (a bus that fell silent, a counter that
/// restarted), the car may have gone on at its last speed `speed_mps` and sped up as fast
/// as a car can ([`crate::odometer::MAX_ACCEL_MPS2`]), in any direction the gyro did not
/// see, up to the top speed ([`crate::odometer::MAX_SPEED_MPS`]): that distance, taken as
/// 2 sigma, is the 1 sigma (m) of the unseen travel. (Braking to a stop covers less, and is
/// inside it.)
pub fn unseen_travel_sigma(speed_mps: f64, silent_s: f64) -> f64 {
    use crate::odometer::{MAX_ACCEL_MPS2 as A, MAX_SPEED_MPS as TOP};
    let s = silent_s.max(0.0);
    let v = speed_mps.abs().min(TOP);
    // accelerating for t1, then at the top speed
    let t1 = ((TOP - v) / A).min(s);
    (v * t1 + 0.5 * A * t1 * t1 + TOP * (s - t1)) / 2.0
}

/// At the second unit the unaligned frame is turned onto the map by the angle from the
/// dead-reckoned chord to the map's; what that turn leaves wrong (the bias's and the
/// scales' bend of the chord, the fixes' own error) is then the fixes' to find, as every
/// other error is. A linear filter cannot hold the turn's true prior (any angle), so it
/// holds this (rad, 1 sigma): wide enough to add next to nothing to what the chord says
/// of the bias (a bias error that turns the chord by `a` keeps `1 / (1 + a^2 / s^2)` of its
/// variance: 0.5 deg/s over 60 s, 15 deg, keeps 93 %), narrow enough to keep the
/// position's prior within a kilometre's chord.
pub const ALIGNMENT_TURN_SIGMA_RAD: f64 = 1.0;

/// The tightest turn of a car (m): a turning circle of about 10 m.
pub const MIN_TURN_RADIUS_M: f64 = 5.0;
/// The largest lateral acceleration of a car (m/s^2): the grip of a dry road, 0.8 g.
pub const MAX_LATERAL_ACCEL_MPS2: f64 = 8.0;

/// Where the yaw rate was silent for `silent_s` (its bus, its frames lost, never mapped)
/// while the car drove `driven_m`, it may have turned as a car can: no tighter than
/// [`MIN_TURN_RADIUS_M`] (`driven / R`), nor faster than its grip allows at the mean speed
/// `v = driven / silent` (`a / v` rad/s, `a silent^2 / driven` in all). That angle, taken as
/// 2 sigma and at most a whole turn, is the 1 sigma (rad) of the unseen turn. (A car at
/// 10 m/s silent for 1.2 s: 55 deg, sigma 27 deg; for 10 s: unknown.)
pub fn unseen_turn_sigma(driven_m: f64, silent_s: f64) -> f64 {
    let d = driven_m.max(0.0);
    let s = silent_s.max(0.0);
    let radius_bound = d / MIN_TURN_RADIUS_M;
    let grip_bound = if d > 0.0 {
        MAX_LATERAL_ACCEL_MPS2 * s * s / d
    } else {
        0.0
    };
    radius_bound.min(grip_bound).min(std::f64::consts::TAU) / 2.0
}

/// [`unseen_turn_sigma`] where the distance is unknown too (the odometer silent as well):
/// the largest over every distance, `silent sqrt(a / R)` (a car's fastest turn, 72 deg/s,
/// at 6.3 m/s), taken as 2 sigma and at most a whole turn.
pub fn unseen_turn_sigma_in(silent_s: f64) -> f64 {
    let rate = (MAX_LATERAL_ACCEL_MPS2 / MIN_TURN_RADIUS_M).sqrt();
    (rate * silent_s.max(0.0)).min(std::f64::consts::TAU) / 2.0
}

/// An unseen turn whose sigma exceeds this (rad) has lost the heading: at 2 sigma, 60 deg,
/// a linear update errs by a fifth (`sin` against the angle), and the iterations that mend
/// tens of degrees need a start within them. The next fix starts the unaligned frame
/// afresh (Mode 1) and the unit after it aligns the heading again.
pub const HEADING_LOST_SIGMA_RAD: f64 = 30.0 * DEG;

/// Heading uncertainty shown while the heading is unknown (rad): half a turn.
pub const UNKNOWN_HEADING_SIGMA_RAD: f64 = std::f64::consts::PI;

/// A fix whose normalised innovation squared exceeds this (chi-square, 2 degrees of
/// freedom, probability 0.99) but passes the gate says the covariance is too confident:
/// the filter inflates it so that the innovation is typical (covariance matching). A
/// consistent filter sees one such fix in a hundred, and then inflates a little.
pub const INFLATE_ABOVE_CHI2: f64 = 9.21;
/// ... by at most this factor at one fix (variance).
pub const INFLATE_MAX_FACTOR: f64 = 100.0;

/// At most this many Gauss-Newton iterations of the smoother per observation: from the
/// filter's first-order update, each re-linearises the stretch about the trajectory the
/// previous one found; a heading error of tens of degrees converges in two or three.
pub const SMOOTHER_ITERATIONS: usize = 12;
/// ... and the iterations stop once the start of the stretch moves less than this
/// (m, rad): a millimetre, a thousandth of a degree.
pub const SMOOTHER_CONVERGED_M: f64 = 1e-3;
pub const SMOOTHER_CONVERGED_RAD: f64 = 1.7e-5;
/// A stop's update (linear in the state) is not iterated at all when the terms of second
/// order it leaves out are below the iterations' own tolerances (`smoother::SecondOrder`):
/// this (m) in the position at the stretch's end, and [`SMOOTHER_CONVERGED_RAD`] in the
/// heading, which the car carries on to the next re-run. Most stops' corrections are that
/// small, and the re-run of the stretch was most of the node's work.
pub const SMOOTHER_LINEAR_M: f64 = SMOOTHER_CONVERGED_M;

/// A standing car's yaw-rate samples show the gyro's white noise. They are taken in blocks
/// of this length (s), and the difference of two consecutive blocks' means (`T_1`, `T_2`
/// s long) has variance `arw^2 (1 / T_1 + 1 / T_2)` for white noise of angle random walk
/// `arw`, as in an Allan variance: a slow drift of the bias cancels in the difference, and
/// the car's shaking at idle (hertz and more) averages out within a block, as it does in
/// the heading (what a block's mean keeps of a swing falls as one over its samples). Half a
/// second: 50 samples of a 100 Hz gyro, 10 of a 20 Hz one.
pub const STANDSTILL_BLOCK_S: f64 = 0.5;
/// The differences pooled over the stops before their angle random walk counts: its
/// square then known to about 18 % (`sqrt(2 / 60)`), half a minute of standing.
pub const STANDSTILL_NOISE_MIN_BLOCKS: u64 = 60;

/// The white noise the stops have shown so far ([`STANDSTILL_BLOCK_S`]). The filter takes
/// the larger of it and the configured `[filter] angle_random_walk_deg_per_sqrt_s`: the
/// configuration may know the sensor is louder on the move (road, drivetrain), and a quiet
/// standstill cannot say otherwise, but a louder standstill says the configuration is too
/// quiet. Readings that do not dither ([`super::observe::ZeroRateBatch::white_noise`])
/// tell nothing, nor does a car that never stops.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StandstillNoise {
    /// Block differences pooled, and the sum of their `arw^2` estimates (rad^2/s).
    differences: u64,
    sum: f64,
}

impl StandstillNoise {
    /// A standstill's estimates ([`super::observe::ZeroRateBatch::white_noise`]).
    pub fn add(&mut self, sum_arw2: f64, differences: u64) {
        if sum_arw2.is_finite() && differences > 0 {
            self.differences = self.differences.saturating_add(differences);
            self.sum += sum_arw2;
        }
    }

    /// The pooled angle random walk (rad/sqrt(s)), once enough blocks are in.
    pub fn arw(&self) -> Option<f64> {
        self.pooled()
            .filter(|&(_, differences)| differences >= STANDSTILL_NOISE_MIN_BLOCKS)
            .map(|(arw, _)| arw)
    }

    /// What has been pooled: the angle random walk (rad/sqrt(s)) and the differences,
    /// however few (for a restart to resume from).
    pub fn pooled(&self) -> Option<(f64, u64)> {
        (self.differences > 0).then(|| {
            let arw2 = (self.sum / self.differences as f64).max(0.0);
            (arw2.sqrt(), self.differences)
        })
    }

    /// [`StandstillNoise::pooled`] resumed (a saved state); what cannot be one is nothing,
    /// and it weighs at most [`STANDSTILL_NOISE_MAX_BLOCKS`].
    pub fn restored(arw: f64, differences: u64) -> Self {
        let mut s = Self::default();
        if arw.is_finite() && (0.0..=STANDSTILL_NOISE_MAX_ARW).contains(&arw) {
            let differences = differences.min(STANDSTILL_NOISE_MAX_BLOCKS);
            s.add(arw * arw * differences as f64, differences);
        }
        s
    }

    /// The angle random walk the filter uses: the configured one, or the stops' if louder.
    pub fn arw_in_use(&self, configured: f64) -> f64 {
        self.arw().map_or(configured, |a| a.max(configured))
    }
}

/// The stops' bias observations, one after another, show how fast the bias really wanders.
/// A stop's innovation `y` (the standing rate less the bias the filter predicted) has the
/// variance `S` the filter gives it. Had the bias walked at `q_true` rather than at the
/// filter's `q`, the error the filter did not model would add `(q_true^2 - q^2) g`, with
/// `g = H D H^T` the walk's part of `S` per unit of `q^2` (`D = dP/dq^2`,
/// [`super::state::Filter::walk_sensitivity`], carried exactly through every update since:
/// the time walked, each part shrunk by the updates that saw the bias):
/// `E[y^2] = S - w + q_true^2 g`, with `w = q^2 g` the filter's walk in it. `y^2` of a
/// Gaussian innovation has variance
/// `2 E[y^2]^2`. So `q_true^2` is the weighted least squares fit of `y^2 - (S - w)` on `g`
/// over the stops ([`BiasWalkMatch::pooled`], the weights iterated at the fit, so that
/// every stop weighs as that walk says), and the configured walk is tested against a
/// faster one by the score test of that fit ([`BiasWalkMatch::z`]). In the fit and in the
/// test each stop's `y^2` counts at most [`BIAS_WALK_CAP_NIS`] times its variance: one jump
/// of the bias among ordinary stops is not a walk, nor does it make the walk found faster
/// (among the first few stops it can be one, bounded by [`BIAS_WALK_MAX_FACTOR`], until the
/// stops after it say otherwise). The walk counts once
/// the test puts the configured one this many standard deviations below: with a walk as
/// configured, a drive of 30 stops that asks after each is raised by chance in 3.5 % of
/// drives (the test's skewed chi-square terms and repeated looks;
/// `a_bias_walk_as_configured_is_left_as_configured`), wider and never narrower than it
/// need be, and only while the latest stops say so (a restart keeps them).
pub const BIAS_WALK_MIN_Z: f64 = 3.0;
/// The cap on one stop's normalised `y^2` in the fit and the test (the 0.999 quantile of
/// chi-square with one degree of freedom): a stop whose innovation is larger says the bias
/// jumped. It leaves a Gaussian innovation's mean as it was to 0.2 %.
pub const BIAS_WALK_CAP_NIS: f64 = 10.83;
/// ... and from at least this many stops: one or two odd ones are the stop's gate's
/// ([`ZERO_RATE_GATE_CHI2`]: their update is inflated), not a walk.
pub const BIAS_WALK_MIN_STOPS: u64 = 3;
/// A stop observation counts only where `g` is at least this (s): the walk between stops.
/// The batches of one long stop come `[stop] batch_time_s` apart, and a batch's mean is
/// not the bias at its end (the mean of a walk over `T` s differs from the next `T` s's
/// by `2/3 q^2 T`, not `q^2 T`): they would show a walk slower than it is. Stops this far
/// apart still read the walk's variance low by about `T / (3 g)` (a sixth for 10 s batches
/// 20 s apart, a fortieth for stops two minutes apart): the bias at rest is averaged over a
/// batch as the filter averages it.
pub const BIAS_WALK_MIN_GROWTH_S: f64 = 20.0;
/// ... and at most this (s, a day of driving): the walk since the bias was last seen
/// accumulates only while the engine runs (a restart starts it again).
pub const BIAS_WALK_MAX_GROWTH_S: f64 = 86_400.0;
/// What a stop's variances can be (rad^2/s^2): from a bias known to 1e-9 rad/s (far below
/// any gyro's reading step; smaller would let one stop's weight, `1 / v^2`, overflow) to
/// one of 1 rad/s (57 deg/s, beyond any yaw-rate sensor's range of bias).
pub const BIAS_WALK_VARIANCE_RANGE: (f64, f64) = (1e-18, 1.0);
/// The walk it finds is used up to this multiple of the configured one (a bias that moves
/// faster is a failing sensor, which the stops' gate rejects).
pub const BIAS_WALK_MAX_FACTOR: f64 = 10.0;
/// The latest stops it keeps (a fixed array: no allocation), across restarts too (the state
/// file keeps them): over many drives the walk is the recent stops', and it falls back to
/// the configured one where they stop showing it.
pub const BIAS_WALK_STOPS_KEPT: usize = 64;

/// The stops' evidence on the bias random walk ([`BIAS_WALK_MIN_Z`]), and the fixes' in the
/// same form ([`BiasWalkMatch::add_fix`]: where the car never stops, only they can show
/// it). The filter takes the larger of the configured `[filter]
/// bias_random_walk_dps_per_sqrt_s` and the walk the latest stops and fixes show, once they
/// show it, from the next stretch on (as for the angle random
/// walk: every re-run of a stretch integrates the walk it was filtered with); a stop that
/// shows a walk faster than the one in use ends the stretch, so it is taken up there. It never
/// lowers the configured walk: the stops see the bias at rest, and the bias on the move may
/// wander more (vibration, load). A restart resumes the evidence ([`BiasWalkMatch::evidence`],
/// [`BiasWalkMatch::restored`]): the stops of several drives count as those of one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiasWalkMatch {
    /// `(S - w, g, y^2)` of the latest stops (rad^2/s^2, s, rad^2/s^2), oldest overwritten.
    kept: [(f64, f64, f64); BIAS_WALK_STOPS_KEPT],
    len: usize,
    next: usize,
    /// Stops that counted ([`BIAS_WALK_MIN_GROWTH_S`]): all of this run's, and after a
    /// restart the saved ones (at most [`BIAS_WALK_STOPS_KEPT`]).
    pub stops: u64,
}

impl Default for BiasWalkMatch {
    fn default() -> Self {
        Self {
            kept: [(0.0, 0.0, 0.0); BIAS_WALK_STOPS_KEPT],
            len: 0,
            next: 0,
            stops: 0,
        }
    }
}

impl BiasWalkMatch {
    /// A stop's innovation `y` (rad/s) against its predicted variance `s` (rad^2/s^2), of
    /// which `walk_variance` is the filter's walk over the `walked_s` seconds the walk's
    /// part of it amounts to (`g = H D H^T`); what cannot be a stop's is left out.
    pub fn add(&mut self, y: f64, s: f64, walked_s: f64, walk_variance: f64) {
        self.keep(s - walk_variance, walked_s, y * y);
    }

    /// A fix's innovation `y` (m) as the same evidence. `s` is its covariance as the gate
    /// judges it (m^2) and `a = H D H^T` the walk's part of it per unit of `q^2`
    /// ([`super::state::Filter::walk_sensitivity`]): had the bias walked at `q_true`
    /// rather than at the filter's `q`, `E[y y^T] = S + (q_true^2 - q^2) A`. Whitened by
    /// `S = L L^T` and turned onto the eigenvectors `u` of `L^-1 A L^-T` (eigenvalues `l`),
    /// the innovation is two independent scalars `u^T L^-1 y` of mean square `1 - q^2 l +
    /// q_true^2 l`: each in a stop's form with `g = l`. Each is kept scaled to the `t_s`
    /// seconds since the stretch began (the fit and the test do not depend on the scale;
    /// this one makes [`BIAS_WALK_MIN_GROWTH_S`] hold for fixes too); a direction the walk
    /// does not reach (`l` zero) says nothing of it and is left out.
    pub fn add_fix(
        &mut self,
        y: &SVector<f64, 2>,
        s: &SMatrix<f64, 2, 2>,
        a: &SMatrix<f64, 2, 2>,
        q: f64,
        t_s: f64,
    ) {
        let Some(li) = s.cholesky().and_then(|c| c.l().try_inverse()) else {
            return;
        };
        let w = li * a * li.transpose();
        let w = (w + w.transpose()) * 0.5;
        let yw = li * y;
        let eig = w.symmetric_eigen();
        for (k, &l) in eig.eigenvalues.iter().enumerate() {
            if !(l.is_finite() && l > 0.0 && t_s.is_finite() && t_s > 0.0) {
                continue;
            }
            let scalar = eig.eigenvectors.column(k).dot(&yw);
            let c2 = t_s / l;
            self.add(c2.sqrt() * scalar, c2, t_s, q * q * t_s);
        }
    }

    /// One stop's `(S - w, g, y^2)`, where it can be one: a variance between
    /// [`BIAS_WALK_VARIANCE_RANGE`]'s ends, a time walked from [`BIAS_WALK_MIN_GROWTH_S`] to
    /// [`BIAS_WALK_MAX_GROWTH_S`], a square neither negative nor beyond the range (a saved
    /// state is read through here too: one odd entry must not decide the fit's weights).
    fn keep(&mut self, a: f64, g: f64, y2: f64) {
        let (lo, hi) = BIAS_WALK_VARIANCE_RANGE;
        let ok = (lo..=hi).contains(&a)
            && (BIAS_WALK_MIN_GROWTH_S..=BIAS_WALK_MAX_GROWTH_S).contains(&g)
            && (0.0..=hi).contains(&y2);
        if !ok {
            return;
        }
        self.kept[self.next] = (a, g, y2);
        self.next = (self.next + 1) % BIAS_WALK_STOPS_KEPT;
        self.len = (self.len + 1).min(BIAS_WALK_STOPS_KEPT);
        self.stops += 1;
    }

    fn kept(&self) -> &[(f64, f64, f64)] {
        &self.kept[..self.len]
    }

    /// The stops kept, oldest first: `(S - w, g, y^2)` in rad^2/s^2, s, rad^2/s^2.
    pub fn evidence(&self) -> impl Iterator<Item = (f64, f64, f64)> + '_ {
        let start = if self.len < BIAS_WALK_STOPS_KEPT {
            0
        } else {
            self.next
        };
        (0..self.len).map(move |i| self.kept[(start + i) % BIAS_WALK_STOPS_KEPT])
    }

    /// The evidence a saved state kept ([`BiasWalkMatch::evidence`]); what cannot be a
    /// stop's is left out.
    pub fn restored(evidence: impl IntoIterator<Item = (f64, f64, f64)>) -> Self {
        let mut m = Self::default();
        for (a, g, y2) in evidence {
            m.keep(a, g, y2);
        }
        m
    }

    /// The walk the stops show (rad/s/sqrt(s)), whatever the evidence: the weighted least
    /// squares `q^2` (0 where they show less walk than none), each stop's `y^2` capped at
    /// [`BIAS_WALK_CAP_NIS`] times the variance that walk gives it.
    pub fn pooled(&self) -> Option<f64> {
        let fit = |q2: f64| {
            let (mut num, mut den) = (0.0, 0.0);
            for &(a, g, y2) in self.kept() {
                let v = a + q2 * g;
                let w = g / (v * v);
                num += w * (y2.min(BIAS_WALK_CAP_NIS * v) - a);
                den += w * g;
            }
            (den > 0.0).then(|| (num / den).max(0.0))
        };
        if self.len == 0 {
            return None;
        }
        // from the median of each stop's own estimate (one jump does not move it),
        // reweighted at the fit
        let mut own = [0.0; BIAS_WALK_STOPS_KEPT];
        for (o, &(a, g, y2)) in own.iter_mut().zip(self.kept()) {
            *o = ((y2 - a) / g).max(0.0);
        }
        let own = &mut own[..self.len];
        own.sort_unstable_by(f64::total_cmp);
        let mut q2 = own[self.len / 2];
        for _ in 0..50 {
            let next = fit(q2)?;
            let done = (next - q2).abs() <= 1e-9 * next;
            q2 = next;
            if done {
                break;
            }
        }
        q2.is_finite().then(|| q2.sqrt())
    }

    /// The score test of the walk `q` (rad/s/sqrt(s)): how many standard deviations the
    /// stops' `y^2` lie above what it predicts, weighed as it predicts them, each capped at
    /// [`BIAS_WALK_CAP_NIS`] times its variance.
    pub fn z(&self, q: f64) -> f64 {
        let (mut num, mut var) = (0.0, 0.0);
        for &(a, g, y2) in self.kept() {
            let v = a + q * q * g;
            let w = g / (v * v);
            num += w * (y2.min(BIAS_WALK_CAP_NIS * v) - v);
            var += w * w * 2.0 * v * v;
        }
        if var > 0.0 && num.is_finite() {
            num / var.sqrt()
        } else {
            0.0
        }
    }

    /// The walk the stops have shown to be faster than the configured one, once they have
    /// ([`BIAS_WALK_MIN_Z`], [`BIAS_WALK_MIN_STOPS`]).
    pub fn faster(&self, configured: f64) -> Option<f64> {
        (self.stops >= BIAS_WALK_MIN_STOPS && self.z(configured) >= BIAS_WALK_MIN_Z)
            .then(|| self.pooled())
            .flatten()
            .filter(|&q| q > configured)
    }

    /// The walk faster than the configured one that the stops showed (rad/s/sqrt(s)), at
    /// most [`BIAS_WALK_MAX_FACTOR`] times it (none where the configured walk is none).
    pub fn shown(&self, configured: f64) -> Option<f64> {
        self.faster(configured)
            .map(|q| q.min(BIAS_WALK_MAX_FACTOR * configured))
            .filter(|&q| q > configured)
    }

    /// The walk the filter uses (rad/s/sqrt(s)).
    pub fn in_use(&self, configured: f64) -> f64 {
        self.shown(configured).unwrap_or(configured)
    }
}

/// The filter's noise model in SI units, derived once from the configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// Angle random walk, rad/sqrt(s): heading variance grows by `arw^2 dt`.
    pub arw: f64,
    /// Initial bias sigma, rad/s.
    pub bias0: f64,
    /// Bias random walk, rad/s/sqrt(s).
    pub bias_rw: f64,
    /// Initial drift-rate sigma, rad/s^2.
    pub drift0: f64,
    /// Drift-rate random walk, rad/s^2/sqrt(s).
    pub drift_rw: f64,
    /// Temperature-coefficient sigma, rad/s/degC (0 when not learnt).
    pub temp_coeff0: f64,
    /// Initial scale sigma (fraction; 0 when not learnt).
    pub scale0: f64,
    /// Scale random walk, 1/sqrt(s).
    pub scale_rw: f64,
    /// Initial odometer-scale sigma (fraction).
    pub odo_scale0: f64,
    /// Odometer-scale random walk, 1/sqrt(m).
    pub odo_scale_rw: f64,
    /// Along-track white noise, m/sqrt(m).
    pub along: f64,
    /// Cross-track white noise, m/sqrt(m).
    pub cross: f64,
    /// Fix error across the lane, along the road (m, 1 sigma), and the mean along the road.
    pub fix_lateral: f64,
    pub fix_longitudinal: f64,
    pub fix_offset: f64,
    /// The odometer's reading step (m): a counter reads whole counts, so where the car is
    /// inside the count it is on is uniform over one step, a variance of `step^2 / 12`
    /// along the road at every instant the position is read (a fix's cut-off, an output).
    /// It does not accumulate: the next reading has its own. The contract's distance per
    /// pulse unless the vehicle mapping says otherwise ([`super::Engine::set_odometer_step`]).
    pub odometer_step: f64,
    /// How old the distance signal may be against the beacon's time (s, 1 sigma): a car's
    /// ECU sends a value of some tens of milliseconds ago, and its bus and the beacon's are
    /// stamped on arrival (`[vehicle_bus] signal_age_sigma_s`; 0 for the contract's
    /// sensors, whose frames carry the instant). At speed `v` the position read at an
    /// instant is off along the road by `v` times the unknown age.
    pub signal_age: f64,
    /// The yaw-rate reading's step (rad/s): the contract's RateVoltage resolution over the
    /// nominal sensitivity (0.1 mV / 25 mV per deg/s = 0.004 deg/s) unless the vehicle
    /// mapping says what its signal's step is ([`super::Engine::set_yaw_rate_step`]; the
    /// RAV4's YAW_RATE: 0.244 deg/s). At a stop the readings of a constant bias are one
    /// value, so their mean is off by up to half a step however many are averaged, unless
    /// noise of about a step dithers them ([`Noise::zero_rate_quantisation`]).
    pub yaw_rate_step: f64,
    /// Chi-square threshold of the fix gate (2 degrees of freedom).
    pub gate_chi2: f64,
    /// The 1-degree-of-freedom threshold of the same probability (chord-length gate).
    pub gate_chi2_1d: f64,
    /// [`SMOOTHER_LINEAR_M`] (a field so that a test can compare with a re-run at every
    /// stop).
    pub linear_update_m: f64,
}

impl Noise {
    /// The variance of one odometer reading (m^2): uniform over one step.
    pub fn reading_variance(&self) -> f64 {
        self.odometer_step * self.odometer_step / 12.0
    }

    /// ... and at `speed` (m/s), with the signal's uncertain age ([`Noise::signal_age`]):
    /// `(speed x age)^2` more along the road.
    pub fn reading_variance_at(&self, speed: f64) -> f64 {
        let lag = speed.abs() * self.signal_age;
        self.reading_variance() + if lag.is_finite() { lag * lag } else { 0.0 }
    }

    /// The variance (rad^2/s^2) the yaw-rate step leaves in the mean of a stop's readings
    /// whose spread is `spread` (rad/s, their sample standard deviation): a constant read
    /// in steps of `q` is off by a uniform error (`q^2 / 12`) that averaging does not
    /// remove; noise of standard deviation `sigma` makes the error average out, leaving
    /// the quantiser's first harmonic attenuated by `exp(-(2 pi sigma / q)^2)` (Widrow's
    /// quantisation theorem for Gaussian noise). A spread of a third of a step already
    /// removes 99 % of it.
    pub fn zero_rate_quantisation(&self, spread: f64) -> f64 {
        let q = self.yaw_rate_step;
        if !(q > 0.0 && q.is_finite()) {
            return 0.0;
        }
        let a = std::f64::consts::TAU * spread.max(0.0) / q;
        q * q / 12.0 * (-a * a).exp()
    }

    pub fn from_config(cfg: &Config) -> Self {
        let f = &cfg.filter;
        let p = cfg.beacons.gate_probability.clamp(0.5, 1.0 - 1e-15);
        Self {
            arw: f.angle_random_walk_deg_per_sqrt_s * DEG,
            bias0: f.bias_sigma_dps * DEG,
            bias_rw: f.bias_random_walk_dps_per_sqrt_s * DEG,
            drift0: f.bias_drift_sigma_dps_per_s * DEG,
            drift_rw: f.bias_drift_random_walk_dps_per_s_per_sqrt_s * DEG,
            temp_coeff0: f.temperature_coefficient_sigma_dps_per_c * DEG,
            scale0: f.scale_sigma,
            scale_rw: f.scale_random_walk_per_sqrt_s,
            odo_scale0: f.odometer_scale_sigma,
            odo_scale_rw: f.odometer_scale_random_walk_per_sqrt_m,
            along: f.odometer_noise_m_per_sqrt_m,
            cross: f.lateral_noise_m_per_sqrt_m,
            fix_lateral: cfg.beacons.fix_lateral_sigma_m,
            fix_longitudinal: cfg.beacons.fix_longitudinal_sigma_m,
            fix_offset: cfg.beacons.fix_longitudinal_offset_m,
            odometer_step: cfg.vehicle.distance_per_pulse_m,
            signal_age: cfg
                .vehicle_bus
                .as_ref()
                .map_or(0.0, |v| v.signal_age_sigma_s),
            yaw_rate_step: crate::frames::sig::gyro_yaw::RATE_VOLTAGE.factor
                / cfg.gyro.sensitivity_mv_per_dps
                * DEG,
            // chi-square quantiles: 2 dof in closed form, 1 dof through the normal quantile
            gate_chi2: -2.0 * (1.0 - p).ln(),
            gate_chi2_1d: normal_quantile(0.5 + p / 2.0).powi(2),
            linear_update_m: SMOOTHER_LINEAR_M,
        }
    }
}

/// The standard normal quantile (Acklam's rational approximation, relative error below
/// 1.2e-9 over (0, 1)).
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::tests::Normal;

    /// Stop innovations of a walk `q_true` where the filter assumed `q` (rad/s/sqrt(s)):
    /// `g` s of walk since the bias was last seen, on top of `prior` (rad^2/s^2) that the
    /// model has right.
    fn stops(n: usize, q_true: f64, q: f64, g: f64, prior: f64, seed: u64) -> BiasWalkMatch {
        let mut m = BiasWalkMatch::default();
        let mut draw = Normal(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
        for _ in 0..n {
            let y = (prior + q_true * q_true * g).sqrt() * draw.draw();
            m.add(y, prior + q * q * g, g, q * q * g);
        }
        m
    }

    #[test]
    fn a_bias_walk_as_configured_is_left_as_configured() {
        // the filter asks after every stop: over 400 drives of 30 stops each, a walk as
        // configured is taken for a faster one on 14 (3.5 %; skewed chi-square terms and
        // repeated looks: more than a Gaussian 3 sigma's 0.1 %), and then only as long as
        // the latest stops say so; at most 5 % here
        let q = 0.001 * DEG;
        let prior = (0.002 * DEG).powi(2);
        let mut raised = 0;
        for drive in 0..400u64 {
            let mut m = BiasWalkMatch::default();
            let mut draw = Normal(drive.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
            let mut ever = false;
            for k in 0..30 {
                // stops 20 s to 5 min apart
                let g = 20.0 + 280.0 * ((k * 7 + drive as usize) % 11) as f64 / 10.0;
                let y = (prior + q * q * g).sqrt() * draw.draw();
                m.add(y, prior + q * q * g, g, q * q * g);
                ever |= m.faster(q).is_some();
            }
            raised += usize::from(ever);
        }
        assert!(raised <= 20, "{raised} of 400 drives raised the walk");
        // a slower one than configured never lowers it
        let m = stops(40, 0.3 * q, q, 60.0, prior, 7);
        assert_eq!(m.stops, 40);
        assert!(m.pooled().unwrap() < 0.6 * q, "{}", m.pooled().unwrap() / q);
        assert_eq!(m.in_use(q), q);
    }

    #[test]
    fn a_bias_walking_three_times_faster_is_found_from_a_few_stops() {
        let q = 0.001 * DEG;
        let prior = (0.002 * DEG).powi(2);
        for seed in 1..=20 {
            let m = stops(12, 3.0 * q, q, 60.0, prior, seed);
            let found = m.faster(q).expect("shown faster");
            // twelve stops know the variance to sqrt(2 / 12), 41 %: the walk to about 20 %
            assert!(
                (found / (3.0 * q) - 1.0).abs() < 0.5,
                "seed {seed}: {}",
                found / q
            );
            assert_eq!(m.in_use(q), found);
        }
    }

    /// `n` fixes 60 s apart whose innovations have the covariance `S + (q_true^2 - q^2) A`:
    /// a fix's `S` of 4 m^2 across the road and 0.05 m^2 along it, of which the walk's part
    /// `q^2 A` is 1.5 m^2 across (a heading the walk turned) and 0.02 m^2 along, correlated.
    fn fixes(n: usize, q_true: f64, q: f64, seed: u64) -> BiasWalkMatch {
        let s = SMatrix::<f64, 2, 2>::new(4.0, 0.1, 0.1, 0.05);
        let a = SMatrix::<f64, 2, 2>::new(1.5, 0.05, 0.05, 0.02) / (q * q);
        let cov = s + a * (q_true * q_true - q * q);
        let l = cov.cholesky().expect("a covariance").l();
        let mut m = BiasWalkMatch::default();
        let mut draw = Normal(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
        for _ in 0..n {
            let y = l * SVector::<f64, 2>::new(draw.draw(), draw.draw());
            m.add_fix(&y, &s, &a, q, 60.0);
        }
        m
    }

    #[test]
    fn fixes_show_a_bias_walking_three_times_faster_and_leave_one_as_configured() {
        let q = 0.001 * DEG;
        let (mut raised, mut false_alarms) = (0, 0);
        for seed in 1..=200 {
            // twelve fixes, where the car never stops: the walk shows, to about a third
            let m = fixes(12, 3.0 * q, q, seed);
            if let Some(found) = m.shown(q) {
                raised += 1;
                assert!(
                    (found / (3.0 * q) - 1.0).abs() < 0.5,
                    "seed {seed}: {}",
                    found / q
                );
            }
            // as configured: a fix's two directions weigh as two stops do, and thirty
            // fixes take the walk for a faster one about as rarely as thirty stops
            // (`a_bias_walk_as_configured_is_left_as_configured`)
            if fixes(30, q, q, seed + 1000).shown(q).is_some() {
                false_alarms += 1;
            }
        }
        eprintln!(
            "walk 3x found on {raised} of 200 drives; as configured raised on {false_alarms}"
        );
        assert!(raised >= 180, "found in {raised} of 200 drives");
        assert!(false_alarms <= 10, "raised on {false_alarms} of 200 drives");
    }

    #[test]
    fn a_fix_the_walk_cannot_reach_is_no_evidence() {
        let q = 0.001 * DEG;
        let s = SMatrix::<f64, 2, 2>::new(4.0, 0.0, 0.0, 0.05);
        let y = SVector::<f64, 2>::new(30.0, 1.0);
        let mut m = BiasWalkMatch::default();
        // no part of `S` is the walk's; a singular `S`; a walk's part beyond all of `S`
        // (what no filter's covariance can be); fixes too close in time
        m.add_fix(&y, &s, &SMatrix::zeros(), q, 60.0);
        m.add_fix(&y, &SMatrix::zeros(), &(s / (q * q)), q, 60.0);
        m.add_fix(&y, &s, &(s * 2.0 / (q * q)), q, 60.0);
        m.add_fix(&y, &s, &(s * 0.5 / (q * q)), q, 5.0);
        assert_eq!(m.stops, 0);
    }

    #[test]
    fn a_walk_raised_between_two_stops_is_counted_as_it_was() {
        // the filter walked at q for 40 s and at 2q for 40 s since the last stop: the
        // variance it added is q^2 40 + 4 q^2 40, not either walk times 80 s
        let q = 0.001 * DEG;
        let prior = (0.002 * DEG).powi(2);
        let (g, w) = (80.0, q * q * 40.0 + 4.0 * q * q * 40.0);
        // the same stops read with the walk taken as q throughout (2q throughout would
        // leave no stop a variance the model has right)
        let (mut right, mut wrong) = (0.0, 0.0);
        for seed in 1..=100u64 {
            let (mut m, mut q_throughout) = (BiasWalkMatch::default(), BiasWalkMatch::default());
            let mut draw = Normal(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
            for _ in 0..30 {
                let y = (prior + 9.0 * q * q * g).sqrt() * draw.draw();
                m.add(y, prior + w, g, w);
                q_throughout.add(y, prior + w, g, q * q * g);
            }
            right += m.pooled().unwrap() / (3.0 * q) / 100.0;
            wrong += q_throughout.pooled().unwrap() / (3.0 * q) / 100.0;
        }
        // unbiased over the seeds (to the 1 % a square root's mean loses); as q throughout,
        // sqrt(7.5 / 9) = 0.91
        assert!((right - 1.0).abs() < 0.03, "{right}");
        assert!(wrong < 0.94, "{wrong}");
    }

    #[test]
    fn one_jump_of_the_bias_among_ordinary_stops_is_not_a_walk() {
        let q = 0.001 * DEG;
        let prior = (0.002 * DEG).powi(2);
        let s = prior + q * q * 60.0;
        for seed in 1..=20 {
            let mut m = stops(30, q, q, 60.0, prior, seed);
            m.add((600.0 * s).sqrt(), s, 60.0, q * q * 60.0);
            assert_eq!(m.faster(q), None, "seed {seed}: z {}", m.z(q));
            // nor does it make a walk that is faster much faster: it counts as a
            // chi-square's 0.999 quantile of the walk found, one stop's worth among 31
            let mut m = stops(30, 2.0 * q, q, 60.0, prior, seed);
            let without = m.pooled().unwrap();
            let s2 = prior + 4.0 * q * q * 60.0;
            m.add((600.0 * s2).sqrt(), s, 60.0, q * q * 60.0);
            let with = m.pooled().unwrap();
            assert!(with < 1.25 * without, "seed {seed}: {}", with / without);
        }
        // two among three do say the model is wrong (each counts as a chi-square's 0.999
        // quantile), and the walk goes up, to the bound at most
        let mut m = stops(1, q, q, 60.0, prior, 11);
        for _ in 0..2 {
            m.add((600.0 * s).sqrt(), s, 60.0, q * q * 60.0);
        }
        assert!(m.faster(q).is_some(), "z {}", m.z(q));
        assert_eq!(m.in_use(q), BIAS_WALK_MAX_FACTOR * q);
    }

    #[test]
    fn the_bias_walk_needs_stops_apart_and_stays_bounded() {
        let q = 0.001 * DEG;
        let prior = (0.002 * DEG).powi(2);
        // two stops, however odd, are the stop gate's, not a walk; a third is
        let m = stops(2, 10.0 * q, q, 60.0, prior, 5);
        assert_eq!((m.stops, m.faster(q)), (2, None));
        let m = stops(3, 10.0 * q, q, 60.0, prior, 5);
        assert!(m.faster(q).is_some(), "z {}", m.z(q));
        // batches of one stop (10 s apart) do not count: a batch's mean is not the bias
        // at its end
        let m = stops(40, 3.0 * q, q, 10.0, prior, 5);
        assert_eq!((m.stops, m.faster(q)), (0, None));
        // a configured walk of none is never raised (nothing to be a multiple of)
        let m = stops(40, 3.0 * q, 0.0, 60.0, prior, 5);
        assert_eq!((m.shown(0.0), m.in_use(0.0)), (None, 0.0));
        // a walk beyond the bound is used at the bound
        let m = stops(40, 30.0 * q, q, 60.0, 1e-12, 5);
        assert_eq!(m.in_use(q), BIAS_WALK_MAX_FACTOR * q);
        // what cannot be an innovation is ignored
        let mut m = stops(12, 3.0 * q, q, 60.0, 1e-12, 3);
        let before = m;
        m.add(f64::NAN, 1.0, 60.0, 0.0);
        m.add(1.0, f64::NAN, 60.0, 0.0);
        m.add(1.0, -1.0, 60.0, 0.0);
        m.add(1.0, 1.0, f64::INFINITY, 0.0);
        m.add(1.0, 1.0, 60.0, 2.0);
        assert_eq!(m, before);
    }

    #[test]
    fn the_stops_of_several_drives_count_as_those_of_one() {
        let q = 0.001 * DEG;
        let prior = (0.002 * DEG).powi(2);
        // a drive's stops, saved and restored: the same evidence, the same walk
        let m = stops(12, 3.0 * q, q, 60.0, prior, 4);
        let back = BiasWalkMatch::restored(m.evidence());
        assert_eq!((back.stops, back.shown(q)), (m.stops, m.shown(q)));
        assert!(back.shown(q).is_some());
        // over more than it keeps, oldest first: the latest stops, as one drive kept them
        let mut long = stops(50, 3.0 * q, q, 60.0, prior, 5);
        let mut draw = Normal(6);
        let mut latest = Vec::new();
        for _ in 0..40 {
            let y = (prior + q * q * 60.0).sqrt() * draw.draw();
            long.add(y, prior + q * q * 60.0, 60.0, q * q * 60.0);
            latest.push(((prior + q * q * 60.0) - q * q * 60.0, 60.0, y * y));
        }
        let kept: Vec<_> = long.evidence().collect();
        assert_eq!(kept.len(), BIAS_WALK_STOPS_KEPT);
        assert_eq!(
            kept[BIAS_WALK_STOPS_KEPT - 40..],
            latest[..],
            "the latest last"
        );
        let back = BiasWalkMatch::restored(long.evidence());
        assert!(back.evidence().eq(long.evidence()));
        let (a, b) = (long.pooled().unwrap(), back.pooled().unwrap());
        assert!((a / b - 1.0).abs() < 1e-9, "{a} {b}");
        // the next drive's stops, as configured, add to them: the saved walk counts while
        // the latest stops show it (a quarter of them at three times the walk do), and the
        // configured one is back once they are all this drive's
        let mut next = BiasWalkMatch::restored(m.evidence());
        let mut draw = Normal(21);
        let mut raised = [false; BIAS_WALK_STOPS_KEPT];
        for r in raised.iter_mut() {
            let y = (prior + q * q * 60.0).sqrt() * draw.draw();
            next.add(y, prior + q * q * 60.0, 60.0, q * q * 60.0);
            *r = next.shown(q).is_some();
        }
        assert!(raised[..32].iter().all(|&r| r), "{raised:?}");
        assert!(!raised[BIAS_WALK_STOPS_KEPT - 1], "{raised:?}");
        // what cannot be a stop's evidence is left out
        let odd = [
            (f64::NAN, 60.0, 1.0),
            (-1.0, 60.0, 1.0),
            (1.0, 10.0, 1.0),
            (1.0, 60.0, -1.0),
            // a variance whose weight would overflow, a walk of a year, a square of 3 rad/s
            (1e-200, 60.0, 1e-200),
            (prior, 3e7, prior),
            (prior, 60.0, 9.0),
        ];
        assert_eq!(BiasWalkMatch::restored(odd), BiasWalkMatch::default());
    }

    #[test]
    fn standstill_noise_is_pooled_over_the_stops_and_a_floor_under_the_configured_one() {
        let mut s = StandstillNoise::default();
        // 40 block differences are not yet enough to count
        s.add(40.0 * 4e-8, 40);
        assert_eq!(s.arw(), None);
        assert_eq!(s.arw_in_use(1e-4), 1e-4);
        // 40 more at a quarter of the variance: (40 x 4 + 40 x 1) / 80 = 2.5e-8 rad^2/s
        s.add(40.0 * 1e-8, 40);
        let pooled = 2.5e-8_f64.sqrt();
        assert!((s.arw().unwrap() - pooled).abs() < 1e-12);
        // louder than configured: the stops'; quieter: the configuration's
        assert_eq!(s.arw_in_use(1e-4), pooled);
        assert_eq!(s.arw_in_use(1e-3), 1e-3);
        // what cannot be a measurement is ignored
        s.add(f64::NAN, 500);
        s.add(1.0, 0);
        assert!((s.arw().unwrap() - pooled).abs() < 1e-12);
        // a saved estimate weighs at most STANDSTILL_NOISE_MAX_BLOCKS, and one louder than
        // any sensor is none: a state file cannot overflow the count or deafen the filter
        let mut r = StandstillNoise::restored(pooled, u64::MAX);
        assert_eq!(r.pooled().unwrap().1, STANDSTILL_NOISE_MAX_BLOCKS);
        r.add(40.0 * 4e-8, u64::MAX);
        assert_eq!(r.pooled().unwrap().1, u64::MAX);
        assert!(r.arw().unwrap().is_finite());
        assert_eq!(StandstillNoise::restored(11.0 * DEG, 100).pooled(), None);
    }

    #[test]
    fn the_gate_thresholds_are_chi_square_quantiles() {
        let mut cfg = Config::default();
        cfg.beacons.gate_probability = 0.95;
        let n = Noise::from_config(&cfg);
        assert!((n.gate_chi2 - 5.991).abs() < 1e-3, "{}", n.gate_chi2);
        assert!((n.gate_chi2_1d - 3.841).abs() < 1e-3, "{}", n.gate_chi2_1d);
        assert!((normal_quantile(0.975) - 1.959_964).abs() < 1e-6);
        assert!((normal_quantile(0.025) + 1.959_964).abs() < 1e-6);
        assert!((normal_quantile(1.0 - 1e-6) - 4.753_424).abs() < 1e-5);
    }
}
