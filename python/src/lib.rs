//! Python bindings of kilc (`import kilc`).
//!
//! Every function calls the same library functions as `kilc-tune` (through
//! [`kilc::pipeline`] and [`kilc::workflow`] where the CLI shares a step), releases the GIL around
//! the computation, converts every library error into `kilc.KilcError` (a
//! `ValueError` carrying the CLI's one-line message with its field path) and
//! catches panics, so that none crosses into Python.
use kilc::config::KilcConfig;
use kilc::data::{ColumnMap, ReadOptions};
use kilc::model::LoopModel;
use kilc::pipeline::{self, BackendChoice};
use kilc::posterior_file::{DataIdentity, PosteriorFile};
use kilc::tune::space::SearchSpace;
use numpy::{IntoPyArray, PyArray1, PyArrayMethods, PyReadonlyArray1, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString, PyTuple};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

create_exception!(
    kilc,
    KilcError,
    PyValueError,
    "A bad input or a failed computation: the one-line message of kilc-tune, naming the file, line or field."
);

/// Why a computation without the GIL failed.
enum Failure {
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
fn input_err(location: &str, message: impl Into<String>) -> PyErr {
    Failure::Kilc(kilc::KilcError::input(location, message)).into()
}

/// Run `f` without the GIL, catching panics.
fn detached<T: Send, F: FnOnce() -> Result<T, Failure> + Send>(py: Python<'_>, f: F) -> PyResult<T> {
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
fn float_array<'py>(obj: &Bound<'py, PyAny>, what: &str) -> PyResult<Bound<'py, PyArray1<f64>>> {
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
fn check_finite(x: &[f64], what: &str) -> PyResult<()> {
    if x.is_empty() {
        return Err(input_err(what, "is empty"));
    }
    match x.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(input_err(&format!("{what}[{i}]"), format!("{} is not a finite number", x[i]))),
        None => Ok(()),
    }
}

fn slice<'a>(a: &'a PyReadonlyArray1<'_, f64>, what: &str) -> PyResult<&'a [f64]> {
    a.as_slice().map_err(|e| input_err(what, format!("not contiguous ({e})")))
}

fn json_loads<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

/// JSON text of a dict (numpy scalars and arrays become numbers and lists).
fn json_dumps(obj: &Bound<'_, PyAny>) -> PyResult<String> {
    obj.py().import("kilc")?.call_method1("_dumps", (obj,))?.extract()
}

