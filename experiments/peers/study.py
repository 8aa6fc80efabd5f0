"""Peer study: kilc-tune against the Python package `impulseest` on the same
causal TC problem (a 100-tap FIR, several thousand samples).

Both estimate the impulse response g of y = g * u + e from white-noise input
u with a TC kernel whose hyperparameters maximise the marginal likelihood
(impulseest: Chen and Ljung's QR algorithm with scipy's L-BFGS-B and
numerical gradients; kilc: stage-1 batch plus L-BFGS with the analytic
gradient). For kilc the problem is written as a measured closed loop with
h_SP = delta (so J = I and Phi = Psi(u)), the data as `r = u, e = y, f = 0`,
and the search restricted to TC with n_ac = 0, n_c = taps - 1 and no
nonlinear columns. Both run on this machine in the same invocation; each is
timed end to end (kilc: the whole `kilc-tune tune` process including reading
the CSV and the statistics; impulseest: the `impulseest(...)` call). The
input and output given to impulseest start with `taps` zeros, so that its
regression (which drops the first `taps` rows) is exactly kilc's: all
samples with zero initial conditions. The two then maximise the same
evidence and differ only in how well and how fast they find its optimum.

Usage (from the repository root, after `cargo build --release`):
    python3 experiments/peers/study.py [--samples 6000] [--taps 100] [--seeds 3]
writes experiments/peers/results.md and results.csv.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import impulseest_numpy2  # noqa: E402,F401  (numpy-2 fixes, see that file)
from impulseest import impulseest  # noqa: E402


def true_response(taps):
    k = np.arange(taps)
    return 0.85**k * np.sin(0.4 * (k + 1))


def data_set(seed, samples, g, snr=10.0):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(samples)
    clean = np.convolve(u, g)[:samples]  # zero initial conditions
    y = clean + np.std(clean) / snr * rng.standard_normal(samples)
    return u, y


def run_kilc(binary, u, y, taps, backend, work):
    with open(os.path.join(work, "h_sp.csv"), "w") as f:
        f.write("h\n1.0\n")
    with open(os.path.join(work, "model.toml"), "w") as f:
        f.write('sample_time = 1.0\n[closed_loop]\nsp = "h_sp.csv"\n')
    with open(os.path.join(work, "space.toml"), "w") as f:
        f.write(f'families = ["tc"]\nn_ac = [0]\nn_c = [{taps - 1}]\nnonlinear = []\nsums = []\n')
    with open(os.path.join(work, "data.csv"), "w") as f:
        f.write("r,e,f\n")
        f.writelines(f"{float(a)!r},{float(b)!r},0\n" for a, b in zip(u, y))
    out = os.path.join(work, "out")
    cmd = [binary, "tune", "--model", os.path.join(work, "model.toml"), "--data", os.path.join(work, "data.csv"),
           "--space", os.path.join(work, "space.toml"), "--backend", backend, "--out", out, "--json", "--no-plots", "--quiet"]
    env = {k: v for k, v in os.environ.items() if k != "XDG_RUNTIME_DIR"}  # as a user's shell might be
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"kilc-tune failed: {p.stderr}")
    best = json.loads(p.stdout)
    theta = np.array(json.load(open(os.path.join(out, "posterior.json")))["theta"])
    return wall, theta, best, p.stderr


def run_evidence(binary, work):
    """Process start-up, CSV reading and the statistics: `kilc-tune evidence` of the tuned configuration."""
    cmd = [binary, "evidence", "--model", os.path.join(work, "model.toml"), "--data", os.path.join(work, "data.csv"),
           "--config", os.path.join(work, "out", "best.json"), "--json"]
    t = time.perf_counter()
    subprocess.run(cmd, capture_output=True, text=True, check=True)
    return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=6000)
    ap.add_argument("--taps", type=int, default=100)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--kilc", default="target/release/kilc-tune")
    ap.add_argument("--out", default=os.path.dirname(os.path.abspath(__file__)))
    a = ap.parse_args()
    g = true_response(a.taps)
    err = lambda x: float(np.linalg.norm(x - g) / np.linalg.norm(g))  # noqa: E731
    rows = []
    stderr_lines = set()
    for seed in range(1, a.seeds + 1):
        u, y = data_set(seed, a.samples, g)
        with tempfile.TemporaryDirectory() as work:
            kw, kt, best, kerr = run_kilc(a.kilc, u, y, a.taps, "auto", work)
            stderr_lines.update(line for line in kerr.splitlines() if line.strip())
            cw, _, _, _ = run_kilc(a.kilc, u, y, a.taps, "cpu", work)
            ew = run_evidence(a.kilc, work)
        # impulseest drops the first `taps` rows (unknown initial conditions);
        # with `taps` leading zeros it solves exactly kilc's regression (all
        # samples, zero initial conditions).
        pad = np.zeros(a.taps)
        t = time.perf_counter()
        ir = impulseest(np.concatenate([pad, u]), np.concatenate([pad, y]), n=a.taps, RegularizationKernel="TC").ravel()
        iw = time.perf_counter() - t
        rows.append(dict(seed=seed, impulseest_s=iw, impulseest_err=err(ir), kilc_s=kw, kilc_cpu_s=cw, kilc_evidence_s=ew,
                         kilc_err=err(kt), kilc_candidates=best["candidates_evaluated"], kilc_tune_s=best["elapsed_s"]))
        print(rows[-1], flush=True)
    with open(os.path.join(a.out, "results.csv"), "w") as f:
        keys = list(rows[0])
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join(str(r[k]) for k in keys) + "\n")
    load = open("/proc/loadavg").read().split()[:3] if os.path.exists("/proc/loadavg") else ["?"] * 3
    md = ["# Peer study: impulseest against kilc-tune", "",
          f"Causal FIR with {a.taps} taps, g[k] = 0.85^k sin(0.4 (k + 1)), white-noise input, {a.samples} samples, "
          f"output noise at SNR 10 (std), zero initial conditions; {a.seeds} data sets (seeds 1..{a.seeds}); "
          f"impulseest gets u and y with {a.taps} leading zeros, so that both solve the same regression. "
          "Error: ||g_hat - g|| / ||g||. Wall time of each method on this machine in the same run "
          f"(load average {' '.join(load)} at the end). Produced by `python3 experiments/peers/study.py`.", "",
          "| seed | impulseest (TC) [s] | impulseest error | kilc-tune tune, --backend auto [s] | kilc-tune tune, --backend cpu [s] "
          "| start-up + CSV + statistics (kilc-tune evidence) [s] | kilc error | speed-up |",
          "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        md.append(f"| {r['seed']} | {r['impulseest_s']:.2f} | {r['impulseest_err']:.6f} | {r['kilc_s']:.3f} | {r['kilc_cpu_s']:.3f} "
                  f"| {r['kilc_evidence_s']:.3f} | {r['kilc_err']:.6f} | {r['impulseest_s'] / r['kilc_s']:.0f}x |")
    mean = lambda k: sum(r[k] for r in rows) / len(rows)  # noqa: E731
    md.append(f"| mean | {mean('impulseest_s'):.2f} | {mean('impulseest_err'):.6f} | {mean('kilc_s'):.3f} | {mean('kilc_cpu_s'):.3f} "
              f"| {mean('kilc_evidence_s'):.3f} | {mean('kilc_err'):.6f} | {mean('impulseest_s') / mean('kilc_s'):.0f}x |")
    md += ["", f"kilc-tune's stderr with `--backend auto` and no `XDG_RUNTIME_DIR`: "
           + ("; ".join(f"`{s}`" for s in sorted(stderr_lines)) if stderr_lines else "nothing") + " (run with `--quiet`).", ""]
    with open(os.path.join(a.out, "results.md"), "w") as f:
        f.write("\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
