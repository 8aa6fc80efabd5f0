//! What a job prints on stderr besides errors: progress, summary lines and
//! warnings, each of which the caller can turn off.
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::Instant;

/// Which of a job's stderr lines are printed.
#[derive(Debug, Clone, Copy)]
pub struct Say {
    /// Progress (bar and phase lines), backend and summary lines (`--quiet` turns them off).
    pub progress: bool,
    /// Warnings about the answer and the inputs (`--no-warnings` turns them off).
    pub warnings: bool,
}

impl Say {
    /// Everything on: progress, summaries and warnings.
    pub const ALL: Say = Say { progress: true, warnings: true };

    /// Print `warning: text` unless warnings are off.
    pub fn warn(&self, text: &str) {
        if self.warnings {
            eprintln!("warning: {text}");
        }
    }

    /// Print a progress or summary line unless progress is off.
    pub fn note(&self, text: &str) {
        if self.progress {
            eprintln!("{text}");
        }
    }
}

/// A progress bar on stderr: drawn only when progress is on and stderr is a terminal.
pub fn progress_bar(say: Say) -> ProgressBar {
    if !say.progress || !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(1);
    if let Ok(style) = ProgressStyle::with_template("{msg:28} [{bar:40}] {pos}/{len} ({elapsed})") {
        bar.set_style(style);
    }
    bar
}

/// Progress of a search: the bar of [`progress_bar`], and where no bar is
/// drawn (stderr not a terminal) optionally one line per stage.
pub struct SearchProgress {
    bar: ProgressBar,
    stage_lines: bool,
    last_stage: Mutex<String>,
}

impl SearchProgress {
    /// A bar for `say`; `stage_lines`: print `  STAGE` when the stage changes and no bar is drawn.
    pub fn new(say: Say, stage_lines: bool) -> Self {
        let bar = progress_bar(say);
        let stage_lines = stage_lines && say.progress && bar.is_hidden();
        SearchProgress { bar, stage_lines, last_stage: Mutex::new(String::new()) }
    }

    /// The search's progress callback ([`crate::tune::Progress`]).
    pub fn report(&self, done: usize, total: usize, stage: &str) {
        self.bar.set_length(total as u64);
        self.bar.set_position(done as u64);
        self.bar.set_message(stage.to_string());
        if self.stage_lines {
            let mut last = self.last_stage.lock().unwrap_or_else(|e| e.into_inner());
            if *last != stage {
                eprintln!("  {stage}");
                *last = stage.to_string();
            }
        }
    }

    /// Remove the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// Wall time of each phase of a job, in order.
#[derive(Debug, Clone, Default)]
pub struct PhaseTimes {
    /// (phase name, seconds), in the order the phases ran.
    pub phases: Vec<(String, f64)>,
}

impl PhaseTimes {
    /// Run `work` as phase `name` and record its wall time.
    pub fn time<T>(&mut self, name: &str, work: impl FnOnce() -> T) -> T {
        let t0 = Instant::now();
        let out = work();
        self.add(name, t0.elapsed().as_secs_f64());
        out
    }

    /// Add `seconds` to phase `name` (a new phase at the end if it has not run yet).
    pub fn add(&mut self, name: &str, seconds: f64) {
        match self.phases.iter_mut().find(|(n, _)| n == name) {
            Some((_, s)) => *s += seconds,
            None => self.phases.push((name.to_string(), seconds)),
        }
    }

    /// Sum over the phases [s].
    pub fn total(&self) -> f64 {
        self.phases.iter().map(|(_, s)| s).sum()
    }

    /// One line: `time per phase: tune 38.21 s, trials 1.02 s, ...; total 40.11 s`.
    pub fn summary(&self) -> String {
        let parts: Vec<String> = self.phases.iter().map(|(n, s)| format!("{n} {s:.2} s")).collect();
        format!("time per phase: {}; total {:.2} s", parts.join(", "), self.total())
    }
}
