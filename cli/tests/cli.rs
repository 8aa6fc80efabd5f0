//! Integration tests of the `kilc-tune` binary: happy paths checked against the
//! library, a bad-input corpus, and atomic results under a kill.
//!
//! Every bad input must give exit code 2, exactly one stderr line starting with
//! `error:` that names the file and the line, column or field, no panic, and no
//! output files created or changed.
use faer::Mat;
use kilc::config::KilcConfig;
use kilc::data::Trial;
use kilc::evidence::{nspace, PriorFactor, Statistics, TrialSignals};
use kilc::model::Model;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::printer::PRINTER_MODEL;
use common::runner::{command, run, s, Run};

/// A TC configuration that fits the printer data (n_ac = n_c = 20, coulomb).
const GOOD_CONFIG: &str = r#"{"n_ac": 20, "n_c": 20, "nonlinear": ["coulomb"],
 "kernel": {"family": "tc", "lambda_c": 1e3, "beta_c": 0.9, "lambda_ac": 1e2, "beta_ac": 0.9},
 "alpha": 1.0, "gamma": 1e-8}"#;

/// A small search space (a couple of seconds at most).
const SMALL_SPACE: &str = r#"families = ["tc", "obf"]
n_ac = [10]
n_c = [10, 20]
points = 32
refine = 1
iterations = 20
"#;

/// A one-pole plant with a proportional controller: closed-loop pole 0.5 - k.
fn simple_model(k: f64) -> String {
    format!("sample_time = 1e-3\n[plant]\nnum = [1.0]\nden = [1.0, -0.5]\n[controller]\nnum = [{k}]\nden = [1.0]\n")
}

/// A temporary folder with the printer model, one recorded trial and a configuration.
struct Fx {
    dir: tempfile::TempDir,
    model: PathBuf,
    data: PathBuf,
    config: PathBuf,
    trial: Trial,
}

/// A printer trial with zero feedforward, every column recorded.
fn printer_trial(seed: u64) -> Trial {
    common::printer::trial(seed, None)
}

impl Fx {
    fn new() -> Fx {
        let dir = tempfile::tempdir().expect("tempdir");
        let trial = printer_trial(7);
        let fx = Fx {
            model: dir.path().join("model.toml"),
            data: dir.path().join("trial.csv"),
            config: dir.path().join("config.json"),
            dir,
            trial,
        };
        std::fs::write(&fx.model, PRINTER_MODEL).unwrap();
        std::fs::write(&fx.data, fx.trial.to_csv()).unwrap();
        std::fs::write(&fx.config, GOOD_CONFIG).unwrap();
        std::fs::create_dir(fx.outs()).unwrap();
        fx
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn file(&self, name: &str, contents: impl AsRef<[u8]>) -> PathBuf {
        let p = self.path(name);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).unwrap();
        }
        std::fs::write(&p, contents).unwrap();
        p
    }

    /// The folder all outputs go to; it must not change in a failing case.
    fn outs(&self) -> PathBuf {
        self.path("outs")
    }

    fn n(&self) -> usize {
        self.trial.len()
    }
}

/// Every file below `dir` (relative path -> contents), hidden ones included.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(base: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        let Ok(rd) = std::fs::read_dir(dir) else { return };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                out.insert(p.strip_prefix(base).unwrap().to_path_buf(), std::fs::read(&p).unwrap_or_default());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// Run a case that must fail as bad input; returns a description of what is wrong, if anything.
fn check_error(fx: &Fx, name: &str, args: &[String], expect: &[&str]) -> Option<String> {
    let before = snapshot(&fx.outs());
    let r = run(args);
    let after = snapshot(&fx.outs());
    let mut why = Vec::new();
    if r.code != Some(2) {
        why.push(format!("exit code {:?}, want 2", r.code));
    }
    let lines: Vec<&str> = r.stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    if lines.len() != 1 {
        why.push(format!("{} stderr lines, want 1", lines.len()));
    }
    if !r.stderr.starts_with("error:") {
        why.push("stderr does not start with 'error:'".into());
    }
    if r.stderr.contains("panicked at") {
        why.push("panic".into());
    }
    for want in expect {
        if !r.stderr.contains(want) {
            why.push(format!("message lacks '{want}'"));
        }
    }
    if before != after {
        let new: Vec<_> = after.keys().filter(|k| before.get(*k) != after.get(*k)).collect();
        why.push(format!("output folder changed: {new:?}"));
    }
    if !r.stdout.is_empty() {
        why.push(format!("stdout not empty: {:?}", &r.stdout[..r.stdout.len().min(80)]));
    }
    (!why.is_empty()).then(|| format!("[{name}] {}; stderr: {}", why.join(", "), r.stderr.trim()))
}

fn report(failures: Vec<String>) {
    assert!(failures.is_empty(), "{} case(s) failed:\n{}", failures.len(), failures.join("\n"));
}

fn learn_args(fx: &Fx, model: &Path, data: &Path, config: &Path) -> Vec<String> {
    let out = fx.outs().join("F.csv");
    vec!["learn".into(), "--model".into(), s(model), "--data".into(), s(data), "--config".into(), s(config), "--out".into(), s(&out)]
}

fn evidence_args(model: &Path, data: &Path, config: &Path) -> Vec<String> {
    vec!["evidence".into(), "--model".into(), s(model), "--data".into(), s(data), "--config".into(), s(config), "--json".into()]
}

fn tune_args(fx: &Fx, model: &Path, data: &Path, space: Option<&Path>) -> Vec<String> {
    let mut a = vec!["tune".into(), "--model".into(), s(model), "--data".into(), s(data), "--out".into(), s(&fx.outs().join("tune"))];
    if let Some(sp) = space {
        a.push("--space".into());
        a.push(s(sp));
    }
    a.push("--quiet".into());
    a
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

/// Equal up to a few units in the last place (serde_json's default float
/// parsing is not always correctly rounded).
fn assert_close_ulps(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (a, b)) in got.iter().zip(want).enumerate() {
        assert!((a - b).abs() <= 4.0 * f64::EPSILON * a.abs().max(b.abs()), "{what}[{i}]: {a} vs {b}");
    }
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-300)
}

