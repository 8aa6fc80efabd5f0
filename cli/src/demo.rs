//! `kilc-tune demo`: the embedded printer case end to end.
use anyhow::Result;
use kilc::workflow::demo::{demo, DemoJob};
use kilc::workflow::Say;
use std::path::PathBuf;

/// Arguments of `demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// The full study: also the re-tuned method, the mismatch campaign and the robust
    /// report (the parts the experiment marks `full = true`), and the results page.
    #[arg(long)]
    full: bool,
    /// With --full, where to write the results page (default: experiments/printer/results.md
    /// when that folder exists here, else OUT/results.md only).
    #[arg(long, requires = "full")]
    results: Option<PathBuf>,
    /// No progress or summary lines on stderr.
    #[arg(long)]
    quiet: bool,
    /// Skip the PNG figures and index.md.
    #[arg(long)]
    no_plots: bool,
}

/// Run the demo, then print the final RMSE of each method and the time per phase.
pub fn run(args: DemoArgs) -> Result<()> {
    let say = Say { progress: !args.quiet, warnings: true, bars: Some(crate::bar::terminal) };
    let job = DemoJob { out: &args.out, full: args.full, results: args.results.as_deref(), plots: !args.no_plots, say };
    let outcome = demo(&job)?;
    say.note(&outcome.simulated.report(&args.out, outcome.results.as_deref()));
    say.note(&outcome.simulated.phases.summary());
    Ok(())
}
