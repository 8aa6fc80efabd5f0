//! The commands behind `kilc-tune`.
use super::Command;
use crate::config::KilcConfig;
use crate::data::{fmt, Trial};
use crate::evidence::{posterior, Statistics, TrialSignals};
use crate::experiment::{report, run_methods, Experiment};
use crate::io::OutputSet;
use crate::learning::SELF_MODEL_NOTE;
use crate::model::{ClosedLoop, Model};
use anyhow::Result;
use serde_json::json;
use std::path::{Path, PathBuf};

/// Run one command.
pub fn dispatch(cmd: Command) -> Result<()> {
    match cmd {
        Command::Inspect {
            model,
            samples,
            json,
        } => inspect(&model, samples, json),
        Command::Learn {
            model,
            data,
            config,
            out,
            json,
        } => learn(&model, &data, &config, &out, json),
        Command::Evidence {
            model,
            data,
            config,
            json,
        } => evidence(&model, &data, &config, json),
        Command::Simulate {
            experiment,
            out,
            results,
        } => {
            let exp = Experiment::load(&experiment)?;
            simulate(&exp, &out, results.as_deref())
        }
        Command::Demo { out, results } => {
            let exp = Experiment::printer()?;
            let results = results.or_else(|| {
                let default = PathBuf::from("experiments/printer");
                default.is_dir().then(|| default.join("results.md"))
            });
            simulate(&exp, &out, results.as_deref())
        }
    }
}

fn load_stable(path: &Path) -> Result<(Model, ClosedLoop)> {
    let model = Model::load(path)?;
    let cl = model.closed_loop();
    cl.ensure_stable(&path.display().to_string())?;
    Ok((model, cl))
}

fn inspect(path: &Path, samples: usize, as_json: bool) -> Result<()> {
    let model = Model::load(path)?;
    let cl = model.closed_loop();
    let poles: Vec<[f64; 2]> = cl.poles().iter().map(|p| [p.re, p.im]).collect();
    let stable = cl.is_stable();
    if as_json {
        let v = json!({
            "stable": stable,
            "closed_loop_poles": poles,
            "impulse_sp": cl.impulse_sp(samples),
            "impulse_s": cl.impulse_s(samples),
        });
        println!("{}", serde_json::to_string(&v)?);
    } else {
        println!(
            "model {}: sample time {} s, closed loop {}",
            path.display(),
            model.sample_time,
            if stable { "stable" } else { "UNSTABLE" }
        );
        for p in &poles {
            println!(
                "  pole {:+.6} {:+.6}j  |p| = {:.6}",
                p[0],
                p[1],
                (p[0] * p[0] + p[1] * p[1]).sqrt()
            );
        }
    }
    Ok(())
}

/// Read trial files and form `Y = e + J f` for each.
fn load_trials(
    paths: &[PathBuf],
    cl: &ClosedLoop,
    cfg: &KilcConfig,
    config_path: &Path,
) -> Result<Vec<(Trial, TrialSignals)>> {
    let mut out = Vec::with_capacity(paths.len());
    for p in paths {
        let trial = Trial::load(p)?;
        for w in &trial.warnings {
            eprintln!("warning: {w}");
        }
        cfg.basis().check_length(
            trial.len(),
            &format!(
                "{}: n_ac + n_c (data {} has {} samples)",
                config_path.display(),
                p.display(),
                trial.len()
            ),
        )?;
        let jf = cl.apply_sp(&trial.f);
        let y = trial.e.iter().zip(&jf).map(|(e, g)| e + g).collect();
        let sig = TrialSignals {
            r: trial.r.clone(),
            y,
        };
        out.push((trial, sig));
    }
    Ok(out)
}

fn statistics(
    model: &Model,
    cl: &ClosedLoop,
    cfg: &KilcConfig,
    trials: &[(Trial, TrialSignals)],
) -> Result<Statistics> {
    let signals: Vec<TrialSignals> = trials.iter().map(|(_, s)| s.clone()).collect();
    Ok(Statistics::from_trials(
        cl,
        model.sample_time,
        &cfg.basis(),
        &signals,
    )?)
}

