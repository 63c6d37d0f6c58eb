//! `beacon-dr demo --seeds N`: the demo over seeds 1..=N, summarised per scenario. One
//! drive is one draw of the errors (the fixes' lateral errors, the calibration errors they
//! cause); the ErrorRadius is a 95 % bound over drives, and the paper's numbers are judged
//! on drives the project has not seen. This is where both are measured.
//!
//! Pooled over the drives: the coverage of every output (Mode >= 1), the median radius over
//! the median error of the outputs with the heading aligned (Mode >= 2), the same radii over
//! errors drawn from each output's own covariance (what a consistent filter would show),
//! and the NEES band (see [`crate::analysis::evaluate`]). The drives are summarised as they finish (fixed-size
//! histograms), so memory stays flat in the seeds.

use crate::analysis::demo::ScenarioResult;
use crate::analysis::evaluate::{NEES_BAND, consistent_errors};
use crate::analysis::stats::{LogHistogram, cell, median};
use serde::Serialize;

/// The honesty targets: coverage of the 95 % radius (Mode >= 1), median radius over
/// median error once aligned (Mode >= 2), NEES inside its 95 % band.
pub const MIN_COVERAGE: f64 = 0.95;
pub const MAX_RADIUS_RATIO: f64 = 3.0;
pub const MIN_NEES_IN_BAND: f64 = 0.90;

/// What the sweep keeps of one drive (not its samples).
#[derive(Debug, Clone)]
pub struct Drive {
    pub claim_m: f64,
    pub paper_m: Option<f64>,
    /// Outputs with an ErrorRadius, and those whose true error is inside it.
    pub outputs: usize,
    pub covered: usize,
    pub coverage: f64,
    /// Mode >= 2: radius and error histograms, the drive's own ratio.
    pub aligned_radius: LogHistogram,
    pub aligned_error: LogHistogram,
    pub aligned_ratio: f64,
    /// Mode >= 2 outputs with a covariance: their radii, and errors drawn from it
    /// ([`consistent_errors`]).
    pub consistent_radius: LogHistogram,
    pub consistent_error: LogHistogram,
    /// Outputs with a NEES, and those inside the band.
    pub nees_outputs: usize,
    pub nees_in_band: usize,
    /// Heading error RMS in Mode 3 (aligned and calibrated); NaN if never reached.
    pub calibrated_heading_rms_deg: f64,
}

impl Drive {
    pub fn of(r: &ScenarioResult) -> Drive {
        let ev = &r.corrected;
        let covered: Vec<bool> = ev.samples.iter().filter_map(|s| s.covered()).collect();
        let (mut radius, mut error) = (LogHistogram::default(), LogHistogram::default());
        let (mut consistent_radius, mut consistent_error) =
            (LogHistogram::default(), LogHistogram::default());
        for s in &ev.samples {
            if let (Some(_), Some(r)) = (s.status.filter(|st| st.mode >= 2), s.claimed_radius_m) {
                radius.add(r);
                error.add(s.error_m);
                if consistent_errors(s, |e| consistent_error.add(e)) > 0 {
                    consistent_radius.add(r);
                }
            }
        }
        let (lo, hi) = NEES_BAND;
        let nees: Vec<f64> = ev.samples.iter().filter_map(|s| s.nees).collect();
        Drive {
            claim_m: r.claim.corrected_m,
            paper_m: r.claim.paper_m,
            outputs: covered.len(),
            covered: covered.iter().filter(|c| **c).count(),
            coverage: ev.coverage,
            aligned_ratio: ev.aligned.map_or(f64::NAN, |a| a.radius_ratio),
            aligned_radius: radius,
            aligned_error: error,
            consistent_radius,
            consistent_error,
            nees_outputs: nees.len(),
            nees_in_band: nees.iter().filter(|n| (lo..=hi).contains(*n)).count(),
            calibrated_heading_rms_deg: ev
                .per_mode
                .iter()
                .find(|m| m.mode == 3)
                .map_or(f64::NAN, |m| m.heading_rms_deg),
        }
    }
}

/// One scenario over many seeds.
#[derive(Debug, Clone, Serialize)]
pub struct Sweep {
    pub scenario: String,
    pub drives: usize,
    /// The paper's bound for the headline number (none for the long drive).
    pub paper_m: Option<f64>,
    /// Drives whose headline number is within the paper's.
    pub within_paper: usize,
    pub claim_median_m: f64,
    pub claim_max_m: f64,
    /// Outputs inside the ErrorRadius, over all drives together (Mode >= 1).
    pub pooled_coverage: f64,
    /// Mode >= 2 over all drives together: median radius, median error, their ratio.
    pub pooled_aligned_median_radius_m: f64,
    pub pooled_aligned_median_error_m: f64,
    pub pooled_aligned_ratio: f64,
    /// The same radii over errors drawn from each output's own covariance: the pooled ratio
    /// this filter would show if its errors were what its covariance says (a ratio target
    /// below it cannot be met by making this filter's radius honest).
    pub pooled_consistent_ratio: f64,
    /// Outputs whose NEES is inside its 95 % band, over all drives together (Mode >= 2) ...
    pub pooled_nees_in_band: f64,
    /// ... of this many outputs with a NEES, this many inside the band.
    pub nees_outputs: usize,
    pub nees_in_band_outputs: usize,
    /// Drives with coverage >= 95 %, and with their own ratio <= 3 (Mode >= 2) of the
    /// drives that have a ratio (none: no Mode >= 2 output in any drive, e.g. one beacon).
    pub drives_covered: usize,
    pub drives_ratio_ok: usize,
    pub drives_with_ratio: usize,
    pub ratio_median: f64,
    /// Mean over the drives that reached Mode 3 of their heading error RMS in it.
    pub calibrated_heading_rms_deg: f64,
}

