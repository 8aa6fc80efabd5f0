//! The registry of kernel families and the kernel part of the configuration JSON.
//!
//! One entry per family: the JSON variant with its fields, and the unit struct
//! that implements [`KernelFamily`] for it. The macro generates the
//! [`KernelSpec`] enum (tagged by `"family"`), the dispatch
//! [`KernelSpec::family_impl`] and the list [`FAMILIES`]. Adding a family is a
//! new file in `src/kernel/` and one entry here.
use super::family::KernelFamily;
use super::{dc, identity, obf, ss, sum, tc};
use serde::{Deserialize, Serialize};

macro_rules! registry {
    ($( $(#[$vmeta:meta])* $variant:ident => $family:path { $( $(#[$fmeta:meta])* $field:ident : $ty:ty ),* $(,)? } ),* $(,)?) => {
        /// Kernel family and hyperparameters, tagged by `"family"`.
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(tag = "family", rename_all = "lowercase", deny_unknown_fields)]
        pub enum KernelSpec {
            $( $(#[$vmeta])* $variant { $( $(#[$fmeta])* $field: $ty ),* } ),*
        }

        impl KernelSpec {
            /// The family that implements this specification.
            pub fn family_impl(&self) -> &'static dyn KernelFamily {
                match self {
                    $( KernelSpec::$variant { .. } => &$family ),*
                }
            }
        }

        /// Every registered family, in registry order.
        pub static FAMILIES: &[&dyn KernelFamily] = &[ $( &$family ),* ];
    };
}

registry! {
    /// First-order stable spline (tuned/correlated), per side.
    Tc => tc::Tc { lambda_c: f64, beta_c: f64, lambda_ac: f64, beta_ac: f64 },
    /// Diagonal/correlated kernel, per side.
    Dc => dc::Dc { lambda_c: f64, beta_c: f64, rho_c: f64, lambda_ac: f64, beta_ac: f64, rho_ac: f64 },
    /// Second-order stable spline, per side.
    Ss => ss::Ss { lambda_c: f64, beta_c: f64, lambda_ac: f64, beta_ac: f64 },
    /// Non-causal orthonormal basis functions (Takenaka-Malmquist).
    Obf => obf::Obf {
        /// Causal poles `[re, im]` inside the unit disk; complex ones with both conjugates.
        causal_poles: Vec<[f64; 2]>,
        /// Anti-causal poles `[re, im]` inside the unit disk (the inverse system's poles are `1/xi`).
        anticausal_poles: Vec<[f64; 2]>,
        /// Weight of the first function on each side.
        lambda: f64,
        /// Functions on the causal side (default: one per pole), cycling through the poles.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        functions_c: Option<usize>,
        /// Functions on the anti-causal side (default: one per pole).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        functions_ac: Option<usize>,
        /// Weight decay per function, `w_k = lambda * decay^k` (default 1).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        decay: Option<f64>,
    },
    /// Ridge `lambda * I`.
    Identity => identity::Identity { lambda: f64 },
    /// A sum of kernels, `K = sum_i K_i`: the factors side by side, `W = [W_1 W_2 ...]`.
    Sum => sum::Sum {
        /// The terms, each a non-sum family with its own scale.
        terms: Vec<KernelSpec>,
    },
}

impl KernelSpec {
    /// The family name as written in JSON.
    pub fn family(&self) -> &'static str {
        self.family_impl().name()
    }

    /// A short label for tables (`tc`, or `obf+tc` for a sum).
    pub fn label(&self) -> String {
        self.family_impl().label(self)
    }
}

impl Default for KernelSpec {
    /// The unit ridge `K = I` (`identity`, `lambda = 1`): the prior of plain ILC
    /// with basis functions, and a placeholder where only the structure matters.
    fn default() -> Self {
        KernelSpec::Identity { lambda: 1.0 }
    }
}

/// The registered family called `name`.
pub fn family_by_name(name: &str) -> Option<&'static dyn KernelFamily> {
    FAMILIES.iter().copied().find(|f| f.name() == name)
}

/// Names of all registered families, in registry order.
pub fn family_names() -> Vec<&'static str> {
    FAMILIES.iter().map(|f| f.name()).collect()
}
