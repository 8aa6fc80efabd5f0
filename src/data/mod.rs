//! Trial logs: `r`, `e`, `f` required; `t`, `y`, `u` optional.
//!
//! * `csv`: CSV with a header row (a UTF-8 byte-order mark and CRLF line
//!   ends are accepted; decimal commas, non-numeric cells, NaN and inf are
//!   errors naming the line and column; unknown columns are ignored with a
//!   warning).
//! * `mat`: level-5 MAT files (MATLAB's default `save`), variables as row or
//!   column vectors, or `N x k` matrices of `k` trials.
//! * `columns`: the mapping from a log's own names and units to kilc's
//!   (`--columns r=pos_ref*1e-6,...` or a model file's `[data]` table).
//! * `timebase`: the check of a log's time column against the model's sample time.
internal! { mod columns; }
internal! { mod csv; }
internal! { mod mat; }
internal! { mod mat_write; }
internal! { mod timebase; }

pub use self::csv::{read_table, read_table_with, Table};
/// Kept for the search-space messages (`tune::space`); the one definition is [`crate::text::one_line`].
pub(crate) use crate::text::one_line;
pub use columns::ColumnMap;

use crate::error::{KilcError, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// One recorded trial.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// Where it came from (file name), for messages.
    pub origin: String,
    /// Reference.
    pub r: Vec<f64>,
    /// Measured tracking error.
    pub e: Vec<f64>,
    /// Feedforward applied during the trial.
    pub f: Vec<f64>,
    /// Optional time column.
    pub t: Option<Vec<f64>>,
    /// Optional measured output.
    pub y: Option<Vec<f64>>,
    /// Optional plant input.
    pub u: Option<Vec<f64>>,
    /// Warnings raised while reading (unknown columns).
    pub warnings: Vec<String>,
}

/// The columns every trial log has.
const REQUIRED: [&str; 3] = ["r", "e", "f"];

impl Trial {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.r.len()
    }

    /// True for a trial without samples (never produced by the reader).
    pub fn is_empty(&self) -> bool {
        self.r.is_empty()
    }

    /// Read a trial CSV file (kilc's column names).
    pub fn load(path: &Path) -> Result<Trial> {
        let text = crate::io::read_text_limited(path, crate::limits::MAX_DATA_BYTES)?;
        Self::from_csv_str(&text, &path.display().to_string())
    }

    /// Parse trial CSV text with kilc's column names; `origin` names the file in errors.
    pub fn from_csv_str(text: &str, origin: &str) -> Result<Trial> {
        let log = csv::read_log(text, origin, &ColumnMap::new(), &REQUIRED, &columns::NAMES)?;
        let mut trials = trials_from_log(log, None)?;
        trials.pop().ok_or_else(|| KilcError::input(origin, "no trial"))
    }

    /// Write this trial as CSV (`t, r, e, f` and `y`, `u` where present; no `t`
    /// column for a trial without time stamps).
    pub fn to_csv(&self) -> String {
        let mut out = String::new();
        let mut names = if self.t.is_some() { vec!["t", "r", "e", "f"] } else { vec!["r", "e", "f"] };
        if self.y.is_some() {
            names.push("y");
        }
        if self.u.is_some() {
            names.push("u");
        }
        out.push_str(&names.join(","));
        out.push('\n');
        for i in 0..self.len() {
            let mut row: Vec<String> = self.t.as_ref().map(|t| fmt(t[i])).into_iter().collect();
            row.extend([fmt(self.r[i]), fmt(self.e[i]), fmt(self.f[i])]);
            if let Some(y) = &self.y {
                row.push(fmt(y[i]));
            }
            if let Some(u) = &self.u {
                row.push(fmt(u[i]));
            }
            out.push_str(&row.join(","));
            out.push('\n');
        }
        out
    }
}

/// Shortest round-trip representation of a float (kept here for the tables
/// that write data; the one definition is [`crate::text::fmt`]).
pub use crate::text::fmt;

/// How logs are read: the column mapping and the sample time to check `t` against.
#[derive(Debug, Clone, Default)]
pub struct ReadOptions {
    /// kilc's names to the file's (with scales).
    pub columns: ColumnMap,
    /// The model's sample time; `None` skips the check of `t`.
    pub sample_time: Option<f64>,
}

/// One of kilc's signals as read from a file: `n` samples of `k` trials, column-major.
#[derive(Debug, Clone)]
pub(crate) struct Signal {
    /// How messages name it (`column 'pos_ref' (r)`, `variable 'e'`).
    pub label: String,
    /// Samples per trial.
    pub n: usize,
    /// Trials (1 for a vector).
    pub k: usize,
    /// The values, trial after trial.
    pub data: Vec<f64>,
}

/// kilc's signals found in one file, before they are checked against each other.
#[derive(Debug, Clone)]
pub(crate) struct Log {
    /// The file, for messages.
    pub origin: String,
    /// By kilc's name.
    pub signals: BTreeMap<&'static str, Signal>,
    /// For CSV, the line of each row.
    pub lines: Option<Vec<u64>>,
    /// Warnings raised while reading.
    pub warnings: Vec<String>,
}

/// Apply `scale` to every value; the index of the first that is then not finite.
pub(crate) fn apply_scale(data: &mut [f64], scale: columns::Scale) -> Option<usize> {
    if scale == columns::Scale::None {
        return None;
    }
    for v in data.iter_mut() {
        *v = scale.apply(*v);
    }
    data.iter().position(|v| !v.is_finite() || v.abs() > crate::limits::MAX_MAGNITUDE)
}

/// True for a path that names a MAT file (extension `.mat`, any case).
pub fn is_mat_path(path: &Path) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mat"))
}

