//! Square-root sufficient statistics of `[Phi Y]`.
//!
//! `[Phi D^-1, Y / s] = Q R` with `R` upper triangular, column scales `D`
//! (root-mean-square of each column, 1 for an all-zero column) and `s` (rms of
//! `Y`). `R` is all the evidence needs; the N-length signals are touched once.
//!
//! Memory: the signals are streamed in blocks of [`BLOCK_ROWS`] rows. Each
//! block of `[Phi Y]` is built by filtering (per-column filter state carried
//! from block to block) and folded into the factor by a QR of `[R; block]`, so
//! the working set is O((BLOCK_ROWS + p) p) plus a few N-length vectors per
//! trial (`J r`, the filtered nonlinear columns); nothing N x p and nothing
//! N x N is ever allocated (`J` is never formed: it is applied as the
//! closed-loop difference equation).
use crate::basis::Basis;
use crate::error::{KilcError, Result};
use crate::model::{ClosedLoop, StateSpace};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::qr::no_pivoting::factor as qr;
use faer::reborrow::ReborrowMut;
use faer::{get_global_parallelism, Mat, MatMut};
use rayon::prelude::*;

/// Rows of `[Phi Y]` per streamed block.
pub const BLOCK_ROWS: usize = 8192;

/// Columns per parallel task (and per vectorised filter group).
const LANES: usize = 8;

/// One trial reduced to what the statistics need: reference and `Y = e + J f`.
#[derive(Debug, Clone)]
pub struct TrialSignals {
    /// Reference.
    pub r: Vec<f64>,
    /// `Y = e + J f`.
    pub y: Vec<f64>,
}

/// The triangular factor of the scaled `[Phi Y]` and its scales.
///
/// Everything the evidence, the posterior and the search read of the data.
/// Built from trials ([`Statistics::from_trials`]) or from explicit columns;
/// here one Coulomb column `phi` with prior variance `alpha` and noise
/// `gamma`, whose log evidence has the closed form of a rank-one update,
/// `-1/2 [N log 2 pi + (N-1) log gamma + log(gamma + alpha |phi|^2)
/// + (|y|^2 - alpha (phi.y)^2 / (gamma + alpha |phi|^2)) / gamma]`:
///
/// ```
/// use kilc::basis::{Basis, Nonlinear};
/// use kilc::kernel::KernelSpec;
/// use kilc::{KilcConfig, Statistics};
///
/// # fn main() -> kilc::Result<()> {
/// let phi: Vec<f64> = (0..50).map(|t| if t % 7 < 3 { 1.0 } else { -1.0 }).collect();
/// let y: Vec<f64> = (0..50).map(|t| 0.3 * phi[t] + 0.01 * ((t * 37 % 11) as f64 - 5.0)).collect();
/// let basis = Basis { fir: None, nonlinear: vec![Nonlinear::Coulomb] };
/// let stats = Statistics::from_columns(&basis, &[phi.clone()], &y)?;
/// let (alpha, gamma) = (0.5, 1e-3);
/// let cfg = KilcConfig::new(None, vec![Nonlinear::Coulomb], KernelSpec::default(), alpha, gamma);
///
/// let (pp, py, yy) = (phi.iter().map(|v| v * v).sum::<f64>(), phi.iter().zip(&y).map(|(a, b)| a * b).sum::<f64>(), y.iter().map(|v| v * v).sum::<f64>());
/// let n = y.len() as f64;
/// let c = gamma + alpha * pp;
/// let closed = -0.5 * (n * (2.0 * std::f64::consts::PI).ln() + (n - 1.0) * gamma.ln() + c.ln() + (yy - alpha * py * py / c) / gamma);
/// let lp = kilc::evidence::log_evidence(&stats, &cfg)?;
/// assert!((lp - closed).abs() < 1e-9 * closed.abs(), "{lp} against {closed}");
/// # Ok(()) }
/// ```
#[derive(Debug, Clone)]
pub struct Statistics {
    /// Column structure of `Phi` (theta order).
    pub basis: Basis,
    /// Total samples N over all trials.
    pub n_samples: usize,
    /// `R`: `k x (p+1)` upper triangular, `k = min(N, p+1)`; last column is `Y`.
    pub r: Mat<f64>,
    /// Column scales `D` (length p).
    pub col_scale: Vec<f64>,
    /// Scale `s` of `Y`.
    pub y_scale: f64,
}

