"""The fleet example on a Dask LocalCluster of 2 workers with a few small data sets."""

import pathlib
import sys

import pytest

pytest.importorskip("dask.distributed", reason="the Dask test needs dask and distributed (pip install dask distributed)")

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments" / "fleet"))

import fleet  # noqa: E402

import kilc  # noqa: E402


def test_fleet_on_two_workers_matches_local_tunes(tmp_path):
    axes = fleet.make_axes(3, seed=5)
    space = {**fleet.SPACE, "points": 32, "refine": 1, "iterations": 20}
    client = fleet.local_client(n_workers=2)
    try:
        assert len(client.scheduler_info()["workers"]) == 2
        rows = fleet.run(client, axes, space=space, backend="cpu")
    finally:
        client.close()
    assert [r["axis"] for r in rows] == [a["name"] for a in axes]
    # Each task's answer is the one a tune in this process gives (deterministic on the CPU backend).
    for axis, row in zip(axes, rows):
        local = fleet.tune_axis(axis, space=space, backend="cpu")
        assert row["config"]["kernel"] == local["config"]["kernel"], axis["name"]
        assert row["log_evidence"] == local["log_evidence"], axis["name"]
    md = fleet.write_table(rows, tmp_path)
    assert md.read_text().count("axis-") == 3
    png = fleet.write_figure(rows, tmp_path)
    assert png.stat().st_size > 1000
