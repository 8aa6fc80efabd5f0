//! The per-candidate square-root step (Chen and Ljung's algorithm).
//!
//! Triangularises the stacked matrix
//! `M = [[B, r_y], [sqrt(gamma) I_m, 0]]` by Householder reflections that
//! skip the structural zeros of the lower block (and of `B` when it is upper
//! triangular), giving `T` with `T^T T = M^T M`:
//! `T[..m, ..m]^T T[..m, ..m] = B^T B + gamma I = A`, and `T[m, m]^2` the
//! regularised residual `||r_y - B w||^2 + gamma ||w||^2`.
//!
//! The upper-triangular leading columns of `B` (all of them for TC, DC, SS
//! and the nonlinear block) are reduced in panels of [`PANEL`] columns with
//! compact-WY block reflectors (`H_a ... H_b = I - V T V^T`, LAPACK's
//! `tpqrt` structure): a reflector of column `j` touches only row `j` of the
//! upper block and rows `0..=j` of the lower block, so `V = [I; V_l]` and the
//! trailing update is three matrix products (faer's kernels). Inside a panel
//! the same block step is applied recursively down to [`LEAF`] columns, which
//! are reduced one reflector at a time. The lower block is never filled with
//! zeros: rows `j0..j1` of the trailing columns are known to be zero when
//! panel `j0..j1` is applied, so the update writes them instead of reading
//! them. Dense columns after the triangular prefix (kernel-sum terms, any
//! width) are reduced one reflector at a time.

use crate::linalg::dot;
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{matmul as tri_matmul, BlockStructure};
use faer::linalg::triangular_solve::{solve_lower_triangular_in_place, solve_upper_triangular_in_place};
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, MatMut, MatRef, Par};
use std::cell::RefCell;

/// Columns per panel of the blocked reduction of the triangular prefix.
pub const PANEL: usize = 16;
/// Panel width below which a panel is reduced one reflector at a time.
pub const LEAF: usize = 8;

/// Whether the AVX2/FMA clones may run (cached by the standard library).
#[inline(always)]
fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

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
#[cfg(any(test, feature = "testing"))]
pub fn triangularise(b_and_y: &[f64], k: usize, m: usize, upper: bool, gamma: f64) -> SqrtFactor {
    triangularise_prefix(b_and_y, k, m, if upper { m } else { 0 }, gamma)
}

/// [`triangularise`] where only the first `upper_cols` columns of `B` are
/// upper triangular and the rest are dense (a kernel sum: a full-rank
/// triangular term first, low-rank terms after). Any `m` when `gamma > 0`,
/// including `m >= k`: the pivots of the later columns lie in the lower block.
#[cfg(any(test, feature = "testing"))]
pub fn triangularise_prefix(b_and_y: &[f64], k: usize, m: usize, upper_cols: usize, gamma: f64) -> SqrtFactor {
    assert_eq!(b_and_y.len(), k * (m + 1));
    triangularise_with(k, m, upper_cols, gamma, |mut top, _| {
        for c in 0..=m {
            let col = &b_and_y[c * k..(c + 1) * k];
            for (i, &x) in col.iter().enumerate() {
                top[(i, c)] = x;
            }
        }
    })
}

