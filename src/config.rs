//! The configuration JSON that `learn` and `evidence` read and `tune` writes.
//!
//! `{"n_ac": 100, "n_c": 100, "nonlinear": ["coulomb"], "kernel": {...},
//! "alpha": 1.0, "gamma": 1e-10}`; no `n_ac`/`n_c` means no FIR columns.
use crate::basis::{Basis, Nonlinear};
use crate::error::{KilcError, Result};
use crate::kernel::{FirLayout, Hyper, KernelSpec, Transform};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A KILC configuration: structure, kernel, nonlinear prior scale and noise level.
///
/// The `--config` file and `best.json` (docs/formats.md); built in code with [`KilcConfig::new`]:
///
/// ```
/// use kilc::basis::{FirLayout, Nonlinear};
/// use kilc::kernel::KernelSpec;
/// use kilc::KilcConfig;
///
/// # fn main() -> kilc::Result<()> {
/// let cfg = KilcConfig::new(Some(FirLayout { n_ac: 20, n_c: 60 }), vec![Nonlinear::Coulomb], KernelSpec::default(), 1e-2, 1e-10);
/// cfg.validate()?;
/// assert_eq!(cfg.basis().n_theta(), 20 + 60 + 1 + 1); // taps -20..=60, then the Coulomb column
/// let again = KilcConfig::from_json_str(&cfg.to_json(), "round trip")?;
/// assert_eq!(again, cfg);
/// // A bad field is named in the error.
/// let err = KilcConfig::from_json_str(r#"{"n_ac": -3}"#, "bad.json").unwrap_err();
/// assert!(err.to_string().contains("bad.json"), "{err}");
/// # Ok(()) }
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KilcConfig {
    /// Anti-causal FIR taps (with `n_c`; both absent: no FIR block).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_ac: Option<usize>,
    /// Causal FIR taps.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_c: Option<usize>,
    /// Nonlinear columns, in theta order after the FIR taps.
    #[serde(default)]
    pub nonlinear: Vec<Nonlinear>,
    /// Prior of the FIR taps.
    pub kernel: KernelSpec,
    /// Prior variance of each nonlinear coefficient.
    #[serde(default = "default_alpha")]
    pub alpha: f64,
    /// Noise variance on `Y` (0: least squares, no evidence).
    pub gamma: f64,
    /// Written by `tune`: log evidence of this configuration on its data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_evidence: Option<f64>,
    /// Written by `tune`: what the search maximised (`evidence`, `gcv`, `sure`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub criterion: Option<Criterion>,
    /// Written by `tune`: the criterion's value here, in its own units (the
    /// log evidence in nats; GCV and SURE in units of `Y^2`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub criterion_value: Option<f64>,
    /// Written by `tune --criterion sure`: the fixed noise variance SURE used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_variance: Option<f64>,
    /// Written by `tune`: number of candidates evaluated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub candidates_evaluated: Option<usize>,
    /// Written by `tune`: wall time of the search in seconds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elapsed_s: Option<f64>,
    /// Written by `tune`: the evidence backend used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backend: Option<String>,
    /// Written by `tune`: arithmetic precision of the backend.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub precision: Option<String>,
    /// Written by `tune`: how sure the search is of its answer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnostics: Option<Diagnostics>,
}

/// What `tune` knows about its answer (the `diagnostics` object of `best.json`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Diagnostics {
    /// Hyperparameters whose optimum lies on (or within a small distance of) a
    /// bound after pushing: name, the bound (natural value) and why it was not pushed.
    pub edges: Vec<Edge>,
    /// FIR orders at the end of the orders tried, with why they were not pushed.
    pub structure_edges: Vec<String>,
    /// Euclidean norm of the gradient of the log evidence in the search coordinates.
    pub gradient_norm: f64,
    /// Whether the negative Hessian of the log evidence at the optimum is positive definite.
    pub hessian_positive_definite: Option<bool>,
    /// The distinct local optima stage 2 reached, best first.
    pub local_optima: Vec<LocalOptimum>,
    /// Every searched kernel's optimum at the answer's structure, best first
    /// (nested families refined inside the families that contain them).
    #[serde(default)]
    pub families_at_answer: Vec<LocalOptimum>,
    /// Independent starts whose refinement reached the answer (within
    /// 0.01 nats): the search's stopping rule asks for three.
    #[serde(default)]
    pub starts_reaching_answer: usize,
    /// The stopping rule's estimate (Good–Turing) of the chance that one more
    /// start would end in a basin no start reached.
    #[serde(default)]
    pub unseen_basin_chance: f64,
    /// Independent starts made since the answer last improved, none of which
    /// ended above it: with exchangeable starts the chance that one more
    /// would is `1 / (n + 1)`; the rule accepts below 0.05.
    #[serde(default)]
    pub starts_since_answer: usize,
    /// The FIR structures `[n_ac, n_c]` evaluated.
    pub structures: Vec<[usize; 2]>,
    /// Every other family and structure whose refined optimum lies within
    /// 2 nats of the answer, best first: how sharp the choice is.
    #[serde(default)]
    pub runners_up: Vec<LocalOptimum>,
    /// What the structure map covered, where it applied (the evidence with
    /// a closed-form kernel: TC, DC, the ridge).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub structure_map: Option<MapSummary>,
    /// Every set's optimum, best first, where the space listed several sets
    /// of nonlinear columns.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub nonlinear_sets: Vec<SetOptimum>,
    /// Ranges widened by pushing (`beta_c: [0.05, 0.9999] -> [0.05, 0.99999]`).
    pub widened: Vec<String>,
    /// One line per problem (empty when the answer is an interior, converged optimum).
    pub warnings: Vec<String>,
}

