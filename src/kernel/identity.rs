//! Kernel family `identity`: the ridge prior `lambda * I`.
use super::{check_scale, FirKernel, FirLayout, KernelFactor};
use crate::error::Result;
use faer::Mat;

/// The ridge kernel `lambda * I` on all taps.
#[derive(Debug, Clone)]
pub struct IdentityKernel {
    layout: FirLayout,
    lambda: f64,
}

impl IdentityKernel {
    /// Validate `lambda` (field `kernel.lambda`) and build the kernel.
    pub fn new(layout: FirLayout, lambda: f64) -> Result<Self> {
        check_scale("kernel.lambda", lambda)?;
        Ok(Self { layout, lambda })
    }
}

impl FirKernel for IdentityKernel {
    fn layout(&self) -> FirLayout {
        self.layout
    }
    fn matrix(&self) -> Mat<f64> {
        let n = self.layout.n_taps();
        Mat::from_fn(n, n, |r, c| if r == c { self.lambda } else { 0.0 })
    }
    fn factor(&self) -> Result<KernelFactor> {
        let n = self.layout.n_taps();
        let s = self.lambda.sqrt();
        Ok(KernelFactor { w: Mat::from_fn(n, n, |r, c| if r == c { s } else { 0.0 }), upper_triangular: true })
    }
}
