//! Data drawn from a kernel prior: `y = Phi theta + noise` with `theta ~
//! N(0, blockdiag(K, alpha))` (FIR `layout`, one Coulomb column) on a smooth
//! random input, so that the tuner's answer can be checked against the truth.
use super::lcg::Lcg;
use kilc::basis::{Basis, Nonlinear};
use kilc::error::Result;
use kilc::evidence::source::StatisticsSource;
use kilc::evidence::{PriorFactor, Statistics};
use kilc::kernel::{build, FirLayout, KernelSpec};

/// One data set: the input, the output and the nonlinear columns of its basis.
pub struct Problem {
    /// The input (a random walk `acc = 0.95 acc + u`, `u` uniform in [-1, 1)).
    pub r: Vec<f64>,
    /// The output `Phi theta + sqrt(gamma) * noise`.
    pub y: Vec<f64>,
    /// The nonlinear columns (Coulomb).
    pub nonlinear: Vec<Nonlinear>,
}

impl Problem {
    /// `n` samples with theta drawn from `truth` on `layout` and `alpha` on the
    /// Coulomb column, white noise of variance `gamma`; draws from `Lcg(seed)`.
    pub fn new(truth: &KernelSpec, layout: FirLayout, n: usize, alpha: f64, gamma: f64, seed: u64) -> Self {
        let nonlinear = vec![Nonlinear::Coulomb];
        let basis = Basis { fir: Some(layout), nonlinear: nonlinear.clone() };
        let mut g = Lcg(seed);
        // A smooth random input (a random walk), so that long impulse responses are excited.
        let mut acc = 0.0;
        let r: Vec<f64> = (0..n)
            .map(|_| {
                acc = 0.95 * acc + g.next();
                acc
            })
            .collect();
        let cols = basis.columns(&r, 1.0);
        let prior = PriorFactor::new(Some(build(truth, layout).unwrap().factor().unwrap()), alpha, 1);
        let z: Vec<f64> = (0..prior.w.ncols()).map(|_| g.normal()).collect();
        let theta: Vec<f64> = (0..prior.w.nrows()).map(|i| (0..z.len()).map(|j| prior.w[(i, j)] * z[j]).sum()).collect();
        let y = (0..n).map(|t| (0..theta.len()).map(|j| cols[j][t] * theta[j]).sum::<f64>() + gamma.sqrt() * g.normal()).collect();
        Problem { r, y, nonlinear }
    }

    /// The basis of FIR `layout` and this data's nonlinear columns.
    pub fn basis(&self, layout: FirLayout) -> Basis {
        Basis { fir: Some(layout), nonlinear: self.nonlinear.clone() }
    }
}

impl StatisticsSource for Problem {
    fn statistics(&self, basis: &Basis) -> Result<Statistics> {
        Statistics::from_columns(basis, &basis.columns(&self.r, 1.0), &self.y)
    }
    fn shortest_trial(&self) -> usize {
        self.r.len()
    }
}
