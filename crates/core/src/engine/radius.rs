//! The 95 % radius of a 2-D Gaussian position error, from its covariance.
//!
//! DR_STATUS.ErrorRadius claims: the true position lies within this horizontal radius with
//! 95 % probability. For an error `x ~ N(0, P)` with eigenvalues `l1 >= l2` of `P` the
//! radius is `sqrt(l1) f(l2 / l1)`, where `f(rho)` solves
//! `P(x1^2 + x2^2 <= f^2) = 0.95` for `x1 ~ N(0, 1)`, `x2 ~ N(0, rho)`: from 1.960 (all the
//! error along one axis) to 2.448 (a circular error). `f` is computed once, by quadrature
//! and a bracketing root finder, on a grid of `rho` and interpolated, so the radius is
//! exact for a Gaussian to better than 1e-4 relative.

use std::sync::OnceLock;

/// The probability the radius contains.
pub const PROBABILITY: f64 = 0.95;
/// The radius over the standard deviation for a circular error: `sqrt(-2 ln(1 - 0.95))`.
pub const CIRCULAR_FACTOR: f64 = 2.447_746_830_680_816;

/// Grid of `rho = l2 / l1` in [0, 1].
const GRID: usize = 65;

/// The radius containing `PROBABILITY` of `N(0, [[pee, pen], [pen, pnn]])`; 0 for a
/// degenerate covariance's negative parts, infinite for a non-finite one (a NaN or an
/// infinity anywhere says nothing is known: never a small radius).
pub fn radius95(pee: f64, pen: f64, pnn: f64) -> f64 {
    if ![pee, pen, pnn].iter().all(|v| v.is_finite()) {
        return f64::INFINITY;
    }
    let (l1, l2) = eigenvalues(pee, pen, pnn);
    if !l1.is_finite() {
        return f64::INFINITY;
    }
    if l1 <= 0.0 {
        return 0.0;
    }
    l1.sqrt() * factor((l2 / l1).clamp(0.0, 1.0))
}

/// Eigenvalues (larger first, both clamped at 0) of a symmetric 2x2 matrix.
pub fn eigenvalues(a: f64, b: f64, d: f64) -> (f64, f64) {
    let mean = 0.5 * (a + d);
    let r = (0.25 * (a - d).powi(2) + b * b).sqrt();
    ((mean + r).max(0.0), (mean - r).max(0.0))
}

/// `f(rho)`, interpolated in the table.
fn factor(rho: f64) -> f64 {
    let t = table();
    let x = rho * (GRID - 1) as f64;
    let i = (x.floor() as usize).min(GRID - 2);
    let w = x - i as f64;
    t[i] * (1.0 - w) + t[i + 1] * w
}

fn table() -> &'static [f64; GRID] {
    static T: OnceLock<[f64; GRID]> = OnceLock::new();
    T.get_or_init(|| {
        let mut t = [0.0; GRID];
        for (i, v) in t.iter_mut().enumerate() {
            *v = solve(i as f64 / (GRID - 1) as f64);
        }
        t
    })
}

/// `f(rho)`: the root of `containment(r) - 0.95` between the 1-D and the circular values, by
/// regula falsi with the Illinois modification (the bracket always holds the root, and
/// convergence is superlinear): about eight quadratures per `rho` where bisection to the
/// same precision takes forty, so building the table costs a few milliseconds at start.
fn solve(rho: f64) -> f64 {
    let g = |r: f64| containment(r, rho) - PROBABILITY;
    let (mut lo, mut hi) = (1.9, 2.5);
    let (mut g_lo, mut g_hi) = (g(lo), g(hi));
    let mut r = 0.5 * (lo + hi);
    for _ in 0..60 {
        r = hi - g_hi * (hi - lo) / (g_hi - g_lo);
        let g_r = g(r);
        if g_r == 0.0 {
            break;
        }
        if (g_r > 0.0) == (g_hi > 0.0) {
            // the same end moved twice: halve the other's weight (Illinois)
            g_lo *= 0.5;
        } else {
            (lo, g_lo) = (hi, g_hi);
        }
        (hi, g_hi) = (r, g_r);
        if (hi - lo).abs() < 1e-12 {
            break;
        }
    }
    r
}