/// A path argument (`str` or `os.PathLike`), or `None` when `obj` is a dict.
fn as_path(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Option<PathBuf>> {
    if obj.is_instance_of::<PyDict>() {
        return Ok(None);
    }
    obj.extract::<PathBuf>().map(Some).map_err(|_| input_err(what, "expected a dict or a file path"))
}

// ---------------------------------------------------------------- Model

/// A discrete-time model of plant P and feedback controller C (or a measured
/// closed loop), as in a kilc model file.
///
/// ``Model.from_file(path)`` reads a model TOML file (its ``[data]`` column
/// mapping is used by :func:`read_trials` when the model is given);
/// ``Model(sample_time=..., plant=(num, den), controller=(num, den))`` builds
/// one from coefficients in descending powers of z (or dicts with
/// ``zeros``/``poles``/``gain``, complex values as ``[re, im]``).
#[pyclass(module = "kilc", name = "Model", frozen)]
struct PyModel {
    model: LoopModel,
    origin: String,
    path: Option<PathBuf>,
}

/// A TOML table of a transfer function given as `(num, den)` or a dict.
fn tf_table(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<toml::Value> {
    let json: serde_json::Value = if obj.is_instance_of::<PyDict>() {
        serde_json::from_str(&json_dumps(obj)?).map_err(|e| input_err(what, e.to_string()))?
    } else {
        let (num, den): (Bound<'_, PyAny>, Bound<'_, PyAny>) =
            obj.extract().map_err(|_| input_err(what, "expected (num, den) or a dict with num/den or zeros/poles/gain"))?;
        let num = float_array(&num, &format!("{what}.num"))?.to_vec()?;
        let den = float_array(&den, &format!("{what}.den"))?.to_vec()?;
        serde_json::json!({"num": num, "den": den})
    };
    toml::Value::try_from(json).map_err(|e| input_err(what, e.to_string()))
}

#[pymethods]
impl PyModel {
    #[new]
    #[pyo3(signature = (sample_time, plant, controller))]
    fn new(py: Python<'_>, sample_time: f64, plant: &Bound<'_, PyAny>, controller: &Bound<'_, PyAny>) -> PyResult<Self> {
        let mut table = toml::Table::new();
        table.insert("sample_time".into(), toml::Value::Float(sample_time));
        table.insert("plant".into(), tf_table(plant, "model: plant")?);
        table.insert("controller".into(), tf_table(controller, "model: controller")?);
        let text = toml::to_string(&table).map_err(|e| input_err("model", e.to_string()))?;
        let model = detached(py, || {
            LoopModel::from_toml_str(&text, "model", |name| Err(kilc::KilcError::input("model", format!("no file {name} to read"))))
                .map_err(Failure::from)
        })?;
        Ok(PyModel { model, origin: "model".into(), path: None })
    }

    /// Read a model file (TOML: ``sample_time``, ``[plant]`` and ``[controller]``, or ``[closed_loop]``).
    #[staticmethod]
    fn from_file(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let model = detached(py, || LoopModel::load(&path).map_err(Failure::from))?;
        Ok(PyModel { model, origin: path.display().to_string(), path: Some(path) })
    }

    /// Sample time in seconds.
    #[getter]
    fn sample_time(&self) -> f64 {
        self.model.sample_time()
    }

    /// Whether the closed loop is stable (all poles strictly inside the unit disk).
    #[getter]
    fn stable(&self) -> PyResult<bool> {
        Ok(self.closed_loop_unchecked()?.is_stable())
    }

    /// Poles of the closed loop as a complex numpy array (empty for a measured loop).
    fn closed_loop_poles<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<numpy::Complex64>>> {
        let poles: Vec<numpy::Complex64> =
            self.closed_loop_unchecked()?.poles().iter().map(|p| numpy::Complex64::new(p.re, p.im)).collect();
        Ok(poles.into_pyarray(py))
    }

    /// The first ``samples`` samples of the impulse response of S P (the lifted J's first column).
    fn impulse_sp<'py>(&self, py: Python<'py>, samples: usize) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let cl = self.closed_loop_unchecked()?;
        Ok(cl.impulse_sp(samples).into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        format!("kilc.Model({}, sample_time={})", self.origin, self.model.sample_time())
    }
}

impl PyModel {
    fn closed_loop_unchecked(&self) -> PyResult<kilc::model::ClosedLoop> {
        self.model.closed_loop().map_err(|e| Failure::Kilc(e.at(&self.origin)).into())
    }

    /// The closed loop, refused unless stable (as `learn`, `evidence`, `tune` do).
    fn stable_loop(&self) -> Result<kilc::model::ClosedLoop, Failure> {
        let cl = self.model.closed_loop().map_err(|e| e.at(&self.origin))?;
        cl.ensure_stable(&self.origin)?;
        Ok(cl)
    }

    /// How to read logs for this model: its file's `[data]` mapping, `columns` on top.
    fn read_options(&self, columns: Option<&str>) -> kilc::Result<ReadOptions> {
        let mut map = match &self.path {
            Some(p) => ColumnMap::from_model_file(p)?,
            None => ColumnMap::default(),
        };
        if let Some(text) = columns {
            map = map.overridden_by(&ColumnMap::parse_cli(text)?);
        }
        Ok(ReadOptions { columns: map, sample_time: Some(self.model.sample_time()) })
    }
}

// ---------------------------------------------------------------- Trial

/// One recorded trial: reference ``r``, tracking error ``e`` and applied
/// feedforward ``f``, 1-D float arrays of one length.
///
/// float64 C-contiguous arrays are kept as they are (no copy); float32,
/// lists and strided views are converted once. Every sample must be finite.
#[pyclass(module = "kilc", name = "Trial", frozen)]
struct PyTrial {
    r: Py<PyArray1<f64>>,
    e: Py<PyArray1<f64>>,
    f: Py<PyArray1<f64>>,
    origin: String,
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
    fn from_lib(py: Python<'_>, t: kilc::data::Trial) -> PyTrial {
        PyTrial { r: t.r.into_pyarray(py).unbind(), e: t.e.into_pyarray(py).unbind(), f: t.f.into_pyarray(py).unbind(), origin: t.origin }
    }
}

/// The trials argument: one `Trial` or a sequence of them.
fn trial_list<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Vec<Bound<'py, PyTrial>>> {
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
struct Borrowed<'py> {
    arrays: Vec<[PyReadonlyArray1<'py, f64>; 3]>,
    names: Vec<String>,
}

impl<'py> Borrowed<'py> {
    fn new(trials: &[Bound<'py, PyTrial>]) -> PyResult<Self> {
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
        Ok(Borrowed { arrays, names })
    }

    /// `(name, r, e, f)` of each trial.
    fn views(&self) -> PyResult<Vec<View<'_>>> {
        self.arrays
            .iter()
            .zip(&self.names)
            .map(|([r, e, f], n)| Ok(View { name: n, r: slice(r, n)?, e: slice(e, n)?, f: slice(f, n)? }))
            .collect()
    }
}

/// One trial's samples, borrowed from numpy.
#[derive(Clone, Copy)]
struct View<'a> {
    name: &'a str,
    r: &'a [f64],
    e: &'a [f64],
    f: &'a [f64],
}

