//! `beacon-dr vehicle check --config FILE LOG`: is a vehicle mapping right? Before driving
//! with a mapping, a user records a drive (`candump -l`) and checks, for every mapped
//! signal, that it is there, how often, over what range, and whether it is plausible:
//!
//! - **yaw rate**: rate and range in deg/s (after `unit` and `positive`); its sign against
//!   the steering angle where `[vehicle_bus.steering]` is configured (both positive-left
//!   must rise and fall together: the correlation of the two while moving); its mean while
//!   standing (the zero-point offset the estimator will remove) where the car stands;
//! - **distance**: the distance the mapping gives (what the engine receives); for counters
//!   the increments per frame (steps of `step`, far below half the wrap, the wraps seen,
//!   what the tracker rejected); against the car's speed signal where
//!   `[vehicle_bus.speed]` is configured (counters) or between the two sources, and the
//!   `metres_per_count` that the speed signal implies (a nominal value without ground
//!   truth: the estimator refines the scale);
//! - **reverse**: the raw values seen (with the DBC's names), and how long reverse was on;
//! - **steering**: rate and range.
//!
//! The verdicts are `ok`, `check` (something a user must look at) or `n/a` (this log
//! cannot tell, e.g. a drive too straight for the sign test).

use super::stats::{cell, median};
use crate::bus::Routing;
use crate::candump::Reader;
use crate::config::Config;
use crate::odometer::MAX_SPEED_MPS;
use crate::vehicle::config::{DistanceConfig, SpeedUnit, VehicleBusConfig};
use crate::vehicle::field::Words;
use crate::vehicle::{
    DbcError, DbcFile, DbcSignal, MappingError, MessageRef, Outcome, VehicleMapping,
};
use anyhow::Context;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// `beacon-dr vehicle ...`
#[derive(clap::Args, Debug)]
pub struct VehicleArgs {
    #[command(subcommand)]
    pub command: VehicleCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum VehicleCommand {
    /// Check a vehicle mapping on a recorded log: each mapped signal's rate, range and a
    /// plausibility verdict (yaw-rate sign against steering, distance against speed,
    /// counter wrap and step).
    Check(CheckArgs),
}

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Exit status: 0 when no verdict is `check`; 3 (EXIT_CHECK) when one is, after the report: look at it before driving with the mapping; 1 on an error (the configuration, the DBC, the log)."
)]
pub struct CheckArgs {
    /// The configuration with the `[vehicle_bus]` mapping (its DBC relative to it).
    #[arg(long)]
    pub config: PathBuf,
    /// A recorded drive (candump log) with the vehicle bus's frames.
    pub log: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

impl VehicleArgs {
    pub fn run(self) -> anyhow::Result<()> {
        match self.command {
            VehicleCommand::Check(a) => a.run(),
        }
    }
}

impl CheckArgs {
    pub fn run(self) -> anyhow::Result<()> {
        crate::outfile::refuse_standard_input(&self.log, "the log")?;
        let cfg = crate::gateway::load_config(Some(&self.config))?;
        let report = check_file(&cfg, Some(&self.config), &self.log)?;
        // standard output through outfile::print: a closed pipe ends quietly
        if self.json {
            crate::outfile::print(&format!("{}\n", serde_json::to_string_pretty(&report)?))?;
        } else {
            crate::outfile::print(&report.text())?;
        }
        let count = report
            .verdicts
            .iter()
            .filter(|v| v.verdict == "check")
            .count();
        if count > 0 {
            return Err(VerdictsToCheck {
                count,
                total: report.verdicts.len(),
            }
            .into());
        }
        Ok(())
    }
}

/// The exit status of `vehicle check` when a verdict is `check` (an error is 1).
pub const EXIT_CHECK: u8 = 3;

/// Yaw-rate samples needed for a verdict on its level (a second of a 100 Hz signal).
const MIN_YAW_SAMPLES: u64 = 100;
/// A yaw rate from wheel speeds is compared with the steering angle as its mean over this
/// long (us): half a second averages the samples' noise and still follows a turn.
const WHEEL_SIGN_WINDOW_US: i64 = 500_000;

/// The largest median |yaw rate| while moving (deg/s) that a drive has: city driving with
/// a turn every block stays near 2 deg/s; 10 is a drive of nothing but roundabouts.
const MAX_MEDIAN_MOVING_YAW_DPS: f64 = 10.0;

/// `vehicle check` printed a verdict `check`: the command fails with [`EXIT_CHECK`].
#[derive(Debug, thiserror::Error)]
#[error(
    "{count} of {total} verdicts are `check`: look at them before driving with this mapping (exit status 3)"
)]
pub struct VerdictsToCheck {
    pub count: usize,
    pub total: usize,
}

/// One signal's statistics over the log.
#[derive(Debug, Clone, Serialize)]
pub struct SignalStats {
    pub role: &'static str,
    /// `MESSAGE.SIGNAL (0xID)`.
    pub signal: String,
    pub unit: String,
    pub frames: u64,
    pub rate_hz: f64,
    pub min: f64,
    pub max: f64,
    pub mean: f64,
}

/// A yaw rate that never changes sign while the steering goes beyond this either way (deg)
/// or while it reads beyond [`BOTH_WAYS_YAW_DPS`] (deg/s) has lost its direction.
const BOTH_WAYS_STEERING_DEG: f64 = 10.0;
const BOTH_WAYS_YAW_DPS: f64 = 5.0;

/// A verdict on one aspect of the mapping.
#[derive(Debug, Clone, Serialize)]
pub struct Verdict {
    pub what: String,
    /// "ok", "check" or "n/a".
    pub verdict: &'static str,
    pub detail: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct CheckReport {
    pub interface: String,
    pub log_seconds: f64,
    pub vehicle_frames: u64,
    pub signals: Vec<SignalStats>,
    pub verdicts: Vec<Verdict>,
    /// Distance the mapping gives over the log (m).
    pub mapped_distance_m: f64,
    /// Distance of the speed reference over the log (m), where configured.
    pub speed_distance_m: Option<f64>,
    /// `metres_per_count` the speed reference implies (counters).
    pub metres_per_count_from_speed: Option<f64>,
}

impl CheckReport {
    pub fn text(&self) -> String {
        let mut t = String::new();
        let _ = writeln!(
            t,
            "vehicle check: {} frames on {} over {:.1} s",
            self.vehicle_frames, self.interface, self.log_seconds
        );
        let _ = writeln!(
            t,
            "{:<9} {:<40} {:>7} {:>8} {:>11} {:>11} {:>11}  unit",
            "role", "signal", "frames", "Hz", "min", "max", "mean"
        );
        // "-": no value (a signal without a frame has no rate or range)
        for s in &self.signals {
            let _ = writeln!(
                t,
                "{:<9} {:<40} {:>7} {:>8} {:>11} {:>11} {:>11}  {}",
                s.role,
                s.signal,
                s.frames,
                cell(s.rate_hz, 2),
                cell(s.min, 4),
                cell(s.max, 4),
                cell(s.mean, 4),
                s.unit
            );
        }
        for v in &self.verdicts {
            let _ = writeln!(t, "[{:<5}] {}: {}", v.verdict, v.what, v.detail);
        }
        t
    }
}

/// Running statistics of one signal.
#[derive(Debug, Clone)]
struct Acc {
    role: &'static str,
    sig: DbcSignal,
    /// The direction signal of a sign-magnitude encoding (`sign_signal`).
    sign: Option<DbcSignal>,
    /// physical -> the unit shown
    scale: f64,
    /// The raw value, not the DBC's physical one (a counter: `bits` and `metres_per_count`
    /// count raw steps, whatever factor the DBC gives it).
    raw: bool,
    unit: String,
    n: u64,
    first_t: i64,
    last_t: i64,
    min: f64,
    max: f64,
    sum: f64,
}

impl Acc {
    fn new(role: &'static str, sig: DbcSignal, scale: f64, unit: &str) -> Self {
        Self {
            role,
            sig,
            sign: None,
            scale,
            raw: false,
            unit: unit.to_string(),
            n: 0,
            first_t: 0,
            last_t: 0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            sum: 0.0,
        }
    }

