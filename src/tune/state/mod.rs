//! The one state every phase of the search takes and returns: statistics per
//! structure, templates, the ranking of every evaluated candidate, the
//! evaluation count and budget, the backend. Phases live in their own files
//! ([`super::stage1`], [`super::local`], [`super::nesting`], [`super::push`],
//! [`super::orders`], [`super::families`], [`super::finish`]); none of them
//! imports the orchestrator ([`super::Tuner`]).
use super::candidate::{Candidate, Stage, Template};
use super::evaluate::{CandidateEvaluation, Ranked};
use super::refine::{refine_runs_with, Refinement};
use super::space::SearchSpace;
use crate::backend::Evaluation;
use crate::basis::Basis;
use crate::error::Result;
use crate::evidence::bank::Objective;
use crate::evidence::source::StatisticsSource;
use crate::evidence::{Prepared, Statistics, StatsBank};
use crate::kernel::FirLayout;
use std::collections::{BTreeSet, HashMap};

mod parts;
pub use parts::{Finished, Start};

/// Design points evaluated in a structure the search moves to.
pub const MOVE_POINTS: usize = 48;
/// L-BFGS iterations per run of the refinements after stage 2.
pub const SHORT_ITERATIONS: u64 = 20;

/// The state of a search that can grow: statistics, bank, templates, ranking.
pub struct Search<'a> {
    /// The statistics the search was given (its largest structure).
    stats: &'a Statistics,
    /// Statistics rebuilt from the data for a larger maximum structure.
    larger: Option<Statistics>,
    /// Where larger statistics come from (none: orders only shrink).
    source: Option<&'a dyn StatisticsSource>,
    /// The search space.
    space: &'a SearchSpace,
    /// How `gamma` enters.
    objective: Objective,
    /// Prepared statistics per structure.
    bank: StatsBank,
    /// Every template, including widened and moved ones.
    templates: Vec<Template>,
    /// Every evaluated candidate.
    ranked: Vec<Ranked>,
    /// Evidence evaluations made.
    evaluations: usize,
    /// Largest `n_ac + n_c` allowed.
    order_limit: usize,
    /// Structures evaluated.
    structures: BTreeSet<(usize, usize)>,
    /// The widest box (in coordinates) each parameter name was given by pushing;
    /// templates made for new structures take these boxes.
    wide: HashMap<String, (f64, f64)>,
    /// The evidence backend: every batch of values, gradients and refinements goes through it.
    backend: &'a dyn crate::backend::EvidenceBackend,
    /// The run's seed (mixed into every design the search draws).
    seed: u64,
    /// Most evaluations of the whole search (the space's `max_evaluations`).
    budget: usize,
    /// When the search started (for `KILC_TIMING` lines only).
    started: std::time::Instant,
    /// Each trial's own statistics at a structure covering every one prepared
    /// so far, where the objective is trial CV (none otherwise): the folds of
    /// a new structure are subsets of them.
    trials: Option<Vec<Statistics>>,
    /// The structure map of the answer's last structure search ([`super::map`]), where it applied.
    map: Option<super::map::StructureMap>,
    /// When each structure of the bank was last asked for ([`Self::ensure_layout`]'s clock).
    bank_use: HashMap<(usize, usize), u64>,
    /// The clock of [`Self::bank_use`].
    bank_clock: u64,
    /// Structures asked for since the last batch ran: never evicted before it runs.
    bank_pins: BTreeSet<(usize, usize)>,
    /// Evaluations of batches and refinements by `n_ac + n_c` in hundreds
    /// (for the `KILC_TIMING` profile: where the cost of a tune goes).
    work_by_size: std::collections::BTreeMap<usize, usize>,
}

/// Bytes of prepared statistics the bank keeps at most (beyond the
/// structures a batch about to run needs): the least recently used are
/// dropped and prepared again when asked for, from the statistics at hand
/// (the same numbers to rounding; where the larger statistics were rebuilt
/// for a larger structure in between, the last digits may differ). It binds
/// only where structures of several hundred taps pile up (p = 1,000 holds
/// 8 MB); the corpus case 33 tune (N = 4586 x 2) gave the same answer to
/// the last digit with it.
pub const BANK_BYTES: usize = 192 << 20;

