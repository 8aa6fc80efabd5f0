//! The closed loop of plant P and controller C: `S = 1/(1+PC)` and `J = SP`.
use crate::error::Result;
use faer::{c64, Mat};

/// Closed loop realised in state space (no expanded closed-loop polynomial).
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    _private: (),
}

impl ClosedLoop {
    /// Closed-loop poles (eigenvalues of the closed-loop state matrix).
    pub fn poles(&self) -> Vec<c64> {
        todo!()
    }
    /// True when every pole lies strictly inside the unit circle.
    pub fn is_stable(&self) -> bool {
        todo!()
    }
    /// Error [`crate::KilcError::Unstable`] naming `origin` unless stable.
    pub fn ensure_stable(&self, _origin: &str) -> Result<()> {
        todo!()
    }
    /// Impulse response h(0..n-1) of SP (unit sample at t = 0, not divided by Ts).
    pub fn impulse_sp(&self, _n: usize) -> Vec<f64> {
        todo!()
    }
    /// Impulse response of S.
    pub fn impulse_s(&self, _n: usize) -> Vec<f64> {
        todo!()
    }
    /// `J u`: response of SP to `u` from rest, by filtering.
    pub fn apply_sp(&self, _u: &[f64]) -> Vec<f64> {
        todo!()
    }
    /// `S r`: response of S to `r` from rest.
    pub fn apply_s(&self, _r: &[f64]) -> Vec<f64> {
        todo!()
    }
    /// Dense lower-triangular Toeplitz J (n x n), for small n and tests only.
    pub fn dense_sp(&self, _n: usize) -> Mat<f64> {
        todo!()
    }
}
