//! The commands behind `kilc-tune`.
use super::{figures, BackendChoice, Command};
use crate::backend::cpu::CpuBackend;
use crate::config::KilcConfig;
use crate::data::{fmt, ColumnMap, ReadOptions, Trial};
use crate::evidence::{posterior, Statistics, TrialSignals};
use crate::experiment::{report, run_methods, Experiment};
use crate::io::OutputSet;
use crate::learning::SELF_MODEL_NOTE;
use crate::model::{ClosedLoop, LoopModel};
use crate::output::{check_file_destination, check_folder_destination};
use crate::posterior_file::{DataIdentity, PosteriorFile};
use crate::tune::candidate::Stage;
use crate::tune::space::SearchSpace;
use anyhow::Result;
use serde_json::json;
use std::path::{Path, PathBuf};

/// Run one command.
pub fn dispatch(cmd: Command) -> Result<()> {
    match cmd {
        Command::Devices { json } => devices(json),
        Command::Inspect { model, samples, json } => inspect(&model, samples, json),
        Command::Learn { model, data, columns, config, out, posterior, json, no_plots } => {
            let data = Data { paths: &data, columns: columns.as_deref() };
            learn(&model, &data, &config, &out, posterior.as_deref(), json, !no_plots)
        }
        Command::Apply { posterior, reference, columns, out, json } => apply(&posterior, &reference, columns.as_deref(), &out, json),
        Command::Evidence { model, data, columns, config, noise_variance, json } => {
            evidence(&model, &Data { paths: &data, columns: columns.as_deref() }, &config, noise_variance, json)
        }
        Command::Tune { model, data, columns, space, backend, seed, out, start, accumulate, json, quiet, no_warnings, no_plots } => {
            let warm = Warm { start: start.as_deref(), accumulate: accumulate.as_deref() };
            let say = Say { progress: !quiet, warnings: !no_warnings };
            let data = Data { paths: &data, columns: columns.as_deref() };
            tune(&model, &data, space.as_deref(), backend, seed, &out, &warm, json, say, !no_plots)
        }
        Command::Robust { model, config, data, columns, set, json, out } => {
            robust(&model, &config, &Data { paths: &data, columns: columns.as_deref() }, &set, json, out.as_deref())
        }
        Command::Simulate { experiment, out, results, no_plots } => {
            let exp = Experiment::load(&experiment)?;
            simulate(&exp, &out, results.as_deref(), !no_plots)
        }
        Command::Demo { out, results, no_plots } => {
            let exp = Experiment::printer()?;
            let results = results.or_else(|| {
                let default = PathBuf::from("experiments/printer");
                default.is_dir().then(|| default.join("results.md"))
            });
            simulate(&exp, &out, results.as_deref(), !no_plots)
        }
    }
}

/// A model file of either kind and its closed loop, refused unless stable.
fn load_stable(path: &Path) -> Result<(LoopModel, ClosedLoop)> {
    let model = LoopModel::load(path)?;
    let cl = model.closed_loop().map_err(|e| e.at(&path.display().to_string()))?;
    cl.ensure_stable(&path.display().to_string())?;
    Ok((model, cl))
}

fn inspect(path: &Path, samples: usize, as_json: bool) -> Result<()> {
    let model = LoopModel::load(path)?;
    let cl = model.closed_loop().map_err(|e| e.at(&path.display().to_string()))?;
    let poles: Vec<[f64; 2]> = cl.poles().iter().map(|p| [p.re, p.im]).collect();
    let stable = cl.is_stable();
    let measured = cl.measured().map(|m| (m.sp.len(), m.s.as_ref().map(|s| s.len())));
    if as_json {
        let mut v = json!({
            "stable": stable,
            "closed_loop_poles": poles,
            "impulse_sp": cl.impulse_sp(samples),
            "impulse_s": cl.try_impulse_s(samples),
        });
        if let Some((n_sp, n_s)) = measured {
            v["source"] = json!("measured impulse responses");
            v["sp_samples"] = json!(n_sp);
            v["s_samples"] = json!(n_s);
            v["note"] = json!("a measured (finite) impulse response has no poles and is stable; samples beyond the file are zero");
        } else {
            v["source"] = json!("plant and controller");
        }
        emit(&serde_json::to_string(&v)?)?;
    } else if let Some((n_sp, n_s)) = measured {
        let s_text = n_s.map_or("S not given".to_string(), |n| format!("S: {n} samples"));
        emit(&format!(
            "model {}: sample time {} s, closed loop given as measured impulse responses (SP: {n_sp} samples, {s_text}; zero beyond); no poles to report",
            path.display(),
            model.sample_time(),
        ))?;
    } else {
        let mut text = format!(
            "model {}: sample time {} s, closed loop {}",
            path.display(),
            model.sample_time(),
            if stable { "stable" } else { "UNSTABLE" }
        );
        for p in &poles {
            text.push_str(&format!("\n  pole {:+.6} {:+.6}j  |p| = {:.6}", p[0], p[1], (p[0] * p[0] + p[1] * p[1]).sqrt()));
        }
        emit(&text)?;
    }
    Ok(())
}

