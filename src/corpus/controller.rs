//! The controller design rule of the corpus: an integrator, a lead (or lag)
//! section and a second-order low-pass, designed in discrete time for a
//! crossover frequency and a phase margin (`experiments/corpus/README.md`).
//!
//! For a crossover `fc` the controller is
//! `C(z) = k (z - e^(-wi Ts))/(z - 1) * (z - e^(-wc Ts/sqrt(a)))/(z - e^(-wc Ts sqrt(a))) * LP(z)`,
//! `wi = wc / n_i`, `LP` the zero-order-hold-matched poles of a low-pass at
//! `n_lp wc` (damping 0.7, unit DC gain). The lead ratio `a` in `[1/50, 50]`
//! is found by bisection so that the discrete loop's phase margin at `fc` is
//! the target; `k` makes `|L(e^(j wc Ts))| = 1`. A design is accepted when the
//! closed loop is stable (its poles), `|L| > 1` below `fc` and `|L| < 1` above
//! it on a grid (so `fc` is the only crossover), and `max |S| <= 3`.
//! Otherwise `fc` is lowered by a factor 0.8, at most 25 times.
use super::draw::Draw;
use crate::model::{ClosedLoop, TransferFunction};
use faer::c64;
use std::f64::consts::PI;

/// A factored discrete transfer function `gain prod(z - z_i) / prod(z - p_i)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Zpk {
    /// Zeros (conjugate pairs exact).
    pub zeros: Vec<c64>,
    /// Poles (conjugate pairs exact).
    pub poles: Vec<c64>,
    /// Gain.
    pub gain: f64,
}

impl Zpk {
    /// The value at `z`.
    pub fn at(&self, z: c64) -> c64 {
        let mut v = c64::new(self.gain, 0.0);
        for q in &self.zeros {
            v *= z - q;
        }
        for p in &self.poles {
            v /= z - p;
        }
        v
    }

    /// The frequency response at `w` [rad/s] for sample time `ts`.
    pub fn freq(&self, w: f64, ts: f64) -> c64 {
        self.at(c64::new((w * ts).cos(), (w * ts).sin()))
    }

    /// As a [`TransferFunction`] (errors for unpaired complex values or improperness).
    pub fn transfer_function(&self) -> crate::error::Result<TransferFunction> {
        TransferFunction::from_zpk(self.zeros.clone(), self.poles.clone(), self.gain)
    }
}

/// The outcome of the design rule.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    /// The controller.
    pub controller: Zpk,
    /// The crossover designed for [Hz] (the only frequency with `|L| = 1`).
    pub fc_hz: f64,
    /// The phase margin designed for [deg].
    pub pm_deg: f64,
    /// Lead ratio (`< 1`: a lag).
    pub lead: f64,
    /// `wc / wi`.
    pub n_i: f64,
    /// `w_lp / wc` (after the cap at 0.35 of the sampling frequency).
    pub n_lp: f64,
    /// The first crossover tried [Hz] (before lowering).
    pub fc_first_hz: f64,
    /// Times `fc` was lowered by 0.8.
    pub lowered: usize,
    /// `max |S|` on the check grid.
    pub max_s: f64,
}

/// Draws of the design: target crossover, margin and the section ratios.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesignDraw {
    /// Wished crossover [Hz] before the limits.
    pub f_wish: f64,
    /// Target phase margin [deg].
    pub pm_deg: f64,
    /// `wc / wi`.
    pub n_i: f64,
    /// `w_lp / wc`.
    pub n_lp: f64,
    /// Crossover over the first resonance (and over right-half-plane zeros) at most this.
    pub mode_ratio: f64,
}

impl DesignDraw {
    /// Draw: `f_wish` log-uniform 2..300 Hz, margin 30..50 deg, `n_i` 4..8, `n_lp` 5..10, mode ratio 1/5..1/3.
    pub fn draw(d: &mut Draw) -> DesignDraw {
        DesignDraw {
            f_wish: d.log_uniform(2.0, 300.0),
            pm_deg: d.between(30.0, 50.0),
            n_i: d.between(4.0, 8.0),
            n_lp: d.between(5.0, 10.0),
            mode_ratio: d.between(1.0 / 5.0, 1.0 / 3.0),
        }
    }
}

fn wrap_deg(x: f64) -> f64 {
    let mut y = x % 360.0;
    if y > 180.0 {
        y -= 360.0;
    }
    if y <= -180.0 {
        y += 360.0;
    }
    y
}

