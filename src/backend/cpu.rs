//! The CPU evidence backend: square-root evaluation, rayon across items.
use super::{Evaluation, EvidenceBackend, StatsBank};
use crate::config::KilcConfig;
use crate::error::Result;
use crate::evidence::bank;
use rayon::prelude::*;

/// Rayon-parallel CPU backend (f64).
#[derive(Debug, Default, Clone, Copy)]
pub struct CpuBackend;

/// Evaluate one ratio-form configuration on the CPU (the reference computation).
pub fn evaluate_one(bank: &StatsBank, cfg: &KilcConfig, gradient: bool) -> Result<Evaluation> {
    if gradient {
        bank::evaluate_with_gradient(bank, cfg)
    } else {
        bank::evaluate(bank, cfg)
    }
}

impl EvidenceBackend for CpuBackend {
    fn name(&self) -> String {
        format!("cpu (rayon, {} threads)", rayon::current_num_threads())
    }
    fn precision(&self) -> &'static str {
        "f64"
    }
    fn evaluate_configs(&self, bank: &StatsBank, items: &[KilcConfig], gradients: bool) -> Vec<Result<Evaluation>> {
        items.par_iter().map(|c| evaluate_one(bank, c, gradients)).collect()
    }
}
