"""SB3 PPO rollout collection through the native-vector-env adapter; prints one JSON object.

What is timed: stable-baselines3 PPO (``MlpPolicy``, ``n_steps`` 64 per env, 1 epoch) run by
``model.learn`` for a few rollouts on ``Remus100-v0`` (task ``depth_heading``, the task errors
appended to the observation, 1000 steps per episode, the env's default dt 0.1 s, the
control period the env's vehicle-steps/s figures refer to; ``native_dt_0.5`` repeats the native
case at dt 0.5 s, the example's control period, where each step integrates 25 RK4 sub-steps
instead of 5) with 64 sub-envs, wrapped in
``VecMonitor``. **Collection** is the time between SB3's ``on_rollout_start`` and
``on_rollout_end`` callbacks (the policy forward passes, the env steps, the autoresets and the
rollout buffer; no gradient step); env steps/s of collection = 64 x 64 / that time, median over
the rollouts after the first (warm-up). ``learn_steps_per_second`` is the whole ``learn``
(collection + training) for reference.

Compared: ``native`` (:func:`remus_control.sb3_vec_env.make_sb3_vec_env`, one batched kernel
call per step) against ``dummy`` (SB3's ``DummyVecEnv`` over 64 ``gym.make("Remus100-v0")``
single envs). ``SubprocVecEnv`` is not measured: it runs one process per env, 64 processes on
a 2-core machine, which is slower than ``DummyVecEnv`` there by construction.

torch runs on one thread (the machine's cores are shared; one thread is also fastest for a
64-row MLP). The target: >= 50 000 env steps/s of collection with 64 native envs.

Run: ``python benchmarks/bench_sb3_vec_env.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from typing import Any

import gymnasium as gym

import remus_env  # noqa: F401  (registers Remus100-v0)

NUM_ENVS = 64
N_STEPS = 64
ENV_KWARGS: dict[str, Any] = dict(task="depth_heading", dt=0.1, max_episode_steps=1000)


def make_native(dt: float = 0.1) -> Any:
    from stable_baselines3.common.vec_env import VecMonitor

    from remus_control.sb3_vec_env import make_sb3_vec_env

    return VecMonitor(make_sb3_vec_env("Remus100-v0", NUM_ENVS, task_observation=True, **{**ENV_KWARGS, "dt": dt}))


def make_dummy() -> Any:
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from remus_env.wrappers import TaskObservation

    return VecMonitor(DummyVecEnv([lambda: TaskObservation(gym.make("Remus100-v0", **ENV_KWARGS))
                                   for _ in range(NUM_ENVS)]))


def measure(make: Any, rollouts: int) -> dict[str, Any]:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    class Timer(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.t0 = 0.0
            self.times: list[float] = []

        def _on_rollout_start(self) -> None:
            self.t0 = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.times.append(time.perf_counter() - self.t0)

        def _on_step(self) -> bool:
            return True

    env = make()
    model = PPO("MlpPolicy", env, n_steps=N_STEPS, batch_size=N_STEPS * NUM_ENVS // 4, n_epochs=1, seed=0,
                device="cpu", verbose=0)
    timer = Timer()
    t0 = time.perf_counter()
    model.learn(total_timesteps=N_STEPS * NUM_ENVS * (rollouts + 1), callback=timer)
    learn_time = time.perf_counter() - t0
    env.close()
    per_rollout = N_STEPS * NUM_ENVS
    rates = [per_rollout / t for t in timer.times[1:]]
    return {"collection_steps_per_second_median": statistics.median(rates), "collection_repeats": rates,
            "learn_steps_per_second": model.num_timesteps / learn_time, "rollouts": len(timer.times)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer rollouts (for smoke tests)")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    rollouts = 3 if args.quick else 8
    native = measure(make_native, rollouts)
    slow_dt = measure(lambda: make_native(0.5), rollouts)
    dummy = measure(make_dummy, 2 if args.quick else 4)
    result = {
        "benchmark": "sb3_vec_env",
        "what": "SB3 PPO rollout collection (on_rollout_start..on_rollout_end), env steps/s",
        "num_envs": NUM_ENVS, "n_steps": N_STEPS, "env_kwargs": ENV_KWARGS, "torch_threads": 1,
        "native": native, "native_dt_0.5": slow_dt, "dummy_vec_env": dummy,
        "subproc_vec_env": "not measured (64 processes on 2 cores)",
        "speedup_native_over_dummy": native["collection_steps_per_second_median"]
        / dummy["collection_steps_per_second_median"],
        "bar": 50000, "meets_bar": native["collection_steps_per_second_median"] >= 50000,
        "python": sys.version.split()[0], "machine": platform.machine(),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
