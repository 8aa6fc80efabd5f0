//! Candidates of the search: a template (family, structure, discrete choices)
//! and a point in its unconstrained coordinates.
//!
//! Scales are searched as ratios to the noise variance (`lambda / gamma`,
//! `alpha / gamma`): the overall scale is profiled out analytically
//! (`gamma* = Y^T Sigma_1^-1 Y / N`), which removes one dimension.
use crate::basis::Nonlinear;
use crate::config::KilcConfig;
use crate::kernel::{FirLayout, KernelSpec};

/// How an unconstrained coordinate maps to its natural value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transform {
    /// `value = 10^x` (scales).
    Log10,
    /// `value = 1 / (1 + e^-x)` (decay rates in (0, 1), pole moduli).
    Logit,
    /// `value = tanh(x)` (correlations and real poles in (-1, 1)).
    Atanh,
    /// `value = pi / (1 + e^-x)` (pole angles in (0, pi)).
    LogitAngle,
}

impl Transform {
    /// Natural value of coordinate `x`.
    pub fn value(&self, x: f64) -> f64 {
        match self {
            Transform::Log10 => 10f64.powf(x),
            Transform::Logit => 1.0 / (1.0 + (-x).exp()),
            Transform::Atanh => x.tanh(),
            Transform::LogitAngle => std::f64::consts::PI / (1.0 + (-x).exp()),
        }
    }
    /// Coordinate of natural value `v`.
    pub fn coord(&self, v: f64) -> f64 {
        match self {
            Transform::Log10 => v.log10(),
            Transform::Logit => (v / (1.0 - v)).ln(),
            Transform::Atanh => v.atanh(),
            Transform::LogitAngle => {
                let u = v / std::f64::consts::PI;
                (u / (1.0 - u)).ln()
            }
        }
    }
    /// `d value / d x` at `x` (for gradients in these coordinates).
    pub fn derivative(&self, x: f64) -> f64 {
        match self {
            Transform::Log10 => std::f64::consts::LN_10 * 10f64.powf(x),
            Transform::Logit => {
                let s = 1.0 / (1.0 + (-x).exp());
                s * (1.0 - s)
            }
            Transform::Atanh => 1.0 - x.tanh().powi(2),
            Transform::LogitAngle => {
                let s = 1.0 / (1.0 + (-x).exp());
                std::f64::consts::PI * s * (1.0 - s)
            }
        }
    }
}

/// One continuous hyperparameter: name, transform and box in coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamDef {
    /// Name (`lambda_c`, `beta_ac`, `pole_c0`, ...).
    pub name: String,
    /// Mapping to the natural value.
    pub transform: Transform,
    /// Lower end of the box, in coordinates.
    pub lo: f64,
    /// Upper end of the box, in coordinates.
    pub hi: f64,
}

impl ParamDef {
    /// A parameter whose box is given by natural values.
    pub fn new(name: &str, transform: Transform, lo: f64, hi: f64) -> Self {
        ParamDef { name: name.into(), transform, lo: transform.coord(lo), hi: transform.coord(hi) }
    }
}

/// The discrete part of a candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Template {
    /// Kernel family.
    pub family: String,
    /// FIR structure.
    pub layout: FirLayout,
    /// Nonlinear columns.
    pub nonlinear: Vec<Nonlinear>,
    /// OBF: causal poles, anti-causal poles, functions per side.
    pub obf: Option<ObfChoice>,
    /// Continuous parameters.
    pub params: Vec<ParamDef>,
    /// Where the template came from (`grid`, `model zeros`, ...).
    pub origin: String,
}

/// OBF discrete choices.
#[derive(Debug, Clone, PartialEq)]
pub struct ObfChoice {
    /// Number of causal poles (parameters `pole_c*`).
    pub n_causal: usize,
    /// Number of anti-causal poles.
    pub n_anticausal: usize,
    /// Kinds of the poles (true: complex pair), causal then anti-causal.
    pub pairs: Vec<bool>,
    /// Functions per side.
    pub functions: usize,
}

fn pole_values(template: &Template, x: &[f64], start: usize, count: usize, pairs: &[bool]) -> (Vec<[f64; 2]>, usize) {
    let mut poles = Vec::new();
    let mut i = start;
    for &pair in pairs.iter().take(count) {
        if pair {
            let r = template.params[i].transform.value(x[i]);
            let a = template.params[i + 1].transform.value(x[i + 1]);
            poles.push([r * a.cos(), r * a.sin()]);
            poles.push([r * a.cos(), -r * a.sin()]);
            i += 2;
        } else {
            poles.push([template.params[i].transform.value(x[i]), 0.0]);
            i += 1;
        }
    }
    (poles, i)
}

/// The smallest count `>= functions` whose cut does not split a conjugate pair
/// when cycling through `poles` (pairs are listed as two adjacent entries).
fn whole_pairs(poles: &[[f64; 2]], functions: usize) -> usize {
    if poles.is_empty() {
        return 0;
    }
    let mut f = functions;
    // The last function taken is entry (f - 1) mod len; it must not be the first of a pair.
    while poles[(f - 1) % poles.len()][1] > 0.0 {
        f += 1;
    }
    f
}

