//! Screening FIR structures at fixed hyperparameters: the exact profiled log
//! evidence of every structure on one line of the `(n_ac, n_c)` plane, from
//! one factor that grows a tap at a time.
//!
//! A line holds one side's order fixed and grows the other side's taps
//! outwards (`tau = 0, 1, 2, ...` causal, `tau = -1, -2, ...` anti-causal).
//! Its columns are ordered `[fixed side, nonlinear, growing side, Y]` and
//! triangularised once from the statistics (`R_line`, scaled to the ratio
//! form's units). The prior enters in precision form: with `K / gamma = L L^T`
//! (`L` the lower Cholesky factor in growth order), a smaller structure's
//! `L` is a leading block of the larger one's, and so is `M = L^-1`; for TC,
//! DC and the ridge `M` is lower bidiagonal in closed form. The stacked
//! `[R_line; M]` is kept triangular (`T`): each tap adds the row of `M` that
//! belongs to it, folded into `T` by one Givens sweep (`O(p^2)`), and after it
//! the leading block of `T` is the square-root factor of
//! `R^T R + (K / gamma)^-1` of that structure, its `Y` column below the block
//! the residual. Then, as in [`super::prepared::Prepared::profiled`],
//! `log det A = 2 sum ln T_ii - 2 sum ln M_ii`, `gamma* = q / N` and the
//! profiled log evidence follows; a whole line costs a few evaluations at its
//! largest structure.
use super::Statistics;
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::kernel::{FirLayout, KernelSpec};
use faer::Mat;

/// Which side of the FIR block a line grows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Grow {
    /// `n_c` grows (`tau = 0, 1, ...`), `n_ac` is held.
    Causal,
    /// `n_ac` grows (`tau = -1, -2, ...`), `n_c` is held.
    Anticausal,
}

/// One line of the structure plane.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScreenLine {
    /// The side that grows.
    pub grow: Grow,
    /// The held side's order (`n_ac` for a causal line, `n_c` for an anti-causal one).
    pub held: usize,
    /// The growing side's largest order.
    pub max: usize,
}

impl ScreenLine {
    /// The structure at order `k` of the growing side.
    pub fn layout(&self, k: usize) -> FirLayout {
        match self.grow {
            Grow::Causal => FirLayout { n_ac: self.held, n_c: k },
            Grow::Anticausal => FirLayout { n_ac: k, n_c: self.held },
        }
    }
}

/// The inverse Cholesky factor `M = L^-1` of one side's prior (ratio form),
/// lower bidiagonal in growth order: row `i` holds `diag[i]` at column `i`
/// and `sub[i]` at column `i - 1` (`sub[0] = 0`).
#[derive(Debug, Clone, PartialEq)]
pub struct SidePrecision {
    /// Diagonal of `M`.
    pub diag: Vec<f64>,
    /// Sub-diagonal of `M` (`sub[0]` unused, 0).
    pub sub: Vec<f64>,
}

/// Largest `ln |M_ii|` kept: a tap whose prior standard deviation is below
/// `e^-LN_PIN` of the first is pinned at zero by its prior, and the line is
/// flat from there on (the entries would otherwise overflow).
const LN_PIN: f64 = 300.0;

impl SidePrecision {
    /// DC on `n` taps: `lambda beta^((i + j) / 2) rho^|i - j|` is
    /// `sqrt(lambda) D_beta` times the AR(1) factor, whose inverse is
    /// `e_0 = x_0`, `e_i = (x_i - rho x_(i-1)) / sqrt(1 - rho^2)`. Taps past
    /// the pin ([`LN_PIN`]) are left out.
    pub fn dc(lambda: f64, beta: f64, rho: f64, n: usize) -> Self {
        let s = (1.0 - rho * rho).sqrt();
        let (ln_l, ln_b) = (lambda.ln(), beta.ln());
        let mut out = SidePrecision { diag: Vec::with_capacity(n), sub: Vec::with_capacity(n) };
        for i in 0..n {
            // ln of beta^(-i/2) / sqrt(lambda)
            let ln_d = -0.5 * ln_b * i as f64 - 0.5 * ln_l;
            if ln_d > LN_PIN {
                break;
            }
            if i == 0 {
                out.diag.push(ln_d.exp());
                out.sub.push(0.0);
            } else {
                out.diag.push(ln_d.exp() / s);
                out.sub.push(-rho / s * (ln_d + 0.5 * ln_b).exp());
            }
        }
        out
    }

