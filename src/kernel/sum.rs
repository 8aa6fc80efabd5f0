//! Kernel family `sum`: `K = K_1 + K_2 + ...`, each term a non-sum family
//! with its own scale.
//!
//! In square-root form a sum is the terms' factors side by side,
//! `W = [W_1 W_2 ...]` (`W W^T = sum W_i W_i^T`), so the evidence stays exact
//! and the factor derivatives are the terms' own, placed in their columns.
//! Square upper-triangular factors (TC, DC, SS, identity) are placed first, so
//! that the triangularisation skips their structural zeros and only the
//! low-rank terms' columns are dense.
//! The useful case for KILC: OBF from the model's zeros (what the model
//! knows) plus TC (a smooth remainder for what it does not know).
//!
//! Hyperparameters are the terms' in term order, named `<family>.<name>`
//! (`obf.lambda`, `tc.beta_c`), or `<family><i>.<name>` when a family appears
//! twice. Searches: `sums = [["obf", "tc"]]` in the space file; by default
//! OBF+TC whenever both are searched. A sum's templates are the product of
//! its terms' templates, leaving out random explorations (OBF's random pole
//! sets) where a term has other templates.
use super::coords::Hyper;
use super::family::{Family, FamilyParams, SearchContext, SearchTemplate, NEAR_ZERO};
use super::spec::family_by_name;
use super::{FirKernel, FirLayout, KernelFactor, KernelSpec};
use crate::error::{KilcError, Result};
use faer::{Mat, MatRef};
use serde::{Deserialize, Serialize};

/// The parameters of `sum`: its terms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SumParams {
    /// The terms, each a non-sum family with its own scale.
    pub terms: Vec<KernelSpec>,
}

/// Most terms in a sum (each term adds a factor block; a typo must not allocate gigabytes).
pub const MAX_TERMS: usize = crate::limits::MAX_SUM_TERMS;

/// The sum kernel of validated terms.
pub struct SumKernel {
    layout: FirLayout,
    terms: Vec<Box<dyn FirKernel>>,
}

impl FirKernel for SumKernel {
    fn layout(&self) -> FirLayout {
        self.layout
    }
    fn matrix(&self) -> Mat<f64> {
        let n = self.layout.n_taps();
        let mut k = Mat::zeros(n, n);
        for t in &self.terms {
            k += t.matrix();
        }
        k
    }
    fn factor(&self) -> Result<KernelFactor> {
        let factors = self.terms.iter().map(|t| t.factor()).collect::<Result<Vec<_>>>()?;
        let blocks: Vec<Mat<f64>> = block_order(&factors).into_iter().map(|i| factors[i].w.clone()).collect();
        Ok(KernelFactor { w: side_by_side(self.layout.n_taps(), &blocks), upper_triangular: false })
    }
}

/// The order of the terms' blocks in `W`: square upper-triangular factors
/// first (then `W` starts with upper-triangular columns, which the evidence's
/// triangularisation skips), the others after, each group in term order.
fn block_order(factors: &[KernelFactor]) -> Vec<usize> {
    let square_upper = |f: &KernelFactor| f.upper_triangular && f.w.nrows() == f.w.ncols();
    let mut order: Vec<usize> = (0..factors.len()).filter(|&i| square_upper(&factors[i])).collect();
    order.extend((0..factors.len()).filter(|&i| !square_upper(&factors[i])));
    order
}

/// `[W_1 W_2 ...]`.
fn side_by_side(rows: usize, blocks: &[Mat<f64>]) -> Mat<f64> {
    let cols: usize = blocks.iter().map(|b| b.ncols()).sum();
    let mut w = Mat::zeros(rows, cols);
    let mut at = 0;
    for b in blocks {
        w.as_mut().submatrix_mut(0, at, rows, b.ncols()).copy_from(b.as_ref());
        at += b.ncols();
    }
    w
}

/// Move a term's error location `kernel.x` to `kernel.terms[i].x`.
fn in_term(e: KilcError, i: usize) -> KilcError {
    match e {
        KilcError::Input { location, message } => {
            let rest = location.strip_prefix("kernel").unwrap_or(&location);
            KilcError::Input { location: format!("kernel.terms[{i}]{rest}"), message }
        }
        other => other,
    }
}

/// Name prefixes of the terms: `<family>.`, or `<family><i>.` for a repeated family.
fn prefixes(terms: &[KernelSpec]) -> Vec<String> {
    terms
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let f = t.family();
            if terms.iter().filter(|u| u.family() == f).count() > 1 {
                format!("{f}{}.", i + 1)
            } else {
                format!("{f}.")
            }
        })
        .collect()
}

/// The family `sum`.
#[derive(Debug, Clone, Copy)]
pub struct Sum;

