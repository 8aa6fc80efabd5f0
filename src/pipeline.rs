//! The steps that the commands of `kilc-tune` and the Python package share.
//!
//! A command reads a model and trial logs, forms the data `Y = e + J f` of
//! each trial, picks an evidence backend and tunes or learns. The CLI
//! (`cli/`, crate `kilc-cli`) and the Python bindings (`python/`) call these
//! functions (the commands through [`crate::workflow`]), so that both reach
//! the same numbers from the same inputs.
use crate::backend::{cpu::CpuBackend, BackendTrials, EvidenceBackend};
use crate::config::KilcConfig;
use crate::data::Trial;
use crate::error::{KilcError, Result};
use crate::evidence::{posterior, Posterior, Statistics, TrialSignals};
use crate::kernel::{FirLayout, KernelSpec};
use crate::model::ClosedLoop;
use crate::tune::space::SearchSpace;
use crate::tune::{Progress, TuneResult, Tuner};

/// Which evidence backend evaluates the candidates (`--backend`).
///
/// ```
/// use kilc::BackendChoice;
/// assert_eq!("cpu".parse::<BackendChoice>().unwrap(), BackendChoice::Cpu);
/// assert!("tpu".parse::<BackendChoice>().is_err());
/// // `auto` is a GPU where one is found (feature `gpu`), else the CPU, and says which.
/// let backend = kilc::pipeline::choose_backend(BackendChoice::Cpu, true).unwrap();
/// assert!(backend.name().starts_with("cpu"));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendChoice {
    /// A hardware GPU adapter when one is found (not a software rasteriser), else the CPU; says which on stderr.
    Auto,
    /// The CPU (rayon) backend.
    Cpu,
    /// A GPU adapter (wgpu); an error when none is found.
    Gpu,
}

impl std::str::FromStr for BackendChoice {
    type Err = KilcError;
    /// `auto`, `cpu` or `gpu`.
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(BackendChoice::Auto),
            "cpu" => Ok(BackendChoice::Cpu),
            "gpu" => Ok(BackendChoice::Gpu),
            _ => Err(KilcError::input("backend", format!("'{s}' is not one of auto, cpu, gpu"))),
        }
    }
}

/// The data of one trial for the evidence: its reference and `Y = e + J f`.
///
/// Using the logged `f` (not the parameters that produced it) makes `Y`
/// independent of how that trial's feedforward was built (DESIGN.md §1).
pub fn trial_signals(cl: &ClosedLoop, r: &[f64], e: &[f64], f: &[f64]) -> TrialSignals {
    let jf = cl.apply_sp(f);
    let y = e.iter().zip(&jf).map(|(e, g)| e + g).collect();
    TrialSignals { r: r.to_vec(), y }
}

/// Refuse data without excitation: a constant reference makes every column
/// of `Psi` a (shifted) constant or zero, so the evidence has nothing to rank
/// configurations by. `names` are the data's origins for the message.
pub fn check_excitation<'a>(references: impl IntoIterator<Item = &'a [f64]>, names: &[String]) -> Result<()> {
    if references.into_iter().all(|r| r.iter().all(|&v| v == r[0])) {
        return Err(KilcError::input(
            format!("{}: column 'r'", names.join(", ")),
            "the reference is constant (no excitation): nothing can be learned or tuned from it; record a trial with motion",
        ));
    }
    Ok(())
}

