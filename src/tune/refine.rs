//! Stage 2: refinement of one candidate to a stationary point of the log evidence.
//!
//! L-BFGS (argmin, More-Thuente line search) on the negative log evidence in
//! the template's coordinates, inside its box (points outside are clamped and
//! pay a quadratic penalty). Cost and gradient at a point share one
//! factorisation (the cost computes both; the gradient call reads the cache).
//! Every evaluation is recorded, so a failed line search keeps the best point
//! it reached. Then projected Newton steps with the Hessian from central
//! differences of the analytic gradient polish the optimum until the gradient
//! over the free coordinates (those not held at a bound) is negligible.
use super::candidate::{Candidate, Stage, Template};
use super::gradient::HessianFn;
use argmin::core::{CostFunction, Error as ArgminError, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use faer::Mat;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

/// Weight of the squared distance outside the box that the L-BFGS cost adds
/// (the box is kept by penalty, and points are clamped before they are scored).
const PENALTY: f64 = 1e3;
/// Newton iterations of the polish.
const NEWTON_STEPS: usize = 8;
/// Floors of the curvatures (fractions of the largest) of the polish's steps, tried in turn.
const NEWTON_DAMPING: [f64; 4] = [1e-8, 1e-5, 1e-3, 1e-1];
/// L-BFGS runs at most (each from the best point of the last).
pub const RESTARTS: usize = 4;
/// Gain (nats) of a predicted Newton step below which the polish stops at a maximum.
const PREDICTED_GAIN: f64 = 1e-5;
/// Gain (nats) of a predicted quasi-Newton step below which [`quasi_newton`] stops: the
/// structures they compare differ by more, and the rounding noise of a
/// gradient formed directly (OBF, sums) alone predicts about 1e-4 at the
/// printer's conditioning.
const STEP_GAIN: f64 = 1e-3;
/// An L-BFGS run stops once its best score has not risen by more than
/// [`STALL_NATS`] over this many evaluations (without it, a converged run
/// spent its remaining iterations on gains near 1e-9 nats: 150 of a
/// TC-only refinement's 220 evaluations on the printer).
const STALL_EVALS: usize = 12;
/// See [`STALL_EVALS`].
const STALL_NATS: f64 = 1e-6;
/// Relative gradient norm (free coordinates) at or below which a stalled run
/// counts as converged and is not restarted.
const STALL_GRADIENT: f64 = 1e-6;
/// Gradient norm (free coordinates) below which the polish stops.
const GRAD_TOL: f64 = 1e-7;

/// The result of one refinement.
#[derive(Debug, Clone)]
pub struct Refinement {
    /// The refined point (inside the box).
    pub candidate: Candidate,
    /// The search's score there (the log evidence unless the space sets
    /// another criterion: [`crate::evidence::bank::Objective`]).
    pub score: f64,
    /// Noise variance there (user units).
    pub gamma: f64,
    /// Gradient of the score there.
    pub gradient: Vec<f64>,
    /// Norm of the gradient over the free coordinates (not held at a bound).
    pub free_gradient_norm: f64,
    /// Whether the negative Hessian over the free coordinates was positive definite at the end.
    pub hessian_pd: Option<bool>,
    /// Evidence evaluations made.
    pub evaluations: usize,
}

#[cfg(test)]
impl Refinement {
    /// A refinement of template 0 at no point with only a score (unit tests of rules over scores).
    pub(crate) fn scored(score: f64) -> Self {
        Refinement {
            candidate: Candidate { template: 0, x: vec![], stage: Stage::Answer },
            score,
            gamma: 1.0,
            gradient: vec![],
            free_gradient_norm: 0.0,
            hessian_pd: None,
            evaluations: 0,
        }
    }
}

/// A point with its value and gradient: (x, value, gradient).
type Point = (Vec<f64>, f64, Vec<f64>);
/// The best point of a run: (x, log evidence, gradient, noise variance in user units).
type Best = (Vec<f64>, f64, Vec<f64>, f64);

/// Log evidence, noise variance (user units) and gradient at a point of a
/// template's coordinates: the CPU's [`evaluate_point`] or a backend's batch
/// ([`super::batch::Batcher`]).
pub type PointFn<'a> = &'a (dyn Fn(&[f64]) -> crate::error::Result<(f64, f64, Vec<f64>)> + Sync);

/// The negative log evidence of one template as an argmin problem.
struct Problem<'a> {
    point: PointFn<'a>,
    template: &'a Template,
    /// Evaluations made (kept by the caller, so that an aborted run still counts).
    count: &'a AtomicUsize,
    /// Evaluations allowed: past them, the run stops (keeping its best point).
    cap: usize,
    /// This run's best score and the evaluation count when it last rose by
    /// more than [`STALL_NATS`].
    stall: Mutex<(f64, usize)>,
    /// Set when this run ended by stalling (the refinement then restarts only
    /// where the gradient is not negligible: [`STALL_GRADIENT`]).
    stalled: &'a AtomicBool,
    /// The last point evaluated: (x, cost, gradient of the cost).
    cache: Mutex<Option<Point>>,
    /// The best point inside the box, kept by the caller.
    best: &'a Mutex<Option<Best>>,
}