/// Y = e + J f of a trial, through the library.
fn signals(model: &Model, trial: &Trial) -> TrialSignals {
    let cl = model.closed_loop();
    let jf = cl.apply_sp(&trial.f);
    TrialSignals { r: trial.r.clone(), y: trial.e.iter().zip(&jf).map(|(e, g)| e + g).collect() }
}

/// Log evidence by the dense N-space formula (independent of the square-root statistics).
fn nspace_evidence(model: &Model, trial: &Trial, cfg: &KilcConfig) -> f64 {
    let cl = model.closed_loop();
    let cols = cl.apply_sp_columns(&cfg.basis().columns(&trial.r, model.sample_time));
    let phi = Mat::from_fn(trial.len(), cols.len(), |i, j| cols[j][i]);
    let k = PriorFactor::from_config(cfg).unwrap().kernel_matrix();
    nspace::evidence_and_mean(&phi, &k, cfg.gamma, &signals(model, trial).y).unwrap().0
}

fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines.next().expect("header").split(',').map(str::to_string).collect();
    (header, lines.map(|l| l.split(',').map(str::to_string).collect()).collect())
}

// ---------------------------------------------------------------------------
// Happy paths

#[test]
fn inspect_json_matches_library() {
    let fx = Fx::new();
    let r = run(&["inspect".to_string(), "--model".into(), s(&fx.model), "--samples".into(), "300".into(), "--json".into()]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let v = json(&r.stdout);
    for key in ["stable", "closed_loop_poles", "impulse_sp", "impulse_s"] {
        assert!(v.get(key).is_some(), "inspect --json lacks '{key}': {}", r.stdout);
    }
    assert_eq!(v["stable"], serde_json::Value::Bool(true));
    let cl = Model::load(&fx.model).unwrap().closed_loop();
    assert_close_ulps(&floats(&v["impulse_sp"]), &cl.impulse_sp(300), "impulse_sp");
    assert_close_ulps(&floats(&v["impulse_s"]), &cl.impulse_s(300), "impulse_s");
    // Independent check of SP: the plant has three delays and gain 1/3.40e8, so the
    // impulse response of SP starts 0, 0, 0, 2.941e-9.
    let h = floats(&v["impulse_sp"]);
    assert_eq!(&h[..3], &[0.0, 0.0, 0.0]);
    assert!(rel(h[3], 1.0 / 3.40e8) < 1e-12, "h[3] = {}", h[3]);
    let poles = v["closed_loop_poles"].as_array().unwrap();
    assert_eq!(poles.len(), cl.poles().len());
    assert!(poles.iter().all(|p| floats(p).iter().map(|x| x * x).sum::<f64>().sqrt() < 1.0));
}

#[test]
fn inspect_unstable_loop_exits_zero_with_stable_false() {
    let fx = Fx::new();
    let m = fx.file("unstable.toml", simple_model(3.0));
    let r = run(&["inspect".to_string(), "--model".into(), s(&m), "--samples".into(), "5".into(), "--json".into()]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let v = json(&r.stdout);
    assert_eq!(v["stable"], serde_json::Value::Bool(false));
    // The closed-loop pole of 1 + P C = 0 is z = 0.5 - 3 = -2.5.
    let p = floats(&v["closed_loop_poles"][0]);
    assert!((p[0] + 2.5).abs() < 1e-12 && p[1].abs() < 1e-12, "{p:?}");
    assert!(!r.stdout.contains("NaN"));
}

#[test]
fn learn_json_and_feedforward_csv() {
    let fx = Fx::new();
    let out = fx.outs().join("F.csv");
    let mut args = learn_args(&fx, &fx.model, &fx.data, &fx.config);
    args.push("--json".into());
    let r = run(&args);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let v = json(&r.stdout);
    let cfg = KilcConfig::load(&fx.config).unwrap();
    let n_theta = cfg.basis().n_theta();
    assert_eq!(n_theta, 20 + 20 + 1 + 1);
    let theta = floats(&v["theta"]);
    assert_eq!(theta.len(), n_theta);
    assert_eq!(floats(&v["theta_std"]).len(), n_theta);
    assert_eq!(v["n_theta"].as_u64(), Some(n_theta as u64));
    assert!(floats(&v["theta_std"]).iter().all(|x| x.is_finite() && *x >= 0.0));

    let (header, rows) = read_csv(&out);
    assert_eq!(header, ["f", "f_std"]);
    assert_eq!(rows.len(), fx.n());
    // f = Psi(r) theta, recomputed from the printed theta.
    let f_lib = cfg.basis().apply(&fx.trial.r, 1e-3, &theta);
    let scale = f_lib.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    assert!(scale > 0.0);
    for (row, want) in rows.iter().zip(&f_lib) {
        let got: f64 = row[0].parse().unwrap();
        assert!((got - want).abs() <= 1e-9 * scale, "f {got} vs Psi theta {want}");
        let sd: f64 = row[1].parse().unwrap();
        assert!(sd.is_finite() && sd >= 0.0);
    }
    // The evidence printed by learn equals the library's.
    let model = Model::load(&fx.model).unwrap();
    let stats = Statistics::from_trials(&model.closed_loop(), 1e-3, &cfg.basis(), &[signals(&model, &fx.trial)]).unwrap();
    let lp = kilc::evidence::log_evidence(&stats, &cfg).unwrap();
    assert!(rel(v["log_evidence"].as_f64().unwrap(), lp) < 1e-12);
}

#[test]
fn evidence_json_matches_library_and_nspace() {
    let fx = Fx::new();
    let r = run(&evidence_args(&fx.model, &fx.data, &fx.config));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let v = json(&r.stdout);
    let got = v["log_evidence"].as_f64().unwrap();
    assert_eq!(v["n_samples"].as_u64(), Some(fx.n() as u64));
    assert_eq!(v["n_theta"].as_u64(), Some(42));

    // Through the library, from the trial as generated (not as re-read from CSV).
    let model = Model::load(&fx.model).unwrap();
    let cfg = KilcConfig::load(&fx.config).unwrap();
    let stats = Statistics::from_trials(&model.closed_loop(), 1e-3, &cfg.basis(), &[signals(&model, &fx.trial)]).unwrap();
    let lib = kilc::evidence::log_evidence(&stats, &cfg).unwrap();
    assert!(rel(got, lib) < 1e-12, "cli {got} vs library {lib}");
    // And the O(N^3) formula, independent of the square-root form.
    let ns = nspace_evidence(&model, &fx.trial, &cfg);
    assert!((got - ns).abs() < 1e-6 * ns.abs().max(1.0), "cli {got} vs N-space {ns}");

    // Two trials: the evidence of independent trials is not the sum, but is
    // the library's value on the combined statistics.
    let second = fx.file("trial2.csv", printer_trial(8).to_csv());
    let r2 = run(&[
        "evidence".to_string(),
        "--model".into(),
        s(&fx.model),
        "--data".into(),
        s(&fx.data),
        "--data".into(),
        s(&second),
        "--config".into(),
        s(&fx.config),
        "--json".into(),
    ]);
    assert_eq!(r2.code, Some(0), "{}", r2.stderr);
    let v2 = json(&r2.stdout);
    assert_eq!(v2["n_samples"].as_u64(), Some(2 * fx.n() as u64));
    let both = [signals(&model, &fx.trial), signals(&model, &printer_trial(8))];
    let stats2 = Statistics::from_trials(&model.closed_loop(), 1e-3, &cfg.basis(), &both).unwrap();
    let lib2 = kilc::evidence::log_evidence(&stats2, &cfg).unwrap();
    assert!(rel(v2["log_evidence"].as_f64().unwrap(), lib2) < 1e-12);
}

#[test]
fn tune_small_space_outputs_and_reproducible_best() {
    let fx = Fx::new();
    let space = fx.file("space.toml", SMALL_SPACE);
    let dir = fx.outs().join("tune");
    let mut args = tune_args(&fx, &fx.model, &fx.data, Some(&space));
    args.extend(["--seed".into(), "3".into(), "--json".into(), "--backend".into(), "cpu".into()]);
    let r = run(&args);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let best_path = dir.join("best.json");
    for f in ["best.json", "candidates.csv", "feedforward.csv"] {
        assert!(dir.join(f).is_file(), "tune did not write {f}");
    }
    let leftovers: Vec<_> = snapshot(&dir).into_keys().filter(|p| p.to_string_lossy().contains(".tmp")).collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
    let best_text = std::fs::read_to_string(&best_path).unwrap();
    assert_eq!(json(&r.stdout), json(&best_text), "--json prints best.json");
    let best = KilcConfig::from_json_str(&best_text, "best.json").unwrap();
    // The space searches tc and obf, and by default their sum.
    assert!(["tc", "obf", "sum"].contains(&best.kernel.family()));
    assert_eq!(best.n_ac, Some(10));
    assert!(matches!(best.n_c, Some(10) | Some(20)));
    let lp = best.log_evidence.expect("best.json has log_evidence");
    assert!(lp.is_finite());

    // evidence --config best.json reproduces it.
    let ev = run(&evidence_args(&fx.model, &fx.data, &best_path));
    assert_eq!(ev.code, Some(0), "{}", ev.stderr);
    let again = json(&ev.stdout)["log_evidence"].as_f64().unwrap();
    assert!(rel(again, lp) < 1e-9, "evidence {again} vs best.json {lp}");
    // learn accepts best.json too.
    let lr = run(&learn_args(&fx, &fx.model, &fx.data, &best_path));
    assert_eq!(lr.code, Some(0), "{}", lr.stderr);

    // candidates.csv: best first, sorted by log_evidence descending, failures last.
    let (header, rows) = read_csv(&dir.join("candidates.csv"));
    let col = |n: &str| header.iter().position(|h| h == n).unwrap_or_else(|| panic!("no column {n}: {header:?}"));
    let (le, st, rank) = (col("log_evidence"), col("status"), col("rank"));
    assert!(rows.len() >= 2 * 2 * 32, "{} candidates", rows.len());
    // Refinement evaluates more points than it records, so the count is at least the rows.
    assert!(best.candidates_evaluated.is_some_and(|n| n >= rows.len()), "{:?} vs {} rows", best.candidates_evaluated, rows.len());
    let mut seen_failure = false;
    let mut prev = f64::INFINITY;
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row.len(), header.len(), "row {} is ragged", i + 1);
        assert_eq!(row[rank], (i + 1).to_string());
        if row[st] == "ok" {
            assert!(!seen_failure, "ok candidate at rank {} after a failure", i + 1);
            let v: f64 = row[le].parse().unwrap();
            assert!(v.is_finite() && v <= prev, "rank {}: {v} after {prev}", i + 1);
            prev = v;
        } else {
            assert!(row[st].starts_with("failed"), "status {:?}", row[st]);
            assert!(row[le].is_empty(), "failed candidate with a log evidence");
            seen_failure = true;
        }
    }
    // best.json holds the value `evidence --config best.json` computes (statistics of
    // exactly its structure, the quadratic term refined); candidates.csv the search's
    // f64 values from a column subset of a larger factor: equal to ~1e-9 relative.
    assert!(rel(rows[0][le].parse::<f64>().unwrap(), lp) < 1e-9, "rank 1 ({}) is best.json ({lp})", rows[0][le]);
    let (fh, frows) = read_csv(&dir.join("feedforward.csv"));
    assert_eq!(fh, ["f", "f_std"]);
    assert_eq!(frows.len(), fx.n());

    // Deterministic: the same seed gives the same ranking.
    let dir2 = fx.outs().join("tune2");
    let mut args2 = args.clone();
    let i = args2.iter().position(|a| a == "--out").unwrap();
    args2[i + 1] = s(&dir2);
    let r2 = run(&args2);
    assert_eq!(r2.code, Some(0), "{}", r2.stderr);
    assert_eq!(std::fs::read(dir.join("candidates.csv")).unwrap(), std::fs::read(dir2.join("candidates.csv")).unwrap());
}

