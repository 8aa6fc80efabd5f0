//! The assessment: the learning update on recorded data, each member's
//! trial-to-trial map, its convergence measures and predicted error.
use super::set::{Member, PlantSet};
use super::PREDICTED_TRIALS;
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::learning::{convergence, dense_regressor, learning_matrices, LearningMatrices};
use crate::model::{ClosedLoop, LoopModel};
use faer::Mat;
use rayon::prelude::*;
use serde::Serialize;

/// A recorded trial as the update sees it.
#[derive(Debug, Clone)]
pub struct RecordedTrial {
    /// Reference.
    pub r: Vec<f64>,
    /// Measured error.
    pub e: Vec<f64>,
    /// Applied feedforward.
    pub f: Vec<f64>,
}

/// The learning update of a configuration on recorded data, against the model.
#[derive(Debug, Clone)]
pub struct Update {
    /// The configuration.
    pub config: KilcConfig,
    ts: f64,
    cl: ClosedLoop,
    lm: LearningMatrices,
    trials: Vec<RecordedTrial>,
    /// `Psi` columns per trial.
    cols: Vec<Vec<Vec<f64>>>,
}

/// The robust-convergence result of one member.
#[derive(Debug, Clone, Serialize)]
pub struct MemberReport {
    /// Member name.
    pub name: String,
    /// Spectral radius of `Q - L J_m Psi` (none for an unstable loop).
    pub spectral_radius: Option<f64>,
    /// Largest singular value of `Q - L J_m Psi` (none for an unstable loop).
    pub sigma_max: Option<f64>,
    /// The update converges on this member (stable loop and spectral radius < 1).
    pub converges: bool,
    /// theta converges monotonically in the 2-norm (stable loop and sigma_max < 1).
    pub monotonic: bool,
    /// Whether the member's closed loop is stable.
    pub stable_loop: bool,
    /// Predicted RMSE of trial 10 relative to trial 1 (the recorded trial).
    pub error_ratio_10: Option<f64>,
    /// Predicted RMSE of trials 1..=10 \[m\] (trial 1 is the recorded one).
    pub predicted_rmse: Vec<f64>,
    /// Plant gain factor, when the member has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plant_gain: Option<f64>,
    /// Delay added to the plant \[samples\].
    pub delay: usize,
    /// The member's own model file, when it has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
}

/// The report over a set.
#[derive(Debug, Clone, Serialize)]
pub struct RobustReport {
    /// One entry per member, in set order.
    pub members: Vec<MemberReport>,
    /// Every member converges.
    pub all_converge: bool,
    /// Every member converges monotonically.
    pub all_monotonic: bool,
    /// The largest spectral radius over the stable members (none if none is stable).
    pub worst_spectral_radius: Option<f64>,
}

fn rms(x: &[f64]) -> f64 {
    (x.iter().map(|v| v * v).sum::<f64>() / x.len().max(1) as f64).sqrt()
}

fn stacked(blocks: &[Mat<f64>]) -> Mat<f64> {
    let p = blocks.first().map_or(0, |b| b.ncols());
    let n: usize = blocks.iter().map(|b| b.nrows()).sum();
    let mut out = Mat::zeros(n, p);
    let mut row = 0;
    for b in blocks {
        for j in 0..p {
            for i in 0..b.nrows() {
                out[(row + i, j)] = b[(i, j)];
            }
        }
        row += b.nrows();
    }
    out
}

impl Update {
    /// The update of `cfg` learning from `trials` (one cycle) with the model's loop `cl`.
    pub fn new(cl: &ClosedLoop, ts: f64, cfg: &KilcConfig, trials: &[RecordedTrial]) -> Result<Update> {
        if trials.is_empty() {
            return Err(KilcError::input("data", "no trials given"));
        }
        let basis = cfg.basis();
        let cols: Vec<Vec<Vec<f64>>> = trials.iter().map(|t| basis.columns(&t.r, ts)).collect();
        let phi = stacked(&cols.iter().map(|c| dense_regressor(&cl.apply_sp_columns(c))).collect::<Vec<_>>());
        let prior = crate::evidence::PriorFactor::from_config(cfg)?;
        let lm = learning_matrices(&phi, &prior, cfg.gamma)?;
        Ok(Update { config: cfg.clone(), ts, cl: cl.clone(), lm, trials: trials.to_vec(), cols })
    }

