//! The log evidence with its quadratic term evaluated in double-double from
//! the signals: what `kilc-tune evidence` reports (and `tune` writes into
//! `best.json`).
//!
//! Why: at the printer's extremes (a kernel scale of 1e15 with
//! `gamma` = 4e-10 m^2, the paper's OBF kernel) the quadratic term
//! `Y^T Sigma^-1 Y` is ~1e6 nats and is sensitive to perturbations of the
//! regressor that break its structure. `B = Phi W` has a condition number
//! near 1e13 there: rounding the exact `B` to f64 moves the log evidence by
//! 7e-3 nats, a 1-ulp change of every entry of `Phi` by 3e-3, while a 1-ulp
//! change of the inputs themselves (`r`, `Y`, the kernel factor `W`) moves
//! it by 3e-9. Every f64 representation of `[Phi Y]` or of `B` (the
//! square-root statistics `R`, the product `R W`) carries errors of the
//! first kind, so the f64 square-root path is off by ~1e-2 nats whatever
//! its algorithm (on the printer trial of issue 20, 2.9e-3 nats).
//!
//! The fix: the quadratic term is a minimum,
//! `gamma Y^T Sigma^-1 Y = min_w ||Y - Phi W w||^2 + gamma ||w||^2`, so its
//! value at the f64 square-root path's minimiser `w0` is wrong only to second
//! order in that path's error: `(w0 - w*)^T A (w0 - w*)`. The objective is
//! evaluated in double-double from the signals (`theta = W w0`,
//! `Phi theta = J (Psi theta)` by filtering, the residual and its norm), then
//! improved by one step of iterative refinement (the gradient
//! `W^T Phi^T res - gamma w0` in double-double, `J^T` as the time-reversed
//! filter, the step through the f64 factor) and evaluated again; the smaller
//! value is kept (each is the objective at some `w`, never below the
//! minimum). Three passes over the signals, `O(N n_theta)` each. The log
//! determinant is well conditioned (relative errors of the pivots) and stays
//! the f64 path's. On the trial (N = 1200) this is 2.9e-7 nats from
//! an independent 50-digit evaluation, 2.1e-7 with the TC term added
//! (`cli/tests/obf_exact.rs` checks 4e-6 nats, measured 9.2e-7, on a shorter
//! record against a double-double N-space oracle, where the f64 path misses
//! by 5.9e-3).
//!
//! A measured closed loop is convolved directly (`O(N L)` per pass, `L` the
//! response length); above [`MAX_CONVOLUTION`] multiply-adds per pass the
//! refinement is skipped and the f64 value returned ([`Refined::refined`]
//! says which).
//!
//! `Y = e + J f` is taken as given (f64), as every other path does.
use super::dd::Dd;
use super::{matching, Prepared, PriorFactor, Statistics, TrialSignals};
use crate::basis::Basis;
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::model::ClosedLoop;
use rayon::prelude::*;

/// Samples per parallel task of the double-double passes.
const CHUNK: usize = 4096;

/// Most double-double multiply-adds of one pass of a measured-loop
/// convolution (over all trials) for which the refinement is done.
pub const MAX_CONVOLUTION: u64 = 2_000_000_000;

/// Log evidence of `cfg` with the quadratic term refined on the trials'
/// signals (see the module documentation). `stats` are the statistics of
/// exactly these trials (of a basis that contains the configuration's);
/// `ts` is the sample time (for the nonlinear columns).
pub fn log_evidence(stats: &Statistics, cl: &ClosedLoop, ts: f64, cfg: &KilcConfig, trials: &[TrialSignals]) -> Result<f64> {
    Ok(evaluate(stats, cl, ts, cfg, trials)?.log_evidence)
}

/// The parts of a refined evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    /// Log evidence with the refined quadratic term.
    pub log_evidence: f64,
    /// The f64 square-root path's log evidence ([`super::log_evidence`]).
    pub unrefined: f64,
    /// The refined `Y^T Sigma^-1 Y` (the f64 path's where not refined).
    pub quadratic: f64,
    /// False where the refinement was skipped (a measured loop whose
    /// convolution exceeds [`MAX_CONVOLUTION`]): then `log_evidence` is
    /// `unrefined`.
    pub refined: bool,
}