/// The FIR structure of statistics (none: `0/0`).
fn fir_of(s: &Statistics) -> FirLayout {
    s.basis.fir.unwrap_or(FirLayout { n_ac: 0, n_c: 0 })
}

/// Whether statistics hold every tap of structure `need`.
fn covers(s: &Statistics, need: FirLayout) -> bool {
    s.basis.fir.is_some_and(|f| f.n_ac >= need.n_ac && f.n_c >= need.n_c)
}

/// The smallest structure holding both `a` and `b`.
fn joint(a: FirLayout, b: FirLayout) -> FirLayout {
    FirLayout { n_ac: a.n_ac.max(b.n_ac), n_c: a.n_c.max(b.n_c) }
}

/// The trial-CV folds of the structure `sub` from each trial's statistics of
/// a covering structure; two or more trials are needed.
pub fn folds_for(trials: &[Statistics], sub: &Basis) -> Result<std::sync::Arc<crate::evidence::trial_cv::Folds>> {
    if trials.len() < 2 {
        return Err(crate::error::KilcError::input(
            "criterion",
            format!("trial-cv needs two or more trials (one --data file per trial, or a file of several), got {}", trials.len()),
        ));
    }
    let per = trials.iter().map(|s| s.subset(sub)).collect::<Result<Vec<_>>>()?;
    Ok(std::sync::Arc::new(crate::evidence::trial_cv::Folds::new(&per)?))
}

