//! `--backend`: the evidence backend, as clap parses it.
use kilc::pipeline::BackendChoice as Choice;

/// Which evidence backend evaluates the candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendChoice {
    /// A hardware GPU adapter when one is found (not a software rasteriser), else the CPU; says which on stderr.
    Auto,
    /// The CPU (rayon) backend.
    Cpu,
    /// A GPU adapter (wgpu); an error when none is found.
    Gpu,
}

impl From<BackendChoice> for Choice {
    fn from(b: BackendChoice) -> Choice {
        match b {
            BackendChoice::Auto => Choice::Auto,
            BackendChoice::Cpu => Choice::Cpu,
            BackendChoice::Gpu => Choice::Gpu,
        }
    }
}
