//! Edge starts at the answer's structure: the answer's point with one or two
//! of its shape hyperparameters (decay rates, correlations, OBF poles: every
//! box but the scales and `alpha`) moved to an end of its box, each such
//! start evaluated and the best few refined by L-BFGS. Where one ends higher
//! than the answer, the structure walks ([`super::neighbourhood`]) start
//! again from it.
//!
//! Why: the winning basins of the corpus often lie on the box's edges, where
//! the physics puts them (a sampling zero near `-1` draws a pole or a
//! correlation to `-1`, an integrator draws a decay rate to `1`), two
//! hyperparameters at once, and such a basin is narrow: no design start
//! and no refinement from the answer reaches it (corpus case 34: obf+tc
//! 12/166 with `obf.pole_ac0` at `-1` and `tc.beta_ac` at `1` lies 4 nats
//! above the obf 9/169 of two seeds, and 56 stopping-rule starts of the
//! third seed ended in 50 different basins; case 31: DC 28/181 with
//! `beta_c` at `1` and `rho_c` at `-1`, 1 nat above 36/21). The starts are a
//! function of the answer's point alone, not of the run's seed.
use super::candidate::{Stage, Template};
use super::push;
use super::refine::Refinement;
use super::state::Search;
use crate::kernel::RangeKind;

/// Edge starts refined at most per round (the best by their value).
pub const STARTS: usize = 6;
/// Rounds of edge starts and walks at most.
pub const ROUNDS: usize = 3;

/// The indices of `t`'s shape hyperparameters: every box but the scales and `alpha`.
pub fn shape_params(t: &Template) -> Vec<usize> {
    t.params
        .iter()
        .enumerate()
        .filter(|(_, p)| matches!(p.kind, RangeKind::Rate | RangeKind::Correlation | RangeKind::Own) && p.hi != p.lo)
        .map(|(i, _)| i)
        .collect()
}

/// The edge starts of `x` in `t`: each shape hyperparameter at each end of
/// its box, and (with `pairs`) each pair of them at each pair of ends (the
/// ends that `x` does not already hold), the rest of `x` kept.
pub fn starts(t: &Template, x: &[f64], pairs: bool) -> Vec<Vec<f64>> {
    let shape = shape_params(t);
    let ends = |i: usize| {
        let p = &t.params[i];
        [p.lo.min(p.hi), p.lo.max(p.hi)].into_iter().filter(move |&e| e != x[i])
    };
    let mut out: Vec<Vec<f64>> = Vec::new();
    for (k, &i) in shape.iter().enumerate() {
        for a in ends(i) {
            let mut y = x.to_vec();
            y[i] = a;
            out.push(y.clone());
            for &j in shape[k + 1..].iter().filter(|_| pairs) {
                for b in ends(j) {
                    let mut z = y.clone();
                    z[j] = b;
                    out.push(z);
                }
            }
        }
    }
    out
}

/// The physical corners of `x` in `t`: every decay rate at the upper end of
/// its box (an integrator), every correlation at the lower end (a sampling
/// zero near `-1`), and both; those that differ from `x`.
pub fn corners(t: &Template, x: &[f64]) -> Vec<Vec<f64>> {
    let corner = |rates: bool, correlations: bool| {
        let mut y = x.to_vec();
        for (i, p) in t.params.iter().enumerate() {
            match p.kind {
                RangeKind::Rate if rates => y[i] = p.lo.max(p.hi),
                RangeKind::Correlation if correlations => y[i] = p.lo.min(p.hi),
                _ => {}
            }
        }
        y
    };
    let mut out: Vec<Vec<f64>> = Vec::new();
    for y in [corner(true, false), corner(false, true), corner(true, true)] {
        if y != x && !out.contains(&y) {
            out.push(y);
        }
    }
    out
}

/// Template `ti` with the upper ends of its decay-rate boxes and the lower
/// ends of its correlation boxes at the push limit ([`push::LIMITS`] from 1
/// and -1), where the user did not write the range: the boxes pushing would
/// reach from those edges ([`push::widen_edges`]).
pub fn to_corners(search: &mut Search, ti: usize) -> usize {
    let mut t = search.templates()[ti].clone();
    for p in &mut t.params {
        if push::user_given(search.space(), p.kind) {
            continue;
        }
        let (lo, hi) = (p.lo.min(p.hi), p.lo.max(p.hi));
        match p.kind {
            RangeKind::Rate => (p.lo, p.hi) = (lo, hi.max(p.transform.coord(1.0 - push::LIMITS))),
            RangeKind::Correlation => (p.lo, p.hi) = (lo.min(p.transform.coord(-1.0 + push::LIMITS)), hi),
            _ => {}
        }
    }
    if t == search.templates()[ti] {
        return ti;
    }
    if let Some(i) = search.templates().iter().position(|u| *u == t) {
        return i;
    }
    search.push_template(t);
    search.templates().len() - 1
}

