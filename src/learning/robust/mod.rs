//! Robust convergence of the KILC update over a set of plants (`kilc-tune robust`).
//!
//! The update that `learn` performs with a configuration `C` on recorded data is
//! `theta_{j+1} = L Y_j`, `Y_j = e_j + J f_j`, with the learning matrices `L`, `Q = L Phi`
//! of the *model* (`Phi = J Psi`). If the true loop is a member `m` of a set of
//! plants, the error of a trial is `e_j = S_m r - J_m Psi theta_j` (noise-free,
//! linear), so `theta_{j+1} - theta_* = (Q - L J_m Psi)(theta_j - theta_*)`: the
//! trial-to-trial map of the member. Its spectral radius decides convergence
//! (below 1), its largest singular value monotonic convergence of theta in the
//! 2-norm (below 1).
//!
//! With several data files, one "trial" is the cycle of all their references and
//! the update learns from the stacked data of one cycle (what `learn` does with
//! those files); with one file, the next trials repeat its reference.
//!
//! The predicted error ([`MemberReport::predicted_rmse`]) starts from the recorded
//! trial (trial 1: its measured error and its feedforward) and assumes the member
//! is the plant from then on: `e_{j+1} = e_j - J_m (f_{j+1} - f_j)`,
//! `f_{j+1} = Psi theta_{j+1}`. It is linear and noise-free; friction and noise
//! of the recorded trial stay in `e_1` and are carried along, not modelled.
//!
//! `set` reads the set of plants, `assess` assesses the update on each member.

internal! { mod assess; }
internal! { mod set; }

pub use assess::{assess_set, summarise, MemberReport, RecordedTrial, RobustReport, Update};
pub use set::{grid_name, Member, PlantSet, MAX_DELAY, MAX_MEMBERS};

/// Trials of the predicted error (trial 1 is the recorded one).
pub const PREDICTED_TRIALS: usize = 10;
