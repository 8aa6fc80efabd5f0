//! Derivatives of the kernel factor `W` (exactly the one [`super::FirKernel::factor`]
//! returns) with respect to the continuous hyperparameters in unconstrained
//! coordinates, for gradient-based refinement of the evidence.
//!
//! Coordinates, in this order:
//! * `tc`, `ss`: `log_lambda_c`, `logit_beta_c`, `log_lambda_ac`, `logit_beta_ac`;
//! * `dc`: `log_lambda_c`, `logit_beta_c`, `atanh_rho_c`, `log_lambda_ac`,
//!   `logit_beta_ac`, `atanh_rho_ac`;
//! * `identity`: `log_lambda`;
//! * `obf`: `log_lambda`, then `logit_decay` only when the template sets
//!   `decay < 1` (the default `decay = 1` is held fixed: its logit is
//!   infinite), then per side (causal `c`, anti-causal `ac`) and per listed
//!   pole group `j` (a real pole, or a conjugate pair counted once, in order of
//!   first appearance): `obf_c{j}_atanh` for a real pole, or
//!   `obf_c{j}_logit_mod` (logit of the modulus) and `obf_c{j}_logit_angle`
//!   (logit of `angle/pi`, angle of the member with positive imaginary part)
//!   for a pair.
//!
//! Derivatives: closed form for `tc`, `dc` and `identity`; forward-mode dual
//! numbers through the function recursion for `obf`; for `ss` the derivative of
//! the reverse-order Cholesky factor, `dU = U Phi(U^-1 dK U^-T)` with `Phi`
//! taking the upper triangle and half the diagonal (exact, but as ill-conditioned
//! as the SS matrix itself on long windows).
use super::dc::{for_each_side_entry, ipow};
use super::obf::{factor_columns, group_poles, Cx, ObfKernel, PoleGroup, Scalar};
use super::ss::SsKernel;
use super::{build, FirLayout, KernelFactor, KernelSpec};
use crate::error::{KilcError, Result};
use faer::Mat;
use std::f64::consts::PI;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// The derivative of the factor `W` with respect to one unconstrained coordinate.
#[derive(Debug, Clone)]
pub struct FactorDerivative {
    /// The coordinate's name, e.g. `logit_beta_c` or `obf_c0_logit_mod`.
    pub name: String,
    /// `dW / d(coordinate)`, the same shape as `W`.
    pub dw: Mat<f64>,
}

/// A dual number `v + d eps` for forward-mode differentiation.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dual {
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

fn logit(p: f64) -> f64 {
    (p / (1.0 - p)).ln()
}

fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// Pole groups of a side, or none when the list is invalid (reported by `build`).
fn groups_or_empty(field: &str, poles: &[[f64; 2]]) -> Vec<PoleGroup> {
    group_poles(field, poles).unwrap_or_default()
}

/// Whether an OBF template tunes its decay (`decay < 1`).
fn tunes_decay(decay: Option<f64>) -> bool {
    matches!(decay, Some(d) if d < 1.0)
}

fn pole_coordinates(side: &str, groups: &[PoleGroup], out: &mut Vec<(String, f64)>) {
    for (j, g) in groups.iter().enumerate() {
        let [re, im] = g.pole;
        if g.conj_index.is_some() {
            let r = re.hypot(im);
            let angle = im.atan2(re);
            out.push((format!("obf_{side}{j}_logit_mod"), logit(r)));
            out.push((format!("obf_{side}{j}_logit_angle"), logit(angle / PI)));
        } else {
            out.push((format!("obf_{side}{j}_atanh"), re.atanh()));
        }
    }
}

