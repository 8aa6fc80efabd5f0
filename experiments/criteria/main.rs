//! The criteria study (issue 24): which tuning criterion gives the best next
//! trials? For each plant, the tuner chooses a configuration by each criterion
//! (the evidence, GCV, SURE, and trial cross-validation where there are several
//! training trials) on trial 1 and on trials 1 to 3 of ILCBF's run (a fixed
//! feedforward, so that the training data do not depend on the criterion);
//! each configuration then learns ten trials from zero feedforward (the
//! library's trial runner, as the demo's tuned KILC does) and runs the new
//! reference once (the demo's transfer study).
//!
//! `cargo run --release --example criteria_study` regenerates
//! `experiments/criteria/results.md` (run from the repository root) and prints
//! the page. `-- --plants 0,2` picks plants (by index), `-- --jobs 1` runs one
//! plant at a time (default 2: the tuner keeps about one core busy),
//! `-- --training 1` tunes on trial 1 only (`1,3`: the default),
//! `-- --quick` a small search (a plumbing check); either writes the page only to stdout, unless
//! `-- --out PATH` names a file.
#[path = "../../tests/common/corpus.rs"]
mod corpus;

use kilc::backend::cpu::CpuBackend;
use kilc::config::KilcConfig;
use kilc::evidence::criteria::{self, Criteria, Criterion as Crit};
use kilc::evidence::{Statistics, TrialSignals};
use kilc::experiment::{recorded_signals, run_methods, transfer, tune_on_trials, Experiment, Method, MethodRun, TunedMethod};
use kilc::model::Model;
use kilc::tune::space::SearchSpace;
use kilc::tune::TuneResult;
use std::fmt::Write as _;
use std::time::Instant;

/// The committed results page.
const RESULTS_PAGE: &str = "experiments/criteria/results.md";

/// Trials of ILCBF's run the tuner sees: trial 1, and trials 1 to 3.
const TRAINING: [usize; 2] = [1, 3];

/// Whether `crit` is defined on `trials` training trials (trial CV needs two or more).
fn applies(crit: Crit, trials: usize) -> bool {
    crit != Crit::TrialCv || trials >= 2
}

/// The search space that tunes for `crit`, SURE at the fixed noise variance
/// `sigma2` (the evidence optimum's gamma on the same data, what the search
/// takes by default, found there by a first search; given here, since the
/// study has just run that search); the library's message where the search
/// cannot tune for it.
fn space_for(crit: Crit, sigma2: f64, quick: bool) -> Result<SearchSpace, String> {
    let mut space = SearchSpace::default();
    if quick {
        space.points = 16;
        space.refine = 1;
        space.iterations = 10;
    }
    space.criterion = crit;
    if crit == Crit::Sure {
        space.noise_variance = Some(sigma2);
    }
    space.validate().map_err(|e| e.to_string())?;
    Ok(space)
}

/// A plant of the study: the learning model and the true plant.
struct Plant {
    name: &'static str,
    model: Model,
    truth: Model,
}

/// The printer, its gain-1.2 mismatch, and two plants of the seed corpus.
fn plants(exp: &Experiment) -> Vec<Plant> {
    let printer = exp.model.clone();
    let gain = exp.mismatches.iter().find(|m| m.name == "gain-1.2").expect("the printer experiment's gain-1.2 mismatch");
    let sets = corpus::data_sets();
    let corpus_model =
        |name: &str| sets.iter().find(|d| d.name == name).unwrap_or_else(|| panic!("corpus data set '{name}'")).model.clone();
    let resonance = corpus_model("NMP + resonance");
    let slow = corpus_model("slow stable zero");
    vec![
        Plant { name: "printer (plant = model)", model: printer.clone(), truth: printer.clone() },
        Plant { name: "printer, true gain x1.2", model: printer.clone(), truth: gain.truth(&printer) },
        Plant { name: "NMP + resonance", model: resonance.clone(), truth: resonance },
        Plant { name: "slow stable zero", model: slow.clone(), truth: slow },
    ]
}