/// The evidence backend for `--backend`: `gpu` insists on an adapter; `auto`
/// takes a hardware adapter when there is one (a software rasteriser such as
/// lavapipe is slower than the CPU backend) and says which unless `quiet`;
/// `cpu` is the CPU.
#[cfg(feature = "gpu")]
pub fn choose_backend(choice: BackendChoice, quiet: bool) -> Result<Box<dyn EvidenceBackend>> {
    use crate::backend::gpu::{list_adapters, GpuBackend};
    Ok(match choice {
        BackendChoice::Cpu => Box::new(CpuBackend),
        BackendChoice::Gpu => {
            let g = GpuBackend::new()?;
            if !quiet {
                eprintln!("backend gpu: {} ({})", g.name(), g.precision());
            }
            Box::new(g)
        }
        BackendChoice::Auto => {
            // Without a GPU device node there is no hardware adapter to find:
            // skip wgpu (and the software drivers' start-up and stderr noise).
            let hardware = gpu_device_node_present() && list_adapters().into_iter().any(|a| a.device_type != "cpu");
            match (hardware, hardware.then(GpuBackend::new)) {
                (true, Some(Ok(g))) => {
                    if !quiet {
                        eprintln!("backend auto: using GPU adapter {} ({})", g.name(), g.precision());
                    }
                    Box::new(g)
                }
                _ => {
                    if !quiet {
                        eprintln!("backend auto: no hardware GPU adapter found, using the CPU backend");
                    }
                    Box::new(CpuBackend)
                }
            }
        }
    })
}

/// The evidence backend for `--backend` in a build without the `gpu`
/// feature: `gpu` is an error, `auto` is the CPU (and says why unless `quiet`).
#[cfg(not(feature = "gpu"))]
pub fn choose_backend(choice: BackendChoice, quiet: bool) -> Result<Box<dyn EvidenceBackend>> {
    match choice {
        BackendChoice::Gpu => Err(KilcError::input("--backend gpu", "kilc was built without its `gpu` feature: no GPU backend")),
        BackendChoice::Auto | BackendChoice::Cpu => {
            if choice == BackendChoice::Auto && !quiet {
                eprintln!("backend auto: built without the gpu feature, using the CPU backend");
            }
            Ok(Box::new(CpuBackend))
        }
    }
}

/// Whether this machine may have a hardware GPU: on Linux, a DRM render
/// node (`/dev/dri/renderD*`), an NVIDIA device (`/dev/nvidia0`), AMD's
/// `/dev/kfd` or WSL's `/dev/dxg`; elsewhere always (adapters are enumerated).
pub fn gpu_device_node_present() -> bool {
    if !cfg!(target_os = "linux") {
        return true;
    }
    let node = |p: &str| std::path::Path::new(p).exists();
    let render =
        std::fs::read_dir("/dev/dri").map(|d| d.flatten().any(|e| e.file_name().to_string_lossy().starts_with("renderD"))).unwrap_or(false);
    render || node("/dev/nvidia0") || node("/dev/kfd") || node("/dev/dxg")
}

/// The configuration whose basis is the search space's largest structure
/// (the statistics a tune starts from are built for it).
pub fn largest_structure(space: &SearchSpace) -> KilcConfig {
    KilcConfig::new(
        Some(FirLayout { n_ac: space.max_n_ac(), n_c: space.max_n_c() }),
        space.nonlinear.union(),
        KernelSpec::default(),
        1.0,
        1.0,
    )
}

/// The posterior of a tune's best configuration. The best structure may have
/// grown beyond the statistics the search started from (`stats`); then the
/// backend builds them again from the trials' signals.
pub fn posterior_of_best(
    stats: &Statistics,
    best: &KilcConfig,
    backend: &dyn EvidenceBackend,
    cl: &ClosedLoop,
    sample_time: f64,
    signals: &[TrialSignals],
) -> Result<Posterior> {
    let best_stats = if crate::evidence::matching(stats, best).is_ok() {
        stats.clone()
    } else {
        backend.statistics(cl, sample_time, &best.basis(), signals)?.statistics
    };
    posterior(&best_stats, best)
}

/// The log evidence reported for an answer: what `kilc-tune evidence --config
/// best.json` computes on the same data (statistics of exactly its structure,
/// the quadratic term refined from the signals, `crate::evidence::refined`).
/// The search's own value comes from a column subset of a larger factor in
/// f64 and agrees to about 1e-9 relative.
pub fn reported_evidence(cl: &ClosedLoop, sample_time: f64, cfg: &KilcConfig, signals: &[TrialSignals]) -> Result<f64> {
    let stats = crate::evidence::Statistics::from_trials(cl, sample_time, &cfg.basis(), signals)?;
    crate::evidence::refined::log_evidence(&stats, cl, sample_time, cfg, signals)
}

