//! `beacon-dr demo --seeds N`: the demo over seeds 1..=N, summarised per scenario. One
//! drive is one draw of the errors (the fixes' lateral errors, the calibration errors they
//! cause); the ErrorRadius is a 95 % bound over drives, and the paper's numbers are judged
//! on drives the project has not seen. This is where both are measured.

use crate::analysis::demo::ScenarioResult;
use crate::analysis::stats::{cell, median};
use serde::Serialize;

/// The honesty targets for one drive.
pub const MIN_COVERAGE: f64 = 0.95;
pub const MAX_RADIUS_RATIO: f64 = 5.0;

/// What the sweep keeps of one drive (not its samples: memory stays flat in the seeds).
#[derive(Debug, Clone, Copy)]
pub struct Drive {
    pub claim_m: f64,
    pub paper_m: Option<f64>,
    /// Outputs with an ErrorRadius, and those whose true error is inside it.
    pub outputs: usize,
    pub covered: usize,
    pub coverage: f64,
    pub radius_ratio: f64,
    /// Heading error RMS in Mode 3 (aligned and calibrated); NaN if never reached.
    pub calibrated_heading_rms_deg: f64,
}

impl Drive {
    pub fn of(r: &ScenarioResult) -> Drive {
        let ev = &r.corrected;
        let covered: Vec<bool> = ev.samples.iter().filter_map(|s| s.covered()).collect();
        Drive {
            claim_m: r.claim.corrected_m,
            paper_m: r.claim.paper_m,
            outputs: covered.len(),
            covered: covered.iter().filter(|c| **c).count(),
            coverage: ev.coverage,
            radius_ratio: ev.radius_ratio,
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
    /// Outputs inside the ErrorRadius, over all drives together.
    pub pooled_coverage: f64,
    /// Drives with coverage >= 95 %, and with median radius <= 5x the median error.
    pub drives_covered: usize,
    pub drives_ratio_ok: usize,
    pub ratio_median: f64,
    /// Mean over the drives that reached Mode 3 of their heading error RMS in it.
    pub calibrated_heading_rms_deg: f64,
}

impl Sweep {
    /// Summarise `drives` (all of one scenario).
    pub fn of(scenario: &str, drives: &[Drive]) -> Sweep {
        let claims: Vec<f64> = drives.iter().map(|d| d.claim_m).collect();
        let ratios: Vec<f64> = drives.iter().map(|d| d.radius_ratio).collect();
        let paper_m = drives.first().and_then(|d| d.paper_m);
        let outputs: usize = drives.iter().map(|d| d.outputs).sum();
        let covered: usize = drives.iter().map(|d| d.covered).sum();
        let headings: Vec<f64> = drives
            .iter()
            .map(|d| d.calibrated_heading_rms_deg)
            .filter(|h| h.is_finite())
            .collect();
        Sweep {
            scenario: scenario.to_string(),
            drives: drives.len(),
            paper_m,
            within_paper: paper_m.map_or(0, |p| claims.iter().filter(|c| **c <= p).count()),
            claim_median_m: median(&claims),
            claim_max_m: claims.iter().copied().fold(f64::NAN, f64::max),
            pooled_coverage: if outputs > 0 {
                covered as f64 / outputs as f64
            } else {
                f64::NAN
            },
            drives_covered: drives.iter().filter(|d| d.coverage >= MIN_COVERAGE).count(),
            drives_ratio_ok: ratios.iter().filter(|q| **q <= MAX_RADIUS_RATIO).count(),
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
        "{:<14} {:>6} {:>13} {:>10} {:>9} {:>9} {:>12} {:>11} {:>10} {:>9}",
        "scenario",
        "drives",
        "within paper",
        "median m",
        "max m",
        "pooled %",
        "cover>=95 %",
        "rad/err<=5",
        "rad/err md",
        "hdg3 deg"
    );
    for s in sweeps {
        let within = match s.paper_m {
            Some(p) => format!("{}/{} ({p})", s.within_paper, s.drives),
            None => "-".to_string(),
        };
        let _ = writeln!(
            t,
            "{:<14} {:>6} {:>13} {:>10} {:>9} {:>9} {:>12} {:>11} {:>10} {:>9}",
            s.scenario,
            s.drives,
            within,
            cell(s.claim_median_m, 2),
            cell(s.claim_max_m, 2),
            cell(100.0 * s.pooled_coverage, 1),
            format!("{}/{}", s.drives_covered, s.drives),
            format!("{}/{}", s.drives_ratio_ok, s.drives),
            cell(s.ratio_median, 2),
            cell(s.calibrated_heading_rms_deg, 2)
        );
    }
    t
}
