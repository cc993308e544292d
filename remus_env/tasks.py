"""Tasks: set-points, rewards and termination for a batch of vehicles.

## Description

A task decides what an episode is for: the set-points drawn at reset, the reward of every
step and when the vehicle has left the task's envelope. ``Remus100-v0``, its vector env and
``Remus100Surrogate-v0`` share this code (``gym.make(..., task=NAME)``), so a policy or planner
sees the same task on the first-principles and on the learned model. A task sees states, not
simulators; every function works on batches: states (n, 12), normalised actions (n, 3).

- ``"free"`` (default): reward 0, no envelope. For data collection.
- ``"depth_heading"``: track a depth set-point z_ref and a heading set-point psi_ref.
- ``"path_following"``: follow a 3-D waypoint path (:mod:`remus_env.paths`).

## Action Space

The env's: ``Box(-1, 1, (3,))`` = ``[propeller, rudder, stern plane]``. The tasks' effort term
uses the two fins.

## Observation Space

The env's 12 states. The set-points and path errors are not in the observation; they are in
``info``, and :class:`remus_env.wrappers.TaskObservation` appends the task's error features
(float32):

- ``"free"``: none;
- ``"depth_heading"`` (3): ``[(z - z_ref) / 10 m, sin(psi - psi_ref), cos(psi - psi_ref)]``;
- ``"path_following"`` (7): ``[y_e / 10 m, z_e / 5 m, sin(pi_h - psi), cos(pi_h - psi), pi_v,
  10 m * curvature, 1 - s / length]``: the cross-track and vertical-track errors over the
  corridor's half-widths, the path azimuth pi_h relative to the heading, the path elevation
  pi_v, the curvature at the projection and the share of the path left.

## Rewards

``"free"``: 0.

``"depth_heading"``, per step, in [-0.05, 1]:

```text
reward_depth   = 0.5 * (1 - min(|z - z_ref| / 10 m, 1))
reward_heading = 0.5 * (1 - |wrap(psi - psi_ref)| / pi)
reward_effort  = -0.05 * (a_rudder^2 + a_stern^2) / 2
reward         = reward_depth + reward_heading + reward_effort
```

The reward is non-negative apart from the small effort term, so ending an episode early never
pays. ``info``: ``reward_depth``, ``reward_heading``, ``reward_effort``, the set-points and the
errors.

``"path_following"``, per step, with the cross-track error y_e and the vertical-track error
z_e (m), the along-track progress ds = s_k+1 - s_k over the step and the nominal speed
U = 1.5 m/s:

```text
progress        = clip(ds / (U dt), -1, 2)
closeness       = 1 - min(sqrt(y_e^2 + z_e^2) / 10 m, 1)
reward_path     = progress * closeness   if progress > 0 else progress
reward_effort   = -0.05 * (a_rudder^2 + a_stern^2) / 2
reward          = reward_path + reward_effort
```

A vehicle on the path at 1.5 m/s earns 1 per step, the return over a path is about its length
/ (U dt) times the mean closeness whatever the speed (dawdling does not pay), and going
backwards costs. ``info``: ``cross_track_error``, ``vertical_track_error``, ``along_track``
(s, m), ``path_length`` (m), ``path_azimuth`` and ``path_elevation`` (rad), ``path_depth`` (m),
``reward_path``, ``reward_effort``.

## Starting State

The vehicle starts where the env puts it (the default cruise start or ``options["state"]``).

- ``"depth_heading"``: ``depth_setpoint = z0 + U(-10, 10) m`` clipped to [2, 98] m and
  ``heading_setpoint = psi0 + U(-pi/2, pi/2)``, drawn at reset, or given by
  ``reset(options={"depth_setpoint": ..., "heading_setpoint": ...})``.
- ``"path_following"``: the path comes from ``reset(options={"path": ...})`` (one path for
  every vehicle being reset: (m, 3) NED waypoints, ``{"waypoints": ..., "radius": r}`` for
  rounded corners, or a :class:`~remus_env.paths.Path3D`; or one per vehicle, a list of them)
  or is drawn with the env's generator (:func:`~remus_env.paths.random_path`: 4 legs of
  40-80 m from the vehicle's start position along its start heading, turns up to 60 deg,
  depth changes up to 5 m per leg, waypoints within 5-95 m). A given path should start near
  the vehicle.

## Episode End

Every task terminates on a blown-up state (non-finite, or beyond the simulator's bounds).

- ``"free"``: nothing else; the envelope checks are off.
- ``"depth_heading"``: leaving the operating envelope: ``"surfaced"`` (z < 0), ``"too deep"``
  (z > 100 m, the REMUS 100 rating), ``"pitch abort"`` (|theta| > 30 deg, Prestero Sec. 9.5).
- ``"path_following"``: ``"path complete"`` (s >= the path's length), ``"left corridor"``
  (|y_e| > 10 m or |z_e| > 5 m) and the envelope of ``"depth_heading"``.

Truncation is the env's (``max_episode_steps``).

## Arguments

``task=`` takes a name or a :class:`Task` instance, so the defaults can be changed:

- ``DepthHeadingTask(depth_range=10.0, heading_range=pi/2, depth_scale=10.0, effort_weight=0.05)``:
  the set-point draw's half-ranges, the depth error's scale and the effort weight;
- ``PathFollowingTask(speed=1.5, corridor=(10.0, 5.0), closeness_scale=10.0, effort_weight=0.05,
  legs=4, radius=0.0)``: the nominal speed, the corridor's half-widths, the closeness scale, the
  effort weight, and the legs and corner radius of random paths.

## Version History

- v0, 0.1.0: ``"free"`` and ``"depth_heading"``.
- v0, 0.2.0: ``"path_following"`` added (the other tasks unchanged).

## Stateful tasks

``"free"`` and ``"depth_heading"`` are stateless: set-points (n, k) drawn at reset are all they
keep. A task that keeps more per vehicle (the path task: its paths and progress) returns a
:class:`TaskState` from :meth:`Task.new_state`; the :class:`~remus_env.vehicle_env.TaskBatch`
holds it, starts it for the rows it (re)starts, scores every step through :meth:`Task.score`
(which updates it, before the reward) and passes it to ``reward``, ``termination``, ``score``
and ``features`` as the keyword ``task_state`` (only to a stateful task, so that stateless
tasks keep their signatures). The path task's ``score`` does the update, the reward and the
termination in one compiled pass. Which path element a
vehicle is on is such state (:class:`PathFollowingState`), restarted with the vehicle.
"""

