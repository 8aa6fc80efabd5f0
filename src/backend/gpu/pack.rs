//! Packing: one candidate configuration into its dispatch group and per-candidate data.
//!
//! Each family declares its [`DeviceForm`]: a closed-form factor
//! ([`crate::kernel::ClosedForm`]) sends twelve numbers and the shader builds
//! `D W`; poles ([`crate::kernel::PoleForm`]) send the poles, weights and
//! counts and the shader builds the orthonormal functions; every other factor
//! is packed dense as `D W`. A factor
//! wider than the statistics (a kernel sum with a full-rank term) is first
//! compressed to `p` columns with the same `W W^T` (QR of `W^T`).
use super::GpuBackend;
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::evidence::{PriorFactor, StatsBank};
use crate::kernel::{DeviceForm, FirLayout, PoleForm};

/// Candidates sharing one dispatch shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub(super) struct GroupKey {
    pub(super) n_ac: usize,
    pub(super) n_c: usize,
    /// 0: host-packed `D W`; 1: a closed form in the shader;
    /// 3: orthonormal functions from their poles in the shader.
    pub(super) mode: u32,
    pub(super) m: usize,
    pub(super) upper: bool,
    /// The gradient too (closed-form, square upper-triangular groups only).
    pub(super) grad: bool,
}

pub(super) struct Job {
    pub(super) index: usize,
    pub(super) data: Vec<f64>,
}

/// Numbers per candidate in closed-form mode.
pub(super) const CLOSED_LEN: usize = 12;

/// Numbers per candidate in pole mode (`OBF_LEN` in `evidence.wgsl`).
pub(super) const OBF_LEN: usize = 55;

/// Pole groups per side the pole mode holds (`MAX_GROUPS` in `evidence.wgsl`);
/// more go dense.
pub(super) const OBF_MAX_GROUPS: usize = 8;

/// Per-candidate numbers of each mode.
pub(super) fn mode_len(mode: u32) -> Option<usize> {
    match mode {
        1 => Some(CLOSED_LEN),
        3 => Some(OBF_LEN),
        _ => None,
    }
}

impl GpuBackend {
    /// Pack one ratio-form configuration: its group and its per-candidate data.
    pub(super) fn pack(&self, bank: &StatsBank, cfg: &KilcConfig) -> Result<(GroupKey, Vec<f64>)> {
        let prepared = bank.for_config(cfg)?;
        let (k, p) = (prepared.k, prepared.p);
        let too_wide = |m: usize| KilcError::numerical("evidence", format!("{m} factor columns need more than {k} rows of statistics"));
        let form = cfg.kernel.family_impl().device_form(&cfg.kernel);
        if let (Some(layout), DeviceForm::Closed(closed)) = (cfg.fir(), &form) {
            crate::kernel::build(&cfg.kernel, layout)?;
            if layout.n_taps() + cfg.nonlinear.len() != p {
                return Err(KilcError::numerical(
                    "tuner",
                    format!("template has {} columns, statistics {p}", layout.n_taps() + cfg.nonlinear.len()),
                ));
            }
            if p >= k {
                return Err(too_wide(p));
            }
            let mut data = vec![0.0; CLOSED_LEN];
            data[..4].copy_from_slice(&closed.causal);
            data[4..8].copy_from_slice(&closed.anticausal);
            data[8] = cfg.alpha.sqrt();
            let key = GroupKey { n_ac: layout.n_ac, n_c: layout.n_c, mode: 1, m: p, upper: true, grad: false };
            return Ok((key, data));
        }
        if let (Some(layout), DeviceForm::Poles(poles)) = (cfg.fir(), &form) {
            if let Some(packed) = pack_poles(cfg, layout, poles, p, k)? {
                return Ok(packed);
            }
        }
        let prior = PriorFactor::from_config(cfg)?;
        let (pw, m0) = (prior.w.nrows(), prior.w.ncols());
        if pw != p {
            return Err(KilcError::numerical("tuner", format!("kernel factor has {pw} rows, statistics {p} columns")));
        }
        // A factor at least as wide as the statistics: the same K = W W^T from p columns.
        let (w, upper) = if m0 >= k { (compress(&prior.w), false) } else { (prior.w, prior.upper_triangular) };
        let m = w.ncols();
        if m >= k {
            return Err(too_wide(m));
        }
        let mut data = vec![0.0; p * m];
        for c in 0..m {
            for l in 0..p {
                data[c * p + l] = w[(l, c)] * prepared.row_scale[l] * prepared.y_scale;
            }
        }
        let layout = cfg.fir().unwrap_or(FirLayout { n_ac: 0, n_c: 0 });
        Ok((GroupKey { n_ac: layout.n_ac, n_c: layout.n_c, mode: 0, m, upper, grad: false }, data))
    }
}

