//! Runs trials of each method in closed-loop simulation, learning between trials.
use super::{Experiment, Method};
use crate::data::Trial;
use crate::error::Result;
use crate::evidence::{posterior, PriorFactor, Statistics, TrialSignals};
use crate::learning::{convergence, dense_regressor, learning_matrices, Convergence};
use crate::model::{simulate_trial, Model};
use crate::rng::Rng;
use rayon::prelude::*;
use serde::Serialize;

/// The outcome of one method over all trials.
#[derive(Debug, Clone, Serialize)]
pub struct MethodRun {
    /// Method name.
    pub name: String,
    /// RMSE of the measured error per trial [m].
    pub rmse: Vec<f64>,
    /// Largest absolute measured error per trial [m].
    pub max_abs_error: Vec<f64>,
    /// RMSE of the last trial.
    pub final_rmse: f64,
    /// Max abs error of the last trial.
    pub final_max_abs_error: f64,
    /// Convergence measures against the true system, where it differs from the model.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub convergence: Option<Convergence>,
    /// The trial logs.
    #[serde(skip)]
    pub logs: Vec<Trial>,
    /// theta learned after the last trial.
    #[serde(skip)]
    pub theta: Vec<f64>,
    /// Posterior standard deviation of theta after the last trial.
    #[serde(skip)]
    pub theta_std: Vec<f64>,
    /// The posterior learned from the last trial (the next trial's feedforward).
    #[serde(skip)]
    pub posterior: Option<crate::evidence::Posterior>,
}

fn rms(x: &[f64]) -> f64 {
    (x.iter().map(|v| v * v).sum::<f64>() / x.len().max(1) as f64).sqrt()
}

/// Simulate `exp.trials` trials of each method against `truth`, learning with `exp.model`.
///
/// Each method sees the same noise sequence (the generator is re-seeded per method).
/// `truth_label` names the true system in the convergence measures; `None` means the
/// truth is the learning model, where the measures are identically zero and skipped.
pub fn run_methods(exp: &Experiment, truth: &Model, methods: &[Method], truth_label: Option<&str>) -> Result<Vec<MethodRun>> {
    let ts = exp.model.sample_time;
    let cl = exp.model.closed_loop();
    cl.ensure_stable("model")?;
    truth.closed_loop().ensure_stable("true system")?;
    let r = &exp.reference;
    methods
        .par_iter()
        .map(|method| {
            let basis = method.config.basis();
            let mut rng = Rng::new(exp.seed);
            let mut f = vec![0.0; r.len()];
            let mut theta = vec![0.0; basis.n_theta()];
            let mut theta_std = vec![0.0; basis.n_theta()];
            let mut last_post = None;
            let (mut rmse, mut maxe, mut logs) = (Vec::new(), Vec::new(), Vec::new());
            for j in 0..exp.trials {
                let sim = simulate_trial(truth, r, &f, &exp.settings, &mut rng);
                rmse.push(rms(&sim.e));
                maxe.push(sim.e.iter().fold(0.0f64, |a, v| a.max(v.abs())));
                let jf = cl.apply_sp(&f);
                let y: Vec<f64> = sim.e.iter().zip(&jf).map(|(e, g)| e + g).collect();
                logs.push(Trial {
                    origin: format!("{} trial {}", method.name, j + 1),
                    r: r.clone(),
                    e: sim.e,
                    f: f.clone(),
                    t: Some((0..r.len()).map(|i| i as f64 * ts).collect()),
                    y: Some(sim.y),
                    u: Some(sim.u),
                    warnings: vec![],
                });
                let stats = Statistics::from_trials(&cl, ts, &basis, &[TrialSignals { r: r.clone(), y }])?;
                let post = posterior(&stats, &method.config)?;
                theta = post.theta.clone();
                theta_std = post.theta_std.clone();
                f = basis.apply(r, ts, &theta);
                last_post = Some(post);
            }
            let convergence = match truth_label {
                Some(label) => {
                    let cols = basis.columns(r, ts);
                    let phi = dense_regressor(&cl.apply_sp_columns(&cols));
                    let phi_true = dense_regressor(&truth.closed_loop().apply_sp_columns(&cols));
                    let lm = learning_matrices(&phi, &PriorFactor::from_config(&method.config)?, method.config.gamma)?;
                    Some(convergence(&lm, &phi_true, label)?)
                }
                None => None,
            };
            Ok(MethodRun {
                name: method.name.clone(),
                final_rmse: *rmse.last().unwrap_or(&0.0),
                final_max_abs_error: *maxe.last().unwrap_or(&0.0),
                rmse,
                max_abs_error: maxe,
                convergence,
                logs,
                theta,
                theta_std,
                posterior: last_post,
            })
        })
        .collect()
}

/// Tune a configuration on the first trial (zero feedforward) of `exp`'s truth.
///
/// The first trial is the same for every method (theta_0 = 0, same noise seed),
/// so this is "the demo's first recorded trial".
pub fn tune_on_first_trial(
    exp: &Experiment,
    truth: &Model,
    tuned: &super::file::TunedMethod,
    backend: &dyn crate::backend::EvidenceBackend,
    progress: crate::tune::Progress,
) -> Result<crate::tune::TuneResult> {
    let ts = exp.model.sample_time;
    let cl = exp.model.closed_loop();
    cl.ensure_stable("model")?;
    let r = &exp.reference;
    let mut rng = Rng::new(exp.seed);
    let sim = simulate_trial(truth, r, &vec![0.0; r.len()], &exp.settings, &mut rng);
    let space = tuned.space.clone().unwrap_or_default();
    let basis = crate::basis::Basis {
        fir: Some(crate::kernel::FirLayout { n_ac: space.max_n_ac(), n_c: space.max_n_c() }),
        nonlinear: space.nonlinear.clone(),
    };
    let signals = [TrialSignals { r: r.clone(), y: sim.e }];
    let stats = Statistics::from_trials(&cl, ts, &basis, &signals)?;
    let source = crate::evidence::source::Trials { closed_loop: &cl, sample_time: ts, trials: &signals };
    crate::tune::tune_with(&stats, Some(&source), &space, &exp.model.plant.zeros(), backend, tuned.seed, progress)
}
