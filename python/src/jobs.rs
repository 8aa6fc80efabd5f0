//! `robust`, `simulate` and `reference`: the library's jobs called from Python.
use crate::args::config_arg;
use crate::convert::{check_finite, detached, float_array, input_err, json_dumps, json_loads, slice, Failure};
use crate::model::PyModel;
use crate::trial::{trial_list, BorrowedTrials, PyTrial};
use kilc::model::LoopModel;
use numpy::{IntoPyArray, PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};
use std::path::{Path, PathBuf};

/// Convergence of the learning update over a set of plants (what
/// ``kilc-tune robust --json`` reports per member).
///
/// ``members`` is a list of dicts (``name``, optional ``plant_gain``,
/// ``delay`` in samples, ``model`` file) or a path to a set TOML file
/// (``[[member]]`` tables, optional ``[grid]``). Returns a list of dicts with
/// ``name``, ``spectral_radius``, ``sigma_max``, ``converges``,
/// ``monotonic`` and the CLI's other fields.
#[pyfunction]
pub(crate) fn robust<'py>(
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
    let borrowed = BorrowedTrials::new(&list)?;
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
pub(crate) fn simulate(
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
pub(crate) fn reference<'py>(py: Python<'py>, segments: &Bound<'py, PyAny>, sample_time: f64) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let text = json_dumps(segments)?;
    let segs: Vec<kilc::reference::Segment> = serde_json::from_str(&text).map_err(|e| input_err("segments", e.to_string()))?;
    let r = detached(py, || kilc::reference::build(&segs, sample_time).map_err(Failure::from))?;
    Ok(r.into_pyarray(py))
}