fn learn(
    model_path: &Path,
    data: &[PathBuf],
    config_path: &Path,
    out: &Path,
    as_json: bool,
) -> Result<()> {
    let (model, cl) = load_stable(model_path)?;
    let cfg = KilcConfig::load(config_path)?;
    let trials = load_trials(data, &cl, &cfg, config_path)?;
    let stats = statistics(&model, &cl, &cfg, &trials)?;
    let post = posterior(&stats, &cfg)?;
    let last_r = &trials
        .last()
        .ok_or_else(|| anyhow::anyhow!("no --data given"))?
        .1
        .r;
    let (f, f_std) = post.feedforward(last_r, model.sample_time);
    let mut csv = String::from("f,f_std\n");
    for (a, b) in f.iter().zip(&f_std) {
        csv.push_str(&format!("{},{}\n", fmt(*a), fmt(*b)));
    }
    let mut outputs = OutputSet::new();
    outputs.write(out, csv.as_bytes())?;
    outputs.commit()?;
    if as_json {
        let v = json!({
            "theta": post.theta,
            "theta_std": post.theta_std,
            "log_evidence": post.log_evidence,
            "n_theta": post.theta.len(),
        });
        println!("{}", serde_json::to_string(&v)?);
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

fn evidence(model_path: &Path, data: &[PathBuf], config_path: &Path, as_json: bool) -> Result<()> {
    let (model, cl) = load_stable(model_path)?;
    let cfg = KilcConfig::load(config_path)?;
    if cfg.gamma <= 0.0 {
        return Err(crate::KilcError::input(
            format!("{}: gamma", config_path.display()),
            "the evidence needs gamma > 0 (gamma = 0 is least squares)",
        )
        .into());
    }
    let trials = load_trials(data, &cl, &cfg, config_path)?;
    let stats = statistics(&model, &cl, &cfg, &trials)?;
    let lp = crate::evidence::log_evidence(&stats, &cfg)?;
    if as_json {
        println!(
            "{}",
            serde_json::to_string(
                &json!({"log_evidence": lp, "n_samples": stats.n_samples, "n_theta": stats.n_theta()})
            )?
        );
    } else {
        println!(
            "log evidence {lp:.9} ({} samples, {} parameters)",
            stats.n_samples,
            stats.n_theta()
        );
    }
    Ok(())
}

fn simulate(exp: &Experiment, out: &Path, results: Option<&Path>) -> Result<()> {
    OutputSet::prepare_dir(out)?;
    eprintln!(
        "simulating {} trials of {} method(s), N = {} samples",
        exp.trials,
        exp.methods.len(),
        exp.reference.len()
    );
    let nominal = run_methods(exp, &exp.model, &exp.methods, None)?;
    let mut mismatch_runs = Vec::new();
    for mm in &exp.mismatches {
        eprintln!(
            "mismatch run '{}': true plant gain x{}",
            mm.name, mm.plant_gain
        );
        let truth = exp.model.with_plant_gain(mm.plant_gain);
        let label = format!("true plant gain x{}", mm.plant_gain);
        mismatch_runs.push((
            mm.clone(),
            run_methods(exp, &truth, &exp.methods, Some(&label))?,
        ));
    }
    let mut outputs = OutputSet::new();
    let mut write_logs = |group: &str, runs: &[crate::experiment::MethodRun]| -> Result<()> {
        for run in runs {
            for (j, log) in run.logs.iter().enumerate() {
                let path = out
                    .join(group)
                    .join(&run.name)
                    .join(format!("trial_{:02}.csv", j + 1));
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
        "mismatch": mismatch_runs.iter().map(|(mm, runs)| json!({"name": mm.name, "plant_gain": mm.plant_gain, "methods": runs, "note": "convergence measures against the true (mismatched) plant"})).collect::<Vec<_>>(),
        "note": SELF_MODEL_NOTE,
    });
    outputs.write(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    let page = report::results_page(exp, &nominal, &mismatch_runs);
    outputs.write(&out.join("results.md"), page.as_bytes())?;
    if let Some(r) = results {
        outputs.write(r, page.as_bytes())?;
    }
    outputs.commit()?;
    for run in &nominal {
        eprintln!(
            "  {:<12} final RMSE {:.4} mm, max {:.4} mm",
            run.name,
            run.final_rmse * 1e3,
            run.final_max_abs_error * 1e3
        );
    }
    eprintln!(
        "wrote {}/summary.json{}",
        out.display(),
        results.map_or(String::new(), |r| format!(" and {}", r.display()))
    );
    Ok(())
}