impl Problem<'_> {
    fn eval(&self, x: &[f64]) -> (f64, Vec<f64>) {
        if let Ok(guard) = self.cache.lock() {
            if let Some((cx, c, g)) = guard.as_ref() {
                if cx.as_slice() == x {
                    return (*c, g.clone());
                }
            }
        }
        let xc = self.template.clamp(x);
        let outside: Vec<f64> = x.iter().zip(&xc).map(|(a, b)| a - b).collect();
        let penalty: f64 = outside.iter().map(|d| d * d).sum::<f64>() * PENALTY;
        self.count.fetch_add(1, Ordering::Relaxed);
        let (cost, grad) = match (self.point)(&xc) {
            Ok((lp, gamma, g)) => {
                if let Ok(mut stall) = self.stall.lock() {
                    if lp > stall.0 + STALL_NATS {
                        *stall = (lp, self.count.load(Ordering::Relaxed));
                    }
                }
                if let Ok(mut best) = self.best.lock() {
                    if best.as_ref().is_none_or(|b| lp > b.1) {
                        *best = Some((xc.clone(), lp, g.clone(), gamma));
                    }
                }
                (-lp + penalty, g.iter().zip(&outside).map(|(gi, d)| -gi + 2.0 * PENALTY * d).collect())
            }
            Err(_) => (f64::INFINITY, vec![0.0; x.len()]),
        };
        if let Ok(mut guard) = self.cache.lock() {
            *guard = Some((x.to_vec(), cost, grad.clone()));
        }
        (cost, grad)
    }
}

impl Problem<'_> {
    /// [`Self::eval`], or an error (ending the run) once the evaluations are
    /// spent or the run has stalled ([`STALL_EVALS`]).
    fn capped(&self, x: &[f64]) -> Result<(f64, Vec<f64>), ArgminError> {
        let n = self.count.load(Ordering::Relaxed);
        if n >= self.cap {
            return Err(ArgminError::msg("evaluation budget spent"));
        }
        if self.stall.lock().is_ok_and(|s| n >= s.1 + STALL_EVALS) {
            self.stalled.store(true, Ordering::Relaxed);
            return Err(ArgminError::msg("stalled"));
        }
        Ok(self.eval(x))
    }
}

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Self::Param) -> Result<f64, ArgminError> {
        Ok(self.capped(x)?.0)
    }
}

impl Gradient for Problem<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, x: &Self::Param) -> Result<Vec<f64>, ArgminError> {
        Ok(self.capped(x)?.1)
    }
}

/// Coordinates not held at a bound by the gradient (maximisation: at the upper
/// bound with a positive gradient, or at the lower with a negative one, is held).
pub fn free_coords(t: &Template, x: &[f64], g: &[f64]) -> Vec<usize> {
    (0..x.len())
        .filter(|&i| {
            let (lo, hi) = (t.params[i].lo.min(t.params[i].hi), t.params[i].lo.max(t.params[i].hi));
            let tol = 1e-9 * (hi - lo).abs().max(1.0);
            !((x[i] >= hi - tol && g[i] > 0.0) || (x[i] <= lo + tol && g[i] < 0.0))
        })
        .collect()
}

