//! The posterior file (`learn --posterior P.json`, `tune`'s `DIR/posterior.json`):
//! everything needed to compute the learned feedforward on any reference later,
//! without the model or the data.
//!
//! ```json
//! {"format": "kilc-posterior", "version": 1,
//!  "config": {...the configuration JSON...},
//!  "sample_time": 0.001,
//!  "parameters": ["tau=-100", ..., "coulomb"],
//!  "theta": [...], "theta_std": [...],
//!  "cov_factor": [[...], ...],
//!  "log_evidence": 7710.2,
//!  "data": {"trials": 1, "samples": 1200, "samples_per_trial": [1200], "files": ["trial.csv"]},
//!  "reference": [0.0, ...]}
//! ```
//!
//! `reference` (optional) is the reference `r` of the last trial learned from,
//! the recorded reference that `kilc-tune export` validates its filter on;
//! files written before it existed lack it and stay valid.
//!
//! `cov_factor` is `V` (`n_theta` rows of `m` entries each) with
//! `Cov(theta) = V V^T`, so the standard deviation of `f = Psi(r) theta` is the
//! row norm of `Psi(r) V` (exact, and cheap for a low-rank kernel). `theta_std`
//! is informational (`apply` uses `cov_factor`). theta order: FIR taps
//! `tau = -n_ac..n_c`, then the nonlinear columns.
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::evidence::Posterior;
use faer::Mat;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The value of the `format` field.
pub const FORMAT: &str = "kilc-posterior";
/// The schema version written and accepted.
pub const VERSION: u32 = 1;

/// What identifies the data a posterior was learned from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataIdentity {
    /// Number of trials.
    pub trials: usize,
    /// Total samples over all trials.
    pub samples: usize,
    /// Samples of each trial, in the order given.
    pub samples_per_trial: Vec<usize>,
    /// The trial files (as named on the command line), when known.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub files: Vec<String>,
}

/// A self-contained posterior of theta (see the module documentation for the schema).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PosteriorFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// The configuration the posterior was computed with.
    pub config: KilcConfig,
    /// Sample time in seconds (the finite differences of the nonlinear columns use it).
    pub sample_time: f64,
    /// Parameter names in theta order (informational).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub parameters: Vec<String>,
    /// Posterior mean of theta.
    pub theta: Vec<f64>,
    /// Posterior standard deviation of each parameter (informational).
    pub theta_std: Vec<f64>,
    /// `V`, `n_theta` rows of `m` entries: `Cov(theta) = V V^T`.
    pub cov_factor: Vec<Vec<f64>>,
    /// Log evidence of the data (absent for `gamma = 0`, least squares).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_evidence: Option<f64>,
    /// The data it was learned from.
    pub data: DataIdentity,
    /// The reference `r` of the last trial learned from (optional; `export` validates on it).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub reference: Vec<f64>,
    /// A digest of the rest of the file, written by kilc: a file whose content
    /// no longer matches it (edited or damaged) is refused; absent in older files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub digest: Option<String>,
}

impl PosteriorFile {
    /// The file for a computed posterior.
    pub fn from_posterior(post: &Posterior, sample_time: f64, data: DataIdentity) -> Self {
        let v = &post.cov_factor;
        PosteriorFile {
            format: FORMAT.to_string(),
            version: VERSION,
            config: post.config.clone(),
            sample_time,
            parameters: post.config.basis().parameter_names(),
            theta: post.theta.clone(),
            theta_std: post.theta_std.clone(),
            cov_factor: (0..v.nrows()).map(|i| (0..v.ncols()).map(|j| v[(i, j)]).collect()).collect(),
            log_evidence: post.log_evidence,
            data,
            reference: Vec::new(),
            digest: None,
        }
    }

    /// The same file carrying the recorded reference `r` (the last trial's).
    pub fn with_reference(mut self, r: &[f64]) -> Self {
        self.reference = r.to_vec();
        self
    }

    /// The posterior it describes (for [`Posterior::feedforward`]); meaningful for
    /// a file that passed [`PosteriorFile::validate`] (as [`PosteriorFile::load`] does).
    pub fn to_posterior(&self) -> Posterior {
        let m = self.cov_factor.first().map_or(0, |r| r.len());
        Posterior {
            theta: self.theta.clone(),
            theta_std: self.theta_std.clone(),
            log_evidence: self.log_evidence,
            cov_factor: Mat::from_fn(self.cov_factor.len(), m, |i, j| self.cov_factor[i].get(j).copied().unwrap_or(0.0)),
            config: self.config.clone(),
        }
    }

    /// Pretty JSON text (floats round-trip exactly).
    pub fn to_json(&self) -> String {
        let file = Self { digest: Some(self.content_digest()), ..self.clone() };
        serde_json::to_string_pretty(&file).unwrap_or_default()
    }

    /// The digest of everything but the `digest` field (FNV-1a of its compact JSON).
    pub fn content_digest(&self) -> String {
        let text = serde_json::to_string(&Self { digest: None, ..self.clone() }).unwrap_or_default();
        crate::text::digest(text.as_bytes())
    }

