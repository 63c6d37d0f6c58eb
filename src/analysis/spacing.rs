//! `beacon-dr plan-spacing`: how far apart should the beacons be? (paper sec. 4.4, Fig. 20-22)
//!
//! # The error model
//!
//! A straight road; beacon #1 at 0, beacon #2 at `L`; after #2 the car drives on a distance
//! `D` (default `D = L`: to the next beacon of a road equipped every `L` metres).
//!
//! **Fix error (Fig. 20).** A fix puts the car directly below the roadside unit, wherever in
//! the error area it really was: lateral `+-w` (w = 0.76 m, 99 % of cars keep within it of the
//! lane centre), longitudinal `l_min..l_max` (-0.29..+0.11 m).
//!
//! **Dead-reckoning error.** The paper measured `E0` = 2.6 m after `D0` = 1,500 m (the loop
//! experiment, sec. 3.3, worst of several runs). On a straight road the gyro's residual zero-point
//! error is what remains: a heading error growing linearly with distance, i.e. a lateral error
//! `e(d) = E0 (d / D0)^p` with `p = 2` (`--growth-exponent`). This is the one modelling choice
//! the paper leaves open, and it decides everything: with a *linear* growth (`p = 1`) there is
//! no optimum at all (every term below is then constant or falls with `L`), so the paper's
//! Fig. 22, which has one, must rest on a super-linear growth; `p = 2` is the physical one
//! (heading drift rate `r = 2 E0 / D0^2`, rad/m).
//!
//! **Heading after two beacons (v_a, v_b -> v_0).** The gateway rotates its heading so that the
//! dead-reckoned displacement #1 -> #2 points along the map vector (sec. 3.4). What is left:
//! - `v_a`: the two fix errors. Worst case, the car passed #1 at `+w` and #2 at `-w`: the
//!   chord it drove is tilted by `2w / L_c`, where the chord `L_c = L - (l_max - l_min)` is the
//!   shortest the longitudinal errors allow (a 0.05 % effect at 800 m, kept for honesty).
//! - `v_b`: the dead-reckoning error over `L`. The alignment removes the *average* heading
//!   error along #1 -> #2, but with a drifting heading the error at #2 is twice that average:
//!   the residual is `e(L) / L` (= `r L / 2`).
//! - `v_0 = v_a + v_b`, **added in magnitude** (worst case: both in the same direction), as the
//!   paper does ("the maximum"): heading error at #2 `theta = 2w / L_c + e(L) / L`.
//!
//! **After the second beacon (v_c -> v_e).** Driving on `D`, the heading error `theta` turns into
//! a lateral error `theta D`, and the drift keeps working from #2 on: `v_c = e(D)`. The paper's
//! `v_e = v_0 + v_c`; its Fig. 22 plots the *heading-error component* of `v_e`, which we take as
//! `h(L) = theta D + e(D)` (metres) and, as the y-axis, the direction error it makes seen from
//! #2: `psi = atan(h / D)`, the error per metre driven (the paper's "% of the distance" measure).
//! The lateral offset of fix #2 itself (`w`) and its longitudinal error are part of `v_e` but
//! not of its heading component; the total worst-case `|v_e|` is reported beside it.
//!
//! With `D = L` and `p = 2`: `psi(L) ~ 2w / L + 2 E0 L / D0^2`, minimal at
//! `L* = D0 sqrt(w / E0)` = 1500 sqrt(0.76 / 2.6) = **811 m** for the paper's inputs (the numeric
//! optimum of the exact expressions is the same to a metre), inside the paper's
//! 800..1,000 m bracket; the paper reads 900 m off its curve.
//!
//! # Where this follows the paper and where it departs
//! - Follows: the error area of Fig. 20, worst-case addition `v_0 = v_a + v_b`,
//!   `v_e = v_0 + v_c`, the y-axis as the heading component of `v_e`, 2.6 m / 1,500 m.
//! - Makes explicit what the paper does not state: the growth law (`p = 2`, from the physics of
//!   a residual gyro bias), the distance driven after #2 (`D = L`), and that the curve is the
//!   direction error `h / D` (a pure lateral error in metres grows monotonically with `L`:
//!   denser beacons always give a smaller *position* error, the optimum exists only per metre
//!   driven).
//! - Does not reproduce 900 m exactly: 811 m. The bottom of the curve is flat
//!   (`psi(900 m)` is 0.5 % above `psi(811 m)`), and the location moves with the square root of
//!   the ratio `w / E0` of the two inputs; 900 m needs `w / E0 = 0.36`, e.g. also counting the
//!   lateral offset of fix #2 in the numerator (`3w` instead of `2w`: 993 m, the
//!   [`ModelVariant::WithFixOffset`] row) or a DR error of 2.1 m per 1,500 m. The JSON lists
//!   these variants so the sensitivity is visible rather than hidden in a fudge factor.
//! - Statistical instead of worst case (independent Gaussian fix errors with the 99 % bound at
//!   `w`, the DR error's 2.6 m as the same quantile, RMS sum): `L* = D0 (w^2 / (2 E0^2))^(1/4)`,
//!   682 m: the fix term then adds as `sqrt 2 w` rather than `2 w`, so spacing matters less.
//!
//! # Checked by simulation
//! [`super::spacing_mc`] drives the straight road through the simulator and the engine and
//! tests each claim above: the fix difference carries over undamped (v_a), the residual
//! heading after the alignment makes as much error as the new drift (v_b = v_c), and the
//! optimum of the runs' 95th-percentile curve matches this model fed with the simulated
//! car's own inputs at that percentile (530 m against 595 m with 24 seeds; the worst case's
//! 811 m is larger because at a percentile the two fix errors rarely sit at opposite lane
//! edges together). The README section is `docs/spacing.md`.