impl Template {
    /// Natural value of parameter `name` at `x`.
    pub fn value(&self, x: &[f64], name: &str) -> f64 {
        let i = self.params.iter().position(|p| p.name == name).unwrap_or_else(|| unreachable!("template has no parameter {name}"));
        self.params[i].transform.value(x[i])
    }

    /// The configuration at `x` in ratio form (`gamma = 1`, scales are ratios to gamma).
    pub fn ratio_config(&self, x: &[f64]) -> KilcConfig {
        let v = |n: &str| self.value(x, n);
        let kernel = match self.family.as_str() {
            "tc" => KernelSpec::Tc { lambda_c: v("lambda_c"), beta_c: v("beta_c"), lambda_ac: v("lambda_ac"), beta_ac: v("beta_ac") },
            "ss" => KernelSpec::Ss { lambda_c: v("lambda_c"), beta_c: v("beta_c"), lambda_ac: v("lambda_ac"), beta_ac: v("beta_ac") },
            "dc" => KernelSpec::Dc {
                lambda_c: v("lambda_c"),
                beta_c: v("beta_c"),
                rho_c: v("rho_c"),
                lambda_ac: v("lambda_ac"),
                beta_ac: v("beta_ac"),
                rho_ac: v("rho_ac"),
            },
            "obf" => {
                let o = self.obf.as_ref().unwrap_or_else(|| unreachable!("obf template without poles"));
                let first = self.params.iter().position(|p| p.name.starts_with("pole")).unwrap_or(self.params.len());
                let (causal, next) = pole_values(self, x, first, o.n_causal, &o.pairs[..o.n_causal]);
                let (anti, _) = pole_values(self, x, next, o.n_anticausal, &o.pairs[o.n_causal..]);
                let fc = whole_pairs(&causal, o.functions);
                let fa = whole_pairs(&anti, o.functions);
                KernelSpec::Obf {
                    causal_poles: causal,
                    anticausal_poles: anti,
                    lambda: v("lambda"),
                    functions_c: Some(fc),
                    functions_ac: Some(fa),
                    decay: Some(v("decay")),
                }
            }
            _ => KernelSpec::Identity { lambda: v("lambda") },
        };
        let alpha = if self.nonlinear.is_empty() { 1.0 } else { v("alpha") };
        KilcConfig::new(Some(self.layout), self.nonlinear.clone(), kernel, alpha, 1.0)
    }

    /// Clamp a point into the box.
    pub fn clamp(&self, x: &[f64]) -> Vec<f64> {
        x.iter().zip(&self.params).map(|(&v, p)| v.clamp(p.lo.min(p.hi), p.lo.max(p.hi))).collect()
    }
}

/// Scale a ratio-form configuration by `gamma` into the user's units.
pub fn scaled_config(ratio: &KilcConfig, gamma: f64) -> KilcConfig {
    let mut c = ratio.clone();
    c.gamma = gamma;
    c.alpha = ratio.alpha * gamma;
    c.kernel = match &ratio.kernel {
        KernelSpec::Tc { lambda_c, beta_c, lambda_ac, beta_ac } => {
            KernelSpec::Tc { lambda_c: lambda_c * gamma, beta_c: *beta_c, lambda_ac: lambda_ac * gamma, beta_ac: *beta_ac }
        }
        KernelSpec::Ss { lambda_c, beta_c, lambda_ac, beta_ac } => {
            KernelSpec::Ss { lambda_c: lambda_c * gamma, beta_c: *beta_c, lambda_ac: lambda_ac * gamma, beta_ac: *beta_ac }
        }
        KernelSpec::Dc { lambda_c, beta_c, rho_c, lambda_ac, beta_ac, rho_ac } => KernelSpec::Dc {
            lambda_c: lambda_c * gamma,
            beta_c: *beta_c,
            rho_c: *rho_c,
            lambda_ac: lambda_ac * gamma,
            beta_ac: *beta_ac,
            rho_ac: *rho_ac,
        },
        KernelSpec::Obf { causal_poles, anticausal_poles, lambda, functions_c, functions_ac, decay } => KernelSpec::Obf {
            causal_poles: causal_poles.clone(),
            anticausal_poles: anticausal_poles.clone(),
            lambda: lambda * gamma,
            functions_c: *functions_c,
            functions_ac: *functions_ac,
            decay: *decay,
        },
        KernelSpec::Identity { lambda } => KernelSpec::Identity { lambda: lambda * gamma },
    };
    c
}

/// A point to evaluate: template index and coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Index into the tuner's template list.
    pub template: usize,
    /// Coordinates.
    pub x: Vec<f64>,
    /// Stage that produced it (`grid`, `seed`, `refined`).
    pub stage: &'static str,
}
