"""Learn depth + heading tracking on Remus100-v0 with SAC (stable-baselines3), and compare the
learned policy's evaluation return with a zero-rudder, zero-stern-plane cruise baseline.

    python examples/sb3_depth_heading.py --timesteps 20000 --out sb3-out
    python examples/sb3_depth_heading.py --seconds 600 --out sb3-out   # a CPU-time budget instead

Set-up: task "depth_heading" (random depth set-point within +/-10 m and heading within
+/-90 deg of the start), control period dt = 0.5 s, 200 steps (100 s) per episode, the
observation extended with the task errors by ``TaskObservation``. 20 000 SAC steps take a few
minutes on 2 CPU cores. With ``--seconds`` the budget is CPU seconds of this process on one
torch thread (:func:`remus_control.rl.train_sac`), the clock ``examples/ppo_vec_env.py`` uses,
so the two can be compared at equal compute.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import gymnasium as gym
import numpy as np

import remus_env  # noqa: F401  registers Remus100-v0
from remus_env.wrappers import TaskObservation

ENV_KWARGS = dict(task="depth_heading", dt=0.5, max_episode_steps=200)


def make_env() -> gym.Env:
    return TaskObservation(gym.make("Remus100-v0", **ENV_KWARGS))


def evaluate(policy, episodes: int, seed: int) -> tuple[float, float, list[float]]:
    """Mean and std of the return over ``episodes`` seeded episodes; final |depth error| list."""
    env = make_env()
    returns, depth_errors = [], []
    for i in range(episodes):
        obs, info = env.reset(seed=seed + i)
        done, total = False, 0.0
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += reward
            done = terminated or truncated
        returns.append(total)
        depth_errors.append(abs(info["depth_error"]))
    return float(np.mean(returns)), float(np.std(returns)), depth_errors


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--timesteps", type=int, default=20000)
    parser.add_argument("--seconds", type=float, default=None,
                        help="train for this many CPU seconds (one torch thread) instead of --timesteps")
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="sb3-out")
    args = parser.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    from remus_app.requires import require_or_exit

    torch = require_or_exit("torch", "examples/sb3_depth_heading.py")
    require_or_exit("stable_baselines3", "examples/sb3_depth_heading.py")
    from stable_baselines3 import SAC

    if args.seconds is not None:
        from remus_control.rl import train_sac

        torch.set_num_threads(1)
        model, timesteps, _ = train_sac(make_env(), args.seed, seconds=args.seconds, label="sac")
    else:
        torch.set_num_threads(2)
        model = SAC("MlpPolicy", make_env(), seed=args.seed, verbose=0, learning_starts=1000)
        model.learn(total_timesteps=args.timesteps, progress_bar=False)
        timesteps = args.timesteps
    model.save(out / "sac_depth_heading")

    cruise = np.array([0.5, 0.0, 0.0], dtype=np.float32)  # 1500 rpm, fins at zero
    learned = evaluate(lambda o: model.predict(o, deterministic=True)[0], args.episodes, 1000)
    baseline = evaluate(lambda o: cruise, args.episodes, 1000)
    result = {
        "timesteps": timesteps,
        "cpu_seconds": args.seconds,
        "env_kwargs": ENV_KWARGS,
        "sac_return_mean": learned[0], "sac_return_std": learned[1],
        "sac_final_abs_depth_error_m": learned[2],
        "zero_rudder_return_mean": baseline[0], "zero_rudder_return_std": baseline[1],
        "zero_rudder_final_abs_depth_error_m": baseline[2],
    }
    (out / "result.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({k: v for k, v in result.items() if "error" not in k}, indent=2))


if __name__ == "__main__":
    main()