use super::stats;
use anyhow::Context as _;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::PathBuf;

/// The planner's inputs (the CLI's options; defaults are the paper's numbers).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SpacingInputs {
    /// Lateral fix error bound (+-), metres.
    pub lateral_m: f64,
    /// Longitudinal fix error range, metres.
    pub long_min_m: f64,
    pub long_max_m: f64,
    /// Dead-reckoning error `dr_error_m` after `dr_distance_m`.
    pub dr_error_m: f64,
    pub dr_distance_m: f64,
    /// Exponent `p` of the growth law `e(d) = E0 (d / D0)^p`.
    pub growth_exponent: f64,
    /// Distance driven after beacon #2; `None` = the spacing itself (to the next beacon).
    pub drive_on_m: Option<f64>,
}

impl Default for SpacingInputs {
    fn default() -> Self {
        Self {
            lateral_m: 0.76,
            long_min_m: -0.29,
            long_max_m: 0.11,
            dr_error_m: 2.6,
            dr_distance_m: 1500.0,
            growth_exponent: 2.0,
            drive_on_m: None,
        }
    }
}

/// Which way the error terms are combined (the primary curve is [`ModelVariant::WorstCase`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelVariant {
    /// The paper's: worst-case magnitudes added, heading component of v_e.
    WorstCase,
    /// Also the lateral offset of fix #2 counted in the numerator.
    WithFixOffset,
    /// Only the heading error at beacon #2 (v_0), without driving on (no v_c).
    HeadingAtSecondBeacon,
    /// Independent errors at equal quantiles, root-sum-square.
    Rms,
}

impl ModelVariant {
    pub const ALL: [ModelVariant; 4] = [
        ModelVariant::WorstCase,
        ModelVariant::WithFixOffset,
        ModelVariant::HeadingAtSecondBeacon,
        ModelVariant::Rms,
    ];
}

impl SpacingInputs {
    /// Dead-reckoning lateral error after `d` metres from a correct heading.
    pub fn dr_error(&self, d: f64) -> f64 {
        self.dr_error_m * (d.max(0.0) / self.dr_distance_m).powf(self.growth_exponent)
    }

    /// The shortest chord #1 -> #2 the longitudinal fix errors allow.
    fn chord(&self, l: f64) -> f64 {
        (l - (self.long_max_m - self.long_min_m)).max(f64::MIN_POSITIVE)
    }

    fn drive_on(&self, l: f64) -> f64 {
        self.drive_on_m.unwrap_or(l)
    }

    /// The objective of a variant, as a tangent (metres of heading-caused error per metre).
    pub fn objective(&self, variant: ModelVariant, l: f64) -> f64 {
        let w = self.lateral_m;
        let d = self.drive_on(l);
        match variant {
            ModelVariant::WorstCase => self.point(l).heading_component_m / d,
            ModelVariant::WithFixOffset => (self.point(l).heading_component_m + w) / d,
            ModelVariant::HeadingAtSecondBeacon => 2.0 * w / self.chord(l) + self.dr_error(l) / l,
            ModelVariant::Rms => {
                // Each bound is read as the same quantile; the sum of independent terms is RSS.
                // The two DR terms (the residual heading carried over D and the drift after #2)
                // come from the same bias, so they add before the RSS.
                let fix = std::f64::consts::SQRT_2 * w * d / self.chord(l);
                let dr = self.dr_error(l) * d / l + self.dr_error(d);
                fix.hypot(dr) / d
            }
        }
    }

