"""SAC trained on the planning-grade surrogate from 10 min of vehicle data, evaluated on the real
Remus100-v0, against SAC trained on Remus100-v0 for the same (CPU) time and for the same number
of real-env steps.

    python examples/sb3_surrogate.py --out sb3-surrogate-out                     # 10 min per agent
    python examples/sb3_surrogate.py --out sb3-surrogate-out --budget 120 --episodes 3   # a smoke run

The task is ``"depth_heading"`` at 0.5 s (240-step episodes = 120 s; starts at steady cruise at
10-40 m and any heading, :class:`remus_control.wrappers.RandomStart`; the task draws a depth
set-point within +/-10 m and a heading within +/-90 deg of the start; reward per step in
[-0.05, 1], so 240 is perfect tracking from the first step). Every agent sees the same
interface (:func:`remus_control.wrappers.make_tracking_env`): the rate-damping inner loop of
the MPC under its action (the vehicle pitches out of the envelope within 4 s at cruise without
it) and a body-frame observation (velocities, roll, pitch, the task's errors, depth).

Agents (stable-baselines3 SAC, default hyperparameters, one seed):

- ``sac_surrogate``: ``--initial-seconds`` (600) of closed-loop identification data from the
  vehicle (:func:`remus_env.control_data.collect_control`, the autopilot with fin and
  propeller perturbations) -> a ``--kind`` model (default the grey-box,
  :func:`remus_control.learning.fit_model`) -> SAC on ``Remus100Surrogate-v0`` with that model,
  the uncertainty penalty (``--uncertainty-penalty`` lambda: reward - lambda mean(std_scaled))
  and the ``max_std`` end (``--max-std``), for what is left of ``--budget`` seconds after the
  collection and the fit. Real-env steps: the identification samples only.
- ``sac_real``: SAC on ``Remus100-v0`` for ``--budget`` seconds (same time).
- ``sac_real_same_steps``: SAC on ``Remus100-v0`` for as many env steps as the surrogate agent's
  identification data.
- ``inner_loop_only``: cruise (1500 rpm) with zero fin offsets: the inner loop alone.

The grey-box's nominal physics is made wrong on purpose (``--nominal structural``, default):
every hydrodynamic coefficient off by +/-30 % and the propeller force law of another form
(``prestero_constant``), so that the identification cannot recover the simulator exactly and
the GP residual and its variance carry the rest. (``--nominal perturbed`` keeps the true
structure: the identification then recovers the simulator to rounding, and the surrogate is
the true model at 17x the cost per step.)

Time is this process's CPU time (``time.process_time``; torch on ``--threads`` 1): on an idle
core it is the wall time, and it does not depend on what else runs on the machine, so the
agents trained one after the other get the same compute whatever the load.

Evaluation: ``--episodes`` seeded episodes of the real ``Remus100-v0`` (the same starts and
set-points for every agent): return, mean |depth error| and |heading error| over each
episode's second half, terminations. The comparison (the JSON's ``bar`` block): does
``sac_surrogate`` reach >= 90 % of ``sac_real``'s return with <= 10 % of its real-env steps?

Writes ``OUT/sb3_surrogate.json`` (everything, with that comparison) and ``OUT/sb3_surrogate.png``
(return per agent; the first evaluation episode's depth and heading error). Results:
``docs/results.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

import remus_env  # noqa: F401  registers Remus100-v0
import surrogates  # noqa: F401  registers Remus100Surrogate-v0
from remus_control.rl import clock, train_sac
from remus_control.wrappers import make_tracking_env
from remus_env.files import write_json

SAMPLE_TIME = 0.5
NOMINALS = ("structural", "perturbed")


def log(msg: str) -> None:
    print(f"[sb3_surrogate {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def nominal_params(which: str) -> dict[str, Any]:
    """The grey-box's given physics: ``"perturbed"`` (every coefficient +/-30 %) or
    ``"structural"`` (that and the propeller law of another form)."""
    from surrogates.greybox import perturbed_params

    nominal = perturbed_params(0.3, seed=1)
    return {**nominal, "thruster_law": "prestero_constant"} if which == "structural" else nominal


def identify(kind: str, seconds: float, nominal: str, seed: int) -> tuple[Any, int, float]:
    """``seconds`` of closed-loop vehicle data and a ``kind`` model fitted on them: (model,
    real-env samples, CPU seconds: :func:`remus_control.rl.clock`)."""
    from remus_control.learning import fit_model
    from remus_env.control_data import collect_control

    t0 = clock()
    data = list(collect_control(1, sample_time=SAMPLE_TIME, record_seconds=seconds, seed=seed))
    model = fit_model(kind, data, nominal=nominal_params(nominal), seed=seed)
    return model, sum(len(d) for d in data), clock() - t0


def evaluate(policy: Callable[[np.ndarray], np.ndarray], episodes: int, steps: int) -> dict[str, Any]:
    """Seeded episodes of the real env: returns, second-half tracking errors, terminations, and
    the first episode's error trace."""
    env = make_tracking_env("Remus100-v0", random_start=0, dt=SAMPLE_TIME, max_episode_steps=steps)
    returns, depth, heading, ends, trace = [], [], [], [], None
    for i in range(episodes):
        obs, info = env.reset(seed=10_000 + i)
        done, total, errors = False, 0.0, [(info["depth_error"], info["heading_error"])]
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += float(reward)
            errors.append((info["depth_error"], info["heading_error"]))
            done = terminated or truncated
        e = np.abs(np.array(errors))
        half = e[len(e) // 2:]
        returns.append(total)
        depth.append(float(half[:, 0].mean()))
        heading.append(float(np.degrees(half[:, 1]).mean()))
        ends.append(info["termination"])
        if trace is None:
            trace = np.array(errors)
    return {"return_mean": float(np.mean(returns)), "return_std": float(np.std(returns)), "returns": returns,
            "depth_abs_error_m": depth, "heading_abs_error_deg": heading,
            "median_depth_abs_error_m": float(np.median(depth)),
            "median_heading_abs_error_deg": float(np.median(heading)), "terminations": ends, "trace": trace}


def plot(results: dict[str, Any], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from remus_env.files import save_figure

    fig = Figure(figsize=(12, 7))
    FigureCanvasAgg(fig)
    ax = fig.subplots(2, 2)
    names = list(results)
    ax[0, 0].boxplot([results[n]["returns"] for n in names])
    ax[0, 0].set_xticks(range(1, len(names) + 1), names, rotation=15, fontsize=8)
    ax[0, 0].set(ylabel="return on Remus100-v0 (240 = perfect)", title="evaluation on the real env")
    ax[0, 1].boxplot([results[n]["depth_abs_error_m"] for n in names])
    ax[0, 1].set_xticks(range(1, len(names) + 1), names, rotation=15, fontsize=8)
    ax[0, 1].set(ylabel="mean |depth error|, 2nd half [m]")
    for n in names:
        tr = results[n]["trace"]
        t = np.arange(len(tr)) * SAMPLE_TIME
        ax[1, 0].plot(t, tr[:, 0], label=n)
        ax[1, 1].plot(t, np.degrees(tr[:, 1]), label=n)
    ax[1, 0].set(xlabel="t [s]", ylabel="depth error [m]", title="first evaluation episode")
    ax[1, 1].set(xlabel="t [s]", ylabel="heading error [deg]")
    for a in ax[1]:
        a.axhline(0.0, color="k", lw=0.8, ls=":")
        a.legend(fontsize=7)
        a.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: "list[str] | None" = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="sb3-surrogate-out")
    parser.add_argument("--budget", type=float, default=600.0, help="CPU seconds per agent (default 600)")
    parser.add_argument("--initial-seconds", type=float, default=600.0, help="vehicle data of the surrogate [s]")
    parser.add_argument("--kind", default="greybox", choices=("greybox", "rnn1", "mogp_fitc"))
    parser.add_argument("--nominal", default="structural", choices=NOMINALS, help="the grey-box's given physics")
    parser.add_argument("--uncertainty-penalty", type=float, default=0.2)
    parser.add_argument("--max-std", type=float, default=0.6)
    parser.add_argument("--episode-steps", type=int, default=240)
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)

    from remus_app.requires import require_or_exit

    torch = require_or_exit("torch", "examples/sb3_surrogate.py")
    require_or_exit("stable_baselines3", "examples/sb3_surrogate.py")
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.kind == "rnn1" and args.uncertainty_penalty:
        log("rnn1 has no predictive variance: the uncertainty penalty and max_std do nothing")

    model, samples, fit_seconds = identify(args.kind, args.initial_seconds, args.nominal, args.seed)
    log(f"{args.kind} fitted on {samples} vehicle samples ({samples * SAMPLE_TIME / 60:.1f} min) in {fit_seconds:.0f} s")
    surrogate_env = make_tracking_env("Remus100Surrogate-v0", random_start=args.seed, model=model,
                                      max_episode_steps=args.episode_steps,
                                      uncertainty_penalty=args.uncertainty_penalty, max_std=args.max_std)
    agents: dict[str, Any] = {}
    runs: dict[str, dict[str, Any]] = {}
    agents["sac_surrogate"], steps, seconds = train_sac(surrogate_env, args.seed,
                                                        seconds=max(args.budget - fit_seconds, 1.0),
                                                        label="sac_surrogate", log=log)
    runs["sac_surrogate"] = {"env": "Remus100Surrogate-v0", "train_steps": steps, "real_env_steps": samples,
                             "cpu_seconds": fit_seconds + seconds, "fit_cpu_seconds": fit_seconds}
    real_env = make_tracking_env("Remus100-v0", random_start=args.seed, dt=SAMPLE_TIME,
                                 max_episode_steps=args.episode_steps)
    agents["sac_real"], steps, seconds = train_sac(real_env, args.seed, seconds=args.budget, label="sac_real", log=log)
    runs["sac_real"] = {"env": "Remus100-v0", "train_steps": steps, "real_env_steps": steps, "cpu_seconds": seconds}
    agents["sac_real_same_steps"], steps, seconds = train_sac(real_env, args.seed, steps=samples,
                                                              label="sac_real_same_steps", log=log)
    runs["sac_real_same_steps"] = {"env": "Remus100-v0", "train_steps": steps, "real_env_steps": steps,
                                   "cpu_seconds": seconds}
    for name, r in runs.items():
        log(f"{name}: {r['train_steps']} training steps, {r['real_env_steps']} real-env steps, "
            f"{r['cpu_seconds']:.0f} CPU s")

    cruise = np.array([0.5, 0.0, 0.0], dtype=np.float32)
    policies: dict[str, Callable[[np.ndarray], np.ndarray]] = {
        name: (lambda o, a=agent: a.predict(o, deterministic=True)[0]) for name, agent in agents.items()}
    policies["inner_loop_only"] = lambda o: cruise
    results = {name: evaluate(policy, args.episodes, args.episode_steps) for name, policy in policies.items()}
    plot(results, out / "sb3_surrogate.png")

    ratio = results["sac_surrogate"]["return_mean"] / results["sac_real"]["return_mean"]
    # the reward has a large floor (the heading term pays 0.5 (1 - |error| / pi) per step whatever
    # the error): the share of the real-env agent's gain over the inner loop alone, beside the ratio
    floor = results["inner_loop_only"]["return_mean"]
    gain_ratio = (results["sac_surrogate"]["return_mean"] - floor) / (results["sac_real"]["return_mean"] - floor)
    steps_ratio = runs["sac_surrogate"]["real_env_steps"] / runs["sac_real"]["real_env_steps"]
    summary = {
        "task": "depth_heading", "sample_time": SAMPLE_TIME, "episode_steps": args.episode_steps,
        "budget_seconds": args.budget, "kind": args.kind, "nominal": args.nominal,
        "initial_seconds": args.initial_seconds, "uncertainty_penalty": args.uncertainty_penalty,
        "max_std": args.max_std, "seed": args.seed, "episodes": args.episodes, "evaluated_on": "Remus100-v0",
        "training": runs,
        "results": {n: {k: v for k, v in r.items() if k != "trace"} for n, r in results.items()},
        "bar": {"return_ratio_surrogate_to_real": ratio, "real_steps_ratio": steps_ratio,
                "gain_over_inner_loop_ratio": gain_ratio,
                "met": bool(ratio >= 0.9 and steps_ratio <= 0.1),
                "rule": "sac_surrogate return >= 90 % of sac_real's with <= 10 % of its real-env steps"},
    }
    write_json(out / "sb3_surrogate.json", summary)
    for name, r in results.items():
        log(f"{name}: return {r['return_mean']:.1f} +/- {r['return_std']:.1f}, median depth error "
            f"{r['median_depth_abs_error_m']:.2f} m, heading {r['median_heading_abs_error_deg']:.1f} deg, "
            f"ends {sorted(set(r['terminations']))}")
    log(f"comparison: return ratio {ratio:.3f} (>= 0.9; gain over the inner loop alone: {gain_ratio:.3f}), "
        f"real-step ratio {steps_ratio:.3f} (<= 0.1): "
        f"{'met' if summary['bar']['met'] else 'not met'}")
    return summary


if __name__ == "__main__":
    main()
