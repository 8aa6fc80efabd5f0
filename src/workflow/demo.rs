//! `demo`: the embedded printer experiment, end to end.
//!
//! By default the main job only: the tune on the first trial, ten trials of
//! ILCBF, the paper's KILC and the tuned KILC, and the new reference. With
//! `full` also the parts the experiment marks `full = true` (the re-tuned
//! method, the mismatch campaign, the robust report), and the results page
//! goes to `experiments/printer/results.md` as well when that folder exists.
use super::say::Say;
use super::simulate::{simulate, Parts, SimulateJob, Simulated};
use crate::error::Result;
use crate::experiment::Experiment;
use std::path::{Path, PathBuf};

/// The repository's results page of the full study, written when its folder exists here.
pub const RESULTS_PAGE: &str = "experiments/printer/results.md";

/// What `demo` is asked to do.
#[derive(Debug, Clone, Copy)]
pub struct DemoJob<'a> {
    /// Output folder.
    pub out: &'a Path,
    /// Run the full study (the parts marked `full = true` as well).
    pub full: bool,
    /// Where to write the results page besides `OUT/results.md` (full study only);
    /// `None`: [`RESULTS_PAGE`] when its folder exists.
    pub results: Option<&'a Path>,
    /// Write the PNG figures and `index.md`.
    pub plots: bool,
    /// Which stderr lines are printed.
    pub say: Say,
}

/// What the demo produced, and where its extra results page went (if anywhere).
#[derive(Debug, Clone)]
pub struct DemoOutcome {
    /// The simulation's results.
    pub simulated: Simulated,
    /// The results page written besides `OUT/results.md`.
    pub results: Option<PathBuf>,
}

/// Run the demo.
pub fn demo(job: &DemoJob) -> Result<DemoOutcome> {
    let exp = Experiment::printer()?;
    let results = match (job.full, job.results) {
        (true, Some(p)) => Some(p.to_path_buf()),
        (true, None) => {
            let default = PathBuf::from(RESULTS_PAGE);
            default.parent().is_some_and(Path::is_dir).then_some(default)
        }
        (false, _) => None,
    };
    let made_by = if job.full {
        "`kilc-tune demo --full`"
    } else {
        "`kilc-tune demo` (the main job; `kilc-tune demo --full` adds the parts the experiment marks `full`)"
    };
    let sim = SimulateJob {
        experiment: &exp,
        parts: if job.full { Parts::All } else { Parts::Main },
        out: job.out,
        results: results.as_deref(),
        plots: job.plots,
        say: job.say,
        made_by,
    };
    Ok(DemoOutcome { simulated: simulate(&sim)?, results })
}
