//! `beacon-dr evaluate`: how good was a replayed drive? Compares the gateway's output frames
//! with the simulator's truth.
//!
//! What it measures, and why each number is defined the way it is:
//! - **Pairing.** Every DR_POSITION is one output. It is converted into the truth's local
//!   plane (origin: the first truth row's latitude/longitude, ellipsoidal tangent plane via
//!   [`crate::geo`]; the truth rows are re-projected from their lat/lon into the same plane, so
//!   both sides share one projection whatever origin the simulator used) and compared with
//!   the truth linearly interpolated at the output's timestamp. Outputs outside the truth's
//!   time span are counted, not scored; but a truth that covers less than half of the
//!   outputs' time span is an error ([`EvaluateError::SpansApart`]): it is the truth of another
//!   drive (every simulated drive starts at its own instant).
//! - **Fixes.** A beacon fix shows in the output log as a burst (DR_POSITION, DR_STATUS,
//!   DR_LOCAL, DR_DIAG at one timestamp) whose DR_DIAG `distance_since_fix_m` has dropped:
//!   to about zero, or to the distance driven since the cut-off when the receiver reported
//!   the passage late (its DetectionDelay: 11 m after 2 s at 20 km/h). The *error before a
//!   fix* is the error of the last output before that burst: the dead-reckoning error
//!   accumulated since the previous fix, reported in metres and in % of the distance the
//!   truth says was driven since the previous fix (the paper's measure).
//! - **Accuracy claims.** DR_STATUS.ErrorRadius claims a 95 % bound: *coverage* is the
//!   fraction of outputs whose true error is within the radius sent at the same timestamp
//!   (where that field is saturated, the radius of the DR_ACCURACY sent with it:
//!   [`claimed_radius`]),
//!   and *median radius / median error* says whether the bound is useful (a huge radius
//!   always covers). Both overall and per Mode.
//! - **Heading.** DR_STATUS.Heading against the truth heading, wrapped to +-180 degrees.
//! - **Consistency.** Once the heading is aligned (Mode >= 2) DR_ACCURACY carries the
//!   estimator's position covariance: the *NEES* `e^T P^-1 e` of each output (2 degrees of
//!   freedom) lies in its central 95 % chi-square band [0.0506, 7.378] for 95 % of the
//!   outputs when the filter is consistent (below it: too cautious; above: overconfident).
//!   DR_FILTER's FixNis at each fix burst is the fix's normalised innovation squared, the
//!   same test on what the filter predicted before the fix.
//! - **What a consistent filter would show.** The median radius over the median error is
//!   not only a matter of honesty: it also depends on the shape of the error ellipses and
//!   on how their sizes vary over the drive (a pooled median over small circles after fixes
//!   and long thin ellipses between them). [`ModeStats::consistent_ratio`] is the ratio the
//!   same radii give against errors drawn from each output's own covariance
//!   ([`consistent_errors`]): what this filter would show on this drive if its errors were
//!   exactly what its covariance says. A ratio target below it cannot be met by making
//!   this filter's radius honest; only a covariance that evolves differently (smaller or
//!   rounder ellipses, sizes that vary less) could.
//!
//! The computation is a library function, [`evaluate`], so tests and the demo run it in
//! process on frames they hold ([`OutputLog::from_frames`]); the command is a thin wrapper.

use super::stats::{cell, max, median, rms};
use super::truth::{self, BeaconSite, TruthRow};
use crate::frames::{DrAccuracy, DrStatus, Message, RawFrame, SignalSpec, sig};
use crate::geo::LocalFrame;
use crate::outfile::{self, Kind, OutFile};
use anyhow::Context as _;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A DR_DIAG `distance_since_fix_m` that dropped by at least this much from the previous
/// DR_DIAG is a fix burst (the distance only grows between fixes; a car standing still
/// after a fix keeps sending the same small distance: that is not a new fix).
pub const FIX_DROP_MIN_M: f64 = 0.05;

/// One DR_POSITION output, with the DR_STATUS sent at the same timestamp when there was one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputSample {
    pub t_us: i64,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub status: Option<DrStatus>,
    /// DR_ACCURACY sent at the same timestamp, if any.
    pub accuracy: Option<DrAccuracy>,
}

/// The gateway's outputs, reduced to what evaluation needs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OutputLog {
    /// In time order.
    pub samples: Vec<OutputSample>,
    /// Timestamps of the fix bursts, in time order.
    pub fix_times_us: Vec<i64>,
    /// DR_FILTER.FixNis of each fix burst (the filter's normalised innovation of the fix).
    pub fix_nis: Vec<f64>,
    /// Frames seen, frames that did not decode (bad CRC, DLC, range) and log lines that did
    /// not parse. Decoding failures are counted and skipped, never fatal.
    pub frames: u64,
    pub decode_errors: u64,
    pub parse_errors: u64,
    /// Frames of the gateway's inputs (speed, gyro, beacons): a log of only these is the
    /// gateway's input, not its output.
    pub input_frames: u64,
    /// DR_STATUS frames: the gateway's outputs, with or without a position.
    pub status_frames: u64,
    /// ... of them with a Mode that has a position (>= 1).
    pub status_frames_with_position: u64,
}

/// Accumulates the messages of one timestamp, then emits a sample and maybe a fix.
#[derive(Default)]
struct Grouper {
    log: OutputLog,
    t_us: Option<i64>,
    position: Option<(f64, f64)>,
    status: Option<DrStatus>,
    accuracy: Option<DrAccuracy>,
    nis: Option<f64>,
    diag_distance: Option<f64>,
    last_diag_distance: Option<f64>,
    seen_position: bool,
}

impl Grouper {
    fn push(&mut self, t_us: i64, msg: &Message) {
        if self.t_us != Some(t_us) {
            self.flush();
            self.t_us = Some(t_us);
        }
        match msg {
            Message::DrPosition(p) => self.position = Some((p.latitude_deg, p.longitude_deg)),
            Message::DrStatus(s) => {
                self.status = Some(*s);
                self.log.status_frames += 1;
                self.log.status_frames_with_position += u64::from(s.mode >= 1);
            }
            Message::DrAccuracy(a) => self.accuracy = Some(*a),
            Message::DrFilter(f) => self.nis = Some(f.fix_nis),
            Message::DrDiag(d) => self.diag_distance = Some(d.distance_since_fix_m),
            Message::VehicleSpeedPulse(_)
            | Message::GyroYaw(_)
            | Message::BeaconInfo(_)
            | Message::BeaconPassage(_) => self.log.input_frames += 1,
            _ => {}
        }
    }