    /// The ridge `lambda I` on `n` taps.
    pub fn ridge(lambda: f64, n: usize) -> Self {
        SidePrecision { diag: vec![1.0 / lambda.sqrt(); n], sub: vec![0.0; n] }
    }

    /// One side of a closed-form kernel: TC (DC with `rho = sqrt(beta)`), DC,
    /// the ridge; `None` for the other families.
    pub fn of(spec: &KernelSpec, grow: Grow, n: usize) -> Option<Self> {
        let causal = grow == Grow::Causal;
        match spec {
            KernelSpec::Tc(t) => {
                let (l, b) = if causal { (t.lambda_c, t.beta_c) } else { (t.lambda_ac, t.beta_ac) };
                Some(Self::dc(l, b, b.sqrt(), n))
            }
            KernelSpec::Dc(d) => {
                let (l, b, r) = if causal { (d.lambda_c, d.beta_c, d.rho_c) } else { (d.lambda_ac, d.beta_ac, d.rho_ac) };
                Some(Self::dc(l, b, r, n))
            }
            KernelSpec::Identity(i) => Some(Self::ridge(i.lambda, n)),
            _ => None,
        }
    }

    /// Whether a family has a closed-form precision side ([`Self::of`]).
    pub fn supports(spec: &KernelSpec) -> bool {
        matches!(spec, KernelSpec::Tc(_) | KernelSpec::Dc(_) | KernelSpec::Identity(_))
    }
}

