//! The boundary of a kernel family: everything about one family behind one trait.
//!
//! A family ([`Family`], on its own parameter struct) owns its configuration
//! fields (validated by [`Family::kernel`]), its continuous hyperparameters in
//! the one unconstrained parametrisation of [`super::coords`], its factor and
//! the exact factor derivatives in those coordinates, its form on the GPU
//! ([`DeviceForm`]), its columns in `candidates.csv`, its landscape axes, its
//! search options and templates, and its place in the default kernel sum.
//! Code outside `src/kernel/` reaches families only through the object-safe
//! [`KernelFamily`] (implemented for every [`Family`]) and the registry in
//! [`super::spec`].
use super::coords::Hyper;
use super::obf::ObfSearch;
use super::spec::KernelSpec;
use super::{FirKernel, FirLayout, KernelFactor};
use crate::error::Result;
use faer::{c64, Mat, MatRef};

/// A closed-form DC-type factor per side, `W[i, j] = a b^i c^|i-j| s_j`
/// (`s_j = s` except 1 at the end of the recursion): four numbers per side,
/// `[a, b, c, s]`, built in the GPU shader without a dense factor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosedForm {
    /// `[a, b, c, s]` of the causal side.
    pub causal: [f64; 4],
    /// `[a, b, c, s]` of the anti-causal side.
    pub anticausal: [f64; 4],
}

/// What the tuner knows when it asks the families for search templates.
#[derive(Debug, Clone)]
pub struct SearchContext<'a> {
    /// The (non-sum) families to search, by name.
    pub families: &'a [String],
    /// Kernel sums to search (lists of family names); `None`: the default.
    pub sums: Option<&'a [Vec<String>]>,
    /// Range of the prior scales `lambda / gamma` in ratio units.
    pub scale: (f64, f64),
    /// Range of decay rates `beta`.
    pub rate: (f64, f64),
    /// Range of correlations `rho`.
    pub correlation: (f64, f64),
    /// OBF pole choices.
    pub obf: &'a ObfSearch,
    /// Zeros of the plant model (OBF seeds).
    pub zeros: &'a [c64],
    /// Seed of random choices (OBF random pole sets).
    pub seed: u64,
}

impl SearchContext<'_> {
    /// Whether family `name` is among the searched families.
    pub fn searches(&self, name: &str) -> bool {
        self.families.iter().any(|f| f == name)
    }

    /// The sums the search asks for: the space's list, or else the default
    /// sum ([`super::spec::default_sum`]) when every one of its terms is searched.
    pub fn requested_sums(&self) -> Vec<Vec<String>> {
        match self.sums {
            Some(s) => s.to_vec(),
            None => {
                let terms: Vec<String> = super::spec::default_sum().into_iter().map(String::from).collect();
                if !terms.is_empty() && terms.iter().all(|t| self.searches(t)) {
                    vec![terms]
                } else {
                    vec![]
                }
            }
        }
    }
}

/// Which range of the search space a hyperparameter's box comes from: the
/// tuner widens a box at an edge only where the user did not write that range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RangeKind {
    /// The shared scale range (`scale`).
    Scale,
    /// The shared decay-rate range (`beta`).
    Rate,
    /// The shared correlation range (`rho`).
    Correlation,
    /// The nonlinear prior scale (`alpha`).
    Alpha,
    /// A box of the family's own (OBF decay, pole moduli and angles).
    Own,
}

/// A kernel template of the search: a specification with the discrete
/// structure fixed, a box per hyperparameter and the stage-1 fixed coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchTemplate {
    /// The specification (its continuous values are a start, its structure is kept).
    pub kernel: KernelSpec,
    /// Box of each hyperparameter (order of [`KernelFamily::hyperparameters`]), in coordinates.
    pub bounds: Vec<(f64, f64)>,
    /// Coordinates held fixed in the stage-1 design (`None`: spread over the box).
    pub fixed: Vec<Option<f64>>,
    /// Where each box comes from.
    pub kinds: Vec<RangeKind>,
    /// Where the template came from (`grid`, `model zeros, 4 functions per side`).
    pub origin: String,
    /// A random exploration (e.g. OBF poles drawn at random) rather than a
    /// choice from the model or the user: kernel sums leave such templates out.
    pub exploratory: bool,
}

