//! The experiment file (TOML): model, reference, physical effects, methods.
use crate::config::KilcConfig;
use crate::data::read_table;
use crate::error::{KilcError, Result};
use crate::model::{Model, TrialSettings};
use crate::reference::{self, Segment};
use crate::tune::space::SearchSpace;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Longest reference an experiment may describe by segments (about 2.8 h at 1 ms).
pub const MAX_REFERENCE_SAMPLES: usize = 10_000_000;

/// Metres per inch, for encoder resolutions given in counts per inch.
pub const METRES_PER_INCH: f64 = 0.0254;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawExperiment {
    model: String,
    trials: usize,
    #[serde(default)]
    seed: u64,
    reference: RawReference,
    #[serde(default)]
    simulation: RawSimulation,
    #[serde(rename = "method")]
    methods: Vec<Method>,
    #[serde(default, rename = "mismatch")]
    mismatches: Vec<Mismatch>,
    #[serde(default)]
    tuned: Option<TunedMethod>,
    #[serde(default)]
    transfer: Option<RawTransfer>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTransfer {
    segments: Vec<Segment>,
    #[serde(default = "default_true")]
    lifted: bool,
    #[serde(default)]
    lifted_weight: Option<f64>,
}

fn default_true() -> bool {
    true
}

/// The task-flexibility study: a second reference that learning never sees.
#[derive(Debug, Clone)]
pub struct Transfer {
    /// The new reference (run once with the feedforward learned on the original).
    pub reference: Vec<f64>,
    /// Include lifted ILC (`Psi = I_N`), learned on the original reference, replayed.
    pub lifted: bool,
    /// Weight `rho` of lifted ILC's update `(J^T J + rho I)^-1 J^T`, relative to
    /// `||J||_F^2 / N` (default 1e-6).
    pub lifted_weight: f64,
}

/// A method whose configuration the tuner chooses on the first recorded trial.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TunedMethod {
    /// Name of the method (`kilc-tuned`).
    pub name: String,
    /// Search space (defaults where omitted).
    #[serde(default)]
    pub space: Option<SearchSpace>,
    /// Seed of the design.
    #[serde(default)]
    pub seed: u64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawReference {
    #[serde(default)]
    segments: Vec<Segment>,
    #[serde(default)]
    csv: Option<String>,
    #[serde(default)]
    column: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSimulation {
    #[serde(default)]
    coulomb: f64,
    #[serde(default)]
    counts_per_inch: Option<f64>,
    #[serde(default)]
    noise_std: f64,
    #[serde(default)]
    saturation: Option<f64>,
}

/// A learning method: a name and its KILC configuration.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Method {
    /// Name used in summaries (`ilcbf`, `kilc-paper`, ...).
    pub name: String,
    /// The configuration (same schema as the configuration JSON).
    pub config: KilcConfig,
}

/// A model-mismatch run: the true plant differs from the learning model.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mismatch {
    /// Name of the run.
    pub name: String,
    /// True plant gain relative to the model.
    pub plant_gain: f64,
}

/// A validated experiment.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// The learning model (also the nominal truth).
    pub model: Model,
    /// Number of trials per method.
    pub trials: usize,
    /// Seed of the measurement noise.
    pub seed: u64,
    /// The reference.
    pub reference: Vec<f64>,
    /// Physical effects of the simulation.
    pub settings: TrialSettings,
    /// Methods compared.
    pub methods: Vec<Method>,
    /// Mismatch runs.
    pub mismatches: Vec<Mismatch>,
    /// The tuned method, if any.
    pub tuned: Option<TunedMethod>,
    /// The task-flexibility study (`[transfer]`), if any.
    pub transfer: Option<Transfer>,
}

impl Experiment {
    /// Read an experiment file; the model and reference CSV paths are relative to it.
    pub fn load(path: &Path) -> Result<Experiment> {
        let text = crate::io::read_text(path)?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::parse(&text, &path.display().to_string(), |name| {
            let p: PathBuf = dir.join(name);
            let t = crate::io::read_text(&p)?;
            Ok((t, p.display().to_string()))
        })
    }

