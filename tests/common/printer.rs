//! The printer fixture: the embedded printer experiment (model, reference,
//! trial settings) and trials simulated on it.
use super::folder::Folder;
use kilc::data::Trial;
use kilc::evidence::TrialSignals;
use kilc::experiment::Experiment;
pub use kilc::experiment::PRINTER_MODEL;
use kilc::model::{simulate_trial, ClosedLoop, Model};
use kilc::reference::{Profile, Segment};
use kilc::rng::Rng;

/// A TC configuration that fits the printer data (n_ac = n_c = 20, coulomb).
pub const TC_CONFIG: &str = r#"{"n_ac": 20, "n_c": 20, "nonlinear": ["coulomb"],
 "kernel": {"family": "tc", "lambda_c": 1e3, "beta_c": 0.9, "lambda_ac": 1e2, "beta_ac": 0.9},
 "alpha": 1.0, "gamma": 1e-8}"#;

/// A small TC search space (10/10, 16 points, one refinement): a tune of about a second.
pub const SMALL_SPACE: &str = "families = [\"tc\"]\nn_ac = [10]\nn_c = [10]\npoints = 16\nrefine = 1\niterations = 10\nexpand = false\n";

/// The embedded printer experiment.
pub fn experiment() -> Experiment {
    Experiment::printer().expect("embedded printer experiment")
}

/// The printer model's closed loop (parsed from [`PRINTER_MODEL`]).
pub fn closed_loop() -> ClosedLoop {
    Model::from_toml_str(PRINTER_MODEL, "printer").expect("printer model").closed_loop()
}

/// The feedforward `gain * r` on the experiment's reference.
pub fn scaled_reference(gain: f64) -> Vec<f64> {
    experiment().reference.iter().map(|v| gain * v).collect()
}

/// A printer trial on the experiment's reference with feedforward `f` (zero
/// when `None`), noise from `Rng::new(seed)`; every column recorded: time
/// stamps `i * Ts`, `r, e, f` and the true `y, u`.
pub fn trial(seed: u64, f: Option<Vec<f64>>) -> Trial {
    let exp = experiment();
    let r = exp.reference.clone();
    let f = f.unwrap_or_else(|| vec![0.0; r.len()]);
    let sim = simulate_trial(&exp.model, &r, &f, &exp.settings, &mut Rng::new(seed));
    let ts = exp.model.sample_time;
    Trial {
        origin: "test".into(),
        t: Some((0..r.len()).map(|i| i as f64 * ts).collect()),
        r,
        e: sim.e,
        f,
        y: Some(sim.y),
        u: Some(sim.u),
        warnings: vec![],
    }
}

/// [`trial`] with the columns a controller logs: time stamps, `r, e, f` (no `y, u`).
pub fn logged_trial(seed: u64, f: Option<Vec<f64>>) -> Trial {
    Trial { y: None, u: None, ..trial(seed, f) }
}

/// [`trial`] with `r, e, f` only (no time stamps, no `y, u`).
pub fn bare_trial(seed: u64, f: Option<Vec<f64>>) -> Trial {
    Trial { t: None, ..logged_trial(seed, f) }
}

/// The experiment and the signals of its first trial as the demo runs it:
/// zero feedforward, noise from `Rng::new(exp.seed)`; `y` is the error `e`.
pub fn first_trial() -> (Experiment, TrialSignals) {
    let exp = experiment();
    let r = exp.reference.clone();
    let mut rng = Rng::new(exp.seed);
    let sim = simulate_trial(&exp.model, &r, &vec![0.0; r.len()], &exp.settings, &mut rng);
    (exp, TrialSignals { r, y: sim.e })
}

/// A 0.3 m cubic move out and back: rest `rest`, move over `travel` seconds,
/// rest `2 rest`, move back, rest `rest`.
pub fn out_and_back_segments(rest: f64, travel: f64) -> Vec<Segment> {
    vec![
        Segment::Rest { duration: rest },
        Segment::Move { distance: 0.3, duration: travel, profile: Profile::Cubic },
        Segment::Rest { duration: 2.0 * rest },
        Segment::Move { distance: -0.3, duration: travel, profile: Profile::Cubic },
        Segment::Rest { duration: rest },
    ]
}

/// [`out_and_back_segments`] sampled at `ts`.
pub fn out_and_back(rest: f64, travel: f64, ts: f64) -> Vec<f64> {
    kilc::reference::build(&out_and_back_segments(rest, travel), ts).expect("reference")
}

/// A temporary folder with the printer model (`model.toml`) and one
/// [`bare_trial`] with zero feedforward and noise seed `seed` (`trial.csv`).
pub fn folder(seed: u64) -> (Folder, Trial) {
    let folder = Folder::new();
    let trial = bare_trial(seed, None);
    folder.file("model.toml", PRINTER_MODEL);
    folder.file("trial.csv", trial.to_csv());
    (folder, trial)
}

/// Ratio-form configurations (`gamma = 1`) on the printer's first trial
/// where the regressor is ill-conditioned (cond(R_Phi) near 1e16): a DC at
/// 399/1 near the optimum the default search reaches (both decays near 1,
/// correlations near +-1) and a TC at 100/100 near its own.
pub fn optimum_configs() -> Vec<kilc::config::KilcConfig> {
    use kilc::kernel::{DcParams, FirLayout, KernelSpec, TcParams};
    let g = 1.42e-8;
    let dc = KernelSpec::Dc(DcParams {
        lambda_c: 1.36e8 / g,
        beta_c: 0.99995,
        rho_c: 0.92,
        lambda_ac: 6.9e9 / g,
        beta_ac: 0.9999,
        rho_ac: -0.97,
    });
    let tc = KernelSpec::Tc(TcParams { lambda_c: 1e9 / g, beta_c: 0.99, lambda_ac: 1e9 / g, beta_ac: 0.95 });
    let nl = vec![kilc::basis::Nonlinear::Coulomb];
    vec![
        kilc::config::KilcConfig::new(Some(FirLayout { n_ac: 399, n_c: 1 }), nl.clone(), dc, 0.0239 / g, 1.0),
        kilc::config::KilcConfig::new(Some(FirLayout { n_ac: 100, n_c: 100 }), nl, tc, 0.0239 / g, 1.0),
    ]
}