#[test]
fn accepted_csv_variants_give_identical_results() {
    let fx = Fx::new();
    let clean = fx.trial.to_csv();
    let learn_out = |data: &Path, name: &str| -> (Run, Vec<u8>) {
        let out = fx.outs().join(format!("{name}.csv"));
        let r = run(&[
            "learn".to_string(),
            "--model".into(),
            s(&fx.model),
            "--data".into(),
            s(data),
            "--config".into(),
            s(&fx.config),
            "--out".into(),
            s(&out),
        ]);
        let bytes = std::fs::read(&out).unwrap_or_default();
        (r, bytes)
    };
    let (r0, want) = learn_out(&fx.data, "clean");
    assert_eq!(r0.code, Some(0), "{}", r0.stderr);
    assert!(!want.is_empty());

    let bom = fx.file("bom.csv", format!("\u{feff}{clean}"));
    let crlf = fx.file("crlf.csv", clean.replace('\n', "\r\n"));
    let both = fx.file("bomcrlf.csv", format!("\u{feff}{}", clean.replace('\n', "\r\n")));
    let spaced = fx.file("spaced.csv", clean.replace(',', ", "));
    let no_trailing_newline = fx.file("nonl.csv", clean.trim_end());
    for (name, p) in [("bom", &bom), ("crlf", &crlf), ("bomcrlf", &both), ("spaced", &spaced), ("nonl", &no_trailing_newline)] {
        let (r, got) = learn_out(p, name);
        assert_eq!(r.code, Some(0), "[{name}] {}", r.stderr);
        assert!(!r.stderr.contains("warning"), "[{name}] unexpected warning: {}", r.stderr);
        assert_eq!(got, want, "[{name}] feedforward differs from the clean file's");
    }

    // An unknown column: a warning naming it, then the same result.
    let mut lines: Vec<String> = clean.lines().map(str::to_string).collect();
    lines[0].push_str(",temperature");
    for l in lines.iter_mut().skip(1) {
        l.push_str(",21.5");
    }
    let extra = fx.file("extra.csv", lines.join("\n") + "\n");
    let (r, got) = learn_out(&extra, "extra");
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.stderr.starts_with("warning:") && r.stderr.contains("temperature") && r.stderr.contains("extra.csv"), "{}", r.stderr);
    assert_eq!(r.stderr.lines().filter(|l| l.starts_with("warning:")).count(), 1, "{}", r.stderr);
    assert_eq!(got, want);

    // Columns in another order (and only the required ones).
    let mut reordered = String::from("f,e,r\n");
    for i in 0..fx.n() {
        reordered.push_str(&format!("{:e},{:e},{:e}\n", fx.trial.f[i], fx.trial.e[i], fx.trial.r[i]));
    }
    let p = fx.file("reordered.csv", reordered);
    let (r, got) = learn_out(&p, "reordered");
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert_eq!(got, want);
}

