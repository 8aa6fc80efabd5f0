//! The family's search: its options (the `[obf]` table), the pole sets it
//! tries (the model's zeros, the user's poles, random real poles) and its templates.
use super::poles::group_poles;
use super::ObfParams;
use crate::error::{KilcError, Result};
use crate::kernel::coords::{Hyper, Transform};
use crate::kernel::family::{coord_box, FamilyParams, RangeKind, SearchContext, SearchTemplate};
use faer::c64;
use serde::Deserialize;
use std::f64::consts::PI;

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

/// OBF pole choices of a search space (the `[obf]` table of the space file).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObfSearch {
    /// Seed the poles from the model's zeros (stable causal, unstable anti-causal as 1/z).
    #[serde(default = "yes")]
    pub model_zeros: bool,
    /// Extra pole sets drawn at random (real poles, each side `random_poles` of them).
    #[serde(default = "default_random_sets")]
    pub random_sets: usize,
    /// Poles per side in a random set.
    #[serde(default = "default_random_poles")]
    pub random_poles: usize,
    /// Explicit causal poles `[re, im]` (both conjugates for complex ones).
    #[serde(default)]
    pub causal_poles: Vec<[f64; 2]>,
    /// Explicit anti-causal poles.
    #[serde(default)]
    pub anticausal_poles: Vec<[f64; 2]>,
    /// Functions per side to try (cycling through the poles).
    #[serde(default = "default_functions")]
    pub functions: Vec<usize>,
    /// Weight decay range `[min, max]`.
    #[serde(default = "default_decay")]
    pub decay: DecayRange,
    /// Hold every template's poles at their seeds (the model's zeros, the
    /// space's poles, the random sets) through the whole search, so that only
    /// `lambda` and `decay` are tuned (default false: the poles are tuned too).
    #[serde(default)]
    pub hold_poles: bool,
}

/// Most entries in a list of the `[obf]` table (`functions`, `causal_poles`, `anticausal_poles`).
pub const MAX_OBF_LIST: usize = 64;
/// Largest count in the `[obf]` table (`random_sets`, `random_poles`, each entry of `functions`).
pub const MAX_OBF_COUNT: usize = 64;

impl ObfSearch {
    /// Bounds on the table's counts and lists, checked before any work (each
    /// error names its field, e.g. `obf.functions[0]`, and the limit).
    pub fn check_counts(&self) -> Result<()> {
        let lists = [
            ("obf.functions", self.functions.len()),
            ("obf.causal_poles", self.causal_poles.len()),
            ("obf.anticausal_poles", self.anticausal_poles.len()),
        ];
        for (name, len) in lists {
            if len > MAX_OBF_LIST {
                return Err(KilcError::input(name, format!("has {len} entries, more than the limit {MAX_OBF_LIST}")));
            }
        }
        let counts = [("obf.random_sets".to_string(), self.random_sets), ("obf.random_poles".to_string(), self.random_poles)];
        let functions = self.functions.iter().enumerate().map(|(i, &f)| (format!("obf.functions[{i}]"), f));
        for (field, got) in counts.into_iter().chain(functions) {
            if got > MAX_OBF_COUNT {
                return Err(KilcError::input(field, format!("{got} is more than the limit {MAX_OBF_COUNT}")));
            }
        }
        Ok(())
    }
}

/// The decay range of [`ObfSearch`]: exactly two numbers `[min, max]` or `{ min, max }`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecayRange {
    /// Lower end, > 0.
    pub min: f64,
    /// Upper end, <= 1.
    pub max: f64,
}

impl<'de> Deserialize<'de> for DecayRange {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let r = crate::range::Range::deserialize(d)?;
        Ok(DecayRange { min: r.min, max: r.max })
    }
}

fn yes() -> bool {
    true
}
fn default_random_sets() -> usize {
    2
}
fn default_random_poles() -> usize {
    2
}
fn default_functions() -> Vec<usize> {
    vec![2, 4, 8]
}
fn default_decay() -> DecayRange {
    DecayRange { min: 0.3, max: 1.0 }
}

impl Default for ObfSearch {
    fn default() -> Self {
        ObfSearch {
            model_zeros: true,
            random_sets: default_random_sets(),
            random_poles: default_random_poles(),
            causal_poles: vec![],
            anticausal_poles: vec![],
            functions: default_functions(),
            decay: default_decay(),
            hold_poles: false,
        }
    }
}

/// The smallest count `>= functions` whose cut does not split a conjugate pair
/// when cycling through `poles` (pairs listed as two adjacent entries, positive imaginary part first).
fn whole_pairs(poles: &[[f64; 2]], functions: usize) -> usize {
    if poles.is_empty() {
        return 0;
    }
    let mut f = functions;
    while poles[(f - 1) % poles.len()][1] > 0.0 {
        f += 1;
    }
    f
}

