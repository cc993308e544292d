"""rl-baselines3-zoo hyperparameter files read for the native vector env: :func:`load_zoo_hyperparams`.

The files in ``hyperparams/`` follow rl-zoo's format (``rl_zoo3/hyperparams/<algo>.yml``): one
mapping per env id, whose keys are the algorithm's constructor arguments plus the few that
rl-zoo takes out first (``n_envs``, ``n_timesteps``, ``policy``, ``normalize``, ``env_wrapper``,
``vec_env_wrapper``, ``frame_stack``, ``callback``). rl-zoo itself can train from the same file
(``python -m rl_zoo3.train --algo ppo --env Remus100-v0 --gym-packages remus_env --conf-file
hyperparams/ppo.yml``), but through its ``DummyVecEnv`` of single envs; this module reads it so
that the examples build the agent on :func:`remus_control.sb3_vec_env.make_sb3_vec_env`
instead, with rl-zoo's meaning of every key:

- ``normalize``: ``true`` wraps the env in ``VecNormalize`` with its defaults; a mapping gives
  its keyword arguments. As in rl-zoo, ``gamma`` (when the file sets it) is also
  ``VecNormalize``'s discount.
- ``learning_rate`` / ``clip_range`` / ``clip_range_vf``: a number is a constant, ``"lin_X"``
  the linear schedule from X to 0 over the training (rl-zoo's ``linear_schedule``).
- ``train_freq`` given as a list becomes a tuple.
- ``env_wrapper``: the native vector env applies one wrapper,
  ``remus_env.wrappers.TaskObservation`` (the task's error features appended to the
  observation, ``make_sb3_vec_env(task_observation=True)``); any other wrapper is refused with
  an error that says so.

Decisions where the format leaves room: rl-zoo ``eval``-uates string values of
``policy_kwargs``, ``normalize`` and the like; this reader evaluates nothing (a string there is
an error asking for a YAML mapping instead), so a hyperparameter file cannot run code. Keys
for callbacks, frame stacking and ``vec_env_wrapper`` are refused rather than ignored. The env's
own arguments are not in the format (rl-zoo takes them on its command line, ``--env-kwargs``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, Callable

from remus_env.limits import load_yaml

__all__ = ["ZooHyperparams", "load_zoo_hyperparams", "linear_schedule"]

#: the wrapper the native vector env can apply (as ``make_sb3_vec_env(task_observation=True)``)
TASK_OBSERVATION = "remus_env.wrappers.TaskObservation"
_SCHEDULED = ("learning_rate", "clip_range", "clip_range_vf")
_REFUSED = ("vec_env_wrapper", "frame_stack", "callback")


@dataclasses.dataclass(frozen=True)
class ZooHyperparams:
    """One env id's entry of an rl-zoo hyperparameter file, split as rl-zoo splits it.

    :param env_id: the entry's env id
    :param n_envs: number of envs (vehicles) to train on
    :param n_timesteps: the file's training length [env steps]
    :param policy: the policy name (``"MlpPolicy"``)
    :param normalize: ``VecNormalize`` keyword arguments, or None for no normalisation
    :param task_observation: whether the task's error features are appended to the observation
    :param algo_kwargs: the algorithm's remaining constructor arguments (schedules resolved)
    """

    env_id: str
    n_envs: int
    n_timesteps: int
    policy: str
    normalize: "dict[str, Any] | None"
    task_observation: bool
    algo_kwargs: dict[str, Any]


def linear_schedule(initial_value: float) -> Callable[[float], float]:
    """rl-zoo's linear schedule: ``progress_remaining`` (1 -> 0 over the training) times the value.

    :param initial_value: the value at the start of the training
    """

    def schedule(progress_remaining: float) -> float:
        return progress_remaining * initial_value

    return schedule


def _schedule(path: Path, key: str, value: Any) -> Any:
    if isinstance(value, str):
        kind, _, number = value.partition("_")
        try:
            initial = float(number)
        except ValueError:
            initial = None
        if kind != "lin" or initial is None or not math.isfinite(initial):
            raise ValueError(f"{path}: {key}: {value!r} is not a finite number or a linear schedule 'lin_<value>'")
        return linear_schedule(initial)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{path}: {key}: {value!r} is not a finite number or a linear schedule 'lin_<value>'")
    return value


def _positive_int(path: Path, key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value) or value < 1:
        raise ValueError(f"{path}: {key} must be a positive integer, got {value!r}")
    return int(value)


def load_zoo_hyperparams(path: "str | os.PathLike[str]", env_id: str) -> ZooHyperparams:
    """Read ``env_id``'s entry of the rl-zoo hyperparameter file ``path``.

    :param path: a YAML file in rl-zoo's format (``hyperparams/ppo.yml``)
    :param env_id: the entry to read (``"Remus100-v0"``)
    :returns: the entry, split into the env's settings and the algorithm's arguments
    :raises FileNotFoundError: no such file
    :raises ValueError: the file cannot be read (a directory) or is not UTF-8 YAML, holds a
        non-finite number (``.inf``, ``.nan``) or an integer beyond int64, has no entry ``env_id``,
        or a key's value cannot be used (each message names the file and the key)
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such hyperparameter file") from None
    except OSError as e:  # a directory, no permission
        raise ValueError(f"{path}: cannot read the hyperparameter file ({e.strerror or e})") from None
    doc = load_yaml(raw, str(path))  # UTF-8, safe loader, every number finite and within int64, bounded nesting
    if not isinstance(doc, dict) or env_id not in doc:
        known = ", ".join(map(str, doc)) if isinstance(doc, dict) else "none"
        raise ValueError(f"{path}: no entry for {env_id!r} (entries: {known})")
    entry = doc[env_id]
    if not isinstance(entry, dict):
        raise ValueError(f"{path}: {env_id}: the entry must be a mapping of hyperparameters")
    kwargs = dict(entry)
    for key in _REFUSED:
        if key in kwargs:
            raise ValueError(f"{path}: {env_id}: {key!r} is not supported with the native vector env")
    n_envs = _positive_int(path, "n_envs", kwargs.pop("n_envs", 1))
    n_timesteps = _positive_int(path, "n_timesteps", kwargs.pop("n_timesteps", None))
    policy = kwargs.pop("policy", "MlpPolicy")
    if not isinstance(policy, str):
        raise ValueError(f"{path}: policy must be a policy name, got {policy!r}")
    normalize = kwargs.pop("normalize", False)
    if isinstance(normalize, str):
        raise ValueError(f"{path}: normalize: write the VecNormalize arguments as a YAML mapping, "
                         f"not the Python string {normalize!r} (this reader evaluates no code)")
    norm: "dict[str, Any] | None"
    if normalize is True:
        norm = {}
    elif normalize is False or normalize is None:
        norm = None
    elif isinstance(normalize, dict):
        norm = dict(normalize)
    else:
        raise ValueError(f"{path}: normalize must be true, false or a mapping, got {normalize!r}")
    if norm is not None and "gamma" in kwargs:
        norm["gamma"] = kwargs["gamma"]
    wrapper = kwargs.pop("env_wrapper", None)
    if wrapper not in (None, TASK_OBSERVATION):
        raise ValueError(f"{path}: env_wrapper {wrapper!r}: the native vector env applies only {TASK_OBSERVATION} "
                         "(use rl-zoo's own DummyVecEnv for other wrappers)")
    for key in _SCHEDULED:
        if key in kwargs:
            kwargs[key] = _schedule(path, key, kwargs[key])
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    for key in ("policy_kwargs", "replay_buffer_kwargs"):
        if isinstance(kwargs.get(key), str):
            raise ValueError(f"{path}: {key}: write it as a YAML mapping, not the Python string {kwargs[key]!r} "
                             "(this reader evaluates no code)")
    return ZooHyperparams(env_id=env_id, n_envs=n_envs, n_timesteps=n_timesteps, policy=policy, normalize=norm,
                          task_observation=wrapper == TASK_OBSERVATION, algo_kwargs=kwargs)
