//! `beacon-dr replay`: the node over a recorded candump log.
//!
//! Exactly the live code path ([`Node::handle_frame`] for every frame, in order), with
//! the log's timestamps as the clock: output frames are stamped on the log's clock and
//! emitted every output period on it. The log is streamed (one line in memory), so the
//! memory use is flat in the log's length.
//!
//! A replay that could not use its input fails (non-zero exit, the output not written):
//! no frame could be read (an empty or binary file, plain `candump` output without
//! timestamps), or more than `--max-bad-lines-ratio` of the lines could not be read
//! ([`check_usable`]). The first unreadable lines are logged one by one, the rest are
//! counted by kind and summed up at the end ("N more lines like this").
//!
//! The interface column of the log decides how a frame is read ([`crate::bus::Routing`]):
//! the `[vehicle_bus] interface`'s frames through the vehicle mapping, contract frames
//! only from the beacon bus, other interfaces' frames counted and skipped. Without a
//! `[vehicle_bus]` or `[beacon_bus] interface`, every interface carries the contract.

use crate::bus::{Port, Routing};
use crate::candump::{self, LogFrame};
use crate::config::Config;
use crate::frames::RawFrame;
use crate::node::{INPUT_NAMES, Node, NodeStats};
use crate::outfile::{self, Kind, Output};
use crate::vehicle::{MappingError, VehicleMapping};
use anyhow::Context;
use std::fs::File;
use std::io::{self, BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// Input candump log (`candump -l` format); `-` for standard input.
    pub input: PathBuf,
    /// Where to write the output frames (candump format); `-` for standard output.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Configuration file (TOML); defaults apply without it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Interface name written into the output log (default: `[output] interface`, else
    /// the beacon bus, else can0).
    #[arg(long, value_parser = crate::gateway::parse_interface_name)]
    pub iface: Option<String>,
    /// Print the summary as JSON on standard output.
    #[arg(long)]
    pub json: bool,
    /// Fail when more than this share of the log's lines cannot be read (0 to 1; 1: replay
    /// whatever can be read). A single bad line (a log cut off mid-line) is always allowed.
    #[arg(long, value_name = "RATIO", default_value_t = DEFAULT_MAX_BAD_LINES_RATIO, value_parser = parse_ratio, allow_negative_numbers = true)]
    pub max_bad_lines_ratio: f64,
    /// Also write the NMEA 0183 sentences of every output epoch (what `[nmea] listen`
    /// serves live) to this file (`-`: standard output).
    #[arg(long, value_name = "FILE")]
    pub nmea: Option<PathBuf>,
    /// Replace an existing output file whatever it holds (without it, only an output log
    /// or NMEA file that an earlier `replay` wrote, by one of the same kind: never a
    /// recorded drive, a recording of the gateway's frames or NMEA, or other data).
    #[arg(long)]
    pub force: bool,
}

/// The default of `--max-bad-lines-ratio`.
pub const DEFAULT_MAX_BAD_LINES_RATIO: f64 = 0.01;

/// Unreadable lines logged one by one; the rest are counted by kind.
pub const BAD_LINES_SHOWN: u64 = 10;

/// Reading stops when this many lines in a row from the start are unreadable (a binary
/// file, a log of another format): a replay without a single frame is an error anyway.
pub const GIVE_UP_AFTER_BAD_LINES: u64 = 1000;

fn parse_ratio(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(r) if (0.0..=1.0).contains(&r) => Ok(r),
        _ => Err(format!("{s:?} is not a ratio between 0 and 1")),
    }
}

/// Frames of one interface of the log, and what they were read as.
#[derive(Debug, Clone, serde::Serialize)]
pub struct InterfaceSummary {
    pub name: String,
    /// "vehicle", "beacon", "vehicle+beacon", "unused", or "contract" (no `[vehicle_bus]`:
    /// the contract's frames, speed and gyro with the beacon's).
    pub role: &'static str,
    pub frames: u64,
}

