//! The marginal-likelihood tuner: templates from a search space, a stage-1
//! quasi-random batch evaluated by an [`EvidenceBackend`], and stage-2
//! refinement with argmin from the best distinct candidates.
//!
//! The search knows nothing about kernels beyond `Template::ratio_config`:
//! the score is the problem (the log evidence, or `-N/2 ln GCV`, `-SURE /
//! (2 sigma^2)` or `-N/2 ln(CV / N)` where the space sets `criterion`:
//! `Objective`), the
//! design and argmin are solvers over it.

pub(crate) mod answer;
pub(crate) mod basins;
pub(crate) mod batch;
internal! { mod candidate; }
internal! { mod design; }
pub(crate) mod diagnostics;
pub(crate) mod edges;
internal! { mod evaluate; }
pub(crate) mod families;
pub(crate) mod finish;
internal! { mod gradient; }
internal! { mod landscape; }
pub(crate) mod lattice;
pub(crate) mod limits;
pub(crate) mod local;
internal! { mod map; }
pub(crate) mod multistart;
internal! { mod neighbourhood; }
pub(crate) mod nesting;
pub(crate) mod orders;
pub mod output;
pub(crate) mod plane;
pub(crate) mod push;
pub(crate) mod refine;
internal! { mod region; }
internal! { mod simplex; }
pub mod space;
pub(crate) mod space_forms;
pub(crate) mod stage1;
pub(crate) mod state;
internal! { mod stopping; }
pub(crate) mod structure;
internal! { mod templates; }
pub(crate) mod timing;
pub(crate) mod tuner;
pub(crate) mod warm;

pub use evaluate::{evaluate_one, sort_ranked, CandidateEvaluation, Ranked};
pub use templates::templates;
pub use tuner::Tuner;

use crate::backend::{EvidenceBackend, Request};
use crate::config::KilcConfig;
use crate::error::Result;
use crate::evidence::bank::Objective;
use crate::evidence::source::StatisticsSource;
use crate::evidence::Statistics;
use candidate::{scaled_config, Template};
use faer::c64;
use space::SearchSpace;
use std::time::Instant;

/// The result of a search.
#[derive(Debug, Clone)]
pub struct TuneResult {
    /// Templates the candidates refer to.
    pub templates: Vec<Template>,
    /// Every evaluated candidate, best first, failures last.
    pub ranked: Vec<Ranked>,
    /// The best configuration in the user's units, annotated.
    pub best: KilcConfig,
    /// Number of evidence evaluations (stage 1 and 2).
    pub evaluations: usize,
    /// Wall time in seconds.
    pub elapsed_s: f64,
    /// Backend name.
    pub backend: String,
    /// A two-parameter slice of the evidence through the optimum (for the landscape figure).
    pub landscape: Option<landscape::Slice>,
    /// 95 % Laplace intervals of the best candidate's hyperparameters (empty when unavailable).
    pub region: Vec<region::Interval>,
    /// Whether the negative Hessian at the optimum is positive definite (`None`: not computed).
    pub region_pd: Option<bool>,
    /// What the search maximised (the log evidence by default).
    pub objective: Objective,
    /// The answer's score for that objective (see `Objective`).
    pub score: f64,
    /// The structure map of the answer's structure search, where it applied (`map`).
    pub structure_map: Option<map::StructureMap>,
}

impl TuneResult {
    /// The configuration of a ranked entry in the user's units (None when it failed).
    pub fn config_of(&self, r: &Ranked) -> Option<KilcConfig> {
        let t = &self.templates[r.candidate.template];
        r.outcome.as_ref().ok().map(|e| scaled_config(&t.ratio_config(&r.candidate.x), e.gamma))
    }
}

/// Progress reporting hook: (done, total, stage).
pub type Progress<'a> = &'a (dyn Fn(usize, usize, &str) + Sync);

