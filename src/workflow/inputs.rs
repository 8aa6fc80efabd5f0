//! Reading a job's inputs: a stable model, trial logs with their column
//! mapping, and the data `Y = e + J f` of each trial.
use crate::config::KilcConfig;
use crate::data::{fmt, ColumnMap, ReadOptions, Trial};
use crate::error::{KilcError, Result};
use crate::evidence::{Statistics, TrialSignals};
use crate::model::{ClosedLoop, LoopModel};
use crate::posterior_file::DataIdentity;
use std::path::{Path, PathBuf};

/// The `--data` files of a job and its `--columns` mapping.
#[derive(Debug, Clone, Copy)]
pub struct DataFiles<'a> {
    /// Trial logs (CSV or MAT), in order.
    pub paths: &'a [PathBuf],
    /// The `--columns` mapping (`r=pos_ref*1e-6,...`), if given.
    pub columns: Option<&'a str>,
}

/// A recorded trial and its data for the evidence.
pub type LoadedTrial = (Trial, TrialSignals);

/// A model file of either kind and its closed loop, refused unless stable.
pub fn load_stable(path: &Path) -> Result<(LoopModel, ClosedLoop)> {
    let model = LoopModel::load(path)?;
    let cl = model.closed_loop().map_err(|e| e.at(&path.display().to_string()))?;
    cl.ensure_stable(&path.display().to_string())?;
    Ok((model, cl))
}

/// How to read the logs: the model file's `[data]` mapping, overridden by
/// `columns`, and the model's sample time for the check of `t`.
pub fn read_options(model_path: &Path, sample_time: f64, columns: Option<&str>) -> Result<ReadOptions> {
    let mut map = ColumnMap::from_model_file(model_path)?;
    if let Some(text) = columns {
        map = map.overridden_by(&ColumnMap::parse_cli(text)?);
    }
    Ok(ReadOptions { columns: map, sample_time: Some(sample_time) })
}

/// Read trial files (CSV, or MAT with one or several trials each) and form
/// `Y = e + J f` for each trial. The readers' warnings go to stderr; each
/// trial must be long enough for `cfg`'s basis (`config_path` names it in the
/// message), and the references must excite the system.
pub fn load_trials(
    data: &DataFiles,
    model_path: &Path,
    model: &LoopModel,
    cl: &ClosedLoop,
    cfg: &KilcConfig,
    config_path: &Path,
) -> Result<Vec<LoadedTrial>> {
    let opts = read_options(model_path, model.sample_time(), data.columns)?;
    let paths = data.paths;
    // The same file twice doubles the evidence and makes two identical folds: refused.
    let ids: Vec<crate::output::InputFile> = paths.iter().map(|p| crate::output::InputFile::new(p)).collect();
    for (i, p) in paths.iter().enumerate() {
        if let Some(j) = ids[..i].iter().position(|id| id.is(p)) {
            return Err(KilcError::input(
                p.display().to_string(),
                format!("is given twice with --data (also as {}); give each trial once", paths[j].display()),
            ));
        }
    }
    let mut trials = Vec::with_capacity(paths.len());
    for p in paths {
        trials.extend(crate::data::read_trials(p, &opts)?);
        if trials.len() > crate::limits::MAX_DATA_TRIALS {
            return Err(KilcError::input(
                p.display().to_string(),
                format!("more than the limit of {} trials in all --data files", crate::limits::MAX_DATA_TRIALS),
            ));
        }
    }
    // A delay of the loop at least as long as a trial leaves J = 0 there: nothing to learn.
    let longest = trials.iter().map(Trial::len).max().unwrap_or(0);
    let first = cl.impulse_sp(longest).iter().position(|v| *v != 0.0);
    for t in &trials {
        if first.is_none_or(|k| k >= t.len()) {
            return Err(KilcError::input(
                &t.origin,
                format!(
                    "the loop's impulse response (S P of {}) is zero over this trial's {} samples (its delay is at least the record), so J = 0 and nothing can be learned",
                    model_path.display(),
                    t.len()
                ),
            ));
        }
    }
    let mut out = Vec::with_capacity(trials.len());
    for trial in trials {
        for w in &trial.warnings {
            eprintln!("warning: {w}");
        }
        cfg.basis().check_length(
            trial.len(),
            &format!("{}: n_ac + n_c (data {} has {} samples)", config_path.display(), trial.origin, trial.len()),
        )?;
        let sig = crate::pipeline::trial_signals(cl, &trial.r, &trial.e, &trial.f);
        out.push((trial, sig));
    }
    let names: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
    crate::pipeline::check_excitation(out.iter().map(|(t, _)| &t.r[..]), &names)?;
    Ok(out)
}

/// The last of the trials (whose reference the feedforward is for).
pub fn last_trial(trials: &[LoadedTrial]) -> Result<&LoadedTrial> {
    trials.last().ok_or_else(|| KilcError::input("--data", "no --data given"))
}

/// The data of the trials for the evidence, in order.
pub fn signals(trials: &[LoadedTrial]) -> Vec<TrialSignals> {
    trials.iter().map(|(_, s)| s.clone()).collect()
}

/// The square-root statistics of the trials for `cfg`'s basis (CPU).
pub fn statistics(model: &LoopModel, cl: &ClosedLoop, cfg: &KilcConfig, trials: &[LoadedTrial]) -> Result<Statistics> {
    Statistics::from_trials(cl, model.sample_time(), &cfg.basis(), &signals(trials))
}

/// The identity of the data a posterior is learned from (one file entry per
/// trial: `log.mat (trial 2 of 3)` for a MAT file of several).
pub fn data_identity(trials: &[LoadedTrial]) -> DataIdentity {
    let lens: Vec<usize> = trials.iter().map(|(t, _)| t.len()).collect();
    DataIdentity {
        trials: lens.len(),
        samples: lens.iter().sum(),
        samples_per_trial: lens,
        files: trials.iter().map(|(t, _)| t.origin.clone()).collect(),
    }
}

/// The feedforward CSV of `tune` and `learn`: columns `f, f_std`.
pub fn feedforward_csv(f: &[f64], f_std: &[f64]) -> String {
    let mut csv = String::from("f,f_std\n");
    for (a, b) in f.iter().zip(f_std) {
        csv.push_str(&format!("{},{}\n", fmt(*a), fmt(*b)));
    }
    csv
}

/// The feedforward CSV of `apply` and of the transfer study: columns `r, f, f_std`.
pub fn reference_feedforward_csv(r: &[f64], f: &[f64], f_std: &[f64]) -> String {
    let mut csv = String::from("r,f,f_std\n");
    for ((a, b), c) in r.iter().zip(f).zip(f_std) {
        csv.push_str(&format!("{},{},{}\n", fmt(*a), fmt(*b), fmt(*c)));
    }
    csv
}

pub use crate::io::json_text;
