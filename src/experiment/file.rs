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
    methods: Vec<RawMethod>,
    #[serde(default, rename = "mismatch")]
    mismatches: Vec<Mismatch>,
    #[serde(default)]
    tuned: Option<OneOrMany>,
    #[serde(default)]
    transfer: Option<RawTransfer>,
    #[serde(default)]
    robust: Option<toml::Table>,
}

/// A `[[method]]` table: a [`Method`] and whether it belongs to the full study only.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMethod {
    name: String,
    config: KilcConfig,
    #[serde(default)]
    full: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTransfer {
    #[serde(default)]
    full: bool,
    segments: Vec<Segment>,
    #[serde(default = "default_true")]
    lifted: bool,
    #[serde(default)]
    lifted_weight: Option<f64>,
}

/// `[tuned]` (one table) or `[[tuned]]` (several), read by the same deserializer so
/// that errors keep their line.
#[derive(Debug)]
struct OneOrMany(Vec<TunedMethod>);

impl<'de> Deserialize<'de> for OneOrMany {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = OneOrMany;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a [tuned] table or [[tuned]] tables")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, m: A) -> std::result::Result<OneOrMany, A::Error> {
                TunedMethod::deserialize(serde::de::value::MapAccessDeserializer::new(m)).map(|t| OneOrMany(vec![t]))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, s: A) -> std::result::Result<OneOrMany, A::Error> {
                Vec::<TunedMethod>::deserialize(serde::de::value::SeqAccessDeserializer::new(s)).map(OneOrMany)
            }
        }
        d.deserialize_any(V)
    }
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
    /// Runs only in the full study (`full = true`).
    pub full: bool,
}

/// When a tuned method is tuned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Retune {
    /// Once, on the first recorded trial (zero feedforward).
    #[default]
    First,
    /// Before every update, on all trials recorded so far (accumulated statistics,
    /// warm-started from the configuration of the previous update).
    Every,
}

/// A method whose configuration the tuner chooses from the recorded trials
/// (`[tuned]`, or several as `[[tuned]]`).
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
    /// `"first"` (default): tune once on the first trial; `"every"`: tune again before each update.
    #[serde(default)]
    pub retune: Retune,
    /// Runs only in the full study (`full = true`).
    #[serde(default)]
    pub full: bool,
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
    /// For a tuned method with `retune = "every"`: what to tune before each update.
    #[serde(skip)]
    pub retune: Option<TunedMethod>,
}

/// A model-mismatch run: the true plant differs from the learning model.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mismatch {
    /// Name of the run.
    pub name: String,
    /// True plant gain relative to the model.
    pub plant_gain: f64,
    /// Whole samples of delay added to the true plant (default 0).
    #[serde(default)]
    pub delay: usize,
    /// Runs only in the full study (`full = true`).
    #[serde(default)]
    pub full: bool,
}

impl Mismatch {
    /// The true plant of the run as a member of a plant set (the code `robust` uses).
    pub fn member(&self) -> crate::robust::Member {
        crate::robust::Member::perturbed(&self.name, Some(self.plant_gain), self.delay)
    }

    /// The true plant of the run.
    pub fn truth(&self, model: &Model) -> Model {
        model.with_plant_gain(self.plant_gain).with_plant_delay(self.delay)
    }

    /// A description of the true plant (`true plant gain x1.2`, `..., 1 sample of delay`).
    pub fn label(&self) -> String {
        match self.delay {
            0 => format!("true plant gain x{}", self.plant_gain),
            d => format!("true plant gain x{}, {d} sample(s) of extra delay", self.plant_gain),
        }
    }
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
    /// The tuned methods (`[tuned]` or `[[tuned]]`), in file order.
    pub tuned: Vec<TunedMethod>,
    /// The robust report's plant set (`[robust]`, the keys of a set file's `[grid]`), if any.
    pub robust: Option<crate::robust::PlantSet>,
    /// The task-flexibility study (`[transfer]`), if any.
    pub transfer: Option<Transfer>,
    /// Names of the `[[method]]` entries marked `full = true`.
    pub full_methods: Vec<String>,
    /// The `[robust]` report is marked `full = true`.
    pub robust_full: bool,
}

/// Longest name of a method or mismatch run (it names a folder of the output).
pub const MAX_NAME_CHARS: usize = 64;

