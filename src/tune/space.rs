//! The search space (TOML, `--space`). Every part has a default.
//!
//! Scale ranges (`lambda / gamma`, `alpha / gamma`) are given in normalised
//! units by default: the ratio times the squared rms of a typical regressor
//! column, so that the defaults fit any plant gain. `units = "user"` takes
//! them literally.
use crate::basis::Nonlinear;
use crate::error::{KilcError, Result};
use serde::Deserialize;

/// A closed range `[min, max]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Range {
    /// Lower end.
    pub min: f64,
    /// Upper end.
    pub max: f64,
}

impl Range {
    const fn new(min: f64, max: f64) -> Self {
        Range { min, max }
    }
    fn check(&self, field: &str, lo: f64, hi: f64, open: bool) -> Result<()> {
        let inside = |v: f64| if open { v > lo && v < hi } else { v >= lo && v <= hi };
        if !(self.min.is_finite() && self.max.is_finite()) || self.min > self.max {
            return Err(KilcError::input(field, format!("empty or invalid range [{}, {}]", self.min, self.max)));
        }
        if !inside(self.min) || !inside(self.max) {
            let (a, b) = if open { ("(", ")") } else { ("[", "]") };
            return Err(KilcError::input(field, format!("range [{}, {}] must lie in {a}{lo}, {hi}{b}", self.min, self.max)));
        }
        Ok(())
    }
}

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

/// OBF pole choices.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObfSpace {
    /// Seed the poles from the model's zeros (stable causal, unstable anti-causal as 1/z).
    #[serde(default = "yes")]
    pub model_zeros: bool,
    /// Extra pole sets drawn at random (real poles, each side `random_poles` of them).
    #[serde(default = "default_random_sets")]
    pub random_sets: usize,
    /// Poles per side in a random set.
    #[serde(default = "default_random_poles")]
    pub random_poles: usize,
    /// Explicit causal poles `[re, im]` (both conjugates for complex ones).
    #[serde(default)]
    pub causal_poles: Vec<[f64; 2]>,
    /// Explicit anti-causal poles.
    #[serde(default)]
    pub anticausal_poles: Vec<[f64; 2]>,
    /// Functions per side to try (cycling through the poles).
    #[serde(default = "default_functions")]
    pub functions: Vec<usize>,
    /// Weight decay range.
    #[serde(default = "default_decay")]
    pub decay: Range,
}

fn yes() -> bool {
    true
}
fn default_random_sets() -> usize {
    2
}
fn default_random_poles() -> usize {
    2
}
fn default_functions() -> Vec<usize> {
    vec![2, 4, 8]
}
fn default_decay() -> Range {
    Range::new(0.3, 1.0)
}

impl Default for ObfSpace {
    fn default() -> Self {
        ObfSpace {
            model_zeros: true,
            random_sets: default_random_sets(),
            random_poles: default_random_poles(),
            causal_poles: vec![],
            anticausal_poles: vec![],
            functions: default_functions(),
            decay: default_decay(),
        }
    }
}

/// The search space of the tuner.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SearchSpace {
    /// Kernel families to try.
    #[serde(default = "default_families")]
    pub families: Vec<String>,
    /// Anti-causal FIR orders to try.
    #[serde(default = "default_orders")]
    pub n_ac: Vec<usize>,
    /// Causal FIR orders to try.
    #[serde(default = "default_orders")]
    pub n_c: Vec<usize>,
    /// Nonlinear columns (one set, in theta order).
    #[serde(default = "default_nonlinear")]
    pub nonlinear: Vec<Nonlinear>,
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
    /// Range of `lambda / gamma`.
    #[serde(default = "default_scale")]
    pub scale: Range,
    /// Range of `alpha / gamma`.
    #[serde(default = "default_scale")]
    pub alpha: Range,
    /// Range of the decay rates `beta` (both sides), inside (0, 1).
    #[serde(default = "default_beta")]
    pub beta: Range,
    /// Range of the DC correlation `rho`, inside (-1, 1).
    #[serde(default = "default_rho")]
    pub rho: Range,
    /// OBF pole choices.
    #[serde(default)]
    pub obf: ObfSpace,
}

