//! kilc: kernel-based iterative learning control (KILC).
//!
//! Learns feedforward `f = Psi(r) theta` from recorded trials of a motion
//! system with a Gaussian prior `theta ~ N(0, K)`, and chooses the kernel's
//! hyperparameters by maximising the marginal likelihood. The mathematics are
//! fixed in `DESIGN.md`; module map:
//!
//! * [`model`]: transfer functions, closed loop, lifted products, simulation
//! * [`reference`]: point-to-point reference profiles
//! * [`basis`]: FIR and nonlinear feedforward columns `Psi(r)`
//! * [`kernel`]: prior covariances of the FIR taps and their factors
//! * [`evidence`]: square-root sufficient statistics, log evidence, posterior; the
//!   stored statistics ([`evidence::stats_file`]) and the posterior JSON that `apply`
//!   reads ([`evidence::posterior_file`])
//! * [`learning`]: learning matrices and convergence measures; [`learning::robust`]:
//!   convergence of the update over a set of plants (`kilc-tune robust`)
//! * [`config`], [`data`]: the configuration JSON and the trial logs (CSV, MAT, column mapping)
//! * [`experiment`]: closed-loop trial experiments and the printer demo
//! * [`corpus`]: the random plant corpus (seeded closed-loop motion systems and their trials)
//! * [`export`]: a posterior as a real-time filter (C header, JSON, CSV), validated against `apply`
//! * [`field_paths`]: parse errors of text written one field per line, moved to the field
//! * [`io`], [`output`]: reading inputs (size-capped), and all-or-nothing output sets
//! * [`limits`]: every bound on a size taken from a file or the command line
//! * [`pipeline`]: the steps the CLI and the Python package share (trial data, backend choice, a cold tune)
//! * [`linalg`], [`range`], [`text`]: the lowest layer: the dot product, closed ranges
//!   as files write them, number formatting and one-line messages
//! * [`workflow`]: the jobs behind the commands (tune, simulate, demo, ...), one file per job; the
//!   `kilc-tune` binary (crate `kilc-cli`, folder `cli/`) parses arguments and calls them
//!
//! The types most programs need are re-exported at the top: a model
//! ([`LoopModel`], its [`ClosedLoop`]), the data of a trial
//! ([`TrialSignals`]) and their square-root [`Statistics`], a configuration
//! ([`KilcConfig`]) and its [`Posterior`], a search ([`SearchSpace`],
//! [`Tuner`], [`TuneResult`]), the evidence backends ([`EvidenceBackend`],
//! [`CpuBackend`], [`BackendChoice`]) and the posterior file that `apply`
//! reads ([`PosteriorFile`]). `docs/architecture.md` draws the layers.
//!
//! Cargo features: `gpu` (default; the wgpu backend, [`backend::gpu`]) and `plots`
//! (default; the PNG figures of [`report`]). Without them the library builds with
//! neither wgpu nor plotters: `--backend auto` is the CPU and jobs say that no figures were drawn.

pub mod backend;
pub mod basis;
pub mod config;
pub mod corpus;
pub mod data;
pub mod error;
pub mod evidence;
pub mod experiment;
pub mod export;
pub mod field_paths;
pub mod io;
pub mod kernel;
pub mod learning;
pub mod limits;
pub mod linalg;
pub mod model;
pub mod output;
pub mod pipeline;
pub mod range;
pub mod reference;
pub mod report;
pub mod rng;
pub mod text;
pub mod tune;
pub mod workflow;

pub use error::{KilcError, Result};

// The types most programs need (see the crate documentation).
pub use backend::{cpu::CpuBackend, EvidenceBackend};
pub use config::{Criterion, KilcConfig};
pub use evidence::posterior_file::PosteriorFile;
pub use evidence::{Posterior, Statistics, TrialSignals};
pub use model::{ClosedLoop, LoopModel};
pub use pipeline::BackendChoice;
pub use tune::space::SearchSpace;
pub use tune::{TuneResult, Tuner};

// Old paths of moved modules, kept so that the CLI, the experiments, the Python
// package and the tests need no change.
pub use evidence::{posterior_file, stats_file};
pub use learning::robust;
