//! Careless or hostile inputs (issue 32, classes 1, 3 to 9 and 14): each is
//! refused with one `error:` line naming the file and the field or line, exit 2,
//! nothing written, and no run takes more than 1 GiB of memory (the child's
//! peak resident set, from `wait4`).
use std::path::Path;
use std::process::Stdio;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::fixtures::experiment_toml;
use common::folder::Folder;
use common::printer;
use common::runner::{check_all, command, drain, s, Run};

/// The most memory a run on hostile input may take (KiB of peak RSS).
const MAX_RSS_KIB: i64 = 1 << 20;

/// The longest a refused run may take (the refusals take milliseconds).
const LIMIT: std::time::Duration = std::time::Duration::from_secs(60);

/// Run the binary to its end; the run and its peak resident set in KiB.
// The child is reaped by `wait4` (which gives its resource usage), not by `Child::wait`.
#[allow(clippy::zombie_processes)]
fn run_measured(args: &[String]) -> (Run, i64) {
    let mut child = command().args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("spawn kilc-tune");
    let (o, e) = drain(&mut child);
    let pid = child.id() as libc::pid_t;
    let mut status: libc::c_int = 0;
    // SAFETY: a zeroed rusage is a valid out-parameter; wait4 reaps this child only.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let t0 = std::time::Instant::now();
    let mut timed_out = false;
    loop {
        // SAFETY: as above; WNOHANG returns 0 while the child runs.
        let r = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut usage) };
        if r == pid {
            break;
        }
        assert_eq!(r, 0, "wait4");
        // A build without the bounds runs for minutes: end it (a failure, not a hang).
        if !timed_out && t0.elapsed() > LIMIT {
            timed_out = true;
            let _ = child.kill();
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let code = if libc::WIFEXITED(status) { Some(libc::WEXITSTATUS(status)) } else { None };
    let run = Run {
        code,
        stdout: String::from_utf8_lossy(&o.join().unwrap()).into_owned(),
        stderr: String::from_utf8_lossy(&e.join().unwrap()).into_owned(),
        timed_out,
    };
    (run, usage.ru_maxrss)
}

/// Refused: exit 2, one `error:` line holding every piece of `want`, within the memory bound.
fn refused(case: &str, args: &[String], want: &[&str], failures: &mut Vec<String>) -> Run {
    let (r, rss) = run_measured(args);
    let lines: Vec<&str> = r.stderr.lines().filter(|l| l.starts_with("error:")).collect();
    if r.code != Some(2) || lines.len() != 1 || !want.iter().all(|w| lines[0].contains(w)) || r.stderr.contains("panicked") {
        failures.push(format!("[{case}] want exit 2 and one error naming {want:?}; got {:?}: {}", r.code, r.stderr.trim()));
    }
    eprintln!("[{case}] peak RSS {:.1} MiB", rss as f64 / 1024.0);
    if r.timed_out {
        failures.push(format!("[{case}] still running after {LIMIT:?}: ended"));
    }
    if rss > MAX_RSS_KIB {
        failures.push(format!("[{case}] took {} MiB of memory (bound 1024 MiB)", rss / 1024));
    }
    r
}

fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|a| a.to_string()).collect()
}

