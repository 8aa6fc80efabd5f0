//! Kernel family `obf`: non-causal orthonormal basis functions
//! (Takenaka-Malmquist, with repeated poles), DESIGN.md section 2.
//!
//! Causal functions are the impulse responses (`tau >= 1`) of
//! `psi_c,k(z) = sqrt(1-|xi_k|^2)/(z - xi_k) prod_{i<k} (1 - conj(xi_i) z)/(z - xi_i)`;
//! anti-causal ones are `phi_ac,k(tau) = phi_c,k(1 - tau)` built from the
//! anti-causal pole list (`tau <= 0`). The number of functions per side cycles
//! through that side's poles.
//!
//! Ordering and weights: each side's pole list is grouped into real poles and
//! conjugate pairs (a pair is placed where its first member is listed). The
//! functions follow the groups cyclically; function `k` (counted per side from
//! 0) has weight `lambda * decay^k`, and both functions of a conjugate pair get
//! the weight of the first one. A pair contributes the projector onto the span
//! of its two complex functions, which is real: the factor uses a real
//! orthonormal basis of that span (the real and imaginary parts of the first
//! function, orthonormalised with their exact infinite-horizon Gram matrix).
//!
//! Factor columns: the causal functions first, then the anti-causal ones, each
//! scaled by `sqrt(w_k)`; `W` is `n_taps x (functions_c + functions_ac)`.
use super::{check_scale, FirKernel, FirLayout, KernelFactor};
use crate::error::{KilcError, Result};
use faer::{c64, Mat};
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Real arithmetic the function recursions are written in (f64, or dual numbers for gradients).
pub(crate) trait Scalar:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> + Neg<Output = Self>
{
    /// A constant.
    fn cst(x: f64) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
}

impl Scalar for f64 {
    fn cst(x: f64) -> Self {
        x
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// A complex number over a [`Scalar`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Cx<T> {
    /// Real part.
    pub re: T,
    /// Imaginary part.
    pub im: T,
}

impl<T: Scalar> Cx<T> {
    fn add(self, o: Self) -> Self {
        Cx { re: self.re + o.re, im: self.im + o.im }
    }
    fn mul(self, o: Self) -> Self {
        Cx { re: self.re * o.re - self.im * o.im, im: self.re * o.im + self.im * o.re }
    }
    fn norm2(self) -> T {
        self.re * self.re + self.im * self.im
    }
    fn div(self, o: Self) -> Self {
        let d = o.norm2();
        let n = self.mul(Cx { re: o.re, im: -o.im });
        Cx { re: n.re / d, im: n.im / d }
    }
}

/// One real pole or one conjugate pair of a side's pole list.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PoleGroup {
    /// The pole; for a pair the member with positive imaginary part.
    pub pole: [f64; 2],
    /// List index of `pole`.
    pub index: usize,
    /// List index of the conjugate, for a pair.
    pub conj_index: Option<usize>,
}

impl PoleGroup {
    /// Number of functions the group contributes per cycle (1 or 2).
    pub fn size(&self) -> usize {
        if self.conj_index.is_some() {
            2
        } else {
            1
        }
    }
}

/// Validate a side's pole list (field `field`, e.g. `kernel.causal_poles`) and group it.
pub(crate) fn group_poles(field: &str, poles: &[[f64; 2]]) -> Result<Vec<PoleGroup>> {
    for (i, p) in poles.iter().enumerate() {
        let at = format!("{field}[{i}]");
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(KilcError::input(at, format!("pole [{}, {}] is not finite", p[0], p[1])));
        }
        let m2 = p[0] * p[0] + p[1] * p[1];
        if m2 >= 1.0 {
            return Err(KilcError::input(
                at,
                format!("pole [{}, {}] has modulus {} but must lie strictly inside the unit disk", p[0], p[1], m2.sqrt()),
            ));
        }
    }
    let mut used = vec![false; poles.len()];
    let mut groups = Vec::new();
    for i in 0..poles.len() {
        if used[i] {
            continue;
        }
        used[i] = true;
        let p = poles[i];
        if p[1] == 0.0 {
            groups.push(PoleGroup { pole: [p[0], 0.0], index: i, conj_index: None });
            continue;
        }
        let j = (i + 1..poles.len()).find(|&j| !used[j] && poles[j][0] == p[0] && poles[j][1] == -p[1]).ok_or_else(|| {
            KilcError::input(
                format!("{field}[{i}]"),
                format!("complex pole [{}, {}] needs its conjugate [{}, {}] in the list", p[0], p[1], p[0], -p[1]),
            )
        })?;
        used[j] = true;
        let (index, conj_index) = if p[1] > 0.0 { (i, j) } else { (j, i) };
        groups.push(PoleGroup { pole: poles[index], index, conj_index: Some(conj_index) });
    }
    Ok(groups)
}

/// Most functions per side (a factor column each); far beyond any useful FIR length.
pub const MAX_FUNCTIONS: usize = 10_000;