/// The CLI's checks of trials against a configuration, then `Y = e + J f` of each.
fn signals(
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

fn identity(views: &[View]) -> DataIdentity {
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
fn read_trials(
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

// ---------------------------------------------------------------- config and space

/// A configuration from a dict (the JSON format) or a path to a JSON file; returns it and its origin.
fn config_arg(py: Python<'_>, obj: &Bound<'_, PyAny>) -> PyResult<(KilcConfig, String)> {
    match as_path(obj, "config")? {
        Some(p) => {
            let origin = p.display().to_string();
            Ok((detached(py, || KilcConfig::load(&p).map_err(Failure::from))?, origin))
        }
        None => {
            let (text, paths): (String, Vec<String>) = py.import("kilc")?.call_method1("_dumps_paths", (obj,))?.extract()?;
            let cfg =
                detached(py, || KilcConfig::from_json_str(&text, "config").map_err(|e| Failure::Kilc(at_field(e, "config", &paths))))?;
            Ok((cfg, "config".into()))
        }
    }
}

/// The field path of each line of TOML text as `toml::to_string` writes a
/// table (`[a.b]` headers, `key = value` lines; inline arrays and tables stay on one line).
fn toml_paths(text: &str) -> Vec<String> {
    let mut table = String::new();
    text.lines()
        .map(|line| {
            let l = line.trim();
            if l.starts_with('[') {
                table = l.trim_start_matches('[').trim_end_matches(']').replace('"', "");
                table.clone()
            } else if let Some((k, _)) = l.split_once(" = ") {
                let k = k.trim().trim_matches('"');
                if table.is_empty() {
                    k.to_string()
                } else {
                    format!("{table}.{k}")
                }
            } else {
                table.clone()
            }
        })
        .collect()
}

/// An error that JSON parsing located at `origin:LINE:COLUMN` of text written
/// one field per line, relocated to that line's field path (`config: kernel.lambda_x`).
fn at_field(e: kilc::KilcError, origin: &str, paths: &[String]) -> kilc::KilcError {
    match e {
        kilc::KilcError::Input { location, message } => {
            let line = location
                .strip_prefix(origin)
                .and_then(|rest| rest.strip_prefix(':'))
                .and_then(|rest| rest.split(':').next())
                .and_then(|l| l.parse::<usize>().ok());
            match line.and_then(|l| paths.get(l.wrapping_sub(1))) {
                Some(path) if !path.is_empty() => kilc::KilcError::input(format!("{origin}: {path}"), message),
                Some(_) => kilc::KilcError::input(origin, message),
                None => kilc::KilcError::Input { location, message },
            }
        }
        other => other,
    }
}

/// A search space from `None` (the default), a dict in the TOML's structure, or a path to a TOML file.
fn space_arg(py: Python<'_>, obj: Option<&Bound<'_, PyAny>>) -> PyResult<(SearchSpace, String)> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok((SearchSpace::default(), "search space (default)".into()));
    };
    match as_path(obj, "space")? {
        Some(p) => {
            let origin = p.display().to_string();
            let space = detached(py, || {
                let text = kilc::io::read_text(&p)?;
                Ok(SearchSpace::from_toml_str(&text, &origin)?)
            })?;
            Ok((space, p.display().to_string()))
        }
        None => {
            let json: serde_json::Value = serde_json::from_str(&json_dumps(obj)?).map_err(|e| input_err("space", e.to_string()))?;
            let value = toml::Value::try_from(json).map_err(|e| input_err("space", e.to_string()))?;
            let text = toml::to_string(&value).map_err(|e| input_err("space", e.to_string()))?;
            let paths = toml_paths(&text);
            let space =
                detached(py, || SearchSpace::from_toml_str(&text, "space").map_err(|e| Failure::Kilc(at_field(e, "space", &paths))))?;
            Ok((space, "space".into()))
        }
    }
}

// ---------------------------------------------------------------- evidence, learn

/// The log marginal likelihood (evidence) of the trials under a configuration:
/// the same number as ``kilc-tune evidence --json``'s ``log_evidence``.
///
/// ``config`` is a dict in the configuration JSON format (what ``best.json``
/// holds) or a path to such a file; it needs ``gamma > 0``.
#[pyfunction]
fn evidence(py: Python<'_>, model: &Bound<'_, PyModel>, trials: &Bound<'_, PyAny>, config: &Bound<'_, PyAny>) -> PyResult<f64> {
    let model = model.get();
    let (cfg, origin) = config_arg(py, config)?;
    if cfg.gamma <= 0.0 {
        return Err(input_err(&format!("{origin}: gamma"), "the evidence needs gamma > 0 (gamma = 0 is least squares)"));
    }
    let list = trial_list(trials)?;
    let borrowed = Borrowed::new(&list)?;
    let views = borrowed.views()?;
    detached(py, || {
        let cl = model.stable_loop()?;
        let sig = signals(&cl, &views, &cfg, &origin)?;
        Ok(kilc::pipeline::reported_evidence(&cl, model.model.sample_time(), &cfg, &sig)?)
    })
}

/// The posterior of theta given the trials under a configuration (what
/// ``kilc-tune learn --posterior P.json`` writes). Returns a :class:`Posterior`.
#[pyfunction]
fn learn(py: Python<'_>, model: &Bound<'_, PyModel>, trials: &Bound<'_, PyAny>, config: &Bound<'_, PyAny>) -> PyResult<PyPosterior> {
    let model = model.get();
    let (cfg, origin) = config_arg(py, config)?;
    let list = trial_list(trials)?;
    let borrowed = Borrowed::new(&list)?;
    let views = borrowed.views()?;
    let file = detached(py, || {
        let cl = model.stable_loop()?;
        let sig = signals(&cl, &views, &cfg, &origin)?;
        let ts = model.model.sample_time();
        let stats = kilc::evidence::Statistics::from_trials(&cl, ts, &cfg.basis(), &sig)?;
        let post = kilc::evidence::posterior(&stats, &cfg)?;
        Ok(PosteriorFile::from_posterior(&post, ts, identity(&views)).with_reference(views.last().map_or(&[][..], |v| v.r)))
    })?;
    Ok(PyPosterior { file })
}

// ---------------------------------------------------------------- Posterior

/// A learned posterior of theta: mean, standard deviation and a square-root
/// factor of the covariance, with its configuration and sample time (the
/// CLI's posterior file).
#[pyclass(module = "kilc", name = "Posterior", frozen)]
struct PyPosterior {
    file: PosteriorFile,
}

#[pymethods]
impl PyPosterior {
    /// Posterior mean of theta (FIR taps ``tau = -n_ac .. n_c``, then the nonlinear columns).
    #[getter]
    fn theta<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.file.theta)
    }

    /// Posterior standard deviation of each parameter.
    #[getter]
    fn theta_std<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.file.theta_std)
    }

    /// Names of the parameters (``tau=-3``, ..., ``coulomb``).
    #[getter]
    fn parameters(&self) -> Vec<String> {
        self.file.parameters.clone()
    }

    /// Log evidence of the data it was learned from (``None`` when ``gamma = 0``).
    #[getter]
    fn log_evidence(&self) -> Option<f64> {
        self.file.log_evidence
    }

    /// Sample time in seconds.
    #[getter]
    fn sample_time(&self) -> f64 {
        self.file.sample_time
    }

    /// The configuration (dict, the JSON format).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_loads(py, &self.file.config.to_json())
    }

    /// The feedforward ``f = Psi(r) theta`` and its standard deviation on a
    /// reference of any length (what ``kilc-tune apply`` writes). Returns
    /// ``(f, f_std)``, numpy arrays.
    fn apply<'py>(&self, py: Python<'py>, r: &Bound<'py, PyAny>) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>)> {
        let arr = float_array(r, "r")?;
        let ro = arr.readonly();
        let r = slice(&ro, "r")?;
        check_finite(r, "r")?;
        let file = &self.file;
        let (f, f_std) = detached(py, || {
            let (f, f_std) = file.feedforward(r);
            if let Some(i) = f.iter().chain(&f_std).position(|v| !v.is_finite()) {
                return Err(kilc::KilcError::numerical(
                    "feedforward of the posterior",
                    format!("sample {} is not finite", i % r.len().max(1)),
                )
                .into());
            }
            Ok((f, f_std))
        })?;
        Ok((f.into_pyarray(py), f_std.into_pyarray(py)))
    }

    /// Write the posterior file (JSON, as ``kilc-tune learn --posterior`` does; all or nothing).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let text = self.file.to_json();
        detached(py, || {
            let mut out = kilc::io::OutputSet::new();
            out.write(&path, text.as_bytes())?;
            out.commit()?;
            Ok(())
        })
    }

    /// Read a posterior file (``kilc-tune learn --posterior``, ``tune``'s ``posterior.json``).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let file = detached(py, || PosteriorFile::load(&path).map_err(Failure::from))?;
        Ok(PyPosterior { file })
    }

    /// Export the learned filter for a real-time controller, as ``kilc-tune export``
    /// does: ``format`` ``"c"`` (a C99 header), ``"json"`` or ``"csv"``; ``float``,
    /// ``fixed`` (``"Q15"``/``"Q31"``), ``physical``, ``limit`` (``"F[,DF]"``) and
    /// ``report`` (a folder for the figure) as the CLI's options; ``references``: further
    /// references (arrays) to validate on besides the recorded one. Writes ``path``
    /// (all or nothing) and returns the validation (dict, ``export --json``).
    #[pyo3(signature = (path, format="c", float=false, fixed=None, physical=false, references=None, limit=None, report=None))]
    #[allow(clippy::too_many_arguments)]
    fn export<'py>(
        &self,
        py: Python<'py>,
        path: PathBuf,
        format: &str,
        float: bool,
        fixed: Option<String>,
        physical: bool,
        references: Option<Vec<Bound<'py, PyAny>>>,
        limit: Option<String>,
        report: Option<PathBuf>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let mut refs = Vec::new();
        for (i, r) in references.unwrap_or_default().iter().enumerate() {
            let name = format!("references[{i}]");
            let arr = float_array(r, &name)?;
            let ro = arr.readonly();
            let r = slice(&ro, &name)?;
            check_finite(r, &name)?;
            refs.push(kilc::export::NamedReference { name, r: r.to_vec() });
        }
        let file = &self.file;
        let doc = detached(py, || {
            use kilc::workflow::export as job;
            let opts = job::options(format, float, fixed.as_deref(), physical, limit.as_deref())?;
            let ex = kilc::export::export(file, "posterior", &opts, &refs)?;
            job::write(&ex, &path, report.as_deref(), file.sample_time)?;
            Ok(job::summary_json(&ex, &path).to_string())
        })?;
        json_loads(py, &doc)
    }

    /// The posterior file's JSON text.
    fn to_json(&self) -> String {
        self.file.to_json()
    }

    fn __repr__(&self) -> String {
        format!("kilc.Posterior({}, {} parameters)", self.file.config.kernel.label(), self.file.theta.len())
    }
}

