"""The learned-model backend of ``Remus100Surrogate-v0``: B REMUS 100 vehicles whose body
velocities come from a trained NARX model.

:class:`SurrogateBatch` is a :class:`remus_env.vehicle_env.VehicleBatch`: what the surrogate
env (a batch of one), the surrogate vector env (a batch of N) and the planners'
:func:`surrogates.rollout.rollout` (a batch of candidates) step, each through the one
:class:`remus_env.vehicle_env.TaskBatch` (task set-points, rewards, terminations). The
velocities of all B vehicles come from one batched prediction per time step
(:class:`surrogates.propagation.Propagator`, the recursion :func:`surrogates.simulate.simulate`
runs), the pose from the exact kinematics (:mod:`surrogates.pose`); the blow-up test is the
simulator's (:func:`remus_env.simulator.blown_up`). No Python loop runs over vehicles.

Units: states, commands, means and covariances are physical (SI, rad, rpm); ``std_scaled``
(the quantity the uncertainty penalty and ``max_std`` use) is in the model's scaled units, where
every velocity's training range is [-1, 1], so the six outputs are comparable.

Loading and checking a model (:func:`prepare_model`) happens here too, so that every bad input
-- a missing directory, another schema, an object of no registered model kind, lags or
channels the env cannot use -- raises when the env is made, not at its first step. A model of
another system (outputs other than the six REMUS body velocities, inputs other than the three
commands: :mod:`surrogates.narx`, any channels) is refused there with a ``ValueError`` naming the
channels the env needs (:func:`surrogates.narx.require_remus`): the pose integration and the
action mapping are the REMUS's.

Devices: ``device`` (:mod:`surrogates.device`) says where the model predicts; None (the
default) leaves a model object where it is and loads a model directory on the CPU. The batch
itself (states, poses, rewards, the propagator's windows) is NumPy on the host: one prediction
per step crosses to the device and back (for B = 4096 candidates a few MB), which is what the
planners' batched rollouts need from a GPU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch

from remus_env.simulator import COMMAND_NAMES, CRUISE_RPM, Remus100Simulator, blown_up, default_state
from remus_env.state import POSE, VELOCITIES
from remus_env.vehicle_env import STATE_OPTIONS, SimulatorActions, VehicleStep, start_command, state_option

from .contract import Surrogate
from .device import DeviceLike, resolve_device
from .narx import N_CMD, N_OUT, VELOCITY_NAMES, check_sample_time, require_remus
from .propagation import PROPAGATIONS, Propagator
from .registry import ModelKind, kind_of, load

CRUISE_COMMAND = (CRUISE_RPM, 0.0, 0.0)


# ----------------------------------------------------------------------------- model checks
@dataclass
class PreparedModel:
    """A model the surrogate can step, with what the checks found.

    :param model: the loaded model
    :param dt: sample time [s]
    :param source: directory it was loaded from, or ``None`` for an object
    """

    model: Surrogate
    dt: float
    source: "str | None"

    @property
    def spec(self) -> ModelKind:
        """The model's registry entry."""
        return kind_of(self.model)

    @property
    def has_variance(self) -> bool:
        return self.spec.has_variance


def _lags_tuple(lags: Any) -> "tuple[int, int] | None":
    if lags is None:
        return None
    if isinstance(lags, (int, np.integer)):
        return int(lags), int(lags)
    values = tuple(int(v) for v in lags)
    if len(values) != 2:
        raise ValueError(f"lags must be an int or [output_lags, input_lags], got {lags!r}")
    return values


