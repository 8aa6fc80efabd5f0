//! Output safety of every command: outputs are all or nothing.
//!
//! * a symbolic link, FIFO or folder at any output name is refused (exit 2, one
//!   `error:` line naming it) and nothing is written, the link's target included;
//! * an output that is one of the command's inputs (by another spelling of the
//!   path, a symbolic link or a hard link too) is refused and the input is unchanged;
//! * a failure in the middle of a commit leaves the previous set (roll-back);
//! * `tune --out DIR` creates `DIR` only when it commits;
//! * SIGTERM and SIGINT at random times leave either the complete old set or the
//!   complete new set, and no temporary file; SIGKILL leaves temporaries at most,
//!   which the next run removes.
//!
//! The binary can be replaced with `KILC_TUNE_BIN=/path/to/kilc-tune` (to show
//! that these checks fail on an older build).
use kilc::output::OutputSet;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[path = "../../tests/common/mod.rs"]
mod common;
use common::folder::{hidden as temporaries, snapshot, Folder};
use common::printer::{self, SMALL_SPACE, TC_CONFIG as CONFIG_A};
use common::runner::{check_all, command, run, s, Run};

/// Another configuration: every output differs from `CONFIG_A`'s.
const CONFIG_B: &str = r#"{"n_ac": 30, "n_c": 30, "nonlinear": ["coulomb"],
 "kernel": {"family": "tc", "lambda_c": 1e4, "beta_c": 0.8, "lambda_ac": 1e3, "beta_ac": 0.8},
 "alpha": 1.0, "gamma": 1e-8}"#;

/// A folder with the printer model, one recorded trial (noise seed 3), two
/// configurations, a search space and a new reference (every second sample).
fn fixture() -> Folder {
    let (folder, trial) = printer::folder(3);
    folder.file("a.json", CONFIG_A);
    folder.file("b.json", CONFIG_B);
    folder.file("space.toml", SMALL_SPACE);
    let mut rcsv = String::from("r\n");
    for v in trial.r.iter().step_by(2) {
        rcsv.push_str(&format!("{v}\n"));
    }
    folder.file("reference.csv", rcsv);
    folder
}

/// The arguments of the commands on the fixture.
impl Folder {
    fn learn(&self, config: &str, out: &Path, posterior: Option<&Path>, plots: bool) -> Vec<String> {
        let mut a = vec!["learn".to_string(), "--model".into(), s(&self.path("model.toml")), "--data".into(), s(&self.path("trial.csv"))];
        a.extend(["--config".into(), s(&self.path(config)), "--out".into(), s(out)]);
        if let Some(p) = posterior {
            a.extend(["--posterior".into(), s(p)]);
        }
        if !plots {
            a.push("--no-plots".into());
        }
        a
    }
    fn tune(&self, out: &Path, plots: bool) -> Vec<String> {
        let mut a = vec!["tune".to_string(), "--model".into(), s(&self.path("model.toml")), "--data".into(), s(&self.path("trial.csv"))];
        a.extend([
            "--space".into(),
            s(&self.path("space.toml")),
            "--backend".into(),
            "cpu".into(),
            "--out".into(),
            s(out),
            "--quiet".into(),
        ]);
        if !plots {
            a.push("--no-plots".into());
        }
        a
    }
    fn apply(&self, posterior: &Path, out: &Path) -> Vec<String> {
        vec![
            "apply".into(),
            "--posterior".into(),
            s(posterior),
            "--reference".into(),
            s(&self.path("reference.csv")),
            "--out".into(),
            s(out),
        ]
    }
}

/// A refused command: exit 2, one `error:` line containing `want`, no panic.
fn refused(r: &Run, want: &str, case: &str) -> Result<(), String> {
    let lines: Vec<&str> = r.stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    if r.code != Some(2) || lines.len() != 1 || !lines[0].starts_with("error:") || !lines[0].contains(want) {
        return Err(format!("[{case}] want exit 2 and one 'error:' line naming {want:?}; got {:?}: {}", r.code, r.stderr.trim()));
    }
    Ok(())
}

