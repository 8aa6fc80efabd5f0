//! The Takenaka-Malmquist recursion: the weighted real orthonormal functions
//! of each side, the factor's columns, and the complex functions themselves.
use super::complex::{Cx, Scalar};
use crate::kernel::FirLayout;
use faer::c64;

/// Weighted real orthonormal functions of one side, `t = 1..=n`.
///
/// `poles[g] = (pole, is_pair)` in group order; returns one column per function.
pub(crate) fn side_columns<T: Scalar>(poles: &[(Cx<T>, bool)], count: usize, n: usize, lambda: T, decay: T) -> Vec<Vec<T>> {
    let zero = T::cst(0.0);
    let one = T::cst(1.0);
    let mut cols = Vec::with_capacity(count);
    if poles.is_empty() {
        return cols;
    }
    // a: the all-pass product of the previous groups applied to an impulse, t = 0..n-1.
    let mut a = vec![zero; n];
    if n > 0 {
        a[0] = one;
    }
    let mut weight = lambda;
    let mut f = 0;
    let mut g = 0;
    while f < count {
        let (xi, pair) = poles[g % poles.len()];
        g += 1;
        let sw = weight.sqrt();
        if !pair {
            let x = xi.re;
            let c = (one - x * x).sqrt();
            let mut col = Vec::with_capacity(n);
            let mut y = zero;
            for t in 1..=n {
                y = x * y + c * a[t - 1];
                col.push(y * sw);
            }
            cols.push(col);
            let mut b = vec![zero; n];
            for t in 0..n {
                let prev_b = if t > 0 { b[t - 1] } else { zero };
                let prev_a = if t > 0 { a[t - 1] } else { zero };
                b[t] = x * prev_b + prev_a - x * a[t];
            }
            a = b;
            weight = weight * decay;
            f += 1;
        } else {
            let m2 = xi.norm2();
            let c = (one - m2).sqrt();
            let mut u = Vec::with_capacity(n);
            let mut v = Vec::with_capacity(n);
            let mut y = Cx { re: zero, im: zero };
            for t in 1..=n {
                y = xi.mul(y).add(Cx { re: c * a[t - 1], im: zero });
                u.push(y.re);
                v.push(y.im);
            }
            // Exact infinite-horizon Gram matrix of (u, v) = (Re phi, Im phi): with
            // g = sum phi^2 = (1 - |xi|^2)/(1 - xi^2) and h = 1 - g = 2 im (im - i re)/(1 - xi^2),
            // <u,u> = 1 - Re h/2, <u,v> = -Im h/2, <v,v> = Re h/2 and
            // det = (1 - |g|^2)/4 = im^2/|1 - xi^2|^2 (written without cancellation).
            let xi2 = xi.mul(xi);
            let d = Cx { re: one - xi2.re, im: -xi2.im };
            let two_im = xi.im * T::cst(2.0);
            let h = Cx { re: two_im * xi.im, im: -(two_im * xi.re) }.div(d);
            let half = T::cst(0.5);
            let g11 = one - h.re * half;
            let g12 = -(h.im * half);
            let l11 = g11.sqrt();
            let l21 = g12 / l11;
            let l22 = xi.im / (d.norm2().sqrt() * l11);
            let mut c1 = Vec::with_capacity(n);
            let mut c2 = Vec::with_capacity(n);
            for t in 0..n {
                let p1 = u[t] / l11;
                let p2 = (v[t] - l21 * p1) / l22;
                c1.push(p1 * sw);
                c2.push(p2 * sw);
            }
            cols.push(c1);
            cols.push(c2);
            // Second-order real all-pass (z^-2 - 2R z^-1 + M) / (1 - 2R z^-1 + M z^-2).
            let r2 = xi.re * T::cst(2.0);
            let mut b = vec![zero; n];
            for t in 0..n {
                let b1 = if t > 0 { b[t - 1] } else { zero };
                let b2 = if t > 1 { b[t - 2] } else { zero };
                let a1 = if t > 0 { a[t - 1] } else { zero };
                let a2 = if t > 1 { a[t - 2] } else { zero };
                b[t] = r2 * b1 - m2 * b2 + m2 * a[t] - r2 * a1 + a2;
            }
            a = b;
            weight = weight * decay * decay;
            f += 2;
        }
    }
    cols
}

/// The full weighted factor as columns of length `n_taps` (causal functions first).
pub(crate) fn factor_columns<T: Scalar>(
    layout: FirLayout,
    poles_c: &[(Cx<T>, bool)],
    count_c: usize,
    poles_ac: &[(Cx<T>, bool)],
    count_ac: usize,
    lambda: T,
    decay: T,
) -> Vec<Vec<T>> {
    let n_taps = layout.n_taps();
    let n_ac = layout.n_ac;
    let mut out = Vec::new();
    for col in side_columns(poles_c, count_c, layout.n_c, lambda, decay) {
        let mut full = vec![T::cst(0.0); n_taps];
        for (t, v) in col.into_iter().enumerate() {
            full[n_ac + 1 + t] = v; // tau = t + 1
        }
        out.push(full);
    }
    for col in side_columns(poles_ac, count_ac, n_ac + 1, lambda, decay) {
        let mut full = vec![T::cst(0.0); n_taps];
        for (t, v) in col.into_iter().enumerate() {
            full[n_ac - t] = v; // tau = 1 - (t + 1) = -t
        }
        out.push(full);
    }
    out
}

/// Complex Takenaka-Malmquist impulse responses `phi_k(t)`, `t = 1..=n`, of
/// `psi_k(z) = sqrt(1-|xi_k|^2)/(z - xi_k) prod_{i<k} (1 - conj(xi_i) z)/(z - xi_i)`
/// for `count` functions cycling through `poles` in the given order.
pub fn takenaka_malmquist(poles: &[c64], count: usize, n: usize) -> Vec<Vec<c64>> {
    let mut out = Vec::with_capacity(count);
    if poles.is_empty() {
        return out;
    }
    let zero = c64::new(0.0, 0.0);
    let mut a = vec![zero; n];
    if n > 0 {
        a[0] = c64::new(1.0, 0.0);
    }
    for k in 0..count {
        let xi = poles[k % poles.len()];
        let c = (1.0 - xi.norm_sqr()).sqrt();
        let mut y = zero;
        let mut phi = Vec::with_capacity(n);
        for t in 1..=n {
            y = xi * y + a[t - 1] * c;
            phi.push(y);
        }
        out.push(phi);
        let mut b = vec![zero; n];
        for t in 0..n {
            let pb = if t > 0 { b[t - 1] } else { zero };
            let pa = if t > 0 { a[t - 1] } else { zero };
            b[t] = xi * pb + pa - xi.conj() * a[t];
        }
        a = b;
    }
    out
}
