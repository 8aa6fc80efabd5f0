//! `kilc-tune robust`: convergence of the learning update over a set of plants.
use crate::emit;
use anyhow::Result;
use kilc::workflow::robust::{robust, table, RobustJob};
use kilc::workflow::DataFiles;
use std::path::PathBuf;

/// Arguments of `robust`.
#[derive(Debug, clap::Args)]
pub struct RobustArgs {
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
}

/// Assess the set and print the report.
pub fn run(args: RobustArgs) -> Result<()> {
    let job = RobustJob {
        model: &args.model,
        config: &args.config,
        data: DataFiles { paths: &args.data, columns: args.columns.as_deref() },
        set: &args.set,
        out: args.out.as_deref(),
    };
    let rep = robust(&job)?;
    if args.json {
        emit(&serde_json::to_string(&rep)?)
    } else {
        emit(&table(&rep))
    }
}