    /// Raw values (see `raw`).
    fn raw(mut self) -> Self {
        self.raw = true;
        self
    }

    /// With the direction signal `sign` of the same message (`None`: the value is signed).
    fn signed(mut self, sign: Option<DbcSignal>) -> Self {
        self.sign = sign;
        self
    }

    /// The value in a frame of `len` bytes (none if the frame is too short for it: a
    /// frame of a mapped message is left out before, as the mapping refuses it; this is
    /// for the signals only the check reads, steering and the speed reference).
    fn take(&mut self, t_us: i64, w: Words, len: u8) -> Option<f64> {
        let needed = self.sign.iter().map(DbcSignal::bytes_needed);
        if needed.chain([self.sig.bytes_needed()]).max().unwrap_or(1) > len {
            return None;
        }
        let v = if self.raw {
            if !self.sig.conditions.iter().all(|c| c.holds(w)) {
                return None;
            }
            self.sig.field.bits(w) as f64
        } else {
            self.sig.decode_signed(self.sign.as_ref(), w)? * self.scale
        };
        self.record(t_us, v)
    }

    /// A value made of this message's signals by the mapping (a yaw rate from two wheels'
    /// speeds).
    fn record(&mut self, t_us: i64, v: f64) -> Option<f64> {
        if !v.is_finite() {
            return None;
        }
        if self.n == 0 {
            self.first_t = t_us;
        }
        self.last_t = t_us;
        self.n += 1;
        self.min = self.min.min(v);
        self.max = self.max.max(v);
        self.sum += v;
        Some(v)
    }

    fn stats(&self) -> SignalStats {
        let span = (self.last_t - self.first_t) as f64 * 1e-6;
        SignalStats {
            role: self.role,
            signal: format!(
                "{}.{} ({:#05X})",
                self.sig.message, self.sig.name, self.sig.id
            ),
            unit: self.unit.clone(),
            frames: self.n,
            rate_hz: if span > 0.0 {
                (self.n - 1) as f64 / span
            } else {
                f64::NAN
            },
            min: if self.n > 0 { self.min } else { f64::NAN },
            max: if self.n > 0 { self.max } else { f64::NAN },
            mean: if self.n > 0 {
                self.sum / self.n as f64
            } else {
                f64::NAN
            },
        }
    }
}

/// Pearson correlation of paired samples; NaN when undefined.
fn correlation(xs: &[f64], ys: &[f64]) -> f64 {
    let n = xs.len().min(ys.len());
    if n < 3 {
        return f64::NAN;
    }
    let mx = xs[..n].iter().sum::<f64>() / n as f64;
    let my = ys[..n].iter().sum::<f64>() / n as f64;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (dx, dy) = (xs[i] - mx, ys[i] - my);
        sxy += dx * dy;
        sxx += dx * dx;
        syy += dy * dy;
    }
    sxy / (sxx * syy).sqrt()
}

/// Integrates a speed (m/s) sampled at frames: trapezoid, gaps over 1 s skipped.
#[derive(Debug, Default)]
struct Integrator {
    last: Option<(i64, f64)>,
    metres: f64,
}

impl Integrator {
    fn add(&mut self, t_us: i64, v: f64) {
        if let Some((t0, v0)) = self.last {
            let dt = (t_us - t0).max(0) as f64 * 1e-6;
            if dt <= crate::vehicle::mapping::MAX_SPEED_GAP_S {
                self.metres += 0.5 * (v0 + v) * dt;
            }
        }
        self.last = Some((t_us, v));
    }
}

/// Checks the `[vehicle_bus]` of `cfg` on the log at `log`.
pub fn check_file(
    cfg: &Config,
    config_path: Option<&Path>,
    log: &Path,
) -> anyhow::Result<CheckReport> {
    let vb = cfg
        .vehicle_bus
        .as_ref()
        .with_context(|| match config_path {
            Some(p) => format!("{}: no [vehicle_bus] to check", p.display()),
            None => "the configuration has no [vehicle_bus] to check".into(),
        })?;
    let dbc_path = crate::vehicle::dbc::resolve(config_path, &vb.dbc);
    let dbc = DbcFile::load(&dbc_path)?;
    let file = std::fs::File::open(log).with_context(|| format!("opening {}", log.display()))?;
    // what `check` can fail on is the configuration against the DBC (each error names its
    // section); the log's unreadable lines are counted, not errors
    check(
        cfg,
        vb,
        &dbc,
        std::io::BufReader::with_capacity(1 << 20, file),
    )
    .map_err(|e| match e.downcast::<MappingError>() {
        Ok(m) => m.located(config_path).into(),
        Err(e) => e.context(format!("checking {}", log.display())),
    })
}