/// Root mean square of `x` (0 for an empty slice).
pub(crate) fn rms(x: &[f64]) -> f64 {
    let n = x.len().max(1) as f64;
    (x.iter().map(|v| v * v).sum::<f64>() / n).sqrt()
}

/// `v` where it is a usable scale (positive, finite), else 1.
pub(crate) fn scale_or_one(v: f64) -> f64 {
    if v > 0.0 && v.is_finite() {
        v
    } else {
        1.0
    }
}

impl Statistics {
    /// Statistics of trials under `basis`: `Phi = J Psi(r)` by filtering, then QR,
    /// streamed in row blocks (see the module documentation).
    ///
    /// All trials are folded into one running factor. It is accumulated with
    /// provisional column scales (those of the first trial, from `J r`, the
    /// filtered nonlinear columns and `Y`) and rescaled at the end to the exact
    /// rms scales, which are the same as those of `combine`-ing the trials one
    /// by one (column scaling commutes with the QR up to rounding).
    pub fn from_trials(cl: &ClosedLoop, ts: f64, basis: &Basis, trials: &[TrialSignals]) -> Result<Self> {
        if trials.is_empty() {
            return Err(KilcError::input("data", "no trials given"));
        }
        if let Some(m) = cl.measured() {
            return super::measured::from_trials(&m.sp, ts, basis, trials);
        }
        let p = basis.n_theta();
        let p1 = p + 1;
        let n_ac = basis.fir.map_or(0, |l| l.n_ac);
        let n_fir = basis.n_fir();
        let sp = cl.sp_state_space();
        let mut folder = Folder::new(p1);
        let mut provisional: Option<Vec<f64>> = None;
        let mut acc: Option<(Vec<f64>, usize)> = None;
        for tr in trials {
            basis.check_length(tr.r.len(), "n_ac + n_c")?;
            let n = tr.y.len();
            if p > 0 && tr.r.len() != n {
                return Err(KilcError::input("data", format!("column 0 has {} samples, Y has {n}", tr.r.len())));
            }
            // A few N-length vectors per trial: `J r` (the causal FIR column of tap
            // tau >= 0 is exactly its shift by tau: filtering the leading zeros from
            // rest keeps the state at zero) and the filtered nonlinear columns.
            let g0 = if basis.fir.is_some() { cl.apply_sp(&tr.r) } else { Vec::new() };
            let nl: Vec<Vec<f64>> = basis.nonlinear.par_iter().map(|c| cl.apply_sp(&c.column(&tr.r, ts))).collect();
            let prov: &[f64] = provisional.get_or_insert_with(|| {
                let fir = scale_or_one(rms(&g0));
                (0..p1)
                    .map(|j| {
                        if j < n_fir {
                            fir
                        } else if j < p {
                            scale_or_one(rms(&nl[j - n_fir]))
                        } else {
                            scale_or_one(rms(&tr.y))
                        }
                    })
                    .collect()
            });
            let src = Sources { sp, r: &tr.r, y: &tr.y, g0: &g0, nl: &nl, n_ac, n_fir, p, prov };
            let mut states: Vec<ChunkState> =
                (0..p1.div_ceil(LANES)).map(|c| ChunkState::new(if c * LANES < n_ac { sp.n } else { 0 })).collect();
            folder.push(n, &mut states, |st, j0, t0, cols| src.fill(st, j0, t0, cols))?;
            // This trial's rms scales (the same sums, in the same order, as `rms`),
            // mixed into the running ones exactly as `combine` mixes them.
            let nn = n.max(1) as f64;
            let scales: Vec<f64> = states.iter().flat_map(|s| s.ss).take(p1).map(|s| scale_or_one((s / nn).sqrt())).collect();
            acc = Some(match acc.take() {
                None => (scales, n),
                Some((a, na)) => (a.iter().zip(&scales).map(|(&x, &y)| mix_scale(na, x, n, y)).collect(), na + n),
            });
        }
        let (scales, n_samples) = acc.ok_or_else(|| KilcError::input("data", "no trials given"))?;
        let prov = provisional.ok_or_else(|| KilcError::input("data", "no trials given"))?;
        let f: Vec<f64> = prov.iter().zip(&scales).map(|(a, b)| a / b).collect();
        let r = folder.finish(Some(&f));
        let mut col_scale = scales;
        let y_scale = col_scale.pop().unwrap_or(1.0);
        Ok(Statistics { basis: basis.clone(), n_samples, r, col_scale, y_scale })
    }

