//! A small closed loop and trials through it, shared by the criteria tests:
//! trials whose `Y` is `J` of a known FIR response plus Coulomb friction plus noise.
use super::lcg::Lcg;
use kilc::evidence::TrialSignals;
use kilc::model::{ClosedLoop, Model};

/// A stable second-order loop: `P = (0.1 z + 0.05) / (z^2 - 1.5 z + 0.7)`, `C = 0.5`.
pub const MODEL: &str = "sample_time = 1e-3\n[plant]\nnum = [0.1, 0.05]\nden = [1.0, -1.5, 0.7]\n[controller]\nnum = [0.5]\nden = [1.0]\n";

/// The closed loop of [`MODEL`].
pub fn closed_loop() -> ClosedLoop {
    Model::from_toml_str(MODEL, "test model").expect("model").closed_loop()
}

/// A reference (smoothed random steps, so that `sign(r')` varies) of `n` samples.
pub fn reference(g: &mut Lcg, n: usize) -> Vec<f64> {
    let mut r = Vec::with_capacity(n);
    let (mut level, mut x) = (0.0, 0.0);
    for t in 0..n {
        if t % 9 == 0 {
            level = g.next();
        }
        x += 0.3 * (level - x);
        r.push(x);
    }
    r
}

/// `count` trials of `n` samples whose `Y` is `J` of a FIR response plus Coulomb friction plus noise.
pub fn trials(seed: u64, count: usize, n: usize) -> Vec<TrialSignals> {
    let cl = closed_loop();
    let mut g = Lcg(seed);
    (0..count)
        .map(|_| {
            let r = reference(&mut g, n);
            let u: Vec<f64> = (0..n)
                .map(|t| {
                    let prev = if t > 0 { r[t - 1] } else { 0.0 };
                    let next = if t + 1 < n { r[t + 1] } else { r[t] };
                    0.8 * r[t] + 0.3 * prev - 0.2 * next + 0.05 * (r[t] - prev).signum()
                })
                .collect();
            let y = cl.apply_sp(&u).iter().map(|v| v + 0.05 * g.next()).collect();
            TrialSignals { r, y }
        })
        .collect()
}
