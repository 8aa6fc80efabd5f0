//! Sample-by-sample closed-loop simulation of one trial.
//!
//! At each sample `t` (plant and controller start at rest):
//!
//! 1. true output `y[t] = Cp xp[t]` (the plant must be strictly proper);
//! 2. simulated velocity `v[t] = (y[t] - y[t-1]) / Ts`, a backward difference
//!    of the true output with `y[-1] = 0`;
//! 3. measured output `y_m[t] = Q(y[t]) + noise_std * n[t]`, `Q` rounding to
//!    the nearest multiple of `quantisation`, `n[t] = rng.normal()` drawn once
//!    per sample in order (only when `noise_std > 0`);
//! 4. error `e[t] = r[t] - y_m[t]`, controller output `Cc xc[t] + Dc e[t]`;
//! 5. applied input `u[t] = sat(controller output + f[t])` (clamped to
//!    `+-saturation`); the plant receives `u[t] - coulomb * sign(v[t])` with
//!    `sign(0) = 0`.
//!
//! Without friction, quantisation, noise and saturation this is exactly the
//! lifted error model `e = S r - J f`; the noise adds `-S v`.
use crate::error::{KilcError, Result};
use crate::model::Model;
use crate::rng::Rng;

/// Physical effects of a simulated trial.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialSettings {
    /// Coulomb friction level at the plant input \[V\], opposing the simulated velocity.
    pub coulomb: f64,
    /// Encoder resolution [m per count]; `None` for no quantisation.
    pub quantisation: Option<f64>,
    /// Standard deviation of white measurement noise \[m\].
    pub noise_std: f64,
    /// Symmetric plant-input saturation \[V\]; `None` for none.
    pub saturation: Option<f64>,
}

impl TrialSettings {
    /// The linear case: no friction, quantisation, noise or saturation.
    pub fn linear() -> Self {
        TrialSettings { coulomb: 0.0, quantisation: None, noise_std: 0.0, saturation: None }
    }

    /// Check the settings: finite, non-negative friction and noise, positive resolution and range.
    pub fn validate(&self) -> Result<()> {
        if !self.coulomb.is_finite() || self.coulomb < 0.0 {
            return Err(KilcError::input("coulomb", format!("must be finite and non-negative, got {}", self.coulomb)));
        }
        if !self.noise_std.is_finite() || self.noise_std < 0.0 {
            return Err(KilcError::input("noise_std", format!("must be finite and non-negative, got {}", self.noise_std)));
        }
        for (name, v) in [("quantisation", self.quantisation), ("saturation", self.saturation)] {
            if let Some(x) = v {
                if !x.is_finite() || x <= 0.0 {
                    return Err(KilcError::input(name, format!("must be finite and positive, got {x}")));
                }
            }
        }
        Ok(())
    }
}

/// Signals of one simulated trial (all of length N).
#[derive(Debug, Clone)]
pub struct SimulatedTrial {
    /// Measured tracking error `r - y_measured`.
    pub e: Vec<f64>,
    /// True plant output.
    pub y: Vec<f64>,
    /// Plant input actually applied (controller + feedforward, saturated, before friction).
    pub u: Vec<f64>,
}

/// Simulate one trial of `truth` tracking `r` with feedforward `f` (see the module docs).
///
/// # Panics
/// If [`try_simulate_trial`] fails: `r` and `f` differ in length, the settings
/// are invalid, or the plant has direct feedthrough (`P(inf) != 0`, which
/// would make the sampled loop algebraic; physical sampled plants have none).
pub fn simulate_trial(truth: &Model, r: &[f64], f: &[f64], settings: &TrialSettings, rng: &mut Rng) -> SimulatedTrial {
    match try_simulate_trial(truth, r, f, settings, rng) {
        Ok(trial) => trial,
        Err(e) => panic!("simulate_trial: {e}"),
    }
}

/// Simulate one trial, or an error for mismatched lengths, invalid settings or a
/// plant with direct feedthrough.
pub fn try_simulate_trial(truth: &Model, r: &[f64], f: &[f64], settings: &TrialSettings, rng: &mut Rng) -> Result<SimulatedTrial> {
    settings.validate()?;
    if r.len() != f.len() {
        return Err(KilcError::input("f", format!("has {} samples but r has {}", f.len(), r.len())));
    }
    let plant = truth.plant.state_space();
    if plant.d != 0.0 {
        return Err(KilcError::input("plant", "has direct feedthrough (P(inf) != 0); the simulation needs a strictly proper plant"));
    }
    let ctrl = truth.controller.state_space();
    let ts = truth.sample_time;
    let (mut xp, mut xp_next) = (vec![0.0; plant.n], vec![0.0; plant.n]);
    let (mut xc, mut xc_next) = (vec![0.0; ctrl.n], vec![0.0; ctrl.n]);
    let n = r.len();
    let mut out = SimulatedTrial { e: Vec::with_capacity(n), y: Vec::with_capacity(n), u: Vec::with_capacity(n) };
    let mut y_prev = 0.0;
    for t in 0..n {
        let y = plant.state_output(&xp);
        let v = (y - y_prev) / ts;
        let mut ym = match settings.quantisation {
            Some(q) => (y / q).round() * q,
            None => y,
        };
        if settings.noise_std > 0.0 {
            ym += settings.noise_std * rng.normal();
        }
        let e = r[t] - ym;
        let mut u = ctrl.output(&xc, e) + f[t];
        if let Some(s) = settings.saturation {
            u = u.clamp(-s, s);
        }
        let friction = if v > 0.0 {
            settings.coulomb
        } else if v < 0.0 {
            -settings.coulomb
        } else {
            0.0
        };
        ctrl.step(&xc, e, &mut xc_next);
        plant.step(&xp, u - friction, &mut xp_next);
        std::mem::swap(&mut xc, &mut xc_next);
        std::mem::swap(&mut xp, &mut xp_next);
        out.e.push(e);
        out.y.push(y);
        out.u.push(u);
        y_prev = y;
    }
    Ok(out)
}