from __future__ import annotations

import math
import operator
from typing import Any, Callable, Iterator, Mapping

import numba
import numpy as np

from .paths import Path3D, PathErrors, PathTracker, _project_one, parse_paths, random_path, random_waypoints
from .state import POSITION, PSI, THETA, Z

MAX_DEPTH = 100.0
MAX_PITCH = np.radians(30.0)

TASKS = ("free", "depth_heading", "path_following")


_BLANK: dict[int, np.ndarray] = {}


def no_reasons(n: int) -> np.ndarray:
    """(n,) object array of '' (no vehicle ended), fresh (callers write reasons into it)."""
    blank = _BLANK.get(n)
    if blank is None:
        blank = np.full(n, "", dtype=object)
        if n <= 65536:  # np.full of objects is slow: keep the small ones
            _BLANK[n] = blank
    return blank.copy()


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


class Task:
    """Base task: no set-points, zero reward, ends only on blow-up."""

    name = "free"
    #: names of the task's set-points (columns of ``setpoints``)
    setpoint_names: tuple[str, ...] = ()
    #: extra ``info`` keys this task reports every step and at reset
    info_keys: tuple[str, ...] = ()

    def sample_setpoints(self, rng: np.random.Generator, states: np.ndarray,
                         options: "Mapping[str, Any] | None" = None) -> np.ndarray:
        """Set-points (k, len(setpoint_names)) for vehicles starting at ``states`` (k, 12)."""
        return np.zeros((states.shape[0], 0))

    def reward(self, states: np.ndarray, actions: np.ndarray,
               setpoints: np.ndarray) -> tuple[np.ndarray, Mapping[str, np.ndarray]]:
        """Rewards (n,) and the reward terms / task quantities for ``info`` (each (n,))."""
        return np.zeros(states.shape[0]), {}

    def termination(self, states: np.ndarray) -> np.ndarray:
        """(n,) array of reasons ('' = still running) for leaving the task's envelope."""
        return no_reasons(states.shape[0])

    def features(self, states: np.ndarray, setpoints: np.ndarray) -> np.ndarray:
        """Task-error features (n, k) an agent needs beside the state (see ``TaskObservation``)."""
        return np.zeros((states.shape[0], 0), dtype=np.float32)

    def score(self, states: np.ndarray, actions: np.ndarray, setpoints: np.ndarray,
              task_state: "TaskState | None" = None) -> tuple[np.ndarray, Mapping[str, np.ndarray], np.ndarray]:
        """One step's scoring of n vehicles now at ``states`` (n, 12) after ``actions`` (n, 3):
        the task state updated (a stateful task), then (rewards (n,), ``info`` terms, reasons
        (n,)) as :meth:`reward` and :meth:`termination` give them. A task may do all three in
        one pass (the path task's compiled step)."""
        if task_state is None:
            raw, terms = self.reward(states, actions, setpoints)
            return raw, terms, self.termination(states)
        task_state.update(states)
        kw = {"task_state": task_state}
        raw, terms = self.reward(states, actions, setpoints, **kw)
        return raw, terms, self.termination(states, **kw)

    @property
    def option_axes(self) -> dict[str, Any]:
        """The reset options the task reads, as {name: axes of one vehicle's value} (the set-points)."""
        return dict.fromkeys(self.setpoint_names, 0)

    def new_state(self, n: int, dt: float) -> "TaskState | None":
        """The per-vehicle state of n vehicles stepped every ``dt`` s doing this task, or None for
        a stateless task (the module docstring, "Stateful tasks")."""
        return None


