//! The recorded trials of a corpus case: the feedforward of each trial, the
//! noise level from the stated SNR, and the closed-loop simulation.
use super::draw::Draw;
use super::plant::PlantSpec;
use crate::basis::{derivative, sign};
use crate::error::{KilcError, Result};
use crate::evidence::TrialSignals;
use crate::model::{try_simulate_trial, Model, TrialSettings};
use crate::rng::Rng;

/// One recorded trial: reference, measured error, applied feedforward.
#[derive(Debug, Clone, PartialEq)]
pub struct RawTrial {
    /// Reference `r`.
    pub r: Vec<f64>,
    /// Measured error `e`.
    pub e: Vec<f64>,
    /// Applied feedforward `f`.
    pub f: Vec<f64>,
}

/// The drawn trial conditions.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialSpec {
    /// Number of trials (1 to 3).
    pub trials: usize,
    /// Coulomb friction at the plant input (0: none).
    pub coulomb: f64,
    /// Stated signal-to-noise ratio of trial 1 [dB]: the noise-free error's power
    /// over that of the sensor noise's part `-S v` of the error (see [`noise_std`]).
    pub snr_db: f64,
    /// Mass-estimate factors of the feedforward of trials 2 and 3.
    pub mass_factor: [f64; 2],
    /// Friction-estimate factor of trial 3's feedforward.
    pub friction_factor: f64,
}

impl TrialSpec {
    /// Draw: 1 to 3 trials; friction with probability 1/2 at 0.02..0.15 of the
    /// peak rigid-body force; SNR 20..80 dB; mass factors 0.7..1.3 and 0.9..1.1; friction factor 0.5..1.
    pub fn draw(d: &mut Draw, peak_force: f64) -> TrialSpec {
        let trials = 1 + d.index(3);
        let coulomb = if d.uniform() < 0.5 { d.between(0.02, 0.15) * peak_force } else { 0.0 };
        TrialSpec {
            trials,
            coulomb,
            snr_db: d.between(20.0, 80.0),
            mass_factor: [d.between(0.7, 1.3), d.between(0.9, 1.1)],
            friction_factor: d.between(0.5, 1.0),
        }
    }
}

/// The rigid-body feedforward `(M / g) (r'' + w_v r')` with the mass scaled by `factor`.
pub fn rigid_feedforward(plant: &PlantSpec, r: &[f64], ts: f64, factor: f64) -> Vec<f64> {
    let m = factor * plant.mass / plant.input_gain;
    let acc = derivative::second(r, ts);
    let wv = plant.viscous_hz.map_or(0.0, |f| 2.0 * std::f64::consts::PI * f);
    let vel = derivative::central_first(r, ts);
    acc.iter().zip(&vel).map(|(a, v)| m * (a + wv * v)).collect()
}

/// The feedforward of each trial: 0; the rigid-body feedforward with the first
/// mass factor; with the second and a Coulomb compensation `friction_factor c sign(r')`.
pub fn feedforwards(plant: &PlantSpec, spec: &TrialSpec, r: &[f64], ts: f64) -> Vec<Vec<f64>> {
    let mut out = vec![vec![0.0; r.len()]];
    if spec.trials >= 2 {
        out.push(rigid_feedforward(plant, r, ts, spec.mass_factor[0]));
    }
    if spec.trials >= 3 {
        let vel = derivative::central_first(r, ts);
        let f = rigid_feedforward(plant, r, ts, spec.mass_factor[1]);
        out.push(f.iter().zip(&vel).map(|(f, v)| f + spec.friction_factor * spec.coulomb * sign(*v)).collect());
    }
    out
}

fn rms(x: &[f64]) -> f64 {
    (x.iter().map(|v| v * v).sum::<f64>() / x.len().max(1) as f64).sqrt()
}

/// The noise standard deviation that gives `snr_db` on trial 1:
/// `rms(e_clean) / (10^(snr/20) ||h_S||_2)`, `e_clean` the noise-free first trial
/// and `h_S` the impulse response of `S` over the record (white noise `v` enters `e` as `-S v`).
pub fn noise_std(model: &Model, e_clean: &[f64], snr_db: f64) -> f64 {
    let hs = model.closed_loop().impulse_s(e_clean.len());
    rms(e_clean) / (10f64.powf(snr_db / 20.0) * rms(&hs) * (hs.len() as f64).sqrt())
}

/// Simulate the trials; returns the settings (with the noise level) and the trials.
pub fn simulate(model: &Model, plant: &PlantSpec, spec: &TrialSpec, r: &[f64], noise: &mut Rng) -> Result<(TrialSettings, Vec<RawTrial>)> {
    let ts = model.sample_time;
    let ffs = feedforwards(plant, spec, r, ts);
    let clean = TrialSettings { coulomb: spec.coulomb, ..TrialSettings::linear() };
    let e0 = try_simulate_trial(model, r, &ffs[0], &clean, &mut Rng::new(0))?.e;
    if e0.iter().any(|v| !v.is_finite()) || rms(&e0) == 0.0 {
        return Err(KilcError::numerical("corpus trial 1", "the noise-free error is not finite or is zero"));
    }
    let settings = TrialSettings { noise_std: noise_std(model, &e0, spec.snr_db), ..clean };
    let mut trials = Vec::with_capacity(ffs.len());
    for f in ffs {
        let e = try_simulate_trial(model, r, &f, &settings, noise)?.e;
        if e.iter().any(|v| !v.is_finite()) {
            return Err(KilcError::numerical("corpus trial", "the simulated error is not finite"));
        }
        trials.push(RawTrial { r: r.to_vec(), e, f });
    }
    Ok((settings, trials))
}

/// The tuner's view of the trials: `Y = e + J f`.
pub fn signals(model: &Model, trials: &[RawTrial]) -> Vec<TrialSignals> {
    let cl = model.closed_loop();
    trials
        .iter()
        .map(|t| {
            let jf = cl.apply_sp(&t.f);
            TrialSignals { r: t.r.clone(), y: t.e.iter().zip(&jf).map(|(e, g)| e + g).collect() }
        })
        .collect()
}
