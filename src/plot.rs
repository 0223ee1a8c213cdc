//! SVG figures of a simulation, like the paper's Figs. 5 and 6: desired vs actual tip path
//! (two projections; step targets as numbered markers), the tip error against time with the
//! snaps, limit violations and safe holds marked, and the joint trajectories with their limits.

use std::path::Path;

use anyhow::{Result, anyhow};
use ctr_mpc::{Scenario, SimResult};
use plotters::prelude::*;

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-6);
    (lo - pad, hi + pad)
}

/// Writes the figure to `path`.
pub fn write_svg(sc: &Scenario, r: &SimResult, path: &Path) -> Result<()> {
    let err = |e: &dyn std::fmt::Display| anyhow!("writing {}: {e}", path.display());
    let root = SVGBackend::new(path, (1200, 1150)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let title = format!("{} - {}", sc.config.name, r.summary.controller);
    let root = root
        .titled(&title, ("sans-serif", 22))
        .map_err(|e| err(&e))?;
    let (top, rest) = root.split_vertically(400);
    let (middle, bottom) = rest.split_vertically(260);
    let steps = sc.trajectory.step_targets();
    let paths = top.split_evenly((1, 2));
    let mm = 1e3;
    for (panel, (a, b, la, lb)) in paths
        .iter()
        .zip([(0, 1, "x (mm)", "y (mm)"), (0, 2, "x (mm)", "z (mm)")])
    {
        let (xr, yr) = (
            range(
                r.samples
                    .iter()
                    .flat_map(|s| [s.desired[a] * mm, s.actual[a] * mm]),
            ),
            range(
                r.samples
                    .iter()
                    .flat_map(|s| [s.desired[b] * mm, s.actual[b] * mm]),
            ),
        );
        let mut chart = ChartBuilder::on(panel)
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(la)
            .y_desc(lb)
            .draw()
            .map_err(|e| err(&e))?;
        if steps.is_empty() {
            chart
                .draw_series(LineSeries::new(
                    r.samples
                        .iter()
                        .map(|s| (s.desired[a] * mm, s.desired[b] * mm)),
                    BLACK.stroke_width(2),
                ))
                .map_err(|e| err(&e))?
                .label("desired")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLACK));
        } else {
            // step targets are points, not a path: numbered markers
            let targets: Vec<(f64, f64)> = steps
                .iter()
                .map(|(_, p)| {
                    let w = sc.origin + p;
                    (w[a] * mm, w[b] * mm)
                })
                .collect();
            chart
                .draw_series(
                    targets
                        .iter()
                        .map(|&(x, y)| Circle::new((x, y), 7, BLACK.stroke_width(2))),
                )
                .map_err(|e| err(&e))?
                .label("step targets")
                .legend(|(x, y)| Circle::new((x + 9, y), 5, BLACK.stroke_width(2)));
            chart
                .draw_series(targets.iter().enumerate().map(|(i, &(x, y))| {
                    Text::new(format!("{}", i + 1), (x, y), ("sans-serif", 14))
                }))
                .map_err(|e| err(&e))?;
        }
        chart
            .draw_series(LineSeries::new(
                r.samples
                    .iter()
                    .map(|s| (s.actual[a] * mm, s.actual[b] * mm)),
                RED.stroke_width(1),
            ))
            .map_err(|e| err(&e))?
            .label("actual")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], RED));
        chart
            .draw_series(r.samples.iter().filter(|s| s.snapped).map(|s| {
                Cross::new(
                    (s.actual[a] * mm, s.actual[b] * mm),
                    6,
                    BLUE.stroke_width(2),
                )
            }))
            .map_err(|e| err(&e))?;
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
    }
    let t_end = r.samples.last().map(|s| s.t_s).unwrap_or(1.0);
    error_panel(&middle, r, &steps, t_end).map_err(|e| err(&e))?;
    let nj = r.samples.first().map(|s| s.q.len()).unwrap_or(0);
    let n = nj / 2;
    let cells = bottom.split_evenly((2, n.max(1)));
    for j in 0..nj {
        let scale = if j < n { mm } else { 1.0 };
        let unit = if j < n {
            format!("beta{} (mm)", j + 1)
        } else {
            format!("theta{} (rad)", j - n + 1)
        };
        let (lo, hi) = r.joint_bounds[j];
        let yr = range(
            r.samples
                .iter()
                .map(|s| s.q[j] * scale)
                .chain(lo.map(|v| v * scale))
                .chain(hi.map(|v| v * scale)),
        );
        let mut chart = ChartBuilder::on(&cells[j])
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..t_end, yr.0..yr.1)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .y_desc(unit.as_str())
            .draw()
            .map_err(|e| err(&e))?;
        chart
            .draw_series(LineSeries::new(
                r.samples.iter().map(|s| (s.t_s, s.q[j] * scale)),
                BLUE,
            ))
            .map_err(|e| err(&e))?
            .label("joint")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 14, y)], BLUE));
        for (i, bound) in [lo, hi].into_iter().flatten().enumerate() {
            let series = chart
                .draw_series(LineSeries::new(
                    [(0.0, bound * scale), (t_end, bound * scale)],
                    RED.stroke_width(1),
                ))
                .map_err(|e| err(&e))?;
            if i == 0 {
                series
                    .label("limit")
                    .legend(|(x, y)| PathElement::new([(x, y), (x + 14, y)], RED));
            }
        }
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 11))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// The tip error against time (mm, log scale) with the snaps, limit violations and safe holds
/// marked, and the step changes as vertical lines.
fn error_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    r: &SimResult,
    steps: &[(f64, nalgebra::Vector3<f64>)],
    t_end: f64,
) -> std::result::Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let mm = 1e3;
    let floor = 1e-4;
    let e = |s: &ctr_mpc::Sample| (s.error_m * mm).max(floor);
    let (_, hi) = range(r.samples.iter().map(e));
    let lo = r
        .samples
        .iter()
        .map(e)
        .fold(f64::INFINITY, f64::min)
        .max(floor)
        * 0.5;
    let hi = hi.max(lo * 10.0) * 2.0;
    let mut chart = ChartBuilder::on(area)
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..t_end, (lo..hi).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("tip error (mm)")
        .draw()?;
    for (t0, _) in steps.iter().skip(1) {
        chart.draw_series(LineSeries::new(
            [(*t0, lo), (*t0, hi)],
            BLACK.mix(0.3).stroke_width(1),
        ))?;
    }
    chart
        .draw_series(LineSeries::new(
            r.samples.iter().map(|s| (s.t_s, e(s))),
            RED.stroke_width(1),
        ))?
        .label("|actual - desired|")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], RED));
    let orange = RGBColor(230, 120, 0);
    chart
        .draw_series(
            r.samples
                .iter()
                .filter(|s| s.snapped)
                .map(|s| Cross::new((s.t_s, e(s)), 6, BLUE.stroke_width(2))),
        )?
        .label("snap")
        .legend(|(x, y)| Cross::new((x + 9, y), 5, BLUE.stroke_width(2)));
    chart
        .draw_series(
            r.samples
                .iter()
                .filter(|s| s.violation)
                .map(|s| TriangleMarker::new((s.t_s, e(s)), 5, orange.filled())),
        )?
        .label("limit violation")
        .legend(move |(x, y)| TriangleMarker::new((x + 9, y), 5, orange.filled()));
    chart
        .draw_series(
            r.samples
                .iter()
                .filter(|s| s.status.is_hold())
                .map(|s| Circle::new((s.t_s, e(s)), 4, MAGENTA.filled())),
        )?
        .label("safe hold")
        .legend(|(x, y)| Circle::new((x + 9, y), 4, MAGENTA.filled()));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}
