"""Tasks: set-points, rewards and termination for a batch of vehicles.

A task sees states, not simulators, so the first-principles envs and the surrogate env share
it. Every function works on batches: states (n, 12), normalised actions (n, 3).

``"free"``
    Reward 0. Ends only on a blown-up state (non-finite, or beyond the simulator's bounds).
    For data collection: the envelope checks are off.

``"depth_heading"``
    Track a depth set-point z_ref and a heading set-point psi_ref, both drawn at reset
    (``depth_setpoint = z0 + U(-10, 10) m`` clipped to [2, 98] m, ``heading_setpoint =
    psi0 + U(-pi/2, pi/2)``), or given by ``reset(options={"depth_setpoint": ...,
    "heading_setpoint": ...})``. Per-step reward, in [-0.05, 1]::

        reward_depth   = 0.5 * (1 - min(|z - z_ref| / 10 m, 1))
        reward_heading = 0.5 * (1 - |wrap(psi - psi_ref)| / pi)
        reward_effort  = -0.05 * (a_rudder^2 + a_stern^2) / 2
        reward         = reward_depth + reward_heading + reward_effort

    The reward is non-negative apart from the small effort term, so ending an episode early
    never pays. Terminated when the vehicle leaves the operating envelope: surfaced (z < 0),
    too deep (z > 100 m, the REMUS 100 rating), pitch abort (|theta| > 30 deg, Prestero
    Sec. 9.5), or a blown-up state.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .state import PSI, THETA, Z

MAX_DEPTH = 100.0
MAX_PITCH = np.radians(30.0)

TASKS = ("free", "depth_heading")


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
               setpoints: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Rewards (n,) and the reward terms / task quantities for ``info`` (each (n,))."""
        return np.zeros(states.shape[0]), {}

    def termination(self, states: np.ndarray) -> np.ndarray:
        """(n,) array of reasons ('' = still running) for leaving the task's envelope."""
        return no_reasons(states.shape[0])

    def features(self, states: np.ndarray, setpoints: np.ndarray) -> np.ndarray:
        """Task-error features (n, k) an agent needs beside the state (see ``TaskObservation``)."""
        return np.zeros((states.shape[0], 0), dtype=np.float32)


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
    """Task by name (``"free"``, ``"depth_heading"``) or an instance passed through."""
    if isinstance(task, Task):
        return task
    if task == "free":
        return FreeTask()
    if task == "depth_heading":
        return DepthHeadingTask()
    raise ValueError(f"unknown task {task!r}; known tasks: {TASKS}")