class TaskState:
    """Per-vehicle task state of a batch of n vehicles (see "Stateful tasks" in the module docstring)."""

    def start(self, rows: np.ndarray, rng: np.random.Generator, states: np.ndarray,
              options: "Mapping[str, Any] | None") -> None:
        """(Re)start vehicles ``rows`` (k indices) at their start states (k, 12), from ``options``
        (cut to those rows where per-vehicle) or drawn from ``rng``."""

    def update(self, states: np.ndarray) -> None:
        """Advance every vehicle's state to its new state (n, 12) after a step."""


class FreeTask(Task):
    """``"free"``: reward 0, no envelope (data collection)."""


class DepthHeadingTask(Task):
    """``"depth_heading"``: depth and heading set-point tracking (see the module docstring)."""

    name = "depth_heading"
    setpoint_names = ("depth_setpoint", "heading_setpoint")
    info_keys = ("depth_setpoint", "heading_setpoint", "depth_error", "heading_error",
                 "reward_depth", "reward_heading", "reward_effort")

    def __init__(self, depth_range: float = 10.0, heading_range: float = np.pi / 2,
                 depth_scale: float = 10.0, effort_weight: float = 0.05) -> None:
        self.depth_range = depth_range
        self.heading_range = heading_range
        self.depth_scale = depth_scale
        self.effort_weight = effort_weight

    def sample_setpoints(self, rng, states, options=None):
        k = states.shape[0]
        options = options or {}
        depth = np.clip(states[:, Z] + rng.uniform(-self.depth_range, self.depth_range, k), 2.0, MAX_DEPTH - 2.0)
        heading = wrap_angle(states[:, PSI] + rng.uniform(-self.heading_range, self.heading_range, k))
        if options.get("depth_setpoint") is not None:
            depth = _setpoint_option(options, "depth_setpoint", k)
        if options.get("heading_setpoint") is not None:
            heading = _setpoint_option(options, "heading_setpoint", k)
        sp = np.stack([depth, heading], axis=1)
        if not np.isfinite(sp).all():
            raise ValueError(f"set-points must be finite, got {sp.tolist()}")
        return sp

    def reward(self, states, actions, setpoints):
        depth_error = states[:, Z] - setpoints[:, 0]
        heading_error = wrap_angle(states[:, PSI] - setpoints[:, 1])
        r_depth = 0.5 * (1.0 - np.minimum(np.abs(depth_error) / self.depth_scale, 1.0))
        r_heading = 0.5 * (1.0 - np.abs(heading_error) / np.pi)
        r_effort = -self.effort_weight * 0.5 * (actions[:, 1] ** 2 + actions[:, 2] ** 2)
        terms = {
            "depth_setpoint": setpoints[:, 0].copy(),
            "heading_setpoint": setpoints[:, 1].copy(),
            "depth_error": depth_error,
            "heading_error": heading_error,
            "reward_depth": r_depth,
            "reward_heading": r_heading,
            "reward_effort": r_effort,
        }
        return r_depth + r_heading + r_effort, terms

    def termination(self, states):
        reason = no_reasons(states.shape[0])
        reason[np.abs(states[:, THETA]) > MAX_PITCH] = "pitch abort"
        reason[states[:, Z] > MAX_DEPTH] = "too deep"
        reason[states[:, Z] < 0.0] = "surfaced"
        return reason

    def features(self, states, setpoints):
        e_z = (states[:, Z] - setpoints[:, 0]) / self.depth_scale
        e_psi = wrap_angle(states[:, PSI] - setpoints[:, 1])
        return np.stack([e_z, np.sin(e_psi), np.cos(e_psi)], axis=1).astype(np.float32)


