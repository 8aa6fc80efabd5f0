//! The marginal-likelihood tuner: templates from a search space, a stage-1
//! quasi-random batch evaluated by an [`EvidenceBackend`], and stage-2
//! refinement with argmin from the best distinct candidates.
//!
//! The search knows nothing about kernels beyond [`Template::ratio_config`]:
//! the evidence is the problem, the design and argmin are solvers over it.

pub mod basins;
pub mod batch;
pub mod candidate;
pub mod design;
pub mod families;
pub mod gradient;
pub mod landscape;
pub mod limits;
pub mod nesting;
pub mod orders;
pub mod output;
pub mod push;
pub mod refine;
pub mod region;
pub mod simplex;
pub mod space;
pub mod state;
pub mod stopping;
pub mod warm;

use crate::backend::{Evaluation, EvidenceBackend, Request, StatsBank};
use crate::basis::Basis;
use crate::config::{Diagnostics, Edge, KilcConfig, LocalOptimum};
use crate::error::{KilcError, Result};
use crate::evidence::source::StatisticsSource;
use crate::evidence::{Prepared, Statistics};
use crate::kernel::{family_by_name, FirLayout, KernelFamily, RangeKind, SearchContext, FAMILIES};
use candidate::{scaled_config, Candidate, ParamDef, Stage, Template, Transform};
use faer::c64;
use rayon::prelude::*;
use space::{ScaleUnits, SearchSpace};
use std::collections::HashMap;
use std::time::Instant;

/// One evaluated candidate with its outcome.
#[derive(Debug, Clone)]
pub struct Ranked {
    /// The candidate.
    pub candidate: Candidate,
    /// Log evidence and profiled gamma, or why it failed.
    pub outcome: std::result::Result<crate::backend::Evaluation, String>,
}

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

/// Scoring candidates of templates through any backend (the tuner's view of
/// [`EvidenceBackend::evaluate_configs`]).
pub trait CandidateEvaluation {
    /// Evaluate a batch of candidates (profiled noise); one result per candidate, in order.
    fn evaluate(&self, bank: &StatsBank, templates: &[Template], batch: &[Candidate]) -> Vec<Result<Evaluation>> {
        self.evaluate_with(bank, templates, batch, Request::default())
    }
    /// Evaluate a batch of candidates for a request (noise model, gradients).
    fn evaluate_with(&self, bank: &StatsBank, templates: &[Template], batch: &[Candidate], request: Request) -> Vec<Result<Evaluation>>;
}

impl<B: EvidenceBackend + ?Sized> CandidateEvaluation for B {
    fn evaluate_with(&self, bank: &StatsBank, templates: &[Template], batch: &[Candidate], request: Request) -> Vec<Result<Evaluation>> {
        let configs: Vec<Result<KilcConfig>> = batch.iter().map(|c| candidate_config(templates, c)).collect();
        let ok: Vec<KilcConfig> = configs.iter().filter_map(|c| c.as_ref().ok().cloned()).collect();
        let mut scored = self.evaluate_configs(bank, &ok, request).into_iter();
        configs
            .into_iter()
            .map(|c| c.and_then(|_| scored.next().unwrap_or_else(|| Err(KilcError::numerical("backend", "result missing")))))
            .collect()
    }
}

/// The ratio-form configuration of a candidate.
fn candidate_config(templates: &[Template], c: &Candidate) -> Result<KilcConfig> {
    let t = templates
        .get(c.template)
        .ok_or_else(|| KilcError::numerical("tuner", format!("candidate refers to template {} of {}", c.template, templates.len())))?;
    Ok(t.ratio_config(&c.x))
}

/// Evaluate one candidate on the CPU (the reference computation).
pub fn evaluate_one(bank: &StatsBank, templates: &[Template], cand: &Candidate) -> Result<Evaluation> {
    crate::evidence::bank::evaluate(bank, &candidate_config(templates, cand)?)
}

/// The families a search asks: those listed (in the space's order), then
/// every other registered family (which answers with no template unless the
/// space asks for it in its own way, as sums do).
fn family_order(space: &SearchSpace) -> Vec<&'static dyn KernelFamily> {
    let mut out: Vec<&'static dyn KernelFamily> = space.families.iter().filter_map(|f| family_by_name(f)).collect();
    for f in FAMILIES.iter().copied() {
        if !out.iter().any(|g| g.name() == f.name()) {
            out.push(f);
        }
    }
    out
}

