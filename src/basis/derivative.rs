//! Finite-difference derivatives of a sampled reference.

/// `r'`: central difference `(r(t+1) - r(t-1)) / (2 Ts)` inside, one-sided first
/// differences at the two end samples. Length is preserved; needs `r.len() >= 2`.
pub fn central_first(r: &[f64], ts: f64) -> Vec<f64> {
    let n = r.len();
    if n < 2 {
        return vec![0.0; n];
    }
    let mut d = vec![0.0; n];
    d[0] = (r[1] - r[0]) / ts;
    d[n - 1] = (r[n - 1] - r[n - 2]) / ts;
    for t in 1..n - 1 {
        d[t] = (r[t + 1] - r[t - 1]) / (2.0 * ts);
    }
    d
}

/// `r''`: `(r(t+1) - 2 r(t) + r(t-1)) / Ts^2` inside, 0 at the two end samples.
pub fn second(r: &[f64], ts: f64) -> Vec<f64> {
    let n = r.len();
    let mut d = vec![0.0; n];
    for t in 1..n.saturating_sub(1) {
        d[t] = (r[t + 1] - 2.0 * r[t] + r[t - 1]) / (ts * ts);
    }
    d
}
