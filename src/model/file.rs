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
//! An optional `[data]` table maps this machine's log columns to kilc's
//! (`r = "pos_ref*1e-6"`, see [`crate::data::columns`]).
//!
//! In the factored form `zeros` may be left out (no zeros). Unknown keys,
//! mixed or missing forms are errors. Syntax errors are reported as
//! `FILE:LINE: message`, semantic ones as `FILE: plant.den: message`.
//!
//! Instead of `[plant]` and `[controller]`, a model may give the closed loop as
//! measured impulse responses ([`LoopModel`]):
//!
//! ```toml
//! sample_time = 0.001
//! [closed_loop]
//! sp = "h_sp.csv"   # impulse response of S P, k = 0, 1, ... (CSV, column `h`)
//! s = "h_s.csv"     # optional: impulse response of S
//! ```
//!
//! Paths are relative to the model file; samples beyond a file's length are zero.
use crate::error::{KilcError, Result};
use crate::model::tf::check_conjugates;
use crate::model::{ClosedLoop, TransferFunction};
use faer::c64;
use std::path::Path;
use toml::{Table, Value};

/// A model file of either kind: P and C, or a measured closed loop
/// (docs/formats.md#model); [`LoopModel::load`] reads one.
///
/// ```
/// use kilc::LoopModel;
///
/// # fn main() -> kilc::Result<()> {
/// let no_files = |name: &str| Err(kilc::KilcError::input(name, "no response files here"));
/// let text = "sample_time = 1e-3\n[plant]\nnum = [0.0, 1e-3]\nden = [1.0, -1.0]\n[controller]\nnum = [100.0]\nden = [1.0]\n";
/// let model = LoopModel::from_toml_str(text, "integrator.toml", no_files)?;
/// let cl = model.closed_loop()?;
/// // J = SP of P = 1e-3 / (z - 1) under C = 100: the first samples of its impulse response.
/// let j = cl.impulse_sp(3);
/// assert!((j[1] - 1e-3).abs() < 1e-15 && (j[2] - 0.9e-3).abs() < 1e-15, "{j:?}");
/// # Ok(()) }
/// ```
#[derive(Debug, Clone)]
pub enum LoopModel {
    /// Transfer functions of plant and controller.
    Transfer(Model),
    /// `[closed_loop]`: measured impulse responses of `SP` (and optionally `S`).
    Measured(MeasuredModel),
}

/// A closed loop given by measured impulse responses.
#[derive(Debug, Clone)]
pub struct MeasuredModel {
    /// Sample time in seconds.
    pub sample_time: f64,
    /// The loop (convolution with the responses).
    pub closed_loop: ClosedLoop,
    /// Where the response of `SP` was read from.
    pub sp_origin: String,
    /// Where the response of `S` was read from, when given.
    pub s_origin: Option<String>,
}

impl LoopModel {
    /// Parse model TOML text; `resolve(name)` reads a file named in `[closed_loop]`
    /// (relative to the model file) and returns its text and a name for messages.
    pub fn from_toml_str(text: &str, origin: &str, resolve: impl Fn(&str) -> Result<(String, String)>) -> Result<LoopModel> {
        let table = parse_table(text, origin)?;
        if !table.contains_key("closed_loop") {
            return parse_model(&table).map(LoopModel::Transfer).map_err(|e| e.at(origin));
        }
        let at = |e: KilcError| e.at(origin);
        check_keys(&table, "", &["sample_time", "closed_loop", "plant", "controller", "data"]).map_err(at)?;
        check_data(&table).map_err(at)?;
        if table.contains_key("plant") || table.contains_key("controller") {
            return Err(at(KilcError::input("closed_loop", "give either [plant] and [controller] or [closed_loop], not both")));
        }
        let sample_time = parse_sample_time(&table).map_err(at)?;
        let cl = table["closed_loop"].as_table().ok_or_else(|| at(KilcError::input("closed_loop", "expected a table")))?;
        check_keys(cl, "closed_loop", &["sp", "s"]).map_err(at)?;
        let file = |key: &str| -> Result<Option<(Vec<f64>, String)>> {
            let Some(v) = cl.get(key) else { return Ok(None) };
            let name = v.as_str().ok_or_else(|| {
                at(KilcError::input(format!("closed_loop.{key}"), format!("expected a file name (string), found {}", v.type_str())))
            })?;
            let (text, o) = resolve(name).map_err(|e| e.at(&format!("{origin}: closed_loop.{key}")))?;
            Ok(Some((read_response(&text, &o)?, o)))
        };
        let (sp, sp_origin) = file("sp")?.ok_or_else(|| at(KilcError::input("closed_loop.sp", "missing (the impulse response of S P)")))?;
        let s = file("s")?;
        let s_origin = s.as_ref().map(|(_, o)| o.clone());
        let closed_loop = ClosedLoop::from_impulse_responses(sp, s.map(|(h, _)| h)).map_err(|e| match &e {
            KilcError::Input { location, .. } if location == "s" => e.at(s_origin.as_deref().unwrap_or(origin)),
            _ => e.at(&sp_origin),
        })?;
        Ok(LoopModel::Measured(MeasuredModel { sample_time, closed_loop, sp_origin, s_origin }))
    }

