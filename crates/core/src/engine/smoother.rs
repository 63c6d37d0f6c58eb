//! The retrospective correction: a fixed-interval (Rauch-Tung-Striebel) smoother over the
//! buffered stretch, iterated about the trajectory it finds (an iterated extended Kalman
//! smoother, Gauss-Newton).
//!
//! A [`Stretch`] runs from one fix to the next (from the first fix of the learning phase
//! to the fix, or the stop, that makes the bias known: `Engine::update`): the nominal
//! trajectory at its start, the motion inputs since, and the observations applied on the
//! way: the stops' bias observations and the learning phase's fixes. The filter records a
//! [`Node`] every `[integration] smoother_interval_s` and at every observation.
//! At an observation the update corrects the state at the stretch's end by `dx`; the
//! smoother carries that correction back through the nodes,
//!
//! ```text
//! x_s,k = x_k + C_k (x_s,k+1 - x-_k+1),   C_k = P_k Phi_k^T (P-_k+1)^-1
//! ```
//!
//! (`x_k` filtered at node k, `x-_k+1` predicted at the next one, before an observation
//! there), which gives the calibration over the whole stretch as the observations imply it,
//! and the pose at its start.
//!
//! The filter's update linearised the stretch about its nominal trajectory, which a large
//! error makes wrong (a bias nobody has measured turns the heading by tens of degrees
//! between two beacons; an 8 % scale error bends every turn). [`rerun`] linearises again
//! about the smoothed trajectory: it re-integrates the buffered inputs from the smoothed
//! start with the smoothed calibration, propagates the covariance from the stretch's start
//! along that trajectory, re-applies the stops' and the fixes' observations, and carries
//! the estimate's offset from the trajectory (the error mean `m`); the new observation is
//! then applied at the end about that point, `dx = m + K (z - h(x_lin) - H m)`. Iterated,
//! this is the exact non-linear estimate (Gauss-Newton on the whole stretch) where the
//! filter alone had a first-order one, with a covariance that belongs to it.
//!
//! For two stops and a bias random walk the smoothed bias between them is the linear
//! interpolation of the two measurements: the paper's interpolated zero point, a special
//! case. A drift rate, a temperature term or a fix give what the model says instead.

use super::Input;
use super::kinematics::{Kinematics, YawStep};
use super::noise::Noise;
use super::observe::{self, Innovation, TrackFix, ZeroRateBatch};
use super::state::{
    BIAS, Calibration, DIM, DRIFT, E, Filter, N, Node, NodeLog, ODO, PSI, SCALE, TEMP, Vector,
    solve_scaled,
};
use crate::config::Config;

const DEG: f64 = std::f64::consts::PI / 180.0;

/// A stop's bias observation inside the stretch, re-applied by every re-run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopEvent {
    /// Applied before `inputs[at]` (after the last input when `at` is their count).
    pub at: usize,
    pub t_us: i64,
    pub batch: ZeroRateBatch,
}

/// A fix inside the stretch (while the heading's rate error is still being learnt: see
/// `Engine::update`), re-applied by every re-run on the trajectory that re-run found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixEvent {
    /// Applied before `inputs[at]` (after the last input when `at` is their count).
    pub at: usize,
    pub t_us: i64,
    pub fix: TrackFix,
    /// The bias's regressor at the fix (`Kinematics::regressor`): where the bias was
    /// being learnt, which a stop, at another speed, does not show.
    pub regressor: Option<f64>,
}

/// The buffered stretch since the last fix that ended one: the nominal trajectory at its
/// start, the motion inputs since, and the stops' and the fixes' observations among them.
#[derive(Debug, Clone, PartialEq)]
pub struct Stretch {
    /// The estimate at the start (the prior of every re-run) ...
    pub start: Kinematics,
    /// ... and where the last re-linearisation put it: the first node's reference.
    pub lin_offset: Vector,
    pub inputs: Vec<(i64, Input)>,
    pub stops: Vec<StopEvent>,
    pub fixes: Vec<FixEvent>,
    pub max_inputs: usize,
}

