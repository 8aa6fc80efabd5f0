//! SURE (Mallows' C_p) at a fixed noise variance: `-SURE / (2 sigma2)` is
//! maximised; `sigma2` is the space's `noise_variance`, or the `gamma` of the
//! evidence optimum, found first.
use super::{Criterion, Objective, Rule};
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::evidence::bank::{evaluate_on, Evaluation, Noise, StatsBank};
use crate::evidence::{criteria, Prepared};

/// SURE's rule.
pub struct SureRule;

impl Rule for SureRule {
    fn criterion(&self) -> Criterion {
        Criterion::Sure
    }
    fn objective(&self, _noise: Noise, sigma2: Option<f64>) -> Result<Objective> {
        match sigma2 {
            Some(sigma2) => Ok(Objective::Sure { sigma2 }),
            None => Err(KilcError::input(
                "noise_variance",
                "SURE needs a noise variance: set noise_variance, or let the tuner take the evidence optimum's gamma",
            )),
        }
    }
    fn score_on(&self, prepared: &Prepared, cfg: &KilcConfig, objective: Objective, gradient: bool) -> Result<Evaluation> {
        let sigma2 = objective.sure_sigma2().ok_or_else(|| KilcError::numerical("SURE", "an objective without a noise variance"))?;
        criteria::score_on(prepared, cfg, Some(sigma2), gradient)
    }
    fn needs_evidence_first(&self, noise_variance: Option<f64>) -> bool {
        noise_variance.is_none()
    }
    fn takes_noise_variance(&self) -> bool {
        true
    }
    fn record(&self, best: &mut KilcConfig, bank: &StatsBank, ratio: &KilcConfig, objective: Objective, _score: f64) -> Result<()> {
        let prepared = bank.for_config(ratio)?;
        let sigma2 = objective.sure_sigma2().unwrap_or(best.gamma);
        let evidence = evaluate_on(prepared, ratio)?;
        let c = criteria::criteria_on(prepared, best, sigma2)?;
        best.log_evidence = Some(evidence.score);
        best.criterion_value = Some(c.sure);
        best.noise_variance = Some(sigma2);
        Ok(())
    }
}
