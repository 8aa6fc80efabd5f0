//! Candidates of the search: a template (kernel structure, FIR structure,
//! nonlinear columns) and a point in its unconstrained coordinates.
//!
//! The coordinates are those of the kernel family ([`crate::kernel::coords`]),
//! then `log alpha`. Scales are searched as ratios to the noise variance
//! (`lambda / gamma`, `alpha / gamma`): the overall scale is profiled out
//! analytically (`gamma* = Y^T Sigma_1^-1 Y / N`), which removes one dimension.
use crate::basis::Nonlinear;
use crate::config::KilcConfig;
pub use crate::kernel::Transform;
use crate::kernel::{FirLayout, KernelSpec, RangeKind};

/// One continuous hyperparameter: name, transform and box in coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamDef {
    /// Natural name (`lambda_c`, `beta_ac`, `pole_c0`, `tc.beta_c`, `alpha`).
    pub name: String,
    /// Mapping to the natural value.
    pub transform: Transform,
    /// Lower end of the box, in coordinates.
    pub lo: f64,
    /// Upper end of the box, in coordinates.
    pub hi: f64,
    /// The search-space range the box comes from.
    pub kind: RangeKind,
    /// Where designs draw their points (coordinates), when narrower than the
    /// box the refinements move in (see [`super::limits::open`]).
    pub design: Option<(f64, f64)>,
}

impl ParamDef {
    /// A parameter whose box is given by natural values.
    pub fn new(name: &str, transform: Transform, lo: f64, hi: f64) -> Self {
        ParamDef { name: name.into(), transform, lo: transform.coord(lo), hi: transform.coord(hi), kind: RangeKind::Own, design: None }
    }

    /// The box designs draw from (coordinates, low end first).
    pub fn design_box(&self) -> (f64, f64) {
        let (lo, hi) = self.design.unwrap_or((self.lo, self.hi));
        (lo.min(hi), lo.max(hi))
    }
}

/// The discrete part of a candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Template {
    /// Kernel label (`tc`, `obf+tc` for a sum).
    pub family: String,
    /// The kernel specification whose structure the template keeps.
    pub kernel: KernelSpec,
    /// FIR structure.
    pub layout: FirLayout,
    /// Nonlinear columns.
    pub nonlinear: Vec<Nonlinear>,
    /// Continuous parameters: the kernel's coordinates, then `alpha` when there are nonlinear columns.
    pub params: Vec<ParamDef>,
    /// Where the template came from (`grid`, `model zeros, 4 functions per side`, ...).
    pub origin: String,
}

impl Template {
    /// Natural value of parameter `name` at `x`.
    pub fn value(&self, x: &[f64], name: &str) -> Option<f64> {
        self.params.iter().position(|p| p.name == name).map(|i| self.params[i].transform.value(x[i]))
    }

    /// The configuration at `x` in ratio form (`gamma = 1`, scales are ratios to gamma).
    pub fn ratio_config(&self, x: &[f64]) -> KilcConfig {
        let values: Vec<f64> = self.params.iter().zip(x).map(|(p, &v)| p.transform.value(v)).collect();
        let alpha = if self.nonlinear.is_empty() { 1.0 } else { f64::NAN };
        KilcConfig::new(Some(self.layout), self.nonlinear.clone(), self.kernel.clone(), alpha, 1.0).with_values(&values)
    }

    /// Clamp a point into the box.
    pub fn clamp(&self, x: &[f64]) -> Vec<f64> {
        x.iter().zip(&self.params).map(|(&v, p)| v.clamp(p.lo.min(p.hi), p.lo.max(p.hi))).collect()
    }
}

/// Scale a ratio-form configuration by `gamma` into the user's units.
pub fn scaled_config(ratio: &KilcConfig, gamma: f64) -> KilcConfig {
    ratio.scaled(gamma)
}

/// A point to evaluate: template index and coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Index into the tuner's template list.
    pub template: usize,
    /// Coordinates.
    pub x: Vec<f64>,
    /// The phase that produced it.
    pub stage: Stage,
}

/// The phase of the search that produced a candidate (the `stage` column of `candidates.csv`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    /// A point of the stage-1 quasi-random design.
    Grid,
    /// A warm start's own point.
    Start,
    /// A design point centred on a warm start.
    Warm,
    /// A local refinement (stage 2, multistart).
    Refined,
    /// A refinement of a nested family's optimum in a family that contains it.
    Nested,
    /// A point of the structure search (another FIR structure or a widened box).
    Pushed,
    /// A refinement at the answer's structure (families compared, basins checked).
    Answer,
    /// A finite-difference point of a Hessian.
    Hessian,
    /// A point of the landscape slice.
    Slice,
}

impl Stage {
    /// The word written to `candidates.csv`.
    pub fn word(self) -> &'static str {
        match self {
            Stage::Grid => "grid",
            Stage::Start => "start",
            Stage::Warm => "warm",
            Stage::Refined => "refined",
            Stage::Nested => "nested",
            Stage::Pushed => "pushed",
            Stage::Answer => "answer",
            Stage::Hessian => "hessian",
            Stage::Slice => "slice",
        }
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.word())
    }
}
