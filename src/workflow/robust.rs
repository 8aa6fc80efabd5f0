//! `robust`: convergence of the learning update over a set of plants.
use super::inputs::{self, DataFiles};
use crate::config::KilcConfig;
use crate::error::Result;
use crate::io::OutputSet;
use crate::model::{ClosedLoop, LoopModel};
use crate::robust::{PlantSet, RecordedTrial, RobustReport, Update};
use std::path::Path;

/// What `robust` is asked to do.
#[derive(Debug, Clone, Copy)]
pub struct RobustJob<'a> {
    /// Model file the update learns with.
    pub model: &'a Path,
    /// Configuration JSON of the update.
    pub config: &'a Path,
    /// The recorded trials (a cycle of references when several).
    pub data: DataFiles<'a>,
    /// Plant set file (TOML).
    pub set: &'a Path,
    /// Folder for `robust.json` and `robust.png`, if any.
    pub out: Option<&'a Path>,
}

/// The update of `cfg` learned from `recorded` on the model's closed loop `cl`,
/// assessed on every member of `set` (`model_origin` names the model in messages).
/// The CLI's `robust` and the Python package's `robust` both end here.
pub fn assess(
    model: &LoopModel,
    cl: &ClosedLoop,
    cfg: &KilcConfig,
    recorded: &[RecordedTrial],
    set: &PlantSet,
    model_origin: &str,
) -> Result<RobustReport> {
    set.check_delays(recorded.iter().map(|t| t.r.len()).min().unwrap_or(0))?;
    let update = Update::new(cl, model.sample_time(), cfg, recorded)?;
    crate::robust::assess_set(&update, set, model, model_origin)
}

/// Read the inputs, assess the set and write `robust.json` and `robust.png` when asked.
pub fn robust(job: &RobustJob) -> Result<RobustReport> {
    let (model, cl) = inputs::load_stable(job.model)?;
    let cfg = KilcConfig::load(job.config)?;
    let set = PlantSet::load(job.set)?;
    let trials = inputs::load_trials(&job.data, job.model, &model, &cl, &cfg, job.config)?;
    // The same recording twice doubles its weight: said (the same file twice is refused).
    super::warm::warn_repeated_trials(&trials, super::say::Say::ALL);
    set.check_delays(trials.iter().map(|(t, _)| t.len()).min().unwrap_or(0))?;
    let recorded: Vec<RecordedTrial> =
        trials.iter().map(|(t, _)| RecordedTrial { r: t.r.clone(), e: t.e.clone(), f: t.f.clone() }).collect();
    // Checked, locked and its names checked before the work.
    let outputs = match job.out {
        Some(dir) => {
            let mut set = OutputSet::for_folder(dir)?;
            set.expect(&dir.join("robust.json"))?;
            set.expect(&dir.join("robust.png"))?;
            Some(set)
        }
        None => None,
    };
    let rep = assess(&model, &cl, &cfg, &recorded, &set, &job.model.display().to_string())?;
    if let (Some(dir), Some(outputs)) = (job.out, outputs) {
        write_outputs(outputs, dir, &rep)?;
    }
    Ok(rep)
}

/// `robust.json` and, when some member has a stable closed loop, `robust.png` in `dir`.
fn write_outputs(mut outputs: OutputSet, dir: &Path, rep: &RobustReport) -> Result<()> {
    outputs.write(&dir.join("robust.json"), inputs::json_text(rep, true)?.as_bytes())?;
    #[cfg(feature = "plots")]
    robust_figure(&mut outputs, dir, rep)?;
    #[cfg(not(feature = "plots"))]
    super::no_figures("robust.png");
    outputs.commit()
}

/// `robust.png`: spectral radius and `sigma_max` of the stable members.
#[cfg(feature = "plots")]
fn robust_figure(outputs: &mut OutputSet, dir: &Path, rep: &RobustReport) -> Result<()> {
    use crate::robust::MemberReport;
    let stable: Vec<&MemberReport> = rep.members.iter().filter(|m| m.spectral_radius.is_some() && m.sigma_max.is_some()).collect();
    // x: the plant gain, one series per (delay, model), when that names every member once; else the member's place in the set.
    let mut groups: Vec<crate::report::RobustSeries> = Vec::new();
    for m in &stable {
        let key = format!("delay {}{}", m.delay, m.model.as_ref().map_or(String::new(), |o| format!(", {o}")));
        let pt = (m.plant_gain.unwrap_or(1.0), m.spectral_radius.unwrap_or(0.0), m.sigma_max.unwrap_or(1.0));
        match groups.iter_mut().find(|g| g.0 == key) {
            Some(g) => g.1.push(pt),
            None => groups.push((key, vec![pt])),
        }
    }
    let unique = groups.iter().all(|g| {
        let mut x: Vec<f64> = g.1.iter().map(|p| p.0).collect();
        x.sort_by(f64::total_cmp);
        x.windows(2).all(|w| w[0] != w[1])
    });
    let (series, x_desc) = if unique {
        for g in &mut groups {
            g.1.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        (groups, "plant gain (x model; 1 where a member has none)")
    } else {
        let pts = rep.members.iter().enumerate().filter_map(|(i, m)| Some(((i + 1) as f64, m.spectral_radius?, m.sigma_max?))).collect();
        (vec![("members".to_string(), pts)], "member (order of the set file)")
    };
    if stable.is_empty() {
        eprintln!("warning: no member has a stable closed loop; robust.png is not written");
    } else {
        outputs.write(&dir.join("robust.png"), &crate::report::robust_png(crate::report::DEFAULT_SIZE, &series, x_desc)?)?;
    }
    Ok(())
}

/// The text table of `robust` without `--json`: one row per member and the verdict.
pub fn table(rep: &RobustReport) -> String {
    let num = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
    let mut lines = vec![format!(
        "{:<28} {:>10} {:>12} {:>9} {:>9} {:>14}",
        "member", "spec.rad.", "sigma_max", "converges", "monotonic", "e10/e1 (pred.)"
    )];
    for m in &rep.members {
        lines.push(format!(
            "{:<28} {:>10} {:>12} {:>9} {:>9} {:>14}{}",
            m.name,
            num(m.spectral_radius),
            num(m.sigma_max),
            m.converges,
            m.monotonic,
            num(m.error_ratio_10),
            if m.stable_loop { "" } else { "  (closed loop unstable)" }
        ));
    }
    lines.push(format!("all converge: {}; all monotonic: {}", rep.all_converge, rep.all_monotonic));
    lines.join("\n")
}
