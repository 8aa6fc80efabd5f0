//! `export`: a learned posterior as a filter for a real-time controller (C
//! header, JSON or CSV), validated against `apply` on the recorded reference
//! and on every `--reference` given; all or nothing.
use crate::data::{ColumnMap, ReadOptions};
use crate::error::Result;
use crate::export::{self, Export, Format, Limits, NamedReference, Options, QFormat};
use crate::io::OutputSet;
use crate::output::{check_file_destination, check_folder_destination};
use crate::posterior_file::PosteriorFile;
use std::path::{Path, PathBuf};

/// The name of the figure `--report DIR` writes.
pub const FIGURE: &str = "export_check.png";

/// What `export` is asked to do.
#[derive(Debug, Clone)]
pub struct ExportJob<'a> {
    /// Posterior JSON (`learn --posterior`, or `tune`'s `posterior.json`).
    pub posterior: &'a Path,
    /// `c`, `json` or `csv`.
    pub format: &'a str,
    /// The exported file.
    pub out: &'a Path,
    /// `float` arithmetic in the C header.
    pub float: bool,
    /// `Q15` or `Q31`, for fixed-point taps.
    pub fixed: Option<&'a str>,
    /// The derivative-gain reduction.
    pub physical: bool,
    /// Further references to validate on (CSV or MAT with `r`).
    pub references: &'a [PathBuf],
    /// The `--columns` mapping for `r` (and `t`) of the references.
    pub columns: Option<&'a str>,
    /// Actuator limits `F[,DF]`.
    pub limit: Option<&'a str>,
    /// Folder for the validation figure.
    pub report: Option<&'a Path>,
}

/// Parse the options of a job (the same rules for the CLI and Python).
pub fn options(format: &str, float: bool, fixed: Option<&str>, physical: bool, limit: Option<&str>) -> Result<Options> {
    Ok(Options {
        format: Format::parse(format, "--format")?,
        float,
        fixed: fixed.map(|q| QFormat::parse(q, "--fixed")).transpose()?,
        physical,
        limits: limit.map(|l| Limits::parse(l, "--limit")).transpose()?.unwrap_or_default(),
    })
}

/// The validation figure of an export, PNG bytes.
#[cfg(feature = "plots")]
pub fn figure(ex: &Export, sample_time: f64) -> Result<Vec<u8>> {
    let c = &ex.checks[0];
    crate::report::export_check_png(crate::report::DEFAULT_SIZE, sample_time, &c.reference, &c.signals)
}

/// The validation figure of an export: an error in a build without figures.
#[cfg(not(feature = "plots"))]
pub fn figure(_ex: &Export, _sample_time: f64) -> Result<Vec<u8>> {
    Err(no_report_figure())
}

/// The error of a validation figure asked of a build without the `plots` feature.
#[cfg(not(feature = "plots"))]
fn no_report_figure() -> crate::error::KilcError {
    crate::error::KilcError::input("--report", "the validation figure needs kilc's `plots` feature, which this build lacks")
}

/// The validation as JSON (what `export --json` prints and Python's `Posterior.export` returns).
pub fn summary_json(ex: &Export, out: &Path) -> serde_json::Value {
    let mut doc = serde_json::json!({"out": out.display().to_string(), "digest": ex.filter.digest, "preview": ex.filter.preview,
        "taps": ex.filter.taps.len(), "validation": ex.checks});
    if let Some((p, on)) = &ex.physical {
        doc["physical"] = serde_json::json!({"gains": p.total(&ex.filter), "fitted_on": on});
    }
    if let Some(q) = &ex.fixed {
        doc["fixed"] = serde_json::json!({"format": q.format.name(), "lsb": q.lsb});
    }
    doc
}

/// Write an export's file and, with `report`, its figure in that folder (all or nothing).
pub fn write(ex: &Export, out: &Path, report: Option<&Path>, sample_time: f64) -> Result<()> {
    write_into(OutputSet::new(), ex, out, report, sample_time)
}

/// [`write`] through `outputs` (a set that already checked and locked the destinations).
fn write_into(mut outputs: OutputSet, ex: &Export, out: &Path, report: Option<&Path>, sample_time: f64) -> Result<()> {
    outputs.write(out, ex.text.as_bytes())?;
    if let Some(dir) = report {
        outputs.write(&dir.join(FIGURE), &figure(ex, sample_time)?)?;
    }
    outputs.commit()
}

/// Export the posterior, validate, and write the file (and the figure).
pub fn export(job: &ExportJob) -> Result<Export> {
    check_file_destination(job.out)?;
    #[cfg(not(feature = "plots"))]
    if job.report.is_some() {
        return Err(no_report_figure());
    }
    if let Some(dir) = job.report {
        check_folder_destination(dir)?;
    }
    let opts = options(job.format, job.float, job.fixed, job.physical, job.limit)?;
    let post = PosteriorFile::load(job.posterior)?;
    let map = job.columns.map(ColumnMap::parse_cli).transpose()?.unwrap_or_default();
    if job.columns.is_some() && job.references.is_empty() {
        return Err(crate::error::KilcError::input(
            "--columns",
            "maps the columns of --reference files, and none is given (the recorded reference needs no mapping)",
        ));
    }
    let mut refs = Vec::new();
    for path in job.references {
        let r = crate::data::read_reference(path, &ReadOptions { columns: map.clone(), sample_time: Some(post.sample_time) })?;
        refs.push(NamedReference { name: path.display().to_string(), r });
    }
    // Every input is read: the outputs are checked against them, and their folders locked, before the work.
    let mut checked = OutputSet::new();
    checked.expect(job.out)?;
    if let Some(dir) = job.report {
        checked.expect(&dir.join(FIGURE))?;
    }
    let ex = export::export(&post, &job.posterior.display().to_string(), &opts, &refs)?;
    write_into(checked, &ex, job.out, job.report, post.sample_time)?;
    Ok(ex)
}