class PathFollowingState(TaskState):
    """The path task's state: every vehicle's path, the element it is on and its last projection.

    The last step's numbers are one (:data:`_SCORE_ROWS`, n) block (:func:`_path_score`'s
    output): the projection, the progress, the reward terms and the element; a new block every
    step and start (the info of earlier steps may hold the old one), its :class:`PathErrors`
    and ``info`` terms views of it, made when asked for.

    :param task: the task (its random-path settings)
    :param n: number of vehicles
    :param dt: their control period [s] (the progress term's time)
    """

    def __init__(self, task: "PathFollowingTask", n: int, dt: float) -> None:
        self.task = task
        self.n = int(n)
        self.dt = float(dt)
        self.tracker = PathTracker(self.n)
        self._block = np.zeros((_SCORE_ROWS, self.n))
        self._errors: "PathErrors | None" = None
        self._code = np.zeros(self.n, dtype=np.int64)
        #: the task's settings as :func:`_path_score` reads them
        self._consts = np.array([task.speed * self.dt, task.closeness_scale, task.effort_weight, task.corridor[0],
                                 task.corridor[1], MAX_PITCH, MAX_DEPTH, self.tracker.switch_distance])

    @property
    def paths(self) -> "list[Path3D | None]":
        """Every vehicle's path (None before its first start)."""
        return self.tracker.paths

    @property
    def errors(self) -> PathErrors:
        """Every vehicle's last projection."""
        if self._errors is None:
            o = self._block
            self._errors = PathErrors(o[0], o[1], o[2], o[3], o[4], o[5], o[6], o[7], o[12].astype(np.int64))
        return self._errors

    @property
    def progress(self) -> np.ndarray:
        """(n,) along-track progress over the last step [m]."""
        return self._block[8]

    def start(self, rows: np.ndarray, rng: np.random.Generator, states: np.ndarray,
              options: "Mapping[str, Any] | None") -> None:
        """Paths for vehicles ``rows`` (from ``options["path"]`` or drawn, :meth:`PathFollowingTask.draw_path`),
        each put on its first element and projected from its start state (progress 0)."""
        rows = np.asarray(rows, dtype=np.int64)
        tr = self.tracker
        if options and options.get("path") is not None:
            tr.set_paths(rows, parse_paths(options["path"], rows, self.n))
        elif self.task.radius == 0.0:  # sharp corners: every path of the batch drawn and packed at once
            tr.set_lines(rows, self.task.draw_waypoints(rng, states))
        else:
            tr.set_paths(rows, [self.task.draw_path(rng, s) for s in states])
        block = self._block.copy()
        _path_start(np.ascontiguousarray(states[:, POSITION]), rows, tr.kind, tr.elements, tr.count, tr.lengths,
                    tr.element, tr.switch_distance, block)
        self._block, self._errors = block, None

    def update(self, states: np.ndarray) -> None:
        """Project every vehicle's new position, recording the along-track progress since the last one."""
        e = self.tracker.update(states[:, POSITION])
        block = self._block.copy()
        block[8] = e.s - block[0]
        block[:8] = e.s, e.cross_track, e.vertical_track, e.azimuth, e.elevation, e.curvature, e.depth, e.length
        block[12] = e.element
        self._block, self._errors = block, e

    def score(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, "TermBlock", np.ndarray]:
        """:meth:`update`, :meth:`PathFollowingTask.reward` and :meth:`PathFollowingTask.termination`
        of every vehicle in one compiled pass (the same numbers); returns (rewards, terms, reasons)."""
        tr = self.tracker
        out = np.empty((_SCORE_ROWS, self.n))
        ended = _path_score(states, actions, self._block, tr.kind, tr.elements, tr.count, tr.lengths, tr.element,
                            self._consts, out, self._code)
        self._block, self._errors = out, None
        return out[11], TermBlock(out, _PATH_TERMS), _PATH_REASONS[self._code] if ended else no_reasons(self.n)


