//! The corpus's draws: uniform, log-uniform and index draws from the project's [`Rng`].
use crate::rng::Rng;

/// A stream of draws for one attempt at one case.
#[derive(Debug, Clone)]
pub struct Draw {
    rng: Rng,
}

impl Draw {
    /// The draws of attempt `attempt` at case `index`: `Rng::new(64 * index + attempt)`.
    pub fn new(index: u64, attempt: u64) -> Draw {
        Draw { rng: Rng::new(index.wrapping_mul(64).wrapping_add(attempt)) }
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.rng.uniform()
    }

    /// Uniform in [lo, hi).
    pub fn between(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Log-uniform in [lo, hi).
    pub fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        (lo.ln() + self.uniform() * (hi.ln() - lo.ln())).exp()
    }

    /// Uniform integer in `0..n` (`n > 0`).
    pub fn index(&mut self, n: usize) -> usize {
        ((self.uniform() * n as f64) as usize).min(n - 1)
    }

    /// A seed for another generator (the trials' noise), drawn from this stream.
    pub fn seed(&mut self) -> u64 {
        self.rng.next_u64()
    }
}
