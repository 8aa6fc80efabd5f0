//! Python bindings of kilc (`import kilc`).
//!
//! Every function calls the same library functions as `kilc-tune` (through
//! [`kilc::pipeline`] and [`kilc::workflow`] where the CLI shares a step), releases the GIL around
//! the computation, converts every library error into `kilc.KilcError` (a
//! `ValueError` carrying the CLI's one-line message with its field path) and
//! catches panics, so that none crosses into Python.
mod args;
mod convert;
mod jobs;
mod model;
mod posterior;
mod trial;
mod tune;

use model::*;
use posterior::*;
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use trial::*;
use tune::*;

create_exception!(
    kilc,
    KilcError,
    PyValueError,
    "A bad input or a failed computation: the one-line message of kilc-tune, naming the file, line or field."
);

/// The compiled part of the `kilc` package.
#[pymodule]
fn _kilc(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("KilcError", m.py().get_type::<KilcError>())?;
    m.add_class::<PyModel>()?;
    m.add_class::<PyTrial>()?;
    m.add_class::<PyPosterior>()?;
    m.add_class::<PyTuneResult>()?;
    m.add_function(wrap_pyfunction!(trial::read_trials, m)?)?;
    m.add_function(wrap_pyfunction!(posterior::evidence, m)?)?;
    m.add_function(wrap_pyfunction!(posterior::learn, m)?)?;
    m.add_function(wrap_pyfunction!(tune::tune, m)?)?;
    m.add_function(wrap_pyfunction!(jobs::robust, m)?)?;
    m.add_function(wrap_pyfunction!(jobs::simulate, m)?)?;
    m.add_function(wrap_pyfunction!(jobs::reference, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
