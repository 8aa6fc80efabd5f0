//! Which figures each job writes, and its `index.md`.
//!
//! Figures are staged in the job's [`OutputSet`] and land with its other
//! outputs; they are computed from numbers the command already has and never
//! change them.
use crate::error::Result;
use crate::evidence::Posterior;
use crate::experiment::MethodRun;
use crate::io::OutputSet;
use crate::kernel::coords::Transform;
use crate::report::{self, Landscape, Series, DEFAULT_SIZE};
use crate::tune::candidate::Stage;
use crate::tune::landscape::{axis_label, axis_value};
use crate::tune::TuneResult;
use std::path::Path;

/// Figures written so far and the key numbers, for `index.md`.
#[derive(Debug, Default)]
pub struct Index {
    entries: Vec<(String, String)>,
    numbers: Vec<(String, String)>,
}

impl Index {
    /// Stage a figure and list it.
    pub fn figure(&mut self, outputs: &mut OutputSet, dir: &Path, file: &str, line: &str, png: crate::Result<Vec<u8>>) -> Result<()> {
        let bytes = png?;
        outputs.write(&dir.join(file), &bytes)?;
        self.entries.push((file.to_string(), line.to_string()));
        Ok(())
    }
    /// Add a key number.
    pub fn number(&mut self, name: &str, value: String) {
        self.numbers.push((name.to_string(), value));
    }
    /// Stage `index.md` as `name` in `dir`.
    pub fn finish(&self, outputs: &mut OutputSet, dir: &Path, name: &str) -> Result<()> {
        outputs.write(&dir.join(name), report::index_md(&self.entries, &self.numbers).as_bytes())?;
        Ok(())
    }
}

/// The learned impulse response of a posterior (skipped without FIR taps).
pub fn impulse(
    index: &mut Index,
    outputs: &mut OutputSet,
    dir: &Path,
    file: &str,
    post_theta: &[f64],
    post_std: &[f64],
    cfg: &crate::config::KilcConfig,
) -> Result<()> {
    let Some(layout) = cfg.fir() else { return Ok(()) };
    let nf = layout.n_taps();
    let nl: Vec<(String, f64, f64)> =
        cfg.nonlinear.iter().enumerate().map(|(j, n)| (n.name().to_string(), post_theta[nf + j], post_std[nf + j])).collect();
    let png = report::impulse_response_png(DEFAULT_SIZE, layout.n_ac, layout.n_c, post_theta, post_std, &nl);
    index.figure(outputs, dir, file, "posterior mean of the FIR taps with a +-2 std band; nonlinear coefficients in the table", png)
}

/// Whether `v` lies within the range of the increasing axis values `axis`.
fn within(axis: &[f64], v: f64) -> bool {
    matches!((axis.first(), axis.last()), (Some(&a), Some(&b)) if v >= a.min(b) && v <= a.max(b))
}

