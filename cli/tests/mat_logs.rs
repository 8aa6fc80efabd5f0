//! Logs as engineers have them: MAT files, column mapping with units, the
//! sample-time check (issue 23).
//!
//! The MAT fixtures are written here by a small test-only level-5 writer
//! (uncompressed, and zlib-compressed elements through flate2, either byte
//! order, MATLAB's compact storage of integer-valued doubles), independent of
//! the reader; `tests/fixtures/scipy_v{6,7}.mat` come from scipy's `savemat`
//! (script beside them) and check the reader against a writer that is not ours.
//! A MAT log must give the same results as its CSV to the last bit: outputs are
//! compared byte for byte (JSON and CSV print round-trip floats).
use kilc::data::{ReadOptions, Trial};
use std::io::Write;
use std::path::{Path, PathBuf};

#[path = "../../tests/common/mod.rs"]
mod common;
use common::lcg::Lcg;
use common::printer::PRINTER_MODEL;
use common::runner::{run, s, Run};
const CONFIG: &str = r#"{"n_ac": 20, "n_c": 20, "nonlinear": ["coulomb"],
 "kernel": {"family": "tc", "lambda_c": 1e3, "beta_c": 0.9, "lambda_ac": 1e2, "beta_ac": 0.9},
 "alpha": 1.0, "gamma": 1e-8}"#;
/// A tiny search space: the tune comparison is about the data path, not the search.
const TINY_SPACE: &str = "families = [\"tc\"]\nn_ac = [5]\nn_c = [5]\npoints = 8\nrefine = 1\niterations = 5\nexpand = false\n";

// ---------------------------------------------------------------- the writer

/// How a numeric variable's values are stored.
#[derive(Clone, Copy, PartialEq)]
enum Store {
    Double,
    Single,
    /// Class double, data as miUINT8 (MATLAB does this for small non-negative integers).
    DoubleAsU8,
}

/// A variable for the test writer.
enum Var {
    Num {
        name: String,
        rows: usize,
        cols: usize,
        data: Vec<f64>,
        store: Store,
    },
    Struct {
        name: String,
        fields: Vec<(String, Vec<f64>)>,
    },
    Cell {
        name: String,
        items: Vec<Vec<f64>>,
    },
    Complex {
        name: String,
        re: Vec<f64>,
        im: Vec<f64>,
    },
    Sparse {
        name: String,
        n: usize,
    },
    Int32 {
        name: String,
        data: Vec<i32>,
    },
    /// MATLAB's `string`, `table`, `datetime`: an opaque (class 17) MCOS object.
    Opaque {
        name: String,
    },
    /// A matrix element of class 16 with a body kilc does not parse.
    Unknown,
}

fn col(name: &str, data: &[f64]) -> Var {
    Var::Num { name: name.into(), rows: data.len(), cols: 1, data: data.to_vec(), store: Store::Double }
}

fn row(name: &str, data: &[f64]) -> Var {
    Var::Num { name: name.into(), rows: 1, cols: data.len(), data: data.to_vec(), store: Store::Double }
}

/// An `n x k` matrix from `k` columns.
fn matrix(name: &str, columns: &[&[f64]]) -> Var {
    let data: Vec<f64> = columns.iter().flat_map(|c| c.iter().copied()).collect();
    Var::Num { name: name.into(), rows: columns[0].len(), cols: columns.len(), data, store: Store::Double }
}

fn stored(v: Var, how: Store) -> Var {
    match v {
        Var::Num { name, rows, cols, data, .. } => Var::Num { name, rows, cols, data, store: how },
        other => other,
    }
}

struct Enc {
    be: bool,
}

impl Enc {
    fn u32(&self, v: u32) -> [u8; 4] {
        if self.be {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        }
    }

    /// A sub-element: small format for up to 4 bytes when `small`, else long, padded to 8.
    fn sub(&self, out: &mut Vec<u8>, ty: u32, data: &[u8], small: bool) {
        if small && !data.is_empty() && data.len() <= 4 {
            out.extend_from_slice(&self.u32(((data.len() as u32) << 16) | ty));
            out.extend_from_slice(data);
            out.resize(out.len() + 4 - data.len(), 0);
            return;
        }
        out.extend_from_slice(&self.u32(ty));
        out.extend_from_slice(&self.u32(data.len() as u32));
        out.extend_from_slice(data);
        out.resize(out.len() + (8 - data.len() % 8) % 8, 0);
    }

    fn f64s(&self, v: &[f64]) -> Vec<u8> {
        v.iter().flat_map(|x| if self.be { x.to_be_bytes() } else { x.to_le_bytes() }).collect()
    }

    fn head(&self, body: &mut Vec<u8>, class: u32, flags: u32, nzmax: u32, dims: &[usize], name: &str) {
        let fl = [self.u32(class | flags), self.u32(nzmax)].concat();
        self.sub(body, 6, &fl, false);
        let d: Vec<u8> = dims.iter().flat_map(|&x| self.u32(x as u32)).collect();
        self.sub(body, 5, &d, false);
        self.sub(body, 1, name.as_bytes(), true);
    }