/// `P(x1^2 + x2^2 <= r^2)`, `x1 ~ N(0, 1)`, `x2 ~ N(0, rho)`: Simpson's rule over `x1`
/// of the density times `P(|x2| <= sqrt(r^2 - x1^2))`.
fn containment(r: f64, rho: f64) -> f64 {
    const STEPS: usize = 400;
    let h = 2.0 * r / STEPS as f64;
    let mut sum = 0.0;
    for k in 0..=STEPS {
        let x = -r + k as f64 * h;
        let half = (r * r - x * x).max(0.0).sqrt();
        let inner = if rho <= 0.0 {
            1.0
        } else {
            erf(half / (2.0 * rho).sqrt())
        };
        let fx = (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt() * inner;
        let w = if k == 0 || k == STEPS {
            1.0
        } else if k % 2 == 1 {
            4.0
        } else {
            2.0
        };
        sum += w * fx;
    }
    sum * h / 3.0
}

/// The error function (Abramowitz & Stegun 7.1.28, absolute error below 3e-7: it moves
/// the radius by less than 1e-6 relative).
fn erf(x: f64) -> f64 {
    const A: [f64; 6] = [
        0.070_523_078_4,
        0.042_282_012_3,
        0.009_270_527_2,
        0.000_152_014_3,
        0.000_276_567_2,
        0.000_043_063_8,
    ];
    let (s, x) = (x.signum(), x.abs());
    let p = 1.0 + x * (A[0] + x * (A[1] + x * (A[2] + x * (A[3] + x * (A[4] + x * A[5])))));
    s * (1.0 - p.powi(-16))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_s_roots_are_those_bisection_finds() {
        // the solver is faster than bisection, not different: on a grid of shapes its root
        // and a plain 60-step bisection's agree to 1e-9 and both hold 95 %
        for k in 0..=16 {
            let rho = f64::from(k) / 16.0;
            let (mut lo, mut hi) = (1.9, 2.5);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if containment(mid, rho) < PROBABILITY {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let r = solve(rho);
            assert!((r - 0.5 * (lo + hi)).abs() < 1e-9, "rho {rho}: {r} vs {lo}");
            assert!(
                (containment(r, rho) - PROBABILITY).abs() < 1e-9,
                "rho {rho}"
            );
        }
    }

    #[test]
    fn a_circular_error_has_the_rayleigh_radius() {
        // P(r <= R) = 1 - exp(-R^2 / 2 sigma^2) = 0.95  ->  R = 2.4477 sigma
        let r = radius95(4.0, 0.0, 4.0);
        assert!((r / 2.0 - (-2.0 * 0.05f64.ln()).sqrt()).abs() < 1e-4, "{r}");
        assert!((CIRCULAR_FACTOR - (-2.0 * 0.05f64.ln()).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn an_error_along_one_axis_has_the_normal_radius() {
        let r = radius95(9.0, 0.0, 0.0);
        assert!((r / 3.0 - 1.959_964).abs() < 1e-4, "{r}");
    }

    #[test]
    fn rotation_does_not_change_the_radius() {
        let (l1, l2) = (5.0f64, 0.7f64);
        let base = radius95(l1, 0.0, l2);
        for deg in [10.0f64, 45.0, 100.0, 170.0] {
            let (s, c) = deg.to_radians().sin_cos();
            let (a, b, d) = (
                l1 * c * c + l2 * s * s,
                (l1 - l2) * s * c,
                l1 * s * s + l2 * c * c,
            );
            assert!((radius95(a, b, d) - base).abs() < 1e-9, "{deg}");
        }
    }

    #[test]
    fn the_radius_contains_95_percent_of_a_sampled_elliptic_error() {
        // a deterministic quasi-random sample (Box-Muller over a Halton sequence)
        let (sx, sy) = (3.0, 1.0);
        let r = radius95(sx * sx, 0.0, sy * sy);
        let n = 200_000;
        let halton = |mut i: usize, b: usize| {
            let (mut f, mut x) = (1.0, 0.0);
            while i > 0 {
                f /= b as f64;
                x += f * (i % b) as f64;
                i /= b;
            }
            x
        };
        let inside = (1..=n)
            .filter(|&i| {
                let (u, v) = (halton(i, 2), halton(i, 3));
                let m = (-2.0 * u.ln()).sqrt();
                let (x, y) = (
                    m * (std::f64::consts::TAU * v).cos(),
                    m * (std::f64::consts::TAU * v).sin(),
                );
                (x * sx).hypot(y * sy) <= r
            })
            .count();
        let frac = inside as f64 / n as f64;
        assert!((frac - 0.95).abs() < 0.002, "{frac}");
    }

    #[test]
    fn degenerate_and_non_finite_covariances_give_safe_radii() {
        assert_eq!(radius95(0.0, 0.0, 0.0), 0.0);
        assert!(radius95(f64::INFINITY, 0.0, 1.0).is_infinite());
        assert!(radius95(-1.0, 0.0, -1.0) == 0.0);
        // a NaN anywhere, or infinities whose difference is NaN, is no small radius
        for (a, b, d) in [
            (f64::NAN, 0.0, 1.0),
            (1.0, f64::NAN, 1.0),
            (f64::NAN, f64::NAN, f64::NAN),
            (f64::INFINITY, 0.0, f64::INFINITY),
            (1.0, f64::NEG_INFINITY, 1.0),
        ] {
            assert!(radius95(a, b, d).is_infinite(), "{a} {b} {d}");
        }
    }
}
