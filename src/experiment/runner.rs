//! Runs trials of each method in closed-loop simulation, learning between trials.
//!
//! A method with `retune` set (a `[tuned]` method with `retune = "every"`) is
//! tuned again before every update after the first: on all trials recorded so
//! far, whose statistics (of the search space's largest structure) are
//! accumulated by the square-root update [`Statistics::combine`] (each new
//! trial's factor stacked under the stored one and re-triangularised; the
//! signals of earlier trials are never filtered again), warm-started from the
//! configuration of the previous update ([`crate::tune::warm`]). The update
//! itself learns from the newest trial, as for every other method.
use super::{Experiment, Method, Mismatch};
use crate::data::Trial;
use crate::error::Result;
use crate::evidence::{posterior, Statistics, TrialSignals};
use crate::model::{simulate_trial, LoopModel, Model};
use crate::rng::Rng;
use crate::robust::{MemberReport, RecordedTrial, Update};
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// One re-tune of a method with `retune = "every"`.
#[derive(Debug, Clone, Serialize)]
pub struct RetuneStep {
    /// The tune used trials 1..=`trials` (it chose the configuration of the update after trial `trials`).
    pub trials: usize,
    /// Wall time of the tune \[s\] (in `results.md`; not in `summary.json`, which is deterministic).
    #[serde(skip)]
    pub elapsed_s: f64,
    /// Evidence evaluations.
    pub evaluations: usize,
    /// Log evidence of the chosen configuration on those trials.
    pub log_evidence: f64,
    /// Kernel label and structure of the chosen configuration.
    pub chose: String,
}

/// The outcome of one method over all trials.
#[derive(Debug, Clone, Serialize)]
pub struct MethodRun {
    /// Method name.
    pub name: String,
    /// RMSE of the measured error per trial \[m\] (entry 0 is trial 1).
    pub rmse: Vec<f64>,
    /// Largest absolute measured error per trial \[m\].
    pub max_abs_error: Vec<f64>,
    /// RMSE of the last trial.
    pub final_rmse: f64,
    /// Max abs error of the last trial.
    pub final_max_abs_error: f64,
    /// Convergence of the update against the true system, where it differs from the
    /// model (the code of `kilc-tune robust`, with the final configuration and the
    /// run's first trial as the recorded one).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub convergence: Option<MemberReport>,
    /// The configuration of the last update.
    pub final_config: crate::config::KilcConfig,
    /// `||theta_{j+1} - theta_j||` per update after the first (entry 0: between the
    /// updates after trials 1 and 2), for the observed trial-to-trial contraction.
    pub theta_steps: Vec<f64>,
    /// The re-tunes (methods with `retune = "every"`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub retunes: Vec<RetuneStep>,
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

/// What [`run_methods_reporting`] reports while the methods run (from several threads).
#[derive(Debug, Clone, Copy)]
pub enum RunEvent<'a> {
    /// Trial `trial` (1-based) of `of` of method `method` is simulated and learned from.
    Trial {
        /// Method name.
        method: &'a str,
        /// The trial just done (1-based).
        trial: usize,
        /// Trials per method.
        of: usize,
    },
    /// Method `method` re-tuned (a method with `retune = "every"`).
    Retuned {
        /// Method name.
        method: &'a str,
        /// The re-tune.
        step: &'a RetuneStep,
    },
    /// Method `method` ran all its trials in `elapsed_s` seconds.
    Done {
        /// Method name.
        method: &'a str,
        /// Wall time of the method's trials \[s\].
        elapsed_s: f64,
    },
}

/// Simulate `exp.trials` trials of each method against `truth`, learning with `exp.model`.
///
/// Each method sees the same noise sequence (the generator is re-seeded per method).
/// `mismatch` describes the true system for the convergence measures; `None` means the
/// truth is the learning model, where the measures are identically zero and skipped.
pub fn run_methods(exp: &Experiment, truth: &Model, methods: &[Method], mismatch: Option<&Mismatch>) -> Result<Vec<MethodRun>> {
    run_methods_reporting(exp, truth, methods, mismatch, &|_| {})
}