fn norm(free: &[usize], g: &[f64]) -> f64 {
    free.iter().map(|&i| g[i] * g[i]).sum::<f64>().sqrt()
}

/// Refine `start` in template `templates[start.template]` by at most `runs`
/// L-BFGS runs (see [`polish`] for the Newton steps that finish an optimum),
/// with the evaluations from `point` (the CPU's, or one member of a backend
/// batch across several runs). `None` when no point could be evaluated.
pub fn refine_runs_with(
    point: PointFn<'_>,
    templates: &[Template],
    start: &Candidate,
    iterations: u64,
    runs: usize,
    stage: Stage,
) -> Option<Refinement> {
    let t = templates.get(start.template)?;
    let count = AtomicUsize::new(0);
    let best = Mutex::new(None);
    let x0 = t.clamp(&start.x);
    // A line search can spend many evaluations on one iteration: the runs
    // together get at most three per iteration (and a few to start).
    let cap = (iterations as usize).saturating_mul(3 * runs.max(1)).saturating_add(5);
    let stalled = AtomicBool::new(false);
    let problem = |at: usize| Problem {
        point,
        template: t,
        count: &count,
        cap,
        stall: Mutex::new((f64::NEG_INFINITY, at)),
        stalled: &stalled,
        cache: Mutex::new(None),
        best: &best,
    };
    problem(0).eval(&x0);
    if best.lock().ok()?.is_none() {
        return None;
    }
    // Restarted L-BFGS: a failed line search ends a run with an error, and the
    // evaluations it made are recorded in `best` either way; the next run
    // starts from there, while runs still gain and none has stalled at a
    // negligible gradient.
    let mut from = x0.clone();
    let mut last = f64::NEG_INFINITY;
    for _ in 0..runs.max(1) {
        let Ok(solver) = LBFGS::new(MoreThuenteLineSearch::new(), 7).with_tolerance_grad(1e-8).and_then(|s| s.with_tolerance_cost(1e-14))
        else {
            break;
        };
        let run = problem(count.load(Ordering::Relaxed));
        let _ = Executor::new(run, solver).configure(|s| s.param(from.clone()).max_iters(iterations)).run();
        let Some((x, lp, _, _)) = best.lock().ok()?.clone() else { break };
        // A stalled run ends the refinement where its gradient is negligible
        // (converged); elsewhere (a ridge where the line search crawls) a
        // fresh L-BFGS memory is worth one more run.
        let converged = best
            .lock()
            .ok()
            .and_then(|b| b.as_ref().map(|(x, lp, g, _)| norm(&free_coords(t, x, g), g) <= STALL_GRADIENT * lp.abs().max(1.0)));
        if (stalled.swap(false, Ordering::Relaxed) && converged != Some(false)) || lp - last < 1e-6 * lp.abs().max(1.0) {
            break;
        }
        last = lp;
        from = x;
    }
    let evaluations = count.load(Ordering::Relaxed);
    let (x, lp, g, gamma) = best.lock().ok()?.clone()?;
    Some(finish(t, start.template, (x, lp, g), gamma, evaluations, stage, None))
}

/// Projected Newton steps from a refinement, with the Hessian from central
/// differences of the analytic gradient and backtracking, until the gradient
/// over the free coordinates is negligible; the points, values and Hessians
/// from the closures (a backend's: [`super::gradient::OnBackend`]).
fn polish_with(templates: &[Template], r: &Refinement, point: PointFn<'_>, value: ValueFn<'_>, hessian_at: HessianFn<'_>) -> Refinement {
    let Some(t) = templates.get(r.candidate.template) else { return r.clone() };
    let start = (r.candidate.x.clone(), r.score, r.gradient.clone());
    newton(t, r.candidate.template, start, r.evaluations, r.candidate.stage, point, value, hessian_at)
}

