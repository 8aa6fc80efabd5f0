//! Prior covariances of the FIR taps `tau = -n_ac..=n_c` (DESIGN.md section 2).
//!
//! Each family lives in one file (or folder, `obf/`) and implements [`Family`]
//! (`family`) on its own parameter struct (`TcParams`, ...): its fields,
//! hyperparameters in the one unconstrained parametrisation (`coords`),
//! factor and exact factor derivatives, its form on the GPU ([`DeviceForm`]),
//! table cells, search options and templates, and its place in the default
//! sum. Code outside `src/kernel/` sees every family as a [`KernelFamily`].
//! The registry (`spec`) names each family once and generates the
//! configuration enum [`KernelSpec`] (`KernelSpec::Tc(TcParams)`, ...).
//! Each built kernel implements [`FirKernel`]: the kernel matrix, and a factor
//! `K = W W^T` that is exact (closed form) where one exists. Taps are indexed
//! `tau + n_ac`, i.e. from `tau = -n_ac` up to `tau = n_c`.

#[macro_use]
mod per_side;
internal! { mod coords; }
internal! { mod dc; }
internal! { mod family; }
internal! { mod grad; }
internal! { mod identity; }
internal! { mod obf; }
internal! { mod spec; }
internal! { mod ss; }
internal! { mod sum; }
internal! { mod tc; }

pub use coords::{Hyper, Transform};
pub use dc::DcParams;
pub use family::{
    ClosedForm, DeviceForm, DevicePole, Family, FamilyParams, KernelFamily, PoleForm, RangeKind, SearchContext, SearchTemplate,
};
pub use identity::IdentityParams;
pub use obf::{ObfParams, ObfSearch};
pub use spec::{default_sum, family_by_name, family_names, KernelSpec, FAMILIES};
pub use ss::SsParams;
pub use sum::SumParams;
pub use tc::TcParams;

/// The FIR layout lives with the basis it shapes; re-exported here because
/// the kernels are built on it and most callers (tests, tuner) name it so.
pub use crate::basis::FirLayout;

use crate::error::{KilcError, Result};
use faer::Mat;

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
pub fn build(spec: &KernelSpec, layout: FirLayout) -> Result<Box<dyn FirKernel>> {
    spec.family_impl().kernel(spec, layout)
}

/// Check a scale (`lambda`): positive and finite.
pub(crate) fn check_scale(field: &str, value: f64) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(KilcError::input(field, format!("must be positive and finite, got {value}")))
    }
}

/// Check a decay rate (`beta`): strictly inside `(0, 1)`.
pub(crate) fn check_open_unit(field: &str, value: f64) -> Result<()> {
    if value > 0.0 && value < 1.0 {
        Ok(())
    } else {
        Err(KilcError::input(field, format!("must lie strictly between 0 and 1, got {value}")))
    }
}

/// Check a correlation (`rho`): strictly inside `(-1, 1)`.
pub(crate) fn check_correlation(field: &str, value: f64) -> Result<()> {
    if value > -1.0 && value < 1.0 {
        Ok(())
    } else {
        Err(KilcError::input(field, format!("must lie strictly between -1 and 1, got {value}")))
    }
}

/// Fill the two diagonal blocks of a per-side kernel: `f(side_is_causal, tau, tau')`.
pub(crate) fn per_side_matrix(layout: FirLayout, f: impl Fn(bool, i64, i64) -> f64) -> Mat<f64> {
    let n = layout.n_taps();
    let n_ac = layout.n_ac as i64;
    Mat::from_fn(n, n, |r, c| {
        let (t, s) = (r as i64 - n_ac, c as i64 - n_ac);
        if t >= 0 && s >= 0 {
            f(true, t, s)
        } else if t < 0 && s < 0 {
            f(false, t, s)
        } else {
            0.0
        }
    })
}
