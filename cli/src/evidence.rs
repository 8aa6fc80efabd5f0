//! `kilc-tune evidence`: the log marginal likelihood of recorded trials under a configuration.
use crate::emit;
use anyhow::Result;
use serde_json::json;
use std::path::PathBuf;

/// Arguments of `evidence`.
#[derive(Debug, clap::Args)]
pub struct EvidenceArgs {
    /// The model and the recorded trials.
    #[command(flatten)]
    trials: crate::trials::TrialArgs,
    /// Configuration JSON.
    #[arg(long)]
    config: PathBuf,
    /// Noise variance sigma^2 of the SURE criterion, in the units of gamma
    /// (default: the configuration's gamma).
    #[arg(long)]
    noise_variance: Option<f64>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Compute and print the evidence.
pub fn run(args: EvidenceArgs) -> Result<()> {
    let data = args.trials.files();
    let v = kilc::workflow::evidence::evidence(&args.trials.model, &data, &args.config, args.noise_variance)?;
    if args.json {
        let out = json!({"log_evidence": v.log_evidence, "n_samples": v.n_samples, "n_theta": v.n_theta, "criteria": v.criteria});
        emit(&serde_json::to_string(&out)?)
    } else {
        emit(&format!("log evidence {:.9} ({} samples, {} parameters)", v.log_evidence, v.n_samples, v.n_theta))?;
        emit(&kilc::workflow::evidence::summary_line(&v.criteria))
    }
}