/// What the structure map of `tune` covered (`diagnostics.structure_map`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapSummary {
    /// Structures whose evidence was screened at fixed hyperparameters.
    pub screened: usize,
    /// Structures profiled (refined over the hyperparameters).
    pub profiled: usize,
    /// Lines of the plane screened.
    pub lines: usize,
    /// The screening margin (nats): structures screened within it of the best were profiled.
    pub margin: f64,
}

/// The optimum of one set of nonlinear columns (a space listing several).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetOptimum {
    /// The set's columns.
    pub nonlinear: Vec<Nonlinear>,
    /// Kernel label of the set's answer.
    pub family: String,
    /// FIR structure `[n_ac, n_c]` of the set's answer.
    pub structure: [usize; 2],
    /// The search's score there (the log evidence unless another criterion was searched).
    pub score: f64,
}

/// A hyperparameter on an edge of its search range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Edge {
    /// The hyperparameter (`beta_c`, `tc.lambda_c`, `alpha`).
    pub name: String,
    /// The natural value of the bound it sits on (scales in the user's units).
    pub bound: f64,
    /// `user range`, `push limit` or `evaluation budget (max_evaluations)`.
    pub reason: String,
}

/// One local optimum of stage 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalOptimum {
    /// Kernel label.
    pub family: String,
    /// FIR structure `[n_ac, n_c]`.
    pub structure: [usize; 2],
    /// The search's score there: the log evidence, or the criterion's score
    /// on the same log-likelihood scale (`criterion` of the configuration).
    #[serde(alias = "log_evidence")]
    pub score: f64,
}

fn default_alpha() -> f64 {
    1.0
}

impl KilcConfig {
    /// A configuration without tuner annotations.
    pub fn new(fir: Option<FirLayout>, nonlinear: Vec<Nonlinear>, kernel: KernelSpec, alpha: f64, gamma: f64) -> Self {
        KilcConfig {
            n_ac: fir.map(|l| l.n_ac),
            n_c: fir.map(|l| l.n_c),
            nonlinear,
            kernel,
            alpha,
            gamma,
            log_evidence: None,
            criterion: None,
            criterion_value: None,
            noise_variance: None,
            candidates_evaluated: None,
            elapsed_s: None,
            backend: None,
            precision: None,
            diagnostics: None,
        }
    }

    /// Parse JSON text; `origin` names the file in errors.
    pub fn from_json_str(text: &str, origin: &str) -> Result<Self> {
        crate::io::json_file(text, origin)
    }

    /// [`KilcConfig::from_json_str`] of JSON text written one key or value per
    /// line, with the field path of each line (`paths`): an error is reported at
    /// its field (`origin: kernel.lambda_x`) instead of a line and column.
    pub fn from_json_lines(text: &str, origin: &str, paths: &[String]) -> Result<Self> {
        Self::from_json_str(text, origin).map_err(|e| crate::field_paths::relocate(e, origin, paths))
    }

    /// Read and parse a configuration file.
    pub fn load(path: &Path) -> Result<Self> {
        crate::io::load_json(path)
    }

    /// The FIR layout, if any.
    pub fn fir(&self) -> Option<FirLayout> {
        match (self.n_ac, self.n_c) {
            (Some(n_ac), Some(n_c)) => Some(FirLayout { n_ac, n_c }),
            _ => None,
        }
    }

    /// The basis described by this configuration.
    pub fn basis(&self) -> Basis {
        Basis { fir: self.fir(), nonlinear: self.nonlinear.clone() }
    }