/// The unconstrained coordinates of a specification, by name (see the module docs).
///
/// An invalid OBF pole list contributes no pole coordinates; [`from_unconstrained`]
/// and [`factor_derivatives`] report such lists as errors.
pub fn to_unconstrained(spec: &KernelSpec) -> Vec<(String, f64)> {
    let s = |n: &str, v: f64| (n.to_string(), v);
    match *spec {
        KernelSpec::Tc { lambda_c, beta_c, lambda_ac, beta_ac } | KernelSpec::Ss { lambda_c, beta_c, lambda_ac, beta_ac } => vec![
            s("log_lambda_c", lambda_c.ln()),
            s("logit_beta_c", logit(beta_c)),
            s("log_lambda_ac", lambda_ac.ln()),
            s("logit_beta_ac", logit(beta_ac)),
        ],
        KernelSpec::Dc { lambda_c, beta_c, rho_c, lambda_ac, beta_ac, rho_ac } => vec![
            s("log_lambda_c", lambda_c.ln()),
            s("logit_beta_c", logit(beta_c)),
            s("atanh_rho_c", rho_c.atanh()),
            s("log_lambda_ac", lambda_ac.ln()),
            s("logit_beta_ac", logit(beta_ac)),
            s("atanh_rho_ac", rho_ac.atanh()),
        ],
        KernelSpec::Identity { lambda } => vec![s("log_lambda", lambda.ln())],
        KernelSpec::Obf { ref causal_poles, ref anticausal_poles, lambda, decay, .. } => {
            let mut out = vec![s("log_lambda", lambda.ln())];
            if let Some(d) = decay.filter(|_| tunes_decay(decay)) {
                out.push(s("logit_decay", logit(d)));
            }
            pole_coordinates("c", &groups_or_empty("kernel.causal_poles", causal_poles), &mut out);
            pole_coordinates("ac", &groups_or_empty("kernel.anticausal_poles", anticausal_poles), &mut out);
            out
        }
    }
}

/// Write a side's poles back from its coordinates, advancing `values`.
fn poles_from(template: &[[f64; 2]], groups: &[PoleGroup], values: &mut impl Iterator<Item = f64>) -> Vec<[f64; 2]> {
    let mut poles = template.to_vec();
    for g in groups {
        if let Some(ci) = g.conj_index {
            let r = sigmoid(values.next().unwrap_or(f64::NAN));
            let angle = PI * sigmoid(values.next().unwrap_or(f64::NAN));
            let (re, im) = (r * angle.cos(), r * angle.sin());
            poles[g.index] = [re, im];
            poles[ci] = [re, -im];
        } else {
            poles[g.index] = [values.next().unwrap_or(f64::NAN).tanh(), 0.0];
        }
    }
    poles
}

