//! Time-domain figures: error and feedforward per method, and the check of
//! the predicted next-trial error against the recorded one.

use super::common::*;
use crate::error::Result;
use plotters::prelude::*;
use std::path::Path;

/// One method's signals in the time-domain figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend name of the method, e.g. `"KILC (OBF)"`.
    pub name: String,
    /// Tracking error `e` \[m\], one value per sample.
    pub error: Vec<f64>,
    /// Applied feedforward `f` \[V\], one value per sample.
    pub feedforward: Vec<f64>,
}

const TD: &str = "time_domain";

fn check_time_domain(t: &[f64], reference: &[f64], series: &[Series]) -> Result<()> {
    check_series(TD, "t", t)?;
    let n = t.len();
    check_len(TD, "reference", reference, n, "t")?;
    check_finite(TD, "reference", reference)?;
    if series.is_empty() {
        return Err(input_error(TD, "no method series to plot"));
    }
    for s in series {
        let en = format!("{} error", s.name);
        let fname = format!("{} feedforward", s.name);
        check_len(TD, &en, &s.error, n, "t")?;
        check_finite(TD, &en, &s.error)?;
        check_len(TD, &fname, &s.feedforward, n, "t")?;
        check_finite(TD, &fname, &s.feedforward)?;
    }
    Ok(())
}

/// Write the time-domain figure (like the paper's Fig. 4) to `path`.
///
/// Two panels share the time axis `t` \[s\]: the tracking error \[mm\] of each
/// method with the reference `reference` \[m\] scaled into the panel (so its
/// largest magnitude equals the largest error magnitude; labelled
/// "reference (scaled)"), and the feedforward \[V\] of each method.
pub fn time_domain(path: &Path, size: (u32, u32), t: &[f64], reference: &[f64], series: &[Series]) -> Result<()> {
    write_figure(path, time_domain_png(size, t, reference, series))
}

/// [`time_domain`] rendered into PNG bytes.
pub fn time_domain_png(size: (u32, u32), t: &[f64], reference: &[f64], series: &[Series]) -> Result<Vec<u8>> {
    check_time_domain(t, reference, series)?;
    let fonts = Fonts::for_size(size);
    // display units: mm for errors; the reference scaled to the error range
    let errors_mm: Vec<Vec<f64>> = series.iter().map(|s| s.error.iter().map(|e| e * 1e3).collect()).collect();
    let emax = errors_mm.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    let rmax = reference.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let scale = if rmax > 0.0 && emax > 0.0 { emax / rmax } else { 1e3 };
    let r_scaled: Vec<f64> = reference.iter().map(|r| r * scale).collect();

    render_png(TD, size, |root| {
        let area = titled(root, fonts, "Tracking error and feedforward per method")?;
        let (_, h) = area.dim_in_pixel();
        let (upper, lower) = area.split_vertically(h / 2);
        let (t0, t1) = min_max(t).unwrap_or((0.0, 1.0));
        let xr = padded(t0, t1, 0.0);

        // error panel
        let (lo, hi) = min_max(errors_mm.iter().flatten().chain(r_scaled.iter())).unwrap_or((-1.0, 1.0));
        let mut c = ChartBuilder::on(&upper)
            .margin(fonts.px(12.0))
            .x_label_area_size(fonts.px(45.0))
            .y_label_area_size(fonts.px(90.0))
            .build_cartesian_2d(xr.clone(), headroom(padded(lo, hi, 0.05), 0.12 + 0.06 * series.len() as f64))?;
        c.configure_mesh()
            .x_desc("time [s]")
            .y_desc("error [mm]")
            .x_label_formatter(&|v| fmt_num(*v))
            .y_label_formatter(&|v| fmt_num(*v))
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        let rstyle = GREY.stroke_width(1);
        c.draw_series(DashedLineSeries::new(t.iter().copied().zip(r_scaled.iter().copied()), fonts.px(8.0), fonts.px(5.0), rstyle))?
            .label("reference (scaled)")
            .legend(legend_line(rstyle, fonts.px(24.0) as i32));
        for (i, (s, e)) in series.iter().zip(&errors_mm).enumerate() {
            let style = colour(i).stroke_width(2);
            c.draw_series(LineSeries::new(t.iter().copied().zip(e.iter().copied()), style))?
                .label(s.name.as_str())
                .legend(legend_line(style, fonts.px(24.0) as i32));
        }
        draw_legend(&mut c, fonts, SeriesLabelPosition::UpperRight, 0.85)?;

        // feedforward panel
        let (lo, hi) = min_max(series.iter().flat_map(|s| s.feedforward.iter())).unwrap_or((-1.0, 1.0));
        let mut c = ChartBuilder::on(&lower)
            .margin(fonts.px(12.0))
            .x_label_area_size(fonts.px(45.0))
            .y_label_area_size(fonts.px(90.0))
            .build_cartesian_2d(xr, headroom(padded(lo, hi, 0.05), 0.06 + 0.06 * series.len() as f64))?;
        c.configure_mesh()
            .x_desc("time [s]")
            .y_desc("feedforward [V]")
            .x_label_formatter(&|v| fmt_num(*v))
            .y_label_formatter(&|v| fmt_num(*v))
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        for (i, s) in series.iter().enumerate() {
            let style = colour(i).stroke_width(2);
            c.draw_series(LineSeries::new(t.iter().copied().zip(s.feedforward.iter().copied()), style))?
                .label(s.name.as_str())
                .legend(legend_line(style, fonts.px(24.0) as i32));
        }
        draw_legend(&mut c, fonts, SeriesLabelPosition::UpperRight, 0.85)?;
        Ok(())
    })
}

