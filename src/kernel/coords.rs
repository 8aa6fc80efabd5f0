//! The one unconstrained parametrisation of every hyperparameter.
//!
//! Each continuous hyperparameter is a [`Hyper`]: a natural name (`beta_c`),
//! the name of its unconstrained coordinate (`logit_beta_c`) and the
//! [`Transform`] between the two. The tuner's boxes, the analytic gradient,
//! the Laplace region, the landscape and the CSV all use these coordinates.
use std::f64::consts::PI;

/// `ln(p / (1 - p))`.
pub fn logit(p: f64) -> f64 {
    (p / (1.0 - p)).ln()
}

/// `1 / (1 + e^-x)`, without overflow for large `|x|`.
pub fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// How an unconstrained coordinate maps to its natural value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transform {
    /// `value = e^x`: prior scales (in units of the noise variance `gamma` in ratio form).
    Log,
    /// `value = sigmoid(x)`: decay rates and pole moduli in (0, 1).
    Logit,
    /// `value = tanh(x)`: correlations and real poles in (-1, 1).
    Atanh,
    /// `value = pi sigmoid(x)`: pole angles in (0, pi).
    LogitAngle,
}

impl Transform {
    /// Natural value of coordinate `x`.
    pub fn value(&self, x: f64) -> f64 {
        match self {
            Transform::Log => x.exp(),
            Transform::Logit => sigmoid(x),
            Transform::Atanh => x.tanh(),
            Transform::LogitAngle => PI * sigmoid(x),
        }
    }

    /// Coordinate of natural value `v`.
    pub fn coord(&self, v: f64) -> f64 {
        match self {
            Transform::Log => v.ln(),
            Transform::Logit => logit(v),
            Transform::Atanh => v.atanh(),
            Transform::LogitAngle => logit(v / PI),
        }
    }

    /// `d value / d x` at `x`.
    pub fn derivative(&self, x: f64) -> f64 {
        match self {
            Transform::Log => x.exp(),
            Transform::Logit => {
                let s = sigmoid(x);
                s * (1.0 - s)
            }
            Transform::Atanh => 1.0 - x.tanh().powi(2),
            Transform::LogitAngle => {
                let s = sigmoid(x);
                PI * s * (1.0 - s)
            }
        }
    }

    /// Whether the value is a prior scale (multiplied by `gamma` into the user's units).
    pub fn is_scale(&self) -> bool {
        *self == Transform::Log
    }
}

/// One continuous hyperparameter of a kernel specification.
#[derive(Debug, Clone, PartialEq)]
pub struct Hyper {
    /// Natural name (`lambda_c`, `beta_ac`, `pole_c0_mod`, `tc.beta_c` in a sum).
    pub name: String,
    /// Name of the unconstrained coordinate (`log_lambda_c`, `obf_c0_logit_mod`).
    pub coordinate: String,
    /// The map from the coordinate to the natural value.
    pub transform: Transform,
    /// Natural value in the specification.
    pub value: f64,
}

impl Hyper {
    /// A hyperparameter whose coordinate is named `<prefix>_<name>` (`logit_beta_c`).
    pub fn standard(name: &str, transform: Transform, value: f64) -> Self {
        let prefix = match transform {
            Transform::Log => "log",
            Transform::Logit | Transform::LogitAngle => "logit",
            Transform::Atanh => "atanh",
        };
        Hyper { name: name.into(), coordinate: format!("{prefix}_{name}"), transform, value }
    }

    /// The unconstrained coordinate of the value.
    pub fn coord(&self) -> f64 {
        self.transform.coord(self.value)
    }
}