// ---------------------------------------------------------------- tune

/// The result of :func:`tune`.
#[pyclass(module = "kilc", name = "TuneResult", frozen)]
struct PyTuneResult {
    best_json: String,
    candidates_csv: String,
    log_evidence: f64,
    evaluations: usize,
    elapsed_s: f64,
    backend: String,
    posterior: Py<PyPosterior>,
}

/// A cell of `candidates.csv` as a Python value (int, float or str).
fn cell<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    if let Ok(i) = text.parse::<i64>() {
        return Ok(i.into_pyobject(py)?.into_any());
    }
    if let Ok(x) = text.parse::<f64>() {
        return Ok(x.into_pyobject(py)?.into_any());
    }
    Ok(PyString::new(py, text).into_any())
}

#[pymethods]
impl PyTuneResult {
    /// The best configuration (dict): what ``kilc-tune tune`` writes to ``best.json``.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        json_loads(py, &self.best_json)
    }

    /// The best configuration's log evidence.
    #[getter]
    fn log_evidence(&self) -> f64 {
        self.log_evidence
    }

    /// The search's diagnostics (dict): edges, gradient norm, Hessian, local optima, structures tried.
    #[getter]
    fn diagnostics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let cfg = json_loads(py, &self.best_json)?;
        match cfg.get_item("diagnostics") {
            Ok(d) => Ok(d),
            Err(_) => Ok(PyDict::new(py).into_any()),
        }
    }

    /// The posterior of the best configuration (:class:`Posterior`).
    #[getter]
    fn posterior(&self, py: Python<'_>) -> Py<PyPosterior> {
        self.posterior.clone_ref(py)
    }

    /// Every evaluated candidate, best first, failures last: one dict per row
    /// of ``candidates.csv`` (empty cells left out; ``status`` is ``ok`` or
    /// ``failed: why``).
    #[getter]
    fn candidates<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let mut lines = self.candidates_csv.lines();
        let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
        let out = PyList::empty(py);
        for line in lines {
            let d = PyDict::new(py);
            for (k, v) in header.iter().zip(line.split(',')) {
                if !v.is_empty() {
                    let value = if *k == "status" || *k == "family" || *k == "stage" || *k == "origin" || *k == "nonlinear" {
                        PyString::new(py, v).into_any()
                    } else {
                        cell(py, v)?
                    };
                    d.set_item(*k, value)?;
                }
            }
            out.append(d)?;
        }
        Ok(out)
    }

    /// Number of evidence evaluations.
    #[getter]
    fn evaluations(&self) -> usize {
        self.evaluations
    }

    /// Wall time of the search in seconds.
    #[getter]
    fn elapsed_s(&self) -> f64 {
        self.elapsed_s
    }

    /// The evidence backend that ran the search.
    #[getter]
    fn backend(&self) -> String {
        self.backend.clone()
    }

    /// The ranking as CSV text (``candidates.csv``).
    fn candidates_csv(&self) -> String {
        self.candidates_csv.clone()
    }

    fn __repr__(&self) -> String {
        format!("kilc.TuneResult(log_evidence={}, evaluations={})", self.log_evidence, self.evaluations)
    }
}

