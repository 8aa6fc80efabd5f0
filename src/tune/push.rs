//! Pushing the search outwards where its optimum sits on an edge.
//!
//! After stage 2, a continuous hyperparameter within [`EDGE_TOL`] (in its
//! coordinate) of a bound of a range the user did not write is given a wider
//! box (scales by four decades, decay rates, correlations, moduli and angles a
//! factor of ten closer to their limit), and the optimum is refined again in
//! the wider box. An FIR order that is the largest (smallest) one tried grows
//! (shrinks) by a factor of two, with statistics taken as a subset where the
//! structure fits and rebuilt once from the data for a larger maximum. Each
//! direction continues while the evidence improves by more than [`GAIN`] nats,
//! within the limits [`LIMITS`] and `n_ac + n_c <= N / 3`, and a time budget.
use super::candidate::{Stage, Template};
use super::refine::Refinement;
use super::space::SearchSpace;
use super::state::Search;
use crate::kernel::{FirLayout, RangeKind, Transform};
use std::collections::{BTreeSet, HashMap};
use std::f64::consts::PI;

/// Distance (in coordinates) from a bound that counts as on the edge.
pub const EDGE_TOL: f64 = 0.05;
/// Improvement (nats) that keeps a direction going.
pub const GAIN: f64 = 1.0;
/// Pushes per hyperparameter and side.
const MAX_PUSHES: usize = 3;
/// Closest approach to the open limits of rates, correlations and angles.
pub const LIMITS: f64 = 1e-6;

/// Which end of a box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Side {
    /// The lower bound.
    Low,
    /// The upper bound.
    High,
}

/// Hyperparameters of `t` on an edge at `x`: (index, side).
pub fn edges(t: &Template, x: &[f64]) -> Vec<(usize, Side)> {
    let mut out = Vec::new();
    for (i, p) in t.params.iter().enumerate() {
        let (lo, hi) = (p.lo.min(p.hi), p.lo.max(p.hi));
        if hi - lo <= 0.0 {
            continue;
        }
        if x[i] - lo < EDGE_TOL {
            out.push((i, Side::Low));
        } else if hi - x[i] < EDGE_TOL {
            out.push((i, Side::High));
        }
    }
    out
}

/// Whether the user wrote the range a box comes from.
pub fn user_given(space: &SearchSpace, kind: RangeKind) -> bool {
    match kind {
        RangeKind::Scale => space.scale_given.is_some(),
        RangeKind::Alpha => space.alpha_given.is_some(),
        RangeKind::Rate => space.beta_given.is_some(),
        RangeKind::Correlation => space.rho_given.is_some(),
        RangeKind::Own => false,
    }
}

/// The widened bound (in coordinates) of one side, or `None` at the limit.
fn widened(transform: Transform, bound: f64, side: Side) -> Option<f64> {
    let v = transform.value(bound);
    let toward = |v: f64, limit: f64| {
        // A factor of ten closer to `limit`, not closer than LIMITS.
        let gap = (limit - v).abs();
        if gap <= LIMITS * 1.0001 {
            return None;
        }
        Some(limit - (gap / 10.0).max(LIMITS) * (limit - v).signum())
    };
    let nv = match (transform, side) {
        (Transform::Log, Side::Low) => return Some(bound - 4.0 * std::f64::consts::LN_10),
        (Transform::Log, Side::High) => return Some(bound + 4.0 * std::f64::consts::LN_10),
        (Transform::Logit, Side::Low) => toward(v, 0.0)?,
        (Transform::Logit, Side::High) => toward(v, 1.0)?,
        (Transform::Atanh, Side::Low) => toward(v, -1.0)?,
        (Transform::Atanh, Side::High) => toward(v, 1.0)?,
        (Transform::LogitAngle, Side::Low) => toward(v, 0.0)?,
        (Transform::LogitAngle, Side::High) => toward(v, PI)?,
    };
    let c = transform.coord(nv);
    c.is_finite().then_some(c)
}

/// Why a hyperparameter still on an edge was not pushed further.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// The user wrote the range.
    UserRange,
    /// The limit of the push is reached.
    Limit,
    /// Pushing gained less than [`GAIN`].
    Flat,
    /// The evaluation budget ran out.
    Budget,
    /// `expand = false`.
    Off,
    /// The answer moved here in the last round (a structure move that gained
    /// less than [`GAIN`]), after the edges had been examined.
    Late,
}