/// Landscape and ranking figures of a tuning run.
pub fn tuning(index: &mut Index, outputs: &mut OutputSet, dir: &Path, res: &TuneResult) -> Result<()> {
    let Some(best) = res.ranked.first() else { return Ok(()) };
    let t = &res.templates[best.candidate.template];
    let gamma = res.best.gamma;
    if let Some(sl) = &res.landscape {
        let ix = t.params.iter().position(|p| p.name == sl.x_name).unwrap_or(0);
        let iy = t.params.iter().position(|p| p.name == sl.y_name).unwrap_or(0);
        let grid: Vec<(f64, f64)> = res
            .ranked
            .iter()
            .filter(|r| r.candidate.template == best.candidate.template && r.candidate.stage == Stage::Grid)
            .map(|r| (axis_value(t, &r.candidate.x, ix, gamma), axis_value(t, &r.candidate.x, iy, gamma)))
            .filter(|&(x, y)| within(&sl.xs, x) && within(&sl.ys, y))
            .collect();
        let opt = (axis_value(t, &best.candidate.x, ix, gamma), axis_value(t, &best.candidate.x, iy, gamma));
        let (xl, yl) = (axis_label(t, ix), axis_label(t, iy));
        // A family's reference point is in natural values: moved onto the axes.
        let onto = |i: usize, v: f64| if t.params[i].transform == Transform::Logit { 1.0 - v } else { v };
        let paper = t.kernel.family_impl().reference_point(&sl.x_name, &sl.y_name).map(|(x, y, l)| (onto(ix, x), onto(iy, y), l));
        let l = Landscape {
            x_name: &xl,
            y_name: &yl,
            xs: &sl.xs,
            ys: &sl.ys,
            values: &sl.values,
            log_x: sl.log_x,
            log_y: sl.log_y,
            grid_points: &grid,
            optimum: Some(opt),
            reference_point: paper,
        };
        let line = format!(
            "log evidence of the winning family ({}) over {} and {} through the optimum, in a window of about 8 Laplace standard deviations around it (clipped to the search box); circles: batch points inside it, cross: refined optimum",
            t.family, sl.x_name, sl.y_name
        );
        index.figure(outputs, dir, "evidence_landscape.png", &line, report::evidence_landscape_png(DEFAULT_SIZE, &l))?;
    }
    let mut bars: Vec<(String, f64)> = Vec::new();
    for r in &res.ranked {
        let Ok(e) = &r.outcome else { continue };
        let tt = &res.templates[r.candidate.template];
        let label = format!("{} ({}, {})", tt.family, tt.layout.n_ac, tt.layout.n_c);
        if !bars.iter().any(|(l, _)| *l == label) {
            bars.push((label, e.score));
        }
    }
    bars.truncate(12);
    index.figure(
        outputs,
        dir,
        "family_ranking.png",
        "best log evidence per family and structure (n_ac, n_c), relative to the best",
        report::family_ranking_png(DEFAULT_SIZE, &bars),
    )?;
    if let Some(m) = &res.structure_map {
        let point = |&(n_ac, n_c): &(usize, usize), value: f64| value.is_finite().then_some(report::MapPoint { n_ac, n_c, value });
        let screened: Vec<report::MapPoint> = m.screened.iter().filter_map(|(k, &v)| point(k, v)).collect();
        let profiled: Vec<report::MapPoint> = m.profiled.iter().filter_map(|(k, v)| point(k, v.0)).collect();
        let limit = m.screened.keys().chain(m.profiled.keys()).map(|(a, c)| a + c).max().unwrap_or(1);
        if let (Some(answer), false) = (m.answer, profiled.is_empty()) {
            let line = format!(
                "the evidence over the FIR structures (n_ac, n_c): squares screened at fixed hyperparameters ({} structures on {} lines), circles refined at each structure ({}), the cross the answer; the diagonal is the order limit",
                screened.len(),
                m.lines,
                profiled.len()
            );
            index.figure(
                outputs,
                dir,
                "structure_map.png",
                &line,
                report::structure_map_png(DEFAULT_SIZE, &screened, &profiled, answer, limit),
            )?;
        }
    }
    index.number("best family", format!("{} (n_ac {}, n_c {})", t.family, t.layout.n_ac, t.layout.n_c));
    for w in res.best.diagnostics.iter().flat_map(|d| &d.warnings) {
        index.number("warning", w.clone());
    }
    index.number("log evidence", format!("{:.6}", res.best.log_evidence.unwrap_or(f64::NAN)));
    index.number("gamma", format!("{:.4e}", gamma));
    index.number("candidates evaluated", res.evaluations.to_string());
    Ok(())
}

/// Prediction check of the last trial.
pub fn prediction(
    index: &mut Index,
    outputs: &mut OutputSet,
    dir: &Path,
    file: &str,
    ts: f64,
    e: &[f64],
    pred: &[f64],
    std: &[f64],
) -> Result<()> {
    let t: Vec<f64> = (0..e.len()).map(|i| i as f64 * ts).collect();
    index.figure(
        outputs,
        dir,
        file,
        "recorded error of the last trial and the error predicted for the next trial, Y - Phi theta*, with +-2 std",
        report::prediction_check_png(DEFAULT_SIZE, &t, e, pred, std),
    )
}