    /// Every term of the primary (worst-case) model at spacing `l`.
    pub fn point(&self, l: f64) -> SpacingPoint {
        let w = self.lateral_m;
        let d = self.drive_on(l);
        let fix_rad = 2.0 * w / self.chord(l);
        let dr_rad = self.dr_error(l) / l;
        let theta = fix_rad + dr_rad;
        let heading_component_m = theta * d + self.dr_error(d);
        let lateral_total = heading_component_m + w;
        let longitudinal = self.long_min_m.abs().max(self.long_max_m.abs());
        SpacingPoint {
            spacing_m: l,
            drive_on_m: d,
            heading_fix_part_deg: fix_rad.to_degrees(),
            heading_dr_part_deg: dr_rad.to_degrees(),
            heading_error_deg: theta.to_degrees(),
            v_c_m: self.dr_error(d),
            heading_component_m,
            v_e_total_m: lateral_total.hypot(longitudinal),
            direction_error_deg: (heading_component_m / d).atan().to_degrees(),
            percent_of_distance: 100.0 * heading_component_m / d,
        }
    }
}

/// The model evaluated at one spacing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SpacingPoint {
    pub spacing_m: f64,
    /// Distance driven after beacon #2.
    pub drive_on_m: f64,
    /// Heading error at #2 after the two-beacon alignment: the v_a part, the v_b part, total.
    pub heading_fix_part_deg: f64,
    pub heading_dr_part_deg: f64,
    pub heading_error_deg: f64,
    /// The new dead-reckoning error after #2.
    pub v_c_m: f64,
    /// Heading-error component of v_e: heading error x D + v_c, metres.
    pub heading_component_m: f64,
    /// Worst-case |v_e| including fix #2's own lateral and longitudinal error.
    pub v_e_total_m: f64,
    /// The curve of Fig. 22: atan(heading_component / D).
    pub direction_error_deg: f64,
    pub percent_of_distance: f64,
}

/// Where a variant's optimum lies.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct VariantOptimum {
    pub variant: ModelVariant,
    pub optimal_spacing_m: f64,
    /// False when the minimum sits on the searched range's edge (no interior optimum).
    pub interior: bool,
    pub direction_error_deg: f64,
}

/// The planner's result.
#[derive(Debug, Clone, Serialize)]
pub struct SpacingPlan {
    pub inputs: SpacingInputs,
    pub curve: Vec<SpacingPoint>,
    /// The continuous optimum of the primary curve (golden-section search over the range).
    pub optimal_spacing_m: f64,
    /// The best spacing on the grid of `curve`.
    pub optimal_grid_spacing_m: f64,
    pub optimal: SpacingPoint,
    /// False when the minimum is at the range's edge (e.g. a linear DR growth).
    pub interior: bool,
    /// Spacings whose direction error is within 1 % of the optimum's (how flat the bottom is).
    pub within_1_percent_m: (f64, f64),
    pub variants: Vec<VariantOptimum>,
}

/// Golden-section minimum of a unimodal `f` on [lo, hi].
fn golden_min(f: impl Fn(f64) -> f64, mut lo: f64, mut hi: f64) -> f64 {
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let mut a = hi - g * (hi - lo);
    let mut b = lo + g * (hi - lo);
    let (mut fa, mut fb) = (f(a), f(b));
    while hi - lo > 1e-3 {
        if fa < fb {
            hi = b;
            b = a;
            fb = fa;
            a = hi - g * (hi - lo);
            fa = f(a);
        } else {
            lo = a;
            a = b;
            fa = fb;
            b = lo + g * (hi - lo);
            fb = f(b);
        }
    }
    (lo + hi) / 2.0
}

#[derive(Debug, thiserror::Error)]
pub enum SpacingError {
    #[error(
        "invalid range: from {from} to {to} step {step} (need 0 < from < to, step > 0, at most a million points)"
    )]
    Range { from: f64, to: f64, step: f64 },
    #[error("invalid input: {0}")]
    Input(&'static str),
}