    /// Parse experiment text; `resolve` reads a referenced file and returns (text, origin).
    pub fn parse(text: &str, origin: &str, resolve: impl Fn(&str) -> Result<(String, String)>) -> Result<Experiment> {
        let raw: RawExperiment = crate::io::parse_toml(text, origin)?;
        let (model_text, model_origin) = resolve(&raw.model).map_err(|e| e.at(&format!("{origin}: model")))?;
        let model = Model::from_toml_str(&model_text, &model_origin)?;
        // Refused here, with the model file named, before any output is prepared.
        model.try_closed_loop()?.ensure_stable(&model_origin)?;
        let at = |field: &str, msg: String| KilcError::input(format!("{origin}: {field}"), msg);
        if raw.trials == 0 {
            return Err(at("trials", "must be at least 1".into()));
        }
        let reference = match (&raw.reference.csv, raw.reference.segments.is_empty()) {
            (Some(csv), true) => {
                let (t, o) = resolve(csv).map_err(|e| e.at(&format!("{origin}: reference.csv")))?;
                let col = raw.reference.column.clone().unwrap_or_else(|| "r".into());
                read_table(&t, &o)?.column(&col).ok_or_else(|| at("reference.column", format!("column '{col}' not found in {o}")))?
            }
            (None, false) => {
                // Checked in f64 before any count or allocation: a mistyped duration must
                // neither overflow the sample count nor ask for terabytes.
                let n: f64 = raw
                    .reference
                    .segments
                    .iter()
                    .map(|s| match s {
                        Segment::Rest { duration } | Segment::Move { duration, .. } => duration / model.sample_time,
                    })
                    .filter(|q| *q > 0.0)
                    .sum();
                if n > MAX_REFERENCE_SAMPLES as f64 {
                    return Err(at(
                        "reference",
                        format!("{n:.3e} samples exceed the limit of {MAX_REFERENCE_SAMPLES}; check the durations"),
                    ));
                }
                reference::build(&raw.reference.segments, model.sample_time).map_err(|e| e.at(&format!("{origin}: reference")))?
            }
            _ => return Err(at("reference", "give either `segments` or `csv` (not both)".into())),
        };
        let s = &raw.simulation;
        let nonneg = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(at(name, format!("must be finite and >= 0, got {v}")))
            }
        };
        nonneg("simulation.coulomb", s.coulomb)?;
        nonneg("simulation.noise_std", s.noise_std)?;
        let quantisation = match s.counts_per_inch {
            Some(c) if c.is_finite() && c > 0.0 => Some(METRES_PER_INCH / c),
            Some(c) => return Err(at("simulation.counts_per_inch", format!("must be > 0, got {c}"))),
            None => None,
        };
        if let Some(v) = s.saturation {
            if !(v.is_finite() && v > 0.0) {
                return Err(at("simulation.saturation", format!("must be > 0, got {v}")));
            }
        }
        if raw.methods.is_empty() {
            return Err(at("method", "at least one [[method]] is needed".into()));
        }
        for (i, m) in raw.methods.iter().enumerate() {
            m.config.validate().map_err(|e| e.at(&format!("{origin}: method[{i}].config")))?;
            m.config.basis().check_length(reference.len(), &format!("{origin}: method[{i}].config"))?;
        }
        if let Some(t) = &raw.tuned {
            let space = t.space.clone().unwrap_or_default();
            space.validate().map_err(|e| e.at(&format!("{origin}: tuned.space")))?;
            space.check_length(reference.len()).map_err(|e| e.at(&format!("{origin}: tuned.space")))?;
        }
        for (i, m) in raw.mismatches.iter().enumerate() {
            if !(m.plant_gain.is_finite() && m.plant_gain > 0.0) {
                return Err(at(&format!("mismatch[{i}].plant_gain"), format!("must be > 0, got {}", m.plant_gain)));
            }
            let truth = model.with_plant_gain(m.plant_gain).try_closed_loop()?;
            truth.ensure_stable(&format!("{origin}: mismatch[{i}] (true plant gain x{})", m.plant_gain))?;
        }
        let transfer = match &raw.transfer {
            None => None,
            Some(t) => {
                let n: f64 = t
                    .segments
                    .iter()
                    .map(|s| match s {
                        Segment::Rest { duration } | Segment::Move { duration, .. } => duration / model.sample_time,
                    })
                    .filter(|q| *q > 0.0)
                    .sum();
                if n > MAX_REFERENCE_SAMPLES as f64 {
                    return Err(at("transfer.segments", format!("{n:.3e} samples exceed the limit of {MAX_REFERENCE_SAMPLES}")));
                }
                let r = reference::build(&t.segments, model.sample_time).map_err(|e| e.at(&format!("{origin}: transfer.segments")))?;
                if r.is_empty() {
                    return Err(at("transfer.segments", "the reference has no samples".into()));
                }
                let w = t.lifted_weight.unwrap_or(1e-6);
                if !(w.is_finite() && w > 0.0) {
                    return Err(at("transfer.lifted_weight", format!("must be finite and > 0, got {w}")));
                }
                Some(Transfer { reference: r, lifted: t.lifted, lifted_weight: w })
            }
        };
        Ok(Experiment {
            transfer,
            model,
            trials: raw.trials,
            seed: raw.seed,
            reference,
            settings: TrialSettings { coulomb: s.coulomb, quantisation, noise_std: s.noise_std, saturation: s.saturation },
            methods: raw.methods,
            mismatches: raw.mismatches,
            tuned: raw.tuned,
        })
    }

    /// RMSE floor of the measurement [m]: uniform quantisation (`q^2 / 12`) plus white noise.
    pub fn measurement_floor(&self) -> f64 {
        (self.settings.quantisation.map_or(0.0, |q| q * q / 12.0) + self.settings.noise_std.powi(2)).sqrt()
    }

    /// The embedded printer experiment (`kilc-tune demo`).
    pub fn printer() -> Result<Experiment> {
        Self::parse(super::PRINTER_EXPERIMENT, "experiments/printer/experiment.toml", |name| match name {
            "model.toml" => Ok((super::PRINTER_MODEL.to_string(), "experiments/printer/model.toml".into())),
            other => Err(KilcError::input("experiments/printer/experiment.toml", format!("embedded demo cannot read '{other}'"))),
        })
    }
}
