//! The statistics file (`tune`'s `DIR/statistics.json`): the square-root
//! sufficient statistics of the trials a tune used, so that a later tune adds
//! new trials to them (`tune --accumulate DIR/statistics.json --data NEW.csv`)
//! by a square-root update, [`Statistics::combine`] (the stored factor stacked
//! over the new trials' factor and re-triangularised), without the earlier
//! signals.
//!
//! ```json
//! {"format": "kilc-statistics", "version": 1, "sample_time": 0.001,
//!  "n_ac": 100, "n_c": 100, "nonlinear": ["coulomb"],
//!  "n_samples": 2400, "samples_per_trial": [1200, 1200], "files": ["t1.csv", "t2.csv"],
//!  "trial_digests": ["9f0c...", "41aa..."],
//!  "col_scale": [...], "y_scale": 0.05,
//!  "factor": [[...row 0 from column 0...], [...row 1 from column 1...], ...],
//!  "sp_head": [...]}
//! ```
//!
//! `factor` is the upper-triangular `R` of the QR of the column-scaled
//! `[Phi Y]` (`Phi` of the search space's largest structure, `Y` last), row `i`
//! holding its entries from column `i` on; `col_scale` and `y_scale` are the
//! scales `D`, `s` (`[Phi Y] = Q R diag(D, s)`). `sp_head` is the first samples
//! of the impulse response of `SP` of the model the statistics were built with:
//! a later tune refuses statistics of another model. This is a separate file,
//! not part of `posterior.json`, because re-tuning needs the largest structure
//! of the search space while a posterior is for the chosen one (and `apply`
//! needs no statistics).
use crate::basis::{Basis, Nonlinear};
use crate::error::{KilcError, Result};
use crate::evidence::Statistics;
use crate::kernel::FirLayout;
use faer::Mat;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The value of the `format` field.
pub const FORMAT: &str = "kilc-statistics";
/// The schema version written and accepted.
pub const VERSION: u32 = 1;
/// Samples of the impulse response of `SP` kept to identify the model.
pub const SP_HEAD: usize = 64;

/// Stored square-root statistics (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StatisticsFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// Sample time in seconds.
    pub sample_time: f64,
    /// Anti-causal FIR taps of the structure (0 for none).
    pub n_ac: usize,
    /// Causal FIR taps of the structure.
    pub n_c: usize,
    /// Whether the structure has an FIR block.
    #[serde(default = "yes")]
    pub fir: bool,
    /// Nonlinear columns, in order.
    pub nonlinear: Vec<Nonlinear>,
    /// Total samples.
    pub n_samples: usize,
    /// Samples of each trial.
    pub samples_per_trial: Vec<usize>,
    /// Trial files, when known.
    #[serde(default)]
    pub files: Vec<String>,
    /// A digest of each trial's samples (`r`, `e`, `f`), in trial order, so that a
    /// later `--accumulate` notices a recording added twice; absent in older files.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub trial_digests: Vec<String>,
    /// Column scales `D`.
    pub col_scale: Vec<f64>,
    /// Scale `s` of `Y`.
    pub y_scale: f64,
    /// Rows of the upper-triangular factor, row `i` from column `i`.
    pub factor: Vec<Vec<f64>>,
    /// First samples of the impulse response of `SP`.
    pub sp_head: Vec<f64>,
    /// A digest of the rest of the file, written by kilc: a file whose content
    /// no longer matches it (edited or damaged) is refused; absent in older files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub digest: Option<String>,
}

fn yes() -> bool {
    true
}

impl StatisticsFile {
    /// The file for statistics built with a loop whose `SP` starts with `sp_head`.
    pub fn from_statistics(
        stats: &Statistics,
        sample_time: f64,
        sp_head: Vec<f64>,
        samples_per_trial: Vec<usize>,
        files: Vec<String>,
    ) -> Self {
        let p1 = stats.r.ncols();
        let factor = (0..stats.r.nrows()).map(|i| (i..p1).map(|j| stats.r[(i, j)]).collect()).collect();
        StatisticsFile {
            format: FORMAT.into(),
            version: VERSION,
            sample_time,
            n_ac: stats.basis.fir.map_or(0, |l| l.n_ac),
            n_c: stats.basis.fir.map_or(0, |l| l.n_c),
            fir: stats.basis.fir.is_some(),
            nonlinear: stats.basis.nonlinear.clone(),
            n_samples: stats.n_samples,
            samples_per_trial,
            files,
            trial_digests: Vec::new(),
            col_scale: stats.col_scale.clone(),
            y_scale: stats.y_scale,
            factor,
            sp_head,
            digest: None,
        }
    }

    /// The structure the statistics are of.
    pub fn basis(&self) -> Basis {
        Basis { fir: self.fir.then_some(FirLayout { n_ac: self.n_ac, n_c: self.n_c }), nonlinear: self.nonlinear.clone() }
    }

