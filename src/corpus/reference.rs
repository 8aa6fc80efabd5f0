//! References of the corpus: back-and-forth point-to-point moves with rests,
//! each move a cubic, quintic or jerk-limited profile.
//!
//! Sampling follows [`crate::reference`]: sample 0 is the start position, a
//! move of `n` intervals from `x0` gives `x0 + D p(k/n)` at its `k`-th sample
//! (`k = 1..=n`), and the record ends with a rest.
use super::draw::Draw;
use crate::reference::Profile;

/// The shape of the moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// `3x^2 - 2x^3`.
    Cubic,
    /// `10x^3 - 15x^4 + 6x^5`.
    Quintic,
    /// Piecewise-constant jerk (seven phases): acceleration phases of `accel`
    /// of the move time each, their ramps `ramp` of an acceleration phase.
    JerkLimited {
        /// Fraction of the move time spent accelerating (and as much decelerating), in (0, 1/2].
        accel: f64,
        /// Fraction of an acceleration phase spent ramping the acceleration up (and as much down), in (0, 1/2].
        ramp: f64,
    },
}

impl Shape {
    /// Short name for tables.
    pub fn name(&self) -> String {
        match self {
            Shape::Cubic => "cubic".into(),
            Shape::Quintic => "quintic".into(),
            Shape::JerkLimited { accel, ramp } => format!("jerk-limited (accel {accel:.2}, ramp {ramp:.2})"),
        }
    }

    /// The normalised profile `p(x)`: 0 at 0, exactly 1 at 1.
    pub fn eval(&self, x: f64) -> f64 {
        match *self {
            Shape::Cubic => Profile::Cubic.eval(x),
            Shape::Quintic => Profile::Quintic.eval(x),
            Shape::JerkLimited { accel, ramp } => {
                if x >= 1.0 {
                    1.0
                } else {
                    jerk_position(accel, ramp, x) / jerk_position(accel, ramp, 1.0)
                }
            }
        }
    }
}

/// Position at `x` of the seven-phase unit-jerk profile (exact piecewise integration).
fn jerk_position(accel: f64, ramp: f64, x: f64) -> f64 {
    let tj = ramp * accel;
    // (end time, jerk) of each phase.
    let phases = [(tj, 1.0), (accel - tj, 0.0), (accel, -1.0), (1.0 - accel, 0.0), (1.0 - accel + tj, -1.0), (1.0 - tj, 0.0), (1.0, 1.0)];
    let (mut t, mut p, mut v, mut a) = (0.0, 0.0, 0.0, 0.0);
    for (end, j) in phases {
        let h = (end.min(x) - t).max(0.0);
        p += v * h + a * h * h / 2.0 + j * h * h * h / 6.0;
        v += a * h + j * h * h / 2.0;
        a += j * h;
        t = end;
        if end >= x {
            break;
        }
    }
    p
}

/// A drawn reference layout.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceSpec {
    /// Move shape.
    pub shape: Shape,
    /// Move distance [m] (forward, then back).
    pub distance: f64,
    /// Back-and-forth pairs of moves (1 or 2).
    pub pairs: usize,
    /// Fraction of the record at rest.
    pub rest: f64,
}

impl ReferenceSpec {
    /// Draw: shape uniform over the three, distance log-uniform 0.01..0.3 m,
    /// 1 or 2 pairs, rest fraction 0.3..0.6; jerk-limited `accel` 0.2..0.5, `ramp` 0.1..0.5.
    pub fn draw(d: &mut Draw) -> ReferenceSpec {
        let shape = match d.index(3) {
            0 => Shape::Cubic,
            1 => Shape::Quintic,
            _ => Shape::JerkLimited { accel: d.between(0.2, 0.5), ramp: d.between(0.1, 0.5) },
        };
        ReferenceSpec { shape, distance: d.log_uniform(0.01, 0.3), pairs: 1 + d.index(2), rest: d.between(0.3, 0.6) }
    }

    /// The reference of `n` samples: rests of equal length (the last takes the remainder) between `2 pairs` moves.
    pub fn build(&self, n: usize) -> Vec<f64> {
        let moves = 2 * self.pairs;
        let move_len = (((1.0 - self.rest) * n as f64) / moves as f64).floor().max(1.0) as usize;
        let rest_len = (n - 1).saturating_sub(moves * move_len) / (moves + 1);
        let mut x = vec![0.0];
        for k in 0..moves {
            let x0 = *x.last().unwrap_or(&0.0);
            x.extend(std::iter::repeat_n(x0, rest_len));
            let dist = if k % 2 == 0 { self.distance } else { -self.distance };
            x.extend((1..=move_len).map(|i| x0 + dist * self.shape.eval(i as f64 / move_len as f64)));
        }
        let last = *x.last().unwrap_or(&0.0);
        x.resize(n, last);
        x
    }
}
