//! Stage-1 designs: scrambled Halton points in a template's coordinate box.
use super::candidate::Template;

/// The bases of the Halton sequence, one per coordinate (at most 16 coordinates are spread; more repeat them).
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
/// is (the kernel's [`crate::kernel::KernelSpec::stable_id`], structure,
/// origin), so that a template's design does not change when other families
/// or sums join the search, nor when a family's display label changes.
pub fn design_seed(seed: u64, t: &Template) -> u64 {
    // FNV-1a over the template's identity.
    let id = format!("{}|{}|{}|{}", t.kernel.stable_id(), t.layout.n_ac, t.layout.n_c, t.origin);
    seed ^ crate::text::fnv1a(id.bytes())
}

#[cfg(test)]
mod seed_tests {
    use super::*;
    use crate::kernel::{FirLayout, KernelSpec, TcParams, Transform};
    use crate::tune::candidate::ParamDef;

    fn template(kernel: KernelSpec, family: &str) -> Template {
        Template {
            family: family.into(),
            kernel,
            layout: FirLayout { n_ac: 3, n_c: 4 },
            nonlinear: vec![],
            params: vec![ParamDef::new("lambda", Transform::Log, 1e-3, 1e3)],
            origin: "grid".into(),
        }
    }

    #[test]
    fn a_design_seed_follows_the_kernel_not_its_display_label() {
        let tc = KernelSpec::Tc(TcParams { lambda_ac: 1.0, beta_ac: 0.9, lambda_c: 1.0, beta_c: 0.9 });
        let base = design_seed(7, &template(tc.clone(), "tc"));
        assert_eq!(design_seed(7, &template(tc.clone(), "renamed")), base, "the label moved the seed");
        assert_ne!(design_seed(7, &template(KernelSpec::default(), "tc")), base, "another kernel, the same seed");
        assert_ne!(design_seed(8, &template(tc, "tc")), base, "another run seed, the same seed");
    }

    #[test]
    fn the_stable_id_of_a_sum_joins_its_terms_registry_names() {
        let tc = KernelSpec::Tc(TcParams { lambda_ac: 1.0, beta_ac: 0.9, lambda_c: 1.0, beta_c: 0.9 });
        let sum = KernelSpec::Sum(crate::kernel::sum::SumParams { terms: vec![KernelSpec::default(), tc] });
        assert_eq!(sum.stable_id(), "identity+tc");
        assert_eq!(KernelSpec::default().stable_id(), KernelSpec::default().family());
    }
}