/// The `--data` files of a command and its `--columns` mapping.
struct Data<'a> {
    paths: &'a [PathBuf],
    columns: Option<&'a str>,
}

/// How to read the logs: the model file's `[data]` mapping, overridden by
/// `--columns`, and the model's sample time for the check of `t`.
fn read_options(model_path: &Path, sample_time: f64, columns: Option<&str>) -> Result<ReadOptions> {
    let mut map = ColumnMap::from_model_file(model_path)?;
    if let Some(text) = columns {
        map = map.overridden_by(&ColumnMap::parse_cli(text)?);
    }
    Ok(ReadOptions { columns: map, sample_time: Some(sample_time) })
}

/// Read trial files (CSV, or MAT with one or several trials each) and form `Y = e + J f` for each trial.
fn load_trials(
    data: &Data,
    model_path: &Path,
    model: &LoopModel,
    cl: &ClosedLoop,
    cfg: &KilcConfig,
    config_path: &Path,
) -> Result<Vec<(Trial, TrialSignals)>> {
    let opts = read_options(model_path, model.sample_time(), data.columns)?;
    let paths = data.paths;
    let mut trials = Vec::with_capacity(paths.len());
    for p in paths {
        trials.extend(crate::data::read_trials(p, &opts)?);
    }
    let mut out = Vec::with_capacity(trials.len());
    for trial in trials {
        for w in &trial.warnings {
            eprintln!("warning: {w}");
        }
        cfg.basis().check_length(
            trial.len(),
            &format!("{}: n_ac + n_c (data {} has {} samples)", config_path.display(), trial.origin, trial.len()),
        )?;
        let sig = crate::pipeline::trial_signals(cl, &trial.r, &trial.e, &trial.f);
        out.push((trial, sig));
    }
    let names: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
    crate::pipeline::check_excitation(out.iter().map(|(t, _)| &t.r[..]), &names)?;
    Ok(out)
}

fn statistics(model: &LoopModel, cl: &ClosedLoop, cfg: &KilcConfig, trials: &[(Trial, TrialSignals)]) -> Result<Statistics> {
    let signals: Vec<TrialSignals> = trials.iter().map(|(_, s)| s.clone()).collect();
    Ok(Statistics::from_trials(cl, model.sample_time(), &cfg.basis(), &signals)?)
}

/// The identity of the data a posterior is learned from (one file entry per
/// trial: `log.mat (trial 2 of 3)` for a MAT file of several).
fn data_identity(trials: &[(Trial, TrialSignals)]) -> DataIdentity {
    let lens: Vec<usize> = trials.iter().map(|(t, _)| t.len()).collect();
    DataIdentity {
        trials: lens.len(),
        samples: lens.iter().sum(),
        samples_per_trial: lens,
        files: trials.iter().map(|(t, _)| t.origin.clone()).collect(),
    }
}

#[allow(clippy::too_many_arguments)]
fn learn(
    model_path: &Path,
    data: &Data,
    config_path: &Path,
    out: &Path,
    posterior_path: Option<&Path>,
    as_json: bool,
    plots: bool,
) -> Result<()> {
    check_file_destination(out)?;
    if let Some(p) = posterior_path {
        check_file_destination(p)?;
    }
    let (model, cl) = load_stable(model_path)?;
    let cfg = KilcConfig::load(config_path)?;
    let trials = load_trials(data, model_path, &model, &cl, &cfg, config_path)?;
    let stats = statistics(&model, &cl, &cfg, &trials)?;
    let post = posterior(&stats, &cfg)?;
    let ts = model.sample_time();
    let last_r = &trials.last().ok_or_else(|| anyhow::anyhow!("no --data given"))?.1.r;
    let (f, f_std) = post.feedforward(last_r, ts);
    let mut outputs = OutputSet::new();
    let ff = if crate::data::is_mat_path(out) {
        crate::data::mat_write::column_vectors(&[("r", last_r), ("f", &f), ("f_std", &f_std)])
    } else {
        feedforward_csv(&f, &f_std).into_bytes()
    };
    outputs.write(out, &ff)?;
    if let Some(p) = posterior_path {
        let file = PosteriorFile::from_posterior(&post, ts, data_identity(&trials));
        outputs.write(p, file.to_json().as_bytes())?;
    }
    if plots {
        let (trial, sig) = trials.last().ok_or_else(|| anyhow::anyhow!("no --data given"))?;
        let (pred, std) = post.predicted_error(&cl, &sig.r, &sig.y, ts);
        let dir = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let prefix = format!("{}_", out.file_stem().map_or("learn".into(), |s| s.to_string_lossy().to_string()));
        let mut index = figures::Index::default();
        figures::learned(&mut index, &mut outputs, dir, &prefix, ts, &post, &trial.e, &pred, &std)?;
        index.number("log evidence", post.log_evidence.map_or("n/a (gamma = 0)".into(), |v| format!("{v:.6}")));
        index.number("parameters", post.theta.len().to_string());
        index.finish(&mut outputs, dir, &format!("{prefix}index.md"))?;
    }
    outputs.commit()?;
    if as_json {
        let v = json!({
            "theta": post.theta,
            "theta_std": post.theta_std,
            "log_evidence": post.log_evidence,
            "n_theta": post.theta.len(),
        });
        emit(&serde_json::to_string(&v)?)?;
    } else {
        eprintln!(
            "learned {} parameters from {} trial(s), {} samples; log evidence {}; feedforward written to {}",
            post.theta.len(),
            trials.len(),
            stats.n_samples,
            post.log_evidence.map_or("n/a (gamma = 0)".into(), |v| format!("{v:.6}")),
            out.display()
        );
    }
    Ok(())
}

