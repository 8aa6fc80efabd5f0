"""Tune a fleet of simulated axes in parallel with Dask distributed.

Every axis is a different motion system (a mass with a resonance or a lag,
its own gain and friction) under its own feedback controller; each records
one trial from zero feedforward, and one Dask task per axis calls
``kilc.tune`` on it and returns the configuration and its log evidence. The
rows are gathered into ``fleet.csv`` / ``fleet.md`` and one figure
(``fleet.png``).

    python experiments/fleet/fleet.py                      # LocalCluster on this machine
    python experiments/fleet/fleet.py --scheduler tcp://head:8786   # an existing cluster

Tasks take plain parameters (numbers and lists), so that they travel to any
worker; each worker builds its model, simulates its trial and tunes it.
Within a task the search evaluates its candidates in batches on the
worker's backend (rayon threads, or the worker's GPU with ``--backend
auto``), so a cluster spreads one data set per task and one GPU per worker.
"""

import argparse
import csv
import os
import pathlib
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent

#: The search space of every axis: small, so that a tune takes a few seconds.
SPACE = {
    "families": ["tc", "dc"],
    "n_ac": [5, 10],
    "n_c": [20, 40, 80],
    "nonlinear": ["coulomb"],
    "points": 64,
    "refine": 2,
    "iterations": 40,
}

#: Sample time of every axis [s].
TS = 1e-3


def make_axes(n, seed=0):
    """``n`` axes with different plants, each with a controller that stabilises it.

    Plant (zero-order hold of ``k / (s^2 (tau s + 1))``-like dynamics, written
    in z): ``P(z) = g (z + b) / ((z - 1) (z - 1) (z - a))`` with gain ``g``, a
    lag pole ``a`` and a zero ``b``; controller a lead filter
    ``C(z) = kp (z - c) / (z - d)``. Parameters are drawn per axis and kept
    only when the closed loop is stable (checked with ``kilc.Model.stable``).
    """
    import kilc

    rng = np.random.default_rng(seed)
    axes = []
    for _ in range(1000 * n):
        if len(axes) == n:
            break
        a = float(rng.uniform(0.3, 0.8))
        b = float(rng.uniform(0.2, 0.9))
        g = float(10 ** rng.uniform(-7.5, -6.5))
        kp = float(10 ** rng.uniform(3.5, 4.5))
        c = float(rng.uniform(0.97, 0.99))
        d = float(rng.uniform(0.3, 0.6))
        plant = ([g, g * b], np.polymul(np.polymul([1.0, -1.0], [1.0, -1.0]), [1.0, -a]).tolist())
        controller = ([kp, -kp * c], [1.0, -d])
        m = kilc.Model(sample_time=TS, plant=plant, controller=controller)
        if not m.stable or max(abs(m.closed_loop_poles())) > 0.995:
            continue
        i = len(axes)
        axes.append({
            "name": f"axis-{i:02d}",
            "plant": plant,
            "controller": controller,
            "coulomb": float(rng.uniform(0.0, 0.2)),
            "noise_std": float(10 ** rng.uniform(-7, -6)),
            "distance": float(rng.uniform(0.02, 0.1)),
            "seed": int(seed * 1000 + i),
        })
    if len(axes) < n:
        raise RuntimeError(f"found only {len(axes)} stable axes in {1000 * n} draws")
    return axes


def axis_reference(axis):
    import kilc

    move = 0.2
    return kilc.reference(
        [
            {"kind": "rest", "duration": 0.05},
            {"kind": "move", "distance": axis["distance"], "duration": move, "profile": "cubic"},
            {"kind": "rest", "duration": 0.1},
            {"kind": "move", "distance": -axis["distance"], "duration": move, "profile": "cubic"},
            {"kind": "rest", "duration": 0.05},
        ],
        TS,
    )


def tune_axis(axis, space=None, backend="auto"):
    """One task: build the axis, simulate its first trial (f = 0), tune it; a row of the table."""
    import kilc

    t0 = time.perf_counter()
    model = kilc.Model(sample_time=TS, plant=tuple(axis["plant"]), controller=tuple(axis["controller"]))
    r = axis_reference(axis)
    trial = kilc.simulate(model, r, coulomb=axis["coulomb"], noise_std=axis["noise_std"], seed=axis["seed"], name=axis["name"])
    res = kilc.tune(model, trial, space=space or SPACE, backend=backend, seed=0)
    cfg = res.config
    # The learned feedforward on the recorded reference: the next trial's predicted error.
    f, _ = res.posterior.apply(r)
    nxt = kilc.simulate(model, r, f=f, coulomb=axis["coulomb"], noise_std=axis["noise_std"], seed=axis["seed"] + 1)
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))
    return {
        "axis": axis["name"],
        "family": cfg["kernel"]["family"],
        "n_ac": cfg.get("n_ac"),
        "n_c": cfg.get("n_c"),
        "gamma": cfg["gamma"],
        "log_evidence": res.log_evidence,
        "evaluations": res.evaluations,
        "rms_e_trial1_um": 1e6 * rms(trial.e),
        "rms_e_trial2_um": 1e6 * rms(nxt.e),
        "tune_s": time.perf_counter() - t0,
        "worker": _worker_name(),
        "config": cfg,
    }


