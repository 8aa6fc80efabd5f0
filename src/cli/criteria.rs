//! The criteria beside the evidence that `kilc-tune evidence` prints
//! (`"criteria"` in its JSON; see docs/criteria.md).
use crate::config::KilcConfig;
use crate::evidence::{criteria, Criteria, Statistics, TrialSignals};
use crate::model::ClosedLoop;
use crate::KilcError;
use anyhow::Result;

/// Residual, `tr H`, GCV and SURE of `cfg` on `stats` (the statistics of all
/// `signals`), with SURE's `sigma^2` from `--noise-variance` or the
/// configuration's `gamma`; with two or more trials also the
/// leave-one-trial-out error, from each trial's own statistics.
pub fn evidence_criteria(
    cl: &ClosedLoop,
    ts: f64,
    cfg: &KilcConfig,
    stats: &Statistics,
    signals: &[TrialSignals],
    noise_variance: Option<f64>,
) -> Result<Criteria> {
    if let Some(s2) = noise_variance {
        if !(s2.is_finite() && s2 >= 0.0) {
            return Err(KilcError::input("--noise-variance", format!("must be finite and >= 0, got {s2}")).into());
        }
    }
    let mut c = criteria::criteria(stats, cfg, noise_variance)?;
    if signals.len() >= 2 {
        let per_trial = signals
            .iter()
            .map(|s| Statistics::from_trials(cl, ts, &cfg.basis(), std::slice::from_ref(s)))
            .collect::<crate::Result<Vec<_>>>()?;
        c.trial_cv = Some(criteria::trial_cv(&per_trial, cfg)?);
    }
    Ok(c)
}

/// The criteria as one line of text (after the evidence line).
pub fn summary_line(c: &Criteria) -> String {
    let mut line = format!(
        "criteria: residual {:.9e}, tr H {:.6}, GCV {:.9e}, SURE {:.9e} (sigma^2 {:e})",
        c.residual, c.trace_hat, c.gcv, c.sure, c.sigma2
    );
    if let Some(cv) = c.trial_cv {
        line.push_str(&format!(", trial CV {cv:.9e}"));
    }
    line
}
