//! `kilc.Trial` and `read_trials`: recorded trials as numpy arrays, borrowed without copies.
use crate::convert::{check_finite, detached, float_array, input_err, slice};
use crate::model::PyModel;
use kilc::config::KilcConfig;
use kilc::data::{ColumnMap, ReadOptions};
use kilc::pipeline::{self};
use kilc::posterior_file::DataIdentity;
use numpy::{IntoPyArray, PyArray1, PyArrayMethods, PyReadonlyArray1, PyUntypedArrayMethods};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::{PyList, PyString, PyTuple};
use std::path::PathBuf;

/// One recorded trial: reference ``r``, tracking error ``e`` and applied
/// feedforward ``f``, 1-D float arrays of one length.
///
/// float64 C-contiguous arrays are kept as they are (no copy); float32,
/// lists and strided views are converted once. Every sample must be finite.
#[pyclass(module = "kilc", name = "Trial", frozen)]
pub(crate) struct PyTrial {
    pub(crate) r: Py<PyArray1<f64>>,
    pub(crate) e: Py<PyArray1<f64>>,
    pub(crate) f: Py<PyArray1<f64>>,
    pub(crate) origin: String,
}

#[pymethods]
impl PyTrial {
    #[new]
    #[pyo3(signature = (r, e, f, name = "trial".to_string()), text_signature = "(r, e, f, name='trial')")]
    fn new(r: &Bound<'_, PyAny>, e: &Bound<'_, PyAny>, f: &Bound<'_, PyAny>, name: String) -> PyResult<Self> {
        let arrays = [("r", r), ("e", e), ("f", f)]
            .into_iter()
            .map(|(k, v)| float_array(v, &format!("{name}: {k}")))
            .collect::<PyResult<Vec<_>>>()?;
        let n = arrays[0].len();
        for (k, a) in ["r", "e", "f"].iter().zip(&arrays) {
            if a.len() != n {
                return Err(input_err(
                    &format!("{name}: {k}"),
                    format!("has {} samples, r has {n}: r, e and f must have one length", a.len()),
                ));
            }
            let ro = a.readonly();
            check_finite(slice(&ro, &format!("{name}: {k}"))?, &format!("{name}: {k}"))?;
        }
        let mut it = arrays.into_iter().map(Bound::unbind);
        let (r, e, f) = (it.next(), it.next(), it.next());
        match (r, e, f) {
            (Some(r), Some(e), Some(f)) => Ok(PyTrial { r, e, f, origin: name }),
            _ => Err(PyRuntimeError::new_err("internal error: three arrays expected")),
        }
    }

    /// Reference (numpy float64 array).
    #[getter]
    fn r<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.r.bind(py).clone()
    }

    /// Tracking error (numpy float64 array).
    #[getter]
    fn e<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.e.bind(py).clone()
    }

    /// Applied feedforward (numpy float64 array).
    #[getter]
    fn f<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.f.bind(py).clone()
    }

    /// Where the trial came from (file name, or the name given), for messages.
    #[getter]
    fn name(&self) -> String {
        self.origin.clone()
    }

    fn __len__(&self, py: Python<'_>) -> usize {
        self.r.bind(py).len()
    }

    /// Write the trial as a kilc CSV log (columns ``r,e,f``), readable by ``kilc-tune``.
    fn to_csv(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let (r, e, f) = (self.r.bind(py).readonly(), self.e.bind(py).readonly(), self.f.bind(py).readonly());
        let (r, e, f) = (slice(&r, "r")?, slice(&e, "e")?, slice(&f, "f")?);
        detached(py, || {
            let t = kilc::data::Trial {
                origin: String::new(),
                r: r.to_vec(),
                e: e.to_vec(),
                f: f.to_vec(),
                t: None,
                y: None,
                u: None,
                warnings: Vec::new(),
            };
            let mut out = kilc::io::OutputSet::new();
            out.write(&path, t.to_csv().as_bytes())?;
            out.commit()?;
            Ok(())
        })
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        format!("kilc.Trial({}, {} samples)", self.origin, self.r.bind(py).len())
    }
}

impl PyTrial {
    pub(crate) fn from_lib(py: Python<'_>, t: kilc::data::Trial) -> PyTrial {
        PyTrial { r: t.r.into_pyarray(py).unbind(), e: t.e.into_pyarray(py).unbind(), f: t.f.into_pyarray(py).unbind(), origin: t.origin }
    }
}

/// The trials argument: one `Trial` or a sequence of them.
pub(crate) fn trial_list<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Vec<Bound<'py, PyTrial>>> {
    if let Ok(t) = obj.cast::<PyTrial>() {
        return Ok(vec![t.clone()]);
    }
    let mut out = Vec::new();
    for (i, item) in obj.try_iter().map_err(|_| input_err("trials", "expected a kilc.Trial or a list of them"))?.enumerate() {
        let item = item?;
        let t = item.cast_into::<PyTrial>().map_err(|_| input_err(&format!("trials[{i}]"), "expected a kilc.Trial"))?;
        out.push(t);
    }
    if out.is_empty() {
        return Err(input_err("trials", "no trials given"));
    }
    Ok(out)
}