/// [`log_evidence`] with the unrefined value and the quadratic term.
pub fn evaluate(stats: &Statistics, cl: &ClosedLoop, ts: f64, cfg: &KilcConfig, trials: &[TrialSignals]) -> Result<Refined> {
    if !(cfg.gamma > 0.0 && cfg.gamma.is_finite()) {
        return Err(KilcError::input("gamma", format!("the evidence needs a finite gamma > 0, got {}", cfg.gamma)));
    }
    let stats = matching(stats, cfg)?;
    let basis = cfg.basis();
    let n_total: usize = trials.iter().map(|t| t.y.len()).sum();
    if n_total != stats.n_samples {
        return Err(KilcError::input(
            "data",
            format!("the trials have {n_total} samples, the statistics {}: they must describe the same data", stats.n_samples),
        ));
    }
    for tr in trials {
        basis.check_length(tr.r.len(), "n_ac + n_c")?;
        if tr.r.len() != tr.y.len() {
            return Err(KilcError::input("data", format!("r has {} samples, Y has {}", tr.r.len(), tr.y.len())));
        }
    }
    let prior = PriorFactor::from_config(cfg)?;
    let solved = Prepared::new(&stats).factor(&prior.w, prior.upper_triangular, cfg.gamma)?;
    let unrefined = solved.log_evidence()?;
    if let Some(meas) = cl.measured() {
        let work: u64 = trials.iter().map(|t| (t.y.len() as u64).saturating_mul(meas.sp.len().min(t.y.len()) as u64)).sum();
        if work > MAX_CONVOLUTION {
            let quadratic = solved.factor.residual() / solved.gamma_s;
            return Ok(Refined { log_evidence: unrefined, unrefined, quadratic, refined: false });
        }
    }
    let w = solved.factor.solution();
    if w.iter().any(|v| !v.is_finite()) {
        return Err(KilcError::numerical("evidence", "the factor-space solution is not finite"));
    }
    let objective = |w: &[f64]| -> (Dd, Vec<Vec<Dd>>) {
        let theta = factor_times(&prior.w, w);
        let mut q = Dd::ZERO;
        let mut residuals = Vec::with_capacity(trials.len());
        for tr in trials {
            let res = residual(cl, ts, &basis, &theta, tr);
            q += norm_sq(&res);
            residuals.push(res);
        }
        for &wc in w {
            q += Dd::prod(wc, wc).mul_f64(cfg.gamma);
        }
        (q, residuals)
    };
    let (q0, residuals) = objective(&w);
    // One step of iterative refinement: the gradient
    // g = W^T Phi^T (Y - Phi W w0) - gamma w0 in double-double, the step
    // A^-1 g by the f64 factor (A = T^T T s^2), and the objective at the new
    // point. Both values are the objective at some w, never below its
    // minimum: the smaller is kept.
    let mut g = vec![Dd::ZERO; prior.w.nrows()];
    for (tr, res) in trials.iter().zip(&residuals) {
        for (gi, v) in g.iter_mut().zip(regressor_transpose(cl, ts, &basis, res, &tr.r)) {
            *gi += v;
        }
    }
    let mut step: Vec<f64> = (0..prior.w.ncols())
        .map(|c| {
            let mut s = Dd::prod(w[c], -cfg.gamma);
            for (i, gi) in g.iter().enumerate() {
                s += gi.mul_f64(prior.w[(i, c)]);
            }
            s.to_f64() / (solved.y_scale * solved.y_scale)
        })
        .collect();
    solved.factor.solve_row(&mut step);
    solved.factor.solve_col(&mut step);
    let w1: Vec<f64> = w.iter().zip(&step).map(|(a, b)| a + b).collect();
    let q = if w1.iter().all(|v| v.is_finite()) {
        let (q1, _) = objective(&w1);
        if q1.to_f64() < q0.to_f64() {
            q1
        } else {
            q0
        }
    } else {
        q0
    };
    let quadratic = q.to_f64() / cfg.gamma;
    if !(quadratic.is_finite() && quadratic >= 0.0) {
        return Err(KilcError::numerical("evidence", format!("refined quadratic term {quadratic} is not a finite, non-negative number")));
    }
    let log_evidence = solved.log_evidence_with_quadratic(quadratic)?;
    Ok(Refined { log_evidence, unrefined, quadratic, refined: true })
}