    fn flush(&mut self) {
        let Some(t_us) = self.t_us.take() else {
            return;
        };
        let position = self.position.take();
        let status = self.status.take();
        let accuracy = self.accuracy.take();
        let nis = self.nis.take();
        if let Some(d) = self.diag_distance.take() {
            let dropped = self
                .last_diag_distance
                .is_some_and(|prev| d <= prev - FIX_DROP_MIN_M);
            // The first position ever is a fix too: before it the gateway had none (Mode 0)
            // and its distance since the (non-existent) fix may well have read zero all along.
            let first = position.is_some() && !self.seen_position;
            if position.is_some() && (dropped || first) {
                self.log.fix_times_us.push(t_us);
                // the first fix has no innovation (it starts the estimate)
                if let Some(nis) = nis.filter(|_| !first) {
                    self.log.fix_nis.push(nis);
                }
            }
            self.last_diag_distance = Some(d);
        }
        if let Some((lat, lon)) = position {
            self.seen_position = true;
            self.log.samples.push(OutputSample {
                t_us,
                latitude_deg: lat,
                longitude_deg: lon,
                status,
                accuracy,
            });
        }
    }

    fn finish(mut self) -> OutputLog {
        self.flush();
        self.log
    }
}

impl OutputLog {
    /// From decoded messages in time order (what a test builds directly).
    pub fn from_messages<'a>(msgs: impl IntoIterator<Item = (i64, &'a Message)>) -> Self {
        let mut g = Grouper::default();
        for (t, m) in msgs {
            g.log.frames += 1;
            g.push(t, m);
        }
        g.finish()
    }

    /// From raw output frames in time order (what the node produces in process).
    pub fn from_frames<'a>(frames: impl IntoIterator<Item = &'a (i64, RawFrame)>) -> Self {
        let mut g = Grouper::default();
        for (t, raw) in frames {
            g.log.frames += 1;
            match crate::frames::decode_frame(raw) {
                Ok(m) => g.push(*t, &m),
                Err(_) => g.log.decode_errors += 1,
            }
        }
        g.finish()
    }

    /// Streams a candump output log from disk (memory: the samples only, not the frames).
    pub fn read(path: &std::path::Path) -> Result<Self, EvaluateError> {
        let file = std::fs::File::open(path).map_err(|source| EvaluateError::Open {
            path: path.to_path_buf(),
            source,
        })?;
        if file.metadata().is_ok_and(|m| m.is_dir()) {
            return Err(EvaluateError::Directory {
                path: path.to_path_buf(),
            });
        }
        let reader = crate::candump::Reader::new(std::io::BufReader::new(file));
        let mut g = Grouper::default();
        for item in reader {
            match item {
                Ok(lf) => {
                    g.log.frames += 1;
                    match crate::frames::decode_frame(&lf.frame) {
                        Ok(m) => g.push(lf.t_us, &m),
                        Err(_) => g.log.decode_errors += 1,
                    }
                }
                Err(source @ crate::candump::ParseError::Io { .. }) => {
                    return Err(EvaluateError::Read {
                        path: path.to_path_buf(),
                        source,
                    });
                }
                Err(_) => g.log.parse_errors += 1,
            }
        }
        Ok(g.finish())
    }
}

/// The error just before one beacon fix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FixError {
    /// Timestamp of the fix burst.
    pub t_us: i64,
    /// Timestamp of the output scored (the last one before the burst).
    pub output_t_us: i64,
    /// Position error of that output, metres.
    pub error_m: f64,
    /// Truth distance driven since the previous fix burst (or since the first output when
    /// no earlier fix was seen), metres.
    pub distance_since_prev_fix_m: f64,
    /// `error_m` in % of `distance_since_prev_fix_m` (NaN when that distance is zero).
    pub percent: f64,
    /// The radius that output claimed ([`claimed_radius`]: ErrorRadius, or DR_ACCURACY's
    /// where ErrorRadius was saturated) and its Mode (NaN / 0 when it had no DR_STATUS).
    pub radius_m: f64,
    pub mode: u8,
}

/// Statistics of the outputs sent in one Mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ModeStats {
    pub mode: u8,
    pub outputs: usize,
    pub rms_m: f64,
    pub max_m: f64,
    pub coverage: f64,
    pub median_radius_m: f64,
    pub median_error_m: f64,
    pub radius_ratio: f64,
    /// The same radii over the median of errors drawn from each output's own covariance
    /// ([`consistent_errors`]; outputs with DR_ACCURACY only, NaN without): the ratio of an
    /// exactly consistent filter on this drive.
    pub consistent_ratio: f64,
    pub heading_rms_deg: f64,
}

/// Errors drawn per output by [`consistent_errors`]: 16 draws put the median of a few
/// hundred outputs' draws within about 2 % of the distribution's.
pub const CONSISTENT_DRAWS: usize = 16;

/// [`CONSISTENT_DRAWS`] position errors (m) drawn from the output's own covariance
/// N(0, P) (DR_ACCURACY), from a generator seeded with the output's timestamp: the same log
/// gives the same draws. The length of an error depends only on P's eigenvalues, so it is
/// drawn along the ellipse's axes. Returns the number drawn: none without a covariance or
/// with one that is not finite or is zero.
pub fn consistent_errors(s: &ScoredSample, mut each: impl FnMut(f64)) -> usize {
    use rand::{Rng as _, SeedableRng as _};
    let Some([pee, pen, pnn]) = s.covariance_m2 else {
        return 0;
    };
    let (major, minor) = crate::engine::radius::eigenvalues(pee, pen, pnn);
    if !(major.is_finite() && minor.is_finite() && major > 0.0) {
        return 0;
    }
    let (a, b) = (major.sqrt(), minor.sqrt());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(s.t_us as u64);
    for _ in 0..CONSISTENT_DRAWS {
        let z1: f64 = rng.sample(rand_distr::StandardNormal);
        let z2: f64 = rng.sample(rand_distr::StandardNormal);
        each((a * z1).hypot(b * z2));
    }
    CONSISTENT_DRAWS
}

