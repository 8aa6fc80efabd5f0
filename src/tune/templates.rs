//! The templates of a search space: one per kernel family's search template
//! and FIR structure, with the boxes of its hyperparameters.
use super::candidate::{ParamDef, Template, Transform};
use super::space::{search_context, ScaleUnits, SearchSpace};
use crate::kernel::{family_by_name, FirLayout, KernelFamily, RangeKind, FAMILIES};
use faer::c64;

/// The families a search asks: those listed (in the space's order), then
/// every other registered family (which answers with no template unless the
/// space asks for it in its own way, as sums do).
fn family_order(space: &SearchSpace) -> Vec<&'static dyn KernelFamily> {
    let mut out: Vec<&'static dyn KernelFamily> = space.families.iter().filter_map(|f| family_by_name(f)).collect();
    for f in FAMILIES.iter().copied() {
        if !out.iter().any(|g| g.name() == f.name()) {
            out.push(f);
        }
    }
    out
}

/// Templates of a search space; `scale_ref`, `alpha_ref` convert normalised ratios.
pub fn templates(space: &SearchSpace, zeros: &[c64], scale_ref: f64, alpha_ref: f64, seed: u64) -> Vec<(Template, Vec<Option<f64>>)> {
    let (alo, ahi) = match space.units {
        ScaleUnits::Normalised => (space.alpha().min / (alpha_ref * alpha_ref), space.alpha().max / (alpha_ref * alpha_ref)),
        ScaleUnits::User => (space.alpha().min, space.alpha().max),
    };
    let ctx = search_context(space, zeros, scale_ref, seed);
    let families = family_order(space);
    let per_family: Vec<_> = families.iter().map(|f| f.search_templates(&ctx)).collect();
    let nl = space.nonlinear.union();
    let mut out = Vec::new();
    for &n_ac in &space.n_ac() {
        for &n_c in &space.n_c() {
            let layout = FirLayout { n_ac, n_c };
            for st in per_family.iter().flatten() {
                let hypers = st.kernel.family_impl().hyperparameters(&st.kernel);
                let mut params: Vec<ParamDef> = hypers
                    .iter()
                    .zip(st.bounds.iter().zip(&st.kinds))
                    .map(|(h, (&(lo, hi), &kind))| ParamDef { name: h.name.clone(), transform: h.transform, lo, hi, kind, design: None })
                    .collect();
                let mut fixed = st.fixed.clone();
                if !nl.is_empty() {
                    params.push(ParamDef { kind: RangeKind::Alpha, ..ParamDef::new("alpha", Transform::Log, alo, ahi) });
                    fixed.push(None);
                }
                let t = Template {
                    family: st.kernel.label(),
                    kernel: st.kernel.clone(),
                    layout,
                    nonlinear: nl.clone(),
                    params,
                    origin: st.origin.clone(),
                };
                out.push((t, fixed));
            }
        }
    }
    out
}