class PathFollowingTask(Task):
    """``"path_following"``: follow a 3-D waypoint path (see the module docstring).

    :param speed: the nominal speed U of the progress term [m/s]
    :param corridor: (horizontal, vertical) half-widths of the corridor [m]: beyond either the
        vehicle is terminated (``"left corridor"``)
    :param closeness_scale: the distance at which the closeness reaches 0 [m]
    :param effort_weight: weight of the fin-effort term
    :param legs: legs of a random path; :param radius: fillet radius of random paths [m]
    """

    name = "path_following"
    info_keys = ("cross_track_error", "vertical_track_error", "along_track", "path_length", "path_azimuth",
                 "path_elevation", "path_depth", "reward_path", "reward_effort")

    def __init__(self, speed: float = 1.5, corridor: tuple[float, float] = (10.0, 5.0),
                 closeness_scale: float = 10.0, effort_weight: float = 0.05, legs: int = 4,
                 radius: float = 0.0) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be a finite number > 0 (m/s), got {speed!r}")
        if len(corridor) != 2 or not all(math.isfinite(c) and c > 0 for c in corridor):
            raise ValueError(f"corridor must be two finite numbers > 0 (horizontal, vertical) [m], got {corridor!r}")
        if not (math.isfinite(closeness_scale) and closeness_scale > 0):
            raise ValueError(f"closeness_scale must be a finite number > 0 (m), got {closeness_scale!r}")
        if not (math.isfinite(effort_weight) and effort_weight >= 0):
            raise ValueError(f"effort_weight must be a finite number >= 0, got {effort_weight!r}")
        if int(legs) < 1:
            raise ValueError(f"legs must be >= 1, got {legs!r}")
        self.speed = float(speed)
        self.corridor = (float(corridor[0]), float(corridor[1]))
        self.closeness_scale = float(closeness_scale)
        self.effort_weight = float(effort_weight)
        self.legs = int(legs)
        self.radius = float(radius)

    @property
    def option_axes(self) -> dict[str, Any]:
        return {"path": 2}

    def new_state(self, n: int, dt: float) -> PathFollowingState:
        return PathFollowingState(self, n, dt)

    def draw_path(self, rng: np.random.Generator, state: np.ndarray) -> Path3D:
        """A random path (:func:`~remus_env.paths.random_path`) from a vehicle's start state (12,)."""
        return random_path(rng, state[POSITION], float(state[PSI]), legs=self.legs, radius=self.radius)

    def draw_waypoints(self, rng: np.random.Generator, states: np.ndarray) -> np.ndarray:
        """The waypoints (k, legs + 1, 3) of k random paths from start states (k, 12), drawn at once
        (:func:`~remus_env.paths.random_waypoints`: the numbers of k :meth:`draw_path` calls)."""
        return random_waypoints(rng, states[:, POSITION], states[:, PSI], legs=self.legs)

    def score(self, states: np.ndarray, actions: np.ndarray, setpoints: np.ndarray,
              task_state: "TaskState | None" = None) -> tuple[np.ndarray, Mapping[str, np.ndarray], np.ndarray]:
        """The batch's :meth:`PathFollowingState.score`: projection, reward and termination in one compiled pass."""
        if type(task_state) is PathFollowingState:
            return task_state.score(states, actions)
        return self._state(task_state).score(states, actions)

    @staticmethod
    def _state(task_state: "TaskState | None") -> PathFollowingState:
        if not isinstance(task_state, PathFollowingState):
            raise TypeError("the path-following task needs its task_state (a PathFollowingState): "
                            "step it through remus_env.vehicle_env.TaskBatch")
        return task_state

    def reward(self, states: np.ndarray, actions: np.ndarray, setpoints: np.ndarray,
               task_state: "TaskState | None" = None) -> tuple[np.ndarray, Mapping[str, np.ndarray]]:
        """The rewards (n,) and ``info`` terms of the vehicles' last step (module docstring).

        :param task_state: the batch's :class:`PathFollowingState` (required)
        """
        st = self._state(task_state)
        out = st._block.copy()
        _path_reward(out[8], out[1], out[2], actions, self.speed * st.dt, self.closeness_scale, self.effort_weight,
                     out[9], out[10])
        np.add(out[9], out[10], out=out[11])
        return out[11], TermBlock(out, _PATH_TERMS)

    def termination(self, states: np.ndarray, task_state: "TaskState | None" = None) -> np.ndarray:
        """(n,) reasons: ``"left corridor"``, ``"path complete"``, then the envelope's (later ones win)."""
        st = self._state(task_state)
        e = st.errors
        code = np.empty(states.shape[0], dtype=np.int64)
        ended = _path_termination(e.cross_track, e.vertical_track, e.s, e.length, states, self.corridor[0],
                                  self.corridor[1], MAX_PITCH, MAX_DEPTH, code)
        return _PATH_REASONS[code] if ended else no_reasons(states.shape[0])

    def features(self, states: np.ndarray, setpoints: np.ndarray,
                 task_state: "TaskState | None" = None) -> np.ndarray:
        """The 7 task features (n, 7) float32 (module docstring)."""
        st = self._state(task_state)
        e = st.errors
        d_psi = e.azimuth - states[:, PSI]
        left = 1.0 - e.s / np.maximum(e.length, 1e-9)
        return np.stack([e.cross_track / self.corridor[0], e.vertical_track / self.corridor[1], np.sin(d_psi),
                         np.cos(d_psi), e.elevation, 10.0 * e.curvature, left], axis=1).astype(np.float32)


