"""Gymnasium wrappers that give an RL agent what the planners have: the pre-stabilising inner loop
and an observation in the vehicle's own frame.

Both wrap any ``Remus100-v0``-like env (the first-principles env or ``Remus100Surrogate-v0``)
with ``task="depth_heading"``, so that an agent trained on the surrogate meets exactly the same
interface on the vehicle.

- :class:`InnerLoop`: the agent's action is an offset on top of the rate damping of
  :class:`remus_control.feedback.RateDamping` (rudder += g(u) k_r r, stern += g(u) k_q q),
  computed from the last observation and held over the interval, exactly as under the MPC. The
  REMUS 100 is open-loop unstable in sway-yaw and pitches out of the envelope in about 4 s at
  cruise with the fins at zero (measured: ``Remus100-v0``, dt = 0.5 s, 1500 rpm, pitch abort
  after 8 steps), so without it an agent's first thousands of episodes last a few steps each.
  It is a stability augmentation, the same for every agent and controller compared.
- :class:`TrackingObservation`: ``[u v w p q r phi theta, the task's features, z / 100 m]``
  (``"depth_heading"``: ``(z - z_ref) / 10 m, sin(psi - psi_ref), cos(psi - psi_ref)``, 12 floats;
  ``"path_following"``: its 7 path features, 16 floats): no north/east position and no absolute
  heading, which an agent would otherwise have to learn to ignore (they grow without bound over
  an episode and the task's features carry what matters of them); the depth itself stays (the
  surface and the 100 m floor end the episode).
- :class:`RandomStart`: every reset at steady cruise at a random depth (10-40 m) and heading, so
  that the set-points (drawn by the task around the start) cover the envelope.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from remus_env.params import resolve_params
from remus_env.simulator import default_state
from remus_env.state import PHI, PSI, THETA, VELOCITIES, Z

from .feedback import RateDamping

__all__ = ["InnerLoop", "RandomStart", "TrackingObservation", "make_tracking_env", "tracking_observation"]


class InnerLoop(gym.ActionWrapper, RecordConstructorArgs):
    """Apply ``action + damping(last observation)`` (clipped to [-1, 1]) instead of ``action``.

    :param env: a REMUS env whose observation starts with the 12-state
    :param damping: the inner loop (default :class:`~remus_control.feedback.RateDamping` ())
    """

    def __init__(self, env: gym.Env, damping: "RateDamping | None" = None) -> None:
        RecordConstructorArgs.__init__(self)
        gym.ActionWrapper.__init__(self, env)
        self.damping = RateDamping() if damping is None else damping
        self._state: "np.ndarray | None" = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._state = np.asarray(obs, dtype=np.float64)[:12]
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(self.action(action))
        self._state = np.asarray(obs, dtype=np.float64)[:12]
        return obs, reward, terminated, truncated, info

    def action(self, action: Any) -> np.ndarray:
        if self._state is None:
            raise RuntimeError("InnerLoop: call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(3)
        return np.clip(a + self.damping(self._state[None])[0], -1.0, 1.0).astype(np.float32)


class RandomStart(gym.Wrapper, RecordConstructorArgs):
    """Reset at steady cruise (:func:`remus_env.simulator.default_state`) at a random depth
    (``depths``, m) and heading (uniform in [-pi, pi)); ``reset(seed=s)`` reseeds the draw, so
    seeded evaluations start every policy alike. Options given to ``reset`` override the state.

    :param env: a REMUS env taking ``reset(options={"state": ...})``
    :param seed: seeds the draws until a ``reset(seed=...)``
    :param depths: the depth range [m]
    """

    def __init__(self, env: gym.Env, seed: int = 0, depths: tuple[float, float] = (10.0, 40.0)) -> None:
        RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        self.rng = np.random.default_rng(seed)
        self.depths = (float(depths[0]), float(depths[1]))

    def reset(self, *, seed: "int | None" = None, options: "dict[str, Any] | None" = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        state = default_state(resolve_params(None), depth=float(self.rng.uniform(*self.depths)))
        state[PSI] = self.rng.uniform(-np.pi, np.pi)
        return self.env.reset(seed=seed, options={"state": state, **(options or {})})


class TrackingObservation(gym.ObservationWrapper, RecordConstructorArgs):
    """The body-frame tracking observation of the module docstring (8 + k + 1 floats, float32).

    :param env: a REMUS env with a task that has error features (``"depth_heading"``,
        ``"path_following"``: its ``task_features()``)
    """

    def __init__(self, env: gym.Env) -> None:
        RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        k = int(np.asarray(env.unwrapped.task_features()).shape[-1])  # type: ignore[attr-defined]
        if k == 0:
            raise ValueError("TrackingObservation needs a task with error features (task='depth_heading' or "
                             "'path_following'); this env's task has none")
        bound = float(np.finfo(np.float32).max)
        self.observation_space = spaces.Box(-bound, bound, (8 + k + 1,), np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return tracking_observation(observation, self.env.unwrapped.task_features())  # type: ignore[attr-defined]


def tracking_observation(state: np.ndarray, features: np.ndarray) -> np.ndarray:
    """:class:`TrackingObservation`'s vector from a 12-state and the task's features (e.g. the
    depth-heading task's ``[(z - z_ref) / 10 m, sin(psi - psi_ref), cos(psi - psi_ref)]``,
    :meth:`remus_env.tasks.DepthHeadingTask.features`); for controllers that hold a policy.

    :param state: (12,) ``[u v w p q r x y z phi theta psi]``
    :param features: (k,)
    """
    s = np.asarray(state, dtype=np.float64)[:12]
    f = np.asarray(features, dtype=np.float64).reshape(-1)
    return np.concatenate([s[VELOCITIES], s[[PHI, THETA]], f, [s[Z] / 100.0]]).astype(np.float32)


def make_tracking_env(env_id: str = "Remus100-v0", *, task: str = "depth_heading", inner_loop: bool = True,
                      random_start: "int | None" = None, **kwargs: Any) -> gym.Env:
    """``gym.make(env_id, task=task, **kwargs)`` with random starts (optional), the inner loop
    (optional) and the tracking observation: the env every agent of ``examples/sb3_surrogate.py``
    and ``examples/sb3_path_following.py`` learns and is evaluated on.

    :param env_id: ``"Remus100-v0"`` or ``"Remus100Surrogate-v0"``
    :param task: ``"depth_heading"`` or ``"path_following"``
    :param inner_loop: wrap in :class:`InnerLoop`
    :param random_start: wrap in :class:`RandomStart` with this seed (None: the env's own start)
    :param kwargs: the env's arguments (``dt``, ``model``, ``max_episode_steps``, ...)
    """
    env = gym.make(env_id, task=task, **kwargs)
    if random_start is not None:
        env = RandomStart(env, random_start)
    if inner_loop:
        env = InnerLoop(env)
    return TrackingObservation(env)
