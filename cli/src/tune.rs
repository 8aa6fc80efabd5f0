//! `kilc-tune tune`: the configuration that maximises the marginal likelihood of recorded trials.
use crate::{emit, BackendChoice};
use anyhow::Result;
use kilc::evidence::criteria::Criterion;
use kilc::workflow::tune::{tune, TuneJob};
use kilc::workflow::Say;
use std::path::PathBuf;

/// `--criterion`: a criterion of the search (`evidence`, `gcv`, `sure`, `trial-cv`).
fn parse_criterion(s: &str) -> std::result::Result<Criterion, String> {
    s.parse()
}

/// Arguments of `tune`.
#[derive(Debug, clap::Args)]
pub struct TuneArgs {
    /// The model and the recorded trials.
    #[command(flatten)]
    trials: crate::trials::TrialArgs,
    /// Search space (TOML); every part has a default.
    #[arg(long)]
    space: Option<PathBuf>,
    /// Evidence backend.
    #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
    backend: BackendChoice,
    /// Seed of the quasi-random design.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// What to maximise: evidence (the marginal likelihood, default), or minimise gcv, sure
    /// (the next trial's squared error) or trial-cv (leave-one-trial-out prediction error,
    /// two or more trials; docs/criteria.md). Overrides the space's `criterion`.
    #[arg(long, value_parser = clap::builder::ValueParser::new(parse_criterion))]
    criterion: Option<Criterion>,
    /// SURE's fixed noise variance (units of gamma); default: the gamma of the evidence
    /// optimum, found first in the same run. Overrides the space's `noise_variance`.
    #[arg(long, value_name = "SIGMA2")]
    noise_variance: Option<f64>,
    /// Output folder for best.json, posterior.json, statistics.json, candidates.csv, feedforward.csv.
    #[arg(long)]
    out: PathBuf,
    /// Warm start from a previous optimum: DIR/best.json (or a configuration JSON) or a
    /// posterior.json. It becomes a stage-2 start and part of the stage-1 design is centred on it.
    #[arg(long)]
    start: Option<PathBuf>,
    /// Statistics of earlier trials (a previous tune's DIR/statistics.json): the --data
    /// files are the new trials, added to them by a square-root update.
    #[arg(long)]
    accumulate: Option<PathBuf>,
    /// Print best.json on stdout.
    #[arg(long)]
    json: bool,
    /// No progress bar (and no backend or summary lines); warnings about the answer still go to stderr.
    #[arg(long)]
    quiet: bool,
    /// Do not print the warnings about the answer (they stay in best.json's diagnostics and index.md).
    #[arg(long)]
    no_warnings: bool,
    /// Skip the PNG figures and index.md.
    #[arg(long)]
    no_plots: bool,
}

/// Tune, then print best.json (with `--json`), the summary and the warnings.
pub fn run(args: TuneArgs) -> Result<()> {
    let say = Say { progress: !args.quiet, warnings: !args.no_warnings, bars: Some(crate::bar::terminal) };
    let job = TuneJob {
        model: &args.trials.model,
        data: args.trials.files(),
        space: args.space.as_deref(),
        backend: args.backend.into(),
        seed: args.seed,
        criterion: args.criterion,
        noise_variance: args.noise_variance,
        out: &args.out,
        start: args.start.as_deref(),
        accumulate: args.accumulate.as_deref(),
        say,
        plots: !args.no_plots,
    };
    let outcome = tune(&job)?;
    if args.json {
        emit(&outcome.best_json)?;
    }
    say.note(&format!("{}; wrote {}", outcome.summary(), args.out.display()));
    for w in outcome.warnings() {
        say.warn(w);
    }
    Ok(())
}