def prepare_model(model: Any, propagation: str = "naive", lags: Any = None,
                  dt: "float | None" = None, device: "DeviceLike | None" = None) -> PreparedModel:
    """Load (if a path) and check a model for stepping; raise a clear error if it cannot be used.

    :param model: a model directory (str / path) or an already-loaded model (or a
        :class:`PreparedModel`, returned as is)
    :param propagation: ``"naive"``, ``"mc"`` or ``"taylor"`` (checked against the model)
    :param lags: expected lags, ``ny`` or ``[ny, nu]``; None accepts the model's
    :param dt: sample time [s] for a model that does not record one (must agree if it does)
    :param device: where the model predicts: a directory is loaded there, a model object (or
        the model of a :class:`PreparedModel`) moved there in place; None: a directory loads on
        the CPU, an object stays where it is
    :raises surrogates.device.DeviceError: an unknown or unavailable device
    :raises surrogates.persistence.ModelFileError: missing directory, another schema or version, corrupt files
    :raises ValueError: a model the surrogate cannot step (see the message)
    """
    dev = None if device is None else resolve_device(device)
    if isinstance(model, PreparedModel):
        if dev is not None:
            model.model.to(dev)
        return model
    if model is None:
        raise ValueError("Remus100Surrogate-v0 needs model=<saved model directory> (see `remus train`)")
    if propagation not in PROPAGATIONS:
        raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
    source = None
    if isinstance(model, (str, os.PathLike)):
        source = str(model)
        model = load(source, "cpu" if dev is None else dev)  # ModelFileError: missing, schema, version, kind, checksum
    where = f"model {source}" if source else f"model {type(model).__name__}"
    spec = kind_of(model)  # ValueError for an object of no registered kind
    meta: Mapping[str, Any] = model.meta  # what load() read and checked (empty for a model built here)
    if not model.trained:
        raise ValueError(f"{where}: the model is not trained")
    if dev is not None and source is None:
        model.to(dev)
    _check_channels(model, meta, where)
    narx = model.narx
    if narx.command_lags != "previous":
        raise ValueError(f"{where}: trained with command_lags={narx.command_lags!r} (v_k regressed on c_k, the "
                         f"command held after sample k): an env step cannot know it; retrain with "
                         f"command_lags='previous'")
    want = _lags_tuple(lags)
    if want is not None and want != (narx.output_lags, narx.input_lags):
        raise ValueError(f"{where}: trained with {narx.output_lags} output and {narx.input_lags} input lags, "
                         f"the env expects {want[0]} and {want[1]}")
    spec.check_propagation(propagation, f"{where}: ")  # ValueError listing the kind's propagations
    sample_time = model.sample_time
    if sample_time is None and dt is None:
        raise ValueError(f"{where}: the model records no sample time; pass dt=<seconds>")
    check_sample_time(sample_time, dt, where, "the given dt")  # the check simulate() makes against a record
    step = float(sample_time) if sample_time is not None else float(dt or 0.0)
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"{where}: sample time must be a positive number of seconds, got {step!r}")
    return PreparedModel(model, step, source)


def _check_channels(model: Surrogate, meta: Mapping[str, Any], where: str) -> None:
    """The model must map [rpm, delta_r, delta_s] commands to the six body velocities."""
    scaler = model.scaler
    require_remus(scaler, where)  # a model of another system: ValueError naming the channels needed
    if scaler is None or len(scaler.lo) != N_OUT + N_CMD or len(scaler.hi) != N_OUT + N_CMD:
        raise ValueError(f"{where}: needs a scaler of the 6 velocities and 3 commands "
                         f"({N_OUT + N_CMD} ranges), got {None if scaler is None else len(scaler.lo)}")
    expected = {"outputs": list(VELOCITY_NAMES), "inputs": list(COMMAND_NAMES)}
    for key, names in expected.items():
        if key in meta and list(meta[key]) != names:
            raise ValueError(f"{where}: model.json {key} {meta[key]} are not the env's {names}")
    variables = (meta.get("scaler") or {}).get("variables")
    if variables is not None and list(variables) != list(VELOCITY_NAMES + COMMAND_NAMES):
        raise ValueError(f"{where}: scaled channels {variables} are not the env's "
                         f"{list(VELOCITY_NAMES + COMMAND_NAMES)}")


# ----------------------------------------------------------------------------- start windows
def _rows(value: Any, k: int, width: int, name: str, need: int, what: str) -> np.ndarray:
    """(m, width) or (k, m, width) -> (k, m, width) float array with m >= ``need`` rows.

    :param value: the history entry
    :param k: vehicles started
    :param width: values per row
    :param name: the entry's key, for messages
    :param need: rows the model needs
    :param what: what those rows are, for messages
    """
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"history {name!r} must be an array of numbers of shape (m, {width}), m >= {need}") from None
    if a.ndim == 2 and a.shape[1] == width:
        a = np.broadcast_to(a, (k, *a.shape))
    if a.ndim != 3 or a.shape[0] != k or a.shape[2] != width:
        raise ValueError(f"history {name!r} must have shape (m, {width})" + (f" or ({k}, m, {width})" if k > 1 else "")
                         + f" with m >= {need}, oldest row first, got {np.shape(value)}")
    if a.shape[1] < need:
        raise ValueError(f"history holds {a.shape[1]} {name} rows; the model needs the last {need} ({what})")
    if not np.isfinite(a).all():
        raise ValueError(f"history {name!r} contains NaN or inf")
    return a


