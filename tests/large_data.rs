//! Large data (hardening issue): 10 trials of 100,000 samples each at
//! n_theta = 402 (n_ac = n_c = 200 plus `coulomb`).
//!
//! * completes (in about a minute on two cores, release build);
//! * the peak resident memory of this test process (`VmHWM`) stays under 1 GiB;
//! * the statistics of all 10 trials at once (`from_trials`, one streamed
//!   factor) give the same log evidence as per-trial statistics combined in a
//!   different grouping (pairs, then pairs of pairs, ...) to 1e-10 relative.
//!
//! No N x N (nor N x p) allocation exists on this path: `from_trials` streams
//! each trial in blocks of `BLOCK_ROWS` rows (`src/evidence/stats.rs`); `J` is
//! applied as the closed-loop difference equation (never formed); per trial it
//! keeps only N-length vectors (`r`, `Y`, `J r`, the filtered `coulomb`
//! column) and one reused `(p + 1 + BLOCK_ROWS) x (p + 1)` buffer holding the
//! factor with the next block below it (QR in place, plus its small
//! Householder workspace). `combine` and the evidence work on
//! `(p + 1)`-sized matrices only. The data below are generated with
//! N-length vectors too (`Basis::apply`, `ClosedLoop::apply_sp`).
//!
//! This is the only test in this file on purpose: the test binary is a fresh
//! process, so `VmHWM` is the peak of this test alone.
//!
//! Run: `cargo test --release --test large_data -- --nocapture` (prints the
//! timings and the peak). Unoptimised builds skip it (far too slow there).
use kilc::basis::{Basis, Nonlinear};
use kilc::config::KilcConfig;
use kilc::evidence::{log_evidence, Statistics, TrialSignals};
use kilc::kernel::{FirLayout, KernelSpec, TcParams};
use kilc::reference::{Profile, Segment};
use std::time::Instant;

mod common;
use common::lcg::Lcg;

const TS: f64 = 1e-3;
const N: usize = 100_000;
const TRIALS: usize = 10;
const LAYOUT: FirLayout = FirLayout { n_ac: 200, n_c: 200 };

/// Whole milliseconds in `lo..=hi`, as seconds.
fn ms(g: &mut Lcg, lo: usize, hi: usize) -> f64 {
    (lo + (g.uniform_open() * (hi - lo + 1) as f64) as usize).min(hi) as f64 * TS
}

/// A printer-like reference of exactly `N` samples: point-to-point moves to
/// random targets in +-0.2 m with rests in between, at the printer's 1 ms.
fn reference(g: &mut Lcg) -> Vec<f64> {
    let first = ms(g, 20, 80);
    let mut segs = vec![Segment::Rest { duration: first }];
    let (mut pos, mut total) = (0.0, (first / TS).round() as usize);
    loop {
        let (mv, rest) = (ms(g, 40, 200), ms(g, 20, 150));
        let k = ((mv + rest) / TS).round() as usize;
        if total + k + 20 > N {
            break;
        }
        let target = 0.4 * g.uniform_open() - 0.2;
        let profile = if g.uniform_open() < 0.5 { Profile::Cubic } else { Profile::Quintic };
        segs.push(Segment::Move { distance: target - pos, duration: mv, profile });
        segs.push(Segment::Rest { duration: rest });
        pos = target;
        total += k;
    }
    segs.push(Segment::Rest { duration: (N - total) as f64 * TS });
    let r = kilc::reference::build(&segs, TS).unwrap();
    assert_eq!(r.len(), N);
    r
}

/// Peak resident set size of this process in bytes (`VmHWM`).
fn peak_rss() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    let line = status.lines().find(|l| l.starts_with("VmHWM:")).expect("VmHWM line");
    let kb: u64 = line.split_whitespace().nth(1).and_then(|v| v.parse().ok()).expect("VmHWM value");
    kb * 1024
}

fn tc(lambda: f64, beta: f64, alpha: f64, gamma: f64) -> KilcConfig {
    let kernel = KernelSpec::Tc(TcParams { lambda_c: lambda, beta_c: beta, lambda_ac: lambda, beta_ac: beta });
    KilcConfig::new(Some(LAYOUT), vec![Nonlinear::Coulomb], kernel, alpha, gamma)
}

