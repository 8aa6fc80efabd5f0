//! `inspect`: closed-loop poles, stability and impulse responses of a model file.
use crate::error::Result;
use crate::model::LoopModel;
use serde_json::json;
use std::path::{Path, PathBuf};

/// What `inspect` reports about a model file.
#[derive(Debug, Clone)]
pub struct Inspection {
    /// The model file.
    pub path: PathBuf,
    /// Sample time \[s\].
    pub sample_time: f64,
    /// Whether every closed-loop pole lies strictly inside the unit disk.
    pub stable: bool,
    /// Closed-loop poles `[re, im]` (none for a measured closed loop).
    pub poles: Vec<[f64; 2]>,
    /// The first samples of the impulse response of `SP`.
    pub impulse_sp: Vec<f64>,
    /// The first samples of the impulse response of `S`, where the model gives it.
    pub impulse_s: Option<Vec<f64>>,
    /// For a measured closed loop: samples of `SP` and of `S` in the file.
    pub measured: Option<(usize, Option<usize>)>,
}

/// Inspect the model file at `path` with `samples` impulse-response samples.
pub fn inspect(path: &Path, samples: usize) -> Result<Inspection> {
    if samples > crate::limits::MAX_SAMPLES {
        return Err(crate::KilcError::input(
            "--samples",
            format!("{samples} is more than the limit of {} samples", crate::limits::MAX_SAMPLES),
        ));
    }
    let model = LoopModel::load(path)?;
    let cl = model.closed_loop().map_err(|e| e.at(&path.display().to_string()))?;
    Ok(Inspection {
        path: path.to_path_buf(),
        sample_time: model.sample_time(),
        stable: cl.is_stable(),
        poles: cl.poles().iter().map(|p| [p.re, p.im]).collect(),
        impulse_sp: cl.impulse_sp(samples),
        impulse_s: cl.try_impulse_s(samples),
        measured: cl.measured().map(|m| (m.sp.len(), m.s.as_ref().map(|s| s.len()))),
    })
}

impl Inspection {
    /// The JSON report (`inspect --json`).
    pub fn to_json(&self) -> serde_json::Value {
        let mut v = json!({
            "stable": self.stable,
            "closed_loop_poles": self.poles,
            "impulse_sp": self.impulse_sp,
            "impulse_s": self.impulse_s,
        });
        if let Some((n_sp, n_s)) = self.measured {
            v["source"] = json!("measured impulse responses");
            v["sp_samples"] = json!(n_sp);
            v["s_samples"] = json!(n_s);
            v["note"] = json!("a measured (finite) impulse response has no poles and is stable; samples beyond the file are zero");
        } else {
            v["source"] = json!("plant and controller");
        }
        v
    }

    /// The text report: sample time, stability and one line per pole.
    pub fn summary(&self) -> String {
        if let Some((n_sp, n_s)) = self.measured {
            let s_text = n_s.map_or("S not given".to_string(), |n| format!("S: {n} samples"));
            return format!(
                "model {}: sample time {} s, closed loop given as measured impulse responses (SP: {n_sp} samples, {s_text}; zero beyond); no poles to report",
                self.path.display(),
                self.sample_time,
            );
        }
        let mut text = format!(
            "model {}: sample time {} s, closed loop {}",
            self.path.display(),
            self.sample_time,
            if self.stable { "stable" } else { "UNSTABLE" }
        );
        for p in &self.poles {
            text.push_str(&format!("\n  pole {:+.6} {:+.6}j  |p| = {:.6}", p[0], p[1], (p[0] * p[0] + p[1] * p[1]).sqrt()));
        }
        text
    }
}