/// The printer experiment learned with `model`: ILCBF as the only method, the
/// new reference without lifted ILC.
fn experiment_for(base: &Experiment, model: &Model) -> Experiment {
    let mut exp = base.clone();
    exp.model = model.clone();
    exp.methods.retain(|m| m.name == "ilcbf");
    exp.tuned.clear();
    exp.mismatches.clear();
    exp.robust = None;
    exp.robust_full = false;
    exp.full_methods.clear();
    if let Some(t) = exp.transfer.as_mut() {
        t.lifted = false;
        t.full = false;
    }
    exp
}

/// One tune of the study.
struct Tuned {
    training: usize,
    crit: Crit,
    result: TuneResult,
    seconds: f64,
    /// The criteria of the answer on its training data (SURE at the study's sigma^2).
    criteria: Criteria,
    log_evidence: f64,
}

/// The criteria and log evidence of `cfg` on `signals`, SURE at `sigma2`.
fn assess(exp: &Experiment, signals: &[TrialSignals], cfg: &KilcConfig, sigma2: f64) -> (Criteria, f64) {
    let cl = exp.model.closed_loop();
    let ts = exp.model.sample_time;
    let per: Vec<Statistics> =
        signals.iter().map(|s| Statistics::from_trials(&cl, ts, &cfg.basis(), std::slice::from_ref(s)).expect("statistics")).collect();
    let all = Statistics::from_trials(&cl, ts, &cfg.basis(), signals).expect("statistics");
    let c = criteria::with_trials(&per, cfg, Some(sigma2)).expect("criteria");
    (c, kilc::evidence::log_evidence(&all, cfg).expect("log evidence"))
}

/// One row of the results: a tuned configuration's ten trials and the new reference.
struct Row {
    tuned: Tuned,
    run: MethodRun,
    transfer_rmse: f64,
}

impl Row {
    fn trial10(&self) -> f64 {
        *self.run.rmse.last().expect("trials")
    }
    fn late_mean(&self) -> f64 {
        late_mean(&self.run.rmse)
    }
}

/// The mean RMSE of trials 6 to 10.
fn late_mean(rmse: &[f64]) -> f64 {
    let late = &rmse[rmse.len().saturating_sub(5)..];
    late.iter().sum::<f64>() / late.len() as f64
}

/// A plant's study: ILCBF's run and the rows.
struct PlantStudy {
    name: &'static str,
    ilcbf: MethodRun,
    ilcbf_transfer: f64,
    no_ff_transfer: f64,
    rows: Vec<Row>,
    /// Criteria the search could not tune for, with the library's reason.
    skipped: Vec<(Crit, String)>,
    seconds: f64,
}