    /// Statistics of an explicit regressor given by columns and `Y` (streamed in
    /// row blocks, so no second N x (p+1) copy is made).
    pub fn from_columns(basis: &Basis, phi_cols: &[Vec<f64>], y: &[f64]) -> Result<Self> {
        let n = y.len();
        let p = phi_cols.len();
        if p != basis.n_theta() {
            return Err(KilcError::input("basis", format!("{p} columns given, basis has {}", basis.n_theta())));
        }
        if let Some(c) = phi_cols.iter().position(|c| c.len() != n) {
            return Err(KilcError::input("data", format!("column {c} has {} samples, Y has {n}", phi_cols[c].len())));
        }
        if y.iter().chain(phi_cols.iter().flatten()).any(|v| !v.is_finite()) {
            return Err(KilcError::numerical("statistics", "regressor or Y contains NaN or inf"));
        }
        let col_scale: Vec<f64> = phi_cols.iter().map(|c| scale_or_one(rms(c))).collect();
        let y_scale = scale_or_one(rms(y));
        let mut units = vec![(); (p + 1).div_ceil(LANES)];
        let mut folder = Folder::new(p + 1);
        folder.push(n, &mut units, |_, j0, t0, cols| {
            for (g, col) in cols.iter_mut().enumerate() {
                let j = j0 + g;
                let b = col.len();
                let (src, s) = if j < p { (&phi_cols[j][t0..t0 + b], col_scale[j]) } else { (&y[t0..t0 + b], y_scale) };
                col.iter_mut().zip(src).for_each(|(o, v)| *o = v / s);
            }
            true
        })?;
        let r = folder.finish(None);
        Ok(Statistics { basis: basis.clone(), n_samples: n, r, col_scale, y_scale })
    }

    /// Number of regressor columns p.
    pub fn n_theta(&self) -> usize {
        self.col_scale.len()
    }

    /// `R` for other scales `D'`, `s'`: `R diag(D, s) diag(D', s')^-1`.
    fn rescaled(&self, col_scale: &[f64], y_scale: f64) -> Mat<f64> {
        let p = self.n_theta();
        let f: Vec<f64> = (0..=p).map(|j| if j < p { self.col_scale[j] / col_scale[j] } else { self.y_scale / y_scale }).collect();
        Mat::from_fn(self.r.nrows(), p + 1, |i, j| self.r[(i, j)] * f[j])
    }