#: a :class:`TermBlock`'s layout: keys, their rows, and a getter of those rows from a list
TermLayout = tuple[tuple[str, ...], tuple[int, ...], Callable[[list], tuple]]


def term_layout(rows: "Mapping[str, int]") -> TermLayout:
    """The layout of a :class:`TermBlock` with ``{key: row of the block}`` (in ``info`` order)."""
    index = tuple(rows.values())
    pick = operator.itemgetter(*index)
    return tuple(rows), index, (pick if len(index) > 1 else lambda values: (pick(values),))


class TermBlock(Mapping[str, np.ndarray]):
    """A task's ``info`` terms, ``{key: (n,) array}``, as rows of one (rows, n) block: a
    read-only mapping whose values are views of the block, made when read, and whose
    :meth:`at` gives one vehicle's terms as Python floats in one pass (what the single env
    reports).

    :param block: the (rows, n) block
    :param layout: each key's row of the block (:func:`term_layout`)
    """

    __slots__ = ("block", "_keys", "_rows", "_pick")

    def __init__(self, block: np.ndarray, layout: "TermLayout") -> None:
        self.block = block
        self._keys, self._rows, self._pick = layout

    def __getitem__(self, key: str) -> np.ndarray:
        try:
            return self.block[self._rows[self._keys.index(key)]]
        except ValueError:
            raise KeyError(key) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def at(self, i: int) -> "zip[tuple[str, float]]":
        """(key, value) of vehicle ``i``, the values Python floats."""
        return zip(self._keys, self._pick(self.block[:, i].tolist()))


#: the path task's reasons by code (``_path_termination``), later ones winning as in "depth_heading"
_PATH_REASONS = np.array(["", "left corridor", "path complete", "pitch abort", "too deep", "surfaced"], dtype=object)


@numba.njit(cache=True)
def _path_reward(progress: np.ndarray, cross: np.ndarray, vertical: np.ndarray, actions: np.ndarray,
                 step_length: float, scale: float, effort: float, r_path: np.ndarray,
                 r_effort: np.ndarray) -> None:  # pragma: no cover  (compiled; tested through the envs)
    """The path task's reward terms (module docstring) into ``r_path`` and ``r_effort``."""
    for i in range(progress.shape[0]):
        p = min(max(progress[i] / step_length, -1.0), 2.0)
        closeness = 1.0 - min(math.hypot(cross[i], vertical[i]) / scale, 1.0)
        r_path[i] = p * closeness if p > 0.0 else p
        r_effort[i] = -effort * 0.5 * (actions[i, 1] ** 2 + actions[i, 2] ** 2)


@numba.njit(cache=True)
def _path_termination(cross: np.ndarray, vertical: np.ndarray, s: np.ndarray, length: np.ndarray,
                      states: np.ndarray, corridor_h: float, corridor_v: float, max_pitch: float,
                      max_depth: float, code: np.ndarray) -> int:  # pragma: no cover  (compiled)
    """Codes into :data:`_PATH_REASONS` (0: running) of the path task's terminations of the
    vehicles at ``states`` (n, 12); returns how many ended."""
    ended = 0
    for i in range(cross.shape[0]):
        c = 0
        if abs(cross[i]) > corridor_h or abs(vertical[i]) > corridor_v:
            c = 1
        if s[i] >= length[i]:
            c = 2
        if abs(states[i, THETA]) > max_pitch:
            c = 3
        if states[i, Z] > max_depth:
            c = 4
        if states[i, Z] < 0.0:
            c = 5
        code[i] = c
        ended += c > 0
    return ended


