//! Routes: the lane centre line as straights, arcs, stops and reversing, with a speed
//! profile and the beacons placed along it.
//!
//! A route is described by its *route coordinate* `s` (metres): the length of centre line
//! driven so far, increasing during forward driving *and* during reversing (it is the
//! odometer of the centre line, not a signed position). Beacons sit at values of `s`; stops
//! have zero length. Geometry is computed analytically from the start pose, segment after
//! segment, so a loop built with [`RouteBuilder::closed_loop`] returns to its start point to
//! rounding error (femtometres), and its net turn is exactly what its corners add up to.
//!
//! Angles: internally `psi` is the mathematical angle of the direction of travel of the
//! centre line, counter-clockwise from east, in radians. A positive arc turn is a left turn.
//! The contract's heading (clockwise from north, degrees) is [`heading_deg_from_psi`].

use std::f64::consts::{PI, TAU};

/// Errors while building a route. They are programming errors of a scenario definition,
/// reported instead of silently producing a wrong geometry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RouteError {
    #[error("segment parameter out of range: {0}")]
    BadSegment(String),
    #[error("loop/polyline geometry: {0}")]
    Geometry(String),
    #[error("position s = {0:.3} m is outside the route or not on a forward segment")]
    NotOnRoute(f64),
    #[error(
        "beacon {id} passed again {distance_m:.3} m away from (or {heading_diff_deg:.2} deg off) its first passage"
    )]
    InconsistentBeacon {
        id: u16,
        distance_m: f64,
        heading_diff_deg: f64,
    },
}

/// Contract heading (clockwise from north, degrees, [0, 360)) from a mathematical angle.
pub fn heading_deg_from_psi(psi_rad: f64) -> f64 {
    let h = (90.0 - psi_rad.to_degrees()).rem_euclid(360.0);
    if h >= 360.0 { 0.0 } else { h }
}

/// Mathematical angle (CCW from east, radians) from a contract heading.
pub fn psi_from_heading_deg(heading_deg: f64) -> f64 {
    (90.0 - heading_deg).to_radians()
}

/// A point and a direction of travel of the centre line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub east_m: f64,
    pub north_m: f64,
    /// Direction of the vehicle's nose, CCW from east, radians.
    pub psi_rad: f64,
}

impl Pose {
    /// A pose from a contract heading (clockwise from north, degrees).
    pub fn new(east_m: f64, north_m: f64, heading_deg: f64) -> Self {
        Self {
            east_m,
            north_m,
            psi_rad: psi_from_heading_deg(heading_deg),
        }
    }
    pub fn heading_deg(&self) -> f64 {
        heading_deg_from_psi(self.psi_rad)
    }
}

/// What a segment does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SegmentKind {
    Straight {
        length_m: f64,
    },
    /// `turn_deg > 0` turns left (counter-clockwise seen from above).
    Arc {
        radius_m: f64,
        turn_deg: f64,
    },
    /// Standing still (speed 0) for a while.
    Stop {
        duration_s: f64,
    },
    /// Backing up in a straight line; the nose keeps its direction.
    Reverse {
        length_m: f64,
    },
}

/// One segment and the cruise speed the driver aims for on it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub kind: SegmentKind,
    /// Target speed (m/s); arcs are further limited by the lateral acceleration limit.
    pub cruise_mps: f64,
}

impl Segment {
    /// Length of centre line this segment covers (0 for a stop).
    pub fn length_m(&self) -> f64 {
        match self.kind {
            SegmentKind::Straight { length_m } | SegmentKind::Reverse { length_m } => length_m,
            SegmentKind::Arc { radius_m, turn_deg } => radius_m * turn_deg.to_radians().abs(),
            SegmentKind::Stop { .. } => 0.0,
        }
    }
}

/// The driver's limits that shape the speed profile.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DriveLimits {
    /// Longitudinal acceleration when speeding up (m/s^2).
    pub accel_mps2: f64,
    /// Deceleration when braking (m/s^2, positive).
    pub decel_mps2: f64,
    /// Lateral acceleration allowed in arcs: speed <= sqrt(a_lat * R).
    pub lateral_mps2: f64,
    /// Cruise speed while reversing (m/s).
    pub reverse_mps: f64,
}

impl Default for DriveLimits {
    fn default() -> Self {
        Self {
            accel_mps2: 1.0,
            decel_mps2: 1.5,
            lateral_mps2: 2.0,
            reverse_mps: 1.5,
        }
    }
}

/// A beacon passage: beacon `id` is directly above the centre line at route coordinate `s_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeaconPass {
    pub id: u16,
    pub s_m: f64,
}

/// Where a beacon stands (on the centre line) in the local east/north frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeaconPoint {
    pub id: u16,
    pub east_m: f64,
    pub north_m: f64,
}

/// The centre line at one route coordinate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentrePoint {
    pub east_m: f64,
    pub north_m: f64,
    /// Direction of motion along increasing `s` (for reversing: backwards of the nose).
    pub tangent_psi_rad: f64,
    /// Signed curvature of the centre line w.r.t. the left of the tangent (1/m).
    pub curvature: f64,
    /// True on a reverse segment.
    pub reverse: bool,
    /// Where on the road the car is: the route coordinate at which it first drove over this
    /// ground (`s` less twice the length backed up before; on a reverse segment it falls).
    /// What belongs to the road and not to the drive, the lane wander, is read there.
    pub ground_s_m: f64,
}