    /// Statistics of the stacked data of `self` and `other` (same basis).
    pub fn combine(&self, other: &Statistics) -> Result<Statistics> {
        if self.basis != other.basis {
            return Err(KilcError::input("data", "cannot combine statistics of different structures"));
        }
        let (na, nb) = (self.n_samples, other.n_samples);
        let mix = |a: f64, b: f64| mix_scale(na, a, nb, b);
        let col_scale: Vec<f64> = self.col_scale.iter().zip(&other.col_scale).map(|(&a, &b)| mix(a, b)).collect();
        let y_scale = mix(self.y_scale, other.y_scale);
        let ra = self.rescaled(&col_scale, y_scale);
        let rb = other.rescaled(&col_scale, y_scale);
        let (ka, kb) = (ra.nrows(), rb.nrows());
        let stacked = Mat::from_fn(ka + kb, ra.ncols(), |i, j| if i < ka { ra[(i, j)] } else { rb[(i - ka, j)] });
        Ok(Statistics {
            basis: self.basis.clone(),
            n_samples: self.n_samples + other.n_samples,
            r: upper_factor(&stacked),
            col_scale,
            y_scale,
        })
    }

    /// Statistics of a sub-structure (fewer FIR taps and/or nonlinear columns),
    /// by re-triangularising a column subset of `R` (never the signals again).
    pub fn subset(&self, basis: &Basis) -> Result<Statistics> {
        let cols = column_map(&self.basis, basis)?;
        let p = self.n_theta();
        let mut sel = cols.clone();
        sel.push(p);
        let a = Mat::from_fn(self.r.nrows(), sel.len(), |i, j| self.r[(i, sel[j])]);
        Ok(Statistics {
            basis: basis.clone(),
            n_samples: self.n_samples,
            r: upper_factor(&a),
            col_scale: cols.iter().map(|&c| self.col_scale[c]).collect(),
            y_scale: self.y_scale,
        })
    }

    /// `||Y||^2` in the user's units.
    pub fn y_norm_sq(&self) -> f64 {
        let p = self.n_theta();
        let s: f64 = (0..self.r.nrows()).map(|i| self.r[(i, p)].powi(2)).sum();
        s * self.y_scale * self.y_scale
    }
}

/// The rms scale of stacked data from the rms scales `a`, `b` of `na`, `nb` samples.
pub(crate) fn mix_scale(na: usize, a: f64, nb: usize, b: f64) -> f64 {
    let (na, nb) = (na as f64, nb as f64);
    scale_or_one(((na * a * a + nb * b * b) / (na + nb)).sqrt())
}

/// A triangular factor that rows are folded into, [`BLOCK_ROWS`] at a time:
/// `R <- triu(qr([R; block]))`, in place in one reused buffer.
///
/// The buffer is column-major with leading dimension `p + 1 + BLOCK_ROWS`: `R`
/// lives in its top `k` rows and each new block is written right below it, so
/// neither `R` nor the block is copied, and nothing is reallocated per block.
/// Memory: this buffer (`(p + 1 + BLOCK_ROWS) x (p + 1)`, 28 MB at p = 402) plus
/// the QR's Householder coefficients and scratch (`block_size x (p + 1)`).
struct Folder {
    p1: usize,
    ld: usize,
    k: usize,
    work: Vec<f64>,
}

impl Folder {
    fn new(p1: usize) -> Self {
        Folder { p1, ld: p1 + BLOCK_ROWS, k: 0, work: Vec::new() }
    }