/// Pole mode: the kernel's poles, weights and counts (validated as the CPU
/// validates them), or `None` where the dense path is needed (more than
/// [`OBF_MAX_GROUPS`] pole groups on a side, a factor as wide as the statistics).
fn pack_poles(cfg: &KilcConfig, layout: FirLayout, poles: &PoleForm, p: usize, k: usize) -> Result<Option<(GroupKey, Vec<f64>)>> {
    crate::kernel::build(&cfg.kernel, layout)?;
    let (gc, ga) = (&poles.causal, &poles.anticausal);
    if gc.len() > OBF_MAX_GROUPS || ga.len() > OBF_MAX_GROUPS {
        return Ok(None);
    }
    let (count_c, count_a) = (poles.functions_c, poles.functions_ac);
    let n_nl = cfg.nonlinear.len();
    if layout.n_taps() + n_nl != p {
        return Err(KilcError::numerical("tuner", format!("template has {} columns, statistics {p}", layout.n_taps() + n_nl)));
    }
    let m = count_c + count_a + n_nl;
    if m >= k || m == 0 {
        return Ok(None);
    }
    let mut data = vec![0.0; OBF_LEN];
    data[0] = cfg.alpha.sqrt();
    data[1] = poles.lambda;
    data[2] = poles.decay;
    data[3] = count_c as f64;
    data[4] = count_a as f64;
    data[5] = gc.len() as f64;
    data[6] = ga.len() as f64;
    for (side, groups) in [gc, ga].into_iter().enumerate() {
        for (i, g) in groups.iter().enumerate() {
            let at = 7 + side * OBF_MAX_GROUPS * 3 + 3 * i;
            data[at] = g.pole[0];
            data[at + 1] = g.pole[1];
            data[at + 2] = if g.pair { 1.0 } else { 0.0 };
        }
    }
    Ok(Some((GroupKey { n_ac: layout.n_ac, n_c: layout.n_c, mode: 3, m, upper: false, grad: false }, data)))
}

/// `W' = R^T` from the QR of `W^T` (`p x p`, lower triangular), with `W' W'^T = W W^T`.
fn compress(w: &faer::Mat<f64>) -> faer::Mat<f64> {
    let r = crate::evidence::stats::upper_factor(&w.transpose().to_owned());
    let p = w.nrows();
    faer::Mat::from_fn(p, p, |i, j| if j <= i && j < r.nrows() { r[(j, i)] } else { 0.0 })
}

/// Whether the device may pull the gradient of a closed-form candidate back
/// through its factor `W` (mode 1, square upper triangular, `m = p`): the
/// diagonal of `W` from the twelve numbers (as `w_closed` in `evidence.wgsl`)
/// passes [`crate::evidence::pullback::pivots_usable`], the CPU's test for
/// its own pull-back. Where it does not, the CPU forms the gradient directly,
/// and the device leaves that item to the CPU.
pub(super) fn pivots_allow_pull_back(key: &GroupKey, data: &[f64]) -> bool {
    let (n_ac, n_c) = (key.n_ac, key.n_c);
    let nt = n_ac + n_c + 1;
    let Some(&[sl_c, a_c, _, s_c, sl_a, a_a, _, s_a, sqrt_alpha]) = data.get(..9) else {
        return false;
    };
    let pivot = |r: usize| -> f64 {
        if r >= nt {
            sqrt_alpha
        } else if r >= n_ac {
            let i = r - n_ac;
            sl_c * a_c.powi(i as i32) * if i == n_c { 1.0 } else { s_c }
        } else {
            let i = n_ac - 1 - r;
            sl_a * a_a.powi(i as i32) * if i == 0 { 1.0 } else { s_a }
        }
    };
    crate::evidence::pullback::pivots_usable((0..key.m).map(pivot))
}
