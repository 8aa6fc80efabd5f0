//! Closed-loop learning experiments: the experiment file, the trial runner,
//! and the embedded printer demo.

internal! { mod file; }
internal! { mod report; }
internal! { mod runner; }
internal! { mod transfer; }

pub use file::{Experiment, Method, Mismatch, Retune, Transfer, TunedMethod};
pub use runner::{
    recorded_signals, robust_reports, run_methods, run_methods_reporting, tune_on_first_trial, tune_on_trials, MethodRun, RetuneStep,
    RunEvent,
};

/// The printer model shipped with the tool (`experiments/printer/model.toml`).
pub const PRINTER_MODEL: &str = include_str!("../../experiments/printer/model.toml");
/// The printer experiment shipped with the tool (`experiments/printer/experiment.toml`).
pub const PRINTER_EXPERIMENT: &str = include_str!("../../experiments/printer/experiment.toml");