/// The stretch re-run about its smoothed trajectory: the nominal pose (`kin`) and the
/// filter at the stretch's end, linearised along that trajectory: `filter.p` the predicted
/// covariance, `filter.cal` the smoothed calibration there, `filter.dx` the estimate's
/// offset from this linearisation point (apply the end's observation with
/// [`super::observe::Innovation::apply_about`]); `filter.log` the nodes of this
/// linearisation.
pub struct Rerun {
    pub kin: Kinematics,
    pub filter: Filter,
}

/// Re-runs `stretch` (whose first node is `node0`) from the smoothed start
/// `stretch.start + start_dx` with the smoothed calibration `smoothed` (from
/// [`smooth`]), re-applying the stops' and the fixes' observations (each on the re-run's
/// own trajectory), up to the end at the last smoothed node's time.
#[allow(clippy::too_many_arguments)]
pub fn rerun(
    cfg: &Config,
    noise: &Noise,
    stretch: &Stretch,
    node0: &Node,
    node_log: &NodeLog,
    learn: &[bool; DIM],
    start_dx: &Vector,
    smoothed: &[(i64, Calibration)],
) -> Option<Rerun> {
    let mut kin = stretch.start.clone();
    kin.east += start_dx[E];
    kin.north += start_dx[N];
    kin.heading += start_dx[PSI];
    let mut filter = Filter {
        cal: smoothed.first()?.1,
        p: node0.p,
        log: node_log.empty_like(),
        learn: *learn,
        dx: Vector::zeros(),
    };
    filter.dx[E] = -start_dx[E];
    filter.dx[N] = -start_dx[N];
    filter.dx[PSI] = -start_dx[PSI];
    // the estimate's calibration (absolute): the start's, drifting, moved by the stops
    let mut mean = node0.cal;
    mean.inject(&node0.dx);
    let offset = |dx: &mut Vector, mean: &Calibration, lin: &Calibration| {
        for (i, d) in [
            (BIAS, mean.bias - lin.bias),
            (DRIFT, mean.drift - lin.drift),
            (TEMP, mean.temp_coeff - lin.temp_coeff),
            (SCALE, mean.scale - lin.scale),
            (ODO, mean.odo_scale - lin.odo_scale),
        ] {
            dx[i] = if learn[i] { d } else { 0.0 };
        }
    };
    // the inputs come in time order: the node before each is found from the last one's
    let cursor = std::cell::Cell::new(0usize);
    let lin_at = |filter: &mut Filter, mean: &Calibration, t_us: i64| -> Option<()> {
        let lin = calibration_near(smoothed, t_us, &cursor)?;
        filter.cal = Calibration {
            temp_ref: filter.cal.temp_ref.or(lin.temp_ref),
            ..lin
        };
        offset(&mut filter.dx, mean, &filter.cal);
        Some(())
    };
    lin_at(&mut filter, &mean, node0.t_us)?;
    filter.start_stretch(node0.t_us);
    let mut stops = stretch.stops.iter().peekable();
    let mut fixes = stretch.fixes.iter().peekable();
    let max_gap_s = cfg.integration.max_gap_s;
    // the observations before input `at` (`None`: all that are left), in time order
    let mut observe_before = |at: Option<usize>,
                              kin: &Kinematics,
                              filter: &mut Filter,
                              mean: &mut Calibration|
     -> Option<()> {
        loop {
            let due = |e_at: usize| at.is_none_or(|i| e_at == i);
            let stop = stops.peek().filter(|e| due(e.at)).map(|e| e.t_us);
            let fix = fixes.peek().filter(|e| due(e.at)).map(|e| e.t_us);
            let fix_first = match (stop, fix) {
                (None, None) => return Some(()),
                (Some(ts), Some(tf)) => tf < ts,
                (stop, _) => stop.is_none(),
            };
            if fix_first {
                let ev = fixes.next()?;
                lin_at(filter, mean, ev.t_us)?;
                filter.close_node(ev.t_us);
                let inn = ev.fix.on(noise, filter, kin, max_gap_s)?;
                apply_inside(filter, mean, &inn);
            } else {
                let ev = stops.next()?;
                lin_at(filter, mean, ev.t_us)?;
                filter.close_node(ev.t_us);
                let inn = observe::zero_rate(noise, filter, &ev.batch, ev.t_us)?;
                apply_inside(filter, mean, &inn);
            }
        }
    };
    for (i, &(t_us, input)) in stretch.inputs.iter().enumerate() {
        observe_before(Some(i), &kin, &mut filter, &mut mean)?;
        lin_at(&mut filter, &mean, t_us)?;
        kin.update_stopped(cfg, t_us);
        match input {
            Input::YawRate {
                deg_s,
                temperature_c,
            } => match kin.yaw(cfg, &mut filter.cal, t_us, deg_s * DEG, temperature_c) {
                YawStep::Turn { dt, rate, dtemp } => {
                    filter.predict_turn(noise, dt, rate, dtemp);
                    mean.bias += mean.drift * dt;
                }
                YawStep::Gap {
                    dt,
                    unseen_turn_var,
                } => {
                    filter.predict_unseen_turn(unseen_turn_var);
                    filter.predict_idle(noise, dt);
                    mean.bias += mean.drift * dt;
                }
                YawStep::Standing { dt, .. } => {
                    filter.predict_idle(noise, dt);
                    mean.bias += mean.drift * dt;
                }
                _ => {}
            },
            Input::Odometer { metres } => {
                if let Some(step) = kin.odometer(cfg, &filter.cal, t_us, metres) {
                    filter.predict_step(noise, &step);
                }
            }
            Input::OdometerLost { restarted } => {
                let step = kin.odometer_lost(t_us, !restarted);
                filter.predict_step(noise, &step);
            }
            _ => {}
        }
        filter.record(t_us);
    }
    observe_before(None, &kin, &mut filter, &mut mean)?;
    let (t_end, _) = *smoothed.last()?;
    lin_at(&mut filter, &mean, t_end)?;
    filter.close_node(t_end);
    (filter.dx.iter().all(|v| v.is_finite()) && filter.p.iter().all(|v| v.is_finite()))
        .then_some(Rerun { kin, filter })
}

