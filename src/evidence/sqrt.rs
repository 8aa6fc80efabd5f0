//! The per-candidate square-root step (Chen and Ljung's algorithm).
//!
//! Triangularises the stacked matrix
//! `M = [[B, r_y], [sqrt(gamma) I_m, 0]]` by Householder reflections that
//! skip the structural zeros of the lower block (and of `B` when it is upper
//! triangular), giving `T` with `T^T T = M^T M`:
//! `T[..m, ..m]^T T[..m, ..m] = B^T B + gamma I = A`, and `T[m, m]^2` the
//! regularised residual `||r_y - B w||^2 + gamma ||w||^2`.

use faer::linalg::triangular_solve::{solve_lower_triangular_in_place, solve_upper_triangular_in_place};
use faer::{MatMut, MatRef, Par};

/// The triangular factor of the stacked matrix, in a compact form.
#[derive(Debug, Clone)]
pub struct SqrtFactor {
    /// Number of factor columns m.
    pub m: usize,
    /// Upper-triangular `(m+1) x (m+1)` factor, column-major (`t[c * (m+1) + r]`).
    pub t: Vec<f64>,
}

impl SqrtFactor {
    /// Entry `(r, c)` of T.
    #[inline]
    pub fn get(&self, r: usize, c: usize) -> f64 {
        self.t[c * (self.m + 1) + r]
    }

    /// `log det A = 2 sum log |T_jj|`, j < m.
    pub fn log_det_a(&self) -> f64 {
        (0..self.m).map(|j| 2.0 * self.get(j, j).abs().ln()).sum()
    }

    /// The regularised residual `T[m, m]^2`.
    pub fn residual(&self) -> f64 {
        let v = self.get(self.m, self.m);
        v * v
    }

    /// Smallest |T_jj| relative to the largest (0 when singular).
    pub fn min_pivot_ratio(&self) -> f64 {
        let d: Vec<f64> = (0..self.m).map(|j| self.get(j, j).abs()).collect();
        let max = d.iter().cloned().fold(0.0, f64::max);
        let min = d.iter().cloned().fold(f64::INFINITY, f64::min);
        if max > 0.0 {
            min / max
        } else {
            0.0
        }
    }

    /// The leading `m x m` block `T[..m, ..m]` as a matrix view.
    fn leading(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.t, self.m + 1, self.m + 1).submatrix(0, 0, self.m, self.m)
    }

    /// `w = T[..m,..m]^{-1} T[..m, m]` (the factor-space solution).
    pub fn solution(&self) -> Vec<f64> {
        let mut w: Vec<f64> = (0..self.m).map(|r| self.get(r, self.m)).collect();
        self.solve_col(&mut w);
        w
    }

    /// Solve `T[..m,..m] v = x` for a column vector `x` (length m), in place.
    pub fn solve_col(&self, x: &mut [f64]) {
        let m = self.m;
        solve_upper_triangular_in_place(self.leading(), MatMut::from_column_major_slice_mut(x, m, 1), Par::Seq);
    }

    /// Solve `v T[..m,..m] = x` for a row vector `x` (length m), in place.
    pub fn solve_row(&self, x: &mut [f64]) {
        let m = self.m;
        solve_lower_triangular_in_place(self.leading().transpose(), MatMut::from_column_major_slice_mut(x, m, 1), Par::Seq);
    }
}

/// Triangularise `[[B, r_y], [sqrt(gamma) I_m, 0]]`.
///
/// `b_and_y` is column-major with `k` rows and `m + 1` columns (`B` then
/// `r_y`). `upper` declares `B` upper triangular (`B[i, c] = 0` for `i > c`),
/// which lowers the cost from `~2 k m^2` to `~2 m^3 / 3`. `gamma = 0` omits
/// the lower block (plain least squares; then `m < k` is needed).
pub fn triangularise(b_and_y: &[f64], k: usize, m: usize, upper: bool, gamma: f64) -> SqrtFactor {
    triangularise_prefix(b_and_y, k, m, if upper { m } else { 0 }, gamma)
}

