//! Small dense state-space realisations and filtering.

/// `x[t+1] = A x[t] + B u[t]`, `y[t] = C x[t] + D u[t]`, SISO, dense row-major A.
#[derive(Debug, Clone)]
pub struct StateSpace {
    /// State dimension.
    pub n: usize,
    /// Row-major n x n.
    pub a: Vec<f64>,
    /// Input vector (n).
    pub b: Vec<f64>,
    /// Output row (n).
    pub c: Vec<f64>,
    /// Feedthrough.
    pub d: f64,
}

impl StateSpace {
    /// Output for input `u` from zero initial state.
    pub fn filter(&self, _u: &[f64]) -> Vec<f64> {
        todo!()
    }
}