/// What a replay saw.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ReplaySummary {
    pub lines_unparsed: u64,
    /// The first unreadable line and why (`None`: every line was read).
    pub first_bad_line: Option<(u64, String)>,
    /// Lines read in plain `candump` format (with timestamps), and of them those stamped
    /// before the line before (a `candump -td` delta log does that every other line).
    pub lines_plain: u64,
    pub plain_time_backwards: u64,
    /// Unreadable lines in plain `candump` format without timestamps, or with `-tA` dates.
    pub lines_plain_without_time: u64,
    pub lines_plain_date: u64,
    /// Reading stopped early: only unreadable lines from the start.
    pub gave_up: bool,
    pub frames_in: u64,
    pub frames_out: u64,
    pub interfaces: Vec<InterfaceSummary>,
    pub stats: NodeStats,
    pub engine: crate::engine::EngineCounters,
    /// The angle random walk the stops measured (deg/sqrt(s)).
    pub angle_random_walk: FromStops,
    /// The bias random walk the stops and fixes showed to be faster than the configured one
    /// (deg/s/sqrt(s)).
    pub bias_random_walk: FromStops,
}

/// A sensor noise the stops show, against the one the filter used.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct FromStops {
    /// What the stops showed (`None` until they have; the bias walk's: the stops and the
    /// fixes).
    pub from_stops: Option<f64>,
    /// What the filter used at the end: the configured one, or the stops' as it stood at
    /// the last fix.
    pub used: f64,
}

impl From<(Option<f64>, f64)> for FromStops {
    fn from((from_stops, used): (Option<f64>, f64)) -> Self {
        Self { from_stops, used }
    }
}

/// `with_vehicle`: the configuration maps a car's own bus (without it the beacon port
/// reads all the contract's frames, speed and gyro too: "contract").
fn role_name(p: Port, with_vehicle: bool) -> &'static str {
    match p {
        Port::Vehicle => "vehicle",
        Port::Beacon if with_vehicle => "beacon",
        Port::Beacon => "contract",
        Port::VehicleAndBeacon => "vehicle+beacon",
        Port::Unused => "unused",
    }
}

/// The node `cfg` asks for: with the vehicle mapping when it has a `[vehicle_bus]` (its
/// DBC relative to `config_path`'s directory).
pub fn node_for(cfg: &Config, config_path: Option<&Path>) -> Result<Node, MappingError> {
    Ok(match &cfg.vehicle_bus {
        Some(v) => Node::with_vehicle(cfg, VehicleMapping::load(v, config_path)?),
        None => Node::new(cfg),
    })
}

/// Run `node` over `frames`, handing every output frame to `sink`. The in-process entry
/// point of the demo, the tests and the benchmark.
pub fn run_frames(
    node: &mut Node,
    frames: impl IntoIterator<Item = LogFrame>,
    mut sink: impl FnMut(i64, &RawFrame),
) -> u64 {
    let mut out = Vec::with_capacity(16);
    let mut n = 0;
    for f in frames {
        node.handle_frame(f.t_us, Port::Beacon, &f.frame, &mut out);
        for (t, o) in out.drain(..) {
            sink(t, &o);
        }
        n += 1;
    }
    n
}

/// Replay `cfg` over a candump stream into a candump writer.
pub fn replay_stream<R: io::BufRead, W: io::Write>(
    cfg: &Config,
    input: R,
    output: W,
    iface: &str,
    progress: impl FnMut(u64),
) -> Result<ReplaySummary, ReplayError> {
    replay_stream_nmea(cfg, input, output, iface, None::<io::Sink>, progress)
}

/// [`replay_stream`], and the NMEA sentences of the outputs into `nmea` if given (the same
/// [`crate::nmea`] formatting the live server uses, from the same output frames).
pub fn replay_stream_nmea<R: io::BufRead, W: io::Write, N: io::Write>(
    cfg: &Config,
    input: R,
    output: W,
    iface: &str,
    nmea: Option<N>,
    progress: impl FnMut(u64),
) -> Result<ReplaySummary, ReplayError> {
    let node = node_for(cfg, None)?;
    replay_with(
        node,
        &Routing::new(cfg),
        input,
        output,
        iface,
        nmea,
        progress,
    )
}

