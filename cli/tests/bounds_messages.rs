//! Bounds on work and the wording of messages (issue 20, items 6 to 15).
//!
//! Each case runs the binary under a wall-clock limit and an address-space
//! limit, so a build without the bound fails the test instead of running for
//! hours or taking the machine's memory. `KILC_TUNE_BIN` replaces the binary.
use std::path::Path;
use std::time::Duration;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::folder::Folder;
use common::printer::{self, SMALL_SPACE, TC_CONFIG};
use common::runner::{check_all, run_limited, s, Run};

fn run(args: &[String]) -> Run {
    run_limited(args, Duration::from_secs(120), 4096)
}

/// The printer folder (`trial.csv` with noise seed 11) with `config.json`
/// and `space.toml`, and the trial's length.
fn fixture() -> (Folder, usize) {
    let (folder, trial) = printer::folder(11);
    folder.file("config.json", TC_CONFIG);
    folder.file("space.toml", SMALL_SPACE);
    (folder, trial.len())
}

/// The arguments of the commands on the fixture.
impl Folder {
    fn tune(&self, space: &Path, out: &str) -> Vec<String> {
        let mut a: Vec<String> = vec!["tune".into(), "--model".into(), s(&self.path("model.toml"))];
        a.extend(["--data".into(), s(&self.path("trial.csv")), "--space".into(), s(space)]);
        a.extend(["--backend".into(), "cpu".into(), "--no-plots".into(), "--out".into(), s(&self.path(out))]);
        a
    }
    fn evidence(&self, config: &Path) -> Vec<String> {
        let mut a: Vec<String> = vec!["evidence".into(), "--model".into(), s(&self.path("model.toml"))];
        a.extend(["--data".into(), s(&self.path("trial.csv")), "--config".into(), s(config), "--json".into()]);
        a
    }
}

/// Exit 2 with one `error:` line that contains every `want` and none of `not`; within the limits.
fn refused(r: &Run, want: &[&str], not: &[&str], case: &str) -> Option<String> {
    let lines: Vec<&str> = r.stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    let mut why = Vec::new();
    if r.timed_out {
        why.push("ran past its time limit".to_string());
    }
    if r.code != Some(2) {
        why.push(format!("exit {:?}, want 2", r.code));
    }
    if lines.len() != 1 || !lines[0].starts_with("error:") {
        why.push(format!("{} stderr lines, want one 'error:' line", lines.len()));
    }
    for w in want {
        if !r.stderr.contains(w) {
            why.push(format!("message lacks {w:?}"));
        }
    }
    for w in not {
        if r.stderr.contains(w) {
            why.push(format!("message contains {w:?}"));
        }
    }
    (!why.is_empty()).then(|| format!("[{case}] {}; stderr: {}", why.join(", "), r.stderr.trim().chars().take(400).collect::<String>()))
}

// ---------------------------------------------------------------------------
// Items 6 and 9: counts and ranges of a search space

#[test]
fn every_count_of_a_search_space_is_bounded_with_the_limit_in_the_message() {
    let (fx, _) = fixture();
    let cases: &[(&str, &str, &[&str])] = &[
        ("points", "points = 1000000000\n", &["points", "65536"]),
        ("refine", "refine = 100000000\n", &["refine", "64"]),
        ("iterations", "iterations = 100000000000\n", &["iterations", "10000"]),
        ("orders", "n_c = [10, 4000000]\n", &["n_c[1]", "5000"]),
        ("order list", &format!("n_c = [{}]\n", (1..=200).map(|i| i.to_string()).collect::<Vec<_>>().join(", ")), &["n_c", "64"]),
        ("random sets", "families = [\"obf\"]\n[obf]\nrandom_sets = 100000000\n", &["obf.random_sets", "64"]),
        ("random poles", "families = [\"obf\"]\n[obf]\nrandom_poles = 100000000\n", &["obf.random_poles", "64"]),
        ("functions", "families = [\"obf\"]\n[obf]\nfunctions = [4, 100000000]\n", &["obf.functions[1]", "64"]),
        ("sum terms", "families = [\"tc\"]\nsums = [[\"tc\", \"dc\", \"ss\", \"tc\", \"dc\"]]\n", &["sums[0]", "4"]),
        (
            "total work",
            "families = [\"tc\", \"dc\"]\nn_ac = [1, 2, 3, 4, 5, 6, 7, 8]\nn_c = [1, 2, 3, 4, 5, 6, 7, 8]\npoints = 65536\n",
            &["points", "4000000"],
        ),
    ];
    let mut failures = Vec::new();
    for (name, text, want) in cases {
        let space = fx.file(&format!("space-{name}.toml").replace(' ', "-"), format!("{text}\n"));
        let r = run_limited(&fx.tune(&space, &format!("out-{name}")), Duration::from_secs(20), 4096);
        failures.extend(refused(&r, want, &[], name));
        if r.stderr.contains("limit") && !r.stderr.contains("more than the limit") {
            failures.push(format!("[{name}] the message does not give the limit"));
        }
    }
    check_all(failures);
}

