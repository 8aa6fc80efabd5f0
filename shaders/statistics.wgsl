// Square-root statistics of [Phi Y] on the device: the lifted products
// `Phi = J Psi(r)` of one row block, then the block folded into the running
// triangular factor, R <- triu(qr([R; block])) (src/backend/gpu/statistics.rs).
//
// `work` is column-major with leading dimension `ld = p1 + bmax`: R lives in
// rows 0..p1 (upper triangle; the zeros below its diagonal are never
// written), the block of b rows right below it (rows p1..p1 + b). Columns in
// theta order: anti-causal FIR taps (tau = -n_ac .. -1), causal taps
// (0 .. n_c), the nonlinear columns, then Y (column p1 - 1). Everything is
// divided by the provisional column scales (the host pre-divides what it
// packs; the anti-causal columns are divided here).
//
// Entry points, dispatched in this order per block (separate dispatches, so
// the storage writes of one are visible to the next):
//   fill_anticausal  one invocation per anti-causal column: the closed-loop
//                    recursion of `StateSpace::filter` from the state the
//                    previous stretch left (input r(t - tau), zero past the
//                    end), FILTER_ROWS rows per dispatch. (On lavapipe one
//                    invocation filtering more than about 550 rows in one
//                    dispatch gave wrong columns for the printer's loop, with
//                    private or storage state alike; the cause was not found.
//                    Stretches of 256 rows match the CPU to rounding.)
//   fill_rest        one invocation per entry of the other columns (shifts of
//                    J r, the filtered nonlinear columns, Y, packed by the host);
//   col_ss           one workgroup per column: sums of squares of the block;
//   qr_step          Householder step S.j: one workgroup per column c >= j;
//                    each recomputes the reflector of column j (rows j and
//                    p1..p1 + b, the only nonzeros below the diagonal) and
//                    applies it to its own column; workgroup 0 stores the new
//                    diagonal entry, column j itself is not written (it is
//                    read by every workgroup of the dispatch);
//   qr_finish        the diagonal entries into place.
//
// One dispatch per Householder step, as in `evidence.wgsl` (see the note
// there on the single-dispatch loop): each dispatch is its own usage scope,
// so the storage writes of step j are visible to step j + 1, and every
// column of a step runs in its own workgroup, in parallel. Within a step,
// `a_jc` is read by the whole workgroup before the barrier and written by
// invocation 0 after it (reading it after the barrier instead gave wrong
// factors on lavapipe: later SIMD batches saw the updated value).
//
// f64 only: the printer's regressor has a condition number near 1e16.

struct Params {
    // p + 1 columns.
    p1: u32,
    n_ac: u32,
    n_c: u32,
    // Anti-causal plus causal FIR columns.
    n_fir: u32,
    // Rows of this block.
    b: u32,
    // Leading dimension of `work`.
    ld: u32,
    // State dimension of the realisation of J.
    n_state: u32,
    // Index of this trial (its sums of squares go to ss[trial]).
    trial: u32,
}

