"""SB3 trained on the learned surrogate, evaluated on the real Remus100-v0, against SB3 trained on
Remus100-v0 with the same budget.

    python examples/sb3_surrogate.py --out sb3-surrogate-out                 # trains a small MOGP first
    python examples/sb3_surrogate.py --model models/mogp --timesteps 20000 --algo sac

Both agents learn the depth-heading task (random depth set-point within +/-10 m and heading
within +/-90 deg of the start, the observation extended with the task errors by
``remus_env.wrappers.TaskObservation``) with the same algorithm, seed and number of env steps:

- **surrogate**: on ``Remus100Surrogate-v0`` (naive propagation; ``--uncertainty-penalty``
  lambda and ``--max-std`` keep the agent where the model knows, MOPO-style);
- **real**: on ``Remus100-v0`` with ``dt`` = the model's sample time (1.5 s), so that an action
  means the same thing on both.

Both are evaluated on the real ``Remus100-v0`` over ``--episodes`` seeded episodes (the same
set-points for both), with the cruise policy (1500 rpm, fins at zero) as a baseline. Writes
``OUT/sb3_surrogate.json`` and ``OUT/sb3_surrogate.png`` (evaluation returns, and one episode's
depth and heading error for each policy). The default model is an exact MOGP on a closed-loop
manoeuvring record at 1.5 s (:func:`collect_manoeuvres`, trained once into ``OUT/model``; pass
``--model DIR`` to reuse one).

Result of the defaults (SAC, 5000 env steps each, 80-step episodes, penalty 0.5; evaluated on
10 seeded episodes of ``Remus100-v0``; 2-core machine: 103 s of training on the surrogate,
75 s on the real env): return 21.5 +/- 15.3 (SAC on the surrogate) vs 52.3 +/- 4.0 (SAC on
the real env) vs 1.8 (cruise: the unstable vehicle pitches out of the envelope within
seconds). Both agents learn to keep the vehicle inside the envelope, the real-env one for the
whole episode, the surrogate-trained one in some episodes only; neither tracks the set-points
yet at this budget (median final depth error 8.6 m and 5.4 m). The budget is a smoke-sized
default; the RL-Zoo budget for tasks of this size is 2e4-1e5 steps (``--timesteps``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import remus_env  # noqa: F401  registers Remus100-v0
import surrogates  # noqa: F401  registers Remus100Surrogate-v0
from remus_env.files import atomic_write
from remus_env.simulator import default_state
from remus_env.wrappers import TaskObservation


def log(msg: str) -> None:
    print(f"[sb3_surrogate {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def collect_manoeuvres(seconds: float, seed: int, sample_time: float = 1.5, fin_noise_deg: float = 3.0):
    """A closed-loop identification record for control: the depth-heading autopilot of
    ``remus_env.collect`` tracks random depth (+/-6 m) and heading (+/-40 deg) set-points changed
    every 60 s, with random fin perturbations (uniform +/-``fin_noise_deg``, new every sample:
    the fast fin changes a planner makes) and propeller levels (1300-1800 rpm) on top; every
    command is held over one sample interval (as the planner will hold it)."""
    from remus_env.collect import DepthHeadingAutopilot
    from remus_env.dataset import Dataset

    rng = np.random.default_rng(seed)
    env = gym.make("Remus100-v0", dt=sample_time, max_episode_steps=-1)
    env.reset(options={"state": default_state(env.unwrapped.params, depth=30.0)})
    pilot, integral = DepthHeadingAutopilot(), np.zeros(1)
    ref, rpm = np.array([[30.0, 0.0]]), 1500.0
    t, states, commands = [], [], []
    for k in range(int(round(seconds / sample_time))):
        if k % int(round(60.0 / sample_time)) == 0:
            ref = np.array([[30.0 + rng.uniform(-6, 6), rng.uniform(-0.7, 0.7)]])
        if k % int(round(30.0 / sample_time)) == 0:
            rpm = rng.uniform(1300, 1800)
        s = env.unwrapped.state
        fins = pilot.command(s[None], ref, integral, sample_time)[0] + rng.uniform(-1, 1, 2) * np.radians(fin_noise_deg)
        action = env.unwrapped.physical_to_action([rpm, fins[0], fins[1]])
        t.append(k * sample_time)
        states.append(s)
        commands.append(env.unwrapped.action_to_physical(action))
        env.step(action)
    meta = {"name": "closed_loop_manoeuvres", "sample_time": sample_time, "seed": seed, "mode": "closed",
            "controller": pilot.to_dict()}
    return Dataset(np.array(t), np.array(commands), np.array(states), meta)


def default_model(out: Path, record_seconds: float, seed: int) -> Path:
    """Train (once) an exact MOGP on :func:`collect_manoeuvres`; returns its directory."""
    path = out / "model"
    if (path / "model.json").exists():
        return path
    from surrogates.mogp import MOGP, MOGPConfig

    ds = collect_manoeuvres(record_seconds, seed)
    t0 = time.perf_counter()
    MOGP(MOGPConfig(restarts=1)).fit([ds]).save(path)
    log(f"trained an exact MOGP on {len(ds)} closed-loop samples in {time.perf_counter() - t0:.0f} s -> {path}")
    return path


def make_real(dt: float, steps: int) -> gym.Env:
    return TaskObservation(gym.make("Remus100-v0", dt=dt, task="depth_heading", max_episode_steps=steps))


def make_surrogate(model: str, steps: int, penalty: float, max_std: "float | None") -> gym.Env:
    return TaskObservation(gym.make("Remus100Surrogate-v0", model=model, task="depth_heading", max_episode_steps=steps,
                                    uncertainty_penalty=penalty, max_std=max_std))


def evaluate(policy, env: gym.Env, episodes: int, seed: int) -> dict:
    """Returns and final errors of ``policy`` over seeded episodes, and the first episode's errors."""
    returns, depth, heading, trace = [], [], [], None
    for i in range(episodes):
        obs, info = env.reset(seed=seed + i)
        done, total, errs = False, 0.0, [(info["depth_error"], info["heading_error"])]
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += reward
            errs.append((info["depth_error"], info["heading_error"]))
            done = terminated or truncated
        returns.append(total)
        depth.append(abs(info["depth_error"]))
        heading.append(float(np.degrees(abs(info["heading_error"]))))
        if trace is None:
            trace = np.array(errs)
    return {"return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)), "returns": returns,
            "final_abs_depth_error_m": depth, "final_abs_heading_error_deg": heading,
            "median_final_abs_depth_error_m": float(np.median(depth)), "trace": trace}