    /// Check sizes and values; errors name the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |f: &str, m: String| Err(KilcError::input(f, m));
        if self.format != FORMAT {
            return bad("format", format!("expected \"{FORMAT}\", found \"{}\"", self.format));
        }
        if self.version != VERSION {
            return bad("version", format!("version {} is not supported (this build reads {VERSION})", self.version));
        }
        if !(self.sample_time.is_finite() && self.sample_time > 0.0) {
            return bad("sample_time", format!("must be finite and > 0, got {}", self.sample_time));
        }
        for (name, v) in [("n_ac", self.n_ac), ("n_c", self.n_c)] {
            if v > crate::limits::MAX_FIR_ORDER {
                return bad(name, format!("{v} is more than the limit of {} FIR taps", crate::limits::MAX_FIR_ORDER));
            }
        }
        let p = self.basis().n_theta();
        if self.col_scale.len() != p {
            return bad("col_scale", format!("has {} entries, the structure has {p} columns", self.col_scale.len()));
        }
        let total = self.samples_per_trial.iter().try_fold(0usize, |a, &n| a.checked_add(n));
        if self.samples_per_trial.is_empty() || total != Some(self.n_samples) {
            return bad("samples_per_trial", format!("must be non-empty and sum to n_samples = {}", self.n_samples));
        }
        if !self.trial_digests.is_empty() && self.trial_digests.len() != self.samples_per_trial.len() {
            return bad(
                "trial_digests",
                format!("has {} entries, samples_per_trial has {}", self.trial_digests.len(), self.samples_per_trial.len()),
            );
        }
        let k = self.n_samples.min(p + 1);
        if self.factor.len() != k {
            return bad("factor", format!("has {} rows, expected min(n_samples, columns + 1) = {k}", self.factor.len()));
        }
        for (i, row) in self.factor.iter().enumerate() {
            if row.len() != p + 1 - i {
                return bad(&format!("factor[{i}]"), format!("has {} entries, expected {} (columns {i}..={p})", row.len(), p + 1 - i));
            }
            if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                return bad(&format!("factor[{i}][{j}]"), "is not finite".into());
            }
        }
        for (name, v) in [("col_scale", &self.col_scale), ("sp_head", &self.sp_head)] {
            if let Some(j) = v.iter().position(|x| !x.is_finite()) {
                return bad(&format!("{name}[{j}]"), "is not finite".into());
            }
        }
        if let Some(j) = self.col_scale.iter().position(|x| *x <= 0.0) {
            return bad(&format!("col_scale[{j}]"), "must be > 0".into());
        }
        if !(self.y_scale.is_finite() && self.y_scale > 0.0) {
            return bad("y_scale", format!("must be finite and > 0, got {}", self.y_scale));
        }
        Ok(())
    }

    /// The statistics (for a validated file).
    pub fn to_statistics(&self) -> Statistics {
        let p1 = self.col_scale.len() + 1;
        let r = Mat::from_fn(self.factor.len(), p1, |i, j| if j >= i { self.factor[i].get(j - i).copied().unwrap_or(0.0) } else { 0.0 });
        Statistics { basis: self.basis(), n_samples: self.n_samples, r, col_scale: self.col_scale.clone(), y_scale: self.y_scale }
    }

    /// Refuse statistics of another model: `sp_head` must match `SP`'s first samples.
    pub fn check_model(&self, sample_time: f64, sp_head: &[f64]) -> Result<()> {
        if (self.sample_time - sample_time).abs() > 1e-12 * sample_time {
            return Err(KilcError::input(
                "sample_time",
                format!("the statistics have {} s, the model {} s", self.sample_time, sample_time),
            ));
        }
        let scale = sp_head.iter().chain(&self.sp_head).fold(0.0f64, |a, v| a.max(v.abs())).max(f64::MIN_POSITIVE);
        let n = self.sp_head.len().min(sp_head.len());
        if self.sp_head.len() != sp_head.len() {
            return Err(KilcError::input("sp_head", format!("has {} samples, expected {}", self.sp_head.len(), sp_head.len())));
        }
        if let Some(k) = (0..n).find(|&k| (self.sp_head[k] - sp_head[k]).abs() > 1e-9 * scale) {
            return Err(KilcError::input(
                "sp_head",
                format!("the statistics were built with another model (impulse response of S P differs at k = {k})"),
            ));
        }
        Ok(())
    }

    /// Pretty JSON text (floats round-trip exactly).
    pub fn to_json(&self) -> String {
        let file = Self { digest: Some(self.content_digest()), ..self.clone() };
        serde_json::to_string(&file).unwrap_or_default()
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

    /// Read and validate a statistics file.
    pub fn load(path: &Path) -> Result<Self> {
        crate::io::load_json(path)
    }
}

impl crate::io::JsonFile for StatisticsFile {
    fn check(&self) -> Result<()> {
        self.validate()
    }
    fn digests(&self) -> Option<(&str, String)> {
        self.digest.as_deref().map(|d| (d, self.content_digest()))
    }
}
