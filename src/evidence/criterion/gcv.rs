//! Generalised cross-validation: `-N/2 ln GCV` is maximised; needs no noise variance.
use super::{Criterion, Objective, Rule};
use crate::config::KilcConfig;
use crate::error::Result;
use crate::evidence::bank::{evaluate_on, Evaluation, Noise, StatsBank};
use crate::evidence::{criteria, Prepared};

/// GCV's rule.
pub struct GcvRule;

impl Rule for GcvRule {
    fn criterion(&self) -> Criterion {
        Criterion::Gcv
    }
    fn objective(&self, _noise: Noise, _sigma2: Option<f64>) -> Result<Objective> {
        Ok(Objective::Gcv)
    }
    fn score_on(&self, prepared: &Prepared, cfg: &KilcConfig, _objective: Objective, gradient: bool) -> Result<Evaluation> {
        criteria::score_on(prepared, cfg, None, gradient)
    }
    fn record(&self, best: &mut KilcConfig, bank: &StatsBank, ratio: &KilcConfig, _objective: Objective, _score: f64) -> Result<()> {
        let prepared = bank.for_config(ratio)?;
        let evidence = evaluate_on(prepared, ratio)?;
        let c = criteria::criteria_on(prepared, best, best.gamma)?;
        best.log_evidence = Some(evidence.score);
        best.criterion_value = Some(c.gcv);
        Ok(())
    }
}
