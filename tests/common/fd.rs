//! The finite-difference check of an analytic gradient.

/// The points `x + h e_i` and `x - h e_i` of a central difference.
pub fn steps(x: &[f64], i: usize, h: f64) -> (Vec<f64>, Vec<f64>) {
    let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
    xp[i] += h;
    xm[i] -= h;
    (xp, xm)
}

/// Central difference `(f(x + h e_i) - f(x - h e_i)) / 2h` at `x`.
pub fn central(f: impl Fn(&[f64]) -> f64, x: &[f64], i: usize, h: f64) -> f64 {
    let (xp, xm) = steps(x, i, h);
    (f(&xp) - f(&xm)) / (2.0 * h)
}

/// Fourth-order central difference
/// `(8 (f(x + h e_i) - f(x - h e_i)) - (f(x + 2h e_i) - f(x - 2h e_i))) / 12h` at `x`.
pub fn central4(f: impl Fn(&[f64]) -> f64, x: &[f64], i: usize, h: f64) -> f64 {
    let (xp, xm) = steps(x, i, h);
    let (xp2, xm2) = steps(x, i, 2.0 * h);
    (8.0 * (f(&xp) - f(&xm)) - (f(&xp2) - f(&xm2))) / (12.0 * h)
}

/// Assert `|g_i - fd_i| <= tol * max(|fd_i|, 1)` for each coordinate of `x`,
/// `fd_i` the [`central`] difference of `f` with step `h`; `name(i)` names a
/// coordinate in the message.
pub fn assert_gradient(f: impl Fn(&[f64]) -> f64, g: &[f64], x: &[f64], h: f64, tol: f64, name: impl Fn(usize) -> String) {
    assert_eq!(g.len(), x.len(), "gradient length");
    for i in 0..x.len() {
        let fd = central(&f, x, i, h);
        assert!((g[i] - fd).abs() <= tol * fd.abs().max(1.0), "{}: analytic {} vs finite difference {fd}", name(i), g[i]);
    }
}
