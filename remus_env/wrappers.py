"""Wrappers for learning agents."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs


class TaskObservation(gym.ObservationWrapper, RecordConstructorArgs):
    """Append the task's error features to the 12-state observation.

    For ``task="depth_heading"`` the features are ``[(z - z_ref) / 10 m, sin(psi - psi_ref),
    cos(psi - psi_ref)]``, so the observation becomes 15 floats; the set-points are otherwise
    only in ``info``. For ``task="path_following"`` they are the 7 of
    :meth:`remus_env.tasks.PathFollowingTask.features` (cross- and vertical-track errors over the
    corridor, sin and cos of the path's azimuth minus the heading, its elevation, 10 x its
    curvature, the fraction of the path left): 19 floats. Works on any env exposing
    ``task_features()`` (the REMUS envs).
    """

    def __init__(self, env: gym.Env) -> None:
        RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        k = int(np.asarray(env.unwrapped.task_features()).shape[-1])  # type: ignore[attr-defined]
        n = int(np.prod(env.observation_space.shape or (0,))) + k
        bound = float(np.finfo(np.float32).max)
        self.observation_space = spaces.Box(-bound, bound, (n,), np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        features = self.env.unwrapped.task_features()  # type: ignore[attr-defined]
        return np.concatenate([observation, features]).astype(np.float32)