#[test]
fn a_range_is_exactly_two_numbers() {
    let (fx, _) = fixture();
    let cases: &[(&str, &str)] = &[
        ("beta", "beta = [0.1, 0.5, 0.9]"),
        ("scale", "scale = [1e-6, 1e18, 5]"),
        ("one number", "rho = [0.5]"),
        ("obf decay", "families = [\"obf\"]\n[obf]\ndecay = [0.3, 1.0, 0.5]"),
        ("gamma range", "gamma = [1e-12, 1e-8, 1e-6]"),
    ];
    let mut failures = Vec::new();
    for (name, text) in cases {
        let space = fx.file(
            &format!("range-{}.toml", name.replace(' ', "-")),
            format!("{SMALL_SPACE}{text}\n")
                .replace("families = [\"tc\"]\n", if text.contains("obf") { "" } else { "families = [\"tc\"]\n" }),
        );
        let r = run_limited(&fx.tune(&space, "out"), Duration::from_secs(20), 4096);
        failures.extend(refused(&r, &["exactly two numbers [min, max]"], &[], name));
    }
    // The two forms that are ranges still work.
    let ok = fx.file("range-ok.toml", format!("{SMALL_SPACE}beta = [0.5, 0.95]\nrho = {{ min = -0.5, max = 0.5 }}\n"));
    let r = run(&fx.tune(&ok, "out-ok"));
    if r.code != Some(0) {
        failures.push(format!("[two numbers] refused: {}", r.stderr.trim()));
    }
    check_all(failures);
}

// ---------------------------------------------------------------------------
// Item 7: sums of many terms

/// A configuration whose kernel is `terms` identity terms of `lambda / terms` each.
fn identity_sum(n: usize, terms: usize, lambda: f64) -> String {
    let t = vec![format!("{{\"family\": \"identity\", \"lambda\": {}}}", lambda / terms as f64); terms].join(", ");
    format!(
        "{{\"n_ac\": {n}, \"n_c\": {n}, \"nonlinear\": [\"coulomb\"], \"kernel\": {{\"family\": \"sum\", \"terms\": [{t}]}}, \"alpha\": 1.0, \"gamma\": 1e-8}}"
    )
}

fn log_evidence(r: &Run) -> f64 {
    assert_eq!(r.code, Some(0), "evidence failed: {}", r.stderr);
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).expect("JSON");
    v["log_evidence"].as_f64().expect("log_evidence")
}

#[test]
fn a_sum_with_too_many_terms_is_refused_with_the_limit() {
    let (fx, _) = fixture();
    let cfg = fx.file("sum1000.json", identity_sum(20, 1000, 1e2));
    let r = run_limited(&fx.evidence(&cfg), Duration::from_secs(60), 2048);
    check_all(refused(&r, &["kernel.terms", "at most 16"], &["panicked", "memory allocation"], "1000 terms").into_iter().collect());
}

