//! `beacon-dr replay`: the node over a recorded candump log.
//!
//! Exactly the live code path ([`Node::handle_frame`] for every frame, in order), with
//! the log's timestamps as the clock: output frames are stamped on the log's clock and
//! emitted every output period on it. The log is streamed (one line in memory), so the
//! memory use is flat in the log's length.

use crate::candump::{self, LogFrame};
use crate::config::Config;
use crate::frames::RawFrame;
use crate::node::{INPUT_NAMES, Node, NodeStats};
use anyhow::Context;
use std::fs::File;
use std::io::{self, BufReader, IsTerminal, Read};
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
    /// Interface name written into the output log.
    #[arg(long, default_value = "can0")]
    pub iface: String,
    /// Print the summary as JSON on standard output.
    #[arg(long)]
    pub json: bool,
}

/// What a replay saw.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ReplaySummary {
    pub lines_unparsed: u64,
    pub frames_in: u64,
    pub frames_out: u64,
    pub stats: NodeStats,
    pub engine: crate::engine::EngineCounters,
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
        node.handle_frame(f.t_us, &f.frame, &mut out);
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
    mut progress: impl FnMut(u64),
) -> anyhow::Result<ReplaySummary> {
    let mut node = Node::new(cfg);
    let mut reader = candump::Reader::new(input);
    let mut writer = candump::Writer::new(output, iface);
    let mut out = Vec::with_capacity(16);
    let mut summary = ReplaySummary::default();
    let mut reported_errors = 0u64;
    for item in reader.by_ref() {
        let f = match item {
            Ok(f) => f,
            Err(e) => {
                if let candump::ParseError::Io { .. } = e {
                    return Err(e).context("reading the input log");
                }
                summary.lines_unparsed += 1;
                if reported_errors < 10 {
                    tracing::warn!("{e}");
                    reported_errors += 1;
                }
                continue;
            }
        };
        node.handle_frame(f.t_us, &f.frame, &mut out);
        for (t, o) in out.drain(..) {
            writer.write(t, &o).context("writing the output log")?;
            summary.frames_out += 1;
        }
        summary.frames_in += 1;
        if summary.frames_in % 65_536 == 0 {
            progress(summary.frames_in);
        }
    }
    writer.flush().context("writing the output log")?;
    summary.stats = node.stats();
    summary.engine = node.engine_counters().clone();
    Ok(summary)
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
    let f = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let len = f.metadata().ok().map(|m| m.len());
    Ok((Box::new(f), len))
}

impl ReplayArgs {
    pub fn run(self) -> anyhow::Result<()> {
        let cfg = Config::load(self.config.as_deref())?;
        let (input, len) = open_input(&self.input)?;
        let read = Arc::new(AtomicU64::new(0));
        let input = BufReader::with_capacity(
            1 << 20,
            Counting {
                inner: input,
                read: read.clone(),
            },
        );
        let output: Box<dyn io::Write> = if self.output == Path::new("-") {
            Box::new(io::stdout().lock())
        } else {
            Box::new(
                File::create(&self.output)
                    .with_context(|| format!("creating {}", self.output.display()))?,
            )
        };
        let bar = match len {
            Some(len) if io::stderr().is_terminal() && len > 8 << 20 => {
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
        let summary = replay_stream(&cfg, input, output, &self.iface, |_| {
            if let Some(b) = &bar {
                b.set_position(read.load(Ordering::Relaxed));
            }
        })?;
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        if self.json {
            println!("{}", serde_json::to_string_pretty(&summary)?);
        } else {
            eprint!("{}", format_summary(&summary));
        }
        Ok(())
    }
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
    let inputs: Vec<String> = INPUT_NAMES
        .iter()
        .zip(st.accepted_by_input)
        .map(|(n, c)| format!("{n} {c}"))
        .collect();
    let _ = writeln!(t, "  accepted inputs: {}", inputs.join(", "));
    let _ = writeln!(
        t,
        "  rejected frames: unparsed lines {}, unknown id {}, CRC {}, DLC {}, out of range {}",
        s.lines_unparsed, st.unknown_id, st.crc_errors, st.dlc_errors, st.range_errors
    );
    let _ = writeln!(
        t,
        "  alive-counter gaps {} ({} frames lost); frames stamped backwards {}; integration steps ended {}",
        st.counter_gaps, st.lost_frames, st.time_backwards, st.time_warnings
    );
    let _ = writeln!(
        t,
        "  beacons: {} fixes, {} rejected as implausible, {} unusable passages, {} heading alignments, {} re-anchored",
        e.fixes, e.rejected_fixes, e.unusable_passages, e.heading_alignments, e.reanchors
    );
    let _ = writeln!(
        t,
        "  stops: {} bias observations ({} rejected), {} retrospective corrections; scale bounds reached {}",
        e.zero_point_measurements, e.zero_point_rejected, e.retro_corrections, e.scale_limited
    );
    t
}