#[allow(clippy::too_many_arguments)]
fn search(
    stats: &Statistics,
    source: Option<&dyn StatisticsSource>,
    space: &SearchSpace,
    zeros: &[c64],
    backend: &dyn EvidenceBackend,
    seed: u64,
    progress: Progress,
    opts: &warm::TuneOptions,
) -> Result<TuneResult> {
    let start = Instant::now();
    space.validate()?;
    let run = Shared { source, zeros, backend, seed, progress, opts, start };
    // SURE without a given noise variance: the evidence optimum's gamma, found first.
    let sure_sigma2 = if space.rule().needs_evidence_first(space.noise_variance) {
        let evidence_space = SearchSpace { criterion: space::Criterion::Evidence, ..space.clone() };
        let first = search_sets(stats, &evidence_space, &run, Objective::EVIDENCE)?;
        Some((first.best.gamma, first.evaluations))
    } else {
        None
    };
    let objective = space.objective(sure_sigma2.map(|s| s.0))?;
    let mut res = search_sets(stats, space, &run, objective)?;
    if let Some((_, first)) = sure_sigma2 {
        res.evaluations += first;
        res.best.candidates_evaluated = Some(res.evaluations);
    }
    Ok(res)
}

/// What every search of one tune shares (see [`Tuner`]).
struct Shared<'a> {
    source: Option<&'a dyn StatisticsSource>,
    zeros: &'a [c64],
    backend: &'a dyn EvidenceBackend,
    seed: u64,
    progress: Progress<'a>,
    opts: &'a warm::TuneOptions,
    start: Instant,
}

/// One search per set of nonlinear columns where the space lists several
/// (each on the subset of `stats` for its set), the answer the best set's,
/// with every set's optimum in `diagnostics.nonlinear_sets`; one search otherwise.
fn search_sets(stats: &Statistics, space: &SearchSpace, run: &Shared, objective: Objective) -> Result<TuneResult> {
    if !space.nonlinear.is_choice() {
        return search_once(stats, space, run, objective);
    }
    let mut results = Vec::with_capacity(space.nonlinear.sets.len());
    for set in &space.nonlinear.sets {
        let sub = SearchSpace { nonlinear: space::NonlinearSets::one(set.clone()), ..space.clone() };
        let basis = crate::basis::Basis { fir: stats.basis.fir, nonlinear: set.clone() };
        results.push(search_once(&stats.subset(&basis)?, &sub, run, objective)?);
    }
    let evaluations: usize = results.iter().map(|r| r.evaluations).sum();
    let mut table: Vec<crate::config::SetOptimum> = results
        .iter()
        .map(|r| crate::config::SetOptimum {
            nonlinear: r.best.nonlinear.clone(),
            family: r.best.kernel.label(),
            structure: [r.best.n_ac.unwrap_or(0), r.best.n_c.unwrap_or(0)],
            score: r.score,
        })
        .collect();
    table.sort_by(|a, b| b.score.total_cmp(&a.score));
    // The first set wins a tie (the order of the space file).
    let winner = (0..results.len()).fold(0, |b, i| if results[i].score > results[b].score { i } else { b });
    let mut best = results.swap_remove(winner);
    best.evaluations = evaluations;
    best.best.candidates_evaluated = Some(evaluations);
    if let Some(d) = best.best.diagnostics.as_mut() {
        d.nonlinear_sets = table;
    }
    Ok(best)
}

