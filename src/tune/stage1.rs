//! Phase 1, the design: templates of the space (boxes opened to their limits
//! where the user gave no range), statistics per default structure, and one
//! quasi-random batch over every template evaluated through the backend
//! (a warm start shrinks the box designs and adds points around the start).
//! It makes the search state every later phase takes.
use super::candidate::{Candidate, Stage, Template};
use super::evaluate::{sort_ranked, CandidateEvaluation, Ranked};
use super::space::SearchSpace;
use super::state::Search;
use super::{design, limits, templates, warm, Progress};
use crate::backend::{EvidenceBackend, Request, StatsBank};
use crate::basis::Basis;
use crate::error::{KilcError, Result};
use crate::evidence::source::StatisticsSource;
use crate::evidence::{Prepared, Statistics};
use crate::kernel::FirLayout;
use faer::c64;
use rayon::prelude::*;
use std::collections::HashMap;
use std::time::Instant;

/// Candidates per backend batch of the design.
const CHUNK: usize = 512;

/// What the design phase hands on: the search state and the warm start's own points.
pub struct Designed<'a> {
    /// The search state (statistics, templates, the design's ranking).
    pub search: Search<'a>,
    /// A warm start's points (the first starts of the local refinement).
    pub warm_starts: Vec<Candidate>,
}

/// The inputs of a search: what it searches and on what.
pub struct Inputs<'a> {
    /// Statistics of the space's largest default structure.
    pub stats: &'a Statistics,
    /// Where larger statistics come from (none: FIR orders only shrink).
    pub source: Option<&'a dyn StatisticsSource>,
    /// The search space.
    pub space: &'a SearchSpace,
    /// Zeros of the plant (OBF pole designs).
    pub zeros: &'a [c64],
    /// The evidence backend.
    pub backend: &'a dyn EvidenceBackend,
    /// The run's seed.
    pub seed: u64,
    /// What the evaluations score ([`SearchSpace::objective`]).
    pub objective: crate::evidence::bank::Objective,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 1.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Stage-1 points of a template: `points`, more where it has more free dimensions.
fn points_for(space: &SearchSpace, fixed: &[Option<f64>]) -> usize {
    let free = fixed.iter().filter(|f| f.is_none()).count();
    space.points.max(space.points * free / 5)
}

/// Validate the inputs, build the templates and evaluate the design.
pub fn design<'a>(input: &Inputs<'a>, progress: Progress, opts: &warm::TuneOptions, started: Instant) -> Result<Designed<'a>> {
    let Inputs { stats, source, space, zeros, backend, seed, .. } = *input;
    space.validate()?;
    let full = Basis { fir: Some(FirLayout { n_ac: space.max_n_ac(), n_c: space.max_n_c() }), nonlinear: space.nonlinear.union() };
    if stats.basis != full {
        return Err(KilcError::input("space", "statistics do not match the search space's largest structure"));
    }
    space.check_length(stats.n_samples)?;
    let objective = input.objective;
    let request = Request { gradients: false, objective };
    let nf = full.n_fir();
    let scale_ref = median(stats.col_scale[..nf].to_vec());
    let alpha_ref = median(stats.col_scale[nf..].to_vec());
    let tmpl = templates::templates(space, zeros, scale_ref, alpha_ref, seed);
    let layouts: Vec<(usize, usize)> = {
        let mut v: Vec<_> = tmpl.iter().map(|(t, _)| (t.layout.n_ac, t.layout.n_c)).collect();
        v.sort();
        v.dedup();
        v
    };
    // Trial CV: each trial's own statistics, whose subsets make every structure's folds.
    let trials = if objective.rule().needs_folds() {
        let src = source.ok_or_else(crate::evidence::source::no_trials)?;
        Some(src.trial_statistics(&stats.basis)?)
    } else {
        None
    };
    let by_layout: HashMap<(usize, usize), Prepared> = layouts
        .par_iter()
        .map(|&(a, c)| {
            let sub = Basis { fir: Some(FirLayout { n_ac: a, n_c: c }), nonlinear: space.nonlinear.union() };
            let mut prepared = Prepared::new(&stats.subset(&sub)?);
            if let Some(t) = &trials {
                prepared.folds = Some(super::state::folds_for(t, &sub)?);
            }
            Ok(((a, c), prepared))
        })
        .collect::<Result<_>>()?;
    let (mut templates, fixed): (Vec<Template>, Vec<Vec<Option<f64>>>) = tmpl.into_iter().unzip();
    if space.expand {
        limits::open(space, &mut templates);
    }
    let warm = opts.start.as_ref().map(|s| warm::plan(&templates, &fixed, s, space.points, seed)).unwrap_or_default();
    let mut batch = Vec::new();
    for (ti, t) in templates.iter().enumerate() {
        let n = points_for(space, &fixed[ti]);
        let n = if warm.matched > 0 { (n / warm::BOX_SHARE).max(1) } else { n };
        for x in design::points(t, &fixed[ti], n, design::design_seed(seed, t)) {
            batch.push(Candidate { template: ti, x, stage: Stage::Grid });
        }
    }
    batch.extend(warm.starts.iter().chain(&warm.centred).cloned());
    let total = batch.len();
    let bank = StatsBank { by_layout };
    let mut ranked = Vec::with_capacity(total);
    for (i, part) in batch.chunks(CHUNK).enumerate() {
        let res = backend.evaluate_with(&bank, &templates, part, request);
        for (c, r) in part.iter().zip(res) {
            ranked.push(Ranked { candidate: c.clone(), outcome: r.map_err(|e| e.to_string()) });
        }
        progress((i * CHUNK + part.len()).min(total), total, "stage 1: batch search");
    }
    sort_ranked(&mut ranked);
    let order_limit = source.map_or(stats.n_samples, |s| s.shortest_trial()) / 3;
    let search = Search::new(super::state::Start {
        stats,
        source,
        space,
        objective,
        bank,
        templates,
        ranked,
        evaluations: total,
        order_limit,
        structures: layouts.iter().copied().collect(),
        backend,
        seed,
        started,
        trials,
    });
    search.trace("stage 1");
    Ok(Designed { search, warm_starts: warm.starts })
}