/// A method, tuned method or mismatch name: one path component of letters,
/// digits, `-`, `_` and `.`, not starting with `.` (so it stays inside `--out`).
pub fn check_name(name: &str) -> std::result::Result<(), String> {
    let ok = |c: char| c.is_ascii_alphanumeric() || "-_.".contains(c);
    if name.is_empty() || name.chars().count() > MAX_NAME_CHARS || !name.chars().all(ok) || name.starts_with('.') {
        let shown = if name.chars().count() <= MAX_NAME_CHARS { format!("'{}'", crate::text::one_line(name)) } else { "the name".into() };
        return Err(format!(
            "{shown} is not a plain name: it names a folder of the output, so use 1 to {MAX_NAME_CHARS} letters, digits, '-', '_' or '.' (not first), no '/'"
        ));
    }
    Ok(())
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
        if raw.trials > crate::limits::MAX_TRIALS {
            return Err(at("trials", format!("{} is more than the limit of {} trials", raw.trials, crate::limits::MAX_TRIALS)));
        }
        // Names become folders of the output: one plain path component each, checked before anything is written.
        for (i, m) in raw.methods.iter().enumerate() {
            check_name(&m.name).map_err(|e| at(&format!("method[{i}].name"), e))?;
        }
        for (i, m) in raw.mismatches.iter().enumerate() {
            check_name(&m.name).map_err(|e| at(&format!("mismatch[{i}].name"), e))?;
        }
        if let Some(OneOrMany(list)) = &raw.tuned {
            for (i, t) in list.iter().enumerate() {
                let loc = if list.len() == 1 { "tuned.name".to_string() } else { format!("tuned[{i}].name") };
                check_name(&t.name).map_err(|e| at(&loc, e))?;
            }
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
            Some(c) if (1.0..=1e12).contains(&c) => Some(METRES_PER_INCH / c),
            Some(c) => {
                return Err(at(
                    "simulation.counts_per_inch",
                    format!("must be between 1 and 1e12 (a quantisation step of at most one inch), got {c:e}"),
                ))
            }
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
        let full_methods: Vec<String> = raw.methods.iter().filter(|m| m.full).map(|m| m.name.clone()).collect();
        let methods: Vec<Method> = raw.methods.into_iter().map(|m| Method { name: m.name, config: m.config, retune: None }).collect();
        for (i, m) in methods.iter().enumerate() {
            m.config.validate().map_err(|e| e.at(&format!("{origin}: method[{i}].config")))?;
            m.config.basis().check_length(reference.len(), &format!("{origin}: method[{i}].config"))?;
        }
        let tuned: Vec<(String, TunedMethod)> = match raw.tuned {
            None => Vec::new(),
            Some(OneOrMany(list)) if list.len() == 1 => list.into_iter().map(|t| ("tuned".to_string(), t)).collect(),
            Some(OneOrMany(list)) => list.into_iter().enumerate().map(|(i, t)| (format!("tuned[{i}]"), t)).collect(),
        };
        for (loc, t) in &tuned {
            let space = t.space.clone().unwrap_or_default();
            space.validate().map_err(|e| e.at(&format!("{origin}: {loc}.space")))?;
            space.check_length(reference.len()).map_err(|e| e.at(&format!("{origin}: {loc}.space")))?;
            let clash = methods.iter().any(|m| m.name == t.name) || tuned.iter().filter(|(_, u)| u.name == t.name).count() > 1;
            if clash {
                return Err(at(&format!("{loc}.name"), format!("method name '{}' is used twice", t.name)));
            }
        }
        // `full` marks the part; the rest of the table is a set file's [grid].
        let mut robust_table = raw.robust;
        let robust_full = match robust_table.as_mut().and_then(|t| t.remove("full")) {
            None => false,
            Some(toml::Value::Boolean(b)) => b,
            Some(other) => return Err(at("robust.full", format!("expected true or false, found {}", other.type_str()))),
        };
        let robust = robust_table
            .as_ref()
            .map(|t| {
                crate::robust::PlantSet::from_grid_table(t, origin, "robust", None::<fn(&str) -> Result<(crate::model::LoopModel, String)>>)
            })
            .transpose()?;
        for (i, m) in raw.mismatches.iter().enumerate() {
            if !(m.plant_gain.is_finite() && m.plant_gain > 0.0) {
                return Err(at(&format!("mismatch[{i}].plant_gain"), format!("must be > 0, got {}", m.plant_gain)));
            }
            let truth = m.truth(&model).try_closed_loop()?;
            truth.ensure_stable(&format!("{origin}: mismatch[{i}] ({})", m.label()))?;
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
                Some(Transfer { reference: r, lifted: t.lifted, lifted_weight: w, full: t.full })
            }
        };
        Ok(Experiment {
            transfer,
            model,
            trials: raw.trials,
            seed: raw.seed,
            reference,
            settings: TrialSettings { coulomb: s.coulomb, quantisation, noise_std: s.noise_std, saturation: s.saturation },
            methods,
            mismatches: raw.mismatches,
            tuned: tuned.into_iter().map(|(_, t)| t).collect(),
            robust,
            full_methods,
            robust_full,
        })
    }

    /// Whether any part is marked `full = true` (runs only in the full study).
    pub fn has_full_parts(&self) -> bool {
        !self.full_methods.is_empty()
            || self.robust_full
            || self.tuned.iter().any(|t| t.full)
            || self.mismatches.iter().any(|m| m.full)
            || self.transfer.as_ref().is_some_and(|t| t.full)
    }

    /// The main job: this experiment without the parts marked `full = true`
    /// (what `kilc-tune demo` runs without `--full`).
    pub fn main_parts(&self) -> Experiment {
        let mut exp = self.clone();
        exp.methods.retain(|m| !self.full_methods.contains(&m.name));
        exp.tuned.retain(|t| !t.full);
        exp.mismatches.retain(|m| !m.full);
        if self.robust_full {
            exp.robust = None;
        }
        if exp.transfer.as_ref().is_some_and(|t| t.full) {
            exp.transfer = None;
        }
        exp.full_methods.clear();
        exp.robust_full = false;
        exp
    }

    /// RMSE floor of the measurement \[m\]: uniform quantisation (`q^2 / 12`) plus white noise.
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