/// [`triangularise`] where only the first `upper_cols` columns of `B` are
/// upper triangular and the rest are dense (a kernel sum: a full-rank
/// triangular term first, low-rank terms after). Any `m` when `gamma > 0`,
/// including `m >= k`: the pivots of the later columns lie in the lower block.
pub fn triangularise_prefix(b_and_y: &[f64], k: usize, m: usize, upper_cols: usize, gamma: f64) -> SqrtFactor {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU supports the features the clone is compiled for.
            return unsafe { triangularise_avx2(b_and_y, k, m, upper_cols, gamma) };
        }
    }
    triangularise_impl(b_and_y, k, m, upper_cols, gamma)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn triangularise_avx2(b_and_y: &[f64], k: usize, m: usize, upper_cols: usize, gamma: f64) -> SqrtFactor {
    triangularise_impl(b_and_y, k, m, upper_cols, gamma)
}

/// Dot product with eight independent accumulators (so that it vectorises).
#[inline(always)]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            acc[i] += x[i] * y[i];
        }
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

#[inline(always)]
fn triangularise_impl(b_and_y: &[f64], k: usize, m: usize, upper_cols: usize, gamma: f64) -> SqrtFactor {
    assert_eq!(b_and_y.len(), k * (m + 1));
    let nb = if gamma > 0.0 { m } else { 0 };
    assert!(m < k + nb, "least squares (gamma = 0) needs fewer factor columns than rows");
    let rows = k + nb;
    let cols = m + 1;
    let mut a = vec![0.0; rows * cols];
    for c in 0..cols {
        a[c * rows..c * rows + k].copy_from_slice(&b_and_y[c * k..(c + 1) * k]);
    }
    let sg = gamma.sqrt();
    for j in 0..nb {
        a[j * rows + k + j] = sg;
    }
    let mut v = vec![0.0; rows];
    for j in 0..m {
        // Active rows: pivot j, then the contiguous range [lo, hi).
        let lo = if j < upper_cols { k.max(j + 1) } else { j + 1 };
        let hi = k + nb.min(j + 1);
        let colj = &a[j * rows..(j + 1) * rows];
        let x0 = colj[j];
        let tail = &colj[lo..hi];
        let sigma: f64 = dot(tail, tail);
        if sigma == 0.0 {
            continue; // already triangular in this column
        }
        let norm = (x0 * x0 + sigma).sqrt();
        let alpha = if x0 > 0.0 { -norm } else { norm };
        let v0 = x0 - alpha;
        v[lo..hi].copy_from_slice(tail);
        let vtv = v0 * v0 + sigma;
        let beta = 2.0 / vtv;
        for c in j + 1..cols {
            let col = &mut a[c * rows..(c + 1) * rows];
            let mut s = v0 * col[j];
            s += dot(&v[lo..hi], &col[lo..hi]);
            let f = beta * s;
            if f != 0.0 {
                col[j] -= f * v0;
                for (q, p) in col[lo..hi].iter_mut().zip(&v[lo..hi]) {
                    *q -= f * p;
                }
            }
        }
        let colj = &mut a[j * rows..(j + 1) * rows];
        colj[j] = alpha;
        for x in colj[lo..hi].iter_mut() {
            *x = 0.0;
        }
    }
    // T: pivot rows 0..m of every column; T[m, m] = norm of what is left of r_y.
    let mut t = vec![0.0; cols * cols];
    for c in 0..cols {
        for r in 0..m.min(c + 1) {
            t[c * cols + r] = a[c * rows + r];
        }
    }
    let last = &a[m * rows..(m + 1) * rows];
    let rest: f64 = dot(&last[m..], &last[m..]);
    t[m * cols + m] = rest.sqrt();
    SqrtFactor { m, t }
}
