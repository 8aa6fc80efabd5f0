//! `kilc-tune simulate`: closed-loop trials of an experiment file.
use anyhow::Result;
use kilc::experiment::Experiment;
use kilc::workflow::simulate::{simulate, Parts, SimulateJob};
use kilc::workflow::Say;
use std::path::PathBuf;

/// Arguments of `simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Experiment file (TOML).
    #[arg(long)]
    experiment: PathBuf,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Also write results.md here.
    #[arg(long)]
    results: Option<PathBuf>,
    /// Leave out the parts the experiment marks `full = true` (the main job only).
    #[arg(long)]
    main_only: bool,
    /// No progress or summary lines on stderr.
    #[arg(long)]
    quiet: bool,
    /// Skip the PNG figures and index.md.
    #[arg(long)]
    no_plots: bool,
}

/// Simulate, then print the final RMSE of each method and the time per phase.
pub fn run(args: SimulateArgs) -> Result<()> {
    let exp = Experiment::load(&args.experiment)?;
    let say = Say { progress: !args.quiet, warnings: true, bars: Some(crate::bar::terminal) };
    let job = SimulateJob {
        experiment: &exp,
        parts: if args.main_only { Parts::Main } else { Parts::All },
        out: &args.out,
        results: args.results.as_deref(),
        plots: !args.no_plots,
        say,
        made_by: "`kilc-tune simulate`",
    };
    let sim = simulate(&job)?;
    say.note(&sim.report(&args.out, args.results.as_deref()));
    say.note(&sim.phases.summary());
    Ok(())
}
