//! Amplitude spectra: a Hann-windowed periodogram computed with an exact
//! N-point DFT (radix-2 FFT, or Bluestein's chirp-z for other lengths).

use super::common::*;
use crate::error::Result;
use plotters::prelude::*;
use std::f64::consts::PI;
use std::path::Path;

#[derive(Clone, Copy, Debug, Default)]
struct C64 {
    re: f64,
    im: f64,
}

impl C64 {
    fn new(re: f64, im: f64) -> Self {
        C64 { re, im }
    }
    fn mul(self, o: C64) -> C64 {
        C64::new(self.re * o.re - self.im * o.im, self.re * o.im + self.im * o.re)
    }
    fn conj(self) -> C64 {
        C64::new(self.re, -self.im)
    }
    fn abs(self) -> f64 {
        self.re.hypot(self.im)
    }
}

/// In-place iterative radix-2 FFT; `a.len()` must be a power of two.
/// `inverse` uses `exp(+i...)` and does not scale.
fn fft_pow2(a: &mut [C64], inverse: bool) {
    let n = a.len();
    if n <= 1 {
        return;
    }
    debug_assert!(n.is_power_of_two());
    // bit-reversal permutation
    let bits = n.trailing_zeros();
    for i in 0..n {
        let j = i.reverse_bits() >> (usize::BITS - bits);
        if j > i {
            a.swap(i, j);
        }
    }
    let sign = if inverse { 1.0 } else { -1.0 };
    let mut len = 2;
    while len <= n {
        let half = len / 2;
        // twiddles computed directly (no accumulated rounding)
        let tw: Vec<C64> = (0..half)
            .map(|k| {
                let ang = sign * 2.0 * PI * k as f64 / len as f64;
                C64::new(ang.cos(), ang.sin())
            })
            .collect();
        for start in (0..n).step_by(len) {
            for k in 0..half {
                let u = a[start + k];
                let v = a[start + k + half].mul(tw[k]);
                a[start + k] = C64::new(u.re + v.re, u.im + v.im);
                a[start + k + half] = C64::new(u.re - v.re, u.im - v.im);
            }
        }
        len *= 2;
    }
}

/// Exact N-point DFT `X_k = sum_n x_n exp(-2 pi i k n / N)` of any length.
fn dft(x: &[C64]) -> Vec<C64> {
    let n = x.len();
    if n <= 1 || n.is_power_of_two() {
        let mut a = x.to_vec();
        fft_pow2(&mut a, false);
        return a;
    }
    // Bluestein: k n = (k^2 + n^2 - (k - n)^2) / 2
    let m = (2 * n - 1).next_power_of_two();
    // chirp w_j = exp(-i pi j^2 / N), with j^2 reduced mod 2N exactly
    let chirp: Vec<C64> = (0..n)
        .map(|j| {
            let q = ((j as u128 * j as u128) % (2 * n as u128)) as f64;
            let ang = -PI * q / n as f64;
            C64::new(ang.cos(), ang.sin())
        })
        .collect();
    let mut a = vec![C64::default(); m];
    for j in 0..n {
        a[j] = x[j].mul(chirp[j]);
    }
    let mut b = vec![C64::default(); m];
    b[0] = chirp[0].conj();
    for j in 1..n {
        b[j] = chirp[j].conj();
        b[m - j] = chirp[j].conj();
    }
    fft_pow2(&mut a, false);
    fft_pow2(&mut b, false);
    for (p, q) in a.iter_mut().zip(&b) {
        *p = p.mul(*q);
    }
    fft_pow2(&mut a, true);
    let scale = 1.0 / m as f64;
    (0..n)
        .map(|k| {
            let v = C64::new(a[k].re * scale, a[k].im * scale);
            v.mul(chirp[k])
        })
        .collect()
}

/// Single-sided amplitude spectrum of `x` sampled every `ts` seconds.
///
/// Returns `(frequency [Hz], amplitude)` for the bins `k = 0 ..= N/2`,
/// frequency `k / (N ts)`, up to Nyquist. The signal is multiplied by a
/// periodic Hann window `w_n = (1 - cos(2 pi n / N)) / 2` (sum `N/2`) and
/// transformed with an exact N-point DFT (O(N log N) for every `N`). The
/// amplitude is `2 |X_k| / sum(w)` for `0 < k < N/2` and `|X_k| / sum(w)` at
/// DC and Nyquist, so a sinusoid `A cos(2 pi f_k t + phi)` at a bin frequency
/// `f_k` shows amplitude `A` at that bin (and `A/2` at its neighbours, the
/// Hann main lobe), and a constant `c` shows `|c|` at DC. Units are those of
/// `x`. No mean is removed.
///
/// Edge cases: empty `x` gives empty vectors; a single sample gives
/// `([0], [|x_0|])`. `ts` must be positive and finite, and `x` finite, for
/// meaningful results (not checked here; [`spectra`] validates its input).
pub fn amplitude_spectrum(x: &[f64], ts: f64) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    match n {
        0 => return (vec![], vec![]),
        1 => return (vec![0.0], vec![x[0].abs()]),
        _ => {}
    }
    let w = |j: usize| 0.5 * (1.0 - (2.0 * PI * j as f64 / n as f64).cos());
    let wsum = n as f64 / 2.0;
    let windowed: Vec<C64> = x.iter().enumerate().map(|(j, v)| C64::new(v * w(j), 0.0)).collect();
    let spec = dft(&windowed);
    let half = n / 2;
    let df = 1.0 / (n as f64 * ts);
    let freq: Vec<f64> = (0..=half).map(|k| k as f64 * df).collect();
    let amp: Vec<f64> = (0..=half)
        .map(|k| {
            let edge = k == 0 || (n % 2 == 0 && k == half);
            let f = if edge { 1.0 } else { 2.0 };
            f * spec[k].abs() / wsum
        })
        .collect();
    (freq, amp)
}

