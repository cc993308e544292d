"""``Remus100VectorEnv``: N REMUS 100 vehicles stepped by one batched RK4 kernel.

Created by ``gym.make_vec("Remus100-v0", num_envs=N, vectorization_mode="vector_entry_point")``
(or directly). Same spaces, tasks, rewards and ``info`` keys as :class:`~remus_env.env.Remus100Env`
per vehicle; with the same start states and actions it reproduces N single envs.

- Autoreset: ``AutoresetMode.NEXT_STEP`` (Gymnasium's default): a sub-env that ended is reset on
  the following ``step`` call, whose action it ignores (reward 0, flags False).
- Truncation is computed here (``max_episode_steps``, default 1000; ``None`` disables it),
  because ``TimeLimit`` cannot wrap a vector env.
- ``info`` is a dict of arrays of shape (N, ...) with ``_key`` masks (all True): ``command``
  (N, 3), ``time`` (N,), ``termination`` (N,) object array of str, and the task's keys.
- ``reset(options=...)``: ``"state"`` (12,) or (N, 12), ``"command"``, the task's set-points,
  and ``"reset_mask"`` (N,) bool to reset only some sub-envs.
- Domain randomisation: :meth:`set_params` (one parameter set per vehicle) and
  :meth:`set_current`.
- Rendering is not implemented for the vector env (``render_mode`` must be None); render a
  single env instead.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .env import action_space, observation_space, start_command, start_states
from .simulator import COMMAND_NAMES, OBSERVATION_NAMES, Remus100Simulator
from .tasks import make_task


class Remus100VectorEnv(VectorEnv):
    """A native batch of ``num_envs`` REMUS 100 vehicles (see the module docstring).

    :param num_envs: number of vehicles
    :param max_episode_steps: truncation length in steps (None: never truncate)
    :param kwargs: as :class:`~remus_env.env.Remus100Env` (``dt``, ``integration_step``, ``params``,
        ``task``, ``current``, ``sensor_noise``, ``actuator_lag``, ``reset_noise_scale``)
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}
    observation_names = OBSERVATION_NAMES
    command_names = COMMAND_NAMES

    def __init__(
        self,
        num_envs: int = 1,
        dt: float = 0.1,
        integration_step: float = 0.02,
        params: Any = None,
        task: str = "free",
        current: "list[float] | None" = None,
        sensor_noise: Any = None,
        actuator_lag: Any = None,
        reset_noise_scale: float = 0.0,
        max_episode_steps: "int | None" = 1000,
        render_mode: "str | None" = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError("Remus100VectorEnv does not render; use Remus100Env(render_mode='rgb_array')")
        self.num_envs = int(num_envs)
        self.sim = Remus100Simulator(self.num_envs, dt, integration_step, params, current, sensor_noise, actuator_lag)
        self.task = make_task(task)
        self.dt = float(dt)
        self.reset_noise_scale = float(reset_noise_scale)
        self.max_episode_steps = None if max_episode_steps is None or max_episode_steps < 0 else int(max_episode_steps)
        self.render_mode = None
        self.single_action_space = action_space()
        self.single_observation_space = observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.setpoints = np.zeros((self.num_envs, len(self.task.setpoint_names)))
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    # ----------------------------------------------------------------- API
    def action_to_physical(self, actions: np.ndarray) -> np.ndarray:
        """Normalised actions (N, 3) -> [rpm, delta_r, delta_s] per vehicle, clipped."""
        return self.sim.action_to_physical(actions)

    def physical_to_action(self, commands: np.ndarray) -> np.ndarray:
        """Physical commands (N, 3) -> normalised float32 actions (saturated)."""
        return self.sim.physical_to_action(commands)

    def set_params(self, params_list: Sequence[Any], index: "np.ndarray | None" = None) -> None:
        """One parameter set per vehicle: vehicle i uses ``params_list[index[i]]``."""
        self.sim.set_params(params_list, index)

    def set_current(self, current: Any) -> None:
        """NED current [m/s]: 3 values, or (N, 3) for one current per vehicle."""
        self.sim.set_current(current)

    def task_features(self) -> np.ndarray:
        """Task error features (N, k) for the current states."""
        return self.task.features(self.sim.state, self.setpoints)

    # ----------------------------------------------------------------- VectorEnv
    def reset(self, *, seed: "int | None" = None, options: "dict[str, Any] | None" = None):
        super().reset(seed=seed)
        mask = np.ones(self.num_envs, dtype=bool)
        if options and options.get("reset_mask") is not None:
            mask = np.asarray(options["reset_mask"], dtype=bool)
            if mask.shape != (self.num_envs,):
                raise ValueError(f"options['reset_mask'] must have shape ({self.num_envs},), got {mask.shape}")
            options = {k: v for k, v in options.items() if k != "reset_mask"}
        self._reset_envs(np.flatnonzero(mask), options)
        _, terms = self.task.reward(self.sim.state, np.zeros((self.num_envs, 3)), self.setpoints)
        return self.sim.observe(self.np_random), self._info(terms, np.full(self.num_envs, "", dtype=object))

    def _reset_envs(self, idx: np.ndarray, options: "dict[str, Any] | None" = None) -> None:
        if idx.size == 0:
            return
        k = idx.size
        if options and options.get("state") is not None and np.ndim(options["state"]) == 2:
            options = {**options, "state": np.asarray(options["state"])[idx]}
        states = start_states(self.sim, self.np_random, k, self.reset_noise_scale, options)
        command = start_command(self.num_envs, options)
        self.sim.set_state(idx, states, None if command is None else command[idx])
        self.setpoints[idx] = self.task.sample_setpoints(self.np_random, states, options)
        self.steps[idx] = 0
        self._autoreset[idx] = False

    def step(self, actions: np.ndarray):
        a = self.sim.validate_action(actions)
        restart = np.flatnonzero(self._autoreset)
        blown = self.sim.step_actions(a)  # clips a in place
        self.steps += 1
        self._reset_envs(restart)

        rewards, terms = self.task.reward(self.sim.state, a, self.setpoints)
        reason = self.task.termination(self.sim.state)
        reason[blown] = "blown up"
        reason[restart] = ""
        terminated = reason != ""
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num_envs, dtype=bool)
        else:
            truncated = (self.steps >= self.max_episode_steps) & ~terminated
        rewards[restart] = 0.0
        truncated[restart] = False
        self._autoreset = terminated | truncated
        obs = self.sim.observe(self.np_random)
        return obs, rewards, terminated.astype(bool), truncated, self._info(terms, reason)

    def _info(self, terms: dict, reason: np.ndarray) -> dict[str, Any]:
        info: dict[str, Any] = {"command": self.sim.act.copy(), "time": self.sim.time.copy(), "termination": reason}
        info.update(terms)
        mask = np.ones(self.num_envs, dtype=bool)
        for key in list(info):
            info["_" + key] = mask
        return info