/// A built route: start pose, segments, beacon passages and driving limits.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    pub start: Pose,
    pub segments: Vec<Segment>,
    /// Passages in increasing `s`.
    pub passes: Vec<BeaconPass>,
    pub limits: DriveLimits,
    /// Geometric pieces (non-stop segments) with their start `s` and pose, for lookup.
    pieces: Vec<Piece>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Piece {
    s0: f64,
    s1: f64,
    e0: f64,
    n0: f64,
    /// Direction of travel of the nose at the start.
    psi0: f64,
    /// The ground coordinate at `s0` ([`CentrePoint::ground_s_m`]).
    g0: f64,
    kind: SegmentKind,
}

impl Piece {
    fn centre_at(&self, s: f64) -> CentrePoint {
        let u = (s - self.s0).clamp(0.0, self.s1 - self.s0);
        match self.kind {
            SegmentKind::Straight { .. } => CentrePoint {
                east_m: self.e0 + u * self.psi0.cos(),
                north_m: self.n0 + u * self.psi0.sin(),
                tangent_psi_rad: self.psi0,
                curvature: 0.0,
                reverse: false,
                ground_s_m: self.g0 + u,
            },
            SegmentKind::Reverse { .. } => CentrePoint {
                east_m: self.e0 - u * self.psi0.cos(),
                north_m: self.n0 - u * self.psi0.sin(),
                tangent_psi_rad: self.psi0 + PI,
                curvature: 0.0,
                reverse: true,
                ground_s_m: self.g0 - u,
            },
            SegmentKind::Arc { radius_m, turn_deg } => {
                let sigma = turn_deg.signum();
                let (ce, cn) = arc_centre(self.e0, self.n0, self.psi0, radius_m, sigma);
                let psi = self.psi0 + sigma * u / radius_m;
                CentrePoint {
                    east_m: ce + sigma * radius_m * psi.sin(),
                    north_m: cn - sigma * radius_m * psi.cos(),
                    tangent_psi_rad: psi,
                    curvature: sigma / radius_m,
                    reverse: false,
                    ground_s_m: self.g0 + u,
                }
            }
            SegmentKind::Stop { .. } => unreachable!("stops are not pieces"),
        }
    }
}

fn arc_centre(e: f64, n: f64, psi: f64, radius: f64, sigma: f64) -> (f64, f64) {
    (
        e - sigma * radius * psi.sin(),
        n + sigma * radius * psi.cos(),
    )
}

/// The pose after driving `seg` from `p` (exact, analytic).
fn advance(p: Pose, seg: &SegmentKind) -> Pose {
    match *seg {
        SegmentKind::Straight { length_m } => Pose {
            east_m: p.east_m + length_m * p.psi_rad.cos(),
            north_m: p.north_m + length_m * p.psi_rad.sin(),
            psi_rad: p.psi_rad,
        },
        SegmentKind::Reverse { length_m } => Pose {
            east_m: p.east_m - length_m * p.psi_rad.cos(),
            north_m: p.north_m - length_m * p.psi_rad.sin(),
            psi_rad: p.psi_rad,
        },
        SegmentKind::Arc { radius_m, turn_deg } => {
            let sigma = turn_deg.signum();
            let (ce, cn) = arc_centre(p.east_m, p.north_m, p.psi_rad, radius_m, sigma);
            let psi = p.psi_rad + turn_deg.to_radians();
            Pose {
                east_m: ce + sigma * radius_m * psi.sin(),
                north_m: cn - sigma * radius_m * psi.cos(),
                psi_rad: psi,
            }
        }
        SegmentKind::Stop { .. } => p,
    }
}

impl Route {
    /// The same route turned about the local frame's origin by `angle_deg` clockwise (every
    /// heading on it `angle_deg` more): the same road, the same units along it, running
    /// another way on the map. (A scenario's faults fixed to the map, the long drive's
    /// spoofed unit, do not turn with it.)
    pub fn turned(&self, angle_deg: f64) -> Self {
        let (sin, cos) = angle_deg.to_radians().sin_cos();
        let p = self.start;
        let start = Pose {
            east_m: p.east_m * cos + p.north_m * sin,
            north_m: -p.east_m * sin + p.north_m * cos,
            psi_rad: p.psi_rad - angle_deg.to_radians(),
        };
        Self::from_parts(
            start,
            self.segments.clone(),
            self.passes.clone(),
            self.limits,
        )
    }

    fn from_parts(
        start: Pose,
        segments: Vec<Segment>,
        mut passes: Vec<BeaconPass>,
        limits: DriveLimits,
    ) -> Self {
        let mut pieces = Vec::with_capacity(segments.len());
        let mut p = start;
        let mut s = 0.0;
        let mut g = 0.0;
        for seg in &segments {
            let len = seg.length_m();
            if !matches!(seg.kind, SegmentKind::Stop { .. }) {
                pieces.push(Piece {
                    s0: s,
                    s1: s + len,
                    e0: p.east_m,
                    n0: p.north_m,
                    psi0: p.psi_rad,
                    g0: g,
                    kind: seg.kind,
                });
                g += if matches!(seg.kind, SegmentKind::Reverse { .. }) {
                    -len
                } else {
                    len
                };
            }
            p = advance(p, &seg.kind);
            s += len;
        }
        passes.sort_by(|a, b| a.s_m.total_cmp(&b.s_m));
        Self {
            start,
            segments,
            passes,
            limits,
            pieces,
        }
    }

    /// Total centre-line length (forward + reverse), metres.
    pub fn length_m(&self) -> f64 {
        self.segments.iter().map(Segment::length_m).sum()
    }

