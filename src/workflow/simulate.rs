//! `simulate` (and the demo): closed-loop trials of an experiment, phase by
//! phase, with progress and the wall time of each phase.
//!
//! Phases: `tune` (each tuned method's search on the first trial; methods with
//! the same space and seed share it), `trials` (every method's trials against
//! the learning model), `mismatch` (the same against each mismatched plant),
//! `robust` (the report over the `[robust]` set), `transfer` (the new
//! reference) and `outputs` (trial logs, summaries, results page, figures).
#[cfg(feature = "plots")]
use super::figures;
use super::inputs::{self, json_text};
use super::say::{progress_bar, Counter, PhaseTimes, Say, SearchProgress};
use crate::backend::cpu::CpuBackend;
use crate::data::fmt;
use crate::error::Result;
use crate::experiment::transfer::TransferRun;
use crate::experiment::{report, run_methods_reporting, Experiment, Method, MethodRun, Mismatch, Retune, RunEvent};
use crate::io::OutputSet;
use crate::learning::SELF_MODEL_NOTE;
use crate::model::Model;
use crate::robust::RobustReport;
use crate::tune::TuneResult;
use serde_json::json;
use std::path::Path;
use std::time::Instant;

/// Which parts of an experiment run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Parts {
    /// Every part.
    All,
    /// The main job: the parts not marked `full = true` ([`Experiment::main_parts`]).
    Main,
}

/// What `simulate` is asked to do.
#[derive(Debug, Clone, Copy)]
pub struct SimulateJob<'a> {
    /// The experiment.
    pub experiment: &'a Experiment,
    /// Which of its parts run.
    pub parts: Parts,
    /// Output folder.
    pub out: &'a Path,
    /// Also write the results page here.
    pub results: Option<&'a Path>,
    /// Write the PNG figures and `index.md`.
    pub plots: bool,
    /// Which stderr lines are printed.
    pub say: Say,
    /// Who writes the results page, for its header (`` `kilc-tune simulate` ``).
    pub made_by: &'a str,
}

/// What a simulation produced (its files are written).
#[derive(Debug, Clone)]
pub struct Simulated {
    /// The methods' runs against the learning model.
    pub nominal: Vec<MethodRun>,
    /// The runs on the new reference (empty without `[transfer]`).
    pub transfer: Vec<TransferRun>,
    /// Wall time of each phase.
    pub phases: PhaseTimes,
}

impl Simulated {
    /// The closing lines: final RMSE per method, the new reference, what was written.
    pub fn report(&self, out: &Path, results: Option<&Path>) -> String {
        let mut lines: Vec<String> = self
            .nominal
            .iter()
            .map(|run| format!("  {:<12} final RMSE {:.4} mm, max {:.4} mm", run.name, run.final_rmse * 1e3, run.final_max_abs_error * 1e3))
            .collect();
        if !self.transfer.is_empty() {
            lines.push("new reference, no new trials:".into());
            for run in &self.transfer {
                lines.push(format!("  {:<14} RMSE {:.4} mm, max {:.4} mm", run.name, run.rmse * 1e3, run.max_abs_error * 1e3));
            }
        }
        lines.push(format!("wrote {}/summary.json{}", out.display(), results.map_or(String::new(), |r| format!(" and {}", r.display()))));
        lines.join("\n")
    }
}

/// The results of the phases, for the outputs.
struct Study {
    exp: Experiment,
    tuned_result: Option<TuneResult>,
    nominal: Vec<MethodRun>,
    mismatch_runs: Vec<(Mismatch, Vec<MethodRun>)>,
    robust: Vec<(String, RobustReport)>,
    transfer: Vec<TransferRun>,
}

/// Run the experiment's parts and write the outputs, all or nothing.
pub fn simulate(job: &SimulateJob) -> Result<Simulated> {
    // Checked before the work; created only when the outputs are committed.
    let mut outputs = OutputSet::for_folder(job.out)?;
    if let Some(r) = job.results {
        outputs.expect(r)?;
    }
    for name in ["summary.json", "results.md", "index.md"] {
        outputs.expect(&job.out.join(name))?;
    }
    let say = job.say;
    let mut phases = PhaseTimes::default();
    let mut exp = match job.parts {
        Parts::All => job.experiment.clone(),
        Parts::Main => job.experiment.main_parts(),
    };
    let tuned_result = tune_methods(&mut exp, say, &mut phases)?;
    let exp = exp;
    say.note(&format!("simulating {} trials of {} method(s), N = {} samples", exp.trials, exp.methods.len(), exp.reference.len()));
    let nominal = phases.time("trials", || run_with_progress(&exp, &exp.model, None, say))?;
    let mut mismatch_runs = Vec::new();
    for mm in &exp.mismatches {
        say.note(&format!("mismatch run '{}': {}", mm.name, mm.label()));
        let truth = mm.truth(&exp.model);
        mismatch_runs.push((mm.clone(), phases.time("mismatch", || run_with_progress(&exp, &truth, Some(mm), say))?));
    }
    let robust = match &exp.robust {
        Some(set) => {
            let runs = mismatch_runs.first().map_or(&nominal, |(_, runs)| runs);
            say.note(&format!("robust report: {} method(s) over {} plant(s)", runs.len(), set.members.len()));
            phases.time("robust", || crate::experiment::robust_reports(&exp, runs, set))?
        }
        None => Vec::new(),
    };
    let transfer = match &exp.transfer {
        Some(tr) => {
            say.note(&format!(
                "new reference (N = {} samples): the learned feedforward of {} method(s){}, no new trials",
                tr.reference.len(),
                nominal.len(),
                if tr.lifted { " and lifted ILC" } else { "" }
            ));
            phases.time("transfer", || crate::experiment::transfer::run(&exp, &nominal))?
        }
        None => Vec::new(),
    };
    say.note(if job.plots {
        "writing trial logs, summaries, the results page and figures"
    } else {
        "writing trial logs, summaries and the results page"
    });
    let study = Study { exp, tuned_result, nominal, mismatch_runs, robust, transfer };
    phases.time("outputs", || write_outputs(outputs, job, &study))?;
    Ok(Simulated { nominal: study.nominal, transfer: study.transfer, phases })
}

