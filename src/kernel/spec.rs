//! The registry of kernel families and the kernel part of the configuration JSON.
//!
//! One entry per family: its name in JSON, the variant, the parameter struct
//! (the fields, in the family's file) and the unit struct that implements
//! [`Family`] for it. The macro generates the [`KernelSpec`] enum (tagged by
//! `"family"`), the dispatch [`KernelSpec::family_impl`], the list
//! [`FAMILIES`] and each parameter struct's [`FamilyParams`]. Adding a family
//! is a new file in `src/kernel/` and one entry here.
use super::family::{FamilyParams, KernelFamily};
use super::{dc, identity, obf, ss, sum, tc};
use serde::{Deserialize, Serialize};

macro_rules! registry {
    ($( $(#[$vmeta:meta])* $name:literal => $variant:ident($params:ty) by $family:path ),* $(,)?) => {
        /// Kernel family and hyperparameters, tagged by `"family"`.
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(tag = "family")]
        pub enum KernelSpec {
            $( $(#[$vmeta])* #[serde(rename = $name)] $variant($params) ),*
        }

        impl KernelSpec {
            /// The family that implements this specification.
            pub fn family_impl(&self) -> &'static dyn KernelFamily {
                match self {
                    $( KernelSpec::$variant(_) => &$family ),*
                }
            }
        }

        $(
            impl FamilyParams for $params {
                const NAME: &'static str = $name;
                fn of(spec: &KernelSpec) -> Option<&Self> {
                    match spec {
                        KernelSpec::$variant(p) => Some(p),
                        #[allow(unreachable_patterns)]
                        _ => None,
                    }
                }
                fn into_spec(self) -> KernelSpec {
                    KernelSpec::$variant(self)
                }
            }

            impl From<$params> for KernelSpec {
                fn from(p: $params) -> Self {
                    KernelSpec::$variant(p)
                }
            }
        )*

        /// Every registered family, in registry order.
        pub static FAMILIES: &[&dyn KernelFamily] = &[ $( &$family ),* ];
    };
}

registry! {
    /// First-order stable spline (tuned/correlated), per side.
    "tc" => Tc(tc::TcParams) by tc::Tc,
    /// Diagonal/correlated kernel, per side.
    "dc" => Dc(dc::DcParams) by dc::Dc,
    /// Second-order stable spline, per side.
    "ss" => Ss(ss::SsParams) by ss::Ss,
    /// Non-causal orthonormal basis functions (Takenaka-Malmquist).
    "obf" => Obf(obf::ObfParams) by obf::Obf,
    /// Ridge `lambda * I`.
    "identity" => Identity(identity::IdentityParams) by identity::Identity,
    /// A sum of kernels, `K = sum_i K_i`: the factors side by side, `W = [W_1 W_2 ...]`.
    "sum" => Sum(sum::SumParams) by sum::Sum,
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

    /// The identity design seeds hash ([`KernelFamily::stable_id`]: registry names, not labels).
    pub fn stable_id(&self) -> String {
        self.family_impl().stable_id(self)
    }
}

impl Default for KernelSpec {
    /// The unit ridge `K = I` (`identity`, `lambda = 1`): the prior of plain ILC
    /// with basis functions, and a placeholder where only the structure matters.
    fn default() -> Self {
        KernelSpec::Identity(identity::IdentityParams { lambda: 1.0 })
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

/// The terms of the default kernel sum, in their declared order
/// ([`KernelFamily::default_sum_place`]).
pub fn default_sum() -> Vec<&'static str> {
    let mut placed: Vec<(usize, &'static str)> = FAMILIES.iter().filter_map(|f| Some((f.default_sum_place()?, f.name()))).collect();
    placed.sort();
    placed.into_iter().map(|(_, name)| name).collect()
}