def plot(results: dict, dt: float, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from remus_env.files import save_figure

    fig = Figure(figsize=(11, 7))
    FigureCanvasAgg(fig)
    ax = fig.subplots(2, 2)
    names = list(results)
    ax[0, 0].boxplot([results[n]["returns"] for n in names])
    ax[0, 0].set_xticks(range(1, len(names) + 1), names)
    ax[0, 0].set(ylabel="return on Remus100-v0", title="evaluation on the real env")
    ax[0, 1].boxplot([results[n]["final_abs_depth_error_m"] for n in names])
    ax[0, 1].set_xticks(range(1, len(names) + 1), names)
    ax[0, 1].set(ylabel="final |depth error| [m]")
    for n in names:
        tr = results[n]["trace"]
        t = np.arange(len(tr)) * dt
        ax[1, 0].plot(t, tr[:, 0], label=n)
        ax[1, 1].plot(t, np.degrees(tr[:, 1]), label=n)
    ax[1, 0].set(xlabel="t [s]", ylabel="depth error [m]", title="first evaluation episode")
    ax[1, 1].set(xlabel="t [s]", ylabel="heading error [deg]")
    for a in ax[1]:
        a.axhline(0.0, color="k", lw=0.8, ls=":")
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: "list[str] | None" = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=None, help="saved model directory (default: train one under OUT/model)")
    parser.add_argument("--out", default="sb3-surrogate-out")
    parser.add_argument("--algo", choices=("sac", "ppo"), default="sac")
    parser.add_argument("--timesteps", type=int, default=5000, help="env steps per agent (same budget for both)")
    parser.add_argument("--episode-steps", type=int, default=80, help="steps per episode (120 s at dt = 1.5 s)")
    parser.add_argument("--uncertainty-penalty", type=float, default=0.5)
    parser.add_argument("--max-std", type=float, default=None)
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes")
    parser.add_argument("--record-seconds", type=float, default=800.0, help="training record of the default model [s]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)

    from remus_app.requires import require_or_exit

    torch = require_or_exit("torch", "examples/sb3_surrogate.py")
    require_or_exit("stable_baselines3", "examples/sb3_surrogate.py")
    from stable_baselines3 import PPO, SAC

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.model is None:
        args.model = default_model(out, args.record_seconds, args.seed)
    model_dir = str(args.model)
    probe = gym.make("Remus100Surrogate-v0", model=model_dir)
    dt = probe.unwrapped.dt
    Algo = SAC if args.algo == "sac" else PPO
    kwargs = {"learning_starts": min(500, args.timesteps // 4)} if args.algo == "sac" else {"n_steps": 512}
    envs = {"surrogate": make_surrogate(model_dir, args.episode_steps, args.uncertainty_penalty, args.max_std),
            "real": make_real(dt, args.episode_steps)}
    agents, train_seconds = {}, {}
    for name, env in envs.items():
        t0 = time.perf_counter()
        agent = Algo("MlpPolicy", env, seed=args.seed, verbose=0, **kwargs)
        agent.learn(total_timesteps=args.timesteps)
        agent.save(out / f"{args.algo}_{name}")
        agents[name], train_seconds[name] = agent, time.perf_counter() - t0
        log(f"trained {args.algo} on {name} env: {args.timesteps} steps in {train_seconds[name]:.0f} s")
    evaluation_env = make_real(dt, args.episode_steps)
    cruise = np.array([0.5, 0.0, 0.0], dtype=np.float32)
    policies = {f"{args.algo}_surrogate": lambda o: agents["surrogate"].predict(o, deterministic=True)[0],
                f"{args.algo}_real": lambda o: agents["real"].predict(o, deterministic=True)[0],
                "cruise": lambda o: cruise}
    results = {name: evaluate(policy, evaluation_env, args.episodes, 1000) for name, policy in policies.items()}
    plot(results, dt, out / "sb3_surrogate.png")
    summary = {"algo": args.algo, "timesteps": args.timesteps, "episode_steps": args.episode_steps, "dt": dt,
               "model": model_dir, "uncertainty_penalty": args.uncertainty_penalty, "max_std": args.max_std,
               "train_seconds": train_seconds, "evaluated_on": "Remus100-v0", "episodes": args.episodes,
               "results": {n: {k: v for k, v in r.items() if k != "trace"} for n, r in results.items()}}
    s, r = results[f"{args.algo}_surrogate"]["return_mean"], results[f"{args.algo}_real"]["return_mean"]
    summary["gap_surrogate_minus_real_return"] = s - r
    text = json.dumps(summary, indent=2)
    atomic_write(out / "sb3_surrogate.json", lambda f: f.write((text + "\n").encode()))
    print(json.dumps({n: {k: v for k, v in res.items() if k in ("return_mean", "return_std",
                                                                 "median_final_abs_depth_error_m")}
                      for n, res in summary["results"].items()} | {"gap": summary["gap_surrogate_minus_real_return"],
                                                                   "train_seconds": train_seconds}, indent=2))
    return summary


if __name__ == "__main__":
    main()