/// Borrowed views of the trials' arrays (no copies), alive while they are used.
pub(crate) struct BorrowedTrials<'py> {
    pub(crate) arrays: Vec<[PyReadonlyArray1<'py, f64>; 3]>,
    pub(crate) names: Vec<String>,
}

impl<'py> BorrowedTrials<'py> {
    pub(crate) fn new(trials: &[Bound<'py, PyTrial>]) -> PyResult<Self> {
        let py = match trials.first() {
            Some(t) => t.py(),
            None => return Err(input_err("trials", "no trials given")),
        };
        let mut arrays = Vec::new();
        let mut names = Vec::new();
        for t in trials {
            let t = t.get();
            arrays.push([t.r.bind(py).readonly(), t.e.bind(py).readonly(), t.f.bind(py).readonly()]);
            names.push(t.origin.clone());
        }
        Ok(BorrowedTrials { arrays, names })
    }

    /// `(name, r, e, f)` of each trial.
    pub(crate) fn views(&self) -> PyResult<Vec<View<'_>>> {
        self.arrays
            .iter()
            .zip(&self.names)
            .map(|([r, e, f], n)| Ok(View { name: n, r: slice(r, n)?, e: slice(e, n)?, f: slice(f, n)? }))
            .collect()
    }
}

/// One trial's samples, borrowed from numpy.
#[derive(Clone, Copy)]
pub(crate) struct View<'a> {
    pub(crate) name: &'a str,
    pub(crate) r: &'a [f64],
    pub(crate) e: &'a [f64],
    pub(crate) f: &'a [f64],
}

/// The CLI's checks of trials against a configuration, then `Y = e + J f` of each.
pub(crate) fn signals(
    cl: &kilc::model::ClosedLoop,
    views: &[View],
    cfg: &KilcConfig,
    cfg_origin: &str,
) -> kilc::Result<Vec<kilc::evidence::TrialSignals>> {
    for v in views {
        cfg.basis().check_length(v.r.len(), &format!("{cfg_origin}: n_ac + n_c (data {} has {} samples)", v.name, v.r.len()))?;
    }
    let names: Vec<String> = views.iter().map(|v| v.name.to_string()).collect();
    pipeline::check_excitation(views.iter().map(|v| v.r), &names)?;
    Ok(views.iter().map(|v| pipeline::trial_signals(cl, v.r, v.e, v.f)).collect())
}

pub(crate) fn identity(views: &[View]) -> DataIdentity {
    let lens: Vec<usize> = views.iter().map(|v| v.r.len()).collect();
    DataIdentity {
        trials: lens.len(),
        samples: lens.iter().sum(),
        samples_per_trial: lens,
        files: views.iter().map(|v| v.name.to_string()).collect(),
    }
}

/// Read trial logs with the CLI's readers (CSV, or MAT files with one or
/// several trials each).
///
/// With ``model``, its file's ``[data]`` column mapping applies and a time
/// column is checked against its sample time; ``columns`` is the CLI's
/// ``--columns`` text (``"r=pos_ref*1e-6,e=pos_err*1e-6,f=ff"``).
/// Returns a list of :class:`Trial`.
#[pyfunction]
#[pyo3(signature = (paths, model = None, columns = None))]
pub(crate) fn read_trials(
    py: Python<'_>,
    paths: &Bound<'_, PyAny>,
    model: Option<&Bound<'_, PyModel>>,
    columns: Option<String>,
) -> PyResult<Vec<PyTrial>> {
    let paths: Vec<PathBuf> = match paths.extract::<PathBuf>() {
        Ok(p) if paths.is_instance_of::<PyString>() || !paths.is_instance_of::<PyList>() && !paths.is_instance_of::<PyTuple>() => vec![p],
        _ => paths.extract().map_err(|_| input_err("paths", "expected a path or a list of paths"))?,
    };
    let model = model.map(|m| m.get());
    let (trials, warnings) = detached(py, || {
        let opts = match model {
            Some(m) => m.read_options(columns.as_deref())?,
            None => {
                let map = columns.as_deref().map(ColumnMap::parse_cli).transpose()?.unwrap_or_default();
                ReadOptions { columns: map, sample_time: None }
            }
        };
        let mut trials = Vec::new();
        for p in &paths {
            trials.extend(kilc::data::read_trials(p, &opts)?);
        }
        let warnings: Vec<String> = trials.iter().flat_map(|t| t.warnings.clone()).collect();
        Ok((trials, warnings))
    })?;
    if !warnings.is_empty() {
        let w = py.import("warnings")?;
        for msg in warnings {
            w.call_method1("warn", (msg,))?;
        }
    }
    Ok(trials.into_iter().map(|t| PyTrial::from_lib(py, t)).collect())
}
