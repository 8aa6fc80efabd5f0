//! Distances between computed and expected numbers, shared by the tests.
use faer::Mat;

/// The largest magnitude of `x` (0 for an empty slice).
pub fn max_abs(x: &[f64]) -> f64 {
    x.iter().fold(0.0f64, |m, v| m.max(v.abs()))
}

/// The largest `|got - want|` over equally long slices.
pub fn max_abs_diff(got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len(), "lengths differ");
    got.iter().zip(want).fold(0.0f64, |m, (g, w)| m.max((g - w).abs()))
}

/// [`max_abs_diff`] relative to the largest magnitude of `want` (at least the smallest positive f64).
pub fn rel_diff(got: &[f64], want: &[f64]) -> f64 {
    max_abs_diff(got, want) / max_abs(want).max(f64::MIN_POSITIVE)
}

/// The largest magnitude of the entries of `m`.
pub fn max_abs_mat(m: &Mat<f64>) -> f64 {
    let mut v = 0.0f64;
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            v = v.max(m[(i, j)].abs());
        }
    }
    v
}

/// The largest entry of `|a - b|` relative to the largest magnitude of `b` (matrices of one shape).
pub fn rel_diff_mat(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
    assert_eq!((a.nrows(), a.ncols()), (b.nrows(), b.ncols()), "shapes differ");
    max_abs_mat(&(a - b)) / max_abs_mat(b).max(f64::MIN_POSITIVE)
}
