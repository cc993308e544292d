"""NARX data: lagged regressors, next-step targets and the [-1, 1] scaler.

Regressor of step k (paper eq. 3.16, ``docs/mogp-math.md`` section 9.1), all velocities
and commands in scaled units::

    x_k = [v_{k-1}, v_{k-2}, ..., v_{k-ny},  c_{k-1}, ..., c_{k-nu}]     (6 ny + 3 nu values)

with v = [u v w p q r] and c = [rpm, delta_r, delta_s]; the target is v_k (or v_k - v_{k-1}
with ``target="delta"``). ``command_lags="current"`` uses c_k .. c_{k-nu+1} instead (the ship
code's 2017 variant). ``layout="all"`` gives every output the whole regressor (27 values at
the default 3 + 3 lags); ``layout="own"`` gives output d only its own lags plus the commands
(3 + 9 = 12 values), as the seed author's ship code did. :meth:`NARXConfig.columns` says which
columns of the full regressor each output uses.

Scaling: one min-max scaler per variable (six velocities, three commands) from the training
data only, shared by the variable's lags and its target, so that fed-back predictions are in
the right units (a deliberate departure from the ship code's separate regressor/target
scalers; ``docs/paper-protocol.md`` section 5, item 15).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

from remus_env.dataset import Dataset
from remus_env.simulator import COMMAND_NAMES, OBSERVATION_NAMES, OBSERVATION_UNITS

#: the NARX outputs: the six body velocities, the first six states
N_OUT = 6
VELOCITY_NAMES = OBSERVATION_NAMES[:N_OUT]
VELOCITY_UNITS = OBSERVATION_UNITS[:N_OUT]
#: the NARX inputs: the three actuator commands
N_CMD = len(COMMAND_NAMES)

__all__ = ["COMMAND_NAMES", "N_CMD", "N_OUT", "VELOCITY_NAMES", "VELOCITY_UNITS", "NARXConfig", "Scaler",
           "check_dataset", "regressors", "training_data"]


@dataclass(frozen=True)
class NARXConfig:
    """Lags and layout of the NARX regressors.

    :param output_lags: ny, lags of the six velocities (paper: 3)
    :param input_lags: nu, lags of the three commands (paper: 3)
    :param layout: ``"all"`` (every output sees every velocity lag) or ``"own"``
    :param command_lags: ``"previous"`` (c_{k-1}.., paper eq. 3.16) or ``"current"`` (c_k..)
    :param target: ``"absolute"`` (v_k, paper) or ``"delta"`` (v_k - v_{k-1})
    """

    output_lags: int = 3
    input_lags: int = 3
    layout: str = "all"
    command_lags: str = "previous"
    target: str = "absolute"

    def __post_init__(self) -> None:
        if self.output_lags < 1 or self.input_lags < 1:
            raise ValueError(f"output_lags and input_lags must be >= 1, got {self.output_lags}, {self.input_lags}")
        if self.layout not in ("all", "own"):
            raise ValueError(f"layout must be 'all' or 'own', got {self.layout!r}")
        if self.command_lags not in ("previous", "current"):
            raise ValueError(f"command_lags must be 'previous' or 'current', got {self.command_lags!r}")
        if self.target not in ("absolute", "delta"):
            raise ValueError(f"target must be 'absolute' or 'delta', got {self.target!r}")

    @property
    def n_regressors(self) -> int:
        """Width of the full regressor: 6 ny + 3 nu."""
        return N_OUT * self.output_lags + N_CMD * self.input_lags

    @property
    def max_lag(self) -> int:
        """Samples needed before the first target (the free-run initialisation window)."""
        return max(self.output_lags, self.input_lags if self.command_lags == "previous" else self.input_lags - 1)

    def command_offsets(self) -> range:
        """Lags j of the commands c_{k-j} in the regressor: 1..nu ("previous") or 0..nu-1."""
        first = 1 if self.command_lags == "previous" else 0
        return range(first, first + self.input_lags)

    def columns(self) -> np.ndarray:
        """(D, p_d) indices into the full regressor used by each output."""
        full = np.arange(self.n_regressors)
        if self.layout == "all":
            return np.tile(full, (N_OUT, 1))
        cmd = np.arange(N_OUT * self.output_lags, self.n_regressors)
        return np.stack([np.r_[[d + N_OUT * k for k in range(self.output_lags)], cmd] for d in range(N_OUT)])

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Scaler:
    """Per-variable min-max map to [-1, 1]: x_s = 2 (x - lo) / (hi - lo) - 1 = a x + b.

    ``lo``/``hi`` have 9 entries: the six velocities then the three commands.
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]

    @classmethod
    def fit(cls, datasets: Sequence[Dataset]) -> "Scaler":
        """Ranges from the (training) datasets; a constant channel gets a unit range."""
        v = np.concatenate([d.velocities for d in datasets])
        c = np.concatenate([d.commands for d in datasets])
        x = np.concatenate([v, c], axis=1)
        lo, hi = x.min(axis=0), x.max(axis=0)
        flat = hi - lo < 1e-12
        lo, hi = np.where(flat, lo - 0.5, lo), np.where(flat, hi + 0.5, hi)
        return cls(tuple(map(float, lo)), tuple(map(float, hi)))

    @property
    def a(self) -> np.ndarray:
        return 2.0 / (np.asarray(self.hi) - np.asarray(self.lo))

    @property
    def b(self) -> np.ndarray:
        return -1.0 - np.asarray(self.lo) * self.a

    def scale_velocities(self, v: np.ndarray) -> np.ndarray:
        return v * self.a[:N_OUT] + self.b[:N_OUT]

    def unscale_velocities(self, v: np.ndarray) -> np.ndarray:
        return (v - self.b[:N_OUT]) / self.a[:N_OUT]

    def scale_commands(self, c: np.ndarray) -> np.ndarray:
        return c * self.a[N_OUT:] + self.b[N_OUT:]

    def unscale_covariance(self, cov: np.ndarray) -> np.ndarray:
        """Sigma_phys,de = Sigma_de / (a_d a_e) for covariances (..., 6, 6)."""
        a = self.a[:N_OUT]
        return cov / np.multiply.outer(a, a)

    def unscale_variance(self, var: np.ndarray) -> np.ndarray:
        return var / self.a[:N_OUT] ** 2

    def to_dict(self) -> dict[str, Any]:
        return {"lo": list(self.lo), "hi": list(self.hi),
                "variables": list(VELOCITY_NAMES + COMMAND_NAMES), "range": [-1.0, 1.0]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Scaler":
        return cls(tuple(map(float, d["lo"])), tuple(map(float, d["hi"])))


def check_dataset(ds: Dataset, config: NARXConfig) -> None:
    """Raise ``ValueError`` naming the problem for data the NARX model cannot use."""
    if ds.states.ndim != 2 or ds.states.shape[1] != 12 or ds.commands.shape[1:] != (3,):
        raise ValueError(f"dataset {ds.name!r}: expected states (n, 12) and commands (n, 3), "
                         f"got {ds.states.shape} and {ds.commands.shape} (mismatched channels)")
    if not (np.isfinite(ds.states).all() and np.isfinite(ds.commands).all()):
        raise ValueError(f"dataset {ds.name!r}: NaN or inf in the training data")
    if len(ds) <= config.max_lag + 1:
        raise ValueError(f"dataset {ds.name!r}: {len(ds)} samples are too few for {config.max_lag} lags "
                         f"(need at least {config.max_lag + 2})")


def regressors(ds: Dataset, config: NARXConfig, scaler: Scaler) -> tuple[np.ndarray, np.ndarray]:
    """Scaled full regressors X (N, 6 ny + 3 nu) and targets Y (N, 6) of one record.

    Row i predicts sample k = i + max_lag.
    """
    check_dataset(ds, config)
    v = scaler.scale_velocities(ds.velocities)
    c = scaler.scale_commands(ds.commands)
    L = config.max_lag
    n = len(ds)
    ks = np.arange(L, n)
    cols = [v[ks - j] for j in range(1, config.output_lags + 1)]
    cols += [c[ks - j] for j in config.command_offsets()]
    X = np.concatenate(cols, axis=1)
    Y = v[ks] - (v[ks - 1] if config.target == "delta" else 0.0)
    return X, Y


def training_data(datasets: Sequence[Dataset], config: NARXConfig,
                  scaler: "Scaler | None" = None) -> tuple[np.ndarray, np.ndarray, Scaler]:
    """Stack the regressors of several training records; fits the scaler if none is given."""
    if not datasets:
        raise ValueError("no training data")
    for d in datasets:
        check_dataset(d, config)
    scaler = scaler or Scaler.fit(datasets)
    parts = [regressors(d, config, scaler) for d in datasets]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]), scaler