// ---------------------------------------------------------------------------
// Bad input corpus

/// Replace the cell in (1-based file) `line`, column `col` of CSV text.
fn set_cell(text: &str, line: usize, col: &str, value: &str) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let header: Vec<&str> = lines[0].split(',').collect();
    let j = header.iter().position(|h| *h == col).unwrap();
    let mut cells: Vec<String> = lines[line - 1].split(',').map(str::to_string).collect();
    cells[j] = value.to_string();
    lines[line - 1] = cells.join(",");
    lines.join("\n") + "\n"
}

fn drop_column(text: &str, col: &str) -> String {
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let j = header.iter().position(|h| *h == col).unwrap();
    text.lines()
        .map(|l| l.split(',').enumerate().filter(|(i, _)| *i != j).map(|(_, c)| c).collect::<Vec<_>>().join(","))
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

fn truncate_rows(text: &str, rows: usize) -> String {
    text.lines().take(rows + 1).collect::<Vec<_>>().join("\n") + "\n"
}

#[test]
fn bad_trial_csv_corpus() {
    let fx = Fx::new();
    let clean = fx.trial.to_csv();
    let ragged = {
        let mut lines: Vec<String> = clean.lines().map(str::to_string).collect();
        let cut = lines[4].rfind(',').unwrap();
        lines[4].truncate(cut);
        lines.join("\n") + "\n"
    };
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("empty", String::new(), vec![":1"]),
        ("whitespace only", " \n\n".into(), vec![":1"]),
        ("header only", "t,r,e,f\n".into(), vec![":2", "no data"]),
        ("header only crlf", "t,r,e,f\r\n".into(), vec![":2", "no data"]),
        ("missing e", drop_column(&clean, "e"), vec![":1", "'e'"]),
        ("missing r", drop_column(&clean, "r"), vec![":1", "'r'"]),
        ("ragged row", ragged, vec![":5", "fields"]),
        ("extra cell", set_cell(&clean, 6, "u", "1.0,2.0"), vec![":6", "fields"]),
        ("non-numeric", set_cell(&clean, 7, "e", "abc"), vec![":7", "'e'", "abc"]),
        ("empty cell", set_cell(&clean, 7, "f", ""), vec![":7", "'f'"]),
        ("NaN", set_cell(&clean, 8, "f", "NaN"), vec![":8", "'f'", "NaN"]),
        ("nan lower", set_cell(&clean, 8, "e", "nan"), vec![":8", "'e'"]),
        ("inf", set_cell(&clean, 9, "r", "inf"), vec![":9", "'r'", "infinite"]),
        ("-infinity", set_cell(&clean, 9, "e", "-infinity"), vec![":9", "'e'"]),
        ("overflow", set_cell(&clean, 9, "e", "1e400"), vec![":9", "'e'"]),
        ("decimal comma", set_cell(&clean, 10, "e", "\"1,5\""), vec![":10", "'e'", "decimal comma"]),
        (
            "duplicate header",
            clean.replacen("t,r,e,f", "t,r,e,f,e", 1).replace('\n', ",0\n").replacen(",0\n", "\n", 1),
            vec![":1", "duplicate", "'e'"],
        ),
        ("empty header name", clean.replacen("t,r,e,f,y,u", "t,r,e,f,y,", 1), vec![":1", "empty"]),
        ("semicolons", clean.replace(',', ";"), vec![":1", "missing"]),
        ("length mismatch", truncate_rows(&clean, 30), vec!["n_ac + n_c", "config.json", "30"]),
        ("length equal", truncate_rows(&clean, 40), vec!["n_ac + n_c", "config.json", "40"]),
    ];
    let mut cases: Vec<(&str, Vec<u8>, Vec<&str>)> = cases.into_iter().map(|(n, t, e)| (n, t.into_bytes(), e)).collect();
    // A Latin-1 byte in line 3 is not UTF-8 text.
    cases.push(("not utf-8", b"r,e,f\n0,0,0\n0,1\xe9,0\n0,0,0\n".to_vec(), vec![":3", "UTF-8"]));
    let mut failures = Vec::new();
    for (name, text, expect) in &cases {
        let bad = fx.file("bad.csv", text);
        let mut want = vec!["bad.csv"];
        want.extend(expect.iter().copied());
        for (cmd, args) in
            [("learn", learn_args(&fx, &fx.model, &bad, &fx.config)), ("evidence", evidence_args(&fx.model, &bad, &fx.config))]
        {
            failures.extend(check_error(&fx, &format!("{cmd} {name}"), &args, &want));
        }
        if !name.starts_with("length") {
            failures.extend(check_error(&fx, &format!("tune {name}"), &tune_args(&fx, &fx.model, &bad, None), &want));
        }
        // The bad file as the second of two trials is still found.
        let mut two = learn_args(&fx, &fx.model, &fx.data, &fx.config);
        two.extend(["--data".into(), s(&bad)]);
        failures.extend(check_error(&fx, &format!("learn second-file {name}"), &two, &want));
        assert!(!fx.outs().join("F.csv").exists());
    }
    let missing = fx.path("nope.csv");
    failures.extend(check_error(&fx, "missing file", &learn_args(&fx, &fx.model, &missing, &fx.config), &["nope.csv"]));
    let dir = fx.path("adir");
    std::fs::create_dir_all(&dir).unwrap();
    failures.extend(check_error(&fx, "directory as data", &learn_args(&fx, &fx.model, &dir, &fx.config), &["adir"]));
    report(failures);
}