/// An observation inside the re-run, about its trajectory: the Gauss-Newton step from the
/// error mean carried so far, which the node just closed records.
fn apply_inside<const M: usize>(filter: &mut Filter, mean: &mut Calibration, inn: &Innovation<M>) {
    let m = filter.dx;
    let d = inn.apply_about(filter, &m);
    let lin = filter.cal;
    *mean = lin;
    mean.inject(&d);
    filter.dx = d;
    filter.log.settle_last(&filter.p, &d, &m, &lin);
}

/// The smoothed corrections of the stretch, given the correction `dx_end` at its last node.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Smoothed {
    /// The first node's (the stretch's start) ...
    pub start: Vector,
    /// ... and the largest of every state's over all the nodes (absolute values): how far
    /// the smoothed trajectory lies from the one the filter linearised about.
    pub largest: Vector,
}

/// The smoothed corrections ([`Smoothed`]), and the smoothed calibration at every node into
/// `out` (time, calibration), given the correction `dx_end` at the last node; all relative
/// to the nodes' linearisation point (each node's `dx` is the prior's mean there). `None`
/// when a predicted covariance cannot be factored (the caller keeps the filter's
/// first-order result).
pub fn smooth(
    nodes: &[Node],
    dx_end: &Vector,
    learn: &[bool; DIM],
    out: &mut Vec<(i64, Calibration)>,
) -> Option<Smoothed> {
    out.clear();
    let last = nodes.last()?;
    // a consider state is never corrected, at no node
    let keep = |mut v: Vector| {
        for (i, &l) in learn.iter().enumerate() {
            if !l {
                v[i] = 0.0;
            }
        }
        v
    };
    let mut dx = keep(*dx_end);
    let mut largest = dx.abs();
    let mut smoothed = last.cal;
    smoothed.inject(&dx);
    out.push((last.t_us, smoothed));
    let mut next_predicted = last.dx_pred;
    for node in nodes[..nodes.len() - 1].iter().rev() {
        // x_s,k = x_k + C_k (x_s,k+1 - x-_k+1), each relative to the node's own
        // linearisation point (its filtered mean is `dx`, the predicted one `dx_pred`)
        let v = solve_scaled(&node.p_next, &(dx - next_predicted))?;
        dx = keep(node.dx + node.p * node.phi.transpose() * v);
        next_predicted = node.dx_pred;
        if dx.iter().any(|x| !x.is_finite()) {
            return None;
        }
        largest = largest.sup(&dx.abs());
        let mut cal = node.cal;
        cal.inject(&dx);
        out.push((node.t_us, cal));
    }
    out.reverse();
    Some(Smoothed { start: dx, largest })
}