    /// A complete miMATRIX element (tag and body).
    fn element(&self, v: &Var) -> Vec<u8> {
        let mut b = Vec::new();
        match v {
            Var::Num { name, rows, cols, data, store } => {
                let class = if *store == Store::Single { 7 } else { 6 };
                self.head(&mut b, class, 0, 0, &[*rows, *cols], name);
                match store {
                    Store::Double => self.sub(&mut b, 9, &self.f64s(data), true),
                    Store::Single => {
                        let bytes: Vec<u8> = data
                            .iter()
                            .flat_map(|&x| {
                                let s = x as f32;
                                assert_eq!(f64::from(s), x, "a single variable needs single values");
                                if self.be {
                                    s.to_be_bytes()
                                } else {
                                    s.to_le_bytes()
                                }
                            })
                            .collect();
                        self.sub(&mut b, 7, &bytes, true)
                    }
                    Store::DoubleAsU8 => {
                        let bytes: Vec<u8> = data
                            .iter()
                            .map(|&x| {
                                assert!(x >= 0.0 && x <= 255.0 && x.fract() == 0.0);
                                x as u8
                            })
                            .collect();
                        self.sub(&mut b, 2, &bytes, true)
                    }
                }
            }
            Var::Struct { name, fields } => {
                self.head(&mut b, 2, 0, 0, &[1, 1], name);
                self.sub(&mut b, 5, &self.u32(32), true); // field name length
                let mut names = Vec::new();
                for (f, _) in fields {
                    let mut n = f.as_bytes().to_vec();
                    n.resize(32, 0);
                    names.extend(n);
                }
                self.sub(&mut b, 1, &names, false);
                for (_, vals) in fields {
                    b.extend(self.element(&col("", vals)));
                }
            }
            Var::Cell { name, items } => {
                self.head(&mut b, 1, 0, 0, &[1, items.len()], name);
                for vals in items {
                    b.extend(self.element(&col("", vals)));
                }
            }
            Var::Complex { name, re, im } => {
                self.head(&mut b, 6, 0x800, 0, &[re.len(), 1], name);
                self.sub(&mut b, 9, &self.f64s(re), true);
                self.sub(&mut b, 9, &self.f64s(im), true);
            }
            Var::Sparse { name, n } => {
                // The n x n identity.
                self.head(&mut b, 5, 0, *n as u32, &[*n, *n], name);
                let ir: Vec<u8> = (0..*n).flat_map(|i| self.u32(i as u32)).collect();
                let jc: Vec<u8> = (0..=*n).flat_map(|i| self.u32(i as u32)).collect();
                self.sub(&mut b, 5, &ir, true);
                self.sub(&mut b, 5, &jc, true);
                self.sub(&mut b, 9, &self.f64s(&vec![1.0; *n]), true);
            }
            Var::Int32 { name, data } => {
                self.head(&mut b, 12, 0, 0, &[data.len(), 1], name);
                let bytes: Vec<u8> = data.iter().flat_map(|&x| self.u32(x as u32)).collect();
                self.sub(&mut b, 5, &bytes, true);
            }
            Var::Opaque { .. } | Var::Unknown => {}
        }
        if let Var::Opaque { name } = v {
            // flags, name, type system, class name, then the object's data (a uint32 matrix).
            b.clear();
            let fl = [self.u32(17), self.u32(0)].concat();
            self.sub(&mut b, 6, &fl, false);
            self.sub(&mut b, 1, name.as_bytes(), true);
            self.sub(&mut b, 1, b"MCOS", true);
            self.sub(&mut b, 1, b"string", false);
            b.extend(self.element(&Var::Int32 { name: String::new(), data: vec![7, 1, 2, 3] }));
        }
        if let Var::Unknown = v {
            b.clear();
            let fl = [self.u32(16), self.u32(0)].concat();
            self.sub(&mut b, 6, &fl, false);
            self.sub(&mut b, 99, b"not a layout kilc knows", false);
        }
        let mut el = Vec::new();
        self.sub(&mut el, 14, &b, false);
        el
    }
}

/// A level-5 MAT file of `vars`, each variable compressed (MATLAB's default `save`) or not (`-v6`).
fn mat_file(vars: &[Var], compressed: bool, big_endian: bool) -> Vec<u8> {
    let enc = Enc { be: big_endian };
    let mut out = format!("{:<116}", "MATLAB 5.0 MAT-file, Platform: test, Created on: never").into_bytes();
    out.extend_from_slice(&[b' '; 8]);
    out.extend_from_slice(&if big_endian { 0x0100u16.to_be_bytes() } else { 0x0100u16.to_le_bytes() });
    out.extend_from_slice(if big_endian { b"MI" } else { b"IM" });
    for v in vars {
        let el = enc.element(v);
        if compressed {
            let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
            z.write_all(&el).unwrap();
            let packed = z.finish().unwrap();
            out.extend_from_slice(&enc.u32(15));
            out.extend_from_slice(&enc.u32(packed.len() as u32));
            out.extend(packed);
        } else {
            out.extend(el);
        }
    }
    out
}

/// What a v7.3 file looks like from the outside: a MATLAB header, version 0x0200, HDF5 at byte 512.
fn v73_file() -> Vec<u8> {
    let mut out = format!("{:<116}", "MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: never HDF5 schema 1.00 .").into_bytes();
    out.extend_from_slice(&[0u8; 8]);
    out.extend_from_slice(&0x0200u16.to_le_bytes());
    out.extend_from_slice(b"IM");
    out.resize(512, 0);
    out.extend_from_slice(b"\x89HDF\r\n\x1a\n");
    out.resize(2048, 0);
    out
}

// ---------------------------------------------------------------- fixtures

struct Fx {
    dir: tempfile::TempDir,
    model: PathBuf,
    config: PathBuf,
    space: PathBuf,
    trial: Trial,
    second: Trial,
}

/// A simulated printer trial with feedforward `gain * r`, time stamps `i * Ts`.
fn printer_trial(seed: u64, gain: f64) -> Trial {
    common::printer::logged_trial(seed, Some(common::printer::scaled_reference(gain)))
}