/// [`triangularise_prefix`] with `[B, r_y]` written by `fill` straight into
/// the working matrix (no copy, no zero fill).
///
/// `fill` receives the upper block, `k x (m + 1)` (a view into a reused
/// per-thread buffer whose entries are stale), and a reused scratch vector.
/// It must write rows `0..min(c + 1, k)` of each triangular-prefix column
/// `c < upper_cols` (the rows below are structural zeros and are never read)
/// and all `k` rows of every other column.
pub fn triangularise_with(
    k: usize,
    m: usize,
    upper_cols: usize,
    gamma: f64,
    fill: impl FnOnce(MatMut<'_, f64>, &mut Vec<f64>),
) -> SqrtFactor {
    SCRATCH.with(|cell| {
        let mut guard = cell.borrow_mut();
        let sc = &mut *guard;
        let nbr = if gamma > 0.0 { m } else { 0 };
        assert!(m < k + nbr, "least squares (gamma = 0) needs fewer factor columns than rows");
        let ld = k + nbr;
        grow(&mut sc.a, ld * (m + 1));
        fill(MatMut::from_column_major_slice_with_stride_mut(&mut sc.a[..ld * (m + 1)], k, m + 1, ld), &mut sc.aux);
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports the features the clone is compiled for.
                return unsafe { reduce_avx2(sc, k, m, upper_cols, gamma) };
            }
        }
        reduce(sc, k, m, upper_cols, gamma)
    })
}

