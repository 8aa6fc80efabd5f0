//! The marginal-likelihood tuner: templates from a search space, a stage-1
//! quasi-random batch evaluated by an [`EvidenceBackend`], and stage-2
//! refinement with argmin from the best distinct candidates.
//!
//! The search knows nothing about kernels beyond [`Template::ratio_config`]:
//! the evidence is the problem, the design and argmin are solvers over it.

pub mod candidate;
pub mod design;
pub mod gradient;
pub mod landscape;
pub mod output;
pub mod refine;
pub mod region;
pub mod space;
pub mod warm;

use crate::backend::{Evaluation, EvidenceBackend, StatsBank};
use crate::basis::Basis;
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::evidence::{Prepared, Statistics};
use crate::kernel::{family_by_name, FirLayout, KernelFamily, SearchContext, FAMILIES};
use candidate::{scaled_config, Candidate, ParamDef, Template, Transform};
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

pub use crate::kernel::obf::poles_from_zeros;

/// Scoring candidates of templates through any backend (the tuner's view of
/// [`EvidenceBackend::evaluate_configs`]).
pub trait CandidateEvaluation {
    /// Evaluate a batch of candidates; one result per candidate, in order.
    fn evaluate(&self, bank: &StatsBank, templates: &[Template], batch: &[Candidate]) -> Vec<Result<Evaluation>>;
}

impl<B: EvidenceBackend + ?Sized> CandidateEvaluation for B {
    fn evaluate(&self, bank: &StatsBank, templates: &[Template], batch: &[Candidate]) -> Vec<Result<Evaluation>> {
        let configs: Vec<Result<KilcConfig>> = batch.iter().map(|c| candidate_config(templates, c)).collect();
        let ok: Vec<KilcConfig> = configs.iter().filter_map(|c| c.as_ref().ok().cloned()).collect();
        let mut scored = self.evaluate_configs(bank, &ok, false).into_iter();
        configs.into_iter().map(|c| c.and_then(|_| scored.next().unwrap_or_else(|| Err(KilcError::numerical("backend", "result missing"))))).collect()
    }
}

/// The ratio-form configuration of a candidate.
fn candidate_config(templates: &[Template], c: &Candidate) -> Result<KilcConfig> {
    let t = templates.get(c.template).ok_or_else(|| {
        KilcError::numerical("tuner", format!("candidate refers to template {} of {}", c.template, templates.len()))
    })?;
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
        ScaleUnits::Normalised => (space.scale.min / (scale_ref * scale_ref), space.scale.max / (scale_ref * scale_ref)),
        ScaleUnits::User => (space.scale.min, space.scale.max),
    };
    SearchContext {
        families: &space.families,
        sums: space.sums.as_deref(),
        scale: (slo, shi),
        rate: (space.beta.min, space.beta.max),
        correlation: (space.rho.min, space.rho.max),
        obf: &space.obf,
        zeros,
        seed,
    }
}

