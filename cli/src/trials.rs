//! The arguments that name a model and recorded trials, shared by the
//! commands that learn from trials (`tune`, `learn`, `evidence`).
use kilc::workflow::DataFiles;
use std::path::PathBuf;

/// `--model`, `--data` (repeated) and `--columns`.
#[derive(Debug, clap::Args)]
pub struct TrialArgs {
    /// Model file (TOML).
    #[arg(long)]
    pub model: PathBuf,
    /// Trial log: CSV (columns r, e, f) or MAT file (variables r, e, f; an N x k matrix
    /// is k trials); repeat for several trials.
    #[arg(long, required = true)]
    pub data: Vec<PathBuf>,
    /// Map the log's names and units to kilc's: `r=pos_ref*1e-6,e=pos_err*1e-6,f=ff_cmd`
    /// (CSV columns or MAT variables; overrides the model file's [data] table).
    #[arg(long)]
    pub columns: Option<String>,
}

impl TrialArgs {
    /// The trial files with their column mapping.
    pub fn files(&self) -> DataFiles<'_> {
        DataFiles { paths: &self.data, columns: self.columns.as_deref() }
    }
}
