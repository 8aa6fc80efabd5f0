//! `learn --posterior`, `tune`'s `posterior.json` and `kilc-tune apply`:
//! the feedforward of a stored posterior on any reference.
//!
//! * `apply` on the recorded reference reproduces `learn`'s and `tune`'s
//!   `f`, `f_std` to 1e-12 relative;
//! * on a new reference, `f` and `f_std` agree with an independent N-space
//!   computation (`Cov = K - K Phi^T (Phi K Phi^T + gamma I)^-1 Phi K`, every
//!   matrix built here from DESIGN.md's formulas, not by the library);
//! * bad posterior and reference files: exit 2, one `error:` line, no output.
use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use kilc::rng::Rng;
use std::path::Path;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::compare::rel_diff;
use common::printer::{logged_trial as printer_trial, PRINTER_MODEL};
use common::runner::{run, s, Run};

fn ok(r: &Run) {
    assert_eq!(r.code, Some(0), "command failed: {}", r.stderr);
}

/// `learn --no-plots` of `data` with `config`, writing the feedforward `fout` and the posterior `post`.
fn learn(model: &Path, data: &Path, config: &Path, fout: &Path, post: &Path) -> Run {
    run(&[
        "learn",
        "--model",
        &s(model),
        "--data",
        &s(data),
        "--config",
        &s(config),
        "--out",
        &s(fout),
        "--posterior",
        &s(post),
        "--no-plots",
    ])
}

/// Columns of a numeric CSV by name.
fn csv_cols(path: &Path) -> std::collections::BTreeMap<String, Vec<f64>> {
    let text = std::fs::read_to_string(path).expect("read csv");
    let mut lines = text.lines();
    let head: Vec<String> = lines.next().expect("header").split(',').map(str::to_string).collect();
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); head.len()];
    for l in lines {
        for (c, v) in l.split(',').enumerate() {
            cols[c].push(v.parse().expect("number"));
        }
    }
    head.into_iter().zip(cols).collect()
}

const TC_CONFIG: &str = r#"{"n_ac": 20, "n_c": 30, "nonlinear": ["coulomb", "acceleration"],
 "kernel": {"family": "tc", "lambda_c": 1e10, "beta_c": 0.9, "lambda_ac": 1e9, "beta_ac": 0.8},
 "alpha": 1.0, "gamma": 1e-10}"#;

const PAPER_CONFIG: &str = r#"{"n_ac": 100, "n_c": 100, "nonlinear": ["coulomb"], "alpha": 1.0, "gamma": 1e-15,
 "kernel": {"family": "obf", "causal_poles": [[0.141, 0.0], [-0.0905, 0.0]],
 "anticausal_poles": [[-0.033557046979865772, 0.0], [-0.68493150684931503, 0.0]], "lambda": 1.0}}"#;

const ILCBF_CONFIG: &str =
    r#"{"nonlinear": ["acceleration", "coulomb"], "kernel": {"family": "identity", "lambda": 1}, "alpha": 1, "gamma": 0}"#;

