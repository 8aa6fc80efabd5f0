//! The closed loop of plant P and controller C: `S = 1/(1+PC)` and `J = SP`.
//!
//! With `P = (Ap, Bp, Cp, Dp)`, `C = (Ac, Bc, Cc, Dc)`, `e = r - y`,
//! `u = C e + f` and `k = 1/(1 + Dp Dc)`, the loop state `x = [xp; xc]` obeys
//!
//! ```text
//! A  = [[Ap - k Dc Bp Cp,  k Bp Cc], [-k Bc Cp,  Ac - k Dp Bc Cc]]
//! SP : B = [k Bp; -k Dp Bc],     C = [k Cp,  k Dp Cc],   D = k Dp   (f -> y)
//! S  : B = [k Dc Bp; k Bc],      C = -[k Cp, k Dp Cc],   D = k      (r -> e)
//! ```
//!
//! so the closed loop never goes through the expanded polynomial `1 + PC`.
use crate::error::{KilcError, Result};
use crate::model::tf::fmt_c;
use crate::model::{StateSpace, TransferFunction};
use faer::{c64, Mat};
use rayon::prelude::*;

/// Closed loop realised in state space (no expanded closed-loop polynomial).
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    sp: StateSpace,
    s: StateSpace,
}

impl ClosedLoop {
    /// Interconnect realisations of `plant` and `controller`. Errors when the loop is
    /// ill-posed (`1 + P(inf) C(inf) = 0`).
    pub fn new(plant: &TransferFunction, controller: &TransferFunction) -> Result<ClosedLoop> {
        let p = plant.state_space();
        let c = controller.state_space();
        let den = 1.0 + p.d * c.d;
        if den == 0.0 || !den.is_finite() {
            return Err(KilcError::input("", format!("ill-posed loop: 1 + P(inf) C(inf) = 1 + {} * {} = 0", p.d, c.d)));
        }
        let k = 1.0 / den;
        let (np, nc) = (p.n, c.n);
        let n = np + nc;
        let mut a = vec![0.0; n * n];
        for i in 0..np {
            for j in 0..np {
                a[i * n + j] = p.a[i * np + j] - k * c.d * p.b[i] * p.c[j];
            }
            for j in 0..nc {
                a[i * n + np + j] = k * p.b[i] * c.c[j];
            }
        }
        for i in 0..nc {
            let row = (np + i) * n;
            for j in 0..np {
                a[row + j] = -k * c.b[i] * p.c[j];
            }
            for j in 0..nc {
                a[row + np + j] = c.a[i * nc + j] - k * p.d * c.b[i] * c.c[j];
            }
        }
        let mut cy: Vec<f64> = p.c.iter().map(|x| k * x).collect();
        cy.extend(c.c.iter().map(|x| k * p.d * x));
        let mut bf: Vec<f64> = p.b.iter().map(|x| k * x).collect();
        bf.extend(c.b.iter().map(|x| -k * p.d * x));
        let mut br: Vec<f64> = p.b.iter().map(|x| k * c.d * x).collect();
        br.extend(c.b.iter().map(|x| k * x));
        let sp = StateSpace { n, a: a.clone(), b: bf, c: cy.clone(), d: k * p.d };
        let s = StateSpace { n, a, b: br, c: cy.iter().map(|x| -x).collect(), d: k };
        Ok(ClosedLoop { sp, s })
    }

    /// Realisation of `SP` (input: feedforward at the plant input, output: plant output).
    pub fn sp_state_space(&self) -> &StateSpace {
        &self.sp
    }

    /// Realisation of `S` (input: reference, output: error); same state matrix as `SP`.
    pub fn s_state_space(&self) -> &StateSpace {
        &self.s
    }

    /// Closed-loop poles (eigenvalues of the closed-loop state matrix).
    pub fn poles(&self) -> Vec<c64> {
        self.sp.eigenvalues()
    }

    /// True when every pole lies strictly inside the unit circle.
    pub fn is_stable(&self) -> bool {
        self.poles().iter().all(|p| p.norm() < 1.0)
    }

    /// Error [`crate::KilcError::Unstable`] naming `origin` unless stable.
    pub fn ensure_stable(&self, origin: &str) -> Result<()> {
        let poles = self.poles();
        let count = poles.iter().filter(|p| p.norm().is_nan() || p.norm() >= 1.0).count();
        if count == 0 {
            return Ok(());
        }
        let worst = poles
            .iter()
            .copied()
            .max_by(|a, b| {
                let (ma, mb) = (a.norm(), b.norm());
                // NaN (solver failure) counts as the worst.
                ma.is_nan().cmp(&mb.is_nan()).then(ma.total_cmp(&mb))
            })
            .unwrap_or(c64::new(f64::NAN, f64::NAN));
        Err(KilcError::Unstable { origin: origin.to_string(), worst: fmt_c(worst), modulus: worst.norm(), count, total: poles.len() })
    }

    /// Impulse response h(0..n-1) of SP (unit sample at t = 0, not divided by Ts).
    pub fn impulse_sp(&self, n: usize) -> Vec<f64> {
        self.sp.filter(&unit_sample(n))
    }

    /// Impulse response of S.
    pub fn impulse_s(&self, n: usize) -> Vec<f64> {
        self.s.filter(&unit_sample(n))
    }

    /// `J u`: response of SP to `u` from rest, by filtering.
    pub fn apply_sp(&self, u: &[f64]) -> Vec<f64> {
        self.sp.filter(u)
    }

    /// `J u` for many columns at once, in parallel (rayon).
    pub fn apply_sp_columns(&self, cols: &[Vec<f64>]) -> Vec<Vec<f64>> {
        cols.par_iter().map(|c| self.sp.filter(c)).collect()
    }

    /// `S r`: response of S to `r` from rest.
    pub fn apply_s(&self, r: &[f64]) -> Vec<f64> {
        self.s.filter(r)
    }

    /// Dense lower-triangular Toeplitz J (n x n), for small n and tests only.
    pub fn dense_sp(&self, n: usize) -> Mat<f64> {
        let h = self.impulse_sp(n);
        Mat::from_fn(n, n, |i, j| if i >= j { h[i - j] } else { 0.0 })
    }
}

fn unit_sample(n: usize) -> Vec<f64> {
    let mut u = vec![0.0; n];
    if let Some(u0) = u.first_mut() {
        *u0 = 1.0;
    }
    u
}