    /// Check values that the types cannot express. Errors name the field.
    pub fn validate(&self) -> Result<()> {
        if self.n_ac.is_some() != self.n_c.is_some() {
            return Err(KilcError::input("n_ac", "n_ac and n_c must be given together (or both omitted for no FIR block)"));
        }
        // Bounded before any count is added or allocated (n_ac + n_c + 1 must not wrap).
        for (name, v) in [("n_ac", self.n_ac), ("n_c", self.n_c)] {
            if let Some(v) = v.filter(|&v| v > crate::limits::MAX_FIR_ORDER) {
                return Err(KilcError::input(name, format!("{v} is more than the limit of {} FIR taps", crate::limits::MAX_FIR_ORDER)));
            }
        }
        if !(self.gamma.is_finite() && self.gamma >= 0.0) {
            return Err(KilcError::input("gamma", format!("must be finite and >= 0, got {}", self.gamma)));
        }
        if !(self.alpha.is_finite() && self.alpha > 0.0) {
            return Err(KilcError::input("alpha", format!("must be finite and > 0, got {}", self.alpha)));
        }
        let mut seen = Vec::new();
        for (i, nl) in self.nonlinear.iter().enumerate() {
            if seen.contains(nl) {
                return Err(KilcError::input(format!("nonlinear[{i}]"), format!("'{}' is listed twice", nl.name())));
            }
            seen.push(*nl);
        }
        if self.fir().is_none() && self.nonlinear.is_empty() {
            return Err(KilcError::input("nonlinear", "the basis is empty: give n_ac/n_c or nonlinear columns"));
        }
        // An OBF kernel (or sum term) without poles on either side is zero: nothing can be learned.
        let terms: Vec<&crate::kernel::KernelSpec> = match &self.kernel {
            crate::kernel::KernelSpec::Sum(s) => s.terms.iter().collect(),
            k => vec![k],
        };
        for t in terms {
            if let crate::kernel::KernelSpec::Obf(p) = t {
                if p.causal_poles.is_empty() && p.anticausal_poles.is_empty() {
                    return Err(KilcError::input(
                        "kernel",
                        "an obf kernel with empty pole lists on both sides is zero (nothing can be learned): list causal_poles or anticausal_poles",
                    ));
                }
            }
        }
        if let Some(layout) = self.fir() {
            crate::kernel::build(&self.kernel, layout)?;
        } else {
            // Validate the kernel fields even without FIR taps (cheap, 1 tap).
            crate::kernel::build(&self.kernel, FirLayout { n_ac: 0, n_c: 0 })?;
        }
        Ok(())
    }

    /// The continuous hyperparameters: the kernel's (in its coordinate order),
    /// then `alpha` when there are nonlinear columns.
    pub fn hyperparameters(&self) -> Vec<Hyper> {
        let mut h = self.kernel.family_impl().hyperparameters(&self.kernel);
        if !self.nonlinear.is_empty() {
            h.push(Hyper::standard("alpha", Transform::Log, self.alpha));
        }
        h
    }

    /// This configuration with its hyperparameters set to natural `values`
    /// (order of [`Self::hyperparameters`]); structure and `gamma` kept. Not validated.
    pub fn with_values(&self, values: &[f64]) -> KilcConfig {
        let n_kernel = self.kernel.family_impl().hyperparameters(&self.kernel).len();
        let mut c = self.clone();
        c.kernel = self.kernel.family_impl().with_values(&self.kernel, &values[..n_kernel.min(values.len())]);
        if !self.nonlinear.is_empty() {
            c.alpha = values.get(n_kernel).copied().unwrap_or(f64::NAN);
        }
        c
    }

    /// A ratio-form configuration (`gamma = 1`) in the user's units at noise
    /// variance `gamma`: every prior scale (and `alpha`) times `gamma`.
    pub fn scaled(&self, gamma: f64) -> KilcConfig {
        let values: Vec<f64> =
            self.hyperparameters().iter().map(|h| if h.transform.is_scale() { h.value * gamma } else { h.value }).collect();
        let mut c = self.with_values(&values);
        c.alpha = self.alpha * gamma;
        c.gamma = gamma;
        c
    }

    /// Pretty JSON text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

impl crate::io::JsonFile for KilcConfig {
    fn check(&self) -> Result<()> {
        self.validate()
    }
}

/// What the tuner maximises (`criterion` in a search space, `tune
/// --criterion`): the evidence, or a criterion it minimises.
///
/// ```
/// use kilc::Criterion;
/// let c: Criterion = "trial-cv".parse().unwrap();
/// assert_eq!(c, Criterion::TrialCv);
/// assert_eq!(c.name(), "trial-cv");
/// assert!("aic".parse::<Criterion>().unwrap_err().contains("gcv"));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Criterion {
    /// The marginal likelihood (empirical Bayes), the default.
    #[default]
    Evidence,
    /// Generalised cross-validation (needs no noise variance).
    Gcv,
    /// SURE for the output (Mallows' C_p) at a fixed noise variance.
    Sure,
    /// Leave-one-trial-out cross-validation (two or more trials).
    TrialCv,
}

impl Criterion {
    /// Every criterion, in the order of the docs.
    pub const ALL: [Criterion; 4] = [Criterion::Evidence, Criterion::Gcv, Criterion::Sure, Criterion::TrialCv];

    /// The name in a space file and on the command line.
    pub fn name(&self) -> &'static str {
        match self {
            Criterion::Evidence => "evidence",
            Criterion::Gcv => "gcv",
            Criterion::Sure => "sure",
            Criterion::TrialCv => "trial-cv",
        }
    }
}

impl std::str::FromStr for Criterion {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Criterion::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| format!("unknown criterion '{s}' (known: {})", Criterion::ALL.map(|c| c.name()).join(", ")))
    }
}
