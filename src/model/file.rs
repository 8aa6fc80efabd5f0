//! The model file (TOML): `sample_time`, `[plant]`, `[controller]`.
use crate::error::Result;
use crate::model::{ClosedLoop, TransferFunction};
use std::path::Path;

/// A plant and its feedback controller at a sample time.
#[derive(Debug, Clone)]
pub struct Model {
    /// Sample time in seconds.
    pub sample_time: f64,
    /// The plant P.
    pub plant: TransferFunction,
    /// The controller C.
    pub controller: TransferFunction,
}

impl Model {
    /// Parse model TOML text; `origin` (a file name) prefixes error locations.
    pub fn from_toml_str(_text: &str, _origin: &str) -> Result<Model> {
        todo!()
    }
    /// Read and parse a model file.
    pub fn load(_path: &Path) -> Result<Model> {
        todo!()
    }
    /// The closed loop (not checked for stability; see [`ClosedLoop::ensure_stable`]).
    pub fn closed_loop(&self) -> ClosedLoop {
        todo!()
    }
    /// The same model with the plant gain multiplied by `factor` (model mismatch studies).
    pub fn with_plant_gain(&self, _factor: f64) -> Model {
        todo!()
    }
}
