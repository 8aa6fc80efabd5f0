//! Errors across the boundary (library errors, panics, GIL release) and the
//! conversions of arrays, JSON and paths that every binding uses.
use crate::KilcError;
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

/// Why a computation without the GIL failed.
pub(crate) enum Failure {
    /// An error of the library (bad input, unstable loop, numerical failure, I/O).
    Kilc(kilc::KilcError),
    /// A panic inside the library (a bug): caught, never unwound into Python.
    Panic(String),
}

impl From<kilc::KilcError> for Failure {
    fn from(e: kilc::KilcError) -> Self {
        Failure::Kilc(e)
    }
}

impl From<Failure> for PyErr {
    fn from(f: Failure) -> PyErr {
        match f {
            Failure::Kilc(e) => KilcError::new_err(e.to_string()),
            Failure::Panic(msg) => PyRuntimeError::new_err(format!("internal error in kilc (please report): {msg}")),
        }
    }
}

/// A `kilc.KilcError` at `location` (the library's `location: message` form).
pub(crate) fn input_err(location: &str, message: impl Into<String>) -> PyErr {
    Failure::Kilc(kilc::KilcError::input(location, message)).into()
}

/// Run `f` without the GIL, catching panics.
pub(crate) fn detached<T: Send, F: FnOnce() -> Result<T, Failure> + Send>(py: Python<'_>, f: F) -> PyResult<T> {
    py.detach(move || match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => {
            let msg = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "panic".to_string());
            Err(Failure::Panic(msg))
        }
    })
    .map_err(PyErr::from)
}

/// A 1-D float64 array of `obj`: the same object when it already is one
/// (C-contiguous float64, no copy), else a converted copy (float32, lists,
/// strided views).
pub(crate) fn float_array<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let py = obj.py();
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", "float64")?;
    let arr = np
        .call_method("ascontiguousarray", (obj,), Some(&kwargs))
        .map_err(|e| input_err(what, format!("expected a 1-D float array ({e})")))?;
    let ndim: usize = arr.getattr("ndim")?.extract()?;
    if ndim != 1 {
        return Err(input_err(what, format!("expected a 1-D array, got {ndim} dimensions")));
    }
    Ok(arr.cast_into::<PyArray1<f64>>().map_err(|e| input_err(what, format!("expected a 1-D float64 array ({e})")))?)
}

/// The first non-finite sample of `x`, as an error at `what[i]`.
pub(crate) fn check_finite(x: &[f64], what: &str) -> PyResult<()> {
    if x.is_empty() {
        return Err(input_err(what, "is empty"));
    }
    match x.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(input_err(&format!("{what}[{i}]"), format!("{} is not a finite number", x[i]))),
        None => Ok(()),
    }
}

pub(crate) fn slice<'a>(a: &'a PyReadonlyArray1<'_, f64>, what: &str) -> PyResult<&'a [f64]> {
    a.as_slice().map_err(|e| input_err(what, format!("not contiguous ({e})")))
}

pub(crate) fn json_loads<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

/// JSON text of a dict (numpy scalars and arrays become numbers and lists).
pub(crate) fn json_dumps(obj: &Bound<'_, PyAny>) -> PyResult<String> {
    obj.py().import("kilc")?.call_method1("_dumps", (obj,))?.extract()
}

/// A path argument (`str` or `os.PathLike`), or `None` when `obj` is a dict.
pub(crate) fn as_path(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Option<PathBuf>> {
    if obj.is_instance_of::<PyDict>() {
        return Ok(None);
    }
    obj.extract::<PathBuf>().map(Some).map_err(|_| input_err(what, "expected a dict or a file path"))
}
