//! Shared plumbing: fonts, rendering into a buffer, PNG encoding, validation,
//! colours, number formatting and axis ranges.

use crate::error::{KilcError, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// The drawing area every figure draws on.
pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// A drawing failure, carried as text (plotters' errors are generic).
pub(crate) struct DrawError(pub String);

impl<E: std::error::Error> From<E> for DrawError {
    fn from(e: E) -> Self {
        DrawError(e.to_string())
    }
}

/// Result of a drawing closure.
pub(crate) type Drawn = std::result::Result<(), DrawError>;

/// Sans-serif font family name registered with plotters.
pub const SANS: &str = "sans-serif";

/// Register the embedded DejaVu fonts (as [`SANS`]) once; `false` if a font was rejected.
pub fn fonts_ready() -> bool {
    static READY: OnceLock<bool> = OnceLock::new();
    *READY.get_or_init(|| {
        let regs = [
            plotters::style::register_font(SANS, FontStyle::Normal, dejavu::sans::regular()),
            plotters::style::register_font(SANS, FontStyle::Bold, dejavu::sans::bold()),
        ];
        regs.iter().all(|r| r.is_ok())
    })
}

/// Render a figure of `size` with `draw` into an RGB buffer and encode it as PNG.
///
/// `fig` names the figure in errors. Panics inside plotters are caught and
/// reported as numerical errors, so a figure never takes the process down.
pub(crate) fn render_png(fig: &str, size: (u32, u32), draw: impl FnOnce(&Area) -> Drawn) -> Result<Vec<u8>> {
    check_size(fig, size)?;
    if !fonts_ready() {
        return Err(KilcError::numerical(format!("figure {fig}"), "the embedded DejaVu font could not be loaded"));
    }
    let (w, h) = size;
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| -> Drawn {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
        Ok(())
    }));
    match outcome {
        Ok(Ok(())) => {}
        Ok(Err(DrawError(reason))) => return Err(KilcError::numerical(format!("figure {fig}"), reason)),
        Err(_) => return Err(KilcError::numerical(format!("figure {fig}"), "the plotting library panicked while drawing")),
    }
    encode_png(fig, w, h, &buf)
}

/// Encode an RGB8 buffer as PNG bytes.
fn encode_png(fig: &str, w: u32, h: u32, rgb: &[u8]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let fail = |e: png::EncodingError| KilcError::numerical(format!("figure {fig}"), format!("PNG encoding: {e}"));
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(fail)?;
        writer.write_image_data(rgb).map_err(fail)?;
        writer.finish().map_err(fail)?;
    }
    Ok(out)
}

/// Write rendered PNG bytes to `path`; drawing errors get the path prefixed.
pub(crate) fn write_figure(path: &Path, png: Result<Vec<u8>>) -> Result<()> {
    let bytes = png.map_err(|e| match e {
        KilcError::Numerical { what, reason } => KilcError::Numerical { what: format!("{what} ({})", path.display()), reason },
        other => other,
    })?;
    super::write_png(path, &bytes)
}

fn check_size(fig: &str, (w, h): (u32, u32)) -> Result<()> {
    let (mw, mh) = super::MIN_SIZE;
    if w < mw || h < mh || w > super::MAX_SIDE || h > super::MAX_SIDE {
        return Err(KilcError::input(
            format!("figure {fig}"),
            format!("size {w}x{h} is outside {mw}x{mh} .. {m}x{m} pixels", m = super::MAX_SIDE),
        ));
    }
    Ok(())
}

// ---------------------------------------------------------------- validation

/// `data` must be non-empty and finite.
pub(crate) fn check_series(fig: &str, name: &str, data: &[f64]) -> Result<()> {
    if data.is_empty() {
        return Err(KilcError::input(format!("figure {fig}"), format!("series '{name}' is empty")));
    }
    check_finite(fig, name, data)
}

/// Every value of `data` must be finite.
pub(crate) fn check_finite(fig: &str, name: &str, data: &[f64]) -> Result<()> {
    if let Some((i, v)) = data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(KilcError::input(format!("figure {fig}"), format!("series '{name}' has a non-finite value {v} at index {i}")));
    }
    Ok(())
}

/// `data` must have length `n` (the length of `reference_name`).
pub(crate) fn check_len(fig: &str, name: &str, data: &[f64], n: usize, reference_name: &str) -> Result<()> {
    if data.len() != n {
        return Err(KilcError::input(
            format!("figure {fig}"),
            format!("series '{name}' has {} values but '{reference_name}' has {n}", data.len()),
        ));
    }
    Ok(())
}

/// A single value must be finite (and positive when `positive`).
pub(crate) fn check_value(fig: &str, name: &str, v: f64, positive: bool) -> Result<()> {
    if !v.is_finite() || (positive && v <= 0.0) {
        let need = if positive { "finite and > 0" } else { "finite" };
        return Err(KilcError::input(format!("figure {fig}"), format!("'{name}' = {v} must be {need}")));
    }
    Ok(())
}

/// Shorthand for a figure input error.
pub(crate) fn input_error(fig: &str, msg: impl Into<String>) -> KilcError {
    KilcError::input(format!("figure {fig}"), msg)
}

// ------------------------------------------------------------------- styling

/// Distinct line colours (a colour-blind friendly qualitative palette).
pub static PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(230, 159, 0),
    RGBColor(120, 120, 120),
    RGBColor(240, 228, 66),
];

/// The `i`-th palette colour (cycling).
pub(crate) fn colour(i: usize) -> &'static RGBColor {
    &PALETTE[i % PALETTE.len()]
}

