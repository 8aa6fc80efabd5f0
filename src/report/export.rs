//! The validation figure of `kilc-tune export --report DIR`: the exported
//! filter's feedforward beside `apply`'s, and the error of each exported
//! form (full, float or fixed point, physical) against `apply`.

use super::common::*;
use crate::error::Result;
use crate::export::validate::Signals;
use plotters::prelude::*;

const EC: &str = "export_check";

/// The figure as PNG bytes: upper panel `f` of `apply`, of the exported
/// filter and of the physical reduction [feedforward units] over time \[s\];
/// lower panel `log10 |error|` of each form against `apply` (exact zeros are
/// drawn at 1e-18 of the peak |f|).
pub fn export_check_png(size: (u32, u32), ts: f64, reference: &str, s: &Signals) -> Result<Vec<u8>> {
    check_series(EC, "apply", &s.apply)?;
    let n = s.apply.len();
    let mut forms: Vec<(&str, &[f64])> = vec![("full filter (double)", &s.full)];
    if let Some(x) = &s.float {
        forms.push(("float header", x));
    }
    if let Some(x) = &s.fixed {
        forms.push(("fixed-point taps", x));
    }
    if let Some(x) = &s.physical {
        forms.push(("physical reduction", x));
    }
    for (name, x) in &forms {
        check_len(EC, name, x, n, "apply")?;
        check_finite(EC, name, x)?;
    }
    let t: Vec<f64> = (0..n).map(|k| k as f64 * ts).collect();
    let peak = crate::export::validate::peak(&s.apply).0;
    let floor = if peak > 0.0 { peak * 1e-18 } else { 1e-300 };
    let logs: Vec<Vec<f64>> =
        forms.iter().map(|(_, x)| x.iter().zip(&s.apply).map(|(a, b)| (a - b).abs().max(floor).log10()).collect()).collect();
    let fonts = Fonts::for_size(size);
    render_png(EC, size, |root| {
        let area = titled(root, fonts, &format!("Exported filter against apply on {reference}"))?;
        let (_, h) = area.dim_in_pixel();
        let (upper, lower) = area.split_vertically(h / 2);
        let xr = padded(0.0, t.last().copied().unwrap_or(1.0).max(ts), 0.0);
        let exported = s.float.as_deref().or(s.fixed.as_deref()).unwrap_or(&s.full);
        let mut lines: Vec<(&str, &[f64])> = vec![("apply", &s.apply), ("exported filter", exported)];
        if let Some(x) = &s.physical {
            lines.push(("physical reduction", x));
        }
        let (lo, hi) = min_max(lines.iter().flat_map(|l| l.1.iter())).unwrap_or((-1.0, 1.0));
        let mut c = ChartBuilder::on(&upper)
            .margin(fonts.px(12.0))
            .x_label_area_size(fonts.px(45.0))
            .y_label_area_size(fonts.px(90.0))
            .build_cartesian_2d(xr.clone(), headroom(padded(lo, hi, 0.05), 0.2))?;
        c.configure_mesh()
            .x_desc("time [s]")
            .y_desc("feedforward")
            .x_label_formatter(&|v| fmt_num(*v))
            .y_label_formatter(&|v| fmt_num(*v))
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        for (i, (name, x)) in lines.iter().enumerate() {
            let style = colour(i).stroke_width(if i == 0 { 4 } else { 2 });
            c.draw_series(LineSeries::new(t.iter().copied().zip(x.iter().copied()), style))?
                .label(*name)
                .legend(legend_line(style, fonts.px(24.0) as i32));
        }
        draw_legend(&mut c, fonts, SeriesLabelPosition::UpperRight, 0.85)?;

        let (lo, hi) = min_max(logs.iter().flatten()).unwrap_or((-18.0, 0.0));
        let mut c = ChartBuilder::on(&lower)
            .margin(fonts.px(12.0))
            .x_label_area_size(fonts.px(45.0))
            .y_label_area_size(fonts.px(90.0))
            .build_cartesian_2d(xr, headroom(padded(lo.floor(), hi.ceil().max(lo.floor() + 1.0), 0.02), 0.2))?;
        c.configure_mesh()
            .x_desc("time [s]")
            .y_desc("|error| against apply")
            .x_label_formatter(&|v| fmt_num(*v))
            .y_label_formatter(&fmt_pow10)
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        for (i, ((name, _), e)) in forms.iter().zip(&logs).enumerate() {
            let style = colour(i + 1).stroke_width(2);
            c.draw_series(LineSeries::new(t.iter().copied().zip(e.iter().copied()), style))?
                .label(*name)
                .legend(legend_line(style, fonts.px(24.0) as i32));
        }
        draw_legend(&mut c, fonts, SeriesLabelPosition::UpperRight, 0.85)?;
        Ok(())
    })
}
