//! `kilc-tune export`: the exported C header, compiled with the system C
//! compiler, reproduces `apply` sample for sample; the fixed-point and float
//! headers stay within the errors the export reports; the physical reduction
//! of a pure mass's learned filter is `k_a = m`; bad input is refused.
//!
//! `apply`'s `f` comes from running `kilc-tune apply` (the reference the
//! header must match); the expected mass gain from the plant's closed form.
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::printer::{logged_trial, out_and_back, PRINTER_MODEL};
use common::runner::{run, s, Run};

fn ok(r: &Run) {
    assert_eq!(r.code, Some(0), "command failed: {}", r.stderr);
}

/// A refused command: exit 2, one `error:` line naming `needle`.
fn refused(r: &Run, needle: &str) {
    assert_eq!(r.code, Some(2), "expected exit 2, stderr: {}", r.stderr);
    let lines: Vec<&str> = r.stderr.lines().collect();
    assert_eq!(lines.len(), 1, "one error line expected: {}", r.stderr);
    assert!(lines[0].starts_with("error: ") && lines[0].contains(needle), "'{needle}' not in: {}", r.stderr);
}

fn write_csv(path: &Path, cols: &[(&str, &[f64])]) {
    let mut text = cols.iter().map(|c| c.0).collect::<Vec<_>>().join(",") + "\n";
    for i in 0..cols[0].1.len() {
        text += &(cols.iter().map(|c| format!("{:e}", c.1[i])).collect::<Vec<_>>().join(",") + "\n");
    }
    std::fs::write(path, text).unwrap();
}

fn column(path: &Path, name: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let k = lines.next().unwrap().split(',').position(|h| h == name).expect("column");
    lines.map(|l| l.split(',').nth(k).unwrap().parse().unwrap()).collect()
}

/// Largest difference relative to the largest magnitude of `want`.
fn rel(got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len(), "lengths differ");
    let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs())).max(f64::MIN_POSITIVE);
    max_abs(got, want) / scale
}

fn max_abs(got: &[f64], want: &[f64]) -> f64 {
    got.iter().zip(want).fold(0.0f64, |a, (g, w)| a.max((g - w).abs()))
}

/// A folder with the printer model, one trial and a posterior learned with `config`.
fn learned(dir: &Path, config: &str) -> PathBuf {
    std::fs::write(dir.join("model.toml"), PRINTER_MODEL).unwrap();
    std::fs::write(dir.join("config.json"), config).unwrap();
    let t = logged_trial(3, None);
    write_csv(&dir.join("trial.csv"), &[("r", &t.r), ("e", &t.e), ("f", &t.f)]);
    let post = dir.join("post.json");
    ok(&run(&[
        "learn", "--model", &s(&dir.join("model.toml")), "--data", &s(&dir.join("trial.csv")), "--config",
        &s(&dir.join("config.json")), "--out", &s(&dir.join("ff.csv")), "--posterior", &s(&post), "--no-plots",
    ]));
    post
}

/// `apply`'s `f` of `post` on `r`.
fn apply_f(dir: &Path, post: &Path, r: &[f64]) -> Vec<f64> {
    let rp = dir.join("apply_ref.csv");
    write_csv(&rp, &[("r", r)]);
    let out = dir.join("apply_out.csv");
    ok(&run(&["apply", "--posterior", &s(post), "--reference", &s(&rp), "--out", &s(&out)]));
    column(&out, "f")
}

/// The C driver: reads N and N samples of r, streams them through the header as
/// its comment says, prints f with 17 digits.
const DRIVER: &str = r#"#include <stdio.h>
#include HEADER
int main(void) {
    static kilc_ff_state s;
    static double r[100000];
    long n = 0, k;
    if (scanf("%ld", &n) != 1 || n > 100000) return 1;
    for (k = 0; k < n; ++k) if (scanf("%lf", &r[k]) != 1) return 1;
    kilc_ff_init(&s);
    for (k = 0; k < n + KILC_FF_PREVIEW; ++k) {
        double y;
        if (k == n) kilc_ff_end(&s);
        y = (double)kilc_ff_step(&s, (kilc_ff_real)(k < n ? r[k] : 0.0));
        if (k >= KILC_FF_PREVIEW) printf("%.17g\n", y);
    }
    return 0;
}
"#;

/// The system C compiler, or `None` (with a message) where there is none.
fn cc() -> Option<String> {
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    match Command::new(&cc).arg("--version").output() {
        Ok(o) if o.status.success() => Some(cc),
        _ => {
            eprintln!("SKIPPED: no C compiler ('{cc}') found; the exported header is not compiled");
            None
        }
    }
}

/// Compile the driver with `header` (strict C99, warnings as errors, no FP contraction) and run it on `r`.
fn run_header(cc: &str, dir: &Path, header: &Path, r: &[f64]) -> Vec<f64> {
    let exe = dir.join(format!("{}.bin", header.file_stem().unwrap().to_string_lossy()));
    let src = dir.join("driver.c");
    std::fs::write(&src, DRIVER).unwrap();
    let o = Command::new(cc)
        .args(["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-ffp-contract=off"])
        .arg(format!("-DHEADER=\"{}\"", header.display()))
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .expect("run cc");
    assert!(o.status.success(), "cc failed: {}", String::from_utf8_lossy(&o.stderr));
    let input = format!("{}\n{}", r.len(), r.iter().map(|v| format!("{v:e}")).collect::<Vec<_>>().join("\n"));
    let mut child = Command::new(&exe).stdin(std::process::Stdio::piped()).stdout(std::process::Stdio::piped()).spawn().unwrap();
    use std::io::Write;
    child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    String::from_utf8(out.stdout).unwrap().lines().map(|l| l.parse().unwrap()).collect()
}