/// [`polish_with`] with every point, value and Hessian through a backend.
pub fn polish_on(templates: &[Template], r: &Refinement, on: &super::gradient::OnBackend<'_>) -> Refinement {
    polish_with(templates, r, &|x| on.point(x), &|x| on.value(x), &|x, f| on.hessian(x, f))
}

/// Score and noise variance (user units) at a point of a template (values only).
pub type ValueFn<'a> = &'a (dyn Fn(&[f64]) -> crate::error::Result<(f64, f64)> + Sync);

/// The saddle-free Newton metric `|H|^-1` of a Hessian `h` (eigenvalues
/// floored at a small fraction of the largest): positive definite whatever
/// the curvature.
pub fn abs_inverse(h: &Mat<f64>) -> Option<Mat<f64>> {
    let n = h.nrows();
    let eig = h.self_adjoint_eigen(faer::Side::Lower).ok()?;
    let (u, sv) = (eig.U(), eig.S());
    let smax = (0..n).fold(0.0f64, |m, i| m.max(sv[i].abs()));
    let floor = 1e-8 * smax.max(1e-300);
    Some(Mat::from_fn(n, n, |i, j| (0..n).map(|k| u[(i, k)] * u[(j, k)] / sv[k].abs().max(floor)).sum()))
}

/// Quasi-Newton steps from `start` whose metric starts as `metric` (`|H|^-1`
/// over the coordinates `free`, from a nearby structure's Hessian) and is
/// corrected by a BFGS update after every step, one gradient each, with
/// backtracking, until the gain a step predicts is below [`STEP_GAIN`] or
/// `max_steps`. With the metric held fixed (chord steps, before) a start a few
/// structures away converged only linearly and stopped up to 18 nats short on
/// the printer; the update learns the curvature of the structure at hand.
/// `None` when `start` cannot be evaluated.
pub fn quasi_newton(
    point: PointFn<'_>,
    templates: &[Template],
    start: &Candidate,
    metric: &Mat<f64>,
    free: &[usize],
    max_steps: usize,
    stage: Stage,
) -> Option<Refinement> {
    let t = templates.get(start.template)?;
    let n = free.len();
    let mut h = metric.clone();
    let mut x = t.clamp(&start.x);
    let (mut lp, mut gamma, mut g) = point(&x).ok()?;
    let mut evaluations = 1;
    for _ in 0..max_steps {
        let d: Vec<f64> = (0..n).map(|a| (0..n).map(|b| h[(a, b)] * g[free[b]]).sum()).collect();
        let gain: f64 = 0.5 * d.iter().zip(free).map(|(di, &i)| di * g[i]).sum::<f64>();
        // Stops below the threshold, and on a NaN gain.
        if gain.is_nan() || gain < STEP_GAIN {
            break;
        }
        let (found, evals) = backtrack(point, t, &x, free, &d, lp, 3);
        evaluations += evals;
        let Some((xn, ln, gam, gn)) = found else { break };
        // BFGS update of the inverse metric of -log p: s the step, y the
        // change of the gradient of -log p (both over `free`).
        let sv: Vec<f64> = free.iter().map(|&i| xn[i] - x[i]).collect();
        let yv: Vec<f64> = free.iter().map(|&i| g[i] - gn[i]).collect();
        bfgs_inverse_update(&mut h, &sv, &yv);
        (x, lp, gamma, g) = (xn, ln, gam, gn);
    }
    Some(finish(t, start.template, (x, lp, g), gamma, evaluations, stage, None))
}