/// Templates of a search space; `scale_ref`, `alpha_ref` convert normalised ratios.
pub fn templates(space: &SearchSpace, zeros: &[c64], scale_ref: f64, alpha_ref: f64, seed: u64) -> Vec<(Template, Vec<Option<f64>>)> {
    let (alo, ahi) = match space.units {
        ScaleUnits::Normalised => (space.alpha.min / (alpha_ref * alpha_ref), space.alpha.max / (alpha_ref * alpha_ref)),
        ScaleUnits::User => (space.alpha.min, space.alpha.max),
    };
    let ctx = search_context(space, zeros, scale_ref, seed);
    let families = family_order(space);
    let per_family: Vec<_> = families.iter().map(|f| f.search_templates(&ctx)).collect();
    let nl = space.nonlinear.clone();
    let mut out = Vec::new();
    for &n_ac in &space.n_ac {
        for &n_c in &space.n_c {
            let layout = FirLayout { n_ac, n_c };
            for st in per_family.iter().flatten() {
                let hypers = st.kernel.family_impl().hyperparameters(&st.kernel);
                let mut params: Vec<ParamDef> = hypers
                    .iter()
                    .zip(&st.bounds)
                    .map(|(h, &(lo, hi))| ParamDef { name: h.name.clone(), transform: h.transform, lo, hi })
                    .collect();
                let mut fixed = st.fixed.clone();
                if !nl.is_empty() {
                    params.push(ParamDef::new("alpha", Transform::Log, alo, ahi));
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
fn design_seed(seed: u64, t: &Template) -> u64 {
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

/// Run the whole search on statistics of the largest structure.
pub fn tune(
    stats: &Statistics,
    space: &SearchSpace,
    zeros: &[c64],
    backend: &dyn EvidenceBackend,
    seed: u64,
    progress: Progress,
) -> Result<TuneResult> {
    tune_with(stats, space, zeros, backend, seed, progress, &warm::TuneOptions::default())
}

/// [`tune`] with options: a warm start from a previous optimum ([`warm`]).
pub fn tune_with(
    stats: &Statistics,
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
    let bank = StatsBank { by_layout };
    let (templates, fixed): (Vec<Template>, Vec<Vec<Option<f64>>>) = tmpl.into_iter().unzip();
    // Stage 1 (a warm start shrinks the box designs and adds points around the start).
    let warm = opts.start.as_ref().map(|s| warm::plan(&templates, &fixed, s, space.points, seed)).unwrap_or_default();
    let mut batch = Vec::new();
    for (ti, t) in templates.iter().enumerate() {
        for x in design::points(t, &fixed[ti], if warm.matched > 0 { warm.box_points } else { space.points }, design_seed(seed, t)) {
            batch.push(Candidate { template: ti, x, stage: "grid" });
        }
    }
    batch.extend(warm.starts.iter().chain(&warm.centred).cloned());
    let total = batch.len();
    let mut ranked = Vec::with_capacity(total);
    let chunk = 512;
    for (i, part) in batch.chunks(chunk).enumerate() {
        let res = backend.evaluate(&bank, &templates, part);
        for (c, r) in part.iter().zip(res) {
            ranked.push(Ranked { candidate: c.clone(), outcome: r.map_err(|e| e.to_string()) });
        }
        progress((i * chunk + part.len()).min(total), total, "stage 1: batch search");
    }
    let mut evaluations = total;
    sort_ranked(&mut ranked);
    // Stage 2: refine the best distinct candidates (best of distinct templates).
    let mut starts: Vec<Candidate> = warm.starts.clone();
    for r in &ranked {
        if starts.len() >= space.refine + warm.starts.len() {
            break;
        }
        if r.outcome.is_ok() && !starts.iter().any(|s| s.template == r.candidate.template) {
            starts.push(r.candidate.clone());
        }
    }
    let refined: Vec<(Vec<Ranked>, usize)> = starts.par_iter().map(|s| refine::refine(&bank, &templates, s, space.iterations)).collect();
    for (rs, n) in refined {
        evaluations += n;
        ranked.extend(rs);
    }
    progress(total, total, "stage 2: refinement");
    sort_ranked(&mut ranked);
    let best_r = ranked.first().filter(|r| r.outcome.is_ok()).ok_or_else(|| {
        let why = ranked.first().and_then(|r| r.outcome.as_ref().err().cloned()).unwrap_or_default();
        KilcError::numerical("tuner", format!("every candidate failed (first reason: {why})"))
    })?;
    let t = &templates[best_r.candidate.template];
    let eval = best_r.outcome.clone().map_err(|e| KilcError::numerical("tuner", e))?;
    let mut best = scaled_config(&t.ratio_config(&best_r.candidate.x), eval.gamma);
    let region = bank
        .get(t.layout)
        .and_then(|p| region::laplace_region(p, t, &best_r.candidate.x, eval.gamma, region::Z95).ok())
        .unwrap_or_default();
    let landscape = landscape::slice(&bank, &templates, backend, &best_r.candidate, 21, eval.gamma);
    let elapsed_s = start.elapsed().as_secs_f64();
    best.log_evidence = Some(eval.log_evidence);
    best.candidates_evaluated = Some(evaluations);
    best.elapsed_s = Some(elapsed_s);
    best.backend = Some(backend.name());
    best.precision = Some(backend.precision().into());
    Ok(TuneResult { templates, ranked, best, evaluations, elapsed_s, backend: backend.name(), region, landscape })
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
