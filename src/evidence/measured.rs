//! Sufficient statistics for a closed loop given by a measured impulse response.
//!
//! `Phi = J Psi(r)` with `J` the lower-triangular Toeplitz matrix of the measured
//! `h_SP` (zero beyond its length), by direct convolution: the causal FIR
//! column of tap `tau >= 0` is the shift of `J r` by `tau` (exactly, as for the
//! state-space path), the anti-causal and nonlinear columns are convolved one
//! by one (`O(N min(N, L))` each, `L` the response length). Each trial's
//! `[Phi Y]` is reduced by [`Statistics::from_columns`] and trials are combined
//! by re-triangularising the stacked factors ([`Statistics::combine`]); memory
//! is `N x p` per trial (the state-space path streams in row blocks instead).
use super::{Statistics, TrialSignals};
use crate::basis::{shifted, Basis};
use crate::error::{KilcError, Result};
use crate::model::closed_loop::convolve;
use rayon::prelude::*;

/// Statistics of `trials` under `basis` for the measured response `h_sp`.
pub fn from_trials(h_sp: &[f64], ts: f64, basis: &Basis, trials: &[TrialSignals]) -> Result<Statistics> {
    let mut acc: Option<Statistics> = None;
    for tr in trials {
        basis.check_length(tr.r.len(), "n_ac + n_c")?;
        let n = tr.y.len();
        if tr.r.len() != n {
            return Err(KilcError::input("data", format!("column 0 has {} samples, Y has {n}", tr.r.len())));
        }
        let cols = regressor_columns(h_sp, ts, basis, &tr.r);
        let st = Statistics::from_columns(basis, &cols, &tr.y)?;
        acc = Some(match acc.take() {
            None => st,
            Some(a) => a.combine(&st)?,
        });
    }
    acc.ok_or_else(|| KilcError::input("data", "no trials given"))
}

/// The columns of `Phi = J Psi(r)` (theta order) for the measured response `h_sp`.
pub fn regressor_columns(h_sp: &[f64], ts: f64, basis: &Basis, r: &[f64]) -> Vec<Vec<f64>> {
    let n = r.len();
    let mut cols: Vec<Vec<f64>> = Vec::with_capacity(basis.n_theta());
    if let Some(l) = basis.fir {
        let g0 = convolve(h_sp, r);
        let anti: Vec<Vec<f64>> =
            (1..=l.n_ac as i64).rev().collect::<Vec<_>>().par_iter().map(|&a| convolve(h_sp, &shifted(r, -a, n))).collect();
        cols.extend(anti);
        for tau in 0..=l.n_c as i64 {
            cols.push(shifted(&g0, tau, n));
        }
    }
    let nl: Vec<Vec<f64>> = basis.nonlinear.par_iter().map(|c| convolve(h_sp, &c.column(r, ts))).collect();
    cols.extend(nl);
    cols
}
