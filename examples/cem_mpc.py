"""Cross-entropy-method MPC on the learned surrogate, executed on the real Remus100-v0.

    python examples/cem_mpc.py --out cem-out                  # trains a small closed-loop MOGP first
    python examples/cem_mpc.py --model models/mogp --out cem-out

Every control period (the model's sample time, 1.5 s) the planner samples ``--candidates``
action sequences over ``--horizon`` steps, scores them with a tracking cost (:class:`Objective`:
Huber depth and heading errors, a soft pitch limit ``--pitch-limit`` of 10 deg, an action-rate
term), refits a Gaussian to the best ``--elites`` for ``--iterations`` rounds (actions kept in
the command range of the training data, ``--action-box``), and applies the first action of the mean plan
to the *first-principles* ``Remus100-v0`` (dt = the model's sample time, so an action means the
same to both). Two planners run the same code:

- **surrogate**: candidates scored by :func:`surrogates.rollout.rollout` (naive propagation,
  means only: one batched GP prediction per step for all candidates), starting from the
  plant's measured state and its recorded lag window (last 3 states, last 2 commands);
- **true model**: candidates scored by batched first-principles rollouts
  (``remus_env.simulator.Remus100Simulator`` with ``set_state``), the upper bound.

The default model is an exact MOGP trained on a closed-loop record made for control
(:func:`collect_manoeuvres`: an autopilot tracks random depth and heading set-points with
random fin and propeller perturbations, each command held over one 1.5 s sample). The paper's
open-loop records are a poor basis for a depth controller: the vehicle spirals down at
30-40 deg of pitch in all of them, and the paper's closed-loop variant only holds one depth,
so neither shows the climbs, dives and turns a set-point change needs.

Writes ``OUT/cem_mpc.png`` and ``OUT/cem_mpc.json`` (depth / heading error over time, settling
times, worst errors after 30/45/60/90 s, final errors, the surrogate-vs-true gap).

Result of the defaults (``python examples/cem_mpc.py --out cem-out``: start at 20 m, heading
0, set-points 25 m and 30 deg, 120 s, seeds 0, 1, 2; 2-core machine, about 5 min with the
model training). Bound reached on the real env (worst of the three seeds):

- surrogate (MOGP) planner: depth error below 2.5 m from 30 s on (final error 0.68-1.02 m,
  median 0.83 m); the heading oscillates, up to 65 deg off after 30 s (final 3-21 deg);
- true-model planner: depth error below 1.3 m from 30 s on and below 0.55 m from 45 s on
  (final 0.05-0.34 m); heading within 22 deg after 30 s;
- gap (medians, surrogate minus true): return -4.6 of 72.7 (-6 %); mean |depth error| over the
  last quarter +1.25 m; depth settling below 1 m 85 s later (118.5 s vs 33 s).

The surrogate planner ends 0.5-2.5 m too deep: the NARX model sees only velocities and
commands (not the attitude that sets the restoring moments), and over an 8-step (12 s)
horizon its heave/pitch and yaw-rate errors add up (about 1 m and 12 deg RMS on held-out
manoeuvres). A one-step disturbance estimate (``--offset-correction``) did not remove it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import gymnasium as gym
import numpy as np

import remus_env  # noqa: F401  registers Remus100-v0
from remus_env.files import atomic_write
from remus_env.params import resolve_params
from remus_env.simulator import default_state
from remus_env.state import PSI, THETA, Z
from remus_env.tasks import make_task, wrap_angle

DEPTH_BOUNDS = (0.25, 0.5, 1.0)  # m: "depth error below X m after Y s" is reported for each
HEADING_BOUNDS = (5.0, 10.0, 20.0)  # deg
AFTER = (30.0, 45.0, 60.0, 90.0)  # s: the largest error from then on is reported (the bound reached)


def log(msg: str) -> None:
    print(f"[cem_mpc {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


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


class CEM:
    """Cross-entropy method over action sequences (H, 3) in [-1, 1], warm-started by shifting.

    :param score: ``score(actions (C, H, 3)) -> (C,)`` returns to maximise
    """

    def __init__(self, horizon: int, candidates: int, elites: int, iterations: int, rng: np.random.Generator,
                 low: np.ndarray, high: np.ndarray, init_std: float = 0.5, min_std: float = 0.05) -> None:
        self.H, self.C, self.E, self.iterations = horizon, candidates, elites, iterations
        self.rng, self.init_std, self.min_std = rng, init_std, min_std
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        self.mean = np.tile(np.clip([0.5, 0.0, 0.0], self.low, self.high), (horizon, 1))  # cruise, fins at zero

    def plan(self, score: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        mean = self.mean
        std = np.full_like(mean, self.init_std)
        for _ in range(self.iterations):
            samples = np.clip(mean + std * self.rng.normal(size=(self.C, self.H, 3)), self.low, self.high)
            samples[0] = mean  # keep the incumbent
            returns = score(samples)
            elite = samples[np.argsort(returns)[-self.E:]]
            mean, std = elite.mean(axis=0), elite.std(axis=0) + self.min_std
        self.mean = np.concatenate([mean[1:], mean[-1:]])  # shift for the next period
        return mean[0]


def huber(e: np.ndarray) -> np.ndarray:
    a = np.abs(e)
    return np.where(a < 1.0, a * a, 2.0 * a - 1.0)


@dataclass(frozen=True)
class Objective:
    """The planners' cost, the same for both: per step

        huber(e_z / depth_scale) + huber(e_psi / heading_scale)
        + pitch_weight max(|theta| - pitch_limit, 0) / 1 deg + rate_weight |a_t - a_{t-1}|^2

    with huber(e) = e^2 for |e| < 1, else 2 |e| - 1, summed over the horizon; a terminated
    candidate pays ``terminal_cost`` for each remaining step. Quadratic near the set-point
    (smooth holding), linear far from it (no runaway aggression); the soft pitch limit keeps
    the plans in the attitude range the identification data covers and away from the task's
    30 deg abort; the rate term smooths the plan. Returns are the negated cost.
    """

    depth_scale: float = 1.0
    heading_scale: float = np.radians(10.0)
    pitch_limit: float = np.radians(10.0)
    pitch_weight: float = 1.0
    rate_weight: float = 0.3
    terminal_cost: float = 100.0

    def __call__(self, states: np.ndarray, alive: np.ndarray, actions: np.ndarray, previous: np.ndarray,
                 setpoints: np.ndarray) -> np.ndarray:
        """Returns (C,) of trajectories ``states`` (C, H, 12) after each action (C, H, 3)."""
        e_z = (states[..., Z] - setpoints[0]) / self.depth_scale
        e_psi = wrap_angle(states[..., PSI] - setpoints[1]) / self.heading_scale
        cost = huber(e_z) + huber(e_psi)
        cost += self.pitch_weight * np.maximum(np.abs(states[..., THETA]) - self.pitch_limit, 0.0) / np.radians(1.0)
        cost = np.where(alive, cost, self.terminal_cost)
        steps = np.concatenate([np.broadcast_to(previous, (actions.shape[0], 1, 3)), actions], axis=1)
        cost += self.rate_weight * (np.diff(steps, axis=1) ** 2).sum(axis=2)
        return -cost.sum(axis=1)


def with_drift(states: np.ndarray, drift: np.ndarray) -> np.ndarray:
    """Offset-free MPC: add the estimated per-step depth and heading prediction errors
    ``drift`` = [dz, dpsi] to the predicted trajectories (C, H, 12), growing with the step."""
    out = states.copy()
    steps = np.arange(1, states.shape[1] + 1)
    out[:, :, Z] += steps * drift[0]
    out[:, :, PSI] += steps * drift[1]
    return out


def surrogate_rollout(prepared, state: np.ndarray, history: dict, actions: np.ndarray):
    """Predicted states (C, H, 12) and alive mask (C, H) of candidate action sequences."""
    from surrogates.rollout import rollout

    res = rollout(prepared, state, actions, "naive", task="depth_heading", history=history,
                  setpoints=[state[Z], state[PSI]], variance=False)
    return res.states[:, 1:], np.arange(actions.shape[1])[None, :] <= res.termination_step[:, None]


def true_rollout(dt: float, state: np.ndarray, actions: np.ndarray):
    """The same with the first-principles model (batched RK4 of ``Remus100Simulator``)."""
    from remus_env.simulator import Remus100Simulator

    task = make_task("depth_heading")
    C, H, _ = actions.shape
    sim = Remus100Simulator(C, dt)
    sim.set_state(slice(None), np.tile(state, (C, 1)))
    states, alive = np.empty((C, H, 12)), np.ones((C, H), dtype=bool)
    ok = np.ones(C, dtype=bool)
    for t in range(H):
        blown = sim.step_actions(actions[:, t].copy())
        states[:, t] = sim.state
        alive[:, t] = ok
        ok &= (task.termination(sim.state) == "") & ~blown
    return states, alive


def action_box(prepared, env: gym.Env, which: str) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the planned actions: the commands the model was trained on ("data": the
    scaler's ranges), or the whole action space ("full")."""
    if which == "full":
        return -np.ones(3), np.ones(3)
    scaler = prepared.model.scaler  # ranges of the 6 velocities, then of the 3 commands
    lo, hi = np.asarray(scaler.lo[6:]), np.asarray(scaler.hi[6:])
    return (env.unwrapped.physical_to_action(lo).astype(float), env.unwrapped.physical_to_action(hi).astype(float))


