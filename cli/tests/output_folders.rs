//! Output folders hold one run's set, whole (issue 32, classes 2 and 10 to 13).
//!
//! * two tunes into one `--out` at once: the second is refused (the folder is
//!   locked), and the folder never holds a mix of both runs (50 pairs);
//! * a `kill -9` at each rename of a commit (the test hook `KILC_TEST_KILL_AT`
//!   makes the binary kill itself there): the next run restores the previous
//!   set, whole, with no temporaries, whether it writes into the folder or
//!   only reads from it; a full rerun then leaves the new set;
//! * `tune --no-plots` after a tune with plots leaves no `index.md` or PNG of
//!   the earlier run; a file the user put into the folder stays;
//! * an obstacle at a destination name is refused before any work;
//! * a MAT input named as the output is refused and unchanged.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::folder::Folder;
use common::printer;
use common::runner::{check_all, command, run, s, Run};

/// A tune of well under a second: one tiny TC structure, four design points.
const TINY_SPACE: &str = "families = [\"tc\"]\nn_ac = [2]\nn_c = [2]\npoints = 4\nrefine = 1\niterations = 2\nexpand = false\n";

fn fixture() -> Folder {
    let (folder, _) = printer::folder(3);
    folder.file("space.toml", TINY_SPACE);
    folder
}

fn tune_args(fx: &Folder, out: &Path, seed: u64, plots: bool) -> Vec<String> {
    let mut a = vec!["tune".to_string(), "--model".into(), s(&fx.path("model.toml")), "--data".into(), s(&fx.path("trial.csv"))];
    a.extend(["--space".into(), s(&fx.path("space.toml")), "--backend".into(), "cpu".into(), "--quiet".into()]);
    a.extend(["--seed".into(), seed.to_string(), "--out".into(), s(out)]);
    if !plots {
        a.push("--no-plots".into());
    }
    a
}

/// A folder's files: relative path -> contents.
type Set = BTreeMap<PathBuf, Vec<u8>>;

/// Every entry below `dir` ([`common::folder::snapshot_with`]), with the
/// search's wall time blanked ([`without_elapsed`]).
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    common::folder::snapshot_with(dir, &without_elapsed)
}

/// File contents with the wall time of the search (`"elapsed_s": 0.03`) blanked,
/// and the digest line of a pretty-printed file that holds it dropped: what
/// differs between two runs of the same tune.
fn without_elapsed(bytes: Vec<u8>) -> Vec<u8> {
    let Ok(text) = String::from_utf8(bytes.clone()) else { return bytes };
    // The digest of a file holding the time changes with it.
    let text: String = text.lines().filter(|l| !l.trim_start().starts_with("\"digest\":")).collect::<Vec<_>>().join("\n");
    let mut out = String::new();
    let mut rest = text.as_str();
    while let Some(i) = rest.find("\"elapsed_s\":") {
        let (head, tail) = rest.split_at(i + "\"elapsed_s\":".len());
        out.push_str(head);
        let tail = tail.trim_start();
        let end = tail.find(|c: char| !(c.is_ascii_digit() || "+-.eE".contains(c))).unwrap_or(tail.len());
        out.push_str(" _");
        rest = &tail[end..];
    }
    out.push_str(rest);
    out.into_bytes()
}

/// The names in `set`, for messages.
fn names_of(set: &BTreeMap<PathBuf, Vec<u8>>) -> Vec<String> {
    set.keys().map(|p| p.display().to_string()).collect()
}

/// The hidden entries (temporaries, journals) other than the set's list of files.
fn temporaries(dir: &Path) -> Vec<PathBuf> {
    common::folder::hidden(dir).into_iter().filter(|p| p.file_name().is_some_and(|n| n != ".kilc-set")).collect()
}

fn copy_set(from: &Path, to: &Path) {
    let _ = std::fs::remove_dir_all(to);
    std::fs::create_dir_all(to).unwrap();
    for (rel, bytes) in snapshot(from) {
        if bytes == b"<dir>" {
            std::fs::create_dir_all(to.join(rel)).unwrap();
        } else {
            std::fs::copy(from.join(&rel), to.join(&rel)).unwrap();
        }
    }
}

/// Two seeds whose answers differ (so that a mixed folder shows): every output differs.
fn two_sets(fx: &Folder, plots: bool) -> (Set, Set, u64) {
    let a = fx.path("ref-a");
    assert!(run(&tune_args(fx, &a, 1, plots)).success());
    let a_set = snapshot(&a);
    for seed in 2..10 {
        let b = fx.path(&format!("ref-b{seed}"));
        assert!(run(&tune_args(fx, &b, seed, plots)).success());
        let b_set = snapshot(&b);
        if a_set.get(Path::new("candidates.csv")) != b_set.get(Path::new("candidates.csv")) {
            return (a_set, b_set, seed);
        }
    }
    panic!("no seed gave another candidates.csv");
}

