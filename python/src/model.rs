//! `kilc.Model`: a plant and controller from TOML, a dict or transfer functions.
use crate::convert::{detached, float_array, input_err, json_dumps, Failure};
use kilc::data::{ColumnMap, ReadOptions};
use kilc::model::LoopModel;
use numpy::{IntoPyArray, PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// A discrete-time model of plant P and feedback controller C (or a measured
/// closed loop), as in a kilc model file.
///
/// ``Model.from_file(path)`` reads a model TOML file (its ``[data]`` column
/// mapping is used by :func:`read_trials` when the model is given);
/// ``Model(sample_time=..., plant=(num, den), controller=(num, den))`` builds
/// one from coefficients in descending powers of z (or dicts with
/// ``zeros``/``poles``/``gain``, complex values as ``[re, im]``).
#[pyclass(module = "kilc", name = "Model", frozen)]
pub(crate) struct PyModel {
    pub(crate) model: LoopModel,
    pub(crate) origin: String,
    pub(crate) path: Option<PathBuf>,
}

/// A TOML table of a transfer function given as `(num, den)` or a dict.
pub(crate) fn tf_table(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<toml::Value> {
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
    pub(crate) fn closed_loop_unchecked(&self) -> PyResult<kilc::model::ClosedLoop> {
        self.model.closed_loop().map_err(|e| Failure::Kilc(e.at(&self.origin)).into())
    }

    /// The closed loop, refused unless stable (as `learn`, `evidence`, `tune` do).
    pub(crate) fn stable_loop(&self) -> Result<kilc::model::ClosedLoop, Failure> {
        let cl = self.model.closed_loop().map_err(|e| e.at(&self.origin))?;
        cl.ensure_stable(&self.origin)?;
        Ok(cl)
    }

    /// How to read logs for this model: its file's `[data]` mapping, `columns` on top.
    pub(crate) fn read_options(&self, columns: Option<&str>) -> kilc::Result<ReadOptions> {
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