/// `theta = W w` in double-double (`W` and `w` taken as exact).
fn factor_times(w_mat: &faer::Mat<f64>, w: &[f64]) -> Vec<Dd> {
    (0..w_mat.nrows())
        .map(|i| {
            let mut s = Dd::ZERO;
            for (c, &wc) in w.iter().enumerate() {
                s += Dd::prod(w_mat[(i, c)], wc);
            }
            s
        })
        .collect()
}

/// `Y - J Psi theta` of one trial in double-double.
fn residual(cl: &ClosedLoop, ts: f64, basis: &Basis, theta: &[Dd], tr: &TrialSignals) -> Vec<Dd> {
    let u = regressor_input(basis, ts, theta, &tr.r);
    let mut ju = apply_sp_dd(cl, &u);
    for (g, &y) in ju.iter_mut().zip(&tr.y) {
        *g = Dd::new(y) - *g;
    }
    ju
}

/// `||v||^2` in double-double.
fn norm_sq(v: &[Dd]) -> Dd {
    v.par_chunks(CHUNK)
        .map(|c| {
            let mut s = Dd::ZERO;
            for &x in c {
                s += x.square();
            }
            s
        })
        .reduce(|| Dd::ZERO, |a, b| a + b)
}

/// `Phi^T v = Psi^T J^T v` of one trial in double-double, with
/// `J^T v = rev(J rev(v))` (`J` is Toeplitz).
fn regressor_transpose(cl: &ClosedLoop, ts: f64, basis: &Basis, v: &[Dd], r: &[f64]) -> Vec<Dd> {
    let rev: Vec<Dd> = v.iter().rev().copied().collect();
    let mut z = apply_sp_dd(cl, &rev);
    z.reverse();
    let n = r.len();
    let taps: Vec<i64> = basis.fir.map_or(Vec::new(), |l| (-(l.n_ac as i64)..=(l.n_c as i64)).collect());
    let mut out: Vec<Dd> = taps
        .par_iter()
        .map(|&tau| {
            let mut s = Dd::ZERO;
            for (t, zt) in z.iter().enumerate() {
                let src = t as i64 - tau;
                if src >= 0 && (src as usize) < n {
                    s += zt.mul_f64(r[src as usize]);
                }
            }
            s
        })
        .collect();
    for c in &basis.nonlinear {
        let col = c.column(r, ts);
        let mut s = Dd::ZERO;
        for (zt, &x) in z.iter().zip(&col) {
            s += zt.mul_f64(x);
        }
        out.push(s);
    }
    out
}

/// `Psi theta` (the feedforward of `theta` on reference `r`) in double-double.
fn regressor_input(basis: &Basis, ts: f64, theta: &[Dd], r: &[f64]) -> Vec<Dd> {
    let n = r.len();
    let taps: Vec<i64> = basis.fir.map_or(Vec::new(), |l| (-(l.n_ac as i64)..=(l.n_c as i64)).collect());
    let nl: Vec<Vec<f64>> = basis.nonlinear.iter().map(|c| c.column(r, ts)).collect();
    let nf = taps.len();
    let mut u = vec![Dd::ZERO; n];
    u.par_chunks_mut(CHUNK).enumerate().for_each(|(ci, chunk)| {
        let t0 = ci * CHUNK;
        for (k, &tau) in taps.iter().enumerate() {
            let th = theta[k];
            if th.hi == 0.0 {
                continue;
            }
            for (i, ut) in chunk.iter_mut().enumerate() {
                let s = (t0 + i) as i64 - tau;
                if s >= 0 && (s as usize) < n {
                    *ut += th.mul_f64(r[s as usize]);
                }
            }
        }
        for (j, col) in nl.iter().enumerate() {
            let th = theta[nf + j];
            for (i, ut) in chunk.iter_mut().enumerate() {
                *ut += th.mul_f64(col[t0 + i]);
            }
        }
    });
    u
}

