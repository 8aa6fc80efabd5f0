//! Kernel family `identity`: the ridge prior `lambda * I`.
//! Coordinate: `log_lambda`.
use super::coords::{Hyper, Transform};
use super::family::{grid_template, value_cells, wrong_family, ClosedForm, KernelFamily, SearchContext, SearchTemplate};
use super::{check_scale, FirKernel, FirLayout, KernelFactor, KernelSpec};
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

/// The family `identity`.
#[derive(Debug, Clone, Copy)]
pub struct Identity;

impl KernelFamily for Identity {
    fn name(&self) -> &'static str {
        "identity"
    }
    fn kernel(&self, spec: &KernelSpec, layout: FirLayout) -> Result<Box<dyn FirKernel>> {
        let KernelSpec::Identity { lambda } = *spec else { return Err(wrong_family(self.name(), spec)) };
        Ok(Box::new(IdentityKernel::new(layout, lambda)?))
    }
    fn hyperparameters(&self, spec: &KernelSpec) -> Vec<Hyper> {
        let KernelSpec::Identity { lambda } = *spec else { return vec![] };
        vec![Hyper::standard("lambda", Transform::Log, lambda)]
    }
    fn with_values(&self, _template: &KernelSpec, v: &[f64]) -> KernelSpec {
        KernelSpec::Identity { lambda: v[0] }
    }
    fn factor_derivatives(&self, spec: &KernelSpec, layout: FirLayout) -> Result<(KernelFactor, Vec<Mat<f64>>)> {
        let factor = self.kernel(spec, layout)?.factor()?;
        let n = layout.n_taps();
        // W = sqrt(lambda) I: dW / dlog lambda = W / 2.
        let d = Mat::from_fn(n, n, |r, c| factor.w[(r, c)] / 2.0);
        Ok((factor, vec![d]))
    }
    fn closed_form(&self, spec: &KernelSpec) -> Option<ClosedForm> {
        // sqrt(lambda) I: a = 1, b = 0 (no off-diagonal entry), s = 1.
        let KernelSpec::Identity { lambda } = *spec else { return None };
        let side = [lambda.sqrt(), 1.0, 0.0, 1.0];
        Some(ClosedForm { causal: side, anticausal: side })
    }
    fn closed_form_jacobian(&self, spec: &KernelSpec) -> Option<Vec<ClosedForm>> {
        let KernelSpec::Identity { lambda } = *spec else { return None };
        let side = [lambda.sqrt() / 2.0, 0.0, 0.0, 0.0];
        Some(vec![ClosedForm { causal: side, anticausal: side }])
    }
    fn columns(&self) -> &'static [&'static str] {
        &["lambda"]
    }
    fn cells(&self, spec: &KernelSpec) -> Vec<(String, String)> {
        value_cells(&self.hyperparameters(spec))
    }
    fn landscape_axes(&self, _spec: &KernelSpec) -> (String, String) {
        ("lambda".into(), "alpha".into())
    }
    fn search_templates(&self, ctx: &SearchContext) -> Vec<SearchTemplate> {
        grid_template(self, KernelSpec::Identity { lambda: 1.0 }, ctx)
    }
}
