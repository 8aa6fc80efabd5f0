//! The N-space evidence and posterior in double-double: an oracle that shares
//! no code with the library's square-root path.
//!
//! `Sigma = Phi K Phi^T + gamma I_N` is formed in double-double from f64
//! inputs (the regressor columns, `gamma`) that are taken as exact, factored
//! by a double-double Cholesky, and
//! `log p = -1/2 (Y^T Sigma^-1 Y + log det Sigma + N ln 2 pi)`,
//! `theta = K Phi^T Sigma^-1 Y`, `Cov = K - K Phi^T Sigma^-1 Phi K`.
use super::dd::{self, Dd, EPS_DD};
use kilc::kernel::FirLayout;

/// A dense p x p matrix in double-double (row-major).
#[derive(Debug, Clone)]
pub struct DdSquare {
    pub p: usize,
    pub a: Vec<Dd>,
}

impl DdSquare {
    pub fn get(&self, i: usize, j: usize) -> Dd {
        self.a[i * self.p + j]
    }
}

/// The prior covariance in double-double: the FIR block from a per-side
/// formula `f(causal, i, i')` (side indices, see DESIGN.md section 2), then
/// `alpha I` for `n_nl` nonlinear columns.
pub fn kernel_dd(layout: FirLayout, f: impl Fn(bool, usize, usize) -> Dd, alpha: f64, n_nl: usize) -> DdSquare {
    let nf = layout.n_taps();
    let p = nf + n_nl;
    let mut a = vec![Dd::ZERO; p * p];
    let side = |c: usize| -> (bool, usize) {
        if c >= layout.n_ac {
            (true, c - layout.n_ac)
        } else {
            (false, layout.n_ac - 1 - c)
        }
    };
    for r in 0..nf {
        for c in 0..nf {
            let (cr, ir) = side(r);
            let (cc, ic) = side(c);
            if cr == cc {
                a[r * p + c] = f(cr, ir, ic);
            }
        }
    }
    for j in nf..p {
        a[j * p + j] = Dd::new(alpha);
    }
    DdSquare { p, a }
}

/// TC per side: `lambda beta^max(i, i')` with `i = tau` (causal) and
/// `i = -tau - 1` (anti-causal), which is the DESIGN.md formula.
pub fn tc_dd(layout: FirLayout, lc: f64, bc: f64, lac: f64, bac: f64, alpha: f64, n_nl: usize) -> DdSquare {
    kernel_dd(
        layout,
        |causal, i, j| {
            let (l, b) = if causal { (lc, bc) } else { (lac, bac) };
            Dd::new(b).powi(i.max(j) as u32).mul_f64(l)
        },
        alpha,
        n_nl,
    )
}

/// DC per side: `lambda beta^((i + i')/2) rho^|i - i'|`.
#[allow(clippy::too_many_arguments)]
pub fn dc_dd(layout: FirLayout, lc: f64, bc: f64, rc: f64, lac: f64, bac: f64, rac: f64, alpha: f64, n_nl: usize) -> DdSquare {
    let (sbc, sbac) = (Dd::new(bc).sqrt(), Dd::new(bac).sqrt());
    kernel_dd(
        layout,
        |causal, i, j| {
            let (l, sb, r) = if causal { (lc, sbc, rc) } else { (lac, sbac, rac) };
            (sb.powi((i + j) as u32) * Dd::new(r).powi(i.abs_diff(j) as u32)).mul_f64(l)
        },
        alpha,
        n_nl,
    )
}

/// `K = W W^T` in double-double from an f64 factor (taken as exact).
pub fn from_factor(w: &faer::Mat<f64>) -> DdSquare {
    let (p, m) = (w.nrows(), w.ncols());
    let mut a = vec![Dd::ZERO; p * p];
    for i in 0..p {
        for j in 0..p {
            let mut s = Dd::ZERO;
            for c in 0..m {
                s += Dd::new(w[(i, c)]).mul_f64(w[(j, c)]);
            }
            a[i * p + j] = s;
        }
    }
    DdSquare { p, a }
}

/// What the oracle returns.
#[derive(Debug, Clone)]
pub struct Reference {
    pub n: usize,
    /// `Y^T Sigma^-1 Y`.
    pub quad: Dd,
    /// `log det Sigma`.
    pub log_det: Dd,
    /// `log p(Y)`.
    pub log_evidence: Dd,
    /// Posterior mean.
    pub theta: Vec<f64>,
    /// Posterior standard deviations (empty unless asked for).
    pub theta_std: Vec<f64>,
    /// A priori bound on the oracle's own error in `log p` (nats), from its
    /// backward error relative to `lambda_min(Sigma) >= gamma`.
    pub error_bound: f64,
}

impl Reference {
    /// For a ratio-form prior (computed with `gamma = 1`, i.e. `Sigma_1`):
    /// the evidence of `Sigma = g Sigma_1`, in double-double.
    pub fn evidence_at_scale(&self, g: f64) -> Dd {
        let n = self.n as f64;
        let g = Dd::new(g);
        let two_pi = dd::pi().mul_f64(2.0);
        -(self.quad / g + g.ln().mul_f64(n) + self.log_det + two_pi.ln().mul_f64(n)).mul_f64(0.5)
    }

    /// `gamma* = Y^T Sigma_1^-1 Y / N` for a ratio-form prior.
    pub fn profiled_gamma(&self) -> f64 {
        (self.quad / Dd::new(self.n as f64)).to_f64()
    }
}

