//! The forms a search-space key may take in TOML beyond one value: `gamma`
//! (a number or bounds) and `nonlinear` (one set of columns or a list of sets).
use crate::basis::Nonlinear;
use crate::range::{Range, RangeVisitor};
use serde::Deserialize;

/// The `gamma` key of a search space: a number, or a range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GammaSpec {
    /// A known noise variance.
    Fixed(f64),
    /// Bounds on the profiled noise variance.
    Bounded(Range),
}

/// What `gamma` may be, for messages.
const GAMMA_FORMS: &str = "gamma is a number (a known noise variance, e.g. gamma = 1e-10), [min, max] or { min = ..., max = ... } (bounds on the profiled noise variance); leave it out to profile gamma freely";

struct GammaVisitor;

impl<'de> serde::de::Visitor<'de> for GammaVisitor {
    type Value = GammaSpec;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(GAMMA_FORMS)
    }
    fn visit_f64<E>(self, v: f64) -> std::result::Result<GammaSpec, E> {
        Ok(GammaSpec::Fixed(v))
    }
    fn visit_i64<E>(self, v: i64) -> std::result::Result<GammaSpec, E> {
        Ok(GammaSpec::Fixed(v as f64))
    }
    fn visit_u64<E>(self, v: u64) -> std::result::Result<GammaSpec, E> {
        Ok(GammaSpec::Fixed(v as f64))
    }
    fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<GammaSpec, E> {
        Err(E::custom(format!("\"{}\" is not a value of gamma: {GAMMA_FORMS}", crate::data::one_line(&shorten(v, 24)))))
    }
    fn visit_bool<E: serde::de::Error>(self, v: bool) -> std::result::Result<GammaSpec, E> {
        Err(E::custom(format!("{v} is not a value of gamma: {GAMMA_FORMS}")))
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, seq: A) -> std::result::Result<GammaSpec, A::Error> {
        RangeVisitor { what: "a gamma range" }.visit_seq(seq).map(GammaSpec::Bounded)
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> std::result::Result<GammaSpec, A::Error> {
        RangeVisitor { what: "a gamma range" }.visit_map(map).map(GammaSpec::Bounded)
    }
}

impl<'de> Deserialize<'de> for GammaSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        d.deserialize_any(GammaVisitor)
    }
}

/// The `nonlinear` key of a search space: the sets of nonlinear columns to
/// search (one set unless a list of lists is given).
#[derive(Debug, Clone, PartialEq)]
pub struct NonlinearSets {
    /// The sets, each in theta order; at least one.
    pub sets: Vec<Vec<Nonlinear>>,
}

impl NonlinearSets {
    /// A single set.
    pub fn one(set: Vec<Nonlinear>) -> Self {
        NonlinearSets { sets: vec![set] }
    }

    /// Every column of any set, in order of first appearance: the columns
    /// the statistics are built with (each set's are a subset).
    pub fn union(&self) -> Vec<Nonlinear> {
        let mut out: Vec<Nonlinear> = Vec::new();
        for n in self.sets.iter().flatten() {
            if !out.contains(n) {
                out.push(*n);
            }
        }
        out
    }

    /// Whether the sets are a search dimension (more than one set).
    pub fn is_choice(&self) -> bool {
        self.sets.len() > 1
    }
}

/// What the `nonlinear` key may be, for messages.
const NONLINEAR_FORMS: &str = "nonlinear is a list of column names (e.g. [\"coulomb\"]) or a list of such lists, one set each (e.g. [[\"coulomb\"], [\"coulomb\", \"velocity\"]])";

/// One column name, with the known names in the error.
fn nonlinear_name<E: serde::de::Error>(name: &str) -> std::result::Result<Nonlinear, E> {
    use serde::de::IntoDeserializer;
    Nonlinear::deserialize(name.into_deserializer()).map_err(|_: E| {
        E::custom(format!(
            "unknown nonlinear column '{}' (known: coulomb, velocity, acceleration, jerk, snap)",
            crate::data::one_line(&shorten(name, 24))
        ))
    })
}

/// An entry of the `nonlinear` list: a name (one set) or a list of names (a set).
enum NonlinearEntry {
    Name(Nonlinear),
    Set(Vec<Nonlinear>),
}

struct NonlinearEntryVisitor;

impl<'de> serde::de::Visitor<'de> for NonlinearEntryVisitor {
    type Value = NonlinearEntry;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(NONLINEAR_FORMS)
    }
    fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<NonlinearEntry, E> {
        nonlinear_name(v).map(NonlinearEntry::Name)
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<NonlinearEntry, A::Error> {
        let mut set = Vec::new();
        while let Some(name) = seq.next_element::<String>()? {
            set.push(nonlinear_name(&name)?);
        }
        Ok(NonlinearEntry::Set(set))
    }
}

impl<'de> Deserialize<'de> for NonlinearEntry {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        d.deserialize_any(NonlinearEntryVisitor)
    }
}

struct NonlinearSetsVisitor;

impl<'de> serde::de::Visitor<'de> for NonlinearSetsVisitor {
    type Value = NonlinearSets;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(NONLINEAR_FORMS)
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<NonlinearSets, A::Error> {
        let (mut names, mut sets) = (Vec::new(), Vec::new());
        while let Some(entry) = seq.next_element::<NonlinearEntry>()? {
            match entry {
                NonlinearEntry::Name(n) => names.push(n),
                NonlinearEntry::Set(s) => sets.push(s),
            }
        }
        match (names.is_empty(), sets.is_empty()) {
            (_, true) => Ok(NonlinearSets::one(names)),
            (true, false) => Ok(NonlinearSets { sets }),
            (false, false) => Err(serde::de::Error::custom(format!("mixes names and lists: {NONLINEAR_FORMS}"))),
        }
    }
}

impl<'de> Deserialize<'de> for NonlinearSets {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        d.deserialize_seq(NonlinearSetsVisitor)
    }
}

/// At most `n` characters of `text`, with `...` when cut.
fn shorten(text: &str, n: usize) -> String {
    if text.chars().count() <= n {
        text.to_string()
    } else {
        format!("{}...", text.chars().take(n).collect::<String>())
    }
}