fn default_families() -> Vec<String> {
    ["tc", "dc", "ss", "obf", "identity"].iter().map(|s| s.to_string()).collect()
}
fn default_orders() -> Vec<usize> {
    vec![50, 100]
}
fn default_nonlinear() -> Vec<Nonlinear> {
    vec![Nonlinear::Coulomb]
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
fn default_scale() -> Range {
    Range::new(1e-2, 1e14)
}
fn default_beta() -> Range {
    Range::new(0.5, 0.999)
}
fn default_rho() -> Range {
    Range::new(-0.95, 0.99)
}

impl Default for SearchSpace {
    fn default() -> Self {
        toml::from_str("").unwrap_or_else(|_| unreachable!("all fields have defaults"))
    }
}

/// The families the tuner knows.
pub const FAMILIES: [&str; 5] = ["tc", "dc", "ss", "obf", "identity"];

impl SearchSpace {
    /// Parse TOML text (`origin` names the file) and validate.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self> {
        let s: SearchSpace = crate::io::parse_toml(text, origin)?;
        s.validate().map_err(|e| e.at(origin))?;
        Ok(s)
    }

    /// Check everything that the types cannot, before any work. Errors name the field.
    pub fn validate(&self) -> Result<()> {
        if self.families.is_empty() {
            return Err(KilcError::input("families", "no kernel family to search"));
        }
        for (i, f) in self.families.iter().enumerate() {
            if !FAMILIES.contains(&f.as_str()) {
                return Err(KilcError::input(format!("families[{i}]"), format!("unknown family '{f}' (known: {})", FAMILIES.join(", "))));
            }
        }
        if self.n_ac.is_empty() {
            return Err(KilcError::input("n_ac", "empty list"));
        }
        if self.n_c.is_empty() {
            return Err(KilcError::input("n_c", "empty list"));
        }
        if self.points == 0 {
            return Err(KilcError::input("points", "must be at least 1"));
        }
        self.scale.check("scale", 0.0, f64::INFINITY, true)?;
        self.alpha.check("alpha", 0.0, f64::INFINITY, true)?;
        self.beta.check("beta", 0.0, 1.0, true)?;
        self.rho.check("rho", -1.0, 1.0, true)?;
        self.obf.decay.check("obf.decay", 0.0, 1.0, false)?;
        if self.obf.decay.min <= 0.0 {
            return Err(KilcError::input("obf.decay", "must be > 0"));
        }
        if self.obf.functions.contains(&0) || self.obf.functions.is_empty() {
            return Err(KilcError::input("obf.functions", "give at least one number of functions, each >= 1"));
        }
        for (name, poles) in [("obf.causal_poles", &self.obf.causal_poles), ("obf.anticausal_poles", &self.obf.anticausal_poles)] {
            for (i, p) in poles.iter().enumerate() {
                if !(p[0].is_finite() && p[1].is_finite()) || p[0].hypot(p[1]) >= 1.0 {
                    return Err(KilcError::input(
                        format!("{name}[{i}]"),
                        format!("pole [{}, {}] must lie strictly inside the unit disk", p[0], p[1]),
                    ));
                }
            }
            // Complex poles need their conjugates, as in a configuration.
            crate::kernel::obf::group_poles(name, poles)?;
        }
        let no_poles = self.obf.causal_poles.is_empty() && self.obf.anticausal_poles.is_empty();
        if self.families.iter().any(|f| f == "obf") && !self.obf.model_zeros && no_poles && self.obf.random_sets == 0 {
            return Err(KilcError::input(
                "obf",
                "family 'obf' has no pole set to try (model_zeros = false, no poles given, random_sets = 0)",
            ));
        }
        if self.obf.random_sets > 0 && self.obf.random_poles == 0 {
            return Err(KilcError::input("obf.random_poles", "must be at least 1 when random_sets > 0"));
        }
        Ok(())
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
        self.n_ac.iter().copied().max().unwrap_or(0)
    }

    /// Largest causal order.
    pub fn max_n_c(&self) -> usize {
        self.n_c.iter().copied().max().unwrap_or(0)
    }
}