/// A side's seed poles in canonical order, with the seeds clamped inside the
/// search boxes, and their stage-1 coordinates: the leading groups that the
/// first `functions` functions use (a real pole gives one function, a
/// conjugate pair two; all of them where the functions go round the list),
/// since the groups after the cut would only add hyperparameters that move nothing.
/// Seeded poles: the poles, their stage-1 coordinates, and each coordinate's box and transform.
type SeedPoles = (Vec<[f64; 2]>, Vec<f64>, Vec<(f64, f64, Transform)>);
/// A pole set of a search: origin, causal poles, anti-causal poles.
type PoleSet = (String, Vec<[f64; 2]>, Vec<[f64; 2]>);

fn seed_poles(poles: &[[f64; 2]], functions: usize) -> SeedPoles {
    let (mut out, mut coords, mut boxes) = (Vec::new(), Vec::new(), Vec::new());
    let (mut i, mut count) = (0, 0);
    while i < poles.len() && count < functions {
        let p = poles[i];
        if p[1].abs() < 1e-12 {
            let re = Transform::Atanh.value(Transform::Atanh.coord(p[0].clamp(-0.98, 0.98)));
            coords.push(Transform::Atanh.coord(p[0].clamp(-0.98, 0.98)));
            boxes.push((-0.99, 0.99, Transform::Atanh));
            out.push([re, 0.0]);
            (i, count) = (i + 1, count + 1);
        } else {
            let r = p[0].hypot(p[1]).clamp(0.01, 0.98);
            let a = p[1].abs().atan2(p[0]).clamp(0.01, PI - 0.01);
            let (cr, ca) = (Transform::Logit.coord(r), Transform::LogitAngle.coord(a));
            coords.push(cr);
            coords.push(ca);
            boxes.push((0.01, 0.99, Transform::Logit));
            boxes.push((0.005, PI - 0.005, Transform::LogitAngle));
            let (r, a) = (Transform::Logit.value(cr), Transform::LogitAngle.value(ca));
            out.push([r * a.cos(), r * a.sin()]);
            out.push([r * a.cos(), -r * a.sin()]);
            // Skip the conjugate (listed next to it).
            i += if i + 1 < poles.len() && (poles[i + 1][1] + p[1]).abs() < 1e-9 { 2 } else { 1 };
            count += 2;
        }
    }
    (out, coords, boxes)
}

/// The pole sets a search tries: (origin, causal, anti-causal).
pub(crate) fn pole_sets(ctx: &SearchContext) -> Vec<PoleSet> {
    let o = ctx.obf;
    let mut sets = Vec::new();
    if o.model_zeros {
        let (c, a) = poles_from_zeros(ctx.zeros);
        if !c.is_empty() || !a.is_empty() {
            sets.push(("model zeros".into(), c, a));
        }
    }
    if !o.causal_poles.is_empty() || !o.anticausal_poles.is_empty() {
        sets.push(("space poles".into(), o.causal_poles.clone(), o.anticausal_poles.clone()));
    }
    let mut rng = crate::rng::Rng::new(ctx.seed ^ 0x0bf);
    for s in 0..o.random_sets {
        let mut draw = || (0..o.random_poles).map(|_| [rng.uniform() * 1.8 - 0.9, 0.0]).collect::<Vec<_>>();
        let c = draw();
        let a = draw();
        sets.push((format!("random poles {}", s + 1), c, a));
    }
    sets
}

/// Check the `[obf]` table of a search space.
pub(crate) fn check_space(ctx: &SearchContext) -> Result<()> {
    let o = ctx.obf;
    let d = o.decay;
    if !(d.min.is_finite() && d.max.is_finite()) || d.min > d.max {
        return Err(KilcError::input("obf.decay", format!("empty or invalid range [{}, {}]", d.min, d.max)));
    }
    if d.min <= 0.0 || d.max > 1.0 {
        return Err(KilcError::input("obf.decay", format!("range [{}, {}] must lie in (0, 1]", d.min, d.max)));
    }
    if o.functions.contains(&0) || o.functions.is_empty() {
        return Err(KilcError::input("obf.functions", "give at least one number of functions, each >= 1"));
    }
    for (name, poles) in [("obf.causal_poles", &o.causal_poles), ("obf.anticausal_poles", &o.anticausal_poles)] {
        // Inside the unit disk, complex poles with their conjugates, as in a configuration.
        group_poles(name, poles)?;
    }
    let no_poles = o.causal_poles.is_empty() && o.anticausal_poles.is_empty();
    if ctx.searches(ObfParams::NAME) && !o.model_zeros && no_poles && o.random_sets == 0 {
        return Err(KilcError::input("obf", "family 'obf' has no pole set to try (model_zeros = false, no poles given, random_sets = 0)"));
    }
    if o.random_sets > 0 && o.random_poles == 0 {
        return Err(KilcError::input("obf.random_poles", "must be at least 1 when random_sets > 0"));
    }
    Ok(())
}

