//! The CPU evidence backend: square-root evaluation, rayon across items.
use super::{Evaluation, EvidenceBackend, Request, StatsBank};
use crate::config::KilcConfig;
use crate::error::Result;
use crate::evidence::bank;
use rayon::prelude::*;

/// Rayon-parallel CPU backend (f64).
#[derive(Debug, Default, Clone, Copy)]
pub struct CpuBackend;

/// Evaluate one ratio-form configuration on the CPU (the reference computation).
pub fn evaluate_one(bank: &StatsBank, cfg: &KilcConfig, request: Request) -> Result<Evaluation> {
    bank::evaluate_request(bank, cfg, request)
}

impl EvidenceBackend for CpuBackend {
    fn name(&self) -> String {
        format!("cpu (rayon, {} threads)", rayon::current_num_threads())
    }
    fn precision(&self) -> &'static str {
        "f64"
    }
    fn evaluate_configs(&self, bank: &StatsBank, items: &[KilcConfig], request: Request) -> Vec<Result<Evaluation>> {
        items.par_iter().map(|c| evaluate_one(bank, c, request)).collect()
    }
}
