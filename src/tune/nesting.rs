//! Nested families: a family that contains another (identity and TC inside
//! DC, each term inside its sum) is refined from the nested family's optimum,
//! at the same structure, so that its own optimum is never below the nested
//! one's. Which family contains which is the families' own knowledge
//! ([`crate::kernel::KernelFamily::nested_values`]); this phase only pairs
//! optima with containers.
use super::candidate::{Stage, Template};
use super::refine::Refinement;
use super::state::Search;

/// Optima further than this many nats below the best are not nested (they cannot win).
pub const NEST_NATS: f64 = 50.0;

/// Whether two templates hold the same kernel (its discrete structure and start) and nonlinear columns.
pub fn same_kernel(a: &Template, b: &Template) -> bool {
    a.kernel == b.kernel && a.nonlinear == b.nonlinear
}

/// One template per distinct kernel among `templates` (the first of each).
pub fn kernels(templates: &[Template]) -> Vec<usize> {
    let mut out: Vec<usize> = Vec::new();
    for (i, t) in templates.iter().enumerate() {
        if !out.iter().any(|&j| same_kernel(&templates[j], t)) {
            out.push(i);
        }
    }
    out
}

/// The point of template `container` at which its kernel equals (or
/// approaches) the kernel of the optimum `inner`, clamped into its box; `None`
/// when the container's family does not contain it, or the structures differ.
pub fn embed(templates: &[Template], container: usize, inner: &Refinement) -> Option<Vec<f64>> {
    let (tc, ti) = (templates.get(container)?, templates.get(inner.candidate.template)?);
    if tc.layout != ti.layout || tc.nonlinear != ti.nonlinear || tc.kernel.family() == ti.kernel.family() {
        return None;
    }
    let inner_kernel = ti.ratio_config(&inner.candidate.x).kernel;
    let values = tc.kernel.family_impl().nested_values(&tc.kernel, &inner_kernel)?;
    let n_kernel = values.len();
    let mut x: Vec<f64> = tc.params.get(..n_kernel)?.iter().zip(&values).map(|(p, &v)| p.transform.coord(v)).collect();
    // The nonlinear block's scale (`alpha`) is the last coordinate of both.
    if tc.params.len() > n_kernel {
        x.push(*inner.candidate.x.last()?);
    }
    if x.len() != tc.params.len() || x.iter().any(|v| v.is_nan()) {
        return None;
    }
    Some(tc.clamp(&x))
}

/// Refine every kernel of `kernels` that contains an optimum of `optima`
/// (those within [`NEST_NATS`] of the best), at that optimum's structure,
/// from the embedded point; all at once through the backend. The
/// refinements, recorded in the search.
pub fn nest(search: &mut Search, kernels: &[usize], optima: &[Refinement]) -> Vec<Refinement> {
    let top = optima.iter().map(|r| r.score).fold(f64::NEG_INFINITY, f64::max);
    let mut jobs: Vec<(usize, Vec<f64>)> = Vec::new();
    for inner in optima.iter().filter(|r| r.score > top - NEST_NATS) {
        let layout = search.templates()[inner.candidate.template].layout;
        for &k in kernels {
            if search.templates()[k].kernel.family() == search.templates()[inner.candidate.template].kernel.family() {
                continue;
            }
            let ti = search.template_at(k, layout);
            if let Some(x) = embed(search.templates(), ti, inner) {
                if !jobs.iter().any(|(j, y)| *j == ti && y == &x) {
                    jobs.push((ti, x));
                }
            }
        }
    }
    search.refine_jobs(&jobs, Stage::Nested)
}