/// Check that `count` functions cycling through `groups` do not split a conjugate pair.
pub(crate) fn check_count(field: &str, groups: &[PoleGroup], count: usize) -> Result<()> {
    if count > MAX_FUNCTIONS {
        return Err(KilcError::input(field, format!("{count} functions exceed the limit of {MAX_FUNCTIONS} per side")));
    }
    if groups.is_empty() {
        return Ok(());
    }
    let mut f = 0;
    let mut g = 0;
    while f < count {
        let grp = &groups[g % groups.len()];
        if f + grp.size() > count {
            return Err(KilcError::input(
                field,
                format!(
                    "{count} functions would end between the two functions of the conjugate pair \
                     [{}, +-{}]; both functions of a pair are needed to keep the kernel real",
                    grp.pole[0], grp.pole[1]
                ),
            ));
        }
        f += grp.size();
        g += 1;
    }
    Ok(())
}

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

/// The OBF kernel of a validated specification.
#[derive(Debug, Clone)]
pub struct ObfKernel {
    pub(crate) layout: FirLayout,
    pub(crate) groups_c: Vec<PoleGroup>,
    pub(crate) groups_ac: Vec<PoleGroup>,
    pub(crate) count_c: usize,
    pub(crate) count_ac: usize,
    pub(crate) lambda: f64,
    pub(crate) decay: f64,
}

/// Group poles as `(pole, is_pair)` in f64.
pub(crate) fn group_values(groups: &[PoleGroup]) -> Vec<(Cx<f64>, bool)> {
    groups.iter().map(|g| (Cx { re: g.pole[0], im: g.pole[1] }, g.conj_index.is_some())).collect()
}

impl ObfKernel {
    /// Validate the specification's fields (`kernel.causal_poles[i]`, `kernel.lambda`,
    /// `kernel.decay`, `kernel.functions_c`, ...) and build the kernel.
    pub fn new(
        layout: FirLayout,
        causal_poles: &[[f64; 2]],
        anticausal_poles: &[[f64; 2]],
        lambda: f64,
        functions_c: Option<usize>,
        functions_ac: Option<usize>,
        decay: Option<f64>,
    ) -> Result<Self> {
        check_scale("kernel.lambda", lambda)?;
        let decay = decay.unwrap_or(1.0);
        if !(decay > 0.0 && decay <= 1.0) {
            return Err(KilcError::input("kernel.decay", format!("must lie in (0, 1], got {decay}")));
        }
        let groups_c = group_poles("kernel.causal_poles", causal_poles)?;
        let groups_ac = group_poles("kernel.anticausal_poles", anticausal_poles)?;
        let count_c = if groups_c.is_empty() { 0 } else { functions_c.unwrap_or(causal_poles.len()) };
        let count_ac = if groups_ac.is_empty() { 0 } else { functions_ac.unwrap_or(anticausal_poles.len()) };
        check_count("kernel.functions_c", &groups_c, count_c)?;
        check_count("kernel.functions_ac", &groups_ac, count_ac)?;
        Ok(Self { layout, groups_c, groups_ac, count_c, count_ac, lambda, decay })
    }

    /// Number of factor columns (`functions_c + functions_ac`, zero for a side without poles).
    pub fn rank(&self) -> usize {
        self.count_c + self.count_ac
    }

    /// Add `sum_k w_k Re(phi_k phi_k^H)` of one side, by the complex recursion.
    fn add_side(&self, k: &mut Mat<f64>, groups: &[PoleGroup], count: usize, causal: bool) {
        let mut list = Vec::new();
        let mut second = Vec::new();
        for g in groups {
            let p = c64::new(g.pole[0], g.pole[1]);
            list.push(p);
            second.push(false);
            if g.conj_index.is_some() {
                list.push(p.conj());
                second.push(true);
            }
        }
        let n_ac = self.layout.n_ac;
        let n = if causal { self.layout.n_c } else { n_ac + 1 };
        let funcs = takenaka_malmquist(&list, count, n);
        let row = |t: usize| if causal { n_ac + 1 + t } else { n_ac - t };
        for (f, phi) in funcs.iter().enumerate() {
            let e = if second[f % list.len()] { f - 1 } else { f };
            let w = self.lambda * self.decay.powi(e as i32);
            for (t, x) in phi.iter().enumerate() {
                for (s, y) in phi.iter().enumerate() {
                    k[(row(t), row(s))] += w * (x * y.conj()).re;
                }
            }
        }
    }
}

impl FirKernel for ObfKernel {
    fn layout(&self) -> FirLayout {
        self.layout
    }
    fn matrix(&self) -> Mat<f64> {
        let n = self.layout.n_taps();
        let mut k = Mat::zeros(n, n);
        self.add_side(&mut k, &self.groups_c, self.count_c, true);
        self.add_side(&mut k, &self.groups_ac, self.count_ac, false);
        k
    }
    fn factor(&self) -> Result<KernelFactor> {
        let cols = factor_columns(
            self.layout,
            &group_values(&self.groups_c),
            self.count_c,
            &group_values(&self.groups_ac),
            self.count_ac,
            self.lambda,
            self.decay,
        );
        let w = Mat::from_fn(self.layout.n_taps(), cols.len(), |r, c| cols[c][r]);
        Ok(KernelFactor { w, upper_triangular: false })
    }
}
