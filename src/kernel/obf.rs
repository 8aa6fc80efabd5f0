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
//!
//! Coordinates: `log_lambda`, then `logit_decay` only when the specification
//! sets `decay < 1` (the default `decay = 1` is held fixed: its logit is
//! infinite), then per side (causal `c`, anti-causal `ac`) and per pole group
//! `j` (a real pole, or a conjugate pair counted once, in order of first
//! appearance): `obf_c{j}_atanh` for a real pole, or `obf_c{j}_logit_mod`
//! (logit of the modulus) and `obf_c{j}_logit_angle` (logit of `angle/pi`,
//! angle of the member with positive imaginary part) for a pair. Their
//! natural names are `pole_c{j}`, `pole_c{j}_mod` and `pole_c{j}_angle`.
//! Factor derivatives: forward-mode dual numbers through the function recursion.
use super::coords::{Hyper, Transform};
use super::family::{coord_box, wrong_family, KernelFamily, RangeKind, SearchContext, SearchTemplate};
use super::{check_scale, FirKernel, FirLayout, KernelFactor, KernelSpec};
use crate::error::{KilcError, Result};
use faer::{c64, Mat};
use serde::Deserialize;
use std::f64::consts::PI;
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

// ---------- dual numbers for the factor derivatives ----------

/// A dual number `v + d eps` for forward-mode differentiation.
#[derive(Debug, Clone, Copy)]
struct Dual {
    v: f64,
    d: f64,
}

impl Add for Dual {
    type Output = Dual;
    fn add(self, o: Dual) -> Dual {
        Dual { v: self.v + o.v, d: self.d + o.d }
    }
}
impl Sub for Dual {
    type Output = Dual;
    fn sub(self, o: Dual) -> Dual {
        Dual { v: self.v - o.v, d: self.d - o.d }
    }
}
impl Mul for Dual {
    type Output = Dual;
    fn mul(self, o: Dual) -> Dual {
        Dual { v: self.v * o.v, d: self.d * o.v + self.v * o.d }
    }
}
impl Div for Dual {
    type Output = Dual;
    fn div(self, o: Dual) -> Dual {
        let v = self.v / o.v;
        Dual { v, d: (self.d - v * o.d) / o.v }
    }
}
impl Neg for Dual {
    type Output = Dual;
    fn neg(self) -> Dual {
        Dual { v: -self.v, d: -self.d }
    }
}
impl Scalar for Dual {
    fn cst(x: f64) -> Self {
        Dual { v: x, d: 0.0 }
    }
    fn sqrt(self) -> Self {
        let v = self.v.sqrt();
        Dual { v, d: self.d / (2.0 * v) }
    }
}

/// Which quantity a dual-number pass seeds.
#[derive(Clone, Copy, PartialEq)]
enum Seed {
    Lambda,
    Decay,
    Real { causal: bool, group: usize },
    Modulus { causal: bool, group: usize },
    Angle { causal: bool, group: usize },
}

fn dual_poles(groups: &[PoleGroup], causal: bool, seed: Seed) -> Vec<(Cx<Dual>, bool)> {
    groups
        .iter()
        .enumerate()
        .map(|(j, g)| {
            let [re, im] = g.pole;
            let (mut dre, mut dim) = (0.0, 0.0);
            if seed == (Seed::Real { causal, group: j }) {
                dre = 1.0 - re * re;
            }
            let r = re.hypot(im);
            let angle = im.atan2(re);
            if seed == (Seed::Modulus { causal, group: j }) {
                let dr = r * (1.0 - r);
                dre = dr * angle.cos();
                dim = dr * angle.sin();
            }
            if seed == (Seed::Angle { causal, group: j }) {
                let da = angle * (1.0 - angle / PI);
                dre = -r * angle.sin() * da;
                dim = r * angle.cos() * da;
            }
            (Cx { re: Dual { v: re, d: dre }, im: Dual { v: im, d: dim } }, g.conj_index.is_some())
        })
        .collect()
}

