//! Feedforward basis `Psi(r)`: non-causal FIR columns and nonlinear columns.
//!
//! Column order (the theta order everywhere): FIR taps `tau = -n_ac..=n_c`,
//! then the nonlinear columns in the order the configuration lists them.

internal! { mod derivative; }

use crate::error::{KilcError, Result};
use serde::{Deserialize, Serialize};

/// Extent of the FIR block: taps `tau = -n_ac..=n_c`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FirLayout {
    /// Number of anti-causal (look-ahead) taps, `tau = -n_ac..=-1`.
    pub n_ac: usize,
    /// Largest causal tap, `tau = 0..=n_c`.
    pub n_c: usize,
}

impl FirLayout {
    /// Number of taps `n_ac + 1 + n_c`; zero when there is no FIR block.
    pub fn n_taps(&self) -> usize {
        self.n_ac + 1 + self.n_c
    }
    /// Column index of tap `tau`.
    pub fn index(&self, tau: i64) -> usize {
        (tau + self.n_ac as i64) as usize
    }
}

/// A nonlinear feedforward column, a function of the reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Nonlinear {
    /// `sign(r')` with `sign(0) = 0` (Coulomb friction).
    Coulomb,
    /// `r'` (viscous friction).
    Velocity,
    /// `r''` (mass).
    Acceleration,
    /// `r'''`.
    Jerk,
    /// `r''''`.
    Snap,
}

impl Nonlinear {
    /// The name used in JSON and CSV headers.
    pub fn name(&self) -> &'static str {
        match self {
            Nonlinear::Coulomb => "coulomb",
            Nonlinear::Velocity => "velocity",
            Nonlinear::Acceleration => "acceleration",
            Nonlinear::Jerk => "jerk",
            Nonlinear::Snap => "snap",
        }
    }

    /// The column for reference `r` sampled at `ts`.
    pub fn column(&self, r: &[f64], ts: f64) -> Vec<f64> {
        use derivative::{central_first, second};
        match self {
            Nonlinear::Coulomb => central_first(r, ts).iter().map(|&v| sign(v)).collect(),
            Nonlinear::Velocity => central_first(r, ts),
            Nonlinear::Acceleration => second(r, ts),
            Nonlinear::Jerk => central_first(&second(r, ts), ts),
            Nonlinear::Snap => central_first(&central_first(&second(r, ts), ts), ts),
        }
    }
}

/// `sign(x)` with `sign(0) = 0`.
pub fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The structure of `Psi`: an optional FIR block and nonlinear columns.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Basis {
    /// FIR taps, if any.
    pub fir: Option<FirLayout>,
    /// Nonlinear columns in theta order.
    pub nonlinear: Vec<Nonlinear>,
}

impl Basis {
    /// Number of FIR taps (0 without a FIR block).
    pub fn n_fir(&self) -> usize {
        self.fir.map_or(0, |l| l.n_taps())
    }

    /// Number of parameters `n_theta`.
    pub fn n_theta(&self) -> usize {
        self.n_fir() + self.nonlinear.len()
    }

    /// Check the structure against a record of `n` samples (`n_ac + n_c < n`).
    pub fn check_length(&self, n: usize, location: &str) -> Result<()> {
        if let Some(l) = self.fir {
            if l.n_ac + l.n_c >= n {
                return Err(KilcError::input(
                    location,
                    format!("n_ac + n_c = {} must be smaller than the record length N = {n}", l.n_ac + l.n_c),
                ));
            }
        }
        if n < 3 && !self.nonlinear.is_empty() {
            return Err(KilcError::input(location, format!("record of {n} samples is too short for derivatives")));
        }
        Ok(())
    }

    /// Names of the parameters in theta order (`tau=-3`, ..., `coulomb`).
    pub fn parameter_names(&self) -> Vec<String> {
        let mut names = Vec::with_capacity(self.n_theta());
        if let Some(l) = self.fir {
            for tau in -(l.n_ac as i64)..=(l.n_c as i64) {
                names.push(format!("tau={tau}"));
            }
        }
        names.extend(self.nonlinear.iter().map(|n| n.name().to_string()));
        names
    }

    /// The columns of `Psi(r)` (each of length `r.len()`), in theta order.
    pub fn columns(&self, r: &[f64], ts: f64) -> Vec<Vec<f64>> {
        let n = r.len();
        let mut cols = Vec::with_capacity(self.n_theta());
        if let Some(l) = self.fir {
            for tau in -(l.n_ac as i64)..=(l.n_c as i64) {
                cols.push(shifted(r, tau, n));
            }
        }
        for nl in &self.nonlinear {
            cols.push(nl.column(r, ts));
        }
        cols
    }

    /// `f = Psi(r) theta`, without forming `Psi`.
    pub fn apply(&self, r: &[f64], ts: f64, theta: &[f64]) -> Vec<f64> {
        assert_eq!(theta.len(), self.n_theta(), "theta length must equal n_theta");
        let n = r.len();
        let mut f = vec![0.0; n];
        let mut k = 0;
        if let Some(l) = self.fir {
            for tau in -(l.n_ac as i64)..=(l.n_c as i64) {
                let th = theta[k];
                k += 1;
                if th == 0.0 {
                    continue;
                }
                for (t, ft) in f.iter_mut().enumerate() {
                    let s = t as i64 - tau;
                    if s >= 0 && (s as usize) < n {
                        *ft += th * r[s as usize];
                    }
                }
            }
        }
        for nl in &self.nonlinear {
            let th = theta[k];
            k += 1;
            for (ft, c) in f.iter_mut().zip(nl.column(r, ts)) {
                *ft += th * c;
            }
        }
        f
    }
}

/// `r(t - tau)` for `t = 0..n`, zero outside `0..r.len()`.
pub fn shifted(r: &[f64], tau: i64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|t| {
            let s = t as i64 - tau;
            if s >= 0 && (s as usize) < r.len() {
                r[s as usize]
            } else {
                0.0
            }
        })
        .collect()
}
