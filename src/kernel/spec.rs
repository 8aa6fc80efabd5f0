//! The kernel part of the configuration JSON, as the user writes it.
use serde::{Deserialize, Serialize};

/// Kernel family and hyperparameters, tagged by `"family"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "family", rename_all = "lowercase", deny_unknown_fields)]
pub enum KernelSpec {
    /// First-order stable spline (tuned/correlated), per side.
    Tc { lambda_c: f64, beta_c: f64, lambda_ac: f64, beta_ac: f64 },
    /// Diagonal/correlated kernel, per side.
    Dc { lambda_c: f64, beta_c: f64, rho_c: f64, lambda_ac: f64, beta_ac: f64, rho_ac: f64 },
    /// Second-order stable spline, per side.
    Ss { lambda_c: f64, beta_c: f64, lambda_ac: f64, beta_ac: f64 },
    /// Non-causal orthonormal basis functions (Takenaka-Malmquist).
    Obf {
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
    Identity { lambda: f64 },
}

impl KernelSpec {
    /// The family name as written in JSON.
    pub fn family(&self) -> &'static str {
        match self {
            KernelSpec::Tc { .. } => "tc",
            KernelSpec::Dc { .. } => "dc",
            KernelSpec::Ss { .. } => "ss",
            KernelSpec::Obf { .. } => "obf",
            KernelSpec::Identity { .. } => "identity",
        }
    }
}