/// The search context of a space (scale ranges converted with `scale_ref`).
pub fn search_context<'a>(space: &'a SearchSpace, zeros: &'a [c64], scale_ref: f64, seed: u64) -> SearchContext<'a> {
    let (slo, shi) = match space.units {
        ScaleUnits::Normalised => (space.scale().min / (scale_ref * scale_ref), space.scale().max / (scale_ref * scale_ref)),
        ScaleUnits::User => (space.scale().min, space.scale().max),
    };
    SearchContext {
        families: &space.families,
        sums: space.sums.as_deref(),
        scale: (slo, shi),
        rate: (space.beta().min, space.beta().max),
        correlation: (space.rho().min, space.rho().max),
        obf: &space.obf,
        zeros,
        seed,
    }
}

/// Templates of a search space; `scale_ref`, `alpha_ref` convert normalised ratios.
pub fn templates(space: &SearchSpace, zeros: &[c64], scale_ref: f64, alpha_ref: f64, seed: u64) -> Vec<(Template, Vec<Option<f64>>)> {
    let (alo, ahi) = match space.units {
        ScaleUnits::Normalised => (space.alpha().min / (alpha_ref * alpha_ref), space.alpha().max / (alpha_ref * alpha_ref)),
        ScaleUnits::User => (space.alpha().min, space.alpha().max),
    };
    let ctx = search_context(space, zeros, scale_ref, seed);
    let families = family_order(space);
    let per_family: Vec<_> = families.iter().map(|f| f.search_templates(&ctx)).collect();
    let nl = space.nonlinear.clone();
    let mut out = Vec::new();
    for &n_ac in &space.n_ac() {
        for &n_c in &space.n_c() {
            let layout = FirLayout { n_ac, n_c };
            for st in per_family.iter().flatten() {
                let hypers = st.kernel.family_impl().hyperparameters(&st.kernel);
                let mut params: Vec<ParamDef> = hypers
                    .iter()
                    .zip(st.bounds.iter().zip(&st.kinds))
                    .map(|(h, (&(lo, hi), &kind))| ParamDef { name: h.name.clone(), transform: h.transform, lo, hi, kind, design: None })
                    .collect();
                let mut fixed = st.fixed.clone();
                if !nl.is_empty() {
                    params.push(ParamDef { kind: RangeKind::Alpha, ..ParamDef::new("alpha", Transform::Log, alo, ahi) });
                    fixed.push(None);
                }
                let t = Template {
                    family: st.kernel.label(),
                    kernel: st.kernel.clone(),
                    layout,
                    nonlinear: nl.clone(),
                    params,
                    origin: st.origin.clone(),
                };
                out.push((t, fixed));
            }
        }
    }
    out
}

