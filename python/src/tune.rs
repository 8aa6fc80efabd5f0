//! `tune` and `kilc.TuneResult`.
use crate::args::space_arg;
use crate::convert::{detached, json_loads, Failure};
use crate::model::PyModel;
use crate::posterior::PyPosterior;
use crate::trial::{identity, signals, trial_list, BorrowedTrials};
use kilc::pipeline::{self, BackendChoice};
use kilc::posterior_file::PosteriorFile;
use kilc::tune::output::CandidateTable;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString};

/// The result of :func:`tune`.
#[pyclass(module = "kilc", name = "TuneResult", frozen)]
pub(crate) struct PyTuneResult {
    pub(crate) best_json: String,
    pub(crate) candidates: CandidateTable,
    pub(crate) log_evidence: f64,
    pub(crate) evaluations: usize,
    pub(crate) elapsed_s: f64,
    pub(crate) backend: String,
    pub(crate) posterior: Py<PyPosterior>,
}

/// A cell of `candidates.csv` as a Python value (int, float or str).
pub(crate) fn cell<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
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
        let table = &self.candidates;
        let out = PyList::empty(py);
        for row in &table.rows {
            let d = PyDict::new(py);
            for (k, v) in table.columns.iter().zip(row) {
                if !v.is_empty() {
                    let value =
                        if CandidateTable::TEXT_COLUMNS.contains(&k.as_str()) { PyString::new(py, v).into_any() } else { cell(py, v)? };
                    d.set_item(k, value)?;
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
        self.candidates.to_csv()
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
pub(crate) fn tune(
    py: Python<'_>,
    model: &Bound<'_, PyModel>,
    trials: &Bound<'_, PyAny>,
    space: Option<&Bound<'_, PyAny>>,
    backend: &str,
    seed: u64,
    progress: bool,
) -> PyResult<PyTuneResult> {
    let choice: BackendChoice = backend.parse().map_err(|e: kilc::KilcError| PyErr::from(Failure::from(e)))?;
    let model = model.get();
    let (space, where_) = space_arg(py, space)?;
    let list = trial_list(trials)?;
    let borrowed = BorrowedTrials::new(&list)?;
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
        candidates: kilc::tune::output::candidate_table(res),
        log_evidence: res.best.log_evidence.or(tuned.posterior.log_evidence).unwrap_or(f64::NAN),
        evaluations: res.evaluations,
        elapsed_s: res.elapsed_s,
        backend: res.backend.clone(),
        posterior: Py::new(py, PyPosterior { file })?,
    })
}
