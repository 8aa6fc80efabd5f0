//! Evidence backends: one trait, a batch of ratio-form configurations in,
//! log evidences (and gradients where asked) out.
//!
//! A backend scores configurations against prepared statistics
//! ([`StatsBank`]); it knows nothing of the tuner. The CPU backend ([`cpu`])
//! is the reference; every other backend is tested against it.

pub mod cpu;
pub mod gpu;

use crate::config::KilcConfig;
use crate::error::Result;
pub use crate::evidence::bank::{Evaluation, Noise, Request, StatsBank};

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
}
