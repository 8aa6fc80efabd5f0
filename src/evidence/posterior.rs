//! Posterior of theta given data: mean, standard deviation, and prediction.
//!
//! Mean `theta* = W w` with `w = T^{-1} t_y`; covariance `gamma_s V V^T` with
//! `V = W T^{-1}` (normalised units cancel: see DESIGN.md section 1). With
//! `gamma = 0` (least squares) the standard deviations are the least-squares
//! standard errors with the residual variance `rss / (N - m)`.
use super::{matching, Prepared, PriorFactor, Solved};
use crate::basis::Basis;
use crate::config::KilcConfig;
use crate::error::Result;
use crate::evidence::Statistics;
use faer::Mat;

/// The posterior of theta for one configuration and data set ([`posterior`]).
///
/// With one column, the mean is the ridge estimate
/// `alpha phi.y / (gamma + alpha |phi|^2)`:
///
/// ```
/// use kilc::basis::{Basis, Nonlinear};
/// use kilc::kernel::KernelSpec;
/// use kilc::{KilcConfig, Statistics};
///
/// # fn main() -> kilc::Result<()> {
/// let phi: Vec<f64> = (0..40).map(|t| (t as f64 * 0.3).sin()).collect();
/// let y: Vec<f64> = phi.iter().enumerate().map(|(t, p)| 2.0 * p + 0.05 * ((t % 5) as f64 - 2.0)).collect();
/// let stats = Statistics::from_columns(&Basis { fir: None, nonlinear: vec![Nonlinear::Velocity] }, &[phi.clone()], &y)?;
/// let (alpha, gamma) = (10.0, 0.01);
/// let cfg = KilcConfig::new(None, vec![Nonlinear::Velocity], KernelSpec::default(), alpha, gamma);
/// let post = kilc::evidence::posterior(&stats, &cfg)?;
/// let (pp, py) = (phi.iter().map(|v| v * v).sum::<f64>(), phi.iter().zip(&y).map(|(a, b)| a * b).sum::<f64>());
/// let ridge = alpha * py / (gamma + alpha * pp);
/// assert!((post.theta[0] - ridge).abs() < 1e-12 * ridge.abs());
/// // Its variance: alpha gamma / (gamma + alpha |phi|^2).
/// let sd = (alpha * gamma / (gamma + alpha * pp)).sqrt();
/// assert!((post.theta_std[0] - sd).abs() < 1e-12 * sd);
/// # Ok(()) }
/// ```
#[derive(Debug, Clone)]
pub struct Posterior {
    /// Posterior mean, theta order.
    pub theta: Vec<f64>,
    /// Posterior standard deviation of each parameter.
    pub theta_std: Vec<f64>,
    /// Log evidence; `None` when `gamma = 0`.
    pub log_evidence: Option<f64>,
    /// `V = W T^{-1}` scaled so that `Cov(theta) = V V^T` (p x m).
    pub cov_factor: Mat<f64>,
    /// The configuration it was computed with.
    pub config: KilcConfig,
}

/// The posterior of theta for `cfg` given `stats` (a superset structure is fine).
pub fn posterior(stats: &Statistics, cfg: &KilcConfig) -> Result<Posterior> {
    let stats = matching(stats, cfg)?;
    let prior = PriorFactor::from_config(cfg)?;
    let prepared = Prepared::new(&stats);
    let solved = prepared.factor(&prior.w, prior.upper_triangular, cfg.gamma)?;
    Ok(from_solved(&solved, &prior.w, cfg))
}

/// Assemble the posterior from a triangularised candidate.
pub fn from_solved(solved: &Solved, w: &Mat<f64>, cfg: &KilcConfig) -> Posterior {
    let sf = &solved.factor;
    let (p, m) = (w.nrows(), w.ncols());
    let sol = sf.solution();
    let theta: Vec<f64> = (0..p).map(|i| (0..m).map(|j| w[(i, j)] * sol[j]).sum()).collect();
    let noise = if cfg.gamma > 0.0 {
        solved.gamma_s
    } else if solved.n > m {
        sf.residual() / (solved.n - m) as f64
    } else {
        0.0
    };
    let sn = noise.sqrt();
    let mut v = Mat::<f64>::zeros(p, m);
    let mut row = vec![0.0; m];
    for i in 0..p {
        for (j, x) in row.iter_mut().enumerate() {
            *x = w[(i, j)];
        }
        sf.solve_row(&mut row);
        for (j, &x) in row.iter().enumerate() {
            v[(i, j)] = x * sn;
        }
    }
    let theta_std = (0..p).map(|i| (0..m).map(|j| v[(i, j)].powi(2)).sum::<f64>().sqrt()).collect();
    let log_evidence = if cfg.gamma > 0.0 { solved.log_evidence().ok() } else { None };
    Posterior { theta, theta_std, log_evidence, cov_factor: v, config: cfg.clone() }
}

impl Posterior {
    /// The feedforward `Psi(r) theta*` and its standard deviation for reference `r`.
    pub fn feedforward(&self, r: &[f64], ts: f64) -> (Vec<f64>, Vec<f64>) {
        let basis: Basis = self.config.basis();
        let f = basis.apply(r, ts, &self.theta);
        let m = self.cov_factor.ncols();
        let mut var = vec![0.0; r.len()];
        let mut col = vec![0.0; self.theta.len()];
        for j in 0..m {
            for (i, c) in col.iter_mut().enumerate() {
                *c = self.cov_factor[(i, j)];
            }
            let g = basis.apply(r, ts, &col);
            for (v, x) in var.iter_mut().zip(g) {
                *v += x * x;
            }
        }
        (f, var.into_iter().map(f64::sqrt).collect())
    }
}

impl Posterior {
    /// The error predicted for the next trial on data `(r, Y)`: `Y - J Psi(r) theta*`,
    /// with the standard deviation of `J Psi(r) theta*` from the posterior covariance.
    pub fn predicted_error(&self, cl: &crate::model::ClosedLoop, r: &[f64], y: &[f64], ts: f64) -> (Vec<f64>, Vec<f64>) {
        let basis: Basis = self.config.basis();
        let fit = cl.apply_sp(&basis.apply(r, ts, &self.theta));
        let pred = y.iter().zip(&fit).map(|(a, b)| a - b).collect();
        let cols: Vec<Vec<f64>> = (0..self.cov_factor.ncols())
            .map(|j| {
                let c: Vec<f64> = (0..self.theta.len()).map(|i| self.cov_factor[(i, j)]).collect();
                basis.apply(r, ts, &c)
            })
            .collect();
        let filtered = cl.apply_sp_columns(&cols);
        let mut var = vec![0.0; r.len()];
        for c in &filtered {
            for (v, x) in var.iter_mut().zip(c) {
                *v += x * x;
            }
        }
        (pred, var.into_iter().map(f64::sqrt).collect())
    }
}
