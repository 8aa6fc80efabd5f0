//! The evidence: the log marginal likelihood, with `gamma` as the space's noise model says.
use super::{Criterion, Objective, Rule};
use crate::config::KilcConfig;
use crate::error::Result;
use crate::evidence::bank::{evaluate_noise_on, evaluate_with_gradient_noise_on, Evaluation, Noise, StatsBank};
use crate::evidence::Prepared;

/// The evidence's rule.
pub struct EvidenceRule;

impl Rule for EvidenceRule {
    fn criterion(&self) -> Criterion {
        Criterion::Evidence
    }
    fn objective(&self, noise: Noise, _sigma2: Option<f64>) -> Result<Objective> {
        Ok(Objective::Evidence(noise))
    }
    fn score_on(&self, prepared: &Prepared, cfg: &KilcConfig, objective: Objective, gradient: bool) -> Result<Evaluation> {
        let noise = objective.noise().unwrap_or_default();
        if gradient {
            evaluate_with_gradient_noise_on(prepared, cfg, noise)
        } else {
            evaluate_noise_on(prepared, cfg, noise)
        }
    }
    fn takes_gamma(&self) -> bool {
        true
    }
    fn is_evidence(&self) -> bool {
        true
    }
    fn record(&self, best: &mut KilcConfig, _bank: &StatsBank, _ratio: &KilcConfig, _objective: Objective, score: f64) -> Result<()> {
        best.log_evidence = Some(score);
        best.criterion_value = Some(score);
        Ok(())
    }
    fn hessian_warning(&self) -> String {
        "the Hessian of the log evidence at the optimum is not negative definite: the optimum is a ridge or a saddle, and there is no Laplace region".into()
    }
}