/// [`run_methods`], calling `report` after every trial, re-tune and method.
pub fn run_methods_reporting(
    exp: &Experiment,
    truth: &Model,
    methods: &[Method],
    mismatch: Option<&Mismatch>,
    report: &(dyn Fn(RunEvent) + Sync),
) -> Result<Vec<MethodRun>> {
    let ts = exp.model.sample_time;
    let cl = exp.model.closed_loop();
    cl.ensure_stable("model")?;
    truth.closed_loop().ensure_stable("true system")?;
    let r = &exp.reference;
    methods
        .par_iter()
        .map(|method| {
            let started = Instant::now();
            let mut config = method.config.clone();
            let mut rng = Rng::new(exp.seed);
            let mut f = vec![0.0; r.len()];
            // theta_0 = 0: the first update's step is measured from zero.
            let mut theta = vec![0.0; config.basis().n_theta()];
            let mut theta_std = theta.clone();
            let mut last_post = None;
            let mut acc: Option<Statistics> = None;
            let mut retunes = Vec::new();
            let mut theta_steps = Vec::new();
            let mut recorded: Vec<TrialSignals> = Vec::new();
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
                let sig = TrialSignals { r: r.clone(), y };
                if let Some(t) = &method.retune {
                    let space = t.space.clone().unwrap_or_default();
                    let full = crate::basis::Basis {
                        fir: Some(crate::kernel::FirLayout { n_ac: space.max_n_ac(), n_c: space.max_n_c() }),
                        nonlinear: space.nonlinear.union(),
                    };
                    let new = Statistics::from_trials(&cl, ts, &full, std::slice::from_ref(&sig))?;
                    recorded.push(sig.clone());
                    acc = Some(match acc.take() {
                        None => new,
                        Some(a) => a.combine(&new)?,
                    });
                    // The update after trial 1 uses the configuration tuned on trial 1 (method.config).
                    if let (true, Some(stats)) = (j >= 1, &acc) {
                        let t0 = Instant::now();
                        let zeros = exp.model.plant.zeros();
                        // The signals so far serve only where the tuner grows an FIR order past the space's largest structure.
                        let source = crate::evidence::source::Trials { closed_loop: &cl, sample_time: ts, trials: &recorded };
                        let res = crate::tune::Tuner::new(stats)
                            .source(&source)
                            .space(&space)
                            .zeros(&zeros)
                            .seed(t.seed)
                            .start(Some(config.clone()))
                            .run()?;
                        config = res.best.clone();
                        config.elapsed_s = None;
                        let step = RetuneStep {
                            trials: j + 1,
                            elapsed_s: t0.elapsed().as_secs_f64(),
                            evaluations: res.evaluations,
                            log_evidence: res.best.log_evidence.unwrap_or(f64::NAN),
                            chose: format!(
                                "{}, n_ac = {}, n_c = {}",
                                config.kernel.label(),
                                config.n_ac.unwrap_or(0),
                                config.n_c.unwrap_or(0)
                            ),
                        };
                        report(RunEvent::Retuned { method: &method.name, step: &step });
                        retunes.push(step);
                    }
                }
                let stats = Statistics::from_trials(&cl, ts, &config.basis(), &[sig])?;
                let post = posterior(&stats, &config)?;
                if j > 0 && post.theta.len() == theta.len() {
                    theta_steps.push(post.theta.iter().zip(&theta).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt());
                }
                theta = post.theta.clone();
                theta_std = post.theta_std.clone();
                f = config.basis().apply(r, ts, &theta);
                last_post = Some(post);
                report(RunEvent::Trial { method: &method.name, trial: j + 1, of: exp.trials });
            }
            let convergence = match (mismatch, logs.first()) {
                (Some(mm), Some(first)) => {
                    let rec = RecordedTrial { r: first.r.clone(), e: first.e.clone(), f: first.f.clone() };
                    let update = Update::new(&cl, ts, &config, &[rec])?;
                    let member = mm.member();
                    let mcl = member.closed_loop(&LoopModel::Transfer(exp.model.clone()), "model")?;
                    Some(update.assess(&member, &mcl))
                }
                _ => None,
            };
            report(RunEvent::Done { method: &method.name, elapsed_s: started.elapsed().as_secs_f64() });
            Ok(MethodRun {
                name: method.name.clone(),
                final_rmse: *rmse.last().unwrap_or(&0.0),
                final_max_abs_error: *maxe.last().unwrap_or(&0.0),
                rmse,
                max_abs_error: maxe,
                convergence,
                final_config: config,
                theta_steps,
                retunes,
                logs,
                theta,
                theta_std,
                posterior: last_post,
            })
        })
        .collect()
}

