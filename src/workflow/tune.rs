//! `tune`: choose the configuration that maximises the marginal likelihood of
//! recorded trials, and write `best.json`, `posterior.json`, `statistics.json`,
//! `candidates.csv`, `feedforward.csv`, `region.json` (and the figures).
#[cfg(feature = "plots")]
use super::figures;
use super::inputs::{self, DataFiles};
use super::say::{Say, SearchProgress};
use super::warm;
use crate::config::KilcConfig;
use crate::error::Result;
use crate::evidence::source::StatisticsSource;
use crate::io::OutputSet;
use crate::pipeline::BackendChoice;
use crate::posterior_file::PosteriorFile;
use crate::stats_file::StatisticsFile;
use crate::tune::candidate::Stage;
use crate::tune::space::SearchSpace;
use crate::tune::TuneResult;
use serde_json::json;
use std::path::Path;

/// What `tune` is asked to do.
#[derive(Debug, Clone, Copy)]
pub struct TuneJob<'a> {
    /// Model file (TOML).
    pub model: &'a Path,
    /// The recorded trials (the new ones, with `accumulate`).
    pub data: DataFiles<'a>,
    /// Search space file (TOML); the default space without one.
    pub space: Option<&'a Path>,
    /// Evidence backend.
    pub backend: BackendChoice,
    /// Seed of the quasi-random design.
    pub seed: u64,
    /// The criterion to search by (overrides the space's).
    pub criterion: Option<crate::evidence::criteria::Criterion>,
    /// SURE's noise variance (overrides the space's).
    pub noise_variance: Option<f64>,
    /// Output folder.
    pub out: &'a Path,
    /// Warm start: a configuration JSON (best.json) or a posterior JSON.
    pub start: Option<&'a Path>,
    /// Stored statistics of earlier trials (a previous tune's `statistics.json`).
    pub accumulate: Option<&'a Path>,
    /// Which stderr lines are printed.
    pub say: Say,
    /// Write the PNG figures and `index.md`.
    pub plots: bool,
}

/// What `tune` found (its files are written).
#[derive(Debug, Clone)]
pub struct TuneOutcome {
    /// The search's result.
    pub result: TuneResult,
    /// The reported best configuration (its evidence re-evaluated on the data where it can be).
    pub best: KilcConfig,
    /// `best.json` as written.
    pub best_json: String,
}

impl TuneOutcome {
    /// The one-line summary of the answer (as `tune` prints it).
    pub fn summary(&self) -> String {
        crate::pipeline::best_summary(&self.best, &self.result)
    }

    /// The warnings about the answer (also in `best.json`'s diagnostics).
    pub fn warnings(&self) -> impl Iterator<Item = &String> {
        self.best.diagnostics.iter().flat_map(|d| &d.warnings)
    }
}

/// The files `tune` writes whatever it finds (figures depend on the answer).
const PLANNED: [&str; 9] = [
    "best.json",
    "posterior.json",
    "statistics.json",
    "candidates.csv",
    "feedforward.csv",
    "region.json",
    "index.md",
    "impulse_response.png",
    "prediction_check.png",
];

/// Read the search space file, or the default space.
pub fn load_space(path: Option<&Path>) -> Result<SearchSpace> {
    match path {
        Some(p) => SearchSpace::from_toml_str(&crate::io::read_text(p)?, &p.display().to_string()),
        None => Ok(SearchSpace::default()),
    }
}