const PC: &str = "prediction_check";

/// Write the prediction check to `path`: the recorded error of the last trial
/// beside the predicted next-trial error with its ±2 std band.
///
/// All errors and the standard deviation are in metres and shown in mm;
/// `t` is in seconds. `predicted_std` must be non-negative.
pub fn prediction_check(
    path: &Path,
    size: (u32, u32),
    t: &[f64],
    recorded_error: &[f64],
    predicted_error: &[f64],
    predicted_std: &[f64],
) -> Result<()> {
    write_figure(path, prediction_check_png(size, t, recorded_error, predicted_error, predicted_std))
}

/// [`prediction_check`] rendered into PNG bytes.
pub fn prediction_check_png(
    size: (u32, u32),
    t: &[f64],
    recorded_error: &[f64],
    predicted_error: &[f64],
    predicted_std: &[f64],
) -> Result<Vec<u8>> {
    check_series(PC, "t", t)?;
    let n = t.len();
    for (name, s) in [("recorded error", recorded_error), ("predicted error", predicted_error), ("predicted std", predicted_std)] {
        check_len(PC, name, s, n, "t")?;
        check_finite(PC, name, s)?;
    }
    if let Some((i, v)) = predicted_std.iter().enumerate().find(|(_, v)| **v < 0.0) {
        return Err(input_error(PC, format!("series 'predicted std' has a negative value {v} at index {i}")));
    }
    let fonts = Fonts::for_size(size);
    let rec: Vec<f64> = recorded_error.iter().map(|v| v * 1e3).collect();
    let pred: Vec<f64> = predicted_error.iter().map(|v| v * 1e3).collect();
    let upper: Vec<f64> = pred.iter().zip(predicted_std).map(|(m, s)| m + 2e3 * s).collect();
    let lower: Vec<f64> = pred.iter().zip(predicted_std).map(|(m, s)| m - 2e3 * s).collect();

    render_png(PC, size, |root| {
        let area = titled(root, fonts, "Recorded error of the last trial and predicted next-trial error")?;
        let (t0, t1) = min_max(t).unwrap_or((0.0, 1.0));
        let (lo, hi) = min_max(rec.iter().chain(&upper).chain(&lower)).unwrap_or((-1.0, 1.0));
        let mut c = ChartBuilder::on(&area)
            .margin(fonts.px(15.0))
            .x_label_area_size(fonts.px(50.0))
            .y_label_area_size(fonts.px(90.0))
            .build_cartesian_2d(padded(t0, t1, 0.0), headroom(padded(lo, hi, 0.05), 0.15))?;
        c.configure_mesh()
            .x_desc("time [s]")
            .y_desc("error [mm]")
            .x_label_formatter(&|v| fmt_num(*v))
            .y_label_formatter(&|v| fmt_num(*v))
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        let band_colour = colour(1);
        let band: Vec<(f64, f64)> =
            t.iter().copied().zip(upper.iter().copied()).chain(t.iter().copied().zip(lower.iter().copied()).rev()).collect();
        c.draw_series(std::iter::once(Polygon::new(band, band_colour.mix(0.25).filled())))?
            .label("predicted ±2 std")
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 24, y + 6)], band_colour.mix(0.25).filled()));
        let rstyle = colour(0).stroke_width(2);
        c.draw_series(LineSeries::new(t.iter().copied().zip(rec.iter().copied()), rstyle))?
            .label("recorded error (last trial)")
            .legend(legend_line(rstyle, fonts.px(24.0) as i32));
        let pstyle = band_colour.stroke_width(2);
        c.draw_series(LineSeries::new(t.iter().copied().zip(pred.iter().copied()), pstyle))?
            .label("predicted next-trial error")
            .legend(legend_line(pstyle, fonts.px(24.0) as i32));
        draw_legend(&mut c, fonts, SeriesLabelPosition::UpperRight, 0.85)?;
        Ok(())
    })
}
