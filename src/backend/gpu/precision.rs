//! The f32 rule: where f32 is used, and what is done where it is not.
//!
//! An adapter without `SHADER_F64` (or a backend forced to f32) evaluates in
//! f32 only those structures whose statistics satisfy
//!
//! `(p + 1) * u32 * cond(R_Phi) <= F32_BOUND`,
//!
//! and whose stored numbers lie within [`F32_RANGE`] (so the cast to f32
//! neither overflows nor flushes them to zero),
//! with `u32 = 2^-24` the unit roundoff of f32 and `cond(R_Phi)` the 2-norm
//! condition number of the normalised factor (columns of `Phi` equilibrated
//! to unit rms, which is how the statistics are stored). Householder
//! triangularisation is backward stable, so under this condition every pivot
//! of the per-candidate factor is computed to a relative error of the order
//! of [`F32_BOUND`]; the f32 log evidences are screening values of that
//! accuracy, never final answers. Every candidate of a structure that fails
//! the rule is evaluated on the CPU in f64, and the [`super::GpuOptions::verify_top`]
//! best f32 results of each batch are re-evaluated on the CPU in f64.
//! [`crate::evidence::Evaluation::precision`] says which arithmetic each
//! value came from (the `precision` column of `candidates.csv`).
//!
//! The printer's regressor (condition number near 1e16) fails the rule by
//! far, so on the printer an f32 adapter computes every value in f64 on the CPU.
use super::{GpuBackend, Precision};
use crate::backend::cpu;
use crate::config::KilcConfig;
use crate::error::Result;
use crate::evidence::bank::Request;
use crate::evidence::{Evaluation, Prepared, StatsBank};

/// Unit roundoff of f32.
pub const UNIT_ROUNDOFF_F32: f64 = (f32::EPSILON as f64) / 2.0;

/// The relative accuracy of the pivots that f32 must reach for a structure to be evaluated in f32.
pub const F32_BOUND: f64 = 1e-3;

/// The 2-norm condition number of the normalised `R_Phi` of `prep`
/// (infinite where it is singular or the singular values cannot be computed).
pub fn condition_number(prep: &Prepared) -> f64 {
    let (k, p) = (prep.k, prep.p);
    if p == 0 {
        return 1.0;
    }
    let r = faer::Mat::from_fn(k, p, |i, j| if i <= j { prep.r[j * k + i] } else { 0.0 });
    match r.singular_values() {
        Ok(s) => {
            let max = s.iter().copied().fold(0.0f64, f64::max);
            let min = if k >= p { s.iter().copied().fold(f64::INFINITY, f64::min) } else { 0.0 };
            if min > 0.0 && max.is_finite() {
                max / min
            } else {
                f64::INFINITY
            }
        }
        Err(_) => f64::INFINITY,
    }
}

/// The bound of the rule for `prep`: `(p + 1) u32 cond(R_Phi)`.
pub fn f32_error_bound(prep: &Prepared) -> f64 {
    (prep.p as f64 + 1.0) * UNIT_ROUNDOFF_F32 * condition_number(prep)
}

/// Magnitudes the statistics may span in f32 (well inside its range, so that
/// products with kernel factors neither overflow nor flush to zero).
pub const F32_RANGE: (f64, f64) = (1e-30, 1e30);

/// Whether every stored number of `prep` (factor, row scales, data scale) is
/// zero or within [`F32_RANGE`] in magnitude.
pub fn f32_range_holds(prep: &Prepared) -> bool {
    prep.r.iter().chain(&prep.row_scale).chain(std::iter::once(&prep.y_scale)).all(|&x| {
        let a = x.abs();
        a == 0.0 || (a >= F32_RANGE.0 && a <= F32_RANGE.1)
    })
}

/// Whether f32 may evaluate candidates on `prep`: the numbers fit
/// ([`f32_range_holds`]) and [`f32_error_bound`] is within [`F32_BOUND`].
pub fn f32_holds(prep: &Prepared) -> bool {
    f32_range_holds(prep) && f32_error_bound(prep) <= F32_BOUND
}

/// Replace the `verify_top` best f32 results by their f64 CPU values.
pub(super) fn verify_f32(gpu: &GpuBackend, bank: &StatsBank, items: &[KilcConfig], request: Request, results: &mut [Result<Evaluation>]) {
    if gpu.precision != Precision::F32 || gpu.verify_top == 0 {
        return;
    }
    let mut order: Vec<(usize, f64)> =
        results.iter().enumerate().filter_map(|(i, r)| r.as_ref().ok().filter(|e| e.precision == "f32").map(|e| (i, e.score))).collect();
    order.sort_by(|a, b| b.1.total_cmp(&a.1));
    for &(i, _) in order.iter().take(gpu.verify_top) {
        results[i] = cpu::evaluate_one(bank, &items[i], request);
    }
}
