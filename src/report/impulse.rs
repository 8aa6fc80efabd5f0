//! Posterior of the non-causal FIR feedforward filter and the nonlinear terms.

use super::common::*;
use crate::error::Result;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};
use std::path::Path;

const IR: &str = "impulse_response";

/// Write the learned impulse response to `path`.
///
/// Plots the posterior mean of the FIR taps over `tau = -n_ac ..= n_c` with a
/// ±2 std band, a vertical line at `tau = 0` with "anti-causal" / "causal"
/// labels, and a small table (top right, beside the plot) of the nonlinear
/// coefficients `(name, mean, std)`.
///
/// `theta` and `theta_std` hold the FIR taps in theta order (`tau = -n_ac`
/// first); they may also be the full posterior (FIR taps followed by the
/// `nonlinear.len()` nonlinear coefficients), in which case only the FIR part
/// is plotted here. Taps map reference \[m\] to feedforward \[V\] (unit V/m).
pub fn impulse_response(
    path: &Path,
    size: (u32, u32),
    n_ac: usize,
    n_c: usize,
    theta: &[f64],
    theta_std: &[f64],
    nonlinear: &[(String, f64, f64)],
) -> Result<()> {
    write_figure(path, impulse_response_png(size, n_ac, n_c, theta, theta_std, nonlinear))
}

