// Batched square-root evidence (Chen and Ljung).
//
// Entry points, dispatched in this order per chunk of candidates:
//   form_w   (mode 1) D W from the closed form, grid (entries, candidates);
//   form_w_obf (mode 3) D W from the OBF poles, one invocation per candidate and side;
//   form_m   M below, grid (entries, candidates);
//   step     one Householder step S.j, one workgroup per candidate, m dispatches;
//   residual the residual, one workgroup per candidate.
//
// Why one dispatch per step (the single-dispatch loop that gave wrong
// results on lavapipe for m >= 90). A loop over all steps inside one
// dispatch needs, at the end of every step, (a) `storageBarrier`: the
// columns live in a storage buffer, and `workgroupBarrier` orders only
// workgroup memory, so without it an invocation may read a column entry
// another invocation of the workgroup has not yet written back; and (b) every
// barrier in uniform control flow: WGSL makes a barrier undefined when the
// loop's trip count, or a branch or early `return` before it, depends on
// per-invocation values (`local_invocation_id`, a column index derived from
// it, a data-dependent test), and naga does not reject every such case.
// Tried again here (December 2026, wgpu 30, lavapipe/LLVM 15): a `factor`
// entry looping over j with `householder(g, lid, j)` (all bounds uniform)
// and `storageBarrier(); workgroupBarrier();` after each step was correct
// for TC at m = 202 but still returned non-finite pivots for a dense
// full-rank factor (a compressed OBF + TC sum, m = 202, every column k rows
// long), also with the barrier pair before each step as well, while the
// per-step design was right on every case. The same driver gave wrong
// columns when one invocation of `statistics.wgsl` filtered more than about
// 550 rows in one dispatch; both point at lavapipe's handling of long
// workgroups rather than at WGSL's rules, and were not traced further. The
// per-step design was also as fast or faster on lavapipe (TC at n_theta =
// 202: 35 to 39 evaluations/s against 33 to 34; OBF 8 + 8: 540 to 550
// against 510 to 520), so it is the one kept. (A per-step hazard of the
// same kind is avoided in `statistics.wgsl`: an entry a whole workgroup
// reads must be read before the barrier that precedes its update.)
//
// For candidate g of a dispatch:
//   B = R_Phi (D W)            (k x m, R_Phi upper triangular, column-major)
//   M = [[B, r_y], [I_m, 0]]   ((k + m) x (m + 1), in the candidate's scratch)
// is triangularised by Householder reflections that skip the structural
// zeros exactly as `evidence::sqrt::triangularise` does (profiled ratio form,
// unit noise). The output row of the candidate holds the m pivots T_jj and,
// last, the residual T[m, m]^2; the host takes the logarithms (Vulkan has no
// f64 `log`).
//
// W comes from one of three places (`mode`):
//   0: the host packs D W (p x m, column-major) per candidate into `cand`
//      (SS, kernel sums);
//   1: TC/DC closed form built here from 12 numbers per candidate:
//      per side (causal, anti-causal) sqrt(lambda), a, b, s, then sqrt(alpha):
//      W[r, c] = sqrt(lambda) a^i b^d s_j (s_j = 1 at the recursion end),
//      TC: a = b = sqrt(beta), s = sqrt(1 - beta); DC: a = sqrt(beta),
//      b = rho, s = sqrt(1 - rho^2) (see src/kernel/tc.rs and dc.rs);
//      identity is a = 1, b = 0, s = 1;
//   3: OBF built here from its poles (form_w_obf), OBF_LEN numbers per
//      candidate: sqrt(alpha), lambda, decay, functions_c, functions_ac,
//      groups_c, groups_ac, then MAX_GROUPS groups (re, im, pair) per side:
//      the recursion of `kernel::obf::side_columns`, one invocation per
//      candidate and side.
//
// The host replaces the alias below to build the f32 variant.
alias real = f64;

