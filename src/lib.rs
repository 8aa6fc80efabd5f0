//! kilc: kernel-based iterative learning control (KILC).
//!
//! Learns feedforward `f = Psi(r) theta` from recorded trials of a motion
//! system with a Gaussian prior `theta ~ N(0, K)`, and chooses the kernel's
//! hyperparameters by maximising the marginal likelihood (or GCV, SURE,
//! trial cross-validation). The mathematics are fixed in `DESIGN.md` and
//! `docs/math.md`.
//!
//! # A tune in a few lines
//!
//! A closed loop ([`LoopModel`], read from the model file format), one
//! simulated trial without feedforward, its square-root [`Statistics`], a
//! search over a [`SearchSpace`] by the [`Tuner`], and the [`Posterior`] of
//! the answer, whose mean is the next trial's feedforward:
//!
//! ```
//! use kilc::model::{try_simulate_trial, TrialSettings};
//! use kilc::reference::{Profile, Segment};
//! use kilc::{pipeline, LoopModel, SearchSpace, Statistics, Tuner};
//!
//! # fn main() -> kilc::Result<()> {
//! // The printer of the paper; `LoopModel::load(path)` reads a file.
//! let no_files = |name: &str| Err(kilc::KilcError::input(name, "no response files in this example"));
//! let model = LoopModel::from_toml_str(kilc::experiment::PRINTER_MODEL, "printer", no_files)?;
//! let (cl, ts) = (model.closed_loop()?, model.sample_time());
//! let move_ = Segment::Move { distance: 0.01, duration: 0.15, profile: Profile::Quintic };
//! let r = kilc::reference::build(&[Segment::Rest { duration: 0.02 }, move_, Segment::Rest { duration: 0.03 }], ts)?;
//! let f = vec![0.0; r.len()];
//! let settings = TrialSettings { noise_std: 1e-7, ..TrialSettings::linear() };
//! let truth = model.transfer().expect("a transfer-function model");
//! let trial = try_simulate_trial(truth, &r, &f, &settings, &mut kilc::rng::Rng::new(7))?;
//! let signals = [pipeline::trial_signals(&cl, &r, &trial.e, &f)];
//!
//! // One family and small FIR orders keep the example fast.
//! let space = SearchSpace::from_toml_str("families = [\"tc\"]\nn_ac = [2, 4]\nn_c = [4, 8]\nnonlinear = []\n", "space")?;
//! let largest = pipeline::largest_structure(&space).basis();
//! let stats = Statistics::from_trials(&cl, ts, &largest, &signals)?;
//! let result = Tuner::new(&stats).space(&space).seed(0).run()?;
//! let best = &result.best;
//! assert_eq!(best.kernel.family(), "tc");
//!
//! // The posterior of the answer, on the statistics of exactly its structure.
//! let stats_best = Statistics::from_trials(&cl, ts, &best.basis(), &signals)?;
//! let post = kilc::evidence::posterior(&stats_best, best)?;
//! assert_eq!(post.theta.len(), best.n_ac.unwrap_or(0) + best.n_c.unwrap_or(0) + 1);
//! # Ok(()) }
//! ```
//!
//! # The API
//!
//! The types most programs need are re-exported here:
//!
//! * the loop: [`LoopModel`] (a model file: plant and controller, or a
//!   measured closed loop) and its [`ClosedLoop`] (`S`, `J = SP`, filtering);
//! * the data: [`TrialSignals`] (`Y` of one trial) and their square-root
//!   [`Statistics`] (the only thing a search reads; [`stats_file`] stores them);
//! * a configuration: [`KilcConfig`] (FIR orders, nonlinear columns, kernel,
//!   `alpha`, `gamma`), its [`Posterior`] and the [`PosteriorFile`] that
//!   `apply` and `export` read ([`posterior_file`]);
//! * a search: [`SearchSpace`] (the `--space` file), [`Criterion`], [`Tuner`]
//!   and its [`TuneResult`];
//! * the evidence backends: the [`EvidenceBackend`] trait, the [`CpuBackend`],
//!   and the [`BackendChoice`] of `--backend` (the GPU backend is [`backend::gpu`], feature `gpu`).
//!
//! The public modules hold the rest of what a program calls: [`model`],
//! [`reference`](mod@reference) and [`rng`] (simulated trials), [`range`] (closed ranges), [`data`] (CSV and MAT trial
//! logs), [`kernel`] (the kernel families and their specification),
//! [`basis`] (the columns of `Psi(r)`), [`evidence`] (log evidence,
//! posterior, [`evidence::criteria`]), [`learning`] (the learning update and
//! [`robust`] convergence), [`tune`] (the search and its output tables),
//! [`experiment`] and [`corpus`] (closed-loop studies, the random plant
//! corpus), [`export`] (a posterior as a real-time filter), [`report`]
//! (figures, feature `plots`), [`pipeline`] and [`workflow`] (the job behind
//! each `kilc-tune` command, which the CLI and the Python package call),
//! [`io`], [`output`] and [`limits`] (bounded reading, all-or-nothing output
//! sets, every size limit), and [`error`].
//!
//! Everything else (the tuner's phases, the square-root kernels, the GPU
//! shaders' plumbing, the field-path parser) is the crate's inside:
//! `pub(crate)`, or `pub` only with the `testing` feature, which this crate's
//! own tests, benches and studies turn on; it is not an API.
//! `docs/architecture.md` draws the layers.
//!
//! # Features
//!
//! `gpu` (default; the wgpu backend, [`backend::gpu`]) and `plots` (default;
//! the PNG figures of [`report`]). Without them the library builds with
//! neither wgpu nor plotters: `--backend auto` is the CPU and jobs say that
//! no figures were drawn.

/// Declares a module of the library's inside: `pub(crate)`, or `pub` with the
/// `testing` feature, which the integration tests, benches and studies turn on
/// (Cargo.toml's dev-dependency on this crate). The public API is what the
/// crate root re-exports and the modules declared `pub`.
macro_rules! internal {
    ($(#[$meta:meta])* mod $name:ident;) => {
        $(#[$meta])*
        #[cfg(feature = "testing")]
        pub mod $name;
        $(#[$meta])*
        #[cfg(not(feature = "testing"))]
        pub(crate) mod $name;
    };
}

pub mod backend;
pub mod basis;
pub mod config;
pub mod corpus;
pub mod data;
pub mod error;
pub mod evidence;
pub mod experiment;
pub mod export;
internal! { mod field_paths; }
pub mod io;
pub mod kernel;
pub mod learning;
pub mod limits;
internal! { mod linalg; }
pub mod model;
pub mod output;
pub mod pipeline;
pub mod range;
pub mod reference;
pub mod report;
pub mod rng;
internal! { mod text; }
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
