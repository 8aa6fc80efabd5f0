//! The figure of the report: seconds of each tune against the record length.
use plotters::prelude::*;

/// Render `(samples, seconds, series)` points (series 0: seeds, 1: reference) as PNG bytes.
pub fn seconds_png(points: &[(f64, f64, usize)]) -> Result<Vec<u8>, String> {
    if !kilc::report::fonts_ready() {
        return Err("the embedded font could not be loaded".into());
    }
    let (w, h) = (1000u32, 700u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    let pos: Vec<_> = points.iter().filter(|p| p.0 > 0.0 && p.1 > 0.0).collect();
    let (x0, x1) = pos.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (y0, y1) = pos.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let (x0, x1) = if pos.is_empty() { (300.0, 20000.0) } else { (x0 / 1.3, x1 * 1.3) };
    let (y0, y1) = if pos.is_empty() { (0.1, 1000.0) } else { (y0 / 1.5, y1 * 1.5) };
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let e = |x: &dyn std::fmt::Display| x.to_string();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let mut c = ChartBuilder::on(&root)
            .caption("Default tune: seconds against samples (all trials)", (kilc::report::SANS, 24))
            .margin(15)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
            .map_err(|x| e(&x))?;
        c.configure_mesh()
            .x_labels(8)
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.0}"))
            .x_desc("samples N (sum over trials)")
            .y_desc("seconds (CPU backend)")
            .label_style((kilc::report::SANS, 15))
            .axis_desc_style((kilc::report::SANS, 18))
            .draw()
            .map_err(|x| e(&x))?;
        for (series, label) in [(0usize, "seeds"), (1, "reference (10x design)")] {
            let col = kilc::report::PALETTE[series];
            let pts: Vec<(f64, f64)> = pos.iter().filter(|p| p.2 == series).map(|p| (p.0, p.1)).collect();
            c.draw_series(pts.iter().map(|&(x, y)| Circle::new((x, y), 5, col.filled())))
                .map_err(|x| e(&x))?
                .label(label)
                .legend(move |(x, y)| Circle::new((x, y), 5, col.filled()));
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE)
            .border_style(BLACK)
            .label_font((kilc::report::SANS, 15))
            .draw()
            .map_err(|x| e(&x))?;
        root.present().map_err(|x| e(&x))?;
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().map_err(|x| x.to_string())?;
        wr.write_image_data(&buf).map_err(|x| x.to_string())?;
    }
    Ok(out)
}