#[test]
fn apply_on_the_recorded_reference_reproduces_learn() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.toml");
    std::fs::write(&model, PRINTER_MODEL).unwrap();
    let t1 = printer_trial(3, None);
    // A second trial with a non-zero feedforward and its own noise.
    let ff: Vec<f64> = t1.r.iter().enumerate().map(|(i, r)| 2.0 * r + 1e-3 * (i as f64 * 0.01).sin()).collect();
    let t2 = printer_trial(4, Some(ff));
    let (d1, d2) = (dir.path().join("t1.csv"), dir.path().join("t2.csv"));
    std::fs::write(&d1, t1.to_csv()).unwrap();
    std::fs::write(&d2, t2.to_csv()).unwrap();
    for (name, cfg) in [("tc", TC_CONFIG), ("paper", PAPER_CONFIG), ("ilcbf", ILCBF_CONFIG)] {
        let c = dir.path().join(format!("{name}.json"));
        std::fs::write(&c, cfg).unwrap();
        let (f, p, a) =
            (dir.path().join(format!("{name}_F.csv")), dir.path().join(format!("{name}_P.json")), dir.path().join(format!("{name}_A.csv")));
        ok(&run(&[
            "learn",
            "--model",
            &s(&model),
            "--data",
            &s(&d1),
            "--data",
            &s(&d2),
            "--config",
            &s(&c),
            "--out",
            &s(&f),
            "--posterior",
            &s(&p),
            "--no-plots",
        ]));
        let r = run(&["apply", "--posterior", &s(&p), "--reference", &s(&d2), "--out", &s(&a), "--json"]);
        ok(&r);
        let learned = csv_cols(&f);
        let applied = csv_cols(&a);
        assert_eq!(applied.keys().cloned().collect::<Vec<_>>(), vec!["f", "f_std", "r"], "{name}: columns of F.csv");
        assert!(rel_diff(&applied["r"], &t2.r) == 0.0, "{name}: r is echoed");
        let (ef, es) = (rel_diff(&applied["f"], &learned["f"]), rel_diff(&applied["f_std"], &learned["f_std"]));
        assert!(ef < 1e-12 && es < 1e-12, "{name}: f differs by {ef:e}, f_std by {es:e}");
        assert!(learned["f"].iter().any(|v| v.abs() > 0.0) && learned["f_std"].iter().any(|v| *v > 0.0), "{name}: non-trivial");
        // The posterior file identifies its data and is self-contained.
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        assert_eq!(v["format"], "kilc-posterior");
        assert_eq!(v["data"]["trials"], 2);
        assert_eq!(v["data"]["samples"], 2 * t1.len());
        assert_eq!(v["sample_time"], 1e-3);
        let summary: serde_json::Value = serde_json::from_str(r.stdout.trim()).unwrap();
        assert_eq!(summary["samples"], t2.len());
        let max_f = learned["f"].iter().fold(0.0f64, |a, v| a.max(v.abs()));
        assert_eq!(summary["max_abs_f"].as_f64().unwrap(), max_f, "{name}: --json summary");
    }
}

#[test]
fn tune_writes_a_posterior_that_apply_reproduces() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.toml");
    std::fs::write(&model, PRINTER_MODEL).unwrap();
    let t1 = printer_trial(5, None);
    let d1 = dir.path().join("t1.csv");
    std::fs::write(&d1, t1.to_csv()).unwrap();
    let space = dir.path().join("space.toml");
    std::fs::write(&space, "families = [\"tc\"]\nn_ac = [10]\nn_c = [10]\npoints = 16\nrefine = 1\niterations = 10\n").unwrap();
    let out = dir.path().join("tuned");
    ok(&run(&[
        "tune",
        "--model",
        &s(&model),
        "--data",
        &s(&d1),
        "--space",
        &s(&space),
        "--out",
        &s(&out),
        "--backend",
        "cpu",
        "--quiet",
        "--no-plots",
    ]));
    let a = dir.path().join("A.csv");
    ok(&run(&["apply", "--posterior", &s(&out.join("posterior.json")), "--reference", &s(&d1), "--out", &s(&a)]));
    let (tuned, applied) = (csv_cols(&out.join("feedforward.csv")), csv_cols(&a));
    assert!(rel_diff(&applied["f"], &tuned["f"]) < 1e-12 && rel_diff(&applied["f_std"], &tuned["f_std"]) < 1e-12);
    let best: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("best.json")).unwrap()).unwrap();
    let post: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("posterior.json")).unwrap()).unwrap();
    assert_eq!(post["config"]["kernel"], best["kernel"], "the posterior carries tune's configuration");
}

// ---------------------------------------------------------------------------
// Independent N-space check at a small size.

const N: usize = 60;
const TS: f64 = 1e-3;
/// Plant `b/(z - a)`, proportional controller `k`: `SP = b/(z - (a - b k))`.
const B_P: f64 = 0.4;
const A_P: f64 = 0.9;
const K_C: f64 = 0.5;

