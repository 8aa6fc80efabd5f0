//! `evidence`: the log marginal likelihood of recorded trials under a configuration.
use super::inputs::{self, DataFiles};
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::evidence::{criteria, Criteria, Statistics, TrialSignals};
use crate::model::ClosedLoop;
use std::path::Path;

/// The log evidence of the trials, the criteria beside it and the size of the problem.
#[derive(Debug, Clone)]
pub struct EvidenceValue {
    /// Residual, `tr H`, GCV, SURE (and trial CV with two or more trials); see docs/criteria.md.
    pub criteria: Criteria,
    /// Log evidence \[nats\] (quadratic term refined from the signals).
    pub log_evidence: f64,
    /// Samples over all trials.
    pub n_samples: usize,
    /// Parameters of the configuration.
    pub n_theta: usize,
}

/// The evidence of the trials in `data` under the configuration at `config`
/// (needs gamma > 0), with the criteria; SURE's `sigma^2` is `noise_variance`
/// or the configuration's `gamma`.
pub fn evidence(model_path: &Path, data: &DataFiles, config: &Path, noise_variance: Option<f64>) -> Result<EvidenceValue> {
    if let Some(s2) = noise_variance {
        if !(s2.is_finite() && s2 >= 0.0) {
            return Err(KilcError::input("--noise-variance", format!("must be finite and >= 0, got {s2}")));
        }
    }
    let (model, cl) = inputs::load_stable(model_path)?;
    let cfg = KilcConfig::load(config)?;
    if cfg.gamma <= 0.0 {
        return Err(KilcError::input(format!("{}: gamma", config.display()), "the evidence needs gamma > 0 (gamma = 0 is least squares)"));
    }
    let trials = inputs::load_trials(data, model_path, &model, &cl, &cfg, config)?;
    // The same recording twice doubles its weight: said (the same file twice is refused).
    super::warm::warn_repeated_trials(&trials, super::say::Say::ALL);
    let stats = inputs::statistics(&model, &cl, &cfg, &trials)?;
    let signals = inputs::signals(&trials);
    let lp = crate::evidence::refined::log_evidence(&stats, &cl, model.sample_time(), &cfg, &signals)?;
    let criteria = evidence_criteria(&cl, model.sample_time(), &cfg, &stats, &signals, noise_variance)?;
    Ok(EvidenceValue { criteria, log_evidence: lp, n_samples: stats.n_samples, n_theta: stats.n_theta() })
}

/// Residual, `tr H`, GCV and SURE of `cfg` on `stats` (the statistics of all
/// `signals`); with two or more trials also the leave-one-trial-out error,
/// from each trial's own statistics.
pub fn evidence_criteria(
    cl: &ClosedLoop,
    ts: f64,
    cfg: &KilcConfig,
    stats: &Statistics,
    signals: &[TrialSignals],
    noise_variance: Option<f64>,
) -> Result<Criteria> {
    let mut c = criteria::criteria(stats, cfg, noise_variance)?;
    if signals.len() >= 2 {
        let per_trial =
            signals.iter().map(|s| Statistics::from_trials(cl, ts, &cfg.basis(), std::slice::from_ref(s))).collect::<Result<Vec<_>>>()?;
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
