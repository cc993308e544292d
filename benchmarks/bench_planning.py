"""Planning benchmark: model-based control of ``Remus100-v0`` against the PID, on seeded random
set-point schedules never tuned on and on named cases where the water matters; prints one JSON object.

Run: ``python benchmarks/bench_planning.py [--quick] [--out DIR] [--kinds greybox greybox_added_mass rnn1]
[--reporting 20] [--tuning 3] [--named depth_heading speed_heading vertical_current gauss_markov_current]
[--candidates 256 --horizon 24 --iterations 3 --time-budget 0.25] [--workers 2]``. Progress (one line
per trained model and per episode) goes to stderr; stdout holds only the JSON.

Training data
    :func:`remus_env.control_data.collect_control` episodes at 0.5 s (closed loop, random
    depth / heading / rpm set-point schedules with fin and propeller perturbations): full size
    ``--episodes`` 12 x ``--record-seconds`` 600 s, ``--quick`` 4 x 300 s, seed ``--seed``.
    The calibration records are held out as ``bench_horizon.py`` holds them out
    (:func:`surrogates.horizon.split_for_calibration`, 20 %, a larger share where 20 % of a short
    record is under 40 samples); every kind of ``--kinds`` (registry kinds or presets; default
    ``greybox``, ``greybox_added_mass`` -- the structurally wrong grey-box, its added masses off
    by +/-30 % and not identified -- and ``rnn1``) is trained on the rest by
    :func:`surrogates.training.train` with the kind's ``planning`` regressors, its ``quick`` or
    ``full`` budget and its horizon calibration on the held-out records (kinds with a variance).
    The models are saved under ``OUT/models/KIND``.

Schedules (``schedules``, each with its ``split``)
    - ``tuning``: :func:`remus_control.schedules.random_schedule` of seeds ``--tuning-seed0`` ..
      (``--tuning`` of them, default 3): where the best learned kind is chosen (``tuning``);
    - ``reporting``: seeds ``--reporting-seed0`` .. (``--reporting``, default 20), disjoint from
      the tuning seeds (refused otherwise): every headline number is over these;
    - ``named``: :func:`remus_control.schedules.standard_schedules` (``depth_heading``,
      ``speed_heading``, ``vertical_current``, ``gauss_markov_current``; 360 s each) or ``quick``.
    Random schedules have ``--legs`` legs of ``--leg-seconds`` (default 3 x 60 s = 180 s) over
    the envelope (depth 3-95 m with near-surface starts, heading changes up to 180 deg, speed
    1.3-2.0 m/s, combined dive-and-turn legs); every schedule is checked against the envelope
    (:func:`~remus_control.schedules.check_envelope`).

Controllers, each run on every schedule by :func:`remus_control.episode.run_episode` at dt = 0.5 s
    - ``pid``: :class:`remus_control.autopilot.PIDAutopilot`;
    - ``mpc-true``: :func:`remus_control.mpc.make_mpc` on :class:`remus_control.backends.TrueModel`
      (the plant's first-principles model, given the schedule's mean current: the upper bound);
    - ``mpc-KIND``: ``make_mpc`` on :class:`remus_control.backends.SurrogateModel`, naive
      propagation, with the (horizon-calibrated) std where the kind has one. A kind without a
      variance (``rnn1``) plans without the variance penalty and with its constraints on the
      mean: skipped by design here (``MPC`` itself refuses a variance penalty on it).
    Every MPC: CEM (iCEM: coloured noise ``--noise-beta``, kept elites) with ``--candidates`` x
    ``--horizon`` x ``--iterations``, a per-step ``--time-budget`` after which no further
    iteration starts, the rate-damping inner loop, the planner's rate limit on the fins
    (``--fin-step-deg``, default 1 deg per step: the candidates are projected onto plans whose fin
    offsets change by at most that per step), the objective's rate term on the applied actions
    (``--rate-weight``, default 3), the heading term's weight (``--heading-weight``, default 3) and
    the fin-rate term (``--fin-rate-weight`` per degree beyond 1 deg
    per step, default 0), the variance penalty
    (``--variance-weight``), the chance constraints (pitch 25 deg, depth 0.5-99 m, at 2 sigma) and
    the training-range constraint, with the PID as the fallback of a step whose every candidate
    violates a constraint (``fallbacks``: the steps and reasons).

Metrics (``controllers.CTRL.schedules.SCHED``): :func:`remus_control.metrics.tracking_metrics`
    (per channel the mean and p90 |error| over every segment's second half, settle times, fin
    rate and effort, termination, return), ``wall_seconds``, ``fallbacks`` and ``episode_file``.

Report (``report.CTRL``), over the reporting schedules: per channel (depth m, heading deg,
    speed m/s) the median and worst of the mean |error|, the median p90 and settle time; the
    median fin rate, fin effort, plan seconds per step and return (a secondary column);
    terminations; fallback steps. ``gap_closed.CHANNEL``: the share of the PID -> true-model-MPC
    gap closed on the median, (median_pid - median_ctrl) / (median_pid - median_true) (1: as
    good as the true model, 0: as the PID, negative: worse than the PID), and the median of
    that share per schedule (``per_schedule_median``). ``named.SCHED.CTRL``: the same channels
    per named case.

Bars (``bars``), for the best learned kind (``tuning.best_kind``: the lowest median of
    depth / PID depth + heading / PID heading error over the tuning schedules, among those with
    no termination there) and for ``greybox_added_mass`` (when trained): ``completes`` (no
    termination on any reporting schedule), ``below_pid`` (median depth and heading errors
    below the PID's), ``gap_half`` (>= 0.5 of the gap closed on depth and heading),
    ``fin_rate`` (median <= 1 deg per step), ``plan_time`` (median <= 0.25 s per step; the
    machine's load is the reader's to judge, ``machine``).

Outputs (``--out``, default ``bench-out/planning``): ``planning.json`` (the JSON printed);
    ``planning_SCHED.png`` for each named case and for the reporting schedule where each bar's
    kind has its worst depth and its worst heading error (rows sharing t: depth, set-point
    dashed, y down; heading; rudder (solid) and stern plane (dotted); propeller; one colour per
    controller); ``episodes/CTRL_SCHED.json`` per episode (:meth:`remus_control.episode.Episode.to_dict`)
    and ``episodes/CTRL_SCHED.metrics.json`` (its metrics, written as each episode ends).
    Files are written atomically and as strict JSON (:func:`remus_env.files.write_json`).

The vehicle (``--params``, default the nominal Appendix B set): a parameter set of
    :data:`remus_env.params.PARAMETER_SETS` (e.g. ``payload``: heavier, 9 N heavy in water,
    30 % more axial drag, the rudder at 60 % of its effectiveness) is the plant of every episode,
    the vehicle of the training data and the true-model MPC's model; the PID (and the MPC's
    fallback) stay tuned for the nominal vehicle. ``--episodes 2 --record-seconds 300`` keeps the
    data to 10 minutes of the vehicle.

Other options: ``--threads`` (torch threads per process), ``--workers`` (episode processes),
``--resume`` (an interrupted run goes on: the episodes whose files exist are read back, not flown again;
the caller keeps the command the same).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from remus_env.files import dumps, write_json
from remus_env.timing import median_time

SAMPLE_TIME = 0.5
#: the least samples of a held-out calibration tail (as surrogates.horizon.split_for_calibration)
CALIBRATION_SAMPLES = 40
DEFAULT_KINDS = ("greybox", "greybox_added_mass", "rnn1")
STRUCTURALLY_WRONG = "greybox_added_mass"
#: the bars' thresholds
GAP_SHARE = 0.5
FIN_RATE_DEG = 1.0
PLAN_LIMIT_S = 0.25
#: the channels: (name, key of the mean |error|, key of the p90, key of the settle time)
CHANNELS = (("depth", "depth_abs_error_m", "depth_p90_error_m", "depth_settle_s"),
            ("heading", "heading_abs_error_deg", "heading_p90_error_deg", "heading_settle_s"),
            ("speed", "speed_abs_error_mps", "speed_p90_error_mps", "speed_settle_s"))


def fmt(value: "float | None", spec: str) -> str:
    """``value`` formatted, or "n/a" (a run that ended before the window)."""
    return "n/a" if value is None else format(value, spec)


def log(msg: str) -> None:
    print(f"[bench_planning {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def named_schedules(names: Sequence[str]) -> dict[str, Any]:
    """The named schedules (``quick`` or those of :func:`standard_schedules`), by name."""
    from remus_control.schedules import quick_schedule, standard_schedules

    standard = standard_schedules()
    out = {}
    for name in names:
        if name == "quick":
            out[name] = quick_schedule()
        elif name in standard:
            out[name] = standard[name]
        else:
            raise SystemExit(f"bench_planning: unknown schedule {name!r}; choose from {[*standard, 'quick']}")
    return out


def calibration_split(data: Sequence[Any]) -> tuple[list, list, float]:
    """(training records, calibration records, fraction): :func:`surrogates.horizon.split_for_calibration`
    at 20 %; where fewer than 5 records are each too short for a 40-sample tail at 20 %, the
    smallest fraction that leaves 40 (at most a half)."""
    from surrogates.horizon import split_for_calibration

    try:
        return (*split_for_calibration(data, 0.2), 0.2)
    except ValueError:
        shortest = min(len(d) for d in data)
        fraction = (CALIBRATION_SAMPLES + 0.5) / shortest
        if len(data) >= 5 or fraction >= 0.5:
            raise
        return (*split_for_calibration(data, fraction, CALIBRATION_SAMPLES), fraction)


def predict_seconds(backend: Any, schedule: Any, horizon: int, candidates: int = 256) -> float:
    """Median wall time [s] of one ``backend.predict`` of ``candidates`` x ``horizon`` random actions
    (with the MPC's inner loop) from the start of ``schedule``."""
    from remus_control.backends import History
    from remus_control.mpc import RATE_DAMPING

    history = History()
    history.start(schedule.start_state(), np.asarray(schedule.start_command, dtype=float))
    actions = np.random.default_rng(0).uniform(-1, 1, (candidates, horizon, 3))
    return median_time(lambda: backend.predict(history, actions, RATE_DAMPING), repeats=3)


def figure(path: Path, episodes: Sequence[Any], schedule: Any, title: str = "") -> None:
    """Depth, heading, fins and rpm over time of ``episodes`` (one colour each) on ``schedule``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from remus_env.files import save_figure
    from remus_env.state import PSI, Z

    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    t_sp = np.linspace(0.0, schedule.duration, int(round(schedule.duration / SAMPLE_TIME)) + 1)
    sp = schedule(t_sp)
    axes[0].plot(t_sp, sp[:, 0], "k--", lw=1.0, label="set-point")
    axes[1].plot(t_sp, np.degrees(np.unwrap(sp[:, 1])), "k--", lw=1.0, label="set-point")
    for i, ep in enumerate(episodes):
        c = f"C{i}"
        t, s, cmd = np.asarray(ep.t), np.asarray(ep.states), np.asarray(ep.commands)
        label = ep.controller + (f" ({ep.termination})" if ep.termination else "")
        axes[0].plot(t, s[:, Z], color=c, lw=1.2, label=label)
        axes[1].plot(t, np.degrees(np.unwrap(s[:, PSI])), color=c, lw=1.2, label=label)
        axes[2].plot(t, np.degrees(cmd[:, 1]), color=c, lw=1.0, label=f"{ep.controller} rudder")
        axes[2].plot(t, np.degrees(cmd[:, 2]), color=c, lw=1.0, ls=":", label=f"{ep.controller} stern")
        axes[3].plot(t, cmd[:, 0], color=c, lw=1.0, label=label)
    axes[0].invert_yaxis()
    for ax, ylabel in zip(axes, ("depth z [m]", "heading psi [deg]", "fins [deg] (rudder -, stern :)", "propeller [rpm]")):
        ax.set_ylabel(ylabel, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    axes[2].legend(fontsize=6, ncol=2, loc="best")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"planning benchmark: schedule {schedule.name!r}{' -- ' + title if title else ''}", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)


# ----------------------------------------------------------------------------- the controllers
def build_controller(name: str, schedule: Any, cfg: dict[str, Any]) -> Any:
    """A fresh controller ``name`` (``pid``, ``mpc-true`` or ``mpc-KIND``) for ``schedule`` from the
    benchmark's configuration ``cfg`` (the JSON's ``config`` plus ``model_dirs``)."""
    from remus_control.autopilot import PIDAutopilot
    from remus_control.backends import SurrogateModel, TrueModel
    from remus_control.mpc import make_mpc
    from remus_control.objective import TrackingObjective

    if name == "pid":
        return PIDAutopilot(SAMPLE_TIME)
    if name == "mpc-true":
        backend: Any = TrueModel(SAMPLE_TIME, params=cfg["params"], current=schedule.mean_current)
    else:
        backend = SurrogateModel(cfg["model_dirs"][name[len("mpc-"):]], variance=True)
    objective = TrackingObjective(fin_rate_weight=cfg["fin_rate_weight"], rate_weight=cfg.get("rate_weight", 0.3),
                                  w_heading=cfg.get("heading_weight", 1.0),
                                  uncertainty_weight=cfg["variance_weight"] if backend.has_variance else 0.0)
    mpc = make_mpc(backend, horizon=cfg["horizon"], candidates=cfg["candidates"], iterations=cfg["iterations"],
                   seed=cfg["seed"], objective=objective, name=name, time_budget=cfg["time_budget"],
                   noise_beta=cfg["noise_beta"], fin_step_deg=cfg.get("fin_step_deg"))
    return mpc


def run_job(job: tuple[str, dict[str, Any], dict[str, Any], str]) -> tuple[str, str, dict[str, Any], dict[str, Any]]:
    """Fly controller ``job[0]`` through the schedule ``job[1]`` (its dict) with the configuration
    ``job[2]``, writing the episode to ``job[3]``: (controller, schedule name, metrics, episode dict)."""
    import torch

    from remus_control.episode import run_episode
    from remus_control.metrics import tracking_metrics
    from remus_control.schedules import Schedule

    name, sched_dict, cfg, episode_path = job
    torch.set_num_threads(cfg["threads"])
    schedule = Schedule.from_dict(sched_dict)
    controller = build_controller(name, schedule, cfg)
    t0 = time.perf_counter()
    ep = run_episode(controller, schedule, SAMPLE_TIME, params=cfg["params"])
    wall = time.perf_counter() - t0
    m = tracking_metrics(ep, schedule)
    fallbacks = list(getattr(controller, "fallbacks", []))
    m.update({"wall_seconds": wall, "episode_file": episode_path, "fallback_steps": len(fallbacks),
              "fallbacks": [[int(k), str(r)] for k, r in fallbacks[:50]]})
    d = ep.to_dict()
    write_json(Path(episode_path), d)
    write_json(Path(episode_path).with_suffix(".metrics.json"), m)
    return name, schedule.name, m, d


# ----------------------------------------------------------------------------- the report
def _median(values: Sequence["float | None"]) -> "float | None":
    v = [float(x) for x in values if x is not None]
    return statistics.median(v) if v else None


def _worst(values: Sequence["float | None"]) -> "float | None":
    """The largest value; None where any run has none (it ended before the window: worst of all)."""
    if not values or any(x is None for x in values):
        return None
    return float(max(values))  # type: ignore[type-var]


def gap_share(ctrl: "float | None", pid: "float | None", true: "float | None") -> "float | None":
    """(pid - ctrl) / (pid - true): the share of the PID -> true-model gap closed (None where a
    value is missing or the true model is no better than the PID)."""
    if ctrl is None or pid is None or true is None or pid - true <= 1e-12:
        return None
    return (pid - ctrl) / (pid - true)


def report(controllers: dict[str, Any], names: Sequence[str]) -> dict[str, Any]:
    """Per controller: the aggregates over the schedules ``names`` (module docstring)."""
    out: dict[str, Any] = {}
    for ctrl, entry in controllers.items():
        runs = [entry["schedules"][n] for n in names if n in entry["schedules"]]
        row: dict[str, Any] = {"runs": len(runs), "terminations": sum(bool(m["termination"]) for m in runs),
                               "terminated": [m["schedule"] for m in runs if m["termination"]],
                               "fallback_steps": sum(m.get("fallback_steps", 0) for m in runs)}
        for channel, key, p90, settle in CHANNELS:
            values = [m[key] for m in runs]
            row[channel] = {"median": _median(values), "worst": _worst(values),
                            "p90_median": _median([m[p90] for m in runs]),
                            "settle_s_median": _median([m[settle] for m in runs]),
                            "unsettled": sum(m[channel + "_unsettled"] for m in runs)}
        for key in ("fin_rate_deg", "fin_effort_deg2", "plan_seconds_median", "return", "max_abs_pitch_deg"):
            row[key + "_median"] = _median([m[key] for m in runs])
        row["max_abs_pitch_deg_worst"] = _worst([m["max_abs_pitch_deg"] for m in runs])
        out[ctrl] = row
    if "pid" in out and "mpc-true" in out:
        for ctrl, row in out.items():
            row["gap_closed"] = {}
            for channel, key, _, _ in CHANNELS:
                per = [gap_share(controllers[ctrl]["schedules"][n][key], controllers["pid"]["schedules"][n][key],
                                 controllers["mpc-true"]["schedules"][n][key]) for n in names]
                row["gap_closed"][channel] = {
                    "of_medians": gap_share(row[channel]["median"], out["pid"][channel]["median"],
                                            out["mpc-true"][channel]["median"]),
                    "per_schedule_median": _median(per)}
    return out


def tuning_choice(controllers: dict[str, Any], kinds: Sequence[str], names: Sequence[str]) -> dict[str, Any]:
    """The best learned kind on the tuning schedules (module docstring)."""
    scores: dict[str, Any] = {}
    for kind in kinds:
        runs = [controllers[f"mpc-{kind}"]["schedules"][n] for n in names]
        pid = [controllers["pid"]["schedules"][n] for n in names]
        terminated = sum(bool(m["termination"]) for m in runs)
        ratios = []
        for m, p in zip(runs, pid):
            if m["depth_abs_error_m"] is None or m["heading_abs_error_deg"] is None:
                ratios.append(float("inf"))
            else:
                ratios.append(m["depth_abs_error_m"] / max(p["depth_abs_error_m"], 1e-6)
                              + m["heading_abs_error_deg"] / max(p["heading_abs_error_deg"], 1e-6))
        scores[kind] = {"terminations": terminated, "score": float(np.median(ratios)) if ratios else None}
    ok = [k for k in kinds if scores[k]["terminations"] == 0 and scores[k]["score"] is not None]
    pool = ok or list(kinds)
    best = min(pool, key=lambda k: (scores[k]["score"] if scores[k]["score"] is not None else float("inf")))
    return {"schedules": list(names), "scores": scores, "best_kind": best,
            "rule": "lowest median of depth/PID depth + heading/PID heading error, among kinds with no termination"}


def bars(rep: dict[str, Any], kinds: Sequence[str]) -> dict[str, Any]:
    """The ``bars`` section (module docstring) from the reporting schedules' report."""
    out: dict[str, Any] = {"thresholds": {"gap_share": GAP_SHARE, "fin_rate_deg": FIN_RATE_DEG,
                                          "plan_seconds": PLAN_LIMIT_S}}
    for kind in kinds:
        row, pid = rep[f"mpc-{kind}"], rep["pid"]
        b: dict[str, Any] = {"completes": row["terminations"] == 0, "terminations": row["terminations"]}
        below = {}
        gap = {}
        for channel in ("depth", "heading"):
            mine, theirs = row[channel]["median"], pid[channel]["median"]
            below[channel] = {"mpc": mine, "pid": theirs, "passed": mine is not None and theirs is not None
                              and mine < theirs}
            share = row["gap_closed"][channel]["of_medians"]
            gap[channel] = {"share": share, "passed": share is not None and share >= GAP_SHARE}
        b["below_pid"] = {**below, "passed": all(v["passed"] for v in below.values())}
        b["gap_half"] = {**gap, "passed": all(v["passed"] for v in gap.values())}
        fr = row["fin_rate_deg_median"]
        b["fin_rate"] = {"median_deg": fr, "passed": fr is not None and fr <= FIN_RATE_DEG}
        pt = row["plan_seconds_median_median"]
        b["plan_time"] = {"median_seconds": pt, "passed": pt is not None and pt <= PLAN_LIMIT_S}
        b["passed"] = bool(b["completes"] and b["below_pid"]["passed"] and b["gap_half"]["passed"]
                           and b["fin_rate"]["passed"] and b["plan_time"]["passed"])
        out[kind] = b
    return out


