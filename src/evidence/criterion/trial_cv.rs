//! Leave-one-trial-out cross-validation: `-(N/2) ln(CV / N)` is maximised,
//! scored on the folds kept beside each structure's statistics.
use super::{Criterion, Objective, Rule};
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::evidence::bank::{evaluate_on, Evaluation, Noise, StatsBank};
use crate::evidence::Prepared;

/// Trial CV's rule.
pub struct TrialCvRule;

impl Rule for TrialCvRule {
    fn criterion(&self) -> Criterion {
        Criterion::TrialCv
    }
    fn objective(&self, _noise: Noise, _sigma2: Option<f64>) -> Result<Objective> {
        Ok(Objective::TrialCv)
    }
    fn score_on(&self, prepared: &Prepared, cfg: &KilcConfig, _objective: Objective, gradient: bool) -> Result<Evaluation> {
        crate::evidence::trial_cv::score_on(prepared, cfg, gradient)
    }
    fn needs_folds(&self) -> bool {
        true
    }
    /// Trial CV's evaluations carry `gamma = CV / N`; the answer takes the
    /// profiled `gamma*` at its ratios, as GCV's and SURE's do.
    fn answer_gamma(&self, bank: &StatsBank, ratio: &KilcConfig, _gamma: f64) -> Result<f64> {
        Ok(evaluate_on(bank.for_config(ratio)?, ratio)?.gamma)
    }
    fn record(&self, best: &mut KilcConfig, bank: &StatsBank, ratio: &KilcConfig, _objective: Objective, _score: f64) -> Result<()> {
        let prepared = bank.for_config(ratio)?;
        let folds = prepared
            .folds
            .as_deref()
            .ok_or_else(|| KilcError::numerical("trial cross-validation", "the answer's structure has no folds"))?;
        best.log_evidence = Some(evaluate_on(prepared, ratio)?.score);
        best.criterion_value = Some(folds.cv(ratio)?);
        Ok(())
    }
}
