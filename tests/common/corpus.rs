//! The seed corpus: six closed-loop data sets of different kinds, generated
//! from the printer model and variations of its plant, on which the tuner's
//! answer must not depend on the seed (issue: the search rebuilt as phases).
//!
//! Shared by `tests/seed_corpus.rs` and `experiments/seeds/main.rs`.
#![allow(dead_code)]
use kilc::error::Result;
use kilc::evidence::source::Trials;
use kilc::evidence::{Statistics, TrialSignals};
use kilc::experiment::{run_methods, Experiment, PRINTER_MODEL};
use kilc::model::{simulate_trial, Model};
use kilc::rng::Rng;
use kilc::tune::space::SearchSpace;
use kilc::tune::{TuneResult, Tuner};

/// One data set: the learning model and the recorded trials' signals.
pub struct DataSet {
    /// Short name for tables.
    pub name: &'static str,
    /// The model the tuner learns with.
    pub model: Model,
    /// Reference and output `Y = e + J f` of each trial.
    pub signals: Vec<TrialSignals>,
}

/// The printer's plant with extra zeros and poles (complex values `[re, im]`), gain scaled.
fn printer_variant(extra_zeros: &[(f64, f64)], extra_poles: &[(f64, f64)], gain_factor: f64) -> Model {
    let zeros_line = "zeros = [[-29.8, 0.0], [-1.46, 0.0], [0.141, 0.0], [-0.0905, 0.0]]";
    let poles_anchor = "    [0.835, 0.43448245073880715], [0.835, -0.43448245073880715],\n";
    let gain_line = "gain = 2.941176470588235e-9";
    let mut text = PRINTER_MODEL.to_string();
    assert!(text.contains(zeros_line) && text.contains(poles_anchor) && text.contains(gain_line), "printer model text changed");
    let z: String = extra_zeros.iter().map(|(re, im)| format!(", [{re:?}, {im:?}]")).collect();
    text = text.replace(zeros_line, &format!("{}{z}]", &zeros_line[..zeros_line.len() - 1]));
    let p: String = extra_poles.iter().map(|(re, im)| format!("    [{re:?}, {im:?}],\n")).collect();
    text = text.replace(poles_anchor, &format!("{poles_anchor}{p}"));
    text = text.replace(gain_line, &format!("gain = {:?}", 2.941176470588235e-9 * gain_factor));
    Model::from_toml_str(&text, "printer variant").expect("variant model")
}

/// A conjugate pair at radius `r` and angle `theta`.
fn pair(r: f64, theta: f64) -> [(f64, f64); 2] {
    [(r * theta.cos(), r * theta.sin()), (r * theta.cos(), -(r * theta.sin()))]
}

/// The first trial (zero feedforward) of `truth` on the printer's reference, learned with `model`.
fn first_trial(name: &'static str, model: Model, truth: &Model) -> DataSet {
    let exp = Experiment::printer().expect("printer experiment");
    let r = exp.reference.clone();
    let mut rng = Rng::new(exp.seed);
    let sim = simulate_trial(truth, &r, &vec![0.0; r.len()], &exp.settings, &mut rng);
    DataSet { name, model, signals: vec![TrialSignals { r, y: sim.e }] }
}

/// The six data sets.
pub fn data_sets() -> Vec<DataSet> {
    let exp = Experiment::printer().expect("printer experiment");
    let printer = exp.model.clone();
    let mut out = vec![first_trial("printer trial 1", printer.clone(), &printer)];
    // Trial 3 of ILCBF: its feedforward is applied, Y = e + J f.
    let ilcbf: Vec<_> = exp.methods.iter().filter(|m| m.name == "ilcbf").cloned().collect();
    let runs = run_methods(&exp, &printer, &ilcbf, None).expect("ilcbf run");
    let log = &runs[0].logs[2];
    let jf = printer.closed_loop().apply_sp(&log.f);
    let y = log.e.iter().zip(&jf).map(|(e, g)| e + g).collect();
    out.push(DataSet { name: "ILCBF trial 3", model: printer.clone(), signals: vec![TrialSignals { r: log.r.clone(), y }] });
    out.push(first_trial("plant gain 1.2", printer.clone(), &printer.with_plant_gain(1.2)));
    // A lightly damped resonance (poles at radius 0.985) above an anti-resonance, on the non-minimum-phase printer plant.
    let (rz, tz, rp, tp) = (0.99f64, 0.2f64, 0.985f64, 0.3f64);
    let dc = (1.0 - 2.0 * rp * tp.cos() + rp * rp) / (1.0 - 2.0 * rz * tz.cos() + rz * rz);
    let res = printer_variant(&pair(rz, tz), &pair(rp, tp), dc);
    out.push(first_trial("NMP + resonance", res.clone(), &res));
    let slow = printer_variant(&[(0.95, 0.0)], &[], 1.0 / 0.05);
    out.push(first_trial("slow stable zero", slow.clone(), &slow));
    let delayed = printer.with_plant_delay(2);
    out.push(first_trial("extra delay 2", delayed.clone(), &delayed));
    out
}

/// The default tune of a data set with `seed` on the CPU backend.
pub fn tune_default(ds: &DataSet, seed: u64) -> Result<TuneResult> {
    tune_space(ds, &SearchSpace::default(), seed)
}

/// The tune of a data set in `space` with `seed` on the CPU backend (the statistics of the space's largest structure).
pub fn tune_space(ds: &DataSet, space: &SearchSpace, seed: u64) -> Result<TuneResult> {
    let space = space.clone();
    let cl = ds.model.closed_loop();
    let ts = ds.model.sample_time;
    let basis = kilc::basis::Basis {
        fir: Some(kilc::kernel::FirLayout { n_ac: space.max_n_ac(), n_c: space.max_n_c() }),
        nonlinear: space.nonlinear.union(),
    };
    let stats = Statistics::from_trials(&cl, ts, &basis, &ds.signals)?;
    let source = Trials { closed_loop: &cl, sample_time: ts, trials: &ds.signals };
    let backend = kilc::backend::cpu::CpuBackend;
    Tuner::new(&stats).source(&source).space(&space).zeros(&ds.model.plant.zeros()).backend(&backend).seed(seed).run()
}

/// `(family label, [n_ac, n_c], log evidence)` of a tune's answer.
pub fn answer(res: &TuneResult) -> (String, [usize; 2], f64) {
    let b = &res.best;
    (b.kernel.label(), [b.n_ac.expect("n_ac"), b.n_c.expect("n_c")], b.log_evidence.expect("log evidence"))
}
