"""The native vector envs as a stable-baselines3 ``VecEnv``: :class:`NativeVecEnv`, :func:`make_sb3_vec_env`.

SB3 does not take a Gymnasium ``VectorEnv``; this adapter gives it ``Remus100VectorEnv``
(``Remus100-v0``'s vector entry point) or ``SurrogateVectorEnv`` (``Remus100Surrogate-v0``'s)
with SB3's semantics, so that one batched kernel call steps all N vehicles and every
``VecEnvWrapper`` (``VecNormalize``, ``VecMonitor``, ``VecFrameStack``...) works on top.

Behaviour (decisions):

- **Same-step autoreset** (SB3's, not Gymnasium's ``NEXT_STEP``): in ``step_wait`` the sub-envs
  whose episode ended (``terminated | truncated``) are reset at once through the vector env's
  ``reset(options={"reset_mask": done})``; their row of the returned observation is their first
  observation of the new episode, ``infos[i]["terminal_observation"]`` the last one of the old
  and ``infos[i]["TimeLimit.truncated"]`` is ``truncated and not terminated``, exactly as
  ``DummyVecEnv`` does over single envs. The rows that did not end keep the step's observation
  (the reset re-observes all vehicles; only the reset rows are taken from it). The vector env's
  pending NEXT_STEP autoreset is cleared by that partial reset, so no action is ever ignored.
- **Seeds and options**: ``seed(s)`` (SB3's: seeds s, s+1, ...) seeds the one generator of the
  vector env with the first of them at the next ``reset()``; the sub-envs draw from that one
  generator, so they do not reproduce single envs seeded s+i where the start is random (set
  ``reset_noise_scale=0`` and fixed set-points for that). ``set_options`` options are used at the
  next ``reset()`` only, as in ``DummyVecEnv`` (the autoresets in ``step_wait`` use none): one
  dict for all, or per-env dicts, stacked key by key into (N, ...) arrays.
- **infos**: the vector env's dict of (N, ...) arrays becomes N dicts of rows (the ``_key``
  masks dropped; a 1-D numeric key gives Python scalars, as a single env's ``info`` does, and
  a wider key numpy rows); ``reset_infos`` holds those of the last reset of each sub-env.
- ``task_observation=True`` appends the task's error features to the observation, as
  :class:`remus_env.wrappers.TaskObservation` does for a single env (also to
  ``terminal_observation``, computed before the reset).
- Rewards are float32 and dones bool, as ``DummyVecEnv`` returns them.
- ``get_attr`` / ``set_attr`` / ``env_method`` act on the one vector env, which holds every
  sub-env: ``get_attr`` returns its attribute once per index asked for; ``set_attr`` and
  ``env_method`` are only meaningful for all sub-envs at once (``indices`` None or all of them:
  ``env_method`` then returns the method's one result once per sub-env); for a subset they raise
  ``NotImplementedError`` saying so. ``env_is_wrapped`` is False (the vector env has no
  Gymnasium wrappers). ``render`` returns None (the vector envs do not render); ``close`` closes
  the vector env.

stable-baselines3 (and so torch) is imported by this module; ``import remus_control`` does not
import it.
"""

from __future__ import annotations

from typing import Any, Iterable, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

__all__ = ["NativeVecEnv", "make_sb3_vec_env"]


def _split_infos(info: dict[str, Any], num: int, rows: "Sequence[int] | None" = None) -> list[dict[str, Any]]:
    """A vector env's dict of (N, ...) arrays -> one dict of rows per sub-env (``_key`` masks
    dropped); only sub-envs ``rows`` (default all), in that order. 1-D numeric columns become
    Python scalars (``tolist``, the fast path), others numpy rows."""
    keys = [k for k in info if not k.startswith("_")]
    picked = range(num) if rows is None else rows
    columns = []
    for k in keys:
        value = info[k]
        if not np.ndim(value):
            columns.append([value] * len(picked))
            continue
        value = np.asarray(value) if rows is None else np.asarray(value)[np.asarray(rows, dtype=np.intp)]
        columns.append(value.tolist() if value.ndim == 1 and value.dtype.kind in "biuf" else list(value))
    return [dict(zip(keys, row)) for row in zip(*columns)] if keys else [{} for _ in picked]


def _merge_options(options: Sequence[dict[str, Any]]) -> "dict[str, Any] | None":
    """SB3's per-env option dicts -> one options dict of the vector env (None: no options)."""
    if not any(options):
        return None
    keys = set().union(*options)
    missing = sorted(k for k in keys if not all(k in o for o in options))
    if missing:
        raise ValueError(f"set_options: per-env options must all have the same keys; {missing} "
                         f"missing for some sub-envs")
    first = options[0]
    if all(all(np.array_equal(np.asarray(o[k]), np.asarray(first[k])) for k in keys) for o in options[1:]):
        return dict(first)
    return {k: np.stack([np.asarray(o[k]) for o in options]) for k in sorted(keys)}