/// Dark grey for secondary lines.
pub(crate) static GREY: RGBColor = RGBColor(110, 110, 110);
/// Light grey for failed cells.
pub(crate) static LIGHT_GREY: RGBColor = RGBColor(200, 200, 200);

/// Font sizes scaled to the figure (reference: 1200 x 800).
#[derive(Clone, Copy)]
pub(crate) struct Fonts {
    scale: f64,
}

impl Fonts {
    pub(crate) fn for_size((w, h): (u32, u32)) -> Self {
        let scale = (w as f64 / 1200.0).min(h as f64 / 800.0).clamp(0.6, 3.0);
        Fonts { scale }
    }
    /// A pixel length scaled to the figure.
    pub(crate) fn px(&self, base: f64) -> u32 {
        (base * self.scale).round().max(1.0) as u32
    }
    pub(crate) fn title(&self) -> (&'static str, f64) {
        (SANS, 26.0 * self.scale)
    }
    pub(crate) fn label(&self) -> (&'static str, f64) {
        (SANS, 18.0 * self.scale)
    }
    pub(crate) fn tick(&self) -> (&'static str, f64) {
        (SANS, 15.0 * self.scale)
    }
    pub(crate) fn legend(&self) -> (&'static str, f64) {
        (SANS, 15.0 * self.scale)
    }
}

/// Draw the figure title on top of `root` and return the area below it.
pub(crate) fn titled<'a>(root: &Area<'a>, fonts: Fonts, title: &str) -> std::result::Result<Area<'a>, DrawError> {
    let top = fonts.px(8.0);
    let root = root.margin(top, 0, 0, 0);
    Ok(root.titled(title, fonts.title().into_font().style(FontStyle::Bold))?)
}

// ---------------------------------------------------------------- formatting

/// A short human-readable number: plain for moderate magnitudes, else `1.23e-5`.
pub(crate) fn fmt_num(x: f64) -> String {
    if x == 0.0 {
        return "0".into();
    }
    if !x.is_finite() {
        return format!("{x}");
    }
    let a = x.abs();
    if (1e-3..1e5).contains(&a) {
        // three significant digits, trailing zeros trimmed
        let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
        let s = format!("{x:.decimals$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        let s = format!("{x:.2e}");
        // 1.00e-5 -> 1e-5, 1.50e-5 -> 1.5e-5
        match s.split_once('e') {
            Some((m, e)) => {
                let m = if m.contains('.') { m.trim_end_matches('0').trim_end_matches('.') } else { m };
                format!("{m}e{e}")
            }
            None => s,
        }
    }
}

/// Scientific notation with 3 significant digits, for tables.
pub(crate) fn fmt_sci(x: f64) -> String {
    format!("{x:.3e}")
}

/// Tick label for a log10-transformed axis: the value `10^v`.
pub(crate) fn fmt_pow10(v: &f64) -> String {
    fmt_num(10f64.powf(*v))
}

// -------------------------------------------------------------------- ranges

/// `(min, max)` of finite values (None when there are none).
pub(crate) fn min_max<'a>(values: impl IntoIterator<Item = &'a f64>) -> Option<(f64, f64)> {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for &v in values {
        if v.is_finite() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    (lo <= hi).then_some((lo, hi))
}

/// A plotting range around `[lo, hi]` with a relative margin; never empty.
pub(crate) fn padded(lo: f64, hi: f64, frac: f64) -> std::ops::Range<f64> {
    let span = hi - lo;
    if span > 0.0 && span.is_finite() {
        (lo - frac * span)..(hi + frac * span)
    } else {
        let d = if lo.abs() > 0.0 { 0.1 * lo.abs() } else { 1.0 };
        (lo - d)..(hi + d)
    }
}

/// Legend sample line for a style.
pub(crate) fn legend_line(style: ShapeStyle, len: i32) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + len, y)], style)
}

/// Draw the series legend in the figures' style (white box, black border) at `pos`.
pub(crate) fn draw_legend<'a, DB, CT>(c: &mut ChartContext<'a, DB, CT>, fonts: Fonts, pos: SeriesLabelPosition, opacity: f64) -> Drawn
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: plotters::coord::CoordTranslate,
{
    c.configure_series_labels().position(pos).background_style(WHITE.mix(opacity)).border_style(BLACK).label_font(fonts.legend()).draw()?;
    Ok(())
}

/// A text style of `font` anchored at `pos` (e.g. right-top).
pub(crate) fn anchored(
    font: (&'static str, f64),
    h: plotters::style::text_anchor::HPos,
    v: plotters::style::text_anchor::VPos,
) -> TextStyle<'static> {
    TextStyle::from(font.into_font()).pos(plotters::style::text_anchor::Pos::new(h, v))
}

/// Extend the top of `r` by `frac` of its span (room for a legend).
pub(crate) fn headroom(r: std::ops::Range<f64>, frac: f64) -> std::ops::Range<f64> {
    let span = r.end - r.start;
    r.start..(r.end + frac * span)
}

/// Tick values `delta >= 0` for a symmetric-log axis `log10(1 + delta)` up to
/// `max_delta`: 0, 1, 3, 10, 30, ... (0, 1, 10, 100, ... over many decades).
pub(crate) fn symlog_ticks(max_delta: f64) -> Vec<f64> {
    let mut ticks = vec![0.0];
    let decades = (1.0 + max_delta.max(0.0)).log10();
    let mults: &[f64] = if decades > 4.0 { &[1.0] } else { &[1.0, 3.0] };
    let mut p = 1.0;
    while p <= max_delta && ticks.len() < 40 {
        for m in mults {
            let v = m * p;
            if v <= max_delta {
                ticks.push(v);
            }
        }
        p *= 10.0;
    }
    ticks
}