fn mkfifo(p: &Path) {
    let st = Command::new("mkfifo").arg(p).status().expect("mkfifo");
    assert!(st.success(), "mkfifo {}", p.display());
}

/// Make `dir` and put an obstacle at `dir/name`: a symbolic link `symlink`
/// to a new file `target` holding "the link's target", a `fifo`, or a
/// `folder` (any other kind: nothing). The path of `target`.
fn obstacle(fx: &Folder, dir: &Path, name: &str, kind: &str, target: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let target = fx.file(target, "the link's target");
    let at = dir.join(name);
    match kind {
        "symlink" => std::os::unix::fs::symlink(&target, &at).unwrap(),
        "fifo" => mkfifo(&at),
        "folder" => std::fs::create_dir(&at).unwrap(),
        _ => {}
    }
    target
}

/// Run `args` with an obstacle at `dir/name`: refused naming `name`, `dir` unchanged, `target` not written.
fn refused_untouched(args: &[String], dir: &Path, name: &str, target: &Path, case: &str, failures: &mut Vec<String>) {
    let before = snapshot(dir);
    let r = run(args);
    failures.extend(refused(&r, name, case).err());
    if snapshot(dir) != before {
        failures.push(format!("[{case}] the output folder changed: {:?}", names_written(dir)));
    }
    if std::fs::read(target).unwrap() != b"the link's target" {
        failures.push(format!("[{case}] the link's target was written"));
    }
}

/// The file names a successful run writes into `dir`.
fn names_written(dir: &Path) -> Vec<String> {
    snapshot(dir).into_keys().map(|p| p.display().to_string()).collect()
}

#[test]
fn symlink_fifo_or_folder_at_a_learn_or_apply_output_is_refused() {
    let fx = fixture();
    let mut failures = Vec::new();
    // The names learn writes with its figures: every one of them gets each obstacle.
    let probe = fx.path("probe");
    let r = run(&fx.learn("a.json", &probe.join("F.csv"), Some(&probe.join("P.json")), true));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let names = names_written(&probe);
    assert!(names.len() >= 4, "learn wrote only {names:?}");
    for name in &names {
        for kind in ["symlink", "fifo", "folder"] {
            let dir = fx.path(&format!("case-{kind}-{name}"));
            let target = obstacle(&fx, &dir, name, kind, &format!("target-{kind}-{name}"));
            let args = fx.learn("a.json", &dir.join("F.csv"), Some(&dir.join("P.json")), true);
            refused_untouched(&args, &dir, name, &target, &format!("learn, {kind} at {name}"), &mut failures);
        }
    }
    // apply: its one output.
    let post = fx.path("probe/P.json");
    for kind in ["symlink", "fifo", "folder", "dot"] {
        let dir = fx.path(&format!("apply-{kind}"));
        let target = obstacle(&fx, &dir, "F.csv", kind, &format!("apply-target-{kind}"));
        let at = dir.join("F.csv");
        let out = if kind == "dot" { dir.join(".") } else { at.clone() };
        let before = snapshot(&dir);
        let r = run(&fx.apply(&post, &out));
        failures.extend(refused(&r, &s(&out), &format!("apply, {kind}")).err());
        if snapshot(&dir) != before || std::fs::read(&target).unwrap() != b"the link's target" {
            failures.push(format!("[apply, {kind}] something was written"));
        }
    }
    // A device node is never replaced. It is made here (as root: `mknod`, the null
    // device's numbers), not /dev/null itself, so that a build that does replace it
    // harms nothing outside the test folder.
    let dev = fx.path("apply-device/null");
    std::fs::create_dir_all(dev.parent().unwrap()).unwrap();
    let made = Command::new("mknod").arg(&dev).args(["c", "1", "3"]).stderr(Stdio::null()).status().is_ok_and(|s| s.success());
    if made {
        let r = run(&fx.apply(&post, &dev));
        failures.extend(refused(&r, &s(&dev), "apply --out a device").err());
        let kind = std::fs::symlink_metadata(&dev).map(|m| std::os::unix::fs::FileTypeExt::is_char_device(&m.file_type()));
        if !matches!(kind, Ok(true)) {
            failures.push("[apply --out a device] the device node was replaced".into());
        }
    } else {
        eprintln!("note: mknod is not permitted here (not root?): the device case is skipped");
    }
    check_all(failures);
}