/// `dW` along every coordinate, by one dual-number pass per coordinate.
fn obf_derivatives(k: &ObfKernel, with_decay: bool) -> Vec<Mat<f64>> {
    let mut seeds = vec![Seed::Lambda];
    if with_decay {
        seeds.push(Seed::Decay);
    }
    for (causal, groups) in [(true, &k.groups_c), (false, &k.groups_ac)] {
        for (group, g) in groups.iter().enumerate() {
            if g.conj_index.is_some() {
                seeds.push(Seed::Modulus { causal, group });
                seeds.push(Seed::Angle { causal, group });
            } else {
                seeds.push(Seed::Real { causal, group });
            }
        }
    }
    seeds
        .into_iter()
        .map(|seed| {
            let lambda = Dual { v: k.lambda, d: if seed == Seed::Lambda { k.lambda } else { 0.0 } };
            let dd = if seed == Seed::Decay { k.decay * (1.0 - k.decay) } else { 0.0 };
            let decay = Dual { v: k.decay, d: dd };
            let cols = factor_columns(
                k.layout,
                &dual_poles(&k.groups_c, true, seed),
                k.count_c,
                &dual_poles(&k.groups_ac, false, seed),
                k.count_ac,
                lambda,
                decay,
            );
            Mat::from_fn(k.layout.n_taps(), cols.len(), |r, c| cols[c][r].d)
        })
        .collect()
}

// ---------- the family ----------

/// Whether a specification tunes its decay (`decay < 1`).
fn tunes_decay(decay: Option<f64>) -> bool {
    matches!(decay, Some(d) if d < 1.0)
}

fn pole_hypers(side: &str, groups: &[PoleGroup], out: &mut Vec<Hyper>) {
    for (j, g) in groups.iter().enumerate() {
        let [re, im] = g.pole;
        if g.conj_index.is_some() {
            let h = |what: &str, suffix: &str, t: Transform, v: f64| Hyper {
                name: format!("pole_{side}{j}_{what}"),
                coordinate: format!("obf_{side}{j}_{suffix}"),
                transform: t,
                value: v,
            };
            out.push(h("mod", "logit_mod", Transform::Logit, re.hypot(im)));
            out.push(h("angle", "logit_angle", Transform::LogitAngle, im.atan2(re)));
        } else {
            out.push(Hyper {
                name: format!("pole_{side}{j}"),
                coordinate: format!("obf_{side}{j}_atanh"),
                transform: Transform::Atanh,
                value: re,
            });
        }
    }
}

/// Write a side's poles back from natural values, advancing `values`.
fn poles_from(template: &[[f64; 2]], groups: &[PoleGroup], values: &mut impl Iterator<Item = f64>) -> Vec<[f64; 2]> {
    let mut poles = template.to_vec();
    for g in groups {
        if let Some(ci) = g.conj_index {
            let r = values.next().unwrap_or(f64::NAN);
            let angle = values.next().unwrap_or(f64::NAN);
            let [re0, im0] = g.pole;
            if r == re0.hypot(im0) && angle == im0.atan2(re0) {
                continue; // unchanged: keep the pole's bits (no polar round trip)
            }
            let (re, im) = (r * angle.cos(), r * angle.sin());
            poles[g.index] = [re, im];
            poles[ci] = [re, -im];
        } else {
            poles[g.index] = [values.next().unwrap_or(f64::NAN), 0.0];
        }
    }
    poles
}

/// Poles seeded from the plant's zeros: stable zeros causal, unstable ones
/// anti-causal as `1/z` (zeros on the unit circle are skipped).
pub fn poles_from_zeros(zeros: &[c64]) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let (mut causal, mut anti) = (Vec::new(), Vec::new());
    for z in zeros {
        let r = z.norm();
        if r < 1.0 - 1e-9 && r > 1e-12 {
            causal.push([z.re, z.im]);
        } else if r > 1.0 + 1e-9 {
            let inv = c64::new(1.0, 0.0) / z;
            anti.push([inv.re, if inv.im.abs() < 1e-14 { 0.0 } else { inv.im }]);
        }
    }
    (causal, anti)
}

/// OBF pole choices of a search space (the `[obf]` table of the space file).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObfSearch {
    /// Seed the poles from the model's zeros (stable causal, unstable anti-causal as 1/z).
    #[serde(default = "yes")]
    pub model_zeros: bool,
    /// Extra pole sets drawn at random (real poles, each side `random_poles` of them).
    #[serde(default = "default_random_sets")]
    pub random_sets: usize,
    /// Poles per side in a random set.
    #[serde(default = "default_random_poles")]
    pub random_poles: usize,
    /// Explicit causal poles `[re, im]` (both conjugates for complex ones).
    #[serde(default)]
    pub causal_poles: Vec<[f64; 2]>,
    /// Explicit anti-causal poles.
    #[serde(default)]
    pub anticausal_poles: Vec<[f64; 2]>,
    /// Functions per side to try (cycling through the poles).
    #[serde(default = "default_functions")]
    pub functions: Vec<usize>,
    /// Weight decay range `[min, max]`.
    #[serde(default = "default_decay")]
    pub decay: DecayRange,
}

