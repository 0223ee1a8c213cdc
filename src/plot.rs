//! SVG figures of a simulation, like the paper's Figs. 5 and 6: desired vs actual tip path
//! (two projections) and the joint trajectories with their limits.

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
    let root = SVGBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let title = format!("{} - {}", sc.config.name, r.summary.controller);
    let root = root
        .titled(&title, ("sans-serif", 22))
        .map_err(|e| err(&e))?;
    let (top, bottom) = root.split_vertically(420);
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
    let nj = r.samples.first().map(|s| s.q.len()).unwrap_or(0);
    let n = nj / 2;
    let t_end = r.samples.last().map(|s| s.t_s).unwrap_or(1.0);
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
            .map_err(|e| err(&e))?;
        for bound in [lo, hi].into_iter().flatten() {
            chart
                .draw_series(LineSeries::new(
                    [(0.0, bound * scale), (t_end, bound * scale)],
                    RED.stroke_width(1),
                ))
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