#[test]
fn two_tunes_into_one_folder_never_mix() {
    let fx = fixture();
    let (a_set, b_set, seed_b) = two_sets(&fx, false);
    let pairs = 50;
    let mut failures = Vec::new();
    let mut refusals = 0;
    // Pairs in parallel, each pair into its own folder.
    let results: Vec<(PathBuf, Run, Run)> = std::thread::scope(|sc| {
        let handles: Vec<_> = (0..pairs)
            .map(|k| {
                let fx = &fx;
                sc.spawn(move || {
                    let dir = fx.path(&format!("pair-{k}"));
                    let (aa, ba) = (tune_args(fx, &dir, 1, false), tune_args(fx, &dir, seed_b, false));
                    let spawn = |a: &[String]| command().args(a).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
                    let (ca, cb) = if k % 2 == 0 { (spawn(&aa), spawn(&ba)) } else { (spawn(&ba), spawn(&aa)) };
                    let (oa, ob) = (ca.wait_with_output().unwrap(), cb.wait_with_output().unwrap());
                    (dir, Run::from_output(&oa), Run::from_output(&ob))
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (dir, r1, r2) in &results {
        for r in [r1, r2] {
            if r.code == Some(2) && r.stderr.contains("another kilc-tune run") && r.stderr.contains("is writing this output folder") {
                refusals += 1;
            } else if !r.success() {
                failures.push(format!("{}: exit {:?}: {}", dir.display(), r.code, r.stderr.trim()));
            }
        }
        let got = snapshot(dir);
        if got != a_set && got != b_set {
            let mixed: Vec<_> =
                got.iter().filter(|(k, v)| a_set.get(*k) != Some(*v) && b_set.get(*k) != Some(*v)).map(|(k, _)| k).collect();
            failures.push(format!("{}: a mixed set (files of neither run alone: {mixed:?})", dir.display()));
        }
    }
    check_all(failures);
    assert!(refusals > 0, "no pair overlapped: the test did not exercise two writers at once");
}

#[test]
fn a_kill_at_each_rename_is_rolled_back_by_the_next_run() {
    let fx = fixture();
    // The old set with figures, the new one without: the commit installs and removes files.
    let old_dir = fx.path("old");
    assert!(run(&tune_args(&fx, &old_dir, 1, true)).success());
    let old = snapshot(&old_dir);
    let new_dir = fx.path("new");
    assert!(run(&tune_args(&fx, &new_dir, 2, false)).success());
    let new = snapshot(&new_dir);
    assert!(old.keys().any(|k| k.extension().is_some_and(|e| e == "png")), "the old set has figures");
    // Installs of the new set (its list of files included) and removals of the old set's figures.
    let renames = new.len() + old.keys().filter(|k| !new.contains_key(*k)).count();
    let mut failures = Vec::new();
    for k in 0..=renames {
        let dir = fx.path(&format!("k{k}"));
        copy_set(&old_dir, &dir);
        let mut c = command();
        c.args(tune_args(&fx, &dir, 2, false)).env("KILC_TEST_KILL_AT", format!("rename:{k}"));
        let st = c.stdout(Stdio::null()).stderr(Stdio::null()).status().unwrap();
        if st.code().is_some() {
            failures.push(format!("[rename {k}] not killed there: {st:?}"));
            continue;
        }
        // The next run into the folder (here one stopped right after taking
        // the lock) restores the old set; on every other k, a run that only
        // reads from the folder does (and reads the old set).
        if k % 2 == 0 {
            let f = fx.path(&format!("f{k}.csv"));
            let post = dir.join("posterior.json");
            let r = run(&["apply", "--posterior", &s(&post), "--reference", &s(&fx.path("trial.csv")), "--out", &s(&f)].map(String::from));
            if !r.success() {
                failures.push(format!("[rename {k}] a reader of the killed folder failed: {}", r.stderr.trim()));
            }
        } else {
            let mut c = command();
            c.args(tune_args(&fx, &dir, 2, false)).env("KILC_TEST_KILL_AT", "locked");
            let _ = c.stdout(Stdio::null()).stderr(Stdio::null()).status().unwrap();
        }
        if snapshot(&dir) != old {
            let diff: Vec<_> = snapshot(&dir).into_iter().filter(|(p, v)| old.get(p) != Some(v)).map(|(p, _)| p).collect();
            let gone: Vec<_> = old.keys().filter(|p| !dir.join(p).exists()).collect();
            failures.push(format!("[rename {k}] not the old set after recovery: differs {diff:?}, missing {gone:?}"));
        }
        let r = run(&tune_args(&fx, &dir, 2, false));
        if !r.success() || snapshot(&dir) != new || !temporaries(&dir).is_empty() {
            failures.push(format!("[rename {k}] the rerun did not leave the new set alone: {}", r.stderr.trim()));
        }
    }
    check_all(failures);
}

#[test]
fn no_plots_after_plots_leaves_one_set_and_the_users_files() {
    let fx = fixture();
    let dir = fx.path("out");
    assert!(run(&tune_args(&fx, &dir, 1, true)).success());
    assert!(dir.join("index.md").is_file(), "the run with plots wrote index.md");
    std::fs::write(dir.join("notes.txt"), "mine").unwrap();
    let r = run(&tune_args(&fx, &dir, 1, false));
    assert!(r.success(), "{}", r.stderr);
    let names: Vec<String> = snapshot(&dir).into_keys().map(|p| p.display().to_string()).collect();
    let stale: Vec<&String> = names.iter().filter(|n| n.ends_with(".png") || n.as_str() == "index.md").collect();
    assert!(stale.is_empty(), "figures of the earlier run remain: {stale:?}");
    assert_eq!(std::fs::read_to_string(dir.join("notes.txt")).unwrap(), "mine", "the user's file changed");
    let fresh = fx.path("fresh");
    assert!(run(&tune_args(&fx, &fresh, 1, false)).success());
    let mut want = snapshot(&fresh);
    want.insert(PathBuf::from("notes.txt"), b"mine".to_vec());
    let got = snapshot(&dir);
    let differ: Vec<_> = got.iter().filter(|(k, v)| want.get(*k) != Some(*v)).map(|(k, _)| k).collect();
    assert!(got == want, "the folder is not the set of the last run and the user's file: {differ:?}; {:?}", names_of(&got));
}

#[test]
fn an_obstacle_at_a_destination_is_refused_before_the_work() {
    let fx = fixture();
    let mut failures = Vec::new();
    // A name of the previous set (a figure) and a fixed name, each as a folder and a FIFO.
    for (i, (name, kind)) in
        [("index.md", "folder"), ("impulse_response.png", "fifo"), ("best.json", "folder"), ("region.json", "fifo")].into_iter().enumerate()
    {
        let dir = fx.path(&format!("o{i}"));
        assert!(run(&tune_args(&fx, &dir, 1, true)).success());
        std::fs::remove_file(dir.join(name)).unwrap();
        if kind == "folder" {
            std::fs::create_dir(dir.join(name)).unwrap();
        } else {
            assert!(std::process::Command::new("mkfifo").arg(dir.join(name)).status().unwrap().success());
        }
        let before = snapshot(&dir);
        // Not quiet, backend auto: its line ("backend auto: ...") comes after the checks and before
        // the work, so a refusal before the work is the only line on stderr.
        let mut a = tune_args(&fx, &dir, 2, true);
        a.retain(|x| x != "--quiet");
        for x in a.iter_mut().filter(|x| *x == "cpu") {
            *x = "auto".into();
        }
        let r = run(&a);
        let lines: Vec<&str> = r.stderr.lines().filter(|l| !l.trim().is_empty()).collect();
        if r.code != Some(2) || lines.len() != 1 || !lines[0].contains(name) {
            failures.push(format!("[{kind} at {name}] want one error line before the work, got {:?}: {}", r.code, r.stderr.trim()));
        }
        if snapshot(&dir) != before {
            failures.push(format!("[{kind} at {name}] the folder changed"));
        }
    }
    check_all(failures);
}

#[test]
fn a_mat_input_named_as_the_output_is_refused() {
    let fx = fixture();
    let trial = printer::bare_trial(3, None);
    let mat = kilc::data::mat_write::column_vectors(&[("r", &trial.r), ("e", &trial.e), ("f", &trial.f)]);
    let run_mat = fx.file("run.mat", &mat);
    let refm = fx.file("ref.mat", kilc::data::mat_write::column_vectors(&[("r", &trial.r)]));
    std::fs::hard_link(&run_mat, fx.path("alias.mat")).unwrap();
    fx.file("a.json", printer::TC_CONFIG);
    let learn = |data: &Path, out: &Path| {
        vec![
            "learn".to_string(),
            "--model".into(),
            s(&fx.path("model.toml")),
            "--data".into(),
            s(data),
            "--config".into(),
            s(&fx.path("a.json")),
            "--out".into(),
            s(out),
            "--posterior".into(),
            s(&fx.path("P.json")),
            "--no-plots".into(),
        ]
    };
    assert!(run(&learn(&fx.path("trial.csv"), &fx.path("F.csv"))).success());
    let mut failures = Vec::new();
    let before = snapshot(fx.dir.path());
    let apply = |reference: &Path, out: &Path| {
        vec!["apply".to_string(), "--posterior".into(), s(&fx.path("P.json")), "--reference".into(), s(reference), "--out".into(), s(out)]
    };
    let cases = [
        ("learn --data run.mat --out run.mat", learn(&run_mat, &run_mat)),
        ("learn --data run.mat --out a hard link of it", learn(&run_mat, &fx.path("alias.mat"))),
        ("learn --data run.mat --out ./sub/../run.mat", learn(&run_mat, &fx.path("sub/../run.mat"))),
        ("apply --reference ref.mat --out ref.mat", apply(&refm, &refm)),
    ];
    std::fs::create_dir_all(fx.path("sub")).unwrap();
    for (case, args) in cases {
        let r = run(&args);
        if r.code != Some(2) || !r.stderr.contains("is also an input") {
            failures.push(format!("[{case}] not refused: {:?} {}", r.code, r.stderr.trim()));
        }
    }
    let mut after = snapshot(fx.dir.path());
    after.remove(Path::new("sub"));
    if after != before {
        failures.push("an input changed".into());
    }
    check_all(failures);
}