#[test]
fn symlink_fifo_or_folder_at_any_tune_output_is_refused_and_nothing_is_written() {
    let fx = fixture();
    let probe = fx.path("probe");
    let r = run(&fx.tune(&probe, true));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let names = names_written(&probe);
    for want in ["best.json", "posterior.json", "statistics.json", "candidates.csv", "feedforward.csv", "region.json", "index.md"] {
        assert!(names.iter().any(|n| n == want), "tune did not write {want}: {names:?}");
    }
    let mut failures = Vec::new();
    for (i, name) in names.iter().enumerate() {
        // Each name once with each obstacle would take long; cycle through them.
        let kind = ["folder", "symlink", "fifo"][i % 3];
        let dir = fx.path(&format!("case-{i}"));
        let target = obstacle(&fx, &dir, name, kind, &format!("target-{i}"));
        refused_untouched(&fx.tune(&dir, true), &dir, name, &target, &format!("tune, {kind} at {name}"), &mut failures);
    }
    // --out naming a file: refused before the work, with a message about folders.
    let file = fx.file("a-file", "x");
    let r = run(&fx.tune(&file, false));
    failures.extend(refused(&r, "is not a folder", "tune --out FILE").err());
    if r.stderr.contains("os error") {
        failures.push(format!("[tune --out FILE] raw OS error: {}", r.stderr.trim()));
    }
    check_all(failures);
}

#[test]
fn an_output_that_is_an_input_is_refused() {
    let fx = fixture();
    let post = fx.path("P.json");
    let r = run(&fx.learn("a.json", &fx.path("F.csv"), Some(&post), false));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    std::fs::create_dir_all(fx.path("sub")).unwrap();
    std::os::unix::fs::symlink(fx.path("trial.csv"), fx.path("alias.csv")).unwrap();
    std::fs::hard_link(fx.path("model.toml"), fx.path("hard.toml")).unwrap();
    let before = snapshot(fx.dir.path());
    let mut failures = Vec::new();
    let cases: Vec<(&str, Vec<String>, PathBuf)> = vec![
        ("apply --out its posterior", fx.apply(&post, &post), post.clone()),
        ("apply --out its reference", fx.apply(&post, &fx.path("reference.csv")), fx.path("reference.csv")),
        ("learn --out its trial", fx.learn("a.json", &fx.path("trial.csv"), None, false), fx.path("trial.csv")),
        ("learn --out its trial, another spelling", fx.learn("a.json", &fx.path("sub/../trial.csv"), None, false), fx.path("trial.csv")),
        ("learn --posterior its config", fx.learn("a.json", &fx.path("F2.csv"), Some(&fx.path("a.json")), false), fx.path("F2.csv")),
        (
            "learn --posterior a hard link of its model",
            fx.learn("a.json", &fx.path("F3.csv"), Some(&fx.path("hard.toml")), false),
            fx.path("F3.csv"),
        ),
    ];
    for (case, args, _) in &cases {
        let r = run(args);
        failures.extend(refused(&r, "input", case).err());
    }
    // learn --data through a symbolic link, --out the link's target.
    let mut a = fx.learn("a.json", &fx.path("trial.csv"), None, false);
    let i = a.iter().position(|x| x == "--data").unwrap();
    a[i + 1] = s(&fx.path("alias.csv"));
    failures.extend(refused(&run(&a), "input", "learn --out the target of its --data link").err());
    if snapshot(fx.dir.path()) != before {
        failures.push("an input or another file changed".into());
    }
    check_all(failures);
}