/// The decay range of [`ObfSearch`]: exactly two numbers `[min, max]` or `{ min, max }`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecayRange {
    /// Lower end, > 0.
    pub min: f64,
    /// Upper end, <= 1.
    pub max: f64,
}

impl<'de> Deserialize<'de> for DecayRange {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let r = crate::tune::space::Range::deserialize(d)?;
        Ok(DecayRange { min: r.min, max: r.max })
    }
}

fn yes() -> bool {
    true
}
fn default_random_sets() -> usize {
    2
}
fn default_random_poles() -> usize {
    2
}
fn default_functions() -> Vec<usize> {
    vec![2, 4, 8]
}
fn default_decay() -> DecayRange {
    DecayRange { min: 0.3, max: 1.0 }
}

impl Default for ObfSearch {
    fn default() -> Self {
        ObfSearch {
            model_zeros: true,
            random_sets: default_random_sets(),
            random_poles: default_random_poles(),
            causal_poles: vec![],
            anticausal_poles: vec![],
            functions: default_functions(),
            decay: default_decay(),
        }
    }
}

/// The smallest count `>= functions` whose cut does not split a conjugate pair
/// when cycling through `poles` (pairs listed as two adjacent entries, positive imaginary part first).
fn whole_pairs(poles: &[[f64; 2]], functions: usize) -> usize {
    if poles.is_empty() {
        return 0;
    }
    let mut f = functions;
    while poles[(f - 1) % poles.len()][1] > 0.0 {
        f += 1;
    }
    f
}

/// A side's seed poles in canonical order, with the seeds clamped inside the
/// search boxes, and their stage-1 coordinates.
/// Seeded poles: the poles, their stage-1 coordinates, and each coordinate's box and transform.
type SeedPoles = (Vec<[f64; 2]>, Vec<f64>, Vec<(f64, f64, Transform)>);
/// A pole set of a search: origin, causal poles, anti-causal poles.
type PoleSet = (String, Vec<[f64; 2]>, Vec<[f64; 2]>);

fn seed_poles(poles: &[[f64; 2]]) -> SeedPoles {
    let (mut out, mut coords, mut boxes) = (Vec::new(), Vec::new(), Vec::new());
    let mut i = 0;
    while i < poles.len() {
        let p = poles[i];
        if p[1].abs() < 1e-12 {
            let re = Transform::Atanh.value(Transform::Atanh.coord(p[0].clamp(-0.98, 0.98)));
            coords.push(Transform::Atanh.coord(p[0].clamp(-0.98, 0.98)));
            boxes.push((-0.99, 0.99, Transform::Atanh));
            out.push([re, 0.0]);
            i += 1;
        } else {
            let r = p[0].hypot(p[1]).clamp(0.01, 0.98);
            let a = p[1].abs().atan2(p[0]).clamp(0.01, PI - 0.01);
            let (cr, ca) = (Transform::Logit.coord(r), Transform::LogitAngle.coord(a));
            coords.push(cr);
            coords.push(ca);
            boxes.push((0.01, 0.99, Transform::Logit));
            boxes.push((0.005, PI - 0.005, Transform::LogitAngle));
            let (r, a) = (Transform::Logit.value(cr), Transform::LogitAngle.value(ca));
            out.push([r * a.cos(), r * a.sin()]);
            out.push([r * a.cos(), -r * a.sin()]);
            // Skip the conjugate (listed next to it).
            i += if i + 1 < poles.len() && (poles[i + 1][1] + p[1]).abs() < 1e-9 { 2 } else { 1 };
        }
    }
    (out, coords, boxes)
}

/// The family `obf`.
#[derive(Debug, Clone, Copy)]
pub struct Obf;