/// The robust report of each run's final configuration over `set` (members on the
/// learning model), with `data`'s first trial as the recorded one.
pub fn robust_reports(
    exp: &Experiment,
    runs: &[MethodRun],
    set: &crate::robust::PlantSet,
) -> Result<Vec<(String, crate::robust::RobustReport)>> {
    let cl = exp.model.closed_loop();
    let base = LoopModel::Transfer(exp.model.clone());
    runs.iter()
        .map(|run| {
            let first = run.logs.first().ok_or_else(|| crate::KilcError::input("experiment", "a run without trials"))?;
            let rec = RecordedTrial { r: first.r.clone(), e: first.e.clone(), f: first.f.clone() };
            let update = Update::new(&cl, exp.model.sample_time, &run.final_config, &[rec])?;
            Ok((run.name.clone(), crate::robust::assess_set(&update, set, &base, "model")?))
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
    exp.model.closed_loop().ensure_stable("model")?;
    let r = &exp.reference;
    let mut rng = Rng::new(exp.seed);
    let sim = simulate_trial(truth, r, &vec![0.0; r.len()], &exp.settings, &mut rng);
    tune_on_trials(exp, &[TrialSignals { r: r.clone(), y: sim.e }], tuned, backend, progress)
}

/// Tune a configuration on recorded trials (`Y = e + J f` of each, as
/// [`recorded_signals`] gives them), learned with `exp.model`: the statistics of
/// the search space's largest structure, and the signals for orders past it.
pub fn tune_on_trials(
    exp: &Experiment,
    signals: &[TrialSignals],
    tuned: &super::file::TunedMethod,
    backend: &dyn crate::backend::EvidenceBackend,
    progress: crate::tune::Progress,
) -> Result<crate::tune::TuneResult> {
    let ts = exp.model.sample_time;
    let cl = exp.model.closed_loop();
    cl.ensure_stable("model")?;
    let space = tuned.space.clone().unwrap_or_default();
    let basis = crate::basis::Basis {
        fir: Some(crate::kernel::FirLayout { n_ac: space.max_n_ac(), n_c: space.max_n_c() }),
        nonlinear: space.nonlinear.union(),
    };
    let stats = Statistics::from_trials(&cl, ts, &basis, signals)?;
    let source = crate::evidence::source::Trials { closed_loop: &cl, sample_time: ts, trials: signals };
    let zeros = exp.model.plant.zeros();
    crate::tune::Tuner::new(&stats).source(&source).space(&space).zeros(&zeros).backend(backend).seed(tuned.seed).progress(progress).run()
}

/// The first `count` trials of `run` as the tuner takes them: the reference
/// and `Y = e + J f` (`J` of `exp.model`, the learning model), so that data
/// recorded with a feedforward (e.g. ILCBF's trials 2 and 3) can be tuned on.
pub fn recorded_signals(exp: &Experiment, run: &MethodRun, count: usize) -> Vec<TrialSignals> {
    let cl = exp.model.closed_loop();
    run.logs
        .iter()
        .take(count)
        .map(|log| {
            let jf = cl.apply_sp(&log.f);
            TrialSignals { r: log.r.clone(), y: log.e.iter().zip(&jf).map(|(e, g)| e + g).collect() }
        })
        .collect()
}
