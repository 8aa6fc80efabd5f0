//! `--physical`: the least-squares reduction of the FIR part to derivative
//! gains, `f_FIR(r) ~= k_v r' + k_a r'' + k_j r''' + k_s r''''` on the
//! recorded reference, the derivatives by the rules of the nonlinear columns
//! (`velocity`, `acceleration`, `jerk`, `snap`); the nonlinear gains are kept.
use super::filter::Filter;
use crate::basis::{Basis, FirLayout, Nonlinear};
use crate::error::{KilcError, Result};

/// The derivative columns of the reduction, in order.
pub const DERIVATIVES: [Nonlinear; 4] = [Nonlinear::Velocity, Nonlinear::Acceleration, Nonlinear::Jerk, Nonlinear::Snap];

/// The reduced filter.
#[derive(Debug, Clone, PartialEq)]
pub struct Physical {
    /// `k_v, k_a, k_j, k_s` of the FIR part (units: feedforward per reference unit per s^k).
    pub fir_gains: [f64; 4],
    /// Derivative columns the reference could not tell apart from the others (gain set to 0).
    pub dropped: Vec<&'static str>,
}

impl Physical {
    /// The gain of each derivative in a controller: the FIR part's plus the
    /// posterior's own nonlinear column of the same name.
    pub fn total(&self, filter: &Filter) -> [f64; 4] {
        let mut k = self.fir_gains;
        for (nl, g) in &filter.nonlinear {
            if let Some(i) = DERIVATIVES.iter().position(|d| d == nl) {
                k[i] += g;
            }
        }
        k
    }

    /// The reduced filter's feedforward on `r`: derivative gains plus the nonlinear columns.
    pub fn feedforward(&self, filter: &Filter, r: &[f64]) -> Vec<f64> {
        let mut f = vec![0.0; r.len()];
        let terms = DERIVATIVES.iter().copied().zip(self.fir_gains).chain(filter.nonlinear.iter().copied());
        for (nl, g) in terms {
            if g != 0.0 {
                for (ft, c) in f.iter_mut().zip(nl.column(r, filter.sample_time)) {
                    *ft += g * c;
                }
            }
        }
        f
    }
}

/// The FIR part's output on `r` (as `apply` computes it, without the nonlinear columns).
pub fn fir_part(filter: &Filter, r: &[f64]) -> Vec<f64> {
    if filter.taps.is_empty() {
        return vec![0.0; r.len()];
    }
    let basis = Basis { fir: Some(FirLayout { n_ac: filter.n_ac, n_c: filter.n_c }), nonlinear: vec![] };
    basis.apply(r, filter.sample_time, &filter.taps)
}

/// Fit the derivative gains to the FIR part on `r` (Householder QR of the
/// column-normalised derivative matrix; a column the reference cannot
/// separate from the earlier ones gets gain 0). `origin` names `r` in errors.
pub fn reduce(filter: &Filter, r: &[f64], origin: &str) -> Result<Physical> {
    let n = r.len();
    if n < 3 {
        return Err(KilcError::input(origin, format!("a reference of {n} samples is too short for the derivative fit")));
    }
    let y = fir_part(filter, r);
    let mut cols: Vec<Vec<f64>> = DERIVATIVES.iter().map(|d| d.column(r, filter.sample_time)).collect();
    let norms: Vec<f64> = cols.iter().map(|c| c.iter().map(|v| v * v).sum::<f64>().sqrt()).collect();
    for (c, &s) in cols.iter_mut().zip(&norms) {
        if s > 0.0 {
            c.iter_mut().for_each(|v| *v /= s);
        }
    }
    let (keep, coef) = least_squares(&cols, &y);
    let mut fir_gains = [0.0; 4];
    let mut dropped = Vec::new();
    for j in 0..4 {
        if keep[j] && norms[j] > 0.0 {
            fir_gains[j] = coef[j] / norms[j];
        } else {
            dropped.push(DERIVATIVES[j].name());
        }
    }
    if let Some(i) = fir_gains.iter().position(|v| !v.is_finite()) {
        return Err(KilcError::numerical(
            format!("physical reduction on {origin}"),
            format!("gain of {} is not finite", DERIVATIVES[i].name()),
        ));
    }
    Ok(Physical { fir_gains, dropped })
}

/// Least squares `min ||A x - y||` for a few columns of unit norm, by
/// Householder QR; columns whose remaining norm is below 1e-10 are left out.
fn least_squares(cols: &[Vec<f64>], y: &[f64]) -> (Vec<bool>, Vec<f64>) {
    let p = cols.len();
    let mut a: Vec<Vec<f64>> = cols.to_vec();
    let mut b = y.to_vec();
    let mut keep = vec![false; p];
    let mut rows: Vec<usize> = Vec::new(); // pivot row of each kept column
    let mut used = 0usize;
    for j in 0..p {
        let tail: f64 = a[j][used..].iter().map(|v| v * v).sum::<f64>().sqrt();
        if tail < 1e-10 {
            continue;
        }
        // Householder vector for column j from row `used` down.
        let alpha = if a[j][used] > 0.0 { -tail } else { tail };
        let mut v: Vec<f64> = a[j][used..].to_vec();
        v[0] -= alpha;
        let vn: f64 = v.iter().map(|x| x * x).sum();
        if vn > 0.0 {
            let reflect = |x: &mut [f64]| {
                let s: f64 = x.iter().zip(&v).map(|(a, b)| a * b).sum::<f64>() * 2.0 / vn;
                x.iter_mut().zip(&v).for_each(|(a, b)| *a -= s * b);
            };
            for col in a.iter_mut().skip(j) {
                reflect(&mut col[used..]);
            }
            reflect(&mut b[used..]);
        }
        keep[j] = true;
        rows.push(used);
        used += 1;
    }
    // Back substitution over the kept columns.
    let kept: Vec<usize> = (0..p).filter(|&j| keep[j]).collect();
    let mut x = vec![0.0; p];
    for (k, &j) in kept.iter().enumerate().rev() {
        let row = rows[k];
        let mut s = b[row];
        for &l in &kept[k + 1..] {
            s -= a[l][row] * x[l];
        }
        x[j] = s / a[j][row];
    }
    (keep, x)
}