    /// The pose after the last segment (unwrapped angle: a loop ends at start psi + 2 pi).
    pub fn end_pose(&self) -> Pose {
        self.segments
            .iter()
            .fold(self.start, |p, s| advance(p, &s.kind))
    }

    /// Sum of all arc turns, degrees (a closed counter-clockwise loop adds 360).
    pub fn net_turn_deg(&self) -> f64 {
        self.segments
            .iter()
            .map(|s| match s.kind {
                SegmentKind::Arc { turn_deg, .. } => turn_deg,
                _ => 0.0,
            })
            .sum()
    }

    /// The centre line at route coordinate `s` (clamped to the route). On the boundary of
    /// two pieces the later one wins.
    pub fn centre_at(&self, s: f64) -> CentrePoint {
        match self.pieces.get(self.piece_index(s)) {
            Some(p) => p.centre_at(s),
            None => self.standing_point(),
        }
    }

    /// The start pose as a centre point: a route of stops only never moves.
    fn standing_point(&self) -> CentrePoint {
        CentrePoint {
            east_m: self.start.east_m,
            north_m: self.start.north_m,
            tangent_psi_rad: self.start.psi_rad,
            curvature: 0.0,
            reverse: false,
            ground_s_m: 0.0,
        }
    }

    fn piece_index(&self, s: f64) -> usize {
        let i = self.pieces.partition_point(|p| p.s0 <= s);
        i.saturating_sub(1).min(self.pieces.len().saturating_sub(1))
    }

    /// A cursor for monotone lookups (the 1 kHz truth loop walks `s` forward).
    pub fn cursor(&self) -> CentreCursor<'_> {
        CentreCursor { route: self, i: 0 }
    }

    /// Each beacon's surveyed point (its first passage); checks later passages coincide.
    pub fn beacon_points(&self) -> Result<Vec<BeaconPoint>, RouteError> {
        let mut out: Vec<(BeaconPoint, f64)> = Vec::new();
        for pass in &self.passes {
            let c = self.centre_at(pass.s_m);
            if c.reverse {
                return Err(RouteError::NotOnRoute(pass.s_m));
            }
            if let Some((bp, psi)) = out.iter().find(|(b, _)| b.id == pass.id) {
                let d = (c.east_m - bp.east_m).hypot(c.north_m - bp.north_m);
                let dpsi = wrap_pi(c.tangent_psi_rad - psi).to_degrees().abs();
                if d > 0.01 || dpsi > 1.0 {
                    return Err(RouteError::InconsistentBeacon {
                        id: pass.id,
                        distance_m: d,
                        heading_diff_deg: dpsi,
                    });
                }
            } else {
                out.push((
                    BeaconPoint {
                        id: pass.id,
                        east_m: c.east_m,
                        north_m: c.north_m,
                    },
                    c.tangent_psi_rad,
                ));
            }
        }
        Ok(out.into_iter().map(|(b, _)| b).collect())
    }
}

/// Wraps an angle into (-pi, pi].
pub fn wrap_pi(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

/// Monotone lookup of the centre line (amortised O(1) per call for increasing `s`).
pub struct CentreCursor<'a> {
    route: &'a Route,
    i: usize,
}

impl CentreCursor<'_> {
    pub fn at(&mut self, s: f64) -> CentrePoint {
        let pieces = &self.route.pieces;
        if pieces.is_empty() {
            return self.route.standing_point();
        }
        if self.i >= pieces.len() || pieces[self.i].s0 > s {
            self.i = self.route.piece_index(s);
        }
        while self.i + 1 < pieces.len() && pieces[self.i + 1].s0 <= s {
            self.i += 1;
        }
        pieces[self.i].centre_at(s)
    }
}

/// Builds a route segment by segment. Errors are kept and returned by [`build`](Self::build).
#[derive(Debug, Clone)]
pub struct RouteBuilder {
    start: Pose,
    segments: Vec<Segment>,
    passes: Vec<BeaconPass>,
    limits: DriveLimits,
    cruise_mps: f64,
    pose: Pose,
    s: f64,
    err: Option<RouteError>,
}

impl RouteBuilder {
    /// A route starting at `start`, cruising at 30 km/h until told otherwise.
    pub fn new(start: Pose) -> Self {
        Self {
            start,
            segments: Vec::new(),
            passes: Vec::new(),
            limits: DriveLimits::default(),
            cruise_mps: 30.0 / 3.6,
            pose: start,
            s: 0.0,
            err: None,
        }
    }

    pub fn limits(mut self, limits: DriveLimits) -> Self {
        self.limits = limits;
        self
    }

    /// Cruise speed for the segments that follow.
    pub fn speed_kmh(mut self, kmh: f64) -> Self {
        if !(kmh > 0.0 && kmh.is_finite()) {
            self.fail(RouteError::BadSegment(format!("speed {kmh} km/h")));
        }
        self.cruise_mps = kmh / 3.6;
        self
    }

    /// Route coordinate reached so far.
    pub fn s(&self) -> f64 {
        self.s
    }

    /// Pose reached so far.
    pub fn pose(&self) -> Pose {
        self.pose
    }

    fn fail(&mut self, e: RouteError) {
        if self.err.is_none() {
            self.err = Some(e);
        }
    }