#[test]
fn outputs_are_checked_together_before_anything_is_written() {
    let fx = fixture();
    let mut failures = Vec::new();
    // learn --out F.csv --posterior DIR: F.csv must not appear.
    std::fs::create_dir_all(fx.path("o1/P.json")).unwrap();
    let r = run(&fx.learn("a.json", &fx.path("o1/F.csv"), Some(&fx.path("o1/P.json")), false));
    failures.extend(refused(&r, "P.json", "posterior is a folder").err());
    if fx.path("o1/F.csv").exists() {
        failures.push("[posterior is a folder] F.csv was written".into());
    }
    // The same file named twice.
    std::fs::create_dir_all(fx.path("o2")).unwrap();
    let x = fx.path("o2/X.json");
    let r = run(&fx.learn("a.json", &x, Some(&x), false));
    failures.extend(refused(&r, "X.json", "the same file twice").err());
    if x.exists() {
        failures.push("[the same file twice] X.json was written".into());
    }
    // tune with a folder at region.json next to an old complete set: the old set stays.
    let o = fx.path("o3");
    let r = run(&fx.tune(&o, false));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    std::fs::remove_file(o.join("region.json")).unwrap();
    std::fs::create_dir(o.join("region.json")).unwrap();
    let before = snapshot(&o);
    let mut t = fx.tune(&o, false);
    t.extend(["--seed".into(), "5".into()]);
    let r = run(&t);
    failures.extend(refused(&r, "region.json", "tune, folder at region.json").err());
    if snapshot(&o) != before {
        failures.push("[tune, folder at region.json] the old set changed".into());
    }
    // A new --out folder is not created when the command fails.
    let fresh = fx.path("fresh/sub");
    std::fs::create_dir_all(fx.path("x.json")).unwrap();
    let r = run(&fx.learn("a.json", &fresh.join("F.csv"), Some(&fx.path("x.json")), false));
    failures.extend(refused(&r, "x.json", "new folder, failing command").err());
    if fx.path("fresh").exists() {
        failures.push("[new folder, failing command] the folder was created".into());
    }
    check_all(failures);
}

#[test]
fn missing_parent_folders_are_created_for_every_command() {
    let fx = fixture();
    let post = fx.path("a/b/P.json");
    let r = run(&fx.learn("a.json", &fx.path("a/b/F.csv"), Some(&post), false));
    assert_eq!(r.code, Some(0), "learn: {}", r.stderr);
    assert!(fx.path("a/b/F.csv").is_file() && post.is_file());
    let r = run(&fx.apply(&post, &fx.path("c/d/F.csv")));
    assert_eq!(r.code, Some(0), "apply: {}", r.stderr);
    assert!(fx.path("c/d/F.csv").is_file());
    let r = run(&fx.tune(&fx.path("e/f/T"), false));
    assert_eq!(r.code, Some(0), "tune: {}", r.stderr);
    assert!(fx.path("e/f/T/best.json").is_file());
    let mut robust = vec!["robust".to_string(), "--model".into(), s(&fx.path("model.toml")), "--config".into(), s(&fx.path("a.json"))];
    fx.file("set.toml", "[[member]]\nname = \"gain\"\nplant_gain = 1.1\n");
    robust.extend([
        "--data".into(),
        s(&fx.path("trial.csv")),
        "--set".into(),
        s(&fx.path("set.toml")),
        "--out".into(),
        s(&fx.path("g/h/R")),
    ]);
    let r = run(&robust);
    assert_eq!(r.code, Some(0), "robust: {}", r.stderr);
    assert!(fx.path("g/h/R/robust.json").is_file());
    // The same rule on failure: the folders a failing command would have created do not appear.
    std::fs::create_dir_all(fx.path("taken.json")).unwrap();
    let r = run(&fx.learn("a.json", &fx.path("i/j/F.csv"), Some(&fx.path("taken.json")), false));
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(!fx.path("i").exists(), "a failing learn created the parent folders of its --out");
    let mut t = fx.tune(&fx.path("k/l/T"), false);
    t.extend(["--start".into(), s(&fx.path("taken.json"))]);
    let r = run(&t);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(!fx.path("k").exists(), "a failing tune created its --out folder");
}

