//! The model file (TOML): `sample_time`, `[plant]`, `[controller]`.
//!
//! ```toml
//! sample_time = 1e-3
//! [plant]                      # factored form
//! zeros = [[-29.8, 0.0]]       # [re, im]; complex values need their conjugate
//! poles = [[1.0, 0.0], [1.0, 0.0]]
//! gain = 2.9e-9
//! [controller]                 # coefficient form, descending powers of z
//! num = [109, 4.28, -104]
//! den = [1, -1.65, 0.704]
//! ```
//!
//! In the factored form `zeros` may be left out (no zeros). Unknown keys,
//! mixed or missing forms are errors. Syntax errors are reported as
//! `FILE:LINE: message`, semantic ones as `FILE: plant.den: message`.
use crate::error::{KilcError, Result};
use crate::model::tf::check_conjugates;
use crate::model::{ClosedLoop, TransferFunction};
use faer::c64;
use std::path::Path;
use toml::{Table, Value};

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
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Model> {
        let table: Table = text.parse().map_err(|e: toml::de::Error| {
            let message = e.message().trim().replace('\n', " ");
            match e.span() {
                Some(span) => {
                    let line = 1 + text.as_bytes()[..span.start.min(text.len())].iter().filter(|&&b| b == b'\n').count();
                    KilcError::input(format!("{origin}:{line}"), message)
                }
                None => KilcError::input(origin, message),
            }
        })?;
        parse_model(&table).map_err(|e| e.at(origin))
    }

    /// Read and parse a model file.
    pub fn load(path: &Path) -> Result<Model> {
        let origin = path.display().to_string();
        let text = crate::io::read_text(path)?;
        Model::from_toml_str(&text, &origin)
    }

    /// The closed loop, or an error when it is ill-posed (`1 + P(inf) C(inf) = 0`).
    /// Not checked for stability; see [`ClosedLoop::ensure_stable`].
    pub fn try_closed_loop(&self) -> Result<ClosedLoop> {
        ClosedLoop::new(&self.plant, &self.controller)
    }

    /// The closed loop (not checked for stability; see [`ClosedLoop::ensure_stable`]).
    ///
    /// # Panics
    /// If the loop is ill-posed (`1 + P(inf) C(inf) = 0`). Models read by
    /// [`Model::from_toml_str`] are checked for this; use [`Model::try_closed_loop`]
    /// for models built in code.
    pub fn closed_loop(&self) -> ClosedLoop {
        match self.try_closed_loop() {
            Ok(cl) => cl,
            Err(e) => panic!("{e}"),
        }
    }

    /// The same model with the plant gain multiplied by `factor` (model mismatch studies).
    pub fn with_plant_gain(&self, factor: f64) -> Model {
        Model { plant: self.plant.scaled(factor), ..self.clone() }
    }
}

fn parse_model(table: &Table) -> Result<Model> {
    check_keys(table, "", &["sample_time", "plant", "controller"])?;
    let sample_time = number(required(table, "", "sample_time")?, "sample_time")?;
    if sample_time <= 0.0 {
        return Err(KilcError::input("sample_time", format!("must be positive, got {sample_time}")));
    }
    let plant = parse_tf(table, "plant")?;
    if plant.num().is_empty() {
        return Err(KilcError::input("plant", "is identically zero (zero gain or numerator): there is nothing to learn"));
    }
    let controller = parse_tf(table, "controller")?;
    ClosedLoop::new(&plant, &controller).map_err(|e| e.at("controller"))?;
    Ok(Model { sample_time, plant, controller })
}

fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_string()
    } else {
        format!("{prefix}.{key}")
    }
}

fn check_keys(table: &Table, prefix: &str, allowed: &[&str]) -> Result<()> {
    match table.keys().find(|k| !allowed.contains(&k.as_str())) {
        Some(k) => Err(KilcError::input(join(prefix, k), format!("unknown key (expected one of: {})", allowed.join(", ")))),
        None => Ok(()),
    }
}

fn required<'a>(table: &'a Table, prefix: &str, key: &str) -> Result<&'a Value> {
    table.get(key).ok_or_else(|| KilcError::input(join(prefix, key), "missing"))
}

/// A finite number (TOML integer or float).
fn number(v: &Value, path: &str) -> Result<f64> {
    let x = match v {
        Value::Float(x) => *x,
        Value::Integer(i) => *i as f64,
        other => return Err(KilcError::input(path, format!("expected a number, found {}", other.type_str()))),
    };
    if !x.is_finite() {
        return Err(KilcError::input(path, format!("{x} is not finite")));
    }
    Ok(x)
}

fn array<'a>(v: &'a Value, path: &str) -> Result<&'a Vec<Value>> {
    v.as_array().ok_or_else(|| KilcError::input(path, format!("expected an array, found {}", v.type_str())))
}

fn numbers(v: &Value, path: &str) -> Result<Vec<f64>> {
    let items = array(v, path)?;
    if items.is_empty() {
        return Err(KilcError::input(path, "has no coefficients"));
    }
    items.iter().enumerate().map(|(i, x)| number(x, &format!("{path}[{i}]"))).collect()
}

fn complexes(v: &Value, path: &str) -> Result<Vec<c64>> {
    let items = array(v, path)?;
    items
        .iter()
        .enumerate()
        .map(|(i, x)| {
            let p = format!("{path}[{i}]");
            match x.as_array().map(|a| a.as_slice()) {
                Some([re, im]) => Ok(c64::new(number(re, &p)?, number(im, &p)?)),
                _ => Err(KilcError::input(p, "expected a complex value [re, im]")),
            }
        })
        .collect()
}

fn parse_tf(table: &Table, name: &str) -> Result<TransferFunction> {
    let t = required(table, "", name)?.as_table().ok_or_else(|| KilcError::input(name, "expected a table"))?;
    check_keys(t, name, &["num", "den", "zeros", "poles", "gain"])?;
    let has = |k: &str| t.contains_key(k);
    let poly = has("num") || has("den");
    let zpk = has("zeros") || has("poles") || has("gain");
    let path = |k: &str| join(name, k);
    if poly && zpk {
        return Err(KilcError::input(name, "mixed forms: give either num/den or zeros/poles/gain, not both"));
    }
    let tf = if poly {
        let num = numbers(required(t, name, "num")?, &path("num"))?;
        let den = numbers(required(t, name, "den")?, &path("den"))?;
        if den[0] == 0.0 {
            return Err(KilcError::input(path("den"), "leading coefficient is zero"));
        }
        TransferFunction::from_num_den(num, den)
    } else if zpk {
        let zeros = match t.get("zeros") {
            Some(v) => complexes(v, &path("zeros"))?,
            None => Vec::new(),
        };
        let poles = complexes(required(t, name, "poles")?, &path("poles"))?;
        let gain = number(required(t, name, "gain")?, &path("gain"))?;
        check_conjugates(&zeros, "zero").map_err(|e| e.at(&path("zeros")))?;
        check_conjugates(&poles, "pole").map_err(|e| e.at(&path("poles")))?;
        TransferFunction::from_zpk(zeros, poles, gain)
    } else {
        return Err(KilcError::input(name, "missing transfer function: give num/den or zeros/poles/gain"));
    };
    tf.map_err(|e| e.at(name))
}