impl Search<'_> {
    /// With `KILC_TIMING` set, one line on stderr at the end of a phase.
    pub fn trace(&self, phase: &str) {
        super::diagnostics::trace(self.started, phase, self.evaluations);
    }

    /// Whether the evaluation budget is spent (a count, never a time).
    pub fn exhausted(&self) -> bool {
        self.evaluations >= self.budget
    }

    /// Make sure statistics exist (given or rebuilt once) whose largest
    /// structure covers every one of `layouts`, so that a scan over them
    /// takes subsets of one factor instead of rebuilding it as it grows
    /// (and, for trial CV, each trial's own statistics as well).
    pub fn ensure_cover(&mut self, layouts: &[FirLayout]) -> Result<()> {
        let need = layouts.iter().fold(FirLayout { n_ac: 0, n_c: 0 }, |m, &l| joint(m, l));
        self.ensure_trials(need)?;
        if covers(self.stats, need) || self.larger.as_ref().is_some_and(|s| covers(s, need)) {
            return Ok(());
        }
        let Some(src) = self.source else {
            return Err(crate::error::KilcError::numerical("push", "no data to build larger statistics from"));
        };
        let max = joint(fir_of(self.larger.as_ref().unwrap_or(self.stats)), need);
        self.larger = Some(src.statistics(&Basis { fir: Some(max), nonlinear: self.space.nonlinear.union() })?);
        Ok(())
    }

    /// Make sure the bank holds statistics for `layout` (a subset of the
    /// given or the larger statistics, [`Self::ensure_cover`]).
    pub fn ensure_layout(&mut self, layout: FirLayout) -> Result<()> {
        let key = (layout.n_ac, layout.n_c);
        self.bank_clock += 1;
        self.bank_use.insert(key, self.bank_clock);
        self.bank_pins.insert(key);
        if self.bank.by_layout.contains_key(&key) {
            return Ok(());
        }
        self.evict_for(key);
        self.ensure_cover(&[layout])?;
        let sub = Basis { fir: Some(layout), nonlinear: self.space.nonlinear.union() };
        let from = if covers(self.stats, layout) { Some(self.stats) } else { self.larger.as_ref().filter(|s| covers(s, layout)) };
        let Some(from) = from else {
            return Err(crate::error::KilcError::numerical("push", "no data to build larger statistics from"));
        };
        let mut prepared = Prepared::new(&from.subset(&sub)?);
        if self.objective.rule().needs_folds() {
            let trials = self.trials.as_deref().unwrap_or_default();
            prepared.folds = Some(folds_for(trials, &sub)?);
        }
        self.bank.by_layout.insert(key, prepared);
        Ok(())
    }

    /// Drop the least recently used structures of the bank (never one pinned
    /// by a batch about to run, nor `keep`) while it holds more than [`BANK_BYTES`].
    fn evict_for(&mut self, keep: (usize, usize)) {
        let mut bytes = self.bank.bytes();
        if bytes <= BANK_BYTES {
            return;
        }
        let mut order: Vec<((usize, usize), u64)> = self
            .bank
            .by_layout
            .keys()
            .filter(|k| **k != keep && !self.bank_pins.contains(k))
            .map(|k| (*k, self.bank_use.get(k).copied().unwrap_or(0)))
            .collect();
        order.sort_by_key(|&(k, t)| (t, k));
        for (k, _) in order {
            if bytes <= BANK_BYTES {
                break;
            }
            if let Some(p) = self.bank.by_layout.remove(&k) {
                bytes -= p.bytes();
            }
        }
    }

    /// Prepare the structures of `jobs` (again, where the bank dropped them) before a batch runs.
    pub(crate) fn ready_jobs(&mut self, jobs: &[(usize, Vec<f64>)]) {
        let layouts: BTreeSet<(usize, usize)> =
            jobs.iter().map(|(ti, _)| (self.templates[*ti].layout.n_ac, self.templates[*ti].layout.n_c)).collect();
        for (n_ac, n_c) in layouts {
            // A structure that cannot be prepared has its jobs left out below.
            let _ = self.ensure_layout(FirLayout { n_ac, n_c });
        }
    }

    /// Count `n` evaluations at structure `l` in [`Self::work_by_size`].
    fn count_work(&mut self, l: FirLayout, n: usize) {
        *self.work_by_size.entry((l.n_ac + l.n_c) / 100).or_default() += n;
    }

    /// The batch ran: its structures may be dropped again.
    fn batch_done(&mut self) {
        self.bank_pins.clear();
    }

    /// Where the objective is trial CV, make sure each trial's statistics
    /// cover `need` (rebuilt once from the source for a larger structure).
    fn ensure_trials(&mut self, need: FirLayout) -> Result<()> {
        if !self.objective.rule().needs_folds() {
            return Ok(());
        }
        let first = self.trials.as_ref().and_then(|t| t.first());
        if first.is_some_and(|s| covers(s, need)) {
            return Ok(());
        }
        let src = self.source.ok_or_else(crate::evidence::source::no_trials)?;
        let max = joint(fir_of(first.unwrap_or(self.stats)), need);
        self.trials = Some(src.trial_statistics(&Basis { fir: Some(max), nonlinear: self.space.nonlinear.union() })?);
        Ok(())
    }

    /// Log evidences (values only, the search's noise model) of `points`
    /// `(template, x)` as one batch through the backend; counted, not recorded.
    pub fn values(&mut self, points: &[(usize, Vec<f64>)], stage: Stage) -> Vec<crate::error::Result<Evaluation>> {
        self.ready_jobs(points);
        let batch: Vec<Candidate> = points.iter().map(|(ti, x)| Candidate { template: *ti, x: x.clone(), stage }).collect();
        let request = crate::backend::Request { gradients: false, objective: self.objective };
        let results = CandidateEvaluation::evaluate_with(self.backend, &self.bank, &self.templates, &batch, request);
        self.evaluations += results.len();
        for (ti, _) in points {
            self.count_work(self.templates[*ti].layout, 1);
        }
        self.batch_done();
        results
    }

    /// `x` (clamped) and the best of `points` design points of template
    /// `ti` where it lies elsewhere (all recorded): the starts of a move.
    pub fn move_starts(&mut self, ti: usize, x: &[f64], points: usize) -> Vec<Vec<f64>> {
        let x0 = self.templates[ti].clamp(x);
        let seed = super::design::design_seed(self.seed, &self.templates[ti]);
        let mut out = vec![x0];
        for p in self.best_design_points(ti, points, seed, 1) {
            if distinct(&p, &out[0]) {
                out.push(p);
            }
        }
        out
    }

    /// The best `keep` distinct points of `points` design points of
    /// template `ti` drawn with `seed`, best first (every value recorded in
    /// the ranking; none where the template has no statistics).
    pub fn best_design_points(&mut self, ti: usize, points: usize, seed: u64, keep: usize) -> Vec<Vec<f64>> {
        if self.ensure_layout(self.templates[ti].layout).is_err() {
            return vec![];
        }
        let t = &self.templates[ti];
        let points = super::design::points(t, &vec![None; t.params.len()], points, seed);
        let jobs: Vec<(usize, Vec<f64>)> = points.iter().map(|p| (ti, p.clone())).collect();
        let results = self.values(&jobs, Stage::Pushed);
        let mut scored: Vec<(f64, Vec<f64>)> = Vec::new();
        for (p, e) in points.into_iter().zip(results) {
            if let Ok(e) = &e {
                scored.push((e.score, p.clone()));
            }
            self.ranked
                .push(Ranked { candidate: Candidate { template: ti, x: p, stage: Stage::Pushed }, outcome: e.map_err(|e| e.to_string()) });
        }
        best_distinct(scored, keep, |p| p)
    }

    /// A template like `ti` at structure `layout`: an existing one with the same
    /// kernel and boxes, or a new one.
    pub fn template_at(&mut self, ti: usize, layout: FirLayout) -> usize {
        let t = &self.templates[ti];
        let origin = if t.layout == layout { t.origin.clone() } else { format!("{} (n_ac {}, n_c {})", t.origin, layout.n_ac, layout.n_c) };
        let moved = self.widest(Template { layout, origin, ..t.clone() });
        if moved == *t {
            return ti;
        }
        if let Some(i) = self.templates.iter().position(|u| u.layout == layout && u.kernel == moved.kernel && u.params == moved.params) {
            return i;
        }
        self.templates.push(moved);
        self.templates.len() - 1
    }

    /// `t` with every box at least as wide as pushing made it anywhere.
    pub fn widest(&self, mut t: Template) -> Template {
        for p in &mut t.params {
            if let Some(&(lo, hi)) = self.wide.get(&p.name) {
                p.lo = p.lo.min(p.hi).min(lo);
                p.hi = p.hi.max(p.lo).max(hi);
            }
        }
        t
    }

    /// The answer's template moved to `layout` (statistics ready), refined from
    /// the best of its old optimum and a few design points there: the optimum
    /// of another structure can lie far away.
    pub fn move_to(&mut self, best: &Refinement, layout: FirLayout) -> Option<Refinement> {
        let ti = self.template_at(best.candidate.template, layout);
        // From the old optimum and from the best design point, at once (the
        // two may lie in different basins of the new structure).
        let starts = self.move_starts(ti, &best.candidate.x, MOVE_POINTS);
        self.refine_many_in(ti, &starts, Stage::Pushed)
    }

    /// Refine from each of `xs` in template `ti` at once (through the
    /// backend); all recorded in the ranking, the best returned.
    pub fn refine_many_in(&mut self, ti: usize, xs: &[Vec<f64>], stage: Stage) -> Option<Refinement> {
        self.ensure_layout(self.templates[ti].layout).ok()?;
        let t = &self.templates[ti];
        self.structures.insert((t.layout.n_ac, t.layout.n_c));
        let starts: Vec<Candidate> = xs.iter().map(|x| Candidate { template: ti, x: t.clamp(x), stage }).collect();
        // One L-BFGS run of at most 20 iterations per start: pushed structures
        // are large, and the answer is polished by Newton steps at the end.
        let iterations = self.space.iterations.min(20);
        let found = super::batch::refine_all(
            self.backend,
            &self.bank,
            &self.templates,
            self.objective,
            &starts,
            |s| s.template,
            |s, point| refine_runs_with(point, &self.templates, s, iterations, 1, stage),
        );
        self.batch_done();
        let mut best: Option<Refinement> = None;
        for r in found.into_iter().flatten() {
            self.keep(&r);
            if best.as_ref().is_none_or(|b| r.score > b.score) {
                best = Some(r);
            }
        }
        best
    }

    /// Refine from `x` in template `ti`; records the result in the ranking.
    pub fn refine_in(&mut self, ti: usize, x: &[f64], stage: Stage) -> Option<Refinement> {
        self.refine_many_in(ti, &[x.to_vec()], stage)
    }

    /// Refine every job `(template, start)` at once through the backend (one
    /// L-BFGS run of at most [`SHORT_ITERATIONS`] iterations each); every
    /// result recorded, returned in job order (failed jobs left out).
    pub fn refine_jobs(&mut self, jobs: &[(usize, Vec<f64>)], stage: Stage) -> Vec<Refinement> {
        self.refine_jobs_runs(jobs, stage, self.space.iterations.min(SHORT_ITERATIONS), 1)
    }

    /// [`Self::refine_jobs`] with the space's iterations and restarts, as in
    /// stage 2: starts far from an optimum (fresh design points) need them.
    pub fn refine_jobs_long(&mut self, jobs: &[(usize, Vec<f64>)], stage: Stage) -> Vec<Refinement> {
        self.refine_jobs_runs(jobs, stage, self.space.iterations, 2)
    }

    /// Refine every job with at most `iterations` L-BFGS iterations per run
    /// and `runs` runs (restarts from where the last ended).
    pub fn refine_jobs_runs(&mut self, jobs: &[(usize, Vec<f64>)], stage: Stage, iterations: u64, runs: usize) -> Vec<Refinement> {
        self.ready_jobs(jobs);
        let jobs: Vec<(usize, Vec<f64>)> =
            jobs.iter().filter(|(ti, _)| self.bank.get(self.templates[*ti].layout).is_some()).cloned().collect();
        let found = super::batch::refine_all(
            self.backend,
            &self.bank,
            &self.templates,
            self.objective,
            &jobs,
            |j| j.0,
            |(ti, x), point| {
                let start = Candidate { template: *ti, x: self.templates[*ti].clamp(x), stage };
                refine_runs_with(point, &self.templates, &start, iterations, runs, stage)
            },
        );
        self.batch_done();
        let out: Vec<Refinement> = found.into_iter().flatten().collect();
        for r in &out {
            self.keep(r);
        }
        out
    }

    /// Count a refinement: its structure, its evaluations, its ranking entry.
    pub fn keep(&mut self, r: &Refinement) {
        let l = self.templates[r.candidate.template].layout;
        self.structures.insert((l.n_ac, l.n_c));
        self.evaluations += r.evaluations;
        self.count_work(l, r.evaluations);
        self.ranked.push(record(r));
    }
}

/// The ranking entry of a refinement.
pub fn record(r: &Refinement) -> Ranked {
    Ranked {
        candidate: r.candidate.clone(),
        outcome: Ok(Evaluation { score: r.score, gamma: r.gamma, gradient: Some(r.gradient.clone()), precision: "f64" }),
    }
}

/// Of `scored` items, the best `keep` whose points (`point`) are pairwise
/// [`distinct`], best first; stable: among equal values the earlier first.
pub(crate) fn best_distinct<T>(mut scored: Vec<(f64, T)>, keep: usize, point: impl Fn(&T) -> &[f64]) -> Vec<T> {
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut out: Vec<T> = Vec::new();
    for (_, item) in scored {
        if out.len() >= keep {
            break;
        }
        if out.iter().all(|o| distinct(point(o), point(&item))) {
            out.push(item);
        }
    }
    out
}

/// Whether two points lie in different places (max-norm distance in coordinates above 0.25).
pub(crate) fn distinct(a: &[f64], b: &[f64]) -> bool {
    a.iter().zip(b).any(|(x, y)| (x - y).abs() > 0.25)
}
