"""PPO (stable-baselines3) on depth + heading tracking through the native vector env, and its
evaluation return beside a zero-rudder, zero-stern-plane cruise.

    python examples/ppo_vec_env.py --seconds 120 --num-envs 32

Set-up as ``examples/sb3_depth_heading.py`` (task "depth_heading", dt 0.5 s, 200 steps per
episode, the task errors appended to the observation), but the agent is PPO learning from
``--num-envs`` vehicles stepped together by one batched kernel
(:func:`remus_control.sb3_vec_env.make_sb3_vec_env`), under ``VecNormalize`` (observations and
rewards) and ``VecMonitor``. The budget is CPU seconds of this process (``remus_control.rl.clock``);
the learned policy is then evaluated deterministically on single ``Remus100-v0`` envs (seeded
episodes 1000, 1001, ...) with the training observation normalisation.
"""

from __future__ import annotations

import argparse
import json
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np

import remus_env  # noqa: F401  registers Remus100-v0
from remus_env.wrappers import TaskObservation

ENV_KWARGS: dict[str, Any] = dict(task="depth_heading", dt=0.5, max_episode_steps=200)


def evaluate(policy: Callable[[np.ndarray], np.ndarray], episodes: int, seed: int) -> tuple[float, float]:
    """Mean and std of the return of ``policy`` over ``episodes`` seeded single-env episodes."""
    env = TaskObservation(gym.make("Remus100-v0", **ENV_KWARGS))
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done, total = False, 0.0
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns)), float(np.std(returns))


def main(argv: "Sequence[str] | None" = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="training budget, CPU seconds")
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--episodes", type=int, default=5, help="evaluation episodes")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from remus_app.requires import require_or_exit

    torch = require_or_exit("torch", "examples/ppo_vec_env.py")
    require_or_exit("stable_baselines3", "examples/ppo_vec_env.py")
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from remus_control.rl import clock
    from remus_control.sb3_vec_env import make_sb3_vec_env

    class Budget(BaseCallback):
        def _on_training_start(self) -> None:
            self.t0 = clock()

        def _on_step(self) -> bool:
            return clock() - self.t0 < args.seconds

    torch.set_num_threads(1)
    env = VecNormalize(VecMonitor(make_sb3_vec_env("Remus100-v0", args.num_envs, task_observation=True,
                                                   **ENV_KWARGS)))
    env.seed(args.seed)
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=512, n_epochs=5, gamma=0.98, seed=args.seed,
                device="cpu", verbose=0)
    model.learn(total_timesteps=10**9, callback=Budget())
    env.training = False

    def policy(obs: np.ndarray) -> np.ndarray:
        return model.predict(env.normalize_obs(obs[None]), deterministic=True)[0][0]

    cruise = np.array([0.5, 0.0, 0.0], dtype=np.float32)  # 1500 rpm, fins at zero
    learned = evaluate(policy, args.episodes, 1000)
    baseline = evaluate(lambda o: cruise, args.episodes, 1000)
    result = {"timesteps": int(model.num_timesteps), "cpu_seconds": args.seconds, "num_envs": args.num_envs,
              "env_kwargs": ENV_KWARGS, "ppo_return_mean": learned[0], "ppo_return_std": learned[1],
              "zero_rudder_return_mean": baseline[0], "zero_rudder_return_std": baseline[1]}
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
