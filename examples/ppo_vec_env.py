"""PPO (stable-baselines3) on depth + heading tracking through the native vector env, and its
evaluation return beside a zero-rudder, zero-stern-plane cruise.

    python examples/ppo_vec_env.py --seconds 600 --episodes 10 --out ppo.json

Set-up as ``examples/sb3_depth_heading.py`` (task "depth_heading", dt 0.5 s, 200 steps per
episode, the task errors appended to the observation), but the agent is PPO learning from
``n_envs`` vehicles stepped together by one batched kernel
(:func:`remus_control.sb3_vec_env.make_sb3_vec_env`), under ``VecMonitor`` and the
``VecNormalize`` the file asks for. The hyperparameters come from the rl-zoo-format file
``hyperparams/ppo.yml`` (``--hyperparams``; read by :func:`remus_control.zoo.load_zoo_hyperparams`),
``--num-envs`` overrides its ``n_envs``. The budget is CPU seconds of this process
(``remus_control.rl.clock``), not the file's ``n_timesteps``; the learned policy is then
evaluated deterministically on single ``Remus100-v0`` envs (seeded episodes 1000, 1001, ...)
with the training observation normalisation.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np

import remus_env  # noqa: F401  registers Remus100-v0
from remus_env.wrappers import TaskObservation

ENV_KWARGS: dict[str, Any] = dict(task="depth_heading", dt=0.5, max_episode_steps=200)
HYPERPARAMS = Path(__file__).resolve().parents[1] / "hyperparams" / "ppo.yml"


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
    parser.add_argument("--num-envs", type=int, default=None, help="vehicles (default: the file's n_envs)")
    parser.add_argument("--hyperparams", default=str(HYPERPARAMS), help="rl-zoo-format file (entry Remus100-v0)")
    parser.add_argument("--episodes", type=int, default=5, help="evaluation episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="also write the result JSON here")
    args = parser.parse_args(argv)

    from remus_app.requires import require_or_exit

    torch = require_or_exit("torch", "examples/ppo_vec_env.py")
    require_or_exit("stable_baselines3", "examples/ppo_vec_env.py")
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from remus_control.rl import clock
    from remus_control.sb3_vec_env import make_sb3_vec_env
    from remus_control.zoo import load_zoo_hyperparams

    hp = load_zoo_hyperparams(args.hyperparams, "Remus100-v0")
    num_envs = args.num_envs or hp.n_envs

    class Budget(BaseCallback):
        def _on_training_start(self) -> None:
            self.t0 = clock()

        def _on_step(self) -> bool:
            return clock() - self.t0 < args.seconds

    torch.set_num_threads(1)
    venv: Any = VecMonitor(make_sb3_vec_env("Remus100-v0", num_envs, task_observation=hp.task_observation,
                                            **ENV_KWARGS))
    env = VecNormalize(venv, **hp.normalize) if hp.normalize is not None else venv
    env.seed(args.seed)
    model = PPO(hp.policy, env, seed=args.seed, device="cpu", verbose=0, **hp.algo_kwargs)
    wall = time.perf_counter()
    model.learn(total_timesteps=10**9, callback=Budget())
    wall = time.perf_counter() - wall
    if isinstance(env, VecNormalize):
        env.training = False

    def policy(obs: np.ndarray) -> np.ndarray:
        if isinstance(env, VecNormalize):
            obs = env.normalize_obs(obs[None])[0]
        return model.predict(obs[None], deterministic=True)[0][0]

    cruise = np.array([0.5, 0.0, 0.0], dtype=np.float32)  # 1500 rpm, fins at zero
    learned = evaluate(policy, args.episodes, 1000)
    baseline = evaluate(lambda o: cruise, args.episodes, 1000)
    result = {"timesteps": int(model.num_timesteps), "cpu_seconds": args.seconds, "wall_seconds": wall,
              "num_envs": num_envs, "hyperparams": str(args.hyperparams), "env_kwargs": ENV_KWARGS,
              "ppo_return_mean": learned[0], "ppo_return_std": learned[1], "episodes": args.episodes,
              "zero_rudder_return_mean": baseline[0], "zero_rudder_return_std": baseline[1]}
    print(json.dumps(result, indent=2))
    if args.out:
        from remus_env.files import atomic_write

        atomic_write(Path(args.out), lambda f: f.write(json.dumps(result, indent=2).encode()))
    return result


if __name__ == "__main__":
    main()