    /// Read and parse a model file of either kind.
    pub fn load(path: &Path) -> Result<LoopModel> {
        let origin = path.display().to_string();
        let text = crate::io::read_text(path)?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        LoopModel::from_toml_str(&text, &origin, |name| {
            let p = dir.join(name);
            Ok((crate::io::read_text(&p)?, p.display().to_string()))
        })
    }

    /// Sample time in seconds.
    pub fn sample_time(&self) -> f64 {
        match self {
            LoopModel::Transfer(m) => m.sample_time,
            LoopModel::Measured(m) => m.sample_time,
        }
    }

    /// The closed loop (for P and C: not checked for stability).
    pub fn closed_loop(&self) -> Result<ClosedLoop> {
        match self {
            LoopModel::Transfer(m) => m.try_closed_loop(),
            LoopModel::Measured(m) => Ok(m.closed_loop.clone()),
        }
    }

    /// The plant and controller, when the file gives them.
    pub fn transfer(&self) -> Option<&Model> {
        match self {
            LoopModel::Transfer(m) => Some(m),
            LoopModel::Measured(_) => None,
        }
    }

    /// Zeros of the plant (seeds of OBF poles); none for a measured loop.
    pub fn plant_zeros(&self) -> Vec<c64> {
        self.transfer().map_or_else(Vec::new, |m| m.plant.zeros())
    }
}

/// An impulse response CSV: a header row with a column `h`, one sample per row.
pub fn read_response(text: &str, origin: &str) -> Result<Vec<f64>> {
    let table = crate::data::read_table_with(text, origin, &["h"])?;
    table.column("h").ok_or_else(|| KilcError::input(format!("{origin}:1"), "missing required column 'h'"))
}

fn parse_table(text: &str, origin: &str) -> Result<Table> {
    text.parse().map_err(|e: toml::de::Error| {
        let message = e.message().trim().replace('\n', " ");
        match e.span() {
            Some(span) => {
                let line = 1 + text.as_bytes()[..span.start.min(text.len())].iter().filter(|&&b| b == b'\n').count();
                KilcError::input(format!("{origin}:{line}"), message)
            }
            None => KilcError::input(origin, message),
        }
    })
}

fn parse_sample_time(table: &Table) -> Result<f64> {
    let sample_time = number(required(table, "", "sample_time")?, "sample_time")?;
    if sample_time <= 0.0 {
        return Err(KilcError::input("sample_time", format!("must be positive, got {sample_time}")));
    }
    Ok(sample_time)
}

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
    ///
    /// A measured closed loop (`[closed_loop]`) is refused here: a [`Model`] is P
    /// and C (simulation needs them); [`LoopModel`] reads either kind.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Model> {
        let table = parse_table(text, origin)?;
        if table.contains_key("closed_loop") {
            return Err(KilcError::input(
                format!("{origin}: closed_loop"),
                "this model is a measured closed loop (impulse responses); this needs the plant and controller ([plant] and [controller]), e.g. to simulate trials",
            ));
        }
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

    /// The same model with `d` whole samples of delay added to the plant (`P z^-d`).
    pub fn with_plant_delay(&self, d: usize) -> Model {
        Model { plant: self.plant.delayed(d), ..self.clone() }
    }
}

fn parse_model(table: &Table) -> Result<Model> {
    check_keys(table, "", &["sample_time", "plant", "controller", "closed_loop", "data"])?;
    check_data(table)?;
    let sample_time = parse_sample_time(table)?;
    let plant = parse_tf(table, "plant")?;
    if plant.num().is_empty() {
        return Err(KilcError::input("plant", "is identically zero (zero gain or numerator): there is nothing to learn"));
    }
    let controller = parse_tf(table, "controller")?;
    ClosedLoop::new(&plant, &controller).map_err(|e| e.at("controller"))?;
    Ok(Model { sample_time, plant, controller })
}

/// The optional `[data]` table (the column mapping of this machine's logs, see
/// [`crate::data::columns`]) is checked here; the commands that read logs use it.
fn check_data(table: &Table) -> Result<()> {
    match table.get("data") {
        None => Ok(()),
        Some(Value::Table(t)) => crate::data::ColumnMap::from_toml(t, "").map(|_| ()),
        Some(v) => Err(KilcError::input("data", format!("expected a table, found {}", v.type_str()))),
    }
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
    let (lo, hi) = (crate::limits::MIN_MAGNITUDE, crate::limits::MAX_MAGNITUDE);
    if x != 0.0 && !(lo..=hi).contains(&x.abs()) {
        return Err(KilcError::input(
            path,
            format!("{x:e} is outside the magnitudes kilc computes with ({lo:e} to {hi:e}, or 0): rescale the model's units"),
        ));
    }
    Ok(x)
}

fn array<'a>(v: &'a Value, path: &str) -> Result<&'a Vec<Value>> {
    let items = v.as_array().ok_or_else(|| KilcError::input(path, format!("expected an array, found {}", v.type_str())))?;
    let most = crate::limits::MAX_MODEL_ORDER + 1;
    if items.len() > most {
        return Err(KilcError::input(
            path,
            format!(
                "has {} entries, more than the limit of {most} (a transfer function of order at most {})",
                items.len(),
                crate::limits::MAX_MODEL_ORDER
            ),
        ));
    }
    Ok(items)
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