    /// Parse and validate JSON text; `origin` names the file in errors.
    pub fn from_json_str(text: &str, origin: &str) -> Result<Self> {
        crate::io::json_file(text, origin)
    }

    /// Read and validate a posterior file.
    pub fn load(path: &Path) -> Result<Self> {
        crate::io::load_json(path)
    }

    /// Check what the types cannot: format, sizes, finiteness. Errors name the field.
    pub fn validate(&self) -> Result<()> {
        if self.format != FORMAT {
            return Err(KilcError::input("format", format!("expected \"{FORMAT}\", found \"{}\"", crate::text::one_line(&self.format))));
        }
        if self.version != VERSION {
            return Err(KilcError::input(
                "version",
                format!("version {} is not supported (this kilc reads version {VERSION})", self.version),
            ));
        }
        self.config.validate().map_err(|e| e.at("config"))?;
        if !(self.sample_time.is_finite() && self.sample_time > 0.0) {
            return Err(KilcError::input("sample_time", format!("must be finite and > 0, got {}", self.sample_time)));
        }
        let p = self.config.basis().n_theta();
        let finite = |name: &str, v: &[f64]| -> Result<()> {
            match v.iter().position(|x| !x.is_finite()) {
                Some(i) => Err(KilcError::input(format!("{name}[{i}]"), format!("{} is not finite", v[i]))),
                None => Ok(()),
            }
        };
        if self.theta.len() != p {
            return Err(KilcError::input("theta", format!("has {} entries, the configuration has {p} parameters", self.theta.len())));
        }
        finite("theta", &self.theta)?;
        if self.theta_std.len() != p {
            return Err(KilcError::input(
                "theta_std",
                format!("has {} entries, the configuration has {p} parameters", self.theta_std.len()),
            ));
        }
        finite("theta_std", &self.theta_std)?;
        if let Some(i) = self.theta_std.iter().position(|&x| x < 0.0) {
            return Err(KilcError::input(
                format!("theta_std[{i}]"),
                format!("{} is negative (a standard deviation is >= 0)", self.theta_std[i]),
            ));
        }
        if !self.parameters.is_empty() && self.parameters.len() != p {
            return Err(KilcError::input(
                "parameters",
                format!("has {} names, the configuration has {p} parameters", self.parameters.len()),
            ));
        }
        if self.cov_factor.len() != p {
            return Err(KilcError::input(
                "cov_factor",
                format!("has {} rows, the configuration has {p} parameters", self.cov_factor.len()),
            ));
        }
        let m = self.cov_factor.first().map_or(0, |r| r.len());
        if m == 0 {
            return Err(KilcError::input("cov_factor[0]", "rows must not be empty"));
        }
        // The factor `V = W T^-1` has one column per column of the configuration's prior factor `W`.
        let rank = crate::evidence::PriorFactor::from_config(&self.config).map_err(|e| e.at("config"))?.w.ncols();
        if m != rank {
            return Err(KilcError::input(
                "cov_factor[0]",
                format!("has {m} entries, the configuration's prior factor has {rank} columns (the rank of its kernel)"),
            ));
        }
        for (i, row) in self.cov_factor.iter().enumerate() {
            if row.len() != m {
                return Err(KilcError::input(format!("cov_factor[{i}]"), format!("has {} entries, row 0 has {m}", row.len())));
            }
            finite(&format!("cov_factor[{i}]"), row)?;
        }
        if let Some(lp) = self.log_evidence {
            if !lp.is_finite() {
                return Err(KilcError::input("log_evidence", format!("{lp} is not finite")));
            }
        }
        finite("reference", &self.reference)?;
        let d = &self.data;
        if d.trials == 0 || d.samples == 0 {
            return Err(KilcError::input("data", "trials and samples must be at least 1"));
        }
        if d.samples_per_trial.len() != d.trials || d.samples_per_trial.iter().sum::<usize>() != d.samples {
            return Err(KilcError::input(
                "data.samples_per_trial",
                format!("must list {} trial lengths adding up to {} samples", d.trials, d.samples),
            ));
        }
        Ok(())
    }

    /// The feedforward `f = Psi(r) theta` on reference `r` and its posterior
    /// standard deviation (same basis and edge handling as `learn`).
    ///
    /// # Panics
    /// If `theta` does not match the configuration's parameter count, which
    /// [`PosteriorFile::validate`] refuses (files read by [`PosteriorFile::load`]
    /// are validated).
    pub fn feedforward(&self, r: &[f64]) -> (Vec<f64>, Vec<f64>) {
        self.to_posterior().feedforward(r, self.sample_time)
    }
}

impl crate::io::JsonFile for PosteriorFile {
    fn check(&self) -> Result<()> {
        self.validate()
    }
    fn digests(&self) -> Option<(&str, String)> {
        self.digest.as_deref().map(|d| (d, self.content_digest()))
    }
}
