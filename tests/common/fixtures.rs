//! Small fixtures several test files share: an experiment file with one
//! method, and an OBF kernel with complex and real poles.
use kilc::kernel::{KernelSpec, ObfParams};

/// An experiment file over `model`: two trials of one short move, one ILCBF
/// method; `extra` lines go after the seed.
pub fn experiment_toml(model: &str, extra: &str) -> String {
    format!(
        r#"model = "{model}"
trials = 2
seed = 1
{extra}
[reference]
segments = [
  {{ kind = "rest", duration = 0.05 }},
  {{ kind = "move", distance = 0.1, duration = 0.2, profile = "cubic" }},
  {{ kind = "rest", duration = 0.05 }},
]

[simulation]
noise_std = 1e-6

[[method]]
name = "ilcbf"
config = {{ nonlinear = ["acceleration"], kernel = {{ family = "identity", lambda = 1.0 }}, alpha = 1.0, gamma = 0.0 }}
"#
    )
}

/// An OBF kernel with a complex pole pair and a real pole on the causal
/// side, one real pole on the anti-causal side.
pub fn obf_example() -> KernelSpec {
    KernelSpec::Obf(ObfParams {
        causal_poles: vec![[0.6, 0.0], [0.3, 0.5], [0.3, -0.5]],
        anticausal_poles: vec![[-0.4, 0.0]],
        lambda: 2.0,
        functions_c: Some(4),
        functions_ac: Some(2),
        decay: Some(0.8),
    })
}
