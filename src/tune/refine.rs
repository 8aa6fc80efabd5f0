//! Stage 2: argmin refinement of one candidate in its coordinate box.
//!
//! The cost is the negative profiled log evidence; points outside the box are
//! clamped into it and pay a quadratic penalty, so the solver stays within
//! bounds. Nelder-Mead needs no gradient.
use super::candidate::{Candidate, Template};
use super::Ranked;
use crate::backend::cpu::evaluate_one;
use crate::backend::StatsBank;
use argmin::core::{CostFunction, Error as ArgminError, Executor, State};
use argmin::solver::neldermead::NelderMead;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The negative log evidence of one template as an argmin problem.
pub struct EvidenceProblem<'a> {
    bank: &'a StatsBank,
    templates: &'a [Template],
    template: usize,
    /// Evaluations made.
    pub count: AtomicUsize,
}

impl CostFunction for EvidenceProblem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Self::Param) -> Result<f64, ArgminError> {
        let t = &self.templates[self.template];
        let xc = t.clamp(x);
        let penalty: f64 = x.iter().zip(&xc).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() * 1e3;
        self.count.fetch_add(1, Ordering::Relaxed);
        let c = Candidate { template: self.template, x: xc, stage: "refined" };
        Ok(match evaluate_one(self.bank, self.templates, &c) {
            Ok(e) => -e.log_evidence + penalty,
            Err(_) => f64::INFINITY,
        })
    }
}

/// Refine `start`; returns the refined candidate (ranked) and the evaluations made.
pub fn refine(bank: &StatsBank, templates: &[Template], start: &Candidate, iterations: u64) -> (Vec<Ranked>, usize) {
    let t = &templates[start.template];
    let problem = EvidenceProblem { bank, templates, template: start.template, count: AtomicUsize::new(0) };
    let d = start.x.len();
    let mut simplex = vec![start.x.clone()];
    for i in 0..d {
        let mut v = start.x.clone();
        let step = 0.1 * (t.params[i].hi - t.params[i].lo).abs().max(1e-3);
        v[i] = if v[i] + step <= t.params[i].hi.max(t.params[i].lo) { v[i] + step } else { v[i] - step };
        simplex.push(v);
    }
    let solver = match NelderMead::new(simplex).with_sd_tolerance(1e-7) {
        Ok(s) => s,
        Err(_) => return (vec![], 0),
    };
    let res = Executor::new(problem, solver).configure(|s| s.max_iters(iterations)).run();
    let (x, count) = match res {
        Ok(r) => {
            let n = r.problem.problem.as_ref().map_or(0, |p| p.count.load(Ordering::Relaxed));
            (r.state().get_best_param().cloned(), n)
        }
        Err(_) => (None, 0),
    };
    let Some(x) = x else { return (vec![], count) };
    let c = Candidate { template: start.template, x: t.clamp(&x), stage: "refined" };
    let outcome = evaluate_one(bank, templates, &c).map_err(|e| e.to_string());
    (vec![Ranked { candidate: c, outcome }], count + 1)
}