# ----------------------------------------------------------------------------- main
def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 x 300 s of training data and quick training settings")
    ap.add_argument("--out", default="bench-out/planning", help="output folder (default bench-out/planning)")
    ap.add_argument("--kinds", nargs="+", default=list(DEFAULT_KINDS))
    ap.add_argument("--named", "--schedules", dest="named", nargs="*", default=None,
                    help="named schedules: of standard_schedules() (default: all), or quick")
    ap.add_argument("--reporting", type=int, default=20, help="reporting random schedules (default 20)")
    ap.add_argument("--reporting-seed0", type=int, default=0, help="their first seed (default 0)")
    ap.add_argument("--tuning", type=int, default=3, help="tuning random schedules (default 3)")
    ap.add_argument("--tuning-seed0", type=int, default=1000, help="their first seed (default 1000)")
    ap.add_argument("--legs", type=int, default=3, help="legs of a random schedule (default 3)")
    ap.add_argument("--leg-seconds", type=float, default=60.0, help="length of each [s] (default 60)")
    ap.add_argument("--episodes", type=int, default=None, help="training episodes (default 12, quick 4)")
    ap.add_argument("--record-seconds", type=float, default=None, help="length of each (default 600, quick 300)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--candidates", type=int, default=256)
    ap.add_argument("--horizon", type=int, default=24)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--time-budget", type=float, default=0.25, help="planning seconds per step (default 0.25)")
    ap.add_argument("--noise-beta", type=float, default=2.0, help="iCEM's coloured-noise exponent (default 2)")
    ap.add_argument("--fin-rate-weight", type=float, default=0.0,
                    help="cost per deg of fin change per step beyond 1 deg (default 0)")
    ap.add_argument("--fin-step-deg", type=float, default=1.0,
                    help="the planner's rate limit on the planned fins [deg per step] (default 1; 0: none)")
    ap.add_argument("--heading-weight", type=float, default=3.0, help="weight of the heading term (default 3)")
    ap.add_argument("--rate-weight", type=float, default=3.0,
                    help="weight of the squared change of the applied actions per step (default 3)")
    ap.add_argument("--variance-weight", type=float, default=0.5,
                    help="the variance penalty of kinds with a variance (default 0.5)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per process (default 1)")
    ap.add_argument("--workers", type=int, default=1, help="episode processes (default 1)")
    ap.add_argument("--params", default=None,
                    help="parameter set of the vehicle (the data's and the plant's; e.g. payload); the PID stays "
                         "tuned for the nominal vehicle")
    ap.add_argument("--resume", action="store_true",
                    help="reuse the episodes (and their metrics) already in OUT/episodes from the same command")
    args = ap.parse_args(argv)
    for key in ("candidates", "horizon", "iterations", "workers", "threads", "legs"):
        if getattr(args, key) < 1:
            ap.error(f"--{key.replace('_', '-')} must be >= 1")
    if args.reporting < 0 or args.tuning < 0:
        ap.error("--reporting and --tuning must be >= 0")
    tuning_seeds = list(range(args.tuning_seed0, args.tuning_seed0 + args.tuning))
    reporting_seeds = list(range(args.reporting_seed0, args.reporting_seed0 + args.reporting))
    shared = sorted(set(tuning_seeds) & set(reporting_seeds))
    if shared:
        raise SystemExit(f"bench_planning: tuning and reporting seeds must be disjoint; both hold {shared}")
    if not (np.isfinite(args.fin_step_deg) and args.fin_step_deg >= 0):
        raise SystemExit(f"bench_planning: --fin-step-deg must be >= 0 degrees (0: no limit), got {args.fin_step_deg}")

    import torch

    torch.set_num_threads(args.threads)
    from remus_control.mpc import RATE_DAMPING
    from remus_control.objective import TrackingObjective
    from remus_control.schedules import check_envelope, random_schedule, standard_schedules
    from remus_env.control_data import collect_control
    from remus_env.files import machine_info
    from remus_env.params import resolve_params
    from surrogates.registry import resolve
    from surrogates.training import Calibrate
    from surrogates.training import train as train_model

    try:
        for kind in args.kinds:
            resolve(kind)
        resolve_params(args.params)
    except ValueError as e:
        raise SystemExit(f"bench_planning: {e}") from None
    t_start = time.perf_counter()
    split: dict[str, str] = {}
    schedules: dict[str, Any] = {}
    try:
        for seed in tuning_seeds:
            s = random_schedule(seed, legs=args.legs, leg_seconds=args.leg_seconds)
            schedules[s.name], split[s.name] = s, "tuning"
        for seed in reporting_seeds:
            s = random_schedule(seed, legs=args.legs, leg_seconds=args.leg_seconds)
            schedules[s.name], split[s.name] = s, "reporting"
    except ValueError as e:
        raise SystemExit(f"bench_planning: {e}") from None
    for name, s in named_schedules(list(standard_schedules()) if args.named is None else args.named).items():
        schedules[name], split[name] = s, "named"
    for s in schedules.values():
        try:
            check_envelope(s)
        except ValueError as e:
            raise SystemExit(f"bench_planning: {e}") from None
    episodes = args.episodes or (4 if args.quick else 12)
    seconds = args.record_seconds or (300.0 if args.quick else 600.0)
    out = Path(args.out)
    (out / "episodes").mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()
    data = collect_control(episodes, sample_time=SAMPLE_TIME, record_seconds=seconds, seed=args.seed,
                           params=args.params)
    train, held, fraction = calibration_split(data)
    n_train, n_held = sum(len(d) for d in train), sum(len(d) for d in held)
    collect_s = time.perf_counter() - t0
    log(f"data: {episodes} episodes of {seconds:g} s -> {len(train)} training + {len(held)} calibration records, "
        f"{n_train} training samples ({collect_s:.1f} s)")
    cfg: dict[str, Any] = {
        "episodes": episodes, "record_seconds": seconds, "sample_time": SAMPLE_TIME, "seed": args.seed,
        "kinds": list(args.kinds), "tuning_seeds": tuning_seeds, "reporting_seeds": reporting_seeds,
        "legs": args.legs, "leg_seconds": args.leg_seconds, "planner": "cem", "candidates": args.candidates,
        "horizon": args.horizon, "horizon_seconds": args.horizon * SAMPLE_TIME, "iterations": args.iterations,
        "time_budget": args.time_budget, "noise_beta": args.noise_beta, "fin_rate_weight": args.fin_rate_weight,
        "fin_step_deg": args.fin_step_deg or None, "rate_weight": args.rate_weight,
        "heading_weight": args.heading_weight, "variance_weight": args.variance_weight, "threads": args.threads,
        "workers": args.workers,
        "params": args.params,
        "objective": TrackingObjective(fin_rate_weight=args.fin_rate_weight, rate_weight=args.rate_weight,
                                       w_heading=args.heading_weight).to_dict(),
        "inner_loop": RATE_DAMPING.to_dict()}
    doc: dict[str, Any] = {
        "benchmark": "planning", "quick": args.quick, "config": cfg, "machine": machine_info(),
        "data": {"records": len(data), "calibration_fraction": fraction, "training_records": len(train),
                 "calibration_records": len(held), "training_samples": int(n_train),
                 "calibration_samples": int(n_held), "training_minutes": n_train * SAMPLE_TIME / 60.0,
                 "vehicle_minutes": (n_train + n_held) * SAMPLE_TIME / 60.0, "collect_seconds": collect_s},
        "models": {},
        "schedules": {name: {**s.to_dict(), "split": split[name]} for name, s in schedules.items()},
        "controllers": {},
    }

    from remus_control.backends import SurrogateModel

    probe = next(iter(schedules.values()))
    model_dirs: dict[str, str] = {}
    for kind in args.kinds:
        log(f"training {kind} ...")
        model = train_model(kind, train, narx="planning", budget="quick" if args.quick else "full", seed=args.seed,
                            calibrate=Calibrate(args.horizon, held=held, if_variance=True))
        path = out / "models" / kind
        model.save(path)
        model_dirs[kind] = str(path)
        backend = SurrogateModel(model, variance=True)
        roll_s = predict_seconds(backend, probe, args.horizon, args.candidates)
        doc["models"][kind] = {"train_seconds": model.provenance["train_seconds"],
                               "calibration_seconds": model.provenance.get("calibration_seconds", 0.0),
                               "has_variance": backend.has_variance, "calibrated": backend.calibration is not None,
                               "rollout_seconds": roll_s, "directory": str(path)}
        log(f"{kind}: trained; variance {backend.has_variance}, calibrated {backend.calibration is not None}; "
            f"{args.candidates} x {args.horizon} predict {roll_s * 1e3:.1f} ms")
    cfg["model_dirs"] = model_dirs

    names = ["pid", "mpc-true", *(f"mpc-{k}" for k in args.kinds)]
    jobs = [(name, s.to_dict(), cfg, str(out / "episodes" / f"{name}_{sname}.json"))
            for sname, s in schedules.items() for name in names]
    results = []
    if args.resume:  # the episodes a previous run of the same command finished
        import json

        todo = []
        for job in jobs:
            episode, metrics = Path(job[3]), Path(job[3]).with_suffix(".metrics.json")
            if episode.exists() and metrics.exists():
                m = json.loads(metrics.read_text())
                results.append((job[0], m["schedule"], m, json.loads(episode.read_text())))
            else:
                todo.append(job)
        log(f"resuming: {len(results)} episodes recorded, {len(todo)} to run")
        jobs = todo
    if args.workers == 1:
        iterator: Any = map(run_job, jobs)
    else:
        import multiprocessing

        pool = multiprocessing.get_context("spawn").Pool(args.workers)
        iterator = pool.imap(run_job, jobs)
    try:
        for name, sname, m, d in iterator:
            results.append((name, sname, m, d))
            log(f"{name} on {sname}: |depth| {fmt(m['depth_abs_error_m'], '.3f')} m, |heading| "
                f"{fmt(m['heading_abs_error_deg'], '.2f')} deg, fin rate {fmt(m['fin_rate_deg'], '.2f')} deg, plan "
                f"{m['plan_seconds_median'] * 1e3:.1f} ms/step, fallbacks {m['fallback_steps']}"
                f"{', ' + m['termination'] if m['termination'] else ''} ({m['wall_seconds']:.1f} s)")
    finally:
        if args.workers != 1:
            pool.close()
            pool.join()
    from remus_control.episode import Episode

    recorded: dict[str, dict[str, Any]] = {sname: {} for sname in schedules}
    for name, sname, m, d in results:
        doc["controllers"].setdefault(name, {"schedules": {}})["schedules"][sname] = m
        recorded[sname][name] = Episode.from_dict(d)
    doc["config"] = {k: v for k, v in cfg.items() if k != "model_dirs"}
    by_split = {key: [n for n in schedules if split[n] == key] for key in ("tuning", "reporting", "named")}
    learned = list(args.kinds)
    doc["tuning"] = tuning_choice(doc["controllers"], learned, by_split["tuning"]) if by_split["tuning"] else None
    doc["report"] = report(doc["controllers"], by_split["reporting"]) if by_split["reporting"] else None
    doc["named"] = {n: report(doc["controllers"], [n]) for n in by_split["named"]}
    bar_kinds = []
    if doc["tuning"] is not None:
        bar_kinds.append(doc["tuning"]["best_kind"])
    if STRUCTURALLY_WRONG in learned and STRUCTURALLY_WRONG not in bar_kinds:
        bar_kinds.append(STRUCTURALLY_WRONG)
    doc["bars"] = bars(doc["report"], bar_kinds) if doc["report"] is not None else None

    files: dict[str, Any] = {"json": str(out / "planning.json"), "figures": [],
                             "episodes": [str(out / "episodes" / f"{n}_{s}.json") for s in schedules for n in names]}
    figures = {n: "" for n in by_split["named"]}
    for kind in bar_kinds if by_split["reporting"] else ():
        for channel, key, _, _ in CHANNELS[:2]:
            runs = doc["controllers"][f"mpc-{kind}"]["schedules"]
            worst = max(by_split["reporting"], key=lambda n: float("inf") if runs[n][key] is None else runs[n][key])
            figures.setdefault(worst, f"worst {channel} of mpc-{kind}")
    for sname, title in figures.items():
        path = out / f"planning_{sname}.png"
        figure(path, [recorded[sname][n] for n in names], schedules[sname], title)
        files["figures"].append(str(path))
    doc["files"] = files
    doc["wall_seconds"] = time.perf_counter() - t_start
    write_json(out / "planning.json", doc)
    sys.stdout.write(dumps(doc))
    sys.stdout.flush()
    if doc["bars"]:
        passed = {k: v["passed"] for k, v in doc["bars"].items() if k != "thresholds"}
        log(f"done in {doc['wall_seconds']:.0f} s: bars {passed}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
