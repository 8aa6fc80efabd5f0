//! The search space (TOML, `--space`). Every part has a default.
//!
//! Scale ranges (`lambda / gamma`, `alpha / gamma`) are given in normalised
//! units by default: the ratio times the squared rms of a typical regressor
//! column, so that the defaults fit any plant gain. `units = "user"` takes
//! them literally.
use crate::basis::Nonlinear;
use crate::error::{KilcError, Result};
use crate::evidence::bank::{Noise, Objective};
pub use crate::evidence::criteria::Criterion;
use crate::kernel::{family_by_name, family_names, ObfSearch, FAMILIES};
use serde::Deserialize;

pub use super::space_forms::{GammaSpec, NonlinearSets};
pub use crate::range::Range;

/// How many templates a search context gives, counted without building a sum's product.
fn template_count(ctx: &crate::kernel::SearchContext) -> usize {
    let of = |name: &str| -> usize {
        let Some(f) = family_by_name(name) else { return 0 };
        let only = [name.to_string()];
        let sub = crate::kernel::SearchContext { families: &only, ..ctx.clone() };
        let all = f.search_templates(&sub);
        match all.iter().filter(|t| !t.exploratory).count() {
            0 => all.len(),
            n => n,
        }
    };
    let single: usize = FAMILIES.iter().filter(|f| f.name() != "sum").map(|f| f.search_templates(ctx).len()).sum();
    ctx.requested_sums().iter().fold(single, |acc, combo| acc.saturating_add(combo.iter().fold(1usize, |p, t| p.saturating_mul(of(t)))))
}

/// Largest `points` (stage-1 points per template and structure).
pub const MAX_POINTS: usize = crate::limits::MAX_DESIGN_POINTS;
/// Largest `refine` (stage-2 refinements).
pub const MAX_REFINE: usize = 64;
/// Largest `iterations` per refinement.
pub const MAX_ITERATIONS: u64 = 10_000;
/// Largest FIR order in `n_ac` / `n_c`.
pub const MAX_ORDER: usize = crate::limits::MAX_FIR_ORDER;
/// Most entries in a list of a space file (`n_ac`, `n_c`, `families`, `sums`;
/// the `[obf]` table's lists have their own bound, [`crate::kernel::ObfSearch::check_counts`]).
pub const MAX_LIST: usize = 64;
/// Most terms in a searched sum (a sum's templates are the product of its terms').
pub const MAX_SEARCH_TERMS: usize = 4;
/// Most stage-1 evaluations a space may ask for (templates x structures x points).
pub const MAX_STAGE1: usize = 4_000_000;

/// Units of the scale ranges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ScaleUnits {
    /// Ratios in normalised units (default).
    #[default]
    Normalised,
    /// Ratios in the user's units.
    User,
}