fn study_plant(base: &Experiment, plant: &Plant, training_sets: &[usize], quick: bool) -> PlantStudy {
    let t0 = Instant::now();
    let exp = experiment_for(base, &plant.model);
    let ilcbf = run_methods(&exp, &plant.truth, &exp.methods, None).expect("ILCBF run").remove(0);
    let mut tunes = Vec::new();
    let mut skipped = Vec::new();
    for &training in training_sets {
        let signals = recorded_signals(&exp, &ilcbf, training);
        let mut sigma2 = f64::NAN;
        for crit in Crit::ALL.into_iter().filter(|c| applies(*c, training)) {
            let space = match space_for(crit, sigma2, quick) {
                Ok(space) => space,
                Err(why) => {
                    eprintln!("{}: trials 1..{training}: {} skipped: {why}", plant.name, crit.name());
                    skipped.push((crit, why));
                    continue;
                }
            };
            let tuned = TunedMethod { name: crit.name().into(), space: Some(space), seed: 0, retune: Default::default(), full: false };
            let start = Instant::now();
            let result = tune_on_trials(&exp, &signals, &tuned, &CpuBackend, &|_, _, _| {}).expect("tune");
            let seconds = start.elapsed().as_secs_f64();
            if crit == Crit::Evidence {
                sigma2 = result.best.gamma;
            }
            let (criteria, log_evidence) = assess(&exp, &signals, &result.best, sigma2);
            eprintln!(
                "{}: trials 1..{training}: {} chose {} in {seconds:.1} s ({} evaluations)",
                plant.name,
                crit.name(),
                describe(&result.best),
                result.evaluations
            );
            tunes.push(Tuned { training, crit, result, seconds, criteria, log_evidence });
        }
    }
    let methods: Vec<Method> = tunes
        .iter()
        .map(|t| {
            let mut config = t.result.best.clone();
            config.elapsed_s = None;
            Method { name: format!("{}@{}", t.crit.name(), t.training), config, retune: None }
        })
        .collect();
    let runs = run_methods(&exp, &plant.truth, &methods, None).expect("learning runs");
    let mut all = vec![ilcbf.clone()];
    all.extend(runs.iter().cloned());
    let moved = transfer::run_against(&exp, &plant.truth, &all).expect("new reference");
    let rmse_of = |name: &str| moved.iter().find(|m| m.name == name).map(|m| m.rmse).expect("transfer run");
    let rows = tunes
        .into_iter()
        .zip(runs)
        .map(|(tuned, run)| {
            let transfer_rmse = rmse_of(&run.name);
            Row { tuned, run, transfer_rmse }
        })
        .collect();
    PlantStudy {
        name: plant.name,
        ilcbf_transfer: rmse_of("ilcbf"),
        no_ff_transfer: rmse_of("no feedforward"),
        ilcbf,
        rows,
        skipped,
        seconds: t0.elapsed().as_secs_f64(),
    }
}

/// `tc 100/50` etc.: the family and the FIR structure of a configuration.
fn describe(cfg: &KilcConfig) -> String {
    format!("{} {}/{}", cfg.kernel.family(), cfg.n_ac.unwrap_or(0), cfg.n_c.unwrap_or(0))
}

fn mm(x: f64) -> String {
    format!("{:.4}", x * 1e3)
}

/// The geometric mean of `xs`.
fn geomean(xs: &[f64]) -> f64 {
    (xs.iter().map(|x| x.ln()).sum::<f64>() / xs.len() as f64).exp()
}

