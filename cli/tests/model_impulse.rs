//! Models given as measured closed-loop impulse responses (`[closed_loop]`).
//!
//! The impulse responses of the printer's `SP` and `S` (from its P and C, over
//! the whole record) written as CSV files must give the same evidence,
//! posterior and tuned optimum as the transfer-function model; bad response
//! files are one line and exit 2; `simulate` refuses such a model.
use kilc::data::fmt;
use kilc::model::ClosedLoop;
use std::path::Path;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::printer::{self, PRINTER_MODEL};
use common::runner::{run, s, Run};

fn ok(r: &Run) -> serde_json::Value {
    assert_eq!(r.code, Some(0), "command failed: {}", r.stderr);
    serde_json::from_str(r.stdout.trim()).unwrap_or(serde_json::Value::Null)
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(f64::MIN_POSITIVE)
}

fn rel_vec(got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len());
    let num: f64 = got.iter().zip(want).map(|(g, w)| (g - w).powi(2)).sum::<f64>().sqrt();
    let den: f64 = want.iter().map(|w| w * w).sum::<f64>().sqrt();
    num / den.max(f64::MIN_POSITIVE)
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

fn response_csv(h: &[f64]) -> String {
    let mut s = String::from("h\n");
    for v in h {
        s.push_str(&fmt(*v));
        s.push('\n');
    }
    s
}

/// A folder with the printer model, the same loop as impulse responses, and trials.
struct Fx {
    dir: tempfile::TempDir,
    tf: std::path::PathBuf,
    measured: std::path::PathBuf,
    data: Vec<std::path::PathBuf>,
}

fn fixture() -> Fx {
    let dir = tempfile::tempdir().unwrap();
    let n = printer::experiment().reference.len();
    let tf = dir.path().join("model.toml");
    std::fs::write(&tf, PRINTER_MODEL).unwrap();
    let cl = printer::closed_loop();
    let sub = dir.path().join("responses");
    std::fs::create_dir_all(&sub).unwrap();
    std::fs::write(sub.join("h_sp.csv"), response_csv(&cl.impulse_sp(n))).unwrap();
    std::fs::write(sub.join("h_s.csv"), response_csv(&cl.impulse_s(n))).unwrap();
    let measured = dir.path().join("measured.toml");
    std::fs::write(&measured, "sample_time = 0.001\n[closed_loop]\nsp = \"responses/h_sp.csv\"\ns = \"responses/h_s.csv\"\n").unwrap();
    let mut data = Vec::new();
    for (seed, gain) in [(1u64, 0.0), (2, 1.5)] {
        let t = printer::bare_trial(seed, Some(printer::scaled_reference(gain)));
        let p = dir.path().join(format!("trial{seed}.csv"));
        std::fs::write(&p, t.to_csv()).unwrap();
        data.push(p);
    }
    Fx { dir, tf, measured, data }
}

const CONFIGS: [(&str, &str); 3] = [
    (
        "tc",
        r#"{"n_ac": 30, "n_c": 60, "nonlinear": ["coulomb"], "kernel": {"family": "tc", "lambda_c": 1e11, "beta_c": 0.95, "lambda_ac": 1e10, "beta_ac": 0.7}, "alpha": 0.5, "gamma": 3e-7}"#,
    ),
    (
        "dc",
        r#"{"n_ac": 100, "n_c": 100, "nonlinear": ["coulomb"], "kernel": {"family": "dc", "lambda_c": 7.5e9, "beta_c": 0.999, "rho_c": -0.92, "lambda_ac": 8.6e7, "beta_ac": 0.9, "rho_ac": -0.95}, "alpha": 0.48, "gamma": 1.3e-7}"#,
    ),
    (
        "paper",
        r#"{"n_ac": 100, "n_c": 100, "nonlinear": ["coulomb"], "alpha": 1.0, "gamma": 1e-15, "kernel": {"family": "obf", "causal_poles": [[0.141, 0.0], [-0.0905, 0.0]], "anticausal_poles": [[-0.033557046979865772, 0.0], [-0.68493150684931503, 0.0]], "lambda": 1.0}}"#,
    ),
];

