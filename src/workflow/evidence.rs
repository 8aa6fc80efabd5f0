//! `evidence`: the log marginal likelihood of recorded trials under a configuration.
use super::inputs::{self, DataFiles};
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use std::path::Path;

/// The log evidence of the trials and the size of the problem.
#[derive(Debug, Clone, Copy)]
pub struct EvidenceValue {
    /// Log evidence [nats] (quadratic term refined from the signals).
    pub log_evidence: f64,
    /// Samples over all trials.
    pub n_samples: usize,
    /// Parameters of the configuration.
    pub n_theta: usize,
}

/// The evidence of the trials in `data` under the configuration at `config` (needs gamma > 0).
pub fn evidence(model_path: &Path, data: &DataFiles, config: &Path) -> Result<EvidenceValue> {
    let (model, cl) = inputs::load_stable(model_path)?;
    let cfg = KilcConfig::load(config)?;
    if cfg.gamma <= 0.0 {
        return Err(KilcError::input(
            format!("{}: gamma", config.display()),
            "the evidence needs gamma > 0 (gamma = 0 is least squares)",
        ));
    }
    let trials = inputs::load_trials(data, model_path, &model, &cl, &cfg, config)?;
    let stats = inputs::statistics(&model, &cl, &cfg, &trials)?;
    let signals = inputs::signals(&trials);
    let lp = crate::evidence::refined::log_evidence(&stats, &cl, model.sample_time(), &cfg, &signals)?;
    Ok(EvidenceValue { log_evidence: lp, n_samples: stats.n_samples, n_theta: stats.n_theta() })
}
