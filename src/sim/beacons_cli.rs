//! `beacon-dr beacons add --truth TRUTH.csv --every METRES [--first METRES] --interface IFACE
//! [--seed N] IN.log -o OUT.log`: virtual beacons on a recorded drive
//! ([`super::virtual_beacons`]). Outputs through [`crate::outfile`]: refused when one is an
//! input or both are one file, written atomically, committed together. A truth that does
//! not cover half of the log's time span (the truth of another drive) is refused as
//! `evaluate` refuses it ([`crate::analysis::evaluate::check_overlap`]), nothing written.
//! Units are placed only where the log runs: a truth that starts before the log or ends
//! after it gets no unit there (the log is read once for its span, once to merge).

use super::truth::{self, BeaconSite};
use super::virtual_beacons::{self, VirtualBeacons};
use crate::outfile::{self, Kind, OutFile};
use anyhow::Context;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct BeaconsArgs {
    #[command(subcommand)]
    pub command: BeaconsCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum BeaconsCommand {
    /// Merge virtual roadside units into a recorded drive: BEACON_INFO pages and
    /// BEACON_PASSAGE frames on the truth track, with the paper's fix error area.
    Add(AddArgs),
}

#[derive(clap::Args, Debug)]
pub struct AddArgs {
    /// The drive's reference track: a recorded drive's `t,lat,lon,...` or the simulator's
    /// truth.csv.
    #[arg(long)]
    pub truth: PathBuf,
    /// Path distance between units (m; at least the 30 m communication area, which a car
    /// reads one unit in at a time).
    #[arg(long, value_name = "METRES", allow_negative_numbers = true)]
    pub every: f64,
    /// Path distance of the first unit from the truth's start (m; default: --every).
    #[arg(long, value_name = "METRES", allow_negative_numbers = true)]
    pub first: Option<f64>,
    /// Interface the beacon receiver's frames are written on (the `[beacon_bus]
    /// interface` of the configuration replaying it).
    #[arg(long, value_parser = crate::gateway::parse_interface_name)]
    pub interface: String,
    /// Seed of the fix errors and detection delays.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Id of the first unit (the next ones count up).
    #[arg(long, default_value_t = 1)]
    pub first_id: u16,
    /// Also write the units as a beacons CSV (for `evaluate --beacons`).
    #[arg(long, value_name = "FILE")]
    pub sites: Option<PathBuf>,
    /// The recorded drive (candump log).
    pub input: PathBuf,
    /// Where to write the merged log.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Replace an existing output file whatever it holds (without it, only an empty file:
    /// the merged log is a recorded drive and the sites table may be a survey, so neither
    /// is replaced, nor any other command's output).
    #[arg(long)]
    pub force: bool,
}

impl BeaconsArgs {
    pub fn run(self) -> anyhow::Result<()> {
        match self.command {
            BeaconsCommand::Add(a) => a.run(),
        }
    }
}

impl AddArgs {
    pub fn run(self) -> anyhow::Result<()> {
        outfile::refuse_standard_input(&self.input, "the log")?;
        outfile::refuse_standard_input(&self.truth, "--truth")?;
        let rows = truth::read_truth_file(&self.truth).context("reading --truth")?;
        // both outputs refused before anything is written if they are an input or each other
        let inputs = [self.input.as_path(), self.truth.as_path()];
        let mut asked = vec![self.output.as_path()];
        asked.extend(self.sites.as_deref());
        outfile::refuse_outputs(&asked, &inputs)?;
        let open = || {
            File::open(&self.input)
                .map(|f| BufReader::with_capacity(1 << 20, f))
                .with_context(|| format!("cannot open {}", self.input.display()))
        };
        // the log's time span first: the truth of another drive would put every unit after
        // the log's end (refused as `evaluate` refuses it), and a truth that runs longer
        // than the log gets no unit where the log has no motion
        let survey = survey(open()?, &self.interface);
        let Some(log_span) = survey.span_us else {
            anyhow::bail!(
                "{}: no candump frame in it (expected `candump -l` lines such as `(1700000000.000500) can0 121#8561980800000087`)",
                self.input.display()
            );
        };
        if let (Some(first), Some(last)) = (rows.first(), rows.last()) {
            crate::analysis::evaluate::check_overlap(
                (first.t_us, last.t_us),
                log_span,
                &format!("the log {}", self.input.display()),
            )
            .with_context(|| {
                format!(
                    "cannot add beacons from {} to {}",
                    self.truth.display(),
                    self.input.display()
                )
            })?;
        }
        let cfg = VirtualBeacons {
            first_m: self.first.unwrap_or(self.every),
            every_m: self.every,
            first_id: self.first_id,
            seed: self.seed,
            window_us: Some(log_span),
            ..VirtualBeacons::default()
        };
        let virtual_beacons::Placement {
            placed,
            frames,
            outside_m,
        } = virtual_beacons::place(&rows, &cfg).map_err(anyhow::Error::msg)?;
        if placed.is_empty() {
            anyhow::bail!(
                "no unit fits on the truth track inside the log's time span ({:.0} m of path; first at {} m)",
                rows.last().map_or(0.0, |r| r.distance_m),
                crate::config::shown_number(cfg.first_m)
            );
        }
        // units of the same ids already on that interface (an earlier `beacons add` of
        // this log): two units of one id at two places would be taken for a spoofer
        let taken: Vec<u16> = placed
            .iter()
            .map(|p| p.site.id)
            .filter(|id| survey.beacon_ids.contains(id))
            .collect();
        if let (Some(first), Some(last)) = (taken.first(), taken.last()) {
            let highest = survey.beacon_ids.iter().max().copied().unwrap_or(0);
            anyhow::bail!(
                "{} already has beacon units {first}..={last} on {} (an earlier `beacons add`?): add to the original log, or give --first-id {} or more",
                self.input.display(),
                self.interface,
                u32::from(highest) + 1
            );
        }
        let mut out = BufWriter::with_capacity(
            1 << 20,
            OutFile::create(&self.output, &inputs, Kind::Data, self.force)?,
        );
        let lines = virtual_beacons::merge(open()?, &frames, &self.interface, &mut out)
            .with_context(|| format!("cannot write {}", self.output.display()))?;
        let out = out
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| format!("cannot write {}", self.output.display()))?;
        let mut files = vec![out];
        if let Some(path) = &self.sites {
            let sites: Vec<BeaconSite> = placed.iter().map(|p| p.site).collect();
            let mut f = OutFile::create(path, &inputs, Kind::Data, self.force)?;
            truth::write_beacons(&mut f, &sites)
                .with_context(|| format!("cannot write {}", path.display()))?;
            files.push(f);
        }
        outfile::commit_all(files)?;
        // the table on standard error, as the other commands' summaries: a closed stderr
        // does not stop a command that has done its job
        let mut t = format!(
            "beacons add: {} units every {} m from {} m on {}, {} frames merged into {} input lines\n",
            placed.len(),
            crate::config::shown_number(cfg.every_m),
            crate::config::shown_number(cfg.first_m),
            self.interface,
            frames.len(),
            lines
        );
        if !outside_m.is_empty() {
            let at: Vec<String> = outside_m.iter().map(|m| format!("{m:.0}")).collect();
            let _ = writeln!(
                t,
                "  not placed: the units at {} m of the truth pass outside the log's time span",
                at.join(", ")
            );
        }
        t.push_str("  id   at m   along m  across m  delay ms\n");
        for p in &placed {
            let _ = writeln!(
                t,
                "{:>4} {:>6.0} {:>+9.3} {:>+9.3} {:>9.1}",
                p.site.id,
                p.at_m,
                p.longitudinal_error_m,
                p.lateral_error_m,
                p.detection_delay_s * 1e3
            );
        }
        outfile::eprint(&t);
        Ok(())
    }
}