struct Params {
    k: u32,
    p: u32,
    m: u32,
    upper: u32,
    mode: u32,
    n_ac: u32,
    n_c: u32,
    n_cand: u32,
    stride: u32,
    // Numbers per output row: m + 1, or m + 10 with the gradient's contractions.
    out_stride: u32,
    // Samples N of the statistics (the gradient's N / q).
    n_samples: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
// R column-major (k x (p+1)), then the row scales (p), then y_scale.
@group(0) @binding(1) var<storage, read> stats: array<real>;
// Per candidate: D W (mode 0, p * m) or 12 closed-form numbers (mode 1).
@group(0) @binding(2) var<storage, read> cand: array<real>;
// Per candidate: M ((k + m) * (m + 1)), then (modes 1, 3) D W (p x m), then
// (mode 3) the all-pass recursion state of each side (p each) or (gradient
// groups, mode 1) the gradient's region (`grad_at`).
@group(0) @binding(3) var<storage, read_write> scratch: array<real>;
// Per candidate: m pivots then the residual.
@group(0) @binding(4) var<storage, read_write> outv: array<real>;
// The Householder step of a `step` dispatch, or the row of a `g_inv` or
// `g_pull` dispatch (dynamic offset per dispatch).
@group(0) @binding(5) var<uniform> S: Step;

struct Step {
    j: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

const WG: u32 = 64u;
var<workgroup> red: array<real, 64>;

// Sum over the workgroup (call in uniform control flow).
fn wg_sum(lid: u32, x: real) -> real {
    red[lid] = x;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s >> 1u) {
        if lid < s {
            red[lid] = red[lid] + red[lid + s];
        }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();
    return r;
}

// x^n for an integer n by repeated squaring (0^0 = 1).
fn ipow(x: real, n: u32) -> real {
    var r = real(1.0);
    var b = x;
    var e = n;
    loop {
        if e == 0u {
            break;
        }
        if (e & 1u) == 1u {
            r = r * b;
        }
        b = b * b;
        e = e >> 1u;
    }
    return r;
}

// Entry (r, c) of the TC/DC factor (upper triangular, r <= c) of candidate g.
fn w_closed(g: u32, r: u32, c: u32) -> real {
    let nt = P.n_ac + P.n_c + 1u;
    let o = g * 12u;
    if r >= nt || c >= nt {
        if r == c {
            return cand[o + 8u];
        }
        return real(0.0);
    }
    if r >= P.n_ac {
        if c < r {
            return real(0.0);
        }
        let i = r - P.n_ac;
        let d = c - r;
        let s = select(cand[o + 3u], real(1.0), c - P.n_ac == P.n_c);
        return cand[o] * ipow(cand[o + 1u], i) * ipow(cand[o + 2u], d) * s;
    }
    if c >= P.n_ac || c < r {
        return real(0.0);
    }
    let i = P.n_ac - 1u - r;
    let d = c - r;
    let s = select(cand[o + 7u], real(1.0), c == P.n_ac - 1u);
    return cand[o + 4u] * ipow(cand[o + 5u], i) * ipow(cand[o + 6u], d) * s;
}

const OBF_LEN: u32 = 55u;
const MAX_GROUPS: u32 = 8u;

// One side of an OBF factor (side 0 causal, 1 anti-causal) of candidate g into
// D W: every function column of that side (zeros outside the side's rows),
// and for side 0 the sqrt(alpha) columns of the nonlinear block.
@compute @workgroup_size(64)
fn form_w_obf(@builtin(global_invocation_id) gid: vec3<u32>) {
    let g = gid.x / 2u;
    let side = gid.x % 2u;
    if g >= P.n_cand {
        return;
    }
    let sh = shape(g);
    let p = sh.p;
    let o = g * OBF_LEN;
    let rs0 = sh.k * (p + 1u);
    let ys = stats[rs0 + p];
    let count_c = u32(cand[o + 3u]);
    let count = u32(cand[o + 3u + side]);
    let ng = u32(cand[o + 5u + side]);
    let col0 = select(0u, count_c, side == 1u);
    let gb = o + 7u + side * MAX_GROUPS * 3u;
    let n = select(P.n_c, P.n_ac + 1u, side == 1u);
    let nt = P.n_ac + P.n_c + 1u;
    let mf = count_c + u32(cand[o + 4u]);
    for (var c = col0; c < col0 + count; c = c + 1u) {
        for (var l = 0u; l < p; l = l + 1u) {
            scratch[sh.wbase + c * p + l] = real(0.0);
        }
    }
    if side == 0u {
        for (var c = mf; c < sh.m; c = c + 1u) {
            for (var l = 0u; l < p; l = l + 1u) {
                scratch[sh.wbase + c * p + l] = real(0.0);
            }
            let l = nt + (c - mf);
            scratch[sh.wbase + c * p + l] = cand[o] * stats[rs0 + l] * ys;
        }
    }
    if ng == 0u || count == 0u {
        return;
    }
    // a: the all-pass product of the previous groups applied to an impulse, t = 0..n-1.
    let ab = sh.wbase + p * sh.m + side * p;
    scratch[ab] = real(1.0);
    for (var t = 1u; t < n; t = t + 1u) {
        scratch[ab + t] = real(0.0);
    }
    var weight = cand[o + 1u];
    let decay = cand[o + 2u];
    var f = 0u;
    var gi = 0u;
    loop {
        if f >= count {
            break;
        }
        let q = gb + (gi % ng) * 3u;
        gi = gi + 1u;
        let re = cand[q];
        let im = cand[q + 1u];
        let sw = sqrt(weight);
        if cand[q + 2u] == real(0.0) {
            let c = sqrt(real(1.0) - re * re);
            var y = real(0.0);
            for (var t = 0u; t < n; t = t + 1u) {
                y = re * y + c * scratch[ab + t];
                let row = select(P.n_ac + 1u + t, P.n_ac - t, side == 1u);
                scratch[sh.wbase + (col0 + f) * p + row] = y * sw * stats[rs0 + row] * ys;
            }
            // b[t] = x b[t-1] + a[t-1] - x a[t], in place.
            var pa = real(0.0);
            var pb = real(0.0);
            for (var t = 0u; t < n; t = t + 1u) {
                let at = scratch[ab + t];
                let bt = re * pb + pa - re * at;
                scratch[ab + t] = bt;
                pa = at;
                pb = bt;
            }
            weight = weight * decay;
            f = f + 1u;
        } else {
            let m2 = re * re + im * im;
            let c = sqrt(real(1.0) - m2);
            // The exact Gram matrix of (Re phi, Im phi) and its Cholesky factor (as side_columns).
            let x2r = re * re - im * im;
            let x2i = im * re + re * im;
            let dr = real(1.0) - x2r;
            let di = -x2i;
            let two_im = im * real(2.0);
            let hr0 = two_im * im;
            let hi0 = -(two_im * re);
            let dd = dr * dr + di * di;
            let nr = hr0 * dr - hi0 * (-di);
            let ni = hr0 * (-di) + hi0 * dr;
            let hr = nr / dd;
            let hi = ni / dd;
            let g11 = real(1.0) - hr * real(0.5);
            let g12 = -(hi * real(0.5));
            let l11 = sqrt(g11);
            let l21 = g12 / l11;
            let l22 = im / (sqrt(dd) * l11);
            var yr = real(0.0);
            var yi = real(0.0);
            for (var t = 0u; t < n; t = t + 1u) {
                let nyr = re * yr - im * yi + c * scratch[ab + t];
                let nyi = re * yi + im * yr;
                yr = nyr;
                yi = nyi;
                let p1 = yr / l11;
                let p2 = (yi - l21 * p1) / l22;
                let row = select(P.n_ac + 1u + t, P.n_ac - t, side == 1u);
                let sc = sw * stats[rs0 + row] * ys;
                scratch[sh.wbase + (col0 + f) * p + row] = p1 * sc;
                scratch[sh.wbase + (col0 + f + 1u) * p + row] = p2 * sc;
            }
            // Second-order real all-pass, in place.
            let r2 = re * real(2.0);
            var a1 = real(0.0);
            var a2 = real(0.0);
            var b1 = real(0.0);
            var b2 = real(0.0);
            for (var t = 0u; t < n; t = t + 1u) {
                let at = scratch[ab + t];
                let bt = r2 * b1 - m2 * b2 + m2 * at - r2 * a1 + a2;
                scratch[ab + t] = bt;
                a2 = a1;
                a1 = at;
                b2 = b1;
                b1 = bt;
            }
            weight = weight * decay * decay;
            f = f + 2u;
        }
    }
}

// Shapes shared by the entry points.
struct Shape {
    k: u32,
    p: u32,
    m: u32,
    cols: u32,
    rows: u32,
    base: u32,
    wbase: u32,
    ob: u32,
    upper: bool,
}

fn shape(g: u32) -> Shape {
    let rows = P.k + P.m;
    let cols = P.m + 1u;
    let base = g * P.stride;
    return Shape(P.k, P.p, P.m, cols, rows, base, base + rows * cols, g * P.out_stride, P.upper == 1u);
}

// Mode 1: D W (p x m) into the candidate's scratch. Grid: x over entries, y = candidate.
@compute @workgroup_size(64)
fn form_w(@builtin(global_invocation_id) gid: vec3<u32>) {
    let g = gid.y;
    let sh = shape(g);
    let e = gid.x;
    if g >= P.n_cand || e >= sh.p * sh.m {
        return;
    }
    let c = e / sh.p;
    let l = e % sh.p;
    let rs0 = sh.k * (sh.p + 1u);
    var w = real(0.0);
    if !sh.upper || l <= c {
        w = w_closed(g, l, c) * stats[rs0 + l] * stats[rs0 + sh.p];
    }
    scratch[sh.wbase + e] = w;
}

// M = [[R_Phi D W, r_y], [I_m, 0]]. Grid: x over the (k + m) x (m + 1) entries, y = candidate.
@compute @workgroup_size(64)
fn form_m(@builtin(global_invocation_id) gid: vec3<u32>) {
    let g = gid.y;
    let sh = shape(g);
    let e = gid.x;
    if g >= P.n_cand || e >= sh.rows * sh.cols {
        return;
    }
    let c = e / sh.rows;
    let i = e % sh.rows;
    var v = real(0.0);
    if c == sh.m {
        if i < sh.k {
            v = stats[sh.p * sh.k + i];
        }
    } else if i >= sh.k {
        v = select(real(0.0), real(1.0), i - sh.k == c);
    } else {
        let lmax = select(sh.p, min(c + 1u, sh.p), sh.upper);
        if P.mode != 0u {
            let wsrc = sh.wbase + c * sh.p;
            for (var l = i; l < lmax; l = l + 1u) {
                v = v + stats[l * sh.k + i] * scratch[wsrc + l];
            }
        } else {
            let wsrc = (g * sh.m + c) * sh.p;
            for (var l = i; l < lmax; l = l + 1u) {
                v = v + stats[l * sh.k + i] * cand[wsrc + l];
            }
        }
    }
    scratch[sh.base + e] = v;
}

// Householder step S.j of every candidate; one workgroup per candidate.
// The reflector is column j itself (rows lo..hi) with v0 = x0 - alpha at
// row j; column j is not needed afterwards and is left as it is.
@compute @workgroup_size(64)
fn step(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let g = wid.x;
    if g >= P.n_cand {
        return;
    }
    let sh = shape(g);
    let lid = lid3.x;
    let j = S.j;
    let base = sh.base;
    let rows = sh.rows;
    let cols = sh.cols;
    let lo = select(j + 1u, sh.k, sh.upper);
    let hi = sh.k + min(j + 1u, sh.m);
    let cj = base + j * rows;
    var part = real(0.0);
    for (var r = lo + lid; r < hi; r = r + WG) {
        let x = scratch[cj + r];
        part = part + x * x;
    }
    let sigma = wg_sum(lid, part);
    let x0 = scratch[cj + j];
    let norm = sqrt(x0 * x0 + sigma);
    let alpha = select(select(norm, -norm, x0 > 0.0), x0, sigma == 0.0);
    let v0 = x0 - alpha;
    let vtv = v0 * v0 + sigma;
    let beta = select(2.0 / vtv, real(0.0), sigma == 0.0);
    if lid == 0u {
        outv[sh.ob + j] = alpha;
    }
    let ncol = cols - j - 1u;
    let tpc = 1u << firstLeadingBit(max(1u, WG / ncol));
    if tpc == 1u {
        for (var c = j + 1u + lid; c < cols; c = c + WG) {
            let cc = base + c * rows;
            var s = v0 * scratch[cc + j];
            for (var r = lo; r < hi; r = r + 1u) {
                s = s + scratch[cj + r] * scratch[cc + r];
            }
            let f = beta * s;
            scratch[cc + j] = scratch[cc + j] - f * v0;
            for (var r = lo; r < hi; r = r + 1u) {
                scratch[cc + r] = scratch[cc + r] - f * scratch[cj + r];
            }
        }
    } else {
        let grp = lid / tpc;
        let sub = lid % tpc;
        let c = j + 1u + grp;
        let live = c < cols;
        let cc = base + min(c, cols - 1u) * rows;
        var s = real(0.0);
        if live {
            if sub == 0u {
                s = v0 * scratch[cc + j];
            }
            for (var r = lo + sub; r < hi; r = r + tpc) {
                s = s + scratch[cj + r] * scratch[cc + r];
            }
        }
        red[lid] = s;
        workgroupBarrier();
        for (var st = tpc / 2u; st > 0u; st = st >> 1u) {
            if sub < st {
                red[lid] = red[lid] + red[lid + st];
            }
            workgroupBarrier();
        }
        let f = beta * red[grp * tpc];
        if live {
            if sub == 0u {
                scratch[cc + j] = scratch[cc + j] - f * v0;
            }
            for (var r = lo + sub; r < hi; r = r + tpc) {
                scratch[cc + r] = scratch[cc + r] - f * scratch[cj + r];
            }
        }
    }
}

// The residual: what is left of r_y below row m. One workgroup per candidate.
@compute @workgroup_size(64)
fn residual(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let g = wid.x;
    if g >= P.n_cand {
        return;
    }
    let sh = shape(g);
    let lid = lid3.x;
    let yb = sh.base + sh.m * sh.rows;
    var part = real(0.0);
    for (var r = sh.m + lid; r < sh.rows; r = r + WG) {
        let x = scratch[yb + r];
        part = part + x * x;
    }
    let rest = wg_sum(lid, part);
    if lid == 0u {
        outv[sh.ob + sh.m] = rest;
    }
}

// ---------------------------------------------------------------- gradient
//
// The gradient of the profiled log evidence for closed-form factors (mode 1,
// square upper triangular: k = p + 1, m = p), after `residual`, pulled back
// through W as `evidence::bank` does on the CPU (src/evidence/pullback.rs):
// with A = B^T B + I = T^T T (unit noise, ratio form), w = T^-1 T[.., m] and
// q = T[m, m]^2, the sensitivity of the log evidence to B satisfies
//   B^T G_B = C = (N / q) w w^T - I + T^-1 T^-T   (m x m, symmetric),
// and since dB = B W^-1 dW, <G_B, dB> = <W^-T C, dW>. So the sensitivity to W
// is G_W = W^-T C: it never meets the statistics' triangle R_Phi (whose
// condition number reaches 1e16 on the printer, where the direct form
// D R_Phi^T G_B was off by more than the gradient itself). The scratch holds
// D W (D = the statistics' row scales times y_scale), so W^-T = D (D W)^-T and
//   G_W = D Y,  (D W)^T Y = C.
// Only the upper triangle of G_W is needed (dW is upper triangular like W),
// and (D W)^T is lower triangular, so column j of Y above the diagonal
// (rows 0..=j) needs only C[0..=j, j]: the upper triangle of C.
// Passes:
//   T^-1 by back substitution, one dispatch per row (g_inv, m dispatches),
//   w (g_sol), the upper triangle of C (g_c),
//   the upper triangle of Y by forward substitution with (D W)^T in place of
//   C, one dispatch per row (g_pull, m dispatches),
// then (g_contract) the contractions of G_W = D Y with the derivatives of W in
// its nine closed-form numbers: per side d/d sqrt(lambda), d/da, d/db, d/ds,
// and the sum of G_W over the nonlinear diagonal (d/d sqrt(alpha)). The
// host maps them to the coordinates with the family's Jacobian, and sends
// to the CPU the candidates whose W has pivots too far apart for the pull-back
// (`pullback::MIN_PIVOT_RATIO`, where the CPU uses its direct form). In each
// dispatch every invocation writes entries no other invocation of the
// dispatch reads, so no barrier is needed but the reductions' (in uniform
// control flow), and no invocation loops over more than O(m) entries. The
// region of candidate g sits after D W in its scratch: T^-1 (m x m), w (m),
// C then Y (m x m). Output row: m pivots, residual, nine contractions.

struct Grad {
    tinv: u32,
    sol: u32,
    gw: u32,
}

fn grad_at(sh: Shape) -> Grad {
    let m = sh.m;
    let t0 = sh.wbase + sh.p * m;
    let s0 = t0 + m * m;
    return Grad(t0, s0, s0 + m);
}

// T[r, c] of the triangularised candidate (the pivots are in the output row).
fn t_at(sh: Shape, r: u32, c: u32) -> real {
    if r == c {
        return outv[sh.ob + r];
    }
    return scratch[sh.base + c * sh.rows + r];
}

// Row S.j of T^-1 (back substitution, one dispatch per row from the last to
// the first): T^-1[r, c] = (delta_rc - sum over r < l <= c of T[r, l]
// T^-1[l, c]) / T[r, r], zeros below the diagonal; the rows below r come
// from the earlier dispatches. Grid: x over the m columns, y = candidate.
// (One invocation per column over all rows, in one dispatch, gave wrong
// columns on lavapipe for m > 256: see the note on long workgroups above.)
@compute @workgroup_size(64)
fn g_inv(@builtin(global_invocation_id) gid: vec3<u32>) {
    let g = gid.y;
    let sh = shape(g);
    let c = gid.x;
    if g >= P.n_cand || c >= sh.m {
        return;
    }
    let gr = grad_at(sh);
    let m = sh.m;
    let r = S.j;
    let col = gr.tinv + c * m;
    if c < r {
        scratch[col + r] = real(0.0);
        return;
    }
    var s = select(real(0.0), real(1.0), r == c);
    for (var l = r + 1u; l <= c; l = l + 1u) {
        s = s - t_at(sh, r, l) * scratch[col + l];
    }
    scratch[col + r] = s / t_at(sh, r, r);
}

// w = T^-1 T[.., m]. Grid: x over m entries, y = candidate.
@compute @workgroup_size(64)
fn g_sol(@builtin(global_invocation_id) gid: vec3<u32>) {
    let g = gid.y;
    let sh = shape(g);
    let i = gid.x;
    if g >= P.n_cand || i >= sh.m {
        return;
    }
    let gr = grad_at(sh);
    var v = real(0.0);
    for (var c = i; c < sh.m; c = c + 1u) {
        v = v + scratch[gr.tinv + c * sh.m + i] * t_at(sh, c, sh.m);
    }
    scratch[gr.sol + i] = v;
}

// Upper triangle of C = (N / q) w w^T - I + T^-1 T^-T (zeros below). Grid: x over m * m entries, y = candidate.
@compute @workgroup_size(64)
fn g_c(@builtin(global_invocation_id) gid: vec3<u32>) {
    let g = gid.y;
    let sh = shape(g);
    let e = gid.x;
    if g >= P.n_cand || e >= sh.m * sh.m {
        return;
    }
    let gr = grad_at(sh);
    let j = e / sh.m;
    let i = e % sh.m;
    if i > j {
        scratch[gr.gw + e] = real(0.0);
        return;
    }
    let nq = real(P.n_samples) / outv[sh.ob + sh.m];
    // (T^-1 T^-T)[i, j] = sum over l >= j of T^-1[i, l] T^-1[j, l] (T^-1 upper, i <= j).
    var a = real(0.0);
    for (var l = j; l < sh.m; l = l + 1u) {
        a = a + scratch[gr.tinv + l * sh.m + i] * scratch[gr.tinv + l * sh.m + j];
    }
    let id = select(real(0.0), real(1.0), i == j);
    scratch[gr.gw + e] = nq * scratch[gr.sol + i] * scratch[gr.sol + j] - id + a;
}

// Row S.j of Y = (D W)^-T C in place of C's upper triangle (forward
// substitution, one dispatch per row from the first to the last): for
// column j >= i = S.j, Y[i, j] = (C[i, j] - sum over l < i of (D W)[l, i]
// Y[l, j]) / (D W)[i, i]; the rows above i come from the earlier
// dispatches. G_W = D Y is formed in g_contract. Grid: x over the m
// columns, y = candidate.
@compute @workgroup_size(64)
fn g_pull(@builtin(global_invocation_id) gid: vec3<u32>) {
    let g = gid.y;
    let sh = shape(g);
    let j = gid.x;
    let i = S.j;
    if g >= P.n_cand || j >= sh.m || j < i {
        return;
    }
    let gr = grad_at(sh);
    let col = gr.gw + j * sh.m;
    // Column i of D W.
    let dw = sh.wbase + i * sh.p;
    var s = scratch[col + i];
    for (var l = 0u; l < i; l = l + 1u) {
        s = s - scratch[dw + l] * scratch[col + l];
    }
    scratch[col + i] = s / scratch[dw + i];
}

// The derivatives of W[r, c] (upper, inside the FIR block) in the four numbers
// of its side: d/d sqrt(lambda), d/da, d/db, d/ds (W = sqrt(lambda) a^i b^d s_j).
fn w_partials(g: u32, r: u32, c: u32) -> vec4<real> {
    let o = g * 12u;
    var q = 0u;
    var i = 0u;
    var end = false;
    if r >= P.n_ac {
        i = r - P.n_ac;
        end = c - P.n_ac == P.n_c;
    } else {
        q = 4u;
        i = P.n_ac - 1u - r;
        end = c == P.n_ac - 1u;
    }
    let d = c - r;
    let sl = cand[o + q];
    let a = cand[o + q + 1u];
    let b = cand[o + q + 2u];
    let sj = select(cand[o + q + 3u], real(1.0), end);
    let ai = ipow(a, i);
    let bd = ipow(b, d);
    let da = select(real(0.0), real(i) * ipow(a, max(i, 1u) - 1u), i > 0u);
    let db = select(real(0.0), real(d) * ipow(b, max(d, 1u) - 1u), d > 0u);
    let ds = select(sl * ai * bd, real(0.0), end);
    return vec4<real>(ai * bd * sj, sl * da * bd * sj, sl * ai * db * sj, ds);
}

// The nine contractions of G_W = D Y (m x m, upper triangle; m = p). One workgroup per candidate.
@compute @workgroup_size(64)
fn g_contract(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let g = min(wid.x, P.n_cand - 1u);
    let live = wid.x < P.n_cand;
    let sh = shape(g);
    let gr = grad_at(sh);
    let lid = lid3.x;
    let nt = P.n_ac + P.n_c + 1u;
    let rs0 = sh.k * (sh.p + 1u);
    let ys = stats[rs0 + sh.p];
    var causal = vec4<real>(real(0.0), real(0.0), real(0.0), real(0.0));
    var anti = vec4<real>(real(0.0), real(0.0), real(0.0), real(0.0));
    var alpha = real(0.0);
    for (var e = lid; e < sh.m * sh.m; e = e + WG) {
        let c = e / sh.m;
        let r = e % sh.m;
        if r > c {
            continue;
        }
        // G_W[r, c] = D_r Y[r, c].
        let v = scratch[gr.gw + e] * stats[rs0 + r] * ys;
        if c >= nt {
            if r == c {
                alpha = alpha + v;
            }
            continue;
        }
        let side_c = r >= P.n_ac;
        if side_c != (c >= P.n_ac) {
            continue;
        }
        let w = w_partials(g, r, c) * v;
        if side_c {
            causal = causal + w;
        } else {
            anti = anti + w;
        }
    }
    let s0 = wg_sum(lid, causal.x);
    let s1 = wg_sum(lid, causal.y);
    let s2 = wg_sum(lid, causal.z);
    let s3 = wg_sum(lid, causal.w);
    let s4 = wg_sum(lid, anti.x);
    let s5 = wg_sum(lid, anti.y);
    let s6 = wg_sum(lid, anti.z);
    let s7 = wg_sum(lid, anti.w);
    let s8 = wg_sum(lid, alpha);
    if lid == 0u && live {
        let o = sh.ob + sh.m + 1u;
        outv[o] = s0;
        outv[o + 1u] = s1;
        outv[o + 2u] = s2;
        outv[o + 3u] = s3;
        outv[o + 4u] = s4;
        outv[o + 5u] = s5;
        outv[o + 6u] = s6;
        outv[o + 7u] = s7;
        outv[o + 8u] = s8;
    }
}