    fn push(&mut self, kind: SegmentKind) {
        let cruise_mps = if matches!(kind, SegmentKind::Reverse { .. }) {
            self.limits.reverse_mps
        } else {
            self.cruise_mps
        };
        let seg = Segment { kind, cruise_mps };
        self.pose = advance(self.pose, &kind);
        self.s += seg.length_m();
        self.segments.push(seg);
    }

    pub fn straight(mut self, length_m: f64) -> Self {
        if !(length_m >= 0.0 && length_m.is_finite()) {
            self.fail(RouteError::BadSegment(format!(
                "straight length {length_m}"
            )));
            return self;
        }
        if length_m > 0.0 {
            self.push(SegmentKind::Straight { length_m });
        }
        self
    }

    /// An arc of `radius_m`, turning `turn_deg` (positive = left).
    pub fn arc(mut self, radius_m: f64, turn_deg: f64) -> Self {
        if !(radius_m > 0.0 && radius_m.is_finite() && turn_deg.is_finite()) {
            self.fail(RouteError::BadSegment(format!(
                "arc radius {radius_m} turn {turn_deg}"
            )));
            return self;
        }
        if turn_deg != 0.0 {
            self.push(SegmentKind::Arc { radius_m, turn_deg });
        }
        self
    }

    pub fn stop(mut self, duration_s: f64) -> Self {
        if !(duration_s > 0.0 && duration_s.is_finite()) {
            self.fail(RouteError::BadSegment(format!(
                "stop duration {duration_s}"
            )));
            return self;
        }
        self.push(SegmentKind::Stop { duration_s });
        self
    }

    /// Backs up `length_m` in a straight line (stop before and after it yourself, or use
    /// [`insert_reverse`](Self::insert_reverse)).
    pub fn reverse(mut self, length_m: f64) -> Self {
        if !(length_m > 0.0 && length_m.is_finite()) {
            self.fail(RouteError::BadSegment(format!("reverse length {length_m}")));
            return self;
        }
        self.push(SegmentKind::Reverse { length_m });
        self
    }

    /// A beacon directly above the current point.
    pub fn beacon(mut self, id: u16) -> Self {
        self.passes.push(BeaconPass { id, s_m: self.s });
        self
    }

    /// A beacon above the centre line at an earlier route coordinate `s_m`.
    pub fn beacon_at(mut self, id: u16, s_m: f64) -> Self {
        if !(0.0..=self.s).contains(&s_m) {
            self.fail(RouteError::NotOnRoute(s_m));
            return self;
        }
        self.passes.push(BeaconPass { id, s_m });
        self
    }

    /// Splits the forward segment containing `s_m` so that a segment boundary lies at
    /// `s_m`; returns the index of the first segment after the boundary.
    fn split_at(&mut self, s_m: f64) -> Option<usize> {
        let mut s = 0.0;
        for i in 0..self.segments.len() {
            let seg = self.segments[i];
            let len = seg.length_m();
            if s_m <= s + 1e-9 && !matches!(seg.kind, SegmentKind::Reverse { .. }) {
                return Some(i);
            }
            if s_m < s + len {
                let u = s_m - s;
                let (a, b) = match seg.kind {
                    SegmentKind::Straight { .. } => (
                        SegmentKind::Straight { length_m: u },
                        SegmentKind::Straight { length_m: len - u },
                    ),
                    SegmentKind::Arc { radius_m, turn_deg } => {
                        let f = u / len;
                        (
                            SegmentKind::Arc {
                                radius_m,
                                turn_deg: turn_deg * f,
                            },
                            SegmentKind::Arc {
                                radius_m,
                                turn_deg: turn_deg * (1.0 - f),
                            },
                        )
                    }
                    _ => return None,
                };
                self.segments[i] = Segment {
                    kind: a,
                    cruise_mps: seg.cruise_mps,
                };
                self.segments.insert(
                    i + 1,
                    Segment {
                        kind: b,
                        cruise_mps: seg.cruise_mps,
                    },
                );
                return Some(i + 1);
            }
            s += len;
        }
        (s_m <= s + 1e-9).then_some(self.segments.len())
    }

    /// Inserts a stop (e.g. a traffic signal) at the earlier route coordinate `s_m`.
    pub fn insert_stop(mut self, s_m: f64, duration_s: f64) -> Self {
        if !(duration_s > 0.0 && duration_s.is_finite()) {
            self.fail(RouteError::BadSegment(format!(
                "stop duration {duration_s}"
            )));
            return self;
        }
        match self.split_at(s_m) {
            Some(i) => self.segments.insert(
                i,
                Segment {
                    kind: SegmentKind::Stop { duration_s },
                    cruise_mps: 0.0,
                },
            ),
            None => self.fail(RouteError::NotOnRoute(s_m)),
        }
        self
    }