impl Fx {
    fn new() -> Fx {
        let dir = tempfile::tempdir().unwrap();
        let p = |n: &str| dir.path().join(n);
        let (model, config, space) = (p("model.toml"), p("config.json"), p("space.toml"));
        std::fs::write(&model, PRINTER_MODEL).unwrap();
        std::fs::write(&config, CONFIG).unwrap();
        std::fs::write(&space, TINY_SPACE).unwrap();
        Fx { dir, model, config, space, trial: printer_trial(7, 0.5), second: printer_trial(8, 1.5) }
    }

    fn file(&self, name: &str, contents: impl AsRef<[u8]>) -> PathBuf {
        let p = self.dir.path().join(name);
        std::fs::write(&p, contents).unwrap();
        p
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// `evidence --json` on `data` (with extra arguments).
    fn evidence(&self, data: &[&Path], extra: &[&str]) -> Run {
        let mut args = vec!["evidence".to_string(), "--model".into(), s(&self.model), "--config".into(), s(&self.config), "--json".into()];
        for d in data {
            args.extend(["--data".to_string(), s(d)]);
        }
        args.extend(extra.iter().map(|x| x.to_string()));
        run(&args)
    }

    /// `learn --json --out OUT` on `data`: (run, bytes of OUT).
    fn learn(&self, data: &[&Path], out: &str, extra: &[&str]) -> (Run, Vec<u8>) {
        let out = self.path(out);
        let mut args = vec!["learn".to_string(), "--model".into(), s(&self.model), "--config".into(), s(&self.config)];
        args.extend(["--out".to_string(), s(&out), "--json".into(), "--no-plots".into()]);
        for d in data {
            args.extend(["--data".to_string(), s(d)]);
        }
        args.extend(extra.iter().map(|x| x.to_string()));
        let r = run(&args);
        let bytes = std::fs::read(&out).unwrap_or_default();
        (r, bytes)
    }

    /// `tune` with the tiny space: (run, [best.json less `elapsed_s`, feedforward.csv, candidates.csv]).
    fn tune(&self, data: &[&Path], out: &str, extra: &[&str]) -> (Run, [String; 3]) {
        let out = self.path(out);
        let mut args = vec!["tune".to_string(), "--model".into(), s(&self.model), "--space".into(), s(&self.space)];
        args.extend([
            "--out".to_string(),
            s(&out),
            "--backend".into(),
            "cpu".into(),
            "--quiet".into(),
            "--no-warnings".into(),
            "--no-plots".into(),
        ]);
        for d in data {
            args.extend(["--data".to_string(), s(d)]);
        }
        args.extend(extra.iter().map(|x| x.to_string()));
        let r = run(&args);
        let read = |n: &str| std::fs::read_to_string(out.join(n)).unwrap_or_default();
        // The one line that differs between identical runs: the wall-clock time.
        let best: String = read("best.json").lines().filter(|l| !l.contains("\"elapsed_s\"")).collect::<Vec<_>>().join("\n");
        (r, [best, read("feedforward.csv"), read("candidates.csv")])
    }
}

fn ok(r: &Run, what: &str) {
    assert_eq!(r.code, Some(0), "[{what}] {}", r.stderr);
    assert!(!r.stderr.contains("warning"), "[{what}] unexpected warning: {}", r.stderr);
}

/// The MAT variables `r, e, f, t` of a trial, as column or row vectors.
fn trial_vars(t: &Trial, as_rows: bool) -> Vec<Var> {
    let v = if as_rows { row } else { col };
    vec![v("r", &t.r), v("e", &t.e), v("f", &t.f), v("t", t.t.as_ref().unwrap())]
}

fn rounded_to_single(t: &Trial) -> Trial {
    let s = |v: &[f64]| v.iter().map(|&x| f64::from(x as f32)).collect::<Vec<_>>();
    Trial { r: s(&t.r), e: s(&t.e), f: s(&t.f), t: t.t.clone(), ..t.clone() }
}

// ---------------------------------------------------------------- the same results as CSV

#[test]
fn a_mat_trial_gives_the_csv_results_to_the_last_bit() {
    let fx = Fx::new();
    let csv = fx.file("trial.csv", fx.trial.to_csv());
    let want_ev = fx.evidence(&[&csv], &[]);
    ok(&want_ev, "csv evidence");
    let (want_learn, want_ff) = fx.learn(&[&csv], "ff_csv.csv", &[]);
    ok(&want_learn, "csv learn");
    assert!(want_ev.stdout.contains("log_evidence") && !want_ff.is_empty());

    let mut f_compact = fx.trial.clone();
    // MATLAB stores integer-valued doubles compactly (f = 0 as uint8).
    f_compact.f = vec![0.0; f_compact.len()];
    let variants: Vec<(&str, Vec<Var>, bool, bool)> = vec![
        ("compressed, columns", trial_vars(&fx.trial, false), true, false),
        ("uncompressed, columns", trial_vars(&fx.trial, false), false, false),
        ("compressed, rows", trial_vars(&fx.trial, true), true, false),
        ("uncompressed, rows", trial_vars(&fx.trial, true), false, false),
        ("big-endian, compressed", trial_vars(&fx.trial, false), true, true),
        (
            "among other variables",
            {
                let mut v = vec![
                    Var::Struct { name: "logsout".into(), fields: vec![("pos".into(), vec![1.0, 2.0])] },
                    Var::Opaque { name: "label".into() },
                    Var::Unknown,
                    Var::Cell { name: "notes".into(), items: vec![vec![3.0]] },
                ];
                v.extend(trial_vars(&fx.trial, false));
                v.extend([Var::Int32 { name: "status".into(), data: vec![1, 2, 3] }, Var::Sparse { name: "A".into(), n: 3 }]);
                v
            },
            true,
            false,
        ),
    ];
    for (i, (what, vars, compressed, be)) in variants.into_iter().enumerate() {
        let mat = fx.file(&format!("trial{i}.mat"), mat_file(&vars, compressed, be));
        let ev = fx.evidence(&[&mat], &[]);
        ok(&ev, what);
        assert_eq!(ev.stdout, want_ev.stdout, "[{what}] evidence");
        let (l, ff) = fx.learn(&[&mat], &format!("ff{i}.csv"), &[]);
        ok(&l, what);
        assert_eq!(l.stdout, want_learn.stdout, "[{what}] theta");
        assert_eq!(ff, want_ff, "[{what}] feedforward");
    }

    // The compact storage of an integer-valued double.
    let csv0 = fx.file("f0.csv", f_compact.to_csv());
    let mut vars = trial_vars(&f_compact, false);
    vars[2] = stored(col("f", &f_compact.f), Store::DoubleAsU8);
    let mat0 = fx.file("f0.mat", mat_file(&vars, true, false));
    let (a, b) = (fx.evidence(&[&csv0], &[]), fx.evidence(&[&mat0], &[]));
    ok(&b, "uint8-stored f");
    assert_eq!(a.stdout, b.stdout);
    assert_ne!(a.stdout, want_ev.stdout, "f matters to the evidence");

    // tune: compressed and uncompressed against the CSV.
    let (t, want) = fx.tune(&[&csv], "tune_csv", &[]);
    ok(&t, "csv tune");
    assert!(want[0].contains("log_evidence") && want[1].starts_with("f,f_std"), "{}", want[0]);
    for (i, compressed) in [true, false].into_iter().enumerate() {
        let mat = fx.file(&format!("tune{i}.mat"), mat_file(&trial_vars(&fx.trial, i == 1), compressed, false));
        let (t, got) = fx.tune(&[&mat], &format!("tune_mat{i}"), &[]);
        ok(&t, "mat tune");
        assert!(got == want, "tune on the MAT file (compressed {compressed}) differs:\n{}\n---\n{}", got[0], want[0]);
    }
}

#[test]
fn single_precision_equals_the_csv_of_the_same_numbers() {
    let fx = Fx::new();
    let single = rounded_to_single(&fx.trial);
    assert_ne!(single.e, fx.trial.e, "the rounding changes the data");
    let csv = fx.file("single.csv", single.to_csv());
    let vars: Vec<Var> =
        trial_vars(&single, false).into_iter().enumerate().map(|(i, v)| if i < 3 { stored(v, Store::Single) } else { v }).collect();
    let mat = fx.file("single.mat", mat_file(&vars, true, false));
    let (a, b) = (fx.evidence(&[&csv], &[]), fx.evidence(&[&mat], &[]));
    ok(&a, "csv");
    ok(&b, "single mat");
    assert_eq!(a.stdout, b.stdout);
    let double = fx.evidence(&[&fx.file("double.csv", fx.trial.to_csv())], &[]);
    assert_ne!(double.stdout, b.stdout, "single precision is read as single, not as the double data");
    let (la, fa) = fx.learn(&[&csv], "a.csv", &[]);
    let (lb, fb) = fx.learn(&[&mat], "b.csv", &[]);
    ok(&lb, "single learn");
    assert_eq!((la.stdout, fa), (lb.stdout, fb));
}

#[test]
fn several_trials_in_one_file_equal_several_csv_files() {
    let fx = Fx::new();
    let (a, b) = (&fx.trial, &fx.second);
    assert_eq!(a.r, b.r, "both trials track the same reference");
    let c1 = fx.file("t1.csv", a.to_csv());
    let c2 = fx.file("t2.csv", b.to_csv());
    let want = fx.evidence(&[&c1, &c2], &[]);
    ok(&want, "two csv");
    let (wl, wf) = fx.learn(&[&c1, &c2], "w.csv", &[]);
    ok(&wl, "two csv learn");
    let t = a.t.as_ref().unwrap();
    // N x 2 matrices for every variable, or a shared r and t vector with N x 2 e and f.
    let full = vec![matrix("r", &[&a.r, &b.r]), matrix("e", &[&a.e, &b.e]), matrix("f", &[&a.f, &b.f]), matrix("t", &[t, t])];
    let shared = vec![col("r", &a.r), matrix("e", &[&a.e, &b.e]), matrix("f", &[&a.f, &b.f]), col("t", t)];
    for (what, vars) in [("N x 2 everywhere", full), ("shared r and t", shared)] {
        let mat = fx.file("two.mat", mat_file(&vars, true, false));
        let got = fx.evidence(&[&mat], &[]);
        ok(&got, what);
        assert_eq!(got.stdout, want.stdout, "[{what}]");
        assert!(got.stdout.contains(&format!("\"n_samples\":{}", 2 * a.len())), "{}", got.stdout);
        let (l, f) = fx.learn(&[&mat], "two.csv", &[]);
        ok(&l, what);
        assert_eq!((l.stdout, f), (wl.stdout.clone(), wf.clone()), "[{what}] learn");
    }
    // And a MAT file of two trials with one more CSV: three trials.
    let mat =
        fx.file("two.mat", mat_file(&[matrix("r", &[&a.r, &b.r]), matrix("e", &[&a.e, &b.e]), matrix("f", &[&a.f, &b.f])], false, false));
    // Its first trial is t1.csv again: counted twice, with a warning naming both (issue 32).
    let three = fx.evidence(&[&mat, &c1], &[]);
    assert_eq!(three.code, Some(0), "[mat + csv] {}", three.stderr);
    assert!(
        three.stderr.contains("t1.csv: its samples equal those of") && three.stderr.contains("two.mat (trial 1 of 2)"),
        "[mat + csv] the repeated recording is not named: {}",
        three.stderr
    );
    // The same file twice is refused; a copy under another name is the same three trials.
    let c1_again = fx.file("t1-again.csv", a.to_csv());
    assert_eq!(three.stdout, fx.evidence(&[&c1, &c2, &c1_again], &[]).stdout);
    // tune on the two-trial file equals tune on the two CSVs.
    let (r1, w) = fx.tune(&[&c1, &c2], "tune_csv", &[]);
    ok(&r1, "tune csv");
    let (r2, g) = fx.tune(&[&mat], "tune_mat", &[]);
    ok(&r2, "tune mat");
    assert!(g == w, "tune differs:\n{}\n---\n{}", g[0], w[0]);
}

// ---------------------------------------------------------------- column mapping and units

#[test]
fn a_log_in_micrometres_with_its_own_names_equals_the_converted_csv() {
    let fx = Fx::new();
    let tr = &fx.trial;
    let um = |v: &[f64]| v.iter().map(|x| (x * 4e6).round() / 4.0).collect::<Vec<f64>>();
    // The log: r and e in µm (quarter-µm steps), f in volts, time in ms.
    let (r_um, e_um) = (um(&tr.r), um(&tr.e));
    let t_ms: Vec<f64> = (0..tr.len()).map(|i| i as f64).collect();
    let mut log = String::from("time_ms,pos_ref,pos_err,ff_cmd\n");
    let mut converted = String::from("t,r,e,f\n");
    for i in 0..tr.len() {
        log.push_str(&format!("{:e},{:e},{:e},{:e}\n", t_ms[i], r_um[i], e_um[i], tr.f[i]));
        converted.push_str(&format!("{:e},{:e},{:e},{:e}\n", t_ms[i] / 1000.0, r_um[i] * 1e-6, e_um[i] * 1e-6, tr.f[i]));
    }
    let log = fx.file("drive.csv", log);
    let conv = fx.file("converted.csv", converted);
    let map = "r=pos_ref*1e-6,e=pos_err*1e-6,f=ff_cmd,t=time_ms/1000";
    let want = fx.evidence(&[&conv], &[]);
    ok(&want, "converted");
    let got = fx.evidence(&[&log], &["--columns", map]);
    ok(&got, "mapped csv");
    assert_eq!(got.stdout, want.stdout);
    // Without the scales the numbers are others: the scales are applied.
    let unscaled = fx.evidence(&[&log], &["--columns", "r=pos_ref,e=pos_err,f=ff_cmd,t=time_ms"]);
    assert_eq!(unscaled.code, Some(2), "time in ms is another sample time: {}", unscaled.stderr);
    let no_t = fx.evidence(&[&log], &["--columns", "r=pos_ref,e=pos_err*1e-6,f=ff_cmd"]);
    assert_eq!(no_t.code, Some(0), "{}", no_t.stderr);
    assert!(no_t.stderr.contains("ignoring unknown column 'time_ms'"), "{}", no_t.stderr);
    assert_ne!(no_t.stdout, want.stdout);

    // The same log as a MAT file with its own variable names.
    let mat = fx.file(
        "drive.mat",
        mat_file(
            &[col("pos_ref", &r_um), col("pos_err", &e_um), col("ff_cmd", &tr.f), col("time_ms", &t_ms), row("tout", &t_ms)],
            true,
            false,
        ),
    );
    let got = fx.evidence(&[&mat], &["--columns", map]);
    ok(&got, "mapped mat");
    assert_eq!(got.stdout, want.stdout);

    // The mapping in the model file's [data] table; --columns overrides one entry.
    let model = fx.file(
        "machine.toml",
        format!("{PRINTER_MODEL}\n[data]\nr = \"pos_ref*1e-6\"\ne = \"pos_err*1e-6\"\nf = \"ff_cmd\"\nt = \"time_ms/1000\"\n"),
    );
    let with_model = |data: &Path, extra: &[&str]| {
        let mut args = vec!["evidence", "--model", model.to_str().unwrap(), "--config", fx.config.to_str().unwrap(), "--json"];
        args.extend(["--data", data.to_str().unwrap()]);
        args.extend(extra);
        run(&args)
    };
    let got = with_model(&log, &[]);
    ok(&got, "model [data]");
    assert_eq!(got.stdout, want.stdout);
    assert_eq!(with_model(&mat, &[]).stdout, want.stdout);
    let overridden = with_model(&log, &["--columns", "e=pos_err*2e-6"]);
    assert_eq!(overridden.code, Some(0), "{}", overridden.stderr);
    assert_ne!(overridden.stdout, want.stdout, "--columns replaces the model's e");

    // A missing column lists the columns the file has.
    let r = fx.evidence(&[&log], &["--columns", "r=pos_cmd"]);
    assert_eq!(r.code, Some(2));
    assert!(r.stderr.contains("'pos_cmd'") && r.stderr.contains("time_ms, pos_ref, pos_err, ff_cmd"), "{}", r.stderr);
    let r = fx.evidence(&[&mat], &["--columns", "r=pos_cmd,e=pos_err,f=ff_cmd"]);
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr.contains("missing variable 'pos_cmd'") && r.stderr.contains("pos_ref, pos_err, ff_cmd, time_ms, tout"),
        "{}",
        r.stderr
    );
    // A bad [data] table is the model file's error.
    let bad = fx.file("bad.toml", format!("{PRINTER_MODEL}\n[data]\nx = \"pos\"\n"));
    let r = run(&["evidence", "--model", bad.to_str().unwrap(), "--config", fx.config.to_str().unwrap(), "--data", conv.to_str().unwrap()]);
    assert_eq!(r.code, Some(2));
    assert!(r.stderr.contains("bad.toml") && r.stderr.contains("data.x") && r.stderr.contains("unknown kilc column"), "{}", r.stderr);
}

