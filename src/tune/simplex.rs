//! A derivative-free check of the answer: Nelder–Mead on the log evidence's
//! values in the template's coordinates (points clamped into the box). The
//! gradient-based polish ends where its gradients or its finite-difference
//! Hessians stop being trusted (a stiff ridge at extreme scale ratios, where
//! the gradient's rounding is large and the Newton step fails its line
//! search); the values alone still rank points there, and the simplex walks
//! along the ridge.
use super::candidate::{Candidate, Template};
use super::refine::Refinement;

/// Most evaluations of one simplex run.
pub const MAX_EVALUATIONS: usize = 400;
/// Initial edge of the simplex (coordinates).
const EDGE: f64 = 0.2;
/// The run stops when the simplex's values span less than this (nats).
const SPREAD: f64 = 1e-6;

/// Nelder–Mead from `r` in its template; the better of the start and the
/// simplex's best, with the evaluations added. Gradient and Hessian fields
/// are left for the caller's polish (the gradient is `r`'s where nothing moved).
pub fn nelder_mead(t: &Template, r: &Refinement, value_at: super::refine::ValueFn<'_>) -> Refinement {
    let free: Vec<usize> = (0..t.params.len()).filter(|&i| t.params[i].hi != t.params[i].lo).collect();
    let n = free.len();
    if n == 0 {
        return r.clone();
    }
    let mut evaluations = 0usize;
    let value = |y: &[f64], evals: &mut usize| -> (Vec<f64>, f64, f64) {
        let mut x = r.candidate.x.clone();
        for (k, &i) in free.iter().enumerate() {
            x[i] = y[k];
        }
        let x = t.clamp(&x);
        *evals += 1;
        match value_at(&x) {
            Ok((score, gamma)) if score.is_finite() => (x, score, gamma),
            _ => (x, f64::NEG_INFINITY, f64::NAN),
        }
    };
    let y0: Vec<f64> = free.iter().map(|&i| r.candidate.x[i]).collect();
    // Vertices: (free coordinates, full point, value, gamma); maximising.
    let mut simplex: Vec<(Vec<f64>, Vec<f64>, f64, f64)> = vec![(y0.clone(), r.candidate.x.clone(), r.score, r.gamma)];
    for k in 0..n {
        let mut y = y0.clone();
        // Step inward where the start is on the upper bound.
        let p = &t.params[free[k]];
        y[k] += if y[k] + EDGE > p.lo.max(p.hi) { -EDGE } else { EDGE };
        let (x, v, g) = value(&y, &mut evaluations);
        simplex.push((y, x, v, g));
    }
    while evaluations < MAX_EVALUATIONS {
        simplex.sort_by(|a, b| b.2.total_cmp(&a.2));
        let (best, worst) = (simplex[0].2, simplex[n].2);
        if best - worst < SPREAD {
            break;
        }
        let centroid: Vec<f64> = (0..n).map(|k| simplex[..n].iter().map(|v| v.0[k]).sum::<f64>() / n as f64).collect();
        let along = |a: f64| -> Vec<f64> { (0..n).map(|k| centroid[k] + a * (simplex[n].0[k] - centroid[k])).collect() };
        let reflected = along(-1.0);
        let (xr, vr, gr) = value(&reflected, &mut evaluations);
        if vr > best {
            let expanded = along(-2.0);
            let (xe, ve, ge) = value(&expanded, &mut evaluations);
            simplex[n] = if ve > vr { (expanded, xe, ve, ge) } else { (reflected, xr, vr, gr) };
        } else if vr > simplex[n - 1].2 {
            simplex[n] = (reflected, xr, vr, gr);
        } else {
            let contracted = if vr > worst { along(-0.5) } else { along(0.5) };
            let (xc, vc, gc) = value(&contracted, &mut evaluations);
            if vc > worst.max(vr) {
                simplex[n] = (contracted, xc, vc, gc);
            } else {
                // Shrink toward the best vertex.
                let top = simplex[0].0.clone();
                for v in simplex.iter_mut().skip(1) {
                    let y: Vec<f64> = (0..n).map(|k| top[k] + 0.5 * (v.0[k] - top[k])).collect();
                    let (x, val, g) = value(&y, &mut evaluations);
                    *v = (y, x, val, g);
                }
            }
        }
    }
    simplex.sort_by(|a, b| b.2.total_cmp(&a.2));
    let (_, x, v, g) = simplex.swap_remove(0);
    let mut out = r.clone();
    out.evaluations = evaluations;
    if v > r.score {
        out.candidate = Candidate { x, ..r.candidate.clone() };
        out.score = v;
        out.gamma = g;
        out.hessian_pd = None;
    }
    out
}