/// `apply`: the feedforward of a posterior file on a reference CSV.
fn apply(posterior_path: &Path, reference: &Path, columns: Option<&str>, out: &Path, as_json: bool) -> Result<()> {
    check_file_destination(out)?;
    let post = PosteriorFile::load(posterior_path)?;
    let map = columns.map(ColumnMap::parse_cli).transpose()?.unwrap_or_default();
    let r = crate::data::read_reference(reference, &ReadOptions { columns: map, sample_time: Some(post.sample_time) })?;
    let (f, f_std) = post.feedforward(&r);
    if let Some(i) = f.iter().chain(&f_std).position(|v| !v.is_finite()) {
        return Err(crate::KilcError::numerical(
            format!("feedforward of {} on {}", posterior_path.display(), reference.display()),
            format!("sample {} is not finite", i % r.len().max(1)),
        )
        .into());
    }
    let mut csv = String::from("r,f,f_std\n");
    for ((a, b), c) in r.iter().zip(&f).zip(&f_std) {
        csv.push_str(&format!("{},{},{}\n", fmt(*a), fmt(*b), fmt(*c)));
    }
    let mut outputs = OutputSet::new();
    outputs.write(out, csv.as_bytes())?;
    outputs.commit()?;
    let max_f = f.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let max_std = f_std.iter().fold(0.0f64, |a, v| a.max(*v));
    if as_json {
        emit(&serde_json::to_string(&json!({
            "samples": r.len(),
            "max_abs_f": max_f,
            "max_f_std": max_std,
            "n_theta": post.theta.len(),
            "learned_from": {"trials": post.data.trials, "samples": post.data.samples},
            "out": out.display().to_string(),
        }))?)?;
    } else {
        eprintln!(
            "feedforward on {} samples (max |f| {max_f:.6e}, max f_std {max_std:.6e}) from a posterior of {} parameters learned on {} trial(s); written to {}",
            r.len(),
            post.theta.len(),
            post.data.trials,
            out.display()
        );
    }
    Ok(())
}

fn evidence(model_path: &Path, data: &Data, config_path: &Path, noise_variance: Option<f64>, as_json: bool) -> Result<()> {
    let (model, cl) = load_stable(model_path)?;
    let cfg = KilcConfig::load(config_path)?;
    if cfg.gamma <= 0.0 {
        return Err(crate::KilcError::input(
            format!("{}: gamma", config_path.display()),
            "the evidence needs gamma > 0 (gamma = 0 is least squares)",
        )
        .into());
    }
    let trials = load_trials(data, model_path, &model, &cl, &cfg, config_path)?;
    let stats = statistics(&model, &cl, &cfg, &trials)?;
    let signals: Vec<TrialSignals> = trials.iter().map(|(_, s)| s.clone()).collect();
    let lp = crate::evidence::refined::log_evidence(&stats, &cl, model.sample_time(), &cfg, &signals)?;
    let criteria = super::criteria::evidence_criteria(&cl, model.sample_time(), &cfg, &stats, &signals, noise_variance)?;
    if as_json {
        let out = json!({"log_evidence": lp, "n_samples": stats.n_samples, "n_theta": stats.n_theta(), "criteria": criteria});
        emit(&serde_json::to_string(&out)?)?;
    } else {
        emit(&format!("log evidence {lp:.9} ({} samples, {} parameters)", stats.n_samples, stats.n_theta()))?;
        emit(&super::criteria::summary_line(&criteria))?;
    }
    Ok(())
}