/// How the GPU forms a family's factor.
#[derive(Debug, Clone, PartialEq)]
pub enum DeviceForm {
    /// A closed-form DC-type factor built in the shader from four numbers per side.
    Closed(ClosedForm),
    /// Orthonormal functions built in the shader from their poles.
    Poles(PoleForm),
    /// A dense factor packed on the host.
    Dense,
}

/// The poles, weights and function counts of an orthonormal-basis factor.
#[derive(Debug, Clone, PartialEq)]
pub struct PoleForm {
    /// Weight of the first function on each side.
    pub lambda: f64,
    /// Weight decay per function.
    pub decay: f64,
    /// Functions on the causal side.
    pub functions_c: usize,
    /// Functions on the anti-causal side.
    pub functions_ac: usize,
    /// The causal side's pole groups, in function order.
    pub causal: Vec<DevicePole>,
    /// The anti-causal side's pole groups, in function order.
    pub anticausal: Vec<DevicePole>,
}

/// One pole group of a [`PoleForm`]: a real pole, or a conjugate pair given by its first member.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DevicePole {
    /// The pole `[re, im]`.
    pub pole: [f64; 2],
    /// Whether the group is a conjugate pair.
    pub pair: bool,
}

/// The parameters of one family: the JSON fields after `"family"`.
/// The registry (`super::spec`) implements it for every family's parameter type.
pub trait FamilyParams: Clone + PartialEq + Sized + 'static {
    /// The family's name as written in JSON (`"family": "tc"`).
    const NAME: &'static str;
    /// The parameters of `spec` when it is of this family.
    fn of(spec: &KernelSpec) -> Option<&Self>;
    /// The specification holding these parameters.
    fn into_spec(self) -> KernelSpec;
}

/// One kernel family, on its own typed parameters. Implementations are unit
/// structs listed in the registry; each is a [`KernelFamily`] through the
/// blanket implementation, which hands it only parameters of its own family.
pub trait Family: Sync + Send + 'static {
    /// The family's parameters.
    type Params: FamilyParams;

    /// Validate the parameters (errors name them, e.g. `kernel.beta_c`) and
    /// build the kernel on `layout`.
    fn kernel(&self, p: &Self::Params, layout: FirLayout) -> Result<Box<dyn FirKernel>>;

    /// The continuous hyperparameters, in coordinate order.
    fn hyperparameters(&self, p: &Self::Params) -> Vec<Hyper>;

    /// `template` with its hyperparameters set to the natural `values`
    /// (order of [`Self::hyperparameters`]); the structure is kept. Not validated.
    fn with_values(&self, template: &Self::Params, values: &[f64]) -> Self::Params;

    /// The factor `W` and `dW / dx_i` for every coordinate `x_i`, exact.
    fn factor_derivatives(&self, p: &Self::Params, layout: FirLayout) -> Result<(KernelFactor, Vec<Mat<f64>>)>;

    /// See [`KernelFamily::contract_derivatives`]; the default forms the derivatives.
    fn contract_derivatives(&self, p: &Self::Params, layout: FirLayout, g: MatRef<'_, f64>) -> Result<Vec<f64>> {
        let (_, dws) = self.factor_derivatives(p, layout)?;
        Ok(dws.iter().map(|d| frobenius(g, d.as_ref())).collect())
    }

    /// See [`KernelFamily::nested_values`].
    fn nested_values(&self, _container: &Self::Params, _inner: &KernelSpec) -> Option<Vec<f64>> {
        None
    }

    /// How the GPU forms the factor (default: dense, packed on the host).
    fn device_form(&self, _p: &Self::Params) -> DeviceForm {
        DeviceForm::Dense
    }

    /// See [`KernelFamily::closed_form_jacobian`].
    fn closed_form_jacobian(&self, _p: &Self::Params) -> Option<Vec<ClosedForm>> {
        None
    }

    /// See [`KernelFamily::stable_id`] (default: the family's registry name).
    fn stable_id(&self, _p: &Self::Params) -> String {
        Self::Params::NAME.to_string()
    }

    /// A short label for tables (default: the family's name).
    fn label(&self, _p: &Self::Params) -> String {
        Self::Params::NAME.to_string()
    }

    /// The `candidates.csv` columns this family fills, in order.
    fn columns(&self) -> &'static [&'static str];

    /// `(column, value)` cells for `candidates.csv` (default: the hyperparameters' values).
    fn cells(&self, p: &Self::Params) -> Vec<(String, String)> {
        value_cells(&self.hyperparameters(p))
    }

    /// Natural names of the two hyperparameters the landscape figure shows.
    fn landscape_axes(&self, p: &Self::Params) -> (String, String);

    /// See [`KernelFamily::reference_point`].
    fn reference_point(&self, _x: &str, _y: &str) -> Option<(f64, f64, &'static str)> {
        None
    }

    /// See [`KernelFamily::searched_by_default`].
    fn searched_by_default(&self) -> bool {
        true
    }

    /// See [`KernelFamily::default_sum_place`].
    fn default_sum_place(&self) -> Option<usize> {
        None
    }

    /// See [`KernelFamily::check_space`].
    fn check_space(&self, _ctx: &SearchContext) -> Result<()> {
        Ok(())
    }

    /// See [`KernelFamily::search_templates`].
    fn search_templates(&self, ctx: &SearchContext) -> Vec<SearchTemplate>;
}