/// Replay `node` over a candump stream, routing each frame by its interface, into a
/// candump writer that names `iface` (and the NMEA sentences into `nmea` if given).
pub fn replay_with<R: io::BufRead, W: io::Write, N: io::Write>(
    mut node: Node,
    routing: &Routing,
    input: R,
    output: W,
    iface: &str,
    mut nmea: Option<N>,
    mut progress: impl FnMut(u64),
) -> Result<ReplaySummary, ReplayError> {
    let mut fixes = crate::nmea::FixAssembler::new();
    let mut sentences = crate::nmea::SentenceWriter::new();
    let mut reader = candump::Reader::new(input);
    let mut writer = candump::Writer::new(output, iface);
    let mut out = Vec::with_capacity(16);
    let mut summary = ReplaySummary::default();
    let mut bad = BadLines::default();
    // the port of each interface index, filled as the log names them
    let mut ports: Vec<Port> = Vec::new();
    let mut per_iface: Vec<u64> = Vec::new();
    while let Some(item) = reader.next() {
        let f = match item {
            Ok(f) => f,
            Err(e) => {
                if let candump::ParseError::Io { .. } = e {
                    return Err(ReplayError::Read(e));
                }
                if bad.record(&e, summary.frames_in) {
                    summary.gave_up = true;
                    break;
                }
                continue;
            }
        };
        let i = usize::from(f.iface);
        while ports.len() <= i {
            let name = reader.interface_name(ports.len() as u8).unwrap_or("");
            ports.push(routing.port(name));
            per_iface.push(0);
        }
        per_iface[i] += 1;
        node.handle_frame(f.t_us, ports[i], &f.frame, &mut out);
        for (t, o) in out.drain(..) {
            writer.write(t, &o).map_err(ReplayError::Write)?;
            summary.frames_out += 1;
            if let Some(n) = nmea.as_mut()
                && let Some(fix) = fixes.observe(t, &o)
            {
                n.write_all(sentences.epoch(&fix).as_bytes())
                    .map_err(ReplayError::WriteNmea)?;
            }
        }
        // the batch's last epoch is complete
        if let Some(n) = nmea.as_mut()
            && let Some(fix) = fixes.finish()
        {
            n.write_all(sentences.epoch(&fix).as_bytes())
                .map_err(ReplayError::WriteNmea)?;
        }
        summary.frames_in += 1;
        if summary.frames_in % 65_536 == 0 {
            progress(summary.frames_in);
        }
    }
    writer.flush().map_err(ReplayError::Write)?;
    if let Some(n) = nmea.as_mut() {
        n.flush().map_err(ReplayError::WriteNmea)?;
    }
    bad.finish(&mut summary);
    summary.interfaces = ports
        .iter()
        .zip(&per_iface)
        .enumerate()
        .map(|(i, (&p, &n))| InterfaceSummary {
            name: reader.interface_name(i as u8).unwrap_or("").to_string(),
            role: role_name(p, routing.vehicle_interface().is_some()),
            frames: n,
        })
        .collect();
    summary.lines_plain = reader.plain_lines();
    summary.plain_time_backwards = reader.plain_time_backwards();
    summary.stats = node.stats();
    summary.engine = node.engine_counters().clone();
    summary.angle_random_walk = node.angle_random_walk().into();
    summary.bias_random_walk = node.bias_random_walk().into();
    Ok(summary)
}