#[test]
fn sum_memory_is_linear_in_the_terms_and_the_value_exact() {
    // 16 identity terms on 701 taps: a factor 701 x 11216. Side by side in the
    // square-root triangularisation this needs about 2.3 GB; linear in the
    // terms it fits in well under the limit here.
    let (fx, len) = fixture();
    let n = 350;
    assert!(2 * n < len);
    let sum = fx.file("sum16.json", identity_sum(n, 16, 1e2));
    let single = fx.file("single.json", identity_sum(n, 1, 1e2).replace("{\"family\": \"sum\", \"terms\": [", "").replace("}]}", "}"));
    let r = run_limited(&fx.evidence(&sum), Duration::from_secs(300), 1000);
    assert!(!r.timed_out, "the 16-term sum ran past 300 s");
    let got = log_evidence(&r);
    let want = log_evidence(&run(&fx.evidence(&single)));
    // 16 terms of lambda / 16 are the kernel lambda I exactly.
    assert!((got - want).abs() <= 1e-8 * want.abs(), "sum {got} vs single {want}");
}

// ---------------------------------------------------------------------------
// Item 8: robust delays

#[test]
fn a_robust_delay_of_at_least_the_record_is_refused_before_any_work() {
    let (fx, _) = fixture();
    // A record of 600 samples: the first rows of the trial.
    let text = std::fs::read_to_string(fx.path("trial.csv")).unwrap();
    fx.file("short.csv", text.lines().take(601).map(|l| format!("{l}\n")).collect::<String>());
    let mut failures = Vec::new();
    for (name, delay, want) in
        [("record length", 600, "600 samples"), ("longer than the record", 900, "600 samples"), ("huge", 100_000, "1000")]
    {
        let set = fx.file(&format!("set-{delay}.toml"), format!("[[member]]\nname = \"late\"\ndelay = {delay}\n"));
        let mut a: Vec<String> = vec!["robust".into(), "--model".into(), s(&fx.path("model.toml")), "--config".into()];
        a.extend([s(&fx.path("config.json")), "--data".into(), s(&fx.path("short.csv")), "--set".into(), s(&set), "--json".into()]);
        let r = run_limited(&a, Duration::from_secs(30), 2048);
        failures.extend(refused(&r, &["member[0].delay", want], &["panicked", "memory allocation"], name));
    }
    check_all(failures);
}

#[test]
fn grid_gains_with_min_equal_max_and_count_above_one_say_so() {
    let (fx, _) = fixture();
    let set = fx.file("grid.toml", "[grid]\nplant_gain = { min = 1.0, max = 1.0, count = 3 }\n");
    let mut a: Vec<String> = vec!["robust".into(), "--model".into(), s(&fx.path("model.toml")), "--config".into()];
    a.extend([s(&fx.path("config.json")), "--data".into(), s(&fx.path("trial.csv")), "--set".into(), s(&set)]);
    let r = run(&a);
    check_all(refused(&r, &["grid.plant_gain.count", "count = 1"], &["used twice"], "min = max").into_iter().collect());
}

// ---------------------------------------------------------------------------
// Item 10: posterior files

#[test]
fn a_posterior_whose_factor_does_not_match_the_kernel_or_with_a_negative_std_is_refused() {
    let (fx, _) = fixture();
    let post = fx.path("P.json");
    let mut a: Vec<String> = vec!["learn".into(), "--model".into(), s(&fx.path("model.toml")), "--data".into(), s(&fx.path("trial.csv"))];
    a.extend(["--config".into(), s(&fx.path("config.json")), "--out".into(), s(&fx.path("F.csv")), "--posterior".into(), s(&post)]);
    a.push("--no-plots".into());
    let r = run(&a);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let good: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&post).unwrap()).unwrap();
    fx.file("ref.csv", "r\n0\n0.001\n0.002\n0.001\n0\n");
    let apply = |p: &Path| -> Vec<String> {
        vec!["apply".into(), "--posterior".into(), s(p), "--reference".into(), s(&fx.path("ref.csv")), "--out".into(), s(&fx.path("A.csv"))]
    };
    assert_eq!(run(&apply(&post)).code, Some(0), "the unchanged posterior is applied");
    let mut failures = Vec::new();
    let mut narrow = good.clone();
    for row in narrow["cov_factor"].as_array_mut().unwrap() {
        row.as_array_mut().unwrap().truncate(5);
    }
    let p = fx.file("narrow.json", serde_json::to_string(&narrow).unwrap());
    failures.extend(refused(&run(&apply(&p)), &["narrow.json", "cov_factor", "5 entries"], &[], "5 columns"));
    let mut negative = good.clone();
    negative["theta_std"][0] = serde_json::json!(-1.0);
    let p = fx.file("negative.json", serde_json::to_string(&negative).unwrap());
    failures.extend(refused(&run(&apply(&p)), &["negative.json", "theta_std[0]", "negative"], &[], "theta_std = -1"));
    check_all(failures);
}