impl Stop {
    /// The word for `diagnostics`.
    pub fn word(&self) -> &'static str {
        match self {
            Stop::UserRange => "user range",
            Stop::Limit => "push limit",
            Stop::Flat => "flat beyond the edge (gain < 1 nat)",
            Stop::Budget => "evaluation budget (max_evaluations)",
            Stop::Off => "expand = false",
            Stop::Late => "reached in the last push round, not pushed",
        }
    }
}

/// What pushing did.
#[derive(Debug, Clone, Default)]
pub struct PushLog {
    /// `name: [lo, hi] -> [lo, hi]` per widening.
    pub widened: Vec<String>,
    /// Why each (name, side) stopped.
    pub stopped: HashMap<(String, Side), Stop>,
    /// Why each structure direction stopped (`n_c grow: ...`).
    pub structure_stops: HashMap<&'static str, String>,
    /// The evaluation budget ran out.
    pub out_of_budget: bool,
    /// Moves of the order line search ([`super::orders::settle`]).
    pub order_moves: Vec<String>,
    /// Pushes made per (hyperparameter, side).
    pub pushes: Pushes,
}

/// The FIR directions: (name, moves n_ac, moves n_c, grow). Both orders grow
/// together first (one structure instead of two), then each alone.
const DIRECTIONS: [(&str, bool, bool, bool); 5] = [
    ("n_ac and n_c grow", true, true, true),
    ("n_c grow", false, true, true),
    ("n_ac grow", true, false, true),
    ("n_c shrink", false, true, false),
    ("n_ac shrink", true, false, false),
];

/// Pushes made per (hyperparameter, side).
pub type Pushes = HashMap<(String, Side), usize>;

/// Rounds of [`widen_edges`] after a phase that moved the answer (the structure
/// search, the final polish) at most.
pub const EDGE_ROUNDS: usize = 3;

/// Widen the boxes of the answer's hyperparameters that sit on an edge (not
/// on a user range, not stopped before) and refine in the wider boxes; true
/// when that gained more than [`GAIN`].
pub fn widen_edges(search: &mut Search, best: &mut Refinement, log: &mut PushLog) -> bool {
    let pushes = &mut log.pushes;
    let t = search.templates()[best.candidate.template].clone();
    let mut wider = t.clone();
    let mut what = Vec::new();
    for (i, side) in edges(&t, &best.candidate.x) {
        let p = &t.params[i];
        let key = (p.name.clone(), side);
        if user_given(search.space(), p.kind) {
            log.stopped.insert(key, Stop::UserRange);
            continue;
        }
        if log.stopped.contains_key(&key) {
            continue;
        }
        if pushes.get(&key).copied().unwrap_or(0) >= MAX_PUSHES {
            log.stopped.insert(key, Stop::Limit);
            continue;
        }
        let (lo, hi) = (p.lo.min(p.hi), p.lo.max(p.hi));
        let bound = if side == Side::Low { lo } else { hi };
        let Some(nb) = widened(p.transform, bound, side) else {
            log.stopped.insert(key, Stop::Limit);
            continue;
        };
        let q = &mut wider.params[i];
        let (nlo, nhi) = if side == Side::Low { (nb, hi) } else { (lo, nb) };
        q.lo = nlo;
        q.hi = nhi;
        *pushes.entry(key.clone()).or_default() += 1;
        what.push((
            key,
            format!(
                "{}: [{:.6e}, {:.6e}] -> [{:.6e}, {:.6e}]",
                p.name,
                p.transform.value(lo),
                p.transform.value(hi),
                p.transform.value(nlo),
                p.transform.value(nhi)
            ),
        ));
    }
    if !what.is_empty() {
        wider.origin = format!("{} (widened)", t.origin);
        for q in &wider.params {
            search.widen(&q.name, q.lo, q.hi);
        }
        let ti = search.push_template(wider);
        let x = best.candidate.x.clone();
        if let Some(r) = search.refine_in(ti, &x, Stage::Pushed) {
            let gain = r.score - best.score;
            log.widened.extend(what.iter().map(|(_, s)| s.clone()));
            if gain > 0.0 {
                *best = r;
            }
            if gain > GAIN {
                return true;
            } else {
                for (key, _) in what {
                    log.stopped.insert(key, Stop::Flat);
                }
            }
        }
    }
    false
}