impl Obf {
    fn build(spec: &KernelSpec, layout: FirLayout) -> Result<ObfKernel> {
        let KernelSpec::Obf { causal_poles, anticausal_poles, lambda, functions_c, functions_ac, decay } = spec else {
            return Err(wrong_family("obf", spec));
        };
        ObfKernel::new(layout, causal_poles, anticausal_poles, *lambda, *functions_c, *functions_ac, *decay)
    }

    /// The pole sets a search tries: (origin, causal, anti-causal).
    fn pole_sets(ctx: &SearchContext) -> Vec<PoleSet> {
        let o = ctx.obf;
        let mut sets = Vec::new();
        if o.model_zeros {
            let (c, a) = poles_from_zeros(ctx.zeros);
            if !c.is_empty() || !a.is_empty() {
                sets.push(("model zeros".into(), c, a));
            }
        }
        if !o.causal_poles.is_empty() || !o.anticausal_poles.is_empty() {
            sets.push(("space poles".into(), o.causal_poles.clone(), o.anticausal_poles.clone()));
        }
        let mut rng = crate::rng::Rng::new(ctx.seed ^ 0x0bf);
        for s in 0..o.random_sets {
            let mut draw = || (0..o.random_poles).map(|_| [rng.uniform() * 1.8 - 0.9, 0.0]).collect::<Vec<_>>();
            let c = draw();
            let a = draw();
            sets.push((format!("random poles {}", s + 1), c, a));
        }
        sets
    }
}