impl Sweep {
    /// Summarise `drives` (all of one scenario).
    pub fn of(scenario: &str, drives: &[Drive]) -> Sweep {
        let claims: Vec<f64> = drives.iter().map(|d| d.claim_m).collect();
        let ratios: Vec<f64> = drives.iter().map(|d| d.aligned_ratio).collect();
        let paper_m = drives.first().and_then(|d| d.paper_m);
        let outputs: usize = drives.iter().map(|d| d.outputs).sum();
        let covered: usize = drives.iter().map(|d| d.covered).sum();
        let (mut radius, mut error) = (LogHistogram::default(), LogHistogram::default());
        let (mut c_radius, mut c_error) = (LogHistogram::default(), LogHistogram::default());
        for d in drives {
            radius.merge(&d.aligned_radius);
            error.merge(&d.aligned_error);
            c_radius.merge(&d.consistent_radius);
            c_error.merge(&d.consistent_error);
        }
        let nees: usize = drives.iter().map(|d| d.nees_outputs).sum();
        let in_band: usize = drives.iter().map(|d| d.nees_in_band).sum();
        let frac = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { f64::NAN };
        let headings: Vec<f64> = drives
            .iter()
            .map(|d| d.calibrated_heading_rms_deg)
            .filter(|h| h.is_finite())
            .collect();
        let (mr, me) = (radius.quantile(0.5), error.quantile(0.5));
        Sweep {
            scenario: scenario.to_string(),
            drives: drives.len(),
            paper_m,
            within_paper: paper_m.map_or(0, |p| claims.iter().filter(|c| **c <= p).count()),
            claim_median_m: median(&claims),
            claim_max_m: claims.iter().copied().fold(f64::NAN, f64::max),
            pooled_coverage: frac(covered, outputs),
            pooled_aligned_median_radius_m: mr,
            pooled_aligned_median_error_m: me,
            pooled_aligned_ratio: mr / me,
            pooled_consistent_ratio: c_radius.quantile(0.5) / c_error.quantile(0.5),
            pooled_nees_in_band: frac(in_band, nees),
            nees_outputs: nees,
            nees_in_band_outputs: in_band,
            drives_covered: drives.iter().filter(|d| d.coverage >= MIN_COVERAGE).count(),
            drives_ratio_ok: ratios.iter().filter(|q| **q <= MAX_RADIUS_RATIO).count(),
            drives_with_ratio: ratios.iter().filter(|q| q.is_finite()).count(),
            ratio_median: median(&ratios),
            calibrated_heading_rms_deg: if headings.is_empty() {
                f64::NAN
            } else {
                headings.iter().sum::<f64>() / headings.len() as f64
            },
        }
    }
}

/// The sweep's table.
pub fn table(sweeps: &[Sweep]) -> String {
    use std::fmt::Write;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{:<14} {:>6} {:>13} {:>9} {:>8} {:>8} {:>8} {:>8} {:>8} {:>10} {:>11} {:>9}",
        "scenario",
        "drives",
        "within paper",
        "median",
        "max",
        "cover %",
        "rad/err",
        "if cons.",
        "NEES %",
        "cover>=95",
        "rad/err<=3",
        "hdg3 deg"
    );
    for s in sweeps {
        let within = match s.paper_m {
            Some(p) => format!("{}/{} ({p})", s.within_paper, s.drives),
            None => "-".to_string(),
        };
        let _ = writeln!(
            t,
            "{:<14} {:>6} {:>13} {:>9} {:>8} {:>8} {:>8} {:>8} {:>8} {:>10} {:>11} {:>9}",
            s.scenario,
            s.drives,
            within,
            cell(s.claim_median_m, 2),
            cell(s.claim_max_m, 2),
            cell(100.0 * s.pooled_coverage, 1),
            cell(s.pooled_aligned_ratio, 2),
            cell(s.pooled_consistent_ratio, 2),
            cell(100.0 * s.pooled_nees_in_band, 1),
            format!("{}/{}", s.drives_covered, s.drives),
            if s.drives_with_ratio > 0 {
                format!("{}/{}", s.drives_ratio_ok, s.drives)
            } else {
                "-".to_string()
            },
            cell(s.calibrated_heading_rms_deg, 2)
        );
    }
    let _ = writeln!(
        t,
        "suite: NEES inside its 95 % band for {} % of the {} outputs with a NEES (every scenario, pooled)",
        cell(100.0 * suite_nees_in_band(sweeps), 1),
        sweeps.iter().map(|s| s.nees_outputs).sum::<usize>()
    );
    t
}

/// The fraction of the outputs of every sweep together whose NEES is inside its 95 % band.
pub fn suite_nees_in_band(sweeps: &[Sweep]) -> f64 {
    let n: usize = sweeps.iter().map(|s| s.nees_outputs).sum();
    let k: usize = sweeps.iter().map(|s| s.nees_in_band_outputs).sum();
    if n > 0 { k as f64 / n as f64 } else { f64::NAN }
}
