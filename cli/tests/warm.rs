//! Warm starts, accumulated statistics and re-tuning in experiments.
use kilc::backend::cpu::CpuBackend;
use kilc::basis::Basis;
use kilc::evidence::bank::evaluate_on;
use kilc::evidence::{posterior, Prepared, Statistics, TrialSignals};
use kilc::experiment::{run_methods, tune_on_first_trial, Experiment, Method, Retune};
use kilc::kernel::FirLayout;
use kilc::model::simulate_trial;
use kilc::rng::Rng;
use kilc::tune::candidate::Stage;
use kilc::tune::space::SearchSpace;
use kilc::tune::Tuner;
use std::path::Path;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::printer::PRINTER_MODEL;

/// Two trials of the printer demo: trial 1 with zero feedforward, trial 2 with the
/// feedforward learned from trial 1 with `cfg` (as the demo's `kilc-tuned`).
fn two_trials(exp: &Experiment, cfg: &kilc::config::KilcConfig) -> (TrialSignals, TrialSignals, [kilc::data::Trial; 2]) {
    let (r, ts) = (&exp.reference, exp.model.sample_time);
    let cl = exp.model.closed_loop();
    let mut rng = Rng::new(exp.seed);
    let s1 = simulate_trial(&exp.model, r, &vec![0.0; r.len()], &exp.settings, &mut rng);
    let t1 = TrialSignals { r: r.clone(), y: s1.e.clone() };
    let post = posterior(&Statistics::from_trials(&cl, ts, &cfg.basis(), std::slice::from_ref(&t1)).unwrap(), cfg).unwrap();
    let f = cfg.basis().apply(r, ts, &post.theta);
    let s2 = simulate_trial(&exp.model, r, &f, &exp.settings, &mut rng);
    let jf = cl.apply_sp(&f);
    let t2 = TrialSignals { r: r.clone(), y: s2.e.iter().zip(&jf).map(|(a, b)| a + b).collect() };
    let log = |e: Vec<f64>, f: Vec<f64>| kilc::data::Trial {
        origin: String::new(),
        r: r.clone(),
        e,
        f,
        t: None,
        y: None,
        u: None,
        warnings: vec![],
    };
    (t1, t2, [log(s1.e, vec![0.0; r.len()]), log(s2.e, f)])
}

fn full_basis(space: &SearchSpace) -> Basis {
    Basis { fir: Some(FirLayout { n_ac: space.max_n_ac(), n_c: space.max_n_c() }), nonlinear: space.nonlinear.union() }
}

#[test]
fn warm_start_on_two_trials_reaches_the_cold_optimum_with_fewer_evaluations() {
    let exp = Experiment::printer().unwrap();
    let space = SearchSpace::default();
    let (cl, ts) = (exp.model.closed_loop(), exp.model.sample_time);
    let zeros = exp.model.plant.zeros();
    let full = full_basis(&space);
    let first = tune_on_first_trial(&exp, &exp.model, &exp.tuned[0], &CpuBackend, &|_, _, _| {}).unwrap();
    let (t1, t2, _) = two_trials(&exp, &first.best);
    // Accumulated: the stored factor of trial 1 updated with trial 2's.
    let s1 = Statistics::from_trials(&cl, ts, &full, &[t1.clone()]).unwrap();
    let s2 = Statistics::from_trials(&cl, ts, &full, &[t2.clone()]).unwrap();
    let acc = s1.combine(&s2).unwrap();
    let cold = Tuner::new(&acc).space(&space).zeros(&zeros).run().unwrap();
    let warm = Tuner::new(&acc).space(&space).zeros(&zeros).start(Some(first.best.clone())).run().unwrap();
    let (lc, lw) = (cold.best.log_evidence.unwrap(), warm.best.log_evidence.unwrap());
    eprintln!(
        "two trials: cold {lc:.4} ({} evaluations, {:.2} s, {}), warm {lw:.4} ({} evaluations, {:.2} s, {})",
        cold.evaluations,
        cold.elapsed_s,
        cold.best.kernel.label(),
        warm.evaluations,
        warm.elapsed_s,
        warm.best.kernel.label()
    );
    assert!(warm.ranked.iter().any(|r| r.candidate.stage == Stage::Start), "the start matched a template");
    // The issue's check: the same optimum as a cold tune to 0.01 nats (measured with this
    // tuner: 15516.5237 both, cold 20656 evaluations, warm 9126).
    assert!((lc - lw).abs() <= 0.01, "warm optimum {lw} vs cold {lc} (difference {:.4} nats)", lw - lc);
    assert!(warm.evaluations < cold.evaluations, "warm {} vs cold {} evaluations", warm.evaluations, cold.evaluations);
    // The accumulated statistics are those of both trials at once (same evidence at the optimum).
    let both = Statistics::from_trials(&cl, ts, &full, &[t1, t2]).unwrap();
    let a = kilc::evidence::log_evidence(&acc, &cold.best).unwrap();
    let b = kilc::evidence::log_evidence(&both, &cold.best).unwrap();
    assert!((a - b).abs() < 1e-6 * b.abs(), "accumulated {a} vs rebuilt {b}");
}