def run_episode(planner: str, args, prepared, dt: float, start: np.ndarray, setpoints: np.ndarray) -> dict:
    """One closed-loop run on the real Remus100-v0; returns the time series."""
    env = gym.make("Remus100-v0", dt=dt, task="depth_heading", max_episode_steps=-1)
    obs, info = env.reset(options={"state": start, "depth_setpoint": setpoints[0], "heading_setpoint": setpoints[1]})
    low, high = action_box(prepared, env, args.action_box)
    objective = Objective(pitch_limit=np.radians(args.pitch_limit), rate_weight=args.rate_weight)
    previous = env.unwrapped.physical_to_action(info["command"]).astype(float)
    cem = CEM(args.horizon, args.candidates, args.elites, args.iterations, np.random.default_rng(args.seed), low, high)
    states, commands = [env.unwrapped.state], [info["command"]]
    rewards, plan_seconds, terminated = [], [], ""
    drift, drifts = np.zeros(2), []
    for k in range(int(round(args.duration / dt))):
        s = env.unwrapped.state
        t0 = time.perf_counter()
        if planner == "surrogate":
            # lag window: the last 3 states and the 2 commands held before the current sample
            # (commands[j + 1] was applied over step j; before the start a steady history)
            history = {"states": np.array([states[max(0, j)] for j in (k - 2, k - 1, k)]),
                       "commands": np.array([commands[j + 1] if j >= 0 else commands[0] for j in (k - 2, k - 1)])}
            predict = lambda a, s=s, h=history: surrogate_rollout(prepared, s, h, a)  # noqa: E731
        else:
            predict = lambda a, s=s: true_rollout(dt, s, a)  # noqa: E731

        def score(actions: np.ndarray, predict=predict, drift=drift, previous=previous) -> np.ndarray:
            states_, alive = predict(actions)
            return objective(with_drift(states_, drift), alive, actions, previous, setpoints)

        action = cem.plan(score)
        expected = predict(action[None, None])[0][0, 0]  # the model's one-step prediction of this action
        previous = action
        plan_seconds.append(time.perf_counter() - t0)
        obs, reward, term, trunc, info = env.step(action.astype(np.float32))
        if args.offset_correction:  # exponential filter of the one-step depth / heading errors
            s1 = env.unwrapped.state
            error = np.array([s1[Z] - expected[Z], wrap_angle(s1[PSI] - expected[PSI])])
            drift = 0.7 * drift + 0.3 * error
        drifts.append(drift.copy())
        states.append(env.unwrapped.state)
        commands.append(info["command"])
        rewards.append(reward)
        if term:
            terminated = info["termination"]
            break
    states = np.array(states)
    return {"t": np.arange(len(states)) * dt, "states": states, "commands": np.array(commands), "drift": np.array(drifts),
            "rewards": np.array(rewards), "plan_seconds": plan_seconds, "terminated": terminated}


