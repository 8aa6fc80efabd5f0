//! Fixed-point taps (`--fixed Q15|Q31`): every coefficient of the filter as an
//! integer of the format, with one power-of-two scale chosen from the largest
//! FIR tap (from the largest nonlinear gain where there is no FIR part).
use super::filter::{Coefficients, Filter};
use crate::error::{KilcError, Result};

/// A fixed-point format of the taps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QFormat {
    /// 16-bit taps, 15 fraction bits (`int16_t`).
    Q15,
    /// 32-bit taps, 31 fraction bits (`int32_t`).
    Q31,
}

impl QFormat {
    /// Parse `Q15` or `Q31` (any case); `what` names the option in errors.
    pub fn parse(text: &str, what: &str) -> Result<Self> {
        match text.to_ascii_uppercase().as_str() {
            "Q15" => Ok(QFormat::Q15),
            "Q31" => Ok(QFormat::Q31),
            _ => Err(KilcError::input(what, format!("unknown fixed-point format '{}' (expected Q15 or Q31)", crate::text::one_line(text)))),
        }
    }
    /// Fraction bits.
    pub fn bits(self) -> i32 {
        match self {
            QFormat::Q15 => 15,
            QFormat::Q31 => 31,
        }
    }
    /// Largest integer a coefficient may take (`2^bits - 1`; the range is symmetric).
    pub fn max_int(self) -> f64 {
        2f64.powi(self.bits()) - 1.0
    }
    /// The name, `Q15` or `Q31`.
    pub fn name(self) -> &'static str {
        match self {
            QFormat::Q15 => "Q15",
            QFormat::Q31 => "Q31",
        }
    }
    /// The C integer type of its taps.
    pub fn c_type(self) -> &'static str {
        match self {
            QFormat::Q15 => "int16_t",
            QFormat::Q31 => "int32_t",
        }
    }
}

/// Quantised coefficients: `coefficient ~= q * lsb`.
#[derive(Debug, Clone, PartialEq)]
pub struct Quantised {
    /// The format.
    pub format: QFormat,
    /// Value of one integer step, `2^(e - bits)`: the largest tap lies in `[-2^e, 2^e)`.
    pub lsb: f64,
    /// Integer FIR taps, time order.
    pub taps: Vec<i64>,
    /// Integer nonlinear gains, theta order.
    pub gains: Vec<i64>,
}

impl Quantised {
    /// The coefficients the modelled filter multiplies with.
    pub fn coefficients(&self) -> Coefficients {
        Coefficients {
            taps: self.taps.iter().map(|&q| q as f64).collect(),
            gains: self.gains.iter().map(|&q| q as f64).collect(),
            scale: Some(self.lsb),
        }
    }
}

/// The smallest scale `2^(e - bits)` at which `largest` rounds into the format.
fn lsb_for(largest: f64, format: QFormat) -> Option<f64> {
    let bits = format.bits();
    if largest == 0.0 {
        return Some(2f64.powi(-bits));
    }
    let fits = |e: i32| {
        let lsb = 2f64.powi(e - bits);
        lsb.is_finite() && lsb > 0.0 && (largest / lsb).round() <= format.max_int()
    };
    let mut e = largest.log2().ceil() as i32;
    let mut tries = 0;
    while !fits(e) && tries < 4 {
        e += 1;
        tries += 1;
    }
    if !fits(e) {
        return None;
    }
    while fits(e - 1) {
        e -= 1;
    }
    Some(2f64.powi(e - bits))
}

/// Quantise the filter's taps and gains; `origin` names the posterior in errors.
/// A coefficient whose integer does not fit the format at the common scale is an error.
pub fn quantise(filter: &Filter, format: QFormat, origin: &str) -> Result<Quantised> {
    let abs_max = |v: &mut dyn Iterator<Item = f64>| v.fold(0.0f64, |a, x| a.max(x.abs()));
    let largest_tap = abs_max(&mut filter.taps.iter().copied());
    let (largest, from) = if largest_tap > 0.0 {
        (largest_tap, "the largest FIR tap")
    } else {
        (abs_max(&mut filter.nonlinear.iter().map(|g| g.1)), "the largest nonlinear gain")
    };
    let lsb = lsb_for(largest, format).ok_or_else(|| {
        KilcError::input(
            format!("{origin}: theta"),
            format!("{from} {largest:e} has no {} scale within the range of a double", format.name()),
        )
    })?;
    let n_fir = filter.taps.len();
    let to_int = |k: usize, name: String, v: f64| -> Result<i64> {
        let q = (v / lsb).round();
        if q.is_nan() || q.abs() > format.max_int() {
            return Err(KilcError::input(
                format!("{origin}: theta[{k}]"),
                format!(
                    "{name} = {v:e} overflows {} at the common scale {lsb:e} per step set by {from} ({largest:e}); \
                     a fixed-point filter with one scale cannot hold it (export without --fixed)",
                    format.name()
                ),
            ));
        }
        Ok(q as i64)
    };
    let taps = filter.taps.iter().enumerate().map(|(i, &v)| to_int(i, filter.tap_name(i), v)).collect::<Result<Vec<_>>>()?;
    let gains =
        filter.nonlinear.iter().enumerate().map(|(j, &(nl, g))| to_int(n_fir + j, nl.name().to_string(), g)).collect::<Result<Vec<_>>>()?;
    Ok(Quantised { format, lsb, taps, gains })
}