fn small_model() -> String {
    format!("sample_time = {TS}\n[plant]\nnum = [{B_P}]\nden = [1.0, {}]\n[controller]\nnum = [{K_C}]\nden = [1.0]\n", -A_P)
}

/// `J` from the closed-form impulse response `h(0) = 0`, `h(k) = b p^(k-1)`.
fn dense_j(n: usize) -> Mat<f64> {
    let p = A_P - B_P * K_C;
    let h = |k: usize| if k == 0 { 0.0 } else { B_P * p.powi(k as i32 - 1) };
    Mat::from_fn(n, n, |i, j| if i >= j { h(i - j) } else { 0.0 })
}

/// `Psi(r)`: FIR taps `tau = -n_ac..n_c` (`r(t - tau)`, zero outside) then `r'`
/// by central differences (one-sided at the ends), built from DESIGN.md.
fn psi(r: &[f64], n_ac: usize, n_c: usize) -> Mat<f64> {
    let n = r.len();
    let taps = n_ac + n_c + 1;
    let vel = |t: usize| -> f64 {
        if n < 2 {
            0.0
        } else if t == 0 {
            (r[1] - r[0]) / TS
        } else if t == n - 1 {
            (r[n - 1] - r[n - 2]) / TS
        } else {
            (r[t + 1] - r[t - 1]) / (2.0 * TS)
        }
    };
    Mat::from_fn(n, taps + 1, |t, c| {
        if c < taps {
            let tau = c as i64 - n_ac as i64;
            let s = t as i64 - tau;
            if s >= 0 && (s as usize) < n {
                r[s as usize]
            } else {
                0.0
            }
        } else {
            vel(t)
        }
    })
}

/// TC prior of DESIGN.md section 2 plus `alpha` for the velocity column.
fn prior(n_ac: usize, n_c: usize, lc: f64, bc: f64, lac: f64, bac: f64, alpha: f64) -> Mat<f64> {
    let taps = n_ac + n_c + 1;
    Mat::from_fn(taps + 1, taps + 1, |i, j| {
        if i == taps || j == taps {
            return if i == j { alpha } else { 0.0 };
        }
        let (ti, tj) = (i as i64 - n_ac as i64, j as i64 - n_ac as i64);
        if ti >= 0 && tj >= 0 {
            lc * bc.powi(ti.max(tj) as i32)
        } else if ti < 0 && tj < 0 {
            lac * bac.powi(((-ti).max(-tj) - 1) as i32)
        } else {
            0.0
        }
    })
}

