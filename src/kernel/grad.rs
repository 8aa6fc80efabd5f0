//! The unconstrained coordinates of a kernel specification and the exact
//! derivatives of its factor `W` (the one [`super::FirKernel::factor`]
//! returns) in those coordinates, for every family through [`KernelFamily`].
//!
//! The coordinates of each family are listed in its module docs
//! (`tc`: `log_lambda_c`, `logit_beta_c`, `log_lambda_ac`, `logit_beta_ac`, ...);
//! the transforms are those of [`super::coords::Transform`].
use super::family::KernelFamily;
use super::{FirLayout, KernelSpec};
use crate::error::{KilcError, Result};
use faer::MatRef;
// The coordinates and factor derivatives below are the tests' (the tuner contracts, [`contract_derivatives`]).
#[cfg(any(test, feature = "testing"))]
use {
    super::{build, KernelFactor},
    faer::Mat,
};

#[cfg(any(test, feature = "testing"))]
/// The derivative of the factor `W` with respect to one unconstrained coordinate.
#[derive(Debug, Clone)]
pub struct FactorDerivative {
    /// The coordinate's name, e.g. `logit_beta_c` or `obf_c0_logit_mod`.
    pub name: String,
    /// `dW / d(coordinate)`, the same shape as `W`.
    pub dw: Mat<f64>,
}

#[cfg(any(test, feature = "testing"))]
/// The unconstrained coordinates of a specification, by name, in order.
///
/// An invalid OBF pole list contributes no pole coordinates; [`from_unconstrained`]
/// and [`factor_derivatives`] report such lists as errors.
pub fn to_unconstrained(spec: &KernelSpec) -> Vec<(String, f64)> {
    spec.family_impl().hyperparameters(spec).into_iter().map(|h| (h.coordinate.clone(), h.coord())).collect()
}

#[cfg(any(test, feature = "testing"))]
/// Map unconstrained coordinates (in the order of [`to_unconstrained`] of the
/// template) back to a specification with the template's structure.
///
/// Errors when the count does not match, a value is not finite, or the result
/// is not a valid kernel (e.g. a decay rate rounding to 1).
pub fn from_unconstrained(spec_template: &KernelSpec, values: &[f64]) -> Result<KernelSpec> {
    let family = spec_template.family_impl();
    let hypers = family.hyperparameters(spec_template);
    if hypers.len() != values.len() {
        // An invalid structure (e.g. a pole without its conjugate) is the better message.
        build(spec_template, FirLayout { n_ac: 0, n_c: 0 })?;
        return Err(KilcError::input(
            "kernel",
            format!("{} kernel has {} unconstrained coordinates, got {} values", spec_template.family(), hypers.len(), values.len()),
        ));
    }
    for (h, v) in hypers.iter().zip(values) {
        if !v.is_finite() {
            return Err(KilcError::input(format!("kernel.{}", h.coordinate), format!("is not finite ({v})")));
        }
    }
    let natural: Vec<f64> = hypers.iter().zip(values).map(|(h, &x)| h.transform.value(x)).collect();
    let spec = family.with_values(spec_template, &natural);
    build(&spec, FirLayout { n_ac: 0, n_c: 0 })?;
    Ok(spec)
}

#[cfg(any(test, feature = "testing"))]
/// `W` and its derivatives with respect to every unconstrained coordinate
/// (names and order of [`to_unconstrained`]).
pub fn factor_derivatives(spec: &KernelSpec, layout: FirLayout) -> Result<(KernelFactor, Vec<FactorDerivative>)> {
    let family: &dyn KernelFamily = spec.family_impl();
    let (factor, dws) = family.factor_derivatives(spec, layout)?;
    let hypers = family.hyperparameters(spec);
    if hypers.len() != dws.len() {
        return Err(KilcError::numerical(
            "kernel derivatives",
            format!("{} family gave {} derivatives for {} coordinates", spec.family(), dws.len(), hypers.len()),
        ));
    }
    let derivs = hypers.into_iter().zip(dws).map(|(h, dw)| FactorDerivative { name: h.coordinate, dw }).collect();
    Ok((factor, derivs))
}

/// `<G, dW / dx_i>` for every unconstrained coordinate (names and order of
/// [`to_unconstrained`]): the gradient in coordinates of a function of `W`
/// whose gradient with respect to `W` is `g` (the shape of `W`).
pub fn contract_derivatives(spec: &KernelSpec, layout: FirLayout, g: MatRef<'_, f64>) -> Result<Vec<f64>> {
    let family: &dyn KernelFamily = spec.family_impl();
    let out = family.contract_derivatives(spec, layout, g)?;
    let n = family.hyperparameters(spec).len();
    if out.len() != n {
        return Err(KilcError::numerical(
            "kernel derivatives",
            format!("{} family gave {} contractions for {} coordinates", spec.family(), out.len(), n),
        ));
    }
    Ok(out)
}
