//! Learning matrices and convergence measures of the KILC update.
//!
//! `L = K Phi^T (Phi K Phi^T + gamma I)^-1`, `Q = L Phi`, and the update
//! `theta_{j+1} = Q theta_j + L e_j`. Monotonic convergence in the 2-norm holds
//! when `sigma_max(Q - L J_true Psi) < 1`. Against the learning model itself
//! (`J_true = J`) that matrix is exactly zero, so the measures are only
//! informative against a different "true" system.
pub mod robust;

use crate::error::{KilcError, Result};
use crate::evidence::PriorFactor;
use faer::linalg::triangular_solve::{solve_lower_triangular_in_place, solve_upper_triangular_in_place};
use faer::{Mat, Par};
use serde::Serialize;

/// The learning matrices of one configuration on one reference.
#[derive(Debug, Clone)]
pub struct LearningMatrices {
    /// `L` (p x N).
    pub l: Mat<f64>,
    /// `Q = L Phi` (p x p).
    pub q: Mat<f64>,
}

/// `L = W A^-1 W^T Phi^T` with `A = W^T Phi^T Phi W + gamma I = T^T T` from a QR of
/// `[Phi W; sqrt(gamma) I]` (square-root form; `gamma = 0` is least squares).
pub fn learning_matrices(phi: &Mat<f64>, prior: &PriorFactor, gamma: f64) -> Result<LearningMatrices> {
    let w = &prior.w;
    let (n, m) = (phi.nrows(), w.ncols());
    let c = phi * w;
    let sg = gamma.sqrt();
    let stacked = Mat::from_fn(n + m, m, |i, j| {
        if i < n {
            c[(i, j)]
        } else if i - n == j {
            sg
        } else {
            0.0
        }
    });
    let t = crate::evidence::stats::upper_factor(&stacked);
    if t.nrows() < m || (0..m).any(|j| t[(j, j)] == 0.0 || !t[(j, j)].is_finite()) {
        return Err(KilcError::numerical("learning matrices", "A = W^T Phi^T Phi W + gamma I is singular"));
    }
    let t = t.subrows(0, m).subcols(0, m).to_owned();
    // Z = T^-T C^T, then L = W T^-1 Z.
    let mut z = c.transpose().to_owned();
    solve_lower_triangular_in_place(t.transpose(), z.as_mut(), Par::rayon(0));
    solve_upper_triangular_in_place(t.as_ref(), z.as_mut(), Par::rayon(0));
    let l = w * &z;
    let q = &l * phi;
    Ok(LearningMatrices { l, q })
}

/// Convergence measures of `Q - L J_true Psi = L (Phi - Phi_true)`.
#[derive(Debug, Clone, Serialize)]
pub struct Convergence {
    /// Largest singular value (monotonic convergence in the 2-norm when < 1).
    pub sigma_max: f64,
    /// Spectral radius (asymptotic convergence when < 1).
    pub spectral_radius: f64,
    /// What the measures were computed against.
    pub against: String,
}

/// Measures of the learning update against `phi_true = J_true Psi`.
pub fn convergence(lm: &LearningMatrices, phi_true: &Mat<f64>, against: &str) -> Result<Convergence> {
    let m = &lm.q - &lm.l * phi_true;
    let sv = m.singular_values().map_err(|e| KilcError::numerical("convergence measure", format!("SVD failed: {e:?}")))?;
    let ev = m.eigenvalues().map_err(|e| KilcError::numerical("convergence measure", format!("eigenvalues failed: {e:?}")))?;
    Ok(Convergence {
        sigma_max: sv.iter().cloned().fold(0.0, f64::max),
        spectral_radius: ev.iter().map(|z| z.norm()).fold(0.0, f64::max),
        against: against.to_string(),
    })
}

/// The note printed next to measures computed against the learning model itself.
pub const SELF_MODEL_NOTE: &str =
    "against the learning model itself Q - L J Psi = 0 exactly: these measures only mean something against a different true system";

/// Dense `Phi = J Psi` (N x p) from filtered columns.
pub fn dense_regressor(phi_cols: &[Vec<f64>]) -> Mat<f64> {
    let n = phi_cols.first().map_or(0, |c| c.len());
    Mat::from_fn(n, phi_cols.len(), |i, j| phi_cols[j][i])
}
