//! Evidence backends: one trait, a batch of ratio-form configurations in,
//! log evidences (and gradients where asked) out; and the square-root
//! statistics those evaluations start from.
//!
//! A backend scores configurations against prepared statistics
//! ([`StatsBank`]); it knows nothing of the tuner. The CPU backend (`cpu`)
//! is the reference; every other backend is tested against it.
//!
//! # Routing a tuner through a backend
//!
//! Everything the tuner evaluates goes through
//! [`EvidenceBackend::evaluate_configs`], one call per batch, as many items
//! as are at hand: the stage-1 design, all starts and line-search points of
//! one stage-2 round, a landscape grid, the points of a finite-difference
//! Hessian. Values only (`Request { gradients: false, .. }`) run on the
//! device where the backend has one; gradients are filled where asked (the
//! GPU backend computes them on the CPU, in f64, in parallel across items,
//! and says so in [`Evaluation::precision`]). The statistics themselves come
//! from [`EvidenceBackend::statistics`] (or a [`BackendTrials`] source for
//! structures built later).

internal! { mod cpu; }
#[cfg(feature = "gpu")]
pub mod gpu;

use crate::basis::Basis;
use crate::config::KilcConfig;
use crate::error::Result;
pub use crate::evidence::bank::{Evaluation, Noise, Request, StatsBank};
use crate::evidence::source::StatisticsSource;
use crate::evidence::{Statistics, TrialSignals};
use crate::model::ClosedLoop;

/// Statistics a backend built, and where they were built.
#[derive(Debug, Clone)]
pub struct BuiltStatistics {
    /// The square-root statistics of `[Phi Y]`.
    pub statistics: Statistics,
    /// Where they were computed (`cpu`, an adapter name, or `cpu (reason)`
    /// where a device backend could not build them).
    pub device: String,
}

/// Evaluates batches of ratio-form configurations (profiled log evidence).
pub trait EvidenceBackend: Send + Sync {
    /// Human-readable name (`cpu (rayon, 2 threads)`, an adapter name).
    fn name(&self) -> String;
    /// Arithmetic precision (`f64`).
    fn precision(&self) -> &'static str;
    /// Evaluate a batch of ratio-form configurations (`gamma = 1`, scales as
    /// ratios to the noise variance); one result per item, in order. With
    /// `request.gradients`, each [`Evaluation::gradient`] is filled in the
    /// items' coordinates ([`KilcConfig::hyperparameters`]); `request.noise`
    /// says how `gamma` enters.
    fn evaluate_configs(&self, bank: &StatsBank, items: &[KilcConfig], request: Request) -> Vec<Result<Evaluation>>;
    /// Square-root statistics of `trials` under `basis` (the CPU's
    /// [`Statistics::from_trials`] unless a backend builds them itself).
    fn statistics(&self, cl: &ClosedLoop, ts: f64, basis: &Basis, trials: &[TrialSignals]) -> Result<BuiltStatistics> {
        Ok(BuiltStatistics { statistics: Statistics::from_trials(cl, ts, basis, trials)?, device: "cpu".into() })
    }
    /// Whether stage 2's refinements gather their evaluations into one batch
    /// per round (`crate::tune::batch::Batcher`; a device pays per
    /// submission) instead of running independently in parallel (CPU threads,
    /// where waiting for the slowest run costs more than a batch saves).
    fn lockstep(&self) -> bool {
        false
    }
}

/// Recorded trials whose statistics a backend builds (a `StatisticsSource`
/// for the structures the tuner grows into).
#[derive(Clone, Copy)]
pub struct BackendTrials<'a> {
    /// The backend that builds the statistics.
    pub backend: &'a dyn EvidenceBackend,
    /// The closed loop (`J` and `S`).
    pub closed_loop: &'a ClosedLoop,
    /// Sample time in seconds.
    pub sample_time: f64,
    /// The trials' reference and output signals.
    pub trials: &'a [TrialSignals],
}

impl std::fmt::Debug for BackendTrials<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BackendTrials").field("backend", &self.backend.name()).field("trials", &self.trials.len()).finish()
    }
}

impl StatisticsSource for BackendTrials<'_> {
    fn statistics(&self, basis: &Basis) -> Result<Statistics> {
        Ok(self.backend.statistics(self.closed_loop, self.sample_time, basis, self.trials)?.statistics)
    }
    fn shortest_trial(&self) -> usize {
        self.trials.iter().map(|t| t.r.len()).min().unwrap_or(0)
    }
    fn trial_statistics(&self, basis: &Basis) -> Result<Vec<Statistics>> {
        self.trials
            .iter()
            .map(|t| Ok(self.backend.statistics(self.closed_loop, self.sample_time, basis, std::slice::from_ref(t))?.statistics))
            .collect()
    }
}