/// Push from `best` until nothing improves by [`GAIN`], or the budget ends.
pub fn push(search: &mut Search, mut best: Refinement) -> (Refinement, PushLog) {
    let mut log = PushLog::default();
    let mut done_dirs: BTreeSet<&'static str> = BTreeSet::new();
    if !search.space().expand {
        return (best, log);
    }
    for _round in 0..24 {
        if search.exhausted() {
            log.out_of_budget = true;
            break;
        }
        // 1. Continuous edges.
        let mut progressed = widen_edges(search, &mut best, &mut log);
        // 2. FIR orders.
        for (name, move_ac, move_c, grow) in DIRECTIONS {
            if done_dirs.contains(name) || search.exhausted() {
                continue;
            }
            let cur = search.templates()[best.candidate.template].layout;
            let given_ac = search.space().n_ac_given.is_some();
            let given_c = search.space().n_c_given.is_some();
            let at_end = |causal: bool| {
                let here = if causal { cur.n_c } else { cur.n_ac };
                let tried = search.structures().iter().map(|&(a, c)| if causal { c } else { a });
                if grow {
                    tried.into_iter().all(|v| v <= here)
                } else {
                    tried.into_iter().all(|v| v >= here)
                }
            };
            // A single order moves from the end of the orders tried; both together
            // move whenever the structure they reach is new.
            let joint = move_ac && move_c;
            if !joint && ((move_ac && !at_end(false)) || (move_c && !at_end(true))) {
                continue;
            }
            if (move_ac && given_ac) || (move_c && given_c) {
                log.structure_stops.insert(name, "user list".into());
                continue;
            }
            let step = |v: usize| if grow { (v * 2).max(v + 1) } else { v / 2 };
            let mut layout =
                FirLayout { n_ac: if move_ac { step(cur.n_ac) } else { cur.n_ac }, n_c: if move_c { step(cur.n_c) } else { cur.n_c } };
            if grow && layout.n_ac + layout.n_c > search.order_limit() {
                // Grow up to the limit, keeping the ratio of the moved orders.
                let room = search.order_limit().saturating_sub(if move_ac { 0 } else { cur.n_ac } + if move_c { 0 } else { cur.n_c });
                let moved = (if move_ac { cur.n_ac } else { 0 }) + (if move_c { cur.n_c } else { 0 });
                let f = room as f64 / moved.max(1) as f64;
                if move_ac {
                    layout.n_ac = ((cur.n_ac as f64) * f).floor() as usize;
                }
                if move_c {
                    layout.n_c = ((cur.n_c as f64) * f).floor() as usize;
                }
            }
            let unchanged = layout.n_ac <= cur.n_ac && layout.n_c <= cur.n_c;
            if (grow && unchanged) || (!grow && (layout == cur || (move_c && cur.n_c < 2) || (move_ac && cur.n_ac < 2))) {
                log.structure_stops.insert(name, if grow { "order limit (n_ac + n_c <= N / 3)".into() } else { "smallest order".into() });
                done_dirs.insert(name);
                continue;
            }
            if joint && search.structures().contains(&(layout.n_ac, layout.n_c)) && !at_end(false) {
                continue;
            }
            if let Err(e) = search.ensure_layout(layout) {
                log.structure_stops.insert(name, e.to_string());
                done_dirs.insert(name);
                continue;
            }
            match search.move_to(&best, layout) {
                Some(r) => {
                    let gain = r.score - best.score;
                    if gain > 0.0 {
                        best = r;
                    }
                    if gain > GAIN {
                        progressed = true;
                        // Growing both worked: go on from the new structure in the next round.
                        break;
                    }
                    log.structure_stops.insert(name, format!("gain {gain:.3} nats < {GAIN} nat"));
                    done_dirs.insert(name);
                }
                None => {
                    log.structure_stops.insert(name, "evaluation failed".into());
                    done_dirs.insert(name);
                }
            }
        }
        if !progressed {
            break;
        }
    }
    (best, log)
}