/// One kernel family on any specification: the object-safe face of
/// [`Family`] that code outside `src/kernel/` uses (through
/// [`KernelSpec::family_impl`] and the registry).
pub trait KernelFamily: Sync + Send {
    /// The family's name as written in JSON (`"family": "tc"`).
    fn name(&self) -> &'static str;

    /// Validate the specification's fields (errors name them, e.g. `kernel.beta_c`)
    /// and build the kernel on `layout`.
    fn kernel(&self, spec: &KernelSpec, layout: FirLayout) -> Result<Box<dyn FirKernel>>;

    /// The continuous hyperparameters of `spec`, in coordinate order.
    fn hyperparameters(&self, spec: &KernelSpec) -> Vec<Hyper>;

    /// `template` with its hyperparameters set to the natural `values`
    /// (order of [`Self::hyperparameters`]); the structure is kept. Not validated.
    fn with_values(&self, template: &KernelSpec, values: &[f64]) -> KernelSpec;

    /// The factor `W` and `dW / dx_i` for every coordinate `x_i` of
    /// [`Self::hyperparameters`], exact.
    fn factor_derivatives(&self, spec: &KernelSpec, layout: FirLayout) -> Result<(KernelFactor, Vec<Mat<f64>>)>;

    /// The contractions `<G, dW / dx_i>` (sum over entries) of a sensitivity
    /// `g` (the shape of `W`) with every derivative of [`Self::factor_derivatives`],
    /// in coordinate order: the gradient of any function of `W` from its
    /// gradient `g`. Families with a closed-form factor visit its entries
    /// instead of forming the derivatives (no `n x n` matrices).
    fn contract_derivatives(&self, spec: &KernelSpec, layout: FirLayout, g: MatRef<'_, f64>) -> Result<Vec<f64>>;

    /// Natural values (order of [`Self::hyperparameters`] of `container`, a
    /// specification of this family whose structure is kept) at which this
    /// family's kernel equals `inner`'s, or approaches it as a limit (a rate
    /// at `NEAR_ONE`, another term's scale at `NEAR_ZERO`); `None` when
    /// this family does not contain `inner`. The tuner refines a nested
    /// family's optimum as a point of every family that contains it, so that
    /// the larger family's answer is never below the nested one's.
    fn nested_values(&self, container: &KernelSpec, inner: &KernelSpec) -> Option<Vec<f64>>;

    /// How the GPU forms the factor of `spec`.
    fn device_form(&self, spec: &KernelSpec) -> DeviceForm;

    /// A closed-form factor description for the GPU, where the family has one.
    fn closed_form(&self, spec: &KernelSpec) -> Option<ClosedForm> {
        match self.device_form(spec) {
            DeviceForm::Closed(c) => Some(c),
            _ => None,
        }
    }

    /// The derivatives of [`Self::closed_form`]'s numbers with respect to each
    /// coordinate of [`Self::hyperparameters`] (one [`ClosedForm`] per
    /// coordinate): the chain rule that turns the GPU's contractions of
    /// `d log p / dW` in those numbers into the gradient.
    fn closed_form_jacobian(&self, spec: &KernelSpec) -> Option<Vec<ClosedForm>>;

    /// A short label of the specification for tables (`tc`; `obf+tc` for a sum).
    fn label(&self, spec: &KernelSpec) -> String;

    /// The kernel's identity in the search's design seeds: registry names
    /// (`obf+tc` for a sum), which a change of [`KernelFamily::label`] leaves
    /// alone, so that relabelling a family changes no answer.
    fn stable_id(&self, spec: &KernelSpec) -> String;

    /// The `candidates.csv` columns this family fills, in order.
    fn columns(&self) -> &'static [&'static str];

