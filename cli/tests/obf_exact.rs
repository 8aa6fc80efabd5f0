//! Issue 20 item 16: `kilc-tune evidence` for the paper's OBF kernel at
//! `lambda` = 1e15 and `gamma` = 4e-10 m^2 (alone and summed with TC), against
//! an independent double-double evaluation of the N-space form
//! `log N(Y; 0, Phi K Phi^T + gamma I_N)`.
//!
//! Independent of the library's evidence code: the oracle builds, in
//! double-double (`tests/common/dd.rs`), the closed-loop impulse response of
//! `SP = P / (1 + P C)` from the printer's transfer functions (polynomials
//! multiplied out, difference equation), the regressor `Phi = J Psi` by
//! direct convolution, the OBF functions as impulse responses of their
//! rational transfer functions (one difference equation each, numerator and
//! denominator multiplied out: not the library's recursion), the TC kernel
//! from its formula, then `Sigma` (N x N) and its Cholesky factor. The data
//! (`r`, `e`, `f = 0`) are f64 inputs, made with the library's simulation
//! helpers; they reach the command as a CSV file.
//!
//! At these settings the f64 square-root path (the statistics `R` of
//! `[Phi Y]`, `B = R W`) is off by ~1e-3 nats on this record: the evidence is
//! sensitive to unstructured f64 perturbations of `Phi` (see
//! `src/evidence/refined.rs`). The command's value must be within [`TOL`].
//!
//! Run: `cargo test --release --test obf_exact -- --nocapture` (the oracle is
//! O(N^3) in double-double; it is skipped in unoptimised builds).
#[path = "../../tests/common/mod.rs"]
mod common;
use common::lcg::Lcg;

use common::dd::{self, Dd};
use kilc::basis::Nonlinear;

const TS: f64 = 1e-3;
const N_AC: usize = 100;
const N_C: usize = 100;
const ALPHA: f64 = 0.04;
const GAMMA: f64 = 4e-10;
const LAMBDA: f64 = 1e15;
const DECAY: f64 = 0.8;
const FUNCTIONS: usize = 4;
const CAUSAL: [f64; 2] = [0.141, -0.0905];
/// `1 / -29.8` and `1 / -1.46` as the issue's configuration writes them.
const ANTICAUSAL: [f64; 2] = [-0.03355704697986577, -0.684931506849315];
/// Required agreement with the oracle, in nats: far below the issue's
/// `1e-6 N` (4.8e-4 here). Measured: 9.2e-7 (OBF) and 7.1e-7 (OBF + TC),
/// what remains being the f64 log determinant's rounding (it varies with the
/// f64 path's operation order, hence the margin); the f64 square-root path
/// alone (main before the fix) misses by 5.9e-3 and 1.2e-5.
const TOL: f64 = 4e-6;

// ---------------------------------------------------------------- data

/// A first printer trial (`f = 0`): two 0.3 m cubic moves, `e = S r` minus the
/// response to 0.3 V of Coulomb friction, plus 1e-5 m of noise. N = 480.
fn trial() -> (Vec<f64>, Vec<f64>) {
    let r = common::printer::out_and_back(0.04, 0.16, TS);
    let cl = common::printer::closed_loop();
    let friction: Vec<f64> = Nonlinear::Coulomb.column(&r, TS).iter().map(|s| 0.3 * s).collect();
    let (sr, jv) = (cl.apply_s(&r), cl.apply_sp(&friction));
    let mut rng = Lcg(20);
    let e = (0..r.len()).map(|t| sr[t] - jv[t] + 1e-5 * rng.box_muller()).collect();
    (r, e)
}

// ---------------------------------------------------------------- the oracle