@dataclass
class StartWindows:
    """Physical start of k vehicles: states (k, 12), velocity window (k, ny, 6) newest first,
    command history (k, nu - 1, 3) newest first, last applied command (k, 3)."""

    states: np.ndarray
    velocities: np.ndarray
    commands: np.ndarray
    last_command: np.ndarray


def start_windows(k: int, ny: int, nu: int, default: np.ndarray,
                  options: "Mapping[str, Any] | None") -> StartWindows:
    """Start states and lag windows from reset options (see :meth:`SurrogateBatch.reset`);
    ``"state"`` and ``"command"`` are parsed as every env parses them
    (:func:`remus_env.vehicle_env.state_option`, :func:`~remus_env.vehicle_env.start_command`)."""
    options = options or {}
    history = options.get("history")
    if history is not None and not isinstance(history, Mapping):
        raise ValueError("options['history'] must be a dict with 'states' or 'velocities', and 'commands'")
    held = start_command(k, options)
    held = np.tile(CRUISE_COMMAND, (k, 1)) if held is None else held
    states = state_option(k, options)
    if history is None:
        states = np.tile(default, (k, 1)) if states is None else states
        velocities = np.repeat(states[:, None, VELOCITIES], ny, axis=1)
        commands = np.repeat(held[:, None, :], nu - 1, axis=1)
        return StartWindows(states, velocities, commands, held)
    unknown = set(history) - {"states", "velocities", "commands"}
    if unknown:
        raise ValueError(f"options['history'] has unknown keys {sorted(unknown)}; use 'states' or 'velocities', "
                         f"and 'commands'")
    if ("states" in history) == ("velocities" in history):
        raise ValueError("options['history'] needs exactly one of 'states' (m, 12) or 'velocities' (m, 6)")
    what = "v_k, v_k-1, ...: the last row is the current sample"
    if "states" in history:
        rec = _rows(history["states"], k, 12, "states", max(ny, 1), what)
        vel = rec[:, :, VELOCITIES]
        if states is None:
            states = rec[:, -1].copy()
    else:
        vel = _rows(history["velocities"], k, 6, "velocities", max(ny, 1), what)
        if states is None:
            states = np.tile(default, (k, 1))
            states[:, VELOCITIES] = vel[:, -1]
    if not np.allclose(states[:, VELOCITIES], vel[:, -1], rtol=0, atol=1e-9):
        raise ValueError("options['state'] velocities must equal the last history row (the current sample)")
    velocities = vel[:, ::-1][:, :ny].copy()  # newest first
    if history.get("commands") is not None:
        cmd = _rows(history["commands"], k, 3, "commands", nu - 1,
                    "c_k-1, ...: the commands held over the intervals before the current sample")
        commands = cmd[:, ::-1][:, :nu - 1].copy()
        last = cmd[:, -1].copy() if cmd.shape[1] else held
    else:
        commands = np.repeat(held[:, None, :], nu - 1, axis=1)
        last = held
    return StartWindows(states, velocities, commands, last)