/// The unreadable lines of a log: the first [`BAD_LINES_SHOWN`] are logged, the rest
/// counted by kind (kinds are few: the parser's fixed reasons). Until a frame has been
/// read the warnings are held back: a log without any frame is one error, not a page of
/// warnings before it.
#[derive(Default)]
struct BadLines {
    total: u64,
    held: Vec<String>,
    first: Option<(u64, String)>,
    plain_without_time: u64,
    plain_date: u64,
    /// (kind, lines not logged, the last of them)
    hidden: Vec<(&'static str, u64, u64)>,
}

impl BadLines {
    /// Records one; `true` when reading should stop (nothing but bad lines so far).
    #[cold]
    #[inline(never)]
    fn record(&mut self, e: &candump::ParseError, frames_so_far: u64) -> bool {
        self.total += 1;
        match e {
            candump::ParseError::PlainWithoutTime { .. } => self.plain_without_time += 1,
            candump::ParseError::PlainDateTime { .. } => self.plain_date += 1,
            _ => {}
        }
        if self.first.is_none() {
            self.first = Some((e.line(), e.reason().to_string()));
        }
        if frames_so_far > 0 {
            self.release();
        }
        if self.total <= BAD_LINES_SHOWN {
            if frames_so_far > 0 {
                tracing::warn!("{e}");
            } else {
                self.held.push(e.to_string());
            }
        } else {
            let kind = e.reason();
            match self.hidden.iter_mut().find(|h| h.0 == kind) {
                Some(h) => {
                    h.1 += 1;
                    h.2 = e.line();
                }
                None => self.hidden.push((kind, 1, e.line())),
            }
        }
        frames_so_far == 0 && self.total >= GIVE_UP_AFTER_BAD_LINES
    }

    fn release(&mut self) {
        for w in self.held.drain(..) {
            tracing::warn!("{w}");
        }
    }

    /// Logs the lines not logged, by kind, and fills the summary's counts (without any
    /// frame: nothing, the error says it).
    fn finish(mut self, summary: &mut ReplaySummary) {
        if summary.frames_in == 0 {
            self.hidden.clear();
            self.held.clear();
        }
        self.release();
        for (kind, n, last) in &self.hidden {
            let s = if *n == 1 { "" } else { "s" };
            tracing::warn!("{n} more line{s} like this ({kind}; the last: line {last})");
        }
        summary.lines_unparsed = self.total;
        summary.first_bad_line = self.first;
        summary.lines_plain_without_time = self.plain_without_time;
        summary.lines_plain_date = self.plain_date;
    }
}

/// Why a replay failed: its input could not be read or was not usable, or its output
/// could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The `[vehicle_bus]` mapping cannot be built from its DBC.
    #[error(transparent)]
    Mapping(#[from] MappingError),
    #[error("cannot read the input log")]
    Read(#[source] candump::ParseError),
    #[error("cannot write the output log")]
    Write(#[source] io::Error),
    #[error("cannot write the NMEA file")]
    WriteNmea(#[source] io::Error),
    #[error("{input} is empty: no CAN frame to replay")]
    Empty { input: String },
    #[error(
        "{input} is plain `candump` output without timestamps (line {line}); the engine needs the time of every frame: record with `candump -l IFACE` (a candump-<date>.log file) or `candump -ta IFACE`"
    )]
    PlainWithoutTime { input: String, line: u64 },
    #[error(
        "{input} is plain `candump -tA` output (local date and time, line {line}): record with `candump -l IFACE` or `candump -ta IFACE`"
    )]
    PlainDateTime { input: String, line: u64 },
    #[error(
        "no CAN frame could be read from {input}{stopped}: line {line}: {reason} (expected `candump -l` lines such as `(1700000000.000500) can0 121#8561980800000087`)"
    )]
    NoFrames {
        input: String,
        line: u64,
        reason: String,
        stopped: &'static str,
    },
    #[error(
        "{bad} of {lines} lines of {input} ({percent:.1} %) could not be read, more than --max-bad-lines-ratio {max} allows (the first: line {line}: {reason}); pass --max-bad-lines-ratio 1 to replay the frames that could be read"
    )]
    TooManyBadLines {
        input: String,
        bad: u64,
        lines: u64,
        percent: f64,
        max: f64,
        line: u64,
        reason: String,
    },
    #[error(
        "{input}: {backwards} of {lines} plain `candump` lines are stamped before the line before them: `candump -td` (delta) timestamps? Record with `candump -l IFACE` or `candump -ta IFACE`"
    )]
    DeltaTimestamps {
        input: String,
        backwards: u64,
        lines: u64,
    },
}

