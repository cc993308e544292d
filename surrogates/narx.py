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

Scaling: one min-max scaler per variable (each output, each input) from the training
data only, shared by the variable's lags and its target, so that fed-back predictions are in
the right units (a deliberate departure from the ship code's separate regressor/target
scalers; ``docs/paper-protocol.md`` section 5, item 15).

Any numbers of outputs and inputs (decisions):

- The channels come from the data: the outputs are a record's ``Dataset.outputs`` (the
  ``states`` columns of role ``"output"``), the inputs its ``Dataset.inputs`` (the ``commands``
  columns). For the simulator's records these are the six velocities [u v w p q r] and the three
  commands, the REMUS default :data:`N_OUT` = 6, :data:`N_CMD` = 3. Above, read "v" as the
  n_out outputs and "c" as the n_in inputs: the regressor has n_out ny + n_in nu (+ 2) values.
- :class:`NARXConfig` carries the counts (``n_outputs``, ``n_inputs``, default 6 and 3) because
  the regressor's layout depends on them; a model's ``fit`` sets them from its training records
  (:meth:`NARXConfig.sized_for`), so a configuration made before the data is seen needs none.
  A model file without them (written before they existed) is a REMUS 6/3 model.
- :class:`Scaler` carries the channel names and units (the training records'); a trained model
  meets a record only when the record's output and input names are the model's, in order
  (:func:`check_channels`: otherwise a ``ValueError`` naming both sets).
- ``attitude="sin"`` reads roll and pitch from the REMUS state columns: it is refused for
  records whose outputs are not the six REMUS velocities.
- A record with ``meta["segments"]`` (pieces separated by gaps in time) is cut into its
  segments before regressors are made (:func:`record_segments`, i.e.
  :meth:`remus_env.dataset.Dataset.segments`), so that no NARX window crosses a gap; a
  segment too short for one window is skipped (its samples give no regressor row), and a
  record none of whose segments is long enough is refused. A free run
  (:func:`surrogates.simulate.simulate`) restarts at every segment likewise.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from remus_env.dataset import Dataset
from remus_env.simulator import COMMAND_NAMES, COMMAND_UNITS, OBSERVATION_NAMES, OBSERVATION_UNITS
from remus_env.state import PHI, THETA

#: the REMUS NARX outputs: the six body velocities, the first six states (the default count)
N_OUT = 6
VELOCITY_NAMES = OBSERVATION_NAMES[:N_OUT]
VELOCITY_UNITS = OBSERVATION_UNITS[:N_OUT]
#: the unit a channel of this name has when a model file records none (the simulator's channels)
DEFAULT_UNITS = dict(zip(OBSERVATION_NAMES + COMMAND_NAMES, OBSERVATION_UNITS + COMMAND_UNITS))
#: the REMUS NARX inputs: the three actuator commands (the default count)
N_CMD = len(COMMAND_NAMES)
#: the attitude regressors of ``attitude="sin"`` (at the sample of the newest velocity lag)
ATTITUDE_NAMES = ("sin_phi", "sin_theta")
#: the attitude options: ``"none"`` (the paper) or ``"sin"``
ATTITUDES = ("none", "sin")
N_ATT = len(ATTITUDE_NAMES)
#: the most outputs or inputs a model may have (a model file's counts are checked against it)
MAX_CHANNELS = 256

__all__ = ["ATTITUDES", "ATTITUDE_NAMES", "COMMAND_NAMES", "COMMAND_UNITS", "MAX_CHANNELS", "N_ATT", "N_CMD",
           "N_OUT", "VELOCITY_NAMES", "VELOCITY_UNITS", "MAX_LAGS", "NARXConfig", "Scaler", "attitude_regressors",
           "check_channels", "check_dataset", "check_model_channels", "check_training", "check_sample_time",
           "common_sample_time", "input_units", "output_units", "record_sample_time", "record_segments",
           "regressors", "require_remus", "require_remus_record", "training_data"]

#: the most lags of either kind a configuration may have (far beyond any use; it keeps a model
#: file's configuration from asking for absurd regressors or networks)
MAX_LAGS = 1000


def _count(name: str, value: Any) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if not 1 <= int(value) <= MAX_CHANNELS:
        raise ValueError(f"{name} must be in 1..{MAX_CHANNELS}, got {value}")
    return int(value)


@dataclass(frozen=True)
class NARXConfig:
    """Lags and layout of the NARX regressors.

    :param output_lags: ny, lags of the outputs (paper: 3)
    :param input_lags: nu, lags of the inputs (paper: 3)
    :param layout: ``"all"`` (every output sees every output lag) or ``"own"``
    :param command_lags: ``"previous"`` (c_{k-1}.., paper eq. 3.16) or ``"current"`` (c_k..)
    :param target: ``"absolute"`` (v_k, paper) or ``"delta"`` (v_k - v_{k-1})
    :param attitude: ``"none"`` (paper) or ``"sin"`` (append sin phi_{k-1}, sin theta_{k-1}; REMUS only)
    :param n_outputs: outputs of the model (REMUS: the 6 velocities); set from the data by a
        model's ``fit`` (:meth:`sized_for`)
    :param n_inputs: inputs of the model (REMUS: the 3 commands); set from the data likewise
    """

    output_lags: int = 3
    input_lags: int = 3
    layout: str = "all"
    command_lags: str = "previous"
    target: str = "absolute"
    attitude: str = "none"
    n_outputs: int = N_OUT
    n_inputs: int = N_CMD

    def __post_init__(self) -> None:
        for name in ("output_lags", "input_lags"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
                raise ValueError(f"{name} must be an integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        if not (1 <= self.output_lags <= MAX_LAGS and 1 <= self.input_lags <= MAX_LAGS):
            raise ValueError(f"output_lags and input_lags must be in 1..{MAX_LAGS}, got {self.output_lags}, "
                             f"{self.input_lags}")
        for name in ("n_outputs", "n_inputs"):
            object.__setattr__(self, name, _count(name, getattr(self, name)))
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
        """Width of the full regressor: n_out ny + n_in nu (+ 2 with the attitude)."""
        return self.n_outputs * self.output_lags + self.n_inputs * self.input_lags + self.n_attitude

    @property
    def n_attitude(self) -> int:
        """Attitude regressors: 2 with ``attitude="sin"``, else 0 (the last columns)."""
        return N_ATT if self.attitude == "sin" else 0

    @property
    def max_lag(self) -> int:
        """Samples needed before the first target (the free-run initialisation window)."""
        return max(self.output_lags, self.input_lags if self.command_lags == "previous" else self.input_lags - 1)

    def command_offsets(self) -> range:
        """Lags j of the inputs c_{k-j} in the regressor: 1..nu ("previous") or 0..nu-1."""
        first = 1 if self.command_lags == "previous" else 0
        return range(first, first + self.input_lags)

    def columns(self) -> np.ndarray:
        """(D, p_d) indices into the full regressor used by each output."""
        D = self.n_outputs
        full = np.arange(self.n_regressors)
        if self.layout == "all":
            return np.tile(full, (D, 1))
        cmd = np.arange(D * self.output_lags, self.n_regressors)  # inputs and attitude
        return np.stack([np.r_[[d + D * k for k in range(self.output_lags)], cmd] for d in range(D)])

    def sized(self, n_outputs: int, n_inputs: int) -> "NARXConfig":
        """This configuration for ``n_outputs`` outputs and ``n_inputs`` inputs.

        :param n_outputs: the number of outputs
        :param n_inputs: the number of inputs
        """
        if (n_outputs, n_inputs) == (self.n_outputs, self.n_inputs):
            return self
        return dataclasses.replace(self, n_outputs=n_outputs, n_inputs=n_inputs)

    def sized_for(self, datasets: Sequence[Dataset]) -> "NARXConfig":
        """This configuration sized from the first training record's outputs and inputs (the
        others must have the same channels: :meth:`Scaler.fit` and :func:`check_channels` check).

        :param datasets: the training records
        :raises ValueError: no records
        """
        if not datasets:
            raise ValueError("no training data")
        first = datasets[0]
        inputs = np.asarray(first.commands)
        return self.sized(len(first.output_columns), int(inputs.shape[1]) if inputs.ndim == 2 else N_CMD)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def output_units(ds: Dataset) -> list[str]:
    """Units of a record's outputs (``meta["channels"]["states"]["units"]`` at the output
    columns; the REMUS units where the record names none).

    :param ds: the record
    """
    units = ds.meta.get("channels", {}).get("states", {}).get("units", list(OBSERVATION_UNITS))
    return [str(units[j]) if j < len(units) else "" for j in ds.output_columns]


def input_units(ds: Dataset) -> list[str]:
    """Units of a record's inputs (``meta["channels"]["commands"]["units"]``; REMUS's by default).

    :param ds: the record
    """
    units = ds.meta.get("channels", {}).get("commands", {}).get("units", list(COMMAND_UNITS))
    return [str(u) for u in units]


def _names(value: Any, n: int, what: str) -> tuple[str, ...]:
    if not (isinstance(value, (list, tuple)) and len(value) == n and all(isinstance(v, str) for v in value)):
        raise ValueError(f"scaler {what} must be a list of {n} strings, got {str(value)[:120]}")
    return tuple(value)


@dataclass(frozen=True)
class Scaler:
    """Per-variable min-max map to [-1, 1]: x_s = 2 (x - lo) / (hi - lo) - 1 = a x + b.

    ``lo``/``hi`` have n_out + n_in entries: the outputs then the inputs (REMUS: the six
    velocities then the three commands). The channel names and units are the training
    records' (REMUS's by default).
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    outputs: tuple[str, ...] = VELOCITY_NAMES
    inputs: tuple[str, ...] = COMMAND_NAMES
    output_units: tuple[str, ...] = VELOCITY_UNITS
    input_units: tuple[str, ...] = COMMAND_UNITS

    def __post_init__(self) -> None:
        n = len(self.outputs) + len(self.inputs)
        if not (len(self.lo) == len(self.hi) == n):
            raise ValueError(f"scaler lo and hi must have {n} entries ({len(self.outputs)} outputs "
                             f"{list(self.outputs)} and {len(self.inputs)} inputs {list(self.inputs)}), got "
                             f"{len(self.lo)} and {len(self.hi)}")
        if len(self.output_units) != len(self.outputs) or len(self.input_units) != len(self.inputs):
            raise ValueError("scaler units must have one entry per output and per input")

    @property
    def n_outputs(self) -> int:
        return len(self.outputs)

    @property
    def n_inputs(self) -> int:
        return len(self.inputs)

    @classmethod
    def fit(cls, datasets: Sequence[Dataset]) -> "Scaler":
        """Ranges from the (training) datasets; a constant channel gets a unit range.

        :raises ValueError: records with different channels (naming both)
        """
        if not datasets:
            raise ValueError("no training data")
        first = datasets[0]
        outputs, inputs = tuple(first.output_names), tuple(first.input_names)
        for d in datasets[1:]:
            if output_units(d) + input_units(d) != output_units(first) + input_units(first):
                raise ValueError(f"records {first.name!r} (units {output_units(first) + input_units(first)}) and "
                                 f"{d.name!r} (units {output_units(d) + input_units(d)}) have the same channels in "
                                 f"different units: a model is trained on records of the same units")
            if tuple(d.output_names) != outputs or tuple(d.input_names) != inputs:
                raise ValueError(f"records {first.name!r} (outputs {list(outputs)}, inputs {list(inputs)}) and "
                                 f"{d.name!r} (outputs {d.output_names}, inputs {d.input_names}) have different "
                                 f"channels: a model is trained on records of the same channels")
        v = np.concatenate([d.outputs for d in datasets])
        c = np.concatenate([d.inputs for d in datasets])
        x = np.concatenate([v, c], axis=1)
        lo, hi = x.min(axis=0), x.max(axis=0)
        flat = hi - lo < 1e-12
        lo, hi = np.where(flat, lo - 0.5, lo), np.where(flat, hi + 0.5, hi)
        return cls(tuple(map(float, lo)), tuple(map(float, hi)), outputs, inputs,
                   tuple(output_units(first)), tuple(input_units(first)))

    @property
    def a(self) -> np.ndarray:
        return 2.0 / (np.asarray(self.hi) - np.asarray(self.lo))

    @property
    def b(self) -> np.ndarray:
        return -1.0 - np.asarray(self.lo) * self.a

    def scale_outputs(self, v: np.ndarray) -> np.ndarray:
        """Outputs (..., n_out) in physical units -> scaled."""
        n = self.n_outputs
        return v * self.a[:n] + self.b[:n]

    def unscale_outputs(self, v: np.ndarray) -> np.ndarray:
        """Scaled outputs (..., n_out) -> physical units."""
        n = self.n_outputs
        return (v - self.b[:n]) / self.a[:n]

    def scale_inputs(self, c: np.ndarray) -> np.ndarray:
        """Inputs (..., n_in) in physical units -> scaled."""
        n = self.n_outputs
        return c * self.a[n:] + self.b[n:]

    def unscale_covariance(self, cov: np.ndarray) -> np.ndarray:
        """Sigma_phys,de = Sigma_de / (a_d a_e) for covariances (..., n_out, n_out)."""
        a = self.a[:self.n_outputs]
        return cov / np.multiply.outer(a, a)

    def unscale_variance(self, var: np.ndarray) -> np.ndarray:
        return var / self.a[:self.n_outputs] ** 2

    def channels(self) -> dict[str, Any]:
        """The channel section of a model's ``model.json``: ``n_outputs``, ``n_inputs``, ``outputs``,
        ``inputs``, ``units`` (of the outputs) and ``input_units``."""
        return {"n_outputs": self.n_outputs, "n_inputs": self.n_inputs, "outputs": list(self.outputs),
                "inputs": list(self.inputs), "units": list(self.output_units), "input_units": list(self.input_units)}

    def to_dict(self) -> dict[str, Any]:
        return {"lo": list(self.lo), "hi": list(self.hi), "variables": list(self.outputs + self.inputs),
                "range": [-1.0, 1.0], "n_outputs": self.n_outputs,
                "units": list(self.output_units + self.input_units)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Scaler":
        """The scaler of :meth:`to_dict`, checked: n_out + n_in finite ``lo`` < ``hi`` pairs (a zero,
        negative or non-finite range would scale to inf or NaN), ``variables`` the names. Without
        ``n_outputs`` (a file written before the counts were stored) it is the REMUS scaler: 9
        ranges, ``variables`` (if given) the six velocities and three commands. Without ``units``
        (a file written before units were stored) each channel has the project's default unit
        (:data:`DEFAULT_UNITS`: the REMUS units of the REMUS channel names) or, for another name,
        ``""``, which :func:`check_channels` does not compare.

        :param d: ``{"lo": [numbers], "hi": [numbers], "variables": [names], "n_outputs": n, "units": [...]}``
        :raises ValueError: naming the problem
        """
        if not isinstance(d, Mapping):
            raise ValueError(f"a scaler must be an object with 'lo' and 'hi', got {type(d).__name__}")
        remus = "n_outputs" not in d
        if remus:
            n_out, n = N_OUT, N_OUT + N_CMD
        else:
            n_out = _count("scaler n_outputs", d["n_outputs"])
            lo_given = d.get("lo")
            n = len(lo_given) if isinstance(lo_given, (list, tuple)) else -1
            if not n_out < n <= n_out + MAX_CHANNELS:
                raise ValueError(f"scaler 'lo' must hold the {n_out} outputs and at least one input, got "
                                 f"{str(lo_given)[:80]}")
        bounds = []
        for key in ("lo", "hi"):
            values = d.get(key)
            if not (isinstance(values, (list, tuple)) and len(values) == n
                    and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)):
                what = "the 6 velocities and 3 commands" if remus else f"{n_out} outputs and {n - n_out} inputs"
                raise ValueError(f"scaler {key!r} must be a list of {n} numbers ({what})")
            bounds.append(np.asarray(values, dtype=float))
        lo, hi = bounds
        if remus:
            names: tuple[str, ...] = VELOCITY_NAMES + COMMAND_NAMES
            variables = d.get("variables")
            if variables is not None and not (isinstance(variables, list) and variables == list(names)):
                raise ValueError(f"scaler variables {str(variables)[:120]} are not {list(names)}")
            units: tuple[str, ...] = VELOCITY_UNITS + COMMAND_UNITS
        else:
            names = _names(d.get("variables"), n, "variables")
            if len(set(names)) != n:
                raise ValueError(f"scaler variables {list(names)} are not unique")
            units = _names(d["units"], n, "units") if "units" in d else tuple(DEFAULT_UNITS.get(v, "") for v in names)
        with np.errstate(all="ignore"):
            a = 2.0 / (hi - lo)
        bad = [names[i] for i in range(n) if not (np.isfinite(lo[i]) and np.isfinite(hi[i]) and hi[i] > lo[i]
                                                   and np.isfinite(a[i]))]
        if bad:
            raise ValueError(f"scaler ranges of {bad} are not finite with hi > lo (lo {lo.tolist()}, hi {hi.tolist()})")
        return cls(tuple(map(float, lo)), tuple(map(float, hi)), names[:n_out], names[n_out:], units[:n_out],
                   units[n_out:])


def check_channels(ds: Dataset, scaler: Scaler, where: str = "the model") -> None:
    """The one check that a record has the channels a model was trained on: names, in order, and
    units. A model unit of ``""`` (a file that recorded no units for a channel the project has no
    default for, :meth:`Scaler.from_dict`) is not compared.

    :param ds: the record
    :param scaler: the model's scaler (its channel names and units)
    :param where: the model, for the message
    :raises ValueError: naming the model's channels and the record's (or their units)
    """
    outputs, inputs = ds.output_names, ds.input_names
    if outputs != list(scaler.outputs) or inputs != list(scaler.inputs):
        raise ValueError(f"{where} was trained on {scaler.n_outputs} outputs {list(scaler.outputs)} and "
                         f"{scaler.n_inputs} inputs {list(scaler.inputs)}, but record {ds.name!r} has "
                         f"{len(outputs)} outputs {outputs} and {len(inputs)} inputs {inputs}")
    record_units = output_units(ds) + input_units(ds)
    model_units = list(scaler.output_units + scaler.input_units)
    differ = [f"{name} [{mine}] vs [{theirs}]" for name, mine, theirs in
              zip(list(scaler.outputs + scaler.inputs), model_units, record_units) if mine and mine != theirs]
    if differ:
        raise ValueError(f"{where} was trained on other units than record {ds.name!r} has (model vs record): "
                         f"{', '.join(differ)}")


def check_model_channels(config: NARXConfig, scaler: "Scaler | None") -> None:
    """A saved model's configuration and scaler agree on the numbers of outputs and inputs.

    :param config: the model's NARX configuration
    :param scaler: its scaler (None: nothing to check)
    :raises ValueError: naming both counts
    """
    if scaler is not None and (scaler.n_outputs, scaler.n_inputs) != (config.n_outputs, config.n_inputs):
        raise ValueError(f"the NARX configuration has {config.n_outputs} outputs and {config.n_inputs} inputs, but "
                         f"the scaler has {scaler.n_outputs} outputs {list(scaler.outputs)} and {scaler.n_inputs} "
                         f"inputs {list(scaler.inputs)}")


def require_remus(scaler: "Scaler | None", what: str) -> None:
    """Refuse a model whose channels are not the REMUS ones (the parts built on the REMUS physics
    or pose integration: the grey-box, the surrogate env, rollout).

    :param scaler: the model's scaler (None: untrained, nothing to check)
    :param what: the part, for the message (e.g. ``"the surrogate env"``)
    :raises ValueError: naming the channels needed and the model's
    """
    if scaler is not None:
        _require_remus(tuple(scaler.outputs), tuple(scaler.inputs), what, "this model has")


def require_remus_record(ds: Dataset, what: str) -> None:
    """Refuse a record whose channels are not the REMUS ones (see :func:`require_remus`).

    :param ds: the record
    :param what: the part, for the message (e.g. ``"the grey-box model"``)
    :raises ValueError: naming the channels needed and the record's
    """
    _require_remus(tuple(ds.output_names), tuple(ds.input_names), what, f"record {ds.name!r} has")


def _require_remus(outputs: tuple[str, ...], inputs: tuple[str, ...], what: str, whose: str) -> None:
    if outputs != VELOCITY_NAMES or inputs != COMMAND_NAMES:
        raise ValueError(f"{what} needs the REMUS channels: outputs {list(VELOCITY_NAMES)} (the body velocities "
                         f"of its physics and pose integration) and inputs {list(COMMAND_NAMES)}; {whose} "
                         f"outputs {list(outputs)} and inputs {list(inputs)}")


def record_segments(ds: Dataset) -> list[Dataset]:
    """A record cut at its gaps: :meth:`remus_env.dataset.Dataset.segments` (one dataset per
    ``meta["segments"]`` entry, named ``NAME.segK``), or the record itself when it has one
    segment (or none: an empty record).

    :param ds: the record
    :raises ValueError: a malformed ``segments`` entry (naming the record)
    """
    try:
        pieces = ds.segments()
    except (TypeError, ValueError) as e:
        raise ValueError(f"dataset {ds.name!r}: its segments cannot be read ({e})") from None
    return [ds] if len(pieces) <= 1 else pieces


def check_dataset(ds: Dataset, config: NARXConfig, scaler: "Scaler | None" = None) -> None:
    """Raise ``ValueError`` naming the problem for data the NARX model cannot use: other
    channels than the configuration's counts (or, with ``scaler``, than the model's names),
    rows of different lengths, NaN or inf in the channels it uses (the outputs and inputs, and
    roll and pitch with ``attitude="sin"``), or too few samples for the lags.

    :param ds: the record
    :param config: the NARX lags and channel counts
    :param scaler: the model's scaler, whose channel names the record must have (None: not checked)
    """
    states, commands, t = np.asarray(ds.states), np.asarray(ds.commands), np.asarray(ds.t)
    if states.ndim != 2 or commands.ndim != 2:
        raise ValueError(f"dataset {ds.name!r}: expected states (n, channels) and commands (n, channels), "
                         f"got {states.shape} and {commands.shape} (mismatched channels)")
    channels = ds.meta.get("channels") if isinstance(ds.meta, Mapping) else None
    channels = channels if isinstance(channels, Mapping) else {}
    for group, array, default in (("states", states, OBSERVATION_NAMES), ("commands", commands, COMMAND_NAMES)):
        section = channels.get(group)
        names = section.get("names", default) if isinstance(section, Mapping) else default
        names = names if isinstance(names, (list, tuple)) else ()
        if len(names) != array.shape[1]:
            raise ValueError(f"dataset {ds.name!r}: {group} has {array.shape[1]} columns but its channels name "
                             f"{len(names)} ({list(names)[:12]}) (mismatched channels)")
    try:
        columns = ds.output_columns
    except (TypeError, AttributeError, KeyError):
        raise ValueError(f"dataset {ds.name!r}: its channel roles cannot be read") from None
    if not columns or max(columns) >= states.shape[1]:
        raise ValueError(f"dataset {ds.name!r}: output columns {columns} do not fit states {states.shape}")
    if scaler is not None:  # a trained model: its channel names (and so their numbers)
        check_channels(ds, scaler)
    if len(columns) != config.n_outputs or commands.shape[1] != config.n_inputs:
        raise ValueError(f"dataset {ds.name!r}: expected {config.n_outputs} outputs and {config.n_inputs} inputs, "
                         f"got {len(columns)} outputs {ds.output_names} and {commands.shape[1]} inputs "
                         f"(mismatched channels; states {states.shape}, commands {commands.shape})")
    if not (t.ndim == 1 and len(t) == len(states) == len(commands)):
        raise ValueError(f"dataset {ds.name!r}: times {t.shape}, states {states.shape} and commands "
                         f"{commands.shape} must have the same number of rows")
    if not (np.isfinite(states[:, columns]).all() and np.isfinite(commands).all()):
        raise ValueError(f"dataset {ds.name!r}: NaN or inf in the training data (outputs or inputs)")
    if config.attitude != "none":
        if tuple(ds.output_names) != VELOCITY_NAMES or states.shape[1] <= max(PHI, THETA):
            raise ValueError(f"dataset {ds.name!r}: attitude={config.attitude!r} reads the REMUS roll and pitch, "
                             f"but the record's outputs are {ds.output_names}; train with attitude='none'")
        if not np.isfinite(states[:, [PHI, THETA]]).all():
            raise ValueError(f"dataset {ds.name!r}: attitude={config.attitude!r} needs roll and pitch, but the "
                             f"record's phi/theta hold NaN or inf (a record without attitude); train with "
                             f"attitude='none'")
    longest = max(len(piece) for piece in record_segments(ds))
    if longest <= config.max_lag + 1:
        gaps = "" if longest == len(ds) else f" (its longest segment has {longest})"
        raise ValueError(f"dataset {ds.name!r}: {len(ds)} samples{gaps} are too few for {config.max_lag} lags "
                         f"(need at least {config.max_lag + 2} in one segment: the lag window and two more)")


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
    """Scaled full regressors X (N, n_out ny + n_in nu [+ 2]) and targets Y (N, n_out) of one record.

    Row i predicts sample k = i + max_lag (of a record without gaps; a record with segments
    gives the rows of each segment long enough for one window, one after the other).

    :param ds: the record
    :param config: the NARX lags (and channel counts)
    :param scaler: the model's scaler (its channel names must be the record's)
    """
    check_dataset(ds, config, scaler)
    parts = [_segment_regressors(piece, config, scaler) for piece in record_segments(ds)
             if len(piece) > config.max_lag]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _segment_regressors(ds: Dataset, config: NARXConfig, scaler: Scaler) -> tuple[np.ndarray, np.ndarray]:
    v = scaler.scale_outputs(ds.outputs)
    c = scaler.scale_inputs(ds.inputs)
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


def check_training(datasets: Sequence[Dataset], config: NARXConfig) -> NARXConfig:
    """Check training records before any work and return ``config`` sized for them: the same
    channels in every record (:meth:`Scaler.fit`'s check), each usable
    (:func:`check_dataset`), one sample time (:func:`common_sample_time`).

    :param datasets: the training records
    :param config: the NARX configuration (its counts are replaced by the records')
    :raises ValueError: naming the record and the problem
    """
    datasets = list(datasets)
    sized = config.sized_for(datasets)
    first = datasets[0]
    for d in datasets[1:]:
        if d.output_names != first.output_names or d.input_names != first.input_names:
            raise ValueError(f"records {first.name!r} (outputs {first.output_names}, inputs {first.input_names}) and "
                             f"{d.name!r} (outputs {d.output_names}, inputs {d.input_names}) have different "
                             f"channels: a model is trained on records of the same channels")
    for d in datasets:
        check_dataset(d, sized)
    common_sample_time(datasets)
    return sized


def training_data(datasets: Sequence[Dataset], config: NARXConfig,
                  scaler: "Scaler | None" = None) -> tuple[np.ndarray, np.ndarray, Scaler]:
    """Stack the regressors of several training records (each cut at its gaps); fits the scaler
    if none is given.

    :param datasets: the training records (the same channels, those of ``config``)
    :param config: the NARX configuration (sized for the records: :meth:`NARXConfig.sized_for`)
    :param scaler: the scaler to use (None: fitted on ``datasets``)
    """
    if not datasets:
        raise ValueError("no training data")
    for d in datasets:
        check_dataset(d, config)
    common_sample_time(datasets)
    scaler = scaler or Scaler.fit(datasets)
    parts = [regressors(d, config, scaler) for d in datasets]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]), scaler
