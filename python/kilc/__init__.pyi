"""Type stubs of kilc (kernel-based iterative learning control)."""

import os
from typing import Any, Dict, List, Literal, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

PathLike = Union[str, "os.PathLike[str]"]
ArrayLike = npt.ArrayLike
FloatArray = npt.NDArray[np.float64]
#: A configuration: a dict in the configuration JSON format (what best.json holds), or a path.
Config = Union[Dict[str, Any], PathLike]

class KilcError(ValueError):
    """A bad input or a failed computation: the one-line message of kilc-tune,
    naming the file, line or field."""

class Model:
    """A discrete-time model of plant P and controller C (or a measured closed loop)."""

    def __init__(
        self,
        sample_time: float,
        plant: Union[Tuple[ArrayLike, ArrayLike], Dict[str, Any]],
        controller: Union[Tuple[ArrayLike, ArrayLike], Dict[str, Any]],
    ) -> None:
        """Build a model from ``(num, den)`` coefficients in descending powers of z,
        or dicts with ``num``/``den`` or ``zeros``/``poles``/``gain``."""
    @staticmethod
    def from_file(path: PathLike) -> "Model":
        """Read a model TOML file."""
    @property
    def sample_time(self) -> float:
        """Sample time in seconds."""
    @property
    def stable(self) -> bool:
        """Whether the closed loop is stable."""
    def closed_loop_poles(self) -> npt.NDArray[np.complex128]:
        """Poles of the closed loop (empty for a measured loop)."""
    def impulse_sp(self, samples: int) -> FloatArray:
        """The first ``samples`` samples of the impulse response of S P."""

class Trial:
    """One recorded trial: reference ``r``, error ``e``, applied feedforward ``f``."""

    def __init__(self, r: ArrayLike, e: ArrayLike, f: ArrayLike, name: str = "trial") -> None:
        """1-D float arrays of one length (float32 and strided views are converted;
        C-contiguous float64 arrays are kept without a copy). Every sample must be finite."""
    @property
    def r(self) -> FloatArray:
        """Reference."""
    @property
    def e(self) -> FloatArray:
        """Tracking error."""
    @property
    def f(self) -> FloatArray:
        """Applied feedforward."""
    @property
    def name(self) -> str:
        """Where the trial came from, for messages."""
    def __len__(self) -> int: ...
    def to_csv(self, path: PathLike) -> None:
        """Write the trial as a kilc CSV log (``r,e,f``)."""

class Posterior:
    """A learned posterior of theta (the CLI's posterior file)."""

    @property
    def theta(self) -> FloatArray:
        """Posterior mean (FIR taps ``tau = -n_ac .. n_c``, then the nonlinear columns)."""
    @property
    def theta_std(self) -> FloatArray:
        """Posterior standard deviation of each parameter."""
    @property
    def parameters(self) -> List[str]:
        """Names of the parameters."""
    @property
    def log_evidence(self) -> Optional[float]:
        """Log evidence of the data it was learned from (None when gamma = 0)."""
    @property
    def sample_time(self) -> float:
        """Sample time in seconds."""
    @property
    def config(self) -> Dict[str, Any]:
        """The configuration (JSON format)."""
    def apply(self, r: ArrayLike) -> Tuple[FloatArray, FloatArray]:
        """Feedforward ``f`` and its standard deviation on a reference of any length."""
    def save(self, path: PathLike) -> None:
        """Write the posterior file (JSON)."""
    @staticmethod
    def load(path: PathLike) -> "Posterior":
        """Read a posterior file."""
    def to_json(self) -> str:
        """The posterior file's JSON text."""

class TuneResult:
    """The result of :func:`tune`."""

    @property
    def config(self) -> Dict[str, Any]:
        """The best configuration: what ``kilc-tune tune`` writes to best.json."""
    @property
    def log_evidence(self) -> float:
        """The best configuration's log evidence."""
    @property
    def diagnostics(self) -> Dict[str, Any]:
        """Edges, gradient norm, Hessian, local optima, structures tried."""
    @property
    def posterior(self) -> Posterior:
        """The posterior of the best configuration."""
    @property
    def candidates(self) -> List[Dict[str, Any]]:
        """One dict per row of candidates.csv, best first, failures last."""
    @property
    def evaluations(self) -> int:
        """Number of evidence evaluations."""
    @property
    def elapsed_s(self) -> float:
        """Wall time of the search in seconds."""
    @property
    def backend(self) -> str:
        """The backend that ran the search."""
    def candidates_csv(self) -> str:
        """The ranking as CSV text."""

Trials = Union[Trial, Sequence[Trial]]

def read_trials(
    paths: Union[PathLike, Sequence[PathLike]], model: Optional[Model] = None, columns: Optional[str] = None
) -> List[Trial]:
    """Read trial logs (CSV or MAT) with the CLI's readers."""

def evidence(model: Model, trials: Trials, config: Config) -> float:
    """The log evidence of the trials under a configuration (``kilc-tune evidence``)."""

def learn(model: Model, trials: Trials, config: Config) -> Posterior:
    """The posterior of theta (``kilc-tune learn --posterior``)."""

def tune(
    model: Model,
    trials: Trials,
    space: Optional[Union[Dict[str, Any], PathLike]] = None,
    backend: Literal["auto", "cpu", "gpu"] = "auto",
    seed: int = 0,
    progress: bool = False,
) -> TuneResult:
    """Tune the configuration by the marginal likelihood (``kilc-tune tune``)."""

def robust(
    model: Model, trials: Trials, config: Config, members: Union[Sequence[Dict[str, Any]], PathLike]
) -> List[Dict[str, Any]]:
    """Convergence of the update over a set of plants (``kilc-tune robust``)."""

def simulate(
    model: Model,
    r: ArrayLike,
    f: Optional[ArrayLike] = None,
    coulomb: float = 0.0,
    quantisation: Optional[float] = None,
    noise_std: float = 0.0,
    saturation: Optional[float] = None,
    seed: int = 0,
    name: str = "simulated",
) -> Trial:
    """Simulate one closed-loop trial (``kilc-tune simulate``'s simulator)."""

def reference(segments: Sequence[Dict[str, Any]], sample_time: float) -> FloatArray:
    """A point-to-point reference from rest/move segments."""
