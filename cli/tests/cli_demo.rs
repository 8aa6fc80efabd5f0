//! The demo's main job and the experiment's full parts: which parts
//! `kilc-tune demo` (without `--full`) and `simulate --main-only` leave out.
//!
//! The parts marked `full = true` are read back from the experiment text with
//! the `toml` crate (not through the library's parser) and compared with what
//! the library and the binary leave out.
use kilc::experiment::{Experiment, PRINTER_EXPERIMENT};
use std::path::Path;
use std::process::Output;

#[path = "../../tests/common/mod.rs"]
mod common;

/// `kilc-tune ARGS` in the folder `cwd`.
fn kilc(args: &[&str], cwd: &Path) -> Output {
    common::runner::command().args(args).current_dir(cwd).output().expect("spawn kilc-tune")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The names of the phases on the `time per phase: NAME S s, ...; total T s` line.
fn phases(stderr: &str) -> Vec<String> {
    let line = stderr.lines().find_map(|l| l.strip_prefix("time per phase: ")).unwrap_or_else(|| panic!("no phase times in {stderr}"));
    let (list, total) = line.split_once("; total ").expect("a total");
    assert!(total.ends_with(" s"), "{line}");
    list.split(", ").map(|p| p.split(' ').next().unwrap_or("").to_string()).collect()
}

/// The `name`s of the entries of the array of tables `key` with `full = true`, and those without.
fn split_by_full(doc: &toml::Table, key: &str) -> (Vec<String>, Vec<String>) {
    let mut full = Vec::new();
    let mut main = Vec::new();
    for t in doc.get(key).and_then(|v| v.as_array()).into_iter().flatten() {
        let name = t.get("name").and_then(|n| n.as_str()).expect("a name").to_string();
        if t.get("full").and_then(|f| f.as_bool()) == Some(true) {
            full.push(name);
        } else {
            main.push(name);
        }
    }
    (full, main)
}

#[test]
fn main_parts_of_the_printer_experiment_leave_out_exactly_the_full_parts() {
    let doc: toml::Table = toml::from_str(PRINTER_EXPERIMENT).expect("the embedded experiment is TOML");
    let (full_tuned, main_tuned) = split_by_full(&doc, "tuned");
    let (full_mm, main_mm) = split_by_full(&doc, "mismatch");
    let (full_methods, main_methods) = split_by_full(&doc, "method");
    let robust_full = doc.get("robust").and_then(|r| r.get("full")).and_then(|f| f.as_bool()) == Some(true);
    // The issue's split: the main job is the tune, ILCBF, the paper's KILC, the tuned KILC and the new reference.
    assert_eq!(main_methods, ["ilcbf", "kilc-paper"]);
    assert!(full_methods.is_empty());
    assert_eq!((main_tuned.as_slice(), full_tuned.as_slice()), (&["kilc-tuned".to_string()][..], &["kilc-retuned".to_string()][..]));
    assert_eq!((main_mm.len(), full_mm.as_slice()), (0, &["gain-1.2".to_string()][..]));
    assert!(robust_full, "the robust report belongs to the full study");

    let exp = Experiment::printer().expect("embedded experiment");
    assert!(exp.has_full_parts());
    let names = |e: &Experiment| -> (Vec<String>, Vec<String>, Vec<String>) {
        (
            e.methods.iter().map(|m| m.name.clone()).collect(),
            e.tuned.iter().map(|t| t.name.clone()).collect(),
            e.mismatches.iter().map(|m| m.name.clone()).collect(),
        )
    };
    // Every part is in the experiment itself (simulate runs them all) ...
    let all_tuned: Vec<String> = main_tuned.iter().chain(&full_tuned).cloned().collect();
    let all_mm: Vec<String> = main_mm.iter().chain(&full_mm).cloned().collect();
    assert_eq!(names(&exp), (main_methods.clone(), all_tuned, all_mm));
    assert!(exp.robust.is_some() && exp.transfer.is_some());
    // ... and the main job drops exactly the full ones.
    let main = exp.main_parts();
    assert!(!main.has_full_parts());
    assert_eq!(names(&main), (main_methods, main_tuned, main_mm));
    assert!(main.robust.is_none(), "the robust report is a full part");
    assert!(main.transfer.is_some(), "the new reference is part of the main job");
    assert_eq!((main.trials, main.seed, main.reference.len()), (exp.trials, exp.seed, exp.reference.len()));
}

const MODEL: &str = "sample_time = 1e-3\n[plant]\nnum = [0.0, 0.1]\nden = [1.0, -0.9]\n[controller]\nnum = [0.5]\nden = [1.0]\n";

/// A small experiment: one main method, one full method and one full mismatch run.
fn small_experiment(dir: &Path, extra: &str) -> std::path::PathBuf {
    std::fs::write(dir.join("model.toml"), MODEL).unwrap();
    let text = common::fixtures::experiment_toml("model.toml", "")
        + &format!(
            r#"
[[method]]
name = "ilcbf-half"
full = true
config = {{ nonlinear = ["acceleration"], kernel = {{ family = "identity", lambda = 1.0 }}, alpha = 0.5, gamma = 0.0 }}

[[mismatch]]
name = "gain-1.2"
plant_gain = 1.2
full = true
{extra}"#
        );
    let p = dir.join("exp.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn simulate_main_only_leaves_out_the_full_parts_and_keeps_the_main_job_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let exp = small_experiment(dir.path(), "");
    let (all, main) = (dir.path().join("all"), dir.path().join("main"));
    let o = kilc(&["simulate", "--no-plots", "--experiment", &exp.display().to_string(), "--out", &all.display().to_string()], dir.path());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = kilc(
        &["simulate", "--no-plots", "--main-only", "--experiment", &exp.display().to_string(), "--out", &main.display().to_string()],
        dir.path(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert_eq!(phases(&err), ["trials", "outputs"], "{err}");
    assert!(!err.contains("mismatch run"), "{err}");
    // Everything: both methods, the mismatch run's logs.
    assert!(all.join("gain-1.2/ilcbf/trial_01.csv").is_file());
    assert!(all.join("nominal/ilcbf-half/trial_02.csv").is_file());
    // The main job: neither.
    assert!(!main.join("gain-1.2").exists(), "the full mismatch run was simulated");
    assert!(!main.join("nominal/ilcbf-half").exists(), "the full method was simulated");
    assert!(main.join("nominal/ilcbf/trial_02.csv").is_file());
    let (s_all, s_main) = (summary(&all), summary(&main));
    assert_eq!(s_main["mismatch"].as_array().map(Vec::len), Some(0));
    assert_eq!(s_all["mismatch"].as_array().map(Vec::len), Some(1));
    assert_eq!(s_main["methods"].as_array().map(Vec::len), Some(1));
    // The main method's trials do not depend on which other parts ran.
    assert_eq!(s_main["methods"][0]["rmse"], s_all["methods"][0]["rmse"]);
    assert_eq!(
        std::fs::read(main.join("nominal/ilcbf/trial_02.csv")).unwrap(),
        std::fs::read(all.join("nominal/ilcbf/trial_02.csv")).unwrap()
    );
}

#[test]
fn a_full_marker_that_is_not_a_boolean_is_refused_with_its_field() {
    let dir = tempfile::tempdir().unwrap();
    let exp = small_experiment(dir.path(), "\n[robust]\nfull = \"yes\"\nplant_gain = [0.9, 1.1]\n");
    let out = dir.path().join("out");
    let o = kilc(&["simulate", "--experiment", &exp.display().to_string(), "--out", &out.display().to_string()], dir.path());
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.starts_with("error: ") && err.contains("exp.toml") && err.contains("robust.full"), "{err}");
    assert!(!out.exists());
}

#[test]
fn demo_results_page_needs_full() {
    let dir = tempfile::tempdir().unwrap();
    let page = dir.path().join("page.md");
    let o = kilc(&["demo", "--results", &page.display().to_string(), "--out", "o"], dir.path());
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--full"), "{}", stderr(&o));
    assert!(!page.exists() && !dir.path().join("o").exists());
}

/// The default demo end to end: it runs the full default tune (tens of seconds
/// to minutes on two cores), hence ignored by default:
/// `cargo test --release --test cli_demo -- --ignored`.
#[test]
#[ignore]
fn default_demo_runs_the_main_job_only() {
    let dir = tempfile::tempdir().unwrap();
    // As in a checkout: the demo must not touch the repository's results page without --full.
    std::fs::create_dir_all(dir.path().join("experiments/printer")).unwrap();
    let o = kilc(&["demo", "--no-plots", "--out", "demo"], dir.path());
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    let out = dir.path().join("demo");
    for m in ["ilcbf", "kilc-paper", "kilc-tuned"] {
        assert!(out.join("nominal").join(m).join("trial_10.csv").is_file(), "{m}");
    }
    assert!(!out.join("nominal/kilc-retuned").exists(), "the re-tuned method ran");
    assert!(!out.join("gain-1.2").exists(), "the mismatch campaign ran");
    assert!(out.join("transfer/summary.json").is_file(), "the new reference did not run");
    assert!(!dir.path().join("experiments/printer/results.md").exists(), "the default demo wrote the repository's results page");
    let page = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(!page.contains("## Mismatch run") && !page.contains("## Robust convergence"));
    let s = summary(&out);
    assert_eq!(s["mismatch"].as_array().map(Vec::len), Some(0));
    assert_eq!(s["robust"].as_array().map(Vec::len), Some(0));
    assert_eq!(phases(&err), ["tune", "trials", "transfer", "outputs"], "{err}");
    assert!(!err.contains("mismatch run") && !err.contains("robust report"), "{err}");
}
