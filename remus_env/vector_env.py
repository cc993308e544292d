"""``Remus100VectorEnv``: N REMUS 100 vehicles stepped by one batched RK4 kernel.

Created by ``gym.make_vec("Remus100-v0", num_envs=N, vectorization_mode="vector_entry_point")``
(or directly). Same spaces, tasks, rewards and ``info`` keys as :class:`~remus_env.env.Remus100Env`
per vehicle; with the same start states and actions it reproduces N single envs.

The plumbing is :class:`remus_env.vehicle_env.VehicleVectorEnv`'s (the one the surrogate vector
env shares), over :class:`~remus_env.env.PhysicsVehicles`:

- Autoreset: ``AutoresetMode.NEXT_STEP`` (Gymnasium's default): a sub-env that ended is reset on
  the following ``step`` call, whose action it ignores (reward 0, flags False).
- Truncation is computed here (``max_episode_steps``, default 1000; ``None`` disables it),
  because ``TimeLimit`` cannot wrap a vector env.
- ``info`` is a dict of arrays of shape (N, ...) with ``_key`` masks (all True): ``command``
  (N, 3), ``time`` (N,), ``termination`` (N,) object array of str, and the task's keys.
- ``reset(options=...)``: ``"state"`` (12,) or (N, 12), ``"command"`` (3,) or (N, 3), the task's
  set-points (one value or (N,)), and ``"reset_mask"`` (N,) bool to reset only some sub-envs.
- Domain randomisation: :meth:`set_params` (one parameter set per vehicle) and
  :meth:`set_current` (a constant current per vehicle).
- A Gauss-Markov current (``current={"model": "gauss_markov", ...}``, :mod:`remus_env.currents`)
  gives each vehicle its own realisation, seeded at each start by ``reset(options=
  {"current_seed": (N,) integers})`` or drawn from the env's generator; ``info["current"]``
  (N, 3) is the NED current of each vehicle.
- Rendering is not implemented for the vector env (``render_mode`` must be None); render a
  single env instead.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .env import PhysicsVehicles
from .vehicle_env import VehicleVectorEnv


class Remus100VectorEnv(VehicleVectorEnv):
    """A native batch of ``num_envs`` REMUS 100 vehicles (see the module docstring).

    :param num_envs: number of vehicles
    :param max_episode_steps: truncation length in steps (None: never truncate)

    The other arguments are those of :class:`~remus_env.env.Remus100Env` (``dt``,
    ``integration_step``, ``params``, ``task``, ``current``, ``sensor_noise``, ``actuator_lag``,
    ``reset_noise_scale``).
    """

    def __init__(
        self,
        num_envs: int = 1,
        dt: float = 0.1,
        integration_step: float = 0.02,
        params: Any = None,
        task: str = "free",
        current: Any = None,
        sensor_noise: Any = None,
        actuator_lag: Any = None,
        reset_noise_scale: float = 0.0,
        max_episode_steps: "int | None" = 1000,
        render_mode: "str | None" = None,
    ) -> None:
        vehicles = PhysicsVehicles(int(num_envs), dt, integration_step, params, current, sensor_noise, actuator_lag,
                                   reset_noise_scale)
        super().__init__(vehicles, task, max_episode_steps, render_mode)
        self.physics = vehicles
        self.sim = vehicles.sim

    @property
    def reset_noise_scale(self) -> float:
        """Scale of the seeded start-state perturbation."""
        return self.physics.reset_noise_scale

    def set_params(self, params_list: Sequence[Any], index: "np.ndarray | None" = None) -> None:
        """One parameter set per vehicle: vehicle i uses ``params_list[index[i]]``."""
        self.sim.set_params(params_list, index)

    def set_current(self, current: Any) -> None:
        """NED current [m/s]: 3 values, or (N, 3) for one current per vehicle."""
        self.sim.set_current(current)