    /// Inserts a reversing manoeuvre at the earlier route coordinate `s_m`: stop 3 s, back
    /// up `length_m`, stop 3 s, drive the same `length_m` forward again. The geometry after
    /// it is unchanged; later route coordinates (and beacon passages) move by `2 length_m`.
    pub fn insert_reverse(mut self, s_m: f64, length_m: f64) -> Self {
        if !(length_m > 0.0 && length_m.is_finite() && s_m >= length_m) {
            self.fail(RouteError::BadSegment(format!(
                "reverse {length_m} m at {s_m}"
            )));
            return self;
        }
        let Some(i) = self.split_at(s_m) else {
            self.fail(RouteError::NotOnRoute(s_m));
            return self;
        };
        // The ground backed over must be straight, or the re-drive would not retrace it.
        let straight_before = {
            let mut acc = 0.0;
            let mut ok = true;
            for seg in self.segments[..i].iter().rev() {
                if acc >= length_m {
                    break;
                }
                match seg.kind {
                    SegmentKind::Straight { length_m: l } => acc += l,
                    SegmentKind::Stop { .. } => {}
                    _ => ok = false,
                }
            }
            ok && acc >= length_m - 1e-9
        };
        if !straight_before {
            self.fail(RouteError::Geometry(format!(
                "reverse at {s_m}: the {length_m} m before it must be straight"
            )));
            return self;
        }
        let cruise = self
            .segments
            .get(i.saturating_sub(1))
            .map_or(self.cruise_mps, |s| s.cruise_mps);
        let ins = [
            Segment {
                kind: SegmentKind::Stop { duration_s: 3.0 },
                cruise_mps: 0.0,
            },
            Segment {
                kind: SegmentKind::Reverse { length_m },
                cruise_mps: self.limits.reverse_mps,
            },
            Segment {
                kind: SegmentKind::Stop { duration_s: 3.0 },
                cruise_mps: 0.0,
            },
            Segment {
                kind: SegmentKind::Straight { length_m },
                cruise_mps: cruise,
            },
        ];
        self.segments.splice(i..i, ins);
        for p in &mut self.passes {
            if p.s_m > s_m {
                p.s_m += 2.0 * length_m;
            }
        }
        self.s += 2.0 * length_m;
        self
    }

    /// Drives a closed loop and returns to the current point with the current heading.
    ///
    /// `vertices` are the corners of the loop's polygon in the vehicle frame at the start
    /// (x ahead, y to the left, metres); the first must lie straight ahead (y = 0, x > 0)
    /// and the last straight behind (y = 0, x < 0), so the current point is on the closing
    /// edge. Each corner is rounded with its radius (`radii[i]`, one per vertex). With
    /// `target_length_m` the polygon is scaled about the start point so that the loop's
    /// driven length is exactly that.
    pub fn closed_loop(
        mut self,
        vertices: &[(f64, f64)],
        radii: &[f64],
        target_length_m: Option<f64>,
    ) -> Self {
        let n = vertices.len();
        if n < 3 || radii.len() != n {
            self.fail(RouteError::Geometry(
                "a loop needs >= 3 vertices and one radius each".into(),
            ));
            return self;
        }
        let (f, l) = (vertices[0], vertices[n - 1]);
        if f.1.abs() > 1e-9 || f.0 <= 0.0 || l.1.abs() > 1e-9 || l.0 >= 0.0 {
            self.fail(RouteError::Geometry(
                "first vertex must be straight ahead, last straight behind".into(),
            ));
            return self;
        }
        let mut pts = Vec::with_capacity(n + 2);
        pts.push((0.0, 0.0));
        pts.extend_from_slice(vertices);
        pts.push((0.0, 0.0));
        self.fillet_path(&pts, radii, target_length_m);
        self
    }

    /// Drives from the current point through `vertices` (vehicle frame at the start, the
    /// first straight ahead), rounding each inner vertex with its radius, and ends at the
    /// last vertex heading along the last edge. `radii` has one entry per inner vertex.
    pub fn polyline(mut self, vertices: &[(f64, f64)], radii: &[f64]) -> Self {
        let n = vertices.len();
        if n < 1 || radii.len() + 1 != n {
            self.fail(RouteError::Geometry(
                "a polyline needs one radius per inner vertex".into(),
            ));
            return self;
        }
        if vertices[0].1.abs() > 1e-9 || vertices[0].0 <= 0.0 {
            self.fail(RouteError::Geometry(
                "the first polyline vertex must be straight ahead".into(),
            ));
            return self;
        }
        let mut pts = Vec::with_capacity(n + 1);
        pts.push((0.0, 0.0));
        pts.extend_from_slice(vertices);
        self.fillet_path(&pts, radii, None);
        self
    }

    /// `pts[0]` is the current point; `pts[1..len-1]` are rounded corners with `radii`.
    fn fillet_path(&mut self, pts: &[(f64, f64)], radii: &[f64], target: Option<f64>) {
        let corners = pts.len() - 2;
        let edge = |a: (f64, f64), b: (f64, f64)| {
            ((b.0 - a.0).hypot(b.1 - a.1), (b.1 - a.1).atan2(b.0 - a.0))
        };
        let mut turns = Vec::with_capacity(corners);
        let mut tangents = Vec::with_capacity(corners);
        let mut perimeter = 0.0;
        for w in pts.windows(2) {
            perimeter += edge(w[0], w[1]).0;
        }
        for i in 0..corners {
            let (_, a_in) = edge(pts[i], pts[i + 1]);
            let (_, a_out) = edge(pts[i + 1], pts[i + 2]);
            let th = wrap_pi(a_out - a_in);
            turns.push(th);
            tangents.push(radii[i] * (th.abs() / 2.0).tan());
        }
        if radii.iter().any(|r| !(*r > 0.0 && r.is_finite()))
            || turns.iter().any(|t| t.abs() > 179.0f64.to_radians())
        {
            self.fail(RouteError::Geometry(
                "radii must be positive, corners below 179 deg".into(),
            ));
            return;
        }
        // Length driven = k * perimeter - sum(2 t - R |theta|), linear in the scale k.
        let saving: f64 = (0..corners)
            .map(|i| 2.0 * tangents[i] - radii[i] * turns[i].abs())
            .sum();
        let k = match target {
            Some(t) => (t + saving) / perimeter,
            None => 1.0,
        };
        if !(k > 0.0 && k.is_finite()) {
            self.fail(RouteError::Geometry(format!("cannot scale to {target:?}")));
            return;
        }
        for i in 0..=corners {
            let (len, a) = edge(pts[i], pts[i + 1]);
            let t_in = if i > 0 { tangents[i - 1] } else { 0.0 };
            let t_out = if i < corners { tangents[i] } else { 0.0 };
            let straight = k * len - t_in - t_out;
            if straight < -1e-9 {
                self.fail(RouteError::Geometry(format!(
                    "edge {i} too short for its corner radii ({straight:.2} m)"
                )));
                return;
            }
            if i == 0 && a.abs() > 1e-9 {
                self.fail(RouteError::Geometry(
                    "first edge must point straight ahead".into(),
                ));
                return;
            }
            self.push_straight(straight.max(0.0));
            if i < corners {
                self.push_arc(radii[i], turns[i].to_degrees());
            }
        }
    }