#[test]
fn impulse_response_model_gives_the_same_evidence_and_posterior() {
    let fx = fixture();
    for (name, cfg) in CONFIGS {
        let c = fx.dir.path().join(format!("{name}.json"));
        std::fs::write(&c, cfg).unwrap();
        let mut args_tf = vec!["--model".to_string(), s(&fx.tf)];
        let mut args_m = vec!["--model".to_string(), s(&fx.measured)];
        for d in &fx.data {
            for a in [&mut args_tf, &mut args_m] {
                a.push("--data".into());
                a.push(s(d));
            }
        }
        for a in [&mut args_tf, &mut args_m] {
            a.extend(["--config".to_string(), s(&c), "--json".to_string()]);
        }
        let ev = |args: &[String]| ok(&run(&[&["evidence".to_string()], args].concat()))["log_evidence"].as_f64().unwrap();
        let (a, b) = (ev(&args_tf), ev(&args_m));
        assert!(rel(b, a) < 1e-9, "{name}: evidence {b} (impulse responses) against {a} (P and C): {:e}", rel(b, a));
        let learn = |args: &[String], tag: &str| {
            let out = fx.dir.path().join(format!("{name}_{tag}_F.csv"));
            ok(&run(&[&["learn".to_string()], args, &["--out".to_string(), s(&out), "--no-plots".to_string()]].concat()))
        };
        let (pa, pb) = (learn(&args_tf, "tf"), learn(&args_m, "m"));
        let (ta, tb) = (floats(&pa["theta"]), floats(&pb["theta"]));
        let (sa, sb) = (floats(&pa["theta_std"]), floats(&pb["theta_std"]));
        let fcol = |tag: &str| -> Vec<f64> {
            let text = std::fs::read_to_string(fx.dir.path().join(format!("{name}_{tag}_F.csv"))).unwrap();
            text.lines().skip(1).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect()
        };
        let (fa, fb) = (fcol("tf"), fcol("m"));
        eprintln!(
            "{name}: theta {:e}, theta_std {:e}, f {:e}, evidence {:e}",
            rel_vec(&tb, &ta),
            rel_vec(&sb, &sa),
            rel_vec(&fb, &fa),
            rel(b, a)
        );
        // The posterior mean as used (the feedforward f = Psi theta) to 1e-9. theta
        // itself, on this regressor (cond ~1e16), moves by 1e-9 to 3e-8 under rounding-level
        // changes of Phi (convolution against state-space filtering): 1e-7 there.
        assert!(rel_vec(&fb, &fa) < 1e-9, "{name}: feedforward differs by {:e}", rel_vec(&fb, &fa));
        assert!(rel_vec(&tb, &ta) < 1e-7, "{name}: theta differs by {:e}", rel_vec(&tb, &ta));
        assert!(rel_vec(&sb, &sa) < 1e-9, "{name}: theta_std differs by {:e}", rel_vec(&sb, &sa));
    }
}

#[test]
fn impulse_response_model_gives_the_same_tuned_optimum() {
    let fx = fixture();
    let space = fx.dir.path().join("space.toml");
    // A search whose refinement converges (two hyperparameters, identity kernel):
    // the optimum is then a property of the evidence function, not of the path.
    std::fs::write(&space, "families = [\"identity\"]\nn_ac = [30]\nn_c = [60]\npoints = 32\nrefine = 1\niterations = 100\n").unwrap();
    let tune = |model: &Path, tag: &str| {
        let out = fx.dir.path().join(tag);
        let mut args = vec!["tune".to_string(), "--model".into(), s(model)];
        for d in &fx.data {
            args.extend(["--data".to_string(), s(d)]);
        }
        args.extend(["--space", &s(&space), "--out", &s(&out), "--backend", "cpu", "--quiet", "--no-plots"].map(String::from));
        ok(&run(&args));
        let best: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("best.json")).unwrap()).unwrap();
        (best, out)
    };
    let (a, out_a) = tune(&fx.tf, "tuned_tf");
    let (b, _) = tune(&fx.measured, "tuned_m");
    let (la, lb) = (a["log_evidence"].as_f64().unwrap(), b["log_evidence"].as_f64().unwrap());
    assert!(rel(lb, la) < 1e-9, "tuned log evidence {lb} against {la}: {:e}", rel(lb, la));
    for key in [("kernel", "lambda"), ("alpha", ""), ("gamma", "")] {
        let (x, y) = if key.1.is_empty() { (&a[key.0], &b[key.0]) } else { (&a[key.0][key.1], &b[key.0][key.1]) };
        let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
        // The optimum is flat: the location agrees to the refinement's tolerance.
        assert!(rel(y, x) < 1e-4, "{key:?}: {y} against {x}");
    }
    // The same optimum: the TF model's winner, evaluated on the impulse responses.
    let mut args = vec!["evidence".to_string(), "--model".into(), s(&fx.measured)];
    for d in &fx.data {
        args.extend(["--data".to_string(), s(d)]);
    }
    args.extend(["--config".to_string(), s(&out_a.join("best.json")), "--json".into()]);
    let cross = ok(&run(&args))["log_evidence"].as_f64().unwrap();
    assert!(rel(cross, la) < 1e-9, "TF winner on the impulse-response model: {cross} against {la}");
}

