//! Square-root sufficient statistics of `[Phi Y]`.
//!
//! `[Phi D^-1, Y / s] = Q R` with `R` upper triangular, column scales `D`
//! (root-mean-square of each column, 1 for an all-zero column) and `s` (rms of
//! `Y`). `R` is all the evidence needs; the N-length signals are touched once.
use crate::basis::Basis;
use crate::error::{KilcError, Result};
use crate::model::ClosedLoop;
use faer::Mat;
use rayon::prelude::*;

/// One trial reduced to what the statistics need: reference and `Y = e + J f`.
#[derive(Debug, Clone)]
pub struct TrialSignals {
    /// Reference.
    pub r: Vec<f64>,
    /// `Y = e + J f`.
    pub y: Vec<f64>,
}

/// The triangular factor of the scaled `[Phi Y]` and its scales.
#[derive(Debug, Clone)]
pub struct Statistics {
    /// Column structure of `Phi` (theta order).
    pub basis: Basis,
    /// Total samples N over all trials.
    pub n_samples: usize,
    /// `R`: `k x (p+1)` upper triangular, `k = min(N, p+1)`; last column is `Y`.
    pub r: Mat<f64>,
    /// Column scales `D` (length p).
    pub col_scale: Vec<f64>,
    /// Scale `s` of `Y`.
    pub y_scale: f64,
}

fn rms(x: &[f64]) -> f64 {
    let n = x.len().max(1) as f64;
    (x.iter().map(|v| v * v).sum::<f64>() / n).sqrt()
}

fn scale_or_one(v: f64) -> f64 {
    if v > 0.0 && v.is_finite() {
        v
    } else {
        1.0
    }
}

impl Statistics {
    /// Statistics of trials under `basis`: `Phi = J Psi(r)` by filtering, then QR.
    pub fn from_trials(cl: &ClosedLoop, ts: f64, basis: &Basis, trials: &[TrialSignals]) -> Result<Self> {
        if trials.is_empty() {
            return Err(KilcError::input("data", "no trials given"));
        }
        let mut parts = Vec::with_capacity(trials.len());
        for tr in trials {
            basis.check_length(tr.r.len(), "n_ac + n_c")?;
            let cols = basis.columns(&tr.r, ts);
            let phi_cols: Vec<Vec<f64>> = cols.par_iter().map(|c| cl.apply_sp(c)).collect();
            parts.push(Self::from_columns(basis, &phi_cols, &tr.y)?);
        }
        let mut it = parts.into_iter();
        let mut acc = it.next().ok_or_else(|| KilcError::input("data", "no trials given"))?;
        for p in it {
            acc = acc.combine(&p)?;
        }
        Ok(acc)
    }

    /// Statistics of an explicit regressor given by columns and `Y`.
    pub fn from_columns(basis: &Basis, phi_cols: &[Vec<f64>], y: &[f64]) -> Result<Self> {
        let n = y.len();
        let p = phi_cols.len();
        if p != basis.n_theta() {
            return Err(KilcError::input("basis", format!("{p} columns given, basis has {}", basis.n_theta())));
        }
        if let Some(c) = phi_cols.iter().position(|c| c.len() != n) {
            return Err(KilcError::input("data", format!("column {c} has {} samples, Y has {n}", phi_cols[c].len())));
        }
        if y.iter().chain(phi_cols.iter().flatten()).any(|v| !v.is_finite()) {
            return Err(KilcError::numerical("statistics", "regressor or Y contains NaN or inf"));
        }
        let col_scale: Vec<f64> = phi_cols.iter().map(|c| scale_or_one(rms(c))).collect();
        let y_scale = scale_or_one(rms(y));
        let a = Mat::from_fn(n, p + 1, |i, j| if j < p { phi_cols[j][i] / col_scale[j] } else { y[i] / y_scale });
        let r = upper_factor(&a);
        Ok(Statistics { basis: basis.clone(), n_samples: n, r, col_scale, y_scale })
    }

    /// Number of regressor columns p.
    pub fn n_theta(&self) -> usize {
        self.col_scale.len()
    }

