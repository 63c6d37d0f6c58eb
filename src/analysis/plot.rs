//! Plots with `plotters`: the drive (tracks and error over distance) and the spacing curve.
//! The backend follows the file extension: `.svg` (vector, for docs) or `.png` (bitmap).

use super::evaluate::Evaluation;
use super::spacing::SpacingPlan;
use super::spacing_mc::{McPoint, McResult};
use super::truth::{BeaconSite, TruthRow};
use crate::geo::LocalFrame;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("unknown plot format {0:?}: name the file .svg or .png")]
    Format(String),
    #[error("drawing failed: {0}")]
    Draw(String),
    #[error("nothing to plot: {0}")]
    Empty(&'static str),
}

/// The drawing error as its messages say it, outermost first (`cannot write the image:
/// No space left on device`), not as its nested types.
fn draw_err<E: std::error::Error>(e: E) -> PlotError {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let more = c.to_string();
        if !text.contains(&more) {
            text.push_str(": ");
            text.push_str(&more);
        }
        cause = c.source();
    }
    // the bitmap backend shows the image encoder's error by its Debug form
    // (`ImageError(IoError(Custom { kind: Other, error: "No space left on device" }))`):
    // its message is the quoted part
    if let Some((_, inner)) = text.split_once("error: \"")
        && let Some((message, _)) = inner.split_once('"')
    {
        text = message.to_string();
    }
    PlotError::Draw(text.replace("backend error: Drawing backend error: ", ""))
}

/// Whether `path` names a format the plots can be drawn in (`.svg`, `.png`).
pub fn check_format(path: &Path) -> Result<(), PlotError> {
    format_of(path).map(|_| ())
}

/// Which backend a path asks for.
fn format_of(path: &Path) -> Result<&'static str, PlotError> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .as_deref()
    {
        Some("svg") => Ok("svg"),
        Some("png") => Ok("png"),
        other => Err(PlotError::Format(other.unwrap_or("").to_string())),
    }
}

/// Runs `draw` on an SVG or PNG drawing area of `size` pixels, per the extension of `path`.
macro_rules! with_backend {
    ($path:expr, $size:expr, $draw:expr) => {{
        match format_of($path)? {
            "svg" => {
                let root = SVGBackend::new($path, $size).into_drawing_area();
                $draw(&root)?;
                root.present().map_err(draw_err)
            }
            _ => {
                let root = BitMapBackend::new($path, $size).into_drawing_area();
                $draw(&root)?;
                root.present().map_err(draw_err)
            }
        }
    }};
}

/// Draws a polygon approximating a circle of radius `r` metres (data units, so it is round
/// only on an equal-aspect chart, which the track panel is).
fn circle_path(cx: f64, cy: f64, r: f64) -> Vec<(f64, f64)> {
    (0..=48)
        .map(|k| {
            let a = k as f64 / 48.0 * std::f64::consts::TAU;
            (cx + r * a.cos(), cy + r * a.sin())
        })
        .collect()
}

/// Expands the ranges so that one metre is as long east as north in `w x h` pixels.
fn equal_aspect(
    (mut x0, mut x1): (f64, f64),
    (mut y0, mut y1): (f64, f64),
    w: f64,
    h: f64,
) -> ((f64, f64), (f64, f64)) {
    let pad = 0.05 * (x1 - x0).max(y1 - y0).max(10.0);
    x0 -= pad;
    x1 += pad;
    y0 -= pad;
    y1 += pad;
    let (sx, sy) = ((x1 - x0) / w, (y1 - y0) / h);
    if sx > sy {
        let extra = (sx * h - (y1 - y0)) / 2.0;
        (y0, y1) = (y0 - extra, y1 + extra);
    } else {
        let extra = (sy * w - (x1 - x0)) / 2.0;
        (x0, x1) = (x0 - extra, x1 + extra);
    }
    ((x0, x1), (y0, y1))
}

/// Number of ErrorRadius circles drawn along the track (every N-th output).
const RADIUS_CIRCLES: usize = 40;

/// The drive: true and estimated tracks with beacons, fixes and ErrorRadius circles (top),
/// error and ErrorRadius over the distance driven (bottom).
pub fn drive_plot(
    path: &Path,
    eval: &Evaluation,
    truth: &[TruthRow],
    beacons: &[BeaconSite],
) -> Result<(), PlotError> {
    if eval.samples.is_empty() {
        return Err(PlotError::Empty("no scored outputs"));
    }
    let frame = LocalFrame::new(eval.origin_latitude_deg, eval.origin_longitude_deg);
    let truth_xy: Vec<(f64, f64)> = truth
        .iter()
        .map(|r| frame.to_local(r.latitude_deg, r.longitude_deg))
        .collect();
    let beacon_xy: Vec<(f64, f64, bool)> = beacons
        .iter()
        .map(|b| {
            let (e, n) = frame.to_local(b.latitude_deg, b.longitude_deg);
            (e, n, b.spoofed)
        })
        .collect();
    with_backend!(path, (1200, 1500), |root: &DrawingArea<_, Shift>| {
        draw_drive(root, eval, &truth_xy, &beacon_xy)
    })
}