/// One scored output (kept for plots and GeoJSON; not in the JSON report).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredSample {
    pub t_us: i64,
    /// Estimate and truth in the evaluation plane, metres.
    pub east_m: f64,
    pub north_m: f64,
    pub truth_east_m: f64,
    pub truth_north_m: f64,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    /// Truth cumulative distance at this time.
    pub distance_m: f64,
    pub error_m: f64,
    pub status: Option<DrStatus>,
    /// Estimated minus true heading, wrapped to (-180, 180].
    pub heading_error_deg: Option<f64>,
    /// `e^T P^-1 e` of the position error with DR_ACCURACY's covariance (Mode >= 2).
    pub nees: Option<f64>,
    /// That covariance (east-east, east-north, north-north, m^2; Mode >= 2).
    pub covariance_m2: Option<[f64; 3]>,
    /// The 95 % radius the output's frames claim ([`claimed_radius`]; `None` without
    /// DR_STATUS).
    pub claimed_radius_m: Option<f64>,
}

impl ScoredSample {
    /// Whether the true error is inside the radius the output claims (`None` without
    /// DR_STATUS).
    pub fn covered(&self) -> Option<bool> {
        self.claimed_radius_m.map(|r| self.error_m <= r)
    }

    /// Whether the output sent ErrorRadius saturated (409.5 m: "this or more").
    pub fn radius_saturated(&self) -> bool {
        self.status
            .is_some_and(|st| saturated(st.error_radius_m, &sig::dr_status::ERROR_RADIUS))
    }
}

/// A field read at its top raw value: saturated (it says "this or more").
fn saturated(value: f64, spec: &SignalSpec) -> bool {
    value >= spec.max - 0.5 * spec.factor
}

/// The 95 % radius an output's frames claim (m): DR_STATUS.ErrorRadius; where that field is
/// saturated (409.5 m: "this or more") the 95 % radius of DR_ACCURACY's covariance sent
/// with it, which carries the same claim further (in Mode 1 a circle of the unsaturated
/// ErrorRadius; sigmas to 655.35 m); where that is missing or saturated too, no bound at
/// all (infinite: a claim no error can break).
pub fn claimed_radius(status: &DrStatus, accuracy: Option<&DrAccuracy>) -> f64 {
    if !saturated(status.error_radius_m, &sig::dr_status::ERROR_RADIUS) {
        return status.error_radius_m;
    }
    match accuracy {
        Some(a)
            if !saturated(a.sigma_east_m, &sig::dr_accuracy::SIGMA_EAST)
                && !saturated(a.sigma_north_m, &sig::dr_accuracy::SIGMA_NORTH) =>
        {
            let [pee, pen, pnn] = covariance(a);
            crate::engine::radius::radius95(pee, pen, pnn).max(status.error_radius_m)
        }
        _ => f64::INFINITY,
    }
}

/// Everything `evaluate` found. NaN means "no data" (e.g. coverage with no DR_STATUS).
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    /// Outputs scored against the truth.
    pub outputs: usize,
    /// Outputs outside the truth's time span (not scored).
    pub outputs_outside_truth: usize,
    /// Every detected fix burst, in time order (the first one included).
    pub fix_times_us: Vec<i64>,
    /// The error before each fix that had an estimate before it.
    pub fixes: Vec<FixError>,
    pub rms_m: f64,
    pub max_m: f64,
    pub final_error_m: f64,
    /// Outputs with a DR_STATUS whose error is within the radius they claim
    /// ([`claimed_radius`]), over outputs with a DR_STATUS.
    pub coverage: f64,
    /// Outputs whose ErrorRadius was saturated (409.5 m: "this or more"): their claim is
    /// read on in DR_ACCURACY.
    pub saturated_radius_outputs: usize,
    pub median_radius_m: f64,
    pub median_error_m: f64,
    /// median_radius_m / median_error_m.
    pub radius_ratio: f64,
    pub heading_rms_deg: f64,
    pub heading_max_deg: f64,
    pub per_mode: Vec<ModeStats>,
    /// The outputs with the heading aligned (Mode >= 2) together (`mode` = 2).
    pub aligned: Option<ModeStats>,
    pub consistency: Consistency,
    /// Truth distance covered by the scored outputs, and their time span.
    pub distance_m: f64,
    pub duration_s: f64,
    pub frames: u64,
    pub decode_errors: u64,
    pub parse_errors: u64,
    /// Origin of the evaluation plane (the first truth row).
    pub origin_latitude_deg: f64,
    pub origin_longitude_deg: f64,
    #[serde(skip)]
    pub samples: Vec<ScoredSample>,
}

/// The chi-square band of a consistent filter: central 95 % for 2 degrees of freedom.
pub const NEES_BAND: (f64, f64) = (0.050_636, 7.377_759);

/// How well the estimator's own covariance describes its errors (Mode >= 2 outputs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Consistency {
    /// Outputs with a covariance (DR_ACCURACY, Mode >= 2), and their mean NEES (2 when
    /// consistent).
    pub nees_outputs: usize,
    pub nees_mean: f64,
    /// Fractions of those outputs inside [`NEES_BAND`], below it and above it.
    pub nees_in_band: f64,
    pub nees_below: f64,
    pub nees_above: f64,
    /// Fixes with an innovation (all but the first), their mean NIS (2 when consistent) and
    /// the fraction inside the band.
    pub nis_fixes: usize,
    pub nis_mean: f64,
    pub nis_in_band: f64,
}