/// Tune the kernel configuration by the marginal likelihood (what
/// ``kilc-tune tune`` does): the same search, the same answer for the same
/// seed and space.
///
/// ``space`` is ``None`` (the default space), a dict in the search-space
/// TOML's structure or a path to such a file; ``backend`` is ``"auto"``,
/// ``"cpu"`` or ``"gpu"``; ``progress=True`` prints the stages on stderr.
/// Returns a :class:`TuneResult`.
#[pyfunction]
#[pyo3(signature = (model, trials, space = None, backend = "auto", seed = 0, progress = false))]
fn tune(
    py: Python<'_>,
    model: &Bound<'_, PyModel>,
    trials: &Bound<'_, PyAny>,
    space: Option<&Bound<'_, PyAny>>,
    backend: &str,
    seed: u64,
    progress: bool,
) -> PyResult<PyTuneResult> {
    let choice = match backend {
        "auto" => BackendChoice::Auto,
        "cpu" => BackendChoice::Cpu,
        "gpu" => BackendChoice::Gpu,
        other => return Err(input_err("backend", format!("'{other}' is not one of auto, cpu, gpu"))),
    };
    let model = model.get();
    let (space, where_) = space_arg(py, space)?;
    let list = trial_list(trials)?;
    let borrowed = Borrowed::new(&list)?;
    let views = borrowed.views()?;
    let (tuned, file) = detached(py, || {
        let cl = model.stable_loop()?;
        let full = pipeline::largest_structure(&space);
        let sig = signals(&cl, &views, &full, &where_)?;
        let backend = pipeline::choose_backend(choice, !progress)?;
        let last = std::sync::Mutex::new((String::new(), std::time::Instant::now()));
        let report = |done: usize, total: usize, stage: &str| {
            if !progress {
                return;
            }
            if let Ok(mut l) = last.lock() {
                if l.0 != stage || l.1.elapsed().as_secs_f64() > 0.5 {
                    eprintln!("{stage:28} {done}/{total}");
                    *l = (stage.to_string(), std::time::Instant::now());
                }
            }
        };
        let ts = model.model.sample_time();
        let tuned = pipeline::tune_signals(&cl, ts, &model.model.plant_zeros(), &sig, &space, backend.as_ref(), seed, &report)?;
        let file =
            PosteriorFile::from_posterior(&tuned.posterior, ts, identity(&views)).with_reference(views.last().map_or(&[][..], |v| v.r));
        Ok((tuned, file))
    })?;
    let res = &tuned.result;
    if progress {
        eprintln!("{}", pipeline::best_summary(&res.best, res));
    }
    Ok(PyTuneResult {
        best_json: res.best.to_json(),
        candidates_csv: kilc::tune::output::candidates_csv(res),
        log_evidence: res.best.log_evidence.or(tuned.posterior.log_evidence).unwrap_or(f64::NAN),
        evaluations: res.evaluations,
        elapsed_s: res.elapsed_s,
        backend: res.backend.clone(),
        posterior: Py::new(py, PyPosterior { file })?,
    })
}