/// Run the tune of `job` and write its outputs, all or nothing.
pub fn tune(job: &TuneJob) -> Result<TuneOutcome> {
    let say = job.say;
    let quiet = !say.progress;
    let (model, cl) = inputs::load_stable(job.model)?;
    let ts = model.sample_time();
    let mut space = load_space(job.space)?;
    let where_space = job.space.map_or("search space (default)".to_string(), |p| p.display().to_string());
    if let Some(c) = job.criterion {
        space.criterion = c;
    }
    if job.noise_variance.is_some() {
        space.noise_variance = job.noise_variance;
    }
    if job.criterion.is_some() || job.noise_variance.is_some() {
        space.validate().map_err(|e| e.at(&format!("{where_space} with the command line's --criterion/--noise-variance")))?;
    }
    let full = crate::pipeline::largest_structure(&space);
    let where_ = job.space.map_or("search space (default)".to_string(), |p| p.display().to_string());
    let trials = inputs::load_trials(&job.data, job.model, &model, &cl, &full, Path::new(&where_))?;
    let start = job.start.map(warm::load_start).transpose()?;
    if let (Some(cfg), Some(path)) = (&start, job.start) {
        warm::check_start_structure(cfg, path, &space, say);
    }
    warm::warn_repeated_trials(&trials, say);
    let stored = job.accumulate.map(|p| warm::load_accumulated(p, &cl, ts, &full, &space, &trials, say)).transpose()?;
    // The folder checked and locked, its names checked, before the work.
    let mut outputs = OutputSet::for_folder(job.out)?;
    for name in PLANNED {
        outputs.expect(&job.out.join(name))?;
    }
    // Chosen (and announced) only once the inputs are known to be valid.
    let backend = crate::pipeline::choose_backend(job.backend, quiet)?;
    // With `--backend gpu` the device builds the statistics (the CPU where it cannot, saying why).
    let signals = inputs::signals(&trials);
    let built = backend.statistics(&cl, ts, &full.basis(), &signals)?;
    if !quiet && built.device != "cpu" {
        eprintln!("statistics on {}", built.device);
    }
    let stats = match &stored {
        Some(file) => file.to_statistics().combine(&built.statistics)?,
        None => built.statistics,
    };
    let identity = warm::combined_identity(stored.as_ref(), inputs::data_identity(&trials));
    let progress = SearchProgress::new(say, false);
    let report = |done: usize, total: usize, stage: &str| progress.report(done, total, stage);
    let source = crate::backend::BackendTrials { backend: backend.as_ref(), closed_loop: &cl, sample_time: ts, trials: &signals };
    // Stored statistics have no signals to rebuild from: with --accumulate the FIR orders cannot grow past them.
    let source: Option<&dyn StatisticsSource> = if stored.is_some() { None } else { Some(&source) };
    let zeros = model.plant_zeros();
    let mut result = crate::tune::Tuner::new(&stats)
        .source_opt(source)
        .space(&space)
        .zeros(&zeros)
        .backend(backend.as_ref())
        .seed(job.seed)
        .progress(&report)
        .start(start.clone())
        .run()?;
    progress.finish();
    if start.is_some() && !result.ranked.iter().any(|r| r.candidate.stage == Stage::Start) {
        say.warn(
            "the --start configuration matches no template of the search space (structure, family, nonlinear columns); the tune ran cold",
        );
    }
    // best.json's log_evidence is the value `evidence --config best.json` computes on
    // the same data (statistics of exactly its structure, quadratic term refined from
    // the signals): the search's own value comes from a column subset of a larger
    // factor and agrees only to ~1e-9 relative. Stored statistics (--accumulate) have
    // no signals: there the search's value is kept.
    let mut best = result.best.clone();
    if stored.is_none() {
        match crate::pipeline::reported_evidence(&cl, ts, &best, &signals) {
            Ok(lp) => best.log_evidence = Some(lp),
            Err(e) => {
                say.warn(&format!("the answer's evidence could not be re-evaluated on the data ({e}); best.json keeps the search's value"))
            }
        }
    }
    crate::pipeline::one_evidence(&mut best, &mut result);
    // The best structure may have grown beyond the statistics the search started from.
    let post = crate::pipeline::posterior_of_best(&stats, &best, backend.as_ref(), &cl, ts, &signals)?;
    let (trial, sig) = inputs::last_trial(&trials)?;
    let (f, f_std) = post.feedforward(&sig.r, ts);
    let out = job.out;
    let best_json = best.to_json();
    outputs.write(&out.join("best.json"), best_json.as_bytes())?;
    let post_file = PosteriorFile::from_posterior(&post, ts, identity.clone()).with_reference(&sig.r);
    outputs.write(&out.join("posterior.json"), post_file.to_json().as_bytes())?;
    let mut stats_file = StatisticsFile::from_statistics(&stats, ts, warm::sp_head(&cl), identity.samples_per_trial, identity.files);
    if let Some(digests) = warm::combined_digests(stored.as_ref(), &trials) {
        stats_file.trial_digests = digests;
    }
    outputs.write(&out.join("statistics.json"), stats_file.to_json().as_bytes())?;
    outputs.write(&out.join("candidates.csv"), crate::tune::output::candidates_csv(&result).as_bytes())?;
    outputs.write(&out.join("feedforward.csv"), inputs::feedforward_csv(&f, &f_std).as_bytes())?;
    outputs.write(&out.join("region.json"), inputs::json_text(&region_json(&result, &best), true)?.as_bytes())?;
    #[cfg(not(feature = "plots"))]
    if job.plots {
        let _ = trial; // its error is drawn in prediction_check.png
        super::no_figures("the tune's figures and index.md");
    }
    #[cfg(feature = "plots")]
    if job.plots {
        let mut index = figures::Index::default();
        figures::tuning(&mut index, &mut outputs, out, &result)?;
        figures::impulse(&mut index, &mut outputs, out, "impulse_response.png", &post.theta, &post.theta_std, &best)?;
        let (pred, std) = post.predicted_error(&cl, &sig.r, &sig.y, ts);
        figures::prediction(&mut index, &mut outputs, out, "prediction_check.png", ts, &trial.e, &pred, &std)?;
        index.finish(&mut outputs, out, "index.md")?;
    }
    outputs.commit()?;
    Ok(TuneOutcome { result, best, best_json })
}

/// `region.json`: the Laplace region of the optimum in the search coordinates.
pub fn region_json(result: &TuneResult, best: &KilcConfig) -> serde_json::Value {
    let note = match result.region_pd {
        _ if result.objective.noise().is_none() => "no Laplace region: the search minimised a criterion, not the evidence",
        Some(true) => "intervals are not clamped to the search box; beyond_search_box marks those that leave it",
        Some(false) => "the negative Hessian at the optimum is not positive definite: no Laplace region exists there",
        None => "the Hessian could not be computed at the optimum",
    };
    json!({
        "level": 0.95,
        "method": "Laplace approximation of the log evidence in the search coordinates; scales in the user's units at gamma*",
        "family": best.kernel.label(),
        "hessian_positive_definite": result.region_pd,
        "note": note,
        "intervals": result.region,
    })
}
