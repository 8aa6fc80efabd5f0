//! The N-space formulas, a test oracle for small N only.
//!
//! `Sigma = Phi K Phi^T + gamma I_N`, factored by Cholesky:
//! `log p(Y) = -1/2 Y^T Sigma^-1 Y - 1/2 log det Sigma - N/2 log(2 pi)` and
//! `theta* = K Phi^T Sigma^-1 Y`. O(N^3): never used by the tuner.
use crate::error::{KilcError, Result};
use faer::linalg::solvers::Solve;
use faer::{Mat, Side};

/// Log evidence and posterior mean by the N-space formula.
pub fn evidence_and_mean(phi: &Mat<f64>, k: &Mat<f64>, gamma: f64, y: &[f64]) -> Result<(f64, Vec<f64>)> {
    let n = phi.nrows();
    let mut sigma = phi * k * phi.transpose();
    for i in 0..n {
        sigma[(i, i)] += gamma;
    }
    let llt = sigma.llt(Side::Lower).map_err(|e| KilcError::numerical("N-space oracle", format!("{e:?}")))?;
    let l = llt.L();
    let logdet: f64 = (0..n).map(|i| 2.0 * l[(i, i)].ln()).sum();
    let yv = Mat::from_fn(n, 1, |i, _| y[i]);
    let a = llt.solve(&yv);
    let quad: f64 = (0..n).map(|i| y[i] * a[(i, 0)]).sum();
    let lp = -0.5 * (quad + logdet + n as f64 * (2.0 * std::f64::consts::PI).ln());
    let theta = k * phi.transpose() * &a;
    Ok((lp, (0..theta.nrows()).map(|i| theta[(i, 0)]).collect()))
}
