//! Point-to-point references from polynomial profiles.
use crate::error::Result;

/// Normalised motion profile `p(x)`, `x in [0, 1]`, `p(0) = 0`, `p(1) = 1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// `3x^2 - 2x^3`.
    Cubic,
    /// `10x^3 - 15x^4 + 6x^5`.
    Quintic,
}

/// One piece of a reference.
#[derive(Debug, Clone, PartialEq)]
pub enum Segment {
    /// Hold the current position.
    Rest { duration: f64 },
    /// Move by `distance` metres in `duration` seconds with `profile`.
    Move {
        distance: f64,
        duration: f64,
        profile: Profile,
    },
}

/// Sample the segments at `ts`, starting at position 0. End points are sample-exact.
pub fn build(_segments: &[Segment], _ts: f64) -> Result<Vec<f64>> {
    todo!()
}