impl KernelFamily for Obf {
    fn name(&self) -> &'static str {
        "obf"
    }
    fn kernel(&self, spec: &KernelSpec, layout: FirLayout) -> Result<Box<dyn FirKernel>> {
        Ok(Box::new(Self::build(spec, layout)?))
    }
    fn hyperparameters(&self, spec: &KernelSpec) -> Vec<Hyper> {
        let KernelSpec::Obf { causal_poles, anticausal_poles, lambda, decay, .. } = spec else { return vec![] };
        let mut out = vec![Hyper::standard("lambda", Transform::Log, *lambda)];
        if let Some(d) = decay.filter(|_| tunes_decay(*decay)) {
            out.push(Hyper::standard("decay", Transform::Logit, d));
        }
        pole_hypers("c", &group_poles("kernel.causal_poles", causal_poles).unwrap_or_default(), &mut out);
        pole_hypers("ac", &group_poles("kernel.anticausal_poles", anticausal_poles).unwrap_or_default(), &mut out);
        out
    }
    fn with_values(&self, template: &KernelSpec, v: &[f64]) -> KernelSpec {
        let KernelSpec::Obf { causal_poles, anticausal_poles, functions_c, functions_ac, decay, .. } = template else {
            return template.clone();
        };
        let mut it = v.iter().copied();
        let lambda = it.next().unwrap_or(f64::NAN);
        let decay = if tunes_decay(*decay) { Some(it.next().unwrap_or(f64::NAN)) } else { *decay };
        let gc = group_poles("kernel.causal_poles", causal_poles).unwrap_or_default();
        let ga = group_poles("kernel.anticausal_poles", anticausal_poles).unwrap_or_default();
        let causal_poles = poles_from(causal_poles, &gc, &mut it);
        let anticausal_poles = poles_from(anticausal_poles, &ga, &mut it);
        KernelSpec::Obf { causal_poles, anticausal_poles, lambda, functions_c: *functions_c, functions_ac: *functions_ac, decay }
    }
    fn factor_derivatives(&self, spec: &KernelSpec, layout: FirLayout) -> Result<(KernelFactor, Vec<Mat<f64>>)> {
        let k = Self::build(spec, layout)?;
        let factor = k.factor()?;
        let with_decay = matches!(spec, KernelSpec::Obf { decay, .. } if tunes_decay(*decay));
        Ok((factor, obf_derivatives(&k, with_decay)))
    }
    fn columns(&self) -> &'static [&'static str] {
        &["lambda", "decay", "functions", "causal_poles", "anticausal_poles"]
    }
    fn cells(&self, spec: &KernelSpec) -> Vec<(String, String)> {
        let KernelSpec::Obf { causal_poles, anticausal_poles, lambda, functions_c, decay, .. } = spec else { return vec![] };
        let poles = |p: &[[f64; 2]]| {
            p.iter()
                .map(|z| if z[1] == 0.0 { crate::data::fmt(z[0]) } else { format!("{}{:+e}j", crate::data::fmt(z[0]), z[1]) })
                .collect::<Vec<_>>()
                .join(" ")
        };
        vec![
            ("lambda".into(), crate::data::fmt(*lambda)),
            ("decay".into(), decay.map(crate::data::fmt).unwrap_or_default()),
            ("functions".into(), functions_c.map(|f| f.to_string()).unwrap_or_default()),
            ("causal_poles".into(), poles(causal_poles)),
            ("anticausal_poles".into(), poles(anticausal_poles)),
        ]
    }
    fn landscape_axes(&self, _spec: &KernelSpec) -> (String, String) {
        ("lambda".into(), "decay".into())
    }
    fn reference_point(&self, x: &str, y: &str) -> Option<(f64, f64, &'static str)> {
        (x == "lambda" && y == "decay").then_some((1.0, 0.999, "paper (lambda 1, decay 1)"))
    }
    fn check_space(&self, ctx: &SearchContext) -> Result<()> {
        let o = ctx.obf;
        let d = o.decay;
        if !(d.min.is_finite() && d.max.is_finite()) || d.min > d.max {
            return Err(KilcError::input("obf.decay", format!("empty or invalid range [{}, {}]", d.min, d.max)));
        }
        if d.min <= 0.0 || d.max > 1.0 {
            return Err(KilcError::input("obf.decay", format!("range [{}, {}] must lie in (0, 1]", d.min, d.max)));
        }
        if o.functions.contains(&0) || o.functions.is_empty() {
            return Err(KilcError::input("obf.functions", "give at least one number of functions, each >= 1"));
        }
        for (name, poles) in [("obf.causal_poles", &o.causal_poles), ("obf.anticausal_poles", &o.anticausal_poles)] {
            // Inside the unit disk, complex poles with their conjugates, as in a configuration.
            group_poles(name, poles)?;
        }
        let no_poles = o.causal_poles.is_empty() && o.anticausal_poles.is_empty();
        if ctx.searches(self.name()) && !o.model_zeros && no_poles && o.random_sets == 0 {
            return Err(KilcError::input(
                "obf",
                "family 'obf' has no pole set to try (model_zeros = false, no poles given, random_sets = 0)",
            ));
        }
        if o.random_sets > 0 && o.random_poles == 0 {
            return Err(KilcError::input("obf.random_poles", "must be at least 1 when random_sets > 0"));
        }
        Ok(())
    }
    fn search_templates(&self, ctx: &SearchContext) -> Vec<SearchTemplate> {
        if !ctx.searches(self.name()) {
            return vec![];
        }
        let mut out = Vec::new();
        let (dlo, dhi) = (ctx.obf.decay.min.max(1e-3), ctx.obf.decay.max.min(0.999));
        for (origin, c, a) in Self::pole_sets(ctx) {
            let (pc, xc, bc) = seed_poles(&c);
            let (pa, xa, ba) = seed_poles(&a);
            for &functions in &ctx.obf.functions {
                let kernel = KernelSpec::Obf {
                    functions_c: Some(whole_pairs(&pc, functions)),
                    functions_ac: Some(whole_pairs(&pa, functions)),
                    causal_poles: pc.clone(),
                    anticausal_poles: pa.clone(),
                    lambda: 1.0,
                    decay: Some(0.5),
                };
                let lam = Hyper::standard("lambda", Transform::Log, 1.0);
                let dec = Hyper::standard("decay", Transform::Logit, 0.5);
                let mut bounds = vec![coord_box(&lam, ctx.scale.0, ctx.scale.1), coord_box(&dec, dlo, dhi)];
                for &(lo, hi, t) in bc.iter().chain(&ba) {
                    bounds.push((t.coord(lo), t.coord(hi)));
                }
                let mut fixed = vec![None, None];
                fixed.extend(xc.iter().chain(&xa).map(|&x| Some(x)));
                let mut kinds = vec![RangeKind::Scale, RangeKind::Own];
                kinds.resize(bounds.len(), RangeKind::Own);
                let exploratory = origin.starts_with("random");
                out.push(SearchTemplate {
                    kernel,
                    bounds,
                    fixed,
                    kinds,
                    origin: format!("{origin}, {functions} functions per side"),
                    exploratory,
                });
            }
        }
        out
    }
}
