//! `beacon-dr demo --seeds N`: the demo over seeds 1..=N, summarised per scenario. One
//! drive is one draw of the errors (the fixes' lateral errors, the calibration errors they
//! cause); the ErrorRadius is a 95 % bound over drives, and the paper's numbers are judged
//! on drives the project has not seen. This is where both are measured.

use crate::analysis::demo::ScenarioResult;
use crate::analysis::stats::median;
use serde::Serialize;

/// The honesty targets for one drive.
pub const MIN_COVERAGE: f64 = 0.95;
pub const MAX_RADIUS_RATIO: f64 = 5.0;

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
}

impl Sweep {
    /// Summarise `results` (all of one scenario).
    pub fn of(scenario: &str, results: &[ScenarioResult]) -> Sweep {
        let claims: Vec<f64> = results.iter().map(|r| r.claim.corrected_m).collect();
        let paper_m = results.first().and_then(|r| r.claim.paper_m);
        let (mut outputs, mut covered) = (0usize, 0usize);
        for s in results.iter().flat_map(|r| &r.corrected.samples) {
            if let Some(st) = s.status {
                outputs += 1;
                covered += usize::from(s.error_m <= st.error_radius_m);
            }
        }
        let ratios: Vec<f64> = results.iter().map(|r| r.corrected.radius_ratio).collect();
        Sweep {
            scenario: scenario.to_string(),
            drives: results.len(),
            paper_m,
            within_paper: paper_m.map_or(0, |p| claims.iter().filter(|c| **c <= p).count()),
            claim_median_m: median(&claims),
            claim_max_m: claims.iter().copied().fold(f64::NAN, f64::max),
            pooled_coverage: if outputs > 0 {
                covered as f64 / outputs as f64
            } else {
                f64::NAN
            },
            drives_covered: results
                .iter()
                .filter(|r| r.corrected.coverage >= MIN_COVERAGE)
                .count(),
            drives_ratio_ok: ratios.iter().filter(|q| **q <= MAX_RADIUS_RATIO).count(),
            ratio_median: median(&ratios),
        }
    }
}

/// The sweep's table.
pub fn table(sweeps: &[Sweep]) -> String {
    use std::fmt::Write;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{:<14} {:>6} {:>13} {:>10} {:>9} {:>9} {:>12} {:>11} {:>10}",
        "scenario",
        "drives",
        "within paper",
        "median m",
        "max m",
        "pooled %",
        "cover>=95 %",
        "rad/err<=5",
        "rad/err md"
    );
    for s in sweeps {
        let within = match s.paper_m {
            Some(p) => format!("{}/{} ({p})", s.within_paper, s.drives),
            None => "-".to_string(),
        };
        let _ = writeln!(
            t,
            "{:<14} {:>6} {:>13} {:>10.2} {:>9.2} {:>9.1} {:>12} {:>11} {:>10.2}",
            s.scenario,
            s.drives,
            within,
            s.claim_median_m,
            s.claim_max_m,
            100.0 * s.pooled_coverage,
            format!("{}/{}", s.drives_covered, s.drives),
            format!("{}/{}", s.drives_ratio_ok, s.drives),
            s.ratio_median
        );
    }
    t
}