#[test]
fn bad_model_corpus() {
    let fx = Fx::new();
    let printer = PRINTER_MODEL;
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("non-proper controller", printer.replace("den = [1, -1.65, 0.704]", "den = [1, -1.65]"), vec!["controller", "proper"]),
        (
            "non-proper zpk plant",
            printer.replace("[0.0, 0.0], [0.0, 0.0], [0.0, 0.0],", "").replace("[1.0, 0.0], [1.0, 0.0],", ""),
            vec!["plant", "proper"],
        ),
        ("zero leading den", printer.replace("den = [1, -1.65, 0.704]", "den = [0, 1, -1.65, 0.704]"), vec!["controller.den", "zero"]),
        ("unknown top key", format!("colour = \"red\"\n{printer}"), vec!["colour", "unknown"]),
        (
            "unknown plant key",
            printer.replace("gain = 2.941176470588235e-9", "gain = 2.941176470588235e-9\ndelay = 3"),
            vec!["plant.delay"],
        ),
        ("mixed forms", printer.replace("num = [109", "zeros = []\nnum = [109"), vec!["controller", "mixed"]),
        ("missing controller", printer.split("[controller]").next().unwrap().to_string(), vec!["controller", "missing"]),
        ("lonely complex pole", printer.replace(", [0.835, -0.43448245073880715]", ""), vec!["plant.poles"]),
        ("zero sample time", printer.replace("sample_time = 1e-3", "sample_time = 0.0"), vec!["sample_time"]),
        ("string coefficient", printer.replace("num = [109,", "num = [\"109\","), vec!["controller.num[0]"]),
        ("syntax error", printer.replace("gain = 2.941176470588235e-9", "gain = = 2"), vec!["model.bad.toml:"]),
        (
            "ill-posed loop",
            "sample_time = 1e-3\n[plant]\nnum = [1.0, 0.0]\nden = [1.0, 0.5]\n[controller]\nnum = [-1.0]\nden = [1.0]\n".into(),
            vec!["controller"],
        ),
        ("unstable loop", simple_model(3.0), vec!["unstable"]),
        ("marginal loop", simple_model(1.5), vec!["unstable"]),
    ];
    let mut failures = Vec::new();
    let space = fx.file("space.toml", SMALL_SPACE);
    for (name, text, expect) in &cases {
        let m = fx.file("model.bad.toml", text);
        let mut want = vec!["model.bad.toml"];
        want.extend(expect.iter().copied());
        failures.extend(check_error(&fx, &format!("learn {name}"), &learn_args(&fx, &m, &fx.data, &fx.config), &want));
        failures.extend(check_error(&fx, &format!("evidence {name}"), &evidence_args(&m, &fx.data, &fx.config), &want));
        failures.extend(check_error(&fx, &format!("tune {name}"), &tune_args(&fx, &m, &fx.data, Some(&space)), &want));
        let exp = fx.file("exp.toml", common::fixtures::experiment_toml("model.bad.toml", ""));
        failures.extend(check_error(&fx, &format!("simulate {name}"), &simulate_args(&fx, &exp), &want));
        if !name.contains("stable") && !name.contains("marginal") {
            let args = ["inspect".to_string(), "--model".into(), s(&m), "--json".into()];
            failures.extend(check_error(&fx, &format!("inspect {name}"), &args, &want));
        }
    }
    report(failures);
}

