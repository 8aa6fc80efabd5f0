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

use crate::backend::{EvidenceBackend, StatsBank};
use crate::basis::Basis;
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::evidence::{Prepared, Statistics};
use crate::kernel::FirLayout;
use candidate::{scaled_config, Candidate, ObfChoice, ParamDef, Template, Transform};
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

/// Poles seeded from the plant's zeros: stable zeros causal, unstable ones
/// anti-causal as `1/z` (zeros on the unit circle are skipped).
pub fn poles_from_zeros(zeros: &[c64]) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let (mut causal, mut anti) = (Vec::new(), Vec::new());
    for z in zeros {
        let r = z.norm();
        if r < 1.0 - 1e-9 && r > 1e-12 {
            causal.push([z.re, z.im]);
        } else if r > 1.0 + 1e-9 {
            let inv = c64::new(1.0, 0.0) / z;
            anti.push([inv.re, if inv.im.abs() < 1e-14 { 0.0 } else { inv.im }]);
        }
    }
    (causal, anti)
}

fn pole_params(poles: &[[f64; 2]], side: &str, params: &mut Vec<ParamDef>, seed: &mut Vec<f64>, pairs: &mut Vec<bool>) {
    let mut i = 0;
    let mut k = 0;
    while i < poles.len() {
        let p = poles[i];
        if p[1].abs() < 1e-12 {
            let d = ParamDef::new(&format!("pole_{side}{k}"), Transform::Atanh, -0.99, 0.99);
            seed.push(d.transform.coord(p[0].clamp(-0.98, 0.98)));
            params.push(d);
            pairs.push(false);
            i += 1;
        } else {
            let (r, a) = (p[0].hypot(p[1]).clamp(0.01, 0.98), p[1].abs().atan2(p[0]).clamp(0.01, std::f64::consts::PI - 0.01));
            let dm = ParamDef::new(&format!("pole_{side}{k}_mod"), Transform::Logit, 0.01, 0.99);
            let da = ParamDef::new(&format!("pole_{side}{k}_angle"), Transform::LogitAngle, 0.005, std::f64::consts::PI - 0.005);
            seed.push(dm.transform.coord(r));
            seed.push(da.transform.coord(a));
            params.push(dm);
            params.push(da);
            pairs.push(true);
            // Skip the conjugate (listed next to it).
            i += if i + 1 < poles.len() && (poles[i + 1][1] + p[1]).abs() < 1e-9 { 2 } else { 1 };
        }
        k += 1;
    }
}

/// Templates of a search space; `scale_ref`, `alpha_ref` convert normalised ratios.
pub fn templates(space: &SearchSpace, zeros: &[c64], scale_ref: f64, alpha_ref: f64, seed: u64) -> Vec<(Template, Vec<Option<f64>>)> {
    let conv = |r: space::Range, d: f64| match space.units {
        ScaleUnits::Normalised => (r.min / (d * d), r.max / (d * d)),
        ScaleUnits::User => (r.min, r.max),
    };
    let (slo, shi) = conv(space.scale, scale_ref);
    let (alo, ahi) = conv(space.alpha, alpha_ref);
    let nl = space.nonlinear.clone();
    let mut out = Vec::new();
    let mut rng = crate::rng::Rng::new(seed ^ 0x0bf);
    let mut pole_sets: Vec<(String, Vec<[f64; 2]>, Vec<[f64; 2]>)> = Vec::new();
    if space.obf.model_zeros {
        let (c, a) = poles_from_zeros(zeros);
        if !c.is_empty() || !a.is_empty() {
            pole_sets.push(("model zeros".into(), c, a));
        }
    }
    if !space.obf.causal_poles.is_empty() || !space.obf.anticausal_poles.is_empty() {
        pole_sets.push(("space poles".into(), space.obf.causal_poles.clone(), space.obf.anticausal_poles.clone()));
    }
    for s in 0..space.obf.random_sets {
        let mut draw = || (0..space.obf.random_poles).map(|_| [rng.uniform() * 1.8 - 0.9, 0.0]).collect::<Vec<_>>();
        let c = draw();
        let a = draw();
        pole_sets.push((format!("random poles {}", s + 1), c, a));
    }
    for &n_ac in &space.n_ac {
        for &n_c in &space.n_c {
            let layout = FirLayout { n_ac, n_c };
            for fam in &space.families {
                let mut base = |params: Vec<ParamDef>, fixed: Vec<Option<f64>>, obf: Option<ObfChoice>, origin: &str| {
                    let mut params = params;
                    let mut fixed = fixed;
                    if !nl.is_empty() {
                        params.push(ParamDef::new("alpha", Transform::Log10, alo, ahi));
                        fixed.push(None);
                    }
                    out.push((Template { family: fam.clone(), layout, nonlinear: nl.clone(), obf, params, origin: origin.into() }, fixed));
                };
                let lam = |n: &str| ParamDef::new(n, Transform::Log10, slo, shi);
                let beta = |n: &str| ParamDef::new(n, Transform::Logit, space.beta.min, space.beta.max);
                let rho = |n: &str| ParamDef::new(n, Transform::Atanh, space.rho.min, space.rho.max);
                match fam.as_str() {
                    "tc" | "ss" => {
                        base(vec![lam("lambda_c"), beta("beta_c"), lam("lambda_ac"), beta("beta_ac")], vec![None; 4], None, "grid")
                    }
                    "dc" => base(
                        vec![lam("lambda_c"), beta("beta_c"), rho("rho_c"), lam("lambda_ac"), beta("beta_ac"), rho("rho_ac")],
                        vec![None; 6],
                        None,
                        "grid",
                    ),
                    "identity" => base(vec![lam("lambda")], vec![None], None, "grid"),
                    _ => {
                        for (origin, c, a) in &pole_sets {
                            for &functions in &space.obf.functions {
                                let mut params = vec![
                                    lam("lambda"),
                                    ParamDef::new("decay", Transform::Logit, space.obf.decay.min.max(1e-3), space.obf.decay.max.min(0.999)),
                                ];
                                let mut fixed = vec![None, None];
                                let mut seedx = Vec::new();
                                let mut pairs = Vec::new();
                                let before = params.len();
                                pole_params(c, "c", &mut params, &mut seedx, &mut pairs);
                                let n_causal = pairs.len();
                                pole_params(a, "ac", &mut params, &mut seedx, &mut pairs);
                                let n_anticausal = pairs.len() - n_causal;
                                debug_assert_eq!(params.len() - before, seedx.len());
                                fixed.extend(seedx.into_iter().map(Some));
                                let choice = ObfChoice { n_causal, n_anticausal, pairs, functions };
                                base(params, fixed, Some(choice), &format!("{origin}, {functions} functions per side"));
                            }
                        }
                    }
                }
            }
        }
    }
    out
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
    // Stage 1.
    let mut batch = Vec::new();
    for (ti, t) in templates.iter().enumerate() {
        for x in design::points(t, &fixed[ti], space.points, seed.wrapping_add(ti as u64)) {
            batch.push(Candidate { template: ti, x, stage: "grid" });
        }
    }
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
    let mut starts: Vec<Candidate> = Vec::new();
    for r in &ranked {
        if starts.len() >= space.refine {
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
