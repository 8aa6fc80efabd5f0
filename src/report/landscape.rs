//! Heat map of the log evidence over two hyperparameters.

use super::common::*;
use crate::error::Result;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};
use std::path::Path;

const EL: &str = "evidence_landscape";

/// Input of [`evidence_landscape`]: log evidence on a grid of two hyperparameters.
#[derive(Debug, Clone, Copy)]
pub struct Landscape<'a> {
    /// Name (with unit) of the x hyperparameter, e.g. `"gamma [m^2]"`.
    pub x_name: &'a str,
    /// Name (with unit) of the y hyperparameter.
    pub y_name: &'a str,
    /// Grid values of x, strictly increasing.
    pub xs: &'a [f64],
    /// Grid values of y, strictly increasing.
    pub ys: &'a [f64],
    /// Log evidence `values[iy][ix]`; NaN marks a failed candidate.
    pub values: &'a [Vec<f64>],
    /// Show x on a log10 axis (all x values and markers must be > 0).
    pub log_x: bool,
    /// Show y on a log10 axis (all y values and markers must be > 0).
    pub log_y: bool,
    /// Candidates of the batch search, drawn as small circles.
    pub grid_points: &'a [(f64, f64)],
    /// The refined optimum, drawn as a red cross.
    pub optimum: Option<(f64, f64)>,
    /// A reference configuration (e.g. the paper's choice) and its label.
    pub reference_point: Option<(f64, f64, &'a str)>,
}