/// The search space of the tuner (the `--space` file, docs/formats.md).
///
/// Every key has a default; a file names only what it changes, and a bad
/// value is reported with its file and line:
///
/// ```
/// use kilc::SearchSpace;
///
/// # fn main() -> kilc::Result<()> {
/// let space = SearchSpace::from_toml_str("families = [\"dc\"]\nn_ac = [10, 20]\nn_c = [40, 80]\n", "space.toml")?;
/// assert_eq!((space.max_n_ac(), space.max_n_c()), (20, 80));
/// assert_eq!(space.points, SearchSpace::default().points);
/// let err = SearchSpace::from_toml_str("refine = 4\npoints = \"many\"\n", "space.toml").unwrap_err();
/// assert!(err.to_string().starts_with("space.toml:2:"), "{err}");
/// # Ok(()) }
/// ```
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SearchSpace {
    /// Kernel families to try.
    #[serde(default = "default_families")]
    pub families: Vec<String>,
    /// Anti-causal FIR orders to try (absent: `[50, 100]`, grown or shrunk at an edge).
    #[serde(default, rename = "n_ac")]
    pub n_ac_given: Option<Vec<usize>>,
    /// Causal FIR orders to try (absent: `[50, 100]`, grown or shrunk at an edge).
    #[serde(default, rename = "n_c")]
    pub n_c_given: Option<Vec<usize>>,
    /// Nonlinear columns: one set (`["coulomb"]`, in theta order) or several
    /// (`[["coulomb"], ["coulomb", "velocity"]]`), one search per set, the
    /// criterion choosing among them.
    #[serde(default = "default_nonlinear")]
    pub nonlinear: NonlinearSets,
    /// Stage-1 quasi-random points per family and structure.
    #[serde(default = "default_points")]
    pub points: usize,
    /// Stage-2 refinements: this many distinct best candidates.
    #[serde(default = "default_refine")]
    pub refine: usize,
    /// Iterations per refinement.
    #[serde(default = "default_iterations")]
    pub iterations: u64,
    /// Units of `scale` and `alpha`.
    #[serde(default)]
    pub units: ScaleUnits,
    /// Range of `lambda / gamma` (absent: the default, widened at an edge).
    #[serde(default, rename = "scale")]
    pub scale_given: Option<Range>,
    /// Range of `alpha / gamma` (absent: the default, widened at an edge).
    #[serde(default, rename = "alpha")]
    pub alpha_given: Option<Range>,
    /// Range of the decay rates `beta` (both sides), inside (0, 1).
    #[serde(default, rename = "beta")]
    pub beta_given: Option<Range>,
    /// Range of the DC correlation `rho`, inside (-1, 1).
    #[serde(default, rename = "rho")]
    pub rho_given: Option<Range>,
    /// The noise variance: absent (profiled, the default), a number (known
    /// sensor noise: the evidence at that `gamma`), or `{ min, max }` (profiled
    /// within the bounds).
    #[serde(default)]
    pub gamma: Option<GammaSpec>,
    /// Push optima on an edge of a default range (and FIR orders at the end of
    /// the default lists) outwards while the evidence improves (default true).
    #[serde(default = "yes")]
    pub expand: bool,
    /// How the FIR structure is chosen where the orders are free: the order
    /// line searches (`lines`, the default) or the structure map (`map`,
    /// `super::map`; TC, DC and the ridge, the evidence only).
    #[serde(default)]
    pub structure: StructureSearch,
    /// Most evidence evaluations of the whole search (default 400,000: a safety
    /// net, the search normally ends by its own rules far below it). A budget
    /// counts evaluations, never seconds, so the answer does not depend on the
    /// machine's speed or load.
    #[serde(default = "default_max_evaluations")]
    pub max_evaluations: usize,
    /// The old wall-clock budget: refused with a message naming `max_evaluations`.
    #[serde(default)]
    pub expand_budget_s: Option<f64>,
    /// Kernel sums to try, each a list of families (`[[obf, tc]]`); absent:
    /// the families' default sum ([`crate::kernel::default_sum`]) whenever
    /// all its terms are searched; `[]`: none.
    #[serde(default)]
    pub sums: Option<Vec<Vec<String>>>,
    /// OBF pole choices.
    #[serde(default)]
    pub obf: ObfSearch,
    /// What the search maximises: `"evidence"` (default), `"gcv"`, `"sure"`
    /// or `"trial-cv"` (minimised; trial CV needs two or more trials; see
    /// docs/criteria.md).
    #[serde(default)]
    pub criterion: Criterion,
    /// SURE's fixed noise variance `sigma^2` (units of `gamma`); absent: the
    /// `gamma` of the evidence optimum, found first in the same run.
    #[serde(default)]
    pub noise_variance: Option<f64>,
}

fn default_families() -> Vec<String> {
    FAMILIES.iter().filter(|f| f.searched_by_default()).map(|f| f.name().to_string()).collect()
}
/// Default FIR orders.
pub const DEFAULT_ORDERS: [usize; 2] = [50, 100];
/// Default range of the scales `lambda / gamma`, `alpha / gamma` (normalised units).
pub const DEFAULT_SCALE: Range = Range::new(1e-6, 1e18);
/// Default range of the decay rates.
pub const DEFAULT_BETA: Range = Range::new(0.05, 1.0 - 1e-4);
/// Default range of the correlations.
pub const DEFAULT_RHO: Range = Range::new(-0.99, 0.99);

fn yes() -> bool {
    true
}
fn default_max_evaluations() -> usize {
    400_000
}
fn default_nonlinear() -> NonlinearSets {
    NonlinearSets::one(vec![Nonlinear::Coulomb])
}

fn default_points() -> usize {
    256
}
fn default_refine() -> usize {
    4
}
fn default_iterations() -> u64 {
    40
}
/// How the structure search chooses the FIR orders (the space key `structure`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StructureSearch {
    /// Integer line searches along `n_ac`, `n_c` and the order limit (`super::orders`).
    #[default]
    Lines,
    /// The structure map (`super::map`): screened lattice, profiles, continuation, pooled rounds.
    Map,
}

impl Default for SearchSpace {
    fn default() -> Self {
        toml::from_str("").unwrap_or_else(|_| unreachable!("all fields have defaults"))
    }
}

