"""``SurrogateVectorEnv``: N learned-model REMUS 100 vehicles, one batched prediction per step.

Created by ``gym.make_vec("Remus100Surrogate-v0", num_envs=N, model=...)`` (the spec's
``vector_entry_point``) or directly. Same spaces, tasks, rewards, terminations and ``info``
keys as :class:`~surrogates.surrogate_env.SurrogateEnv` per vehicle: the plumbing of
``Remus100VectorEnv`` (:class:`remus_env.vehicle_env.VehicleVectorEnv`) over the machinery of
:func:`surrogates.rollout.rollout` (:class:`~surrogates.surrogate_vehicles.SurrogateBatch`): all
N vehicles go through one model prediction per step; with the same start and actions it
reproduces N single envs (to rounding; Monte Carlo draws differ, they come from one
generator for the whole batch).

- Autoreset: ``AutoresetMode.NEXT_STEP`` (Gymnasium's default): a sub-env that ended is reset on
  the following ``step`` call, whose action it ignores (reward 0, flags False; its ``info``
  reports its start, as at reset).
- Truncation is computed here (``max_episode_steps``, default 200; None disables it).
- ``info`` is a dict of arrays (N, ...) with ``_key`` masks (all True).
- ``reset(options=...)``: as the single env (``"state"`` (12,) or (N, 12), ``"history"`` with
  rows shared or (N, m, .) per vehicle, ``"command"`` (3,) or (N, 3), set-points (one value or
  (N,))), plus ``"reset_mask"`` (N,) bool to reset only some sub-envs.
- Rendering is not implemented (``render_mode`` must be None).
"""

from __future__ import annotations

from typing import Any

from remus_env.vehicle_env import VehicleVectorEnv

from .surrogate_vehicles import SurrogateBatch


class SurrogateVectorEnv(VehicleVectorEnv):
    """A native batch of ``num_envs`` surrogate vehicles (see the module docstring).

    :param num_envs: number of vehicles
    :param max_episode_steps: truncation length in steps (None: never truncate)

    The other arguments are those of :class:`~surrogates.surrogate_env.SurrogateEnv` (``model``,
    ``propagation``, ``particles``, ``task``, ``uncertainty_penalty``, ``max_std``, ``lags``,
    ``dt``, ``params``, ``feedback``, ``device``).
    """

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
        device: "str | None" = None,
    ) -> None:
        batch = SurrogateBatch(model, int(num_envs), propagation, particles, params, uncertainty_penalty, max_std,
                               True, lags, dt, feedback, device=device)
        super().__init__(batch, task, max_episode_steps, render_mode)
        self.batch = batch
        self.model = batch.model
        self.propagation = propagation