// ---------------------------------------------------------------- robust

/// Convergence of the learning update over a set of plants (what
/// ``kilc-tune robust --json`` reports per member).
///
/// ``members`` is a list of dicts (``name``, optional ``plant_gain``,
/// ``delay`` in samples, ``model`` file) or a path to a set TOML file
/// (``[[member]]`` tables, optional ``[grid]``). Returns a list of dicts with
/// ``name``, ``spectral_radius``, ``sigma_max``, ``converges``,
/// ``monotonic`` and the CLI's other fields.
#[pyfunction]
fn robust<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyModel>,
    trials: &Bound<'py, PyAny>,
    config: &Bound<'py, PyAny>,
    members: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let model = model.get();
    let (cfg, origin) = config_arg(py, config)?;
    let set_path =
        if members.is_instance_of::<PyString>() || members.hasattr("__fspath__")? { Some(members.extract::<PathBuf>()?) } else { None };
    let set_text = match set_path {
        Some(_) => None,
        None => {
            let wrapped = PyDict::new(py);
            wrapped.set_item("member", members)?;
            let json: serde_json::Value = serde_json::from_str(&json_dumps(&wrapped)?).map_err(|e| input_err("members", e.to_string()))?;
            let value = toml::Value::try_from(json).map_err(|e| input_err("members", e.to_string()))?;
            Some(toml::to_string(&value).map_err(|e| input_err("members", e.to_string()))?)
        }
    };
    let list = trial_list(trials)?;
    let borrowed = Borrowed::new(&list)?;
    let views = borrowed.views()?;
    let text = detached(py, || {
        let cl = model.stable_loop()?;
        let set = match (&set_path, &set_text) {
            (Some(p), _) => kilc::robust::PlantSet::load(p)?,
            (None, Some(text)) => kilc::robust::PlantSet::parse(text, "members", |name| {
                let p = Path::new(name);
                Ok((LoopModel::load(p)?, p.display().to_string()))
            })?,
            (None, None) => return Err(kilc::KilcError::input("members", "expected a list of dicts or a path").into()),
        };
        for v in &views {
            cfg.basis().check_length(v.r.len(), &format!("{origin}: n_ac + n_c (data {} has {} samples)", v.name, v.r.len()))?;
        }
        let recorded: Vec<kilc::robust::RecordedTrial> =
            views.iter().map(|v| kilc::robust::RecordedTrial { r: v.r.to_vec(), e: v.e.to_vec(), f: v.f.to_vec() }).collect();
        // The delays check, the update and the assessment of `kilc-tune robust`.
        let rep = kilc::workflow::robust::assess(&model.model, &cl, &cfg, &recorded, &set, &model.origin)?;
        serde_json::to_string(&rep.members).map_err(|e| Failure::Panic(e.to_string()))
    })?;
    json_loads(py, &text)
}