fn simulate(exp: &Experiment, out: &Path, results: Option<&Path>, plots: bool) -> Result<()> {
    // Checked before the work; created only when the outputs are committed.
    check_folder_destination(out)?;
    if let Some(r) = results {
        check_file_destination(r)?;
    }
    let mut exp = exp.clone();
    let mut tuned_result: Option<crate::tune::TuneResult> = None;
    let mut first_tunes: Vec<(crate::experiment::TunedMethod, crate::tune::TuneResult)> = Vec::new();
    for t in exp.tuned.clone() {
        // Tuned methods with the same search (space and seed) share the tune on trial 1.
        let shared = first_tunes.iter().find(|(u, _)| u.space == t.space && u.seed == t.seed).map(|(_, r)| r.clone());
        let res = match shared {
            Some(r) => r,
            None => {
                eprintln!("tuning '{}' on the first recorded trial (marginal likelihood, CPU backend)", t.name);
                let r = crate::experiment::tune_on_first_trial(&exp, &exp.model, &t, &CpuBackend, &|_, _, _| {})?;
                eprintln!("  {}", crate::pipeline::best_summary(&r.best, &r));
                r
            }
        };
        let mut cfg = res.best.clone();
        cfg.elapsed_s = None;
        let retune = (t.retune == crate::experiment::Retune::Every).then(|| t.clone());
        exp.methods.push(crate::experiment::Method { name: t.name.clone(), config: cfg, retune });
        if tuned_result.is_none() {
            tuned_result = Some(res.clone());
        }
        first_tunes.push((t, res));
    }
    let exp = &exp;
    eprintln!("simulating {} trials of {} method(s), N = {} samples", exp.trials, exp.methods.len(), exp.reference.len());
    let nominal = run_methods(exp, &exp.model, &exp.methods, None)?;
    let mut mismatch_runs = Vec::new();
    for mm in &exp.mismatches {
        eprintln!("mismatch run '{}': {}", mm.name, mm.label());
        let truth = mm.truth(&exp.model);
        mismatch_runs.push((mm.clone(), run_methods(exp, &truth, &exp.methods, Some(mm))?));
    }
    let robust = match (&exp.robust, mismatch_runs.first()) {
        (Some(set), Some((_, runs))) => crate::experiment::robust_reports(exp, runs, set)?,
        (Some(set), None) => crate::experiment::robust_reports(exp, &nominal, set)?,
        (None, _) => Vec::new(),
    };
    let transfer = crate::experiment::transfer::run(exp, &nominal)?;
    let mut outputs = OutputSet::new();
    let mut write_logs = |group: &str, runs: &[crate::experiment::MethodRun]| -> Result<()> {
        for run in runs {
            for (j, log) in run.logs.iter().enumerate() {
                let path = out.join(group).join(&run.name).join(format!("trial_{:02}.csv", j + 1));
                outputs.write(&path, log.to_csv().as_bytes())?;
            }
        }
        Ok(())
    };
    write_logs("nominal", &nominal)?;
    for (mm, runs) in &mismatch_runs {
        write_logs(&mm.name, runs)?;
    }
    let summary = json!({
        "methods": nominal,
        "mismatch": mismatch_runs.iter().map(|(mm, runs)| json!({"name": mm.name, "plant_gain": mm.plant_gain, "delay": mm.delay, "methods": runs, "note": "convergence measures against the true (mismatched) plant"})).collect::<Vec<_>>(),
        "robust": robust.iter().map(|(name, rep)| json!({"method": name, "report": rep})).collect::<Vec<_>>(),
        "note": SELF_MODEL_NOTE,
    });
    outputs.write(&out.join("summary.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
    if let Some(res) = &tuned_result {
        outputs.write(&out.join("tuned").join("best.json"), res.best.to_json().as_bytes())?;
        outputs.write(&out.join("tuned").join("candidates.csv"), crate::tune::output::candidates_csv(res).as_bytes())?;
    }
    if let Some(tr) = &exp.transfer {
        let mut csv = String::from("t,r\n");
        for (i, r) in tr.reference.iter().enumerate() {
            csv.push_str(&format!("{},{}\n", fmt(i as f64 * exp.model.sample_time), fmt(*r)));
        }
        outputs.write(&out.join("transfer").join("reference.csv"), csv.as_bytes())?;
        for run in &transfer {
            if let Some(file) = &run.posterior {
                let dir = out.join("transfer").join(&run.name);
                outputs.write(&dir.join("posterior.json"), file.to_json().as_bytes())?;
                let (f, f_std) = file.feedforward(&tr.reference);
                let mut ff = String::from("r,f,f_std\n");
                for ((a, b), c) in tr.reference.iter().zip(&f).zip(&f_std) {
                    ff.push_str(&format!("{},{},{}\n", fmt(*a), fmt(*b), fmt(*c)));
                }
                outputs.write(&dir.join("feedforward.csv"), ff.as_bytes())?;
            }
        }
        outputs
            .write(&out.join("transfer").join("summary.json"), serde_json::to_string_pretty(&json!({"methods": transfer}))?.as_bytes())?;
    }
    let mut page = report::results_page(exp, &nominal, &mismatch_runs, &robust);
    page.push_str(&report::transfer_section(exp, &transfer));
    outputs.write(&out.join("results.md"), page.as_bytes())?;
    if let Some(r) = results {
        outputs.write(r, page.as_bytes())?;
    }
    if plots {
        let mut index = figures::Index::default();
        let floor = exp.measurement_floor();
        figures::experiment(&mut index, &mut outputs, out, exp.model.sample_time, &exp.reference, &nominal, floor)?;
        if let Some(run) = nominal.iter().rev().find(|r| r.theta.len() > 1) {
            if let Some(m) = exp.methods.iter().find(|m| m.name == run.name) {
                figures::impulse(&mut index, &mut outputs, out, "impulse_response.png", &run.theta, &run.theta_std, &m.config)?;
            }
        }
        if let Some(res) = &tuned_result {
            figures::tuning(&mut index, &mut outputs, out, res)?;
        }
        if !robust.is_empty() {
            // One curve per method: the worst member over the delays at each gain (12 curves would not read).
            let series: Vec<crate::report::RobustSeries> = robust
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
                .collect();
            let png = crate::report::robust_png(crate::report::DEFAULT_SIZE, &series, "plant gain (x model)");
            index.figure(
                &mut outputs,
                out,
                "robust.png",
                "robust convergence of each method's final configuration over the `[robust]` set (worst member over the delays at each gain)",
                png,
            )?;
        }
        if let Some(tr) = &exp.transfer {
            figures::transfer(&mut index, &mut outputs, out, exp.model.sample_time, &tr.reference, &transfer)?;
        }
        index.finish(&mut outputs, out, "index.md")?;
    }
    outputs.commit()?;
    for run in &nominal {
        eprintln!("  {:<12} final RMSE {:.4} mm, max {:.4} mm", run.name, run.final_rmse * 1e3, run.final_max_abs_error * 1e3);
    }
    if !transfer.is_empty() {
        eprintln!("new reference, no new trials:");
        for run in &transfer {
            eprintln!("  {:<14} RMSE {:.4} mm, max {:.4} mm", run.name, run.rmse * 1e3, run.max_abs_error * 1e3);
        }
    }
    eprintln!("wrote {}/summary.json{}", out.display(), results.map_or(String::new(), |r| format!(" and {}", r.display())));
    Ok(())
}

/// What `tune` prints on stderr besides errors.
#[derive(Debug, Clone, Copy)]
struct Say {
    /// The progress bar, backend and summary lines (`--quiet` turns them off).
    progress: bool,
    /// Warnings about the answer and the inputs (`--no-warnings` turns them off).
    warnings: bool,
}

impl Say {
    fn warn(&self, text: &str) {
        if self.warnings {
            eprintln!("warning: {text}");
        }
    }
}

/// A digest of a trial's samples (`r`, `e`, `f`, exact bits): equal digests are the same recording.
fn trial_digest(t: &Trial) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in t.r.iter().chain(&t.e).chain(&t.f).chain([&(t.len() as f64)]) {
        for b in v.to_bits().to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

/// `tune`'s warm-start and accumulation inputs.
struct Warm<'a> {
    start: Option<&'a Path>,
    accumulate: Option<&'a Path>,
}

/// A start configuration: a posterior file's configuration or a configuration JSON (best.json).
fn load_start(path: &Path) -> Result<KilcConfig> {
    let text = crate::io::read_text(path)?;
    let origin = path.display().to_string();
    let is_posterior = serde_json::from_str::<serde_json::Value>(&text)
        .ok()
        .and_then(|v| v.get("format").and_then(|f| f.as_str()).map(|f| f == crate::posterior_file::FORMAT))
        .unwrap_or(false);
    let cfg = if is_posterior { PosteriorFile::from_json_str(&text, &origin)?.config } else { KilcConfig::from_json_str(&text, &origin)? };
    if !(cfg.gamma > 0.0) {
        return Err(crate::KilcError::input(
            format!("{origin}: gamma"),
            "a warm start needs gamma > 0 (the tuner works in ratios to gamma)",
        )
        .into());
    }
    Ok(cfg)
}

/// The first samples of the impulse response of `SP` (identifies the model in a statistics file).
fn sp_head(cl: &ClosedLoop) -> Vec<f64> {
    cl.apply_sp(&(0..crate::stats_file::SP_HEAD).map(|k| if k == 0 { 1.0 } else { 0.0 }).collect::<Vec<_>>())
}

#[allow(clippy::too_many_arguments)]
fn tune(
    model_path: &Path,
    data: &Data,
    space_path: Option<&Path>,
    backend: BackendChoice,
    seed: u64,
    out: &Path,
    warm: &Warm,
    as_json: bool,
    say: Say,
    plots: bool,
) -> Result<()> {
    let quiet = !say.progress;
    let (model, cl) = load_stable(model_path)?;
    let space = match space_path {
        Some(p) => SearchSpace::from_toml_str(&crate::io::read_text(p)?, &p.display().to_string())?,
        None => SearchSpace::default(),
    };
    let full = crate::pipeline::largest_structure(&space);
    let where_ = space_path.map_or("search space (default)".to_string(), |p| p.display().to_string());
    let trials = load_trials(data, model_path, &model, &cl, &full, Path::new(&where_))?;
    let start = warm.start.map(load_start).transpose()?;
    if let (Some(cfg), Some(path)) = (&start, warm.start) {
        let (a, c) = (cfg.n_ac.unwrap_or(0), cfg.n_c.unwrap_or(0));
        if cfg.fir().is_some() && !(space.n_ac().contains(&a) && space.n_c().contains(&c)) {
            say.warn(&format!(
                "{}: the --start configuration has n_ac = {a}, n_c = {c}, a structure the search space does not list (n_ac {:?}, n_c {:?}); its kernel seeds the space's structures instead",
                path.display(),
                space.n_ac(),
                space.n_c()
            ));
        }
    }
    let stored = match warm.accumulate {
        None => None,
        Some(p) => {
            let origin = p.display().to_string();
            let file = crate::stats_file::StatisticsFile::load(p)?;
            file.check_model(model.sample_time(), &sp_head(&cl)).map_err(|e| e.at(&origin))?;
            if file.basis() != full.basis() {
                // Name the field that differs.
                let (fb, sb) = (file.basis(), full.basis());
                let what = if fb.nonlinear != sb.nonlinear {
                    "nonlinear"
                } else if fb.fir.map(|l| l.n_ac) != sb.fir.map(|l| l.n_ac) {
                    "n_ac"
                } else {
                    "n_c"
                };
                return Err(crate::KilcError::input(
                    format!("{origin}: {what}"),
                    format!(
                        "the statistics are of n_ac = {}, n_c = {}, nonlinear {:?}; the search space's largest structure is n_ac = {}, n_c = {}, nonlinear {:?}",
                        file.n_ac, file.n_c, file.nonlinear, space.max_n_ac(), space.max_n_c(), space.nonlinear
                    ),
                )
                .into());
            }
            // The same recording added again counts twice (N doubles) without new information.
            for (t, _) in &trials {
                let d = trial_digest(t);
                let same = match file.trial_digests.iter().position(|s| *s == d) {
                    Some(k) => Some(k),
                    None if file.trial_digests.is_empty() => {
                        file.files.iter().zip(&file.samples_per_trial).position(|(f, &n)| *f == t.origin && n == t.len())
                    }
                    None => None,
                };
                if let Some(k) = same {
                    say.warn(&format!(
                        "{}: its samples equal those of stored trial {} ({}) of {origin}; the statistics now count that recording twice",
                        t.origin,
                        k + 1,
                        file.files.get(k).map_or("file not recorded", String::as_str)
                    ));
                }
            }
            Some(file)
        }
    };
    for (i, (t, _)) in trials.iter().enumerate() {
        if let Some(j) = trials[..i].iter().position(|(u, _)| trial_digest(u) == trial_digest(t)) {
            say.warn(&format!(
                "{}: its samples equal those of {} (given twice?); the statistics count that recording twice",
                t.origin, trials[j].0.origin
            ));
        }
    }
    check_folder_destination(out)?;
    // Chosen (and announced) only once the inputs are known to be valid.
    let backend_impl = crate::pipeline::choose_backend(backend, quiet)?;
    // With `--backend gpu` the device builds the statistics (the CPU where it cannot, saying why).
    let signals: Vec<TrialSignals> = trials.iter().map(|(_, s)| s.clone()).collect();
    let built = backend_impl.statistics(&cl, model.sample_time(), &full.basis(), &signals)?;
    if !quiet && built.device != "cpu" {
        eprintln!("statistics on {}", built.device);
    }
    let new_stats = built.statistics;
    let stats = match &stored {
        Some(file) => file.to_statistics().combine(&new_stats)?,
        None => new_stats,
    };
    let mut identity = data_identity(&trials);
    if let Some(file) = &stored {
        identity.trials += file.samples_per_trial.len();
        identity.samples += file.n_samples;
        identity.samples_per_trial = file.samples_per_trial.iter().chain(&identity.samples_per_trial).copied().collect();
        identity.files = file.files.iter().chain(&identity.files).cloned().collect();
    }
    let bar = progress_bar(quiet);
    let report = |done: usize, total: usize, stage: &str| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        bar.set_message(stage.to_string());
    };
    let source = crate::backend::BackendTrials {
        backend: backend_impl.as_ref(),
        closed_loop: &cl,
        sample_time: model.sample_time(),
        trials: &signals,
    };
    // Stored statistics have no signals to rebuild from: with --accumulate the FIR orders cannot grow past them.
    let source: Option<&dyn crate::evidence::source::StatisticsSource> = if stored.is_some() { None } else { Some(&source) };
    let opts = crate::tune::warm::TuneOptions { start: start.clone() };
    let result = crate::tune::tune_with(&stats, source, &space, &model.plant_zeros(), backend_impl.as_ref(), seed, &report, &opts)?;
    bar.finish_and_clear();
    if start.is_some() && !result.ranked.iter().any(|r| r.candidate.stage == Stage::Start) {
        say.warn(
            "the --start configuration matches no template of the search space (structure, family, nonlinear columns); the tune ran cold",
        );
    }
    // best.json's log_evidence is the value `evidence --config best.json` computes on
    // the same data (statistics of exactly its structure, quadratic term refined from
    // the signals): the search's own value comes from a column subset of a larger
    // factor and agrees only to ~1e-9 relative (issue 20 item 17). Stored statistics
    // (--accumulate) have no signals: there the search's value is kept.
    let mut best = result.best.clone();
    if stored.is_none() {
        let ts = model.sample_time();
        match crate::pipeline::reported_evidence(&cl, ts, &best, &signals) {
            Ok(lp) => best.log_evidence = Some(lp),
            Err(e) => {
                say.warn(&format!("the answer's evidence could not be re-evaluated on the data ({e}); best.json keeps the search's value"))
            }
        }
    }
    let best = &best;
    // The best structure may have grown beyond the statistics the search started from.
    let post = crate::pipeline::posterior_of_best(&stats, best, backend_impl.as_ref(), &cl, model.sample_time(), &signals)?;
    let ts = model.sample_time();
    let last_r = &trials.last().ok_or_else(|| anyhow::anyhow!("no --data given"))?.1.r;
    let (f, f_std) = post.feedforward(last_r, ts);
    let mut outputs = OutputSet::new();
    let best_json = best.to_json();
    outputs.write(&out.join("best.json"), best_json.as_bytes())?;
    let post_file = PosteriorFile::from_posterior(&post, ts, identity.clone());
    outputs.write(&out.join("posterior.json"), post_file.to_json().as_bytes())?;
    let stats_file = crate::stats_file::StatisticsFile::from_statistics(
        &stats,
        ts,
        sp_head(&cl),
        identity.samples_per_trial.clone(),
        identity.files.clone(),
    );
    let mut stats_file = stats_file;
    if stored.as_ref().is_none_or(|f| !f.trial_digests.is_empty()) {
        let stored_digests = stored.as_ref().map_or(&[][..], |f| &f.trial_digests[..]);
        stats_file.trial_digests = stored_digests.iter().cloned().chain(trials.iter().map(|(t, _)| trial_digest(t))).collect();
    }
    outputs.write(&out.join("statistics.json"), stats_file.to_json().as_bytes())?;
    outputs.write(&out.join("candidates.csv"), crate::tune::output::candidates_csv(&result).as_bytes())?;
    outputs.write(&out.join("feedforward.csv"), feedforward_csv(&f, &f_std).as_bytes())?;
    let note = match result.region_pd {
        Some(true) => "intervals are not clamped to the search box; beyond_search_box marks those that leave it",
        Some(false) => "the negative Hessian at the optimum is not positive definite: no Laplace region exists there",
        None => "the Hessian could not be computed at the optimum",
    };
    let region = json!({
        "level": 0.95,
        "method": "Laplace approximation of the log evidence in the search coordinates; scales in the user's units at gamma*",
        "family": best.kernel.label(),
        "hessian_positive_definite": result.region_pd,
        "note": note,
        "intervals": result.region,
    });
    outputs.write(&out.join("region.json"), serde_json::to_string_pretty(&region)?.as_bytes())?;
    if plots {
        let mut index = figures::Index::default();
        figures::tuning(&mut index, &mut outputs, out, &result)?;
        figures::impulse(&mut index, &mut outputs, out, "impulse_response.png", &post.theta, &post.theta_std, best)?;
        let (trial, sig) = trials.last().ok_or_else(|| anyhow::anyhow!("no --data given"))?;
        let (pred, std) = post.predicted_error(&cl, &sig.r, &sig.y, ts);
        figures::prediction(&mut index, &mut outputs, out, "prediction_check.png", ts, &trial.e, &pred, &std)?;
        index.finish(&mut outputs, out, "index.md")?;
    }
    outputs.commit()?;
    if as_json {
        emit(&best_json)?;
    }
    if !quiet {
        eprintln!("{}; wrote {}", crate::pipeline::best_summary(best, &result), out.display());
    }
    for w in best.diagnostics.iter().flat_map(|d| &d.warnings) {
        say.warn(w);
    }
    Ok(())
}

/// Print `text` and a newline on stdout. A reader that went away (`| head`)
/// ends the output quietly instead of panicking like `println!`.
fn emit(text: &str) -> Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

fn devices(as_json: bool) -> Result<()> {
    let list = crate::backend::gpu::AdapterList { adapters: crate::backend::gpu::list_adapters() };
    if as_json {
        emit(&serde_json::to_string(&list)?)?;
    } else if list.adapters.is_empty() {
        emit("no GPU adapter found (on Debian, `apt-get install mesa-vulkan-drivers libvulkan1` gives the software adapter lavapipe)")?;
    } else {
        for a in &list.adapters {
            emit(&format!("{} ({}, {}, f64: {})", a.name, a.backend, a.device_type, if a.f64 { "yes" } else { "no" }))?;
        }
    }
    Ok(())
}

fn progress_bar(quiet: bool) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if quiet || !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(1);
    if let Ok(style) = indicatif::ProgressStyle::with_template("{msg:28} [{bar:40}] {pos}/{len} ({elapsed})") {
        bar.set_style(style);
    }
    bar
}