// ---------------------------------------------------------------------------
// Items 11 and 15: messages

#[test]
fn file_contents_are_not_echoed_in_errors() {
    let (fx, _) = fixture();
    let secret = "root:$6$SECRET-HASH-abcdefghijklmnopqrstuvwxyz:19000:0:99999:7:::";
    fx.file("shadow", format!("{secret}\ndaemon:*:19000:0:99999:7:::\n"));
    fx.file("measured.toml", "sample_time = 0.001\n[closed_loop]\nsp = \"shadow\"\n");
    let mut a: Vec<String> = vec!["evidence".into(), "--model".into(), s(&fx.path("measured.toml"))];
    a.extend(["--data".into(), s(&fx.path("trial.csv")), "--config".into(), s(&fx.path("config.json"))]);
    let mut failures = Vec::new();
    failures.extend(refused(&run(&a), &["shadow", "'h'"], &["SECRET", "root:", "daemon"], "shadow as sp"));
    // A real header with names is still listed.
    fx.file("named.csv", "time,value\n0,1\n");
    fx.file("named.toml", "sample_time = 0.001\n[closed_loop]\nsp = \"named.csv\"\n");
    a[2] = s(&fx.path("named.toml"));
    failures.extend(refused(&run(&a), &["named.csv", "'h'", "time, value"], &[], "named header"));
    // A long cell of a data row is not quoted.
    let mut text = std::fs::read_to_string(fx.path("trial.csv")).unwrap();
    let second = text.lines().nth(1).unwrap().to_string();
    let first_cell = second.split(',').next().unwrap().to_string();
    text = text.replacen(&second, &second.replacen(&first_cell, "TOKEN-0123456789-0123456789-0123456789", 1), 1);
    fx.file("bad-trial.csv", text);
    let mut b: Vec<String> = vec!["evidence".into(), "--model".into(), s(&fx.path("model.toml"))];
    b.extend(["--data".into(), s(&fx.path("bad-trial.csv")), "--config".into(), s(&fx.path("config.json"))]);
    failures.extend(refused(&run(&b), &["bad-trial.csv:2"], &["TOKEN"], "long cell"));
    check_all(failures);
}

#[test]
fn confusing_messages_are_plain() {
    let (fx, _) = fixture();
    let mut failures = Vec::new();
    // gamma = "auto": say what gamma may be.
    let space = fx.file("auto.toml", format!("{SMALL_SPACE}gamma = \"auto\"\n"));
    failures.extend(refused(&run(&fx.tune(&space, "o1")), &["auto.toml", "gamma is a number"], &["untagged"], "gamma = auto"));
    // NaN in JSON: say that JSON has no NaN.
    let nan = fx.file("nan.json", TC_CONFIG.replace("\"gamma\": 1e-8", "\"gamma\": NaN"));
    failures.extend(refused(&run(&fx.evidence(&nan)), &["nan.json:3", "no NaN"], &[], "NaN in JSON"));
    // A nonlinear-column mismatch in --accumulate is reported under nonlinear.
    let r = run(&fx.tune(&fx.path("space.toml"), "first"));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let other = fx.file("velocity.toml", format!("{SMALL_SPACE}nonlinear = [\"coulomb\", \"velocity\"]\n"));
    let mut a = fx.tune(&other, "second");
    a.extend(["--accumulate".into(), s(&fx.path("first/statistics.json"))]);
    failures.extend(refused(&run(&a), &["statistics.json: nonlinear"], &["n_ac:"], "accumulate nonlinear"));
    check_all(failures);
}

