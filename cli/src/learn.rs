//! `kilc-tune learn`: the posterior feedforward for the next trial.
use crate::emit;
use anyhow::Result;
use kilc::workflow::learn::{learn, LearnJob};
use serde_json::json;
use std::path::PathBuf;

/// Arguments of `learn`.
#[derive(Debug, clap::Args)]
pub struct LearnArgs {
    /// The model and the recorded trials.
    #[command(flatten)]
    trials: crate::trials::TrialArgs,
    /// Configuration JSON (as written by `tune`).
    #[arg(long)]
    config: PathBuf,
    /// Output with f, f_std over the reference of the last trial: CSV, or a MAT file
    /// (variables r, f, f_std) when the name ends in .mat.
    #[arg(long)]
    out: PathBuf,
    /// Also write the posterior (configuration, theta, covariance factor) as JSON,
    /// for `apply` on other references.
    #[arg(long)]
    posterior: Option<PathBuf>,
    /// Print theta, its standard deviation and the evidence as JSON.
    #[arg(long)]
    json: bool,
    /// Skip the PNG figures and index.md.
    #[arg(long)]
    no_plots: bool,
}

/// Learn and print what was learned.
pub fn run(args: LearnArgs) -> Result<()> {
    let job = LearnJob {
        model: &args.trials.model,
        data: args.trials.files(),
        config: &args.config,
        out: &args.out,
        posterior: args.posterior.as_deref(),
        plots: !args.no_plots,
    };
    let learned = learn(&job)?;
    let post = &learned.posterior;
    if args.json {
        let v = json!({
            "theta": post.theta,
            "theta_std": post.theta_std,
            "log_evidence": post.log_evidence,
            "n_theta": post.theta.len(),
        });
        emit(&serde_json::to_string(&v)?)?;
    } else {
        eprintln!(
            "learned {} parameters from {} trial(s), {} samples; log evidence {}; feedforward written to {}",
            post.theta.len(),
            learned.trials,
            learned.samples,
            post.log_evidence.map_or("n/a (gamma = 0)".into(), |v| format!("{v:.6}")),
            args.out.display()
        );
    }
    Ok(())
}
