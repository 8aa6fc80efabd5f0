"""kilc: kernel-based iterative learning control from Python.

Tune the kernel of a feedforward ``f = Psi(r) theta`` by the marginal
likelihood of recorded trials, learn the next trial's feedforward with its
uncertainty, and check convergence over a set of plants. The functions call
the same library code as the ``kilc-tune`` command line and give the same
numbers; every computation releases the GIL.

>>> import kilc
>>> model = kilc.Model.from_file("experiments/printer/model.toml")
>>> trials = kilc.read_trials(["trial_01.csv"], model=model)
>>> res = kilc.tune(model, trials, seed=0)
>>> f, f_std = res.posterior.apply(trials[0].r)

Bad inputs raise :class:`KilcError` (a ``ValueError``) with the CLI's message,
which names the file, line or field.
"""

import json as _json

from ._kilc import (
    KilcError,
    Model,
    Posterior,
    Trial,
    TuneResult,
    __version__,
    evidence,
    learn,
    read_trials,
    reference,
    robust,
    simulate,
    tune,
)

__all__ = [
    "KilcError",
    "Model",
    "Posterior",
    "Trial",
    "TuneResult",
    "evidence",
    "learn",
    "read_trials",
    "reference",
    "robust",
    "simulate",
    "tune",
    "__version__",
]


def _builtin(obj):
    """JSON fallback for numpy scalars and arrays inside configuration dicts."""
    tolist = getattr(obj, "tolist", None)
    if tolist is not None:
        return tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _dumps(obj):
    """JSON text of a configuration, space or member dict (used by the extension)."""
    return _json.dumps(obj, default=_builtin)


def _plain(v):
    """numpy scalars and arrays as Python numbers and lists."""
    if isinstance(v, (dict, list, tuple, str, bool, int, float)) or v is None:
        return v
    tolist = getattr(v, "tolist", None)
    return tolist() if tolist is not None else v


def _dumps_paths(obj):
    """JSON text of ``obj`` with one key or value per line, and the field path of every line.

    The extension parses this text; an error at a line is then reported at
    that line's field path (``config: kernel.lambda_x``) instead of a column.
    """
    lines, paths = [], []

    def emit(v, path, prefix, comma):
        v = _plain(v)
        end = "," if comma else ""
        if isinstance(v, dict):
            lines.append(prefix + "{")
            paths.append(path)
            items = list(v.items())
            for i, (k, x) in enumerate(items):
                emit(x, f"{path}.{k}" if path else str(k), _json.dumps(str(k)) + ": ", i < len(items) - 1)
            lines.append("}" + end)
            paths.append(path)
        elif isinstance(v, (list, tuple)):
            lines.append(prefix + "[")
            paths.append(path)
            for i, x in enumerate(v):
                emit(x, f"{path}[{i}]", "", i < len(v) - 1)
            lines.append("]" + end)
            paths.append(path)
        else:
            lines.append(prefix + _json.dumps(v, default=_builtin) + end)
            paths.append(path)

    emit(obj, "", "", False)
    return "\n".join(lines), paths
