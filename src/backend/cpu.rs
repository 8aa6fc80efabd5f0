//! The CPU evidence backend: square-root evaluation, rayon across candidates.
use super::{Evaluation, EvidenceBackend, StatsBank};
use crate::error::{KilcError, Result};
use crate::evidence::PriorFactor;
use crate::tune::candidate::{Candidate, Template};
use rayon::prelude::*;

/// Rayon-parallel CPU backend (f64).
#[derive(Debug, Default, Clone, Copy)]
pub struct CpuBackend;

/// Evaluate one candidate on the CPU (the reference computation).
pub fn evaluate_one(bank: &StatsBank, templates: &[Template], cand: &Candidate) -> Result<Evaluation> {
    let t = &templates[cand.template];
    let prepared = bank
        .get(t.layout)
        .ok_or_else(|| KilcError::numerical("tuner", format!("no statistics for n_ac {} n_c {}", t.layout.n_ac, t.layout.n_c)))?;
    let cfg = t.ratio_config(&cand.x);
    let prior = PriorFactor::from_config(&cfg)?;
    let p = prepared.profiled(&prior.w, prior.upper_triangular)?;
    Ok(Evaluation { log_evidence: p.log_evidence, gamma: p.gamma })
}

impl EvidenceBackend for CpuBackend {
    fn name(&self) -> String {
        format!("cpu (rayon, {} threads)", rayon::current_num_threads())
    }
    fn precision(&self) -> &'static str {
        "f64"
    }
    fn evaluate(&self, bank: &StatsBank, templates: &[Template], batch: &[Candidate]) -> Vec<Result<Evaluation>> {
        batch.par_iter().map(|c| evaluate_one(bank, templates, c)).collect()
    }
}
