//! `kilc-tune apply`: the feedforward of a learned posterior on any reference.
use crate::emit;
use anyhow::Result;
use kilc::workflow::apply::{apply, ApplyJob};
use serde_json::json;
use std::path::PathBuf;

/// Arguments of `apply`.
#[derive(Debug, clap::Args)]
pub struct ApplyArgs {
    /// Posterior JSON written by `learn --posterior` or `tune` (DIR/posterior.json).
    #[arg(long)]
    posterior: PathBuf,
    /// Reference: CSV with a header row and a column `r`, or a MAT file with a variable `r`
    /// (other columns are ignored).
    #[arg(long)]
    reference: PathBuf,
    /// Map the file's name and units for `r` (and `t`) to kilc's: `r=pos_ref*1e-6`.
    #[arg(long)]
    columns: Option<String>,
    /// Output CSV with columns r, f, f_std.
    #[arg(long)]
    out: PathBuf,
    /// Print a summary (samples, max |f|, max f_std) as JSON.
    #[arg(long)]
    json: bool,
}

/// Apply and print a summary.
pub fn run(args: ApplyArgs) -> Result<()> {
    let job = ApplyJob { posterior: &args.posterior, reference: &args.reference, columns: args.columns.as_deref(), out: &args.out };
    let a = apply(&job)?;
    let post = &a.posterior;
    if args.json {
        emit(&serde_json::to_string(&json!({
            "samples": a.samples,
            "max_abs_f": a.max_abs_f,
            "max_f_std": a.max_f_std,
            "n_theta": post.theta.len(),
            "learned_from": {"trials": post.data.trials, "samples": post.data.samples},
            "out": args.out.display().to_string(),
        }))?)?;
    } else {
        eprintln!(
            "feedforward on {} samples (max |f| {:.6e}, max f_std {:.6e}) from a posterior of {} parameters learned on {} trial(s); written to {}",
            a.samples,
            a.max_abs_f,
            a.max_f_std,
            post.theta.len(),
            post.data.trials,
            args.out.display()
        );
    }
    Ok(())
}
