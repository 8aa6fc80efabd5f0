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

#[path = "../../tests/common/mod.rs"]
mod common;
use common::compare::{max_abs_diff, rel_diff};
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

/// A folder with the printer model, one trial and a posterior learned with `config`.
fn learned(dir: &Path, config: &str) -> PathBuf {
    std::fs::write(dir.join("model.toml"), PRINTER_MODEL).unwrap();
    std::fs::write(dir.join("config.json"), config).unwrap();
    let t = logged_trial(3, None);
    write_csv(&dir.join("trial.csv"), &[("r", &t.r), ("e", &t.e), ("f", &t.f)]);
    let post = dir.join("post.json");
    ok(&run(&[
        "learn",
        "--model",
        &s(&dir.join("model.toml")),
        "--data",
        &s(&dir.join("trial.csv")),
        "--config",
        &s(&dir.join("config.json")),
        "--out",
        &s(&dir.join("ff.csv")),
        "--posterior",
        &s(&post),
        "--no-plots",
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
            assert!(rel_diff(&got, &want) <= 1e-12, "{name}, reference {k}: double header off by {:e} relative", rel_diff(&got, &want));
            assert!(v["validation"][k]["full"]["max_abs"].as_f64().unwrap() <= 1e-12 * v["validation"][k]["peak_f"][0].as_f64().unwrap());
        }
        for q in ["Q31", "Q15"] {
            let hq = sub.join(format!("ff_{q}.h"));
            let v = export(&post, &hq, &["--format", "c", "--fixed", q, "--reference", &s(&new_path)]);
            for (r, k) in [(&rec, 0), (&new, 1)] {
                let want = apply_f(&sub, &post, r);
                let got = run_header(&cc, &sub, &hq, r);
                let reported = v["validation"][k]["fixed"]["max_abs"].as_f64().unwrap();
                let err = max_abs_diff(&got, &want);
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
        let err = max_abs_diff(&got, &want);
        assert!((err - reported).abs() <= 1e-6 * reported.max(1e-30), "{name}: float header error {err:e}, reported {reported:e}");
        // Sanity: single precision, far from the double filter's rounding, far below the signal.
        assert!(rel_diff(&got, &want) > 1e-12 && rel_diff(&got, &want) < 1e-2, "{name}: float header {:e} relative", rel_diff(&got, &want));
    }
}

/// A pure mass `m` sampled so that its ideal feedforward is exactly `m r''`:
/// `P(z) = (Ts^2 / m) z / (z - 1)^2`, whose inverse `(m / Ts^2)(z - 2 + z^-1)`
/// is the central second difference; with a PD controller. The learned FIR
/// (identity kernel, noise-free data) is that inverse, and its reduction to
/// derivative gains must give `k_a = m`, the other gains near zero.
#[test]
fn the_physical_reduction_of_a_pure_mass_is_its_mass() {
    let (m, ts) = (2.5, 1e-3);
    let (kp, kd) = (m * 50.0f64.powi(2), 2.0 * 0.7 * m * 50.0);
    let model = format!(
        "sample_time = {ts:e}\n[plant]\nnum = [{:e}, 0.0]\nden = [1.0, -2.0, 1.0]\n[controller]\nnum = [{:e}, {:e}]\nden = [1.0, 0.0]\n",
        ts * ts / m,
        kp + kd / ts,
        -kd / ts
    );
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("mass.toml"), &model).unwrap();
    let r = out_and_back(0.1, 0.4, ts);
    let cl = kilc::model::Model::from_toml_str(&model, "mass").unwrap().closed_loop();
    let e = cl.apply_s(&r);
    let zero = vec![0.0; r.len()];
    write_csv(&d.join("trial.csv"), &[("r", &r), ("e", &e), ("f", &zero)]);
    std::fs::write(
        d.join("config.json"),
        r#"{"n_ac": 3, "n_c": 3, "nonlinear": [], "kernel": {"family": "identity", "lambda": 1e16}, "alpha": 1, "gamma": 1e-14}"#,
    )
    .unwrap();
    let post = d.join("post.json");
    ok(&run(&[
        "learn",
        "--model",
        &s(&d.join("mass.toml")),
        "--data",
        &s(&d.join("trial.csv")),
        "--config",
        &s(&d.join("config.json")),
        "--out",
        &s(&d.join("ff.csv")),
        "--posterior",
        &s(&post),
        "--no-plots",
    ]));
    let v = export(&post, &d.join("ff.json"), &["--format", "json", "--physical"]);
    let k: Vec<f64> = v["physical"]["gains"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert!((k[1] - m).abs() <= 1e-3 * m, "k_a = {} for a mass of {m}", k[1]);
    // The other terms' share of f, against the acceleration term's, on this reference.
    let peak = |x: &[f64]| x.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let d1 = kilc::basis::derivative::central_first(&r, ts);
    let d2 = kilc::basis::derivative::second(&r, ts);
    let d3 = kilc::basis::derivative::central_first(&d2, ts);
    let d4 = kilc::basis::derivative::central_first(&d3, ts);
    let acc = m * peak(&d2);
    for (i, col) in [(0, &d1), (2, &d3), (3, &d4)] {
        assert!(k[i].abs() * peak(col) <= 1e-3 * acc, "gain {i} = {:e} is not near zero", k[i]);
    }
    // The full filter is the mass's inverse, so the reduction loses (almost) nothing.
    let phys = v["validation"][0]["physical"]["max_abs"].as_f64().unwrap();
    assert!(phys <= 1e-3 * acc, "physical error {phys:e} against peak {acc:e}");
}

/// Edit the posterior JSON and write it as `name`.
fn edited(post: &Path, name: &str, edit: impl Fn(&mut Value)) -> PathBuf {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(post).unwrap()).unwrap();
    edit(&mut v);
    // A hand edit drops kilc's digest (which would refuse the edited file before the check under test).
    if let Some(o) = v.as_object_mut() {
        o.remove("digest");
    }
    let p = post.with_file_name(name);
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    p
}

#[test]
fn bad_input_is_refused_with_one_line_and_nothing_written() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let post = learned(d, TC_CONFIG);
    let out = d.join("out").join("ff.h");
    let report = d.join("report");
    let go = |p: &Path, extra: &[&str]| {
        let mut a: Vec<String> =
            ["export", "--posterior", &s(p), "--out", &s(&out), "--report", &s(&report)].iter().map(|x| x.to_string()).collect();
        a.extend(extra.iter().map(|x| x.to_string()));
        let r = run(&a);
        assert!(!out.exists() && !report.exists(), "something was written: {}", r.stderr);
        r
    };
    let v2 = edited(&post, "v2.json", |v| v["version"] = 2.into());
    refused(&go(&v2, &["--format", "c"]), "version");
    let text = std::fs::read_to_string(&post).unwrap();
    let inf = d.join("inf.json");
    let first = text.find("\"theta\": [").unwrap() + "\"theta\": [".len();
    std::fs::write(&inf, format!("{}1e999,{}", &text[..first], &text[first..].split_once(',').unwrap().1)).unwrap();
    refused(&go(&inf, &["--format", "c"]), "inf.json");
    let huge = edited(&post, "huge.json", |v| v["theta"][5] = 1e300.into());
    refused(&go(&huge, &["--format", "c", "--float"]), "theta[5]");
    // Small taps and a Coulomb gain far beyond them: one fixed-point scale cannot hold both.
    // The configuration has 51 taps (tau = -20..30), then coulomb (theta[51]) and acceleration.
    let over = edited(&post, "over.json", |v| v["theta"][51] = 1e12.into());
    refused(&go(&over, &["--format", "c", "--fixed", "Q15"]), "theta[51]");
    refused(&go(&post, &["--format", "rust"]), "unknown format");
    refused(&go(&post, &["--format", "c", "--fixed", "Q7"]), "Q7");
    refused(&go(&post, &["--format", "c", "--limit", "1e-9"]), "sample");
    refused(&go(&post, &["--format", "c", "--limit", "1e9,1e-9"]), "|f'|");
    // A column mapping with no reference file to map would be silently ignored.
    refused(&go(&post, &["--format", "c", "--columns", "r=pos"]), "--columns");
    let old = edited(&post, "old.json", |v| {
        v.as_object_mut().unwrap().remove("reference");
    });
    refused(&go(&old, &["--format", "c"]), "--reference");
    // The output is the posterior itself: refused, the posterior unchanged.
    let r = run(&["export", "--posterior", &s(&post), "--out", &s(&post), "--format", "json"]);
    refused(&r, "input");
    assert_eq!(std::fs::read_to_string(&post).unwrap(), text);
}

#[test]
fn json_and_csv_list_the_posterior_s_taps_and_gains() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let post = learned(d, TC_CONFIG);
    let theta: Vec<f64> = serde_json::from_str::<Value>(&std::fs::read_to_string(&post).unwrap()).unwrap()["theta"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    export(&post, &d.join("ff.json"), &["--format", "json", "--fixed", "Q31"]);
    let j: Value = serde_json::from_str(&std::fs::read_to_string(d.join("ff.json")).unwrap()).unwrap();
    assert_eq!(j["format"], "kilc-export");
    let taps: Vec<f64> = j["fir"]["taps"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    assert_eq!(taps, theta[..51]);
    assert_eq!(j["nonlinear"][0]["name"], "coulomb");
    assert_eq!(j["nonlinear"][1]["gain"].as_f64(), Some(theta[52]));
    let lsb = j["fixed"]["lsb"].as_f64().unwrap();
    let largest = taps.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    // The scale from the largest tap: it needs the top bit of Q31, and no smaller power of two holds it.
    assert!(largest / lsb <= 2f64.powi(31) - 1.0 && largest / lsb > 2f64.powi(30) - 1.0, "lsb {lsb:e}, largest tap {largest:e}");
    export(&post, &d.join("ff.csv"), &["--format", "csv"]);
    let text = std::fs::read_to_string(d.join("ff.csv")).unwrap();
    let fir: Vec<f64> = text.lines().filter(|l| l.starts_with("fir,")).map(|l| l.split(',').nth(3).unwrap().parse().unwrap()).collect();
    assert_eq!(fir, theta[..51]);
    assert!(text.lines().any(|l| l.starts_with("nonlinear,acceleration,,")));
}