impl Consistency {
    fn of(samples: &[ScoredSample], nis: &[f64]) -> Self {
        let nees: Vec<f64> = samples.iter().filter_map(|s| s.nees).collect();
        let frac = |v: &[f64], f: &dyn Fn(f64) -> bool| {
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().filter(|&&x| f(x)).count() as f64 / v.len() as f64
            }
        };
        let mean = |v: &[f64]| {
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let (lo, hi) = NEES_BAND;
        Self {
            nees_outputs: nees.len(),
            nees_mean: mean(&nees),
            nees_in_band: frac(&nees, &|x| (lo..=hi).contains(&x)),
            nees_below: frac(&nees, &|x| x < lo),
            nees_above: frac(&nees, &|x| x > hi),
            nis_fixes: nis.len(),
            nis_mean: mean(nis),
            // DR_FILTER saturates at 25.5: a saturated value is above the band either way
            nis_in_band: frac(nis, &|x| (lo..=hi).contains(&x)),
        }
    }
}

/// DR_ACCURACY's covariance: east-east, east-north, north-north (m^2).
fn covariance(a: &DrAccuracy) -> [f64; 3] {
    let (se, sn, r) = (a.sigma_east_m, a.sigma_north_m, a.correlation);
    [se * se, r * se * sn, sn * sn]
}

/// `e^T P^-1 e` for an east/north error and DR_ACCURACY's covariance (none when it is
/// singular: a correlation of +-1 on the bus).
fn nees(de: f64, dn: f64, a: &DrAccuracy) -> Option<f64> {
    let (se, sn, r) = (a.sigma_east_m, a.sigma_north_m, a.correlation);
    let det = se * se * sn * sn * (1.0 - r * r);
    if det.is_nan() || det <= 0.0 {
        return None;
    }
    // inverse of [[se^2, r se sn], [r se sn, sn^2]]
    let q = (de * de * sn * sn - 2.0 * de * dn * r * se * sn + dn * dn * se * se) / det;
    Some(q)
}

#[derive(Debug, thiserror::Error)]
pub enum EvaluateError {
    #[error("cannot open output log {path}")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is a directory, not a candump log")]
    Directory { path: PathBuf },
    #[error("cannot read {path}")]
    Read {
        path: PathBuf,
        source: crate::candump::ParseError,
    },
    #[error("the truth is empty")]
    EmptyTruth,
    #[error(
        "this log has no DR_POSITION frames (is it the gateway's input? {input_frames} of its {frames} frames are input frames; `beacon-dr replay` it first)"
    )]
    NoPositionsInput { frames: u64, input_frames: u64 },
    #[error(
        "this log has no DR_POSITION frames ({frames} frames, {parse_errors} lines that are not candump frames): is it the gateway's output?"
    )]
    NoPositions { frames: u64, parse_errors: u64 },
    #[error(
        "the gateway had no position in this output ({status_frames} DR_STATUS frames, none with a DR_POSITION): no beacon fix was made; replay's summary says what the beacons did"
    )]
    NeverFixed { status_frames: u64 },
    #[error(
        "this log has no DR_POSITION frames, but {with_position} of its {status_frames} DR_STATUS frames say the gateway had a position (Mode >= 1): were they filtered out of the capture (`candump` with an id filter)? Capture DR_POSITION (0x{:03X}) too",
        crate::frames::ID_DR_POSITION
    )]
    PositionsMissing {
        status_frames: u64,
        with_position: u64,
    },
    #[error(
        "the truth covers {} and {what} {}: they overlap {overlap_s:.1} s, less than half of the span of {what}; is it the truth of another drive?",
        span_text(*truth_us),
        span_text(*other_us)
    )]
    SpansApart {
        /// What the truth was matched with: "the outputs", "the log IN.log".
        what: String,
        /// First and last time of the truth and of the other (us).
        truth_us: (i64, i64),
        other_us: (i64, i64),
        overlap_s: f64,
    },
    #[error("no DR_POSITION output lies inside the truth's time span ({outside} outside it)")]
    NoOutputs { outside: usize },
}

/// The truth must cover at least half of the outputs' time span (a single output: be in it).
fn check_spans(truth: &[TruthRow], outputs: &OutputLog) -> Result<(), EvaluateError> {
    let (Some(t0), Some(t1), Some(o0), Some(o1)) = (
        truth.first().map(|r| r.t_us),
        truth.last().map(|r| r.t_us),
        outputs.samples.first().map(|o| o.t_us),
        outputs.samples.last().map(|o| o.t_us),
    ) else {
        return Ok(());
    };
    check_overlap((t0, t1), (o0, o1), "the outputs")
}

/// Whether a truth spanning `truth` (first and last time, us) belongs with a log spanning
/// `other`: it must cover at least half of `other` (a single instant: contain it), else
/// it is the truth of another drive ([`EvaluateError::SpansApart`], naming `what`). Every
/// command that pairs a truth with a log checks it: `evaluate`, `beacons add`.
pub fn check_overlap(
    truth: (i64, i64),
    other: (i64, i64),
    what: &str,
) -> Result<(), EvaluateError> {
    let ((t0, t1), (o0, o1)) = (truth, other);
    let overlap = (t1.min(o1) - t0.max(o0)).max(0);
    let inside = if o1 > o0 {
        2 * overlap >= o1 - o0
    } else {
        (t0..=t1).contains(&o0)
    };
    if inside {
        return Ok(());
    }
    Err(EvaluateError::SpansApart {
        what: what.to_string(),
        truth_us: truth,
        other_us: other,
        overlap_s: overlap as f64 * 1e-6,
    })
}

/// `START .. END (N s)` of a time span in us.
fn span_text((t0, t1): (i64, i64)) -> String {
    let time = crate::sim::truth::format_time_us;
    format!(
        "{} .. {} ({:.1} s)",
        time(t0),
        time(t1),
        (t1 - t0) as f64 * 1e-6
    )
}