// ---------------------------------------------------------------- simulate, reference

/// Simulate one closed-loop trial of a model tracking ``r`` with feedforward
/// ``f`` (zeros when ``None``), sample by sample as ``kilc-tune simulate``
/// does: Coulomb friction ``coulomb`` [V] opposing the simulated velocity,
/// encoder ``quantisation`` [m per count], white measurement noise
/// ``noise_std`` [m] drawn from ``seed``, input ``saturation`` [V].
/// Returns a :class:`Trial` (``r``, the measured ``e``, ``f``).
#[pyfunction]
#[pyo3(
    signature = (model, r, f = None, coulomb = 0.0, quantisation = None, noise_std = 0.0, saturation = None, seed = 0, name = "simulated".to_string()),
    text_signature = "(model, r, f=None, coulomb=0.0, quantisation=None, noise_std=0.0, saturation=None, seed=0, name='simulated')"
)]
#[allow(clippy::too_many_arguments)]
fn simulate(
    py: Python<'_>,
    model: &Bound<'_, PyModel>,
    r: &Bound<'_, PyAny>,
    f: Option<&Bound<'_, PyAny>>,
    coulomb: f64,
    quantisation: Option<f64>,
    noise_std: f64,
    saturation: Option<f64>,
    seed: u64,
    name: String,
) -> PyResult<PyTrial> {
    let model = model.get();
    let r_arr = float_array(r, "r")?;
    let r_ro = r_arr.readonly();
    let rv = slice(&r_ro, "r")?;
    check_finite(rv, "r")?;
    let f_arr = f.map(|f| float_array(f, "f")).transpose()?;
    let f_ro = f_arr.as_ref().map(|a| a.readonly());
    let fv = match &f_ro {
        Some(a) => {
            let s = slice(a, "f")?;
            check_finite(s, "f")?;
            Some(s)
        }
        None => None,
    };
    let settings = kilc::model::TrialSettings { coulomb, quantisation, noise_std, saturation };
    let trial = detached(py, || {
        let Some(m) = model.model.transfer() else {
            return Err(kilc::KilcError::input(
                &model.origin,
                "simulation needs the plant and controller; this model is a measured closed loop",
            )
            .into());
        };
        let zeros;
        let f = match fv {
            Some(f) => f,
            None => {
                zeros = vec![0.0; rv.len()];
                &zeros[..]
            }
        };
        let sim = kilc::model::try_simulate_trial(m, rv, f, &settings, &mut kilc::rng::Rng::new(seed))?;
        Ok(kilc::data::Trial {
            origin: name,
            r: rv.to_vec(),
            e: sim.e,
            f: f.to_vec(),
            t: None,
            y: Some(sim.y),
            u: Some(sim.u),
            warnings: Vec::new(),
        })
    })?;
    Ok(PyTrial::from_lib(py, trial))
}