// ---------------------------------------------------------------- tune, learn --out F.mat, apply

#[test]
fn tune_on_a_mapped_mat_log_and_mat_outputs() {
    let fx = Fx::new();
    let tr = &fx.trial;
    let mat = fx.file("log.mat", mat_file(&[col("pos_ref", &tr.r), col("pos_err", &tr.e), col("ff_cmd", &tr.f)], true, false));
    let (r, got) = fx.tune(&[&mat], "dir", &["--columns", "r=pos_ref,e=pos_err,f=ff_cmd"]);
    ok(&r, "tune mapped mat");
    let csv = fx.file("plain.csv", Trial { t: None, ..tr.clone() }.to_csv());
    let (_, want) = fx.tune(&[&csv], "dir_csv", &[]);
    assert!(got == want, "tune differs:\n{}\n---\n{}", got[0], want[0]);
    assert!(fx.path("dir").join("posterior.json").is_file());

    // learn --out F.mat holds r, f, f_std: the CSV output's numbers.
    let (l, _) = fx.learn(&[&mat], "ff.mat", &["--columns", "r=pos_ref,e=pos_err,f=ff_cmd"]);
    ok(&l, "learn to mat");
    let (_, ff_csv) = fx.learn(&[&csv], "ff.csv", &[]);
    let table = kilc::data::read_table(std::str::from_utf8(&ff_csv).unwrap(), "ff.csv").unwrap();
    let file = matfile::MatFile::parse(std::fs::File::open(fx.path("ff.mat")).unwrap()).unwrap();
    for (name, want) in [("f", table.column("f").unwrap()), ("f_std", table.column("f_std").unwrap()), ("r", tr.r.clone())] {
        let a = file.find_by_name(name).unwrap_or_else(|| panic!("no {name}"));
        assert_eq!(a.size(), &vec![tr.len(), 1]);
        match a.data() {
            matfile::NumericData::Double { real, imag: None } => assert_eq!(real, &want, "{name}"),
            _ => panic!("{name} is not a real double"),
        }
    }
    // The written file is a trial-like log that kilc reads back (r and f).
    let back = kilc::data::read_reference(&fx.path("ff.mat"), &ReadOptions::default()).unwrap();
    assert_eq!(back, tr.r);

    // apply --reference R.mat equals apply --reference R.csv.
    let post = fx.path("dir").join("posterior.json");
    let rmat = fx.file("ref.mat", mat_file(&[row("ref_um", &tr.r.iter().map(|v| v * 1e6).collect::<Vec<_>>())], false, false));
    let rcsv = fx.file("ref.csv", tr.r.iter().fold(String::from("r\n"), |a, v| a + &format!("{:e}\n", v * 1e6 * 1e-6)));
    let ap = |reference: &Path, out: &str, extra: &[&str]| {
        let out = fx.path(out);
        let mut args = vec!["apply", "--posterior", post.to_str().unwrap(), "--reference", reference.to_str().unwrap()];
        args.extend(["--out", out.to_str().unwrap()]);
        args.extend(extra);
        (run(&args), std::fs::read(&out).unwrap_or_default())
    };
    let (a, fa) = ap(&rcsv, "apply_csv.csv", &[]);
    ok(&a, "apply csv");
    let (b, fb) = ap(&rmat, "apply_mat.csv", &["--columns", "r=ref_um*1e-6"]);
    ok(&b, "apply mat");
    assert!(!fa.is_empty());
    assert_eq!(fa, fb);
}