/// Backtracking along `dir` (over the coordinates `free`) from `x`: a first
/// step of at most 2 in any coordinate, halved up to `tries` times, until the
/// log evidence (from `point`, clamped into the box) exceeds `above`. The
/// accepted point `(x, log p, gamma, gradient)`, if any, and the evaluations made.
#[allow(clippy::type_complexity)]
fn backtrack(
    point: PointFn<'_>,
    t: &Template,
    x: &[f64],
    free: &[usize],
    dir: &[f64],
    above: f64,
    tries: usize,
) -> (Option<(Vec<f64>, f64, f64, Vec<f64>)>, usize) {
    let big = dir.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let mut step = if big > 2.0 { 2.0 / big } else { 1.0 };
    for k in 0..tries {
        let mut xn = x.to_vec();
        for (a, &i) in free.iter().enumerate() {
            xn[i] += step * dir[a];
        }
        let xn = t.clamp(&xn);
        if let Ok((ln, gam, gn)) = point(&xn) {
            if ln > above {
                return (Some((xn, ln, gam, gn)), k + 1);
            }
        }
        step *= 0.5;
    }
    (None, tries)
}

/// `H <- (I - rho s y^T) H (I - rho y s^T) + rho s s^T`, `rho = 1 / (y^T s)`:
/// the BFGS update of an inverse Hessian, skipped unless the curvature
/// `y^T s` is positive (then `H` stays positive definite).
fn bfgs_inverse_update(h: &mut Mat<f64>, s: &[f64], y: &[f64]) {
    let n = s.len();
    let ys: f64 = s.iter().zip(y).map(|(a, b)| a * b).sum();
    let ss: f64 = s.iter().map(|a| a * a).sum::<f64>();
    let yy: f64 = y.iter().map(|a| a * a).sum::<f64>();
    let curved = ys.is_finite() && ys > 1e-12 * (ss * yy).sqrt();
    if !curved {
        return;
    }
    let rho = 1.0 / ys;
    let hy: Vec<f64> = (0..n).map(|i| (0..n).map(|j| h[(i, j)] * y[j]).sum()).collect();
    let yhy: f64 = y.iter().zip(&hy).map(|(a, b)| a * b).sum();
    // (I - rho s y^T) H (I - rho y s^T) = H - rho (s hy^T + hy s^T) + rho^2 (y^T H y) s s^T.
    for i in 0..n {
        for j in 0..n {
            h[(i, j)] += -rho * (s[i] * hy[j] + hy[i] * s[j]) + (rho * rho * yhy + rho) * s[i] * s[j];
        }
    }
}

