//! A tune's earlier answers: the warm start (`--start`) and the stored
//! statistics of earlier trials (`--accumulate`).
use super::inputs::LoadedTrial;
use super::say::Say;
use crate::config::KilcConfig;
use crate::data::Trial;
use crate::error::{KilcError, Result};
use crate::model::ClosedLoop;
use crate::posterior_file::{DataIdentity, PosteriorFile};
use crate::stats_file::StatisticsFile;
use crate::tune::space::SearchSpace;
use std::path::Path;

/// A start configuration: a posterior file's configuration or a configuration JSON (best.json).
pub fn load_start(path: &Path) -> Result<KilcConfig> {
    let text = crate::io::read_text(path)?;
    let origin = path.display().to_string();
    let is_posterior = serde_json::from_str::<serde_json::Value>(&text)
        .ok()
        .and_then(|v| v.get("format").and_then(|f| f.as_str()).map(|f| f == crate::posterior_file::FORMAT))
        .unwrap_or(false);
    let cfg = if is_posterior { PosteriorFile::from_json_str(&text, &origin)?.config } else { KilcConfig::from_json_str(&text, &origin)? };
    if !(cfg.gamma > 0.0) {
        return Err(KilcError::input(format!("{origin}: gamma"), "a warm start needs gamma > 0 (the tuner works in ratios to gamma)"));
    }
    Ok(cfg)
}

/// Warn when the start configuration's structure is not one the space lists (its kernel then seeds the space's structures).
pub fn check_start_structure(start: &KilcConfig, path: &Path, space: &SearchSpace, say: Say) {
    let (a, c) = (start.n_ac.unwrap_or(0), start.n_c.unwrap_or(0));
    if start.fir().is_some() && !(space.n_ac().contains(&a) && space.n_c().contains(&c)) {
        say.warn(&format!(
            "{}: the --start configuration has n_ac = {a}, n_c = {c}, a structure the search space does not list (n_ac {:?}, n_c {:?}); its kernel seeds the space's structures instead",
            path.display(),
            space.n_ac(),
            space.n_c()
        ));
    }
}

/// A digest of a trial's samples (`r`, `e`, `f`, exact bits): equal digests are the same recording.
pub fn trial_digest(t: &Trial) -> String {
    let len = t.len() as f64;
    let bytes = t.r.iter().chain(&t.e).chain(&t.f).chain([&len]).flat_map(|v| v.to_bits().to_le_bytes());
    format!("{:016x}", crate::text::fnv1a(bytes))
}

/// The first samples of the impulse response of `SP` (identifies the model in a statistics file).
pub fn sp_head(cl: &ClosedLoop) -> Vec<f64> {
    cl.apply_sp(&(0..crate::stats_file::SP_HEAD).map(|k| if k == 0 { 1.0 } else { 0.0 }).collect::<Vec<_>>())
}

/// Read the stored statistics of `path` for a tune of `space` (whose largest
/// structure is `full`) on the model `cl`: refused unless they are of the same
/// model and basis; a new trial equal to a stored one is a warning.
pub fn load_accumulated(
    path: &Path,
    cl: &ClosedLoop,
    sample_time: f64,
    full: &KilcConfig,
    space: &SearchSpace,
    trials: &[LoadedTrial],
    say: Say,
) -> Result<StatisticsFile> {
    let origin = path.display().to_string();
    let file = StatisticsFile::load(path)?;
    file.check_model(sample_time, &sp_head(cl)).map_err(|e| e.at(&origin))?;
    if file.basis() != full.basis() {
        // Name the field that differs.
        let (fb, sb) = (file.basis(), full.basis());
        let what = if fb.nonlinear != sb.nonlinear {
            "nonlinear"
        } else if fb.fir.map(|l| l.n_ac) != sb.fir.map(|l| l.n_ac) {
            "n_ac"
        } else {
            "n_c"
        };
        return Err(KilcError::input(
            format!("{origin}: {what}"),
            format!(
                "the statistics are of n_ac = {}, n_c = {}, nonlinear {:?}; the search space's largest structure is n_ac = {}, n_c = {}, nonlinear {:?}",
                file.n_ac,
                file.n_c,
                file.nonlinear,
                space.max_n_ac(),
                space.max_n_c(),
                space.nonlinear.union()
            ),
        ));
    }
    // The same recording added again counts twice (N doubles) without new information.
    for (t, _) in trials {
        let d = trial_digest(t);
        let same = match file.trial_digests.iter().position(|s| *s == d) {
            Some(k) => Some(k),
            None if file.trial_digests.is_empty() => {
                file.files.iter().zip(&file.samples_per_trial).position(|(f, &n)| *f == t.origin && n == t.len())
            }
            None => None,
        };
        if let Some(k) = same {
            say.warn(&format!(
                "{}: its samples equal those of stored trial {} ({}) of {origin}; the statistics now count that recording twice",
                t.origin,
                k + 1,
                file.files.get(k).map_or("file not recorded", String::as_str)
            ));
        }
    }
    Ok(file)
}

/// Warn about a trial given twice among the new trials.
pub fn warn_repeated_trials(trials: &[LoadedTrial], say: Say) {
    for (i, (t, _)) in trials.iter().enumerate() {
        if let Some(j) = trials[..i].iter().position(|(u, _)| trial_digest(u) == trial_digest(t)) {
            say.warn(&format!(
                "{}: its samples equal those of {} (given twice?); the statistics count that recording twice",
                t.origin, trials[j].0.origin
            ));
        }
    }
}

/// The identity of the stored trials followed by the new ones.
pub fn combined_identity(stored: Option<&StatisticsFile>, new: DataIdentity) -> DataIdentity {
    let Some(file) = stored else { return new };
    DataIdentity {
        trials: new.trials + file.samples_per_trial.len(),
        samples: new.samples + file.n_samples,
        samples_per_trial: file.samples_per_trial.iter().chain(&new.samples_per_trial).copied().collect(),
        files: file.files.iter().chain(&new.files).cloned().collect(),
    }
}

/// The digests a new statistics file records: the stored ones and the new trials',
/// or none where the stored file has none (it was written before digests were kept).
pub fn combined_digests(stored: Option<&StatisticsFile>, trials: &[LoadedTrial]) -> Option<Vec<String>> {
    if stored.is_some_and(|f| f.trial_digests.is_empty()) {
        return None;
    }
    let stored_digests = stored.map_or(&[][..], |f| &f.trial_digests[..]);
    Some(stored_digests.iter().cloned().chain(trials.iter().map(|(t, _)| trial_digest(t))).collect())
}