/// One search for one objective and one set of nonlinear columns (see [`Tuner`]).
fn search_once(stats: &Statistics, space: &SearchSpace, run: &Shared, objective: Objective) -> Result<TuneResult> {
    let Shared { source, zeros, backend, seed, progress, opts, start } = *run;
    let inputs = stage1::Inputs { stats, source, space, zeros, backend, seed, objective };
    let stage1::Designed { mut search, warm_starts } = stage1::design(&inputs, progress, opts, start)?;
    let local = local::refine(&mut search, &warm_starts, progress)?;
    search.trace("Newton polish");
    let (best, mut log) = structure::search_structure(&mut search, local.best, progress);
    let answer = answer::settle_answer(&mut search, &local.kernels, &local.independent, best, &mut log);
    let best = finish::polish(&mut search, answer.best.clone(), &mut log);
    let objective = search.objective();
    let request = Request { gradients: false, objective };
    diagnostics::trace_work(search.work_by_size());
    let state::Finished { bank, templates, mut ranked, evaluations, structures, order_limit, started, map: structure_map, budget } =
        search.finish();
    sort_ranked(&mut ranked);
    let t = &templates[best.candidate.template];
    // The map's figure marks the tune's answer (the answer phase can move on
    // from the structure the map ended at).
    let structure_map = structure_map.map(|mut m| {
        m.answer = Some((t.layout.n_ac, t.layout.n_c));
        m
    });
    let ratio = t.ratio_config(&best.candidate.x);
    let mut best = best;
    best.gamma = objective.rule().answer_gamma(&bank, &ratio, best.gamma)?;
    let mut best_cfg = scaled_config(&ratio, best.gamma);
    let evidence_search = objective.noise().is_some();
    let (region, region_pd) =
        // The region's Hessian through the backend; a Laplace region is the evidence's only.
        match bank.get(t.layout).filter(|_| evidence_search).map(|_| {
            let hess = |x: &[f64], free: &[usize]| gradient::hessian_on(backend, &bank, &templates, best.candidate.template, x, free, objective);
            region::laplace_region_with(t, &best.candidate.x, best.gamma, region::Z95, &hess)
        }) {
            Some(Ok((iv, pd))) => (iv, Some(pd)),
            _ => (vec![], None),
        };
    diagnostics::trace(started, "Laplace region", evaluations);
    // The landscape's window from the region: sigma in coordinates from the 95 % interval.
    let sigma = |name: &str| -> Option<f64> {
        let (iv, p) = (region.iter().find(|iv| iv.name == name)?, t.params.iter().find(|p| p.name == name)?);
        let unit = if p.transform.is_scale() { best.gamma } else { 1.0 };
        let (a, b) = (p.transform.coord(iv.lo / unit), p.transform.coord(iv.hi / unit));
        Some((b - a).abs() / (2.0 * region::Z95))
    };
    let landscape =
        if evidence_search { landscape::slice(&bank, &templates, backend, &best.candidate, 21, best.gamma, &sigma, request) } else { None };
    diagnostics::trace(started, "landscape", evaluations);
    let limits = diagnostics::limit_gaps(backend, &bank, &templates, &best, objective);
    let mut diagnostics = diagnostics::diagnose(space, t, &best, &log, region_pd, local.optima, &structures, &limits, order_limit);
    diagnostics::stopping_rule(
        &mut diagnostics,
        answer.families_at_answer,
        answer.starts_reaching_answer,
        answer.unseen_basin_chance,
        answer.starts_since_answer,
        evaluations >= budget,
    );
    diagnostics.runners_up = diagnostics::runners_up(&templates, &ranked, &best, RUNNER_UP_NATS);
    diagnostics.structure_map = structure_map.as_ref().map(|m| crate::config::MapSummary {
        screened: m.screened.len(),
        profiled: m.profiled.len(),
        lines: m.lines,
        margin: map::MARGIN,
    });
    let elapsed_s = start.elapsed().as_secs_f64();
    record_criterion(&mut best_cfg, &bank, &ratio, space, objective, best.score)?;
    best_cfg.candidates_evaluated = Some(evaluations);
    best_cfg.elapsed_s = Some(elapsed_s);
    best_cfg.backend = Some(backend.name());
    best_cfg.precision = Some(backend.precision().into());
    best_cfg.diagnostics = Some(diagnostics);
    Ok(TuneResult {
        templates,
        ranked,
        best: best_cfg,
        evaluations,
        elapsed_s,
        backend: backend.name(),
        region,
        region_pd,
        landscape,
        objective,
        score: best.score,
        structure_map,
    })
}

/// Runners-up within this many nats of the answer go to `diagnostics.runners_up`.
pub const RUNNER_UP_NATS: f64 = 2.0;

/// Record in `best` what the search maximised: the criterion, its value in
/// its own units (GCV, SURE and trial CV in `Y^2`), SURE's noise variance,
/// and the log evidence (profiled at the answer's ratios, for comparison,
/// where the criterion is not the evidence): [`crate::evidence::criterion::Rule::record`].
fn record_criterion(
    best: &mut KilcConfig,
    bank: &crate::evidence::bank::StatsBank,
    ratio: &KilcConfig,
    space: &SearchSpace,
    objective: Objective,
    score: f64,
) -> Result<()> {
    best.criterion = Some(space.criterion);
    objective.rule().record(best, bank, ratio, objective, score)
}
