//! Point-to-point references from polynomial profiles.
//!
//! Sampling convention: sample `t` is the position at time `t * ts`,
//! `t = 0 .. N-1`, starting at position 0 (sample 0 is the initial position).
//! Each segment spans `n = round(duration / ts)` sample intervals and the
//! record has `N = sum n` samples. A move that starts at sample `s` with
//! position `x0` gives `x0 + distance * p(k / n)` at sample `s + k`,
//! `k = 1..=n`, so its end point is sample-exact (`p(1) = 1` exactly). The
//! instant `N * ts` that closes the last segment is not part of the record,
//! so a reference must end with a rest (the printer list
//! `0.1 rest, 0.4 move, 0.2 rest, 0.4 move, 0.1 rest` at 1 ms gives N = 1200).
use crate::error::{KilcError, Result};

/// Normalised motion profile `p(x)`, `x in [0, 1]`, `p(0) = 0`, `p(1) = 1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// `3x^2 - 2x^3`.
    Cubic,
    /// `10x^3 - 15x^4 + 6x^5`.
    Quintic,
}

impl Profile {
    /// The profile value `p(x)`; exactly 0 at `x = 0` and exactly 1 at `x = 1`.
    pub fn eval(self, x: f64) -> f64 {
        match self {
            // Horner forms; at x = 1 every step is exact.
            Profile::Cubic => x * x * (3.0 - 2.0 * x),
            Profile::Quintic => x * x * x * (10.0 + x * (-15.0 + 6.0 * x)),
        }
    }
}

/// One piece of a reference. In TOML: `{kind = "rest", duration = 0.1}` or
/// `{kind = "move", distance = 0.3, duration = 0.4, profile = "cubic"}`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Segment {
    /// Hold the current position.
    Rest {
        /// Duration in seconds (a multiple of the sample time).
        duration: f64,
    },
    /// Move by `distance` metres in `duration` seconds with `profile`.
    Move {
        /// Signed distance in metres.
        distance: f64,
        /// Duration in seconds (a positive multiple of the sample time).
        duration: f64,
        /// Normalised profile of the move.
        profile: Profile,
    },
}

impl Segment {
    fn duration(&self) -> f64 {
        match self {
            Segment::Rest { duration } | Segment::Move { duration, .. } => *duration,
        }
    }
}

/// Number of sample intervals of a duration: `round(duration / ts)`, checked.
fn intervals(duration: f64, ts: f64, index: usize) -> Result<usize> {
    let loc = format!("segments[{index}].duration");
    if !duration.is_finite() || duration < 0.0 {
        return Err(KilcError::input(loc, format!("duration {duration} must be finite and non-negative")));
    }
    let q = duration / ts;
    let n = q.round();
    if (q - n).abs() > 1e-9 * n.max(1.0) {
        return Err(KilcError::input(loc, format!("duration {duration} s is not a multiple of the sample time {ts} s")));
    }
    Ok(n as usize)
}

/// Number of samples `N` that [`build`] returns: the sum of `round(duration / ts)`.
pub fn total_samples(segments: &[Segment], ts: f64) -> Result<usize> {
    if !ts.is_finite() || ts <= 0.0 {
        return Err(KilcError::input("sample_time", format!("sample time {ts} must be finite and positive")));
    }
    let mut total = 0usize;
    for (i, s) in segments.iter().enumerate() {
        total += intervals(s.duration(), ts, i)?;
    }
    Ok(total)
}

/// Sample the segments at `ts`, starting at position 0. End points are sample-exact.
/// Returns exactly [`total_samples`] samples (see the module docs for the convention).
pub fn build(segments: &[Segment], ts: f64) -> Result<Vec<f64>> {
    let total = total_samples(segments, ts)?;
    if total == 0 {
        return Err(KilcError::input("segments", "the reference has no samples"));
    }
    let mut x = vec![0.0];
    let mut last_is_move = false;
    for (i, s) in segments.iter().enumerate() {
        let n = intervals(s.duration(), ts, i)?;
        let x0 = *x.last().unwrap_or(&0.0);
        match *s {
            Segment::Rest { .. } => {
                x.extend(std::iter::repeat_n(x0, n));
                if n > 0 {
                    last_is_move = false;
                }
            }
            Segment::Move { distance, profile, .. } => {
                if !distance.is_finite() {
                    return Err(KilcError::input(format!("segments[{i}].distance"), "distance must be finite"));
                }
                if n == 0 {
                    return Err(KilcError::input(format!("segments[{i}].duration"), "a move needs a positive duration"));
                }
                x.extend((1..=n).map(|k| x0 + distance * profile.eval(k as f64 / n as f64)));
                last_is_move = true;
            }
        }
    }
    if last_is_move {
        return Err(KilcError::input(
            "segments",
            "the reference ends with a move whose end point falls one sample past the record; add a rest",
        ));
    }
    x.truncate(total);
    Ok(x)
}