/// What `beacons add` needs to know of the log before it places anything.
struct Survey {
    /// The first and the last frame time (us), any interface.
    span_us: Option<(i64, i64)>,
    /// Ids of the beacon units whose BEACON_INFO or BEACON_PASSAGE frames are already on
    /// the interface the units are added on.
    beacon_ids: std::collections::BTreeSet<u16>,
}

fn survey<R: std::io::BufRead>(log: R, iface: &str) -> Survey {
    use crate::frames::{ID_BEACON_INFO, ID_BEACON_PASSAGE, Message, decode_frame};
    let mut reader = crate::candump::Reader::new(log);
    let mut s = Survey {
        span_us: None,
        beacon_ids: Default::default(),
    };
    while let Some(item) = reader.next() {
        let Ok(f) = item else { continue };
        let t = f.t_us;
        s.span_us = Some(s.span_us.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
        if !matches!(f.frame.id, ID_BEACON_INFO | ID_BEACON_PASSAGE)
            || reader.interface_name(f.iface) != Some(iface)
        {
            continue;
        }
        match decode_frame(&f.frame) {
            Ok(Message::BeaconInfo(b)) => s.beacon_ids.insert(b.beacon_id),
            Ok(Message::BeaconPassage(b)) => s.beacon_ids.insert(b.beacon_id),
            _ => false,
        };
    }
    s
}