/// Per-thread working storage, reused across candidates (grown, never cleared).
#[derive(Default)]
struct Scratch {
    /// The stacked matrix, column-major, `k + m` rows.
    a: Vec<f64>,
    /// Scratch for the caller's `fill`.
    aux: Vec<f64>,
    /// Householder scalars.
    tau: Vec<f64>,
    /// `T` of a block reflector, `nb x nb`.
    t: Vec<f64>,
    /// `V_l^T V_l` of a block, `nb x nb`.
    s: Vec<f64>,
    /// `V^T C` and `T^T V^T C`, `nb x` trailing columns.
    w0: Vec<f64>,
    w1: Vec<f64>,
    /// One reflector (unblocked columns).
    v: Vec<f64>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

fn grow(v: &mut Vec<f64>, n: usize) {
    if v.len() < n {
        v.resize(n, 0.0);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn reduce_avx2(sc: &mut Scratch, k: usize, m: usize, upper_cols: usize, gamma: f64) -> SqrtFactor {
    reduce(sc, k, m, upper_cols, gamma)
}

/// The reduction of the filled working matrix `sc.a` (leading dimension `k + m`
/// when `gamma > 0`, else `k`).
#[inline(always)]
fn reduce(sc: &mut Scratch, k: usize, m: usize, upper_cols: usize, gamma: f64) -> SqrtFactor {
    let nbr = if gamma > 0.0 { m } else { 0 };
    let ld = k + nbr;
    let cols = m + 1;
    let sg = gamma.sqrt();
    grow(&mut sc.tau, m);
    // Phase 1: the triangular prefix in panels (needs the lower block).
    let qb = if nbr > 0 { upper_cols.min(k).min(m) } else { 0 };
    let mut j0 = 0;
    while j0 < qb {
        let j1 = (j0 + PANEL).min(qb);
        let a = &mut sc.a[..ld * cols];
        // The panel's own lower-block rows j0..j1: sqrt(gamma) on the diagonal.
        for c in j0..j1 {
            for r in j0..j1 {
                a[c * ld + k + r] = if r == c { sg } else { 0.0 };
            }
        }
        factor_panel(sc, ld, k, j0, j1);
        if j1 < cols {
            build_t(sc, ld, k, j0, j1);
            apply_block(sc, ld, k, j0, j1, j1, cols, true);
        }
        j0 = j1;
    }
    // Phase 2: the remaining columns one reflector at a time.
    let a = &mut sc.a[..ld * cols];
    if nbr > 0 {
        for c in qb..cols {
            for r in qb..(c + 1).min(m) {
                a[c * ld + k + r] = if r == c { sg } else { 0.0 };
            }
        }
    }
    grow(&mut sc.v, ld);
    let v = &mut sc.v[..ld];
    for j in qb..m {
        // Active rows: pivot j, then the contiguous range [lo, hi).
        let lo = if j < upper_cols { k.max(j + 1) } else { j + 1 };
        let hi = k + nbr.min(j + 1);
        let colj = &a[j * ld..(j + 1) * ld];
        let x0 = colj[j];
        let tail = &colj[lo.min(hi)..hi];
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
            let col = &mut a[c * ld..(c + 1) * ld];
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
        let colj = &mut a[j * ld..(j + 1) * ld];
        colj[j] = alpha;
        for x in colj[lo..hi].iter_mut() {
            *x = 0.0;
        }
    }
    // T: pivot rows 0..m of every column; T[m, m] = norm of what is left of r_y.
    let mut t = Vec::with_capacity(cols * cols);
    for c in 0..cols {
        let n = m.min(c + 1);
        t.extend_from_slice(&a[c * ld..c * ld + n]);
        t.resize((c + 1) * cols, 0.0);
    }
    let last = &a[m * ld..(m + 1) * ld];
    let rest: f64 = dot(&last[m..], &last[m..]);
    t[m * cols + m] = rest.sqrt();
    SqrtFactor { m, t }
}

/// Reduce columns `j0..j1` of the triangular prefix (their lower-block rows
/// `0..j1` are set), recursively: left half, block update of the right half,
/// right half. Leaves the reflectors' lower parts in place and `tau`.
#[inline(always)]
fn factor_panel(sc: &mut Scratch, ld: usize, k: usize, j0: usize, j1: usize) {
    if j1 - j0 <= LEAF {
        leaf(sc, ld, k, j0, j1);
        return;
    }
    let mid = j0 + ((j1 - j0) / 2).next_multiple_of(4).min(j1 - j0 - 1);
    factor_panel(sc, ld, k, j0, mid);
    build_t(sc, ld, k, j0, mid);
    apply_block(sc, ld, k, j0, mid, mid, j1, false);
    factor_panel(sc, ld, k, mid, j1);
}

/// `T` (upper, `nb x nb` in `sc.t`) of the block reflector of columns
/// `j0..j1`: `H_j0 ... H_j1-1 = I - V T V^T`, from `T^-1 = diag(1/tau) +
/// striu(V^T V)` evaluated as LAPACK's `larft` recursion (so `tau = 0` is fine).
fn build_t(sc: &mut Scratch, ld: usize, k: usize, j0: usize, j1: usize) {
    let nb = j1 - j0;
    grow(&mut sc.s, nb * nb);
    grow(&mut sc.t, nb * nb);
    // S = V_l^T V_l (strict upper part; the unit heads of V are orthogonal).
    let v = MatRef::from_column_major_slice_with_stride(&sc.a[j0 * ld + k..], j1, nb, ld);
    let mut s = MatMut::from_column_major_slice_mut(&mut sc.s[..nb * nb], nb, nb);
    tri_matmul(
        s.rb_mut(),
        BlockStructure::StrictTriangularUpper,
        Accum::Replace,
        v.transpose(),
        BlockStructure::Rectangular,
        v,
        BlockStructure::Rectangular,
        1.0,
        Par::Seq,
    );
    t_columns(sc, j0, nb);
}

/// Reduce columns `j0..j1` one reflector at a time (a leaf of [`factor_panel`]).
fn leaf(sc: &mut Scratch, ld: usize, k: usize, j0: usize, j1: usize) {
    #[cfg(target_arch = "x86_64")]
    if avx2() {
        // SAFETY: the CPU supports the features the clone is compiled for.
        return unsafe { leaf_avx2(sc, ld, k, j0, j1) };
    }
    leaf_impl(sc, ld, k, j0, j1)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn leaf_avx2(sc: &mut Scratch, ld: usize, k: usize, j0: usize, j1: usize) {
    leaf_impl(sc, ld, k, j0, j1)
}

#[inline(always)]
fn leaf_impl(sc: &mut Scratch, ld: usize, k: usize, j0: usize, j1: usize) {
    let a = &mut sc.a[..];
    for j in j0..j1 {
        let (left, right) = a.split_at_mut((j + 1) * ld);
        let colj = &mut left[j * ld..];
        let x0 = colj[j];
        let tail = &mut colj[k..k + j + 1];
        let sigma = dot(tail, tail);
        if sigma == 0.0 {
            sc.tau[j] = 0.0;
            continue;
        }
        let norm = (x0 * x0 + sigma).sqrt();
        let alpha = if x0 > 0.0 { -norm } else { norm };
        let inv = 1.0 / (x0 - alpha);
        for x in tail.iter_mut() {
            *x *= inv;
        }
        let tau = (alpha - x0) / alpha;
        sc.tau[j] = tau;
        colj[j] = alpha;
        let tail = &colj[k..k + j + 1];
        for c in j + 1..j1 {
            let col = &mut right[(c - j - 1) * ld..(c - j) * ld];
            let f = tau * (col[j] + dot(tail, &col[k..k + j + 1]));
            if f != 0.0 {
                col[j] -= f;
                for (q, p) in col[k..k + j + 1].iter_mut().zip(tail) {
                    *q -= f * p;
                }
            }
        }
    }
}

/// `T` from `S` and `tau` (the `larft` recursion), for [`build_t`].
fn t_columns(sc: &mut Scratch, j0: usize, nb: usize) {
    #[cfg(target_arch = "x86_64")]
    if avx2() {
        // SAFETY: the CPU supports the features the clone is compiled for.
        return unsafe { t_columns_avx2(sc, j0, nb) };
    }
    t_columns_impl(sc, j0, nb)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn t_columns_avx2(sc: &mut Scratch, j0: usize, nb: usize) {
    t_columns_impl(sc, j0, nb)
}

#[inline(always)]
fn t_columns_impl(sc: &mut Scratch, j0: usize, nb: usize) {
    // Column j of T: -tau_j T[..j, ..j] S[..j, j], as axpys of T's columns.
    let s = &sc.s[..nb * nb];
    let t = &mut sc.t[..nb * nb];
    for j in 0..nb {
        let tau = sc.tau[j0 + j];
        let (done, rest) = t.split_at_mut(j * nb);
        let tj = &mut rest[..j];
        tj.fill(0.0);
        for l in 0..j {
            let x = s[j * nb + l];
            for (y, &tl) in tj[..=l].iter_mut().zip(&done[l * nb..l * nb + l + 1]) {
                *y += tl * x;
            }
        }
        for y in tj.iter_mut() {
            *y *= -tau;
        }
        rest[j] = tau;
    }
}

/// Apply `(I - V T V^T)^T` of columns `j0..j1` to columns `c0..c1` (`c0 >= j1`).
///
/// `fresh`: the targets' lower-block rows `j0..j1` have not been written yet
/// (they are structural zeros): they are written, not read.
#[allow(clippy::too_many_arguments)]
fn apply_block(sc: &mut Scratch, ld: usize, k: usize, j0: usize, j1: usize, c0: usize, c1: usize, fresh: bool) {
    let nb = j1 - j0;
    let nc = c1 - c0;
    let rv = if fresh { j0 } else { j1 };
    grow(&mut sc.w0, nb * nc);
    grow(&mut sc.w1, nb * nc);
    let (left, right) = sc.a.split_at_mut(c0 * ld);
    let v = MatRef::from_column_major_slice_with_stride(&left[j0 * ld + k..], j1, nb, ld);
    let c = MatMut::from_column_major_slice_with_stride_mut(&mut right[..(nc - 1) * ld + ld], ld, nc, ld);
    let (top, bot) = c.split_at_row_mut(k);
    let mut head = top.subrows_mut(j0, nb);
    let (mut bot_v, bot_rest) = bot.split_at_row_mut(rv);
    let mut w0 = MatMut::from_column_major_slice_mut(&mut sc.w0[..nb * nc], nb, nc);
    let mut w1 = MatMut::from_column_major_slice_mut(&mut sc.w1[..nb * nc], nb, nc);
    // W0 = V^T C = C_head + V_l^T C_l.
    w0.copy_from(head.rb());
    if rv > 0 {
        matmul(w0.rb_mut(), Accum::Add, v.subrows(0, rv).transpose(), bot_v.rb(), 1.0, Par::Seq);
    }
    // W1 = T^T W0.
    let t = MatRef::from_column_major_slice(&sc.t[..nb * nb], nb, nb);
    tri_matmul(
        w1.rb_mut(),
        BlockStructure::Rectangular,
        Accum::Replace,
        t.transpose(),
        BlockStructure::TriangularLower,
        w0.rb(),
        BlockStructure::Rectangular,
        1.0,
        Par::Seq,
    );
    // C -= V W1.
    for jc in 0..nc {
        for r in 0..nb {
            head[(r, jc)] -= w1[(r, jc)];
        }
    }
    if rv > 0 {
        matmul(bot_v.rb_mut(), Accum::Add, v.subrows(0, rv), w1.rb(), -1.0, Par::Seq);
    }
    if fresh {
        // Rows j0..j1 of V_l are upper triangular; the targets' rows there were zero.
        tri_matmul(
            bot_rest.subrows_mut(0, nb),
            BlockStructure::Rectangular,
            Accum::Replace,
            v.subrows(j0, nb),
            BlockStructure::TriangularUpper,
            w1.rb(),
            BlockStructure::Rectangular,
            -1.0,
            Par::Seq,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    /// Deterministic pseudo-random numbers in [-1, 1).
    fn rand(state: &mut u64) -> f64 {
        *state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    /// `T^T T` must equal `M^T M` of the stacked matrix, and `T` must be upper
    /// triangular with `T[m, m] >= 0`: checked for every structure the blocked
    /// path has (partial panels, recursion, dense suffix, `m >= k`, `gamma = 0`).
    #[test]
    fn gram_of_factor_matches_stacked_matrix() {
        let mut st = 7u64;
        for &(k, m, q, gamma) in &[
            (203, 202, 202, 1.0),
            (80, 79, 79, 0.3),
            (50, 45, 37, 2.0),
            (40, 52, 39, 1.0),
            (30, 9, 0, 1.0),
            (64, 33, 33, 0.0),
            (20, 19, 19, 1e-20),
            (9, 8, 5, 1.0),
            (120, 117, 100, 1.0),
        ] {
            // B: columns < q upper triangular (rows <= c), others dense; then r_y.
            let mut b = vec![0.0; k * (m + 1)];
            for c in 0..=m {
                let rows = if c < q { (c + 1).min(k) } else { k };
                for i in 0..rows {
                    b[c * k + i] = rand(&mut st) * if i == c { 3.0 } else { 1.0 };
                }
            }
            let sf = triangularise_prefix(&b, k, m, q, gamma);
            let nbr = if gamma > 0.0 { m } else { 0 };
            let stacked = Mat::from_fn(k + nbr, m + 1, |i, c| {
                if i < k {
                    b[c * k + i]
                } else if c == i - k {
                    gamma.sqrt()
                } else {
                    0.0
                }
            });
            let g = stacked.transpose() * &stacked;
            let t = Mat::from_fn(m + 1, m + 1, |r, c| sf.get(r, c));
            for c in 0..=m {
                for r in c + 1..=m {
                    assert_eq!(t[(r, c)], 0.0, "T below the diagonal at ({r}, {c}), k {k} m {m} q {q}");
                }
            }
            let tt = t.transpose() * &t;
            let scale = (0..=m).map(|j| g[(j, j)]).fold(0.0, f64::max);
            for c in 0..=m {
                for r in 0..=m {
                    let d = (tt[(r, c)] - g[(r, c)]).abs();
                    assert!(d <= 1e-12 * scale, "k {k} m {m} q {q} gamma {gamma}: ({r}, {c}) {} vs {}", tt[(r, c)], g[(r, c)]);
                }
            }
            assert!(sf.get(m, m) >= 0.0);
        }
    }
}
