//! Log marginal likelihood (evidence) and posterior of theta, in square-root form.
//!
//! With statistics `R` of the scaled `[Phi Y]` (see `stats`) and a prior
//! factor `K = W W^T`, one candidate costs `O(p^2 m + m^3)` independent of N:
//! `B = R_Phi D W / s`, then the stacked `[[B, r_y], [sqrt(gamma_s) I, 0]]` is
//! triangularised (`sqrt`). DESIGN.md section 1 gives the formulas.

internal! { mod bank; }
pub mod criteria;
internal! { mod criterion; }
pub(crate) mod dd;
internal! { mod measured; }
internal! {
    /// The N-space evidence and mean: the tests' independent form (only with `testing`).
    #[cfg(any(test, feature = "testing"))]
    mod nspace;
}
internal! { mod posterior; }
pub mod posterior_file;
mod prepared;
mod prior;
internal! { mod pullback; }
internal! { mod refined; }
internal! { mod screen; }
internal! { mod source; }
internal! { mod sqrt; }
internal! { mod stats; }
pub mod stats_file;
internal! { mod trial_cv; }

pub use bank::{Evaluation, StatsBank};
pub use criteria::{Criteria, CriteriaGradient};
pub use posterior::{posterior, Posterior};
pub use prepared::{prefix_parts, upper_prefix, Prepared, Profiled, Solved};
pub use prior::{PriorFactor, COMPRESS_COLUMNS};
pub use stats::{Statistics, TrialSignals};

use crate::config::KilcConfig;
use crate::error::Result;

/// Log evidence of a configuration on statistics whose basis contains its structure.
pub fn log_evidence(stats: &Statistics, cfg: &KilcConfig) -> Result<f64> {
    let stats = matching(stats, cfg)?;
    let prior = PriorFactor::from_config(cfg)?;
    Prepared::new(&stats).log_evidence(&prior.w, prior.upper_triangular, cfg.gamma)
}

/// The statistics for exactly the configuration's structure (a subset when needed).
pub fn matching(stats: &Statistics, cfg: &KilcConfig) -> Result<Statistics> {
    let basis = cfg.basis();
    if stats.basis == basis {
        Ok(stats.clone())
    } else {
        stats.subset(&basis)
    }
}