fn draw_drive<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    eval: &Evaluation,
    truth_xy: &[(f64, f64)],
    beacon_xy: &[(f64, f64, bool)],
) -> Result<(), PlotError> {
    root.fill(&WHITE).map_err(draw_err)?;
    let (top, bottom) = root.split_vertically(1000);
    let top = top
        .titled(
            &format!(
                "Drive: rms {:.2} m, max {:.2} m, final {:.2} m, coverage {:.1} %",
                eval.rms_m,
                eval.max_m,
                eval.final_error_m,
                100.0 * eval.coverage
            ),
            ("sans-serif", 24),
        )
        .map_err(draw_err)?;

    // Track panel, equal aspect. Beacons that are far away (a spoofed one) would squeeze the
    // drive into a dot, so the extent covers the tracks and only the beacons near them.
    let est: Vec<(f64, f64)> = eval.samples.iter().map(|s| (s.east_m, s.north_m)).collect();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in est.iter().chain(truth_xy) {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let span = (x1 - x0).max(y1 - y0).max(10.0);
    let near: Vec<(f64, f64, bool)> = beacon_xy
        .iter()
        .copied()
        .filter(|&(x, y, _)| x > x0 - span && x < x1 + span && y > y0 - span && y < y1 + span)
        .collect();
    for &(x, y, _) in &near {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let (margin, xlab, ylab) = (15u32, 45u32, 70u32);
    let (w, h) = top.dim_in_pixel();
    let ((x0, x1), (y0, y1)) = equal_aspect(
        (x0, x1),
        (y0, y1),
        (w - 2 * margin - ylab) as f64,
        (h - 2 * margin - xlab) as f64,
    );
    let mut chart = ChartBuilder::on(&top)
        .margin(margin)
        .x_label_area_size(xlab)
        .y_label_area_size(ylab)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("east [m]")
        .y_desc("north [m]")
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(draw_err)?;

    let every = (eval.samples.len() / RADIUS_CIRCLES).max(1);
    let circle_style = RGBColor(230, 120, 0).mix(0.5);
    chart
        .draw_series(
            eval.samples
                .iter()
                .step_by(every)
                .filter_map(|s| s.claimed_radius_m.map(|r| (s, r)))
                .filter(|(_, r)| *r > 0.0 && r.is_finite())
                .map(|(s, r)| PathElement::new(circle_path(s.east_m, s.north_m, r), circle_style)),
        )
        .map_err(draw_err)?
        .label(format!("ErrorRadius (1 output in {every})"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], circle_style));
    chart
        .draw_series(LineSeries::new(
            truth_xy.iter().copied(),
            BLACK.stroke_width(2),
        ))
        .map_err(draw_err)?
        .label("truth")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(est.iter().copied(), BLUE.stroke_width(2)))
        .map_err(draw_err)?
        .label("estimate")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    let fixes: Vec<(f64, f64)> = eval
        .fix_times_us
        .iter()
        .filter_map(|t| eval.samples.iter().find(|s| s.t_us == *t))
        .map(|s| (s.east_m, s.north_m))
        .collect();
    chart
        .draw_series(
            fixes
                .iter()
                .map(|&p| Cross::new(p, 8, GREEN.stroke_width(3))),
        )
        .map_err(draw_err)?
        .label("fix")
        .legend(|(x, y)| Cross::new((x + 10, y), 6, GREEN.stroke_width(3)));
    chart
        .draw_series(near.iter().map(|&(x, y, spoofed)| {
            TriangleMarker::new((x, y), 9, if spoofed { MAGENTA } else { RED }.filled())
        }))
        .map_err(draw_err)?
        .label("beacon")
        .legend(|(x, y)| TriangleMarker::new((x + 10, y), 7, RED.filled()));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(draw_err)?;

    // Error panel: error and ErrorRadius over distance, fixes as vertical lines.
    let d0 = eval.samples[0].distance_m;
    let pts: Vec<(f64, f64, Option<f64>)> = eval
        .samples
        .iter()
        .map(|s| (s.distance_m - d0, s.error_m, s.claimed_radius_m))
        .collect();
    let dmax = pts.iter().map(|p| p.0).fold(1.0, f64::max);
    // The panel is scaled to the true error (an unaligned heading's radius can be hundreds of
    // metres and would flatten the error to a line); the band is clipped at the top.
    let max_err = pts.iter().map(|p| p.1).fold(0.0, f64::max);
    let max_radius = pts.iter().filter_map(|p| p.2).fold(0.0, f64::max);
    let ymax = max_radius.min(2.5 * max_err).max(1.2 * max_err).max(1.0) * 1.05;
    let mut chart = ChartBuilder::on(&bottom)
        .margin(margin)
        .x_label_area_size(xlab)
        .y_label_area_size(ylab)
        .build_cartesian_2d(0.0..dmax, 0.0..ymax)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("distance driven [m]")
        .y_desc("error [m]")
        .x_label_formatter(&|v| format!("{v:.0}"))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(draw_err)?;
    let band_color = RGBColor(230, 120, 0);
    let mut band: Vec<(f64, f64)> = pts
        .iter()
        .filter_map(|p| p.2.map(|r| (p.0, r.min(ymax))))
        .collect();
    if let (Some(first), Some(last)) = (band.first().copied(), band.last().copied()) {
        band.push((last.0, 0.0));
        band.push((first.0, 0.0));
        chart
            .draw_series(std::iter::once(Polygon::new(
                band,
                band_color.mix(0.2).filled(),
            )))
            .map_err(draw_err)?
            .label("ErrorRadius (95 % claim, clipped at the top)")
            .legend(move |(x, y)| {
                Rectangle::new([(x, y - 5), (x + 20, y + 5)], band_color.mix(0.3).filled())
            });
    }
    for f in &eval.fix_times_us {
        if let Some(s) = eval.samples.iter().find(|s| s.t_us == *f) {
            let x = s.distance_m - d0;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(x, 0.0), (x, ymax)],
                    GREEN.mix(0.6),
                )))
                .map_err(draw_err)?;
        }
    }
    chart
        .draw_series(LineSeries::new(
            pts.iter().map(|p| (p.0, p.1)),
            BLUE.stroke_width(2),
        ))
        .map_err(draw_err)?
        .label("true error")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(draw_err)?;
    Ok(())
}