/// The tune on trial 1 of each tuned method, shared between methods of the same
/// space and seed; adds each as a method. Returns the first tune's result.
fn tune_methods(exp: &mut Experiment, say: Say, phases: &mut PhaseTimes) -> Result<Option<TuneResult>> {
    let mut first_tunes: Vec<(crate::experiment::TunedMethod, TuneResult)> = Vec::new();
    for t in exp.tuned.clone() {
        let shared = first_tunes.iter().find(|(u, _)| u.space == t.space && u.seed == t.seed).map(|(_, r)| r.clone());
        let res = match shared {
            Some(r) => r,
            None => {
                say.note(&format!("tuning '{}' on the first recorded trial (marginal likelihood, CPU backend)", t.name));
                let progress = SearchProgress::new(say, true);
                let t0 = Instant::now();
                let r = crate::experiment::tune_on_first_trial(exp, &exp.model, &t, &CpuBackend, &|d, n, s| progress.report(d, n, s));
                progress.finish();
                phases.add("tune", t0.elapsed().as_secs_f64());
                let r = r?;
                say.note(&format!("  {}", crate::pipeline::best_summary(&r.best, &r)));
                r
            }
        };
        let mut cfg = res.best.clone();
        cfg.elapsed_s = None;
        let retune = (t.retune == Retune::Every).then(|| t.clone());
        exp.methods.push(Method { name: t.name.clone(), config: cfg, retune });
        first_tunes.push((t, res));
    }
    Ok(first_tunes.into_iter().next().map(|(_, r)| r))
}

/// The methods' trials against `truth`, with a bar of trials done (on a
/// terminal) and a line per re-tune and per finished method.
fn run_with_progress(exp: &Experiment, truth: &Model, mismatch: Option<&Mismatch>, say: Say) -> Result<Vec<MethodRun>> {
    let trials = Counter::new(progress_bar(say), (exp.trials * exp.methods.len()) as u64, "trials");
    let bar = trials.bar();
    let line = |text: String| {
        if bar.drawn() {
            bar.println(&text);
        } else {
            say.note(&text);
        }
    };
    let report = |event: RunEvent| match event {
        RunEvent::Trial { .. } => trials.inc(),
        RunEvent::Retuned { method, step } => line(format!(
            "  {method}: re-tuned on trials 1..{} in {:.1} s ({} evaluations, {})",
            step.trials, step.elapsed_s, step.evaluations, step.chose
        )),
        RunEvent::Done { method, elapsed_s } => line(format!("  {method}: {} trials in {elapsed_s:.2} s", exp.trials)),
    };
    let runs = run_methods_reporting(exp, truth, &exp.methods, mismatch, &report);
    bar.finish();
    runs
}