/// Evaluates the model on `from..=to` every `step` metres and finds the optimum.
pub fn plan(
    inputs: &SpacingInputs,
    from: f64,
    to: f64,
    step: f64,
) -> Result<SpacingPlan, SpacingError> {
    // NaN fails every one of these, so it is rejected too.
    let positive = |x: f64| x.is_finite() && x > 0.0;
    let non_negative = |x: f64| x.is_finite() && x >= 0.0;
    let points = (to - from) / step;
    if !(positive(from) && positive(step) && to.is_finite() && to > from && points <= 1e6) {
        return Err(SpacingError::Range { from, to, step });
    }
    let chord_min = inputs.long_max_m - inputs.long_min_m;
    if from <= chord_min {
        return Err(SpacingError::Input(
            "spacing must exceed the longitudinal fix error range",
        ));
    }
    // each rule with the flag it is about, so that the error names the one that broke it
    let rules: [(bool, &'static str); 6] = [
        (
            non_negative(inputs.lateral_m),
            "--lateral-m must be a finite number >= 0",
        ),
        (
            non_negative(inputs.dr_error_m),
            "--dr-error-m must be a finite number >= 0",
        ),
        (
            positive(inputs.dr_distance_m),
            "--dr-distance-m must be a finite number > 0",
        ),
        (
            positive(inputs.growth_exponent),
            "--growth-exponent must be a finite number > 0",
        ),
        (
            inputs.drive_on_m.is_none_or(positive),
            "--drive-on-m must be a finite number > 0",
        ),
        (
            inputs.long_min_m.is_finite()
                && inputs.long_max_m.is_finite()
                && inputs.long_min_m <= inputs.long_max_m,
            "--long-min-m must be <= --long-max-m (both finite)",
        ),
    ];
    if let Some((_, why)) = rules.iter().find(|(ok, _)| !ok) {
        return Err(SpacingError::Input(why));
    }
    let n = ((to - from) / step).floor() as usize;
    let curve: Vec<SpacingPoint> = (0..=n)
        .map(|i| inputs.point(from + i as f64 * step))
        .collect();
    let grid_best = curve
        .iter()
        .min_by(|a, b| a.direction_error_deg.total_cmp(&b.direction_error_deg))
        .map(|p| p.spacing_m)
        .unwrap_or(from);

    let optimum = |v: ModelVariant| {
        let l = golden_min(|l| inputs.objective(v, l), from, to);
        // On the edge within a metre: no interior minimum in this range.
        let interior = l - from > 1.0 && to - l > 1.0;
        VariantOptimum {
            variant: v,
            optimal_spacing_m: l,
            interior,
            direction_error_deg: inputs.objective(v, l).atan().to_degrees(),
        }
    };
    let primary = optimum(ModelVariant::WorstCase);
    let best = inputs.point(primary.optimal_spacing_m);
    // Where the curve crosses 1.01 x its minimum on each side (bisection; the curve is
    // unimodal), clamped to the range.
    let limit = best.direction_error_deg * 1.01;
    let above = |l: f64| inputs.point(l).direction_error_deg > limit;
    let crossing = |mut inside: f64, mut outside: f64| {
        if !above(outside) {
            return outside;
        }
        for _ in 0..60 {
            let mid = (inside + outside) / 2.0;
            if above(mid) {
                outside = mid
            } else {
                inside = mid
            }
        }
        (inside + outside) / 2.0
    };
    let within = (
        crossing(primary.optimal_spacing_m, from),
        crossing(primary.optimal_spacing_m, to),
    );
    Ok(SpacingPlan {
        inputs: *inputs,
        optimal_spacing_m: primary.optimal_spacing_m,
        optimal_grid_spacing_m: grid_best,
        optimal: best,
        interior: primary.interior,
        within_1_percent_m: within,
        variants: ModelVariant::ALL.iter().map(|&v| optimum(v)).collect(),
        curve,
    })
}

impl SpacingPlan {
    /// The terminal table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let i = &self.inputs;
        let _ = writeln!(
            s,
            "fix error: lateral +-{} m, longitudinal {}..{} m; DR error {} m per {} m (growth exponent {}); drive on after #2: {}",
            i.lateral_m,
            i.long_min_m,
            i.long_max_m,
            i.dr_error_m,
            i.dr_distance_m,
            i.growth_exponent,
            i.drive_on_m
                .map_or("the spacing L".to_string(), |d| format!("{d} m"))
        );
        let _ = writeln!(
            s,
            "{:>8} {:>10} {:>10} {:>10} {:>10} {:>11} {:>10} {:>9}",
            "L m", "hdg fix", "hdg DR", "hdg deg", "v_c m", "hdg comp m", "|v_e| m", "dir deg"
        );
        for p in &self.curve {
            let mark = if p.spacing_m == self.optimal_grid_spacing_m {
                " <"
            } else {
                ""
            };
            let _ = writeln!(
                s,
                "{:>8.0} {:>10.4} {:>10.4} {:>10.4} {:>10.3} {:>11.3} {:>10.3} {:>9.4}{}",
                p.spacing_m,
                p.heading_fix_part_deg,
                p.heading_dr_part_deg,
                p.heading_error_deg,
                p.v_c_m,
                p.heading_component_m,
                p.v_e_total_m,
                p.direction_error_deg,
                mark
            );
        }
        let _ = writeln!(
            s,
            "\noptimal spacing {:.0} m{} (grid {:.0} m): direction error {:.4} deg ({:.3} % of distance); within 1 % of it: {:.0}..{:.0} m",
            self.optimal_spacing_m,
            if self.interior {
                ""
            } else {
                " (edge of the range: no interior optimum)"
            },
            self.optimal_grid_spacing_m,
            self.optimal.direction_error_deg,
            self.optimal.percent_of_distance,
            self.within_1_percent_m.0,
            self.within_1_percent_m.1
        );
        let _ = writeln!(s, "model variants (see the module docs):");
        for v in &self.variants {
            let _ = writeln!(
                s,
                "  {:<26} {:>6.0} m{}  {:.4} deg",
                format!("{:?}", v.variant),
                v.optimal_spacing_m,
                if v.interior { " " } else { "*" },
                v.direction_error_deg
            );
        }
        s
    }
}