#[test]
fn bad_config_corpus() {
    let fx = Fx::new();
    let obf = |c: &str, a: &str| {
        format!(
            r#"{{"n_ac": 20, "n_c": 20, "nonlinear": ["coulomb"], "gamma": 1e-9, "kernel": {{"family": "obf", "causal_poles": {c}, "anticausal_poles": {a}, "lambda": 1e9}}}}"#
        )
    };
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("obf pole on circle", obf("[[1.0, 0.0]]", "[[0.5, 0.0]]"), vec!["causal_poles"]),
        ("obf pole outside", obf("[[0.5, 0.0]]", "[[0.5, 0.9], [0.5, -0.9]]"), vec!["anticausal_poles"]),
        ("obf lonely complex pole", obf("[[0.5, 0.3]]", "[[0.5, 0.0]]"), vec!["causal_poles"]),
        ("negative lambda", GOOD_CONFIG.replace("\"lambda_c\": 1e3", "\"lambda_c\": -1e3"), vec!["kernel.lambda_c"]),
        ("zero lambda", GOOD_CONFIG.replace("\"lambda_ac\": 1e2", "\"lambda_ac\": 0"), vec!["kernel.lambda_ac"]),
        (
            "zero identity lambda",
            r#"{"n_ac": 2, "n_c": 2, "gamma": 1e-9, "kernel": {"family": "identity", "lambda": 0.0}}"#.into(),
            vec!["kernel.lambda"],
        ),
        ("beta one", GOOD_CONFIG.replace("\"beta_c\": 0.9", "\"beta_c\": 1.0"), vec!["kernel.beta_c"]),
        ("negative gamma", GOOD_CONFIG.replace("\"gamma\": 1e-8", "\"gamma\": -1e-8"), vec!["gamma"]),
        ("zero alpha", GOOD_CONFIG.replace("\"alpha\": 1.0", "\"alpha\": 0.0"), vec!["alpha"]),
        ("unknown top key", GOOD_CONFIG.replace("\"alpha\"", "\"colour\": 1, \"alpha\""), vec!["colour"]),
        ("unknown kernel key", GOOD_CONFIG.replace("\"beta_ac\": 0.9", "\"beta_ac\": 0.9, \"rho\": 0.5"), vec!["rho"]),
        ("unknown family", GOOD_CONFIG.replace("\"tc\"", "\"gaussian\""), vec!["gaussian"]),
        ("unknown nonlinear", GOOD_CONFIG.replace("\"coulomb\"", "\"viscous\""), vec!["viscous"]),
        ("n_ac alone", GOOD_CONFIG.replace("\"n_c\": 20,", ""), vec!["n_ac"]),
        ("negative n_c", GOOD_CONFIG.replace("\"n_c\": 20", "\"n_c\": -20"), vec!["config.bad.json:1:"]),
        ("huge number", GOOD_CONFIG.replace("1e3", "1e999"), vec!["config.bad.json:2:"]),
        ("syntax error", GOOD_CONFIG.replace("\"alpha\": 1.0,", "\"alpha\": 1.0,,"), vec!["config.bad.json:3:"]),
        ("not an object", "[1, 2]".into(), vec!["config.bad.json:1:"]),
        ("empty", String::new(), vec!["config.bad.json:1:"]),
        ("missing gamma", GOOD_CONFIG.replace(", \"gamma\": 1e-8", ""), vec!["gamma"]),
        ("empty basis", r#"{"gamma": 1e-9, "kernel": {"family": "identity", "lambda": 1.0}}"#.into(), vec!["nonlinear"]),
    ];
    let mut failures = Vec::new();
    for (name, text, expect) in &cases {
        let c = fx.file("config.bad.json", text);
        let mut want = vec!["config.bad.json"];
        want.extend(expect.iter().copied());
        failures.extend(check_error(&fx, &format!("learn {name}"), &learn_args(&fx, &fx.model, &fx.data, &c), &want));
        failures.extend(check_error(&fx, &format!("evidence {name}"), &evidence_args(&fx.model, &fx.data, &c), &want));
    }
    // gamma = 0 is least squares: fine for learn, an error for evidence.
    let c = fx.file("config.bad.json", GOOD_CONFIG.replace("\"gamma\": 1e-8", "\"gamma\": 0"));
    failures.extend(check_error(&fx, "evidence gamma 0", &evidence_args(&fx.model, &fx.data, &c), &["config.bad.json", "gamma"]));
    report(failures);
}