/// Viridis colour map at `s` in `[0, 1]` (0 dark purple, 1 yellow).
fn viridis(s: f64) -> RGBColor {
    const ANCHORS: [(f64, f64, f64); 9] = [
        (68.0, 1.0, 84.0),
        (72.0, 36.0, 117.0),
        (59.0, 82.0, 139.0),
        (44.0, 113.0, 142.0),
        (33.0, 145.0, 140.0),
        (39.0, 173.0, 129.0),
        (94.0, 201.0, 98.0),
        (170.0, 220.0, 50.0),
        (253.0, 231.0, 37.0),
    ];
    let s = if s.is_finite() { s.clamp(0.0, 1.0) } else { 0.0 };
    let x = s * (ANCHORS.len() - 1) as f64;
    let i = (x.floor() as usize).min(ANCHORS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (ANCHORS[i], ANCHORS[i + 1]);
    let mix = |p: f64, q: f64| (p + f * (q - p)).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Symmetric-log distance below the maximum: `log10(1 + (max - v))`.
fn symlog_below(delta: f64) -> f64 {
    (1.0 + delta).log10()
}

/// Cell edges around points `c` (strictly increasing), half-way between neighbours.
fn edges(c: &[f64]) -> Vec<f64> {
    let n = c.len();
    if n == 1 {
        return vec![c[0] - 0.5, c[0] + 0.5];
    }
    let mut e = Vec::with_capacity(n + 1);
    e.push(c[0] - 0.5 * (c[1] - c[0]));
    for k in 0..n - 1 {
        e.push(0.5 * (c[k] + c[k + 1]));
    }
    e.push(c[n - 1] + 0.5 * (c[n - 1] - c[n - 2]));
    e
}

fn validate(l: &Landscape) -> Result<()> {
    check_series(EL, l.x_name, l.xs)?;
    check_series(EL, l.y_name, l.ys)?;
    for (name, c, log) in [(l.x_name, l.xs, l.log_x), (l.y_name, l.ys, l.log_y)] {
        if let Some(k) = (1..c.len()).find(|&k| c[k] <= c[k - 1]) {
            return Err(input_error(EL, format!("grid '{name}' is not strictly increasing at index {k}")));
        }
        if log && c[0] <= 0.0 {
            return Err(input_error(EL, format!("grid '{name}' has a non-positive value {} on a log axis", c[0])));
        }
    }
    if l.values.len() != l.ys.len() {
        return Err(input_error(EL, format!("'values' has {} rows but '{}' has {} values", l.values.len(), l.y_name, l.ys.len())));
    }
    let mut any = false;
    for (iy, row) in l.values.iter().enumerate() {
        if row.len() != l.xs.len() {
            return Err(input_error(EL, format!("'values' row {iy} has {} values but '{}' has {}", row.len(), l.x_name, l.xs.len())));
        }
        if let Some((ix, v)) = row.iter().enumerate().find(|(_, v)| v.is_infinite()) {
            return Err(input_error(EL, format!("'values' [{iy}][{ix}] is {v} (use NaN for a failed candidate)")));
        }
        any |= row.iter().any(|v| v.is_finite());
    }
    if !any {
        return Err(input_error(EL, "every candidate of 'values' failed (all NaN)"));
    }
    let check_point = |what: &str, x: f64, y: f64| -> Result<()> {
        if !x.is_finite() || !y.is_finite() || (l.log_x && x <= 0.0) || (l.log_y && y <= 0.0) {
            return Err(input_error(EL, format!("{what} ({x}, {y}) is not finite or not positive on a log axis")));
        }
        Ok(())
    };
    for (k, (x, y)) in l.grid_points.iter().enumerate() {
        check_point(&format!("grid point {k}"), *x, *y)?;
    }
    if let Some((x, y)) = l.optimum {
        check_point("optimum", x, y)?;
    }
    if let Some((x, y, name)) = l.reference_point {
        check_point(&format!("reference point '{name}'"), x, y)?;
    }
    Ok(())
}

/// Write the evidence landscape to `path`.
///
/// Each grid cell is coloured by its log evidence relative to the best cell,
/// `delta = max - value >= 0`, on a symmetric-log scale `log10(1 + delta)`
/// (viridis, yellow = best); the colour bar is labelled in `value - max`
/// (0 at the best cell, negative below). Failed candidates (NaN) are grey.
/// Markers: batch-search candidates (small black circles), the refined
/// optimum (red cross), and the reference point (magenta triangle with its
/// label). Cell edges lie half-way between grid values in the displayed
/// (linear or log10) coordinate.
pub fn evidence_landscape(path: &Path, size: (u32, u32), landscape: &Landscape) -> Result<()> {
    write_figure(path, evidence_landscape_png(size, landscape))
}

/// [`evidence_landscape`] rendered into PNG bytes.
pub fn evidence_landscape_png(size: (u32, u32), l: &Landscape) -> Result<Vec<u8>> {
    validate(l)?;
    let fonts = Fonts::for_size(size);
    let tx = |x: f64| if l.log_x { x.log10() } else { x };
    let ty = |y: f64| if l.log_y { y.log10() } else { y };
    let cx: Vec<f64> = l.xs.iter().map(|&x| tx(x)).collect();
    let cy: Vec<f64> = l.ys.iter().map(|&y| ty(y)).collect();
    let ex = edges(&cx);
    let ey = edges(&cy);
    let (_, vmax) = min_max(l.values.iter().flatten()).unwrap_or((0.0, 0.0));
    let smax = l.values.iter().flatten().filter(|v| v.is_finite()).map(|v| symlog_below(vmax - v)).fold(0.0f64, f64::max);
    let smax = if smax > 0.0 { smax } else { 1.0 };
    // plotted range: the cells plus every marker
    let mut xs_all = vec![ex[0], ex[ex.len() - 1]];
    let mut ys_all = vec![ey[0], ey[ey.len() - 1]];
    let markers = l.grid_points.iter().copied().chain(l.optimum).chain(l.reference_point.map(|(x, y, _)| (x, y)));
    for (x, y) in markers {
        xs_all.push(tx(x));
        ys_all.push(ty(y));
    }
    let (x0, x1) = min_max(&xs_all).unwrap_or((0.0, 1.0));
    let (y0, y1) = min_max(&ys_all).unwrap_or((0.0, 1.0));
    let xr = if x0 < ex[0] || x1 > ex[ex.len() - 1] { padded(x0, x1, 0.03) } else { x0..x1 };
    let yr = if y0 < ey[0] || y1 > ey[ey.len() - 1] { padded(y0, y1, 0.03) } else { y0..y1 };
    let any_failed = l.values.iter().flatten().any(|v| v.is_nan());
    let title = format!("Log evidence relative to its maximum ({})", fmt_num(vmax));
    let x_desc = if l.log_x { format!("{} (log scale)", l.x_name) } else { l.x_name.to_string() };
    let y_desc = if l.log_y { format!("{} (log scale)", l.y_name) } else { l.y_name.to_string() };

    render_png(EL, size, |root| {
        let area = titled(root, fonts, &title)?;
        let (w, _) = area.dim_in_pixel();
        let (main, bar) = area.split_horizontally(w - fonts.px(150.0));
        let mut c = ChartBuilder::on(&main)
            .margin(fonts.px(15.0))
            .x_label_area_size(fonts.px(50.0))
            .y_label_area_size(fonts.px(90.0))
            .build_cartesian_2d(xr, yr)?;
        let lin = |v: &f64| fmt_num(*v);
        let fx: &dyn Fn(&f64) -> String = if l.log_x { &fmt_pow10 } else { &lin };
        let fy: &dyn Fn(&f64) -> String = if l.log_y { &fmt_pow10 } else { &lin };
        c.configure_mesh()
            .disable_mesh()
            .x_desc(x_desc.as_str())
            .y_desc(y_desc.as_str())
            .x_label_formatter(fx)
            .y_label_formatter(fy)
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .draw()?;
        let mut cells = Vec::with_capacity(cx.len() * cy.len());
        for (iy, row) in l.values.iter().enumerate() {
            for (ix, v) in row.iter().enumerate() {
                let col = if v.is_nan() { LIGHT_GREY } else { viridis(1.0 - symlog_below(vmax - v) / smax) };
                cells.push(Rectangle::new([(ex[ix], ey[iy]), (ex[ix + 1], ey[iy + 1])], col.filled()));
            }
        }
        c.draw_series(cells)?;
        if any_failed {
            c.draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())?
                .label("failed candidate")
                .legend(|(x, y)| Rectangle::new([(x, y - 6), (x + 16, y + 6)], LIGHT_GREY.filled()));
        }
        let r = fonts.px(3.0);
        if !l.grid_points.is_empty() {
            c.draw_series(l.grid_points.iter().map(|&(x, y)| Circle::new((tx(x), ty(y)), r, BLACK.stroke_width(1))))?
                .label("grid candidates")
                .legend(move |(x, y)| Circle::new((x + 8, y), r, BLACK.stroke_width(1)));
        }
        if let Some((x, y, name)) = l.reference_point {
            let s = fonts.px(9.0);
            let p = (tx(x), ty(y));
            c.draw_series([TriangleMarker::new(p, s + 3, BLACK.filled())])?;
            c.draw_series([TriangleMarker::new(p, s, MAGENTA.filled())])?
                .label(name)
                .legend(move |(x, y)| TriangleMarker::new((x + 8, y), s, MAGENTA.filled()));
        }
        if let Some((x, y)) = l.optimum {
            let s = fonts.px(10.0);
            let p = (tx(x), ty(y));
            c.draw_series([Cross::new(p, s, WHITE.stroke_width(fonts.px(6.0)))])?;
            c.draw_series([Cross::new(p, s, RED.stroke_width(fonts.px(3.0)))])?
                .label("refined optimum")
                .legend(move |(x, y)| Cross::new((x + 8, y), s, RED.stroke_width(3)));
        }
        draw_legend(&mut c, fonts, SeriesLabelPosition::UpperRight, 0.9)?;

        // colour bar: axis u = -log10(1 + delta) (0, the best, on top),
        // ticks labelled in value - max at 0, -1, -3, -10, ...
        let mut cb = ChartBuilder::on(&bar)
            .margin_top(fonts.px(15.0))
            .margin_bottom(fonts.px(65.0))
            .margin_right(fonts.px(10.0))
            .y_label_area_size(fonts.px(80.0))
            .build_cartesian_2d(0.0..1.0, -smax..0.0)?;
        let steps = 200;
        cb.draw_series((0..steps).map(|k| {
            let a = smax * k as f64 / steps as f64;
            let b = smax * (k + 1) as f64 / steps as f64;
            Rectangle::new([(0.0, -b), (1.0, -a)], viridis(1.0 - a / smax).filled())
        }))?;
        cb.plotting_area().draw(&Rectangle::new([(0.0, -smax), (1.0, 0.0)], BLACK.stroke_width(1)))?;
        let max_delta = 10f64.powf(smax) - 1.0;
        let tick_len = fonts.px(6.0) as i32;
        for d in symlog_ticks(max_delta) {
            let (px, py) = cb.backend_coord(&(0.0, -symlog_below(d)));
            root.draw(&PathElement::new(vec![(px - tick_len, py), (px, py)], BLACK.stroke_width(1)))?;
            root.draw(&Text::new(fmt_num(-d), (px - tick_len - 3, py), anchored(fonts.tick(), HPos::Right, VPos::Center)))?;
        }
        let (bw, bh) = bar.dim_in_pixel();
        let xc = bw as i32 / 2 + fonts.px(25.0) as i32;
        for (k, line) in ["log evidence", "− max (symlog)"].iter().enumerate() {
            bar.draw(&Text::new(
                *line,
                (xc, bh as i32 - fonts.px(55.0 - 20.0 * k as f64) as i32),
                anchored(fonts.tick(), HPos::Center, VPos::Top),
            ))?;
        }
        Ok(())
    })
}
