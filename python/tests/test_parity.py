"""The Python package gives the CLI's numbers on the printer data (compared with the binary's outputs)."""

import csv
import json

import numpy as np
import pytest

import kilc

from conftest import GOOD_CONFIG, run_cli


def rel(a, b):
    return abs(a - b) / max(abs(a), abs(b))


def read_columns(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


@pytest.fixture(scope="module")
def model(printer):
    return kilc.Model.from_file(printer["model"])


def test_read_trials_matches_csv(printer, model):
    trials = kilc.read_trials([printer["t1"], printer["t2"]], model=model)
    assert len(trials) == 2
    cols = read_columns(printer["t1"])
    for k in "ref":
        got = getattr(trials[0], k)
        assert isinstance(got, np.ndarray) and got.dtype == np.float64
        np.testing.assert_array_equal(got, cols[k])


@pytest.mark.parametrize("files", [("t1",), ("t1", "t2")])
def test_evidence_equals_cli(printer, model, files):
    paths = [printer[f] for f in files]
    args = ["evidence", "--model", printer["model"], "--config", printer["config"], "--json"]
    for p in paths:
        args += ["--data", p]
    want = json.loads(run_cli(*args).stdout)["log_evidence"]
    trials = kilc.read_trials(paths, model=model)
    got_dict = kilc.evidence(model, trials, GOOD_CONFIG)
    got_path = kilc.evidence(model, trials, str(printer["config"]))
    assert rel(got_dict, want) <= 1e-12, (got_dict, want)
    assert got_path == got_dict


def test_learn_and_apply_equal_cli(printer, model, tmp_path):
    ff = tmp_path / "F.csv"
    post_path = tmp_path / "P.json"
    run_cli("learn", "--model", printer["model"], "--data", printer["t1"], "--config", printer["config"],
            "--out", ff, "--posterior", post_path, "--no-plots")
    trials = kilc.read_trials(printer["t1"], model=model)
    post = kilc.learn(model, trials, printer["config"])
    cli_post = json.loads(post_path.read_text())
    np.testing.assert_allclose(post.theta, cli_post["theta"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(post.theta_std, cli_post["theta_std"], rtol=1e-12, atol=0)
    assert isinstance(post.theta, np.ndarray)
    # learn's F.csv is the feedforward on the last trial's reference.
    want = read_columns(ff)
    f, f_std = post.apply(trials[0].r)
    np.testing.assert_allclose(f, want["f"], rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(f_std, want["f_std"], rtol=1e-12, atol=1e-300)
    # apply on a new reference of another length: the CLI's apply of the CLI's posterior file.
    r_new = kilc.reference([{"kind": "rest", "duration": 0.05},
                            {"kind": "move", "distance": 0.2, "duration": 0.3, "profile": "quintic"},
                            {"kind": "rest", "duration": 0.15}], model.sample_time)
    ref_csv = tmp_path / "R.csv"
    ref_csv.write_text("r\n" + "\n".join(repr(float(v)) for v in r_new) + "\n")
    out = tmp_path / "A.csv"
    run_cli("apply", "--posterior", post_path, "--reference", ref_csv, "--out", out)
    want = read_columns(out)
    loaded = kilc.Posterior.load(post_path)
    for p in (post, loaded):
        f, f_std = p.apply(r_new)
        assert f.shape == r_new.shape
        np.testing.assert_allclose(f, want["f"], rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(f_std, want["f_std"], rtol=1e-12, atol=1e-300)
    # save() writes the CLI's posterior file: the CLI applies it alike.
    saved = tmp_path / "P2.json"
    post.save(saved)
    out2 = tmp_path / "A2.csv"
    run_cli("apply", "--posterior", saved, "--reference", ref_csv, "--out", out2)
    np.testing.assert_allclose(read_columns(out2)["f"], want["f"], rtol=1e-12, atol=1e-300)


def _without_timing(cfg):
    cfg = dict(cfg)
    cfg.pop("elapsed_s", None)
    return cfg


def test_tune_equals_cli_best_json(printer, model, tmp_path):
    out = tmp_path / "tune"
    run_cli("tune", "--model", printer["model"], "--data", printer["t1"], "--space", printer["space"],
            "--seed", "3", "--backend", "cpu", "--out", out, "--quiet", "--no-plots")
    want = json.loads((out / "best.json").read_text())
    trials = kilc.read_trials(printer["t1"], model=model)
    res = kilc.tune(model, trials, space=printer["space"], backend="cpu", seed=3)
    assert _without_timing(res.config) == _without_timing(want)
    assert res.log_evidence == want["log_evidence"]
    assert isinstance(res.diagnostics, dict) and res.diagnostics == want.get("diagnostics", {})
    # The space as a dict gives the same answer.
    space = {"families": ["tc", "obf"], "n_ac": [10], "n_c": [10, 20], "points": 32, "refine": 1, "iterations": 20}
    again = kilc.tune(model, trials, space=space, backend="cpu", seed=3)
    assert _without_timing(again.config) == _without_timing(want)
    # The posterior is tune's posterior.json, the candidates its candidates.csv.
    cli_post = json.loads((out / "posterior.json").read_text())
    np.testing.assert_allclose(res.posterior.theta, cli_post["theta"], rtol=1e-12, atol=0)
    with open(out / "candidates.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(res.candidates) == len(rows)
    assert res.candidates[0]["log_evidence"] == float(rows[0]["log_evidence"])
    assert res.candidates[0]["family"] == rows[0]["family"]
    # Evidence of the tuned configuration agrees with the tune.
    assert rel(kilc.evidence(model, trials, res.config), res.log_evidence) < 1e-9


def test_robust_equals_cli(printer, model, tmp_path):
    members = [{"name": "nominal"}, {"name": "gain-1.2", "plant_gain": 1.2}, {"name": "delay-2", "delay": 2}]
    set_path = tmp_path / "set.toml"
    set_path.write_text(
        '[[member]]\nname = "nominal"\n[[member]]\nname = "gain-1.2"\nplant_gain = 1.2\n'
        '[[member]]\nname = "delay-2"\ndelay = 2\n')
    proc = run_cli("robust", "--model", printer["model"], "--config", printer["config"], "--data", printer["t1"],
                   "--set", set_path, "--json")
    want = json.loads(proc.stdout)["members"]
    trials = kilc.read_trials(printer["t1"], model=model)
    for arg in (members, str(set_path)):
        got = kilc.robust(model, trials, GOOD_CONFIG, arg)
        assert [m["name"] for m in got] == [m["name"] for m in want]
        for g, w in zip(got, want):
            for k in ("spectral_radius", "sigma_max", "converges", "monotonic"):
                assert g[k] == w[k], (g["name"], k, g[k], w[k])


def test_model_from_coefficients_equals_file(printer, model):
    """Model(sample_time, plant, controller) gives the file's loop (a simple plant written both ways)."""
    text = "sample_time = 0.001\n[plant]\nnum = [0.0, 1e-6, 0.5e-6]\nden = [1.0, -1.8, 0.81]\n[controller]\nnum = [30.0, -27.0]\nden = [1.0, -0.5]\n"
    p = printer["dir"] / "simple.toml"
    p.write_text(text)
    a = kilc.Model.from_file(p)
    b = kilc.Model(sample_time=1e-3, plant=([0.0, 1e-6, 0.5e-6], [1.0, -1.8, 0.81]), controller=([30.0, -27.0], [1.0, -0.5]))
    np.testing.assert_array_equal(a.impulse_sp(50), b.impulse_sp(50))
    assert a.stable == b.stable


def test_tune_by_gcv_equals_cli(printer, model, tmp_path):
    # The criterion in the space dict, as `tune --criterion gcv` on the CLI.
    out = tmp_path / "gcv"
    run_cli("tune", "--model", printer["model"], "--data", printer["t1"], "--space", printer["space"],
            "--criterion", "gcv", "--seed", "2", "--backend", "cpu", "--out", out, "--quiet", "--no-plots")
    want = json.loads((out / "best.json").read_text())
    assert want["criterion"] == "gcv" and want["criterion_value"] > 0
    trials = kilc.read_trials(printer["t1"], model=model)
    space = {"families": ["tc", "obf"], "n_ac": [10], "n_c": [10, 20], "points": 32, "refine": 1, "iterations": 20,
             "criterion": "gcv"}
    res = kilc.tune(model, trials, space=space, backend="cpu", seed=2)
    assert _without_timing(res.config) == _without_timing(want)
    # candidates.csv names its score column after the criterion.
    assert "score" in res.candidates[0] and "log_evidence" not in res.candidates[0]