/// Map unconstrained coordinates (in the order of [`to_unconstrained`] of the
/// template) back to a specification with the template's structure.
///
/// Errors when the count does not match, a value is not finite, or the result
/// is not a valid kernel (e.g. a decay rate rounding to 1).
pub fn from_unconstrained(spec_template: &KernelSpec, values: &[f64]) -> Result<KernelSpec> {
    let names = to_unconstrained(spec_template);
    if let KernelSpec::Obf { causal_poles, anticausal_poles, .. } = spec_template {
        group_poles("kernel.causal_poles", causal_poles)?;
        group_poles("kernel.anticausal_poles", anticausal_poles)?;
    }
    if names.len() != values.len() {
        return Err(KilcError::input(
            "kernel",
            format!("{} kernel has {} unconstrained coordinates, got {} values", spec_template.family(), names.len(), values.len()),
        ));
    }
    for ((name, _), v) in names.iter().zip(values) {
        if !v.is_finite() {
            return Err(KilcError::input(format!("kernel.{name}"), format!("is not finite ({v})")));
        }
    }
    let v = values;
    let spec = match spec_template {
        KernelSpec::Tc { .. } => {
            KernelSpec::Tc { lambda_c: v[0].exp(), beta_c: sigmoid(v[1]), lambda_ac: v[2].exp(), beta_ac: sigmoid(v[3]) }
        }
        KernelSpec::Ss { .. } => {
            KernelSpec::Ss { lambda_c: v[0].exp(), beta_c: sigmoid(v[1]), lambda_ac: v[2].exp(), beta_ac: sigmoid(v[3]) }
        }
        KernelSpec::Dc { .. } => KernelSpec::Dc {
            lambda_c: v[0].exp(),
            beta_c: sigmoid(v[1]),
            rho_c: v[2].tanh(),
            lambda_ac: v[3].exp(),
            beta_ac: sigmoid(v[4]),
            rho_ac: v[5].tanh(),
        },
        KernelSpec::Identity { .. } => KernelSpec::Identity { lambda: v[0].exp() },
        KernelSpec::Obf { causal_poles, anticausal_poles, functions_c, functions_ac, decay, .. } => {
            let mut it = v.iter().copied();
            let lambda = it.next().unwrap_or(f64::NAN).exp();
            let decay = if tunes_decay(*decay) { Some(sigmoid(it.next().unwrap_or(f64::NAN))) } else { *decay };
            let gc = groups_or_empty("kernel.causal_poles", causal_poles);
            let ga = groups_or_empty("kernel.anticausal_poles", anticausal_poles);
            let causal_poles = poles_from(causal_poles, &gc, &mut it);
            let anticausal_poles = poles_from(anticausal_poles, &ga, &mut it);
            KernelSpec::Obf { causal_poles, anticausal_poles, lambda, functions_c: *functions_c, functions_ac: *functions_ac, decay }
        }
    };
    build(&spec, FirLayout { n_ac: 0, n_c: 0 })?;
    Ok(spec)
}

/// `W` and its derivatives with respect to every unconstrained coordinate
/// (names and order of [`to_unconstrained`]).
pub fn factor_derivatives(spec: &KernelSpec, layout: FirLayout) -> Result<(KernelFactor, Vec<FactorDerivative>)> {
    let kernel = build(spec, layout)?;
    let factor = kernel.factor()?;
    let names: Vec<String> = to_unconstrained(spec).into_iter().map(|(n, _)| n).collect();
    let n = layout.n_taps();
    let dws: Vec<Mat<f64>> = match *spec {
        KernelSpec::Tc { lambda_c, beta_c, lambda_ac, beta_ac } => {
            let mut out = Vec::new();
            for (causal, lambda, beta) in [(true, lambda_c, beta_c), (false, lambda_ac, beta_ac)] {
                let (dl, db) = tc_side_derivatives(layout, causal, lambda, beta);
                out.push(dl);
                out.push(db);
            }
            out
        }
        KernelSpec::Dc { lambda_c, beta_c, rho_c, lambda_ac, beta_ac, rho_ac } => {
            let mut out = Vec::new();
            for (causal, l, b, r) in [(true, lambda_c, beta_c, rho_c), (false, lambda_ac, beta_ac, rho_ac)] {
                out.extend(dc_side_derivatives(layout, causal, l, b, r));
            }
            out
        }
        KernelSpec::Identity { .. } => vec![Mat::from_fn(n, n, |r, c| factor.w[(r, c)] / 2.0)],
        KernelSpec::Ss { lambda_c, beta_c, lambda_ac, beta_ac } => {
            let ss = SsKernel::new(layout, lambda_c, beta_c, lambda_ac, beta_ac)?;
            let mut out = Vec::new();
            for causal in [true, false] {
                let (dl, db) = ss.matrix_derivatives(causal);
                out.push(cholesky_derivative(&factor.w, &dl));
                out.push(cholesky_derivative(&factor.w, &db));
            }
            out
        }
        KernelSpec::Obf { ref causal_poles, ref anticausal_poles, lambda, functions_c, functions_ac, decay } => {
            let obf = ObfKernel::new(layout, causal_poles, anticausal_poles, lambda, functions_c, functions_ac, decay)?;
            obf_derivatives(&obf, tunes_decay(decay))
        }
    };
    debug_assert_eq!(dws.len(), names.len());
    let derivs = names.into_iter().zip(dws).map(|(name, dw)| FactorDerivative { name, dw }).collect();
    Ok((factor, derivs))
}

