//! `kilc-tune inspect`: closed-loop poles, stability and impulse responses of a model.
use crate::emit;
use anyhow::Result;
use std::path::PathBuf;

/// Arguments of `inspect`.
#[derive(Debug, clap::Args)]
pub struct InspectArgs {
    /// Model file (TOML): P and C, or a measured closed loop.
    #[arg(long)]
    model: PathBuf,
    /// Number of impulse-response samples.
    #[arg(long, default_value_t = 1200)]
    samples: usize,
    /// Print JSON instead of a summary.
    #[arg(long)]
    json: bool,
}

/// Inspect the model and print the report.
pub fn run(args: InspectArgs) -> Result<()> {
    let report = kilc::workflow::inspect::inspect(&args.model, args.samples)?;
    if args.json {
        emit(&serde_json::to_string(&report.to_json())?)
    } else {
        emit(&report.summary())
    }
}
