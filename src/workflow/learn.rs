//! `learn`: the posterior feedforward for the next trial from recorded trials.
#[cfg(feature = "plots")]
use super::figures;
use super::inputs::{self, DataFiles};
use crate::config::KilcConfig;
use crate::error::Result;
use crate::evidence::{posterior, Posterior};
use crate::io::OutputSet;
use crate::output::check_file_destination;
use crate::posterior_file::PosteriorFile;
use std::path::Path;

/// What `learn` is asked to do.
#[derive(Debug, Clone, Copy)]
pub struct LearnJob<'a> {
    /// Model file (TOML).
    pub model: &'a Path,
    /// The recorded trials.
    pub data: DataFiles<'a>,
    /// Configuration JSON.
    pub config: &'a Path,
    /// Feedforward output: CSV (`f, f_std`) or MAT (`r, f, f_std`) by its extension.
    pub out: &'a Path,
    /// Where to write the posterior JSON as well, if anywhere.
    pub posterior: Option<&'a Path>,
    /// Write the PNG figures and `<stem>_index.md` next to `out`.
    pub plots: bool,
}

/// What `learn` learned.
#[derive(Debug, Clone)]
pub struct Learned {
    /// The posterior of the configuration on the trials.
    pub posterior: Posterior,
    /// Number of trials learned from.
    pub trials: usize,
    /// Number of samples learned from.
    pub samples: usize,
}

/// Learn from the trials and write the feedforward (and the posterior, the figures), all or nothing.
pub fn learn(job: &LearnJob) -> Result<Learned> {
    check_file_destination(job.out)?;
    if let Some(p) = job.posterior {
        check_file_destination(p)?;
    }
    let (model, cl) = inputs::load_stable(job.model)?;
    let cfg = KilcConfig::load(job.config)?;
    let trials = inputs::load_trials(&job.data, job.model, &model, &cl, &cfg, job.config)?;
    // The same recording twice doubles its weight: said (the same file twice is refused).
    super::warm::warn_repeated_trials(&trials, super::say::Say::ALL);
    // Every input is read: the outputs are checked against them (and locked) before the work.
    let mut outputs = OutputSet::new();
    outputs.expect(job.out)?;
    if let Some(p) = job.posterior {
        outputs.expect(p)?;
    }
    let stats = inputs::statistics(&model, &cl, &cfg, &trials)?;
    let post = posterior(&stats, &cfg)?;
    let ts = model.sample_time();
    let (trial, sig) = inputs::last_trial(&trials)?;
    let last_r = &sig.r;
    let (f, f_std) = post.feedforward(last_r, ts);
    let ff = if crate::data::is_mat_path(job.out) {
        crate::data::mat_write::column_vectors(&[("r", last_r), ("f", &f), ("f_std", &f_std)])
    } else {
        inputs::feedforward_csv(&f, &f_std).into_bytes()
    };
    outputs.write(job.out, &ff)?;
    if let Some(p) = job.posterior {
        let file = PosteriorFile::from_posterior(&post, ts, inputs::data_identity(&trials)).with_reference(last_r);
        outputs.write(p, file.to_json().as_bytes())?;
    }
    #[cfg(not(feature = "plots"))]
    if job.plots {
        let _ = trial; // its error is drawn in prediction_check.png
        super::no_figures("the figures and index.md of learn");
    }
    #[cfg(feature = "plots")]
    if job.plots {
        let (pred, std) = post.predicted_error(&cl, &sig.r, &sig.y, ts);
        let dir = job.out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let prefix = format!("{}_", job.out.file_stem().map_or("learn".into(), |s| s.to_string_lossy().to_string()));
        let mut index = figures::Index::default();
        figures::learned(&mut index, &mut outputs, dir, &prefix, ts, &post, &trial.e, &pred, &std)?;
        index.number("log evidence", post.log_evidence.map_or("n/a (gamma = 0)".into(), |v| format!("{v:.6}")));
        index.number("parameters", post.theta.len().to_string());
        index.finish(&mut outputs, dir, &format!("{prefix}index.md"))?;
    }
    outputs.commit()?;
    Ok(Learned { posterior: post, trials: trials.len(), samples: stats.n_samples })
}
