//! The `kilc-tune` command line: argument parsing apart from the commands.
//!
//! `run()` returns the exit code; errors are printed once, as one line
//! `error: ...`, with exit code 2.

mod commands;
mod criteria;
mod figures;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

/// Kernel-based iterative learning control: tune kernels by marginal likelihood,
/// learn the next trial's feedforward, simulate trials.
#[derive(Debug, Parser)]
#[command(name = "kilc-tune", version, about, long_about = None)]
pub struct Cli {
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// GPU adapters found by wgpu, with backend, device type and f64 support.
    Devices {
        /// Print `{"adapters": [...]}`.
        #[arg(long)]
        json: bool,
    },
    /// Closed-loop poles, stability and impulse responses of a model.
    Inspect {
        /// Model file (TOML): P and C, or a measured closed loop.
        #[arg(long)]
        model: PathBuf,
        /// Number of impulse-response samples.
        #[arg(long, default_value_t = 1200)]
        samples: usize,
        /// Print JSON instead of a summary.
        #[arg(long)]
        json: bool,
    },
    /// Posterior feedforward for the next trial from recorded trials.
    Learn {
        /// Model file (TOML).
        #[arg(long)]
        model: PathBuf,
        /// Trial log: CSV (columns r, e, f) or MAT file (variables r, e, f; an N x k matrix
        /// is k trials); repeat for several trials.
        #[arg(long, required = true)]
        data: Vec<PathBuf>,
        /// Map the log's names and units to kilc's: `r=pos_ref*1e-6,e=pos_err*1e-6,f=ff_cmd`
        /// (CSV columns or MAT variables; overrides the model file's [data] table).
        #[arg(long)]
        columns: Option<String>,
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
    },
    /// Feedforward of a learned posterior on any reference (no model, no new trials).
    Apply {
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
    },
    /// Log marginal likelihood of recorded trials under a configuration.
    Evidence {
        /// Model file (TOML).
        #[arg(long)]
        model: PathBuf,
        /// Trial log (CSV or MAT); repeat for several trials.
        #[arg(long, required = true)]
        data: Vec<PathBuf>,
        /// Map the log's names and units to kilc's: `r=pos_ref*1e-6,e=pos_err*1e-6,f=ff_cmd`
        /// (CSV columns or MAT variables; overrides the model file's [data] table).
        #[arg(long)]
        columns: Option<String>,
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
    },
    /// Choose the kernel configuration that maximises the marginal likelihood of recorded trials.
    Tune {
        /// Model file (TOML).
        #[arg(long)]
        model: PathBuf,
        /// Trial log: CSV (columns r, e, f) or MAT file (variables r, e, f; an N x k matrix
        /// is k trials); repeat for several trials.
        #[arg(long, required = true)]
        data: Vec<PathBuf>,
        /// Map the log's names and units to kilc's: `r=pos_ref*1e-6,e=pos_err*1e-6,f=ff_cmd`
        /// (CSV columns or MAT variables; overrides the model file's [data] table).
        #[arg(long)]
        columns: Option<String>,
        /// Search space (TOML); every part has a default.
        #[arg(long)]
        space: Option<PathBuf>,
        /// Evidence backend.
        #[arg(long, value_enum, default_value_t = BackendChoice::Auto)]
        backend: BackendChoice,
        /// Seed of the quasi-random design.
        #[arg(long, default_value_t = 0)]
        seed: u64,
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
    },
    /// Convergence of the learning update over a set of plants (a report: exits 0 either way).
    Robust {
        /// Model file (TOML) the update learns with.
        #[arg(long)]
        model: PathBuf,
        /// Configuration JSON of the update.
        #[arg(long)]
        config: PathBuf,
        /// Recorded trial log (CSV or MAT); repeat for a cycle of several references.
        #[arg(long, required = true)]
        data: Vec<PathBuf>,
        /// Map the log's names and units to kilc's: `r=pos_ref*1e-6,e=pos_err*1e-6,f=ff_cmd`
        /// (CSV columns or MAT variables; overrides the model file's [data] table).
        #[arg(long)]
        columns: Option<String>,
        /// Set of plants (TOML: [[member]] tables and an optional [grid]).
        #[arg(long)]
        set: PathBuf,
        /// Print {"members": [...], "all_converge": bool, ...}.
        #[arg(long)]
        json: bool,
        /// Also write robust.json and the figure robust.png here.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Closed-loop trials of an experiment file; writes trial logs and summary.json.
    Simulate {
        /// Experiment file (TOML).
        #[arg(long)]
        experiment: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Also write results.md here.
        #[arg(long)]
        results: Option<PathBuf>,
        /// Skip the PNG figures and index.md.
        #[arg(long)]
        no_plots: bool,
    },
    /// The embedded printer case end to end: ILCBF against KILC.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// Where to write the results page (default: experiments/printer/results.md
        /// when that folder exists here, else OUT/results.md only).
        #[arg(long)]
        results: Option<PathBuf>,
        /// Skip the PNG figures and index.md.
        #[arg(long)]
        no_plots: bool,
    },
}

/// Which evidence backend evaluates the candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendChoice {
    /// A hardware GPU adapter when one is found (not a software rasteriser), else the CPU; says which on stderr.
    Auto,
    /// The CPU (rayon) backend.
    Cpu,
    /// A GPU adapter (wgpu); an error when none is found.
    Gpu,
}

/// Parse the process arguments and run; the exit code of the process.
pub fn main_entry() -> ExitCode {
    // Before any other thread starts: interrupts wait for an output commit in progress.
    crate::output::install_signal_handling();
    let cli = Cli::parse();
    match commands::dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            ExitCode::from(2)
        }
    }
}

fn one_line(e: &anyhow::Error) -> String {
    let mut s = e.to_string();
    if let Some(src) = e.source() {
        let cause = src.to_string();
        if !s.contains(&cause) {
            s = format!("{s}: {cause}");
        }
    }
    s.replace(['\n', '\r'], " ")
}