/// The controller for crossover `fc` and lead ratio `a`, with unit gain.
fn controller(fc: f64, a: f64, dd: &DesignDraw, ts: f64) -> (Zpk, f64) {
    let wc = 2.0 * PI * fc;
    let wlp = (dd.n_lp * wc).min(2.0 * PI * 0.35 / ts);
    let (zlp, wd) = (0.7, (1.0f64 - 0.49).sqrt());
    let plp = (c64::new(-zlp * wlp, wd * wlp) * ts).exp();
    let zeros = vec![c64::new((-wc / dd.n_i * ts).exp(), 0.0), c64::new((-wc / a.sqrt() * ts).exp(), 0.0)];
    let poles = vec![c64::new(1.0, 0.0), c64::new((-wc * a.sqrt() * ts).exp(), 0.0), plp, plp.conj()];
    let dc_lp = (c64::new(1.0, 0.0) - plp).norm_sqr();
    (Zpk { zeros, poles, gain: dc_lp }, wlp / wc)
}

/// Phase margin [deg] at `fc` of `plant` with the unit-gain controller of lead ratio `a`.
fn margin(plant: &Zpk, fc: f64, a: f64, dd: &DesignDraw, ts: f64) -> f64 {
    let w = 2.0 * PI * fc;
    let l = plant.freq(w, ts) * controller(fc, a, dd, ts).0.freq(w, ts);
    wrap_deg(180.0 + l.arg().to_degrees())
}

/// The lead ratio in `[1/50, 50]` that gives the target margin at `fc` (bisection on a bracket of a log grid).
fn lead_for(plant: &Zpk, fc: f64, dd: &DesignDraw, ts: f64) -> Option<f64> {
    let grid: Vec<f64> = (0..=120).map(|k| (-(50f64.ln()) + 2.0 * 50f64.ln() * k as f64 / 120.0).exp()).collect();
    let pm: Vec<f64> = grid.iter().map(|&a| margin(plant, fc, a, dd, ts) - dd.pm_deg).collect();
    // A bracket with both ends within 90 deg of the target (not a wrap of the phase).
    let k = (0..grid.len() - 1).find(|&k| pm[k] <= 0.0 && pm[k + 1] >= 0.0 && pm[k] > -90.0 && pm[k + 1] < 90.0)?;
    let (mut lo, mut hi) = (grid[k].ln(), grid[k + 1].ln());
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if margin(plant, fc, mid.exp(), dd, ts) < dd.pm_deg {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some((0.5 * (lo + hi)).exp())
}

/// Check frequencies [rad/s]: a log grid from `wc/1000` to Nyquist, plus `extra`.
pub fn check_grid(wc: f64, ts: f64, extra: &[f64]) -> Vec<f64> {
    let (lo, hi) = ((wc / 1000.0).ln(), (PI / ts).ln());
    let mut g: Vec<f64> = (0..=3000).map(|k| (lo + (hi - lo) * k as f64 / 3000.0).exp()).collect();
    g.extend(extra.iter().filter(|w| **w < PI / ts));
    g.sort_by(f64::total_cmp);
    g
}

/// Design a controller for `plant` (sampled at `ts`) from the draws and the
/// crossover limit `fc_limit` [Hz]; `resonances` [rad/s] join the check grid.
/// `None` when no crossover down to `0.8^25` of the first meets the checks.
pub fn design(plant: &Zpk, plant_tf: &TransferFunction, dd: &DesignDraw, fc_limit: f64, resonances: &[f64], ts: f64) -> Option<Design> {
    let fc_first = dd.f_wish.min(fc_limit);
    for lowered in 0..=25 {
        let fc = fc_first * 0.8f64.powi(lowered as i32);
        let Some(a) = lead_for(plant, fc, dd, ts) else { continue };
        let (mut c, n_lp) = controller(fc, a, dd, ts);
        let wc = 2.0 * PI * fc;
        c.gain /= (plant.freq(wc, ts) * c.freq(wc, ts)).norm();
        let Some(max_s) = accept(plant, plant_tf, &c, wc, resonances, ts) else { continue };
        return Some(Design {
            controller: c,
            fc_hz: fc,
            pm_deg: dd.pm_deg,
            lead: a,
            n_i: dd.n_i,
            n_lp,
            fc_first_hz: fc_first,
            lowered,
            max_s,
        });
    }
    None
}

/// The acceptance checks of the module docs; `Some(max |S|)` when they hold.
fn accept(plant: &Zpk, plant_tf: &TransferFunction, c: &Zpk, wc: f64, resonances: &[f64], ts: f64) -> Option<f64> {
    let ctf = c.transfer_function().ok()?;
    if !ClosedLoop::new(plant_tf, &ctf).ok()?.is_stable() {
        return None;
    }
    let mut max_s: f64 = 0.0;
    for w in check_grid(wc, ts, resonances) {
        let l = plant.freq(w, ts) * c.freq(w, ts);
        let m = l.norm();
        if (w < 0.999 * wc && m <= 1.0) || (w > 1.001 * wc && m >= 1.0) || !m.is_finite() {
            return None;
        }
        max_s = max_s.max(1.0 / (c64::new(1.0, 0.0) + l).norm());
    }
    (max_s <= 3.0).then_some(max_s)
}
