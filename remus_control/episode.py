"""One closed-loop episode: a :class:`~remus_control.controller.Controller` following a
:class:`~remus_control.schedules.Schedule` on ``Remus100-v0``.

:func:`run_episode` makes the env (task ``"depth_heading"``, no time limit, the schedule's
current), resets it at the schedule's start (steady cruise, actuators at ``[start_rpm, 0, 0]``,
the env's own set-points at the schedule's first ones), and for k = 0 .. N-1, N =
round(duration / dt)::

    sp_k   = schedule(t_k)                       [depth, heading, speed] at t_k = k dt
    a_k    = controller.act(obs_k, info_k, sp_k)
    obs_k+1, info_k+1 = env.step(a_k)
    r_k    = DepthHeadingTask().reward(s_k+1, a_k, sp_k[:2])

The reward is the depth-heading task's (depth and heading terms, a small fin-effort penalty; see
:mod:`remus_env.tasks`), recomputed against the schedule's current set-point: the env's own
reward keeps the set-points of the reset. The speed is not in the task reward; it is scored by
:func:`remus_control.metrics.tracking_metrics`. The controller sees the env's ``info`` as it is
(its ``depth_setpoint`` / ``heading_setpoint`` are the reset's; the set-point to track is the
``setpoint`` argument). The states recorded are the env's exact (noise-free) states, also under
sensor noise (the controller sees the noisy observation).

The episode ends after N steps or on a termination (surfaced, too deep, pitch abort, blown up),
whose reason is recorded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields
from typing import Any, Mapping

import gymnasium as gym
import numpy as np

import remus_env  # noqa: F401  (registers Remus100-v0)
from remus_env.env import Remus100Env
from remus_env.tasks import DepthHeadingTask

from .controller import Controller
from .schedules import Schedule

__all__ = ["Episode", "run_episode"]


@dataclass
class Episode:
    """What :func:`run_episode` recorded over N steps (fewer after a termination).

    :param t: (N+1,) times [s], t_0 = 0
    :param states: (N+1, 12) exact states at t
    :param commands: (N+1, 3) ``info["command"]`` [rpm, delta_r, delta_s] (rpm, rad) at t:
        applied over the interval ending at t; index 0 the command held before the start
    :param actions: (N, 3) the normalised actions (clipped to [-1, 1], as the env applies them),
        action k held over [t_k, t_k+1]
    :param setpoints: (N+1, 3) ``schedule(t)`` [depth m, heading rad, speed m/s]
    :param rewards: (N,) the depth-heading task reward of step k against ``setpoints[k]``
    :param plan_seconds: (N,) wall time of each ``act`` [s]
    :param termination: '' (ran to the end) or the env's termination reason
    :param controller: the controller's name
    :param schedule: the schedule's name
    """

    t: np.ndarray
    states: np.ndarray
    commands: np.ndarray
    actions: np.ndarray
    setpoints: np.ndarray
    rewards: np.ndarray
    plan_seconds: np.ndarray
    termination: str
    controller: str
    schedule: str

    @property
    def steps(self) -> int:
        """The number of steps N recorded."""
        return int(len(self.actions))

    def to_dict(self) -> dict[str, Any]:
        """The episode as JSON-ready Python values (arrays as nested lists)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Episode":
        """The episode of :meth:`to_dict`'s dictionary.

        :param d: the dictionary
        """
        def array(key: str) -> np.ndarray:
            """``d[key]`` as a float64 array."""
            return np.asarray(d[key], dtype=np.float64)

        return cls(t=array("t"), states=array("states"), commands=array("commands"), actions=array("actions"),
                   setpoints=array("setpoints"), rewards=array("rewards"), plan_seconds=array("plan_seconds"),
                   termination=str(d["termination"]), controller=str(d["controller"]), schedule=str(d["schedule"]))