/// Figures of a simulated experiment.
pub fn experiment(
    index: &mut Index,
    outputs: &mut OutputSet,
    dir: &Path,
    ts: f64,
    reference: &[f64],
    runs: &[MethodRun],
    floor: f64,
) -> Result<()> {
    let t: Vec<f64> = (0..reference.len()).map(|i| i as f64 * ts).collect();
    let series: Vec<Series> = runs
        .iter()
        .filter_map(|r| {
            r.logs.last().map(|l| Series {
                name: format!("{} (trial {})", r.name, r.logs.len()),
                error: l.e.clone(),
                feedforward: l.f.clone(),
            })
        })
        .collect();
    index.figure(
        outputs,
        dir,
        "time_domain.png",
        "error and feedforward of the last trial of each method over time",
        report::time_domain_png(DEFAULT_SIZE, &t, reference, &series),
    )?;
    let conv: Vec<(String, Vec<f64>, Vec<f64>)> = runs.iter().map(|r| (r.name.clone(), r.rmse.clone(), r.max_abs_error.clone())).collect();
    index.figure(
        outputs,
        dir,
        "convergence.png",
        "RMSE and max abs error per trial, with the measurement floor",
        report::convergence_png(DEFAULT_SIZE, &conv, Some(floor)),
    )?;
    if let Some(best) = runs.iter().min_by(|a, b| a.final_rmse.total_cmp(&b.final_rmse)) {
        let mut sig = Vec::new();
        if let (Some(first), Some(last)) = (best.logs.first(), best.logs.last()) {
            sig.push(("before learning (trial 1)".to_string(), first.e.clone()));
            sig.push((format!("{} trial {}", best.name, best.logs.len()), last.e.clone()));
        }
        for r in runs.iter().filter(|r| r.name != best.name) {
            if let Some(l) = r.logs.last() {
                sig.push((format!("{} trial {}", r.name, r.logs.len()), l.e.clone()));
            }
        }
        index.figure(
            outputs,
            dir,
            "spectra.png",
            "amplitude spectrum of the error before and after learning",
            report::spectra_png(DEFAULT_SIZE, ts, &sig),
        )?;
    }
    for r in runs {
        index.number(
            &format!("{} final RMSE", r.name),
            format!("{:.4} mm (trial 1: {:.4} mm)", r.final_rmse * 1e3, r.rmse.first().copied().unwrap_or(f64::NAN) * 1e3),
        );
    }
    Ok(())
}

/// Figures of `learn`.
pub fn learned(
    index: &mut Index,
    outputs: &mut OutputSet,
    dir: &Path,
    prefix: &str,
    ts: f64,
    post: &Posterior,
    e: &[f64],
    pred: &[f64],
    std: &[f64],
) -> Result<()> {
    impulse(index, outputs, dir, &format!("{prefix}impulse_response.png"), &post.theta, &post.theta_std, &post.config)?;
    prediction(index, outputs, dir, &format!("{prefix}prediction_check.png"), ts, e, pred, std)?;
    let sig = vec![("recorded error (last trial)".to_string(), e.to_vec()), ("predicted next-trial error".to_string(), pred.to_vec())];
    index.figure(
        outputs,
        dir,
        &format!("{prefix}spectra.png"),
        "amplitude spectrum of the recorded and the predicted error",
        report::spectra_png(DEFAULT_SIZE, ts, &sig),
    )?;
    Ok(())
}

/// The errors of the task-flexibility study on the new reference (`transfer.png`).
pub fn transfer(
    index: &mut Index,
    outputs: &mut OutputSet,
    dir: &Path,
    ts: f64,
    reference: &[f64],
    runs: &[crate::experiment::transfer::TransferRun],
) -> Result<()> {
    let t: Vec<f64> = (0..reference.len()).map(|i| i as f64 * ts).collect();
    let series: Vec<Series> = runs
        .iter()
        .map(|r| Series {
            name: format!("{} (RMSE {:.3} mm)", r.name, r.rmse * 1e3),
            error: r.error.clone(),
            feedforward: r.feedforward.clone(),
        })
        .collect();
    index.figure(
        outputs,
        dir,
        "transfer.png",
        "new reference, no new trials: error and feedforward of each method with the feedforward learned on the original reference",
        report::time_domain_png(DEFAULT_SIZE, &t, reference, &series),
    )?;
    // The same for the basis methods alone, on a scale where they can be told apart.
    let basis: Vec<Series> = runs.iter().zip(series).filter(|(r, _)| r.posterior.is_some()).map(|(_, s)| s).collect();
    if basis.is_empty() {
        return Ok(());
    }
    index.figure(
        outputs,
        dir,
        "transfer_basis.png",
        "new reference, no new trials: the basis methods (ILCBF, KILC) alone, on their own scale",
        report::time_domain_png(DEFAULT_SIZE, &t, reference, &basis),
    )
}
