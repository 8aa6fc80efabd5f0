//! Kernel family `identity`: the ridge prior `lambda * I`.
//! Coordinate: `log_lambda`.
use super::coords::{Hyper, Transform};
use super::family::{grid_template, ClosedForm, DeviceForm, Family, SearchContext, SearchTemplate};
use super::{check_scale, FirKernel, FirLayout, KernelFactor};
use crate::error::Result;
use faer::Mat;
use serde::{Deserialize, Serialize};

/// The parameters of `identity`: the ridge scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentityParams {
    /// The scale `lambda` of `lambda * I`.
    pub lambda: f64,
}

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

impl Family for Identity {
    type Params = IdentityParams;
    fn kernel(&self, p: &IdentityParams, layout: FirLayout) -> Result<Box<dyn FirKernel>> {
        Ok(Box::new(IdentityKernel::new(layout, p.lambda)?))
    }
    fn hyperparameters(&self, p: &IdentityParams) -> Vec<Hyper> {
        vec![Hyper::standard("lambda", Transform::Log, p.lambda)]
    }
    fn with_values(&self, _template: &IdentityParams, v: &[f64]) -> IdentityParams {
        IdentityParams { lambda: v[0] }
    }
    fn factor_derivatives(&self, p: &IdentityParams, layout: FirLayout) -> Result<(KernelFactor, Vec<Mat<f64>>)> {
        let factor = self.kernel(p, layout)?.factor()?;
        let n = layout.n_taps();
        // W = sqrt(lambda) I: dW / dlog lambda = W / 2.
        let d = Mat::from_fn(n, n, |r, c| factor.w[(r, c)] / 2.0);
        Ok((factor, vec![d]))
    }
    fn device_form(&self, p: &IdentityParams) -> DeviceForm {
        // sqrt(lambda) I: a = 1, b = 0 (no off-diagonal entry), s = 1.
        let side = [p.lambda.sqrt(), 1.0, 0.0, 1.0];
        DeviceForm::Closed(ClosedForm { causal: side, anticausal: side })
    }
    fn closed_form_jacobian(&self, p: &IdentityParams) -> Option<Vec<ClosedForm>> {
        let side = [p.lambda.sqrt() / 2.0, 0.0, 0.0, 0.0];
        Some(vec![ClosedForm { causal: side, anticausal: side }])
    }
    fn columns(&self) -> &'static [&'static str] {
        &["lambda"]
    }
    fn landscape_axes(&self, _p: &IdentityParams) -> (String, String) {
        ("lambda".into(), "alpha".into())
    }
    fn search_templates(&self, ctx: &SearchContext) -> Vec<SearchTemplate> {
        grid_template(self, IdentityParams { lambda: 1.0 }, ctx)
    }
}