/// Every file below `dir` (names only).
fn files(dir: &Path) -> Vec<String> {
    fn walk(base: &Path, dir: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let p = e.path();
            out.push(p.strip_prefix(base).unwrap().display().to_string());
            if e.file_type().unwrap().is_dir() {
                walk(base, &p, out);
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

fn fixture() -> Folder {
    let (fx, _) = printer::folder(3);
    fx.file("a.json", printer::TC_CONFIG);
    fx
}

fn evidence(_fx: &Folder, model: &Path, config: &Path, data: &Path) -> Vec<String> {
    args(&["evidence", "--model", &s(model), "--config", &s(config), "--data", &s(data)])
}

#[test]
fn simulate_names_stay_inside_the_output_folder() {
    let fx = fixture();
    let mut failures = Vec::new();
    fx.file("victim/nominal/x/trial_01.csv", "the user's file");
    for (i, name) in ["../../victim", "/abs/folder", "a/b", "..", ".hidden", ""].iter().enumerate() {
        let extra = format!("[[mismatch]]\nname = \"ok\"\nplant_gain = 1.1\n");
        let text = experiment_toml("model.toml", &extra).replace("name = \"ilcbf\"", &format!("name = {name:?}"));
        let exp = fx.file(&format!("e{i}.toml"), text);
        let before = files(fx.dir.path());
        let out = fx.path(&format!("out{i}/run"));
        refused(
            &format!("method name {name:?}"),
            &args(&["simulate", "--experiment", &s(&exp), "--out", &s(&out), "--no-plots"]),
            &["method[0].name"],
            &mut failures,
        );
        if files(fx.dir.path()) != before {
            failures.push(format!("[method name {name:?}] something was written"));
        }
    }
    // A mismatch name the same way.
    let text = experiment_toml("model.toml", "[[mismatch]]\nname = \"../../victim\"\nplant_gain = 1.1\n");
    let exp = fx.file("m.toml", text);
    refused(
        "mismatch name",
        &args(&["simulate", "--experiment", &s(&exp), "--out", &s(&fx.path("outm")), "--no-plots"]),
        &["mismatch[0].name"],
        &mut failures,
    );
    assert_eq!(std::fs::read_to_string(fx.path("victim/nominal/x/trial_01.csv")).unwrap(), "the user's file");
    check_all(failures);
}

#[test]
fn counts_from_files_are_bounded_before_any_arithmetic() {
    let fx = fixture();
    let mut failures = Vec::new();
    let huge = r#"{"n_ac": 18446744073709551615, "n_c": 1, "nonlinear": [], "kernel": {"family": "identity", "lambda": 1.0}, "alpha": 1.0, "gamma": 1e-8}"#;
    let cfg = fx.file("huge.json", huge);
    refused(
        "n_ac = u64::MAX",
        &evidence(&fx, &fx.path("model.toml"), &cfg, &fx.path("trial.csv")),
        &["huge.json", "n_ac", "limit"],
        &mut failures,
    );
    let cfg = fx.file("huge_c.json", huge.replace("18446744073709551615, \"n_c\": 1", "1, \"n_c\": 18446744073709551615"));
    refused("n_c = u64::MAX", &evidence(&fx, &fx.path("model.toml"), &cfg, &fx.path("trial.csv")), &["huge_c.json", "n_c"], &mut failures);
    // A model of order 1e5 (300 kB), refused before anything is built.
    let den: Vec<String> = (0..100_000).map(|i| if i == 0 { "1.0".into() } else { "0.0".into() }).collect();
    let model = fx.file(
        "big.toml",
        format!("sample_time = 0.001\n[plant]\nnum = [1.0]\nden = [{}]\n[controller]\nnum = [1.0]\nden = [1.0]\n", den.join(", ")),
    );
    refused("model order 1e5", &args(&["inspect", "--model", &s(&model)]), &["big.toml", "plant.den", "limit"], &mut failures);
    // inspect --samples past the bound.
    for n in ["18446744073709551615", "1000000000"] {
        refused(
            &format!("inspect --samples {n}"),
            &args(&["inspect", "--model", &s(&fx.path("model.toml")), "--samples", n]),
            &["--samples", "limit"],
            &mut failures,
        );
    }
    // simulate trials past the bound.
    let exp = fx.file("trials.toml", experiment_toml("model.toml", "").replace("trials = 2", "trials = 100000000"));
    refused(
        "trials = 1e8",
        &args(&["simulate", "--experiment", &s(&exp), "--out", &s(&fx.path("o")), "--no-plots"]),
        &["trials.toml", "trials", "limit"],
        &mut failures,
    );
    assert!(!fx.path("o").exists());
    check_all(failures);
}

/// A level-5 MAT file with one compressed variable `r` declared 220 x 1 whose
/// zlib stream inflates to about `mib` MiB (a zip bomb of about `mib` KiB).
fn mat_bomb(mib: usize) -> Vec<u8> {
    let mut element = Vec::new();
    let u32s = |v: &mut Vec<u8>, xs: &[u32]| xs.iter().for_each(|x| v.extend_from_slice(&x.to_le_bytes()));
    let data_bytes = 220 * 8;
    u32s(&mut element, &[14, (16 + 16 + 8 + 8 + data_bytes) as u32]);
    u32s(&mut element, &[6, 8, 6, 0]); // flags: double
    u32s(&mut element, &[5, 8, 220, 1]); // dims
    u32s(&mut element, &[(1 << 16) | 1]); // name: one byte, small element
    element.extend_from_slice(b"r\0\0\0");
    u32s(&mut element, &[9, data_bytes as u32]); // the values: zeros follow
    let mut c = flate2::Compress::new(flate2::Compression::best(), true);
    let mut head = Vec::with_capacity(1 << 16);
    c.compress_vec(&element, &mut head, flate2::FlushCompress::Sync).unwrap();
    let zeros = vec![0u8; 1 << 20];
    let mut chunk = Vec::with_capacity(1 << 16);
    c.compress_vec(&zeros, &mut chunk, flate2::FlushCompress::Sync).unwrap();
    // Byte-aligned (sync-flushed) blocks of zeros repeat; a final empty block and a (wrong) checksum end it.
    let mut stream = head;
    for _ in 0..mib {
        stream.extend_from_slice(&chunk);
    }
    stream.extend_from_slice(&[0x03, 0x00, 0, 0, 0, 0]);
    let mut file = format!("{:<116}", "MATLAB 5.0 MAT-file, a zip bomb").into_bytes();
    file.extend_from_slice(&[0u8; 8]);
    file.extend_from_slice(&[0x00, 0x01, b'I', b'M']);
    u32s(&mut file, &[15, stream.len() as u32]);
    file.extend_from_slice(&stream);
    file
}

#[test]
fn inputs_are_read_within_their_size_limits() {
    let fx = fixture();
    let mut failures = Vec::new();
    // A 220 x 1 variable whose compressed data inflates to 1.5 GB.
    let bomb = fx.file("bomb.mat", mat_bomb(1500));
    assert!(std::fs::metadata(&bomb).unwrap().len() < 8 << 20, "the bomb is small");
    refused(
        "MAT zip bomb",
        &evidence(&fx, &fx.path("model.toml"), &fx.path("a.json"), &bomb),
        &["bomb.mat", "variable 'r'", "inflates past"],
        &mut failures,
    );
    // Endless inputs: the model, a closed-loop response, the configuration, the data.
    let zero = Path::new("/dev/zero");
    refused(
        "/dev/zero as the model",
        &evidence(&fx, zero, &fx.path("a.json"), &fx.path("trial.csv")),
        &["/dev/zero", "limit"],
        &mut failures,
    );
    refused(
        "/dev/zero as the config",
        &evidence(&fx, &fx.path("model.toml"), zero, &fx.path("trial.csv")),
        &["/dev/zero", "limit"],
        &mut failures,
    );
    refused(
        "/dev/zero as the data",
        &evidence(&fx, &fx.path("model.toml"), &fx.path("a.json"), zero),
        &["/dev/zero", "limit"],
        &mut failures,
    );
    let measured = fx.file("measured.toml", "sample_time = 0.001\n[closed_loop]\nsp = \"/dev/zero\"\n");
    refused(
        "/dev/zero as closed_loop.sp",
        &evidence(&fx, &measured, &fx.path("a.json"), &fx.path("trial.csv")),
        &["/dev/zero", "limit"],
        &mut failures,
    );
    check_all(failures);
}

#[test]
fn extreme_finite_values_name_the_input_and_the_quantity() {
    let fx = fixture();
    let mut failures = Vec::new();
    let text = std::fs::read_to_string(fx.path("trial.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let cells: Vec<&str> = lines[5].split(',').collect();
    lines[5] = format!("{},1e300,{}", cells[0], cells[2..].join(","));
    let big = fx.file("big.csv", lines.join("\n") + "\n");
    refused(
        "1e300 in a trial",
        &evidence(&fx, &fx.path("model.toml"), &fx.path("a.json"), &big),
        &["big.csv:6", "column 'e'", "1e300"],
        &mut failures,
    );
    let model = std::fs::read_to_string(fx.path("model.toml")).unwrap();
    let gain_line = model.lines().find(|l| l.trim_start().starts_with("gain")).expect("the printer model has a gain").to_string();
    let tiny = fx.file("tiny.toml", model.replace(&gain_line, "gain = 1e-300"));
    refused("a gain of 1e-300", &evidence(&fx, &tiny, &fx.path("a.json"), &fx.path("trial.csv")), &["tiny.toml", "gain"], &mut failures);
    check_all(failures);
}

#[test]
fn nonsense_is_refused() {
    let fx = fixture();
    let mut failures = Vec::new();
    let (model, cfg, trial) = (fx.path("model.toml"), fx.path("a.json"), fx.path("trial.csv"));
    // The same trial twice, by two spellings.
    let mut a = evidence(&fx, &model, &cfg, &trial);
    a.extend(["--data".into(), s(&fx.path("./trial.csv"))]);
    refused("the same --data twice", &a, &["trial.csv", "given twice"], &mut failures);
    // A loop whose delay is longer than the trial: J = 0.
    let mut h = String::from("h\n");
    for k in 0..400 {
        h.push_str(if k == 300 { "1e-3\n" } else { "0\n" });
    }
    fx.file("h.csv", h);
    let delayed = fx.file("delayed.toml", "sample_time = 0.001\n[closed_loop]\nsp = \"h.csv\"\n");
    let mut short = String::from("r,e,f\n");
    for k in 0..100 {
        short.push_str(&format!("{},{},0\n", (k as f64 * 0.1).sin(), (k as f64 * 0.3).cos() * 1e-3));
    }
    let short = fx.file("short.csv", short);
    let small = fx.file("small.json", printer::TC_CONFIG.replace("\"n_ac\": 20, \"n_c\": 20", "\"n_ac\": 2, \"n_c\": 2"));
    refused("J = 0", &evidence(&fx, &delayed, &small, &short), &["short.csv", "J = 0"], &mut failures);
    // OBF with empty pole lists.
    let obf = fx.file(
        "obf.json",
        r#"{"n_ac": 5, "n_c": 5, "nonlinear": [], "kernel": {"family": "obf", "causal_poles": [], "anticausal_poles": [], "lambda": 1.0}, "alpha": 1.0, "gamma": 1e-8}"#,
    );
    refused("OBF without poles", &evidence(&fx, &model, &obf, &trial), &["obf.json", "kernel", "pole"], &mut failures);
    // A posterior edited after kilc wrote it (a valid value changed).
    let post = fx.path("P.json");
    let learn = args(&[
        "learn",
        "--model",
        &s(&model),
        "--data",
        &s(&trial),
        "--config",
        &s(&cfg),
        "--out",
        &s(&fx.path("F.csv")),
        "--posterior",
        &s(&post),
        "--no-plots",
    ]);
    let (r, _) = run_measured(&learn);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let text = std::fs::read_to_string(&post).unwrap();
    let at = text.find("\"theta\": [").expect("theta") + "\"theta\": [".len();
    let rest = text[at..].trim_start();
    let end = rest.find([',', ']']).unwrap();
    let edited = format!("{}{}{}", &text[..text.len() - rest.len()], "1.5", &rest[end..]);
    assert_ne!(edited, text);
    let edited_post = fx.file("edited.json", edited);
    let reference = fx.file("ref.csv", "r\n0\n0.001\n0.002\n0.003\n0.004\n0.005\n");
    let apply = |p: &Path, out: &Path, extra: &[&str]| {
        let mut a = args(&["apply", "--posterior", &s(p), "--reference", &s(&reference), "--out", &s(out)]);
        a.extend(extra.iter().map(|x| x.to_string()));
        a
    };
    refused("an edited posterior", &apply(&edited_post, &fx.path("G.csv"), &[]), &["edited.json", "digest"], &mut failures);
    // A statistics file edited the same way.
    fx.file("space.toml", "families = [\"tc\"]\nn_ac = [2]\nn_c = [2]\npoints = 4\nrefine = 1\niterations = 2\nexpand = false\n");
    let tdir = fx.path("T");
    let tune = |acc: Option<&Path>, out: &Path| {
        let mut a = args(&[
            "tune",
            "--model",
            &s(&model),
            "--data",
            &s(&trial),
            "--space",
            &s(&fx.path("space.toml")),
            "--backend",
            "cpu",
            "--quiet",
            "--no-plots",
            "--out",
            &s(out),
        ]);
        if let Some(p) = acc {
            a.extend(["--accumulate".into(), s(p)]);
        }
        a
    };
    let (r, _) = run_measured(&tune(None, &tdir));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let stats = std::fs::read_to_string(tdir.join("statistics.json")).unwrap();
    let edited = stats.replacen("\"y_scale\":", "\"y_scale\":2.0,\"_\":", 1);
    let at = stats.find("\"y_scale\":").unwrap() + "\"y_scale\":".len();
    let end = stats[at..].find(',').unwrap();
    let edited = if edited.is_empty() { edited } else { format!("{}2.5{}", &stats[..at], &stats[at + end..]) };
    let edited_stats = fx.file("stats-edited.json", edited);
    refused("edited statistics", &tune(Some(&edited_stats), &fx.path("T2")), &["stats-edited.json", "digest"], &mut failures);
    // An encoder of 1e-300 counts per inch.
    let exp =
        fx.file("cpi.toml", experiment_toml("model.toml", "").replace("noise_std = 1e-6", "noise_std = 1e-6\ncounts_per_inch = 1e-300"));
    refused(
        "counts_per_inch = 1e-300",
        &args(&["simulate", "--experiment", &s(&exp), "--out", &s(&fx.path("S")), "--no-plots"]),
        &["cpi.toml", "counts_per_inch"],
        &mut failures,
    );
    // apply --columns naming a column apply does not read.
    refused(
        "apply --columns e=nonexistent",
        &apply(&post, &fx.path("H.csv"), &["--columns", "e=nonexistent"]),
        &["--columns", "'e'"],
        &mut failures,
    );
    check_all(failures);
    // apply --out F.mat writes a MAT file (r, f, f_std), not CSV text.
    let (r, _) = run_measured(&apply(&post, &fx.path("F.mat"), &[]));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let bytes = std::fs::read(fx.path("F.mat")).unwrap();
    assert!(bytes.starts_with(b"MATLAB 5.0 MAT-file"), "apply --out F.mat did not write a MAT file");
    let back = kilc::data::read_reference(&fx.path("F.mat"), &Default::default()).expect("the MAT output reads back");
    assert_eq!(back.len(), 6);
}
