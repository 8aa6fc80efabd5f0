//! Sample-by-sample closed-loop simulation of one trial.
use crate::model::Model;
use crate::rng::Rng;

/// Physical effects of a simulated trial.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialSettings {
    /// Coulomb friction level at the plant input [V], opposing the simulated velocity.
    pub coulomb: f64,
    /// Encoder resolution [m per count]; `None` for no quantisation.
    pub quantisation: Option<f64>,
    /// Standard deviation of white measurement noise [m].
    pub noise_std: f64,
    /// Symmetric plant-input saturation [V]; `None` for none.
    pub saturation: Option<f64>,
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

/// Simulate one trial of `truth` tracking `r` with feedforward `f`.
pub fn simulate_trial(
    _truth: &Model,
    _r: &[f64],
    _f: &[f64],
    _settings: &TrialSettings,
    _rng: &mut Rng,
) -> SimulatedTrial {
    todo!()
}