    /// Fold `n` rows: the block is filled in parallel in chunks of [`LANES`]
    /// columns, `fill(state, j0, t0, cols)` writing rows `t0 .. t0 + b` of
    /// columns `j0 .. j0 + cols.len()` (one slice of `b` entries per column) and
    /// returning `false` on a non-finite value. `states` holds one mutable state
    /// per chunk, carried from block to block.
    fn push<S, F>(&mut self, n: usize, states: &mut [S], fill: F) -> Result<()>
    where
        S: Send,
        F: Fn(&mut S, usize, usize, &mut [&mut [f64]]) -> bool + Sync,
    {
        let (p1, ld) = (self.p1, self.ld);
        debug_assert_eq!(states.len(), p1.div_ceil(LANES));
        if n > 0 && self.work.is_empty() {
            self.work = vec![0.0; ld * p1];
        }
        let mut t0 = 0;
        while t0 < n {
            let b = BLOCK_ROWS.min(n - t0);
            let k = self.k;
            let ok = self
                .work
                .par_chunks_mut(ld * LANES)
                .zip(states.par_iter_mut())
                .enumerate()
                .map(|(c, (chunk, st))| {
                    let mut cols: Vec<&mut [f64]> = chunk.chunks_mut(ld).map(|col| &mut col[k..k + b]).collect();
                    fill(st, c * LANES, t0, &mut cols)
                })
                .reduce(|| true, |x, y| x && y);
            if !ok {
                return Err(KilcError::numerical("statistics", "regressor or Y contains NaN or inf"));
            }
            let rows = k + b;
            let mut a = MatMut::from_column_major_slice_with_stride_mut(&mut self.work, rows, p1, ld);
            let size = rows.min(p1);
            let block_size = qr::recommended_block_size::<f64>(rows, p1);
            let mut q_coeff = Mat::<f64>::zeros(block_size, size);
            let par = get_global_parallelism();
            let mut mem = MemBuffer::new(qr::qr_in_place_scratch::<f64>(rows, p1, block_size, par, Default::default()));
            qr::qr_in_place(a.rb_mut(), q_coeff.as_mut(), par, MemStack::new(&mut mem), Default::default());
            // Keep R: clear the Householder vectors below its diagonal.
            for j in 0..size {
                a.rb_mut().col_mut(j).subrows_mut(j + 1, size - j - 1).fill(0.0);
            }
            self.k = size;
            t0 += b;
        }
        Ok(())
    }

    /// The factor (`k x (p + 1)`, upper triangular) times `diag(f)`.
    fn finish(&self, f: Option<&[f64]>) -> Mat<f64> {
        let ld = self.ld;
        Mat::from_fn(self.k, self.p1, |i, j| if j >= i { self.work[j * ld + i] * f.map_or(1.0, |f| f[j]) } else { 0.0 })
    }
}

/// Per-chunk state of the streamed `from_trials`: the closed-loop filter state
/// of each anti-causal FIR lane (`x[q][lane]`) and the sums of squares of the
/// chunk's unscaled columns.
struct ChunkState {
    x: Vec<[f64; LANES]>,
    next: Vec<[f64; LANES]>,
    ss: [f64; LANES],
}

impl ChunkState {
    fn new(n_states: usize) -> Self {
        ChunkState { x: vec![[0.0; LANES]; n_states], next: vec![[0.0; LANES]; n_states], ss: [0.0; LANES] }
    }
}

/// What one trial's block rows are made of (see `from_trials`).
struct Sources<'a> {
    sp: &'a StateSpace,
    r: &'a [f64],
    y: &'a [f64],
    g0: &'a [f64],
    nl: &'a [Vec<f64>],
    n_ac: usize,
    n_fir: usize,
    p: usize,
    prov: &'a [f64],
}

