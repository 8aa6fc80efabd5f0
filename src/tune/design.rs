//! Stage-1 designs: scrambled Halton points in a template's coordinate box.
use super::candidate::Template;

const PRIMES: [u64; 16] = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53];

fn radical_inverse(mut i: u64, base: u64, shift: f64) -> f64 {
    let mut f = 1.0;
    let mut r = 0.0;
    let b = base as f64;
    while i > 0 {
        f /= b;
        r += f * (i % base) as f64;
        i /= base;
    }
    (r + shift).fract()
}

/// `n` points in the design boxes of `t` ([`super::candidate::ParamDef::design_box`]);
/// coordinates with a fixed value stay there.
/// The first point is the centre of the box (fixed values kept).
pub fn points(t: &Template, fixed: &[Option<f64>], n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = crate::rng::Rng::new(seed);
    let shifts: Vec<f64> = t.params.iter().map(|_| rng.uniform()).collect();
    (0..n)
        .map(|i| {
            t.params
                .iter()
                .enumerate()
                .map(|(d, p)| {
                    if let Some(v) = fixed[d] {
                        return v;
                    }
                    let u = if i == 0 { 0.5 } else { radical_inverse(i as u64, PRIMES[d % PRIMES.len()], shifts[d]) };
                    let (lo, hi) = p.design_box();
                    lo + u * (hi - lo)
                })
                .collect()
        })
        .collect()
}

/// The stage-1 seed of a template: the run's seed mixed with what the template
/// is (kernel label, structure, origin), so that a template's design does not
/// change when other families or sums join the search.
pub fn design_seed(seed: u64, t: &Template) -> u64 {
    // FNV-1a over the template's identity.
    let id = format!("{}|{}|{}|{}", t.family, t.layout.n_ac, t.layout.n_c, t.origin);
    seed ^ crate::text::fnv1a(id.bytes())
}