#[test]
fn retune_every_ends_at_least_as_well_as_tuning_once_on_the_printer_demo() {
    let mut exp = Experiment::printer().unwrap();
    let once = exp.tuned.iter().find(|t| t.retune == Retune::First).unwrap().clone();
    let every = exp.tuned.iter().find(|t| t.retune == Retune::Every).expect("the demo has a re-tuned method").clone();
    assert_eq!((once.space.clone(), once.seed), (every.space.clone(), every.seed), "the two differ only in re-tuning");
    let res = tune_on_first_trial(&exp, &exp.model, &once, &CpuBackend, &|_, _, _| {}).unwrap();
    let mut cfg = res.best.clone();
    cfg.elapsed_s = None;
    exp.methods = vec![
        Method { name: once.name.clone(), config: cfg.clone(), retune: None },
        Method { name: every.name.clone(), config: cfg, retune: Some(every.clone()) },
    ];
    let runs = run_methods(&exp, &exp.model, &exp.methods, None).unwrap();
    let (a, b) = (&runs[0], &runs[1]);
    eprintln!("tuned once: {:?}\nre-tuned: {:?}\nre-tunes: {:?}", a.rmse, b.rmse, b.retunes);
    assert_eq!(b.retunes.len(), exp.trials - 1, "one re-tune before every update after the first");
    assert_eq!(a.rmse[..2], b.rmse[..2], "trials 1 and 2 use the same configuration");
    // What re-tuning guarantees, free of the trials' noise: on the re-tuned
    // run's own ten trials (y = e + J f, as the runner records them), the
    // configuration re-tuned on all of them has at least the profiled evidence
    // of the configuration tuned on trial 1 alone.
    let (cl, ts) = (exp.model.closed_loop(), exp.model.sample_time);
    let signals: Vec<TrialSignals> = b
        .logs
        .iter()
        .map(|t| {
            let jf = cl.apply_sp(&t.f);
            TrialSignals { r: t.r.clone(), y: t.e.iter().zip(&jf).map(|(e, g)| e + g).collect() }
        })
        .collect();
    let profiled = |cfg: &kilc::config::KilcConfig| {
        let stats = Statistics::from_trials(&cl, ts, &cfg.basis(), &signals).unwrap();
        evaluate_on(&Prepared::new(&stats), &cfg.scaled(1.0 / cfg.gamma)).unwrap().score
    };
    let (once_le, every_le) = (profiled(&res.best), profiled(&b.final_config));
    eprintln!("evidence on the re-tuned run's ten trials: tuned once {once_le:.3}, re-tuned {every_le:.3}");
    assert!(every_le >= once_le - 0.01, "re-tuned evidence {every_le} below the trial-1 configuration's {once_le}");
    // Tracking: one trial's RMSE is a noisy realisation (measurement noise
    // 0.01 mm, quantisation 0.012 mm rms, and feedforward learned from noisy
    // trials): at trial 10 re-tuning ended at 0.80, 1.14 and 1.32 times tuning
    // once in runs that differed only in rounding. Averaged over the last five
    // trials it has ended at 0.87 and 0.89 times; it must not be worse than
    // 1.25 times there.
    let tail = |r: &[f64]| r[r.len() - 5..].iter().sum::<f64>() / 5.0;
    let (ta, tb) = (tail(&a.rmse), tail(&b.rmse));
    assert!(tb <= 1.25 * ta, "re-tuned {} mm vs tuned once {} mm (mean RMSE of the last five trials)", tb * 1e3, ta * 1e3);
}

// ------------------------------------------------------------------ command line

const SMALL_SPACE: &str = "families = [\"tc\", \"dc\"]\nn_ac = [10]\nn_c = [10, 20]\npoints = 48\nrefine = 2\niterations = 20\n";

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

fn run(args: &[String]) -> (Option<i32>, String, String) {
    let r = common::runner::run(args);
    (r.code, r.stdout, r.stderr)
}