/// Whether a replay's input was usable: at least one frame read, at most `max_ratio` of
/// the lines unreadable (one bad line is always allowed), plain `candump` timestamps that
/// move forwards. `input` names the log in the messages.
pub fn check_usable(s: &ReplaySummary, input: &str, max_ratio: f64) -> Result<(), ReplayError> {
    let input = input.to_string();
    let lines = s.frames_in + s.lines_unparsed;
    let (line, reason) = s.first_bad_line.clone().unwrap_or((0, String::new()));
    if s.frames_in == 0 {
        return Err(if lines == 0 {
            ReplayError::Empty { input }
        } else if s.lines_plain_without_time > 0 {
            ReplayError::PlainWithoutTime { input, line }
        } else if s.lines_plain_date > 0 {
            ReplayError::PlainDateTime { input, line }
        } else {
            ReplayError::NoFrames {
                input,
                line,
                reason,
                stopped: if s.gave_up {
                    " (stopped after 1000 unreadable lines)"
                } else {
                    ""
                },
            }
        });
    }
    if s.lines_unparsed > 1 && s.lines_unparsed as f64 > max_ratio * lines as f64 {
        return Err(ReplayError::TooManyBadLines {
            input,
            bad: s.lines_unparsed,
            lines,
            percent: 100.0 * s.lines_unparsed as f64 / lines as f64,
            max: max_ratio,
            line,
            reason,
        });
    }
    if s.plain_time_backwards * 10 > s.lines_plain {
        return Err(ReplayError::DeltaTimestamps {
            input,
            backwards: s.plain_time_backwards,
            lines: s.lines_plain,
        });
    }
    Ok(())
}

