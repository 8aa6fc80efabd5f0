//! The analytic gradient of the search's score (the log evidence, or a
//! criterion's score: [`Objective`]) in a template's coordinates, and the
//! Hessian from central differences of it.
//!
//! The template's coordinates are its configuration's
//! ([`crate::config::KilcConfig::hyperparameters`]), so the gradient is the
//! evidence module's ([`crate::evidence::bank::evaluate_with_gradient_noise_on`]) as it is.
use super::candidate::{Candidate, Stage, Template};
use super::evaluate::CandidateEvaluation;
use crate::backend::{EvidenceBackend, Request, StatsBank};
use crate::error::{KilcError, Result};
use crate::evidence::bank::{evaluate_with_gradient_objective_on, Objective};
use crate::evidence::Prepared;
use faer::Mat;

/// Profiled log evidence and its gradient with respect to `x` (the tests' entry; the tuner calls [`evaluate_point`]).
#[cfg(any(test, feature = "testing"))]
pub fn score_and_gradient(prepared: &Prepared, t: &Template, x: &[f64]) -> Result<(f64, Vec<f64>)> {
    evaluate_point(prepared, t, x, Objective::EVIDENCE).map(|(lp, _, g)| (lp, g))
}

/// Score, noise variance (user units) and gradient with respect to `x`, from one factorisation.
pub fn evaluate_point(prepared: &Prepared, t: &Template, x: &[f64], objective: Objective) -> Result<(f64, f64, Vec<f64>)> {
    point_of(evaluate_with_gradient_objective_on(prepared, &t.ratio_config(x), objective)?, t.params.len())
}

/// `(log evidence, gamma, gradient)` of an evaluation made with gradients,
/// checked to have one derivative for each of `n` coordinates.
pub fn point_of(e: crate::backend::Evaluation, n: usize) -> Result<(f64, f64, Vec<f64>)> {
    let g = e.gradient.ok_or_else(|| KilcError::numerical("gradient", "no gradient returned"))?;
    if g.len() != n {
        return Err(KilcError::numerical("gradient", format!("{} derivatives for {n} parameters", g.len())));
    }
    Ok((e.score, e.gamma, g))
}

/// Step of the central differences of the gradient, in coordinates. Chosen
/// when the analytic gradient carried rounding noise of about 1e-2 at the
/// printer's conditioning (Phi's condition number near 1e16): a step of 3e-2
/// kept that noise in the Hessian near 0.2, below its smallest curvatures. The
/// pulled-back gradient (square factors, [`crate::evidence::pullback`]) is
/// accurate to ~1e-5 there; OBF factors and sums still carry the old noise.
pub const HESSIAN_STEP: f64 = 3e-2;

/// The Hessian of the log evidence at `x` (symmetrised), from central
/// differences of the analytic gradient over the coordinates in `free`, with the 2 d gradients evaluated by `backend` as one batch
/// (on a GPU backend, the device computes the gradients of closed-form families).
pub fn hessian_on(
    backend: &dyn EvidenceBackend,
    bank: &StatsBank,
    templates: &[Template],
    template: usize,
    x: &[f64],
    free: &[usize],
    objective: Objective,
) -> Result<Mat<f64>> {
    let batch: Vec<Candidate> = difference_points(x, free).into_iter().map(|x| Candidate { template, x, stage: Stage::Hessian }).collect();
    let grads = backend
        .evaluate_with(bank, templates, &batch, Request { gradients: true, objective })
        .into_iter()
        .map(|r| r.and_then(|e| point_of(e, x.len())).map(|(_, _, g)| g))
        .collect::<Result<Vec<_>>>()?;
    assemble(free, &grads)
}

/// Points, values and Hessians of one template through a backend: what the
/// Newton polish and the simplex evaluate, so that every evaluation of the
/// search goes through the chosen backend.
#[derive(Clone, Copy)]
pub struct OnBackend<'a> {
    /// The backend.
    pub backend: &'a dyn EvidenceBackend,
    /// The statistics per structure.
    pub bank: &'a StatsBank,
    /// The search's templates.
    pub templates: &'a [Template],
    /// The template evaluated.
    pub template: usize,
    /// What is scored.
    pub objective: Objective,
}

impl OnBackend<'_> {
    /// One item through the backend.
    fn one(&self, x: &[f64], gradients: bool) -> Result<crate::backend::Evaluation> {
        let batch = [Candidate { template: self.template, x: x.to_vec(), stage: Stage::Hessian }];
        let request = Request { gradients, objective: self.objective };
        self.backend
            .evaluate_with(self.bank, self.templates, &batch, request)
            .pop()
            .unwrap_or_else(|| Err(KilcError::numerical("backend", "no result")))
    }

    /// Score, noise variance (user units) and gradient at `x`.
    pub fn point(&self, x: &[f64]) -> Result<(f64, f64, Vec<f64>)> {
        point_of(self.one(x, true)?, x.len())
    }

    /// Score and noise variance (user units) at `x`.
    pub fn value(&self, x: &[f64]) -> Result<(f64, f64)> {
        self.one(x, false).map(|e| (e.score, e.gamma))
    }

    /// The Hessian at `x` over `free` ([`hessian_on`]).
    pub fn hessian(&self, x: &[f64], free: &[usize]) -> Result<Mat<f64>> {
        hessian_on(self.backend, self.bank, self.templates, self.template, x, free, self.objective)
    }
}

/// A Hessian at `x` over the coordinates `free` (the CPU's [`hessian`] or a backend's [`hessian_on`]).
pub type HessianFn<'a> = &'a (dyn Fn(&[f64], &[usize]) -> Result<Mat<f64>> + Sync);

/// `x + h e_i` and `x - h e_i` for each `i` in `free`, in that order.
fn difference_points(x: &[f64], free: &[usize]) -> Vec<Vec<f64>> {
    let mut out = Vec::with_capacity(2 * free.len());
    for &i in free {
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        xp[i] += HESSIAN_STEP;
        xm[i] -= HESSIAN_STEP;
        out.push(xp);
        out.push(xm);
    }
    out
}

/// The symmetrised central differences of the gradients at [`difference_points`].
fn assemble(free: &[usize], grads: &[Vec<f64>]) -> Result<Mat<f64>> {
    let d = free.len();
    if grads.len() != 2 * d || grads.iter().any(|g| free.iter().any(|&j| j >= g.len())) {
        return Err(KilcError::numerical("Hessian", "gradients missing"));
    }
    let h = Mat::<f64>::from_fn(d, d, |b, a| (grads[2 * a][free[b]] - grads[2 * a + 1][free[b]]) / (2.0 * HESSIAN_STEP));
    let hs = Mat::from_fn(d, d, |i, j| 0.5 * (h[(i, j)] + h[(j, i)]));
    if (0..d).any(|i| (0..d).any(|j| !hs[(i, j)].is_finite())) {
        return Err(KilcError::numerical("Hessian", "not finite"));
    }
    Ok(hs)
}