#[test]
fn a_failed_rename_rolls_back_to_the_previous_set() {
    let dir = tempfile::tempdir().unwrap();
    let names = ["one.txt", "two.txt", "sub/three.txt", "four.txt"];
    let write_set = |tag: &str, fail: Option<usize>| {
        let mut set = OutputSet::new();
        for n in names {
            set.write(&dir.path().join(n), format!("{tag} {n}").as_bytes()).unwrap();
        }
        if let Some(k) = fail {
            set.fail_rename_at(k);
        }
        set.commit()
    };
    // A failure with no previous set leaves nothing, not even the created folder.
    assert!(write_set("new", Some(3)).is_err());
    assert!(snapshot(dir.path()).is_empty(), "left {:?}", snapshot(dir.path()));
    write_set("old", None).unwrap();
    let old = snapshot(dir.path());
    for k in 0..names.len() {
        assert!(write_set("new", Some(k)).is_err());
        assert_eq!(snapshot(dir.path()), old, "after a failed rename of file {k}");
    }
    write_set("new", None).unwrap();
    for n in names {
        assert_eq!(std::fs::read_to_string(dir.path().join(n)).unwrap(), format!("new {n}"));
    }
    assert!(temporaries(dir.path()).is_empty());
}

#[test]
fn a_file_staged_twice_is_written_once_or_refused_when_the_contents_differ() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("results.md");
    let mut same = OutputSet::new();
    same.write(&p, b"page").unwrap();
    same.write(&dir.path().join("./results.md"), b"page").unwrap();
    same.commit().unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), b"page");
    let mut differ = OutputSet::new();
    differ.write(&p, b"new page").unwrap();
    differ.write(&p, b"another page").unwrap();
    let err = differ.commit().expect_err("two contents for one file").to_string();
    assert!(err.contains("results.md") && err.contains("two outputs"), "{err}");
    assert_eq!(std::fs::read(&p).unwrap(), b"page", "the refused set changed the file");
}