/// Counts the bytes read, for the progress bar.
struct Counting<R> {
    inner: R,
    read: Arc<AtomicU64>,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.read.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

fn open_input(path: &Path) -> anyhow::Result<(Box<dyn Read>, Option<u64>)> {
    if path == Path::new("-") {
        return Ok((Box::new(io::stdin().lock()), None));
    }
    let f = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let meta = f
        .metadata()
        .with_context(|| format!("cannot read {}", path.display()))?;
    if meta.is_dir() {
        anyhow::bail!("{} is a directory, not a candump log", path.display());
    }
    Ok((Box::new(f), meta.is_file().then_some(meta.len())))
}

impl ReplayArgs {
    pub fn run(self) -> anyhow::Result<()> {
        if self.json && self.output == Path::new("-") {
            anyhow::bail!(
                "--json and -o - would both write to standard output: write the frames to a file, or drop --json"
            );
        }
        let cfg = super::load_config(self.config.as_deref())?;
        let node = node_for(&cfg, self.config.as_deref())?;
        let routing = Routing::new(&cfg);
        let iface = self
            .iface
            .clone()
            .or_else(|| routing.output_interface().map(str::to_string))
            .unwrap_or_else(|| "can0".to_string());
        let (input, len) = open_input(&self.input)?;
        // the DBC the configuration names is read too: never an output, even with --force
        let dbc = cfg
            .vehicle_bus
            .as_ref()
            .map(|v| crate::vehicle::dbc::resolve(self.config.as_deref(), &v.dbc));
        let mut inputs = vec![self.input.as_path()];
        inputs.extend(self.config.as_deref());
        inputs.extend(dbc.as_deref());
        let mut nmea = None;
        if let Some(p) = &self.nmea {
            if p == Path::new("-") && self.output == Path::new("-") {
                anyhow::bail!(
                    "-o - and --nmea - would both write to standard output: write one to a file"
                );
            }
            // an output that is the input says so before two outputs on one file do
            outfile::refuse_outputs(&[self.output.as_path(), p.as_path()], &inputs)?;
            nmea = Some(Output::create(p, &inputs, Kind::Nmea, self.force)?);
        }
        let mut output = Output::create(&self.output, &inputs, Kind::OutputLog, self.force)?;
        let read = Arc::new(AtomicU64::new(0));
        let input = BufReader::with_capacity(
            1 << 20,
            Counting {
                inner: input,
                read: read.clone(),
            },
        );
        let shown = if self.input == Path::new("-") {
            "standard input".to_string()
        } else {
            self.input.display().to_string()
        };
        let bar = Progress::new(len);
        // the warnings about the input's lines name the file
        let span = tracing::warn_span!("replay", input = %shown).entered();
        let summary = replay_with(
            node,
            &routing,
            input,
            &mut output,
            &iface,
            nmea.as_mut().map(io::BufWriter::new),
            |_| bar.set(read.load(Ordering::Relaxed)),
        );
        drop(span);
        bar.finish();
        let summary = summary.with_context(|| {
            let into = if self.output == Path::new("-") {
                "standard output".to_string()
            } else {
                self.output.display().to_string()
            };
            format!("replaying {shown} into {into}")
        })?;
        check_usable(&summary, &shown, self.max_bad_lines_ratio)?;
        output.commit()?;
        if let Some(n) = nmea {
            n.commit()?;
        }
        let vehicle_iface = cfg.vehicle_bus.as_ref().map(|v| v.interface.as_str());
        let warnings: Vec<String> = [
            no_motion_warning(&summary, self.config.is_some(), vehicle_iface),
            no_yaw_rate_warning(&summary),
            beacons_elsewhere_warning(&summary),
            rejected_fixes_warning(&summary),
        ]
        .into_iter()
        .flatten()
        .collect();
        for w in &warnings {
            tracing::warn!("{shown}: {w}");
        }
        if summary.lines_plain > 0 {
            tracing::info!(
                "{shown}: {} lines in plain `candump` format with timestamps, read as such",
                summary.lines_plain
            );
        }
        if self.json {
            // the warnings too: a script reading the JSON sees what the log said
            let mut v = serde_json::to_value(&summary)?;
            v["warnings"] = serde_json::to_value(&warnings)?;
            outfile::print(&format!("{}\n", serde_json::to_string_pretty(&v)?))?;
        } else {
            outfile::eprint(&format_summary(&summary));
        }
        Ok(())
    }
}

/// The log's interfaces with their frames and roles, for a warning.
fn interfaces_listed(s: &ReplaySummary) -> String {
    let ifaces: Vec<String> = s
        .interfaces
        .iter()
        .map(|i| format!("{} {} frames ({})", i.name, i.frames, i.role))
        .collect();
    if ifaces.is_empty() {
        "none".to_string()
    } else {
        ifaces.join(", ")
    }
}

/// What to say when no beacon reached the engine while beacon frames (their CRC right) came
/// on another interface than the beacon bus: a receiver on another bus than configured.
pub fn beacons_elsewhere_warning(s: &ReplaySummary) -> Option<String> {
    let st = &s.stats;
    let beacon_inputs = st.accepted_by_input[2] + st.accepted_by_input[3];
    if beacon_inputs > 0 || st.beacon_frames_elsewhere == 0 {
        return None;
    }
    Some(format!(
        "no fix: {} beacon frames (BEACON_INFO 0x130, BEACON_PASSAGE 0x131, their CRC right) arrived on an interface that is not the beacon bus, and none on it; interfaces in the log: {}. Set `[beacon_bus] interface` to the receiver's bus",
        st.beacon_frames_elsewhere,
        interfaces_listed(s)
    ))
}

/// What to say when a fifth of the beacons or more were refused as implausible: the dead
/// reckoning and the beacons disagree, which a wrong mapping does (a spoofed unit now and
/// then does not).
pub fn rejected_fixes_warning(s: &ReplaySummary) -> Option<String> {
    let e = &s.engine;
    // (a spoofed unit now and then is one in tens; a fifth says the mapping)
    (e.rejected_fixes >= 3 && 5 * e.rejected_fixes >= e.rejected_fixes + e.fixes).then(|| {
        format!(
            "{} of {} beacon fixes were rejected as implausible: the dead reckoning disagrees with the beacons. A wrong `metres_per_count` or speed `unit`, or a yaw rate of the wrong `unit` or sign, does this: `vehicle check` tests the mapping",
            e.rejected_fixes,
            e.rejected_fixes + e.fixes
        )
    })
}

/// What to say when distance came but no yaw rate at all (a yaw-rate message the log does
/// not have, on another bus, or all of it out of range): the heading never turned, and
/// the radius grows as if the car could have turned anywhere.
pub fn no_yaw_rate_warning(s: &ReplaySummary) -> Option<String> {
    let st = &s.stats;
    let yaw = st.accepted_by_input[1] + st.vehicle.yaw_rate;
    let distance = st.accepted_by_input[0] + st.vehicle.odometer;
    (yaw == 0 && distance > 0).then(|| {
        format!(
            "no yaw-rate input arrived ({distance} distance inputs, {} vehicle frames out of range): the heading never turned and the radius grows as if the car could have turned anywhere. Is the yaw-rate message on this bus, and in the log? (`vehicle check` shows each mapped signal's frames)",
            st.vehicle.range_errors
        )
    })
}

/// What to say when a replay accepted no motion input at all (no speed pulse or gyro
/// frame of the contract, no yaw rate or distance through a `[vehicle_bus]` mapping): the
/// engine never moved, its outputs say "speed 0". Most likely a car's own bus replayed
/// without its mapping, or a mapping on an interface the log does not have.
/// `vehicle_iface`: the `[vehicle_bus]` interface, if there is one. `None`: some motion
/// input arrived.
pub fn no_motion_warning(
    s: &ReplaySummary,
    with_config: bool,
    vehicle_iface: Option<&str>,
) -> Option<String> {
    let st = &s.stats;
    let motion = st.accepted_by_input[0]
        + st.accepted_by_input[1]
        + st.vehicle.yaw_rate
        + st.vehicle.odometer;
    if motion > 0 {
        return None;
    }
    let listed = interfaces_listed(s);
    let advice = match vehicle_iface {
        Some(v) if !s.interfaces.iter().any(|i| i.name == v) => format!(
            "The [vehicle_bus] interface is \"{v}\", which the log has no frame on: set its `interface` to the bus the car's frames are on (`vehicle check` tests it)"
        ),
        Some(v) => format!(
            "The [vehicle_bus] mapping read nothing on {v}: are its messages on that bus? (`vehicle check` shows each mapped signal's frames)"
        ),
        None => format!(
            "A car's own bus needs a [vehicle_bus] section in the configuration ({}see config/beacon-dr.toml; `vehicle check` tests it)",
            if with_config { "" } else { "--config FILE; " }
        ),
    };
    Some(format!(
        "no motion input arrived: no odometer and no yaw-rate input accepted (no VEHICLE_SPEED_PULSE 0x120 or GYRO_YAW 0x121 frame, no mapped distance or yaw rate), the outputs never move; interfaces in the log: {listed}. {advice}"
    ))
}

/// The end-of-replay summary: what came in, what was rejected and why, what went out.
pub fn format_summary(s: &ReplaySummary) -> String {
    let st = &s.stats;
    let e = &s.engine;
    let mut t = String::new();
    use std::fmt::Write;
    let _ = writeln!(
        t,
        "replay: {} frames in, {} frames out",
        s.frames_in, s.frames_out
    );
    if s.interfaces.len() > 1 || s.interfaces.iter().any(|i| i.role != "contract") {
        let ifaces: Vec<String> = s
            .interfaces
            .iter()
            .map(|i| format!("{} {} ({})", i.name, i.frames, i.role))
            .collect();
        let _ = writeln!(t, "  interfaces: {}", ifaces.join(", "));
    }
    let inputs: Vec<String> = INPUT_NAMES
        .iter()
        .zip(st.accepted_by_input)
        .map(|(n, c)| format!("{n} {c}"))
        .collect();
    let _ = writeln!(t, "  accepted contract frames: {}", inputs.join(", "));
    let v = &st.vehicle;
    if v.frames > 0 || st.vehicle_unmapped > 0 {
        let _ = writeln!(
            t,
            "  vehicle bus: {} frames of mapped ids (yaw rate {}, odometer {}, reverse {}; refused: {} too short, {} out of range), {} other ids; \
             yaw-rate jumps not taken {}; counters: {} late, {} jumps, {} gaps across a wrap, {} wraps it could not tell, {} stuck while the others moved; speed gaps {}",
            v.frames,
            v.yaw_rate,
            v.odometer,
            v.reverse,
            v.dlc_errors,
            v.range_errors,
            st.vehicle_unmapped,
            v.yaw_jumps,
            v.counters.stale,
            v.counters.jumps,
            v.counters.wraps_resolved,
            v.counters.unresolved,
            v.stuck_counters,
            v.speed_gaps
        );
    }
    if st.other_interface > 0 {
        let _ = writeln!(
            t,
            "  frames of interfaces the configuration does not read: {}",
            st.other_interface
        );
    }
    let _ = writeln!(
        t,
        "  rejected frames: unparsed lines {}, unknown id {}, CRC {}, DLC {}, out of range {}",
        s.lines_unparsed, st.unknown_id, st.crc_errors, st.dlc_errors, st.range_errors
    );
    let _ = writeln!(
        t,
        "  alive-counter gaps {} ({} frames lost); frames stamped backwards {}; integration steps ended {}; odometer lost {} times",
        st.counter_gaps, st.lost_frames, st.time_backwards, st.time_warnings, e.odometer_losses
    );
    let _ = writeln!(
        t,
        "  beacons: {} fixes, {} rejected as implausible, {} unusable passages, {} heading alignments, {} re-anchored",
        e.fixes, e.rejected_fixes, e.unusable_passages, e.heading_alignments, e.reanchors
    );
    let _ = writeln!(
        t,
        "  stops: {} bias observations ({} rejected; {} of them needed no re-run of the stretch), {} retrospective corrections at stops and fixes; scale bounds reached {}",
        e.zero_point_measurements,
        e.zero_point_rejected,
        e.linear_updates,
        e.retro_corrections,
        e.scale_limited
    );
    if let FromStops {
        from_stops: Some(measured),
        used: in_use,
    } = s.angle_random_walk
    {
        let _ = writeln!(
            t,
            "  gyro noise at standstill: angle random walk {measured:.4} deg/sqrt(s); the filter used {in_use:.4} at the end (the configured one or, if louder, the stops' as it stood at the last fix)"
        );
    }
    if let FromStops {
        from_stops: Some(shown),
        used: in_use,
    } = s.bias_random_walk
    {
        let _ = writeln!(
            t,
            "  bias random walk: the drive's stops and fixes show {shown:.5} deg/s/sqrt(s), faster than [filter] bias_random_walk_dps_per_sqrt_s; the filter used {in_use:.5} at the end, from the stretch after they showed it (set the key to it for this sensor)"
        );
    }
    t
}

/// A progress bar on a terminal for inputs over 8 MB (`tools` builds; the service build
/// has none, and needs no indicatif).
struct Progress {
    #[cfg(feature = "tools")]
    bar: Option<indicatif::ProgressBar>,
}

impl Progress {
    #[cfg(feature = "tools")]
    fn new(len: Option<u64>) -> Self {
        let bar = match len {
            Some(len) if io::IsTerminal::is_terminal(&io::stderr()) && len > 8 << 20 => {
                let bar = indicatif::ProgressBar::new(len);
                bar.set_style(
                    indicatif::ProgressStyle::with_template(
                        "{bar:40} {bytes}/{total_bytes} {bytes_per_sec} eta {eta}",
                    )
                    .expect("static template"),
                );
                Some(bar)
            }
            _ => None,
        };
        Self { bar }
    }

    #[cfg(not(feature = "tools"))]
    fn new(_len: Option<u64>) -> Self {
        Self {}
    }

    fn set(&self, _bytes: u64) {
        #[cfg(feature = "tools")]
        if let Some(b) = &self.bar {
            b.set_position(_bytes);
        }
    }

    fn finish(self) {
        #[cfg(feature = "tools")]
        if let Some(b) = self.bar {
            b.finish_and_clear();
        }
    }
}
