//! Task flexibility: feedforward learned on one reference, run on another.
//!
//! Every method learns on the experiment's reference (its usual trials); then
//! the new reference of `[transfer]` is run once in closed loop, without new
//! trials, with the feedforward each method can offer for it:
//!
//! * the basis methods (ILCBF, KILC): `f = Psi(r_new) theta` from the posterior
//!   of the last trial, computed by [`PosteriorFile::feedforward`], the code
//!   path of `kilc-tune apply`;
//! * lifted ILC (`Psi = I_N`, norm-optimal update
//!   `f_{j+1} = f_j + (J^T J + rho I)^-1 J^T e_j`): its learned signal belongs to
//!   the old reference's time axis, so it is *replayed* sample by sample from
//!   `t = 0` (zero after its end) — there is no other meaning it could have;
//! * no feedforward at all, for scale.
use super::{Experiment, MethodRun};
use crate::error::{KilcError, Result};
use crate::evidence::PriorFactor;
use crate::learning::learning_matrices;
use crate::model::{simulate_trial, Model};
use crate::posterior_file::{DataIdentity, PosteriorFile};
use crate::rng::Rng;
use faer::Mat;
use serde::Serialize;

/// One method's run on the new reference.
#[derive(Debug, Clone, Serialize)]
pub struct TransferRun {
    /// Method name.
    pub name: String,
    /// How its feedforward for the new reference was obtained.
    pub how: String,
    /// RMSE of the error on the new reference [m].
    pub rmse: f64,
    /// Largest absolute error on the new reference [m].
    pub max_abs_error: f64,
    /// Final-trial RMSE on the learning reference [m] (none for "no feedforward").
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rmse_learned_reference: Option<f64>,
    /// Error on the new reference.
    #[serde(skip)]
    pub error: Vec<f64>,
    /// Feedforward applied on the new reference.
    #[serde(skip)]
    pub feedforward: Vec<f64>,
    /// The posterior file it came from (basis methods).
    #[serde(skip)]
    pub posterior: Option<PosteriorFile>,
}

fn rms(x: &[f64]) -> f64 {
    (x.iter().map(|v| v * v).sum::<f64>() / x.len().max(1) as f64).sqrt()
}

fn max_abs(x: &[f64]) -> f64 {
    x.iter().fold(0.0f64, |a, v| a.max(v.abs()))
}

/// Lifted ILC on the experiment's reference: `exp.trials` trials of
/// `f_{j+1} = f_j + L e_j`, `L = (J^T J + rho I)^-1 J^T` (square-root form),
/// learning with `exp.model` against the true plant `truth`. Returns the
/// final-trial RMSE and the learned `f` (the feedforward for the next trial).
fn lifted_ilc_against(exp: &Experiment, truth: &Model, weight: f64) -> Result<(f64, Vec<f64>)> {
    let r = &exp.reference;
    let n = r.len();
    let cl = exp.model.try_closed_loop()?;
    let j = cl.dense_sp(n);
    let fro2: f64 = (0..n).map(|c| (0..n).map(|i| j[(i, c)].powi(2)).sum::<f64>()).sum();
    let rho = weight * fro2 / n as f64;
    let prior = PriorFactor { w: Mat::identity(n, n), upper_triangular: true };
    let lm = learning_matrices(&j, &prior, rho)?;
    let mut rng = Rng::new(exp.seed);
    let mut f = vec![0.0; n];
    let mut last = f64::NAN;
    for _ in 0..exp.trials {
        let sim = simulate_trial(truth, r, &f, &exp.settings, &mut rng);
        last = rms(&sim.e);
        for (i, fi) in f.iter_mut().enumerate() {
            *fi += (0..n).map(|t| lm.l[(i, t)] * sim.e[t]).sum::<f64>();
        }
    }
    if f.iter().any(|v| !v.is_finite()) {
        return Err(KilcError::numerical("lifted ILC", "the learned feedforward is not finite"));
    }
    Ok((last, f))
}

/// Run the new reference once per method with the feedforward learned on the
/// original reference (`nominal` holds the methods' learning runs).
pub fn run(exp: &Experiment, nominal: &[MethodRun]) -> Result<Vec<TransferRun>> {
    run_against(exp, &exp.model, nominal)
}

/// [`run`] against the true plant `truth` (a mismatched plant: `nominal` holds
/// the methods' learning runs against it, learned with `exp.model`).
pub fn run_against(exp: &Experiment, truth: &Model, nominal: &[MethodRun]) -> Result<Vec<TransferRun>> {
    let Some(tr) = &exp.transfer else { return Ok(Vec::new()) };
    let r_new = &tr.reference;
    let n_new = r_new.len();
    let ts = exp.model.sample_time;
    let once = |f: &[f64]| {
        let mut rng = Rng::new(exp.seed);
        simulate_trial(truth, r_new, f, &exp.settings, &mut rng).e
    };
    let mut out = Vec::new();
    let zero = vec![0.0; n_new];
    let e0 = once(&zero);
    out.push(TransferRun {
        name: "no feedforward".into(),
        how: "f = 0".into(),
        rmse: rms(&e0),
        max_abs_error: max_abs(&e0),
        rmse_learned_reference: None,
        error: e0,
        feedforward: zero,
        posterior: None,
    });
    for run in nominal {
        let post = run
            .posterior
            .as_ref()
            .ok_or_else(|| KilcError::numerical(format!("transfer study, method {}", run.name), "no posterior was learned"))?;
        let n = exp.reference.len();
        let data = DataIdentity {
            trials: 1,
            samples: n,
            samples_per_trial: vec![n],
            files: vec![format!("{} trial {}", run.name, run.logs.len())],
        };
        let file = PosteriorFile::from_posterior(post, ts, data).with_reference(&exp.reference);
        let (f, _) = file.feedforward(r_new);
        let e = once(&f);
        out.push(TransferRun {
            name: run.name.clone(),
            how: "f = Psi(r_new) theta (kilc-tune apply on the posterior of the last trial)".into(),
            rmse: rms(&e),
            max_abs_error: max_abs(&e),
            rmse_learned_reference: Some(run.final_rmse),
            error: e,
            feedforward: f,
            posterior: Some(file),
        });
    }
    if tr.lifted {
        let (rmse_old, f_old) = lifted_ilc_against(exp, truth, tr.lifted_weight)?;
        let f: Vec<f64> = (0..n_new).map(|t| f_old.get(t).copied().unwrap_or(0.0)).collect();
        let e = once(&f);
        out.push(TransferRun {
            name: "lifted-ilc".into(),
            how: "Psi = I_N learned on the original reference; its signal replayed sample by sample from t = 0 (zero after its end)".into(),
            rmse: rms(&e),
            max_abs_error: max_abs(&e),
            rmse_learned_reference: Some(rmse_old),
            error: e,
            feedforward: f,
            posterior: None,
        });
    }
    Ok(out)
}
