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
mod complex;
mod dual;
mod poles;
mod recursion;
mod search;

pub(crate) use poles::{group_poles, PoleGroup};
pub use recursion::takenaka_malmquist;
pub use search::ObfSearch;

use super::coords::{Hyper, Transform};
use super::family::{DeviceForm, DevicePole, Family, PoleForm, SearchContext, SearchTemplate};
use super::{check_scale, FirKernel, FirLayout, KernelFactor};
use crate::error::{KilcError, Result};
use faer::{c64, Mat};
use poles::{check_count, group_values, pole_hypers, poles_from};
use recursion::factor_columns;
use serde::{Deserialize, Serialize};

/// The parameters of `obf`: the poles of each side, the weights and the function counts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObfParams {
    /// Causal poles `[re, im]` inside the unit disk; complex ones with both conjugates.
    pub causal_poles: Vec<[f64; 2]>,
    /// Anti-causal poles `[re, im]` inside the unit disk (the inverse system's poles are `1/xi`).
    pub anticausal_poles: Vec<[f64; 2]>,
    /// Weight of the first function on each side.
    pub lambda: f64,
    /// Functions on the causal side (default: one per pole), cycling through the poles.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub functions_c: Option<usize>,
    /// Functions on the anti-causal side (default: one per pole).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub functions_ac: Option<usize>,
    /// Weight decay per function, `w_k = lambda * decay^k` (default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decay: Option<f64>,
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

/// Whether a specification tunes its decay (`decay < 1`).
fn tunes_decay(decay: Option<f64>) -> bool {
    matches!(decay, Some(d) if d < 1.0)
}

/// The family `obf`.
#[derive(Debug, Clone, Copy)]
pub struct Obf;

/// Validate the parameters and build the kernel.
fn build(p: &ObfParams, layout: FirLayout) -> Result<ObfKernel> {
    ObfKernel::new(layout, &p.causal_poles, &p.anticausal_poles, p.lambda, p.functions_c, p.functions_ac, p.decay)
}

impl Family for Obf {
    type Params = ObfParams;
    fn kernel(&self, p: &ObfParams, layout: FirLayout) -> Result<Box<dyn FirKernel>> {
        Ok(Box::new(build(p, layout)?))
    }
    fn hyperparameters(&self, p: &ObfParams) -> Vec<Hyper> {
        let mut out = vec![Hyper::standard("lambda", Transform::Log, p.lambda)];
        if let Some(d) = p.decay.filter(|_| tunes_decay(p.decay)) {
            out.push(Hyper::standard("decay", Transform::Logit, d));
        }
        pole_hypers("c", &group_poles("kernel.causal_poles", &p.causal_poles).unwrap_or_default(), &mut out);
        pole_hypers("ac", &group_poles("kernel.anticausal_poles", &p.anticausal_poles).unwrap_or_default(), &mut out);
        out
    }
    fn with_values(&self, template: &ObfParams, v: &[f64]) -> ObfParams {
        let mut it = v.iter().copied();
        let lambda = it.next().unwrap_or(f64::NAN);
        let decay = if tunes_decay(template.decay) { Some(it.next().unwrap_or(f64::NAN)) } else { template.decay };
        let gc = group_poles("kernel.causal_poles", &template.causal_poles).unwrap_or_default();
        let ga = group_poles("kernel.anticausal_poles", &template.anticausal_poles).unwrap_or_default();
        let causal_poles = poles_from(&template.causal_poles, &gc, &mut it);
        let anticausal_poles = poles_from(&template.anticausal_poles, &ga, &mut it);
        ObfParams { causal_poles, anticausal_poles, lambda, functions_c: template.functions_c, functions_ac: template.functions_ac, decay }
    }
    fn factor_derivatives(&self, p: &ObfParams, layout: FirLayout) -> Result<(KernelFactor, Vec<Mat<f64>>)> {
        let k = build(p, layout)?;
        let factor = k.factor()?;
        Ok((factor, dual::obf_derivatives(&k, tunes_decay(p.decay))))
    }
    /// The poles, weights and counts for the shader; dense where the poles
    /// are invalid (the kernel's own validation then reports them).
    fn device_form(&self, p: &ObfParams) -> DeviceForm {
        let (Ok(gc), Ok(ga)) =
            (group_poles("kernel.causal_poles", &p.causal_poles), group_poles("kernel.anticausal_poles", &p.anticausal_poles))
        else {
            return DeviceForm::Dense;
        };
        let count = |groups: &[PoleGroup], given: Option<usize>, listed: usize| if groups.is_empty() { 0 } else { given.unwrap_or(listed) };
        let device = |groups: &[PoleGroup]| groups.iter().map(|g| DevicePole { pole: g.pole, pair: g.conj_index.is_some() }).collect();
        DeviceForm::Poles(PoleForm {
            lambda: p.lambda,
            decay: p.decay.unwrap_or(1.0),
            functions_c: count(&gc, p.functions_c, p.causal_poles.len()),
            functions_ac: count(&ga, p.functions_ac, p.anticausal_poles.len()),
            causal: device(&gc),
            anticausal: device(&ga),
        })
    }
    fn columns(&self) -> &'static [&'static str] {
        &["lambda", "decay", "functions", "causal_poles", "anticausal_poles"]
    }
    fn cells(&self, p: &ObfParams) -> Vec<(String, String)> {
        let poles = |p: &[[f64; 2]]| {
            p.iter()
                .map(|z| if z[1] == 0.0 { crate::text::fmt(z[0]) } else { format!("{}{:+e}j", crate::text::fmt(z[0]), z[1]) })
                .collect::<Vec<_>>()
                .join(" ")
        };
        vec![
            ("lambda".into(), crate::text::fmt(p.lambda)),
            ("decay".into(), p.decay.map(crate::text::fmt).unwrap_or_default()),
            ("functions".into(), p.functions_c.map(|f| f.to_string()).unwrap_or_default()),
            ("causal_poles".into(), poles(&p.causal_poles)),
            ("anticausal_poles".into(), poles(&p.anticausal_poles)),
        ]
    }
    fn landscape_axes(&self, _p: &ObfParams) -> (String, String) {
        ("lambda".into(), "decay".into())
    }
    fn reference_point(&self, x: &str, y: &str) -> Option<(f64, f64, &'static str)> {
        (x == "lambda" && y == "decay").then_some((1.0, 0.999, "paper (lambda 1, decay 1)"))
    }
    /// The default sum's first term: what the model's zeros know.
    fn default_sum_place(&self) -> Option<usize> {
        Some(0)
    }
    fn check_space(&self, ctx: &SearchContext) -> Result<()> {
        search::check_space(ctx)
    }
    fn search_templates(&self, ctx: &SearchContext) -> Vec<SearchTemplate> {
        search::search_templates(ctx)
    }
}