/// Scores the outputs against the truth (see the module docs for every definition).
pub fn evaluate(truth: &[TruthRow], outputs: &OutputLog) -> Result<Evaluation, EvaluateError> {
    let first = truth.first().ok_or(EvaluateError::EmptyTruth)?;
    if outputs.samples.is_empty() {
        return Err(if outputs.status_frames_with_position > 0 {
            EvaluateError::PositionsMissing {
                status_frames: outputs.status_frames,
                with_position: outputs.status_frames_with_position,
            }
        } else if outputs.status_frames > 0 {
            EvaluateError::NeverFixed {
                status_frames: outputs.status_frames,
            }
        } else if outputs.input_frames > 0 {
            EvaluateError::NoPositionsInput {
                frames: outputs.frames,
                input_frames: outputs.input_frames,
            }
        } else {
            EvaluateError::NoPositions {
                frames: outputs.frames,
                parse_errors: outputs.parse_errors,
            }
        });
    }
    check_spans(truth, outputs)?;
    let frame = LocalFrame::new(first.latitude_deg, first.longitude_deg);
    // Re-project the truth into the evaluation plane once.
    let plane: Vec<TruthRow> = truth
        .iter()
        .map(|r| {
            let (e, n) = frame.to_local(r.latitude_deg, r.longitude_deg);
            TruthRow {
                east_m: e,
                north_m: n,
                ..*r
            }
        })
        .collect();

    let mut samples = Vec::with_capacity(outputs.samples.len());
    let mut outside = 0usize;
    for o in &outputs.samples {
        let Some(tr) = truth::truth_at(&plane, o.t_us) else {
            outside += 1;
            continue;
        };
        let (e, n) = frame.to_local(o.latitude_deg, o.longitude_deg);
        let accuracy = o
            .accuracy
            .filter(|_| o.status.is_some_and(|st| st.mode >= 2));
        samples.push(ScoredSample {
            t_us: o.t_us,
            east_m: e,
            north_m: n,
            truth_east_m: tr.east_m,
            truth_north_m: tr.north_m,
            latitude_deg: o.latitude_deg,
            longitude_deg: o.longitude_deg,
            distance_m: tr.distance_m,
            error_m: (e - tr.east_m).hypot(n - tr.north_m),
            status: o.status,
            heading_error_deg: o
                .status
                .map(|s| truth::wrap_deg(s.heading_deg - tr.heading_deg)),
            nees: accuracy.and_then(|a| nees(e - tr.east_m, n - tr.north_m, &a)),
            covariance_m2: accuracy.map(|a| covariance(&a)),
            claimed_radius_m: o.status.map(|st| claimed_radius(&st, o.accuracy.as_ref())),
        });
    }
    let (Some(s0), Some(sn)) = (samples.first(), samples.last()) else {
        return Err(EvaluateError::NoOutputs { outside });
    };

    let fixes = fix_errors(&samples, &outputs.fix_times_us, &plane);
    let overall = stats_of(0, samples.iter());
    let mut modes: Vec<u8> = samples
        .iter()
        .filter_map(|s| s.status.map(|st| st.mode))
        .collect();
    modes.sort_unstable();
    modes.dedup();
    let per_mode = modes
        .iter()
        .map(|&m| {
            stats_of(
                m,
                samples
                    .iter()
                    .filter(|s| s.status.is_some_and(|st| st.mode == m)),
            )
        })
        .collect();
    let headings: Vec<f64> = samples
        .iter()
        .filter_map(|s| s.heading_error_deg.map(f64::abs))
        .collect();
    let aligned_samples = || {
        samples
            .iter()
            .filter(|s| s.status.is_some_and(|st| st.mode >= 2))
    };
    let aligned = (aligned_samples().next().is_some()).then(|| stats_of(2, aligned_samples()));
    let consistency = Consistency::of(&samples, &outputs.fix_nis);

    Ok(Evaluation {
        outputs: samples.len(),
        outputs_outside_truth: outside,
        fix_times_us: outputs.fix_times_us.clone(),
        fixes,
        rms_m: overall.rms_m,
        max_m: overall.max_m,
        final_error_m: sn.error_m,
        coverage: overall.coverage,
        saturated_radius_outputs: samples.iter().filter(|s| s.radius_saturated()).count(),
        median_radius_m: overall.median_radius_m,
        median_error_m: overall.median_error_m,
        radius_ratio: overall.radius_ratio,
        heading_rms_deg: overall.heading_rms_deg,
        heading_max_deg: max(&headings),
        per_mode,
        aligned,
        consistency,
        distance_m: sn.distance_m - s0.distance_m,
        duration_s: (sn.t_us - s0.t_us) as f64 * 1e-6,
        frames: outputs.frames,
        decode_errors: outputs.decode_errors,
        parse_errors: outputs.parse_errors,
        origin_latitude_deg: first.latitude_deg,
        origin_longitude_deg: first.longitude_deg,
        samples,
    })
}

fn stats_of<'a>(mode: u8, it: impl Iterator<Item = &'a ScoredSample>) -> ModeStats {
    let mut errors = Vec::new();
    let mut with_status = Vec::new();
    let mut radii = Vec::new();
    let mut headings = Vec::new();
    let mut covered = 0usize;
    let (mut drawn, mut drawn_radii) = (Vec::new(), Vec::new());
    for s in it {
        errors.push(s.error_m);
        if let Some(r) = s.claimed_radius_m {
            with_status.push(s.error_m);
            radii.push(r);
            if consistent_errors(s, |e| drawn.push(e)) > 0 {
                drawn_radii.push(r);
            }
        }
        covered += usize::from(s.covered() == Some(true));
        if let Some(h) = s.heading_error_deg {
            headings.push(h);
        }
    }
    let coverage = if with_status.is_empty() {
        f64::NAN
    } else {
        covered as f64 / with_status.len() as f64
    };
    let median_radius_m = median(&radii);
    let median_error_m = median(&with_status);
    ModeStats {
        mode,
        outputs: errors.len(),
        rms_m: rms(&errors),
        max_m: max(&errors),
        coverage,
        median_radius_m,
        median_error_m,
        radius_ratio: median_radius_m / median_error_m,
        consistent_ratio: median(&drawn_radii) / median(&drawn),
        heading_rms_deg: rms(&headings),
    }
}

