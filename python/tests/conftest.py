"""Fixtures of the kilc Python suite: the printer's recorded trials, made by the CLI binary.

The CLI (``target/release/kilc-tune``, or ``$KILC_TUNE``) simulates the printer
experiment; the tests then compare the Python package's numbers with the CLI's
own outputs on the same files, so that a difference between the two fails.
"""

import json
import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
PRINTER_MODEL = ROOT / "experiments" / "printer" / "model.toml"

#: A small search space (seconds): the CLI's own test space.
SMALL_SPACE = """families = ["tc", "obf"]
n_ac = [10]
n_c = [10, 20]
points = 32
refine = 1
iterations = 20
"""

#: A TC configuration that fits the printer data (n_ac = n_c = 20, coulomb).
GOOD_CONFIG = {
    "n_ac": 20,
    "n_c": 20,
    "nonlinear": ["coulomb"],
    "kernel": {"family": "tc", "lambda_c": 1e3, "beta_c": 0.9, "lambda_ac": 1e2, "beta_ac": 0.9},
    "alpha": 1.0,
    "gamma": 1e-8,
}


def cli_binary():
    exe = os.environ.get("KILC_TUNE") or str(ROOT / "target" / "release" / "kilc-tune")
    if not os.path.isfile(exe):
        pytest.fail(f"the CLI binary {exe} is missing: run `cargo build --release` first (or set KILC_TUNE)")
    return exe


def run_cli(*args, check=True):
    """Run kilc-tune; returns the completed process."""
    proc = subprocess.run([cli_binary(), *map(str, args)], capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise AssertionError(f"kilc-tune {' '.join(map(str, args))} failed ({proc.returncode}): {proc.stderr}")
    return proc


def _experiment(model, trials, seed):
    return f"""model = "{model}"
trials = {trials}
seed = {seed}
[reference]
segments = [
  {{ kind = "rest", duration = 0.1 }},
  {{ kind = "move", distance = 0.3, duration = 0.4, profile = "cubic" }},
  {{ kind = "rest", duration = 0.2 }},
  {{ kind = "move", distance = -0.3, duration = 0.4, profile = "cubic" }},
  {{ kind = "rest", duration = 0.1 }},
]
[simulation]
coulomb = 0.3
counts_per_inch = 600
noise_std = 1e-5
[[method]]
name = "ilcbf"
config = {{ nonlinear = ["acceleration", "coulomb"], kernel = {{ family = "identity", lambda = 1.0 }}, alpha = 1.0, gamma = 0.0 }}
"""


@pytest.fixture(scope="session")
def printer(tmp_path_factory):
    """The printer model and two recorded trials (CSV) from the CLI's simulator."""
    d = tmp_path_factory.mktemp("printer")
    exp = d / "experiment.toml"
    exp.write_text(_experiment(PRINTER_MODEL, 2, 1))
    run_cli("simulate", "--experiment", exp, "--out", d / "sim", "--no-plots")
    t1 = d / "sim" / "nominal" / "ilcbf" / "trial_01.csv"
    t2 = d / "sim" / "nominal" / "ilcbf" / "trial_02.csv"
    assert t1.is_file() and t2.is_file()
    config = d / "config.json"
    config.write_text(json.dumps(GOOD_CONFIG))
    space = d / "space.toml"
    space.write_text(SMALL_SPACE)
    return {"dir": d, "model": PRINTER_MODEL, "t1": t1, "t2": t2, "config": config, "space": space}
