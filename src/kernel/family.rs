//! The boundary of a kernel family: everything about one family behind one trait.
//!
//! A family owns its configuration fields (validated by [`KernelFamily::kernel`]),
//! its continuous hyperparameters in the one unconstrained parametrisation of
//! [`super::coords`], its factor and the exact factor derivatives in those
//! coordinates, a closed-form factor description for the GPU where it has one,
//! its columns in `candidates.csv`, its landscape axes and its search templates.
//! Code outside `src/kernel/` reaches families only through this trait and the
//! registry in [`super::spec`].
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

/// One kernel family. Implementations are unit structs listed in the registry.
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
    /// gradient `g`. The default forms the derivatives; families with a
    /// closed-form factor visit its entries instead (no `n x n` matrices).
    fn contract_derivatives(&self, spec: &KernelSpec, layout: FirLayout, g: MatRef<'_, f64>) -> Result<Vec<f64>> {
        let (_, dws) = self.factor_derivatives(spec, layout)?;
        Ok(dws.iter().map(|d| frobenius(g, d.as_ref())).collect())
    }

    /// Natural values (order of [`Self::hyperparameters`] of `container`, a
    /// specification of this family whose structure is kept) at which this
    /// family's kernel equals `inner`'s, or approaches it as a limit (a rate
    /// at [`NEAR_ONE`], another term's scale at [`NEAR_ZERO`]); `None` when
    /// this family does not contain `inner`. The tuner refines a nested
    /// family's optimum as a point of every family that contains it, so that
    /// the larger family's answer is never below the nested one's.
    fn nested_values(&self, _container: &KernelSpec, _inner: &KernelSpec) -> Option<Vec<f64>> {
        None
    }

    /// A closed-form factor description for the GPU, where the family has one.
    fn closed_form(&self, _spec: &KernelSpec) -> Option<ClosedForm> {
        None
    }

    /// The derivatives of [`Self::closed_form`]'s numbers with respect to each
    /// coordinate of [`Self::hyperparameters`] (one [`ClosedForm`] per
    /// coordinate): the chain rule that turns the GPU's contractions of
    /// `d log p / dW` in those numbers into the gradient.
    fn closed_form_jacobian(&self, _spec: &KernelSpec) -> Option<Vec<ClosedForm>> {
        None
    }

    /// A short label of the specification for tables (`tc`; `obf+tc` for a sum).
    fn label(&self, _spec: &KernelSpec) -> String {
        self.name().to_string()
    }

    /// The `candidates.csv` columns this family fills, in order.
    fn columns(&self) -> &'static [&'static str];

    /// `(column, value)` cells of the specification for `candidates.csv`.
    fn cells(&self, spec: &KernelSpec) -> Vec<(String, String)>;

    /// Natural names of the two hyperparameters the landscape figure shows.
    fn landscape_axes(&self, spec: &KernelSpec) -> (String, String);

    /// A point worth marking on a landscape over `(x, y)` (natural values and a label).
    fn reference_point(&self, _x: &str, _y: &str) -> Option<(f64, f64, &'static str)> {
        None
    }

    /// Whether the default search space searches this family (composites such as sums are asked for explicitly).
    fn searched_by_default(&self) -> bool {
        true
    }

    /// Check the family's part of a search space before any work.
    fn check_space(&self, _ctx: &SearchContext) -> Result<()> {
        Ok(())
    }

    /// The family's templates for a search (empty when the search does not ask for it).
    fn search_templates(&self, ctx: &SearchContext) -> Vec<SearchTemplate>;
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
                (Some(x), Some(y)) => crate::evidence::sqrt::dot(x.as_slice(), y.as_slice()),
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
pub(crate) fn grid_template(family: &dyn KernelFamily, start: KernelSpec, ctx: &SearchContext) -> Vec<SearchTemplate> {
    if !ctx.searches(family.name()) {
        return vec![];
    }
    let hypers = family.hyperparameters(&start);
    let (bounds, kinds) = hypers.iter().map(|h| shared_box(h, ctx)).unzip();
    vec![SearchTemplate { fixed: vec![None; hypers.len()], kernel: start, bounds, kinds, origin: "grid".into(), exploratory: false }]
}

/// `(name, formatted value)` cells of the hyperparameters' natural values.
pub(crate) fn value_cells(hypers: &[Hyper]) -> Vec<(String, String)> {
    hypers.iter().map(|h| (h.name.clone(), crate::data::fmt(h.value))).collect()
}

/// An error for a specification handed to the wrong family (a programming error).
pub(crate) fn wrong_family(family: &str, spec: &KernelSpec) -> crate::error::KilcError {
    crate::error::KilcError::numerical("kernel", format!("family '{family}' was given a '{}' specification", spec.family()))
}