// ---------------------------------------------------------------- the sample time

#[test]
fn the_time_column_must_match_the_sample_time() {
    let fx = Fx::new();
    let tr = &fx.trial;
    let base = fx.evidence(&[&fx.file("base.csv", Trial { t: None, ..tr.clone() }.to_csv())], &[]);
    ok(&base, "no t");
    let with_t = |name: &str, t: Vec<f64>| {
        let mut v = trial_vars(tr, false);
        v[3] = col("t", &t);
        fx.file(name, mat_file(&v, true, false))
    };
    let n = tr.len();
    // Exact steps of 1 ms, starting anywhere: silent, and t does not change the numbers.
    let exact = with_t("exact.mat", (0..n).map(|i| 12.5 + i as f64 * 1e-3).collect());
    let r = fx.evidence(&[&exact], &[]);
    ok(&r, "exact");
    assert_eq!(r.stdout, base.stdout);
    // A clock jittered by ±3 per mille: accepted with one warning.
    let jitter = with_t("jitter.mat", (0..n).map(|i| i as f64 * 1e-3 + if i % 3 == 1 { 3e-6 } else { 0.0 }).collect());
    let r = fx.evidence(&[&jitter], &[]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert_eq!(r.stdout, base.stdout);
    assert_eq!(r.stderr.lines().count(), 1, "{}", r.stderr);
    assert!(r.stderr.starts_with("warning:") && r.stderr.contains("jitter.mat") && r.stderr.contains("0.3 %"), "{}", r.stderr);
    // A CSV logged at 0.5 ms for a 1 ms model: an error naming the file, both steps.
    let mut half = tr.clone();
    half.t = Some((0..n).map(|i| i as f64 * 5e-4).collect());
    let p = fx.file("half.csv", half.to_csv());
    let r = fx.evidence(&[&p], &[]);
    assert_eq!(r.code, Some(2));
    assert_eq!(r.stderr.lines().count(), 1, "{}", r.stderr);
    assert!(r.stderr.contains("half.csv") && r.stderr.contains("0.0005 s") && r.stderr.contains("0.001 s"), "{}", r.stderr);
    // A dropped sample in a CSV: the error names the line.
    let mut dropped = tr.clone();
    dropped.t = Some((0..n).map(|i| (i + usize::from(i >= 600)) as f64 * 1e-3).collect());
    let r = fx.evidence(&[&fx.file("dropped.csv", dropped.to_csv())], &[]);
    assert_eq!(r.code, Some(2));
    assert!(r.stderr.contains("dropped.csv:602:") && r.stderr.contains("0.002 s"), "{}", r.stderr);
}

// ---------------------------------------------------------------- bad files

#[test]
fn bad_mat_files_give_one_line_exit_2_and_write_nothing() {
    let fx = Fx::new();
    let tr = &fx.trial;
    let n = tr.len();
    let good = mat_file(&trial_vars(tr, false), true, false);
    let good_v6 = mat_file(&trial_vars(tr, false), false, false);
    let with = |i: usize, v: Var| {
        let mut vars = trial_vars(tr, false);
        vars[i] = v;
        mat_file(&vars, true, false)
    };
    let mut nan_e = tr.e.clone();
    nan_e[16] = f64::NAN;
    let cases: Vec<(&str, Vec<u8>, Vec<&str>)> = vec![
        ("v73", v73_file(), vec!["v7.3", "-v7"]),
        ("struct", with(0, Var::Struct { name: "r".into(), fields: vec![("pos".into(), tr.r.clone())] }), vec!["variable 'r'", "struct"]),
        ("cell", with(1, Var::Cell { name: "e".into(), items: vec![tr.e.clone()] }), vec!["variable 'e'", "cell array"]),
        ("complex", with(1, Var::Complex { name: "e".into(), re: tr.e.clone(), im: tr.e.clone() }), vec!["variable 'e'", "complex"]),
        ("sparse", with(2, Var::Sparse { name: "f".into(), n: 4 }), vec!["variable 'f'", "sparse"]),
        ("int32", with(2, Var::Int32 { name: "f".into(), data: vec![1; n] }), vec!["variable 'f'", "int32"]),
        ("missing", mat_file(&trial_vars(tr, false)[..2], true, false), vec!["missing variable 'f'", "the file has: r, e)"]),
        (
            "missing among unreadable",
            {
                let mut v = trial_vars(tr, false);
                v[2] = Var::Unknown;
                mat_file(&v, false, false)
            },
            vec!["missing variable 'f'", "the file has: r, e, t; 1 element(s) could not be read"],
        ),
        ("lengths", with(1, col("e", &tr.e[..n - 1])), vec!["variable 'e'", "lengths differ", &"1199"[..]]),
        ("nan", with(1, col("e", &nan_e)), vec!["variable 'e'", "e(17,1) is NaN"]),
        (
            "empty",
            with(2, Var::Num { name: "f".into(), rows: 0, cols: 0, data: vec![], store: Store::Double }),
            vec!["variable 'f'", "empty", "0 x 0"],
        ),
        ("truncated", good[..good.len() * 2 / 3].to_vec(), vec!["truncated"]),
        ("truncated v6", good_v6[..good_v6.len() / 2].to_vec(), vec!["truncated", "variable"]),
        ("short", good[..100].to_vec(), vec!["128-byte header"]),
        (
            "corrupt",
            {
                let mut b = good.clone();
                let at = 128 + 8 + 100; // inside the zlib stream of r
                b[at..at + 64].fill(0x55);
                b
            },
            vec!["damaged"],
        ),
        (
            "checksum",
            {
                // The last byte of r's zlib stream (its Adler-32): found only when r is read in full.
                let mut b = good.clone();
                let n = u32::from_le_bytes(b[132..136].try_into().unwrap()) as usize;
                b[136 + n - 1] ^= 0x40;
                b
            },
            vec!["variable 'r'", "damaged"],
        ),
        ("mismatch", with(3, col("t", &(0..n).map(|i| i as f64 * 2e-3).collect::<Vec<_>>())), vec!["variable 't'", "0.002 s", "0.001 s"]),
        ("transposed", with(1, matrix("e", &[&tr.e[..2], &tr.e[2..4], &tr.e[4..6]])), vec!["variable 'e'", "more columns than rows"]),
        (
            "trials differ",
            {
                let vars = vec![matrix("r", &[&tr.r, &tr.r]), matrix("e", &[&tr.e, &tr.e, &tr.e]), col("f", &tr.f)];
                mat_file(&vars, false, false)
            },
            vec!["holds 3 trials", "holds 2"],
        ),
        ("text", b"r,e,f\n1,2,3\n".repeat(20), vec!["not a level-5 MAT file"]),
    ];
    let outs = fx.path("outs");
    std::fs::create_dir(&outs).unwrap();
    for (what, bytes, needles) in cases {
        let p = fx.file(&format!("bad_{}.mat", what.replace(' ', "_")), &bytes);
        let out = outs.join("ff.csv");
        let args = ["learn", "--model", fx.model.to_str().unwrap(), "--config", fx.config.to_str().unwrap(), "--no-plots"];
        let mut args: Vec<&str> = args.to_vec();
        args.extend(["--data", p.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        let r = run(&args);
        assert_eq!(r.code, Some(2), "[{what}] {} {}", r.stdout, r.stderr);
        assert_eq!(r.stderr.lines().count(), 1, "[{what}] {}", r.stderr);
        assert!(r.stdout.is_empty(), "[{what}] stdout: {}", r.stdout);
        assert!(r.stderr.starts_with("error: ") && r.stderr.contains(&s(&p)), "[{what}] {}", r.stderr);
        for n in needles {
            assert!(r.stderr.contains(n), "[{what}] expected '{n}' in: {}", r.stderr);
        }
        assert_eq!(std::fs::read_dir(&outs).unwrap().count(), 0, "[{what}] something was written");
    }
    // tune: no output folder either.
    let p = fx.file("bad_tune.mat", v73_file());
    let (r, _) = fx.tune(&[&p], "never", &[]);
    assert_eq!(r.code, Some(2));
    assert!(!fx.path("never").exists());
}

// ---------------------------------------------------------------- an independent writer

/// The scipy fixtures (see tests/fixtures/make_mat_fixtures.py), recomputed from their formulas.
#[test]
fn files_written_by_scipy_read_as_their_formulas() {
    let n = 16;
    let i: Vec<f64> = (0..n).map(|i| i as f64).collect();
    let r: Vec<f64> = i.iter().map(|x| x / 8.0).collect();
    let e: Vec<f64> = i.iter().map(|x| (x % 5.0 - 2.0) / 16.0).collect();
    let f: Vec<f64> = i.iter().map(|x| (x * x % 7.0) / 4.0).collect();
    let t: Vec<f64> = i.iter().map(|x| x / 1024.0).collect();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures");
    for name in ["scipy_v7.mat", "scipy_v6.mat"] {
        let p = dir.join(name);
        let opts = ReadOptions { columns: Default::default(), sample_time: Some(1.0 / 1024.0) };
        let trials = kilc::data::read_trials(&p, &opts).unwrap();
        assert_eq!(trials.len(), 1);
        assert_eq!((&trials[0].r, &trials[0].e, &trials[0].f, trials[0].t.as_ref()), (&r, &e, &f, Some(&t)), "{name}");
        assert!(trials[0].warnings.is_empty());
        // Two trials in 16 x 2 matrices, the row vector, and single precision.
        let map = kilc::data::ColumnMap::parse_cli("r=rrow,e=E2,f=F2").unwrap();
        let two = kilc::data::read_trials(&p, &ReadOptions { columns: map, sample_time: Some(1.0 / 1024.0) }).unwrap();
        assert_eq!(two.len(), 2);
        assert_eq!(two[1].r, r);
        assert_eq!(two[1].e, e.iter().map(|x| x + 1.0 / 32.0).collect::<Vec<_>>());
        assert_eq!(two[1].f, f.iter().map(|x| x * 2.0).collect::<Vec<_>>());
        assert_eq!(two[1].origin, format!("{} (trial 2 of 2)", p.display()));
        let map = kilc::data::ColumnMap::parse_cli("r=rs").unwrap();
        let rs = kilc::data::read_reference(&p, &ReadOptions { columns: map, sample_time: None }).unwrap();
        assert_eq!(rs, i.iter().map(|x| f64::from((x / 3.0) as f32)).collect::<Vec<_>>());
        // The struct and the complex variable are named in one-line errors.
        for (var, needle) in [("logs", "struct"), ("z", "complex")] {
            let map = kilc::data::ColumnMap::parse_cli(&format!("r={var}")).unwrap();
            let err = kilc::data::read_reference(&p, &ReadOptions { columns: map, sample_time: None }).unwrap_err().to_string();
            assert!(err.contains(&format!("variable '{var}'")) && err.contains(needle) && !err.contains('\n'), "{err}");
        }
    }
}

// ---------------------------------------------------------------- damaged files never panic

/// Random damage to small MAT files (flipped bytes, cuts, inserted bytes, wild
/// sizes): every outcome is a trial or one error line naming the file, never a panic.
#[test]
fn damaged_mat_files_are_errors_not_panics() {
    let n = 40;
    let sig = |k: f64| (0..n).map(|i| ((i as f64) * k).sin()).collect::<Vec<f64>>();
    let t: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
    let vars = vec![col("r", &sig(0.1)), matrix("e", &[&sig(0.2), &sig(0.3)]), row("f", &sig(0.4)), col("t", &t)];
    let files = [mat_file(&vars, true, false), mat_file(&vars, false, false), mat_file(&vars, false, true)];
    let opts = ReadOptions { columns: Default::default(), sample_time: Some(1e-3) };
    for f in &files {
        let trials = kilc::data::read_mat_trials(f, "ok.mat", &opts).unwrap();
        assert_eq!(trials.len(), 2);
        assert_eq!(trials[1].e, sig(0.3));
    }
    let mut g = Lcg(0x9e3779b97f4a7c15);
    let mut next = move |m: usize| g.below(m);
    let (mut errors, mut oks) = (0, 0);
    for case in 0..3000 {
        let mut b = files[case % 3].clone();
        match next(4) {
            0 => {
                for _ in 0..1 + next(4) {
                    let i = next(b.len());
                    b[i] ^= 1 << next(8);
                }
            }
            1 => b.truncate(next(b.len())),
            2 => {
                let i = next(b.len());
                let junk: Vec<u8> = (0..1 + next(16)).map(|_| next(256) as u8).collect();
                b.splice(i..i, junk);
            }
            _ => {
                let i = 4 * next(b.len() / 4);
                let v = [0u32, 1, 7, 0xffff, 0x7fff_ffff, 0xffff_ffff, next(1 << 20) as u32][next(7)];
                b[i..i + 4].copy_from_slice(&v.to_le_bytes());
            }
        }
        let got = std::panic::catch_unwind(|| kilc::data::read_mat_trials(&b, "damaged.mat", &opts));
        match got {
            Err(_) => panic!("case {case}: the reader panicked"),
            Ok(Ok(_)) => oks += 1,
            Ok(Err(e)) => {
                let m = e.to_string();
                assert!(m.starts_with("damaged.mat") && !m.contains('\n'), "case {case}: {m}");
                errors += 1;
            }
        }
    }
    assert!(errors > 1000 && oks > 0, "errors {errors}, readable {oks}");
}