/// The results page; `floor_mm` is the experiment's measurement floor, `training_sets` the trial counts trained on.
fn page(studies: &[PlantStudy], floor_mm: f64, training_sets: &[usize], total_s: f64, jobs: usize, quick: bool, command: &str) -> String {
    let training = training_sets.iter().map(|&n| format!("**{}**", trained(n))).collect::<Vec<_>>().join(" and on ");
    let mut s = String::new();
    let _ = writeln!(s, "# Which tuning criterion tracks best (issue 24)\n");
    let _ = writeln!(
        s,
        "Generated by `{command}` in {total_s:.0} s ({jobs} plant(s) at a time, each tune's wall time below is under \
         that load){}. Do not edit by hand.\n",
        if quick { " (`--quick`: a small search, a plumbing check only)" } else { "" }
    );
    let _ = writeln!(
        s,
        "Each plant runs the printer experiment (experiments/printer: reference N = 1200, Coulomb friction, encoder \
         quantisation, 1e-5 m noise, seed 1). The tuner (default search space, seed 0, CPU backend) chooses a \
         configuration by each criterion on {training} of ILCBF's run (trial 1 with zero \
         feedforward, later trials with ILCBF's; `Y = e + J f`), so that the training data are the same for every \
         criterion. Each configuration then learns ten trials from zero feedforward against the true plant (the \
         library's trial runner, as the demo's tuned KILC), and its last posterior runs the new reference once \
         (N = 1300, `f = Psi(r_new) theta`, the demo's transfer study). SURE's noise variance is the gamma of the \
         evidence optimum on the same training data (the search's default). Trial CV needs two or more trials.\n"
    );
    let _ = writeln!(s, "RMSE in mm; the measurement floor (quantisation and noise) is {floor_mm:.4} mm.\n");
    let _ = writeln!(
        s,
        "| plant | trained on | criterion | chose | trial 10 | mean 6-10 | new reference | tune [s] |\n| --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for st in studies {
        for row in &st.rows {
            let t = &row.tuned;
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {:.1} |",
                st.name,
                trained(t.training),
                t.crit.name(),
                describe(&t.result.best),
                mm(row.trial10()),
                mm(row.late_mean()),
                mm(row.transfer_rmse),
                t.seconds
            );
        }
        let _ = writeln!(
            s,
            "| {} | | ILCBF (for scale) | identity, r'' and sign(r') | {} | {} | {} | |",
            st.name,
            mm(*st.ilcbf.rmse.last().expect("trials")),
            mm(late_mean(&st.ilcbf.rmse)),
            mm(st.ilcbf_transfer)
        );
    }
    let mut not_run: Vec<String> =
        studies.iter().flat_map(|st| st.skipped.iter().map(|(c, why)| format!("`{}` ({why})", c.name()))).collect();
    not_run.dedup();
    if !not_run.is_empty() {
        let _ = writeln!(s, "\nNot run, the search cannot tune for it: {}.", not_run.join("; "));
    }
    let _ = writeln!(s, "\nNo feedforward on the new reference: {}.\n", {
        let v: Vec<String> = studies.iter().map(|st| format!("{} {} mm", st.name, mm(st.no_ff_transfer))).collect();
        v.join("; ")
    });
    // Relative to the evidence in the same plant and training data.
    let _ = writeln!(
        s,
        "## Against the evidence\n\nEach criterion's RMSE over the evidence's on the same plant and training data: \
         the geometric mean over the rows where both ran (below 1: better than the evidence), and in how many of \
         them it is lower.\n"
    );
    let _ =
        writeln!(s, "| criterion | rows | trial 10 | mean 6-10 | new reference | lower mean 6-10 |\n| --- | --- | --- | --- | --- | --- |");
    for crit in Crit::ALL.into_iter().filter(|c| *c != Crit::Evidence) {
        let mut ratios: [Vec<f64>; 3] = Default::default();
        for st in studies {
            for row in st.rows.iter().filter(|r| r.tuned.crit == crit) {
                let Some(ev) = st.rows.iter().find(|r| r.tuned.crit == Crit::Evidence && r.tuned.training == row.tuned.training) else {
                    continue;
                };
                ratios[0].push(row.trial10() / ev.trial10());
                ratios[1].push(row.late_mean() / ev.late_mean());
                ratios[2].push(row.transfer_rmse / ev.transfer_rmse);
            }
        }
        if ratios[0].is_empty() {
            continue;
        }
        let lower = ratios[1].iter().filter(|r| **r < 1.0).count();
        let _ = writeln!(
            s,
            "| {} | {} | {:.3} | {:.3} | {:.3} | {lower} of {} |",
            crit.name(),
            ratios[0].len(),
            geomean(&ratios[0]),
            geomean(&ratios[1]),
            geomean(&ratios[2]),
            ratios[1].len()
        );
    }
    let _ = writeln!(
        s,
        "\n## The answers on their training data\n\nEach answer's log evidence and criteria on the data it was tuned \
         on (SURE at the sigma^2 above; trial CV with three trials), so that each criterion's answer can be seen to \
         be its own optimum among the answers. GCV, SURE and trial CV in mm^2 (units of `Y^2`); tr H is the effective \
         number of parameters.\n"
    );
    let _ = writeln!(
        s,
        "| plant | trained on | criterion | sigma^2 [mm^2] | log evidence | GCV | SURE | trial CV | tr H | evaluations |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for st in studies {
        for row in &st.rows {
            let t = &row.tuned;
            let c = &t.criteria;
            let _ = writeln!(
                s,
                "| {} | {} | {} | {:.4e} | {:.3} | {:.6e} | {:.6e} | {} | {:.2} | {} |",
                st.name,
                trained(t.training),
                t.crit.name(),
                c.sigma2 * 1e6,
                t.log_evidence,
                c.gcv * 1e6,
                c.sure * 1e6,
                c.trial_cv.map_or("".into(), |v| format!("{:.6e}", v * 1e6)),
                c.trace_hat,
                t.result.evaluations
            );
        }
    }
    let _ = writeln!(s, "\n## Every trial\n\nRMSE [mm] of each of the ten trials.\n");
    let _ = writeln!(
        s,
        "| plant | trained on | criterion | {} |\n| --- | --- | --- |{}",
        (1..=base_trials(studies)).map(|j| j.to_string()).collect::<Vec<_>>().join(" | "),
        " --- |".repeat(base_trials(studies))
    );
    for st in studies {
        for row in &st.rows {
            let t = &row.tuned;
            let v: Vec<String> = row.run.rmse.iter().map(|x| mm(*x)).collect();
            let _ = writeln!(s, "| {} | {} | {} | {} |", st.name, trained(t.training), t.crit.name(), v.join(" | "));
        }
        let v: Vec<String> = st.ilcbf.rmse.iter().map(|x| mm(*x)).collect();
        let _ = writeln!(s, "| {} | | ILCBF | {} |", st.name, v.join(" | "));
    }
    let _ = writeln!(s, "\nWall time per plant: {}.", {
        let v: Vec<String> = studies.iter().map(|st| format!("{} {:.0} s", st.name, st.seconds)).collect();
        v.join("; ")
    });
    s
}

