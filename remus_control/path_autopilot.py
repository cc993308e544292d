"""The path-following baseline: LOS/ALOS guidance over the PID autopilot, and its episode runner.

:class:`PathAutopilot` is a :class:`~remus_control.controller.Controller`. Every period it asks
its :class:`~remus_control.guidance.LOSGuidance` for the references of the vehicle's position
and hands the set-point ``[depth, heading, speed]`` to a
:class:`~remus_control.autopilot.PIDAutopilot` (the cascaded PID baseline with its speed loop,
called, not copied):

- depth: the guidance's depth reference, the path's depth a vertical lookahead ahead (the
  depth form of the vertical LOS law; see :mod:`remus_control.guidance`);
- heading: the (A)LOS heading psi_d plus a **rate feed-forward**: the autopilot's rudder law is
  delta_r = g (k_psi wrap(psi - psi_ref) + k_r r), which damps every yaw rate, also the one a
  curved path needs; with psi_ref = psi_d + (k_r / k_psi) r_d it becomes
  g (k_psi wrap(psi - psi_d) + k_r (r - r_d)), r_d = U kappa the path's turn rate at the
  vehicle's projection (0 on straight legs; ``rate_feedforward=False`` turns it off);
- speed: the constant ``speed`` [m/s] (surge through the water).

The ``setpoint`` argument of :meth:`PathAutopilot.act` is ignored (the path is the reference);
:meth:`PathAutopilot.setpoint` gives the one it tracked last.

:func:`run_path_episode` flies a controller along a path on ``Remus100-v0`` with
``task="path_following"`` (the path passed as ``reset(options={"path": ...})``), starting on
the path's first waypoint, heading along its first leg, in steady cruise, and records the exact
states, the task's errors and the references; it ends when the task ends (path complete, left
corridor, envelope) or after ``max_seconds``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields
from typing import Any, Mapping

import gymnasium as gym
import numpy as np

import remus_env  # noqa: F401  (registers Remus100-v0)
from remus_env.env import Remus100Env
from remus_env.params import resolve_params
from remus_env.paths import Path3D
from remus_env.simulator import cruise_speed, default_state
from remus_env.state import POSITION, PSI, U, V

from .autopilot import PIDAutopilot
from .controller import DEPTH, HEADING, SPEED
from .guidance import LOSGuidance

__all__ = ["PathAutopilot", "PathEpisode", "run_path_episode", "path_start_state"]


class PathAutopilot:
    """(A)LOS guidance + the PID autopilot (see the module docstring).

    :param path: the path (:class:`~remus_env.paths.Path3D`, waypoints or a path dict)
    :param dt: the control period [s]
    :param params: the vehicle's parameter set (as :class:`PIDAutopilot`)
    :param speed: the speed set-point [m/s]
    :param guidance: the guidance law (default: ALOS with :class:`LOSGuidance`'s defaults)
    :param pilot: the autopilot (default ``PIDAutopilot(dt, params)``; any controller, e.g. an MPC,
        with ``rate_feedforward=False`` where it is no PID)
    :param rate_feedforward: add the path's turn rate through the heading reference
    :raises ValueError: for a bad path, ``dt`` or a speed outside (0, 3] m/s
    """

    name = "alos"

    def __init__(self, path: Any, dt: float, params: Any = None, speed: float = 1.5,
                 guidance: "LOSGuidance | None" = None, pilot: Any = None,
                 rate_feedforward: bool = True) -> None:
        if not (isinstance(speed, (int, float)) and math.isfinite(speed) and 0.0 < speed <= 3.0):
            raise ValueError(f"speed must be a number in (0, 3] m/s, got {speed!r}")
        self.guidance = guidance if guidance is not None else LOSGuidance(path, dt)
        self.path = self.guidance.path
        self.pilot = pilot if pilot is not None else PIDAutopilot(dt, params)
        self.speed = float(speed)
        self.rate_feedforward = bool(rate_feedforward)
        self.name = "alos" if self.guidance.adaptive else "los"
        self.last_setpoint = np.array([float(self.path.waypoints[0, 2]), 0.0, self.speed])
        self.last_guidance: "Any | None" = None

    @property
    def plan_seconds(self) -> list[float]:
        """Wall time of each :meth:`act` (the autopilot's list)."""
        return self.pilot.plan_seconds

    def reset(self, obs: np.ndarray, info: Mapping[str, Any]) -> None:
        """Start an episode: the guidance back at the path's start, the autopilot reset.

        :param obs: the first observation (12,); :param info: the reset's info
        """
        self.guidance.reset()
        self.pilot.reset(obs, info)

    def setpoint(self, obs: np.ndarray) -> np.ndarray:
        """The set-point ``[depth m, heading rad, speed m/s]`` for ``obs`` (12,); advances the guidance."""
        o = np.asarray(obs, dtype=np.float64)
        g = self.guidance(o[POSITION], math.hypot(float(o[U]), float(o[V])))  # speed through the water
        heading = g.heading
        if self.rate_feedforward:
            law = self.pilot.pilot
            heading += law.k_r / law.k_psi * g.yaw_rate
        sp = np.empty(3)
        sp[DEPTH], sp[HEADING], sp[SPEED] = g.depth, heading, self.speed
        self.last_setpoint, self.last_guidance = sp, g
        return sp

    def act(self, obs: np.ndarray, info: Mapping[str, Any], setpoint: Any = None) -> np.ndarray:
        """The normalised action (3,) for the coming period (``setpoint`` ignored: the path is the reference).

        :param obs: the current observation (12,); :param info: the env's last info
        :param setpoint: unused
        """
        t0 = time.perf_counter()
        sp = self.setpoint(obs)
        action = self.pilot.act(obs, info, sp)
        self.pilot.plan_seconds[-1] = time.perf_counter() - t0
        return action

    def to_dict(self) -> dict[str, Any]:
        """The controller's settings (JSON-ready)."""
        return {"type": "PathAutopilot", "speed": self.speed, "rate_feedforward": self.rate_feedforward,
                "guidance": self.guidance.to_dict(), "pilot": self.pilot.to_dict(), "path": self.path.to_dict()}


def path_start_state(path: Path3D, params: Any = None, speed: "float | None" = None) -> np.ndarray:
    """Steady straight cruise (12,) on the path's first waypoint, heading along its first leg.

    :param path: the path; :param params: the parameter set (cruise speed)
    :param speed: the start surge speed [m/s] (None: the cruise speed at 1500 rpm)
    """
    p = resolve_params(params)
    s = default_state(p, float(path.waypoints[0, 2]))
    s[POSITION] = path.waypoints[0]
    d = path.waypoints[1, :2] - path.waypoints[0, :2]
    s[PSI] = math.atan2(d[1], d[0])
    s[U] = cruise_speed(p) if speed is None else float(speed)
    return s


@dataclass
class PathEpisode:
    """What :func:`run_path_episode` recorded over N steps.

    ``t`` (N+1,) [s]; ``states`` (N+1, 12) exact; ``cross_track``, ``vertical_track``,
    ``along_track`` (N+1,) the task's errors [m]; ``setpoints`` (N+1, 3) the references
    ``[depth, heading, speed]`` (the last one repeated at the end); ``rewards`` (N,);
    ``termination`` the env's reason ('' when stopped by ``max_seconds``); ``path`` the path.
    """

    t: np.ndarray
    states: np.ndarray
    cross_track: np.ndarray
    vertical_track: np.ndarray
    along_track: np.ndarray
    setpoints: np.ndarray
    rewards: np.ndarray
    termination: str
    path: Path3D

    def summary(self) -> dict[str, Any]:
        """Mean and max |cross-track| and |vertical-track| errors [m], the speed over ground,
        the track completed, the steps and the termination (JSON-ready)."""
        ground = np.hypot(*np.diff(self.states[:, [6, 7]], axis=0).T) / np.diff(self.t)
        return {"mean_cross_track_m": float(np.mean(np.abs(self.cross_track))),
                "max_cross_track_m": float(np.max(np.abs(self.cross_track))),
                "mean_vertical_track_m": float(np.mean(np.abs(self.vertical_track))),
                "max_vertical_track_m": float(np.max(np.abs(self.vertical_track))),
                "rms_cross_track_m": float(np.sqrt(np.mean(self.cross_track ** 2))),
                "rms_vertical_track_m": float(np.sqrt(np.mean(self.vertical_track ** 2))),
                "mean_speed_over_ground": float(np.mean(ground)) if ground.size else 0.0,
                "mean_surge": float(np.mean(self.states[:, U])),
                "path_length_m": self.path.total_length, "along_track_end_m": float(self.along_track[-1]),
                "seconds": float(self.t[-1]), "steps": int(len(self.rewards)), "return": float(np.sum(self.rewards)),
                "termination": self.termination}

    def to_dict(self) -> dict[str, Any]:
        """The episode as JSON-ready values."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else (
                value.to_dict() if isinstance(value, Path3D) else value)
        return out


def run_path_episode(controller: Any, path: Any, dt: float = 0.1, *, params: Any = None,
                     max_seconds: float = 3600.0, env_kwargs: "Mapping[str, Any] | None" = None,
                     start_state: "np.ndarray | None" = None) -> PathEpisode:
    """Fly ``controller`` along ``path`` on ``Remus100-v0`` (see the module docstring).

    :param controller: a :class:`~remus_control.controller.Controller` (its ``setpoint``
        argument gets the last set-point of a :class:`PathAutopilot`, else None)
    :param path: the path (:class:`~remus_env.paths.Path3D`, waypoints or a path dict)
    :param dt: the control period [s]
    :param params: the env's parameter set
    :param max_seconds: stop after this long [s]
    :param env_kwargs: further ``gym.make`` arguments (``current``, ``sensor_noise``, ...); not
        ``dt``, ``task``, ``params`` or ``max_episode_steps``
    :param start_state: the start (12,) (default :func:`path_start_state`)
    :raises ValueError: when ``env_kwargs`` repeats an argument this function sets
    """
    kwargs = dict(env_kwargs or {})
    clash = {"dt", "task", "params", "max_episode_steps"} & set(kwargs)
    if clash:
        raise ValueError(f"env_kwargs must not set {sorted(clash)}: run_path_episode sets them")
    p = Path3D.from_option(path, "path")
    env = gym.make("Remus100-v0", dt=dt, task="path_following", max_episode_steps=-1, params=params, **kwargs)
    base = env.unwrapped
    assert isinstance(base, Remus100Env)
    start = path_start_state(p, params) if start_state is None else np.asarray(start_state, dtype=float)
    obs, info = env.reset(options={"state": start, "path": p})
    controller.reset(obs, info)
    states, cross, vert, along = [base.state], [info["cross_track_error"]], [info["vertical_track_error"]], \
        [info["along_track"]]
    setpoints: list[np.ndarray] = []
    rewards: list[float] = []
    termination = ""
    for _ in range(int(round(max_seconds / dt))):
        action = controller.act(obs, info, getattr(controller, "last_setpoint", None))
        setpoints.append(np.array(getattr(controller, "last_setpoint", np.full(3, np.nan)), dtype=float))
        obs, reward, terminated, _, info = env.step(np.asarray(action, dtype=np.float32))
        states.append(base.state)
        cross.append(info["cross_track_error"])
        vert.append(info["vertical_track_error"])
        along.append(info["along_track"])
        rewards.append(float(reward))
        if terminated:
            termination = str(info["termination"])
            break
    env.close()
    n = len(rewards)
    setpoints.append(setpoints[-1] if setpoints else np.full(3, np.nan))
    return PathEpisode(t=np.arange(n + 1) * float(dt), states=np.array(states), cross_track=np.array(cross),
                       vertical_track=np.array(vert), along_track=np.array(along), setpoints=np.array(setpoints),
                       rewards=np.array(rewards), termination=termination, path=p)