fn fix_errors(samples: &[ScoredSample], fix_times: &[i64], plane: &[TruthRow]) -> Vec<FixError> {
    let distance_at = |t_us: i64| truth::truth_at(plane, t_us).map(|r| r.distance_m);
    let mut out = Vec::new();
    let mut prev: Option<i64> = None;
    for &t in fix_times {
        // Last scored output strictly before the burst.
        let k = samples.partition_point(|s| s.t_us < t);
        if k > 0 {
            let s = &samples[k - 1];
            let start_t = prev.unwrap_or(samples[0].t_us);
            if let (Some(d0), Some(d1)) = (distance_at(start_t), distance_at(t)) {
                let dist = d1 - d0;
                out.push(FixError {
                    t_us: t,
                    output_t_us: s.t_us,
                    error_m: s.error_m,
                    distance_since_prev_fix_m: dist,
                    percent: if dist > 0.0 {
                        100.0 * s.error_m / dist
                    } else {
                        f64::NAN
                    },
                    radius_m: s.claimed_radius_m.unwrap_or(f64::NAN),
                    mode: s.status.map_or(0, |st| st.mode),
                });
            }
        }
        prev = Some(t);
    }
    out
}

impl Evaluation {
    /// The terminal report.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "outputs scored {} ({} outside the truth), {:.1} s, {:.0} m driven, {} fixes detected",
            self.outputs,
            self.outputs_outside_truth,
            self.duration_s,
            self.distance_m,
            self.fix_times_us.len()
        );
        if self.decode_errors + self.parse_errors > 0 {
            let _ = writeln!(
                s,
                "skipped: {} frames that did not decode, {} lines that did not parse",
                self.decode_errors, self.parse_errors
            );
        }
        let _ = writeln!(
            s,
            "position error: rms {} m, max {} m, final {} m; heading rms {} deg, max {} deg",
            cell(self.rms_m, 3),
            cell(self.max_m, 3),
            cell(self.final_error_m, 3),
            cell(self.heading_rms_deg, 3),
            cell(self.heading_max_deg, 3)
        );
        let _ = writeln!(
            s,
            "ErrorRadius: coverage {} %, median radius {} m / median error {} m = {}",
            cell(100.0 * self.coverage, 1),
            cell(self.median_radius_m, 3),
            cell(self.median_error_m, 3),
            cell(self.radius_ratio, 2)
        );
        if self.saturated_radius_outputs > 0 {
            let saturated: Vec<&ScoredSample> = self
                .samples
                .iter()
                .filter(|s| s.radius_saturated())
                .collect();
            let claims = saturated.iter().filter_map(|s| s.claimed_radius_m);
            let largest = claims.clone().filter(|r| r.is_finite()).fold(0.0, f64::max);
            let unbounded = claims.filter(|r| r.is_infinite()).count();
            let covered = saturated
                .iter()
                .filter(|s| s.covered() == Some(true))
                .count();
            let _ = writeln!(
                s,
                "  {} outputs sent ErrorRadius saturated (409.5 m: \"this or more\"): their radius here and in the fix table is DR_ACCURACY's (up to {:.1} m; {unbounded} saturated there too: no bound); {covered} of them covered",
                self.saturated_radius_outputs, largest
            );
        }
        if let Some(a) = &self.aligned {
            let _ = writeln!(
                s,
                "heading aligned (mode >= 2): coverage {:.1} %, median radius {:.3} m / median error {:.3} m = {:.2} ({} with errors as the covariance says)",
                100.0 * a.coverage,
                a.median_radius_m,
                a.median_error_m,
                a.radius_ratio,
                cell(a.consistent_ratio, 2)
            );
        }
        let c = &self.consistency;
        if c.nees_outputs > 0 {
            let _ = writeln!(
                s,
                "consistency: NEES mean {:.2} (2 if consistent), {:.1} % of {} outputs in the 95 % band ({:.1} % below, {:.1} % above); {}",
                c.nees_mean,
                100.0 * c.nees_in_band,
                c.nees_outputs,
                100.0 * c.nees_below,
                100.0 * c.nees_above,
                match c.nis_fixes {
                    0 => "no fix NIS (no fix after the first)".to_string(),
                    1 => format!("fix NIS {:.2} (one fix)", c.nis_mean),
                    n => format!("fix NIS mean {:.2} over {n} fixes", c.nis_mean),
                }
            );
        }
        if !self.fixes.is_empty() {
            let t0 = self.samples.first().map_or(0, |x| x.t_us);
            let _ = writeln!(
                s,
                "\nerror before each fix with an estimate before it ({} of {}; time from the first output):",
                self.fixes.len(),
                self.fix_times_us.len()
            );
            let _ = writeln!(
                s,
                "{:>10} {:>10} {:>12} {:>8} {:>10} {:>5}",
                "time s", "error m", "since fix m", "%", "radius m", "mode"
            );
            for f in &self.fixes {
                let _ = writeln!(
                    s,
                    "{:>10.2} {:>10} {:>12} {:>8} {:>10} {:>5}",
                    (f.t_us - t0) as f64 * 1e-6,
                    cell(f.error_m, 3),
                    cell(f.distance_since_prev_fix_m, 1),
                    cell(f.percent, 3),
                    cell(f.radius_m, 1),
                    f.mode
                );
            }
        }
        if !self.per_mode.is_empty() {
            let _ = writeln!(s, "\nper mode:");
            let _ = writeln!(
                s,
                "{:>4} {:>8} {:>9} {:>9} {:>9} {:>10} {:>10} {:>7} {:>9}",
                "mode",
                "outputs",
                "rms m",
                "max m",
                "cover %",
                "med rad m",
                "med err m",
                "ratio",
                "hdg deg"
            );
            for m in &self.per_mode {
                let _ = writeln!(
                    s,
                    "{:>4} {:>8} {:>9} {:>9} {:>9} {:>10} {:>10} {:>7} {:>9}",
                    m.mode,
                    m.outputs,
                    cell(m.rms_m, 3),
                    cell(m.max_m, 3),
                    cell(100.0 * m.coverage, 1),
                    cell(m.median_radius_m, 3),
                    cell(m.median_error_m, 3),
                    cell(m.radius_ratio, 2),
                    cell(m.heading_rms_deg, 3)
                );
            }
        }
        s
    }
}

