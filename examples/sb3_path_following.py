"""SAC (stable-baselines3) on path following, beside the ALOS baseline and a cruise policy.

    python examples/sb3_path_following.py --out sb3-path-out               # 15 CPU minutes of training
    python examples/sb3_path_following.py --out sb3-path-out --budget 60 --episodes 2   # a smoke run

The task is ``"path_following"`` on ``Remus100-v0`` at 0.5 s: random 3-D paths of 4 legs of
40-80 m (turns up to 60 deg, up to 5 m of depth change per leg) drawn from each start (steady
cruise at 10-40 m, any heading; :class:`remus_control.wrappers.RandomStart`), 400-step episodes
(200 s), the task's reward (progress against 1.5 m/s x closeness, minus fin effort; about 1 per
step on the path at 1.5 m/s), ended on leaving the 10 m / 5 m corridor, at the path's end or
outside the envelope. SAC acts through :func:`remus_control.wrappers.make_tracking_env`: the
MPC's rate-damping inner loop under its action and a body-frame observation (velocities, roll,
pitch, the task's 7 path features, depth).

Compared on ``--episodes`` seeded paths (the same for all), each started on the path's first
waypoint heading along its first leg:

- ``sac``: trained for ``--budget`` CPU seconds (``time.process_time``: the same compute
  whatever else the machine runs; default hyperparameters, one seed);
- ``alos``: :class:`remus_control.path_autopilot.PathAutopilot` (ALOS guidance over the PID
  autopilot), the library's baseline;
- ``cruise``: 1500 rpm, zero fin offsets on top of the inner loop.

Metrics: return, the fraction of the path covered, mean |cross-track| and |vertical-track|
error, terminations. Writes ``OUT/sb3_path_following.json`` and ``OUT/sb3_path_following.png``.
Results: ``docs/results.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

import remus_env  # noqa: F401  registers Remus100-v0
from remus_control.path_autopilot import PathAutopilot, path_start_state
from remus_control.rl import train_sac
from remus_control.wrappers import make_tracking_env
from remus_env.files import write_json
from remus_env.paths import random_path

SAMPLE_TIME = 0.5
EPISODE_STEPS = 400


def log(msg: str) -> None:
    print(f"[sb3_path_following {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def train(seconds: float, seed: int) -> tuple[Any, int]:
    """SAC for ``seconds`` of CPU time on random paths: (agent, env steps)."""
    env = make_tracking_env("Remus100-v0", task="path_following", random_start=seed, dt=SAMPLE_TIME,
                            max_episode_steps=EPISODE_STEPS)
    agent, steps, _ = train_sac(env, seed, seconds=seconds, label="sac", log=log)
    return agent, steps


def episodes(n: int) -> list[tuple[Any, np.ndarray]]:
    """``n`` seeded (path, start state) pairs: random paths from random starts."""
    out = []
    for i in range(n):
        rng = np.random.default_rng(20_000 + i)
        start = np.array([0.0, 0.0, rng.uniform(10.0, 40.0)])
        path = random_path(rng, start, float(rng.uniform(-np.pi, np.pi)))
        out.append((path, path_start_state(path)))
    return out


def evaluate(name: str, act: "Callable[[Any, np.ndarray, dict], np.ndarray]", cases: list, inner_loop: bool,
             reset: "Callable[[Any, np.ndarray, dict], None] | None" = None) -> dict[str, Any]:
    """Fly ``act(path, obs, info)`` over every case on the real env (through the inner loop and
    the tracking observation, or on the env itself for the autopilot); ``reset(path, obs, info)``
    before each."""
    import gymnasium as gym

    if inner_loop:
        env = make_tracking_env("Remus100-v0", task="path_following", dt=SAMPLE_TIME, max_episode_steps=EPISODE_STEPS)
    else:
        env = gym.make("Remus100-v0", task="path_following", dt=SAMPLE_TIME, max_episode_steps=EPISODE_STEPS)
    returns, covered, cross, vertical, ends, trace = [], [], [], [], [], None
    for path, start in cases:
        obs, info = env.reset(seed=0, options={"state": start, "path": path.waypoints.tolist()})
        if reset is not None:
            reset(path, obs, info)
        total, errors, done = 0.0, [], False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(path, obs, info))
            total += float(reward)
            errors.append((info["cross_track_error"], info["vertical_track_error"], info["along_track"]))
            done = terminated or truncated
        e = np.array(errors)
        returns.append(total)
        covered.append(float(info["along_track"] / info["path_length"]))
        cross.append(float(np.abs(e[:, 0]).mean()))
        vertical.append(float(np.abs(e[:, 1]).mean()))
        ends.append(info["termination"] or "truncated")
        if trace is None:
            trace = e
    log(f"{name}: return {np.mean(returns):.1f}, covered {100 * np.mean(covered):.0f} %, mean |cross-track| "
        f"{np.mean(cross):.2f} m, |vertical| {np.mean(vertical):.2f} m, ends {sorted(set(ends))}")
    return {"return_mean": float(np.mean(returns)), "returns": returns, "covered_mean": float(np.mean(covered)),
            "covered": covered, "cross_track_abs_mean_m": float(np.mean(cross)), "cross_track_abs_m": cross,
            "vertical_track_abs_mean_m": float(np.mean(vertical)), "vertical_track_abs_m": vertical,
            "terminations": ends, "trace": trace}


class ALOSPolicy:
    """The library's baseline as ``act(path, obs, info)`` (one :class:`PathAutopilot` per path)."""

    def __init__(self) -> None:
        self.pilot: "PathAutopilot | None" = None

    def reset(self, path: Any, obs: np.ndarray, info: dict) -> None:
        self.pilot = PathAutopilot(path, SAMPLE_TIME)
        self.pilot.reset(obs, info)

    def __call__(self, path: Any, obs: np.ndarray, info: dict) -> np.ndarray:
        assert self.pilot is not None
        return self.pilot.act(obs, info)


