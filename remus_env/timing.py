"""Wall-time measurement for the benchmarks and studies: one definition of "the time it takes"
(:func:`median_time`) and of the env's stepping rates (:func:`single_env_rates`,
:func:`vector_env_steps_per_second`, at a fixed cruise action)."""

from __future__ import annotations

import statistics
import time
from typing import Callable

import gymnasium as gym
import numpy as np

#: the fixed action of the rate measurements: half thrust, fins centred
CRUISE_ACTION = np.array([0.5, 0.0, 0.0], dtype=np.float32)


def median_time(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    """Median wall time [s] of ``repeats`` calls of ``fn`` after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def single_env_rates(n_steps: int, repeats: int, task: str = "free") -> tuple[gym.Env, list[float]]:
    """Steps/s of one ``Remus100-v0`` of ``task`` at cruise, ``repeats`` times (and the env)."""
    env = gym.make("Remus100-v0", task=task)
    env.reset(seed=0)
    for _ in range(200):  # warm-up (JIT already cached after the first run)
        env.step(CRUISE_ACTION)
    rates = []
    for _ in range(repeats):
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(n_steps):
            _, _, terminated, truncated, _ = env.step(CRUISE_ACTION)
            if terminated or truncated:
                env.reset()
        rates.append(n_steps / (time.perf_counter() - t0))
    return env, rates


def vector_env_steps_per_second(num_envs: int, seconds: float, repeats: int, task: str = "free") -> dict:
    """Vehicle-steps/s of the native vector env of ``num_envs`` vehicles at cruise: the median
    of ``repeats`` runs of about ``seconds`` each (the package registers the env on import)."""
    env = gym.make_vec("Remus100-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", task=task)
    env.reset(seed=0)
    actions = np.tile(CRUISE_ACTION, (num_envs, 1))
    env.step(actions)
    t0 = time.perf_counter()
    n = 0
    while time.perf_counter() - t0 < 0.3:
        env.step(actions)
        n += 1
    per_call = (time.perf_counter() - t0) / n
    calls = max(3, int(seconds / per_call))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            env.step(actions)
        rates.append(num_envs * calls / (time.perf_counter() - t0))
    return {"num_envs": num_envs, "vehicle_steps_per_second_median": statistics.median(rates), "repeats": rates}