def run_episode(controller: Controller, schedule: Schedule, dt: float = 0.5, *, params: Any = None,
                env_kwargs: "Mapping[str, Any] | None" = None, progress: bool = False) -> Episode:
    """Run ``controller`` through ``schedule`` on ``Remus100-v0`` (see the module docstring).

    :param controller: what chooses the actions
    :param schedule: the set-points, the duration, the current and the start
    :param dt: the control period [s] (the env's ``dt``)
    :param params: the env's parameter set (name, overrides or
        :class:`~remus_env.params.Remus100Params`; None: the default); also the start state's
    :param env_kwargs: further ``gym.make`` arguments (``sensor_noise``, ``actuator_lag``,
        ``integration_step``, ...); not ``dt``, ``task``, ``current`` or ``params``
    :param progress: show a tqdm progress bar over the steps
    :raises ValueError: when ``env_kwargs`` repeats an argument this function sets, or when the
        controller plans at another sample time (its ``dt``) than ``dt``
    """
    controller_dt = getattr(controller, "dt", None)
    if controller_dt is not None and abs(float(controller_dt) - float(dt)) > 1e-9:
        raise ValueError(f"{controller.name} plans at a sample time of {float(controller_dt):g} s (its model's), "
                         f"the episode steps at {float(dt):g} s: run it at dt={float(controller_dt):g}")
    kwargs = dict(env_kwargs or {})
    clash = {"dt", "task", "current", "params", "max_episode_steps"} & set(kwargs)
    if clash:
        raise ValueError(f"env_kwargs must not set {sorted(clash)}: run_episode sets them")
    env = gym.make("Remus100-v0", dt=dt, task="depth_heading", max_episode_steps=-1,
                   current=(None if schedule.current is None else dict(schedule.current)
                            if isinstance(schedule.current, Mapping) else list(schedule.current)),
                   params=params, **kwargs)
    base = env.unwrapped
    assert isinstance(base, Remus100Env)
    steps = int(round(schedule.duration / dt))
    task = DepthHeadingTask()
    sp0 = schedule(0.0)
    options: dict[str, Any] = {"state": schedule.start_state(params), "command": schedule.start_command,
                               "depth_setpoint": float(sp0[0]), "heading_setpoint": float(sp0[1])}
    if isinstance(schedule.current, Mapping):
        options["current_seed"] = schedule.current_seed
    obs, info = env.reset(options=options)
    controller.reset(obs, info)
    states = [base.state]  # the exact state (a float64 copy)
    commands = [np.asarray(info["command"], dtype=float)]
    setpoints = [sp0]
    actions: list[np.ndarray] = []
    rewards: list[float] = []
    plan_seconds: list[float] = []
    termination = ""
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc=f"{controller.name} on {schedule.name}", unit="step")
    try:
        for k in range(steps):
            sp = schedule(k * dt)
            reported = len(controller.plan_seconds)
            t0 = time.perf_counter()
            action = np.asarray(controller.act(obs, info, sp), dtype=np.float64)
            wall = time.perf_counter() - t0
            plan_seconds.append(controller.plan_seconds[-1] if len(controller.plan_seconds) > reported else wall)
            obs, _, terminated, _, info = env.step(action.astype(np.float32))
            applied = np.clip(action, -1.0, 1.0)
            state = base.state
            rewards.append(float(task.reward(state[None], applied[None], sp[None, :2])[0][0]))
            actions.append(applied)
            states.append(state)
            commands.append(np.asarray(info["command"], dtype=float))
            setpoints.append(schedule((k + 1) * dt))
            if bar is not None:
                bar.update(1)
            if terminated:
                termination = str(info["termination"]) or "terminated"
                break
    finally:
        if bar is not None:
            bar.close()
        env.close()
    n = len(actions)
    return Episode(t=np.arange(n + 1) * float(dt), states=np.array(states), commands=np.array(commands),
                   actions=np.array(actions).reshape(n, 3), setpoints=np.array(setpoints),
                   rewards=np.array(rewards), plan_seconds=np.array(plan_seconds), termination=termination,
                   controller=str(controller.name), schedule=schedule.name)
