//! The retrospective correction: a fixed-interval (Rauch-Tung-Striebel) smoother over the
//! buffered stretch, and the re-integration of the stretch with what it learnt.
//!
//! A stretch runs from one anchor (a fix, or a stop's bias observation) to the next, with
//! no observation inside it; the filter records a [`Node`] every
//! `[integration] smoother_interval_s`. At the next anchor the update corrects the state
//! at the stretch's end by `dx`; the smoother carries that correction back through the
//! nodes,
//!
//! ```text
//! dx_k = P_k Phi_k^T (P_{k+1}^-)^-1 dx_{k+1}
//! ```
//!
//! (the RTS gain applied to the smoothed correction of the next node; with no update
//! between the nodes the filtered and predicted means coincide there), which gives the
//! calibration over the whole stretch as the end's observation implies it, and the pose at
//! its start. The engine then re-runs the nominal trajectory over the buffered inputs from
//! that start with the smoothed calibration interpolated in time: the first-order
//! correction the update made through the correlations becomes the exact non-linear one.
//!
//! For two stops and a bias random walk the smoothed bias between them is the linear
//! interpolation of the two measurements: the paper's interpolated zero point, a special
//! case. A drift rate, a temperature term or an anchor that is a fix give what the model
//! says instead.

use super::state::{Calibration, DIM, Matrix, Node, Vector};

/// The smoothed correction of the first node (the stretch's start), and the smoothed
/// calibration at every node into `out` (time, calibration). `None` when a predicted
/// covariance cannot be factored (the caller keeps the filter's first-order result).
pub fn smooth(
    nodes: &[Node],
    dx_end: &Vector,
    out: &mut Vec<(i64, Calibration)>,
) -> Option<Vector> {
    out.clear();
    let last = nodes.last()?;
    let mut dx = *dx_end;
    let mut smoothed = last.cal;
    smoothed.inject(&dx);
    out.push((last.t_us, smoothed));
    for node in nodes[..nodes.len() - 1].iter().rev() {
        let v = solve_scaled(&node.p_next, &dx)?;
        dx = node.p * node.phi.transpose() * v;
        if dx.iter().any(|x| !x.is_finite()) {
            return None;
        }
        let mut cal = node.cal;
        cal.inject(&dx);
        out.push((node.t_us, cal));
    }
    out.reverse();
    Some(dx)
}

/// `A^-1 b` for a symmetric positive definite `A`, by Cholesky on `D A D` with `D` the
/// inverse square roots of `A`'s diagonal: the states' units differ by many orders of
/// magnitude (m^2 against (rad/s^2)^2), their correlations do not.
fn solve_scaled(a: &Matrix, b: &Vector) -> Option<Vector> {
    let mut d = Vector::zeros();
    for i in 0..DIM {
        let v = a[(i, i)];
        if !(v > 0.0) || !v.is_finite() {
            return None;
        }
        d[i] = 1.0 / v.sqrt();
    }
    let scaled = Matrix::from_fn(|r, c| a[(r, c)] * d[r] * d[c]);
    let chol = scaled.cholesky()?;
    let y = chol.solve(&b.component_mul(&d));
    Some(y.component_mul(&d))
}

/// The smoothed calibration at `t_us`: linear between the nodes, held beyond them.
pub fn calibration_at(smoothed: &[(i64, Calibration)], t_us: i64) -> Option<Calibration> {
    let i = smoothed.partition_point(|(t, _)| *t <= t_us);
    match (
        i.checked_sub(1).map(|j| smoothed[j]),
        smoothed.get(i).copied(),
    ) {
        (Some((ta, a)), Some((tb, b))) if tb > ta => {
            Some(a.lerp(&b, (t_us - ta) as f64 / (tb - ta) as f64))
        }
        (Some((_, a)), _) => Some(a),
        (None, Some((_, b))) => Some(b),
        (None, None) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::engine::noise::Noise;
    use crate::engine::state::{BIAS, Filter, PSI};

    #[test]
    fn between_two_bias_measurements_the_smoothed_bias_is_their_interpolation() {
        // a pure random-walk bias, measured exactly at the start (variance ~0) and known
        // to be 0.1 deg/s higher at the end: the smoother puts the bias on the straight
        // line between the two, and the heading at the start needs no correction.
        let mut cfg = Config::default();
        cfg.filter.bias_drift_sigma_dps_per_s = 0.0;
        cfg.filter.bias_drift_random_walk_dps_per_s_per_sqrt_s = 0.0;
        let noise = Noise::from_config(&cfg);
        let mut f = Filter::new(Calibration::nominal(0.0), &noise);
        f.p[(BIAS, BIAS)] = 1e-14;
        f.log.configure(1_000_000, 1000);
        f.start_stretch(0);
        let mut t = 0;
        for _ in 0..100 {
            for _ in 0..100 {
                t += 10_000;
                f.predict_turn(&noise, 0.01, 0.0, 0.0);
            }
            f.record(t);
        }
        // the end's correction: the bias is 0.1 deg/s higher, exactly, and everything the
        // bias correlates with moves with it (the filter's gain for an exact measurement)
        let step = 0.1f64.to_radians();
        let dx = f.p.column(BIAS) * (step / f.p[(BIAS, BIAS)]);
        let mut out = Vec::new();
        let start = smooth(f.log.nodes(), &dx, &mut out).unwrap();
        assert!(
            start[BIAS].abs() < 1e-9 && start[PSI].abs() < 1e-6,
            "{start:?}"
        );
        for (t_us, cal) in &out {
            let expected = step * *t_us as f64 / t as f64;
            assert!(
                (cal.bias - expected).abs() < 1e-3 * step,
                "at {t_us}: {} vs {expected}",
                cal.bias
            );
        }
        let mid = calibration_at(&out, t / 2).unwrap();
        assert!((mid.bias - step / 2.0).abs() < 1e-3 * step);
    }
}
