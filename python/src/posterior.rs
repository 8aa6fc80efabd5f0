//! `evidence`, `learn` and `kilc.Posterior`.
use crate::args::config_arg;
use crate::convert::{check_finite, detached, float_array, input_err, json_loads, slice, Failure};
use crate::model::PyModel;
use crate::trial::{identity, signals, trial_list, BorrowedTrials};
use kilc::posterior_file::PosteriorFile;
use numpy::{IntoPyArray, PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use std::path::PathBuf;

/// The log marginal likelihood (evidence) of the trials under a configuration:
/// the same number as ``kilc-tune evidence --json``'s ``log_evidence``.
///
/// ``config`` is a dict in the configuration JSON format (what ``best.json``
/// holds) or a path to such a file; it needs ``gamma > 0``.
#[pyfunction]
pub(crate) fn evidence(py: Python<'_>, model: &Bound<'_, PyModel>, trials: &Bound<'_, PyAny>, config: &Bound<'_, PyAny>) -> PyResult<f64> {
    let model = model.get();
    let (cfg, origin) = config_arg(py, config)?;
    if cfg.gamma <= 0.0 {
        return Err(input_err(&format!("{origin}: gamma"), "the evidence needs gamma > 0 (gamma = 0 is least squares)"));
    }
    let list = trial_list(trials)?;
    let borrowed = BorrowedTrials::new(&list)?;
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
pub(crate) fn learn(
    py: Python<'_>,
    model: &Bound<'_, PyModel>,
    trials: &Bound<'_, PyAny>,
    config: &Bound<'_, PyAny>,
) -> PyResult<PyPosterior> {
    let model = model.get();
    let (cfg, origin) = config_arg(py, config)?;
    let list = trial_list(trials)?;
    let borrowed = BorrowedTrials::new(&list)?;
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

/// A learned posterior of theta: mean, standard deviation and a square-root
/// factor of the covariance, with its configuration and sample time (the
/// CLI's posterior file).
#[pyclass(module = "kilc", name = "Posterior", frozen)]
pub(crate) struct PyPosterior {
    pub(crate) file: PosteriorFile,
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
