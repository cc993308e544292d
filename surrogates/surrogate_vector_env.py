"""``SurrogateVectorEnv``: N learned-model REMUS 100 vehicles, one batched prediction per step.

Created by ``gym.make_vec("Remus100Surrogate-v0", num_envs=N, model=...)`` (the spec's
``vector_entry_point``) or directly. Same spaces, tasks, rewards, terminations and ``info``
keys as :class:`~surrogates.surrogate_env.SurrogateEnv` per vehicle, on the machinery of
:func:`surrogates.rollout.rollout` (:class:`~surrogates.rollout.SurrogateBatch`): all N
vehicles go through one model prediction per step; with the same start and actions it
reproduces N single envs (to rounding; Monte Carlo draws differ, they come from one
generator for the whole batch).

- Autoreset: ``AutoresetMode.NEXT_STEP`` (Gymnasium's default): a sub-env that ended is reset on
  the following ``step`` call, whose action it ignores (reward 0, flags False).
- Truncation is computed here (``max_episode_steps``, default 200; None disables it).
- ``info`` is a dict of arrays (N, ...) with ``_key`` masks (all True).
- ``reset(options=...)``: as the single env (``"state"`` (12,) or (N, 12), ``"history"`` with
  rows shared or (N, m, .) per vehicle, ``"command"``, set-points), plus ``"reset_mask"`` (N,)
  bool to reset only some sub-envs.
- Rendering is not implemented (``render_mode`` must be None).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from remus_env.env import action_space, observation_space
from remus_env.simulator import COMMAND_NAMES, OBSERVATION_NAMES

from .rollout import SurrogateBatch


class SurrogateVectorEnv(VectorEnv):
    """A native batch of ``num_envs`` surrogate vehicles (see the module docstring).

    :param num_envs: number of vehicles
    :param max_episode_steps: truncation length in steps (None: never truncate)
    :param kwargs: as :class:`~surrogates.surrogate_env.SurrogateEnv` (``model``, ``propagation``,
        ``particles``, ``task``, ``uncertainty_penalty``, ``max_std``, ``lags``, ``dt``, ``params``,
        ``feedback``)
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}
    observation_names = OBSERVATION_NAMES
    command_names = COMMAND_NAMES

    def __init__(
        self,
        num_envs: int = 1,
        model: Any = None,
        propagation: str = "naive",
        particles: int = 32,
        task: str = "free",
        uncertainty_penalty: float = 0.0,
        max_std: "float | None" = None,
        lags: Any = None,
        dt: "float | None" = None,
        params: Any = None,
        feedback: str = "latent",
        max_episode_steps: "int | None" = 200,
        render_mode: "str | None" = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError("SurrogateVectorEnv does not render; use SurrogateEnv(render_mode='rgb_array')")
        self.num_envs = int(num_envs)
        self.batch = SurrogateBatch(model, self.num_envs, propagation, particles, task, params, uncertainty_penalty,
                                    max_std, True, lags, dt, feedback)
        self.model = self.batch.model
        self.task = self.batch.task
        self.dt = self.batch.dt
        self.max_episode_steps = None if max_episode_steps is None or max_episode_steps < 0 else int(max_episode_steps)
        self.render_mode = None
        self.single_action_space = action_space()
        self.single_observation_space = observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    # ----------------------------------------------------------------- API
    def action_to_physical(self, actions: np.ndarray) -> np.ndarray:
        """Normalised actions (N, 3) -> [rpm, delta_r, delta_s] per vehicle, clipped."""
        return self.batch.sim.action_to_physical(actions)

    def physical_to_action(self, commands: np.ndarray) -> np.ndarray:
        """Physical commands (N, 3) -> normalised float32 actions (saturated)."""
        return self.batch.sim.physical_to_action(commands)

    def task_features(self) -> np.ndarray:
        """Task error features (N, k) for the current states."""
        return self.task.features(self.batch.state, self.batch.setpoints)

    # ----------------------------------------------------------------- VectorEnv
    def reset(self, *, seed: "int | None" = None, options: "dict[str, Any] | None" = None):
        super().reset(seed=seed)
        self.batch.seed_sampler(self.np_random)
        mask = np.ones(self.num_envs, dtype=bool)
        if options and options.get("reset_mask") is not None:
            mask = np.asarray(options["reset_mask"], dtype=bool)
            if mask.shape != (self.num_envs,):
                raise ValueError(f"options['reset_mask'] must have shape ({self.num_envs},), got {mask.shape}")
            options = {k: v for k, v in options.items() if k != "reset_mask"}
        self._reset_envs(np.flatnonzero(mask), options)
        _, terms = self.task.reward(self.batch.state, np.zeros((self.num_envs, 3)), self.batch.setpoints)
        n = self.num_envs
        zeros = np.zeros((n, 6))
        info = self._info(self.batch.state[:, :6].copy(), np.zeros((n, 6, 6)), zeros, np.zeros(n), np.zeros(n),
                          terms, np.full(n, "", dtype=object))
        return self.batch.state.astype(np.float32), info

    def _reset_envs(self, idx: np.ndarray, options: "dict[str, Any] | None" = None) -> None:
        if idx.size == 0:
            return
        options = dict(options or {})
        if options.get("state") is not None and np.ndim(options["state"]) == 2:
            options["state"] = np.asarray(options["state"])[idx]
        history = options.get("history")
        if isinstance(history, dict):
            options["history"] = {k: (np.asarray(v)[idx] if np.ndim(v) == 3 else v) for k, v in history.items()}
        for name in self.task.setpoint_names:
            if options.get(name) is not None and np.ndim(options[name]) == 1:
                options[name] = np.asarray(options[name])[idx]
        self.batch.reset(idx, self.np_random, options)
        self.steps[idx] = 0
        self._autoreset[idx] = False

    def step(self, actions: np.ndarray):
        a = self.batch.sim.validate_action(actions)
        restart = np.flatnonzero(self._autoreset)
        out = self.batch.step(a)
        self.steps += 1
        self._reset_envs(restart)
        reason = out.reason.copy()
        reason[restart] = ""
        terminated = reason != ""
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = (self.steps >= self.max_episode_steps) & ~terminated
        rewards = out.reward.copy()
        rewards[restart] = 0.0
        raw, penalty = out.raw_reward.copy(), out.penalty.copy()
        raw[restart], penalty[restart] = 0.0, 0.0
        truncated[restart] = False
        self._autoreset = terminated | truncated
        mean, cov, std = out.mean.copy(), out.cov.copy(), out.std_scaled.copy()
        if restart.size:  # restarted vehicles report their start, as at reset
            mean[restart], cov[restart], std[restart] = self.batch.state[restart, :6], 0.0, 0.0
            out.terms = self.task.reward(self.batch.state, np.clip(a, -1.0, 1.0), self.batch.setpoints)[1]
        info = self._info(mean, cov, std, raw, penalty, out.terms, reason)
        return self.batch.state.astype(np.float32), rewards, terminated.astype(bool), truncated, info

    def _info(self, mean: np.ndarray, cov: np.ndarray, std_scaled: np.ndarray, raw: np.ndarray,
              penalty: np.ndarray, terms: dict, reason: np.ndarray) -> dict[str, Any]:
        var = np.clip(np.diagonal(cov, axis1=1, axis2=2).copy(), 0.0, None)
        info: dict[str, Any] = {"mean": mean, "variance": var, "std": np.sqrt(var), "covariance": cov,
                                "std_scaled": std_scaled, "raw_reward": raw, "uncertainty_penalty": penalty,
                                "command": self.batch.command.copy(), "time": self.batch.time.copy(),
                                "termination": reason}
        info.update({k: np.asarray(v, dtype=np.float64).copy() for k, v in terms.items()})
        mask = np.ones(self.num_envs, dtype=bool)
        for key in list(info):
            info["_" + key] = mask
        return info