fn feedforward_csv(f: &[f64], f_std: &[f64]) -> String {
    let mut csv = String::from("f,f_std\n");
    for (a, b) in f.iter().zip(f_std) {
        csv.push_str(&format!("{},{}\n", fmt(*a), fmt(*b)));
    }
    csv
}

/// `robust`: the trial-to-trial map of the update over a set of plants.
fn robust(model_path: &Path, config_path: &Path, data: &Data, set_path: &Path, as_json: bool, out: Option<&Path>) -> Result<()> {
    let (model, cl) = load_stable(model_path)?;
    let cfg = KilcConfig::load(config_path)?;
    let set = crate::robust::PlantSet::load(set_path)?;
    let trials = load_trials(data, model_path, &model, &cl, &cfg, config_path)?;
    set.check_delays(trials.iter().map(|(t, _)| t.len()).min().unwrap_or(0))?;
    let recorded: Vec<crate::robust::RecordedTrial> =
        trials.iter().map(|(t, _)| crate::robust::RecordedTrial { r: t.r.clone(), e: t.e.clone(), f: t.f.clone() }).collect();
    if let Some(dir) = out {
        check_folder_destination(dir)?;
    }
    let update = crate::robust::Update::new(&cl, model.sample_time(), &cfg, &recorded)?;
    let rep = crate::robust::assess_set(&update, &set, &model, &model_path.display().to_string())?;
    let text = serde_json::to_string(&rep)?;
    if let Some(dir) = out {
        let mut outputs = OutputSet::new();
        outputs.write(&dir.join("robust.json"), serde_json::to_string_pretty(&rep)?.as_bytes())?;
        let stable: Vec<&crate::robust::MemberReport> =
            rep.members.iter().filter(|m| m.spectral_radius.is_some() && m.sigma_max.is_some()).collect();
        // x: the plant gain, one series per (delay, model), when that names every member once; else the member's place in the set.
        let mut groups: Vec<(String, Vec<(f64, f64, f64)>)> = Vec::new();
        for m in &stable {
            let key = format!("delay {}{}", m.delay, m.model.as_ref().map_or(String::new(), |o| format!(", {o}")));
            let pt = (m.plant_gain.unwrap_or(1.0), m.spectral_radius.unwrap_or(0.0), m.sigma_max.unwrap_or(1.0));
            match groups.iter_mut().find(|g| g.0 == key) {
                Some(g) => g.1.push(pt),
                None => groups.push((key, vec![pt])),
            }
        }
        let unique = groups.iter().all(|g| {
            let mut x: Vec<f64> = g.1.iter().map(|p| p.0).collect();
            x.sort_by(f64::total_cmp);
            x.windows(2).all(|w| w[0] != w[1])
        });
        let (series, x_desc) = if unique {
            for g in &mut groups {
                g.1.sort_by(|a, b| a.0.total_cmp(&b.0));
            }
            (groups, "plant gain (x model; 1 where a member has none)")
        } else {
            let pts =
                rep.members.iter().enumerate().filter_map(|(i, m)| Some(((i + 1) as f64, m.spectral_radius?, m.sigma_max?))).collect();
            (vec![("members".to_string(), pts)], "member (order of the set file)")
        };
        if stable.is_empty() {
            eprintln!("warning: no member has a stable closed loop; robust.png is not written");
        } else {
            outputs.write(&dir.join("robust.png"), &crate::report::robust_png(crate::report::DEFAULT_SIZE, &series, x_desc)?)?;
        }
        outputs.commit()?;
    }
    if as_json {
        emit(&text)?;
    } else {
        let num = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
        let mut lines = vec![format!(
            "{:<28} {:>10} {:>12} {:>9} {:>9} {:>14}",
            "member", "spec.rad.", "sigma_max", "converges", "monotonic", "e10/e1 (pred.)"
        )];
        for m in &rep.members {
            lines.push(format!(
                "{:<28} {:>10} {:>12} {:>9} {:>9} {:>14}{}",
                m.name,
                num(m.spectral_radius),
                num(m.sigma_max),
                m.converges,
                m.monotonic,
                num(m.error_ratio_10),
                if m.stable_loop { "" } else { "  (closed loop unstable)" }
            ));
        }
        lines.push(format!("all converge: {}; all monotonic: {}", rep.all_converge, rep.all_monotonic));
        emit(&lines.join("\n"))?;
    }
    Ok(())
}