def settle_time(t: np.ndarray, err: np.ndarray, bound: float) -> "float | None":
    """First time after which |err| stays below ``bound`` to the end (None if never)."""
    outside = np.flatnonzero(np.abs(err) >= bound)
    if outside.size == 0:
        return float(t[0])
    return None if outside[-1] == len(err) - 1 else float(t[outside[-1] + 1])


def summarise(run: dict, setpoints: np.ndarray) -> dict:
    t, s = run["t"], run["states"]
    e_z = s[:, Z] - setpoints[0]
    e_psi = wrap_angle(s[:, PSI] - setpoints[1])
    tail = slice(int(0.75 * len(t)), None)
    return {"return": float(run["rewards"].sum()), "steps": int(len(run["rewards"])), "terminated": run["terminated"],
            "depth_settle_s": {str(b): settle_time(t, e_z, b) for b in DEPTH_BOUNDS},
            "heading_settle_s": {str(b): settle_time(t, e_psi, np.radians(b)) for b in HEADING_BOUNDS},
            "final_abs_depth_error_m": float(abs(e_z[-1])), "final_abs_heading_error_deg": float(np.degrees(abs(e_psi[-1]))),
            "last_quarter_mean_abs_depth_error_m": float(np.abs(e_z[tail]).mean()),
            "last_quarter_mean_abs_heading_error_deg": float(np.degrees(np.abs(e_psi[tail]).mean())),
            "max_abs_pitch_deg": float(np.degrees(np.abs(s[:, THETA]).max())),
            "max_abs_depth_error_after_s": {str(a): float(np.abs(e_z[t >= a]).max()) if (t >= a).any() else None
                                            for a in AFTER},
            "max_abs_heading_error_deg_after_s": {str(a): float(np.degrees(np.abs(e_psi[t >= a]).max()))
                                                  if (t >= a).any() else None for a in AFTER},
            "median_plan_seconds": float(np.median(run["plan_seconds"])),
            "series": {"t": t.tolist(), "depth_error_m": e_z.tolist(), "heading_error_deg": np.degrees(e_psi).tolist()}}