#[test]
#[cfg_attr(debug_assertions, ignore = "10 x 100,000 samples at n_theta = 402: run with --release")]
fn ten_trials_of_100k_samples_stream_under_1_gib_and_match_pairwise_combination() {
    let start = Instant::now();
    let cl = common::printer::closed_loop();
    let basis = Basis { fir: Some(LAYOUT), nonlinear: vec![Nonlinear::Coulomb] };
    assert_eq!(basis.n_theta(), 402);

    // True parameters: a two-sided decaying FIR (the scale of the printer's
    // inverse-plant-like feedforward) and Coulomb friction; Y = J Psi theta + noise.
    let mut g = Lcg(20240611);
    let theta: Vec<f64> = (-200i64..=200).map(|tau| 1e6 * 0.97f64.powi(tau.unsigned_abs() as i32) * g.box_muller()).chain([0.05]).collect();
    let mut noise_var = 0.0;
    let trials: Vec<TrialSignals> = (0..TRIALS)
        .map(|_| {
            let r = reference(&mut g);
            let clean = cl.apply_sp(&basis.apply(&r, TS, &theta));
            let sd = 1e-2 * (clean.iter().map(|v| v * v).sum::<f64>() / N as f64).sqrt();
            noise_var += sd * sd / TRIALS as f64;
            let y = clean.iter().map(|v| v + sd * g.box_muller()).collect();
            TrialSignals { r, y }
        })
        .collect();
    let t_data = start.elapsed().as_secs_f64();

    // All ten trials at once: one streamed factor.
    let t0 = Instant::now();
    let all = Statistics::from_trials(&cl, TS, &basis, &trials).unwrap();
    let t_all = t0.elapsed().as_secs_f64();
    assert_eq!(all.n_samples, TRIALS * N);
    assert_eq!((all.r.nrows(), all.r.ncols()), (403, 403));

    // One by one, then combined in a different grouping: pairs, pairs of pairs, ...
    let t0 = Instant::now();
    let mut level: Vec<Statistics> =
        trials.iter().map(|tr| Statistics::from_trials(&cl, TS, &basis, std::slice::from_ref(tr)).unwrap()).collect();
    while level.len() > 1 {
        level = level.chunks(2).map(|c| if c.len() == 2 { c[0].combine(&c[1]).unwrap() } else { c[0].clone() }).collect();
    }
    let paired = level.pop().unwrap();
    let t_pairs = t0.elapsed().as_secs_f64();
    assert_eq!(paired.n_samples, TRIALS * N);

    let rel = |a: f64, b: f64| (a - b).abs() / a.abs().max(b.abs());
    for (j, (&a, &b)) in all.col_scale.iter().zip(&paired.col_scale).enumerate() {
        assert!(rel(a, b) < 1e-12, "column scale {j}: {a} vs {b}");
    }
    assert!(rel(all.y_scale, paired.y_scale) < 1e-12);

    // TC configurations around the truth (beta 0.97, lambda ~ 1e12, gamma ~ noise),
    // and a smaller structure (a column subset of the statistics).
    let small =
        KilcConfig::new(Some(FirLayout { n_ac: 50, n_c: 80 }), vec![Nonlinear::Coulomb], tc(1e12, 0.97, 1.0, 1.0).kernel, 1.0, noise_var);
    let configs = [tc(1e12, 0.97, 1.0, noise_var), tc(1e11, 0.9, 0.1, 10.0 * noise_var), tc(1e13, 0.99, 10.0, 0.1 * noise_var), small];
    for cfg in &configs {
        let a = log_evidence(&all, cfg).unwrap();
        let b = log_evidence(&paired, cfg).unwrap();
        println!("log evidence {a:.15e} vs {b:.15e} (rel {:.1e})", rel(a, b));
        assert!(rel(a, b) < 1e-10, "log evidence {a} (all trials at once) vs {b} (pairwise combination)");
    }

    let peak = peak_rss();
    println!(
        "data {t_data:.1} s, from_trials(10 trials) {t_all:.1} s, 10 x from_trials + combine {t_pairs:.1} s, total {:.1} s; peak RSS {:.0} MiB",
        start.elapsed().as_secs_f64(),
        peak as f64 / (1u64 << 20) as f64
    );
    assert!(peak < 1 << 30, "peak resident memory {peak} bytes is not under 1 GiB");
}
