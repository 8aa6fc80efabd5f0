//! Robust convergence over a set of plants: spectral radius and largest singular
//! value of the trial-to-trial map `Q - L J_member Psi` per member.

use super::common::*;
use crate::error::Result;
use plotters::prelude::*;
use std::path::Path;

const RB: &str = "robust";

/// Smallest `sigma_max` drawn on the log axis.
pub const SIGMA_FLOOR: f64 = 1e-6;

fn lg(s: f64) -> f64 {
    s.max(SIGMA_FLOOR).log10()
}

/// One curve of the robust figure: a label and points `(x, spectral radius, sigma_max)`.
pub type RobustSeries = (String, Vec<(f64, f64, f64)>);

/// Write the robust figure to `path` (see [`robust_png`]).
pub fn robust(path: &Path, size: (u32, u32), series: &[RobustSeries], x_desc: &str) -> Result<()> {
    write_figure(path, robust_png(size, series, x_desc))
}

/// The robust figure as PNG bytes: the spectral radius over the set (top, linear,
/// with the convergence limit 1 dashed) and `sigma_max` (bottom, log scale, with
/// the monotonic limit 1 dashed), one colour per series, against `x` (`x_desc`,
/// e.g. the plant gain or the member index). Values must be finite and >= 0;
/// `sigma_max` below `SIGMA_FLOOR` (the learning model itself gives exactly 0) is drawn at the floor.
pub fn robust_png(size: (u32, u32), series: &[RobustSeries], x_desc: &str) -> Result<Vec<u8>> {
    if series.iter().all(|s| s.1.is_empty()) {
        return Err(input_error(RB, "no members to plot"));
    }
    for (name, pts) in series {
        for (x, rho, sig) in pts {
            if !(x.is_finite() && rho.is_finite() && sig.is_finite() && *sig >= 0.0 && *rho >= 0.0) {
                return Err(input_error(RB, format!("series '{name}' has a non-finite or negative point ({x}, {rho}, {sig})")));
            }
        }
    }
    let fonts = Fonts::for_size(size);
    let all = || series.iter().flat_map(|s| s.1.iter());
    let xs: Vec<f64> = all().map(|p| p.0).collect();
    let (xlo, xhi) = min_max(xs.iter()).unwrap_or((0.0, 1.0));
    let xr = if xhi > xlo { padded(xlo, xhi, 0.04) } else { (xlo - 0.5)..(xhi + 0.5) };
    let rhos: Vec<f64> = all().map(|p| p.1).chain([0.0, 1.0]).collect();
    let (_, rhi) = min_max(rhos.iter()).unwrap_or((0.0, 1.0));
    let yr = 0.0..(rhi * 1.08);
    let sl: Vec<f64> = all().map(|p| lg(p.2)).chain([0.0]).collect();
    let (slo, shi) = min_max(sl.iter()).unwrap_or((-1.0, 1.0));
    let sr = if shi - slo < 1.0 { (slo - 0.5)..(shi + 0.5) } else { padded(slo, shi, 0.06) };
    render_png(RB, size, |root| {
        let area = titled(root, fonts, "Robust convergence: trial-to-trial map Q - L J_member Psi")?;
        let (top, bottom) = area.split_vertically(area.dim_in_pixel().1 / 2);
        let mut c = ChartBuilder::on(&top)
            .margin(fonts.px(12.0))
            .x_label_area_size(fonts.px(40.0))
            .y_label_area_size(fonts.px(80.0))
            .build_cartesian_2d(xr.clone(), yr)?;
        c.configure_mesh().x_desc(x_desc).y_desc("spectral radius").label_style(fonts.tick()).axis_desc_style(fonts.label()).draw()?;
        let limit = BLACK.stroke_width(2);
        c.draw_series(DashedLineSeries::new([(xr.start, 1.0), (xr.end, 1.0)], fonts.px(8.0), fonts.px(6.0), limit))?
            .label("1 (converges below)")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], limit));
        let marker = fonts.px(4.0);
        for (i, (name, pts)) in series.iter().enumerate() {
            let col = colour(i);
            let st = col.stroke_width(2);
            c.draw_series(LineSeries::new(pts.iter().map(|p| (p.0, p.1)), st))?
                .label(name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], st));
            c.draw_series(pts.iter().map(|p| Circle::new((p.0, p.1), marker, col.filled())))?;
        }
        draw_legend(&mut c, fonts, SeriesLabelPosition::UpperLeft, 0.85)?;
        let mut c = ChartBuilder::on(&bottom)
            .margin(fonts.px(12.0))
            .x_label_area_size(fonts.px(50.0))
            .y_label_area_size(fonts.px(80.0))
            .build_cartesian_2d(xr.clone(), sr)?;
        c.configure_mesh()
            .x_desc(x_desc)
            .y_desc("sigma_max (log scale)")
            .y_label_formatter(&fmt_pow10)
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .draw()?;
        c.draw_series(DashedLineSeries::new([(xr.start, 0.0), (xr.end, 0.0)], fonts.px(8.0), fonts.px(6.0), limit))?;
        for (i, (_, pts)) in series.iter().enumerate() {
            let col = colour(i);
            c.draw_series(LineSeries::new(pts.iter().map(|p| (p.0, lg(p.2))), col.stroke_width(2)))?;
            c.draw_series(pts.iter().map(|p| Circle::new((p.0, lg(p.2)), marker, col.filled())))?;
        }
        Ok(())
    })
}
