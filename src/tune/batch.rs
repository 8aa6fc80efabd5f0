//! Several refinements evaluated through one backend batch per round.
//!
//! Stage 2 refines many starts by L-BFGS; each run needs one evaluation at a
//! time. Every run gets its own thread and asks a [`Batcher`] for its
//! evaluations; once every run still going has asked, the last to ask
//! evaluates all of them as one batch through the chosen backend (values and
//! gradients; on the GPU backend the device computes the closed-form
//! families' gradients), and each run continues with its own result. The
//! runs' sequences of points are those they follow alone, so the answers do
//! not depend on the batching.
use super::candidate::{Candidate, Stage, Template};
use super::evaluate::CandidateEvaluation;
use super::refine::PointFn;
use crate::backend::{Evaluation, EvidenceBackend, Request, StatsBank};
use crate::error::{KilcError, Result};
use crate::evidence::bank::Objective;
use std::collections::HashMap;
use std::sync::{Condvar, Mutex};

/// The rounds of a batch of runs.
pub struct Batcher<'a> {
    backend: &'a dyn EvidenceBackend,
    bank: &'a StatsBank,
    templates: &'a [Template],
    request: Request,
    state: Mutex<State>,
    done: Condvar,
}

#[derive(Default)]
struct State {
    /// Runs that have not finished.
    active: usize,
    /// Requests of this round: (ticket, candidate).
    waiting: Vec<(u64, Candidate)>,
    /// Results not yet collected, by ticket.
    results: HashMap<u64, Result<Evaluation>>,
    next: u64,
    /// Batches evaluated.
    rounds: usize,
}

/// A run's membership: leaving (also on a panic) lets the others' rounds go on.
pub struct Member<'b, 'a> {
    batcher: &'b Batcher<'a>,
}

impl Drop for Member<'_, '_> {
    fn drop(&mut self) {
        self.batcher.leave();
    }
}

impl<'a> Batcher<'a> {
    /// A batcher for `runs` runs, evaluating through `backend` with `request`.
    pub fn new(backend: &'a dyn EvidenceBackend, bank: &'a StatsBank, templates: &'a [Template], request: Request, runs: usize) -> Self {
        Batcher { backend, bank, templates, request, state: Mutex::new(State { active: runs, ..Default::default() }), done: Condvar::new() }
    }

    /// Join as one of the runs (exactly as many as `runs` of [`Self::new`]).
    pub fn member(&self) -> Member<'_, 'a> {
        Member { batcher: self }
    }

    /// Batches evaluated so far.
    pub fn rounds(&self) -> usize {
        self.state.lock().map_or(0, |s| s.rounds)
    }

    /// The evaluation of `x` in template `template`, as part of this round's batch.
    pub fn evaluate(&self, template: usize, x: &[f64]) -> Result<Evaluation> {
        let poisoned = || KilcError::numerical("tuner", "a refinement thread panicked");
        let mut st = self.state.lock().map_err(|_| poisoned())?;
        let ticket = st.next;
        st.next += 1;
        st.waiting.push((ticket, Candidate { template, x: x.to_vec(), stage: Stage::Refined }));
        if st.waiting.len() >= st.active {
            self.dispatch(&mut st);
        }
        loop {
            if let Some(r) = st.results.remove(&ticket) {
                return r;
            }
            st = self.done.wait(st).map_err(|_| poisoned())?;
        }
    }

    /// `(log evidence, gamma, gradient)` of [`Self::evaluate`], as [`super::refine::PointFn`] wants it.
    pub fn point(&self, template: usize, x: &[f64]) -> Result<(f64, f64, Vec<f64>)> {
        super::gradient::point_of(self.evaluate(template, x)?, x.len())
    }

    fn leave(&self) {
        if let Ok(mut st) = self.state.lock() {
            st.active = st.active.saturating_sub(1);
            if !st.waiting.is_empty() && st.waiting.len() >= st.active {
                self.dispatch(&mut st);
            }
        }
    }

    /// Evaluate the round's requests as one batch (every other run is waiting).
    fn dispatch(&self, st: &mut State) {
        let (tickets, batch): (Vec<u64>, Vec<Candidate>) = std::mem::take(&mut st.waiting).into_iter().unzip();
        let mut results = self.backend.evaluate_with(self.bank, self.templates, &batch, self.request).into_iter();
        for t in tickets {
            let r = results.next().unwrap_or_else(|| Err(KilcError::numerical("backend", "result missing")));
            st.results.insert(t, r);
        }
        st.rounds += 1;
        self.done.notify_all();
    }
}

/// Run independent refinements `jobs`, each given the evaluation function it
/// must use: with a lockstep backend, one thread per job and one backend batch
/// per round ([`Batcher`]); otherwise in parallel on the CPU threads with the
/// CPU's evaluation ([`super::gradient::evaluate_point`]). `template_of` says
/// each job's template; results in job order (`None` where a job gave none).
pub fn refine_all<J: Sync, T: Send>(
    backend: &dyn EvidenceBackend,
    bank: &StatsBank,
    templates: &[Template],
    objective: Objective,
    jobs: &[J],
    template_of: impl Fn(&J) -> usize + Sync,
    run: impl Fn(&J, PointFn<'_>) -> Option<T> + Sync,
) -> Vec<Option<T>> {
    use rayon::prelude::*;
    if !backend.lockstep() {
        return jobs
            .par_iter()
            .map(|j| {
                let t = templates.get(template_of(j))?;
                let prepared = bank.get(t.layout)?;
                run(j, &|x: &[f64]| super::gradient::evaluate_point(prepared, t, x, objective))
            })
            .collect();
    }
    let batcher = Batcher::new(backend, bank, templates, Request { gradients: true, objective }, jobs.len());
    let out = std::thread::scope(|sc| {
        let handles: Vec<_> = jobs
            .iter()
            .map(|j| {
                let (batcher, template_of, run) = (&batcher, &template_of, &run);
                sc.spawn(move || {
                    let _member = batcher.member();
                    let ti = template_of(j);
                    run(j, &|x: &[f64]| batcher.point(ti, x))
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().ok().flatten()).collect()
    });
    super::timing::line(|| format!("    {} refinements in {} backend batches", jobs.len(), batcher.rounds()));
    out
}