class NativeVecEnv(VecEnv):
    """A native Gymnasium vector env (``Remus100VectorEnv``, ``SurrogateVectorEnv``) as an SB3
    ``VecEnv`` with same-step autoreset (see the module docstring).

    :param venv: the vector env (its ``reset`` must take ``options={"reset_mask": ...}``)
    :param task_observation: append the task's error features (``venv.task_features()``) to the
        observation
    """

    def __init__(self, venv: gym.vector.VectorEnv, task_observation: bool = False) -> None:
        if not hasattr(venv, "single_observation_space"):
            raise TypeError(f"NativeVecEnv needs a gymnasium VectorEnv, got {type(venv).__name__}")
        self.venv = venv
        self.task_observation = bool(task_observation)
        num = int(venv.num_envs)
        obs_space = venv.single_observation_space
        if self.task_observation:
            if not hasattr(venv, "task_features"):
                raise TypeError(f"task_observation=True needs a vector env with task_features(); "
                                f"{type(venv).__name__} has none")
            k = int(np.asarray(venv.task_features()).shape[-1])
            n = int(np.prod(obs_space.shape or (0,))) + k
            bound = float(np.finfo(np.float32).max)
            obs_space = spaces.Box(-bound, bound, (n,), np.float32)
        self._actions: "np.ndarray | None" = None
        super().__init__(num, obs_space, venv.single_action_space)

    # -- the VecEnv API ---------------------------------------------------------------------
    def reset(self) -> VecEnvObs:
        """Reset every sub-env with the seed and options set since the last reset."""
        seed = self._seeds[0]
        obs, info = self.venv.reset(seed=seed, options=_merge_options(self._options))
        self.reset_infos = _split_infos(info, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return self._observe(obs)

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions (N, 3) for :meth:`step_wait`."""
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Step all sub-envs, reset those that ended in the same call (see the module docstring)."""
        if self._actions is None:
            raise RuntimeError("NativeVecEnv.step_wait called without step_async")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, info = self.venv.step(actions)
        obs = self._observe(obs)
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        dones = terminated | truncated
        infos = _split_infos(info, self.num_envs)
        time_limit = truncated & ~terminated
        for i, item in enumerate(infos):
            item["TimeLimit.truncated"] = bool(time_limit[i])
        if dones.any():
            rows = [int(i) for i in np.flatnonzero(dones)]
            for i in rows:
                infos[i]["terminal_observation"] = obs[i].copy()
            new_obs, new_info = self.venv.reset(options={"reset_mask": dones})
            new_obs = self._observe(new_obs)
            obs[rows] = new_obs[rows]
            for i, item in zip(rows, _split_infos(new_info, self.num_envs, rows)):
                self.reset_infos[i] = item
        return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    def close(self) -> None:
        """Close the vector env."""
        self.venv.close()

    def render(self, mode: "str | None" = None) -> None:
        """The vector envs do not render: None (render a single env instead)."""
        return None

    def get_images(self) -> Sequence[None]:
        """No images (the vector envs do not render)."""
        return [None] * self.num_envs

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The vector env's attribute ``attr_name``, once per index asked for."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set the vector env's attribute (only for all sub-envs at once)."""
        self._require_all(indices, "set_attr")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call the vector env's method once (only for all sub-envs at once); its result once per sub-env."""
        self._require_all(indices, "env_method")
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in range(self.num_envs)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """False for every index: the vector env has no Gymnasium wrappers."""
        return [False for _ in self._get_indices(indices)]

    # -- helpers ----------------------------------------------------------------------------
    def _observe(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if self.task_observation:
            features = np.asarray(self.venv.task_features(), dtype=np.float32)  # type: ignore[attr-defined]
            return np.concatenate([obs, features], axis=1)
        return obs.copy()

    def _require_all(self, indices: VecEnvIndices, what: str) -> None:
        asked: Iterable[int] = self._get_indices(indices)
        if sorted(int(i) for i in asked) != list(range(self.num_envs)):
            raise NotImplementedError(f"NativeVecEnv.{what}: the {self.num_envs} sub-envs are one native vector "
                                      f"env; {what} acts on all of them (indices=None), not on indices {indices!r}")


def make_sb3_vec_env(env_id: str, num_envs: int, task_observation: bool = False, **kwargs: Any) -> NativeVecEnv:
    """``gym.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point", **kwargs)`` as an SB3 ``VecEnv``.

    :param env_id: ``"Remus100-v0"`` or ``"Remus100Surrogate-v0"`` (any id with a vector entry point
        whose env takes ``reset_mask``)
    :param num_envs: number of sub-envs (vehicles)
    :param task_observation: append the task's error features to the observation
    :param kwargs: the env's keyword arguments (``task``, ``dt``, ``max_episode_steps``, ``model``...)
    :raises ValueError: ``num_envs`` is not a positive integer
    """
    if int(num_envs) != num_envs or int(num_envs) < 1:
        raise ValueError(f"make_sb3_vec_env: num_envs must be a positive integer, got {num_envs!r}")
    if env_id.startswith("Remus100Surrogate"):
        import surrogates  # noqa: F401  (registers the surrogate env)
    else:
        import remus_env  # noqa: F401  (registers Remus100-v0)
    venv = gym.make_vec(env_id, num_envs=int(num_envs), vectorization_mode="vector_entry_point", **kwargs)
    return NativeVecEnv(venv, task_observation=task_observation)
