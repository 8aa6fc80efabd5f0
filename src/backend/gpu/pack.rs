//! Packing: one candidate configuration into its dispatch group and per-candidate data.
//!
//! Families with a closed-form factor ([`crate::kernel::ClosedForm`]) send
//! twelve numbers; every other factor is packed dense as `D W`. A factor
//! wider than the statistics (a kernel sum with a full-rank term) is first
//! compressed to `p` columns with the same `W W^T` (QR of `W^T`).
use super::GpuBackend;
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::evidence::{PriorFactor, StatsBank};

/// Candidates sharing one dispatch shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub(super) struct GroupKey {
    pub(super) n_ac: usize,
    pub(super) n_c: usize,
    /// 0: host-packed `D W`; 1: TC/DC closed form in the shader.
    pub(super) mode: u32,
    pub(super) m: usize,
    pub(super) upper: bool,
}

pub(super) struct Job {
    pub(super) index: usize,
    pub(super) data: Vec<f64>,
}

/// Numbers per candidate in closed-form mode.
pub(super) const CLOSED_LEN: usize = 12;

impl GpuBackend {
    /// Pack one ratio-form configuration: its group and its per-candidate data.
    pub(super) fn pack(&self, bank: &StatsBank, cfg: &KilcConfig) -> Result<(GroupKey, Vec<f64>)> {
        let prepared = bank.for_config(cfg)?;
        let (k, p) = (prepared.k, prepared.p);
        let too_wide = |m: usize| KilcError::numerical("evidence", format!("{m} factor columns need more than {k} rows of statistics"));
        if let (Some(layout), Some(closed)) = (cfg.fir(), cfg.kernel.family_impl().closed_form(&cfg.kernel)) {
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
            let key = GroupKey { n_ac: layout.n_ac, n_c: layout.n_c, mode: 1, m: p, upper: true };
            return Ok((key, data));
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
        let layout = cfg.fir().unwrap_or(crate::kernel::FirLayout { n_ac: 0, n_c: 0 });
        Ok((GroupKey { n_ac: layout.n_ac, n_c: layout.n_c, mode: 0, m, upper }, data))
    }
}

/// `W' = R^T` from the QR of `W^T` (`p x p`, lower triangular), with `W' W'^T = W W^T`.
fn compress(w: &faer::Mat<f64>) -> faer::Mat<f64> {
    let r = crate::evidence::stats::upper_factor(&w.transpose().to_owned());
    let p = w.nrows();
    faer::Mat::from_fn(p, p, |i, j| if j <= i && j < r.nrows() { r[(j, i)] } else { 0.0 })
}
