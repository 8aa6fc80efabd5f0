//! The full prior factor of a configuration: the kernel's factor of the FIR
//! taps (compressed when much wider than tall) and `sqrt(alpha) I` of the
//! nonlinear columns.
use super::stats;
use crate::config::KilcConfig;
use crate::error::Result;
use crate::kernel;
use faer::{Mat, MatRef};

/// The full prior factor `W = blockdiag(W_fir, sqrt(alpha) I_nl)` (p x m).
#[derive(Debug, Clone)]
pub struct PriorFactor {
    /// The factor.
    pub w: Mat<f64>,
    /// True when `w` is square upper triangular.
    pub upper_triangular: bool,
}

/// A FIR factor wider than this many times its height is compressed to a square one.
pub const COMPRESS_COLUMNS: usize = 2;

/// `W` itself, or the square `R^T` of `W^T = Q R` when `W` has more than
/// [`COMPRESS_COLUMNS`] times as many columns as rows (the same `K = W W^T`).
fn compressed(f: kernel::KernelFactor) -> kernel::KernelFactor {
    let (p, m) = (f.w.nrows(), f.w.ncols());
    if p == 0 || m <= COMPRESS_COLUMNS * p {
        return f;
    }
    let r = stats::upper_factor(&f.w.transpose().to_owned());
    kernel::KernelFactor { w: r.transpose().to_owned(), upper_triangular: false }
}

impl PriorFactor {
    /// Build from a FIR factor (if any) and the nonlinear block `alpha I_{n_nl}`.
    pub fn new(fir: Option<kernel::KernelFactor>, alpha: f64, n_nl: usize) -> Self {
        let upper = fir.as_ref().is_none_or(|f| f.upper_triangular && f.w.nrows() == f.w.ncols());
        if n_nl == 0 {
            if let Some(f) = fir {
                return PriorFactor { w: f.w, upper_triangular: upper };
            }
        }
        let empty = Mat::<f64>::zeros(0, 0);
        let wf = fir.as_ref().map_or(empty.as_ref(), |f| f.w.as_ref());
        PriorFactor { w: Self::assemble(wf, alpha.sqrt(), n_nl), upper_triangular: upper }
    }

    /// `blockdiag(wf, sa I_{n_nl})`, copied column by column.
    pub fn assemble(wf: MatRef<'_, f64>, sa: f64, n_nl: usize) -> Mat<f64> {
        let (pf, mf) = (wf.nrows(), wf.ncols());
        let mut w = Mat::<f64>::zeros(pf + n_nl, mf + n_nl);
        for c in 0..mf {
            let dst = w.col_as_slice_mut(c);
            for (i, x) in dst[..pf].iter_mut().enumerate() {
                *x = wf[(i, c)];
            }
        }
        for j in 0..n_nl {
            w[(pf + j, mf + j)] = sa;
        }
        w
    }

    /// The prior factor a configuration describes.
    ///
    /// A FIR factor with more than [`COMPRESS_COLUMNS`] times as many columns as
    /// rows (a sum of many full-rank terms) is replaced by the square factor
    /// `R^T` of the QR decomposition `W^T = Q R` (`W W^T = R^T R`), so that the
    /// work and memory of a candidate do not grow with the number of terms.
    pub fn from_config(cfg: &KilcConfig) -> Result<Self> {
        let fir = match cfg.fir() {
            Some(layout) => Some(compressed(kernel::build(&cfg.kernel, layout)?.factor()?)),
            None => None,
        };
        Ok(Self::new(fir, cfg.alpha, cfg.nonlinear.len()))
    }

    /// The prior covariance `K = W W^T`.
    pub fn kernel_matrix(&self) -> Mat<f64> {
        &self.w * self.w.transpose()
    }
}