/// `J u` in double-double: the closed-loop difference equation (the
/// realisation's f64 coefficients taken as exact), or the convolution with a
/// measured response.
fn apply_sp_dd(cl: &ClosedLoop, u: &[Dd]) -> Vec<Dd> {
    if let Some(meas) = cl.measured() {
        let h = &meas.sp;
        let n = u.len();
        let mut y = vec![Dd::ZERO; n];
        y.par_chunks_mut(CHUNK).enumerate().for_each(|(ci, chunk)| {
            for (i, yt) in chunk.iter_mut().enumerate() {
                let t = ci * CHUNK + i;
                let mut acc = Dd::ZERO;
                for (k, &hk) in h.iter().enumerate().take(t + 1) {
                    acc += u[t - k].mul_f64(hk);
                }
                *yt = acc;
            }
        });
        return y;
    }
    let sp = cl.sp_state_space();
    let nx = sp.n;
    let mut x = vec![Dd::ZERO; nx];
    let mut next = vec![Dd::ZERO; nx];
    let mut y = Vec::with_capacity(u.len());
    for &ut in u {
        let mut out = ut.mul_f64(sp.d);
        for (xj, &cj) in x.iter().zip(&sp.c) {
            out += xj.mul_f64(cj);
        }
        y.push(out);
        for (i, ni) in next.iter_mut().enumerate() {
            let mut s = ut.mul_f64(sp.b[i]);
            for (xj, &aij) in x.iter().zip(&sp.a[i * nx..(i + 1) * nx]) {
                s += xj.mul_f64(aij);
            }
            *ni = s;
        }
        std::mem::swap(&mut x, &mut next);
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::basis::Nonlinear;
    use crate::kernel::{FirLayout, KernelSpec, TcParams};
    use crate::model::Model;

    fn problem() -> (ClosedLoop, Vec<TrialSignals>, KilcConfig) {
        let cl = Model::from_toml_str(include_str!("../../experiments/printer/model.toml"), "printer").unwrap().closed_loop();
        let n = 240;
        let r: Vec<f64> = (0..n).map(|t| (t as f64 / 40.0).sin() * 0.1 + if t > 120 { 0.05 } else { 0.0 }).collect();
        let sr = cl.apply_s(&r);
        let y: Vec<f64> = sr.iter().enumerate().map(|(t, v)| v + 1e-4 * ((t * 7919) % 13) as f64 / 13.0).collect();
        let kernel = KernelSpec::Tc(TcParams { lambda_c: 1e3, beta_c: 0.8, lambda_ac: 1e2, beta_ac: 0.7 });
        let cfg = KilcConfig::new(Some(FirLayout { n_ac: 4, n_c: 6 }), vec![Nonlinear::Coulomb], kernel, 1.0, 1e-6);
        (cl, vec![TrialSignals { r: r.clone(), y: y.clone() }, TrialSignals { r, y: sr }], cfg)
    }

    /// Where the f64 path is accurate (moderate hyperparameters), the refined
    /// value agrees with it; a measured loop (the same impulse response,
    /// convolved) gives the same value; the refined quadratic term is the
    /// objective at a point, so it is not below the f64 path's minimum by
    /// more than rounding.
    #[test]
    fn agrees_with_the_f64_path_where_that_is_accurate() {
        let (cl, trials, cfg) = problem();
        let ts = 1e-3;
        let stats = Statistics::from_trials(&cl, ts, &cfg.basis(), &trials).unwrap();
        let a = evaluate(&stats, &cl, ts, &cfg, &trials).unwrap();
        assert!(a.refined);
        let rel = (a.log_evidence - a.unrefined).abs() / a.unrefined.abs();
        assert!(rel < 1e-10, "refined {} vs f64 {} ({rel:.1e})", a.log_evidence, a.unrefined);
        let n: usize = trials.iter().map(|t| t.y.len()).sum();
        let measured = ClosedLoop::from_impulse_responses(cl.impulse_sp(n), None).unwrap();
        let b = evaluate(&stats, &measured, ts, &cfg, &trials).unwrap();
        let rel = (a.log_evidence - b.log_evidence).abs() / a.log_evidence.abs();
        assert!(rel < 1e-12, "state space {} vs measured {} ({rel:.1e})", a.log_evidence, b.log_evidence);
        // Statistics of other data are refused.
        let other = Statistics::from_trials(&cl, ts, &cfg.basis(), &trials[..1]).unwrap();
        assert!(evaluate(&other, &cl, ts, &cfg, &trials).is_err());
    }
}