/// The best refinement from `best`'s edge starts ([`starts`], the best
/// [`STARTS`] distinct ones by value), or `None` where none was refined.
pub fn refine_from_edges(search: &mut Search, best: &Refinement) -> Option<Refinement> {
    if search.exhausted() {
        return None;
    }
    let ti = best.candidate.template;
    let mut jobs: Vec<(usize, Vec<f64>)> = starts(&search.templates()[ti], &best.candidate.x, true).into_iter().map(|x| (ti, x)).collect();
    let tc = to_corners(search, ti);
    jobs.extend(corners(&search.templates()[tc], &best.candidate.x).into_iter().map(|x| (tc, x)));
    if jobs.is_empty() {
        return None;
    }
    let values = search.values(&jobs, Stage::Answer);
    let scored: Vec<(f64, (usize, Vec<f64>))> = jobs.into_iter().zip(values).filter_map(|(j, v)| v.ok().map(|e| (e.score, j))).collect();
    let chosen = super::state::best_distinct(scored, STARTS, |(_, x)| x);
    let iterations = search.space().iterations;
    let found = search.refine_jobs_runs(&chosen, Stage::Answer, iterations, 2);
    found.into_iter().max_by(|a, b| a.score.total_cmp(&b.score))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::{FirLayout, KernelSpec, Transform};
    use crate::tune::candidate::ParamDef;

    fn template() -> Template {
        let p = |name: &str, kind: RangeKind| ParamDef {
            name: name.into(),
            transform: Transform::Atanh,
            lo: -1.0,
            hi: 1.0,
            kind,
            design: None,
        };
        Template {
            family: "dc".into(),
            kernel: KernelSpec::default(),
            layout: FirLayout { n_ac: 1, n_c: 1 },
            nonlinear: vec![],
            params: vec![
                p("lambda_c", RangeKind::Scale),
                p("beta_c", RangeKind::Rate),
                p("rho_c", RangeKind::Correlation),
                p("alpha", RangeKind::Alpha),
            ],
            origin: String::new(),
        }
    }

    #[test]
    fn only_shape_hyperparameters_move_to_their_edges() {
        let t = template();
        assert_eq!(shape_params(&t), vec![1, 2]);
        let x = [0.1, 0.2, 0.3, 0.4];
        let got = starts(&t, &x, true);
        assert_eq!(starts(&t, &x, false).len(), 4, "singles only");
        // Two singles per shape parameter and four pairs: 2 * 2 + 4.
        assert_eq!(got.len(), 8);
        for y in &got {
            assert_eq!((y[0], y[3]), (0.1, 0.4), "scales and alpha are kept");
            assert!(y[1].abs() == 1.0 || y[2].abs() == 1.0);
        }
        assert!(got.contains(&vec![0.1, 1.0, -1.0, 0.4]));
        assert!(got.contains(&vec![0.1, 0.2, -1.0, 0.4]));
        // An end the point already holds is not a start of its own.
        let on_edge = starts(&t, &[0.1, 1.0, 0.3, 0.4], true);
        // beta_c: its lower end alone and with rho_c's two ends; rho_c: its two ends.
        assert_eq!(on_edge.len(), 3 + 2);
        // The corners: the rate up, the correlation down, both.
        assert_eq!(corners(&t, &x), vec![vec![0.1, 1.0, 0.3, 0.4], vec![0.1, 0.2, -1.0, 0.4], vec![0.1, 1.0, -1.0, 0.4]]);
        // A point on the rate's corner has one other: the correlation down
        // (with the rate there already, "both" is the same point).
        assert_eq!(corners(&t, &[0.1, 1.0, 0.3, 0.4]), vec![vec![0.1, 1.0, -1.0, 0.4]]);
    }
}

/// Of `jobs`' edge singles ([`starts`] without pairs) and corners
/// ([`corners`] in [`to_corners`]' boxes), the best by value per
/// job, where it is higher than the job's own start (none where no edge
/// start is higher).
pub fn best_singles(search: &mut Search, jobs: &[(usize, Vec<f64>)]) -> Vec<(usize, Vec<f64>)> {
    let mut all: Vec<(usize, Vec<f64>)> = Vec::new();
    let mut owner: Vec<usize> = Vec::new();
    for (j, (ti, x)) in jobs.iter().enumerate() {
        all.push((*ti, x.clone()));
        owner.push(j);
        for y in starts(&search.templates()[*ti], x, false) {
            all.push((*ti, y));
            owner.push(j);
        }
        let tc = to_corners(search, *ti);
        let x = search.templates()[tc].clamp(x);
        for y in corners(&search.templates()[tc], &x) {
            all.push((tc, y));
            owner.push(j);
        }
    }
    let values = search.values(&all, Stage::Answer);
    let mut own: Vec<f64> = vec![f64::NEG_INFINITY; jobs.len()];
    let mut best: Vec<Option<(f64, usize)>> = vec![None; jobs.len()];
    for (i, v) in values.iter().enumerate() {
        let Ok(e) = v else { continue };
        let j = owner[i];
        if all[i].1 == jobs[j].1 {
            own[j] = e.score;
        } else if best[j].is_none_or(|(s, _)| e.score > s) {
            best[j] = Some((e.score, i));
        }
    }
    best.iter().zip(&own).filter_map(|(b, &o)| b.filter(|(s, _)| *s > o).map(|(_, i)| all[i].clone())).collect()
}