    fn push_straight(&mut self, l: f64) {
        if l > 0.0 {
            self.push(SegmentKind::Straight { length_m: l });
        }
    }
    fn push_arc(&mut self, r: f64, deg: f64) {
        if deg != 0.0 {
            self.push(SegmentKind::Arc {
                radius_m: r,
                turn_deg: deg,
            });
        }
    }

    pub fn build(self) -> Result<Route, RouteError> {
        if let Some(e) = self.err {
            return Err(e);
        }
        let route = Route::from_parts(self.start, self.segments, self.passes, self.limits);
        route.beacon_points()?;
        Ok(route)
    }
}

/// The speed profile in time: where along the route the car is at each instant.
///
/// The route splits into *phases*: stops, and motion blocks (maximal runs of forward
/// segments, or of reverse segments) that start and end at rest. In a block the speed limit
/// (cruise, and `sqrt(a_lat R)` on arcs) is sampled on a grid of ~0.1 m; a forward pass
/// applies the acceleration limit and a backward pass the deceleration limit, and each cell
/// is then driven at constant acceleration, which gives `s(t)` in closed form (no stall at
/// v = 0, no integration drift).
#[derive(Debug, Clone)]
pub struct Trajectory {
    phases: Vec<Phase>,
    duration_s: f64,
}

#[derive(Debug, Clone)]
struct Phase {
    t0: f64,
    t1: f64,
    s0: f64,
    reverse: bool,
    /// Empty for a stop. Else grid speeds at nodes and the cumulative time at each node.
    ds: f64,
    v: Vec<f64>,
    t: Vec<f64>,
}

/// Where the car is on the route at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RouteState {
    /// Route coordinate (m).
    pub s_m: f64,
    /// Speed along the centre line (m/s, >= 0).
    pub v_mps: f64,
    /// In a reversing block.
    pub reverse: bool,
}

const GRID_M: f64 = 0.1;

impl Trajectory {
    pub fn new(route: &Route) -> Self {
        let lim = route.limits;
        let mut phases = Vec::new();
        let mut t = 0.0;
        let mut s = 0.0;
        let segs = &route.segments;
        let mut i = 0;
        while i < segs.len() {
            match segs[i].kind {
                SegmentKind::Stop { duration_s } => {
                    phases.push(Phase {
                        t0: t,
                        t1: t + duration_s,
                        s0: s,
                        reverse: false,
                        ds: 0.0,
                        v: vec![],
                        t: vec![],
                    });
                    t += duration_s;
                    i += 1;
                }
                _ => {
                    let reverse = matches!(segs[i].kind, SegmentKind::Reverse { .. });
                    let mut j = i;
                    while j < segs.len()
                        && !matches!(segs[j].kind, SegmentKind::Stop { .. })
                        && matches!(segs[j].kind, SegmentKind::Reverse { .. }) == reverse
                    {
                        j += 1;
                    }
                    let block = &segs[i..j];
                    let len: f64 = block.iter().map(Segment::length_m).sum();
                    if len > 0.0 {
                        let ph = motion_phase(block, len, lim, t, s, reverse);
                        t = ph.t1;
                        phases.push(ph);
                    }
                    s += len;
                    i = j;
                }
            }
        }
        Self {
            phases,
            duration_s: t,
        }
    }

    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// The state at time `t_s` (clamped to [0, duration]).
    pub fn at(&self, t_s: f64) -> RouteState {
        let mut c = self.cursor();
        c.at(t_s)
    }

    /// A cursor for monotone queries in time.
    pub fn cursor(&self) -> TrajectoryCursor<'_> {
        TrajectoryCursor {
            tr: self,
            phase: 0,
            cell: 0,
        }
    }

    /// Intervals (start, end, s) the car stands still for a scripted stop.
    pub fn stops(&self) -> Vec<(f64, f64, f64)> {
        self.phases
            .iter()
            .filter(|p| p.v.is_empty())
            .map(|p| (p.t0, p.t1, p.s0))
            .collect()
    }
}