impl Family for Sum {
    type Params = SumParams;
    fn kernel(&self, p: &SumParams, layout: FirLayout) -> Result<Box<dyn FirKernel>> {
        let terms = &p.terms;
        if terms.len() < 2 {
            return Err(KilcError::input("kernel.terms", format!("a sum needs at least two terms, got {}", terms.len())));
        }
        if terms.len() > MAX_TERMS {
            return Err(KilcError::input(
                "kernel.terms",
                format!("a sum has at most {MAX_TERMS} terms, got {} (add the scales of terms of one family instead)", terms.len()),
            ));
        }
        let mut built = Vec::with_capacity(terms.len());
        for (i, t) in terms.iter().enumerate() {
            if matches!(t, KernelSpec::Sum(_)) {
                return Err(KilcError::input(format!("kernel.terms[{i}]"), "a term of a sum cannot be a sum (list its terms instead)"));
            }
            built.push(t.family_impl().kernel(t, layout).map_err(|e| in_term(e, i))?);
        }
        Ok(Box::new(SumKernel { layout, terms: built }))
    }
    fn hyperparameters(&self, p: &SumParams) -> Vec<Hyper> {
        let terms = &p.terms;
        let mut out = Vec::new();
        for (t, p) in terms.iter().zip(prefixes(terms)) {
            for h in t.family_impl().hyperparameters(t) {
                out.push(Hyper { name: format!("{p}{}", h.name), coordinate: format!("{p}{}", h.coordinate), ..h });
            }
        }
        out
    }
    /// Each term (or a family that a term contains) as the sum with every
    /// other term's scales at [`NEAR_ZERO`]; the first term that holds `inner` is used.
    fn nested_values(&self, container: &SumParams, inner: &KernelSpec) -> Option<Vec<f64>> {
        let terms = &container.terms;
        if matches!(inner, KernelSpec::Sum(_)) {
            return None;
        }
        let held = |t: &KernelSpec| -> Option<Vec<f64>> {
            let f = t.family_impl();
            if t.family() == inner.family() {
                let v: Vec<f64> = f.hyperparameters(inner).iter().map(|h| h.value).collect();
                // The same discrete structure (OBF poles and function counts).
                (f.with_values(t, &v) == *inner).then_some(v)
            } else {
                f.nested_values(t, inner)
            }
        };
        let k = terms.iter().position(|t| held(t).is_some())?;
        let mut out = Vec::new();
        for (i, t) in terms.iter().enumerate() {
            if i == k {
                out.extend(held(t)?);
            } else {
                let scale = |h: &Hyper| if h.transform == super::coords::Transform::Log { NEAR_ZERO } else { h.value };
                out.extend(t.family_impl().hyperparameters(t).iter().map(scale));
            }
        }
        Some(out)
    }