/// The stretch a correction applies to: what the car did over it (differences of
/// [`Kinematics::travelled`], [`Kinematics::turned`], [`Kinematics::regressed`]), how long
/// it lasted (s), and the yaw-rate scale's nominal value at its end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StretchShape {
    pub travelled_m: f64,
    pub turned_rad: f64,
    pub regressed: f64,
    pub duration_s: f64,
    pub scale: f64,
}

/// How far the filter's first-order update can be off at the stretch's end: the terms of
/// second order in the smoothed corrections ([`Smoothed::largest`]: heading `dpsi`, bias
/// `db`, temperature coefficient `dc`, scale `ds`, odometer scale `dodo`) that linearising
/// about the old trajectory leaves out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SecondOrder {
    /// In the heading (rad), which the car then carries on: the rate is
    /// `(measured - b - c dT) / (1 + s)`, of second order in the scale with itself
    /// (`ds^2 turned`) and with the bias and the coefficient (`ds db duration`,
    /// `ds dc regressed`), each over `(1 + s)^2` from the derivatives of `1 / (1 + s)`.
    pub heading_rad: f64,
    /// In the position (m): a heading off by `dpsi` moves it `dpsi^2 / 2` per metre along
    /// its direction, and `dodo dpsi` with the odometer scale; and the heading's own
    /// second-order error, carried over the stretch.
    pub position_m: f64,
}

impl SecondOrder {
    pub fn of(largest: &Vector, shape: &StretchShape) -> Self {
        let (dpsi, db, dc, ds, dodo) = (
            largest[PSI],
            largest[BIAS],
            largest[TEMP],
            largest[SCALE],
            largest[ODO],
        );
        let k = (1.0 + shape.scale).max(0.5).powi(-2);
        let heading_rad = k
            * ds
            * (ds * shape.turned_rad.abs()
                + db * shape.duration_s.abs()
                + dc * shape.regressed.abs());
        let position_m = shape.travelled_m.abs() * (0.5 * dpsi * dpsi + dodo * dpsi + heading_rad);
        Self {
            heading_rad,
            position_m,
        }
    }
}

/// The smoothed calibration at `t_us`: linear between the nodes, held beyond them. For
/// times that mostly increase: the search starts from `cursor` (the previous call's node)
/// and leaves it at this one's, so a pass in time order costs a step per node rather than
/// a binary search per input.
fn calibration_near(
    smoothed: &[(i64, Calibration)],
    t_us: i64,
    cursor: &std::cell::Cell<usize>,
) -> Option<Calibration> {
    let mut i = cursor.get().min(smoothed.len());
    if i > 0 && smoothed[i - 1].0 > t_us {
        i = smoothed.partition_point(|(t, _)| *t <= t_us);
    }
    while i < smoothed.len() && smoothed[i].0 <= t_us {
        i += 1;
    }
    cursor.set(i);
    interpolate(smoothed, i, t_us)
}

