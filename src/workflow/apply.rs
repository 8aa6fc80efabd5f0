//! `apply`: the feedforward of a learned posterior on any reference.
use super::inputs;
use crate::data::{ColumnMap, ReadOptions};
use crate::error::{KilcError, Result};
use crate::io::OutputSet;
use crate::output::check_file_destination;
use crate::posterior_file::PosteriorFile;
use std::path::Path;

/// What `apply` is asked to do.
#[derive(Debug, Clone, Copy)]
pub struct ApplyJob<'a> {
    /// Posterior JSON (`learn --posterior`, or `tune`'s `posterior.json`).
    pub posterior: &'a Path,
    /// Reference file (CSV or MAT with `r`).
    pub reference: &'a Path,
    /// The `--columns` mapping for `r` (and `t`), if given.
    pub columns: Option<&'a str>,
    /// Output: CSV or MAT (`r, f, f_std`) by its extension.
    pub out: &'a Path,
}

/// What `apply` computed.
#[derive(Debug, Clone)]
pub struct Applied {
    /// The posterior applied.
    pub posterior: PosteriorFile,
    /// Samples of the reference.
    pub samples: usize,
    /// Largest `|f|`.
    pub max_abs_f: f64,
    /// Largest `f_std`.
    pub max_f_std: f64,
}

/// Apply the posterior to the reference and write the CSV.
pub fn apply(job: &ApplyJob) -> Result<Applied> {
    check_file_destination(job.out)?;
    let post = PosteriorFile::load(job.posterior)?;
    let map = job.columns.map(ColumnMap::parse_cli).transpose()?.unwrap_or_default();
    if let Some(k) = map.mapped().find(|k| !["r", "t"].contains(k)) {
        return Err(KilcError::input(
            "--columns",
            format!("maps '{k}', which apply does not read (it reads the reference r, and t where present); remove it"),
        ));
    }
    let r = crate::data::read_reference(job.reference, &ReadOptions { columns: map, sample_time: Some(post.sample_time) })?;
    let mut outputs = OutputSet::new();
    outputs.expect(job.out)?;
    let (f, f_std) = post.feedforward(&r);
    if let Some(i) = f.iter().chain(&f_std).position(|v| !v.is_finite()) {
        return Err(KilcError::numerical(
            format!("feedforward of {} on {}", job.posterior.display(), job.reference.display()),
            format!("sample {} is not finite", i % r.len().max(1)),
        ));
    }
    // By the output's extension, as learn: MAT (r, f, f_std) or CSV.
    let bytes = if crate::data::is_mat_path(job.out) {
        crate::data::mat_write::column_vectors(&[("r", &r), ("f", &f), ("f_std", &f_std)])
    } else {
        inputs::reference_feedforward_csv(&r, &f, &f_std).into_bytes()
    };
    outputs.write(job.out, &bytes)?;
    outputs.commit()?;
    Ok(Applied {
        samples: r.len(),
        max_abs_f: f.iter().fold(0.0f64, |a, v| a.max(v.abs())),
        max_f_std: f_std.iter().fold(0.0f64, |a, v| a.max(*v)),
        posterior: post,
    })
}