/// TC: `W = sqrt(lambda) beta^(e/2) s`, `e = i + d`, `s = sqrt(1 - beta)` (1 at the end).
fn tc_side_derivatives(layout: FirLayout, causal: bool, lambda: f64, beta: f64) -> (Mat<f64>, Mat<f64>) {
    let n = layout.n_taps();
    let (mut dl, mut db) = (Mat::zeros(n, n), Mat::zeros(n, n));
    let sl = lambda.sqrt();
    let s = (1.0 - beta).sqrt();
    for_each_side_entry(layout, causal, |r, c, i, d, end| {
        let e = (i + d) as f64;
        let p = sl * beta.powf(e / 2.0);
        let sj = if end { 1.0 } else { s };
        dl[(r, c)] = p * sj / 2.0;
        // d/dlogit beta: beta' = beta (1 - beta); d s / dlogit beta = -beta s / 2.
        db[(r, c)] = p * (e / 2.0 * (1.0 - beta) * sj - if end { 0.0 } else { beta * s / 2.0 });
    });
    (dl, db)
}

/// DC: `W = sqrt(lambda) beta^(i/2) rho^d s`, `s = sqrt(1 - rho^2)` (1 at the end).
fn dc_side_derivatives(layout: FirLayout, causal: bool, lambda: f64, beta: f64, rho: f64) -> [Mat<f64>; 3] {
    let n = layout.n_taps();
    let (mut dl, mut db, mut dr) = (Mat::zeros(n, n), Mat::zeros(n, n), Mat::zeros(n, n));
    let sl = lambda.sqrt();
    let s = (1.0 - rho * rho).sqrt();
    for_each_side_entry(layout, causal, |r, c, i, d, end| {
        let p = sl * beta.powf(i as f64 / 2.0);
        let sj = if end { 1.0 } else { s };
        let w = p * ipow(rho, d) * sj;
        dl[(r, c)] = w / 2.0;
        db[(r, c)] = w * (i as f64 / 2.0) * (1.0 - beta);
        // rho' = 1 - rho^2 in atanh coordinates; d s / datanh rho = -rho s.
        let from_power = if d > 0 { d as f64 * ipow(rho, d - 1) * (1.0 - rho * rho) * sj } else { 0.0 };
        let from_s = if end { 0.0 } else { ipow(rho, d + 1) * s };
        dr[(r, c)] = p * (from_power - from_s);
    });
    [dl, db, dr]
}

/// Solve `U X = B` for upper-triangular `U`.
fn solve_upper(u: &Mat<f64>, b: &Mat<f64>) -> Mat<f64> {
    let n = u.nrows();
    let mut x = b.clone();
    for col in 0..b.ncols() {
        for r in (0..n).rev() {
            let mut v = x[(r, col)];
            for k in r + 1..n {
                v -= u[(r, k)] * x[(k, col)];
            }
            x[(r, col)] = v / u[(r, r)];
        }
    }
    x
}

/// Derivative of the upper factor `U` (`U U^T = K`) along `dK`.
fn cholesky_derivative(u: &Mat<f64>, dk: &Mat<f64>) -> Mat<f64> {
    let n = u.nrows();
    let y = solve_upper(u, dk); // U^-1 dK
    let z = solve_upper(u, &y.transpose().to_owned()); // U^-1 dK U^-T
    let phi = Mat::from_fn(n, n, |r, c| {
        let m = (z[(r, c)] + z[(c, r)]) / 2.0;
        match r.cmp(&c) {
            std::cmp::Ordering::Less => m,
            std::cmp::Ordering::Equal => m / 2.0,
            std::cmp::Ordering::Greater => 0.0,
        }
    });
    u * phi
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
