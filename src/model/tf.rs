//! SISO discrete-time transfer functions in `z` (descending powers).
use crate::error::Result;
use crate::model::StateSpace;
use faer::c64;

/// A proper discrete-time transfer function `num(z)/den(z)`.
#[derive(Debug, Clone)]
pub struct TransferFunction {
    _private: (),
}

impl TransferFunction {
    /// From coefficients in descending powers of z. Errors (message only, the caller adds the location):
    /// empty, non-finite, zero leading denominator coefficient, deg num > deg den (not proper).
    pub fn from_num_den(_num: Vec<f64>, _den: Vec<f64>) -> Result<Self> {
        todo!()
    }
    /// From zeros, poles (complex values; conjugate pairs required) and gain:
    /// `gain * prod(z - z_i) / prod(z - p_i)`.
    pub fn from_zpk(_zeros: Vec<c64>, _poles: Vec<c64>, _gain: f64) -> Result<Self> {
        todo!()
    }
    /// Numerator coefficients, descending powers.
    pub fn num(&self) -> Vec<f64> {
        todo!()
    }
    /// Denominator coefficients, descending powers, leading coefficient 1.
    pub fn den(&self) -> Vec<f64> {
        todo!()
    }
    /// Zeros (roots of the numerator).
    pub fn zeros(&self) -> Vec<c64> {
        todo!()
    }
    /// Poles (roots of the denominator).
    pub fn poles(&self) -> Vec<c64> {
        todo!()
    }
    /// deg den - deg num.
    pub fn relative_degree(&self) -> usize {
        todo!()
    }
    /// This transfer function times a constant gain.
    pub fn scaled(&self, _gain: f64) -> Self {
        todo!()
    }
    /// A well-conditioned state-space realisation (cascade of sections where factored).
    pub fn state_space(&self) -> StateSpace {
        todo!()
    }
}
