//! The `kilc-tune` command line: one file per command, each parsing its
//! arguments and calling one job of [`kilc::workflow`].
//!
//! `run()` returns the exit code; errors are printed once, as one line
//! `error: ...`, with exit code 2.

mod apply;
mod demo;
mod devices;
mod evidence;
mod export;
mod inspect;
mod learn;
mod robust;
mod simulate;
mod trials;
mod tune;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

mod backend_arg;
mod bar;

use backend_arg::BackendChoice;

/// Kernel-based iterative learning control: tune kernels by marginal likelihood,
/// learn the next trial's feedforward, simulate trials.
#[derive(Debug, Parser)]
#[command(name = "kilc-tune", version, about, long_about = None)]
pub struct Cli {
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// GPU adapters found by wgpu, with backend, device type and f64 support.
    Devices(devices::DevicesArgs),
    /// Closed-loop poles, stability and impulse responses of a model.
    Inspect(inspect::InspectArgs),
    /// Posterior feedforward for the next trial from recorded trials.
    Learn(learn::LearnArgs),
    /// Feedforward of a learned posterior on any reference (no model, no new trials).
    Apply(apply::ApplyArgs),
    /// A learned posterior as a filter for a real-time controller (C header, JSON, CSV), validated against apply.
    Export(export::ExportArgs),
    /// Log marginal likelihood of recorded trials under a configuration.
    Evidence(evidence::EvidenceArgs),
    /// Choose the kernel configuration that maximises the marginal likelihood of recorded trials.
    Tune(tune::TuneArgs),
    /// Convergence of the learning update over a set of plants (a report: exits 0 either way).
    Robust(robust::RobustArgs),
    /// Closed-loop trials of an experiment file; writes trial logs and summary.json.
    Simulate(simulate::SimulateArgs),
    /// The embedded printer case end to end: ILCBF against KILC.
    Demo(demo::DemoArgs),
}

/// Run one command.
fn dispatch(cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Devices(a) => devices::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Learn(a) => learn::run(a),
        Command::Apply(a) => apply::run(a),
        Command::Export(a) => export::run(a),
        Command::Evidence(a) => evidence::run(a),
        Command::Tune(a) => tune::run(a),
        Command::Robust(a) => robust::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Demo(a) => demo::run(a),
    }
}

/// Parse the process arguments and run; the exit code of the process.
fn main() -> ExitCode {
    // Before any other thread starts: interrupts wait for an output commit in progress.
    kilc::output::install_signal_handling();
    kilc::limits::return_freed_memory();
    let cli = Cli::parse();
    match dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            ExitCode::from(2)
        }
    }
}

fn one_line(e: &anyhow::Error) -> String {
    let mut s = e.to_string();
    if let Some(src) = e.source() {
        let cause = src.to_string();
        if !s.contains(&cause) {
            s = format!("{s}: {cause}");
        }
    }
    s.replace(['\n', '\r'], " ")
}

/// Print `text` and a newline on stdout. A reader that went away (`| head`)
/// ends the output quietly instead of panicking like `println!`.
fn emit(text: &str) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}
