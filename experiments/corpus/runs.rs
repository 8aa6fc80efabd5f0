//! One tune per child process, recorded as JSON lines; the reference run.
use crate::common_corpus::{answer, tune_space, DataSet};
use kilc::corpus::CorpusCase;
use kilc::tune::space::SearchSpace;
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::io::Write;
use std::path::Path;

/// One recorded tune.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Record {
    /// Case index.
    pub case: u64,
    /// `seed:S` or `reference`.
    pub run: String,
    /// Samples per trial.
    pub n: usize,
    /// Trials.
    pub trials: usize,
    /// Kernel family label of the answer (empty on error).
    pub family: String,
    /// `[n_ac, n_c]` of the answer.
    pub structure: [usize; 2],
    /// Log evidence of the answer.
    pub log_evidence: Option<f64>,
    /// Evidence evaluations.
    pub evaluations: usize,
    /// Wall time of the tune [s] (child process, idle-machine dependent).
    pub seconds: f64,
    /// Peak resident set of the child process [MB] (getrusage; 0 where unavailable).
    pub peak_rss_mb: f64,
    /// User plus system CPU seconds of the child process (getrusage; absent in older records).
    #[serde(default)]
    pub cpu_seconds: Option<f64>,
    /// Starts reaching the answer (the stopping rule's statistic).
    pub starts: usize,
    /// The tuner's warnings.
    pub warnings: Vec<String>,
    /// The error, when the tune failed.
    pub error: Option<String>,
    /// The search space file of the tune (`--space`); absent: the default space.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub space: Option<String>,
}

fn data_set(c: &CorpusCase) -> DataSet {
    DataSet { name: "corpus case", model: c.model.clone(), signals: c.signals.clone() }
}

/// The seeds' search space: the file `path` (`--space`), or the default.
pub fn seed_space(path: Option<&str>) -> Result<SearchSpace, String> {
    match path {
        None => Ok(SearchSpace::default()),
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| format!("--space {p}: {e}"))?;
            SearchSpace::from_toml_str(&text, p).map_err(|e| e.to_string())
        }
    }
}

/// THE REFERENCE RUN of a case (issue 31) for the seeds' space `space`. For
/// now: one tune with ten times its design (`points`, seed 0); the report
/// pools it with every seed's answer and takes the best. The lead redirects
/// this function to the full structure map once it lands.
pub fn reference_run(c: &CorpusCase, space: SearchSpace) -> kilc::Result<kilc::tune::TuneResult> {
    tune_space(&data_set(c), &SearchSpace { points: 10 * space.points, ..space }, 0)
}

/// Peak resident set [MB] and user plus system CPU seconds of this process.
fn usage() -> (f64, Option<f64>) {
    // SAFETY: getrusage writes into the zeroed struct we own.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return (0.0, None);
    }
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    // ru_maxrss is in kilobytes on Linux.
    (u.ru_maxrss as f64 / 1024.0, Some(secs(u.ru_utime) + secs(u.ru_stime)))
}

/// The child: tune case `case` for `run` in the space of file `space_file`
/// (`None`: the default space), print one JSON line.
pub fn one(case: u64, run: &str, space_file: Option<&str>) -> Result<(), String> {
    let c = kilc::corpus::case(case).map_err(|e| e.to_string())?;
    let space = seed_space(space_file)?;
    let start = std::time::Instant::now();
    let res = match run {
        "reference" => reference_run(&c, space),
        s => {
            let seed: u64 =
                s.strip_prefix("seed:").and_then(|v| v.parse().ok()).ok_or(format!("--run {s}: expected seed:S or reference"))?;
            tune_space(&data_set(&c), &space, seed)
        }
    };
    let seconds = start.elapsed().as_secs_f64();
    let mut rec = Record {
        case,
        run: run.to_string(),
        n: c.n(),
        trials: c.trials.len(),
        family: String::new(),
        structure: [0, 0],
        log_evidence: None,
        evaluations: 0,
        seconds,
        peak_rss_mb: 0.0,
        cpu_seconds: None,
        starts: 0,
        warnings: Vec::new(),
        error: None,
        space: space_file.map(String::from),
    };
    match res {
        Ok(r) => {
            let (family, s, lp) = answer(&r);
            rec.family = family;
            rec.structure = s;
            rec.log_evidence = Some(lp);
            rec.evaluations = r.evaluations;
            if let Some(d) = r.best.diagnostics.as_ref() {
                rec.starts = d.starts_reaching_answer;
                rec.warnings = d.warnings.clone();
            }
        }
        Err(e) => rec.error = Some(e.to_string()),
    }
    (rec.peak_rss_mb, rec.cpu_seconds) = usage();
    println!("{}", serde_json::to_string(&rec).map_err(|e| e.to_string())?);
    Ok(())
}

/// The records of a runs file (missing file: none; unreadable lines are skipped with a message).
pub fn load(path: &Path) -> Vec<Record> {
    let Ok(text) = std::fs::read_to_string(path) else { return Vec::new() };
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .filter_map(|l| match serde_json::from_str::<Record>(l) {
            Ok(r) => Some(r),
            Err(e) => {
                eprintln!("{}: skipping a line: {e}", path.display());
                None
            }
        })
        .collect()
}

/// Run every (case, run) not yet in the runs file, one child at a time, appending
/// each record; `space_file` (`--space`) replaces the default space of every run.
pub fn run_all(cases: &[u64], seeds: &[u64], reference: bool, path: &Path, space_file: Option<&str>) -> Result<(), String> {
    // A bad space file fails here, before any child runs.
    seed_space(space_file)?;
    // Runs of another space in the same file are not this space's runs.
    let done: HashSet<(u64, String)> =
        load(path).into_iter().filter(|r| r.space.as_deref() == space_file).map(|r| (r.case, r.run)).collect();
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut kinds: Vec<String> = seeds.iter().map(|s| format!("seed:{s}")).collect();
    if reference {
        kinds.push("reference".into());
    }
    for &case in cases {
        for run in &kinds {
            if done.contains(&(case, run.clone())) {
                continue;
            }
            eprintln!("case {case} {run} ...");
            let mut child = std::process::Command::new(&exe);
            child.args(["one", "--case", &case.to_string(), "--run", run]);
            if let Some(f) = space_file {
                child.args(["--space", f]);
            }
            let out = child.stderr(std::process::Stdio::inherit()).output().map_err(|e| e.to_string())?;
            let text = String::from_utf8_lossy(&out.stdout);
            let line = match text.lines().rev().find(|l| l.starts_with('{')) {
                Some(l) => l.to_string(),
                None => {
                    let rec = Record {
                        case,
                        run: run.clone(),
                        n: 0,
                        trials: 0,
                        family: String::new(),
                        structure: [0, 0],
                        log_evidence: None,
                        evaluations: 0,
                        seconds: 0.0,
                        peak_rss_mb: 0.0,
                        cpu_seconds: None,
                        starts: 0,
                        warnings: Vec::new(),
                        error: Some(format!("child process failed ({})", out.status)),
                        space: space_file.map(String::from),
                    };
                    serde_json::to_string(&rec).map_err(|e| e.to_string())?
                }
            };
            eprintln!("  {line}");
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
            }
            let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(|e| format!("{}: {e}", path.display()))?;
            writeln!(f, "{line}").map_err(|e| e.to_string())?;
        }
    }
    Ok(())
}