    fn with_values(&self, template: &SumParams, values: &[f64]) -> SumParams {
        let mut at = 0;
        let terms = template
            .terms
            .iter()
            .map(|t| {
                let f = t.family_impl();
                let n = f.hyperparameters(t).len();
                let v = values.get(at..at + n).map_or_else(|| vec![f64::NAN; n], |s| s.to_vec());
                at += n;
                f.with_values(t, &v)
            })
            .collect();
        SumParams { terms }
    }
    fn factor_derivatives(&self, p: &SumParams, layout: FirLayout) -> Result<(KernelFactor, Vec<Mat<f64>>)> {
        self.kernel(p, layout)?;
        let terms = &p.terms;
        let parts = terms.iter().map(|t| t.family_impl().factor_derivatives(t, layout)).collect::<Result<Vec<_>>>()?;
        let n = layout.n_taps();
        let factors: Vec<KernelFactor> = parts.iter().map(|(f, _)| f.clone()).collect();
        let order = block_order(&factors);
        let blocks: Vec<Mat<f64>> = order.iter().map(|&i| factors[i].w.clone()).collect();
        let w = side_by_side(n, &blocks);
        // Column offset of each term's block.
        let mut offset = vec![0; parts.len()];
        let mut at = 0;
        for &i in &order {
            offset[i] = at;
            at += factors[i].w.ncols();
        }
        let mut derivs = Vec::new();
        for (i, (_, ds)) in parts.iter().enumerate() {
            for d in ds {
                let mut full = Mat::zeros(n, w.ncols());
                full.as_mut().submatrix_mut(0, offset[i], n, d.ncols()).copy_from(d.as_ref());
                derivs.push(full);
            }
        }
        Ok((KernelFactor { w, upper_triangular: false }, derivs))
    }
    fn contract_derivatives(&self, p: &SumParams, layout: FirLayout, g: MatRef<'_, f64>) -> Result<Vec<f64>> {
        self.kernel(p, layout)?;
        let terms = &p.terms;
        let factors = terms.iter().map(|t| t.family_impl().kernel(t, layout)?.factor()).collect::<Result<Vec<_>>>()?;
        // Each term's derivatives live in its own column block of W.
        let mut offset = vec![0; terms.len()];
        let mut at = 0;
        for i in block_order(&factors) {
            offset[i] = at;
            at += factors[i].w.ncols();
        }
        let mut out = Vec::new();
        for ((t, f), &c0) in terms.iter().zip(&factors).zip(&offset) {
            out.extend(t.family_impl().contract_derivatives(t, layout, g.submatrix(0, c0, g.nrows(), f.w.ncols()))?);
        }
        Ok(out)
    }
    fn searched_by_default(&self) -> bool {
        false
    }
    fn label(&self, p: &SumParams) -> String {
        p.terms.iter().map(|t| t.label()).collect::<Vec<_>>().join("+")
    }
    fn stable_id(&self, p: &SumParams) -> String {
        p.terms.iter().map(|t| t.stable_id()).collect::<Vec<_>>().join("+")
    }
    fn columns(&self) -> &'static [&'static str] {
        &[]
    }
    fn cells(&self, p: &SumParams) -> Vec<(String, String)> {
        // The terms' cells; where two terms fill the same column, their values are joined by " | ".
        let mut out: Vec<(String, String)> = Vec::new();
        for t in &p.terms {
            for (c, v) in t.family_impl().cells(t) {
                match out.iter_mut().find(|(oc, _)| *oc == c) {
                    Some((_, ov)) => *ov = format!("{ov} | {v}"),
                    None => out.push((c, v)),
                }
            }
        }
        out
    }
    fn landscape_axes(&self, p: &SumParams) -> (String, String) {
        // The first hyperparameter (the scale) of the first two terms: how the prior splits between them.
        let h = self.hyperparameters(p);
        let first_len = p.terms.first().map_or(0, |t| t.family_impl().hyperparameters(t).len());
        let name = |i: usize| h.get(i).map(|h| h.name.clone()).unwrap_or_default();
        (name(0), name(first_len))
    }
    fn check_space(&self, ctx: &SearchContext) -> Result<()> {
        if let Some(i) = ctx.families.iter().position(|f| f == SumParams::NAME) {
            let example = super::spec::default_sum().iter().map(|t| format!("\"{t}\"")).collect::<Vec<_>>().join(", ");
            return Err(KilcError::input(
                format!("families[{i}]"),
                format!("sums are searched through `sums = [[{example}]]`, not as a family"),
            ));
        }
        for (i, s) in ctx.sums.unwrap_or(&[]).iter().enumerate() {
            if s.len() < 2 {
                return Err(KilcError::input(format!("sums[{i}]"), format!("a sum needs at least two families, got {}", s.len())));
            }
            for (j, f) in s.iter().enumerate() {
                if f == SumParams::NAME || family_by_name(f).is_none() {
                    return Err(KilcError::input(format!("sums[{i}][{j}]"), format!("'{f}' is not a family that can be a term of a sum")));
                }
            }
        }
        Ok(())
    }
    fn search_templates(&self, ctx: &SearchContext) -> Vec<SearchTemplate> {
        let mut out = Vec::new();
        for combo in ctx.requested_sums() {
            // The cartesian product of the terms' templates.
            let mut partial: Vec<Vec<SearchTemplate>> = vec![vec![]];
            for name in &combo {
                let Some(f) = family_by_name(name) else { continue };
                let only = [name.clone()];
                let sub = SearchContext { families: &only, ..ctx.clone() };
                let all = f.search_templates(&sub);
                // Random explorations stay out of sums, unless a term has nothing else.
                let chosen: Vec<SearchTemplate> = all.iter().filter(|t| !t.exploratory).cloned().collect();
                let options = if chosen.is_empty() { all } else { chosen };
                partial = partial
                    .into_iter()
                    .flat_map(|p| {
                        options.iter().map(move |o| {
                            let mut q = p.clone();
                            q.push(o.clone());
                            q
                        })
                    })
                    .collect();
            }
            for parts in partial.into_iter().filter(|p| p.len() == combo.len()) {
                out.push(SearchTemplate {
                    kernel: SumParams { terms: parts.iter().map(|p| p.kernel.clone()).collect() }.into_spec(),
                    bounds: parts.iter().flat_map(|p| p.bounds.clone()).collect(),
                    fixed: parts.iter().flat_map(|p| p.fixed.clone()).collect(),
                    kinds: parts.iter().flat_map(|p| p.kinds.clone()).collect(),
                    origin: parts.iter().zip(&combo).map(|(p, f)| format!("{f}: {}", p.origin)).collect::<Vec<_>>().join(" + "),
                    exploratory: parts.iter().any(|p| p.exploratory),
                });
            }
        }
        out
    }
}