/// Stage every output of the study and commit them.
fn write_outputs(mut outputs: OutputSet, job: &SimulateJob, study: &Study) -> Result<()> {
    let (out, exp) = (job.out, &study.exp);
    let (nominal, transfer) = (&study.nominal, &study.transfer);
    let mut write_logs = |group: &str, runs: &[MethodRun]| -> Result<()> {
        for run in runs {
            for (j, log) in run.logs.iter().enumerate() {
                let path = out.join(group).join(&run.name).join(format!("trial_{:02}.csv", j + 1));
                // Spooled: the CSV text of every trial is not held in memory until the commit.
                outputs.write_spooled(&path, log.to_csv().as_bytes())?;
            }
        }
        Ok(())
    };
    write_logs("nominal", nominal)?;
    for (mm, runs) in &study.mismatch_runs {
        write_logs(&mm.name, runs)?;
    }
    let summary = json!({
        "methods": nominal,
        "mismatch": study.mismatch_runs.iter().map(|(mm, runs)| json!({"name": mm.name, "plant_gain": mm.plant_gain, "delay": mm.delay, "methods": runs, "note": "convergence measures against the true (mismatched) plant"})).collect::<Vec<_>>(),
        "robust": study.robust.iter().map(|(name, rep)| json!({"method": name, "report": rep})).collect::<Vec<_>>(),
        "note": SELF_MODEL_NOTE,
    });
    outputs.write(&out.join("summary.json"), json_text(&summary, true)?.as_bytes())?;
    if let Some(res) = &study.tuned_result {
        outputs.write(&out.join("tuned").join("best.json"), res.best.to_json().as_bytes())?;
        outputs.write(&out.join("tuned").join("candidates.csv"), crate::tune::output::candidates_csv(res).as_bytes())?;
    }
    if let Some(tr) = &exp.transfer {
        let mut csv = String::from("t,r\n");
        for (i, r) in tr.reference.iter().enumerate() {
            csv.push_str(&format!("{},{}\n", fmt(i as f64 * exp.model.sample_time), fmt(*r)));
        }
        outputs.write(&out.join("transfer").join("reference.csv"), csv.as_bytes())?;
        for run in transfer {
            if let Some(file) = &run.posterior {
                let dir = out.join("transfer").join(&run.name);
                outputs.write(&dir.join("posterior.json"), file.to_json().as_bytes())?;
                let (f, f_std) = file.feedforward(&tr.reference);
                outputs.write(&dir.join("feedforward.csv"), inputs::reference_feedforward_csv(&tr.reference, &f, &f_std).as_bytes())?;
            }
        }
        outputs.write(&out.join("transfer").join("summary.json"), json_text(&json!({"methods": transfer}), true)?.as_bytes())?;
    }
    let mut page = report::results_page(exp, nominal, &study.mismatch_runs, &study.robust, job.made_by);
    page.push_str(&report::transfer_section(exp, transfer));
    outputs.write(&out.join("results.md"), page.as_bytes())?;
    if let Some(r) = job.results {
        outputs.write(r, page.as_bytes())?;
    }
    #[cfg(not(feature = "plots"))]
    if job.plots {
        super::no_figures("the figures and index.md of the study");
    }
    #[cfg(feature = "plots")]
    if job.plots {
        stage_figures(&mut outputs, out, study)?;
    }
    outputs.commit()
}

/// The figures of the study and `index.md`.
#[cfg(feature = "plots")]
fn stage_figures(outputs: &mut OutputSet, out: &Path, study: &Study) -> Result<()> {
    let exp = &study.exp;
    let nominal = &study.nominal;
    let mut index = figures::Index::default();
    let floor = exp.measurement_floor();
    figures::experiment(&mut index, outputs, out, exp.model.sample_time, &exp.reference, nominal, floor)?;
    if let Some(run) = nominal.iter().rev().find(|r| r.theta.len() > 1) {
        if let Some(m) = exp.methods.iter().find(|m| m.name == run.name) {
            figures::impulse(&mut index, outputs, out, "impulse_response.png", &run.theta, &run.theta_std, &m.config)?;
        }
    }
    if let Some(res) = &study.tuned_result {
        figures::tuning(&mut index, outputs, out, res)?;
    }
    if !study.robust.is_empty() {
        let png = crate::report::robust_png(crate::report::DEFAULT_SIZE, &robust_series(&study.robust), "plant gain (x model)");
        index.figure(
            outputs,
            out,
            "robust.png",
            "robust convergence of each method's final configuration over the `[robust]` set (worst member over the delays at each gain)",
            png,
        )?;
    }
    if let Some(tr) = &exp.transfer {
        figures::transfer(&mut index, outputs, out, exp.model.sample_time, &tr.reference, &study.transfer)?;
    }
    index.finish(outputs, out, "index.md")
}

/// One curve per method: the worst member over the delays at each gain (12 curves would not read).
#[cfg(feature = "plots")]
fn robust_series(robust: &[(String, RobustReport)]) -> Vec<crate::report::RobustSeries> {
    robust
        .iter()
        .map(|(name, rep)| {
            let mut gains: Vec<f64> = rep.members.iter().filter_map(|m| m.plant_gain).collect();
            gains.sort_by(f64::total_cmp);
            gains.dedup();
            let delays: std::collections::BTreeSet<usize> = rep.members.iter().map(|m| m.delay).collect();
            let pts = gains
                .iter()
                .filter_map(|g| {
                    let at: Vec<_> = rep.members.iter().filter(|m| m.plant_gain == Some(*g)).collect();
                    let rho = at.iter().map(|m| m.spectral_radius).try_fold(0.0f64, |a, v| v.map(|v| a.max(v)))?;
                    let sig = at.iter().map(|m| m.sigma_max).try_fold(0.0f64, |a, v| v.map(|v| a.max(v)))?;
                    Some((*g, rho, sig))
                })
                .collect();
            let d: Vec<String> = delays.iter().map(|d| d.to_string()).collect();
            (format!("{name} (worst of delays {})", d.join(", ")), pts)
        })
        .collect()
}