# ----------------------------------------------------------------------------- batch
@dataclass
class BatchStep(VehicleStep):
    """What :meth:`SurrogateBatch.step` returns for B vehicles (physical units unless noted).

    Besides :class:`~remus_env.vehicle_env.VehicleStep`'s ``actions`` (clipped), ``failures``
    (``"uncertain"``, ``"blown up"``, ``"model diverged"``, in rising precedence) and
    ``penalty`` (lambda * mean(std_scaled)): ``states`` (B, 12) new states; ``mean`` (B, 6)
    predicted velocities; ``cov`` (B, 6, 6) predictive covariance or None (means only);
    ``std_scaled`` (B, 6) its standard deviations in scaled units; ``command`` (B, 3) applied.
    """

    states: np.ndarray
    mean: np.ndarray
    cov: "np.ndarray | None"
    std_scaled: np.ndarray
    command: np.ndarray

    def info(self) -> dict:
        """The surrogate's ``info`` arrays: ``mean``, ``variance``, ``std``, ``covariance``,
        ``std_scaled`` and ``uncertainty_penalty`` (the envs add ``raw_reward``)."""
        cov = self.cov if self.cov is not None else np.zeros((len(self.mean), N_OUT, N_OUT))
        var = np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None)
        return {"mean": self.mean, "variance": var, "std": np.sqrt(var), "covariance": cov,
                "std_scaled": self.std_scaled, "uncertainty_penalty": self.penalty}


