//! What a job prints on stderr besides errors: progress, summary lines and
//! warnings, each of which the caller can turn off. A front end that draws
//! progress bars (the CLI: indicatif on a terminal) hands the job a
//! [`BarMaker`]; without one, jobs print stage lines where asked.
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// A progress display that a front end draws; jobs set it and print through it.
pub trait Bar: Send + Sync {
    /// Whether anything is drawn (when not, a job prints its own progress lines).
    fn drawn(&self) -> bool;
    /// `done` of `total` steps, in the stage `message`.
    fn set(&self, done: u64, total: u64, message: &str);
    /// One line above the bar.
    fn println(&self, text: &str);
    /// Remove the bar.
    fn finish(&self);
}

/// Makes the bar of one piece of work (a search, a run of trials).
pub type BarMaker = fn() -> Box<dyn Bar>;

/// The bar of a job without a front end's: nothing drawn.
struct NoBar;

impl Bar for NoBar {
    fn drawn(&self) -> bool {
        false
    }
    fn set(&self, _: u64, _: u64, _: &str) {}
    fn println(&self, text: &str) {
        eprintln!("{text}");
    }
    fn finish(&self) {}
}

/// Which of a job's stderr lines are printed.
#[derive(Debug, Clone, Copy)]
pub struct Say {
    /// Progress (bar and phase lines), backend and summary lines (`--quiet` turns them off).
    pub progress: bool,
    /// Warnings about the answer and the inputs (`--no-warnings` turns them off).
    pub warnings: bool,
    /// The front end's progress bars, drawn when `progress` is on (`None`: no bars).
    pub bars: Option<BarMaker>,
}

impl Say {
    /// Everything on: progress, summaries and warnings; no bars.
    pub const ALL: Say = Say { progress: true, warnings: true, bars: None };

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

/// The bar of one piece of work: the front end's when progress is on, else none.
pub fn progress_bar(say: Say) -> Box<dyn Bar> {
    match say.bars {
        Some(make) if say.progress => make(),
        _ => Box::new(NoBar),
    }
}

/// Progress of a search: the bar of [`progress_bar`], and where no bar is
/// drawn optionally one line per stage.
pub struct SearchProgress {
    bar: Box<dyn Bar>,
    stage_lines: bool,
    last_stage: Mutex<String>,
}

impl SearchProgress {
    /// A bar for `say`; `stage_lines`: print `  STAGE` when the stage changes and no bar is drawn.
    pub fn new(say: Say, stage_lines: bool) -> Self {
        let bar = progress_bar(say);
        let stage_lines = stage_lines && say.progress && !bar.drawn();
        SearchProgress { bar, stage_lines, last_stage: Mutex::new(String::new()) }
    }

    /// The search's progress callback ([`crate::tune::Progress`]).
    pub fn report(&self, done: usize, total: usize, stage: &str) {
        self.bar.set(done as u64, total as u64, stage);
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
        self.bar.finish();
    }
}

/// A count of steps done on a [`Bar`] of known length.
pub struct Counter {
    bar: Box<dyn Bar>,
    done: AtomicU64,
    total: u64,
    message: String,
}

impl Counter {
    /// `total` steps of the stage `message` on `bar`.
    pub fn new(bar: Box<dyn Bar>, total: u64, message: &str) -> Self {
        bar.set(0, total, message);
        Counter { bar, done: AtomicU64::new(0), total, message: message.to_string() }
    }
    /// One step more.
    pub fn inc(&self) {
        let done = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        self.bar.set(done, self.total, &self.message);
    }
    /// The bar the count is drawn on.
    pub fn bar(&self) -> &dyn Bar {
        self.bar.as_ref()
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

    /// Sum over the phases \[s\].
    pub fn total(&self) -> f64 {
        self.phases.iter().map(|(_, s)| s).sum()
    }

    /// One line: `time per phase: tune 38.21 s, trials 1.02 s, ...; total 40.11 s`.
    pub fn summary(&self) -> String {
        let parts: Vec<String> = self.phases.iter().map(|(n, s)| format!("{n} {s:.2} s")).collect();
        format!("time per phase: {}; total {:.2} s", parts.join(", "), self.total())
    }
}