impl Sources<'_> {
    /// Rows `t0 .. t0 + b` of the chunk of columns starting at `j0`, divided by
    /// the provisional scales; sums of squares of the unscaled values into `st`.
    fn fill(&self, st: &mut ChunkState, j0: usize, t0: usize, cols: &mut [&mut [f64]]) -> bool {
        if j0 < self.n_ac {
            self.filter_lanes(st, j0, t0, cols);
        }
        let mut ok = true;
        for (g, col) in cols.iter_mut().enumerate() {
            let j = j0 + g;
            if j < self.n_ac {
                // filled above
            } else if j < self.n_fir {
                let tau = j - self.n_ac;
                for (i, o) in col.iter_mut().enumerate() {
                    let t = t0 + i;
                    *o = if t >= tau { self.g0[t - tau] } else { 0.0 };
                }
            } else if j < self.p {
                col.copy_from_slice(&self.nl[j - self.n_fir][t0..t0 + col.len()]);
            } else {
                col.copy_from_slice(&self.y[t0..t0 + col.len()]);
            }
            let s = self.prov[j];
            let mut ss = st.ss[g];
            for o in col.iter_mut() {
                ok &= o.is_finite();
                ss += *o * *o;
                *o /= s;
            }
            st.ss[g] = ss;
        }
        ok
    }

    /// The anti-causal FIR columns of the chunk (tap `tau = j - n_ac < 0`, input
    /// `r(t - tau)`, zero past the end): the closed-loop difference equation of
    /// `StateSpace::filter`, the same operations in the same order, run for
    /// [`LANES`] columns side by side from the state left by the previous block.
    #[allow(clippy::needless_range_loop)] // `i` indexes the time step and every lane's column
    fn filter_lanes(&self, st: &mut ChunkState, j0: usize, t0: usize, cols: &mut [&mut [f64]]) {
        let sp = self.sp;
        let nx = sp.n;
        let n = self.r.len();
        let b = cols[0].len();
        let lanes = (self.n_ac - j0).min(LANES).min(cols.len());
        let lead: [usize; LANES] = std::array::from_fn(|g| self.n_ac.saturating_sub(j0 + g));
        for i in 0..b {
            let t = t0 + i;
            let mut u = [0.0; LANES];
            for g in 0..lanes {
                let s = t + lead[g];
                if s < n {
                    u[g] = self.r[s];
                }
            }
            let mut yv = [0.0; LANES];
            for (cq, xq) in sp.c.iter().zip(&st.x) {
                for g in 0..LANES {
                    yv[g] += cq * xq[g];
                }
            }
            for g in 0..LANES {
                yv[g] += sp.d * u[g];
            }
            for q in 0..nx {
                let mut acc = [0.0; LANES];
                for (aqj, xj) in sp.a[q * nx..(q + 1) * nx].iter().zip(&st.x) {
                    for g in 0..LANES {
                        acc[g] += aqj * xj[g];
                    }
                }
                let bq = sp.b[q];
                for g in 0..LANES {
                    st.next[q][g] = acc[g] + bq * u[g];
                }
            }
            std::mem::swap(&mut st.x, &mut st.next);
            for (g, &v) in yv.iter().enumerate().take(lanes) {
                cols[g][i] = v;
            }
        }
    }
}

/// Indices of the columns of `sub` within `full`, or an error naming what is missing.
pub fn column_map(full: &Basis, sub: &Basis) -> Result<Vec<usize>> {
    let mut cols = Vec::with_capacity(sub.n_theta());
    if let Some(s) = sub.fir {
        let f = full.fir.ok_or_else(|| KilcError::input("n_ac", "the statistics have no FIR columns"))?;
        if s.n_ac > f.n_ac || s.n_c > f.n_c {
            return Err(KilcError::input(
                "n_ac",
                format!("structure (n_ac {}, n_c {}) exceeds the statistics' (n_ac {}, n_c {})", s.n_ac, s.n_c, f.n_ac, f.n_c),
            ));
        }
        for tau in -(s.n_ac as i64)..=(s.n_c as i64) {
            cols.push(f.index(tau));
        }
    }
    let nf = full.n_fir();
    for nl in &sub.nonlinear {
        let i = full
            .nonlinear
            .iter()
            .position(|x| x == nl)
            .ok_or_else(|| KilcError::input("nonlinear", format!("'{}' is not in the statistics", nl.name())))?;
        cols.push(nf + i);
    }
    Ok(cols)
}

/// Upper-triangular factor of a QR decomposition (`min(rows, cols) x cols`).
pub fn upper_factor(a: &Mat<f64>) -> Mat<f64> {
    let qr = a.qr();
    let r = qr.thin_R();
    let k = r.nrows();
    Mat::from_fn(k, a.ncols(), |i, j| if j >= i { r[(i, j)] } else { 0.0 })
}