/// `beacon-dr evaluate --truth TRUTH.csv OUT.log`
#[derive(clap::Args, Debug)]
pub struct EvaluateArgs {
    /// The truth: the simulator's truth.csv (time_s, east_m, north_m, heading_deg,
    /// speed_mps, latitude_deg, longitude_deg, distance_m) or a recorded drive's reference
    /// track with columns t, lat, lon[, heading_deg, speed_mps, ...].
    #[arg(long)]
    pub truth: PathBuf,
    /// The gateway's output log (candump format), e.g. from `beacon-dr replay`.
    pub output: PathBuf,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Draw the tracks and the error over distance (.svg or .png by extension).
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
    /// Write the estimated track (and truth, beacons) as GeoJSON.
    #[arg(long, value_name = "FILE")]
    pub geojson: Option<PathBuf>,
    /// Beacons CSV for the plot and GeoJSON (default: beacons.csv beside the truth, if any).
    #[arg(long, value_name = "FILE")]
    pub beacons: Option<PathBuf>,
    /// Replace an existing output file whatever it holds (without it, only a plot or a
    /// GeoJSON that this program wrote, by one of the same kind: never a picture of yours,
    /// a recorded drive or other data).
    #[arg(long)]
    pub force: bool,
}

impl EvaluateArgs {
    pub fn run(self) -> anyhow::Result<()> {
        // Refused before any work: an optional output that is one of the inputs, two that
        // are one file, a plot format that cannot be drawn, an output that cannot be
        // created where it is asked (no directory, a directory, read-only, `-`). What only
        // writing can show (a full disk) shows after the report, which it must not hide.
        let outputs_asked: Vec<&Path> = [self.plot.as_deref(), self.geojson.as_deref()]
            .into_iter()
            .flatten()
            .collect();
        outfile::refuse_standard_input(&self.output, "the output log")?;
        outfile::refuse_standard_input(&self.truth, "--truth")?;
        if let Some(b) = &self.beacons {
            outfile::refuse_standard_input(b, "--beacons")?;
        }
        let beacons_path = self.beacons_path();
        let mut inputs = vec![self.truth.as_path(), self.output.as_path()];
        inputs.extend(beacons_path.as_deref());
        outfile::refuse_outputs(&outputs_asked, &inputs)?;
        if let Some(path) = &self.plot {
            super::plot::check_format(path)
                .with_context(|| format!("cannot draw {}", path.display()))?;
        }
        let kinds = [(&self.plot, Kind::Plot), (&self.geojson, Kind::GeoJson)];
        for (out, kind) in kinds {
            if let Some(out) = out {
                outfile::check_file(out, &inputs, kind, self.force)?;
            }
        }

        let truth = truth::read_truth_file(&self.truth).context("reading --truth")?;
        let outputs = OutputLog::read(&self.output)?;
        let eval = evaluate(&truth, &outputs).with_context(|| {
            format!(
                "cannot evaluate {} against {}",
                self.output.display(),
                self.truth.display()
            )
        })?;
        let beacons = match &beacons_path {
            Some(p) => truth::read_beacons_csv(p)
                .context("reading the beacons (--beacons, or beacons.csv beside --truth)")?,
            None => Vec::new(),
        };
        // The report first: an optional file that fails must not hide it.
        if self.json {
            outfile::print(&format!("{}\n", serde_json::to_string_pretty(&eval)?))?;
        } else {
            outfile::print(&eval.table())?;
        }
        let mut failed = Vec::new();
        if let Some(path) = &self.plot {
            match write_plot(path, &inputs, self.force, &eval, &truth, &beacons) {
                Ok(()) => tracing::info!(path = %path.display(), "drive plot written"),
                Err(e) => failed.push(e),
            }
        }
        if let Some(path) = &self.geojson {
            let doc = super::geojson::drive_geojson(&eval, &truth, &beacons);
            match write_geojson(path, &inputs, self.force, &doc) {
                Ok(()) => tracing::info!(path = %path.display(), "GeoJSON written"),
                Err(e) => failed.push(e),
            }
        }
        match failed.len() {
            0 => Ok(()),
            1 => Err(failed.remove(0)),
            _ => Err(anyhow::anyhow!(
                "{}",
                failed
                    .iter()
                    .map(|e| format!("{e:#}"))
                    .collect::<Vec<_>>()
                    .join("; ")
            )),
        }
    }

    /// `--beacons`, else `beacons.csv` beside the truth if there is one.
    fn beacons_path(&self) -> Option<PathBuf> {
        if let Some(p) = &self.beacons {
            return Some(p.clone());
        }
        let beside = self.truth.with_file_name("beacons.csv");
        beside.exists().then_some(beside)
    }
}

fn write_plot(
    path: &Path,
    inputs: &[&Path],
    force: bool,
    eval: &Evaluation,
    truth: &[TruthRow],
    beacons: &[BeaconSite],
) -> anyhow::Result<()> {
    super::plot::check_format(path).with_context(|| format!("cannot draw {}", path.display()))?;
    let out = OutFile::create(path, inputs, Kind::Plot, force)?;
    super::plot::drive_plot(out.write_path(), eval, truth, beacons)
        .with_context(|| format!("cannot draw {}", path.display()))?;
    Ok(out.commit()?)
}

