//! The tests' one deterministic generator (an LCG, independent of the crate's RNG).

/// Linear congruential generator with uniform draws in [-1, 1).
pub struct Lcg(pub u64);

impl Lcg {
    /// Uniform in [-1, 1).
    pub fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64) / ((1u64 << 53) as f64) * 2.0 - 1.0
    }
    /// Approximately standard normal: sum of 12 uniforms on [0, 1) minus 6.
    #[allow(dead_code)]
    pub fn normal(&mut self) -> f64 {
        (0..12).map(|_| 0.5 * (self.next() + 1.0)).sum::<f64>() - 6.0
    }
    /// Uniform in (0, 1): the precision tests' draws.
    #[allow(dead_code)]
    pub fn uniform_open(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 + 0.5) / ((1u64 << 53) as f64)
    }
    /// Standard normal (Box-Muller from two [`Self::uniform_open`] draws).
    #[allow(dead_code)]
    pub fn box_muller(&mut self) -> f64 {
        let (u, v) = (self.uniform_open(), self.uniform_open());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }
}
