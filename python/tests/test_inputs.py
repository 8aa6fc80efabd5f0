"""Bad inputs raise kilc.KilcError naming the field; float32 and strided inputs work; the GIL is released."""

import threading
import time

import numpy as np
import pytest

import kilc

from conftest import GOOD_CONFIG


@pytest.fixture(scope="module")
def model(printer):
    return kilc.Model.from_file(printer["model"])


@pytest.fixture(scope="module")
def trial(printer, model):
    return kilc.read_trials(printer["t1"], model=model)[0]


def test_kilcerror_is_a_valueerror():
    assert issubclass(kilc.KilcError, ValueError)


def test_nan_in_r_names_the_sample(trial):
    r = trial.r.copy()
    r[17] = np.nan
    with pytest.raises(kilc.KilcError, match=r"r\[17\]"):
        kilc.Trial(r=r, e=trial.e, f=trial.f)


def test_lengths_that_differ(trial):
    with pytest.raises(kilc.KilcError, match=r"\be\b.*has 1199 samples, r has 1200"):
        kilc.Trial(r=trial.r, e=trial.e[:-1], f=trial.f)


def test_two_dimensional_input(trial):
    with pytest.raises(kilc.KilcError, match=r"r.*1-D"):
        kilc.Trial(r=np.stack([trial.r, trial.r]), e=trial.e, f=trial.f)


def test_unknown_kernel_field(model, trial):
    cfg = {**GOOD_CONFIG, "kernel": {**GOOD_CONFIG["kernel"], "lambda_x": 1.0}}
    with pytest.raises(kilc.KilcError, match=r"kernel.*lambda_x|lambda_x.*kernel"):
        kilc.evidence(model, trial, cfg)


def test_nan_in_config(model, trial):
    with pytest.raises(kilc.KilcError, match="config"):
        kilc.evidence(model, trial, {**GOOD_CONFIG, "gamma": float("nan")})


def test_gamma_zero_evidence(model, trial):
    with pytest.raises(kilc.KilcError, match=r"config: gamma"):
        kilc.evidence(model, trial, {**GOOD_CONFIG, "gamma": 0.0})


def test_structure_longer_than_data(model, trial):
    cfg = {**GOOD_CONFIG, "n_ac": 700, "n_c": 700}
    with pytest.raises(kilc.KilcError, match=r"n_ac \+ n_c"):
        kilc.learn(model, trial, cfg)


@pytest.mark.parametrize(
    "space, field",
    [
        ({"families": ["tc", "nosuch"]}, "families"),
        ({"points": 10 ** 9}, "points"),
        ({"n_ac": [10], "n_c": [20], "bogus": 1}, "bogus"),
    ],
)
def test_bad_space(model, trial, space, field):
    with pytest.raises(kilc.KilcError, match=field):
        kilc.tune(model, trial, space=space, backend="cpu")


def test_bad_backend(model, trial):
    with pytest.raises(kilc.KilcError, match="backend"):
        kilc.tune(model, trial, backend="tpu")


def test_missing_file_and_bad_csv(tmp_path):
    with pytest.raises(kilc.KilcError, match="nosuch.csv"):
        kilc.read_trials([tmp_path / "nosuch.csv"])
    bad = tmp_path / "bad.csv"
    bad.write_text("r,e,f\n0,0,0\n1,nan,0\n")
    with pytest.raises(kilc.KilcError, match=r"bad.csv:3"):
        kilc.read_trials(bad)


def test_unstable_model_refused(trial):
    m = kilc.Model(sample_time=1e-3, plant=([1.0], [1.0, -1.0]), controller=([-5.0], [1.0]))
    assert not m.stable
    with pytest.raises(kilc.KilcError, match="unstable"):
        kilc.evidence(m, trial, GOOD_CONFIG)


def test_bad_member(model, trial):
    with pytest.raises(kilc.KilcError, match=r"member\[0\].delay"):
        kilc.robust(model, trial, GOOD_CONFIG, [{"name": "x", "delay": -3}])


def test_float32_and_strided_inputs(model, trial):
    base = kilc.evidence(model, trial, GOOD_CONFIG)
    # float32 inputs: converted once; equal to the float64 computation on the rounded values.
    t32 = kilc.Trial(r=trial.r.astype(np.float32), e=trial.e.astype(np.float32), f=trial.f.astype(np.float32))
    assert t32.r.dtype == np.float64
    t32_ref = kilc.Trial(r=trial.r.astype(np.float32).astype(np.float64),
                         e=trial.e.astype(np.float32).astype(np.float64),
                         f=trial.f.astype(np.float32).astype(np.float64))
    assert kilc.evidence(model, t32, GOOD_CONFIG) == kilc.evidence(model, t32_ref, GOOD_CONFIG)
    # Strided views (every other element of a doubled buffer): exactly the contiguous result.
    n = len(trial)
    buf = np.empty((3, 2 * n))
    buf[0, ::2], buf[1, ::2], buf[2, ::2] = trial.r, trial.e, trial.f
    views = [buf[0, ::2], buf[1, ::2], buf[2, ::2]]
    assert not views[0].flags["C_CONTIGUOUS"]
    ts = kilc.Trial(r=views[0], e=views[1], f=views[2])
    assert kilc.evidence(model, ts, GOOD_CONFIG) == base
    # Contiguous float64 arrays are kept without a copy.
    r = np.ascontiguousarray(trial.r)
    assert np.shares_memory(kilc.Trial(r=r, e=trial.e, f=trial.f).r, r)
    # apply takes float32 and strided references too.
    post = kilc.learn(model, trial, GOOD_CONFIG)
    f64, _ = post.apply(trial.r)
    f_strided, _ = post.apply(views[0])
    np.testing.assert_array_equal(f64, f_strided)
    f32, _ = post.apply(trial.r.astype(np.float32))
    assert f32.dtype == np.float64 and f32.shape == f64.shape


def test_gil_released_during_tune(model, trial):
    """Another Python thread keeps running while a tune computes."""
    ticks = []
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.005)

    th = threading.Thread(target=count)
    # Large enough to run well past the 0.05 s floor below on a fast machine
    # (the 10/[10, 20] space fell under it once the search stopped stalled runs).
    space = {"families": ["tc", "dc"], "n_ac": [60], "n_c": [60, 120], "points": 256, "refine": 2, "iterations": 40}
    th.start()
    try:
        time.sleep(0.05)
        t0 = time.perf_counter()
        res = kilc.tune(model, trial, space=space, backend="cpu", seed=1)
        t1 = time.perf_counter()
    finally:
        stop.set()
        th.join()
    during = [t for t in ticks if t0 < t < t1]
    assert res.log_evidence > 0 or res.log_evidence <= 0  # a number
    # With the GIL held for the whole tune the thread would not tick at all in between.
    assert t1 - t0 > 0.05, "tune too short to judge"
    assert len(during) >= max(3, 0.05 * (t1 - t0) / 0.005), (len(during), t1 - t0)
