//! Phase 3, the structure search: the answer's boxes pushed at their edges
//! (and taken to an open limit where the evidence is flat up to it), its FIR
//! orders settled by line searches up to the order limit, the edges its new
//! structure reached, then a check of the other basins of the structure.
use super::push::{self, PushLog};
use super::refine::Refinement;
use super::state::Search;
use super::{limits, orders, Progress};

/// Push, settle the orders, widen the new edges, check the basins.
pub fn search_structure(search: &mut Search, first: Refinement, progress: Progress) -> (Refinement, PushLog) {
    let total = search.evaluations();
    progress(total, total, "pushing at edges");
    let (best, mut log) = push::push(search, first);
    let best = limits::reach(search, best);
    search.trace("pushing");
    progress(total, total, "settling the FIR orders");
    let (mut best, moves) = orders::settle(search, best);
    log.order_moves = moves;
    search.trace("order line searches");
    // Edges the answer reached while its orders settled, then the basins.
    for _ in 0..push::EDGE_ROUNDS {
        if search.exhausted() || !search.space().expand || !push::widen_edges(search, &mut best, &mut log) {
            break;
        }
        let (b, moves) = orders::settle(search, best);
        best = b;
        log.order_moves.extend(moves);
    }
    search.trace("edges after settling");
    let best = if search.space().expand { orders::basin_check(search, best) } else { best };
    search.trace("FIR orders (basin check)");
    (best, log)
}
