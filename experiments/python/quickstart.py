"""kilc from Python, notebook style: the printer's first trial, tuned, learned, applied, plotted.

    python experiments/python/quickstart.py [TRIAL.csv] [--out DIR]

Without a trial file it simulates the printer's first recorded trial (zero
feedforward; Coulomb friction 0.3 V, 600 counts-per-inch encoder, 1e-5 m
noise, as experiments/printer/experiment.toml) with kilc's own simulator.
Writes quickstart.png (headless, matplotlib's Agg backend).
"""

import argparse
import pathlib
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import kilc  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("trial", nargs="?", help="a recorded trial (CSV or MAT); default: simulate the printer's first trial")
parser.add_argument("--out", default=str(pathlib.Path(__file__).resolve().parent), help="folder for quickstart.png")
args = parser.parse_args()

# 1. The model and the first recorded trial.
model = kilc.Model.from_file(ROOT / "experiments" / "printer" / "model.toml")
ts = model.sample_time
printer_moves = [
    {"kind": "rest", "duration": 0.1},
    {"kind": "move", "distance": 0.3, "duration": 0.4, "profile": "cubic"},
    {"kind": "rest", "duration": 0.2},
    {"kind": "move", "distance": -0.3, "duration": 0.4, "profile": "cubic"},
    {"kind": "rest", "duration": 0.1},
]
if args.trial:
    trial = kilc.read_trials(args.trial, model=model)[0]
else:
    r = kilc.reference(printer_moves, ts)
    trial = kilc.simulate(model, r, coulomb=0.3, quantisation=0.0254 / 600, noise_std=1e-5, seed=1, name="printer trial 1")
print(f"{trial.name}: {len(trial)} samples, RMS error {1e3 * np.sqrt(np.mean(trial.e ** 2)):.3f} mm")

# 2. Tune the kernel by the marginal likelihood (the default search space, as `kilc-tune tune`).
t0 = time.perf_counter()
res = kilc.tune(model, trial, seed=0)
cfg = res.config
print(f"tuned in {time.perf_counter() - t0:.1f} s: {cfg['kernel']['family']} kernel, n_ac {cfg['n_ac']}, "
      f"n_c {cfg['n_c']}, log evidence {res.log_evidence:.2f}")

# 3. Learn with that configuration (the same posterior as res.posterior) and check the evidence.
post = kilc.learn(model, trial, cfg)
print(f"evidence of the tuned configuration: {kilc.evidence(model, trial, cfg):.2f}; {len(post.theta)} parameters")

# 4. Apply to a new reference that learning never saw (the demo's [transfer] reference: a 0.2 m move,
#    then two 0.1 m moves back; another length), and run it once in closed loop with that feedforward.
r_new = kilc.reference(
    [{"kind": "rest", "duration": 0.05}, {"kind": "move", "distance": 0.2, "duration": 0.3, "profile": "cubic"},
     {"kind": "rest", "duration": 0.15}, {"kind": "move", "distance": -0.1, "duration": 0.25, "profile": "cubic"},
     {"kind": "rest", "duration": 0.1}, {"kind": "move", "distance": -0.1, "duration": 0.25, "profile": "cubic"},
     {"kind": "rest", "duration": 0.2}], ts)
f_new, f_std = post.apply(r_new)
f_rec, _ = post.apply(trial.r)
settings = dict(coulomb=0.3, quantisation=0.0254 / 600, noise_std=1e-5, seed=2)
without = kilc.simulate(model, r_new, **settings)
with_ff = kilc.simulate(model, r_new, f=f_new, **settings)
rms = lambda x: 1e3 * np.sqrt(np.mean(np.square(x)))
print(f"new reference ({len(r_new)} samples): RMS error {rms(without.e):.3f} mm without feedforward, "
      f"{rms(with_ff.e):.4f} mm with the learned one")

# 5. Plot: the FIR taps with their uncertainty, and the new reference's feedforward.
n_ac = cfg["n_ac"]
n_fir = n_ac + 1 + cfg["n_c"]
tau = np.arange(-n_ac, cfg["n_c"] + 1)
fig, (a0, a1, a2) = plt.subplots(3, 1, figsize=(8, 9))

a0.fill_between(tau, post.theta[:n_fir] - 2 * post.theta_std[:n_fir], post.theta[:n_fir] + 2 * post.theta_std[:n_fir],
                alpha=0.3, label="±2 std")
a0.plot(tau, post.theta[:n_fir], label="posterior mean")
a0.set_xlabel("tap tau")
a0.set_title(f"learned FIR ({cfg['kernel']['family']} kernel)")
a0.legend()
t_rec = np.arange(len(trial)) * ts
a1.plot(t_rec, f_rec, label="feedforward for the next trial")
a1.set_xlabel("time [s]")
a1.set_ylabel("f [V]")
a1.set_title("recorded reference")
a1.legend()
t_new = np.arange(len(r_new)) * ts
a2.plot(t_new, 1e3 * without.e, label=f"no feedforward (RMS {rms(without.e):.2f} mm)")
a2.plot(t_new, 1e3 * with_ff.e, label=f"learned feedforward (RMS {rms(with_ff.e):.3f} mm)")
a2.set_xlabel("time [s]")
a2.set_ylabel("e [mm]")
a2.set_title("new reference, no new trial: simulated closed-loop error")
a2.legend()
fig.tight_layout()
out = pathlib.Path(args.out) / "quickstart.png"
out.parent.mkdir(parents=True, exist_ok=True)
fig.savefig(out, dpi=100)
print(f"max f_std on the new reference: {f_std.max():.3g} V; wrote {out}")
