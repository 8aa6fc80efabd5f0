//! A small seeded random number generator (deterministic across platforms).

/// Seeded generator of uniform and Gaussian samples.
#[derive(Debug, Clone)]
pub struct Rng {
    _state: u64,
}

impl Rng {
    /// A generator from a seed.
    pub fn new(_seed: u64) -> Self {
        todo!()
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        todo!()
    }
    /// Standard normal.
    pub fn normal(&mut self) -> f64 {
        todo!()
    }
}
