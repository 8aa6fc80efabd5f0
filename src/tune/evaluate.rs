//! Candidates scored through any backend, and the ranking of every evaluated one.
use super::candidate::{Candidate, Template};
use crate::backend::{Evaluation, EvidenceBackend, Request, StatsBank};
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};

/// One evaluated candidate with its outcome.
#[derive(Debug, Clone)]
pub struct Ranked {
    /// The candidate.
    pub candidate: Candidate,
    /// Log evidence and profiled gamma, or why it failed.
    pub outcome: std::result::Result<crate::backend::Evaluation, String>,
}

/// Scoring candidates of templates through any backend (the tuner's view of
/// [`EvidenceBackend::evaluate_configs`]).
pub trait CandidateEvaluation {
    /// Evaluate a batch of candidates (profiled noise); one result per candidate, in order.
    fn evaluate(&self, bank: &StatsBank, templates: &[Template], batch: &[Candidate]) -> Vec<Result<Evaluation>> {
        self.evaluate_with(bank, templates, batch, Request::default())
    }
    /// Evaluate a batch of candidates for a request (noise model, gradients).
    fn evaluate_with(&self, bank: &StatsBank, templates: &[Template], batch: &[Candidate], request: Request) -> Vec<Result<Evaluation>>;
}

impl<B: EvidenceBackend + ?Sized> CandidateEvaluation for B {
    fn evaluate_with(&self, bank: &StatsBank, templates: &[Template], batch: &[Candidate], request: Request) -> Vec<Result<Evaluation>> {
        let configs: Vec<Result<KilcConfig>> = batch.iter().map(|c| candidate_config(templates, c)).collect();
        let ok: Vec<KilcConfig> = configs.iter().filter_map(|c| c.as_ref().ok().cloned()).collect();
        let mut scored = self.evaluate_configs(bank, &ok, request).into_iter();
        configs
            .into_iter()
            .map(|c| c.and_then(|_| scored.next().unwrap_or_else(|| Err(KilcError::numerical("backend", "result missing")))))
            .collect()
    }
}

/// The ratio-form configuration of a candidate.
fn candidate_config(templates: &[Template], c: &Candidate) -> Result<KilcConfig> {
    let t = templates
        .get(c.template)
        .ok_or_else(|| KilcError::numerical("tuner", format!("candidate refers to template {} of {}", c.template, templates.len())))?;
    Ok(t.ratio_config(&c.x))
}

/// Evaluate one candidate on the CPU (the reference computation).
pub fn evaluate_one(bank: &StatsBank, templates: &[Template], cand: &Candidate) -> Result<Evaluation> {
    crate::evidence::bank::evaluate(bank, &candidate_config(templates, cand)?)
}

/// Best first; failures last (in their original order).
pub fn sort_ranked(r: &mut [Ranked]) {
    r.sort_by(|a, b| match (&a.outcome, &b.outcome) {
        (Ok(x), Ok(y)) => y.score.total_cmp(&x.score),
        (Ok(_), Err(_)) => std::cmp::Ordering::Less,
        (Err(_), Ok(_)) => std::cmp::Ordering::Greater,
        (Err(_), Err(_)) => std::cmp::Ordering::Equal,
    });
}