/// The double-double N-space oracle. `phi` holds the regressor columns
/// (each of length N), `k` the prior covariance (p x p).
pub fn nspace(phi: &[Vec<f64>], k: &DdSquare, gamma: f64, y: &[f64], want_std: bool) -> Reference {
    let (n, p) = (y.len(), phi.len());
    assert_eq!(k.p, p);
    assert!(phi.iter().all(|c| c.len() == n));
    // M = Phi K (N x p, row-major).
    let mut m = vec![Dd::ZERO; n * p];
    for t in 0..n {
        let row = &mut m[t * p..(t + 1) * p];
        for (l, col) in phi.iter().enumerate() {
            let x = col[t];
            if x == 0.0 {
                continue;
            }
            let kl = &k.a[l * p..(l + 1) * p];
            for (mj, &klj) in row.iter_mut().zip(kl) {
                *mj += klj.mul_f64(x);
            }
        }
    }
    // Sigma = M Phi^T + gamma I, lower triangle packed by rows.
    let idx = |i: usize, j: usize| i * (i + 1) / 2 + j;
    let phi_rows: Vec<Vec<f64>> = (0..n).map(|t| phi.iter().map(|c| c[t]).collect()).collect();
    let mut l = vec![Dd::ZERO; n * (n + 1) / 2];
    for t in 0..n {
        let mt = &m[t * p..(t + 1) * p];
        for s in 0..=t {
            let mut acc = if s == t { Dd::new(gamma) } else { Dd::ZERO };
            for (mj, &x) in mt.iter().zip(&phi_rows[s]) {
                if x != 0.0 {
                    acc += mj.mul_f64(x);
                }
            }
            l[idx(t, s)] = acc;
        }
    }
    // Cholesky, in place.
    for t in 0..n {
        for s in 0..=t {
            let (rt, rs) = (idx(t, 0), idx(s, 0));
            let mut acc = l[rt + s];
            for q in 0..s {
                acc -= l[rt + q] * l[rs + q];
            }
            if s == t {
                assert!(acc.hi > 0.0, "double-double Cholesky: pivot {t} is {acc:?}");
                l[rt + t] = acc.sqrt();
            } else {
                l[rt + s] = acc / l[rs + s];
            }
        }
    }
    let forward = |b: &mut [Dd]| {
        for t in 0..n {
            let rt = idx(t, 0);
            let mut acc = b[t];
            for q in 0..t {
                acc -= l[rt + q] * b[q];
            }
            b[t] = acc / l[rt + t];
        }
    };
    let mut z: Vec<Dd> = y.iter().map(|&v| Dd::new(v)).collect();
    forward(&mut z);
    let quad = z.iter().fold(Dd::ZERO, |s, &v| s + v * v);
    let log_det = (0..n).fold(Dd::ZERO, |s, t| s + l[idx(t, t)].ln().mul_f64(2.0));
    let two_pi = dd::pi().mul_f64(2.0);
    let log_evidence = -(quad + log_det + two_pi.ln().mul_f64(n as f64)).mul_f64(0.5);
    // a = L^-T z = Sigma^-1 Y, theta = K Phi^T a.
    let mut a = z;
    for t in (0..n).rev() {
        let mut acc = a[t];
        for q in t + 1..n {
            acc -= l[idx(q, t)] * a[q];
        }
        a[t] = acc / l[idx(t, t)];
    }
    let g: Vec<Dd> = phi.iter().map(|c| c.iter().zip(&a).fold(Dd::ZERO, |s, (&x, &v)| s + v.mul_f64(x))).collect();
    let theta: Vec<f64> = (0..p).map(|i| (0..p).fold(Dd::ZERO, |s, j| s + k.get(i, j) * g[j]).to_f64()).collect();
    let mut theta_std = Vec::new();
    if want_std {
        let mut v = vec![Dd::ZERO; n];
        for j in 0..p {
            for t in 0..n {
                v[t] = m[t * p + j];
            }
            forward(&mut v);
            let var = k.get(j, j) - v.iter().fold(Dd::ZERO, |s, &x| s + x * x);
            theta_std.push(var.to_f64().max(0.0).sqrt());
        }
    }
    // Backward error: forming Sigma costs at most (p + 2) u c_t c_s per entry with
    // c_t = sum_l |Phi_tl| sqrt(K_ll) (|K_lj| <= sqrt(K_ll K_jj) for a PSD K), the
    // Cholesky and the solves at most ~N (N + 1) u max Sigma_tt in norm. Relative to
    // lambda_min(Sigma) >= gamma that is a relative perturbation delta of every
    // eigenvalue, so |d log det| <= N delta and |d quad| <= quad delta (to first order).
    let sk: Vec<f64> = (0..p).map(|j| k.get(j, j).to_f64().max(0.0).sqrt()).collect();
    let cmax2 = phi_rows.iter().map(|r| r.iter().zip(&sk).map(|(x, s)| x.abs() * s).sum::<f64>().powi(2)).fold(0.0, f64::max);
    let nn = (n + p + 3) as f64;
    let delta = nn * nn * EPS_DD * (cmax2 + gamma) / gamma;
    let error_bound = (n as f64 + quad.to_f64()) * delta;
    Reference { n, quad, log_det, log_evidence, theta, theta_std, error_bound }
}
