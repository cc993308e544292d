"""NARX data: lagged regressors, next-step targets and the [-1, 1] scaler.

Regressor of step k (paper eq. 3.16, ``docs/mogp-math.md`` section 9.1), all velocities
and commands in scaled units::

    x_k = [v_{k-1}, v_{k-2}, ..., v_{k-ny},  c_{k-1}, ..., c_{k-nu}]     (6 ny + 3 nu values)

with v = [u v w p q r] and c = [rpm, delta_r, delta_s]; the target is v_k (or v_k - v_{k-1}
with ``target="delta"``). ``attitude="sin"`` appends the attitude at the sample of the newest
velocity lag, ``[sin phi_{k-1}, sin theta_{k-1}]`` (:data:`ATTITUDE_NAMES`): the restoring
forces and moments g(eta) of the vehicle (``docs/remus100-model.md`` section 4.3) are
functions of sin theta, cos theta sin phi and cos theta cos phi, which inside the
envelope (|phi| <= 45 deg, |theta| <= 60 deg) are smooth functions of the two sines; the
sines are one-to-one with the angles there and already lie in [-1, 1], so they need no scaler
entry (the scaler keeps its nine variables). Raw angles would do as well inside the envelope;
the sines were chosen because they are the quantities g(eta) is written in. With one velocity
and one command lag and the attitude, the regressor is the vehicle's whole dynamic state for
commands held over each sample interval (the dynamics depend on neither position nor heading):
a Markov model of the sampled system. ``command_lags="current"`` uses c_k .. c_{k-nu+1} instead (the ship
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

import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from remus_env.dataset import Dataset
from remus_env.simulator import COMMAND_NAMES, OBSERVATION_NAMES, OBSERVATION_UNITS
from remus_env.state import PHI, THETA

#: the NARX outputs: the six body velocities, the first six states
N_OUT = 6
VELOCITY_NAMES = OBSERVATION_NAMES[:N_OUT]
VELOCITY_UNITS = OBSERVATION_UNITS[:N_OUT]
#: the NARX inputs: the three actuator commands
N_CMD = len(COMMAND_NAMES)
#: the attitude regressors of ``attitude="sin"`` (at the sample of the newest velocity lag)
ATTITUDE_NAMES = ("sin_phi", "sin_theta")
#: the attitude options: ``"none"`` (the paper) or ``"sin"``
ATTITUDES = ("none", "sin")
N_ATT = len(ATTITUDE_NAMES)

__all__ = ["ATTITUDES", "ATTITUDE_NAMES", "COMMAND_NAMES", "N_ATT", "N_CMD", "N_OUT", "VELOCITY_NAMES",
           "VELOCITY_UNITS", "MAX_LAGS", "NARXConfig", "Scaler", "attitude_regressors", "check_dataset",
           "check_sample_time", "common_sample_time", "record_sample_time", "regressors", "training_data"]

#: the most lags of either kind a configuration may have (far beyond any use; it keeps a model
#: file's configuration from asking for absurd regressors or networks)
MAX_LAGS = 1000


@dataclass(frozen=True)
class NARXConfig:
    """Lags and layout of the NARX regressors.

    :param output_lags: ny, lags of the six velocities (paper: 3)
    :param input_lags: nu, lags of the three commands (paper: 3)
    :param layout: ``"all"`` (every output sees every velocity lag) or ``"own"``
    :param command_lags: ``"previous"`` (c_{k-1}.., paper eq. 3.16) or ``"current"`` (c_k..)
    :param target: ``"absolute"`` (v_k, paper) or ``"delta"`` (v_k - v_{k-1})
    :param attitude: ``"none"`` (paper) or ``"sin"`` (append sin phi_{k-1}, sin theta_{k-1})
    """

    output_lags: int = 3
    input_lags: int = 3
    layout: str = "all"
    command_lags: str = "previous"
    target: str = "absolute"
    attitude: str = "none"

    def __post_init__(self) -> None:
        for name in ("output_lags", "input_lags"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
                raise ValueError(f"{name} must be an integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        if not (1 <= self.output_lags <= MAX_LAGS and 1 <= self.input_lags <= MAX_LAGS):
            raise ValueError(f"output_lags and input_lags must be in 1..{MAX_LAGS}, got {self.output_lags}, "
                             f"{self.input_lags}")
        if self.layout not in ("all", "own"):
            raise ValueError(f"layout must be 'all' or 'own', got {self.layout!r}")
        if self.command_lags not in ("previous", "current"):
            raise ValueError(f"command_lags must be 'previous' or 'current', got {self.command_lags!r}")
        if self.target not in ("absolute", "delta"):
            raise ValueError(f"target must be 'absolute' or 'delta', got {self.target!r}")
        if self.attitude not in ATTITUDES:
            raise ValueError(f"attitude must be one of {ATTITUDES}, got {self.attitude!r}")

    @property
    def n_regressors(self) -> int:
        """Width of the full regressor: 6 ny + 3 nu (+ 2 with the attitude)."""
        return N_OUT * self.output_lags + N_CMD * self.input_lags + self.n_attitude

    @property
    def n_attitude(self) -> int:
        """Attitude regressors: 2 with ``attitude="sin"``, else 0 (the last columns)."""
        return N_ATT if self.attitude == "sin" else 0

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
        cmd = np.arange(N_OUT * self.output_lags, self.n_regressors)  # commands and attitude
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
    def from_dict(cls, d: Mapping[str, Any]) -> "Scaler":
        """The scaler of :meth:`to_dict`, checked: 9 finite ``lo`` < ``hi`` pairs (a zero, negative
        or non-finite range would scale to inf or NaN), ``variables`` (if given) the 9 names.

        :param d: ``{"lo": [9 numbers], "hi": [9 numbers], "variables": [...]}``
        :raises ValueError: naming the problem
        """
        if not isinstance(d, Mapping):
            raise ValueError(f"a scaler must be an object with 'lo' and 'hi', got {type(d).__name__}")
        n = N_OUT + N_CMD
        names = VELOCITY_NAMES + COMMAND_NAMES
        bounds = []
        for key in ("lo", "hi"):
            values = d.get(key)
            if not (isinstance(values, (list, tuple)) and len(values) == n
                    and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)):
                raise ValueError(f"scaler {key!r} must be a list of {n} numbers (the 6 velocities and 3 commands)")
            bounds.append(np.asarray(values, dtype=float))
        lo, hi = bounds
        with np.errstate(all="ignore"):
            a = 2.0 / (hi - lo)
        bad = [names[i] for i in range(n) if not (np.isfinite(lo[i]) and np.isfinite(hi[i]) and hi[i] > lo[i]
                                                   and np.isfinite(a[i]))]
        if bad:
            raise ValueError(f"scaler ranges of {bad} are not finite with hi > lo (lo {lo.tolist()}, hi {hi.tolist()})")
        variables = d.get("variables")
        if variables is not None and not (isinstance(variables, list) and variables == list(names)):
            raise ValueError(f"scaler variables {str(variables)[:120]} are not {list(names)}")
        return cls(tuple(map(float, lo)), tuple(map(float, hi)))


def check_dataset(ds: Dataset, config: NARXConfig) -> None:
    """Raise ``ValueError`` naming the problem for data the NARX model cannot use: other
    channels, rows of different lengths, NaN or inf in the channels it uses (the velocities and
    commands, and roll and pitch with ``attitude="sin"``), or too few samples for the lags.

    :param ds: the record
    :param config: the NARX lags
    """
    states, commands, t = np.asarray(ds.states), np.asarray(ds.commands), np.asarray(ds.t)
    if states.ndim != 2 or states.shape[1] != 12 or commands.ndim != 2 or commands.shape[1] != 3:
        raise ValueError(f"dataset {ds.name!r}: expected states (n, 12) and commands (n, 3), "
                         f"got {states.shape} and {commands.shape} (mismatched channels)")
    if not (t.ndim == 1 and len(t) == len(states) == len(commands)):
        raise ValueError(f"dataset {ds.name!r}: times {t.shape}, states {states.shape} and commands "
                         f"{commands.shape} must have the same number of rows")
    if not (np.isfinite(states[:, :N_OUT]).all() and np.isfinite(commands).all()):
        raise ValueError(f"dataset {ds.name!r}: NaN or inf in the training data (velocities or commands)")
    if config.attitude != "none" and not np.isfinite(states[:, [PHI, THETA]]).all():
        raise ValueError(f"dataset {ds.name!r}: attitude={config.attitude!r} needs roll and pitch, but the record's "
                         f"phi/theta hold NaN or inf (a record without attitude); train with attitude='none'")
    if len(ds) <= config.max_lag + 1:
        raise ValueError(f"dataset {ds.name!r}: {len(ds)} samples are too few for {config.max_lag} lags "
                         f"(need at least {config.max_lag + 2}: the lag window and two more)")


def attitude_regressors(phi: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The attitude columns (..., 2) = [sin phi, sin theta] of ``attitude="sin"``.

    :param phi: roll [rad]
    :param theta: pitch [rad]
    """
    return np.stack([np.sin(phi), np.sin(theta)], axis=-1)


