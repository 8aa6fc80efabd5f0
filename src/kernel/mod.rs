//! Prior covariances of the FIR taps `tau = -n_ac..=n_c` (DESIGN.md section 2).
//!
//! Each family implements [`FirKernel`]: the kernel matrix, and a factor
//! `K = W W^T` that is exact (closed form) where one exists. Taps are indexed
//! `tau + n_ac`, i.e. from `tau = -n_ac` up to `tau = n_c`.

pub mod dc;
pub mod identity;
pub mod obf;
pub mod spec;
pub mod ss;
pub mod tc;

pub use spec::KernelSpec;

use crate::error::Result;
use faer::Mat;

/// Extent of the FIR block: taps `tau = -n_ac..=n_c`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FirLayout {
    /// Number of anti-causal (look-ahead) taps, `tau = -n_ac..=-1`.
    pub n_ac: usize,
    /// Largest causal tap, `tau = 0..=n_c`.
    pub n_c: usize,
}

impl FirLayout {
    /// Number of taps `n_ac + 1 + n_c`; zero when there is no FIR block.
    pub fn n_taps(&self) -> usize {
        self.n_ac + 1 + self.n_c
    }
    /// Column index of tap `tau`.
    pub fn index(&self, tau: i64) -> usize {
        (tau + self.n_ac as i64) as usize
    }
}

/// A factor `W` (n_taps x m) with `K = W W^T`.
#[derive(Debug, Clone)]
pub struct KernelFactor {
    /// The factor columns.
    pub w: Mat<f64>,
    /// True when `W` is square and upper triangular (`W[i, j] = 0` for `i > j`).
    pub upper_triangular: bool,
}

/// A kernel on the FIR taps of a layout.
pub trait FirKernel: Send + Sync {
    /// The layout the kernel was built for.
    fn layout(&self) -> FirLayout;
    /// The kernel matrix (n_taps x n_taps), by its defining formula.
    fn matrix(&self) -> Mat<f64>;
    /// A factor `W` with `W W^T = K`, in closed form where one exists.
    fn factor(&self) -> Result<KernelFactor>;
}

/// Validate a specification and build its kernel for `layout`.
///
/// Errors name the offending field (e.g. `kernel.beta_c`).
pub fn build(_spec: &KernelSpec, _layout: FirLayout) -> Result<Box<dyn FirKernel>> {
    todo!()
}