/// Projected Newton steps from `(x, lp, g)` with backtracking.
#[allow(clippy::too_many_arguments)]
fn newton(
    t: &Template,
    template: usize,
    (mut x, mut lp, mut g): (Vec<f64>, f64, Vec<f64>),
    mut evaluations: usize,
    stage: Stage,
    point: PointFn<'_>,
    value: ValueFn<'_>,
    hessian_at: HessianFn<'_>,
) -> Refinement {
    let mut hessian_pd = None;
    let mut gamma: Option<f64> = None;
    for _ in 0..NEWTON_STEPS {
        let free = free_coords(t, &x, &g);
        if free.is_empty() {
            break;
        }
        let small = norm(&free, &g) <= GRAD_TOL * lp.abs().max(1.0);
        if small && hessian_pd == Some(true) {
            break;
        }
        let Ok(h) = hessian_at(&x, &free) else { break };
        evaluations += 2 * free.len();
        let n = free.len();
        let neg = Mat::from_fn(n, n, |i, j| -h[(i, j)]);
        let Ok(eig) = neg.self_adjoint_eigen(faer::Side::Lower) else { break };
        let (u, sv) = (eig.U(), eig.S());
        let svals: Vec<f64> = (0..n).map(|i| sv[i]).collect();
        let smax = svals.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        hessian_pd = Some(svals.iter().all(|&v| v > 1e-10 * smax.max(1e-300)));
        let ug: Vec<f64> = (0..n).map(|k| (0..n).map(|i| u[(i, k)] * g[free[i]]).sum()).collect();
        // The gain a Newton step predicts: at an optimum below PREDICTED_GAIN
        // nats, the gradient left is rounding noise.
        let predicted: f64 = 0.5 * (0..n).map(|k| ug[k] * ug[k] / svals[k].abs().max(1e-300)).sum::<f64>();
        if hessian_pd == Some(true) && (small || predicted < PREDICTED_GAIN) {
            break;
        }
        // On a ridge (curvatures near zero besides the others, none clearly
        // negative) the gain the curved directions predict decides: the flat
        // ones change the evidence by rounding alone.
        let ridge = 1e-6 * smax.max(1e-300);
        let curved: f64 = 0.5 * (0..n).filter(|&k| svals[k].abs() > ridge).map(|k| ug[k] * ug[k] / svals[k].abs()).sum::<f64>();
        if svals[0] > -ridge && curved < PREDICTED_GAIN {
            break;
        }
        // Saddle-free Newton: the step with |eigenvalues| is an ascent direction
        // everywhere; at a saddle with a vanishing gradient, the escape is along
        // the eigenvector of the most negative curvature. Curvatures are
        // floored, first at 1e-8 of the largest, then (when that step fails,
        // as it does along a ridge, where a near-zero curvature makes it long
        // in a flat direction) at larger fractions: damped steps.
        let mut dirs: Vec<Vec<f64>> = Vec::new();
        for damping in NEWTON_DAMPING {
            let floor = damping * smax.max(1e-300);
            dirs.push((0..n).map(|i| (0..n).map(|k| u[(i, k)] * ug[k] / svals[k].abs().max(floor)).sum()).collect());
        }
        if svals[0] < 0.0 {
            let e: Vec<f64> = (0..n).map(|i| u[(i, 0)]).collect();
            dirs.push(e.clone());
            dirs.push(e.iter().map(|v| -v).collect());
        }
        let mut moved = false;
        for dir in dirs {
            let (found, evals) = backtrack(point, t, &x, &free, &dir, lp + 1e-12 * lp.abs().max(1.0), 8);
            evaluations += evals;
            if let Some((xn, ln, gam, gn)) = found {
                (x, lp, g, gamma) = (xn, ln, gn, Some(gam));
                moved = true;
                break;
            }
        }
        if !moved {
            break;
        }
        hessian_pd = None;
    }
    // The start's noise variance where no step was taken.
    let gamma = gamma.unwrap_or_else(|| value(&x).map(|(_, gamma)| gamma).unwrap_or(f64::NAN));
    finish(t, template, (x, lp, g), gamma, evaluations, stage, hessian_pd)
}

/// The refinement at `(x, lp, g)` with noise variance `gamma` (user units).
fn finish(
    t: &Template,
    template: usize,
    (x, lp, g): Point,
    gamma: f64,
    evaluations: usize,
    stage: Stage,
    hessian_pd: Option<bool>,
) -> Refinement {
    let free = free_coords(t, &x, &g);
    Refinement {
        free_gradient_norm: norm(&free, &g),
        candidate: Candidate { template, x, stage },
        score: lp,
        gamma,
        gradient: g,
        hessian_pd,
        evaluations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The update satisfies the secant condition `H y = s`, keeps `H`
    /// symmetric and positive definite, and leaves `H` alone without positive curvature.
    #[test]
    fn bfgs_update_meets_the_secant_condition() {
        let mut h = Mat::from_fn(3, 3, |i, j| if i == j { 1.0 + i as f64 } else { 0.1 });
        let (s, y) = ([0.3, -0.2, 0.5], [1.0, 0.4, 0.7]);
        bfgs_inverse_update(&mut h, &s, &y);
        for i in 0..3 {
            let hy: f64 = (0..3).map(|j| h[(i, j)] * y[j]).sum();
            assert!((hy - s[i]).abs() < 1e-14, "row {i}: {hy} vs {}", s[i]);
            for j in 0..3 {
                assert!((h[(i, j)] - h[(j, i)]).abs() < 1e-15);
            }
        }
        assert!(h.self_adjoint_eigen(faer::Side::Lower).unwrap().S().column_vector().iter().all(|&v| v > 0.0));
        let before = h.clone();
        bfgs_inverse_update(&mut h, &s, &[-1.0, 0.0, 0.0]);
        assert_eq!(h, before, "negative curvature: no update");
    }
}
