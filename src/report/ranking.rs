//! Bar chart of the best log evidence per kernel family or candidate.

use super::common::*;
use crate::error::Result;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};
use std::path::Path;

const FR: &str = "family_ranking";

/// Differences beyond this many nats switch the bar axis to symmetric-log.
const SYMLOG_ABOVE: f64 = 100.0;

/// Write the family ranking to `path`.
///
/// One horizontal bar per `(name, log evidence)`, sorted best first (top),
/// with length `value - best` (0 for the best, negative otherwise) and the
/// exact difference written at the bar's end; the best entry is annotated with
/// its absolute log evidence. When the differences span more than 100 nats
/// the axis is symmetric-log, `-log10(1 + |value - best|)`, with ticks
/// labelled in `value - best`. Values must be finite (failed candidates are
/// not ranked).
pub fn family_ranking(path: &Path, size: (u32, u32), bars: &[(String, f64)]) -> Result<()> {
    write_figure(path, family_ranking_png(size, bars))
}

/// [`family_ranking`] rendered into PNG bytes.
pub fn family_ranking_png(size: (u32, u32), bars: &[(String, f64)]) -> Result<Vec<u8>> {
    if bars.is_empty() {
        return Err(input_error(FR, "no bars to plot"));
    }
    for (name, v) in bars {
        check_value(FR, &format!("{name} log evidence"), *v, false)?;
    }
    let fonts = Fonts::for_size(size);
    let mut order: Vec<usize> = (0..bars.len()).collect();
    order.sort_by(|&a, &b| bars[b].1.total_cmp(&bars[a].1));
    let best = bars[order[0]].1;
    let deltas: Vec<f64> = order.iter().map(|&i| bars[i].1 - best).collect();
    let worst = deltas.iter().fold(0.0f64, |m, d| m.min(*d));
    let symlog = -worst > SYMLOG_ABOVE;
    let g = move |d: f64| {
        if symlog {
            -(1.0 + d.abs()).log10()
        } else {
            d
        }
    };
    let n = bars.len();
    let names: Vec<String> = order.iter().map(|&i| bars[i].0.chars().take(40).collect()).collect();
    let longest = names.iter().map(|s| s.chars().count()).max().unwrap_or(1);
    let label_w = fonts.px(20.0 + 9.0 * longest as f64).min(size.0 / 2);
    let gmin = g(worst);
    let xr = if gmin < 0.0 { (gmin * 1.25)..(-gmin * 0.05) } else { -1.0..0.1 };

    // segments 0..=hi (plotters' integer ranges include their end); row k
    // from the top is segment n - 1 - k
    let hi = (n - 1).max(1);
    render_png(FR, size, |root| {
        let title = format!("Best log evidence per family, relative to the best ({})", fmt_num(best));
        let area = titled(root, fonts, &title)?;
        let mut c = ChartBuilder::on(&area)
            .margin(fonts.px(15.0))
            .margin_right(fonts.px(30.0))
            .x_label_area_size(fonts.px(50.0))
            .y_label_area_size(label_w)
            .build_cartesian_2d(xr, (0..hi).into_segmented())?;
        let x_fmt = |u: &f64| fmt_num(*u);
        let y_fmt = |v: &SegmentValue<usize>| match v {
            SegmentValue::CenterOf(i) if *i < n => names[n - 1 - *i].clone(),
            _ => String::new(),
        };
        let x_desc = if symlog { "log evidence − best (symmetric-log scale)" } else { "log evidence − best" };
        c.configure_mesh()
            .disable_y_mesh()
            .x_desc(x_desc)
            .x_labels(if symlog { 0 } else { 10 })
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .y_labels(n)
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .draw()?;
        if symlog {
            // ticks at 0, -1, -10, -100, ... in value - best
            let tick_len = fonts.px(5.0) as i32;
            let top = if hi > 0 { SegmentValue::Last } else { SegmentValue::Exact(1) };
            for d in symlog_ticks(-worst) {
                let u = g(-d);
                c.draw_series([PathElement::new(vec![(u, SegmentValue::Exact(0)), (u, top.clone())], BLACK.mix(0.15).stroke_width(1))])?;
                let (px, py) = c.backend_coord(&(u, SegmentValue::Exact(0)));
                root.draw(&PathElement::new(vec![(px, py), (px, py + tick_len)], BLACK.stroke_width(1)))?;
                root.draw(&Text::new(fmt_num(-d), (px, py + tick_len + 2), anchored(fonts.tick(), HPos::Center, VPos::Top)))?;
            }
        }
        c.draw_series(deltas.iter().enumerate().map(|(k, d)| {
            let seg = n - 1 - k;
            let col = if k == 0 { colour(2) } else { colour(0) };
            let mut r = Rectangle::new(
                [(g(*d), SegmentValue::Exact(seg)), (0.0, if seg < hi { SegmentValue::Exact(seg + 1) } else { SegmentValue::Last })],
                col.filled(),
            );
            r.set_margin(fonts.px(4.0), fonts.px(4.0), 0, 0);
            r
        }))?;
        c.draw_series(deltas.iter().enumerate().map(|(k, d)| {
            let seg = n - 1 - k;
            let text = if k == 0 { format!("best: {}", fmt_num(best)) } else { fmt_num(*d) };
            EmptyElement::at((g(*d), SegmentValue::CenterOf(seg)))
                + Text::new(text, (-(fonts.px(6.0) as i32), 0), anchored(fonts.tick(), HPos::Right, VPos::Center))
        }))?;
        Ok(())
    })
}
