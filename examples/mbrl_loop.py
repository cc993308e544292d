"""Learn to control from little data: the model-based loop beside SAC and the PID autopilot.

    python examples/mbrl_loop.py --out mbrl-out                       # grey-box and RNN1 loops, PID line
    python examples/mbrl_loop.py --out mbrl-out --sac-steps 60000     # and SAC's learning curve

The loop (:func:`remus_control.learning.learn_to_control`): 5 min of closed-loop
identification data, then per iteration fit the surrogate on all data so far, fly the
``"depth_heading"`` schedule (:func:`remus_control.schedules.standard_schedules`, 6 min: a 10 m
dive, a 45 deg turn, a 15 m climb, a 7 m dive with a 75 deg turn) on ``Remus100-v0`` with the
MPC on that surrogate, and add the episode's record. Each point: the tracking of an episode
flown with a model fitted only on the vehicle minutes before it.

SAC (stable-baselines3, ``--sac-steps`` > 0) learns the same depth-heading tracking on the real
env (task ``"depth_heading"``, 0.5 s, 200-step episodes from random starts at 10-40 m and
any heading) through the interface of :func:`remus_control.wrappers.make_tracking_env`: its
action on top of the MPC's rate-damping inner loop, a body-frame observation (velocities,
roll, pitch, the task errors, depth). It is flown through the same schedule every
``--sac-eval-every`` steps; its vehicle minutes are its env steps x 0.5 s (the evaluation
flights not counted).

Writes ``OUT/mbrl_loop.json`` and ``OUT/mbrl_loop.png`` (mean |depth error| and |heading error|
over the second half of each set-point segment against vehicle minutes, log x, the PID's as
horizontal lines). Results: ``docs/results.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

import remus_env  # noqa: F401  registers Remus100-v0
from remus_control.feedback import RateDamping
from remus_control.learning import KINDS, learn_to_control, pid_reference
from remus_control.metrics import tracking_metrics
from remus_control.schedules import quick_schedule, standard_schedules
from remus_control.wrappers import make_tracking_env, tracking_observation
from remus_env.files import save_figure, write_json
from remus_env.tasks import DepthHeadingTask

SAMPLE_TIME = 0.5


def num(value: "float | None", spec: str) -> str:
    """``value`` formatted, or "n/a" (an episode that ended before the window)."""
    return "n/a" if value is None else format(value, spec)


def log(msg: str) -> None:
    print(f"[mbrl_loop {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


class PolicyController:
    """An SB3 policy trained on :func:`remus_control.wrappers.make_tracking_env` as a
    :class:`remus_control.controller.Controller`: its observation from the state and the
    set-point, its action on top of the same rate-damping inner loop."""

    def __init__(self, model: Any, name: str = "sac") -> None:
        self.model, self.name, self.plan_seconds = model, name, []
        self.task, self.damping = DepthHeadingTask(), RateDamping()

    def reset(self, obs: np.ndarray, info: Mapping[str, Any]) -> None:
        self.plan_seconds = []

    def act(self, obs: np.ndarray, info: Mapping[str, Any], setpoint: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        state = np.asarray(obs, float)[None]
        features = self.task.features(state, np.asarray(setpoint, float)[None, :2])[0]
        action = self.model.predict(tracking_observation(state[0], features), deterministic=True)[0]
        self.plan_seconds.append(time.perf_counter() - t0)
        return np.clip(np.asarray(action, dtype=np.float64) + self.damping(state)[0], -1.0, 1.0).astype(np.float32)


def sac_curve(schedule: Any, steps: int, every: int, seed: int,
              callback: "Any | None" = None) -> list[dict[str, Any]]:
    """SAC on the real env, flown through ``schedule`` after every ``every`` env steps;
    ``callback(curve)`` after each point (saving)."""
    from stable_baselines3 import SAC

    from remus_control.episode import run_episode

    env = make_tracking_env("Remus100-v0", random_start=seed, dt=SAMPLE_TIME, max_episode_steps=200)
    model = SAC("MlpPolicy", env, seed=seed, verbose=0, learning_starts=1000)
    curve, done = [], 0
    while done < steps:
        t0 = time.perf_counter()
        chunk = min(every, steps - done)
        model.learn(total_timesteps=chunk, reset_num_timesteps=False, progress_bar=False)
        done += chunk
        m = tracking_metrics(run_episode(PolicyController(model), schedule, SAMPLE_TIME), schedule)
        point = {"env_steps": done, "vehicle_minutes": done * SAMPLE_TIME / 60.0,
                 **{k: m[k] for k in ("return", "depth_abs_error_m", "heading_abs_error_deg", "max_abs_pitch_deg")},
                 "termination": m["termination"], "train_seconds": time.perf_counter() - t0}
        log(f"SAC {done} steps ({point['vehicle_minutes']:.0f} vehicle min): |dz| {num(point['depth_abs_error_m'], '.3f')} "
            f"m, |dpsi| {num(point['heading_abs_error_deg'], '.2f')} deg, {point['termination'] or 'no termination'}")
        curve.append(point)
        if callback is not None:
            callback(curve)
    return curve


def figure(result: dict[str, Any], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 7))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    pid = result["pid"]
    for ax, key, label in ((axes[0], "depth_abs_error_m", "mean |depth error| [m]"),
                           (axes[1], "heading_abs_error_deg", "mean |heading error| [deg]")):
        for kind, curve in result["loops"].items():
            ax.plot([p["vehicle_minutes"] for p in curve], [p[key] for p in curve], "o-", label=f"MPC on {kind}")
        if result.get("sac"):
            ax.plot([p["vehicle_minutes"] for p in result["sac"]], [p[key] for p in result["sac"]], "s--",
                    label="SAC on the real env")
        ax.axhline(pid[key], color="k", ls=":", label="PID autopilot")
        ax.set(ylabel=label, xscale="log", yscale="log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    axes[0].set_title("Learning to control the REMUS 100: tracking error against vehicle minutes (second half of "
                      "each segment)", fontsize=9)
    axes[1].set_xlabel("vehicle data [min]")
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: "list[str] | None" = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="mbrl-out")
    ap.add_argument("--kinds", nargs="*", default=["greybox", "rnn1"], choices=KINDS, help="loops to run (none: SAC only)")
    schedules = {**standard_schedules(), "quick": quick_schedule()}
    ap.add_argument("--schedule", default="depth_heading", choices=sorted(schedules))
    ap.add_argument("--initial-seconds", type=float, default=300.0, help="initial identification data [s]")
    ap.add_argument("--iterations", type=int, default=5, help="episodes flown per loop")
    ap.add_argument("--candidates", type=int, default=256)
    ap.add_argument("--horizon", type=int, default=24)
    ap.add_argument("--plan-iterations", type=int, default=3)
    ap.add_argument("--sac-steps", type=int, default=0, help="SAC env steps (0: no SAC)")
    ap.add_argument("--sac-eval-every", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    schedule = schedules[args.schedule]
    result: dict[str, Any] = {"schedule": schedule.to_dict(), "sample_time": SAMPLE_TIME,
                              "initial_seconds": args.initial_seconds, "iterations": args.iterations,
                              "mpc": {"candidates": args.candidates, "horizon": args.horizon,
                                      "iterations": args.plan_iterations}, "loops": {}, "sac": []}
    pid = pid_reference(schedule, SAMPLE_TIME)
    result["pid"] = {k: pid[k] for k in ("return", "depth_abs_error_m", "heading_abs_error_deg", "max_abs_pitch_deg")}
    log(f"PID: |dz| {pid['depth_abs_error_m']:.3f} m, |dpsi| {pid['heading_abs_error_deg']:.2f} deg")

    def save() -> None:
        write_json(out / "mbrl_loop.json", result)

    for kind in args.kinds:
        result["loops"][kind] = []

        def add(point: Any, kind: str = kind) -> None:
            d = point.to_dict()
            result["loops"][kind].append(d)
            log(f"{kind} iteration {d['iteration']}: {d['vehicle_minutes']:.1f} vehicle min, "
                f"fit {d['train_seconds']:.1f} s, |dz| {num(d['depth_abs_error_m'], '.3f')} m, "
                f"|dpsi| {num(d['heading_abs_error_deg'], '.2f')} deg {d['termination'] or ''}")
            save()

        learn_to_control(schedule, kind=kind, initial_seconds=args.initial_seconds, iterations=args.iterations,
                         sample_time=SAMPLE_TIME, seed=args.seed, callback=add,
                         mpc={"candidates": args.candidates, "horizon": args.horizon, "iterations": args.plan_iterations})
    if args.sac_steps:
        def keep(curve: list[dict[str, Any]]) -> None:
            result["sac"] = curve
            save()

        result["sac"] = sac_curve(schedule, args.sac_steps, args.sac_eval_every, args.seed, keep)
    reached: dict[str, Any] = {}
    for name, curve in [*result["loops"].items(), ("sac", result["sac"])]:
        hit = [p for p in curve if p["depth_abs_error_m"] is not None
               and p["depth_abs_error_m"] <= pid["depth_abs_error_m"]
               and p["heading_abs_error_deg"] <= pid["heading_abs_error_deg"]]
        reached[name] = hit[0]["vehicle_minutes"] if hit else None
    result["vehicle_minutes_to_pid_error"] = reached
    save()
    figure(result, out / "mbrl_loop.png")
    print(json.dumps({"pid": result["pid"], "vehicle_minutes_to_pid_error": reached}, indent=2))
    return result


if __name__ == "__main__":
    main()
