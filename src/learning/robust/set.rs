//! The plant set: members and the set file (TOML), which lists them:
//!
//! ```toml
//! [[member]]
//! name = "heavier, one sample late"
//! plant_gain = 1.2        # factor on the plant
//! delay = 1               # whole samples added to the plant (inside the loop)
//! [[member]]
//! name = "measured loop of machine 2"
//! model = "machine2.toml" # another model file (P and C, or [closed_loop]); relative to the set file
//!
//! [grid]                  # expands into members: every combination
//! plant_gain = { min = 0.7, max = 1.3, count = 13 }   # or a list [0.9, 1.1]
//! delay = [0, 1, 2]       # or { min = 0, max = 2 } (every whole number)
//! model = "other.toml"    # optional: the grid's base model (default: --model)
//! name = "grid"           # optional: prefix of the generated names
//! ```
//!
//! `plant_gain` and `delay` change the plant inside the loop, so they need P and
//! C (a member model or `--model` with `[plant]` and `[controller]`); a measured
//! closed loop is used as it is. A member whose closed loop is unstable is
//! reported with `stable_loop: false`, `converges: false` and no measures.
use crate::error::{KilcError, Result};
use crate::model::{ClosedLoop, LoopModel};
use std::path::{Path, PathBuf};
use toml::{Table, Value};

/// Most members a set may expand to (a guard against a mistyped `count`).
pub const MAX_MEMBERS: usize = 10_000;

/// Largest `delay` of a member, in samples (the closed loop's degree grows with it,
/// and the time of its poles with the cube); it must also be shorter than the record.
pub const MAX_DELAY: usize = 1_000;

/// One plant of a set: a perturbation of the learning model or another model.
#[derive(Debug, Clone)]
pub struct Member {
    /// Name (unique within the set).
    pub name: String,
    /// Factor on the plant gain, if any.
    pub plant_gain: Option<f64>,
    /// Whole samples of delay added to the plant (0: none).
    pub delay: usize,
    /// Where the member's own model was read from, if it has one.
    pub model_origin: Option<String>,
    /// The member's own model (default: the learning model).
    pub model: Option<LoopModel>,
    /// Where the member is defined (`S.toml: member[2]`, `S.toml: grid`), for errors.
    pub defined_at: String,
}

/// A set of plants (`--set S.toml`).
#[derive(Debug, Clone)]
pub struct PlantSet {
    /// The members, in file order (`[[member]]` tables, then the grid).
    pub members: Vec<Member>,
}

fn field(origin: &str, path: &str, msg: impl Into<String>) -> KilcError {
    KilcError::input(format!("{origin}: {path}"), msg)
}

/// An error of a member model file, located at the set file's field (an unreadable
/// file becomes an input error there).
fn located(e: KilcError, at: &str) -> KilcError {
    match e {
        KilcError::Io { .. } => KilcError::input(at, e.to_string()),
        other => other.at(at),
    }
}