fn poly_mul(a: &[Dd], b: &[Dd]) -> Vec<Dd> {
    let mut out = vec![Dd::ZERO; a.len() + b.len() - 1];
    for (i, &x) in a.iter().enumerate() {
        for (j, &y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

/// Impulse response (`t = 0..n`) of `num(q) / den(q)`, polynomials in the
/// delay `q = z^-1` (ascending powers), `den[0] != 0`.
fn impulse(num: &[Dd], den: &[Dd], n: usize) -> Vec<Dd> {
    let mut h = vec![Dd::ZERO; n];
    for t in 0..n {
        let mut s = num.get(t).copied().unwrap_or(Dd::ZERO);
        for (i, &d) in den.iter().enumerate().skip(1).take(t) {
            s -= d * h[t - i];
        }
        h[t] = s / den[0];
    }
    h
}

/// `(1 - x q)` and friends as polynomials in `q`.
fn lin(c0: f64, c1: f64) -> Vec<Dd> {
    vec![Dd::new(c0), Dd::new(c1)]
}

/// Impulse response of the printer's `SP = P / (1 + P C)` (DESIGN.md section
/// 6, the f64 values of `experiments/printer/model.toml`), in double-double.
///
/// In `q = z^-1`: `P = g q^3 prod (1 - z_i q) / prod (1 - p_i q)` (4 zeros, 7
/// poles), `C = (109 + 4.28 q - 104 q^2) / (1 - 1.65 q + 0.704 q^2)`, so
/// `SP = Pn Cd / (Pd Cd + Pn Cn)`.
fn sp_impulse(n: usize) -> Vec<Dd> {
    let mut pn = vec![Dd::ZERO, Dd::ZERO, Dd::ZERO, Dd::new(2.941176470588235e-9)];
    for z in [-29.8, -1.46, 0.141, -0.0905] {
        pn = poly_mul(&pn, &lin(1.0, -z));
    }
    let mut pd = vec![Dd::new(1.0)];
    for p in [0.0, 0.0, 0.0, 1.0, 1.0] {
        pd = poly_mul(&pd, &lin(1.0, -p));
    }
    let (re, im) = (Dd::new(0.835), Dd::new(0.43448245073880715));
    pd = poly_mul(&pd, &[Dd::new(1.0), -re.mul_f64(2.0), re * re + im * im]);
    let cn = [Dd::new(109.0), Dd::new(4.28), Dd::new(-104.0)];
    let cd = [Dd::new(1.0), Dd::new(-1.65), Dd::new(0.704)];
    let num = poly_mul(&pn, &cd);
    let a = poly_mul(&pd, &cd);
    let b = poly_mul(&pn, &cn);
    let den: Vec<Dd> =
        (0..a.len().max(b.len())).map(|i| a.get(i).copied().unwrap_or(Dd::ZERO) + b.get(i).copied().unwrap_or(Dd::ZERO)).collect();
    impulse(&num, &den, n)
}

/// `h * u`, truncated to `u.len()` samples.
fn convolve(h: &[Dd], u: &[f64]) -> Vec<Dd> {
    (0..u.len())
        .map(|t| {
            let mut s = Dd::ZERO;
            for k in 0..=t {
                if u[t - k] != 0.0 {
                    s += h[k].mul_f64(u[t - k]);
                }
            }
            s
        })
        .collect()
}

/// The OBF functions of one side, `t = 1..=n`, unweighted: the impulse
/// responses of `psi_k = sqrt(1 - x_k^2) q prod_{i<k} (q - x_i) / prod_{i<=k} (1 - x_i q)`
/// (DESIGN.md section 2 with `q = z^-1`, real poles cycling through `poles`).
fn obf_functions(poles: &[f64], count: usize, n: usize) -> Vec<Vec<Dd>> {
    (0..count)
        .map(|k| {
            let xk = poles[k % poles.len()];
            let mut num = vec![Dd::ZERO, (Dd::ONE - Dd::new(xk) * Dd::new(xk)).sqrt()];
            let mut den = vec![Dd::ONE];
            for i in 0..k {
                let xi = poles[i % poles.len()];
                num = poly_mul(&num, &lin(-xi, 1.0));
                den = poly_mul(&den, &lin(1.0, -xi));
            }
            den = poly_mul(&den, &lin(1.0, -xk));
            impulse(&num, &den, n + 1)[1..].to_vec()
        })
        .collect()
}

/// The N-space log evidence `log N(y; 0, Sigma)` by a double-double Cholesky
/// of `sigma` (lower triangle, row-major N x N, overwritten).
fn nspace_log_evidence(sigma: &mut [Dd], y: &[f64]) -> Dd {
    let n = y.len();
    for j in 0..n {
        let mut d = sigma[j * n + j];
        for k in 0..j {
            d -= sigma[j * n + k] * sigma[j * n + k];
        }
        assert!(d.hi > 0.0, "Sigma is not positive definite at {j}");
        let ljj = d.sqrt();
        sigma[j * n + j] = ljj;
        for i in j + 1..n {
            let (ri, rj) = (i * n, j * n);
            let mut s = sigma[ri + j];
            for k in 0..j {
                s -= sigma[ri + k] * sigma[rj + k];
            }
            sigma[ri + j] = s / ljj;
        }
    }
    let mut z = vec![Dd::ZERO; n];
    let (mut quad, mut log_det) = (Dd::ZERO, Dd::ZERO);
    for i in 0..n {
        let mut s = Dd::new(y[i]);
        for k in 0..i {
            s -= sigma[i * n + k] * z[k];
        }
        z[i] = s / sigma[i * n + i];
        quad += z[i] * z[i];
        log_det += sigma[i * n + i].ln().mul_f64(2.0);
    }
    let two_pi = dd::pi().mul_f64(2.0);
    -(quad + log_det + two_pi.ln().mul_f64(n as f64)).mul_f64(0.5)
}

/// Which prior the oracle evaluates.
#[derive(Clone, Copy, PartialEq)]
enum Prior {
    Obf,
    ObfPlusTc { lambda: f64, beta: f64 },
}

/// The oracle's log evidence of `Y = e` (f = 0) on reference `r`, and the same
/// with the samples in reverse order (a permuted `Sigma`, rounded differently:
/// their agreement vouches for the oracle's own accuracy).
fn oracle(r: &[f64], y: &[f64], prior: Prior) -> (f64, f64) {
    let n = r.len();
    let h = sp_impulse(n);
    let p = N_AC + 1 + N_C;
    // Phi: column of tap tau = J r(. - tau), theta index tau + n_ac.
    let phi: Vec<Vec<Dd>> = (0..p)
        .map(|j| {
            let tau = j as i64 - N_AC as i64;
            let u: Vec<f64> = (0..n as i64).map(|t| if (0..n as i64).contains(&(t - tau)) { r[(t - tau) as usize] } else { 0.0 }).collect();
            convolve(&h, &u)
        })
        .collect();
    // Low-rank columns of Sigma = sum_c b_c b_c^T + ...: the weighted OBF functions
    // through Phi, and the Coulomb column sqrt(alpha) J sign(r').
    let mut b: Vec<Vec<Dd>> = Vec::new();
    for (poles, causal) in [(&CAUSAL, true), (&ANTICAUSAL, false)] {
        let len = if causal { N_C } else { N_AC + 1 };
        let mut weight = Dd::new(LAMBDA);
        for f in obf_functions(poles, FUNCTIONS, len) {
            let sw = weight.sqrt();
            let mut col = vec![Dd::ZERO; n];
            for (t1, &v) in f.iter().enumerate() {
                // f[t1] is the value at t = t1 + 1: tau = t (causal) or 1 - t (anti-causal).
                let idx = if causal { N_AC + 1 + t1 } else { N_AC - t1 };
                let c = v * sw;
                for (x, &ph) in col.iter_mut().zip(&phi[idx]) {
                    *x += c * ph;
                }
            }
            b.push(col);
            weight = weight.mul_f64(DECAY);
        }
    }
    let coulomb: Vec<f64> = Nonlinear::Coulomb.column(r, TS);
    let sa = Dd::new(ALPHA).sqrt();
    b.push(convolve(&h, &coulomb).into_iter().map(|v| v * sa).collect());
    let mut sigma = vec![Dd::ZERO; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = if i == j { Dd::new(GAMMA) } else { Dd::ZERO };
            for col in &b {
                s += col[i] * col[j];
            }
            sigma[i * n + j] = s;
        }
    }
    if let Prior::ObfPlusTc { lambda, beta } = prior {
        // TC on both sides (DESIGN.md section 2): causal lambda beta^max(tau, tau'),
        // anti-causal lambda beta^(max(-tau, -tau') - 1); M = Phi K row by row.
        let pw: Vec<Dd> = (0..=p).map(|k| Dd::new(beta).powi(k as u32).mul_f64(lambda)).collect();
        let kern = |a: usize, c: usize| -> Dd {
            let (ta, tc) = (a as i64 - N_AC as i64, c as i64 - N_AC as i64);
            if ta >= 0 && tc >= 0 {
                pw[ta.max(tc) as usize]
            } else if ta < 0 && tc < 0 {
                pw[((-ta).max(-tc) - 1) as usize]
            } else {
                Dd::ZERO
            }
        };
        let kmat: Vec<Dd> = (0..p * p).map(|x| kern(x / p, x % p)).collect();
        let mut m = vec![Dd::ZERO; n * p];
        for t in 0..n {
            for l in 0..p {
                let ph = phi[l][t];
                if ph.hi == 0.0 {
                    continue;
                }
                for (mj, &k) in m[t * p..(t + 1) * p].iter_mut().zip(&kmat[l * p..(l + 1) * p]) {
                    *mj += ph * k;
                }
            }
        }
        for i in 0..n {
            for j in 0..=i {
                let mut s = Dd::ZERO;
                for (l, col) in phi.iter().enumerate() {
                    s += m[i * p + l] * col[j];
                }
                sigma[i * n + j] += s;
            }
        }
    }
    // The reversed order: Sigma'[i][j] = Sigma[n-1-i][n-1-j] (lower triangle from the upper).
    let mut rev = vec![Dd::ZERO; n * n];
    for i in 0..n {
        for j in 0..=i {
            let (a, c) = (n - 1 - j, n - 1 - i); // a >= c
            rev[i * n + j] = sigma[a * n + c];
        }
    }
    let y_rev: Vec<f64> = y.iter().rev().copied().collect();
    let lp = nspace_log_evidence(&mut sigma, y).to_f64();
    let lp_rev = nspace_log_evidence(&mut rev, &y_rev).to_f64();
    (lp, lp_rev)
}

// ---------------------------------------------------------------- the command

fn obf_json() -> String {
    format!(
        r#"{{"family": "obf", "causal_poles": [[{:?}, 0], [{:?}, 0]], "anticausal_poles": [[{:?}, 0], [{:?}, 0]], "functions_c": {FUNCTIONS}, "functions_ac": {FUNCTIONS}, "decay": {DECAY:?}, "lambda": {LAMBDA:?}}}"#,
        CAUSAL[0], CAUSAL[1], ANTICAUSAL[0], ANTICAUSAL[1]
    )
}

/// `kilc-tune evidence --json` on the trial with kernel `kernel_json`.
fn command_evidence(r: &[f64], e: &[f64], kernel_json: &str) -> f64 {
    let dir = tempfile::tempdir().expect("tempdir");
    let csv: String = std::iter::once("r,e,f\n".to_string()).chain(r.iter().zip(e).map(|(a, b)| format!("{a:?},{b:?},0\n"))).collect();
    if let Some(d) = std::env::var_os("OBF_EXACT_DUMP") {
        // For a cross-check by another implementation (e.g. mpmath).
        std::fs::write(std::path::Path::new(&d).join("trial.csv"), &csv).unwrap();
    }
    std::fs::write(dir.path().join("trial.csv"), csv).unwrap();
    std::fs::write(dir.path().join("model.toml"), common::printer::PRINTER_MODEL).unwrap();
    let cfg = format!(
        r#"{{"n_ac": {N_AC}, "n_c": {N_C}, "nonlinear": ["coulomb"], "alpha": {ALPHA:?}, "gamma": {GAMMA:?}, "kernel": {kernel_json}}}"#
    );
    std::fs::write(dir.path().join("config.json"), cfg).unwrap();
    let out = common::runner::command()
        .args(["evidence", "--model", "model.toml", "--data", "trial.csv", "--config", "config.json", "--json"])
        .current_dir(dir.path())
        .output()
        .expect("run kilc-tune");
    assert!(out.status.success(), "evidence failed: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON output");
    v["log_evidence"].as_f64().expect("log_evidence")
}

fn check(name: &str, kernel_json: &str, prior: Prior) {
    let (r, e) = trial();
    let (truth, truth_rev) = oracle(&r, &e, prior);
    let self_check = (truth - truth_rev).abs();
    let lp = command_evidence(&r, &e, kernel_json);
    let err = (lp - truth).abs();
    println!("{name}: N {} oracle {truth:.9} (reversed order {self_check:.1e} apart), evidence {lp:.9}, error {err:.2e} nats", r.len());
    assert!(self_check < 0.01 * TOL, "{name}: the oracle disagrees with itself on reversed data by {self_check:.2e}");
    assert!(err <= TOL, "{name}: evidence {lp} vs double-double N-space {truth}: error {err:.3e} nats > {TOL:e}");
}

#[test]
#[cfg_attr(debug_assertions, ignore = "double-double O(N^3) oracle: run with --release")]
fn paper_obf_kernel_at_lambda_1e15_matches_the_nspace_oracle() {
    check("obf lambda 1e15 gamma 4e-10", &obf_json(), Prior::Obf);
}

#[test]
#[cfg_attr(debug_assertions, ignore = "double-double O(N^3) oracle: run with --release")]
fn obf_plus_tc_at_lambda_1e15_matches_the_nspace_oracle() {
    let kernel = format!(
        r#"{{"family": "sum", "terms": [{}, {{"family": "tc", "lambda_c": 1e9, "beta_c": 0.6, "lambda_ac": 1e9, "beta_ac": 0.6}}]}}"#,
        obf_json()
    );
    check("obf + tc lambda 1e15 gamma 4e-10", &kernel, Prior::ObfPlusTc { lambda: 1e9, beta: 0.6 });
}