class SurrogateBatch(SimulatorActions):
    """B surrogate vehicles stepped together (see the module docstring).

    :param model: model directory, loaded model or :class:`PreparedModel`
    :param num: batch size B
    :param propagation: ``"naive"``, ``"mc"`` or ``"taylor"``
    :param particles: Monte Carlo particles per vehicle
    :param params: parameter set of the action mapping and the default start (as ``Remus100-v0``)
    :param uncertainty_penalty: lambda of ``reward = raw_reward - lambda * mean(std_scaled)``
    :param max_std: end a vehicle (``"uncertain"``) when max(std_scaled) exceeds it (None: never)
    :param variance: naive only: False skips the covariance (planners that need means only)
    :param lags: expected model lags (see :func:`prepare_model`)
    :param dt: sample time for models that record none
    :param feedback: ``"latent"`` or ``"noisy"`` (see :mod:`surrogates.propagation`)
    :param pose_step: largest RK4 sub-step of the pose integration [s]
    :param device: where the model predicts (see the module docstring; None: where it is)
    :param calibrated: report calibrated covariances where the model carries a horizon calibration
    """

    option_axes = {**STATE_OPTIONS, "history": {"states": 2, "velocities": 2, "commands": 2}}

    def __init__(self, model: Any, num: int = 1, propagation: str = "naive", particles: int = 32,
                 params: Any = None, uncertainty_penalty: float = 0.0, max_std: "float | None" = None,
                 variance: bool = True, lags: Any = None, dt: "float | None" = None, feedback: str = "latent",
                 pose_step: float = 0.1, device: "DeviceLike | None" = None, calibrated: bool = True) -> None:
        self.prepared = prepare_model(model, propagation, lags, dt, device)
        self.model = self.prepared.model
        scaler = self.model.scaler
        assert scaler is not None  # prepare_model checked it
        self.scaler = scaler
        a, b = scaler.a, scaler.b  # x_scaled = a x + b (cached: the Scaler recomputes them)
        self._va, self._vb, self._ca, self._cb = a[:N_OUT], b[:N_OUT], a[N_OUT:], b[N_OUT:]
        self._cov_scale = np.multiply.outer(self._va, self._va)
        self.dt = self.prepared.dt
        self.num = int(num)
        if self.num < 1:
            raise ValueError(f"num must be >= 1, got {num}")
        if not np.isfinite(uncertainty_penalty) or uncertainty_penalty < 0:
            raise ValueError(f"uncertainty_penalty must be a finite number >= 0, got {uncertainty_penalty!r}")
        if max_std is not None and not (np.isfinite(max_std) and max_std > 0):
            raise ValueError(f"max_std must be a positive number or None, got {max_std!r}")
        self.uncertainty_penalty = float(uncertainty_penalty)
        self.max_std = None if max_std is None else float(max_std)
        self.propagation = propagation
        self.variance = bool(variance) or propagation != "naive"
        self.pose_step = float(pose_step)
        self.sim = Remus100Simulator(self.num, self.dt, params=params)  # action mapping, default start
        self.prop = Propagator(self.model, self.num, propagation, particles, None, feedback, dt=self.dt,
                               pose_step=self.pose_step, calibrated=calibrated)
        self.ny, self.nu = self.prop.velocity_lags, self.prop.command_history + 1
        self.state = np.tile(default_state(self.sim.params), (self.num, 1))
        self.command = np.tile(CRUISE_COMMAND, (self.num, 1))
        self.time = np.zeros(self.num)

    # ------------------------------------------------------------------ VehicleBatch
    def seed(self, rng: np.random.Generator) -> None:
        """Seed the Monte Carlo generator from ``rng`` (the env's ``np_random``)."""
        self.prop.generator = torch.Generator().manual_seed(int(rng.integers(0, 2 ** 63 - 1)))

    def observe(self, rng: "np.random.Generator | None" = None) -> np.ndarray:
        """The states as float32 (no sensor noise)."""
        return self.state.astype(np.float32)

    def reset(self, rows: np.ndarray, rng: "np.random.Generator | None" = None,
              options: "Mapping[str, Any] | None" = None) -> np.ndarray:
        """Restart vehicles ``rows`` from ``options`` (per-vehicle arrays give one row per restarted
        vehicle); returns their start states (k, 12).

        ``options``: ``"state"`` (12,) or (k, 12) full start state; ``"history"`` the recorded lag
        window ``{"states": (m, 12) or "velocities": (m, 6), "commands": (m', 3)}``, oldest row
        first, the last state/velocity row being the current sample k and the commands those
        held over the intervals before it (c_{k-m'} .. c_{k-1}); ``"command"`` the command held
        before the start when no history gives it (default cruise [1500 rpm, 0, 0]). Without
        options: steady cruise at 10 m (as ``Remus100-v0``). The task's set-points are
        :class:`~remus_env.vehicle_env.TaskBatch`'s.
        """
        rows = np.asarray(rows)
        k = rows.size if rows.dtype != bool else int(rows.sum())
        sw = start_windows(k, self.ny, self.nu, default_state(self.sim.params), options)
        if k:
            self.state[rows] = sw.states
            self.command[rows] = sw.last_command
            self.time[rows] = 0.0
            self.prop.start(self.scaler.scale_outputs(sw.velocities), self.scaler.scale_inputs(sw.commands),
                            rows, pose=sw.states[:, POSE])
        return sw.states

    def start_info(self, rows: "np.ndarray | slice") -> dict:
        """At the start: the mean is the start velocity, the (co)variances, reward and penalty zero."""
        mean = self.state[rows, VELOCITIES].copy()
        k = len(mean)
        return {"mean": mean, "variance": np.zeros((k, N_OUT)), "std": np.zeros((k, N_OUT)),
                "covariance": np.zeros((k, N_OUT, N_OUT)), "std_scaled": np.zeros((k, N_OUT)),
                "raw_reward": np.zeros(k), "uncertainty_penalty": np.zeros(k)}

    def step(self, actions: Any) -> BatchStep:
        """Apply normalised actions (B, 3) (clipped to [-1, 1]) for one sample interval."""
        a = self.sim.validate_action(actions)
        np.clip(a, -1.0, 1.0, out=a)
        command = self.sim.action_to_physical(a)
        out = self.prop.step(command * self._ca + self._cb, need_cov=self.variance)
        mean = (out.mean - self._vb) / self._va
        old = self.state
        nu1 = np.where(out.diverged[:, None], old[:, VELOCITIES], mean)
        new = np.empty_like(old)
        new[:, VELOCITIES] = nu1
        assert out.pose is not None  # the propagator integrates the pose (and keeps a diverged run's)
        new[:, POSE] = out.pose
        blown = np.empty(self.num, dtype=np.bool_)
        blown_up(new, old, blown)  # the simulator's test; puts blown-up rows back at their last state
        if out.cov is not None:
            std_scaled = np.sqrt(np.clip(np.diagonal(out.cov, axis1=1, axis2=2), 0.0, None))
            cov = out.cov / self._cov_scale
        else:
            std_scaled, cov = np.zeros((self.num, N_OUT)), None
        penalty = self.uncertainty_penalty * std_scaled.mean(axis=1)
        failures = {} if self.max_std is None else {"uncertain": std_scaled.max(axis=1) > self.max_std}
        failures["blown up"] = blown
        failures["model diverged"] = out.diverged
        self.state = new
        self.command = command
        self.time = self.time + self.dt
        return BatchStep(a, failures, penalty, new, mean, cov, std_scaled, command)