impl SearchSpace {
    /// Parse TOML text (`origin` names the file) and validate.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self> {
        let s: SearchSpace = crate::io::parse_toml(text, origin)?;
        s.validate().map_err(|e| e.at(origin))?;
        Ok(s)
    }

    /// A space from a JSON value in the TOML's structure (a Python dict): the
    /// TOML text of the value, parsed by [`SearchSpace::from_toml_str`], with
    /// errors at the field they concern (`origin: stage1.points`).
    pub fn from_json_value(value: &serde_json::Value, origin: &str) -> Result<Self> {
        let value = toml::Value::try_from(value).map_err(|e| KilcError::input(origin, e.to_string()))?;
        let text = toml::to_string(&value).map_err(|e| KilcError::input(origin, e.to_string()))?;
        let paths = crate::field_paths::toml_lines(&text);
        Self::from_toml_str(&text, origin).map_err(|e| crate::field_paths::relocate(e, origin, &paths))
    }

    /// Check everything that the types cannot, before any work. Errors name the field.
    pub fn validate(&self) -> Result<()> {
        if self.families.is_empty() {
            return Err(KilcError::input("families", "no kernel family to search"));
        }
        for (i, f) in self.families.iter().enumerate() {
            if family_by_name(f).is_none() {
                return Err(KilcError::input(
                    format!("families[{i}]"),
                    format!("unknown family '{f}' (known: {})", family_names().join(", ")),
                ));
            }
        }
        for (i, set) in self.nonlinear.sets.iter().enumerate() {
            if let Some(n) = set.iter().enumerate().find_map(|(j, n)| set[..j].contains(n).then_some(n)) {
                let at = if self.nonlinear.is_choice() { format!("nonlinear[{i}]") } else { "nonlinear".into() };
                return Err(KilcError::input(at, format!("lists '{}' twice", n.name())));
            }
            if self.nonlinear.sets[..i].contains(set) {
                return Err(KilcError::input(format!("nonlinear[{i}]"), "repeats an earlier set"));
            }
        }
        if self.nonlinear.sets.len() > MAX_LIST {
            return Err(KilcError::input("nonlinear", format!("has {} sets, more than the limit {MAX_LIST}", self.nonlinear.sets.len())));
        }
        if self.n_ac().is_empty() {
            return Err(KilcError::input("n_ac", "empty list"));
        }
        if self.n_c().is_empty() {
            return Err(KilcError::input("n_c", "empty list"));
        }
        if self.points == 0 {
            return Err(KilcError::input("points", "must be at least 1"));
        }
        self.check_counts()?;
        self.scale().check("scale", 0.0, f64::INFINITY, true)?;
        self.alpha().check("alpha", 0.0, f64::INFINITY, true)?;
        self.beta().check("beta", 0.0, 1.0, true)?;
        self.rho().check("rho", -1.0, 1.0, true)?;
        match self.gamma {
            Some(GammaSpec::Fixed(g)) if !(g.is_finite() && g > 0.0) => {
                return Err(KilcError::input("gamma", format!("a known noise variance must be positive and finite, got {g}")));
            }
            Some(GammaSpec::Bounded(r)) => r.check("gamma", 0.0, f64::INFINITY, true)?,
            _ => {}
        }
        if let Some(s2) = self.noise_variance {
            if !(s2.is_finite() && s2 > 0.0) {
                return Err(KilcError::input("noise_variance", format!("must be positive and finite, got {s2}")));
            }
            if !self.rule().takes_noise_variance() {
                return Err(KilcError::input(
                    "noise_variance",
                    format!("is SURE's noise variance; criterion is \"{}\"", self.criterion.name()),
                ));
            }
        }
        if self.gamma.is_some() && !self.rule().takes_gamma() {
            return Err(KilcError::input(
                "gamma",
                format!("is the evidence's noise model; criterion \"{}\" fixes only the ratios K / gamma (SURE's noise variance is noise_variance)", self.criterion.name()),
            ));
        }
        if self.expand_budget_s.is_some() {
            return Err(KilcError::input(
                "expand_budget_s",
                "a time budget made the answer depend on the machine's speed; use max_evaluations (a count of evidence evaluations) instead",
            ));
        }
        if self.max_evaluations < 1000 {
            return Err(KilcError::input("max_evaluations", format!("must be at least 1000, got {}", self.max_evaluations)));
        }
        let ctx = search_context(self, &[], 1.0, 0);
        for f in FAMILIES {
            f.check_space(&ctx)?;
        }
        let templates = template_count(&ctx);
        let work = templates.saturating_mul(self.n_ac().len() * self.n_c().len()).saturating_mul(self.points);
        if work > MAX_STAGE1 {
            return Err(KilcError::input(
                "points",
                format!(
                    "the space asks for {work} stage-1 evaluations ({templates} templates x {} structures x {} points), more than the limit {MAX_STAGE1}: lower points or shorten the lists",
                    self.n_ac().len() * self.n_c().len(),
                    self.points
                ),
            ));
        }
        Ok(())
    }

    /// Bounds on every count and list of the file, each error giving the limit.
    fn check_counts(&self) -> Result<()> {
        let over = |field: &str, got: u64, max: u64| -> Result<()> {
            if got > max {
                return Err(KilcError::input(field, format!("{got} is more than the limit {max}")));
            }
            Ok(())
        };
        over("points", self.points as u64, MAX_POINTS as u64)?;
        over("refine", self.refine as u64, MAX_REFINE as u64)?;
        over("iterations", self.iterations, MAX_ITERATIONS)?;
        for (name, list) in [("n_ac", self.n_ac()), ("n_c", self.n_c())] {
            if list.len() > MAX_LIST {
                return Err(KilcError::input(name, format!("lists {} orders, more than the limit {MAX_LIST}", list.len())));
            }
            for (i, &v) in list.iter().enumerate() {
                over(&format!("{name}[{i}]"), v as u64, MAX_ORDER as u64)?;
            }
        }
        let lists = [("families", self.families.len()), ("sums", self.sums.as_ref().map_or(0, Vec::len))];
        for (name, len) in lists {
            if len > MAX_LIST {
                return Err(KilcError::input(name, format!("has {len} entries, more than the limit {MAX_LIST}")));
            }
        }
        for (i, sum) in self.sums.iter().flatten().enumerate() {
            if sum.len() > MAX_SEARCH_TERMS {
                return Err(KilcError::input(
                    format!("sums[{i}]"),
                    format!("has {} terms, more than the limit {MAX_SEARCH_TERMS} for a searched sum", sum.len()),
                ));
            }
        }
        // The family's own table bounds itself.
        self.obf.check_counts()
    }

    /// Check the FIR orders against the record length N.
    pub fn check_length(&self, n: usize) -> Result<()> {
        let (a, c) = (self.max_n_ac(), self.max_n_c());
        if a + c >= n {
            return Err(KilcError::input("n_ac", format!("largest structure n_ac + n_c = {} must be smaller than N = {n}", a + c)));
        }
        Ok(())
    }

    /// Largest anti-causal order.
    pub fn max_n_ac(&self) -> usize {
        self.n_ac().iter().copied().max().unwrap_or(0)
    }

    /// Largest causal order.
    pub fn max_n_c(&self) -> usize {
        self.n_c().iter().copied().max().unwrap_or(0)
    }

    /// Anti-causal orders to try.
    pub fn n_ac(&self) -> Vec<usize> {
        self.n_ac_given.clone().unwrap_or_else(|| DEFAULT_ORDERS.to_vec())
    }

    /// Causal orders to try.
    pub fn n_c(&self) -> Vec<usize> {
        self.n_c_given.clone().unwrap_or_else(|| DEFAULT_ORDERS.to_vec())
    }

    /// Range of `lambda / gamma`.
    pub fn scale(&self) -> Range {
        self.scale_given.unwrap_or(DEFAULT_SCALE)
    }

    /// Range of `alpha / gamma`.
    pub fn alpha(&self) -> Range {
        self.alpha_given.unwrap_or(DEFAULT_SCALE)
    }

    /// Range of the decay rates.
    pub fn beta(&self) -> Range {
        self.beta_given.unwrap_or(DEFAULT_BETA)
    }

    /// Range of the correlations.
    pub fn rho(&self) -> Range {
        self.rho_given.unwrap_or(DEFAULT_RHO)
    }

    /// The noise model of the evidence.
    pub fn noise(&self) -> Noise {
        match self.gamma {
            None => Noise::Profiled,
            Some(GammaSpec::Fixed(g)) => Noise::Fixed(g),
            Some(GammaSpec::Bounded(r)) => Noise::Bounded { min: r.min, max: r.max },
        }
    }

    /// What the evaluations score: the evidence under [`Self::noise`], or the
    /// space's criterion; SURE's `sigma^2` is `noise_variance`, else
    /// `sure_sigma2` (the tuner passes the evidence optimum's `gamma`).
    pub fn objective(&self, sure_sigma2: Option<f64>) -> Result<Objective> {
        self.rule().objective(self.noise(), self.noise_variance.or(sure_sigma2))
    }

    /// The rule of the space's criterion.
    pub fn rule(&self) -> &'static dyn crate::evidence::criterion::Rule {
        crate::evidence::criterion::rule(self.criterion)
    }
}

/// The search context of a space (scale ranges converted with `scale_ref`).
pub fn search_context<'a>(space: &'a SearchSpace, zeros: &'a [faer::c64], scale_ref: f64, seed: u64) -> crate::kernel::SearchContext<'a> {
    let (slo, shi) = match space.units {
        ScaleUnits::Normalised => (space.scale().min / (scale_ref * scale_ref), space.scale().max / (scale_ref * scale_ref)),
        ScaleUnits::User => (space.scale().min, space.scale().max),
    };
    crate::kernel::SearchContext {
        families: &space.families,
        sums: space.sums.as_deref(),
        scale: (slo, shi),
        rate: (space.beta().min, space.beta().max),
        correlation: (space.rho().min, space.rho().max),
        obf: &space.obf,
        zeros,
        seed,
    }
}
