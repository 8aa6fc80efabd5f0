"""``Posterior.export``: the same file and validation as ``kilc-tune export`` on the saved posterior."""

import json

import numpy as np
import pytest

import kilc

from conftest import run_cli


@pytest.fixture(scope="module")
def model(printer):
    return kilc.Model.from_file(printer["model"])


def test_export_equals_cli(printer, model, tmp_path):
    trials = kilc.read_trials(printer["t1"], model=model)
    post = kilc.learn(model, trials, printer["config"])
    r_new = kilc.reference([{"kind": "rest", "duration": 0.05},
                            {"kind": "move", "distance": 0.2, "duration": 0.3, "profile": "quintic"},
                            {"kind": "rest", "duration": 0.15}], model.sample_time)
    out = tmp_path / "ff.json"
    got = post.export(out, format="json", fixed="Q31", physical=True, references=[r_new])
    saved = tmp_path / "P.json"
    post.save(saved)
    ref_csv = tmp_path / "R.csv"
    ref_csv.write_text("r\n" + "\n".join(repr(float(v)) for v in r_new) + "\n")
    cli_out = tmp_path / "cli.json"
    res = run_cli("export", "--posterior", saved, "--format", "json", "--fixed", "Q31", "--physical",
                  "--reference", ref_csv, "--out", cli_out, "--json")
    want = json.loads(res.stdout)
    # The recorded reference first, then the new one; the numbers are the CLI's.
    assert [c["samples"] for c in got["validation"]] == [len(trials[0].r), len(r_new)]
    for g, w in zip(got["validation"], want["validation"]):
        for form in ("full", "fixed", "physical"):
            np.testing.assert_allclose(g[form]["max_abs"], w[form]["max_abs"], rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(got["physical"]["gains"], want["physical"]["gains"], rtol=1e-12)
    exported = json.loads(out.read_text())
    np.testing.assert_array_equal(exported["fir"]["taps"], json.loads(cli_out.read_text())["fir"]["taps"])
    np.testing.assert_array_equal(exported["fir"]["taps"], post.theta[:41])


def test_export_refuses_an_unknown_format(printer, model, tmp_path):
    post = kilc.learn(model, kilc.read_trials(printer["t1"], model=model), printer["config"])
    with pytest.raises(kilc.KilcError, match="unknown format"):
        post.export(tmp_path / "ff.x", format="rust")
    assert not (tmp_path / "ff.x").exists()