/// Send `signal` to a run of `args` after `wait`; the exit status.
fn signal_after(args: &[String], signal: &str, wait: Duration) -> std::process::ExitStatus {
    let mut child = command().args(args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().expect("spawn kilc-tune");
    std::thread::sleep(wait);
    // The shell's own `kill` (a procps `kill` binary may be missing on a fresh machine).
    let _ = Command::new("sh").args(["-c", &format!("kill -{signal} {}", child.id())]).status();
    child.wait().unwrap()
}

/// A small deterministic sequence in [0, 1) (no external RNG crate).
fn uniform(seed: u64, k: u64) -> f64 {
    let mut x = seed.wrapping_add(k.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    x ^= x >> 30;
    x = x.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x ^= x >> 27;
    x = x.wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^= x >> 31;
    (x >> 11) as f64 / (1u64 << 53) as f64
}

#[test]
fn signals_at_random_times_leave_the_old_set_or_the_new_set_and_no_temporaries() {
    let fx = fixture();
    let (old_dir, new_dir) = (fx.path("ref-old"), fx.path("ref-new"));
    let learn_into = |dir: &Path, cfg: &str| fx.learn(cfg, &dir.join("F.csv"), Some(&dir.join("P.json")), true);
    // The complete old and new sets, and how long a run takes.
    assert_eq!(run(&learn_into(&old_dir, "a.json")).code, Some(0));
    let t0 = Instant::now();
    assert_eq!(run(&learn_into(&new_dir, "b.json")).code, Some(0));
    let took = t0.elapsed();
    let (old, new) = (snapshot(&old_dir), snapshot(&new_dir));
    assert_ne!(old, new);
    assert_eq!(old.keys().collect::<Vec<_>>(), new.keys().collect::<Vec<_>>(), "the two sets have the same names");
    let mut outcomes = BTreeMap::new();
    let mut failures = Vec::new();
    let rounds = 16;
    for k in 0..rounds {
        let dir = fx.path(&format!("run-{k}"));
        std::fs::create_dir_all(&dir).unwrap();
        for (name, bytes) in &old {
            std::fs::write(dir.join(name), bytes).unwrap();
        }
        // Spread over the whole run, with a bias to its end (where the commit is).
        let u = uniform(20, k);
        let wait = took.mul_f64(0.3 + 0.9 * u.sqrt());
        let signal = if k % 2 == 0 { "TERM" } else { "INT" };
        let status = signal_after(&learn_into(&dir, "b.json"), signal, wait);
        let got = snapshot(&dir);
        let which = if got == old {
            "old"
        } else if got == new {
            "new"
        } else {
            failures.push(format!("[{signal} after {wait:?}] a mixed or partial set: {:?}", temporaries(&dir)));
            "mixed"
        };
        *outcomes.entry(which).or_insert(0) += 1;
        if which == "new" && !status.success() && status.code().is_some_and(|c| c != 128 + 15 && c != 128 + 2) {
            failures.push(format!("[{signal}] unexpected exit status {status:?}"));
        }
    }
    check_all(failures);
    assert!(outcomes.get("old").copied().unwrap_or(0) > 0, "no run was interrupted before its commit: {outcomes:?}");
}

#[test]
fn tune_creates_its_folder_only_when_it_commits() {
    let fx = fixture();
    // The default space on the printer's 1200 samples takes seconds.
    let out = fx.path("never");
    let mut a = fx.tune(&out, false);
    let i = a.iter().position(|x| x == "--space").unwrap();
    a.drain(i..i + 2);
    let status = signal_after(&a, "KILL", Duration::from_millis(700));
    assert!(!status.success(), "tune finished within 0.7 s; the test needs a longer run");
    assert!(!out.exists(), "a killed tune left its --out folder: {:?}", snapshot(&out));
    let status = signal_after(&a, "TERM", Duration::from_millis(700));
    assert!(!status.success(), "tune finished within 0.7 s; the test needs a longer run");
    assert!(!out.exists(), "an interrupted tune left its --out folder");
}

#[test]
fn stale_temporaries_of_dead_processes_are_swept_by_the_next_run() {
    let fx = fixture();
    let dir = fx.path("o");
    std::fs::create_dir_all(&dir).unwrap();
    // A process id that has ended: a child that ran and was reaped.
    let mut child = Command::new("sh").args(["-c", "exit 0"]).spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let alive = std::process::id();
    let stale = [dir.join(format!(".F.csv.{dead}.tmp")), dir.join(format!(".P.json.{dead}.old"))];
    for p in &stale {
        std::fs::write(p, "left by a kill -9").unwrap();
    }
    let live = dir.join(format!(".F.csv.{alive}.tmp"));
    std::fs::write(&live, "a running process's temporary").unwrap();
    let other = dir.join(format!(".other.csv.{dead}.tmp"));
    std::fs::write(&other, "not an output of this command").unwrap();
    let r = run(&fx.learn("a.json", &dir.join("F.csv"), Some(&dir.join("P.json")), false));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    for p in &stale {
        assert!(!p.exists(), "{} was not swept", p.display());
    }
    assert!(live.exists(), "the temporary of a running process was removed");
    assert!(other.exists(), "a temporary of another output name was removed");
}

#[test]
fn killed_with_sigkill_then_rerun_leaves_a_complete_set_and_no_temporaries() {
    let fx = fixture();
    let args = |dir: &Path| fx.learn("b.json", &dir.join("F.csv"), Some(&dir.join("P.json")), true);
    let reference = fx.path("ref");
    let t0 = Instant::now();
    assert_eq!(run(&args(&reference)).code, Some(0));
    let took = t0.elapsed();
    let want = snapshot(&reference);
    for k in 0..6 {
        let dir = fx.path(&format!("k{k}"));
        let _ = signal_after(&args(&dir), "KILL", took.mul_f64(0.4 + 0.7 * uniform(9, k)));
        let r = run(&args(&dir));
        assert_eq!(r.code, Some(0), "rerun after kill {k}: {}", r.stderr);
        assert_eq!(snapshot(&dir), want, "after kill {k} and a rerun");
    }
}
