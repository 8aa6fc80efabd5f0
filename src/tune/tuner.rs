//! [`Tuner`]: the one way into a search. Built once from the statistics it
//! starts from, with everything else defaulted (the default search space,
//! the CPU backend, seed 0, no progress, no plant zeros, a cold start), and
//! run with [`Tuner::run`]. The CLI's `tune`, the experiments' tunes and
//! re-tunes, the Python package and the tests all go through it.
use super::space::SearchSpace;
use super::{warm, Progress, TuneResult};
use crate::backend::cpu::CpuBackend;
use crate::backend::EvidenceBackend;
use crate::config::KilcConfig;
use crate::error::Result;
use crate::evidence::source::StatisticsSource;
use crate::evidence::Statistics;
use faer::c64;

/// The progress hook of a tune nobody watches.
fn silent(_: usize, _: usize, _: &str) {}

/// One tune: its inputs, then [`Tuner::run`].
///
/// The statistics must hold the space's largest structure
/// ([`crate::pipeline::largest_structure`]); the crate documentation builds
/// them from a simulated trial, as the hidden lines here do. The seed changes
/// the order of the work, and on this small case not the answer:
///
/// ```
/// use kilc::{SearchSpace, Tuner};
/// # use kilc::model::{try_simulate_trial, TrialSettings};
/// # use kilc::reference::{Profile, Segment};
/// # fn main() -> kilc::Result<()> {
/// # let model = kilc::LoopModel::from_toml_str(kilc::experiment::PRINTER_MODEL, "printer", |n: &str| Err(kilc::KilcError::input(n, "none")))?;
/// # let (cl, ts) = (model.closed_loop()?, model.sample_time());
/// # let r = kilc::reference::build(&[Segment::Rest { duration: 0.02 }, Segment::Move { distance: 0.01, duration: 0.15, profile: Profile::Cubic }, Segment::Rest { duration: 0.03 }], ts)?;
/// # let f = vec![0.0; r.len()];
/// # let trial = try_simulate_trial(model.transfer().unwrap(), &r, &f, &TrialSettings { noise_std: 1e-7, ..TrialSettings::linear() }, &mut kilc::rng::Rng::new(3))?;
/// # let signals = [kilc::pipeline::trial_signals(&cl, &r, &trial.e, &f)];
/// let space = SearchSpace::from_toml_str("families = [\"dc\", \"tc\"]\nn_ac = [2, 4]\nn_c = [4, 8]\nnonlinear = []\n", "space")?;
/// # let stats = kilc::Statistics::from_trials(&cl, ts, &kilc::pipeline::largest_structure(&space).basis(), &signals)?;
/// let first = Tuner::new(&stats).space(&space).seed(0).run()?;
/// let second = Tuner::new(&stats).space(&space).seed(1).run()?;
/// assert_eq!((first.best.kernel.label(), first.best.n_ac, first.best.n_c), (second.best.kernel.label(), second.best.n_ac, second.best.n_c));
/// assert!(first.evaluations > 0 && first.best.log_evidence.is_some());
/// # Ok(()) }
/// ```
pub struct Tuner<'a> {
    stats: &'a Statistics,
    source: Option<&'a dyn StatisticsSource>,
    /// `None`: the default space, made when the tune runs.
    space: Option<&'a SearchSpace>,
    zeros: &'a [c64],
    backend: &'a dyn EvidenceBackend,
    seed: u64,
    progress: Progress<'a>,
    start: Option<KilcConfig>,
}

impl<'a> Tuner<'a> {
    /// A tune of `stats`, the square-root statistics of the search space's
    /// largest structure (FIR orders can shrink at an edge, and grow past it
    /// only with a [`Tuner::source`]).
    pub fn new(stats: &'a Statistics) -> Self {
        Tuner { stats, source: None, space: None, zeros: &[], backend: &CpuBackend, seed: 0, progress: &silent, start: None }
    }

    /// Where statistics of larger structures come from when an FIR order grows past `stats`.
    pub fn source(mut self, source: &'a dyn StatisticsSource) -> Self {
        self.source = Some(source);
        self
    }

    /// [`Tuner::source`] where there may be none (stored statistics have no signals).
    pub fn source_opt(mut self, source: Option<&'a dyn StatisticsSource>) -> Self {
        self.source = source;
        self
    }

    /// The search space (default: [`SearchSpace::default`]).
    pub fn space(mut self, space: &'a SearchSpace) -> Self {
        self.space = Some(space);
        self
    }

    /// The plant's zeros, where the OBF family takes its model poles from (default: none).
    pub fn zeros(mut self, zeros: &'a [c64]) -> Self {
        self.zeros = zeros;
        self
    }

    /// The evidence backend (default: the CPU).
    pub fn backend(mut self, backend: &'a dyn EvidenceBackend) -> Self {
        self.backend = backend;
        self
    }

    /// The seed of the quasi-random design (default 0).
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// The progress hook, called with (done, total, stage) (default: none).
    pub fn progress(mut self, progress: Progress<'a>) -> Self {
        self.progress = progress;
        self
    }

    /// A previous optimum to start from (user units, as in `best.json`; default: cold).
    pub fn start(mut self, start: Option<KilcConfig>) -> Self {
        self.start = start;
        self
    }

    /// Run the search.
    pub fn run(&self) -> Result<TuneResult> {
        let opts = warm::TuneOptions { start: self.start.clone() };
        let default;
        let space = match self.space {
            Some(s) => s,
            None => {
                default = SearchSpace::default();
                &default
            }
        };
        super::search(self.stats, self.source, space, self.zeros, self.backend, self.seed, self.progress, &opts)
    }
}