#[test]
fn f_std_agrees_with_an_n_space_posterior_covariance() {
    let (n_ac, n_c) = (3, 4);
    let (lc, bc, lac, bac, alpha, gamma) = (2.0, 0.7, 0.5, 0.6, 1e-4, 1e-3);
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.toml");
    std::fs::write(&model, small_model()).unwrap();
    // A recorded trial: a smooth move, some feedforward, an error with "noise".
    let mut rng = Rng::new(11);
    let r: Vec<f64> = (0..N).map(|t| (1.0 - (t as f64 * 0.12).cos()) * 0.5).collect();
    let f: Vec<f64> = (0..N).map(|t| 0.1 * (t as f64 * 0.3).sin()).collect();
    let e: Vec<f64> = (0..N).map(|t| 0.2 * r[t] - 0.05 * f[t] + 1e-2 * rng.normal()).collect();
    let mut csv = String::from("r,e,f\n");
    for t in 0..N {
        csv.push_str(&format!("{:e},{:e},{:e}\n", r[t], e[t], f[t]));
    }
    let data = dir.path().join("trial.csv");
    std::fs::write(&data, csv).unwrap();
    let cfg = format!(
        r#"{{"n_ac": {n_ac}, "n_c": {n_c}, "nonlinear": ["velocity"], "kernel": {{"family": "tc", "lambda_c": {lc}, "beta_c": {bc}, "lambda_ac": {lac}, "beta_ac": {bac}}}, "alpha": {alpha}, "gamma": {gamma}}}"#
    );
    let config = dir.path().join("cfg.json");
    std::fs::write(&config, cfg).unwrap();
    let (fout, post) = (dir.path().join("F.csv"), dir.path().join("P.json"));
    ok(&learn(&model, &data, &config, &fout, &post));

    // N-space posterior: Y = e + J f, Phi = J Psi, Sigma = Phi K Phi^T + gamma I.
    let j = dense_j(N);
    let fv = Mat::from_fn(N, 1, |i, _| f[i]);
    let jf = &j * &fv;
    let y = Mat::from_fn(N, 1, |i, _| e[i] + jf[(i, 0)]);
    let phi = &j * psi(&r, n_ac, n_c);
    let k = prior(n_ac, n_c, lc, bc, lac, bac, alpha);
    let kpt = &k * phi.transpose();
    let sigma = Mat::from_fn(N, N, |a, b| (&phi * &kpt)[(a, b)] + if a == b { gamma } else { 0.0 });
    let llt = sigma.llt(Side::Lower).expect("Sigma is positive definite");
    let theta = &kpt * llt.solve(&y);
    let cov = &k - &kpt * llt.solve(kpt.transpose().to_owned());

    // New references, one shorter than n_ac + n_c.
    for (label, rn) in [
        ("new move", (0..45).map(|t| 0.8 * (t as f64 * 0.2).sin() + 0.01 * t as f64).collect::<Vec<f64>>()),
        ("short", vec![0.3, -0.1, 0.2, 0.5, 0.4]),
    ] {
        let mut csv = String::from("t,r,extra\n");
        for (t, v) in rn.iter().enumerate() {
            csv.push_str(&format!("{},{v:e},7\n", t as f64 * TS));
        }
        let rpath = dir.path().join("ref.csv");
        std::fs::write(&rpath, csv).unwrap();
        let out = dir.path().join("A.csv");
        ok(&run(&["apply", "--posterior", &s(&post), "--reference", &s(&rpath), "--out", &s(&out)]));
        let got = csv_cols(&out);
        let p_new = psi(&rn, n_ac, n_c);
        let f_want = &p_new * &theta;
        let c_new = &p_new * &cov * p_new.transpose();
        let f_want: Vec<f64> = (0..rn.len()).map(|i| f_want[(i, 0)]).collect();
        let std_want: Vec<f64> = (0..rn.len()).map(|i| c_new[(i, i)].max(0.0).sqrt()).collect();
        let (ef, es) = (rel_diff(&got["f"], &f_want), rel_diff(&got["f_std"], &std_want));
        assert!(ef < 1e-9, "{label}: f differs from the N-space mean by {ef:e}");
        assert!(es < 1e-9, "{label}: f_std differs from the N-space covariance by {es:e}");
        assert!(std_want.iter().any(|v| *v > 1e-6), "{label}: the band is not trivial");
    }
}

// ---------------------------------------------------------------------------
// Bad input.

fn refused(args: &[String], what: &str, out: &Path, expect: &str) {
    let r = run(args);
    assert_eq!(r.code, Some(2), "{what}: exit code (stderr: {})", r.stderr);
    let lines: Vec<&str> = r.stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{what}: one line, got {:?}", r.stderr);
    assert!(lines[0].starts_with("error: "), "{what}: {}", lines[0]);
    assert!(lines[0].contains(expect), "{what}: expected '{expect}' in: {}", lines[0]);
    assert!(!r.stderr.contains("panicked"), "{what}: panic");
    assert!(!out.exists(), "{what}: no output written");
}

