//! The tests' one deterministic generator (an LCG, independent of the crate's RNG).
//!
//! Every draw advances the state once (`state * 6364136223846793005 +
//! 1442695040888963407`, wrapping) and maps its top bits; the methods differ
//! only in that map, so a test's draws are fixed by its seed and the methods
//! it calls.

/// Linear congruential generator; the field is the state (the seed at first).
pub struct Lcg(pub u64);

impl Lcg {
    /// Advance the state and return it.
    pub fn step(&mut self) -> u64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        self.0
    }
    /// Uniform in [0, 1): the top 53 bits.
    pub fn unit(&mut self) -> f64 {
        ((self.step() >> 11) as f64) / ((1u64 << 53) as f64)
    }
    /// Uniform in [-1, 1).
    pub fn next(&mut self) -> f64 {
        self.unit() * 2.0 - 1.0
    }
    /// Uniform in [-0.5, 0.5).
    pub fn centered(&mut self) -> f64 {
        self.unit() - 0.5
    }
    /// Uniform in `[a, b)`.
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }
    /// An index in `0..m` (0 when `m` is 0) from the top 31 bits.
    pub fn below(&mut self, m: usize) -> usize {
        ((self.step() >> 33) as usize) % m.max(1)
    }
    /// Approximately standard normal: sum of 12 uniforms on [0, 1) minus 6.
    pub fn normal(&mut self) -> f64 {
        (0..12).map(|_| 0.5 * (self.next() + 1.0)).sum::<f64>() - 6.0
    }
    /// Uniform in (0, 1): the precision tests' draws.
    pub fn uniform_open(&mut self) -> f64 {
        ((self.step() >> 11) as f64 + 0.5) / ((1u64 << 53) as f64)
    }
    /// Standard normal (Box-Muller from two [`Self::uniform_open`] draws).
    pub fn box_muller(&mut self) -> f64 {
        let (u, v) = (self.uniform_open(), self.uniform_open());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}
