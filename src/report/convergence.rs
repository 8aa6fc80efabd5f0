//! Convergence over trials: RMSE and maximum absolute error per trial.

use super::common::*;
use crate::error::Result;
use plotters::prelude::*;
use std::path::Path;

const CV: &str = "convergence";

/// Write the convergence figure to `path`.
///
/// `runs` holds per method `(name, rmse, max_abs)`, both in metres with entry
/// `k` for trial `k + 1` (trials are numbered from 1, as in `results.md`); they are shown in mm on a log
/// axis, RMSE solid with circles and max |e| dashed with triangles, one colour
/// per method. All values must be finite and positive (a log axis cannot show
/// zero). `noise_floor_m` \[m\], if given, is drawn as a horizontal black dotted
/// line labelled "noise floor".
pub fn convergence(path: &Path, size: (u32, u32), runs: &[(String, Vec<f64>, Vec<f64>)], noise_floor_m: Option<f64>) -> Result<()> {
    write_figure(path, convergence_png(size, runs, noise_floor_m))
}

/// [`convergence`] rendered into PNG bytes.
pub fn convergence_png(size: (u32, u32), runs: &[(String, Vec<f64>, Vec<f64>)], noise_floor_m: Option<f64>) -> Result<Vec<u8>> {
    if runs.is_empty() {
        return Err(input_error(CV, "no runs to plot"));
    }
    for (name, rmse, maxe) in runs {
        let rn = format!("{name} RMSE");
        let mn = format!("{name} max abs error");
        check_series(CV, &rn, rmse)?;
        check_len(CV, &mn, maxe, rmse.len(), &rn)?;
        check_finite(CV, &mn, maxe)?;
        for (label, s) in [(&rn, rmse), (&mn, maxe)] {
            if let Some((i, v)) = s.iter().enumerate().find(|(_, v)| **v <= 0.0) {
                return Err(input_error(CV, format!("series '{label}' has a non-positive value {v} at trial {} (log axis)", i + 1)));
            }
        }
    }
    if let Some(nf) = noise_floor_m {
        check_value(CV, "noise floor", nf, true)?;
    }
    let fonts = Fonts::for_size(size);
    let log_mm = |v: &f64| (v * 1e3).log10();
    let trials = runs.iter().map(|r| r.1.len()).max().unwrap_or(1);
    let (lo, hi) = min_max(runs.iter().flat_map(|r| r.1.iter().chain(r.2.iter())).chain(noise_floor_m.iter())).unwrap_or((1e-3, 1e-2));
    let (lo, hi) = (log_mm(&lo), log_mm(&hi));
    let yr = if hi - lo < 1.0 {
        let mid = 0.5 * (lo + hi);
        (mid - 0.6)..(mid + 0.6)
    } else {
        padded(lo, hi, 0.06)
    };

    render_png(CV, size, |root| {
        let area = titled(root, fonts, "Convergence over trials")?;
        let mut c = ChartBuilder::on(&area)
            .margin(fonts.px(15.0))
            .x_label_area_size(fonts.px(50.0))
            .y_label_area_size(fonts.px(90.0))
            .build_cartesian_2d(0.5..(trials as f64 + 0.5), yr)?;
        let x_fmt = |v: &f64| {
            if (v - v.round()).abs() < 1e-9 && *v >= 1.0 {
                format!("{}", v.round() as i64)
            } else {
                String::new()
            }
        };
        c.configure_mesh()
            .x_desc("trial")
            .y_desc("error [mm] (log scale)")
            .x_labels(trials.min(20))
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&fmt_pow10)
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .draw()?;
        let marker = fonts.px(5.0);
        for (i, (name, rmse, maxe)) in runs.iter().enumerate() {
            let col = colour(i);
            let solid = col.stroke_width(2);
            let pts: Vec<(f64, f64)> = rmse.iter().enumerate().map(|(k, v)| (k as f64 + 1.0, log_mm(v))).collect();
            c.draw_series(LineSeries::new(pts.iter().copied(), solid))?.label(format!("{name}: RMSE")).legend(move |(x, y)| {
                EmptyElement::at((x, y)) + PathElement::new(vec![(0, 0), (24, 0)], solid) + Circle::new((12, 0), marker, col.filled())
            });
            c.draw_series(pts.iter().map(|p| Circle::new(*p, marker, col.filled())))?;
            let pts: Vec<(f64, f64)> = maxe.iter().enumerate().map(|(k, v)| (k as f64 + 1.0, log_mm(v))).collect();
            c.draw_series(DashedLineSeries::new(pts.iter().copied(), fonts.px(10.0), fonts.px(6.0), solid))?
                .label(format!("{name}: max |e|"))
                .legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (7, 0)], solid)
                        + PathElement::new(vec![(17, 0), (24, 0)], solid)
                        + TriangleMarker::new((12, 0), marker + 1, col.filled())
                });
            c.draw_series(pts.iter().map(|p| TriangleMarker::new(*p, marker + 1, col.filled())))?;
        }
        if let Some(nf) = noise_floor_m {
            let y = log_mm(&nf);
            let style = BLACK.stroke_width(2);
            c.draw_series(DashedLineSeries::new([(0.5, y), (trials as f64 + 0.5, y)], fonts.px(3.0), fonts.px(5.0), style))?
                .label(format!("noise floor ({} mm)", fmt_num(nf * 1e3)))
                .legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (4, 0)], style)
                        + PathElement::new(vec![(10, 0), (14, 0)], style)
                        + PathElement::new(vec![(20, 0), (24, 0)], style)
                });
        }
        draw_legend(&mut c, fonts, SeriesLabelPosition::UpperRight, 0.85)?;
        Ok(())
    })
}
