// Lifted products: many columns filtered through one SISO state-space model.
//
// One invocation per column runs, from zero state over all samples,
//   y[t]   = C x[t] + D u[t]
//   x[t+1] = A x[t] + B u[t]
// in f64, summing in the same order as `StateSpace::filter` on the CPU.
//
// `model` holds A (row-major n x n), then B (n), C (n), D (1).
// `cols` and `outv` hold the columns back to back (column j at j * n_samples).

struct Params {
    n_state: u32,
    n_samples: u32,
    n_cols: u32,
    pad: u32,
}

// Largest state dimension the private state arrays hold (MAX_STATE in lifted.rs).
const MAX_STATE: u32 = 32u;

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> model: array<f64>;
@group(0) @binding(2) var<storage, read> cols: array<f64>;
@group(0) @binding(3) var<storage, read_write> outv: array<f64>;

@compute @workgroup_size(64)
fn filter_columns(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if (j >= params.n_cols) {
        return;
    }
    let n = params.n_state;
    let len = params.n_samples;
    let b0 = n * n;
    let c0 = b0 + n;
    let d = model[c0 + n];
    var x: array<f64, MAX_STATE>;
    var xn: array<f64, MAX_STATE>;
    for (var i = 0u; i < MAX_STATE; i = i + 1u) {
        x[i] = f64(0.0);
        xn[i] = f64(0.0);
    }
    let base = j * len;
    for (var t = 0u; t < len; t = t + 1u) {
        let u = cols[base + t];
        var y = f64(0.0);
        for (var i = 0u; i < n; i = i + 1u) {
            y = y + model[c0 + i] * x[i];
        }
        outv[base + t] = y + d * u;
        for (var i = 0u; i < n; i = i + 1u) {
            var s = f64(0.0);
            let row = i * n;
            for (var k = 0u; k < n; k = k + 1u) {
                s = s + model[row + k] * x[k];
            }
            xn[i] = s + model[b0 + i] * u;
        }
        for (var i = 0u; i < n; i = i + 1u) {
            x[i] = xn[i];
        }
    }
}