/// The calibration at `t_us` between node `i - 1` (at or before it) and node `i` (after).
fn interpolate(smoothed: &[(i64, Calibration)], i: usize, t_us: i64) -> Option<Calibration> {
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

    /// The reference: a binary search per time.
    fn calibration_at(smoothed: &[(i64, Calibration)], t_us: i64) -> Option<Calibration> {
        let i = smoothed.partition_point(|(t, _)| *t <= t_us);
        interpolate(smoothed, i, t_us)
    }

    #[test]
    fn the_cursor_search_finds_what_the_binary_search_finds() {
        let nodes: Vec<(i64, Calibration)> = (0..20)
            .map(|k| {
                let mut c = Calibration::nominal(0.0);
                c.bias = k as f64 * 1e-3;
                (k * 1000, c)
            })
            .collect();
        let cursor = std::cell::Cell::new(0);
        // forwards, repeated, before the first node, after the last, and backwards
        for t in [
            -500, 0, 0, 10, 999, 1000, 1500, 7250, 7250, 19_000, 30_000, 4200, 3999, 0,
        ] {
            assert_eq!(
                calibration_near(&nodes, t, &cursor),
                calibration_at(&nodes, t),
                "t = {t}"
            );
        }
        assert_eq!(calibration_near(&[], 5, &cursor), None);
    }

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
        let start = smooth(f.log.nodes(), &dx, &[true; DIM], &mut out)
            .unwrap()
            .start;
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

    #[test]
    fn the_second_order_terms_are_the_heading_s_square_and_the_scale_s() {
        let shape = |travelled_m, turned_rad, regressed, duration_s| StretchShape {
            travelled_m,
            turned_rad,
            regressed,
            duration_s,
            scale: 0.0,
        };
        let of = |d: &Vector, s: StretchShape| SecondOrder::of(d, &s);
        let mut d = Vector::zeros();
        let none = of(&d, shape(1000.0, 10.0, 100.0, 100.0));
        assert_eq!((none.heading_rad, none.position_m), (0.0, 0.0));
        // a milliradian over a kilometre: the position along it is off by 1 - cos, half a
        // millimetre; the heading itself is exact (linear in every correction but the scale)
        d[PSI] = 1e-3;
        let e = of(&d, shape(1000.0, 0.0, 0.0, 0.0));
        assert!(
            (e.position_m - 1000.0 * (1.0 - 1e-3f64.cos())).abs() < 1e-9,
            "{e:?}"
        );
        assert_eq!(e.heading_rad, 0.0);
        // ... and with the odometer scale corrected too, their product
        d[ODO] = 1e-3;
        assert!((of(&d, shape(1000.0, 0.0, 0.0, 0.0)).position_m - 1.5e-3).abs() < 1e-9);
        // a scale correction of 1e-3 over a full turn bends the heading by 2 pi 1e-6 (the
        // second derivative of turn / (1 + s)), a bias correction with it by the product
        // over the stretch's time, a coefficient's over the regressor's integral
        let mut s = Vector::zeros();
        s[SCALE] = 1e-3;
        let turn = std::f64::consts::TAU;
        let e = of(&s, shape(1000.0, turn, 0.0, 0.0));
        assert!((e.heading_rad - turn * 1e-6).abs() < 1e-15, "{e:?}");
        assert!((e.position_m - 1000.0 * turn * 1e-6).abs() < 1e-12, "{e:?}");
        s[BIAS] = 1e-4;
        s[TEMP] = 1e-5;
        let e = of(&s, shape(1000.0, turn, 300.0, 100.0));
        let heading = 1e-3 * (1e-3 * turn + 1e-4 * 100.0 + 1e-5 * 300.0);
        assert!((e.heading_rad - heading).abs() < 1e-15, "{e:?}");
        // a scale already 10 % low makes the same corrections weigh 1 / 0.9^2 more
        let low = SecondOrder::of(
            &s,
            &StretchShape {
                scale: -0.1,
                ..shape(1000.0, turn, 300.0, 100.0)
            },
        );
        assert!((low.heading_rad - heading / 0.81).abs() < 1e-15, "{low:?}");
    }
}
