//! Configuration and search-space arguments: a dict or a file path, parsed by the library.
use crate::convert::{as_path, detached, input_err, json_dumps, Failure};
use kilc::config::KilcConfig;
use kilc::tune::space::SearchSpace;
use pyo3::prelude::*;

/// A configuration from a dict (the JSON format) or a path to a JSON file; returns it and its origin.
pub(crate) fn config_arg(py: Python<'_>, obj: &Bound<'_, PyAny>) -> PyResult<(KilcConfig, String)> {
    match as_path(obj, "config")? {
        Some(p) => {
            let origin = p.display().to_string();
            Ok((detached(py, || KilcConfig::load(&p).map_err(Failure::from))?, origin))
        }
        None => {
            let (text, paths): (String, Vec<String>) = py.import("kilc")?.call_method1("_dumps_paths", (obj,))?.extract()?;
            let cfg = detached(py, || KilcConfig::from_json_lines(&text, "config", &paths).map_err(Failure::from))?;
            Ok((cfg, "config".into()))
        }
    }
}

/// A search space from `None` (the default), a dict in the TOML's structure, or a path to a TOML file.
pub(crate) fn space_arg(py: Python<'_>, obj: Option<&Bound<'_, PyAny>>) -> PyResult<(SearchSpace, String)> {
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
            let space = detached(py, || SearchSpace::from_json_value(&json, "space").map_err(Failure::from))?;
            Ok((space, "space".into()))
        }
    }
}