def plot(results: dict[str, Any], cases: list, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from remus_env.files import save_figure

    fig = Figure(figsize=(12, 7))
    FigureCanvasAgg(fig)
    ax = fig.subplots(2, 2)
    names = list(results)
    for a, key, label in ((ax[0, 0], "returns", "return"), (ax[0, 1], "covered", "fraction of the path covered")):
        a.boxplot([results[n][key] for n in names])
        a.set_xticks(range(1, len(names) + 1), names)
        a.set(ylabel=label)
    ax[0, 0].set_title("evaluation on Remus100-v0, seeded random paths")
    for n in names:
        tr = results[n]["trace"]
        t = np.arange(len(tr)) * SAMPLE_TIME
        ax[1, 0].plot(t, tr[:, 0], label=n)
        ax[1, 1].plot(t, tr[:, 1], label=n)
    ax[1, 0].set(xlabel="t [s]", ylabel="cross-track error [m]", title="first path")
    ax[1, 1].set(xlabel="t [s]", ylabel="vertical-track error [m]")
    for a in ax[1]:
        a.axhline(0.0, color="k", lw=0.8, ls=":")
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: "list[str] | None" = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="sb3-path-out")
    parser.add_argument("--budget", type=float, default=900.0, help="CPU seconds of SAC training (default 900)")
    parser.add_argument("--episodes", type=int, default=10, help="evaluation paths")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)

    from remus_app.requires import require_or_exit

    torch = require_or_exit("torch", "examples/sb3_path_following.py")
    require_or_exit("stable_baselines3", "examples/sb3_path_following.py")
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    agent, steps = train(args.budget, args.seed)
    log(f"sac: {steps} env steps ({steps * SAMPLE_TIME / 60:.0f} vehicle minutes) in {args.budget:.0f} CPU s")
    cases = episodes(args.episodes)
    cruise = np.array([0.5, 0.0, 0.0], dtype=np.float32)
    alos = ALOSPolicy()
    results = {
        "sac": evaluate("sac", lambda p, o, i: agent.predict(o, deterministic=True)[0], cases, True),
        "alos": evaluate("alos", alos, cases, False, alos.reset),
        "cruise": evaluate("cruise", lambda p, o, i: cruise, cases, True),
    }
    plot(results, cases, out / "sb3_path_following.png")
    summary = {"task": "path_following", "sample_time": SAMPLE_TIME, "episode_steps": EPISODE_STEPS,
               "budget_cpu_seconds": args.budget, "sac_env_steps": steps, "seed": args.seed, "episodes": args.episodes,
               "evaluated_on": "Remus100-v0",
               "results": {n: {k: v for k, v in r.items() if k != "trace"} for n, r in results.items()}}
    write_json(out / "sb3_path_following.json", summary)
    return summary


if __name__ == "__main__":
    main()