/// Checks `vb` (compiled against `dbc`) on a candump stream.
pub fn check<R: std::io::BufRead>(
    cfg: &Config,
    vb: &VehicleBusConfig,
    dbc: &DbcFile,
    log: R,
) -> anyhow::Result<CheckReport> {
    let mut mapping = VehicleMapping::new(vb, dbc)?;
    let routing = Routing::new(cfg);
    let iface = routing
        .vehicle_interface()
        .unwrap_or(vb.interface.as_str())
        .to_string();
    let sign_of = |message, name: &Option<String>| -> Result<Option<DbcSignal>, DbcError> {
        Ok(match name {
            Some(n) => Some(dbc.signal(message, n)?),
            None => None,
        })
    };
    // a yaw rate from wheel speeds is read as the mapping makes it (its frames' right wheel
    // stands for the message)
    let (mut yaw, from_wheels, max_abs_yaw) = match (&vb.yaw_rate, &vb.wheel_yaw_rate) {
        (Some(y), None) => {
            let yaw_scale = match y.unit {
                crate::vehicle::config::RateUnit::DegPerS => 1.0,
                crate::vehicle::config::RateUnit::RadPerS => 180.0 / std::f64::consts::PI,
            } * y.positive.to_left();
            let acc = Acc::new(
                "yaw rate",
                dbc.signal(&y.message, &y.signal)?,
                yaw_scale,
                "deg/s",
            )
            .signed(sign_of(&y.message, &y.sign_signal)?);
            (acc, false, y.max_abs_deg_s)
        }
        (None, Some(wy)) => (
            Acc::new(
                "wheel yaw",
                dbc.signal(&wy.message, &wy.right)?,
                1.0,
                "deg/s",
            ),
            true,
            wy.max_abs_deg_s,
        ),
        _ => anyhow::bail!(crate::vehicle::mapping::MappingError::NoYawRate),
    };
    // a speed in the wrong unit is a distance (or, from wheels, a turn) off by that factor
    let mut speeds: Vec<(&MessageRef, &String, SpeedUnit)> = Vec::new();
    if let Some(wy) = &vb.wheel_yaw_rate {
        speeds.extend([&wy.left, &wy.right].map(|n| (&wy.message, n, wy.unit)));
    }
    if let DistanceConfig::Speed {
        message,
        signals,
        unit,
    } = &vb.distance
    {
        speeds.extend(signals.iter().map(|n| (message, n, *unit)));
    }
    if let Some(sp) = &vb.speed {
        speeds.extend(sp.signals.iter().map(|n| (&sp.message, n, sp.unit)));
    }
    // a signal mapped twice (the wheels' rate and distance from the same two) is named once
    let mut seen = std::collections::HashSet::new();
    speeds.retain(|(m, n, u)| seen.insert((m.to_string(), (*n).clone(), u.name())));
    let speed_units: Option<Vec<String>> = (!speeds.is_empty()).then(|| {
        speeds
            .iter()
            .filter_map(|(message, name, unit)| {
                let s = dbc.signal(message, name).ok()?;
                crate::vehicle::mapping::speed_unit_contradiction(&s.unit, *unit)
                    .map(|why| format!("{}.{} is {why}", s.message, s.name))
            })
            .collect()
    });
    let (mut dist_accs, counter) = match &vb.distance {
        DistanceConfig::Counter {
            message,
            signals,
            bits,
            step,
            metres_per_count,
        } => (
            signals
                .iter()
                .map(|s| Ok(Acc::new("counter", dbc.signal(message, s)?, 1.0, "raw counts").raw()))
                .collect::<anyhow::Result<Vec<_>>>()?,
            Some((*bits, *step, *metres_per_count)),
        ),
        DistanceConfig::Speed {
            message,
            signals,
            unit,
        } => (
            signals
                .iter()
                .map(|s| {
                    Ok(Acc::new(
                        "speed",
                        dbc.signal(message, s)?,
                        unit.to_mps(),
                        "m/s",
                    ))
                })
                .collect::<anyhow::Result<Vec<_>>>()?,
            None,
        ),
    };
    let mut reverse = match &vb.reverse {
        Some(r) => Some((
            Acc::new("reverse", dbc.signal(&r.message, &r.signal)?, 1.0, "raw"),
            r.values.clone(),
        )),
        None => None,
    };
    let mut steering = match &vb.steering {
        Some(s) => Some(
            Acc::new(
                "steering",
                dbc.signal(&s.message, &s.signal)
                    .context("[vehicle_bus.steering]")?,
                s.positive.to_left(),
                "deg",
            )
            .signed(sign_of(&s.message, &s.sign_signal).context("[vehicle_bus.steering]")?),
        ),
        None => None,
    };
    let mut speed_ref: Vec<Acc> = match &vb.speed {
        Some(s) => s
            .signals
            .iter()
            .map(|n| {
                Ok(Acc::new(
                    "speed ref",
                    dbc.signal(&s.message, n).context("[vehicle_bus.speed]")?,
                    s.unit.to_mps(),
                    "m/s",
                ))
            })
            .collect::<anyhow::Result<Vec<_>>>()?,
        None => Vec::new(),
    };

    let mut reader = Reader::new(log);
    let mut vehicle_index: Option<u8> = None;
    let mut names_seen = 0usize;
    let (mut t_first, mut t_last) = (None::<i64>, 0i64);
    let mut frames = 0u64;
    let mut mapped_distance = 0.0;
    let mut speed_int = Integrator::default();
    // yaw-rate samples with the steering angle and speed then
    let (mut last_steer, mut last_speed) = (None::<f64>, None::<f64>);
    let (mut pair_yaw, mut pair_steer) = (Vec::new(), Vec::new());
    let mut wheel_window = std::collections::VecDeque::new();
    let (mut stand_yaw, mut stand_time) = (Vec::new(), 0.0);
    // |yaw rate| while moving, for its level
    let mut moving_yaw = Vec::new();
    let mut standing_since: Option<i64> = None;
    let mut last_yaw_t: Option<i64> = None;
    // counter increments per frame (first counter)
    let mut prev_raw: Option<u64> = None;
    // and the intervals between its frames (s), for the speed at which it wraps between two
    let mut counter_intervals = Vec::new();
    let mut last_counter_t: Option<i64> = None;
    let (mut off_step, mut max_delta, mut wraps, mut deltas) = (0u64, 0u64, 0u64, 0u64);
    // their sum: the counts, if the counter never wrapped twice between two frames
    let mut raw_counts = 0u64;
    let mut reverse_values: std::collections::BTreeMap<i64, u64> = Default::default();
    let (mut reverse_time, mut last_rev): (f64, Option<(i64, bool)>) = (0.0, None);
    let mut stats_before = *mapping.stats();
    let (mut lines, mut unreadable) = (0u64, 0u64);
    // the first unreadable line's error, and the first frame too short for its signals
    let mut first_unreadable: Option<String> = None;
    let mut first_short: Option<(u64, u32, u8)> = None;
    while let Some(item) = reader.next() {
        lines += 1;
        let f = match item {
            Ok(f) => f,
            Err(e) => {
                unreadable += 1;
                first_unreadable.get_or_insert_with(|| match std::error::Error::source(&e) {
                    Some(cause) => format!("{e}: {cause}"),
                    None => e.to_string(),
                });
                continue;
            }
        };
        if reader.interface_names().len() > names_seen {
            names_seen = reader.interface_names().len();
            vehicle_index = reader
                .interface_names()
                .iter()
                .position(|n| **n == *iface)
                .map(|i| i as u8);
        }
        if Some(f.iface) != vehicle_index {
            continue;
        }
        let t = f.t_us.max(t_last);
        t_first.get_or_insert(t);
        t_last = t;
        frames += 1;
        let w = Words::new(&f.frame.data);
        let (id, len) = (f.frame.id, f.frame.len);
        let outcome = mapping.handle(t, &f.frame);
        if outcome == Outcome::Dlc {
            // too short for one of its message's mapped signals: the mapping refuses the
            // whole frame, and so does every row and verdict
            first_short.get_or_insert((reader.line_number(), id, len));
            stats_before = *mapping.stats();
            continue;
        }
        if let Outcome::Mapped(m) = outcome
            && let Some(d) = m.odometer_m
        {
            // the distance rolled, reversing included: the speed signal it is compared
            // with is a magnitude
            mapped_distance += d.abs();
            // standing: no distance for 1 s
            if d == 0.0 {
                standing_since.get_or_insert(t);
            } else {
                standing_since = None;
            }
        }
        let standing = standing_since.is_some_and(|s| t - s >= 1_000_000);
        // the yaw rate as the mapping reads it: a frame it rejects (too short, out of
        // range) is not sampled
        let yaw_value = match outcome {
            Outcome::Mapped(m) if id == yaw.sig.id => {
                if from_wheels {
                    m.yaw_rate_deg_s.and_then(|v| yaw.record(t, v))
                } else {
                    yaw.take(t, w, len)
                }
            }
            _ => None,
        };
        if let Some(v) = yaw_value {
            if standing {
                stand_yaw.push(v);
                if let Some(lt) = last_yaw_t {
                    stand_time += (t - lt) as f64 * 1e-6;
                }
            }
            last_yaw_t = Some(t);
            let moving = last_speed.is_none_or(|s| s.abs() > 2.0) && !standing;
            if moving {
                moving_yaw.push(v.abs());
            }
            // a rate from two wheels is noisy sample by sample (the RAV4's: 1.9 deg/s at
            // 83 Hz): its sign is judged on its mean over the last WHEEL_SIGN_WINDOW_US
            let v = if from_wheels {
                wheel_window.push_back((t, v));
                while wheel_window
                    .front()
                    .is_some_and(|&(t0, _)| t - t0 > WHEEL_SIGN_WINDOW_US)
                {
                    wheel_window.pop_front();
                }
                wheel_window.iter().map(|w| w.1).sum::<f64>() / wheel_window.len() as f64
            } else {
                v
            };
            // in reverse a car turns against its steering: those samples say nothing of the
            // sign
            if let (Some(s), true) = (last_steer, moving && !mapping.reversing()) {
                pair_yaw.push(v);
                pair_steer.push(s);
            }
        }
        if let Some(s) = steering.as_mut()
            && id == s.sig.id
            && let Some(v) = s.take(t, w, len)
        {
            last_steer = Some(v);
        }
        let mut sp_sum = 0.0;
        let mut sp_n = 0;
        for a in speed_ref.iter_mut().filter(|a| a.sig.id == id) {
            if let Some(v) = a.take(t, w, len) {
                sp_sum += v;
                sp_n += 1;
            }
        }
        if sp_n > 0 {
            let v = sp_sum / f64::from(sp_n);
            speed_int.add(t, v);
            last_speed = Some(v);
        }
        for (k, a) in dist_accs.iter_mut().enumerate() {
            if a.sig.id != id {
                continue;
            }
            if let Some(v) = a.take(t, w, len)
                && counter.is_none()
                && k == 0
            {
                last_speed = Some(v);
            }
            if k == 0
                && let Some((bits, step, _)) = counter
                && a.sig.conditions.iter().all(|c| c.holds(w))
            {
                if let Some(t0) = last_counter_t.replace(t) {
                    counter_intervals.push((t - t0) as f64 * 1e-6);
                }
                let m = 1u64 << bits;
                let raw = a.sig.field.bits(w) & (m - 1);
                if let Some(p) = prev_raw {
                    let d = raw.wrapping_sub(p) & (m - 1);
                    deltas += 1;
                    raw_counts += d;
                    max_delta = max_delta.max(d);
                    if !d.is_multiple_of(step) {
                        off_step += 1;
                    }
                    if raw < p {
                        wraps += 1;
                    }
                }
                prev_raw = Some(raw);
            }
        }
        if let Some((acc, values)) = reverse.as_mut()
            && id == acc.sig.id
            && acc.take(t, w, len).is_some()
        {
            let raw = acc.sig.field.raw(w) as i64;
            *reverse_values.entry(raw).or_default() += 1;
            let on = values.contains(&raw);
            if let Some((t0, was)) = last_rev
                && was
            {
                reverse_time += (t - t0) as f64 * 1e-6;
            }
            last_rev = Some((t, on));
        }
        stats_before = *mapping.stats();
    }
    let seconds = t_first.map_or(0.0, |t0| (t_last - t0) as f64 * 1e-6);
    let mut verdicts = Vec::new();
    let mut v = |what: &str, verdict: &'static str, detail: String| {
        verdicts.push(Verdict {
            what: what.to_string(),
            verdict,
            detail,
        })
    };
    if frames == 0 {
        let names: Vec<&str> = reader.interface_names().iter().map(|n| &**n).collect();
        if names.is_empty() {
            let first = first_unreadable
                .as_ref()
                .map_or(String::new(), |e| format!("the first unreadable: {e}; "));
            anyhow::bail!(
                "no candump frame in the log ({first}expected `candump -l` lines such as `(1700000000.000500) can0 024#0000000000000000`)"
            );
        }
        anyhow::bail!(
            "no frame on the vehicle interface {iface} in the log (its interfaces: {})",
            names.join(", ")
        );
    }
    // presence and rates
    for a in std::iter::once(&yaw)
        .chain(&dist_accs)
        .chain(reverse.as_ref().map(|r| &r.0))
        .chain(steering.as_ref())
        .chain(&speed_ref)
    {
        if a.n == 0 {
            v(
                &format!("{} {}.{}", a.role, a.sig.message, a.sig.name),
                "check",
                format!(
                    "no frame of {} ({:#05X}) on {iface}: wrong message, wrong interface, or not sent by this car",
                    a.sig.message, a.sig.id
                ),
            );
        }
    }
    // as `replay` judges a log: one bad line is a log cut off mid-line, more than its
    // default share a damaged or mixed one whose mapping results mean little
    if unreadable > 0 {
        let ratio = crate::gateway::replay::DEFAULT_MAX_BAD_LINES_RATIO;
        let damaged = unreadable > 1 && unreadable as f64 > ratio * lines as f64;
        v(
            "unreadable lines",
            if damaged { "check" } else { "ok" },
            format!(
                "{unreadable} of {lines} lines of the log are not `candump -l` frames and were skipped (the first: {}){}",
                first_unreadable.as_deref().unwrap_or("?"),
                if damaged {
                    format!(
                        ": a damaged or mixed log (replay refuses it above --max-bad-lines-ratio {ratio})"
                    )
                } else {
                    String::new()
                }
            ),
        );
    }
    let st = stats_before;
    if st.dlc_errors + st.range_errors > 0 {
        v(
            "rejected frames",
            "check",
            format!(
                "{} too short for the mapped signals{}, {} out of range (|yaw rate| > {} deg/s or outside the DBC's own range, or a speed > 100 m/s)",
                st.dlc_errors,
                first_short.map_or(String::new(), |(line, id, len)| format!(
                    " (the first on line {line}: id {id:#X} with {len} bytes)"
                )),
                st.range_errors,
                max_abs_yaw
            ),
        );
    }
    if let Some(problems) = &speed_units {
        match problems.first() {
            Some(p) => v(
                "speed unit",
                "check",
                match problems.len() {
                    1 => p.clone(),
                    n => format!("{p} (and {} more)", n - 1),
                },
            ),
            None => v(
                "speed unit",
                "ok",
                "the DBC's unit of every mapped speed agrees with `unit` (or names none known)"
                    .into(),
            ),
        }
    }
    // yaw-rate sign against steering
    let r = correlation(&pair_yaw, &pair_steer);
    match (&steering, r.is_finite()) {
        (None, _) => v(
            "yaw-rate sign",
            "n/a",
            "no [vehicle_bus.steering] configured to check it against".into(),
        ),
        (Some(_), false) => v(
            "yaw-rate sign",
            "n/a",
            "too few samples while moving, or a signal that never changes".into(),
        ),
        (Some(_), true) if r > 0.3 => v(
            "yaw-rate sign",
            "ok",
            format!(
                "rises and falls with the steering angle (correlation {r:+.2} over {} samples while moving)",
                pair_yaw.len()
            ),
        ),
        (Some(_), true) if r < -0.3 => v(
            "yaw-rate sign",
            "check",
            format!(
                "OPPOSITE to the steering angle (correlation {r:+.2}): {}",
                if from_wheels {
                    "swap `left` and `right` of [vehicle_bus.wheel_yaw_rate], or flip `positive` of the steering"
                } else {
                    "flip `positive` of the yaw rate or of the steering"
                }
            ),
        ),
        (Some(_), true) => v(
            "yaw-rate sign",
            "n/a",
            format!("the drive turns too little to tell (correlation {r:+.2}; drive a few turns)"),
        ),
    }
    // a sign-magnitude rate read without its direction (VW's ESP_VZ_Gierrate left out)
    // turns one way only, whatever the steering does
    let one_way =
        yaw.n >= MIN_YAW_SAMPLES && yaw.min < yaw.max && (yaw.min >= 0.0 || yaw.max <= 0.0);
    let steers_both = steering.as_ref().is_some_and(|s| {
        s.n > 0 && s.min < -BOTH_WAYS_STEERING_DEG && s.max > BOTH_WAYS_STEERING_DEG
    });
    let turned = yaw.min.abs().max(yaw.max.abs()) > BOTH_WAYS_YAW_DPS;
    if one_way && (steers_both || turned) {
        v(
            "yaw-rate direction",
            "check",
            format!(
                "the yaw rate is never {} ({:+.2} to {:+.2} deg/s) {}: a rate sent as a magnitude and a direction bit needs that bit as `sign_signal`",
                if yaw.max <= 0.0 {
                    "positive"
                } else {
                    "negative"
                },
                yaw.min,
                yaw.max,
                if steers_both {
                    "while the steering turns both ways"
                } else {
                    "in a drive that turns"
                }
            ),
        );
    }
    // the level: a car drives mostly straight, so while it moves its yaw rate is mostly
    // within a few degrees per second (the RAV4's drive: median 0.32 deg/s, at most 2.3);
    // a median of many degrees per second is a unit mistaken (rad/s for deg/s: 57 times
    // too large) or a wrong factor, and a value that never changes is no yaw rate at all
    moving_yaw.sort_by(f64::total_cmp);
    let median_moving = moving_yaw.get(moving_yaw.len() / 2).copied();
    if yaw.n >= MIN_YAW_SAMPLES && yaw.min == yaw.max {
        v(
            "yaw-rate level",
            "check",
            format!(
                "{:+.4} deg/s in every one of {} frames: the signal never changes (a factor of 0, the wrong signal, or a sensor that is not running)",
                yaw.min, yaw.n
            ),
        );
    } else if let Some(m) = median_moving.filter(|_| moving_yaw.len() as u64 >= MIN_YAW_SAMPLES) {
        let n = moving_yaw.len();
        if m <= MAX_MEDIAN_MOVING_YAW_DPS {
            v(
                "yaw-rate level",
                "ok",
                format!("median |yaw rate| {m:.2} deg/s while moving ({n} samples)"),
            );
        } else {
            v(
                "yaw-rate level",
                "check",
                format!(
                    "median |yaw rate| {m:.1} deg/s while moving ({n} samples): a car drives mostly straight (a degree per second or so); {}",
                    if from_wheels {
                        "check the wheels' `unit`, `track_m` (in metres) and that `left` and `right` are the two wheel speeds of one axle"
                    } else {
                        "check `unit` (a deg/s signal configured as unit = \"rad/s\" reads 57 times too large) and the DBC's factor"
                    }
                ),
            );
        }
    } else {
        v(
            "yaw-rate level",
            "n/a",
            "too few yaw-rate samples while moving to tell".into(),
        );
    }
    if stand_time >= 1.0 && !stand_yaw.is_empty() {
        let mean = stand_yaw.iter().sum::<f64>() / stand_yaw.len() as f64;
        let ok = mean.abs() < 2.0;
        v(
            "yaw-rate zero",
            if ok { "ok" } else { "check" },
            if ok {
                format!(
                    "{mean:+.3} deg/s while standing ({stand_time:.1} s): the offset the estimator measures and removes at stops"
                )
            } else {
                format!(
                    "{mean:+.3} deg/s while standing ({stand_time:.1} s): far beyond a yaw-rate sensor's offset (tenths of a deg/s); check `unit` (a deg/s signal configured as unit = \"rad/s\" reads 57 times too large) and the DBC's factor and offset"
                )
            },
        );
    } else {
        let why = if yaw.n == 0 || dist_accs.iter().all(|a| a.n == 0) {
            "without both the yaw-rate and the distance frames a standstill cannot be seen: its zero cannot be checked"
        } else {
            "the car never stands still in this log: its zero cannot be checked"
        };
        v("yaw-rate zero", "n/a", why.into());
    }
    // counters
    let mut mpc_from_speed = None;
    if let Some((bits, step, metres_per_count)) = counter {
        let m = 1u64 << bits;
        let half = m / 2;
        let c = st.counters;
        let mut detail = format!(
            "{deltas} increments: largest {max_delta} counts (half the wrap: {half}), {wraps} wraps, {off_step} not a multiple of step {step}; tracker: {} late, {} jumps, {} gaps across a wrap, {} unresolved",
            c.stale, c.jumps, c.wraps_resolved, c.unresolved
        );
        // a counter that a car at the top speed wraps between two frames cannot be unwrapped
        // before a standstill gives its count rate
        let wrap_m = m as f64 * metres_per_count;
        if c.unresolved > 0
            && !counter_intervals.is_empty()
            && wrap_m <= MAX_SPEED_MPS * median(&counter_intervals)
        {
            detail.push_str(&format!(
                ": the counter wraps every {wrap_m:.2} m, less than a car at {MAX_SPEED_MPS:.0} m/s covers between two of its frames ({:.0} ms), so until the car stands still nothing tells how often it wrapped and it gives no distance. Is metres_per_count = {} right?",
                median(&counter_intervals) * 1e3,
                crate::config::shown_number(metres_per_count)
            ));
        }
        let bad = max_delta >= half || off_step > 0 || c.jumps > 0 || c.unresolved > 0;
        v(
            "counter wrap and step",
            if deltas == 0 {
                "n/a"
            } else if bad {
                "check"
            } else {
                "ok"
            },
            detail,
        );
        if wraps == 0 && deltas > 0 && max_delta > 0 && mapped_distance.abs() > 0.0 {
            v(
                "counter width",
                "n/a",
                format!("the counter never wrapped in this log: bits = {bits} is not tested"),
            );
        }
    }
    let speed_distance = (!speed_ref.is_empty()).then_some(speed_int.metres);
    if let Some(sd) = speed_distance {
        if sd > 10.0 {
            let ratio = mapped_distance / sd;
            v(
                "distance against speed",
                if (ratio - 1.0).abs() <= 0.05 {
                    "ok"
                } else {
                    "check"
                },
                format!(
                    "{mapped_distance:.1} m from the mapping, {sd:.1} m from the speed signal ({:+.2} %)",
                    (ratio - 1.0) * 100.0
                ),
            );
            if let DistanceConfig::Counter {
                metres_per_count, ..
            } = &vb.distance
            {
                // where the tracker took most values without distance (a counter it cannot
                // unwrap), the frames' own increments
                let lost = 2 * (st.counters.jumps + st.counters.unresolved) > deltas;
                let counts = if lost {
                    raw_counts as f64
                } else {
                    mapped_distance / metres_per_count
                };
                if counts > 0.0 {
                    let implied = sd / counts;
                    mpc_from_speed = Some(implied);
                    v(
                        "metres_per_count",
                        "n/a",
                        format!(
                            "{metres_per_count} configured; the speed signal implies {implied:.5} ({counts:.0} counts over {sd:.1} m). A nominal value: the estimator refines the scale"
                        ),
                    );
                }
            }
        } else {
            v(
                "distance against speed",
                "n/a",
                format!("the car moved {sd:.1} m by its speed signal: too little to compare"),
            );
        }
    } else {
        v(
            "distance against speed",
            "n/a",
            "no [vehicle_bus.speed] reference configured".into(),
        );
    }
    if let Some((acc, values)) = &reverse {
        let seen: Vec<String> = reverse_values
            .iter()
            .map(|(raw, n)| match acc.sig.value_name(*raw) {
                Some(name) => format!("{raw} \"{name}\" x{n}"),
                None => format!("{raw} x{n}"),
            })
            .collect();
        let any_reverse = reverse_values.keys().any(|k| values.contains(k));
        // without a frame, the signal's own verdict says so (once)
        let detail = if acc.n == 0 {
            format!(
                "no value: no frame of {} in this log (its verdict above)",
                acc.sig.message
            )
        } else {
            format!(
                "values seen: {}; reverse ({values:?}) {}",
                if seen.is_empty() {
                    "none".into()
                } else {
                    seen.join(", ")
                },
                if any_reverse {
                    format!("for {reverse_time:.1} s")
                } else {
                    "never in this log (the direction is not tested)".into()
                }
            )
        };
        v("reverse", "n/a", detail);
    }
    let mut signals = vec![yaw.stats()];
    signals.extend(dist_accs.iter().map(Acc::stats));
    if let Some((a, _)) = &reverse {
        signals.push(a.stats());
    }
    if let Some(s) = &steering {
        signals.push(s.stats());
    }
    signals.extend(speed_ref.iter().map(Acc::stats));
    Ok(CheckReport {
        interface: iface,
        log_seconds: seconds,
        vehicle_frames: frames,
        signals,
        verdicts,
        mapped_distance_m: mapped_distance,
        speed_distance_m: speed_distance,
        metres_per_count_from_speed: mpc_from_speed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::candump::Writer;
    use crate::frames::RawFrame;

    const DBC: &str = r#"
BO_ 100 YAW: 8 X
 SG_ RATE : 0|16@1- (0.01,0) [0|0] "deg/s" X
 SG_ STEER : 16|16@1- (0.1,0) [0|0] "deg" X
BO_ 200 ODO: 8 X
 SG_ COUNT : 0|8@1+ (1,0) [0|255] "" X
 SG_ KMH : 8|16@1+ (0.01,0) [0|0] "km/h" X
"#;

    fn config(positive: &str) -> Config {
        let text = format!(
            r#"
[vehicle_bus]
interface = "can0"
dbc = "x.dbc"
[vehicle_bus.yaw_rate]
message = "YAW"
signal = "RATE"
unit = "deg/s"
positive = "{positive}"
[vehicle_bus.distance]
kind = "counter"
message = "ODO"
signals = ["COUNT"]
bits = 8
metres_per_count = 0.1
[vehicle_bus.steering]
message = "YAW"
signal = "STEER"
positive = "left"
[vehicle_bus.speed]
message = "ODO"
signals = ["KMH"]
unit = "km/h"
"#
        );
        Config::from_toml_str(&text, "test").unwrap()
    }

    /// 60 s of slalom at 10 m/s: yaw rate 5 sin(t) deg/s and steering 50 sin(t) deg, both
    /// positive-left; a 0.1 m counter and 36 km/h; 10 s standing at the end.
    fn log() -> Vec<u8> {
        let mut w = Writer::new(Vec::new(), "can0");
        let mut count = 0.0f64;
        for i in 0..7000 {
            let t_s = i as f64 * 0.01;
            let t_us = 1_000_000_000 + i * 10_000;
            let moving = t_s < 60.0;
            let (rate, steer) = if moving {
                ((5.0 * t_s.sin()), 50.0 * t_s.sin())
            } else {
                (0.3, 0.0)
            };
            let mut d = [0u8; 8];
            d[..2].copy_from_slice(&((rate / 0.01).round() as i16).to_le_bytes());
            d[2..4].copy_from_slice(&((steer / 0.1).round() as i16).to_le_bytes());
            w.write(t_us, &RawFrame::new(100, &d)).unwrap();
            if i % 2 == 0 {
                let v = if moving { 10.0 } else { 0.0 };
                count += v * 0.02 / 0.1;
                let mut d = [0u8; 8];
                d[0] = (count.round() as u64 % 256) as u8;
                d[1..3].copy_from_slice(&(((v * 3.6) / 0.01).round() as u16).to_le_bytes());
                w.write(t_us, &RawFrame::new(200, &d)).unwrap();
            }
        }
        w.into_inner().unwrap()
    }

    /// `clean` with `lines` (each with `{t}` for the time stamp) after every 300th line.
    fn damaged(clean: &[u8], lines: &[&str]) -> Vec<u8> {
        let mut out = Vec::new();
        for (i, line) in clean.split_inclusive(|&b| b == b'\n').enumerate() {
            out.extend_from_slice(line);
            if i % 300 == 150 {
                let t = std::str::from_utf8(&line[1..18]).unwrap();
                for l in lines {
                    out.extend_from_slice(format!("({t}) {l}\n").as_bytes());
                }
            }
        }
        out
    }

    /// `config("left")` with the reverse flag `R` of `message` (1: reversing).
    fn with_reverse(message: &str) -> (Config, VehicleBusConfig) {
        let mut cfg = config("left");
        let vb = cfg.vehicle_bus.as_mut().unwrap();
        vb.reverse = Some(crate::vehicle::config::ReverseConfig {
            message: crate::vehicle::MessageRef::Name(message.into()),
            signal: "R".into(),
            values: vec![1],
        });
        let vb = vb.clone();
        (cfg, vb)
    }

    fn verdict<'a>(r: &'a CheckReport, what: &str) -> &'a Verdict {
        r.verdicts.iter().find(|v| v.what == what).unwrap()
    }

    #[test]
    fn a_yaw_rate_unit_mistaken_or_a_signal_that_never_changes_is_caught() {
        let log = log();
        let cfg = config("left");
        let vb = cfg.vehicle_bus.as_ref().unwrap();
        let level = |dbc: &str, vb: &VehicleBusConfig| {
            // each variant replaces the yaw rate's factor (a replace that finds nothing
            // would test the right mapping twice)
            assert!(
                dbc == DBC || !dbc.contains("(0.01,0) [0|0] \"deg/s\""),
                "the yaw rate's factor is replaced"
            );
            let r = check(&cfg, vb, &DbcFile::index(dbc, "x.dbc"), &log[..]).unwrap();
            let v = verdict(&r, "yaw-rate level").clone();
            (v, r.text())
        };
        // the slalom: median |5 sin t| = 3.5 deg/s
        let (v, text) = level(DBC, vb);
        assert_eq!(v.verdict, "ok", "{text}");
        // a deg/s signal (here 0.5 sin t) configured as rad/s: 57 times too large
        let mut rad = vb.clone();
        rad.yaw_rate.as_mut().unwrap().unit = crate::vehicle::config::RateUnit::RadPerS;
        let (v, text) = level(
            &DBC.replace("(0.01,0) [0|0] \"deg/s\"", "(0.001,0) [0|0] \"deg/s\""),
            &rad,
        );
        assert_eq!(v.verdict, "check", "{text}");
        assert!(v.detail.contains("`unit`"), "{}", v.detail);
        // a factor of 0: -1 deg/s in every frame
        let (v, text) = level(
            &DBC.replace("(0.01,0) [0|0] \"deg/s\"", "(0,-1) [0|0] \"deg/s\""),
            vb,
        );
        assert_eq!(v.verdict, "check", "{text}");
        assert!(v.detail.contains("never changes"), "{}", v.detail);
        // a rate that never changes sign while the steering turns both ways (here +10 deg/s
        // added): a sign-magnitude rate without its direction bit
        let one_way = DBC.replace("(0.01,0) [0|0] \"deg/s\"", "(0.01,10) [0|0] \"deg/s\"");
        let r = check(&cfg, vb, &DbcFile::index(&one_way, "x.dbc"), &log[..]).unwrap();
        let v = verdict(&r, "yaw-rate direction");
        assert_eq!(v.verdict, "check", "{}", r.text());
        assert!(
            v.detail.contains("the yaw rate is never negative (")
                && v.detail.contains("while the steering turns both ways")
                && v.detail.contains("`sign_signal`"),
            "{}",
            v.detail
        );
        // the right mapping turns both ways
        let r = check(&cfg, vb, &DbcFile::index(DBC, "x.dbc"), &log[..]).unwrap();
        assert!(r.verdicts.iter().all(|v| v.what != "yaw-rate direction"));
    }

    #[test]
    fn a_counter_too_fine_to_unwrap_between_frames_is_named_with_its_metres_per_count() {
        // the 0.1 m counter configured as 1 mm a count: it would wrap every 0.26 m, which a
        // car covers between two frames 20 ms apart at 13 m/s, so the drive (rolling from
        // its first frame) gives no distance; the frames' own increments give the count
        let mut cfg = config("left");
        let vb = cfg.vehicle_bus.as_mut().unwrap();
        let DistanceConfig::Counter {
            metres_per_count, ..
        } = &mut vb.distance
        else {
            unreachable!()
        };
        *metres_per_count = 0.001;
        let dbc = DbcFile::index(DBC, "x.dbc");
        let r = check(&cfg, cfg.vehicle_bus.as_ref().unwrap(), &dbc, &log()[..]).unwrap();
        let wrap = verdict(&r, "counter wrap and step");
        assert_eq!(wrap.verdict, "check", "{}", wrap.detail);
        assert!(
            wrap.detail.contains(
                "the counter wraps every 0.26 m, less than a car at 100 m/s covers between two of its frames (20 ms)"
            ) && wrap.detail.contains("Is metres_per_count = 0.001 right?"),
            "{}",
            wrap.detail
        );
        let implied = r.metres_per_count_from_speed.unwrap();
        assert!((implied - 0.1).abs() < 1e-3, "{implied}");
        // with the right value, nothing is unresolved
        let cfg = config("left");
        let r = check(&cfg, cfg.vehicle_bus.as_ref().unwrap(), &dbc, &log()[..]).unwrap();
        let wrap = verdict(&r, "counter wrap and step");
        assert_eq!(wrap.verdict, "ok", "{}", wrap.detail);
        assert!(wrap.detail.ends_with("0 unresolved"), "{}", wrap.detail);
    }

    #[test]
    fn an_unreadable_line_and_a_short_frame_are_named_by_their_line() {
        let mut log = log();
        log.extend_from_slice(b"(1000070.000000) can0 064#01\nnot a frame\n");
        let cfg = config("left");
        let dbc = DbcFile::index(DBC, "x.dbc");
        let r = check(&cfg, cfg.vehicle_bus.as_ref().unwrap(), &dbc, &log[..]).unwrap();
        let n = 7000 + 3500;
        let bad = verdict(&r, "unreadable lines");
        assert!(
            bad.detail.contains(&format!(
                "(the first: line {}: expected `(` and a timestamp)",
                n + 2
            )),
            "{}",
            bad.detail
        );
        let short = verdict(&r, "rejected frames");
        assert!(
            short.detail.contains(&format!(
                "(the first on line {}: id 0x64 with 1 bytes)",
                n + 1
            )),
            "{}",
            short.detail
        );
    }

    #[test]
    fn frames_too_short_for_their_signals_are_counted_and_left_out_of_the_table_and_verdicts() {
        // empty and 1-byte frames of the counter's and the yaw rate's ids among the good
        // ones (a damaged log): the mapping refuses them, and so does every row and
        // verdict (read as zeros they were a counter jumping back and a 0 deg/s yaw rate)
        let clean = log();
        let damaged = damaged(&clean, &["can0 0C8#", "can0 064#", "can0 064#01"]);
        let cfg = config("left");
        let vb = cfg.vehicle_bus.as_ref().unwrap();
        let dbc = DbcFile::index(DBC, "x.dbc");
        let a = check(&cfg, vb, &dbc, &clean[..]).unwrap();
        let b = check(&cfg, vb, &dbc, &damaged[..]).unwrap();
        let added = (b.vehicle_frames - a.vehicle_frames) as usize;
        assert!(added >= 90, "{added}");
        let rejected = verdict(&b, "rejected frames");
        assert!(
            rejected.detail.starts_with(&format!("{added} too short")),
            "{}",
            rejected.detail
        );
        for (x, y) in a.signals.iter().zip(&b.signals) {
            assert_eq!(
                (x.frames, x.min, x.max, x.mean),
                (y.frames, y.min, y.max, y.mean),
                "{}",
                y.signal
            );
        }
        for what in [
            "counter wrap and step",
            "yaw-rate sign",
            "distance against speed",
        ] {
            let (x, y) = (verdict(&a, what), verdict(&b, what));
            assert_eq!((&x.verdict, &x.detail), (&y.verdict, &y.detail), "{what}");
        }
        assert_eq!(a.mapped_distance_m, b.mapped_distance_m);
    }

    #[test]
    fn a_frame_the_mapping_refuses_is_refused_by_every_row() {
        // the counter in byte 0 and the reverse flag in byte 7 of one message: a 5-byte
        // frame carries the counter's byte but the mapping refuses it (it needs 8)
        let dbc_text = DBC.replace(
            " SG_ KMH : 8|16@1+ (0.01,0) [0|0] \"km/h\" X\n",
            " SG_ KMH : 8|16@1+ (0.01,0) [0|0] \"km/h\" X\n SG_ R : 56|1@1+ (1,0) [0|1] \"\" X\n",
        );
        assert_ne!(dbc_text, DBC);
        let dbc = DbcFile::index(&dbc_text, "x.dbc");
        let (cfg, vb) = with_reverse("ODO");
        let clean = log();
        let damaged = damaged(&clean, &["can0 0C8#0000000000"]);
        let a = check(&cfg, &vb, &dbc, &clean[..]).unwrap();
        let b = check(&cfg, &vb, &dbc, &damaged[..]).unwrap();
        for (x, y) in a.signals.iter().zip(&b.signals) {
            assert_eq!((x.frames, x.min), (y.frames, y.min), "{}", y.signal);
        }
        let (x, y) = (
            verdict(&a, "counter wrap and step"),
            verdict(&b, "counter wrap and step"),
        );
        assert_eq!((&x.verdict, &x.detail), (&y.verdict, &y.detail));
    }

    /// 40 s of the slalom forward at 10 m/s, then 20 s reversing at 3 m/s with the wheel
    /// turned left (the car turns clockwise: -2 deg/s against +100 deg), the counter
    /// counting up and the speed signal positive in both.
    #[test]
    fn reversing_does_not_fail_the_sign_or_the_distance() {
        let dbc_text = format!("{DBC}BO_ 300 GEAR: 8 X\n SG_ R : 0|1@1+ (1,0) [0|1] \"\" X\n");
        let dbc = DbcFile::index(&dbc_text, "x.dbc");
        let mut w = Writer::new(Vec::new(), "can0");
        let mut count = 0.0f64;
        for i in 0..6000 {
            let t_s = i as f64 * 0.01;
            let t_us = 1_000_000_000 + i * 10_000;
            let reversing = t_s >= 40.0;
            let (rate, steer, v) = if reversing {
                (-2.0, 100.0, 3.0)
            } else {
                (5.0 * t_s.sin(), 50.0 * t_s.sin(), 10.0)
            };
            let mut d = [0u8; 8];
            d[..2].copy_from_slice(&((rate / 0.01).round() as i16).to_le_bytes());
            d[2..4].copy_from_slice(&((steer / 0.1).round() as i16).to_le_bytes());
            w.write(t_us, &RawFrame::new(100, &d)).unwrap();
            if i % 2 == 0 {
                count += v * 0.02 / 0.1;
                let mut d = [0u8; 8];
                d[0] = (count.round() as u64 % 256) as u8;
                d[1..3].copy_from_slice(&(((v * 3.6) / 0.01).round() as u16).to_le_bytes());
                w.write(t_us, &RawFrame::new(200, &d)).unwrap();
                w.write(t_us, &RawFrame::new(300, &[u8::from(reversing)]))
                    .unwrap();
            }
        }
        let log = w.into_inner().unwrap();
        let (cfg, vb) = with_reverse("GEAR");
        let r = check(&cfg, &vb, &dbc, &log[..]).unwrap();
        assert_eq!(verdict(&r, "yaw-rate sign").verdict, "ok", "{}", r.text());
        // 400 m forward and 60 m back: 460 m rolled by both
        let d = verdict(&r, "distance against speed");
        assert_eq!(d.verdict, "ok", "{}", r.text());
        let mapped: f64 = d.detail.split(' ').next().unwrap().parse().unwrap();
        assert!((mapped - 460.0).abs() < 2.0, "{}", d.detail);
    }

    #[test]
    fn a_right_mapping_passes_and_a_flipped_sign_is_caught() {
        let dbc = DbcFile::index(DBC, "x.dbc");
        let log = log();
        let cfg = config("left");
        let r = check(&cfg, cfg.vehicle_bus.as_ref().unwrap(), &dbc, &log[..]).unwrap();
        assert_eq!(verdict(&r, "yaw-rate sign").verdict, "ok", "{}", r.text());
        assert_eq!(
            verdict(&r, "counter wrap and step").verdict,
            "ok",
            "{}",
            r.text()
        );
        assert_eq!(
            verdict(&r, "distance against speed").verdict,
            "ok",
            "{}",
            r.text()
        );
        let zero = verdict(&r, "yaw-rate zero");
        assert!(
            zero.verdict == "ok" && zero.detail.starts_with("+0.300"),
            "{}",
            r.text()
        );
        assert!(
            (r.mapped_distance_m - 600.0).abs() < 1.0,
            "{}",
            r.mapped_distance_m
        );
        assert!((r.metres_per_count_from_speed.unwrap() - 0.1).abs() < 1e-3);
        let yaw = &r.signals[0];
        assert!((yaw.rate_hz - 100.0).abs() < 0.1 && yaw.max > 4.9 && yaw.min < -4.9);

        let cfg = config("right");
        let r = check(&cfg, cfg.vehicle_bus.as_ref().unwrap(), &dbc, &log[..]).unwrap();
        let sign = verdict(&r, "yaw-rate sign");
        assert_eq!(sign.verdict, "check", "{}", r.text());
        assert!(sign.detail.contains("OPPOSITE"));
    }

    #[test]
    fn a_log_without_the_vehicle_interface_is_an_error() {
        let dbc = DbcFile::index(DBC, "x.dbc");
        let mut w = Writer::new(Vec::new(), "can7");
        w.write(0, &RawFrame::new(100, &[0; 8])).unwrap();
        let log = w.into_inner().unwrap();
        let cfg = config("left");
        let e = check(&cfg, cfg.vehicle_bus.as_ref().unwrap(), &dbc, &log[..]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "no frame on the vehicle interface can0 in the log (its interfaces: can7)"
        );
    }
}