#[test]
fn samples_beyond_the_file_are_zero() {
    let h = vec![0.0, 0.5, -0.25, 0.125];
    let cl = ClosedLoop::from_impulse_responses(h.clone(), None).unwrap();
    let u: Vec<f64> = (0..9).map(|t| (t as f64 * 0.7).cos()).collect();
    let want: Vec<f64> = (0..u.len()).map(|t| (0..h.len()).filter(|&k| k <= t).map(|k| h[k] * u[t - k]).sum()).collect();
    assert_eq!(cl.apply_sp(&u), want);
    assert_eq!(cl.impulse_sp(6), vec![0.0, 0.5, -0.25, 0.125, 0.0, 0.0]);
    assert_eq!(cl.try_impulse_s(3), None);
    assert!(cl.is_stable() && cl.poles().is_empty());
    // inspect reports what it can.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("h.csv"), response_csv(&h)).unwrap();
    let m = dir.path().join("m.toml");
    std::fs::write(&m, "sample_time = 0.01\n[closed_loop]\nsp = \"h.csv\"\n").unwrap();
    let v = ok(&run(&["inspect", "--model", &s(&m), "--samples", "6", "--json"]));
    assert_eq!(floats(&v["impulse_sp"]), vec![0.0, 0.5, -0.25, 0.125, 0.0, 0.0]);
    assert!(v["impulse_s"].is_null());
    assert_eq!(v["stable"], true);
    assert_eq!(v["sp_samples"], 4);
}

fn refused(args: &[&str], what: &str, expect: &str) {
    let r = run(args);
    assert_eq!(r.code, Some(2), "{what}: exit code (stderr: {})", r.stderr);
    let lines: Vec<&str> = r.stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{what}: one line, got {:?}", r.stderr);
    assert!(lines[0].starts_with("error: ") && lines[0].contains(expect), "{what}: expected '{expect}' in: {}", lines[0]);
    assert!(!r.stderr.contains("panicked"), "{what}: panic");
}

#[test]
fn bad_response_files_are_refused() {
    let fx = fixture();
    let dir = fx.dir.path();
    let config = dir.join("cfg.json");
    std::fs::write(&config, CONFIGS[0].1).unwrap();
    let cases: Vec<(&str, &str, &str, &str)> = vec![
        ("NaN sample", "sp = \"h.csv\"", "h\n0\n1e-9\nNaN\n", "h.csv:4"),
        ("inf sample", "sp = \"h.csv\"", "h\n0\ninf\n", "h.csv:3"),
        ("empty file", "sp = \"h.csv\"", "", "h.csv:1"),
        ("length zero", "sp = \"h.csv\"", "h\n", "no data rows"),
        ("no column h", "sp = \"h.csv\"", "x\n1\n", "missing required column 'h'"),
        ("all zero", "sp = \"h.csv\"", "h\n0\n0\n", "identically zero"),
        ("bad s", "sp = \"responses/h_sp.csv\"\ns = \"h.csv\"", "h\n1\n-inf\n", "h.csv:3"),
        ("missing file", "sp = \"nope.csv\"", "h\n1\n", "nope.csv"),
        ("no sp", "s = \"h.csv\"", "h\n1\n", "closed_loop.sp"),
        ("unknown key", "sp = \"h.csv\"\nspp = 1", "h\n1\n", "closed_loop.spp"),
        ("not a string", "sp = 3", "h\n1\n", "closed_loop.sp"),
    ];
    for (what, table, body, expect) in cases {
        std::fs::write(dir.join("h.csv"), body).unwrap();
        let m = dir.join("bad.toml");
        std::fs::write(&m, format!("sample_time = 0.001\n[closed_loop]\n{table}\n")).unwrap();
        let out = dir.join("out.csv");
        refused(&["evidence", "--model", &s(&m), "--data", &s(&fx.data[0]), "--config", &s(&config)], what, expect);
        refused(&["learn", "--model", &s(&m), "--data", &s(&fx.data[0]), "--config", &s(&config), "--out", &s(&out)], what, expect);
        refused(&["inspect", "--model", &s(&m)], what, expect);
        assert!(!out.exists(), "{what}: no output");
    }
    let both = dir.join("both.toml");
    std::fs::write(&both, format!("{PRINTER_MODEL}\n[closed_loop]\nsp = \"responses/h_sp.csv\"\n")).unwrap();
    refused(&["inspect", "--model", &s(&both)], "both forms", "not both");
    // simulate needs P and C.
    let exp = dir.join("exp.toml");
    std::fs::write(&exp, "model = \"measured.toml\"\ntrials = 1\n[reference]\nsegments = [{ kind = \"rest\", duration = 0.1 }]\n[[method]]\nname = \"a\"\nconfig = { nonlinear = [\"coulomb\"], kernel = { family = \"identity\", lambda = 1.0 }, gamma = 0.0 }\n").unwrap();
    refused(&["simulate", "--experiment", &s(&exp), "--out", &s(&dir.join("sim"))], "simulate", "closed_loop");
    assert!(!dir.join("sim").join("summary.json").exists());
}
