"""One env base for every REMUS 100 backend: the Gymnasium plumbing, written once.

Three layers, each a batch of n vehicles:

- a **backend**, :class:`VehicleBatch` (a ``typing.Protocol``): the vehicles and their dynamics,
  nothing else. The first-principles one is :class:`remus_env.env.PhysicsVehicles` (the
  batched RK4 of :class:`~remus_env.simulator.Remus100Simulator`), the learned one
  :class:`surrogates.surrogate_vehicles.SurrogateBatch`.
- :class:`TaskBatch`: a backend doing a task of :mod:`remus_env.tasks`: set-points drawn at
  every start (and, for a stateful task such as ``"path_following"``, its per-vehicle
  :class:`~remus_env.tasks.TaskState`, started by rows with the vehicles and updated after
  every step), rewards, terminations (the task's envelope, then the backend's own reasons such
  as ``"blown up"``) and the per-vehicle ``info``. Both envs and the planners'
  :func:`surrogates.rollout.rollout` step it.
- the envs: :class:`VehicleVectorEnv` (``gymnasium.vector.VectorEnv``), a TaskBatch of N with
  ``AutoresetMode.NEXT_STEP``, truncation and ``info`` arrays with ``_key`` masks, and
  :class:`VehicleEnv` (``gymnasium.Env``), the same TaskBatch with one vehicle (row 0 of every
  array) plus the render history. ``Remus100Env`` / ``Remus100VectorEnv`` and ``SurrogateEnv`` /
  ``SurrogateVectorEnv`` are these two with their backend.

The reset options every backend shares are parsed here: ``"state"`` (:func:`state_option`) and
``"command"`` (:func:`start_command`); per-vehicle option arrays are cut to the vehicles being
reset by :func:`select_rows`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Protocol, Sequence

import gymnasium as gym
import numba
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .simulator import COMMAND_NAMES, OBSERVATION_NAMES, Remus100Simulator
from .state import POSE
from .tasks import Task, TermBlock, make_task, no_reasons

#: observation bound: the whole float32 range. The state is unbounded in principle (position,
#: continuous heading); a finite bound instead of inf keeps both env checkers free of warnings.
OBS_BOUND = float(np.finfo(np.float32).max)

#: the reset options of every backend, as {name: number of axes of one vehicle's value}
STATE_OPTIONS: dict[str, Any] = {"state": 1, "command": 1}

#: ``info["termination"]`` of a vehicle whose observation is not finite (:func:`finite_observations`)
NON_FINITE = "non-finite observation"


def action_space() -> spaces.Box:
    """The normalised action space Box(-1, 1, (3,), float32)."""
    return spaces.Box(-1.0, 1.0, (3,), np.float32)


def observation_space() -> spaces.Box:
    """The 12-state observation space, Box(-3.4e38, 3.4e38, (12,), float32): unbounded in practice."""
    return spaces.Box(-OBS_BOUND, OBS_BOUND, (12,), np.float32)


# ----------------------------------------------------------------------------- reset options
def check_options(options: Any, known: "Sequence[str]") -> "dict[str, Any] | None":
    """The ``options`` of ``reset`` checked: None, or a dict whose keys are all in ``known``.

    :param options: what the caller passed to ``reset(options=...)``
    :param known: the option names this env reads
    :raises TypeError: when ``options`` is not a dict (a mapping) or None
    :raises ValueError: naming the unknown keys and the known ones
    """
    if options is None:
        return None
    if not isinstance(options, Mapping):
        raise TypeError(f"reset options must be a dict (or None), got {type(options).__name__}: {options!r}"[:300])
    unknown = [key for key in options if key not in known]
    if unknown:
        raise ValueError(f"unknown reset option(s) {sorted(map(str, unknown))}; this env reads {sorted(known)}")
    return dict(options)


def _float_array(name: str, value: Any, what: str) -> np.ndarray:
    """``value`` as a float64 array, or a ValueError saying what ``options[name]`` must be."""
    try:
        return np.array(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"options[{name!r}] must be {what}, got {value!r}"[:300]) from None


def state_option(k: int, options: "Mapping[str, Any] | None") -> "np.ndarray | None":
    """``options["state"]`` as the start states (k, 12) of k vehicles (a (12,) state is shared), or None.

    :param k: number of vehicles being started
    :param options: the reset options (already cut to those vehicles)
    :raises ValueError: naming the expected and the given shape, or the non-finite values (each
        value must also fit the float32 observation, |value| <= 3.4e38)
    """
    if not options or options.get("state") is None:
        return None
    want = "(12,)" + (f" or ({k}, 12)" if k > 1 else "")
    s = _float_array("state", options["state"], f"12 numbers [u v w p q r x y z phi theta psi], shape {want}")
    if s.shape == (12,):
        s = np.tile(s, (k, 1))
    if s.shape != (k, 12):
        raise ValueError(f"options['state'] must be 12 finite floats [u v w p q r x y z phi theta psi]: expected "
                         f"shape {want} for the {k} vehicle(s) being reset, got shape {np.shape(options['state'])}")
    if not np.isfinite(s).all() or np.abs(s).max(initial=0.0) > OBS_BOUND:
        raise ValueError("options['state'] contains NaN, inf or values beyond the float32 range (3.4e38)")
    return s


def start_command(k: int, options: "Mapping[str, Any] | None") -> "np.ndarray | None":
    """Initial actuator values (k, 3) from ``options["command"]`` or None for cruise.

    :param k: number of vehicles being started
    :param options: the reset options (already cut to those vehicles)
    :raises ValueError: naming the expected and the given shape, or the non-finite values
    """
    if not options or options.get("command") is None:
        return None
    want = "(3,)" + (f" or ({k}, 3)" if k > 1 else "")
    c = _float_array("command", options["command"], f"3 numbers [rpm, delta_r, delta_s], shape {want}")
    if c.shape not in ((3,), (k, 3)):
        raise ValueError(f"options['command'] must be 3 finite values [rpm, delta_r, delta_s]: expected shape {want} "
                         f"for the {k} vehicle(s) being reset, got shape {c.shape}")
    if not np.isfinite(c).all():
        raise ValueError(f"options['command'] contains NaN or inf: {c.tolist()}"[:300])
    return np.broadcast_to(c, (k, 3)).copy()


def finite_observations(obs: np.ndarray) -> "np.ndarray | None":
    """The last line of defence of the contract "never a non-finite observation without
    ``terminated``": None when every row of ``obs`` (n, 12) is finite (one compiled pass, no
    array made), else the (n,) bool mask of the rows that are. The rows that are not have their
    NaN replaced by 0 and their infinities by +/-:data:`OBS_BOUND` in place, so that they stay
    inside the observation space; the envs terminate those vehicles with reason
    :data:`NON_FINITE` whatever the cause (a backend that let a NaN through, sensor noise beyond
    the float32 range)."""
    if _all_rows_finite(obs):
        return None
    ok = np.isfinite(obs).all(axis=1)
    np.nan_to_num(obs, copy=False, nan=0.0, posinf=OBS_BOUND, neginf=-OBS_BOUND)
    return ok


@numba.njit(cache=True)
def _all_rows_finite(obs: np.ndarray) -> bool:  # pragma: no cover  (compiled)
    for i in range(obs.shape[0]):
        for j in range(obs.shape[1]):
            if not math.isfinite(obs[i, j]):
                return False
    return True


def select_rows(options: "Mapping[str, Any] | None", rows: np.ndarray, n: int,
                axes: Mapping[str, Any]) -> "dict[str, Any] | None":
    """The options of vehicles ``rows`` of n: a value with one axis more than one vehicle's
    (``axes[name]``; a dict for nested options) and n rows is indexed by ``rows``; everything
    else (shared values, wrong shapes for the parsers to report) passes unchanged."""
    if not options:
        return None
    out = dict(options)
    for name, nd in axes.items():
        value = out.get(name)
        if value is None:
            continue
        if isinstance(nd, Mapping):
            if isinstance(value, Mapping):
                out[name] = select_rows(value, rows, n, nd)
        else:
            try:
                shape = np.shape(value)
            except ValueError:  # ragged nested lists: the parser reports them
                continue
            if len(shape) == nd + 1 and shape[0] == n:
                out[name] = np.asarray(value)[rows]
    return out


# ----------------------------------------------------------------------------- backends
@dataclass
class VehicleStep:
    """What a backend's :meth:`VehicleBatch.step` reports for its n vehicles.

    :param actions: (n, 3) float64 the validated actions, clipped to [-1, 1] (the task's effort
        term sees these)
    :param failures: ``{reason: (n,) bool mask}``, the vehicles the backend ended this step
        (later entries win over earlier ones, all over the task's reasons); a reason that ended
        no vehicle may be left out
    :param penalty: (n,) subtracted from the task's reward, or None (the envs then also report
        the task's reward as ``info["raw_reward"]``)
    """

    actions: np.ndarray
    failures: dict
    penalty: "np.ndarray | None"

    def info(self) -> dict:
        """The backend's own ``info`` arrays (n, ...) for this step (none by default); they may
        be the backend's live buffers (:meth:`TaskBatch.vehicle_info` copies what it reports)."""
        return {}


class VehicleBatch(Protocol):
    """A backend: n vehicles and their dynamics, what :class:`TaskBatch` and the envs drive.

    All arrays are batches over the n vehicles, physical units (SI, rad, rpm); actions are the
    normalised ``[propeller, rudder, stern plane]`` of :func:`action_space`.
    """

    #: number of vehicles n
    num: int
    #: control period (one step) [s]
    dt: float
    @property
    def option_axes(self) -> Mapping[str, Any]:
        """The reset options this backend reads, as {name: axes of one vehicle's value} (for :func:`select_rows`)."""

    @property
    def state(self) -> np.ndarray:
        """(n, 12) float64 exact states ``[u v w p q r x y z phi theta psi]``."""

    @property
    def command(self) -> np.ndarray:
        """(n, 3) the applied commands ``[rpm, delta_r, delta_s]`` (after saturation and lags)."""

    @property
    def time(self) -> np.ndarray:
        """(n,) time since each vehicle's start [s]."""

    def seed(self, rng: np.random.Generator) -> None:
        """Called by ``env.reset`` once ``np_random`` is (re)seeded, before any vehicle starts."""

    def validate_action(self, action: Any) -> np.ndarray:
        """(n, 3) float64 copy of ``action`` ((3,) for n = 1); ``ValueError`` naming a wrong shape or NaN/inf."""

    def action_to_physical(self, action: np.ndarray) -> np.ndarray:
        """Normalised action(s) (..., 3) -> ``[rpm, delta_r, delta_s]``, clipped."""

    def physical_to_action(self, command: np.ndarray) -> np.ndarray:
        """``[rpm, delta_r, delta_s]`` (..., 3) -> normalised float32 action(s), saturated."""

    def reset(self, rows: np.ndarray, rng: np.random.Generator,
              options: "Mapping[str, Any] | None") -> np.ndarray:
        """Start vehicles ``rows`` (k indices) from ``options`` (already cut to those rows) or the
        default start; returns their start states (k, 12), from which the task draws set-points."""

    def step(self, actions: Any) -> VehicleStep:
        """Validate (:meth:`validate_action`), clip and apply the actions (n, 3) for one period."""

    def observe(self, rng: np.random.Generator) -> np.ndarray:
        """(n, 12) float32 observations (sensor noise drawn from ``rng`` where the backend has any)."""

    def start_info(self, rows: "np.ndarray | slice") -> dict:
        """The backend's own ``info`` arrays (k, ...) of vehicles ``rows`` at their start (the
        same keys as :meth:`VehicleStep.info`, plus ``raw_reward`` for a backend with a penalty)."""


class SimulatorActions:
    """The action half of a backend, from its ``sim`` (a :class:`~remus_env.simulator.Remus100Simulator`,
    whose parameter set gives the actuator ranges): both backends map actions this way."""

    sim: Remus100Simulator

    def validate_action(self, action: Any) -> np.ndarray:
        return self.sim.validate_action(action)

    def action_to_physical(self, action: np.ndarray) -> np.ndarray:
        return self.sim.action_to_physical(action)

    def physical_to_action(self, command: np.ndarray) -> np.ndarray:
        return self.sim.physical_to_action(command)


# ----------------------------------------------------------------------------- task on a batch
@dataclass
class Outcome:
    """One :meth:`TaskBatch.advance` of n vehicles.

    ``step`` the backend's report; ``rewards`` (n,) (penalised); ``raw_rewards`` (n,) the task's;
    ``terms`` the task's ``info`` terms (each (n,)); ``reasons`` (n,) object array of str (''
    = running); ``restart`` the rows restarted after the step (autoreset) or None.
    """

    step: VehicleStep
    rewards: np.ndarray
    raw_rewards: np.ndarray
    terms: Mapping[str, np.ndarray]
    reasons: np.ndarray
    restart: "np.ndarray | None"


class TaskBatch:
    """n vehicles of a backend doing one task (see the module docstring).

    :param vehicles: the backend
    :param task: task name or :class:`remus_env.tasks.Task`
    """

    def __init__(self, vehicles: VehicleBatch, task: "str | Task" = "free") -> None:
        self.vehicles = vehicles
        self.task = make_task(task)
        self.setpoints = np.zeros((vehicles.num, len(self.task.setpoint_names)))
        #: the task's per-vehicle state (None for a stateless task; see :mod:`remus_env.tasks`)
        self.task_state = self.task.new_state(vehicles.num, float(vehicles.dt))
        self._state_kw: dict[str, Any] = {} if self.task_state is None else {"task_state": self.task_state}
        self._option_axes = {**vehicles.option_axes, **self.task.option_axes}

    @property
    def option_names(self) -> tuple[str, ...]:
        """The reset options this batch reads: the backend's and the task's (set-points, path)."""
        return tuple(self._option_axes)

    def task_features(self) -> np.ndarray:
        """Task error features (n, k) for the current states (see ``remus_env.wrappers.TaskObservation``)."""
        return self.task.features(self.vehicles.state, self.setpoints, **self._state_kw)

    def action_to_physical(self, action: np.ndarray) -> np.ndarray:
        """Normalised action(s) (..., 3) -> [rpm, delta_r, delta_s] (rpm, rad), clipped."""
        return self.vehicles.action_to_physical(action)

    def physical_to_action(self, command: np.ndarray) -> np.ndarray:
        """[rpm, delta_r, delta_s] (..., 3) -> normalised float32 action(s) (saturated)."""
        return self.vehicles.physical_to_action(command)

    def start(self, rows: np.ndarray, rng: np.random.Generator, options: "Mapping[str, Any] | None" = None) -> None:
        """(Re)start vehicles ``rows`` (indices) from ``options`` (per-vehicle arrays of all n
        vehicles are cut to ``rows``), draw their set-points and start their task state."""
        rows = np.asarray(rows)
        if rows.size == 0:
            return
        options = select_rows(options, rows, self.vehicles.num, self._option_axes)
        states = self.vehicles.reset(rows, rng, options)
        self.setpoints[rows] = self.task.sample_setpoints(rng, states, options)
        if self.task_state is not None:
            self.task_state.start(rows, rng, states, options)

    def advance(self, actions: Any, restart: "np.ndarray | None" = None,
                rng: "np.random.Generator | None" = None) -> Outcome:
        """Step all vehicles; then restart ``restart`` (NEXT_STEP autoreset: their step is
        ignored, reward 0, reason '') and score everyone on the task (a stateful task's state is
        updated first, at the new states)."""
        v = self.vehicles
        out = v.step(actions)
        if restart is not None and restart.size:
            assert rng is not None, "restarting vehicles needs the env's generator"
            self.start(restart, rng)
        else:
            restart = None
        raw, terms, reasons = self.task.score(v.state, out.actions, self.setpoints, **self._state_kw)
        for reason, mask in out.failures.items():
            reasons[mask] = reason
        rewards = raw if out.penalty is None else raw - out.penalty
        if restart is not None:
            rewards[restart] = 0.0
            reasons[restart] = ""
        return Outcome(out, rewards, raw, terms, reasons, restart)

    def vehicle_info(self, outcome: "Outcome | None" = None, row: "int | None" = None) -> dict:
        """Per-vehicle ``info`` arrays (n, ...) after ``outcome``, or at the start (None): the
        same keys either way, restarted vehicles reported at their start. With ``row``, that
        vehicle's entries alone: a Python float / str for a per-vehicle scalar, else a new array
        (what the single env reports), made without the arrays of the others."""
        v = self.vehicles
        if outcome is None:
            n = v.num
            terms = self.task.reward(v.state, np.zeros((n, 3)), self.setpoints, **self._state_kw)[1]
            own, reasons, restart = v.start_info(slice(None)), no_reasons(n), None
        else:
            terms, own, reasons, restart = outcome.terms, outcome.step.info(), outcome.reasons, outcome.restart
            if outcome.step.penalty is not None:
                own = {**own, "raw_reward": outcome.raw_rewards}
        if row is not None and restart is None:
            one = {"command": v.command[row].copy(), "time": v.time.item(row), "termination": reasons.item(row)}
            if type(terms) is TermBlock:
                one.update(terms.at(row))
                terms = {}
            for part in (terms, own):
                for key, value in part.items():
                    one[key] = value.item(row) if value.ndim == 1 else value[row].copy()
            return one
        info = {"command": v.command.copy(), "time": v.time.copy(), "termination": reasons, **terms, **own}
        if outcome is not None:
            for key, value in own.items():  # a backend may report its live buffers
                info[key] = np.array(value)
        if restart is not None:
            for key, value in v.start_info(restart).items():
                info[key][restart] = value
        if row is not None:
            return {key: value.item(row) if value.ndim == 1 else value[row] for key, value in info.items()}
        return info


# ----------------------------------------------------------------------------- envs
def _refuse_non_finite_start(obs: np.ndarray, rows: np.ndarray) -> None:
    """``reset`` cannot terminate: a non-finite start observation of vehicles ``rows`` is an error."""
    if _all_rows_finite(obs):
        return
    bad = np.flatnonzero(~np.isfinite(obs[rows]).all(axis=1))
    if bad.size:
        row = obs[rows[bad[0]]]
        names = [OBSERVATION_NAMES[j] for j in np.flatnonzero(~np.isfinite(row))]
        raise ValueError(f"reset gave {bad.size} vehicle(s) a non-finite observation (vehicle {int(rows[bad[0]])}: "
                         f"{names}); the start state or the sensor noise is out of range")


class VehicleEnv(TaskBatch, gym.Env):
    """One vehicle of a backend as a ``gymnasium.Env``: the vector plumbing with n = 1.

    No truncation here (``gym.make`` adds ``TimeLimit``) and no autoreset.

    :param vehicles: a backend of one vehicle
    :param task: task name or instance
    :param render_mode: None or ``"rgb_array"``
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}
    observation_names = OBSERVATION_NAMES
    command_names = COMMAND_NAMES

    def __init__(self, vehicles: VehicleBatch, task: "str | Task" = "free", render_mode: "str | None" = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if vehicles.num != 1:
            raise ValueError(f"a single env drives one vehicle, got a backend of {vehicles.num}")
        TaskBatch.__init__(self, vehicles, task)
        self.dt = float(vehicles.dt)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": max(1, int(round(1.0 / self.dt)))}
        self.action_space = action_space()
        self.observation_space = observation_space()
        self._rows = np.arange(1)
        self._history: list[np.ndarray] = []

    @property
    def state(self) -> np.ndarray:
        """The exact (noise-free) float64 state, shape (12,)."""
        return self.vehicles.state[0].copy()

    def task_features(self) -> np.ndarray:
        """The task's error features for the current state (see ``remus_env.wrappers.TaskObservation``)."""
        return TaskBatch.task_features(self)[0]

    def reset(self, *, seed: "int | None" = None, options: "dict[str, Any] | None" = None):
        options = check_options(options, self.option_names)
        super().reset(seed=seed)
        self.vehicles.seed(self.np_random)
        self.start(self._rows, self.np_random, options)
        self._history = [self._pose()] if self.render_mode else []
        obs = self.vehicles.observe(self.np_random)
        _refuse_non_finite_start(obs, self._rows)
        return obs[0], self.vehicle_info(None, 0)

    def step(self, action: Any):
        out = self.advance(action)
        if self.render_mode:
            self._history.append(self._pose())
        obs = self.vehicles.observe(self.np_random)
        finite = finite_observations(obs)
        if finite is not None:
            out.reasons[~finite] = NON_FINITE
        return obs[0], out.rewards.item(0), bool(out.reasons[0]), False, self.vehicle_info(out, 0)

    def _pose(self) -> np.ndarray:
        v = self.vehicles
        return np.concatenate([v.time[:1], v.state[0, POSE], self.setpoints[0]])

    def render(self) -> Any:  # an RGB array (H, W, 3) or None; Any: gymnasium's annotation differs across 1.x
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; use render_mode='rgb_array'")
            return None
        from .render import render_frame

        return render_frame(np.array(self._history), self.task.setpoint_names)

    def close(self) -> None:
        self._history = []


class VehicleVectorEnv(TaskBatch, VectorEnv):
    """N vehicles of a backend as a native ``gymnasium.vector.VectorEnv``.

    - Autoreset: ``AutoresetMode.NEXT_STEP`` (Gymnasium's default): a sub-env that ended is reset
      on the following ``step`` call, whose action it ignores (reward 0, flags False).
    - Truncation is computed here (``max_episode_steps``; None or < 0 disables it), because
      ``TimeLimit`` cannot wrap a vector env.
    - ``info`` is a dict of arrays of shape (N, ...) with ``_key`` masks (all True).
    - ``reset(options=...)``: the backend's options (per-vehicle arrays of N rows or shared
      values), the task's set-points ((N,) or one value), and ``"reset_mask"`` (N,) bool to
      reset only some sub-envs.
    - Rendering is not implemented (``render_mode`` must be None); render a single env instead.

    :param vehicles: a backend of N vehicles
    :param task: task name or instance
    :param max_episode_steps: truncation length in steps (None: never truncate)
    :param render_mode: must be None
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}
    observation_names = OBSERVATION_NAMES
    command_names = COMMAND_NAMES

    def __init__(self, vehicles: VehicleBatch, task: "str | Task" = "free",
                 max_episode_steps: "int | None" = None, render_mode: "str | None" = None) -> None:
        if render_mode is not None:
            raise ValueError(f"{type(self).__name__} does not render; render a single env "
                             f"(render_mode='rgb_array') instead")
        TaskBatch.__init__(self, vehicles, task)
        self.num_envs = int(vehicles.num)
        self.dt = float(vehicles.dt)
        self.max_episode_steps = None if max_episode_steps is None or max_episode_steps < 0 else int(max_episode_steps)
        self.render_mode = None
        self.single_action_space = action_space()
        self.single_observation_space = observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed: "int | None" = None, options: "dict[str, Any] | None" = None):
        options = check_options(options, (*self.option_names, "reset_mask"))
        rows = np.arange(self.num_envs)
        if options and options.get("reset_mask") is not None:
            try:
                mask = np.asarray(options["reset_mask"], dtype=bool)
            except (TypeError, ValueError, OverflowError):
                mask = np.asarray(None)
            if mask.shape != (self.num_envs,):
                raise ValueError(f"options['reset_mask'] must be {self.num_envs} booleans, shape ({self.num_envs},), "
                                 f"got shape {np.shape(options['reset_mask'])}")
            rows = np.flatnonzero(mask)
            options = {k: v for k, v in options.items() if k != "reset_mask"}
        super().reset(seed=seed)
        self.vehicles.seed(self.np_random)
        self.start(rows, self.np_random, options)
        self.steps[rows] = 0
        self._autoreset[rows] = False
        obs = self.vehicles.observe(self.np_random)
        _refuse_non_finite_start(obs, rows)
        return obs, self._masked(self.vehicle_info())

    def step(self, actions: Any):
        restart = np.flatnonzero(self._autoreset)
        out = self.advance(actions, restart, self.np_random)
        self.steps += 1
        self.steps[restart] = 0
        obs = self.vehicles.observe(self.np_random)
        finite = finite_observations(obs)
        if finite is not None:
            out.reasons[~finite] = NON_FINITE
        terminated = out.reasons != ""
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = (self.steps >= self.max_episode_steps) & ~terminated
            truncated[restart] = False
        self._autoreset = terminated | truncated
        return obs, out.rewards, terminated, truncated, self._masked(self.vehicle_info(out))

    def _masked(self, info: dict) -> dict:
        mask = np.ones(self.num_envs, dtype=bool)
        for key in list(info):
            info["_" + key] = mask
        return info