/// The spacing curve (Fig. 22): direction error against spacing, the optimum marked, the
/// variants' optima as thin markers.
pub fn spacing_plot(path: &Path, plan: &SpacingPlan) -> Result<(), PlotError> {
    spacing_plot_with_mc(path, plan, None)
}

/// The spacing curve with the Monte Carlo's median and 95th percentile per spacing.
pub fn spacing_plot_with_mc(
    path: &Path,
    plan: &SpacingPlan,
    mc: Option<&McResult>,
) -> Result<(), PlotError> {
    if plan.curve.len() < 2 {
        return Err(PlotError::Empty("fewer than two spacings"));
    }
    with_backend!(path, (1000, 650), |root: &DrawingArea<_, Shift>| {
        draw_spacing(root, plan, mc)
    })
}

fn draw_spacing<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    plan: &SpacingPlan,
    mc: Option<&McResult>,
) -> Result<(), PlotError> {
    root.fill(&WHITE).map_err(draw_err)?;
    let root = root
        .titled(
            &format!(
                "Beacon spacing: optimum {:.0} m ({:.3} deg, {:.3} % of distance)",
                plan.optimal_spacing_m,
                plan.optimal.direction_error_deg,
                plan.optimal.percent_of_distance
            ),
            ("sans-serif", 22),
        )
        .map_err(draw_err)?;
    let x0 = plan.curve[0].spacing_m;
    let x1 = plan.curve[plan.curve.len() - 1].spacing_m;
    // Clip the steep short-spacing end so the bottom of the curve is readable.
    let ymax = (plan.optimal.direction_error_deg * 4.0).min(
        plan.curve
            .iter()
            .map(|p| p.direction_error_deg)
            .fold(0.0, f64::max),
    );
    let mut chart = ChartBuilder::on(&root)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, 0.0..ymax * 1.05)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("beacon spacing L [m]")
        .y_desc("direction error of v_e [deg]")
        .x_label_formatter(&|v| format!("{v:.0}"))
        .draw()
        .map_err(draw_err)?;
    let clip = |v: f64| v.min(ymax * 1.05);
    let fix_color = RGBColor(200, 0, 0);
    let dr_color = RGBColor(0, 130, 0);
    chart
        .draw_series(LineSeries::new(
            plan.curve
                .iter()
                .map(|p| (p.spacing_m, clip(p.direction_error_deg))),
            BLUE.stroke_width(3),
        ))
        .map_err(draw_err)?
        .label("heading component of v_e per metre (worst case)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(3)));
    chart
        .draw_series(LineSeries::new(
            plan.curve
                .iter()
                .map(|p| (p.spacing_m, clip(p.heading_fix_part_deg))),
            fix_color.stroke_width(1),
        ))
        .map_err(draw_err)?
        .label("beacon fix part (v_a)")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], fix_color));
    chart
        .draw_series(LineSeries::new(
            plan.curve.iter().map(|p| {
                let dr = p.heading_dr_part_deg.to_radians() + p.v_c_m / p.drive_on_m;
                (p.spacing_m, clip(dr.to_degrees()))
            }),
            dr_color.stroke_width(1),
        ))
        .map_err(draw_err)?
        .label("dead-reckoning part (v_b + v_c)")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], dr_color));
    let (lo, hi) = plan.within_1_percent_m;
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(lo, 0.0), (hi, ymax * 1.05)],
            BLUE.mix(0.08).filled(),
        )))
        .map_err(draw_err)?
        .label("within 1 % of the optimum")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], BLUE.mix(0.15).filled()));
    let opt = (plan.optimal_spacing_m, plan.optimal.direction_error_deg);
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(opt.0, 0.0), (opt.0, ymax * 1.05)],
            BLACK.stroke_width(1),
        )))
        .map_err(draw_err)?;
    chart
        .draw_series(std::iter::once(Circle::new(opt, 7, RED.filled())))
        .map_err(draw_err)?
        .label(format!("optimum {:.0} m (paper: 900 m)", opt.0))
        .legend(|(x, y)| Circle::new((x + 10, y), 5, RED.filled()));
    chart
        .draw_series(std::iter::once(Text::new(
            format!("{:.0} m", opt.0),
            (opt.0 + (x1 - x0) * 0.01, opt.1 * 0.6),
            ("sans-serif", 18),
        )))
        .map_err(draw_err)?;
    if let Some(mc) = mc {
        let q = (mc.config.quantile * 100.0).round();
        let inside = |p: &&McPoint| p.spacing_m >= x0 && p.spacing_m <= x1;
        let p95 = RGBColor(120, 0, 160);
        chart
            .draw_series(
                mc.points
                    .iter()
                    .filter(inside)
                    .filter(|p| p.quantile_deg.is_finite())
                    .map(|p| {
                        TriangleMarker::new((p.spacing_m, clip(p.quantile_deg)), 7, p95.filled())
                    }),
            )
            .map_err(draw_err)?
            .label(format!(
                "simulator + engine, p{q} of {} runs (optimum {:.0} m)",
                mc.config.runs, mc.mc_optimal_spacing_m
            ))
            .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 6, p95.filled()));
        let measured = mc.measured_inputs();
        let (m0, m1) = mc.points.iter().fold((f64::MAX, f64::MIN), |(a, b), p| {
            (a.min(p.spacing_m), b.max(p.spacing_m))
        });
        chart
            .draw_series(LineSeries::new(
                (0..=200).map(|k| {
                    let l = m0 + (m1 - m0) * k as f64 / 200.0;
                    (l, clip(measured.point(l).direction_error_deg))
                }),
                p95.mix(0.6).stroke_width(1),
            ))
            .map_err(draw_err)?
            .label(format!(
                "the model with the simulated car's p{q} inputs (optimum {:.0} m)",
                mc.analytic_optimal_spacing_m
            ))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], p95.mix(0.6)));
        chart
            .draw_series(
                mc.points
                    .iter()
                    .filter(inside)
                    .filter(|p| p.median_deg.is_finite())
                    .map(|p| {
                        Circle::new((p.spacing_m, clip(p.median_deg)), 4, p95.stroke_width(2))
                    }),
            )
            .map_err(draw_err)?
            .label("simulator + engine, median")
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, p95.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(draw_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    struct Said(&'static str);
    impl std::fmt::Display for Said {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(self.0)
        }
    }
    impl std::error::Error for Said {}

    #[test]
    fn a_drawing_error_is_told_by_its_message_not_its_types() {
        // what plotters says when the disk is full, through each backend
        let full = "drawing failed: No space left on device (os error 28)";
        let png = "backend error: Drawing backend error: ImageError(IoError(Custom { kind: Other, error: \"No space left on device (os error 28)\" }))";
        let svg = "backend error: Drawing backend error: No space left on device (os error 28)";
        assert_eq!(draw_err(Said(png)).to_string(), full);
        assert_eq!(draw_err(Said(svg)).to_string(), full);
    }
}