#[test]
fn bad_search_space_corpus_rejected_before_work() {
    let fx = Fx::new();
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("unknown key", format!("{SMALL_SPACE}colour = 1\n"), vec!["space.bad.toml:7", "colour"]),
        ("unknown obf key", format!("{SMALL_SPACE}[obf]\nshape = 1\n"), vec!["space.bad.toml:8", "shape"]),
        ("unknown range key", format!("{SMALL_SPACE}beta = {{ min = 0.5, max = 0.9, step = 0.1 }}\n"), vec!["space.bad.toml:7", "step"]),
        ("empty n_ac", SMALL_SPACE.replace("n_ac = [10]", "n_ac = []"), vec!["n_ac"]),
        ("empty families", SMALL_SPACE.replace("families = [\"tc\", \"obf\"]", "families = []"), vec!["families"]),
        ("unknown family", SMALL_SPACE.replace("\"obf\"", "\"gaussian\""), vec!["families[1]", "gaussian"]),
        ("beta to one", format!("{SMALL_SPACE}beta = {{ min = 0.5, max = 1.0 }}\n"), vec!["beta"]),
        ("beta negative", format!("{SMALL_SPACE}beta = {{ min = -0.1, max = 0.9 }}\n"), vec!["beta"]),
        ("beta reversed", format!("{SMALL_SPACE}beta = {{ min = 0.9, max = 0.5 }}\n"), vec!["beta"]),
        ("scale zero", format!("{SMALL_SPACE}scale = {{ min = 0.0, max = 1.0 }}\n"), vec!["scale"]),
        ("rho outside", format!("{SMALL_SPACE}rho = {{ min = -1.0, max = 0.5 }}\n"), vec!["rho"]),
        ("points zero", SMALL_SPACE.replace("points = 32", "points = 0"), vec!["points"]),
        ("obf pole outside", format!("{SMALL_SPACE}[obf]\ncausal_poles = [[1.2, 0.0]]\n"), vec!["obf.causal_poles[0]"]),
        (
            "obf pole on circle",
            format!("{SMALL_SPACE}[obf]\nanticausal_poles = [[0.0, 1.0], [0.0, -1.0]]\n"),
            vec!["obf.anticausal_poles[0]"],
        ),
        ("obf lonely complex", format!("{SMALL_SPACE}[obf]\ncausal_poles = [[0.5, 0.3]]\n"), vec!["obf.causal_poles"]),
        ("obf zero functions", format!("{SMALL_SPACE}[obf]\nfunctions = [0]\n"), vec!["obf.functions"]),
        ("obf zero random poles", format!("{SMALL_SPACE}[obf]\nrandom_poles = 0\n"), vec!["obf.random_poles"]),
        ("obf without poles", format!("{SMALL_SPACE}[obf]\nmodel_zeros = false\nrandom_sets = 0\n"), vec!["obf", "no pole set"]),
        ("obf decay zero", format!("{SMALL_SPACE}[obf]\ndecay = {{ min = 0.0, max = 1.0 }}\n"), vec!["obf.decay"]),
        ("unknown units", format!("{SMALL_SPACE}units = \"furlongs\"\n"), vec!["space.bad.toml:7", "furlongs"]),
        ("wrong type", SMALL_SPACE.replace("points = 32", "points = \"many\""), vec!["space.bad.toml:4", "many"]),
        ("negative order", SMALL_SPACE.replace("n_ac = [10]", "n_ac = [-10]"), vec!["space.bad.toml:2"]),
        (
            "too long",
            SMALL_SPACE.replace("n_ac = [10]", "n_ac = [600]").replace("n_c = [10, 20]", "n_c = [10, 600]"),
            vec!["n_ac + n_c", "1200"],
        ),
    ];
    let mut failures = Vec::new();
    for (name, text, expect) in &cases {
        let sp = fx.file("space.bad.toml", text);
        let mut want = vec!["space.bad.toml"];
        want.extend(expect.iter().copied());
        let t0 = std::time::Instant::now();
        failures.extend(check_error(&fx, &format!("tune {name}"), &tune_args(&fx, &fx.model, &fx.data, Some(&sp)), &want));
        if fx.outs().join("tune").exists() {
            failures.push(format!("[tune {name}] created the output folder before rejecting the space"));
            std::fs::remove_dir_all(fx.outs().join("tune")).unwrap();
        }
        // "Before any work": far less than a search (tests never assert timing finely).
        if t0.elapsed() > Duration::from_secs(5) {
            failures.push(format!("[tune {name}] took {:?} to reject", t0.elapsed()));
        }
    }
    report(failures);
}

fn simulate_args(fx: &Fx, exp: &Path) -> Vec<String> {
    vec!["simulate".into(), "--experiment".into(), s(exp), "--out".into(), s(&fx.outs().join("sim"))]
}

