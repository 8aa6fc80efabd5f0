//! Where statistics come from when the tuner needs a structure larger than
//! the one it was given (pushing an FIR order at an edge).
use super::{Statistics, TrialSignals};
use crate::basis::Basis;
use crate::error::{KilcError, Result};
use crate::model::ClosedLoop;

/// Builds statistics for any basis from the recorded data.
pub trait StatisticsSource: Sync {
    /// The statistics of the data for `basis`.
    fn statistics(&self, basis: &Basis) -> Result<Statistics>;
    /// Samples of the shortest trial (bounds the FIR orders).
    fn shortest_trial(&self) -> usize;
    /// The statistics of each trial on its own for `basis`, in the trials'
    /// order (trial cross-validation needs them); a source that does not
    /// hold its trials apart says so.
    fn trial_statistics(&self, basis: &Basis) -> Result<Vec<Statistics>> {
        let _ = basis;
        Err(no_trials())
    }
}

/// The error of a source without per-trial statistics.
pub fn no_trials() -> KilcError {
    KilcError::input(
        "criterion",
        "trial-cv needs each trial's own statistics, and these statistics do not keep the trials apart (stored statistics, --accumulate, or one combined data set)",
    )
}

/// Recorded trials through a closed loop.
#[derive(Debug, Clone, Copy)]
pub struct Trials<'a> {
    /// The closed loop (`J` and `S`).
    pub closed_loop: &'a ClosedLoop,
    /// Sample time in seconds.
    pub sample_time: f64,
    /// The trials' reference and output signals.
    pub trials: &'a [TrialSignals],
}

impl StatisticsSource for Trials<'_> {
    fn statistics(&self, basis: &Basis) -> Result<Statistics> {
        Statistics::from_trials(self.closed_loop, self.sample_time, basis, self.trials)
    }
    fn shortest_trial(&self) -> usize {
        self.trials.iter().map(|t| t.r.len()).min().unwrap_or(0)
    }
    fn trial_statistics(&self, basis: &Basis) -> Result<Vec<Statistics>> {
        self.trials.iter().map(|t| Statistics::from_trials(self.closed_loop, self.sample_time, basis, std::slice::from_ref(t))).collect()
    }
}
