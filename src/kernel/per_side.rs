//! What the per-side families `tc` and `ss` share, written once: their
//! parameter struct (a scale and a decay rate per side), coordinates,
//! `candidates.csv` columns, landscape axes and grid start. Each family keeps
//! its own kernel, factor and derivatives (`tc.rs`, `ss.rs`).
use super::coords::{Hyper, Transform};

/// The hyperparameters of a per-side family, in coordinate order.
pub(crate) fn per_side_hypers([lambda_c, beta_c, lambda_ac, beta_ac]: [f64; 4]) -> Vec<Hyper> {
    vec![
        Hyper::standard("lambda_c", Transform::Log, lambda_c),
        Hyper::standard("beta_c", Transform::Logit, beta_c),
        Hyper::standard("lambda_ac", Transform::Log, lambda_ac),
        Hyper::standard("beta_ac", Transform::Logit, beta_ac),
    ]
}

/// The `candidates.csv` columns of a per-side family.
pub(crate) const PER_SIDE_COLUMNS: &[&str] = &["lambda_c", "beta_c", "lambda_ac", "beta_ac"];

/// The parameter struct of a per-side family (one type per family, so that
/// the registry names each by its type).
macro_rules! per_side_params {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        pub struct $name {
            /// Causal scale.
            pub lambda_c: f64,
            /// Causal decay rate in (0, 1).
            pub beta_c: f64,
            /// Anti-causal scale.
            pub lambda_ac: f64,
            /// Anti-causal decay rate in (0, 1).
            pub beta_ac: f64,
        }

        impl $name {
            /// Where a search grid starts: unit scales, decay 0.9 on both sides.
            pub(crate) const START: Self = $name { lambda_c: 1.0, beta_c: 0.9, lambda_ac: 1.0, beta_ac: 0.9 };

            /// The values in coordinate order (`lambda_c`, `beta_c`, `lambda_ac`, `beta_ac`).
            pub(crate) fn values(&self) -> [f64; 4] {
                [self.lambda_c, self.beta_c, self.lambda_ac, self.beta_ac]
            }
        }
    };
}

/// The [`super::family::Family`] methods a per-side family shares (inside its `impl Family`).
macro_rules! per_side_family_methods {
    ($params:ident) => {
        fn hyperparameters(&self, p: &$params) -> Vec<super::coords::Hyper> {
            super::per_side::per_side_hypers(p.values())
        }
        fn with_values(&self, _template: &$params, v: &[f64]) -> $params {
            $params { lambda_c: v[0], beta_c: v[1], lambda_ac: v[2], beta_ac: v[3] }
        }
        fn columns(&self) -> &'static [&'static str] {
            super::per_side::PER_SIDE_COLUMNS
        }
        fn landscape_axes(&self, _p: &$params) -> (String, String) {
            ("beta_c".into(), "beta_ac".into())
        }
        fn search_templates(&self, ctx: &super::family::SearchContext) -> Vec<super::family::SearchTemplate> {
            super::family::grid_template(self, $params::START, ctx)
        }
    };
}