fn read_log(path: &Path, columns: &ColumnMap, required: &[&str], wanted: &[&'static str]) -> Result<Log> {
    let origin = path.display().to_string();
    if is_mat_path(path) {
        let bytes = crate::io::read_bytes_limited(path, crate::limits::MAX_DATA_BYTES)?;
        mat::read_log(&bytes, &origin, columns, required, wanted)
    } else {
        csv::read_log(&crate::io::read_text_limited(path, crate::limits::MAX_DATA_BYTES)?, &origin, columns, required, wanted)
    }
}

/// The trials of a CSV (one trial) or MAT file (one per column of its `N x k` matrices).
pub fn read_trials(path: &Path, opts: &ReadOptions) -> Result<Vec<Trial>> {
    trials_from_log(read_log(path, &opts.columns, &REQUIRED, &columns::NAMES)?, opts.sample_time)
}

/// The trials of MAT file contents already in memory (`origin` names them in errors).
pub fn read_mat_trials(bytes: &[u8], origin: &str, opts: &ReadOptions) -> Result<Vec<Trial>> {
    trials_from_log(mat::read_log(bytes, origin, &opts.columns, &REQUIRED, &columns::NAMES)?, opts.sample_time)
}

/// The reference `r` of a CSV or MAT file (other columns ignored; `t` checked when present).
pub fn read_reference(path: &Path, opts: &ReadOptions) -> Result<Vec<f64>> {
    let log = read_log(path, &opts.columns, &["r"], &["r", "t"])?;
    let origin = log.origin.clone();
    let mut parts = split(&log, opts.sample_time)?;
    if parts.len() != 1 {
        let label = log.signals.get("r").map_or(String::new(), |s| s.label.clone());
        return Err(KilcError::input(format!("{origin}: {label}"), format!("holds {} references (columns); give one", parts.len())));
    }
    let (mut signals, _) = parts.remove(0);
    signals.remove("r").ok_or_else(|| KilcError::input(&origin, "missing required column 'r'"))
}

/// Check a log's signals against each other (and `t` against `sample_time`) and split it into trials.
pub(crate) fn trials_from_log(log: Log, sample_time: Option<f64>) -> Result<Vec<Trial>> {
    let parts = split(&log, sample_time)?;
    let k = parts.len();
    let mut trials = Vec::with_capacity(k);
    for (j, (mut s, warnings)) in parts.into_iter().enumerate() {
        let mut need =
            |name: &str| s.remove(name).ok_or_else(|| KilcError::input(&log.origin, format!("missing required column '{name}'")));
        let (r, e, f) = (need("r")?, need("e")?, need("f")?);
        trials.push(Trial {
            origin: if k == 1 { log.origin.clone() } else { format!("{} (trial {} of {k})", log.origin, j + 1) },
            r,
            e,
            f,
            t: s.remove("t"),
            y: s.remove("y"),
            u: s.remove("u"),
            warnings,
        });
    }
    Ok(trials)
}

/// The signals of each trial of a log with that trial's warnings (the file's
/// own warnings, and a shared clock's, with the first trial only).
fn split(log: &Log, sample_time: Option<f64>) -> Result<Vec<(BTreeMap<&'static str, Vec<f64>>, Vec<String>)>> {
    let origin = &log.origin;
    // Lengths are compared with the first of r, e, f, t, y, u there.
    let first =
        columns::NAMES.iter().find_map(|n| log.signals.get(n)).ok_or_else(|| KilcError::input(origin, "missing required column 'r'"))?;
    let (n, first_label) = (first.n, first.label.clone());
    let (mut k, mut k_label) = (1usize, first_label.clone());
    for s in columns::NAMES.iter().filter_map(|n| log.signals.get(n)) {
        if s.n != n {
            return Err(KilcError::input(
                format!("{origin}: {}", s.label),
                format!("lengths differ: {} samples, {first_label} has {n}", s.n),
            ));
        }
        if s.k != 1 && k != 1 && s.k != k {
            return Err(KilcError::input(format!("{origin}: {}", s.label), format!("holds {} trials (columns), {k_label} holds {k}", s.k)));
        }
        if s.k != 1 && k == 1 {
            (k, k_label) = (s.k, s.label.clone());
        }
    }
    let mut out = Vec::with_capacity(k);
    for j in 0..k {
        let signals: BTreeMap<&'static str, Vec<f64>> = log
            .signals
            .iter()
            .map(|(name, s)| (*name, if s.k == 1 { s.data.clone() } else { s.data[j * n..(j + 1) * n].to_vec() }))
            .collect();
        let mut warnings = if j == 0 { log.warnings.clone() } else { Vec::new() };
        if let (Some(t), Some(ts), Some(sig)) = (signals.get("t"), sample_time, log.signals.get("t")) {
            // A time vector shared by all trials is checked (and warns) once.
            if sig.k != 1 || j == 0 {
                let of_trial = if sig.k == 1 { String::new() } else { format!(", trial {}", j + 1) };
                match timebase::check(t, ts) {
                    Ok(timebase::Verdict::Match) => {}
                    Ok(timebase::Verdict::Jitter(w)) => warnings.push(format!("{origin}: {}{of_trial}: {w}", sig.label)),
                    Err(m) => {
                        let at = match (&log.lines, m.whole_file) {
                            (Some(lines), false) => format!("{origin}:{}", lines[m.at + 1]),
                            _ => origin.clone(),
                        };
                        return Err(KilcError::input(format!("{at}: {}{of_trial}", sig.label), m.message));
                    }
                }
            }
        }
        out.push((signals, warnings));
    }
    Ok(out)
}
