//! The structure map: the evidence over the `(n_ac, n_c)` plane, screened at
//! fixed hyperparameters and profiled (refined) where it could win, with the
//! answer marked.

use super::common::*;
use crate::error::Result;
use plotters::prelude::*;
use std::path::Path;

const SM: &str = "structure_map";

/// The colour scale reaches at least this many nats below the answer.
const MIN_DEPTH: f64 = 10.0;

/// One point of the map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapPoint {
    /// Anti-causal taps.
    pub n_ac: usize,
    /// Causal taps.
    pub n_c: usize,
    /// Log evidence.
    pub value: f64,
}

/// Write the structure map to `path` (see [`structure_map_png`]).
pub fn structure_map(
    path: &Path,
    size: (u32, u32),
    screened: &[MapPoint],
    profiled: &[MapPoint],
    answer: (usize, usize),
    limit: usize,
) -> Result<()> {
    write_figure(path, structure_map_png(size, screened, profiled, answer, limit))
}

/// A colour from light (the best) to dark (`depth` nats below), on a
/// logarithmic scale in `1 + nats below` (the plane spans thousands of nats,
/// the choice is made within a few).
fn shade(delta: f64, depth: f64) -> RGBColor {
    let u = ((1.0 + (-delta).max(0.0)).log10() / (1.0 + depth).log10()).clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64| (a + (b - a) * u).round() as u8;
    RGBColor(lerp(253.0, 40.0), lerp(231.0, 20.0), lerp(37.0, 90.0))
}

/// The map as PNG bytes: screened structures as small squares shaded by
/// their screened evidence relative to the answer's refined value, profiled
/// structures as circles shaded by their refined evidence, the answer as a
/// cross, the order limit `n_ac + n_c = limit` as a line.
pub fn structure_map_png(
    size: (u32, u32),
    screened: &[MapPoint],
    profiled: &[MapPoint],
    answer: (usize, usize),
    limit: usize,
) -> Result<Vec<u8>> {
    if profiled.is_empty() {
        return Err(input_error(SM, "no profiled structure to plot"));
    }
    for p in screened.iter().chain(profiled) {
        check_value(SM, "log evidence", p.value, false)?;
    }
    let best = profiled.iter().map(|p| p.value).fold(f64::NEG_INFINITY, f64::max);
    let depth = screened.iter().chain(profiled).map(|p| best - p.value).fold(MIN_DEPTH, f64::max);
    let fonts = Fonts::for_size(size);
    let top = limit.max(1) as f64 * 1.03;
    render_png(SM, size, |root| {
        let title = format!("Structure map: log evidence relative to the best refined structure ({best:.3} at {}/{})", answer.0, answer.1);
        let area = titled(root, fonts, &title)?;
        let mut c = ChartBuilder::on(&area)
            .margin(fonts.px(15.0))
            .x_label_area_size(fonts.px(50.0))
            .y_label_area_size(fonts.px(60.0))
            .build_cartesian_2d(-0.5f64..top, -0.5f64..top)?;
        c.configure_mesh()
            .x_desc("n_ac (anti-causal taps)")
            .y_desc("n_c (causal taps)")
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .draw()?;
        c.draw_series(std::iter::once(PathElement::new(vec![(0.0, limit as f64), (limit as f64, 0.0)], GREY.stroke_width(1))))?;
        let sq = fonts.px(2.0) as i32;
        c.draw_series(screened.iter().map(|p| {
            EmptyElement::at((p.n_ac as f64, p.n_c as f64)) + Rectangle::new([(-sq, -sq), (sq, sq)], shade(p.value - best, depth).filled())
        }))?;
        let r = fonts.px(5.0) as i32;
        c.draw_series(profiled.iter().map(|p| {
            EmptyElement::at((p.n_ac as f64, p.n_c as f64))
                + Circle::new((0, 0), r, shade(p.value - best, depth).filled())
                + Circle::new((0, 0), r, BLACK.stroke_width(1))
        }))?;
        let a = (answer.0 as f64, answer.1 as f64);
        c.draw_series(std::iter::once(Cross::new(a, fonts.px(9.0) as i32, colour(3).stroke_width(3))))?
            .label(format!("answer ({}, {})", answer.0, answer.1))
            .legend(|(x, y)| Cross::new((x + 8, y), 6, colour(3).stroke_width(3)));
        c.draw_series(std::iter::once(Circle::new((-10.0, -10.0), 1, WHITE.filled())))?
            .label("circles: refined at the structure; squares: screened at fixed hyperparameters")
            .legend(move |(x, y)| Circle::new((x + 8, y), 5, shade(-1.0, depth).filled()));
        for (i, d) in [0.0, 1.0, 10.0, 100.0, 1000.0].into_iter().filter(|d| *d <= depth).enumerate() {
            c.draw_series(std::iter::once(Circle::new((-10.0, -10.0), 1, WHITE.filled())))?
                .label(format!("{} nats below", fmt_num(d)))
                .legend(move |(x, y)| Rectangle::new([(x + 4, y - 4), (x + 12, y + 4)], shade(-d, depth).filled()));
            let _ = i;
        }
        draw_legend(&mut c, fonts, SeriesLabelPosition::UpperRight, 0.85)?;
        Ok(())
    })
}
