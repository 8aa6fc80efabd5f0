//! The random plant corpus: a seeded generator of closed-loop motion systems
//! with recorded trials, on which the tuner's answer must not depend on the
//! seed (issue 31). `case(i)` is a pure function of `i`.
//!
//! * `plant`: rigid bodies with flexible modes, two-mass and belt drives,
//!   sampled exactly (`discrete`), with input delays;
//! * `controller`: the design rule for a crossover and a phase margin;
//! * `reference`: cubic, quintic and jerk-limited moves;
//! * `trials`: feedforward per trial, noise from the stated SNR, simulation;
//! * [`files`]: a case as a model TOML and trial CSVs for `kilc-tune`.
//!
//! The distributions, the design rule and the redraw rule are documented in
//! `experiments/corpus/README.md`.

internal! { mod controller; }
internal! { mod discrete; }
internal! { mod draw; }
pub mod files;
internal! { mod plant; }
internal! { mod reference; }
internal! { mod trials; }

use crate::error::{KilcError, Result};
use crate::evidence::TrialSignals;
use crate::model::{Model, TrialSettings};
use controller::{Design, DesignDraw, Zpk};
use draw::Draw;
use plant::PlantSpec;
use reference::ReferenceSpec;
use std::f64::consts::PI;
use trials::{RawTrial, TrialSpec};

/// Most attempts at one case before [`case`] gives up (the redraw rule).
pub const MAX_ATTEMPTS: u64 = 64;

/// Everything drawn for a case.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseSpec {
    /// Sample time \[s\].
    pub ts: f64,
    /// Samples per trial.
    pub n: usize,
    /// The plant.
    pub plant: PlantSpec,
    /// The controller design's draws.
    pub design_draw: DesignDraw,
    /// The reference.
    pub reference: ReferenceSpec,
    /// The trials.
    pub trials: TrialSpec,
    /// Seed of the measurement noise (`Rng::new(noise_seed)`, drawn in trial order).
    pub noise_seed: u64,
}

/// One corpus case: the model the tuner learns with (the simulation truth) and its trials.
#[derive(Debug, Clone)]
pub struct CorpusCase {
    /// The case index.
    pub index: u64,
    /// Attempt that was accepted (`0`: the first draw).
    pub attempt: u64,
    /// Why earlier attempts were redrawn.
    pub rejected: Vec<String>,
    /// One line: plant, controller, Ts, N, trials, friction, SNR, reference.
    pub name: String,
    /// The drawn parameters.
    pub spec: CaseSpec,
    /// The controller design.
    pub design: Design,
    /// The learning model (the truth), parsed from [`CorpusCase::model_toml`].
    pub model: Model,
    /// The model as TOML text (factored plant and controller).
    pub model_toml: String,
    /// The simulation settings (friction, noise).
    pub settings: TrialSettings,
    /// The recorded trials `(r, e, f)`.
    pub trials: Vec<RawTrial>,
    /// What the tuner sees: `r` and `Y = e + J f` per trial.
    pub signals: Vec<TrialSignals>,
}

impl CorpusCase {
    /// Samples per trial.
    pub fn n(&self) -> usize {
        self.spec.n
    }

    /// Samples of all trials.
    pub fn total_samples(&self) -> usize {
        self.spec.n * self.trials.len()
    }
}

/// Case `index` (deterministic): attempts `0, 1, ...` draw from
/// `Rng::new(64 index + attempt)` until one is accepted (see [`attempt`]);
/// an error after [`MAX_ATTEMPTS`].
pub fn case(index: u64) -> Result<CorpusCase> {
    let mut rejected = Vec::new();
    for k in 0..MAX_ATTEMPTS {
        match attempt(index, k) {
            Ok(mut c) => {
                c.rejected = rejected;
                return Ok(c);
            }
            Err(e) => rejected.push(format!("attempt {k}: {e}")),
        }
    }
    Err(KilcError::numerical(
        format!("corpus case {index}"),
        format!("no accepted draw in {MAX_ATTEMPTS} attempts ({})", rejected.join("; ")),
    ))
}

/// The crossover limit \[Hz\]: `mode_ratio` times the first resonance and the
/// lowest right-half-plane zero, and `fs / (30 (1 + delay))`.
pub fn crossover_limit(spec: &PlantSpec, dd: &DesignDraw, ts: f64) -> f64 {
    let mut lim = 1.0 / (30.0 * ts * (1.0 + spec.delay as f64));
    if let Some(f1) = spec.first_resonance_hz() {
        lim = lim.min(dd.mode_ratio * f1);
    }
    for z in spec.rhp_zeros_hz() {
        lim = lim.min(dd.mode_ratio * z);
    }
    lim
}

/// One attempt: draw, design, simulate; an error says why it is rejected.
pub fn attempt(index: u64, k: u64) -> Result<CorpusCase> {
    let mut d = Draw::new(index, k);
    let ts = (d.log_uniform(1e-4, 2e-3) * 1e6).round() / 1e6;
    let n = d.log_uniform(500.0, 5000.0).round() as usize;
    let plant = PlantSpec::draw(&mut d, ts);
    let design_draw = DesignDraw::draw(&mut d);
    let reference = ReferenceSpec::draw(&mut d);
    let r = reference.build(n);
    let peak_force = trials::rigid_feedforward(&plant, &r, ts, 1.0).iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let trial_spec = TrialSpec::draw(&mut d, peak_force);
    let noise_seed = d.seed();
    let (zeros, poles, gain) = plant.sampled(ts)?;
    let pz = Zpk { zeros, poles, gain };
    let ptf = pz.transfer_function()?;
    let resonances: Vec<f64> = plant.modes.iter().map(|m| 2.0 * PI * m.freq_hz * (1.0 - m.zeta * m.zeta).sqrt()).collect();
    let limit = crossover_limit(&plant, &design_draw, ts);
    let design = controller::design(&pz, &ptf, &design_draw, limit, &resonances, ts)
        .ok_or_else(|| KilcError::numerical("controller design", "no crossover meets the checks"))?;
    let model_toml = files::model_toml(&pz, &design.controller, ts, index);
    let model = Model::from_toml_str(&model_toml, &format!("corpus case {index}"))?;
    model.closed_loop().ensure_stable(&format!("corpus case {index}"))?;
    let (settings, raw) = trials::simulate(&model, &plant, &trial_spec, &r, &mut crate::rng::Rng::new(noise_seed))?;
    let signals = trials::signals(&model, &raw);
    let spec = CaseSpec { ts, n, plant, design_draw, reference, trials: trial_spec, noise_seed };
    let name = describe(index, &spec, &design);
    Ok(CorpusCase { index, attempt: k, rejected: Vec::new(), name, spec, design, model, model_toml, settings, trials: raw, signals })
}

/// The one-line description of a case.
pub fn describe(index: u64, s: &CaseSpec, d: &Design) -> String {
    let friction = if s.trials.coulomb > 0.0 { format!("coulomb {:.3e}", s.trials.coulomb) } else { "no friction".into() };
    format!(
        "case {index}: {}; Ts {:.3} ms, N {} x {}, {friction}, SNR {:.1} dB, {} x{} {:.3} m; fc {:.2} Hz PM {:.1} deg (lead {:.2})",
        s.plant.describe(),
        s.ts * 1e3,
        s.n,
        s.trials.trials,
        s.trials.snr_db,
        s.reference.shape.name(),
        s.reference.pairs,
        s.reference.distance,
        d.fc_hz,
        d.pm_deg,
        d.lead
    )
}