    /// `R` for other scales `D'`, `s'`: `R diag(D, s) diag(D', s')^-1`.
    fn rescaled(&self, col_scale: &[f64], y_scale: f64) -> Mat<f64> {
        let p = self.n_theta();
        let f: Vec<f64> = (0..=p).map(|j| if j < p { self.col_scale[j] / col_scale[j] } else { self.y_scale / y_scale }).collect();
        Mat::from_fn(self.r.nrows(), p + 1, |i, j| self.r[(i, j)] * f[j])
    }

    /// Statistics of the stacked data of `self` and `other` (same basis).
    pub fn combine(&self, other: &Statistics) -> Result<Statistics> {
        if self.basis != other.basis {
            return Err(KilcError::input("data", "cannot combine statistics of different structures"));
        }
        let (na, nb) = (self.n_samples as f64, other.n_samples as f64);
        let mix = |a: f64, b: f64| scale_or_one(((na * a * a + nb * b * b) / (na + nb)).sqrt());
        let col_scale: Vec<f64> = self.col_scale.iter().zip(&other.col_scale).map(|(&a, &b)| mix(a, b)).collect();
        let y_scale = mix(self.y_scale, other.y_scale);
        let ra = self.rescaled(&col_scale, y_scale);
        let rb = other.rescaled(&col_scale, y_scale);
        let (ka, kb) = (ra.nrows(), rb.nrows());
        let stacked = Mat::from_fn(ka + kb, ra.ncols(), |i, j| if i < ka { ra[(i, j)] } else { rb[(i - ka, j)] });
        Ok(Statistics {
            basis: self.basis.clone(),
            n_samples: self.n_samples + other.n_samples,
            r: upper_factor(&stacked),
            col_scale,
            y_scale,
        })
    }

    /// Statistics of a sub-structure (fewer FIR taps and/or nonlinear columns),
    /// by re-triangularising a column subset of `R` (never the signals again).
    pub fn subset(&self, basis: &Basis) -> Result<Statistics> {
        let cols = column_map(&self.basis, basis)?;
        let p = self.n_theta();
        let mut sel = cols.clone();
        sel.push(p);
        let a = Mat::from_fn(self.r.nrows(), sel.len(), |i, j| self.r[(i, sel[j])]);
        Ok(Statistics {
            basis: basis.clone(),
            n_samples: self.n_samples,
            r: upper_factor(&a),
            col_scale: cols.iter().map(|&c| self.col_scale[c]).collect(),
            y_scale: self.y_scale,
        })
    }

    /// `||Y||^2` in the user's units.
    pub fn y_norm_sq(&self) -> f64 {
        let p = self.n_theta();
        let s: f64 = (0..self.r.nrows()).map(|i| self.r[(i, p)].powi(2)).sum();
        s * self.y_scale * self.y_scale
    }
}

/// Indices of the columns of `sub` within `full`, or an error naming what is missing.
pub fn column_map(full: &Basis, sub: &Basis) -> Result<Vec<usize>> {
    let mut cols = Vec::with_capacity(sub.n_theta());
    if let Some(s) = sub.fir {
        let f = full.fir.ok_or_else(|| KilcError::input("n_ac", "the statistics have no FIR columns"))?;
        if s.n_ac > f.n_ac || s.n_c > f.n_c {
            return Err(KilcError::input(
                "n_ac",
                format!("structure (n_ac {}, n_c {}) exceeds the statistics' (n_ac {}, n_c {})", s.n_ac, s.n_c, f.n_ac, f.n_c),
            ));
        }
        for tau in -(s.n_ac as i64)..=(s.n_c as i64) {
            cols.push(f.index(tau));
        }
    }
    let nf = full.n_fir();
    for nl in &sub.nonlinear {
        let i = full
            .nonlinear
            .iter()
            .position(|x| x == nl)
            .ok_or_else(|| KilcError::input("nonlinear", format!("'{}' is not in the statistics", nl.name())))?;
        cols.push(nf + i);
    }
    Ok(cols)
}

/// Upper-triangular factor of a QR decomposition (`min(rows, cols) x cols`).
pub fn upper_factor(a: &Mat<f64>) -> Mat<f64> {
    let qr = a.qr();
    let r = qr.thin_R();
    let k = r.nrows();
    Mat::from_fn(k, a.ncols(), |i, j| if j >= i { r[(i, j)] } else { 0.0 })
}