fn write_geojson(
    path: &Path,
    inputs: &[&Path],
    force: bool,
    doc: &serde_json::Value,
) -> anyhow::Result<()> {
    let mut out = OutFile::create(path, inputs, Kind::GeoJson, force)?;
    let text = serde_json::to_string_pretty(doc)? + "\n";
    std::io::Write::write_all(&mut out, text.as_bytes()).map_err(|e| out.error(e))?;
    Ok(out.commit()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::radius::radius95;

    fn aligned_output(t_us: i64, cov: [f64; 3]) -> ScoredSample {
        ScoredSample {
            t_us,
            east_m: 0.0,
            north_m: 0.0,
            truth_east_m: 0.0,
            truth_north_m: 0.0,
            latitude_deg: 0.0,
            longitude_deg: 0.0,
            distance_m: 0.0,
            error_m: 1.0,
            status: Some(DrStatus {
                heading_deg: 0.0,
                speed_mps: 10.0,
                error_radius_m: radius95(cov[0], cov[1], cov[2]),
                mode: 2,
                stopped: false,
                zero_point_valid: true,
                sensitivity_valid: true,
                corrected: false,
            }),
            heading_error_deg: None,
            nees: None,
            covariance_m2: Some(cov),
            claimed_radius_m: Some(radius95(cov[0], cov[1], cov[2])),
        }
    }

    fn status(mode: u8, error_radius_m: f64) -> DrStatus {
        DrStatus {
            heading_deg: 0.0,
            speed_mps: 10.0,
            error_radius_m,
            mode,
            stopped: false,
            zero_point_valid: false,
            sensitivity_valid: false,
            corrected: false,
        }
    }

    fn circle(sigma_m: f64) -> DrAccuracy {
        DrAccuracy {
            sigma_east_m: sigma_m,
            sigma_north_m: sigma_m,
            correlation: 0.0,
            heading_sigma_deg: 40.95,
        }
    }

    /// A saturated ErrorRadius (409.5 m) says "this or more": the claim is read on in
    /// DR_ACCURACY's covariance, and where that is saturated too there is no bound.
    #[test]
    fn a_saturated_error_radius_claims_what_dr_accuracy_says() {
        // the frames as the gateway sends them: a round trip through the codec
        let sent = |mode: u8, radius: f64, sigma: f64| {
            let mut enc = crate::frames::Encoder::new();
            let st = enc.encode(&Message::DrStatus(status(mode, radius)));
            let acc = enc.encode(&Message::DrAccuracy(circle(sigma)));
            match (
                crate::frames::decode_frame(&st),
                crate::frames::decode_frame(&acc),
            ) {
                (Ok(Message::DrStatus(s)), Ok(Message::DrAccuracy(a))) => (s, a),
                other => panic!("{other:?}"),
            }
        };
        let factor = crate::engine::radius::CIRCULAR_FACTOR;
        // not saturated: ErrorRadius as sent, whatever DR_ACCURACY says
        let (st, acc) = sent(1, 120.0, 120.0 / factor);
        assert!((claimed_radius(&st, Some(&acc)) - 120.0).abs() < 0.06);
        assert_eq!(claimed_radius(&st, None), st.error_radius_m);
        // Mode 1, a 1,000 m radius: ErrorRadius saturates, DR_ACCURACY's circle carries it
        let (st, acc) = sent(1, 1000.0, 1000.0 / factor);
        assert_eq!(st.error_radius_m, 409.5);
        let r = claimed_radius(&st, Some(&acc));
        assert!((r - 1000.0).abs() < 0.1, "{r}");
        // both saturated (or no DR_ACCURACY): no bound
        let (st, acc) = sent(1, 5000.0, 5000.0 / factor);
        assert_eq!(claimed_radius(&st, Some(&acc)), f64::INFINITY);
        assert_eq!(claimed_radius(&st, None), f64::INFINITY);
    }

    fn consistent_ratio_of(cov: [f64; 3]) -> f64 {
        let samples: Vec<_> = (0..400).map(|i| aligned_output(i * 100_000, cov)).collect();
        stats_of(2, samples.iter()).consistent_ratio
    }

    #[test]
    fn a_consistent_filter_has_a_ratio_of_2_08_with_circles_and_2_91_with_thin_ellipses() {
        // circle: 2.448 sigma over the Rayleigh median sqrt(2 ln 2) sigma (sigma 2 m: a
        // variance taken for a sigma would show)
        let circle = consistent_ratio_of([4.0, 0.0, 4.0]);
        assert!((circle - 2.079).abs() < 0.08, "{circle}");
        // a line along the road (turned 30 deg): 1.96 sigma over the half-normal median 0.674 sigma
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let (major, minor) = (4.0, 1e-6);
        let cov = [
            major * c * c + minor * s * s,
            (major - minor) * c * s,
            major * s * s + minor * c * c,
        ];
        let line = consistent_ratio_of(cov);
        assert!((line - 2.906).abs() < 0.1, "{line}");
    }

    #[test]
    fn pooled_over_log_uniform_sizes_a_consistent_filter_has_a_ratio_near_3_7() {
        // Thin ellipses whose log size is spread evenly over three decades: the median of
        // `sigma |z|` tends to the median sigma times exp(E ln |z|) = 0.530, so the ratio
        // tends to 1.96 / 0.530 = 3.70 as the spread grows (circles: 2.31); over three
        // decades it is 3.65. Any one size alone: 2.91. It is not a bound: the ratio of two
        // medians of a mixture can be larger still where large ellipses dominate.
        let samples: Vec<_> = (0..2000)
            .map(|i| {
                let sigma = 10f64.powf(3.0 * f64::from(i) / 2000.0);
                aligned_output(
                    i64::from(i) * 100_000,
                    [sigma * sigma, 0.0, 1e-9 * sigma * sigma],
                )
            })
            .collect();
        let pooled = stats_of(2, samples.iter()).consistent_ratio;
        assert!(pooled > 3.45 && pooled < 3.85, "{pooled}");
    }

    #[test]
    fn the_draws_repeat_and_an_output_without_covariance_has_none() {
        let s = aligned_output(123, [2.0, 0.5, 1.0]);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        consistent_errors(&s, |e| a.push(e));
        consistent_errors(&s, |e| b.push(e));
        assert_eq!(a.len(), CONSISTENT_DRAWS);
        assert_eq!(a, b);
        let mut none = Vec::new();
        let unaligned = ScoredSample {
            covariance_m2: None,
            ..s
        };
        for bad in [
            unaligned,
            aligned_output(1, [f64::NAN, 0.0, 1.0]),
            aligned_output(2, [1.0, f64::INFINITY, 1.0]),
            aligned_output(3, [0.0, 0.0, 0.0]),
        ] {
            assert_eq!(consistent_errors(&bad, |e| none.push(e)), 0, "{bad:?}");
            assert!(stats_of(2, [bad].iter()).consistent_ratio.is_nan());
        }
        assert!(none.is_empty());
        // a thin ellipse along north (no east variance) is still drawn
        assert_eq!(
            consistent_errors(&aligned_output(4, [0.0, 0.0, 1.0]), |_| {}),
            CONSISTENT_DRAWS
        );
    }
}