/// Trials per run (the experiment's `trials`).
fn base_trials(studies: &[PlantStudy]) -> usize {
    studies.first().map_or(0, |st| st.ilcbf.rmse.len())
}

fn trained(n: usize) -> String {
    if n == 1 {
        "trial 1".into()
    } else {
        format!("trials 1-{n}")
    }
}

/// The value after `flag`, if given.
fn value<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).map(String::as_str)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let base = Experiment::printer().expect("printer experiment");
    let all = plants(&base);
    let which: Vec<usize> = match value(&args, "--plants") {
        Some(v) => v.split(',').map(|s| s.trim().parse().unwrap_or_else(|_| panic!("--plants: not a number: {s}"))).collect(),
        None => (0..all.len()).collect(),
    };
    let start = Instant::now();
    let training_sets: Vec<usize> = match value(&args, "--training") {
        Some(v) => v.split(',').map(|s| s.trim().parse().unwrap_or_else(|_| panic!("--training: not a number: {s}"))).collect(),
        None => TRAINING.to_vec(),
    };
    let jobs: usize = value(&args, "--jobs").map_or(2, |v| v.parse().unwrap_or_else(|_| panic!("--jobs: not a number: {v}"))).max(1);
    let chosen: Vec<&Plant> =
        which.iter().map(|&i| all.get(i).unwrap_or_else(|| panic!("--plants: no plant {i} (there are {})", all.len()))).collect();
    // The tuner keeps about one core busy: `jobs` threads take the plants in turn.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let done: std::sync::Mutex<Vec<(usize, PlantStudy)>> = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(chosen.len()) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                let Some(plant) = chosen.get(i) else { break };
                let st = study_plant(&base, plant, &training_sets, quick);
                done.lock().expect("results lock").push((i, st));
            });
        }
    });
    let mut done = done.into_inner().expect("results lock");
    done.sort_by_key(|(i, _)| *i);
    let studies: Vec<PlantStudy> = done.into_iter().map(|(_, st)| st).collect();
    let partial = quick || which.len() != all.len() || training_sets != TRAINING;
    let command = "cargo run --release --example criteria_study";
    let floor_mm = base.measurement_floor() * 1e3;
    let text = page(&studies, floor_mm, &training_sets, start.elapsed().as_secs_f64(), jobs, quick, command);
    print!("{text}");
    let out = value(&args, "--out").map(str::to_string).or_else(|| (!partial).then(|| RESULTS_PAGE.to_string()));
    if let Some(path) = out {
        std::fs::write(&path, &text).unwrap_or_else(|e| panic!("writing {path}: {e}"));
        eprintln!("wrote {path}");
    }
}