const SP: &str = "spectra";

/// Dynamic range shown below the largest amplitude (decades).
const DECADES_SHOWN: f64 = 10.0;

/// Write the amplitude spectra of `signals` (sample time `ts` \[s\]) to `path`.
///
/// Each `(name, samples)` is transformed with [`amplitude_spectrum`] and
/// drawn on log-log axes (frequency \[Hz\] from the first non-zero bin up to
/// Nyquist, amplitude in the signal's unit; put the unit in the name).
/// The amplitude axis spans at most 10 decades below the largest amplitude;
/// smaller amplitudes (and exact zeros) are drawn on the lower edge.
/// Every signal needs at least 4 finite samples.
pub fn spectra(path: &Path, size: (u32, u32), ts: f64, signals: &[(String, Vec<f64>)]) -> Result<()> {
    write_figure(path, spectra_png(size, ts, signals))
}

/// [`spectra`] rendered into PNG bytes.
pub fn spectra_png(size: (u32, u32), ts: f64, signals: &[(String, Vec<f64>)]) -> Result<Vec<u8>> {
    check_value(SP, "ts", ts, true)?;
    if signals.is_empty() {
        return Err(input_error(SP, "no signals to plot"));
    }
    for (name, x) in signals {
        check_series(SP, name, x)?;
        if x.len() < 4 {
            return Err(input_error(SP, format!("series '{name}' has {} samples; a spectrum needs at least 4", x.len())));
        }
    }
    let fonts = Fonts::for_size(size);
    let spectra: Vec<(Vec<f64>, Vec<f64>)> = signals.iter().map(|(_, x)| amplitude_spectrum(x, ts)).collect();
    let amax = spectra.iter().flat_map(|s| s.1.iter().skip(1)).fold(0.0f64, |m, a| m.max(*a));
    let top = if amax > 0.0 { amax.log10() } else { 0.0 };
    let amin_pos = spectra.iter().flat_map(|s| s.1.iter().skip(1)).filter(|a| **a > 0.0).fold(f64::INFINITY, |m, a| m.min(*a));
    let bottom = if amin_pos.is_finite() { amin_pos.log10().max(top - DECADES_SHOWN) } else { top - 1.0 };
    let (bottom, top) = if top - bottom < 1.0 {
        (top - 1.0, top + 0.2)
    } else {
        let pad = 0.04 * (top - bottom);
        (bottom - pad, top + pad)
    };
    let fmin = spectra.iter().map(|s| s.0[1]).fold(f64::INFINITY, f64::min);
    let fmax = spectra.iter().map(|s| s.0[s.0.len() - 1]).fold(0.0, f64::max);
    let xr = fmin.log10()..fmax.log10();
    let curves: Vec<Vec<(f64, f64)>> = spectra
        .iter()
        .map(|(f, a)| {
            f.iter()
                .zip(a)
                .skip(1)
                .map(|(f, a)| {
                    let y = if *a > 0.0 { a.log10().max(bottom) } else { bottom };
                    (f.log10(), y)
                })
                .collect()
        })
        .collect();

    render_png(SP, size, |root| {
        let area = titled(root, fonts, "Amplitude spectra (Hann window)")?;
        let mut c = ChartBuilder::on(&area)
            .margin(fonts.px(15.0))
            .margin_right(fonts.px(30.0))
            .x_label_area_size(fonts.px(50.0))
            .y_label_area_size(fonts.px(90.0))
            .build_cartesian_2d(xr, bottom..top)?;
        c.configure_mesh()
            .x_desc("frequency [Hz] (log scale)")
            .y_desc("amplitude (log scale)")
            .x_label_formatter(&fmt_pow10)
            .y_label_formatter(&fmt_pow10)
            .label_style(fonts.tick())
            .axis_desc_style(fonts.label())
            .draw()?;
        for (i, ((name, _), pts)) in signals.iter().zip(&curves).enumerate() {
            let style = colour(i).stroke_width(2);
            c.draw_series(LineSeries::new(pts.iter().copied(), style))?
                .label(name.as_str())
                .legend(legend_line(style, fonts.px(24.0) as i32));
        }
        draw_legend(&mut c, fonts, SeriesLabelPosition::UpperRight, 0.85)?;
        Ok(())
    })
}