#[test]
fn simulate_small_experiment_and_bad_experiments() {
    let fx = Fx::new();
    let exp = fx.file("exp.toml", common::fixtures::experiment_toml("model.toml", ""));
    let r = run(&simulate_args(&fx, &exp));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let dir = fx.outs().join("sim");
    let summary = json(&std::fs::read_to_string(dir.join("summary.json")).unwrap());
    let rmse = floats(&summary["methods"][0]["rmse"]);
    assert_eq!(rmse.len(), 2);
    assert!(rmse.iter().all(|x| x.is_finite() && *x > 0.0));
    // Each trial log re-reads as a valid trial with the recorded rmse of e.
    for (j, want) in rmse.iter().enumerate() {
        let t = Trial::load(&dir.join(format!("nominal/ilcbf/trial_{:02}.csv", j + 1))).unwrap();
        assert_eq!(t.len(), 300);
        let got = (t.e.iter().map(|v| v * v).sum::<f64>() / t.len() as f64).sqrt();
        assert!(rel(got, *want) < 1e-12);
    }
    std::fs::remove_dir_all(&dir).unwrap();

    let good = common::fixtures::experiment_toml("model.toml", "");
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("unknown key", common::fixtures::experiment_toml("model.toml", "colour = 1"), vec!["exp.bad.toml:4", "colour"]),
        ("unknown simulation key", good.replace("noise_std = 1e-6", "noise_std = 1e-6\nwind = 3"), vec!["exp.bad.toml:14", "wind"]),
        ("unknown method config key", good.replace("gamma = 0.0 }", "gamma = 0.0, beta = 1 }"), vec!["exp.bad.toml", "beta"]),
        ("unknown segment kind", good.replace("kind = \"move\"", "kind = \"jump\""), vec!["exp.bad.toml", "jump"]),
        ("zero trials", good.replace("trials = 2", "trials = 0"), vec!["trials"]),
        ("negative noise", good.replace("noise_std = 1e-6", "noise_std = -1e-6"), vec!["simulation.noise_std"]),
        ("missing model file", common::fixtures::experiment_toml("nope.toml", ""), vec!["nope.toml"]),
        ("unstable model", common::fixtures::experiment_toml("unstable.toml", ""), vec!["unstable.toml", "unstable"]),
        ("bad method structure", good.replace("config = {", "config = { n_ac = 200, n_c = 100,"), vec!["method[0]", "n_ac + n_c"]),
        (
            "tuned space too long",
            format!("{good}\n[tuned]\nname = \"t\"\nspace = {{ n_ac = [200], n_c = [100] }}\n"),
            vec!["tuned.space", "n_ac"],
        ),
        ("tuned unknown key", format!("{good}\n[tuned]\nname = \"t\"\nspeed = 1\n"), vec!["exp.bad.toml:21", "speed"]),
    ];
    fx.file("unstable.toml", simple_model(3.0));
    let mut failures = Vec::new();
    for (name, text, expect) in &cases {
        let e = fx.file("exp.bad.toml", text);
        let mut want = vec![];
        if !expect.iter().any(|w| w.ends_with(".toml") || w.contains(".toml:")) {
            want.push("exp.bad.toml");
        }
        want.extend(expect.iter().copied());
        failures.extend(check_error(&fx, &format!("simulate {name}"), &simulate_args(&fx, &e), &want));
    }
    report(failures);
}

#[test]
fn unwritable_output_is_an_error_without_output() {
    let fx = Fx::new();
    let blocker = fx.file("outs/plain-file", "not a folder");
    let space = fx.file("space.toml", SMALL_SPACE);
    let exp = fx.file("exp.toml", common::fixtures::experiment_toml("model.toml", ""));
    let inside = blocker.join("sub");
    let mut failures = Vec::new();
    let mut learn = learn_args(&fx, &fx.model, &fx.data, &fx.config);
    *learn.last_mut().unwrap() = s(&inside.join("F.csv"));
    failures.extend(check_error(&fx, "learn out inside a file", &learn, &["plain-file"]));
    let mut tune = tune_args(&fx, &fx.model, &fx.data, Some(&space));
    let i = tune.iter().position(|a| a == "--out").unwrap();
    tune[i + 1] = s(&inside);
    failures.extend(check_error(&fx, "tune out inside a file", &tune, &["plain-file"]));
    let sim = vec!["simulate".into(), "--experiment".into(), s(&exp), "--out".into(), s(&inside)];
    failures.extend(check_error(&fx, "simulate out inside a file", &sim, &["plain-file"]));
    // learn --out naming an existing folder.
    let folder = fx.outs().join("a-folder");
    std::fs::create_dir_all(&folder).unwrap();
    *learn.last_mut().unwrap() = s(&folder);
    failures.extend(check_error(&fx, "learn out is a folder", &learn, &["a-folder"]));
    report(failures);
}

// ---------------------------------------------------------------------------
// Atomic results

fn kill_after(args: &[String], wait: Duration) -> std::process::ExitStatus {
    let mut child =
        command().args(args).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null()).spawn().expect("spawn kilc-tune");
    std::thread::sleep(wait);
    let _ = child.kill(); // SIGKILL
    child.wait().unwrap()
}

fn final_outputs(dir: &Path) -> Vec<PathBuf> {
    snapshot(dir).into_keys().filter(|p| !p.file_name().unwrap().to_string_lossy().ends_with(".tmp")).collect()
}

#[test]
fn killed_tune_leaves_no_results() {
    let fx = Fx::new();
    // The default space on N = 1200 takes several seconds.
    let args = tune_args(&fx, &fx.model, &fx.data, None);
    let status = kill_after(&args, Duration::from_millis(800));
    assert!(!status.success(), "tune finished within 0.8 s; the test needs a longer run");
    let dir = fx.outs().join("tune");
    let left = final_outputs(&dir);
    assert!(left.is_empty(), "killed tune left final outputs: {left:?}");
    let tmp: Vec<_> = snapshot(&dir).into_keys().collect();
    assert!(tmp.is_empty(), "killed tune left temporary files: {tmp:?}");
}

#[test]
fn killed_simulate_leaves_no_results() {
    let fx = Fx::new();
    // The printer experiment (tuning, three methods, a mismatch run) takes several seconds.
    let exp = fx.file("printer.toml", include_str!("../../experiments/printer/experiment.toml"));
    let status = kill_after(&simulate_args(&fx, &exp), Duration::from_millis(1000));
    assert!(!status.success(), "simulate finished within 1 s; the test needs a longer run");
    let dir = fx.outs().join("sim");
    let left = final_outputs(&dir);
    assert!(left.is_empty(), "killed simulate left final outputs: {left:?}");
    let tmp: Vec<_> = snapshot(&dir).into_keys().collect();
    assert!(tmp.is_empty(), "killed simulate left temporary files: {tmp:?}");
}

#[test]
fn stdout_closed_early_is_not_a_panic() {
    let fx = Fx::new();
    let mut child = command()
        .args(["inspect", "--model", &s(&fx.model), "--samples", "200000", "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // the reader goes away, like `| head -c 10`
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_ne!(out.status.code(), Some(101), "{stderr}");
}