#: rows of a path-task block (:class:`PathFollowingState`, :func:`_path_score`'s output): the 8 of
#: the projection (:meth:`PathTracker.update`), progress, reward_path, reward_effort, reward and
#: the element (as a float)
_SCORE_ROWS = 13

#: the path task's ``info`` terms: their rows of the block
_PATH_TERMS = term_layout({"cross_track_error": 1, "vertical_track_error": 2, "along_track": 0, "path_length": 7,
                           "path_azimuth": 3, "path_elevation": 4, "path_depth": 6, "reward_path": 9,
                           "reward_effort": 10})


@numba.njit(cache=True)
def _path_start(pos: np.ndarray, rows: np.ndarray, kind: np.ndarray, elements: np.ndarray, count: np.ndarray,
                lengths: np.ndarray, element: np.ndarray, switch_distance: float,
                block: np.ndarray) -> None:  # pragma: no cover  (compiled)
    """Vehicles ``rows`` started at ``pos`` (k, 3): their columns of ``block`` (:data:`_SCORE_ROWS`,
    n) hold their projection, progress 0 and their element."""
    for j in range(rows.shape[0]):
        i = rows[j]
        _project_one(i, pos[j, 0], pos[j, 1], pos[j, 2], kind, elements, count, lengths, element, switch_distance,
                     block, i)
        block[8, i] = 0.0
        block[12, i] = element[i]


@numba.njit(cache=True)
def _path_score(states: np.ndarray, actions: np.ndarray, last: np.ndarray, kind: np.ndarray, elements: np.ndarray,
                count: np.ndarray, lengths: np.ndarray, element: np.ndarray, consts: np.ndarray,
                out: np.ndarray, code: np.ndarray) -> int:  # pragma: no cover  (compiled)
    """One step of the path task for every vehicle: the projection (``paths._project_one``), the
    progress since the last block's ``s`` (``last[0]``), :func:`_path_reward` and
    :func:`_path_termination`, into ``out`` (:data:`_SCORE_ROWS`, n) and ``code``; returns how
    many ended. ``consts``: [U dt, closeness scale, effort weight, corridor h, corridor v, max
    pitch, max depth, switch distance]."""
    for i in range(out.shape[1]):
        _project_one(i, states[i, 6], states[i, 7], states[i, 8], kind, elements, count, lengths, element,
                     consts[7], out, i)
        out[8, i] = out[0, i] - last[0, i]
        out[12, i] = element[i]
    _path_reward(out[8], out[1], out[2], actions, consts[0], consts[1], consts[2], out[9], out[10])
    for i in range(out.shape[1]):
        out[11, i] = out[9, i] + out[10, i]
    return _path_termination(out[1], out[2], out[0], out[7], states, consts[3], consts[4], consts[5], consts[6], code)


def _setpoint_option(options: Mapping[str, Any], name: str, k: int) -> np.ndarray:
    """``options[name]``: one number or k of them (one per vehicle being reset), as (k,) floats.

    :raises ValueError: naming the option, the expected and the given shape
    """
    value = options[name]
    want = "one number" + (f" or {k} numbers, shape ({k},)" if k > 1 else "")
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"options[{name!r}] must be {want}, got {value!r}"[:300]) from None
    if a.shape not in ((), (1,), (k,)):
        raise ValueError(f"options[{name!r}] must be {want} for the {k} vehicle(s) being reset, got shape {a.shape}")
    return np.broadcast_to(a, (k,)).copy()


def make_task(task: "str | Task") -> Task:
    """Task by name (``"free"``, ``"depth_heading"``, ``"path_following"``) or an instance passed through.

    :param task: the name or a :class:`Task`
    :raises ValueError: naming the unknown task and the known ones
    """
    if isinstance(task, Task):
        return task
    if task == "free":
        return FreeTask()
    if task == "depth_heading":
        return DepthHeadingTask()
    if task == "path_following":
        return PathFollowingTask()
    raise ValueError(f"unknown task {task!r}; known tasks: {TASKS}")