def median_summary(per_seed: list) -> dict:
    """Median over seeds of the scalar results; settle times as the median with "never" = inf."""
    def med(values):
        values = [np.inf if v is None else v for v in values]
        m = float(np.median(values))
        return None if not np.isfinite(m) else m

    out = {k: med([r[k] for r in per_seed]) for k in ("return", "final_abs_depth_error_m",
                                                      "final_abs_heading_error_deg",
                                                      "last_quarter_mean_abs_depth_error_m",
                                                      "last_quarter_mean_abs_heading_error_deg", "max_abs_pitch_deg",
                                                      "median_plan_seconds")}
    for key in ("depth_settle_s", "heading_settle_s"):
        for b in per_seed[0][key]:
            out[f"{key}<{b}"] = med([r[key][b] for r in per_seed])
    for key in ("max_abs_depth_error_after_s", "max_abs_heading_error_deg_after_s"):  # worst seed
        for a in per_seed[0][key]:
            values = [r[key][a] for r in per_seed]
            out[f"{key}>={a} (worst seed)"] = None if None in values else float(max(values))
    out["terminated_runs"] = sum(bool(r["terminated"]) for r in per_seed)
    return out


def plot(runs: dict, setpoints: np.ndarray, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from remus_env.files import save_figure

    fig = Figure(figsize=(10, 9))
    FigureCanvasAgg(fig)
    ax = fig.subplots(4, 1, sharex=True)
    colours = {"surrogate": "tab:blue", "true": "tab:orange"}
    for name, seeds in runs.items():
        for i, run in enumerate(seeds):
            t, s, c = run["t"], run["states"], run["commands"]
            kw = {"color": colours.get(name), "alpha": 1.0 if i == 0 else 0.35, "lw": 1.4 if i == 0 else 0.8}
            first = i == 0
            ax[0].plot(t, s[:, Z], label=f"{name} planner ({len(seeds)} seeds)" if first else None, **kw)
            ax[1].plot(t, np.degrees(wrap_angle(s[:, PSI] - setpoints[1])), label=name if first else None, **kw)
            if first:  # commands of the first seed only
                ax[2].plot(t, np.degrees(c[:, 2]), label=f"{name}: stern plane", **kw)
                ax[2].plot(t, np.degrees(c[:, 1]), ls="--", label=f"{name}: rudder", **kw)
                ax[3].plot(t, c[:, 0], label=name, **kw)
    ax[0].axhline(setpoints[0], color="k", lw=0.8, ls=":", label="set-point")
    ax[0].invert_yaxis()
    ax[0].set(ylabel="depth z [m]", title="CEM MPC on Remus100-v0: surrogate (MOGP) vs true-model planner")
    ax[1].axhline(0.0, color="k", lw=0.8, ls=":")
    ax[1].set(ylabel="heading error [deg]")
    ax[2].set(ylabel="fins [deg] (first seed)")
    ax[3].set(ylabel="propeller [rpm]", xlabel="t [s]")
    for a in ax:
        a.legend(fontsize=7, loc="best")
        a.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: "list[str] | None" = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=None, help="saved model directory (default: train one under OUT/model)")
    parser.add_argument("--out", default="cem-out")
    parser.add_argument("--record-seconds", type=float, default=800.0, help="closed-loop training record [s]")
    parser.add_argument("--start-depth", type=float, default=20.0)
    parser.add_argument("--depth-change", type=float, default=5.0, help="set-point minus start depth [m]")
    parser.add_argument("--heading-change", type=float, default=30.0, help="heading set-point [deg]")
    parser.add_argument("--duration", type=float, default=120.0, help="closed-loop run [s]")
    parser.add_argument("--horizon", type=int, default=8, help="planning horizon [steps]")
    parser.add_argument("--candidates", type=int, default=128)
    parser.add_argument("--elites", type=int, default=16)
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--planners", default="surrogate,true")
    parser.add_argument("--pitch-limit", type=float, default=10.0,
                        help="soft pitch constraint of both planners [deg] (the task aborts at 30)")
    parser.add_argument("--rate-weight", type=float, default=0.3, help="action-rate weight of the planners' cost")
    parser.add_argument("--offset-correction", action="store_true",
                        help="offset-free MPC: add the filtered one-step depth/heading prediction errors to the "
                             "predictions (off by default: it did not help in our runs)")
    parser.add_argument("--action-box", choices=("data", "full"), default="data",
                        help="plan within the training commands' range (default, both planners) or all of [-1, 1]")
    parser.add_argument("--seeds", default="0,1,2", help="planner seeds (one closed-loop run each)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the default model's training data")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)

    import torch

    from surrogates.surrogate_vehicles import prepare_model

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model_dir = Path(args.model) if args.model else default_model(out, args.record_seconds, args.seed)
    prepared = prepare_model(str(model_dir))
    dt = prepared.dt
    start = default_state(resolve_params(None), depth=args.start_depth)  # steady cruise
    setpoints = np.array([args.start_depth + args.depth_change, np.radians(args.heading_change)])
    seeds = [int(v) for v in args.seeds.split(",")]
    runs: dict = {}
    summary: dict = {}
    for name in args.planners.split(","):
        runs[name], per_seed = [], []
        for seed in seeds:
            t0 = time.perf_counter()
            args.seed = seed
            run = run_episode(name, args, prepared, dt, start, setpoints)
            runs[name].append(run)
            per_seed.append(summarise(run, setpoints))
            r = per_seed[-1]
            log(f"{name} seed {seed}: return {r['return']:.2f}, depth settles (<1 m) at {r['depth_settle_s']['1.0']} s, "
                f"final |dz| {r['final_abs_depth_error_m']:.3f} m, |dpsi| {r['final_abs_heading_error_deg']:.2f} deg"
                f"{', ' + r['terminated'] if r['terminated'] else ''} ({time.perf_counter() - t0:.0f} s)")
        summary[name] = {"median": median_summary(per_seed), "seeds": dict(zip(map(str, seeds), per_seed))}
    result: dict = {"model": str(model_dir), "model_kind": prepared.spec.name, "dt": dt,
                    "start_state": start.tolist(), "setpoints": {"depth_m": float(setpoints[0]),
                                                                 "heading_deg": float(np.degrees(setpoints[1]))},
                    "planner": {k: getattr(args, k) for k in ("horizon", "candidates", "elites", "iterations",
                                                              "action_box", "pitch_limit", "rate_weight",
                                                              "offset_correction")},
                    "seeds": seeds, "duration_s": args.duration,
                    "planners": summary}
    if "surrogate" in summary and "true" in summary:
        s, t = summary["surrogate"]["median"], summary["true"]["median"]
        result["gap_surrogate_minus_true_median"] = {key: (None if s[key] is None or t[key] is None else s[key] - t[key])
                                                     for key in s}
    plot(runs, setpoints, out / "cem_mpc.png")
    text = json.dumps(result, indent=2)
    atomic_write(out / "cem_mpc.json", lambda f: f.write((text + "\n").encode()))
    print(json.dumps({k: v for k, v in result.items() if k != "planners"}
                     | {"planners": {n: p["median"] for n, p in summary.items()}}, indent=2))
    return result


if __name__ == "__main__":
    main()
