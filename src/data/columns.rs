//! Column mapping and units: which column (or MAT variable) of a log is kilc's
//! `r`, `e`, `f`, `t`, `y` or `u`, and the factor that converts it to the
//! model's units.
//!
//! The syntax is the same on the command line (`--columns
//! r=pos_ref*1e-6,e=pos_err*1e-6,f=ff_cmd`) and in a model file's `[data]`
//! table (`r = "pos_ref*1e-6"`). A scale is written `NAME*FACTOR` or
//! `NAME/DIVISOR`; the value read is multiplied (or divided) by it exactly as
//! written. Names not mapped are looked up under kilc's own names.
use crate::error::{KilcError, Result};
use std::collections::BTreeMap;

/// kilc's column names, in the order messages list them.
pub const NAMES: [&str; 6] = ["r", "e", "f", "t", "y", "u"];

/// The conversion applied to every value of a column.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scale {
    /// The values as they are.
    None,
    /// `value * factor`.
    Mul(f64),
    /// `value / divisor`.
    Div(f64),
}

impl Scale {
    /// Apply the conversion to one value.
    pub fn apply(self, v: f64) -> f64 {
        match self {
            Scale::None => v,
            Scale::Mul(k) => v * k,
            Scale::Div(k) => v / k,
        }
    }
}

/// Where one of kilc's columns comes from.
#[derive(Debug, Clone, PartialEq)]
pub struct Source {
    /// The column (CSV header) or variable (MAT) name in the file.
    pub name: String,
    /// The conversion to the model's units.
    pub scale: Scale,
    /// Where the mapping was given (`--columns`, `M.toml: data.r`), for messages.
    pub given_by: String,
}

/// A mapping from kilc's names to a file's columns; unmapped names map to themselves.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ColumnMap {
    entries: BTreeMap<String, Source>,
}

impl ColumnMap {
    /// The identity mapping (kilc's names, no scales).
    pub fn new() -> Self {
        Self::default()
    }

    /// Parse `--columns` text: `kilc=NAME[*FACTOR|/DIVISOR]`, comma separated.
    pub fn parse_cli(text: &str) -> Result<ColumnMap> {
        let mut map = ColumnMap::new();
        for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let at = || format!("--columns '{}'", crate::text::one_line(item));
            let (key, value) =
                item.split_once('=').ok_or_else(|| KilcError::input(at(), "expected kilc=NAME (e.g. r=pos_ref or r=pos_ref*1e-6)"))?;
            map.insert(key.trim(), value.trim(), &at(), "--columns")?;
        }
        if map.entries.is_empty() {
            return Err(KilcError::input("--columns", "is empty (expected e.g. r=pos_ref,e=pos_err,f=ff_cmd)"));
        }
        Ok(map)
    }

    /// Parse a model file's `[data]` table (`r = "pos_ref*1e-6"`, ...); errors name `origin: data.KEY`.
    pub fn from_toml(table: &toml::Table, origin: &str) -> Result<ColumnMap> {
        let mut map = ColumnMap::new();
        for (key, value) in table {
            let at = if origin.is_empty() { format!("data.{key}") } else { format!("{origin}: data.{key}") };
            let text = value.as_str().ok_or_else(|| {
                KilcError::input(&at, format!("expected a column name (string, e.g. \"pos_ref*1e-6\"), found {}", value.type_str()))
            })?;
            map.insert(key, text, &at, &format!("{origin} [data]"))?;
        }
        Ok(map)
    }

    /// The `[data]` table of a model file, when it has one (the identity mapping otherwise).
    pub fn from_model_file(path: &std::path::Path) -> Result<ColumnMap> {
        let origin = path.display().to_string();
        let text = crate::io::read_text(path)?;
        let table: toml::Table = crate::io::parse_toml(&text, &origin)?;
        match table.get("data") {
            None => Ok(ColumnMap::new()),
            Some(toml::Value::Table(t)) => ColumnMap::from_toml(t, &origin),
            Some(v) => Err(KilcError::input(format!("{origin}: data"), format!("expected a table, found {}", v.type_str()))),
        }
    }

    /// `self` with every entry of `other` replacing the one for the same kilc name.
    pub fn overridden_by(mut self, other: &ColumnMap) -> ColumnMap {
        for (k, v) in &other.entries {
            self.entries.insert(k.clone(), v.clone());
        }
        self
    }

    /// Where kilc's column `name` comes from.
    pub fn source(&self, name: &str) -> Source {
        self.entries.get(name).cloned().unwrap_or_else(|| Source { name: name.to_string(), scale: Scale::None, given_by: String::new() })
    }

    /// kilc's names that this mapping renames or scales.
    pub fn mapped(&self) -> impl Iterator<Item = &str> {
        self.entries.keys().map(String::as_str)
    }

    /// True when no column is renamed or scaled.
    pub fn is_identity(&self) -> bool {
        self.entries.is_empty()
    }

    /// True when `file_name` is the source of one of kilc's columns.
    pub fn uses(&self, file_name: &str) -> bool {
        NAMES.iter().any(|n| self.source(n).name == file_name)
    }

    fn insert(&mut self, key: &str, value: &str, at: &str, given_by: &str) -> Result<()> {
        if !NAMES.contains(&key) {
            return Err(KilcError::input(
                at,
                format!("unknown kilc column '{}' (expected one of: {})", crate::text::one_line(key), NAMES.join(", ")),
            ));
        }
        if self.entries.contains_key(key) {
            return Err(KilcError::input(at, format!("column '{key}' is mapped twice")));
        }
        let (name, scale) = split_scale(value).map_err(|m| KilcError::input(at, m))?;
        if name.is_empty() {
            return Err(KilcError::input(at, "the column name is empty"));
        }
        self.entries.insert(key.to_string(), Source { name, scale, given_by: given_by.to_string() });
        Ok(())
    }
}