/// The templates of a search: every pole set with every number of functions.
pub(crate) fn search_templates(ctx: &SearchContext) -> Vec<SearchTemplate> {
    if !ctx.searches(ObfParams::NAME) {
        return vec![];
    }
    let mut out = Vec::new();
    let (dlo, dhi) = (ctx.obf.decay.min.max(1e-3), ctx.obf.decay.max.min(0.999));
    for (origin, c, a) in pole_sets(ctx) {
        for &functions in &ctx.obf.functions {
            let (pc, xc, bc) = seed_poles(&c, functions);
            let (pa, xa, ba) = seed_poles(&a, functions);
            let kernel = ObfParams {
                functions_c: Some(whole_pairs(&pc, functions)),
                functions_ac: Some(whole_pairs(&pa, functions)),
                causal_poles: pc.clone(),
                anticausal_poles: pa.clone(),
                lambda: 1.0,
                decay: Some(0.5),
            }
            .into_spec();
            let lam = Hyper::standard("lambda", Transform::Log, 1.0);
            let dec = Hyper::standard("decay", Transform::Logit, 0.5);
            let mut bounds = vec![coord_box(&lam, ctx.scale.0, ctx.scale.1), coord_box(&dec, dlo, dhi)];
            for (&(lo, hi, t), &x) in bc.iter().chain(&ba).zip(xc.iter().chain(&xa)) {
                bounds.push(if ctx.obf.hold_poles { (x, x) } else { (t.coord(lo), t.coord(hi)) });
            }
            let mut fixed = vec![None, None];
            fixed.extend(xc.iter().chain(&xa).map(|&x| Some(x)));
            let mut kinds = vec![RangeKind::Scale, RangeKind::Own];
            kinds.resize(bounds.len(), RangeKind::Own);
            let exploratory = origin.starts_with("random");
            out.push(SearchTemplate {
                kernel,
                bounds,
                fixed,
                kinds,
                origin: format!("{origin}, {functions} functions per side"),
                exploratory,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_poles_after_the_last_function_are_dropped() {
        let (pair, real) = ([0.9, 0.2], [-0.5, 0.0]);
        let conj = [0.9, -0.2];
        let poles = [real, pair, conj, [0.3, 0.0]];
        let kept = |functions: usize| {
            let (p, x, b) = seed_poles(&poles, functions);
            assert_eq!((x.len(), b.len()), (p.len(), p.len()), "one coordinate per real pole and per pair member");
            p.len()
        };
        assert_eq!(kept(1), 1);
        // A cut inside the pair keeps the whole pair.
        assert_eq!(kept(2), 3);
        assert_eq!(kept(3), 3);
        assert_eq!(kept(4), 4);
        assert_eq!(kept(9), 4);
        assert!(seed_poles(&[], 4).0.is_empty());
    }

    #[test]
    fn dropping_the_unused_poles_leaves_the_kernel_as_it_was() {
        use crate::kernel::{build, FamilyParams, FirLayout};
        let causal = vec![[-0.5, 0.0], [0.9, 0.2], [0.9, -0.2], [0.3, 0.0], [-0.2, 0.6], [-0.2, -0.6]];
        let anti = vec![[0.4, 0.0], [-0.7, 0.0]];
        let layout = FirLayout { n_ac: 30, n_c: 40 };
        for functions in [1, 2, 3, 4, 5] {
            let spec = |c: &[[f64; 2]], a: &[[f64; 2]]| {
                ObfParams {
                    causal_poles: c.to_vec(),
                    anticausal_poles: a.to_vec(),
                    lambda: 2.0,
                    functions_c: Some(whole_pairs(c, functions)),
                    functions_ac: Some(functions),
                    decay: Some(0.7),
                }
                .into_spec()
            };
            let (all_c, all_a) = (seed_poles(&causal, usize::MAX).0, seed_poles(&anti, usize::MAX).0);
            let full = build(&spec(&all_c, &all_a), layout).unwrap().factor().unwrap().w;
            let cut = build(&spec(&seed_poles(&causal, functions).0, &seed_poles(&anti, functions).0), layout).unwrap().factor().unwrap().w;
            assert_eq!((full.nrows(), full.ncols()), (cut.nrows(), cut.ncols()), "functions {functions}");
            for j in 0..full.ncols() {
                for i in 0..full.nrows() {
                    assert!((full[(i, j)] - cut[(i, j)]).abs() <= 1e-14 * (1.0 + full[(i, j)].abs()), "functions {functions}: W[{i}, {j}]");
                }
            }
        }
    }
}