    /// The trial-to-trial map's measures and the predicted error for a member loop.
    pub fn assess(&self, member: &Member, member_cl: &ClosedLoop) -> MemberReport {
        let mut rep = MemberReport {
            name: member.name.clone(),
            spectral_radius: None,
            sigma_max: None,
            converges: false,
            monotonic: false,
            stable_loop: member_cl.is_stable(),
            error_ratio_10: None,
            predicted_rmse: Vec::new(),
            plant_gain: member.plant_gain,
            delay: member.delay,
            model: member.model_origin.clone(),
        };
        if !rep.stable_loop {
            return rep;
        }
        let phi_m = stacked(&self.cols.iter().map(|c| dense_regressor(&member_cl.apply_sp_columns(c))).collect::<Vec<_>>());
        if let Ok(c) = convergence(&self.lm, &phi_m, &member.name) {
            if c.spectral_radius.is_finite() && c.sigma_max.is_finite() {
                rep.spectral_radius = Some(c.spectral_radius);
                rep.sigma_max = Some(c.sigma_max);
                rep.converges = c.spectral_radius < 1.0;
                rep.monotonic = c.sigma_max < 1.0;
            }
        }
        rep.predicted_rmse = self.predict(member_cl, PREDICTED_TRIALS);
        if let (Some(first), Some(last)) = (rep.predicted_rmse.first(), rep.predicted_rmse.get(PREDICTED_TRIALS - 1)) {
            let q = last / first;
            rep.error_ratio_10 = q.is_finite().then_some(q);
        }
        if rep.predicted_rmse.iter().any(|v| !v.is_finite()) {
            rep.predicted_rmse.clear();
            rep.error_ratio_10 = None;
        }
        rep
    }

    /// Predicted RMSE over `trials` trials (all references of a cycle together), from the recorded one.
    pub fn predict(&self, member_cl: &ClosedLoop, trials: usize) -> Vec<f64> {
        let basis = self.config.basis();
        let mut e: Vec<Vec<f64>> = self.trials.iter().map(|t| t.e.clone()).collect();
        let mut f: Vec<Vec<f64>> = self.trials.iter().map(|t| t.f.clone()).collect();
        let all = |e: &[Vec<f64>]| rms(&e.concat());
        let mut out = vec![all(&e)];
        for _ in 1..trials {
            let y: Vec<f64> = e
                .iter()
                .zip(&f)
                .flat_map(|(ek, fk)| {
                    let jf = self.cl.apply_sp(fk);
                    ek.iter().zip(jf).map(|(a, b)| a + b).collect::<Vec<_>>()
                })
                .collect();
            let ym = Mat::from_fn(y.len(), 1, |i, _| y[i]);
            let theta_m = &self.lm.l * &ym;
            let theta: Vec<f64> = (0..theta_m.nrows()).map(|i| theta_m[(i, 0)]).collect();
            for (k, t) in self.trials.iter().enumerate() {
                let fnew = basis.apply(&t.r, self.ts, &theta);
                let df: Vec<f64> = fnew.iter().zip(&f[k]).map(|(a, b)| a - b).collect();
                let jdf = member_cl.apply_sp(&df);
                e[k].iter_mut().zip(jdf).for_each(|(ev, d)| *ev -= d);
                f[k] = fnew;
            }
            out.push(all(&e));
        }
        out
    }
}

/// Assess every member of `set` (built on `base`) for the update; errors (a member
/// that cannot be built) come before any computation.
pub fn assess_set(update: &Update, set: &PlantSet, base: &LoopModel, base_origin: &str) -> Result<RobustReport> {
    let loops: Vec<ClosedLoop> = set.members.iter().map(|m| m.closed_loop(base, base_origin)).collect::<Result<_>>()?;
    let members: Vec<MemberReport> = set.members.par_iter().zip(loops.par_iter()).map(|(m, cl)| update.assess(m, cl)).collect();
    Ok(summarise(members))
}

/// The summary of member reports.
pub fn summarise(members: Vec<MemberReport>) -> RobustReport {
    let all_converge = members.iter().all(|m| m.converges);
    let all_monotonic = members.iter().all(|m| m.monotonic);
    let worst = members.iter().filter_map(|m| m.spectral_radius).fold(None, |a: Option<f64>, v| Some(a.map_or(v, |a| a.max(v))));
    RobustReport { members, all_converge, all_monotonic, worst_spectral_radius: worst }
}