def _worker_name():
    try:
        from distributed import get_worker

        return str(get_worker().name)
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


def local_client(n_workers=2, threads_per_worker=1, rayon_threads=None):
    """A LocalCluster of worker processes that can import this module.

    ``rayon_threads`` sets ``RAYON_NUM_THREADS`` in the workers (one task per
    worker at a time, so ``cores // n_workers`` fills the machine without
    oversubscribing it); ``None`` leaves kilc's default (all cores). The CPU
    backend's answer can differ in the last digits with the thread count, so
    compare tunes at the same count.
    """
    from dask.distributed import Client, LocalCluster

    env = {"PYTHONPATH": os.pathsep.join([str(HERE)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}
    if rayon_threads:
        env["RAYON_NUM_THREADS"] = str(rayon_threads)
    cluster = LocalCluster(
        n_workers=n_workers, threads_per_worker=threads_per_worker, processes=True, dashboard_address=None, env=env
    )
    return Client(cluster)


def run(client, axes, space=None, backend="auto"):
    """One task per axis; the rows in axis order."""
    futures = client.map(tune_axis, axes, space=space, backend=backend, pure=False)
    return client.gather(futures)


COLUMNS = ["axis", "family", "n_ac", "n_c", "gamma", "log_evidence", "evaluations", "rms_e_trial1_um", "rms_e_trial2_um", "tune_s", "worker"]


def write_table(rows, out):
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "fleet.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    fmt = {"gamma": "{:.3g}", "log_evidence": "{:.2f}", "rms_e_trial1_um": "{:.2f}", "rms_e_trial2_um": "{:.3f}", "tune_s": "{:.1f}"}
    lines = ["| " + " | ".join(COLUMNS) + " |", "| " + " | ".join("---" for _ in COLUMNS) + " |"]
    for r in rows:
        lines.append("| " + " | ".join(fmt.get(k, "{}").format(r[k]) for k in COLUMNS) + " |")
    (out / "fleet.md").write_text("\n".join(lines) + "\n")
    return out / "fleet.md"


def write_figure(rows, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = pathlib.Path(out)
    x = np.arange(len(rows))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    a1.semilogy(x, [r["rms_e_trial1_um"] for r in rows], "o", label="trial 1 (f = 0)")
    a1.semilogy(x, [r["rms_e_trial2_um"] for r in rows], "s", label="trial 2 (tuned KILC feedforward)")
    a1.set_xlabel("axis")
    a1.set_ylabel("RMS tracking error [µm]")
    a1.set_title("each axis tuned on its own first trial")
    a1.legend()
    workers = sorted({r["worker"] for r in rows})
    for w in workers:
        sel = [(i, r) for i, r in enumerate(rows) if r["worker"] == w]
        a2.bar([i for i, _ in sel], [r["tune_s"] for _, r in sel], label=f"worker {w}")
    a2.set_xlabel("axis (one Dask task each)")
    a2.set_ylabel("task time [s] (simulate + tune + check)")
    a2.set_title("where the tasks ran")
    a2.legend()
    fig.tight_layout()
    fig.savefig(out / "fleet.png", dpi=110)
    plt.close(fig)
    return out / "fleet.png"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scheduler", help="address of an existing Dask scheduler (default: a LocalCluster here)")
    p.add_argument("--axes", type=int, default=24, help="number of simulated axes (default 24)")
    p.add_argument("--workers", type=int, default=2, help="LocalCluster workers (default 2)")
    p.add_argument("--backend", default="auto", choices=["auto", "cpu", "gpu"])
    p.add_argument("--seed", type=int, default=0, help="seed of the axes' parameters")
    p.add_argument("--out", default=str(HERE), help="folder for fleet.csv, fleet.md and fleet.png")
    args = p.parse_args(argv)
    from dask.distributed import Client

    cores = os.cpu_count() or 1
    client = Client(args.scheduler) if args.scheduler else local_client(args.workers, rayon_threads=max(1, cores // args.workers))
    try:
        axes = make_axes(args.axes, args.seed)
        t0 = time.perf_counter()
        rows = run(client, axes, backend=args.backend)
        wall = time.perf_counter() - t0
    finally:
        client.close()
    md = write_table(rows, args.out)
    png = write_figure(rows, args.out)
    busy = sum(r["tune_s"] for r in rows)
    print(f"{len(rows)} axes in {wall:.1f} s wall ({busy:.1f} s of task time); wrote {md} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