fn tune_args(model: &str, space: &str, data: &[&str], out: &Path, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> =
        ["tune", "--model", model, "--space", space, "--out", &out.display().to_string(), "--quiet", "--no-plots", "--json"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    for d in data {
        a.push("--data".into());
        a.push(d.to_string());
    }
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

fn best_evidence(stdout: &str) -> f64 {
    let v: serde_json::Value = serde_json::from_str(stdout).unwrap();
    v["log_evidence"].as_f64().unwrap()
}

#[test]
fn cli_accumulate_equals_stacking_and_bad_statistics_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let exp = Experiment::printer().unwrap();
    let cfg = exp.methods.iter().find(|m| m.name == "kilc-paper").unwrap().config.clone();
    let (_, _, logs) = two_trials(&exp, &cfg);
    let model = write(d, "model.toml", PRINTER_MODEL);
    let space = write(d, "space.toml", SMALL_SPACE);
    let t1 = write(d, "t1.csv", &logs[0].to_csv());
    let t2 = write(d, "t2.csv", &logs[1].to_csv());
    let (a, b, c) = (d.join("A"), d.join("B"), d.join("C"));
    let (code, out_a, err) = run(&tune_args(&model, &space, &[&t1], &a, &[]));
    assert_eq!(code, Some(0), "{err}");
    let stats = a.join("statistics.json").display().to_string();
    let (code, out_b, err) = run(&tune_args(&model, &space, &[&t2], &b, &["--accumulate", &stats]));
    assert_eq!(code, Some(0), "{err}");
    let (code, out_c, err) = run(&tune_args(&model, &space, &[&t1, &t2], &c, &[]));
    assert_eq!(code, Some(0), "{err}");
    // The accumulated statistics are those of the two trials: the evidence that the tune on
    // them reports is what `evidence` computes from both trial files (rebuilt from the signals).
    let (lb, lc) = (best_evidence(&out_b), best_evidence(&out_c));
    let ev = |best: &Path| -> f64 {
        let args: Vec<String> =
            ["evidence", "--model", &model, "--data", &t1, "--data", &t2, "--config", &best.display().to_string(), "--json"]
                .iter()
                .map(|s| s.to_string())
                .collect();
        let (code, out, err) = run(&args);
        assert_eq!(code, Some(0), "{err}");
        serde_json::from_str::<serde_json::Value>(&out).unwrap()["log_evidence"].as_f64().unwrap()
    };
    let eb = ev(&b.join("best.json"));
    assert!((eb - lb).abs() < 1e-8 * lb.abs(), "accumulated tune reports {lb}, the two trials give {eb}");
    eprintln!("optimum on accumulated statistics {lb:.4}, on the stacked files {lc:.4} (the tuner's path differs by rounding)");
    assert!((best_evidence(&out_a) - lc).abs() > 1.0, "two trials say more than one");
    let post: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(b.join("posterior.json")).unwrap()).unwrap();
    assert_eq!(post["data"]["trials"], 2);
    assert_eq!(post["data"]["samples"], 2 * exp.reference.len());
    // A warm start from either file runs (and matches a template of this space).
    for start in [a.join("best.json"), a.join("posterior.json")] {
        let (code, _, err) = run(&tune_args(&model, &space, &[&t1, &t2], &d.join("W"), &["--start", &start.display().to_string()]));
        assert_eq!(code, Some(0), "{err}");
        assert!(!err.contains("matches no template"), "{err}");
    }
    // Bad statistics and starts: one line, exit 2, nothing written.
    let text = std::fs::read_to_string(&stats).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["factor"][3].as_array_mut().unwrap().pop();
    let short_row = write(d, "short_row.json", &v.to_string());
    let other_model = PRINTER_MODEL.replace("109", "110");
    let other = write(d, "other.toml", &other_model);
    let wide = write(d, "wide.toml", &SMALL_SPACE.replace("n_c = [10, 20]", "n_c = [10, 30]"));
    let zero_gamma =
        write(d, "ls.json", r#"{"nonlinear": ["coulomb"], "kernel": {"family": "identity", "lambda": 1}, "alpha": 1, "gamma": 0}"#);
    let cases: Vec<(&str, Vec<String>, &str)> = vec![
        ("short row", tune_args(&model, &space, &[&t2], &d.join("X1"), &["--accumulate", &short_row]), "factor[3]"),
        ("other model", tune_args(&other, &space, &[&t2], &d.join("X2"), &["--accumulate", &stats]), "sp_head"),
        ("other structure", tune_args(&model, &wide, &[&t2], &d.join("X3"), &["--accumulate", &stats]), "statistics.json"),
        ("not json", tune_args(&model, &space, &[&t2], &d.join("X4"), &["--accumulate", &t1]), "t1.csv:1"),
        ("start gamma 0", tune_args(&model, &space, &[&t2], &d.join("X5"), &["--start", &zero_gamma]), "ls.json: gamma"),
    ];
    let mut failures = Vec::new();
    for (what, args, expect) in cases {
        let out_dir = args[args.iter().position(|x| x == "--out").unwrap() + 1].clone();
        let (code, stdout, err) = run(&args);
        let lines: Vec<&str> = err.lines().collect();
        let clean = !Path::new(&out_dir).join("best.json").exists();
        if !(code == Some(2)
            && lines.len() == 1
            && lines[0].starts_with("error: ")
            && lines[0].contains(expect)
            && stdout.is_empty()
            && clean)
        {
            failures.push(format!("{what}: exit {code:?}, stderr {err:?}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