/// The profiled log evidence of every structure on `line` at the ratio-form
/// hyperparameters of `ratio` (its kernel, `alpha` and nonlinear columns;
/// its own structure is ignored): `(order of the growing side, value)` from
/// order 0 up to `line.max`, or fewer where the prior pins the outer taps
/// (the line is flat from there). `stats` must cover the line.
pub fn screen_line(stats: &Statistics, ratio: &KilcConfig, line: ScreenLine) -> Result<Vec<(usize, f64)>> {
    let full = stats.basis.fir.ok_or_else(|| KilcError::input("n_ac", "the statistics have no FIR columns"))?;
    let top = line.layout(line.max);
    if top.n_ac > full.n_ac || top.n_c > full.n_c {
        return Err(KilcError::input(
            "n_ac",
            format!("line up to (n_ac {}, n_c {}) exceeds the statistics' (n_ac {}, n_c {})", top.n_ac, top.n_c, full.n_ac, full.n_c),
        ));
    }
    let nl: Vec<usize> = ratio
        .nonlinear
        .iter()
        .map(|c| {
            stats
                .basis
                .nonlinear
                .iter()
                .position(|x| x == c)
                .map(|i| full.n_taps() + i)
                .ok_or_else(|| KilcError::input("nonlinear", format!("'{}' is not in the statistics", c.name())))
        })
        .collect::<Result<_>>()?;
    let (held_grow, grow_taps) = match line.grow {
        Grow::Causal => (Grow::Anticausal, line.max + 1),
        Grow::Anticausal => (Grow::Causal, line.max),
    };
    let held_taps = match line.grow {
        Grow::Causal => line.held,
        Grow::Anticausal => line.held + 1,
    };
    let tap = |side: Grow, i: usize| -> i64 {
        match side {
            Grow::Causal => i as i64,
            Grow::Anticausal => -(i as i64) - 1,
        }
    };
    let held_m = SidePrecision::of(&ratio.kernel, held_grow, held_taps)
        .ok_or_else(|| KilcError::input("kernel", format!("no closed-form precision for '{}'", ratio.kernel.label())))?;
    let grow_m = SidePrecision::of(&ratio.kernel, line.grow, grow_taps)
        .ok_or_else(|| KilcError::input("kernel", format!("no closed-form precision for '{}'", ratio.kernel.label())))?;
    // The held side's pinned taps are left out of every structure; the growing side stops at its pin.
    let (held_n, grow_n) = (held_m.diag.len(), grow_m.diag.len());
    let mut cols: Vec<usize> = (0..held_n).map(|i| full.index(tap(held_grow, i))).collect();
    cols.extend(&nl);
    let f = cols.len();
    cols.extend((0..grow_n).map(|i| full.index(tap(line.grow, i))));
    let p = stats.n_theta();
    let n = cols.len() + 1;
    let a = Mat::from_fn(stats.r.nrows(), n, |i, j| if j + 1 < n { stats.r[(i, cols[j])] } else { stats.r[(i, p)] });
    let r_line = super::stats::upper_factor(&a);
    // Row-major T, columns scaled to the ratio form's units (R_Phi D; Y as it is).
    let mut t = vec![0.0; n * n];
    for i in 0..r_line.nrows().min(n) {
        for j in i..n {
            let d = if j + 1 < n { stats.col_scale[cols[j]] } else { 1.0 };
            t[i * n + j] = r_line[(i, j)] * d;
        }
    }
    let mut v = vec![0.0; n];
    let mut ln_m = 0.0;
    // The held side, then the nonlinear columns.
    for i in 0..held_n {
        v[i] = held_m.diag[i];
        if i > 0 {
            v[i - 1] = held_m.sub[i];
        }
        ln_m += held_m.diag[i].abs().ln();
        fold_row(&mut t, n, &mut v, i.saturating_sub(1));
    }
    for j in held_n..f {
        let m = 1.0 / ratio.alpha.sqrt();
        v[j] = m;
        ln_m += m.ln();
        fold_row(&mut t, n, &mut v, j);
    }
    let mut out = Vec::with_capacity(grow_n + 1);
    let samples = stats.n_samples as f64;
    let lp_at = |t: &[f64], active: usize, ln_m: f64| -> f64 {
        let ln_t: f64 = (0..active).map(|i| t[i * n + i].abs().ln()).sum();
        let q: f64 = (active..n).map(|i| t[i * n + n - 1].powi(2)).sum();
        let gamma_s = q / samples;
        let log_det = 2.0 * ln_t - 2.0 * ln_m;
        -0.5 * (samples + samples * gamma_s.ln() + log_det + samples * (2.0 * std::f64::consts::PI).ln()) - samples * stats.y_scale.ln()
    };
    if line.grow == Grow::Anticausal {
        out.push((0, lp_at(&t, f, ln_m)));
    }
    for g in 0..grow_n {
        let c = f + g;
        v[c] = grow_m.diag[g];
        if g > 0 {
            v[c - 1] = grow_m.sub[g];
        }
        ln_m += grow_m.diag[g].abs().ln();
        fold_row(&mut t, n, &mut v, if g > 0 { c - 1 } else { c });
        let order = match line.grow {
            Grow::Causal => g,
            Grow::Anticausal => g + 1,
        };
        out.push((order, lp_at(&t, c + 1, ln_m)));
    }
    if let Some(bad) = out.iter().find(|(_, lp)| !lp.is_finite()) {
        return Err(KilcError::numerical("evidence", format!("screened log evidence is not finite at order {}", bad.0)));
    }
    Ok(out)
}

/// Fold the row `v` (zero before column `c0`) into the row-major upper
/// triangular `t` (`n x n`) by Givens rotations: afterwards
/// `t^T t` has gained `v v^T` and `v` is zero.
fn fold_row(t: &mut [f64], n: usize, v: &mut [f64], c0: usize) {
    for c in c0..n {
        let b = v[c];
        if b == 0.0 {
            continue;
        }
        let a = t[c * n + c];
        let r = a.hypot(b);
        let (cs, sn) = (a / r, b / r);
        t[c * n + c] = r;
        v[c] = 0.0;
        let row = &mut t[c * n + c + 1..(c + 1) * n];
        for (x, y) in row.iter_mut().zip(v[c + 1..n].iter_mut()) {
            let (a, b) = (*x, *y);
            *x = cs * a + sn * b;
            *y = cs * b - sn * a;
        }
    }
}
