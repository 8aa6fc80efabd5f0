//! Evidence backends: one trait, a batch of candidates in, log evidences out.
//!
//! The CPU backend ([`cpu`]) is the reference; every other backend is tested
//! against it.

pub mod cpu;
pub mod gpu;

use crate::error::Result;
use crate::evidence::Prepared;
use crate::kernel::FirLayout;
use crate::tune::candidate::{Candidate, Template};
use std::collections::HashMap;

/// Statistics prepared for every FIR structure of a search.
#[derive(Debug, Clone)]
pub struct StatsBank {
    /// Prepared statistics per FIR layout.
    pub by_layout: HashMap<(usize, usize), Prepared>,
}

impl StatsBank {
    /// The statistics of a layout.
    pub fn get(&self, layout: FirLayout) -> Option<&Prepared> {
        self.by_layout.get(&(layout.n_ac, layout.n_c))
    }
}

/// The value of one evaluated candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Log evidence at the profiled noise level.
    pub log_evidence: f64,
    /// Profiled noise variance in the user's units.
    pub gamma: f64,
}

/// Evaluates batches of candidates (profiled log evidence).
pub trait EvidenceBackend: Send + Sync {
    /// Human-readable name (`cpu (rayon, 2 threads)`, an adapter name).
    fn name(&self) -> String;
    /// Arithmetic precision (`f64`).
    fn precision(&self) -> &'static str;
    /// Evaluate a batch; one result per candidate, in order.
    fn evaluate(&self, bank: &StatsBank, templates: &[Template], batch: &[Candidate]) -> Vec<Result<Evaluation>>;
}