/// [`impulse_response`] rendered into PNG bytes.
pub fn impulse_response_png(
    size: (u32, u32),
    n_ac: usize,
    n_c: usize,
    theta: &[f64],
    theta_std: &[f64],
    nonlinear: &[(String, f64, f64)],
) -> Result<Vec<u8>> {
    let n_fir = n_ac.checked_add(n_c).and_then(|n| n.checked_add(1)).ok_or_else(|| input_error(IR, "n_ac + n_c overflows"))?;
    if theta.len() != n_fir && theta.len() != n_fir + nonlinear.len() {
        return Err(input_error(
            IR,
            format!("series 'theta' has {} values but n_ac + 1 + n_c = {n_fir} (plus {} nonlinear)", theta.len(), nonlinear.len()),
        ));
    }
    check_len(IR, "theta std", theta_std, theta.len(), "theta")?;
    let theta = &theta[..n_fir];
    let std = &theta_std[..n_fir];
    check_finite(IR, "theta", theta)?;
    check_finite(IR, "theta std", std)?;
    if let Some((i, v)) = std.iter().enumerate().find(|(_, v)| **v < 0.0) {
        return Err(input_error(IR, format!("series 'theta std' has a negative value {v} at index {i}")));
    }
    for (name, m, s) in nonlinear {
        check_value(IR, &format!("{name} mean"), *m, false)?;
        check_value(IR, &format!("{name} std"), *s, false)?;
        if *s < 0.0 {
            return Err(input_error(IR, format!("'{name} std' = {s} is negative")));
        }
    }
    let fonts = Fonts::for_size(size);
    let taus: Vec<f64> = (0..n_fir).map(|i| i as f64 - n_ac as f64).collect();
    let upper: Vec<f64> = theta.iter().zip(std).map(|(m, s)| m + 2.0 * s).collect();
    let lower: Vec<f64> = theta.iter().zip(std).map(|(m, s)| m - 2.0 * s).collect();
    let rows: Vec<(String, String, String)> =
        nonlinear.iter().map(|(name, m, s)| (name.chars().take(16).collect(), fmt_sci(*m), fmt_sci(*s))).collect();

    render_png(IR, size, |root| {
        let area = titled(root, fonts, "Learned feedforward filter: posterior of the FIR taps")?;
        let (w, _) = area.dim_in_pixel();
        let (plot_area, side) = if rows.is_empty() {
            (area.clone(), None)
        } else {
            let (a, b) = area.split_horizontally(w - fonts.px(330.0).min(w / 2));
            (a, Some(b))
        };
        let (lo, hi) = min_max(upper.iter().chain(&lower)).unwrap_or((-1.0, 1.0));
        let yr = padded(lo, hi, 0.1);
        let (y0, y1) = (yr.start, yr.end);
        let xr = (-(n_ac as f64) - 0.5)..(n_c as f64 + 0.5);
        let mut c = ChartBuilder::on(&plot_area)
            .margin(fonts.px(15.0))
            .x_label_area_size(fonts.px(50.0))
            .y_label_area_size(fonts.px(100.0))
            .build_cartesian_2d(xr, yr)?;
        c.configure_mesh()
            .x_desc("tap tau [samples] (negative: look-ahead)")
            .y_desc("tap value [V/m]")
            .x_label_formatter(&|v| fmt_num(*v))
            .y_label_formatter(&|v| fmt_num(*v))
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .draw()?;
        let band_col = colour(0);
        let band: Vec<(f64, f64)> =
            taus.iter().copied().zip(upper.iter().copied()).chain(taus.iter().copied().zip(lower.iter().copied()).rev()).collect();
        c.draw_series(std::iter::once(Polygon::new(band, band_col.mix(0.25).filled())))?
            .label("±2 std")
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 24, y + 6)], band_col.mix(0.25).filled()));
        let style = band_col.stroke_width(2);
        c.draw_series(LineSeries::new(taus.iter().copied().zip(theta.iter().copied()), style))?
            .label("posterior mean")
            .legend(legend_line(style, fonts.px(24.0) as i32));
        if n_fir <= 80 {
            let r = fonts.px(3.0);
            c.draw_series(taus.iter().zip(theta).map(|(t, v)| Circle::new((*t, *v), r, band_col.filled())))?;
        }
        // tau = 0 divider with side labels
        c.draw_series(DashedLineSeries::new([(0.0, y0), (0.0, y1)], fonts.px(6.0), fonts.px(4.0), BLACK.stroke_width(1)))?;
        let ytxt = y1 - 0.03 * (y1 - y0);
        let gap = 0.01 * (n_ac + n_c).max(1) as f64;
        c.draw_series([
            Text::new("anti-causal", (-gap - 0.5, ytxt), anchored(fonts.label(), HPos::Right, VPos::Top)),
            Text::new("causal", (gap + 0.5, ytxt), anchored(fonts.label(), HPos::Left, VPos::Top)),
        ])?;
        draw_legend(&mut c, fonts, SeriesLabelPosition::LowerRight, 0.85)?;

        if let Some(side) = side {
            // a small table: name left-aligned, mean and std right-aligned columns
            let line_h = fonts.px(24.0) as i32;
            let x0 = fonts.px(10.0) as i32;
            let c_mean = fonts.px(225.0) as i32;
            let c_std = fonts.px(315.0) as i32;
            let top = fonts.px(40.0) as i32;
            let (sw, _) = side.dim_in_pixel();
            let bottom = top + line_h * (rows.len() as i32 + 2);
            let frame = [(x0 - 6, top - 10), ((sw as i32 - 6).max(c_std + 6), bottom)];
            side.draw(&Rectangle::new(frame, WHITE.filled()))?;
            side.draw(&Rectangle::new(frame, BLACK.stroke_width(1)))?;
            side.draw(&Text::new("nonlinear coefficients", (x0, top), fonts.label().into_font().style(FontStyle::Bold)))?;
            let row = |y: i32, cells: [&str; 3]| -> Drawn {
                side.draw(&Text::new(cells[0], (x0, y), anchored(fonts.legend(), HPos::Left, VPos::Top)))?;
                side.draw(&Text::new(cells[1], (c_mean, y), anchored(fonts.legend(), HPos::Right, VPos::Top)))?;
                side.draw(&Text::new(cells[2], (c_std, y), anchored(fonts.legend(), HPos::Right, VPos::Top)))?;
                Ok(())
            };
            row(top + line_h + 2, ["term", "mean", "std"])?;
            for (k, (name, mean, std)) in rows.iter().enumerate() {
                row(top + line_h * (k as i32 + 2) + 2, [name.as_str(), mean.as_str(), std.as_str()])?;
            }
        }
        Ok(())
    })
}