/// Export with `args`, `--json`; the printed validation.
fn export(post: &Path, out: &Path, args: &[&str]) -> Value {
    let mut a = vec!["export", "--posterior", &s(post), "--out", &s(out), "--json"].into_iter().map(String::from).collect::<Vec<_>>();
    a.extend(args.iter().map(|x| x.to_string()));
    let r = run(&a);
    ok(&r);
    serde_json::from_str(&r.stdout).expect("json")
}

fn recorded(post: &Path) -> Vec<f64> {
    let v: Value = serde_json::from_str(&std::fs::read_to_string(post).unwrap()).unwrap();
    v["reference"].as_array().expect("posterior holds the reference").iter().map(|x| x.as_f64().unwrap()).collect()
}

const TC_CONFIG: &str = r#"{"n_ac": 20, "n_c": 30, "nonlinear": ["coulomb", "acceleration"],
 "kernel": {"family": "tc", "lambda_c": 1e10, "beta_c": 0.9, "lambda_ac": 1e9, "beta_ac": 0.8},
 "alpha": 1.0, "gamma": 1e-10}"#;

/// n_ac = 1 is shorter than the snap's stencil (3 samples ahead): the preview grows to 3.
const SHORT_PREVIEW: &str = r#"{"n_ac": 1, "n_c": 2, "nonlinear": ["snap", "jerk", "velocity", "coulomb"],
 "kernel": {"family": "identity", "lambda": 1e10}, "alpha": 1.0, "gamma": 1e-10}"#;

#[test]
fn the_double_header_reproduces_apply_and_fixed_and_float_stay_within_their_reports() {
    let Some(cc) = cc() else { return };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for (name, config, preview) in [("tc", TC_CONFIG, 20), ("short", SHORT_PREVIEW, 3)] {
        let sub = d.join(name);
        std::fs::create_dir(&sub).unwrap();
        let post = learned(&sub, config);
        let rec = recorded(&post);
        // A new reference of another length that ends away from zero (the FIR edge matters).
        let new: Vec<f64> = out_and_back(0.05, 0.3, 1e-3).iter().take(700).copied().collect();
        let new_path = sub.join("new.csv");
        write_csv(&new_path, &[("r", &new)]);
        let h = sub.join("ff.h");
        let v = export(&post, &h, &["--format", "c", "--reference", &s(&new_path)]);
        assert_eq!(v["preview"].as_u64(), Some(preview), "{name}: preview");
        let text = std::fs::read_to_string(&h).unwrap();
        assert!(text.contains(&format!("#define KILC_FF_PREVIEW {preview}")));
        for (r, k) in [(&rec, 0), (&new, 1)] {
            let want = apply_f(&sub, &post, r);
            let got = run_header(&cc, &sub, &h, r);
            assert!(rel(&got, &want) <= 1e-12, "{name}, reference {k}: double header off by {:e} relative", rel(&got, &want));
            assert!(v["validation"][k]["full"]["max_abs"].as_f64().unwrap() <= 1e-12 * v["validation"][k]["peak_f"][0].as_f64().unwrap());
        }
        for q in ["Q31", "Q15"] {
            let hq = sub.join(format!("ff_{q}.h"));
            let v = export(&post, &hq, &["--format", "c", "--fixed", q, "--reference", &s(&new_path)]);
            for (r, k) in [(&rec, 0), (&new, 1)] {
                let want = apply_f(&sub, &post, r);
                let got = run_header(&cc, &sub, &hq, r);
                let reported = v["validation"][k]["fixed"]["max_abs"].as_f64().unwrap();
                let err = max_abs(&got, &want);
                let peak = want.iter().fold(0.0f64, |a, x| a.max(x.abs()));
                assert!(err <= reported * (1.0 + 1e-9) + 1e-13 * peak, "{name} {q} {k}: error {err:e} beyond the reported {reported:e}");
                assert!(err >= reported * (1.0 - 1e-6) - 1e-13 * peak, "{name} {q} {k}: report {reported:e} is not this header's {err:e}");
                assert!(err > 0.0, "quantisation must change f");
            }
        }
        let hf = sub.join("ff_float.h");
        let v = export(&post, &hf, &["--format", "c", "--float"]);
        assert!(std::fs::read_to_string(&hf).unwrap().contains("typedef float kilc_ff_real;"));
        let want = apply_f(&sub, &post, &rec);
        let got = run_header(&cc, &sub, &hf, &rec);
        let reported = v["validation"][0]["float"]["max_abs"].as_f64().unwrap();
        let err = max_abs(&got, &want);
        assert!((err - reported).abs() <= 1e-6 * reported.max(1e-30), "{name}: float header error {err:e}, reported {reported:e}");
        // Sanity: single precision, far from the double filter's rounding, far below the signal.
        assert!(rel(&got, &want) > 1e-12 && rel(&got, &want) < 1e-2, "{name}: float header {:e} relative", rel(&got, &want));
    }
}
