//! Gradients pulled back through the prior's own factor: accurate where the
//! regressor is ill-conditioned.
//!
//! A hyperparameter `x` moves the prior factor `W` (p x m) and so `B = M W`
//! (`M = R_Phi D`, the statistics' triangle). The direct form of a gradient,
//! `<G_B, dB> = <M^T G_B, dW>`, forms `M^T G_B`, whose entries are as large
//! as `M`'s (`cond(R_Phi)` near 1e16 on the printer) and cancel in the
//! contraction with `dW`: the result carries an absolute error near 1e-2
//! nats at the printer's optimum, the size of the gradient itself.
//!
//! Where `W` is square and invertible (upper triangular: TC, DC, SS,
//! identity and the nonlinear block), `dB = B E` with `E = W^-1 dW`, and
//! `<G_B, dB> = <B^T G_B, E> = <W^-T (B^T G_B), dW>`. The normal equations
//! turn `B^T G_B` into small, well-conditioned `m x m` quantities (`w`,
//! `A^-1`): with `A = B^T B + g I = S^T S`, `B^T r = g w` (`r = y - B w`) and
//! `B^T B = A - g I`. So the gradient never meets `M` at all: it costs one
//! triangular inverse, a few `m x m` products and one triangular solve with
//! `W^T`, independent of the statistics' row count, and its error is the
//! kernel factor's rounding, not the regressor's.
use super::sqrt::SqrtFactor;
use faer::linalg::matmul::triangular::{matmul as tri_matmul, BlockStructure};
use faer::linalg::triangular_inverse::invert_upper_triangular;
use faer::{Accum, Mat, MatRef, Par};

/// Smallest ratio of the smallest to the largest `|W_ii|` for which `W^-T`
/// is applied (below it, a fast decay's factor is too close to singular
/// and the direct form is used).
pub const MIN_PIVOT_RATIO: f64 = 1e-40;

/// `S^-1` of a factor's leading `m x m` block (upper triangular, zeros below).
pub fn leading_inverse(factor: &SqrtFactor) -> Mat<f64> {
    let m = factor.m;
    let t = MatRef::from_column_major_slice(&factor.t, m + 1, m + 1).submatrix(0, 0, m, m);
    let mut inv = Mat::<f64>::zeros(m, m);
    invert_upper_triangular(inv.as_mut(), t, Par::Seq);
    for c in 0..m {
        for r in c + 1..m {
            inv[(r, c)] = 0.0;
        }
    }
    inv
}

/// `A^-1 = S^-1 S^-T` from `S^-1` (upper triangular): the upper triangle as a
/// triangular-times-triangular product (`m^3 / 3` flops, a sixth of a dense
/// product), mirrored into the lower one.
pub fn a_inverse(sinv: &Mat<f64>) -> Mat<f64> {
    symmetric_product(sinv.as_ref(), BlockStructure::TriangularUpper, sinv.transpose(), BlockStructure::TriangularLower)
}

/// `S^2` of a symmetric `S`: the upper triangle as a product (`m^3` flops,
/// half a dense product), mirrored into the lower one.
pub fn symmetric_square(s: &Mat<f64>) -> Mat<f64> {
    symmetric_product(s.as_ref(), BlockStructure::Rectangular, s.as_ref(), BlockStructure::Rectangular)
}

/// A product `L R` known to be symmetric, from its upper triangle alone
/// (mirrored into the lower one); `ls` and `rs` say which parts of the
/// factors are read.
fn symmetric_product(l: MatRef<'_, f64>, ls: BlockStructure, r: MatRef<'_, f64>, rs: BlockStructure) -> Mat<f64> {
    let m = l.nrows();
    let mut out = Mat::<f64>::zeros(m, m);
    tri_matmul(out.as_mut(), BlockStructure::TriangularUpper, Accum::Replace, l, ls, r, rs, 1.0, Par::Seq);
    mirror_upper(&mut out);
    out
}

/// Copy the strict upper triangle of a square matrix into its lower one.
fn mirror_upper(a: &mut Mat<f64>) {
    for c in 0..a.ncols() {
        for r in c + 1..a.nrows() {
            a[(r, c)] = a[(c, r)];
        }
    }
}

/// `B^T G_B` of the log evidence, `c_q w w^T - I + A^-1` (`m x m`), for a
/// factor with unit noise in ratio form: `d log p = -1/2 (c_q dq + d log det
/// A)` with `dq = -2 r^T dB w` and `d log det A = 2 tr(A^-1 B^T dB)`;
/// `c_q = N / q` with the noise profiled, `1 / gamma_s` at a fixed one.
pub fn evidence_sensitivity(factor: &SqrtFactor, ainv: &Mat<f64>, c_q: f64) -> Mat<f64> {
    let m = factor.m;
    let w = factor.solution();
    Mat::from_fn(m, m, |i, j| c_q * w[i] * w[j] - if i == j { 1.0 } else { 0.0 } + ainv[(i, j)])
}

/// Whether `W^-T` is applied for a triangular `W` with these pivots: all
/// finite and non-zero, spanning at most [`MIN_PIVOT_RATIO`] (the GPU
/// backend asks the same of its closed-form factors).
pub fn pivots_usable(pivots: impl IntoIterator<Item = f64>) -> bool {
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for d in pivots {
        let d = d.abs();
        if !(d.is_finite() && d > 0.0) {
            return false;
        }
        lo = lo.min(d);
        hi = hi.max(d);
    }
    hi == 0.0 || lo >= MIN_PIVOT_RATIO * hi
}

/// The upper triangle of `G = W^-T C` (zeros below) for a square
/// upper-triangular prior factor `W`: the sensitivity to `W` whose
/// contraction with any upper-triangular `dW` is `<C, W^-1 dW>`, which is all
/// a kernel's factor derivatives touch. Formed as `W^-1` (`m^3 / 3` flops)
/// and the upper triangle of `W^-T C` (`m^3 / 3`), a third less than a
/// triangular solve with `m` right-hand sides. `None` where `W` is not
/// square, a pivot is zero or not finite, the pivots span more than
/// [`MIN_PIVOT_RATIO`], or the result is not finite.
pub fn pull_back(w: MatRef<'_, f64>, c: MatRef<'_, f64>) -> Option<Mat<f64>> {
    let m = w.ncols();
    if w.nrows() != m || c.nrows() != m || c.ncols() != m {
        return None;
    }
    if !pivots_usable((0..m).map(|i| w[(i, i)])) {
        return None;
    }
    let mut w_inv = Mat::<f64>::zeros(m, m);
    invert_upper_triangular(w_inv.as_mut(), w, Par::Seq);
    let mut g = Mat::<f64>::zeros(m, m);
    tri_matmul(
        g.as_mut(),
        BlockStructure::TriangularUpper,
        Accum::Replace,
        w_inv.transpose(),
        BlockStructure::TriangularLower,
        c,
        BlockStructure::Rectangular,
        1.0,
        Par::Seq,
    );
    let finite = (0..m).all(|j| g.col_as_slice(j).iter().all(|x| x.is_finite()));
    finite.then_some(g)
}
