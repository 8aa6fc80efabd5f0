//! The validation of an export on each reference: the exported filter's
//! output beside `apply`'s, the fixed-point and physical versions' errors,
//! and the peaks of `|f|` and `|f'|` against the actuator limits.
use crate::error::{KilcError, Result};
use serde::Serialize;

/// Max and RMS of a difference, in the feedforward's units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Errors {
    /// Largest absolute difference.
    pub max_abs: f64,
    /// Root mean square of the difference.
    pub rms: f64,
    /// `max_abs` divided by the largest `|f|` of `apply` (0 where `f` is 0).
    pub relative: f64,
}

impl Errors {
    /// The difference of `x` from `reference`.
    pub fn between(x: &[f64], reference: &[f64]) -> Self {
        let n = reference.len().max(1) as f64;
        let (mut max_abs, mut ss) = (0.0f64, 0.0);
        for (a, b) in x.iter().zip(reference) {
            let d = (a - b).abs();
            max_abs = max_abs.max(d);
            ss += d * d;
        }
        let peak = peak(reference).0;
        Errors { max_abs, rms: (ss / n).sqrt(), relative: if peak > 0.0 { max_abs / peak } else { 0.0 } }
    }
}

/// The largest `|x|` and its sample.
pub fn peak(x: &[f64]) -> (f64, usize) {
    x.iter().enumerate().fold((0.0f64, 0), |(m, at), (i, v)| if v.abs() > m { (v.abs(), i) } else { (m, at) })
}

/// `f'(t) = (f(t) - f(t-1)) / Ts` for `t >= 1` (the step the output makes
/// from one sample to the next); `f'(0) = f(0) / Ts` (from rest).
pub fn rate(f: &[f64], ts: f64) -> Vec<f64> {
    (0..f.len()).map(|t| (f[t] - if t == 0 { 0.0 } else { f[t - 1] }) / ts).collect()
}

/// Actuator limits (`--limit F[,DF]`): largest `|f|`, and largest `|f'|` per second.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Limits {
    /// Largest `|f|` allowed.
    pub f: Option<f64>,
    /// Largest `|f'|` allowed (feedforward units per second).
    pub df: Option<f64>,
}

impl Limits {
    /// Parse `F` or `F,DF` (positive finite numbers); `what` names the option in errors.
    pub fn parse(text: &str, what: &str) -> Result<Self> {
        let parts: Vec<&str> = text.split(',').map(str::trim).collect();
        if parts.is_empty() || parts.len() > 2 {
            return Err(KilcError::input(what, format!("expected F or F,DF, got '{}'", crate::text::one_line(text))));
        }
        let num = |s: &str| -> Result<f64> {
            match s.parse::<f64>() {
                Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
                _ => Err(KilcError::input(what, format!("'{}' is not a positive finite number", crate::text::one_line(s)))),
            }
        };
        Ok(Limits { f: Some(num(parts[0])?), df: parts.get(1).map(|s| num(s)).transpose()? })
    }

    /// Check the exported filter's output `f` on reference `name`: the first sample over a limit is an error.
    pub fn check(&self, f: &[f64], ts: f64, name: &str) -> Result<()> {
        if let Some(lim) = self.f {
            if let Some(t) = f.iter().position(|v| v.abs() > lim) {
                return Err(KilcError::input(
                    name,
                    format!("sample {t} (t = {:.6} s): |f| = {:e} exceeds the limit {lim:e} (--limit)", t as f64 * ts, f[t].abs()),
                ));
            }
        }
        if let Some(lim) = self.df {
            let d = rate(f, ts);
            if let Some(t) = d.iter().position(|v| v.abs() > lim) {
                return Err(KilcError::input(
                    name,
                    format!(
                        "sample {t} (t = {:.6} s): |f'| = {:e} per second exceeds the limit {lim:e} (--limit)",
                        t as f64 * ts,
                        d[t].abs()
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// The validation on one reference.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Check {
    /// Which reference: `recorded (FILE)` or the `--reference` file.
    pub reference: String,
    /// Its samples.
    pub samples: usize,
    /// Largest `|f|` of the exported filter, and its sample.
    pub peak_f: (f64, usize),
    /// Largest `|f'|` of the exported filter (per second), and its sample.
    pub peak_df: (f64, usize),
    /// Which form the exported file computes: `full`, `fixed` or `float` (peaks and limits are of it).
    pub exported: String,
    /// The full filter in `double` against `apply`.
    pub full: Errors,
    /// The float header (with its taps, fixed or not) against `apply`, for `--float`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub float: Option<Errors>,
    /// The fixed-point taps against `apply`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fixed: Option<Errors>,
    /// The physical reduction against `apply`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub physical: Option<Errors>,
    /// Signals for the figure: `apply`'s `f`, the exported filter's, and the physical one's.
    #[serde(skip)]
    pub signals: Signals,
}

/// The signals of one check.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Signals {
    /// `apply`'s feedforward.
    pub apply: Vec<f64>,
    /// The full double filter's.
    pub full: Vec<f64>,
    /// The float header's, for `--float` (with fixed-point taps where `--fixed` is given too).
    pub float: Option<Vec<f64>>,
    /// The fixed-point filter's.
    pub fixed: Option<Vec<f64>>,
    /// The physical reduction's.
    pub physical: Option<Vec<f64>>,
}
