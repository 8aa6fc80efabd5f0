//! The jobs behind the commands of `kilc-tune`, one file per job.
//!
//! Each job reads its inputs, runs, and writes its outputs all or nothing
//! (through [`crate::io::OutputSet`]); it returns what it found, and the
//! command line (`cli/`, crate `kilc-cli`) only parses arguments, calls one job and prints
//! the result. The Python package calls the same functions where it does the
//! same work. The steps below the jobs (trial data, backend choice, a cold
//! tune) are in [`crate::pipeline`].
//!
//! * [`inspect`], [`learn`], [`apply`], [`export`], [`evidence`], [`tune`], [`robust`],
//!   [`simulate`], [`demo`]: the jobs;
//! * `inputs`: model, trial logs and their data `Y = e + J f`;
//! * `warm`: a tune's warm start and stored statistics;
//! * `figures`: the PNG figures and `index.md` of each job;
//! * [`say`]: progress, summary and warning lines, phase timings.

pub mod apply;
pub mod demo;
pub mod evidence;
pub mod export;
#[cfg(feature = "plots")]
internal! { mod figures; }
internal! { mod inputs; }
pub mod inspect;
pub mod learn;
pub mod robust;
pub mod say;
pub mod simulate;
pub mod tune;
internal! { mod warm; }

pub use inputs::DataFiles;
pub use say::Say;

/// What a job says where it would draw figures and the build has none.
#[cfg(not(feature = "plots"))]
pub(crate) fn no_figures(what: &str) {
    eprintln!("note: {what} not drawn: kilc was built without its `plots` feature");
}