/// `NAME*FACTOR` or `NAME/DIVISOR` (a trailing number after the last `*` or `/`);
/// anything else is a plain name.
fn split_scale(text: &str) -> std::result::Result<(String, Scale), String> {
    let Some(i) = text.rfind(['*', '/']) else { return Ok((text.to_string(), Scale::None)) };
    let (name, num) = (text[..i].trim(), text[i + 1..].trim());
    let Ok(k) = num.parse::<f64>() else { return Ok((text.to_string(), Scale::None)) };
    if !k.is_finite() || k == 0.0 {
        return Err(format!("the scale of '{}' must be a finite non-zero number, got {num}", crate::text::one_line(name)));
    }
    let scale = if text.as_bytes()[i] == b'*' { Scale::Mul(k) } else { Scale::Div(k) };
    Ok((name.to_string(), scale))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cli_mapping_with_scales() {
        let m = ColumnMap::parse_cli("r=pos_ref*1e-6, e = pos_err/1000 ,f=ff_cmd").unwrap();
        assert_eq!(m.source("r").name, "pos_ref");
        assert_eq!(m.source("r").scale, Scale::Mul(1e-6));
        assert_eq!(m.source("e").scale, Scale::Div(1000.0));
        assert_eq!(m.source("f").scale, Scale::None);
        assert_eq!(m.source("t").name, "t");
        assert!(m.uses("pos_err") && !m.uses("e"));
        // Exactly the written operation: 3 / 1000 is not 3 * 1e-3 in binary.
        assert_eq!(Scale::Div(1000.0).apply(3.0), 0.003);
        assert_eq!(Scale::Mul(-1.0).apply(2.5), -2.5);
    }

    #[test]
    fn bad_mappings_name_the_item() {
        for (text, needle) in [
            ("x=pos", "unknown kilc column 'x'"),
            ("r=a,r=b", "mapped twice"),
            ("r", "expected kilc=NAME"),
            ("r=pos*0", "finite non-zero"),
            ("r=*2", "name is empty"),
            ("", "is empty"),
        ] {
            let e = ColumnMap::parse_cli(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
        // A name with a slash that is not a number after it stays a name.
        assert_eq!(ColumnMap::parse_cli("r=speed m/s").unwrap().source("r").name, "speed m/s");
    }

    #[test]
    fn command_line_overrides_the_model() {
        let t: toml::Table = "r = \"pos*2\"\ne = \"err\"".parse().unwrap();
        let model = ColumnMap::from_toml(&t, "m.toml").unwrap();
        let both = model.overridden_by(&ColumnMap::parse_cli("r=ref").unwrap());
        assert_eq!(both.source("r"), Source { name: "ref".into(), scale: Scale::None, given_by: "--columns".into() });
        assert_eq!(both.source("e").name, "err");
        let bad: toml::Table = "r = 3".parse().unwrap();
        assert!(ColumnMap::from_toml(&bad, "m.toml").unwrap_err().to_string().starts_with("m.toml: data.r: expected a column name"));
    }
}
