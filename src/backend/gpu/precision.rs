//! Precision checks: in f32, the best results of a batch are re-evaluated
//! on the CPU in f64 (see [`super::GpuOptions::verify_top`]).
use super::{GpuBackend, Precision};
use crate::backend::cpu;
use crate::config::KilcConfig;
use crate::error::Result;
use crate::evidence::bank::Request;
use crate::evidence::{Evaluation, StatsBank};

/// Replace the `verify_top` best f32 results by their f64 CPU values.
pub(super) fn verify_f32(gpu: &GpuBackend, bank: &StatsBank, items: &[KilcConfig], request: Request, results: &mut [Result<Evaluation>]) {
    if gpu.precision != Precision::F32 || gpu.verify_top == 0 {
        return;
    }
    let mut order: Vec<(usize, f64)> =
        results.iter().enumerate().filter_map(|(i, r)| r.as_ref().ok().map(|e| (i, e.log_evidence))).collect();
    order.sort_by(|a, b| b.1.total_cmp(&a.1));
    for &(i, _) in order.iter().take(gpu.verify_top) {
        results[i] = cpu::evaluate_one(bank, &items[i], request);
    }
}