/// A point-to-point reference from segments, as in an experiment file:
/// ``[{"kind": "rest", "duration": 0.1}, {"kind": "move", "distance": 0.3,
/// "duration": 0.4, "profile": "cubic"}, ...]`` at ``sample_time`` seconds.
/// Returns a numpy array.
#[pyfunction]
fn reference<'py>(py: Python<'py>, segments: &Bound<'py, PyAny>, sample_time: f64) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let text = json_dumps(segments)?;
    let segs: Vec<kilc::reference::Segment> = serde_json::from_str(&text).map_err(|e| input_err("segments", e.to_string()))?;
    let r = detached(py, || kilc::reference::build(&segs, sample_time).map_err(Failure::from))?;
    Ok(r.into_pyarray(py))
}

/// The compiled part of the `kilc` package.
#[pymodule]
fn _kilc(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("KilcError", m.py().get_type::<KilcError>())?;
    m.add_class::<PyModel>()?;
    m.add_class::<PyTrial>()?;
    m.add_class::<PyPosterior>()?;
    m.add_class::<PyTuneResult>()?;
    m.add_function(wrap_pyfunction!(read_trials, m)?)?;
    m.add_function(wrap_pyfunction!(evidence, m)?)?;
    m.add_function(wrap_pyfunction!(learn, m)?)?;
    m.add_function(wrap_pyfunction!(tune, m)?)?;
    m.add_function(wrap_pyfunction!(robust, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(reference, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