fn motion_phase(
    block: &[Segment],
    len: f64,
    lim: DriveLimits,
    t0: f64,
    s0: f64,
    reverse: bool,
) -> Phase {
    let n = ((len / GRID_M).ceil() as usize).max(2);
    let ds = len / n as f64;
    // Limit per cell: the minimum over the segments that overlap it.
    let seg_limit = |seg: &Segment| match seg.kind {
        SegmentKind::Arc { radius_m, .. } => {
            seg.cruise_mps.min((lim.lateral_mps2 * radius_m).sqrt())
        }
        _ => seg.cruise_mps,
    };
    let mut cell_lim = vec![f64::INFINITY; n];
    let mut a = 0.0;
    for seg in block {
        let b = a + seg.length_m();
        let first = ((a / ds).floor() as usize).min(n - 1);
        let last = (((b / ds).ceil() as usize).max(1) - 1).min(n - 1);
        let vl = seg_limit(seg);
        for c in cell_lim.iter_mut().take(last + 1).skip(first) {
            *c = c.min(vl);
        }
        a = b;
    }
    let mut v = vec![0.0; n + 1];
    for k in 1..n {
        v[k] = cell_lim[k - 1].min(cell_lim[k]);
    }
    for k in 1..=n {
        v[k] = v[k].min((v[k - 1] * v[k - 1] + 2.0 * lim.accel_mps2 * ds).sqrt());
    }
    v[n] = 0.0;
    for k in (0..n).rev() {
        v[k] = v[k].min((v[k + 1] * v[k + 1] + 2.0 * lim.decel_mps2 * ds).sqrt());
    }
    v[0] = 0.0;
    let mut t = vec![t0; n + 1];
    for k in 0..n {
        t[k + 1] = t[k] + 2.0 * ds / (v[k] + v[k + 1]);
    }
    Phase {
        t0,
        t1: t[n],
        s0,
        reverse,
        ds,
        v,
        t,
    }
}

/// Monotone time lookup into a [`Trajectory`].
pub struct TrajectoryCursor<'a> {
    tr: &'a Trajectory,
    phase: usize,
    cell: usize,
}

