//! A closed range `[min, max]` as the search space and the families' search
//! options write it, with its TOML forms and messages. Depends only on the
//! error type and the text helpers.
use crate::error::{KilcError, Result};
use serde::Deserialize;

/// A closed range `[min, max]`: in TOML exactly two numbers `[min, max]` or a
/// table `{ min = ..., max = ... }`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// Lower end.
    pub min: f64,
    /// Upper end.
    pub max: f64,
}

impl Range {
    /// A range `[min, max]`.
    pub const fn new(min: f64, max: f64) -> Self {
        Range { min, max }
    }
    /// Check that the range is valid and lies in `(lo, hi)` (`open`) or `[lo, hi]`; errors name `field`.
    pub(crate) fn check(&self, field: &str, lo: f64, hi: f64, open: bool) -> Result<()> {
        let inside = |v: f64| if open { v > lo && v < hi } else { v >= lo && v <= hi };
        if !(self.min.is_finite() && self.max.is_finite()) || self.min > self.max {
            return Err(KilcError::input(field, format!("empty or invalid range [{}, {}]", self.min, self.max)));
        }
        if !inside(self.min) || !inside(self.max) {
            let (a, b) = if open { ("(", ")") } else { ("[", "]") };
            return Err(KilcError::input(field, format!("range [{}, {}] must lie in {a}{lo}, {hi}{b}", self.min, self.max)));
        }
        Ok(())
    }
}

/// What a range may be, for messages.
const RANGE_FORMS: &str = "exactly two numbers [min, max] or a table { min = ..., max = ... }";

/// A number of a range (TOML integers are accepted).
struct Number;

impl<'de> serde::de::DeserializeSeed<'de> for Number {
    type Value = f64;
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> std::result::Result<f64, D::Error> {
        d.deserialize_any(NumberVisitor)
    }
}

struct NumberVisitor;

impl serde::de::Visitor<'_> for NumberVisitor {
    type Value = f64;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a number")
    }
    fn visit_f64<E>(self, v: f64) -> std::result::Result<f64, E> {
        Ok(v)
    }
    fn visit_i64<E>(self, v: i64) -> std::result::Result<f64, E> {
        Ok(v as f64)
    }
    fn visit_u64<E>(self, v: u64) -> std::result::Result<f64, E> {
        Ok(v as f64)
    }
}

/// Visits a range; `what` names the value in messages (`a range`, `gamma`).
pub(crate) struct RangeVisitor {
    /// The value in messages.
    pub(crate) what: &'static str,
}

impl<'de> serde::de::Visitor<'de> for RangeVisitor {
    type Value = Range;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "{}", RANGE_FORMS)
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<Range, A::Error> {
        use serde::de::Error;
        let mut v = Vec::new();
        while let Some(x) = seq.next_element_seed(Number)? {
            v.push(x);
            if v.len() > 2 {
                break;
            }
        }
        match v[..] {
            [min, max] => Ok(Range { min, max }),
            _ => Err(A::Error::custom(format!(
                "{} is {RANGE_FORMS}; got {} {}",
                self.what,
                if v.len() > 2 { "more than two".to_string() } else { v.len().to_string() },
                if v.len() == 1 { "number" } else { "numbers" }
            ))),
        }
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> std::result::Result<Range, A::Error> {
        use serde::de::Error;
        let (mut min, mut max) = (None, None);
        while let Some(key) = map.next_key::<String>()? {
            match key.as_str() {
                "min" => min = Some(map.next_value_seed(Number)?),
                "max" => max = Some(map.next_value_seed(Number)?),
                other => {
                    return Err(A::Error::custom(format!(
                        "unknown key '{}' in {} (a range has only min and max)",
                        crate::text::one_line(other),
                        self.what
                    )))
                }
            }
        }
        match (min, max) {
            (Some(min), Some(max)) => Ok(Range { min, max }),
            (None, _) => Err(A::Error::missing_field("min")),
            (_, None) => Err(A::Error::missing_field("max")),
        }
    }
}

impl<'de> Deserialize<'de> for Range {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        d.deserialize_any(RangeVisitor { what: "a range" })
    }
}