/// Summary of a spread (used by the Monte Carlo table).
pub fn spread(xs: &[f64]) -> (f64, f64, f64) {
    (stats::median(xs), stats::quantile(xs, 0.95), stats::max(xs))
}

/// `beacon-dr plan-spacing`
#[derive(clap::Args, Debug)]
pub struct PlanSpacingArgs {
    /// Print the plan (curve, optimum, variants) as JSON.
    #[arg(long)]
    pub json: bool,
    /// Plot the curve with the optimum marked (.svg or .png by extension).
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
    /// Replace an existing output file whatever it holds (without it, only a plot that
    /// this program wrote is replaced: never a picture of yours or other data).
    #[arg(long)]
    pub force: bool,
    /// Lateral fix error bound, +- metres (paper: 99 % of cars within 0.76 m of the lane centre).
    #[arg(long, default_value_t = 0.76, allow_negative_numbers = true)]
    pub lateral_m: f64,
    /// Longitudinal fix error, lower end (metres).
    #[arg(long, default_value_t = -0.29, allow_negative_numbers = true)]
    pub long_min_m: f64,
    /// Longitudinal fix error, upper end (metres).
    #[arg(long, default_value_t = 0.11, allow_negative_numbers = true)]
    pub long_max_m: f64,
    /// Dead-reckoning error after --dr-distance-m (paper: 2.6 m).
    #[arg(long, default_value_t = 2.6, allow_negative_numbers = true)]
    pub dr_error_m: f64,
    /// The distance of that dead-reckoning error (paper: 1,500 m).
    #[arg(long, default_value_t = 1500.0, allow_negative_numbers = true)]
    pub dr_distance_m: f64,
    /// Exponent p of the DR error growth e(d) = E0 (d/D0)^p (2: residual gyro bias).
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
    pub growth_exponent: f64,
    /// Distance driven after the second beacon (default: the spacing itself).
    #[arg(long, allow_negative_numbers = true)]
    pub drive_on_m: Option<f64>,
    /// Shortest beacon spacing of the curve (m).
    #[arg(long, default_value_t = 100.0, allow_negative_numbers = true)]
    pub from: f64,
    /// Longest beacon spacing of the curve (m).
    #[arg(long, default_value_t = 3000.0, allow_negative_numbers = true)]
    pub to: f64,
    /// Step between the spacings of the curve (m).
    #[arg(long, default_value_t = 50.0, allow_negative_numbers = true)]
    pub step: f64,
    /// Also run a Monte Carlo check with the simulator and the engine: RUNS seeded drives per
    /// spacing (2 or more: a spread needs two), at those of its nine spacings
    /// (200, 300, 450, 600, 800, 1000, 1300, 1700, 2200 m) within --from..--to (two or more;
    /// --step is the analytic curve's: each spacing costs RUNS simulated drives).
    #[arg(long, value_name = "RUNS", value_parser = clap::value_parser!(u64).range(2..=100_000))]
    pub monte_carlo: Option<u64>,
}