impl TrajectoryCursor<'_> {
    pub fn at(&mut self, t_s: f64) -> RouteState {
        let phases = &self.tr.phases;
        if phases.is_empty() {
            return RouteState {
                s_m: 0.0,
                v_mps: 0.0,
                reverse: false,
            };
        }
        if self.phase >= phases.len() || phases[self.phase].t0 > t_s {
            self.phase = 0;
            self.cell = 0;
        }
        while self.phase + 1 < phases.len() && phases[self.phase].t1 <= t_s {
            self.phase += 1;
            self.cell = 0;
        }
        let ph = &phases[self.phase];
        if ph.v.is_empty() {
            return RouteState {
                s_m: ph.s0,
                v_mps: 0.0,
                reverse: false,
            };
        }
        let n = ph.v.len() - 1;
        if t_s >= ph.t1 {
            return RouteState {
                s_m: ph.s0 + n as f64 * ph.ds,
                v_mps: 0.0,
                reverse: ph.reverse,
            };
        }
        if t_s <= ph.t0 {
            return RouteState {
                s_m: ph.s0,
                v_mps: 0.0,
                reverse: ph.reverse,
            };
        }
        while self.cell + 1 < n && ph.t[self.cell + 1] <= t_s {
            self.cell += 1;
        }
        let k = self.cell;
        let (va, vb) = (ph.v[k], ph.v[k + 1]);
        let acc = (vb * vb - va * va) / (2.0 * ph.ds);
        let tau = (t_s - ph.t[k]).min(ph.t[k + 1] - ph.t[k]);
        let ds = (va * tau + 0.5 * acc * tau * tau).clamp(0.0, ph.ds);
        RouteState {
            s_m: ph.s0 + k as f64 * ph.ds + ds,
            v_mps: (va + acc * tau).max(0.0),
            reverse: ph.reverse,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square_loop() -> Route {
        RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
            .closed_loop(
                &[(50.0, 0.0), (50.0, 80.0), (-30.0, 80.0), (-30.0, 0.0)],
                &[10.0; 4],
                Some(300.0),
            )
            .build()
            .unwrap()
    }

    #[test]
    fn heading_convention_is_clockwise_from_north() {
        assert!((heading_deg_from_psi(PI / 2.0) - 0.0).abs() < 1e-9); // north
        assert!((heading_deg_from_psi(0.0) - 90.0).abs() < 1e-9); // east
        assert!((heading_deg_from_psi(PI) - 270.0).abs() < 1e-9); // west
        assert!((heading_deg_from_psi(-PI / 2.0) - 180.0).abs() < 1e-9); // south
    }

    #[test]
    fn a_left_arc_of_90_degrees_ends_at_the_expected_point() {
        // Heading north at the origin, a left 90 deg arc of radius 10 ends at (-10, 10) heading west.
        let r = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
            .arc(10.0, 90.0)
            .build()
            .unwrap();
        let p = r.end_pose();
        assert!(
            (p.east_m + 10.0).abs() < 1e-9 && (p.north_m - 10.0).abs() < 1e-9,
            "{p:?}"
        );
        assert!((p.heading_deg() - 270.0).abs() < 1e-9);
        // a right arc from the same start ends at (10, 10) heading east
        let r = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
            .arc(10.0, -90.0)
            .build()
            .unwrap();
        let p = r.end_pose();
        assert!(
            (p.east_m - 10.0).abs() < 1e-9 && (p.north_m - 10.0).abs() < 1e-9,
            "{p:?}"
        );
        // and the mid-arc lookup agrees with the circle
        let c = r.centre_at(r.length_m() / 2.0);
        let a = 45f64.to_radians();
        assert!(
            (c.east_m - 10.0 * (1.0 - a.cos())).abs() < 1e-9
                && (c.north_m - 10.0 * a.sin()).abs() < 1e-9
        );
    }

    #[test]
    fn a_turned_route_is_the_same_road_running_another_way() {
        // heading north from the origin, then a right 90 deg arc: turned by 90 deg it heads
        // east, and the arc takes it south
        let r = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
            .straight(20.0)
            .arc(10.0, -90.0)
            .build()
            .unwrap();
        let t = r.turned(90.0);
        assert!((t.start.heading_deg() - 90.0).abs() < 1e-9);
        let p = t.end_pose();
        assert!(
            (p.east_m - 30.0).abs() < 1e-9 && (p.north_m + 10.0).abs() < 1e-9,
            "{p:?}"
        );
        assert!((p.heading_deg() - 180.0).abs() < 1e-9);
        // every point along it is the original's turned about the origin
        for k in 0..=10 {
            let s = r.length_m() * k as f64 / 10.0;
            let (a, b) = (r.centre_at(s), t.centre_at(s));
            assert!(
                (b.east_m - a.north_m).abs() < 1e-9 && (b.north_m + a.east_m).abs() < 1e-9,
                "at {s} m: {a:?} turned is {b:?}"
            );
        }
    }

    #[test]
    fn a_closed_loop_returns_to_its_start_and_turns_360_degrees() {
        let r = square_loop();
        let p = r.end_pose();
        assert!(p.east_m.hypot(p.north_m) < 1e-9, "end {p:?}");
        assert!((r.net_turn_deg() - 360.0).abs() < 1e-9);
        assert!((r.length_m() - 300.0).abs() < 1e-9);
    }

    #[test]
    fn a_loop_whose_corners_do_not_fit_is_an_error() {
        let e = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
            .closed_loop(
                &[(5.0, 0.0), (5.0, 5.0), (-5.0, 5.0), (-5.0, 0.0)],
                &[20.0; 4],
                None,
            )
            .build();
        assert!(matches!(e, Err(RouteError::Geometry(_))), "{e:?}");
    }

    #[test]
    fn speed_profile_respects_cruise_lateral_and_acceleration_limits() {
        let r = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
            .speed_kmh(36.0)
            .straight(200.0)
            .arc(12.5, 90.0)
            .straight(100.0)
            .build()
            .unwrap();
        let tr = Trajectory::new(&r);
        let mut cur = tr.cursor();
        let (mut prev_v, mut max_acc, mut max_dec) = (0.0, 0.0f64, 0.0f64);
        let dt = 0.001;
        let mut t = 0.0;
        while t < tr.duration_s() {
            let st = cur.at(t);
            assert!(st.v_mps <= 10.0 + 1e-9);
            if (200.0..200.0 + 12.5 * PI / 2.0).contains(&st.s_m) {
                assert!(
                    st.v_mps <= (2.0f64 * 12.5).sqrt() + 1e-9,
                    "arc speed {} at {}",
                    st.v_mps,
                    st.s_m
                );
            }
            let a = (st.v_mps - prev_v) / dt;
            max_acc = max_acc.max(a);
            max_dec = max_dec.max(-a);
            prev_v = st.v_mps;
            t += dt;
        }
        assert!(
            max_acc <= 1.0 + 1e-3 && max_dec <= 1.5 + 1e-3,
            "acc {max_acc} dec {max_dec}"
        );
        let end = tr.at(tr.duration_s() + 1.0);
        assert!((end.s_m - r.length_m()).abs() < 1e-9 && end.v_mps == 0.0);
    }

    #[test]
    fn inserted_stops_and_reverses_keep_the_geometry() {
        let base = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
            .straight(100.0)
            .beacon(7)
            .arc(20.0, 90.0)
            .straight(50.0);
        let r0 = base.clone().build().unwrap();
        let r = base
            .insert_stop(50.0, 30.0)
            .insert_reverse(80.0, 10.0)
            .build()
            .unwrap();
        let (p0, p) = (r0.end_pose(), r.end_pose());
        assert!((p0.east_m - p.east_m).abs() < 1e-9 && (p0.north_m - p.north_m).abs() < 1e-9);
        assert!((r.length_m() - r0.length_m() - 20.0).abs() < 1e-9);
        // the beacon after the manoeuvre moved by 2 x 10 m along s but not in space
        assert_eq!(r.passes[0].s_m, 120.0);
        let c = r.centre_at(120.0);
        assert!((c.north_m - 100.0).abs() < 1e-9 && c.east_m.abs() < 1e-9);
        let tr = Trajectory::new(&r);
        assert!(
            tr.stops()
                .iter()
                .any(|&(a, b, s)| (b - a - 30.0).abs() < 1e-9 && (s - 50.0).abs() < 1e-9)
        );
        // while reversing, the centre line goes south (backwards of the nose)
        let c = r.centre_at(85.0);
        assert!(c.reverse && (c.north_m - 75.0).abs() < 1e-9);
    }

    #[test]
    fn a_beacon_passed_twice_must_be_the_same_point() {
        let ok = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
            .beacon(1)
            .closed_loop(
                &[(50.0, 0.0), (50.0, 80.0), (-30.0, 80.0), (-30.0, 0.0)],
                &[10.0; 4],
                None,
            )
            .beacon(1)
            .build();
        assert!(ok.is_ok(), "{ok:?}");
        let bad = RouteBuilder::new(Pose::new(0.0, 0.0, 0.0))
            .beacon(1)
            .straight(10.0)
            .beacon(1)
            .build();
        assert!(
            matches!(bad, Err(RouteError::InconsistentBeacon { id: 1, .. })),
            "{bad:?}"
        );
    }
}
