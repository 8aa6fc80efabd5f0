//! Every kernel's own multistart at the answer's structure: a fixed design
//! of [`POINTS`] per kernel (seeded by the kernel's place in the space and
//! the structure, not by the run), the best [`STARTS`] distinct points of
//! each refined with the space's iterations and restarts.
//!
//! Why: the families' comparison ([`super::families`]) refines each kernel
//! there from its best point found anywhere and the best of a few design
//! points, so a kernel whose search went into a poor basin of its
//! hyperparameters stays there, far below, and never gets a lattice (corpus
//! case 34: obf+tc with two OBF functions per side reaches 3335.7 at 12/166
//! on one seed, while on the others it sat at 3305.3, the TC level, 27 nats
//! below an obf+tc with four functions). From the multistart, every kernel
//! close to the answer gets its own lattice and walks ([`super::answer`]).
use super::candidate::Stage;
use super::refine::Refinement;
use super::state::{best_distinct, Search};
use crate::kernel::FirLayout;

/// Design points per kernel.
pub const POINTS: usize = 96;
/// Of which the best distinct ones are refined.
pub const STARTS: usize = 3;

/// The design seed of the `place`-th kernel of the space (identity `label`: [`crate::kernel::KernelSpec::stable_id`]) at `layout`.
pub fn seed(place: usize, label: &str, layout: FirLayout) -> u64 {
    crate::text::fnv1a(format!("multistart|{place}|{label}|{}|{}", layout.n_ac, layout.n_c).bytes())
}

/// Each kernel of `kernels` refined at `layout` from its fixed design's best
/// points; each kernel's best refinement there (every one is in the ranking).
pub fn at(search: &mut Search, kernels: &[usize], pooled: &[Refinement], layout: FirLayout) -> Vec<Refinement> {
    if search.exhausted() || search.ensure_layout(layout).is_err() {
        return vec![];
    }
    let mut designs: Vec<(usize, Vec<Vec<f64>>)> = Vec::new();
    for (place, &k) in kernels.iter().enumerate() {
        let ti = search.template_at(k, layout);
        let t = &search.templates()[ti];
        let points = super::design::points(t, &vec![None; t.params.len()], POINTS, seed(place, &t.kernel.stable_id(), layout));
        designs.push((ti, points));
    }
    let jobs: Vec<(usize, Vec<f64>)> = designs.iter().flat_map(|(ti, ps)| ps.iter().map(move |p| (*ti, p.clone()))).collect();
    let values = search.values(&jobs, Stage::Pushed);
    let mut starts: Vec<(usize, Vec<f64>)> = Vec::new();
    let mut values = values.into_iter();
    for (ti, points) in designs {
        let scored: Vec<(f64, Vec<f64>)> =
            points.into_iter().zip(values.by_ref()).filter_map(|(p, v)| v.ok().map(|e| (e.score, p))).collect();
        starts.extend(best_distinct(scored, STARTS, |p| p).into_iter().map(|p| (ti, p)));
    }
    // The search's own independent optima, each moved to the structure.
    for r in pooled {
        let ti = search.template_at(r.candidate.template, layout);
        let x = search.templates()[ti].clamp(&r.candidate.x);
        starts.push((ti, x));
    }
    let found = search.refine_jobs_long(&starts, Stage::Answer);
    let mut best: Vec<Refinement> = Vec::new();
    for r in found {
        match best.iter_mut().find(|b| b.candidate.template == r.candidate.template) {
            Some(b) if r.score > b.score => *b = r,
            Some(_) => {}
            None => best.push(r),
        }
    }
    best.sort_by(|a, b| b.score.total_cmp(&a.score));
    let table: Vec<String> =
        best.iter().take(6).map(|r| format!("{} {:.3}", search.templates()[r.candidate.template].family, r.score)).collect();
    search.trace(&format!("  multistart at {}/{}: {}", layout.n_ac, layout.n_c, table.join(", ")));
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_seed_names_the_kernel_by_its_place_and_the_structure() {
        let l = |n_ac, n_c| FirLayout { n_ac, n_c };
        assert_eq!(seed(3, "obf+tc", l(12, 166)), seed(3, "obf+tc", l(12, 166)));
        // Two kernels of one label (OBF sums with other function counts) draw apart.
        assert_ne!(seed(3, "obf+tc", l(12, 166)), seed(4, "obf+tc", l(12, 166)));
        assert_ne!(seed(3, "obf+tc", l(12, 166)), seed(3, "obf+tc", l(12, 165)));
    }
}