#[test]
fn bad_posterior_and_reference_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model.toml");
    std::fs::write(&model, small_model()).unwrap();
    let mut csv = String::from("r,e,f\n");
    for t in 0..N {
        csv.push_str(&format!("{:e},{:e},0\n", (t as f64 * 0.1).sin(), 0.01 * (t as f64 * 0.37).cos()));
    }
    let data = dir.path().join("trial.csv");
    std::fs::write(&data, csv).unwrap();
    let config = dir.path().join("cfg.json");
    std::fs::write(&config, r#"{"n_ac": 2, "n_c": 2, "nonlinear": ["coulomb"], "kernel": {"family": "tc", "lambda_c": 1, "beta_c": 0.5, "lambda_ac": 1, "beta_ac": 0.5}, "alpha": 1, "gamma": 1e-3}"#).unwrap();
    let good = dir.path().join("P.json");
    ok(&learn(&model, &data, &config, &dir.path().join("F.csv"), &good));
    let text = std::fs::read_to_string(&good).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let reference = dir.path().join("ref.csv");
    std::fs::write(&reference, "r\n0.1\n0.2\n0.3\n").unwrap();
    let out = dir.path().join("out.csv");

    let edit = |f: &dyn Fn(&mut serde_json::Value)| {
        let mut w = v.clone();
        f(&mut w);
        serde_json::to_string(&w).unwrap()
    };
    let cases: Vec<(&str, String, &str)> = vec![
        ("not JSON", "this is not json".into(), "P.json:1:"),
        ("empty", String::new(), "P.json:1:"),
        ("wrong format", edit(&|w| w["format"] = "something else".into()), "format"),
        ("future version", edit(&|w| w["version"] = 7.into()), "version"),
        ("unknown field", edit(&|w| w["extra"] = 1.into()), "unknown field"),
        (
            "missing theta",
            edit(&|w| {
                w.as_object_mut().unwrap().remove("theta");
            }),
            "theta",
        ),
        (
            "theta too short",
            edit(&|w| {
                w["theta"].as_array_mut().unwrap().pop();
            }),
            "theta",
        ),
        (
            "ragged factor",
            edit(&|w| {
                w["cov_factor"][2].as_array_mut().unwrap().pop();
            }),
            "cov_factor[2]",
        ),
        (
            "factor rows",
            edit(&|w| {
                w["cov_factor"].as_array_mut().unwrap().pop();
            }),
            "cov_factor",
        ),
        ("overflowing number", text.replacen("\"sample_time\": 0.001", "\"sample_time\": 1e999", 1), "P.json:"),
        ("negative sample time", edit(&|w| w["sample_time"] = (-1.0).into()), "sample_time"),
        ("bad configuration", edit(&|w| w["config"]["gamma"] = (-1.0).into()), "config: gamma"),
        ("zero trials", edit(&|w| w["data"]["trials"] = 0.into()), "data"),
        ("inconsistent trial lengths", edit(&|w| w["data"]["samples"] = 3.into()), "data.samples_per_trial"),
    ];
    for (what, body, expect) in cases {
        let p = dir.path().join("bad").join("P.json");
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, body).unwrap();
        let args: Vec<String> =
            ["apply", "--posterior", &s(&p), "--reference", &s(&reference), "--out", &s(&out)].iter().map(|x| x.to_string()).collect();
        refused(&args, what, &out, expect);
    }
    let missing = dir.path().join("nope.json");
    refused(
        &["apply", "--posterior", &s(&missing), "--reference", &s(&reference), "--out", &s(&out)].map(String::from),
        "missing posterior",
        &out,
        "nope.json",
    );

    let refs: Vec<(&str, &str, &str)> = vec![
        ("no column r", "x,y\n1,2\n", "missing required column 'r'"),
        ("NaN", "r\n0.1\nNaN\n", "ref.csv:3"),
        ("empty", "", "ref.csv:1"),
        ("header only", "r\n", "no data rows"),
        ("decimal comma", "r\n\"0,5\"\n", "decimal comma"),
        ("ragged", "t,r\n0,1\n1\n", "ref.csv:3"),
    ];
    for (what, body, expect) in refs {
        std::fs::write(&reference, body).unwrap();
        refused(
            &["apply", "--posterior", &s(&good), "--reference", &s(&reference), "--out", &s(&out)].map(String::from),
            what,
            &out,
            expect,
        );
    }
}