    /// `(column, value)` cells of the specification for `candidates.csv`.
    fn cells(&self, spec: &KernelSpec) -> Vec<(String, String)>;

    /// Natural names of the two hyperparameters the landscape figure shows.
    fn landscape_axes(&self, spec: &KernelSpec) -> (String, String);

    /// A point worth marking on a landscape over `(x, y)` (natural values and a label).
    fn reference_point(&self, x: &str, y: &str) -> Option<(f64, f64, &'static str)>;

    /// Whether the default search space searches this family (composites such as sums are asked for explicitly).
    fn searched_by_default(&self) -> bool;

    /// This family's place among the terms of the default kernel sum (searched
    /// when the space names no `sums` and every term is searched); `None`: not a term.
    fn default_sum_place(&self) -> Option<usize>;

    /// Check the family's part of a search space before any work.
    fn check_space(&self, ctx: &SearchContext) -> Result<()>;

    /// The family's templates for a search (empty when the search does not ask for it).
    fn search_templates(&self, ctx: &SearchContext) -> Vec<SearchTemplate>;
}

/// The parameters of `spec` for family `F`, or the error for a specification
/// handed to the wrong family (a programming error).
fn params_of<F: Family>(spec: &KernelSpec) -> Result<&F::Params> {
    F::Params::of(spec).ok_or_else(|| {
        crate::error::KilcError::numerical("kernel", format!("family '{}' was given a '{}' specification", F::Params::NAME, spec.family()))
    })
}

impl<F: Family> KernelFamily for F {
    fn name(&self) -> &'static str {
        F::Params::NAME
    }
    fn kernel(&self, spec: &KernelSpec, layout: FirLayout) -> Result<Box<dyn FirKernel>> {
        Family::kernel(self, params_of::<F>(spec)?, layout)
    }
    fn hyperparameters(&self, spec: &KernelSpec) -> Vec<Hyper> {
        F::Params::of(spec).map_or_else(Vec::new, |p| Family::hyperparameters(self, p))
    }
    fn with_values(&self, template: &KernelSpec, values: &[f64]) -> KernelSpec {
        match F::Params::of(template) {
            Some(p) => Family::with_values(self, p, values).into_spec(),
            None => template.clone(),
        }
    }
    fn factor_derivatives(&self, spec: &KernelSpec, layout: FirLayout) -> Result<(KernelFactor, Vec<Mat<f64>>)> {
        Family::factor_derivatives(self, params_of::<F>(spec)?, layout)
    }
    fn contract_derivatives(&self, spec: &KernelSpec, layout: FirLayout, g: MatRef<'_, f64>) -> Result<Vec<f64>> {
        Family::contract_derivatives(self, params_of::<F>(spec)?, layout, g)
    }
    fn nested_values(&self, container: &KernelSpec, inner: &KernelSpec) -> Option<Vec<f64>> {
        Family::nested_values(self, F::Params::of(container)?, inner)
    }
    fn device_form(&self, spec: &KernelSpec) -> DeviceForm {
        F::Params::of(spec).map_or(DeviceForm::Dense, |p| Family::device_form(self, p))
    }
    fn closed_form_jacobian(&self, spec: &KernelSpec) -> Option<Vec<ClosedForm>> {
        Family::closed_form_jacobian(self, F::Params::of(spec)?)
    }
    fn label(&self, spec: &KernelSpec) -> String {
        F::Params::of(spec).map_or_else(|| F::Params::NAME.to_string(), |p| Family::label(self, p))
    }
    fn stable_id(&self, spec: &KernelSpec) -> String {
        F::Params::of(spec).map_or_else(|| F::Params::NAME.to_string(), |p| Family::stable_id(self, p))
    }
    fn columns(&self) -> &'static [&'static str] {
        Family::columns(self)
    }
    fn cells(&self, spec: &KernelSpec) -> Vec<(String, String)> {
        F::Params::of(spec).map_or_else(Vec::new, |p| Family::cells(self, p))
    }
    fn landscape_axes(&self, spec: &KernelSpec) -> (String, String) {
        F::Params::of(spec).map_or_else(Default::default, |p| Family::landscape_axes(self, p))
    }
    fn reference_point(&self, x: &str, y: &str) -> Option<(f64, f64, &'static str)> {
        Family::reference_point(self, x, y)
    }
    fn searched_by_default(&self) -> bool {
        Family::searched_by_default(self)
    }
    fn default_sum_place(&self) -> Option<usize> {
        Family::default_sum_place(self)
    }
    fn check_space(&self, ctx: &SearchContext) -> Result<()> {
        Family::check_space(self, ctx)
    }
    fn search_templates(&self, ctx: &SearchContext) -> Vec<SearchTemplate> {
        Family::search_templates(self, ctx)
    }
}