fn as_f64(v: &Value) -> Option<f64> {
    match v {
        Value::Float(x) => Some(*x),
        Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

fn check_keys(t: &Table, origin: &str, path: &str, allowed: &[&str]) -> Result<()> {
    for k in t.keys() {
        if !allowed.contains(&k.as_str()) {
            return Err(field(origin, &format!("{path}.{k}"), format!("unknown key (expected one of: {})", allowed.join(", "))));
        }
    }
    Ok(())
}

fn gain_value(v: &Value, origin: &str, path: &str) -> Result<f64> {
    let g = as_f64(v).ok_or_else(|| field(origin, path, format!("expected a number, found {}", v.type_str())))?;
    if !(g.is_finite() && g > 0.0) {
        return Err(field(origin, path, format!("must be finite and > 0, got {g}")));
    }
    Ok(g)
}

fn delay_value(v: &Value, origin: &str, path: &str) -> Result<usize> {
    match v {
        Value::Integer(i) if (0..=MAX_DELAY as i64).contains(i) => Ok(*i as usize),
        Value::Integer(i) => Err(field(origin, path, format!("must be a whole number of samples in 0..={MAX_DELAY}, got {i}"))),
        other => Err(field(origin, path, format!("expected a whole number of samples, found {}", other.type_str()))),
    }
}

fn range_keys(t: &Table, origin: &str, path: &str, allowed: &[&str]) -> Result<()> {
    check_keys(t, origin, path, allowed)?;
    for k in ["min", "max"] {
        if !t.contains_key(k) {
            return Err(field(origin, &format!("{path}.{k}"), "missing"));
        }
    }
    Ok(())
}

fn grid_gains(v: &Value, origin: &str, path: &str) -> Result<Vec<f64>> {
    match v {
        Value::Array(a) => {
            if a.is_empty() {
                return Err(field(origin, path, "the list is empty"));
            }
            a.iter().enumerate().map(|(i, x)| gain_value(x, origin, &format!("{path}[{i}]"))).collect()
        }
        Value::Table(t) => {
            range_keys(t, origin, path, &["min", "max", "count"])?;
            let lo = gain_value(&t["min"], origin, &format!("{path}.min"))?;
            let hi = gain_value(&t["max"], origin, &format!("{path}.max"))?;
            if lo > hi {
                return Err(field(origin, path, format!("min {lo} is above max {hi}")));
            }
            let count = match t.get("count") {
                None => return Err(field(origin, &format!("{path}.count"), "missing (how many gains from min to max)")),
                Some(Value::Integer(c)) if *c >= 1 && (*c as usize) <= MAX_MEMBERS => *c as usize,
                Some(Value::Integer(c)) => {
                    return Err(field(origin, &format!("{path}.count"), format!("must be in 1..={MAX_MEMBERS}, got {c}")))
                }
                Some(o) => return Err(field(origin, &format!("{path}.count"), format!("expected a whole number, found {}", o.type_str()))),
            };
            if count == 1 && lo != hi {
                return Err(field(origin, &format!("{path}.count"), "count = 1 needs min = max"));
            }
            if count > 1 && lo == hi {
                return Err(field(
                    origin,
                    &format!("{path}.count"),
                    format!("min = max = {lo} gives one gain, not {count}: use count = 1, or a max above min"),
                ));
            }
            Ok((0..count).map(|k| if count == 1 { lo } else { lo + (hi - lo) * k as f64 / (count - 1) as f64 }).collect())
        }
        other => Err(field(origin, path, format!("expected a list of gains or {{ min, max, count }}, found {}", other.type_str()))),
    }
}

fn grid_delays(v: &Value, origin: &str, path: &str) -> Result<Vec<usize>> {
    match v {
        Value::Array(a) => {
            if a.is_empty() {
                return Err(field(origin, path, "the list is empty"));
            }
            a.iter().enumerate().map(|(i, x)| delay_value(x, origin, &format!("{path}[{i}]"))).collect()
        }
        Value::Table(t) => {
            range_keys(t, origin, path, &["min", "max"])?;
            let lo = delay_value(&t["min"], origin, &format!("{path}.min"))?;
            let hi = delay_value(&t["max"], origin, &format!("{path}.max"))?;
            if lo > hi {
                return Err(field(origin, path, format!("min {lo} is above max {hi}")));
            }
            if hi - lo >= MAX_MEMBERS {
                return Err(field(origin, path, format!("more than {MAX_MEMBERS} delays")));
            }
            Ok((lo..=hi).collect())
        }
        other => Err(field(origin, path, format!("expected a list of delays or {{ min, max }}, found {}", other.type_str()))),
    }
}

/// Name of a generated grid member.
pub fn grid_name(prefix: Option<&str>, gain: Option<f64>, delay: Option<usize>) -> String {
    let mut parts = Vec::new();
    if let Some(p) = prefix {
        parts.push(p.to_string());
    }
    if let Some(g) = gain {
        parts.push(format!("gain {}", trim_num(g)));
    }
    if let Some(d) = delay {
        parts.push(format!("delay {d}"));
    }
    parts.join(", ")
}

fn trim_num(x: f64) -> String {
    let s = format!("{x:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

impl PlantSet {
    /// Read a set file; member model paths are relative to it.
    pub fn load(path: &Path) -> Result<PlantSet> {
        let text = crate::io::read_text(path)?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::parse(&text, &path.display().to_string(), |name| {
            let p: PathBuf = dir.join(name);
            Ok((LoopModel::load(&p)?, p.display().to_string()))
        })
    }

    /// Parse set text; `resolve(name)` loads a member model and returns it with its origin.
    pub fn parse(text: &str, origin: &str, resolve: impl Fn(&str) -> Result<(LoopModel, String)>) -> Result<PlantSet> {
        let table: Table = crate::io::parse_toml(text, origin)?;
        for k in table.keys() {
            if k != "member" && k != "grid" {
                return Err(field(origin, k, "unknown key (expected [[member]] tables and an optional [grid])"));
            }
        }
        let model_of = |v: &Value, path: &str| -> Result<(LoopModel, String)> {
            let name = v.as_str().ok_or_else(|| field(origin, path, format!("expected a file name (string), found {}", v.type_str())))?;
            resolve(name).map_err(|e| located(e, &format!("{origin}: {path}")))
        };
        let mut members = Vec::new();
        match table.get("member") {
            None => {}
            Some(Value::Array(list)) => {
                for (i, v) in list.iter().enumerate() {
                    let path = format!("member[{i}]");
                    let t = v.as_table().ok_or_else(|| field(origin, &path, "expected a table"))?;
                    check_keys(t, origin, &path, &["name", "plant_gain", "delay", "model"])?;
                    let name = match t.get("name") {
                        Some(Value::String(s)) if !s.trim().is_empty() => s.clone(),
                        Some(Value::String(_)) => return Err(field(origin, &format!("{path}.name"), "is empty")),
                        Some(o) => {
                            return Err(field(origin, &format!("{path}.name"), format!("expected a string, found {}", o.type_str())))
                        }
                        None => return Err(field(origin, &format!("{path}.name"), "missing")),
                    };
                    let plant_gain = t.get("plant_gain").map(|g| gain_value(g, origin, &format!("{path}.plant_gain"))).transpose()?;
                    let delay = t.get("delay").map(|d| delay_value(d, origin, &format!("{path}.delay"))).transpose()?.unwrap_or(0);
                    let model = t.get("model").map(|m| model_of(m, &format!("{path}.model"))).transpose()?;
                    let (model, model_origin) = match model {
                        Some((m, o)) => (Some(m), Some(o)),
                        None => (None, None),
                    };
                    members.push(Member { name, plant_gain, delay, model_origin, model, defined_at: format!("{origin}: {path}") });
                }
            }
            Some(o) => return Err(field(origin, "member", format!("expected [[member]] tables, found {}", o.type_str()))),
        }
        if let Some(g) = table.get("grid") {
            let t = g.as_table().ok_or_else(|| field(origin, "grid", format!("expected a table, found {}", g.type_str())))?;
            let room = MAX_MEMBERS - members.len();
            let grid = Self::from_grid_table(t, origin, "grid", Some(&resolve))?;
            if grid.members.len() > room {
                return Err(field(origin, "grid", format!("the set has more than {MAX_MEMBERS} members")));
            }
            members.extend(grid.members);
        }
        if members.is_empty() {
            return Err(KilcError::input(origin, "the set has no members (give [[member]] tables or a [grid])"));
        }
        let mut seen = std::collections::HashSet::new();
        for m in &members {
            if !seen.insert(m.name.clone()) {
                return Err(KilcError::input(m.defined_at.clone(), format!("member name '{}' is used twice", m.name)));
            }
        }
        Ok(PlantSet { members })
    }

    /// Refuse a member whose delay is not shorter than the shortest record (`samples`):
    /// such a delay shifts the whole update out of the data.
    pub fn check_delays(&self, samples: usize) -> Result<()> {
        match self.members.iter().find(|m| m.delay >= samples) {
            Some(m) => Err(KilcError::input(
                format!("{}.delay", m.defined_at),
                format!(
                    "member '{}' has a delay of {} samples, not shorter than the record ({samples} samples)",
                    crate::text::one_line(&m.name),
                    m.delay
                ),
            )),
            None => Ok(()),
        }
    }

    /// The members of a grid table (`plant_gain`, `delay`, `name`, and `model` when
    /// `resolve` is given); `path` names the table in errors (`grid`, `robust`).
    pub fn from_grid_table<F: Fn(&str) -> Result<(LoopModel, String)>>(
        t: &Table,
        origin: &str,
        path: &str,
        resolve: Option<F>,
    ) -> Result<PlantSet> {
        let keys: &[&str] = if resolve.is_some() { &["name", "plant_gain", "delay", "model"] } else { &["name", "plant_gain", "delay"] };
        check_keys(t, origin, path, keys)?;
        let prefix = match t.get("name") {
            None => None,
            Some(Value::String(s)) => Some(s.clone()),
            Some(o) => return Err(field(origin, &format!("{path}.name"), format!("expected a string, found {}", o.type_str()))),
        };
        let gains: Option<Vec<f64>> = t.get("plant_gain").map(|v| grid_gains(v, origin, &format!("{path}.plant_gain"))).transpose()?;
        let delays: Option<Vec<usize>> = t.get("delay").map(|v| grid_delays(v, origin, &format!("{path}.delay"))).transpose()?;
        if gains.is_none() && delays.is_none() {
            return Err(field(origin, path, "needs plant_gain and/or delay to expand"));
        }
        let n = gains.as_ref().map_or(1, Vec::len) * delays.as_ref().map_or(1, Vec::len);
        if n > MAX_MEMBERS {
            return Err(field(origin, path, format!("expands to {n} members, more than {MAX_MEMBERS}")));
        }
        let model = match (t.get("model"), &resolve) {
            (Some(v), Some(res)) => {
                let mp = format!("{path}.model");
                let name =
                    v.as_str().ok_or_else(|| field(origin, &mp, format!("expected a file name (string), found {}", v.type_str())))?;
                Some(res(name).map_err(|e| located(e, &format!("{origin}: {mp}")))?)
            }
            _ => None,
        };
        let gl: Vec<Option<f64>> = gains.map_or(vec![None], |v| v.into_iter().map(Some).collect());
        let dl: Vec<Option<usize>> = delays.map_or(vec![None], |v| v.into_iter().map(Some).collect());
        let mut members = Vec::new();
        for &d in &dl {
            for &g in &gl {
                members.push(Member {
                    name: grid_name(prefix.as_deref(), g, d),
                    plant_gain: g,
                    delay: d.unwrap_or(0),
                    model_origin: model.as_ref().map(|(_, o)| o.clone()),
                    model: model.as_ref().map(|(m, _)| m.clone()),
                    defined_at: format!("{origin}: {path}"),
                });
            }
        }
        Ok(PlantSet { members })
    }

    /// Every combination of `gains` and `delays` on the learning model (names as a `[grid]`'s).
    pub fn gain_delay_grid(gains: &[f64], delays: &[usize]) -> PlantSet {
        let mut members = Vec::new();
        for &d in delays {
            for &g in gains {
                members.push(Member {
                    name: grid_name(None, Some(g), Some(d)),
                    plant_gain: Some(g),
                    delay: d,
                    model_origin: None,
                    model: None,
                    defined_at: "grid".into(),
                });
            }
        }
        PlantSet { members }
    }
}

impl Member {
    /// A member that is the learning model with its plant gain scaled and delayed.
    pub fn perturbed(name: &str, plant_gain: Option<f64>, delay: usize) -> Member {
        Member { name: name.into(), plant_gain, delay, model_origin: None, model: None, defined_at: name.into() }
    }

    /// The member's closed loop (not checked for stability), built on `base` unless it has its own model.
    pub fn closed_loop(&self, base: &LoopModel, base_origin: &str) -> Result<ClosedLoop> {
        let model = self.model.as_ref().unwrap_or(base);
        let perturbed = self.plant_gain.is_some() || self.delay > 0;
        match model {
            LoopModel::Measured(_) if perturbed => Err(KilcError::input(
                &self.defined_at,
                format!(
                    "plant_gain and delay change the plant inside the loop and need [plant] and [controller]; {} is a measured closed loop",
                    self.model_origin.as_deref().unwrap_or(base_origin)
                ),
            )),
            LoopModel::Measured(m) => Ok(m.closed_loop.clone()),
            LoopModel::Transfer(m) => {
                let mut m = m.clone();
                if let Some(g) = self.plant_gain {
                    m = m.with_plant_gain(g);
                }
                if self.delay > 0 {
                    m = m.with_plant_delay(self.delay);
                }
                m.try_closed_loop().map_err(|e| e.at(&self.defined_at))
            }
        }
    }
}