/// One line describing the winner of a search (the CLI's and the Python package's summary).
pub fn best_summary(best: &KilcConfig, res: &crate::tune::TuneResult) -> String {
    // By a criterion other than the evidence: its value first, the evidence beside it.
    let criterion = match (best.criterion, best.criterion_value) {
        (Some(c), Some(v)) if !crate::evidence::criterion::rule(c).is_evidence() => format!("{} {v:.6e}, ", c.name()),
        _ => String::new(),
    };
    format!(
        "best: {} (n_ac {}, n_c {}), {criterion}log evidence {:.6}; {} candidates in {:.2} s on {}",
        best.kernel.label(),
        best.n_ac.unwrap_or(0),
        best.n_c.unwrap_or(0),
        best.log_evidence.unwrap_or(f64::NAN),
        res.evaluations,
        res.elapsed_s,
        res.backend
    )
}

/// What [`tune_signals`] returns.
#[derive(Debug, Clone)]
pub struct Tuned {
    /// The search's result (best configuration, ranking, diagnostics).
    pub result: TuneResult,
    /// The posterior of the best configuration.
    pub posterior: Posterior,
    /// The statistics of the search space's largest structure.
    pub statistics: Statistics,
    /// Where the statistics were built (`cpu` or a device name).
    pub statistics_device: String,
}

/// A cold tune of recorded trials (what `kilc-tune tune` does without
/// `--start` and `--accumulate`): the statistics of the space's largest
/// structure on `backend`, the search, and the best configuration's posterior.
#[allow(clippy::too_many_arguments)]
pub fn tune_signals(
    cl: &ClosedLoop,
    sample_time: f64,
    zeros: &[faer::c64],
    signals: &[TrialSignals],
    space: &SearchSpace,
    backend: &dyn EvidenceBackend,
    seed: u64,
    progress: Progress,
) -> Result<Tuned> {
    let full = largest_structure(space);
    let built = backend.statistics(cl, sample_time, &full.basis(), signals)?;
    let stats = built.statistics;
    let source = BackendTrials { backend, closed_loop: cl, sample_time, trials: signals };
    let mut result = Tuner::new(&stats).source(&source).space(space).zeros(zeros).backend(backend).seed(seed).progress(progress).run()?;
    let mut best = result.best.clone();
    best.log_evidence = Some(reported_evidence(cl, sample_time, &result.best, signals)?);
    one_evidence(&mut best, &mut result);
    let posterior = posterior_of_best(&stats, &result.best, backend, cl, sample_time, signals)?;
    Ok(Tuned { result, posterior, statistics: stats, statistics_device: built.device })
}

/// `Y` of library trials (see [`trial_signals`]).
pub fn signals_of(cl: &ClosedLoop, trials: &[Trial]) -> Vec<TrialSignals> {
    trials.iter().map(|t| trial_signals(cl, &t.r, &t.e, &t.f)).collect()
}

/// Report one log evidence for the answer everywhere (best.json's `log_evidence`
/// and `criterion_value`, its diagnostics, index.md, the summary line and the
/// answer's row of candidates.csv): the value re-evaluated on the data replaces
/// the search's own value (which agrees to about 1e-9 relative) wherever that appears.
/// `result.best` becomes `best` in every case.
pub fn one_evidence(best: &mut KilcConfig, result: &mut crate::tune::TuneResult) {
    let replaced = match (best.log_evidence, result.best.log_evidence) {
        (Some(lp), Some(old)) => (lp != old && result.objective.noise().is_some()).then_some((lp, old)),
        _ => None,
    };
    let Some((lp, old)) = replaced else {
        result.best = best.clone();
        return;
    };
    let swap = |v: &mut f64| {
        if *v == old {
            *v = lp;
        }
    };
    if let Some(c) = best.criterion_value.as_mut() {
        swap(c);
    }
    if let Some(d) = best.diagnostics.as_mut() {
        d.local_optima.iter_mut().chain(d.families_at_answer.iter_mut()).for_each(|o| swap(&mut o.score));
    }
    swap(&mut result.score);
    for r in &mut result.ranked {
        if let Ok(e) = r.outcome.as_mut() {
            swap(&mut e.score);
        }
    }
    result.best = best.clone();
}
