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
//!
//! A closed loop may instead be *measured*: impulse responses of `SP` (and
//! optionally `S`) from `k = 0`, zero beyond their length (a model file's
//! `[closed_loop]`, see [`crate::model::LoopModel`]). Then `J u` is the
//! convolution with `h_SP`, the loop has no known poles, and it is taken as
//! stable (a finite impulse response is).
use crate::error::{KilcError, Result};
use crate::model::tf::fmt_c;
use crate::model::{StateSpace, TransferFunction};
use faer::{c64, Mat};
use rayon::prelude::*;

/// Closed loop realised in state space (no expanded closed-loop polynomial), or
/// given by measured impulse responses.
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    sp: StateSpace,
    s: StateSpace,
    measured: Option<MeasuredResponse>,
}

/// Measured impulse responses of a closed loop (samples `k = 0, 1, ...`; zero beyond).
#[derive(Debug, Clone, PartialEq)]
pub struct MeasuredResponse {
    /// Impulse response of `SP` (at least one sample, finite, not all zero).
    pub sp: Vec<f64>,
    /// Impulse response of `S`, when given.
    pub s: Option<Vec<f64>>,
}

/// `y = h * u` truncated to `u.len()` samples (zero initial conditions).
pub fn convolve(h: &[f64], u: &[f64]) -> Vec<f64> {
    let n = u.len();
    let mut y = vec![0.0; n];
    for (t, yt) in y.iter_mut().enumerate() {
        let kmax = t.min(h.len().saturating_sub(1));
        let mut acc = 0.0;
        for (k, hk) in h.iter().enumerate().take(kmax + 1) {
            acc += hk * u[t - k];
        }
        *yt = acc;
    }
    y
}

fn padded(h: &[f64], n: usize) -> Vec<f64> {
    (0..n).map(|k| h.get(k).copied().unwrap_or(0.0)).collect()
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
        Ok(ClosedLoop { sp, s, measured: None })
    }

    /// A closed loop given by measured impulse responses of `SP` and optionally `S`.
    /// Errors (locations `sp`, `s`) for an empty response, a non-finite sample, or
    /// an `SP` response that is identically zero.
    pub fn from_impulse_responses(sp: Vec<f64>, s: Option<Vec<f64>>) -> Result<ClosedLoop> {
        let check = |h: &[f64], name: &str| -> Result<()> {
            if h.is_empty() {
                return Err(KilcError::input(name, "impulse response has length zero"));
            }
            if let Some(k) = h.iter().position(|v| !v.is_finite()) {
                return Err(KilcError::input(name, format!("impulse response sample k = {k} is {} (not finite)", h[k])));
            }
            Ok(())
        };
        check(&sp, "sp")?;
        if sp.iter().all(|&v| v == 0.0) {
            return Err(KilcError::input("sp", "impulse response of SP is identically zero: there is nothing to learn"));
        }
        if let Some(hs) = &s {
            check(hs, "s")?;
        }
        let zero = StateSpace::gain(0.0);
        Ok(ClosedLoop { sp: zero.clone(), s: zero, measured: Some(MeasuredResponse { sp, s }) })
    }

    /// The measured impulse responses, for a loop given by them (`None` for P and C).
    pub fn measured(&self) -> Option<&MeasuredResponse> {
        self.measured.as_ref()
    }

    /// Realisation of `SP` (input: feedforward at the plant input, output: plant output).
    ///
    /// # Panics
    /// For a measured loop ([`ClosedLoop::measured`] is `Some`), which has no
    /// realisation; use [`ClosedLoop::try_sp_state_space`] where that can happen.
    pub fn sp_state_space(&self) -> &StateSpace {
        match self.try_sp_state_space() {
            Some(ss) => ss,
            None => panic!("a measured closed loop has no state-space realisation"),
        }
    }

    /// Realisation of `SP`, or `None` for a measured loop.
    pub fn try_sp_state_space(&self) -> Option<&StateSpace> {
        self.measured.is_none().then_some(&self.sp)
    }

    /// Realisation of `S` (input: reference, output: error); same state matrix as `SP`.
    ///
    /// # Panics
    /// For a measured loop (see [`ClosedLoop::sp_state_space`]).
    pub fn s_state_space(&self) -> &StateSpace {
        assert!(self.measured.is_none(), "a measured closed loop has no state-space realisation");
        &self.s
    }

    /// Closed-loop poles (eigenvalues of the closed-loop state matrix); none for a measured loop.
    pub fn poles(&self) -> Vec<c64> {
        if self.measured.is_some() {
            return Vec::new();
        }
        self.sp.eigenvalues()
    }

    /// True when every pole lies strictly inside the unit circle (a measured,
    /// finite impulse response is stable).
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
        match &self.measured {
            Some(m) => padded(&m.sp, n),
            None => self.sp.filter(&unit_sample(n)),
        }
    }

    /// Impulse response of S.
    ///
    /// # Panics
    /// For a measured loop without a response of `S`; see [`ClosedLoop::try_impulse_s`].
    pub fn impulse_s(&self, n: usize) -> Vec<f64> {
        match self.try_impulse_s(n) {
            Some(h) => h,
            None => panic!("the measured closed loop has no impulse response of S"),
        }
    }

    /// Impulse response of S, or `None` for a measured loop that does not give it.
    pub fn try_impulse_s(&self, n: usize) -> Option<Vec<f64>> {
        match &self.measured {
            Some(m) => m.s.as_ref().map(|h| padded(h, n)),
            None => Some(self.s.filter(&unit_sample(n))),
        }
    }

    /// `J u`: response of SP to `u` from rest, by filtering (by convolution for a
    /// measured loop).
    pub fn apply_sp(&self, u: &[f64]) -> Vec<f64> {
        match &self.measured {
            Some(m) => convolve(&m.sp, u),
            None => self.sp.filter(u),
        }
    }

    /// `J u` for many columns at once, in parallel (rayon).
    pub fn apply_sp_columns(&self, cols: &[Vec<f64>]) -> Vec<Vec<f64>> {
        cols.par_iter().map(|c| self.apply_sp(c)).collect()
    }

    /// `S r`: response of S to `r` from rest.
    ///
    /// # Panics
    /// For a measured loop without a response of `S`; see [`ClosedLoop::try_apply_s`].
    pub fn apply_s(&self, r: &[f64]) -> Vec<f64> {
        match self.try_apply_s(r) {
            Some(y) => y,
            None => panic!("the measured closed loop has no impulse response of S"),
        }
    }

    /// `S r`, or `None` for a measured loop that does not give the response of S.
    pub fn try_apply_s(&self, r: &[f64]) -> Option<Vec<f64>> {
        match &self.measured {
            Some(m) => m.s.as_ref().map(|h| convolve(h, r)),
            None => Some(self.s.filter(r)),
        }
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
