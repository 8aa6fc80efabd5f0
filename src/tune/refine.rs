//! Stage 2: argmin refinement of one candidate in its coordinate box.
//!
//! The cost is the negative profiled log evidence; points outside the box are
//! clamped into it and pay a quadratic penalty, so the solver stays within
//! bounds. L-BFGS uses the analytic gradient ([`super::gradient`]); where the
//! gradient cannot be had, Nelder-Mead runs instead.
use super::candidate::{Candidate, Template};
use super::gradient::log_evidence_and_gradient;
use super::Ranked;
use super::evaluate_one;
use crate::backend::StatsBank;
use crate::error::KilcError;
use argmin::core::{CostFunction, Error as ArgminError, Executor, Gradient, State};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::neldermead::NelderMead;
use argmin::solver::quasinewton::LBFGS;
use std::sync::atomic::{AtomicUsize, Ordering};

const PENALTY: f64 = 1e3;

/// The negative log evidence of one template as an argmin problem.
pub struct EvidenceProblem<'a> {
    bank: &'a StatsBank,
    templates: &'a [Template],
    template: usize,
    /// Evaluations made.
    pub count: AtomicUsize,
}

impl EvidenceProblem<'_> {
    fn split(&self, x: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let xc = self.templates[self.template].clamp(x);
        let outside = x.iter().zip(&xc).map(|(a, b)| a - b).collect();
        (xc, outside)
    }
}

impl CostFunction for EvidenceProblem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Self::Param) -> Result<f64, ArgminError> {
        let (xc, out) = self.split(x);
        let penalty: f64 = out.iter().map(|d| d * d).sum::<f64>() * PENALTY;
        self.count.fetch_add(1, Ordering::Relaxed);
        let c = Candidate { template: self.template, x: xc, stage: "refined" };
        Ok(match evaluate_one(self.bank, self.templates, &c) {
            Ok(e) => -e.log_evidence + penalty,
            Err(_) => f64::INFINITY,
        })
    }
}

impl Gradient for EvidenceProblem<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, x: &Self::Param) -> Result<Vec<f64>, ArgminError> {
        let (xc, out) = self.split(x);
        let t = &self.templates[self.template];
        let prepared = self.bank.get(t.layout).ok_or_else(|| ArgminError::msg("no statistics for this layout"))?;
        self.count.fetch_add(1, Ordering::Relaxed);
        let (_, g) = log_evidence_and_gradient(prepared, t, &xc).map_err(|e| ArgminError::msg(e.to_string()))?;
        Ok(g.iter().zip(&out).map(|(gi, d)| -gi + 2.0 * PENALTY * d).collect())
    }
}

fn problem<'a>(bank: &'a StatsBank, templates: &'a [Template], template: usize) -> EvidenceProblem<'a> {
    EvidenceProblem { bank, templates, template, count: AtomicUsize::new(0) }
}

fn lbfgs(bank: &StatsBank, templates: &[Template], start: &Candidate, iterations: u64) -> Option<(Vec<f64>, usize)> {
    let t = &templates[start.template];
    let prepared = bank.get(t.layout)?;
    log_evidence_and_gradient(prepared, t, &start.x).ok()?;
    let solver = LBFGS::new(MoreThuenteLineSearch::new(), 7).with_tolerance_grad(1e-6).ok()?.with_tolerance_cost(1e-12).ok()?;
    let res = Executor::new(problem(bank, templates, start.template), solver)
        .configure(|s| s.param(start.x.clone()).max_iters(iterations))
        .run()
        .ok()?;
    let n = res.problem.problem.as_ref().map_or(0, |p| p.count.load(Ordering::Relaxed));
    res.state().get_best_param().cloned().map(|x| (x, n))
}

fn nelder_mead(bank: &StatsBank, templates: &[Template], start: &Candidate, iterations: u64) -> Option<(Vec<f64>, usize)> {
    let t = &templates[start.template];
    let mut simplex = vec![start.x.clone()];
    for (i, p) in t.params.iter().enumerate() {
        let mut v = start.x.clone();
        let step = 0.1 * (p.hi - p.lo).abs().max(1e-3);
        v[i] = if v[i] + step <= p.hi.max(p.lo) { v[i] + step } else { v[i] - step };
        simplex.push(v);
    }
    let solver = NelderMead::new(simplex).with_sd_tolerance(1e-7).ok()?;
    let res = Executor::new(problem(bank, templates, start.template), solver).configure(|s| s.max_iters(iterations * 4)).run().ok()?;
    let n = res.problem.problem.as_ref().map_or(0, |p| p.count.load(Ordering::Relaxed));
    res.state().get_best_param().cloned().map(|x| (x, n))
}

/// Refine `start` (L-BFGS, else Nelder-Mead); the refined candidate and the evaluations made.
pub fn refine(bank: &StatsBank, templates: &[Template], start: &Candidate, iterations: u64) -> (Vec<Ranked>, usize) {
    let t = &templates[start.template];
    let Some((x, count)) = lbfgs(bank, templates, start, iterations).or_else(|| nelder_mead(bank, templates, start, iterations)) else {
        return (vec![], 0);
    };
    let c = Candidate { template: start.template, x: t.clamp(&x), stage: "refined" };
    let outcome = evaluate_one(bank, templates, &c).map_err(|e: KilcError| e.to_string());
    // Keep the refinement only where it did not lose to its start (a failed line search).
    let start_eval = evaluate_one(bank, templates, start).ok();
    match (&outcome, start_eval) {
        (Ok(e), Some(s)) if e.log_evidence < s.log_evidence => (vec![], count + 2),
        _ => (vec![Ranked { candidate: c, outcome }], count + 2),
    }
}