struct Step {
    j: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

const WG: u32 = 256u;
// Rows one `fill_anticausal` dispatch filters (FILTER_ROWS in statistics.rs).
const FILTER_ROWS: u32 = 256u;

@group(0) @binding(0) var<uniform> P: Params;
// A (row-major n x n), B (n), C (n), D, then 1 / (provisional FIR scale).
@group(0) @binding(1) var<storage, read> model: array<f64>;
// The block's inputs: r(t0 .. t0 + b + n_ac) (zero past the end), then
// g(t0 - n_c .. t0 + b) with g = J r / scale (zero before 0), then each
// nonlinear column (b rows, scaled), then Y (b rows, scaled).
@group(0) @binding(2) var<storage, read> sig: array<f64>;
@group(0) @binding(3) var<storage, read_write> work: array<f64>;
// Filter state of each anti-causal column (n_ac x 2 n_state: current and
// next), carried across blocks.
@group(0) @binding(4) var<storage, read_write> fstate: array<f64>;
// The new diagonal entries (p1), then per trial the sums of squares (p1 each).
@group(0) @binding(5) var<storage, read_write> aux: array<f64>;
@group(0) @binding(6) var<uniform> S: Step;

var<workgroup> red_a: array<f64, 256>;
var<workgroup> red_b: array<f64, 256>;

@compute @workgroup_size(64)
fn fill_anticausal(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if j >= P.n_ac {
        return;
    }
    let n = P.n_state;
    let b0 = n * n;
    let c0 = b0 + n;
    let d = model[c0 + n];
    let inv = model[c0 + n + 1u];
    // Tap tau = j - n_ac: input r(t + lead), lead = n_ac - j.
    let lead = P.n_ac - j;
    // The state lives in this column's two slots of `fstate` (current, next),
    // swapped every step; the current one is slot 0 at block boundaries.
    let s0 = j * 2u * n;
    var cur = s0;
    var nxt = s0 + n;
    let col = j * P.ld + P.p1;
    // Rows FILTER_ROWS * S.j .. of this block (one dispatch per stretch).
    let t0 = S.j * FILTER_ROWS;
    let t1 = min(P.b, t0 + FILTER_ROWS);
    for (var t = t0; t < t1; t = t + 1u) {
        let u = sig[t + lead];
        var y = f64(0.0);
        for (var i = 0u; i < n; i = i + 1u) {
            y = y + model[c0 + i] * fstate[cur + i];
        }
        work[col + t] = (y + d * u) * inv;
        for (var i = 0u; i < n; i = i + 1u) {
            var s = f64(0.0);
            let row = i * n;
            for (var k = 0u; k < n; k = k + 1u) {
                s = s + model[row + k] * fstate[cur + k];
            }
            fstate[nxt + i] = s + model[b0 + i] * u;
        }
        let tmp = cur;
        cur = nxt;
        nxt = tmp;
    }
    if cur != s0 {
        for (var i = 0u; i < n; i = i + 1u) {
            fstate[s0 + i] = fstate[cur + i];
        }
    }
}

// Grid: x over the block's rows, y over the columns n_ac .. p1.
@compute @workgroup_size(64)
fn fill_rest(@builtin(global_invocation_id) gid: vec3<u32>) {
    let t = gid.x;
    let j = P.n_ac + gid.y;
    if t >= P.b || j >= P.p1 {
        return;
    }
    let g0 = P.b + P.n_ac;
    let nl0 = g0 + P.b + P.n_c;
    var v = f64(0.0);
    if j < P.n_fir {
        let tau = j - P.n_ac;
        v = sig[g0 + t + P.n_c - tau];
    } else {
        v = sig[nl0 + (j - P.n_fir) * P.b + t];
    }
    work[j * P.ld + P.p1 + t] = v;
}

// Sum over the workgroup of a and b (call in uniform control flow).
fn wg_sum2(lid: u32, a: f64, b: f64) -> vec2<f64> {
    red_a[lid] = a;
    red_b[lid] = b;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s >> 1u) {
        if lid < s {
            red_a[lid] = red_a[lid] + red_a[lid + s];
            red_b[lid] = red_b[lid] + red_b[lid + s];
        }
        workgroupBarrier();
    }
    let r = vec2<f64>(red_a[0], red_b[0]);
    workgroupBarrier();
    return r;
}

// One workgroup per column.
@compute @workgroup_size(256)
fn col_ss(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let j = wid.x;
    let lid = lid3.x;
    let col = j * P.ld + P.p1;
    var part = f64(0.0);
    for (var t = lid; t < P.b; t = t + WG) {
        let x = work[col + t];
        part = part + x * x;
    }
    let s = wg_sum2(lid, part, f64(0.0));
    if lid == 0u {
        let at = P.p1 + P.trial * P.p1 + j;
        aux[at] = aux[at] + s.x;
    }
}

// Step S.j; workgroup w handles column j + w (w = 0: only the new diagonal).
@compute @workgroup_size(256)
fn qr_step(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let j = S.j;
    let c = j + wid.x;
    let lid = lid3.x;
    let ld = P.ld;
    let cj = j * ld;
    let cc = c * ld;
    let blk = P.p1;
    // sigma = |column j below the diagonal|^2 and, for c > j, the block part of v^T a_c.
    // Read before the barrier: invocation 0 overwrites a_jc after it, and the
    // other invocations of the workgroup need the old value.
    let ajc = work[cc + j];
    var sp = f64(0.0);
    var dp = f64(0.0);
    for (var t = lid; t < P.b; t = t + WG) {
        let v = work[cj + blk + t];
        sp = sp + v * v;
        dp = dp + v * work[cc + blk + t];
    }
    let sums = wg_sum2(lid, sp, dp);
    let sigma = sums.x;
    let x0 = work[cj + j];
    let norm = sqrt(x0 * x0 + sigma);
    let alpha = select(select(norm, -norm, x0 > 0.0), x0, sigma == 0.0);
    if c == j {
        if lid == 0u {
            aux[j] = alpha;
        }
        return;
    }
    if sigma == 0.0 {
        return;
    }
    let v0 = x0 - alpha;
    let beta = 2.0 / (v0 * v0 + sigma);
    let f = beta * (v0 * ajc + sums.y);
    if lid == 0u {
        work[cc + j] = ajc - f * v0;
    }
    for (var t = lid; t < P.b; t = t + WG) {
        work[cc + blk + t] = work[cc + blk + t] - f * work[cj + blk + t];
    }
}

@compute @workgroup_size(64)
fn qr_finish(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if j >= P.p1 {
        return;
    }
    work[j * P.ld + j] = aux[j];
}
