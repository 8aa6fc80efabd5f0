//! Discrete-time SISO models: transfer functions, the closed loop `S = 1/(1+PC)`,
//! `J = SP`, lifted products by filtering, and closed-loop trial simulation.

internal! { mod closed_loop; }
internal! { mod file; }
internal! { mod simulate; }
internal! { mod statespace; }
internal! { mod tf; }

pub use closed_loop::{ClosedLoop, MeasuredResponse};
pub use file::{LoopModel, MeasuredModel, Model};
pub use simulate::{simulate_trial, try_simulate_trial, SimulatedTrial, TrialSettings};
pub use statespace::StateSpace;
pub use tf::TransferFunction;