impl PlanSpacingArgs {
    pub fn inputs(&self) -> SpacingInputs {
        SpacingInputs {
            lateral_m: self.lateral_m,
            long_min_m: self.long_min_m,
            long_max_m: self.long_max_m,
            dr_error_m: self.dr_error_m,
            dr_distance_m: self.dr_distance_m,
            growth_exponent: self.growth_exponent,
            drive_on_m: self.drive_on_m,
        }
    }

    pub fn run(self) -> anyhow::Result<()> {
        if let Some(path) = &self.plot {
            super::plot::check_format(path)
                .with_context(|| format!("cannot draw {}", path.display()))?;
            crate::outfile::check(path, &[], crate::outfile::Kind::Plot, self.force)?;
        }
        let plan = plan(&self.inputs(), self.from, self.to, self.step)?;
        let all = super::spacing_mc::McConfig::default().spacings_m;
        let mc_spacings: Vec<f64> = all
            .iter()
            .copied()
            .filter(|l| (self.from..=self.to).contains(l))
            .collect();
        if self.monte_carlo.is_some() && mc_spacings.len() < 2 {
            let shown: Vec<String> = all
                .iter()
                .map(|&l| crate::config::shown_number(l))
                .collect();
            anyhow::bail!(
                "--monte-carlo: fewer than two of its spacings ({} m) lie within --from {} .. --to {}",
                shown.join(", "),
                crate::config::shown_number(self.from),
                crate::config::shown_number(self.to)
            );
        }
        let mc = self.monte_carlo.map(|runs| {
            let cfg = super::spacing_mc::McConfig {
                runs: runs as usize,
                spacings_m: mc_spacings,
                ..Default::default()
            };
            tracing::info!(
                runs = cfg.runs,
                spacings = cfg.spacings_m.len(),
                "Monte Carlo running"
            );
            super::spacing_mc::monte_carlo(&cfg)
        });
        if self.json {
            let mut v = serde_json::to_value(&plan)?;
            if let Some(mc) = &mc {
                v["monte_carlo"] = serde_json::to_value(mc)?;
            }
            crate::outfile::print(&format!("{}\n", serde_json::to_string_pretty(&v)?))?;
        } else {
            let mut text = plan.table();
            if let Some(mc) = &mc {
                text = format!("{text}\n{}", mc.table());
            }
            crate::outfile::print(&text)?;
        }
        if let Some(path) = &self.plot {
            let out =
                crate::outfile::OutFile::create(path, &[], crate::outfile::Kind::Plot, self.force)?;
            super::plot::spacing_plot_with_mc(out.write_path(), &plan, mc.as_ref())
                .with_context(|| format!("cannot draw {}", path.display()))?;
            out.commit()?;
            tracing::info!(path = %path.display(), "spacing plot written");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_form_and_numeric_optimum_agree() {
        let i = SpacingInputs::default();
        let p = plan(&i, 100.0, 3000.0, 50.0).unwrap();
        let closed = i.dr_distance_m * (i.lateral_m / i.dr_error_m).sqrt();
        assert!(
            (p.optimal_spacing_m - closed).abs() < 2.0,
            "{} vs {closed}",
            p.optimal_spacing_m
        );
        assert!(p.interior);
    }

    #[test]
    fn linear_growth_has_no_interior_optimum() {
        let i = SpacingInputs {
            growth_exponent: 1.0,
            ..Default::default()
        };
        let p = plan(&i, 100.0, 3000.0, 50.0).unwrap();
        assert!(!p.interior);
        assert!(p.optimal_spacing_m > 2990.0);
    }

    #[test]
    fn bad_ranges_are_errors() {
        let i = SpacingInputs::default();
        assert!(plan(&i, 0.0, 100.0, 10.0).is_err());
        assert!(plan(&i, 200.0, 100.0, 10.0).is_err());
        assert!(plan(&i, 100.0, 200.0, 0.0).is_err());
        assert!(plan(&i, f64::NAN, 200.0, 10.0).is_err());
        assert!(plan(&i, 100.0, 200.0, 1e-9).is_err(), "a billion points");
        let nan = SpacingInputs {
            dr_error_m: f64::NAN,
            ..SpacingInputs::default()
        };
        assert!(plan(&nan, 100.0, 200.0, 10.0).is_err());
    }
}