def record_sample_time(ds: Dataset) -> "float | None":
    """A record's sample time [s] from its metadata, or None where it records none.

    :param ds: the record
    """
    dt = ds.meta.get("sample_time") if isinstance(ds.meta, Mapping) else None
    return None if dt is None else float(dt)


def common_sample_time(datasets: Sequence[Dataset]) -> "float | None":
    """The one sample time of training records (None if none records one).

    :param datasets: the training records
    :raises ValueError: two records sampled at different times, naming both records and times
        (a NARX model has one sample time: its lags are samples)
    """
    first: "Dataset | None" = None
    for d in datasets:
        dt = record_sample_time(d)
        if dt is None:
            continue
        if first is None:
            first = d
            continue
        dt0 = record_sample_time(first)
        assert dt0 is not None
        if not math.isclose(dt, dt0, rel_tol=1e-9, abs_tol=1e-12):
            raise ValueError(f"records {first.name!r} (sample time {dt0:g} s) and {d.name!r} (sample time {dt:g} s) "
                             f"have different sample times: a NARX model is trained at one; resample the records "
                             f"or train on records of one sample time")
    return None if first is None else record_sample_time(first)


def check_sample_time(trained: "float | None", given: "float | None", where: str, what: str) -> None:
    """The one check that a model meets data (a record, an env's ``dt``) at its own sample time.

    :param trained: the model's sample time [s] (None: unknown, nothing to check)
    :param given: the other sample time [s] (None: unknown)
    :param where: the model, for the message (e.g. ``"model models/mogp"``)
    :param what: the other side, for the message (e.g. ``"the sample time of record 'exp4'"``)
    :raises ValueError: the two differ
    """
    if trained is None or given is None:
        return
    if not math.isclose(float(trained), float(given), rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(f"{where}: trained at a sample time of {float(trained):g} s, but {what} is "
                         f"{float(given):g} s: its lags would span other intervals")


def regressors(ds: Dataset, config: NARXConfig, scaler: Scaler) -> tuple[np.ndarray, np.ndarray]:
    """Scaled full regressors X (N, 6 ny + 3 nu [+ 2]) and targets Y (N, 6) of one record.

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
    if config.n_attitude:
        cols.append(attitude_regressors(ds.states[ks - 1, PHI], ds.states[ks - 1, THETA]))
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
    common_sample_time(datasets)
    scaler = scaler or Scaler.fit(datasets)
    parts = [regressors(d, config, scaler) for d in datasets]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]), scaler