// ---------------------------------------------------------------------------
// Items 12 to 14: warnings

fn warnings(text: &str) -> Vec<&str> {
    text.lines().filter(|l| l.starts_with("warning:")).collect()
}

#[test]
fn quiet_hides_the_progress_but_not_the_warnings() {
    let (fx, _) = fixture();
    let mut a = fx.tune(&fx.path("space.toml"), "q");
    a.push("--quiet".into());
    let r = run(&a);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let best: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(fx.path("q/best.json")).unwrap()).unwrap();
    let diag: Vec<String> =
        best["diagnostics"]["warnings"].as_array().expect("diagnostics.warnings").iter().map(|w| w.as_str().unwrap().to_string()).collect();
    assert!(!diag.is_empty(), "this space (expand = false, one order) leaves the orders on an edge");
    for w in &diag {
        assert!(r.stderr.contains(w.as_str()), "--quiet hid the warning {w:?}; stderr: {}", r.stderr);
    }
    let mut b = fx.tune(&fx.path("space.toml"), "nw");
    b.extend(["--quiet".into(), "--no-warnings".into()]);
    let r = run(&b);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(warnings(&r.stderr).is_empty(), "--no-warnings printed: {}", r.stderr);
}

#[test]
fn accumulating_the_same_recording_again_warns() {
    let (fx, _) = fixture();
    let r = run(&fx.tune(&fx.path("space.toml"), "first"));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    // The same samples under another name: the warning is about the samples, not the name.
    std::fs::copy(fx.path("trial.csv"), fx.path("copy.csv")).unwrap();
    let mut a = fx.tune(&fx.path("space.toml"), "second");
    let i = a.iter().position(|x| x == "--data").unwrap();
    a[i + 1] = s(&fx.path("copy.csv"));
    a.extend(["--accumulate".into(), s(&fx.path("first/statistics.json")), "--quiet".into()]);
    let r = run(&a);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let w = warnings(&r.stderr);
    assert!(w.iter().any(|l| l.contains("copy.csv") && l.contains("stored trial 1") && l.contains("twice")), "no warning: {}", r.stderr);
    // A different recording does not warn.
    fx.file("other.csv", printer::bare_trial(99, None).to_csv());
    a[i + 1] = s(&fx.path("other.csv"));
    let j = a.iter().position(|x| x == "--out").unwrap();
    a[j + 1] = s(&fx.path("third"));
    let r = run(&a);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(!r.stderr.contains("twice"), "a new recording was taken for a repeat: {}", r.stderr);
}

#[test]
fn a_start_of_another_structure_warns() {
    let (fx, _) = fixture();
    // config.json has n_ac = n_c = 20; the space lists only n_ac = n_c = 10.
    let mut a = fx.tune(&fx.path("space.toml"), "warm");
    a.extend(["--start".into(), s(&fx.path("config.json")), "--quiet".into()]);
    let r = run(&a);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let w = warnings(&r.stderr);
    assert!(w.iter().any(|l| l.contains("config.json") && l.contains("n_ac = 20") && l.contains("structure")), "no warning: {}", r.stderr);
    // The same family and structure as the space: no such warning.
    fx.file("same.json", TC_CONFIG.replace("\"n_ac\": 20, \"n_c\": 20", "\"n_ac\": 10, \"n_c\": 10"));
    let mut b = fx.tune(&fx.path("space.toml"), "warm2");
    b.extend(["--start".into(), s(&fx.path("same.json")), "--quiet".into()]);
    let r = run(&b);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(!r.stderr.contains("--start"), "a matching start warned: {}", r.stderr);
}