/// A decay rate standing for the limit 1 in [`KernelFamily::nested_values`] (the tuner clamps it into its box).
pub const NEAR_ONE: f64 = 1.0 - 1e-6;
/// A scale standing for the limit 0 in [`KernelFamily::nested_values`] (the tuner clamps it into its box).
pub const NEAR_ZERO: f64 = 1e-300;

/// `sum_ij a_ij b_ij` over the common rows and columns of `a` and `b`.
pub(crate) fn frobenius(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> f64 {
    let (rows, cols) = (a.nrows().min(b.nrows()), a.ncols().min(b.ncols()));
    (0..cols)
        .map(|c| {
            let (x, y) = (a.col(c).subrows(0, rows), b.col(c).subrows(0, rows));
            match (x.try_as_col_major(), y.try_as_col_major()) {
                (Some(x), Some(y)) => crate::linalg::dot(x.as_slice(), y.as_slice()),
                _ => (0..rows).map(|r| x[r] * y[r]).sum::<f64>(),
            }
        })
        .sum()
}

/// The box of a hyperparameter from natural bounds, in its coordinate.
pub(crate) fn coord_box(h: &Hyper, lo: f64, hi: f64) -> (f64, f64) {
    (h.transform.coord(lo), h.transform.coord(hi))
}

/// The box of a hyperparameter by its kind: scales, rates and correlations
/// take the search's shared ranges.
pub(crate) fn shared_box(h: &Hyper, ctx: &SearchContext) -> ((f64, f64), RangeKind) {
    use super::coords::Transform;
    let (lo, hi, kind) = match h.transform {
        Transform::Log => (ctx.scale.0, ctx.scale.1, RangeKind::Scale),
        Transform::Logit => (ctx.rate.0, ctx.rate.1, RangeKind::Rate),
        Transform::Atanh => (ctx.correlation.0, ctx.correlation.1, RangeKind::Correlation),
        Transform::LogitAngle => (0.005, std::f64::consts::PI - 0.005, RangeKind::Own),
    };
    (coord_box(h, lo, hi), kind)
}

/// One template over the shared ranges (families without discrete choices),
/// or none when the search does not ask for `family`.
pub(crate) fn grid_template<F: Family>(family: &F, start: F::Params, ctx: &SearchContext) -> Vec<SearchTemplate> {
    if !ctx.searches(F::Params::NAME) {
        return vec![];
    }
    let hypers = Family::hyperparameters(family, &start);
    let (bounds, kinds) = hypers.iter().map(|h| shared_box(h, ctx)).unzip();
    let kernel = start.into_spec();
    vec![SearchTemplate { fixed: vec![None; hypers.len()], kernel, bounds, kinds, origin: "grid".into(), exploratory: false }]
}

/// `(name, formatted value)` cells of the hyperparameters' natural values.
pub(crate) fn value_cells(hypers: &[Hyper]) -> Vec<(String, String)> {
    hypers.iter().map(|h| (h.name.clone(), crate::text::fmt(h.value))).collect()
}