/// The stage-1 seed of a template: the run's seed mixed with what the template
/// is (kernel label, structure, origin), so that a template's design does not
/// change when other families or sums join the search.
pub(crate) fn design_seed(seed: u64, t: &Template) -> u64 {
    // FNV-1a over the template's identity.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let id = format!("{}|{}|{}|{}", t.family, t.layout.n_ac, t.layout.n_c, t.origin);
    for b in id.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    seed ^ h
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 1.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Run the whole search on statistics of the largest structure (FIR orders
/// can shrink at an edge but not grow: see [`tune_with`]).
pub fn tune(
    stats: &Statistics,
    space: &SearchSpace,
    zeros: &[c64],
    backend: &dyn EvidenceBackend,
    seed: u64,
    progress: Progress,
) -> Result<TuneResult> {
    tune_with(stats, None, space, zeros, backend, seed, progress, &warm::TuneOptions::default())
}

/// Rounds of comparing the kernels at the answer's structure (each new winner
/// gets its own structure search before the next round).
const COMPARE_ROUNDS: usize = 2;

/// Stage-2 optima within this many nats of the best are polished by Newton steps.
const POLISH_NATS: f64 = 20.0;

/// Stage-1 points of a template: `points`, more where it has more free dimensions.
fn points_for(space: &SearchSpace, fixed: &[Option<f64>]) -> usize {
    let free = fixed.iter().filter(|f| f.is_none()).count();
    space.points.max(space.points * free / 5)
}

/// Run the whole search; `source` rebuilds statistics when an FIR order grows
/// beyond the largest structure of `stats`; `opts` may warm-start it from a
/// previous optimum ([`warm`]).
#[allow(clippy::too_many_arguments)]
pub fn tune_with(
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
    let full = Basis { fir: Some(FirLayout { n_ac: space.max_n_ac(), n_c: space.max_n_c() }), nonlinear: space.nonlinear.clone() };
    if stats.basis != full {
        return Err(KilcError::input("space", "statistics do not match the search space's largest structure"));
    }
    space.check_length(stats.n_samples)?;
    let noise = space.noise();
    let request = Request { gradients: false, noise };
    let nf = full.n_fir();
    let scale_ref = median(stats.col_scale[..nf].to_vec());
    let alpha_ref = median(stats.col_scale[nf..].to_vec());
    let tmpl = templates(space, zeros, scale_ref, alpha_ref, seed);
    let layouts: Vec<(usize, usize)> = {
        let mut v: Vec<_> = tmpl.iter().map(|(t, _)| (t.layout.n_ac, t.layout.n_c)).collect();
        v.sort();
        v.dedup();
        v
    };
    let by_layout: HashMap<(usize, usize), Prepared> = layouts
        .par_iter()
        .map(|&(a, c)| {
            let sub = Basis { fir: Some(FirLayout { n_ac: a, n_c: c }), nonlinear: space.nonlinear.clone() };
            stats.subset(&sub).map(|s| ((a, c), Prepared::new(&s)))
        })
        .collect::<Result<_>>()?;
    let (mut templates, fixed): (Vec<Template>, Vec<Vec<Option<f64>>>) = tmpl.into_iter().unzip();
    if space.expand {
        limits::open(space, &mut templates);
    }
    // Stage 1 (a warm start shrinks the box designs and adds points around the start).
    let warm = opts.start.as_ref().map(|s| warm::plan(&templates, &fixed, s, space.points, seed)).unwrap_or_default();
    let mut batch = Vec::new();
    for (ti, t) in templates.iter().enumerate() {
        let n = points_for(space, &fixed[ti]);
        let n = if warm.matched > 0 { (n / warm::BOX_SHARE).max(1) } else { n };
        for x in design::points(t, &fixed[ti], n, design_seed(seed, t)) {
            batch.push(Candidate { template: ti, x, stage: Stage::Grid });
        }
    }
    batch.extend(warm.starts.iter().chain(&warm.centred).cloned());
    let total = batch.len();
    let bank = StatsBank { by_layout };
    let mut ranked = Vec::with_capacity(total);
    let chunk = 512;
    for (i, part) in batch.chunks(chunk).enumerate() {
        let res = backend.evaluate_with(&bank, &templates, part, request);
        for (c, r) in part.iter().zip(res) {
            ranked.push(Ranked { candidate: c.clone(), outcome: r.map_err(|e| e.to_string()) });
        }
        progress((i * chunk + part.len()).min(total), total, "stage 1: batch search");
    }
    trace(start, "stage 1");
    {}
    sort_ranked(&mut ranked);
    let order_limit = source.map_or(stats.n_samples, |s| s.shortest_trial()) / 3;
    let mut search = state::Search {
        stats,
        larger: None,
        source,
        space,
        noise,
        bank,
        templates,
        ranked,
        evaluations: total,
        order_limit,
        structures: layouts.iter().copied().collect(),
        wide: HashMap::new(),
        backend,
        seed,
        budget: space.max_evaluations,
    };
    // Stage 2: the best basin of the best templates, and their next basins.
    // A warm start's points come first.
    let mut starts = warm.starts.clone();
    starts.extend(basins::starts(&search.templates, &search.ranked, space.refine));
    // In parallel on the CPU, or in lockstep batches through a device backend (batch.rs).
    let refined: Vec<refine::Refinement> = batch::refine_all(
        backend,
        &search.bank,
        &search.templates,
        noise,
        &starts,
        |s| s.template,
        |s, point| refine::refine_runs_with(point, &search.templates, s, space.iterations, refine::RESTARTS, Stage::Refined),
    )
    .into_iter()
    .flatten()
    .collect();
    progress(total, total, "stage 2: refinement");
    trace(start, "stage 2");
    for r in &refined {
        search.evaluations += r.evaluations;
        search.ranked.push(state::record(r));
    }
    let mut refined = refined;
    refined.sort_by(|a, b| b.log_evidence.total_cmp(&a.log_evidence));
    // Newton polish for the optima within POLISH_NATS of the best (at most three).
    let top = refined.first().map_or(f64::NEG_INFINITY, |r| r.log_evidence);
    let polished: Vec<refine::Refinement> = refined
        .par_iter()
        .enumerate()
        .map(|(i, r)| {
            let near = i < 3 && r.log_evidence > top - POLISH_NATS;
            match search.bank.get(search.templates[r.candidate.template].layout) {
                Some(p) if near => refine::polish(p, &search.templates, r, noise),
                _ => r.clone(),
            }
        })
        .collect();
    for (a, b) in refined.iter().zip(&polished) {
        search.evaluations += b.evaluations - a.evaluations;
    }
    // Nested families inside the families that contain them, at each optimum's structure.
    let kernels = nesting::kernels(&search.templates);
    let mut polished = polished;
    let nested = nesting::nest(&mut search, &kernels, &polished);
    polished.extend(nested);
    trace(start, "nesting");
    let mut optima: Vec<&refine::Refinement> = polished.iter().collect();
    optima.sort_by(|a, b| b.log_evidence.total_cmp(&a.log_evidence));
    for r in optima.iter().take(3) {
        search.ranked.push(state::record(r));
    }
    let Some(first) = optima.first().map(|r| (*r).clone()) else {
        sort_ranked(&mut search.ranked);
        let why = search.ranked.first().and_then(|r| r.outcome.as_ref().err().cloned()).unwrap_or_default();
        return Err(KilcError::numerical("tuner", format!("every candidate failed (first reason: {why})")));
    };
    let mut local_optima: Vec<LocalOptimum> = Vec::new();
    for r in &optima {
        let t = &search.templates[r.candidate.template];
        let lo = LocalOptimum { family: t.family.clone(), structure: [t.layout.n_ac, t.layout.n_c], log_evidence: r.log_evidence };
        if !local_optima
            .iter()
            .any(|o| o.family == lo.family && o.structure == lo.structure && (o.log_evidence - lo.log_evidence).abs() < 1e-3)
        {
            local_optima.push(lo);
        }
    }
    // Pushing at the edges.
    progress(total, total, "pushing at edges");
    trace(start, "Newton polish");
    let (best, mut log) = push::push(&mut search, first);
    let best = limits::reach(&mut search, best);
    trace(start, "pushing");
    progress(total, total, "settling the FIR orders");
    let (mut best, moves) = orders::settle(&mut search, best);
    log.order_moves = moves;
    trace(start, "order line searches");
    // Edges the answer reached while its orders settled, then the basins.
    for _ in 0..3 {
        if search.exhausted() || !space.expand || !push::widen_edges(&mut search, &mut best, &mut log) {
            break;
        }
        let (b, moves) = orders::settle(&mut search, best);
        best = b;
        log.order_moves.extend(moves);
    }
    trace(start, "edges after settling");
    let mut best = if space.expand { orders::basin_check(&mut search, best) } else { best };
    trace(start, "FIR orders (basin check)");
    // Every kernel at the answer's structure; a new winner gets its own structure search.
    let mut families_at_answer = Vec::new();
    let mut starts_reaching_answer = 0;
    for round in 0..COMPARE_ROUNDS {
        let before = search.templates[best.candidate.template].clone();
        let entering = best.log_evidence;
        // Other structures of the answer's kernel, then every kernel at the answer's structure.
        if space.expand {
            best = stopping::structures(&mut search, best);
        }
        let (winner, table) = families::compare(&mut search, &kernels, best);
        families_at_answer = table;
        let (winner, hits) = stopping::agree(&mut search, winner);
        starts_reaching_answer = hits;
        best = winner;
        let t = &search.templates[best.candidate.template];
        let settled = nesting::same_kernel(&before, t) && before.layout == t.layout && best.log_evidence <= entering + stopping::HIT_NATS;
        if !space.expand || settled || round + 1 == COMPARE_ROUNDS {
            break;
        }
        // A new answer gets its own structure search before the next round.
        let (b, moves) = orders::settle(&mut search, best);
        log.order_moves.extend(moves);
        best = orders::basin_check(&mut search, b);
    }
    trace(start, "families at the answer");
    // Edges the final answer reached (its own boxes widened where the user gave no range).
    for _ in 0..3 {
        if search.exhausted() || !space.expand || !push::widen_edges(&mut search, &mut best, &mut log) {
            break;
        }
    }
    let best = limits::reach(&mut search, best);
    // Where pushing moved the answer (its short refinements are not polished),
    // Newton steps finish it.
    let best = match search.bank.get(search.templates[best.candidate.template].layout) {
        Some(p) if best.hessian_pd != Some(true) => {
            // The final polish's Hessians through the backend (one batch of 2 d gradients each).
            let (bank, templates, ti) = (&search.bank, &search.templates, best.candidate.template);
            let hess = |x: &[f64], free: &[usize]| gradient::hessian_on(backend, bank, templates, ti, x, free, noise);
            let b = refine::polish_with(p, &search.templates, &best, noise, &hess);
            search.evaluations += b.evaluations;
            search.ranked.push(state::record(&b));
            b
        }
        _ => best,
    };
    // Where the polish ends short of convergence (a stiff ridge whose gradients
    // and finite-difference Hessians it cannot trust), the values decide: a
    // simplex run, then the polish again from where it ends.
    let tol = 1e-4 * best.log_evidence.abs().max(1.0);
    let best = match search.bank.get(search.templates[best.candidate.template].layout) {
        Some(p) if best.free_gradient_norm > tol && !search.exhausted() => {
            let ti = best.candidate.template;
            let s = simplex::nelder_mead(p, &search.templates[ti], &best, noise);
            search.evaluations += s.evaluations;
            if s.log_evidence > best.log_evidence {
                let (bank, templates) = (&search.bank, &search.templates);
                let hess = |x: &[f64], free: &[usize]| gradient::hessian_on(backend, bank, templates, ti, x, free, noise);
                let mut s = s;
                s.evaluations = 0;
                // The simplex's point has no gradient of its own: the polish starts by evaluating it.
                let point = gradient::evaluate_point(p, &search.templates[ti], &s.candidate.x, noise);
                if let Ok((lp, gamma, g)) = point {
                    (s.log_evidence, s.gamma, s.gradient) = (lp, gamma, g);
                }
                let b = refine::polish_with(p, &search.templates, &s, noise, &hess);
                search.evaluations += b.evaluations + 1;
                search.ranked.push(state::record(&b));
                if b.log_evidence >= s.log_evidence {
                    b
                } else {
                    search.ranked.push(state::record(&s));
                    s
                }
            } else {
                best
            }
        }
        _ => best,
    };
    trace(start, "final polish");
    let state::Search { bank, templates, mut ranked, evaluations, structures, order_limit, .. } = search;
    sort_ranked(&mut ranked);
    let t = &templates[best.candidate.template];
    let ratio = t.ratio_config(&best.candidate.x);
    let mut best_cfg = scaled_config(&ratio, best.gamma);
    let (region, region_pd) =
        // The region's Hessian through the backend.
        match bank.get(t.layout).map(|_| {
            let hess = |x: &[f64], free: &[usize]| gradient::hessian_on(backend, &bank, &templates, best.candidate.template, x, free, noise);
            region::laplace_region_with(t, &best.candidate.x, best.gamma, region::Z95, &hess)
        }) {
            Some(Ok((iv, pd))) => (iv, Some(pd)),
            _ => (vec![], None),
        };
    trace(start, "Laplace region");
    // The landscape's window from the region: sigma in coordinates from the 95 % interval.
    let sigma = |name: &str| -> Option<f64> {
        let (iv, p) = (region.iter().find(|iv| iv.name == name)?, t.params.iter().find(|p| p.name == name)?);
        let unit = if p.transform.is_scale() { best.gamma } else { 1.0 };
        let (a, b) = (p.transform.coord(iv.lo / unit), p.transform.coord(iv.hi / unit));
        Some((b - a).abs() / (2.0 * region::Z95))
    };
    let landscape = landscape::slice(&bank, &templates, backend, &best.candidate, 21, best.gamma, &sigma, request);
    trace(start, "landscape");
    let limits = bank.get(t.layout).map(|p| limit_gaps(p, t, &best, noise)).unwrap_or_default();
    let mut diagnostics = diagnose(space, t, &best, &log, region_pd, local_optima, &structures, &limits, order_limit);
    diagnostics.families_at_answer = families_at_answer;
    diagnostics.starts_reaching_answer = starts_reaching_answer;
    if starts_reaching_answer < stopping::AGREEING_STARTS {
        diagnostics.warnings.push(format!(
            "the answer was reached from {starts_reaching_answer} independent start(s), fewer than the {} the stopping rule asks for: another basin may be better",
            stopping::AGREEING_STARTS
        ));
    }
    let elapsed_s = start.elapsed().as_secs_f64();
    best_cfg.log_evidence = Some(best.log_evidence);
    best_cfg.candidates_evaluated = Some(evaluations);
    best_cfg.elapsed_s = Some(elapsed_s);
    best_cfg.backend = Some(backend.name());
    best_cfg.precision = Some(backend.precision().into());
    best_cfg.diagnostics = Some(diagnostics);
    Ok(TuneResult { templates, ranked, best: best_cfg, evaluations, elapsed_s, backend: backend.name(), region, region_pd, landscape })
}

/// A change of the log evidence (nats) up to an open limit below which the evidence is flat there.
const LIMIT_FLAT: f64 = 0.01;
/// Distance (natural units) of a box's bound from an open limit within which [`limit_gaps`] looks at the limit.
const LIMIT_NEAR: f64 = 1e-3;
/// Distance (natural units) from an open limit at which [`limit_gaps`] evaluates.
const LIMIT_PROBE: f64 = 1e-9;

/// For each decay rate, correlation or pole on the edge of its box next to
/// its open limit (1 for rates, -1 or 1 for correlations): how much the log
/// evidence changes from the answer to within [`LIMIT_PROBE`] of the limit,
/// the other hyperparameters held. A change of a few thousandths says the
/// evidence is flat up to the limit: the answer is the limit itself.
/// The map holds, per parameter name, the limit and the change.
fn limit_gaps(
    prepared: &Prepared,
    t: &Template,
    best: &refine::Refinement,
    noise: crate::evidence::bank::Noise,
) -> HashMap<String, (f64, f64)> {
    let mut out = HashMap::new();
    for (i, side) in push::edges(t, &best.candidate.x) {
        let p = &t.params[i];
        let Some(open) = limits::open_limit(p.transform, side) else { continue };
        // The probe, LIMIT_PROBE inside the limit.
        let limit = if side == push::Side::High { open - LIMIT_PROBE } else { open + LIMIT_PROBE };
        // Only a bound next to the limit (a pushed box, not a user's range inside it).
        let (lo, hi) = (p.lo.min(p.hi), p.lo.max(p.hi));
        let bound = p.transform.value(if side == push::Side::Low { lo } else { hi });
        if (bound - limit).abs() > LIMIT_NEAR {
            continue;
        }
        let mut x = best.candidate.x.clone();
        x[i] = p.transform.coord(limit);
        if let Ok(e) = crate::evidence::bank::evaluate_noise_on(prepared, &t.ratio_config(&x), noise) {
            out.insert(p.name.clone(), (open, e.log_evidence - best.log_evidence));
        }
    }
    out
}

/// With `KILC_TIMING` set, one line on stderr: the seconds since `start` at the end of a phase.
fn trace(start: Instant, phase: &str) {
    if std::env::var_os("KILC_TIMING").is_some() {
        eprintln!("timing: {phase} done at {:.2} s", start.elapsed().as_secs_f64());
    }
}

/// The `diagnostics` of the answer.
#[allow(clippy::too_many_arguments)]
fn diagnose(
    space: &SearchSpace,
    t: &Template,
    best: &refine::Refinement,
    log: &push::PushLog,
    region_pd: Option<bool>,
    local_optima: Vec<LocalOptimum>,
    structures: &std::collections::BTreeSet<(usize, usize)>,
    limits: &HashMap<String, (f64, f64)>,
    order_limit: usize,
) -> Diagnostics {
    let mut d = Diagnostics {
        gradient_norm: best.free_gradient_norm,
        hessian_positive_definite: region_pd.or(best.hessian_pd),
        local_optima,
        structures: structures.iter().map(|&(a, c)| [a, c]).collect(),
        widened: log.widened.clone(),
        ..Default::default()
    };
    for (i, side) in push::edges(t, &best.candidate.x) {
        let p = &t.params[i];
        let key = (p.name.clone(), side);
        let stop = if !space.expand {
            push::Stop::Off
        } else if push::user_given(space, p.kind) {
            push::Stop::UserRange
        } else {
            log.stopped.get(&key).copied().unwrap_or(if log.out_of_budget { push::Stop::Budget } else { push::Stop::Late })
        };
        let (lo, hi) = (p.lo.min(p.hi), p.lo.max(p.hi));
        let unit = if p.transform.is_scale() { best.gamma } else { 1.0 };
        let bound = p.transform.value(if side == push::Side::Low { lo } else { hi }) * unit;
        let reason = match limits.get(&p.name) {
            Some(&(limit, gap)) if gap.abs() < LIMIT_FLAT => format!(
                "{}; flat up to the limit {limit}: the evidence there differs by {gap:+.1e} nats, so the optimum is the limit itself",
                stop.word()
            ),
            Some(&(limit, gap)) => format!("{}; the evidence at the limit {limit} differs by {gap:+.3} nats", stop.word()),
            None => stop.word().to_string(),
        };
        d.warnings.push(format!(
            "{} is on the {} bound {} of its range ({reason})",
            p.name,
            if side == push::Side::Low { "lower" } else { "upper" },
            crate::data::fmt(bound),
        ));
        d.edges.push(Edge { name: p.name.clone(), bound, reason });
    }
    let (ac, c) = (t.layout.n_ac, t.layout.n_c);
    for (name, causal, grow) in [("n_c grow", true, true), ("n_ac grow", false, true)] {
        let here = if causal { c } else { ac };
        let largest = structures.iter().map(|&(a, cc)| if causal { cc } else { a }).max().unwrap_or(here);
        if grow && here == largest {
            let why = if !space.expand {
                "expand = false".to_string()
            } else {
                log.structure_stops.get(name).cloned().unwrap_or_else(|| "evaluation budget (max_evaluations)".into())
            };
            // Growing that stopped for lack of gain is an answer, not an edge.
            if !why.starts_with("gain") {
                let line = format!("{} = {here} is the largest order tried ({why})", if causal { "n_c" } else { "n_ac" });
                d.warnings.push(line.clone());
                d.structure_edges.push(line);
            }
        }
    }
    if space.expand && ac + c >= order_limit && space.n_ac_given.is_none() && space.n_c_given.is_none() {
        let line = format!(
            "n_ac + n_c = {} is the order limit (a third of the shortest trial's samples): larger structures are not tried, to keep the problem well posed",
            ac + c
        );
        d.warnings.push(line.clone());
        d.structure_edges.push(line);
    }
    let tol = 1e-4 * best.log_evidence.abs().max(1.0);
    if best.free_gradient_norm > tol {
        d.warnings.push(format!("stage 2 did not converge: gradient norm {:.3e} (tolerance {:.1e})", best.free_gradient_norm, tol));
    }
    if d.hessian_positive_definite == Some(false) {
        d.warnings.push("the Hessian of the log evidence at the optimum is not negative definite: the optimum is a ridge or a saddle, and there is no Laplace region".into());
    }
    d
}

/// Best first; failures last (in their original order).
pub fn sort_ranked(r: &mut [Ranked]) {
    r.sort_by(|a, b| match (&a.outcome, &b.outcome) {
        (Ok(x), Ok(y)) => y.log_evidence.total_cmp(&x.log_evidence),
        (Ok(_), Err(_)) => std::cmp::Ordering::Less,
        (Err(_), Ok(_)) => std::cmp::Ordering::Greater,
        (Err(_), Err(_)) => std::cmp::Ordering::Equal,
    });
}
