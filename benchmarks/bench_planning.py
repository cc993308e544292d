"""Planning benchmark: model-based control of ``Remus100-v0`` on every model kind; prints one JSON object.

Run: ``python benchmarks/bench_planning.py [--quick] [--out DIR] [--kinds greybox rnn1 mogp_fitc]
[--schedules depth_heading speed_heading current | quick] [--planner cem|mppi] ...``. Progress
(one line per trained model and per episode) goes to stderr; stdout holds only the JSON.

Training data
    :func:`remus_env.control_data.collect_control` episodes at 0.5 s (closed loop, random
    depth / heading / rpm set-point schedules with fin and propeller perturbations): full size
    ``--episodes`` 12 x ``--record-seconds`` 600 s, ``--quick`` 4 x 300 s, seed ``--seed``.
    The calibration records are held out as ``bench_horizon.py`` holds them out
    (:func:`surrogates.horizon.split_for_calibration`, 20 %: every 5th episode, or the tail of
    each record with fewer than 5, a larger share where 20 % of a short record is under 40
    samples: ``data.calibration_fraction``); every kind of ``--kinds`` (default ``greybox rnn1 mogp_fitc``)
    is trained on the rest by :func:`surrogates.training.train` as ``bench_horizon.py`` trains it
    (the kind's ``planning`` regressors, its ``quick`` or ``full`` budget, and its horizon
    calibration on the held-out records). The grey-box's nominal physics is the budget's
    :data:`surrogates.registry.PLANNING_NOMINAL` (``perturbed:0.3:1``): the 22 hydrodynamic and
    fin coefficients off by +/-30 %, which the grey-box identifies from the data.
    Reported (``data``): records, training and calibration samples, minutes of vehicle data;
    (``models``) per kind its training and calibration seconds.

Controllers, each run on every schedule by :func:`remus_control.episode.run_episode` at dt = 0.5 s
    - ``pid``: :class:`remus_control.autopilot.PIDAutopilot` (the cascaded PID baseline);
    - ``mpc-true``: :func:`remus_control.mpc.make_mpc` on :class:`remus_control.backends.TrueModel`
      (the first-principles model that is the plant, knowing the schedule's current: the upper
      bound of model-based control);
    - ``mpc-KIND`` per trained kind: ``make_mpc`` on :class:`remus_control.backends.SurrogateModel`
      (naive propagation, means only: ``variance=False``).

    Every MPC plans with ``--planner`` (cem or mppi, default cem), ``--candidates`` (256)
    sequences over ``--horizon`` (24 steps = 12 s), ``--iterations`` (3) planner iterations per
    control step, planner seed ``--seed``, the default :class:`~remus_control.objective.TrackingObjective`
    and rate-damping inner loop. Slow kinds plan with fewer iterations: each kind's 256 x
    ``--horizon`` means-only ``backend.predict`` (with the inner loop, as the MPC calls it) is
    timed once (:func:`timing.median_time`, 3 repeats after a warm-up; ``models.KIND.rollout_seconds_256``),
    and a kind above 0.05 s plans with ``min(--iterations, --fast-iterations)`` (default 1)
    iterations (``models.KIND.iterations``; ``models.KIND.fast``). A fresh controller is built for
    each episode, so runs are independent of their order.

Schedules (``--schedules``): :func:`remus_control.schedules.standard_schedules` (default: all of
    ``depth_heading``, ``speed_heading``, ``current``; 360 s each), or ``quick``
    (:func:`~remus_control.schedules.quick_schedule`, 60 s: for tests).

Metrics (``controllers.CTRL.schedules.SCHED``): :func:`remus_control.metrics.tracking_metrics` of the
    episode (its per-segment list included), plus ``wall_seconds`` (the episode's wall time) and
    ``episode_file``; ``controllers.CTRL.summary``: :func:`remus_control.metrics.summary` over the
    schedules (means of the floats, sums of the counts); ``controllers.CTRL.plan_seconds_median``:
    the median ``act`` wall time over every step of every schedule; ``controllers.CTRL.iterations``.

Bars (``bars``), computed from those numbers, each with the numbers it compares. "Mean |error|" is
    the metrics' ``depth_abs_error_m`` / ``heading_abs_error_deg``: the mean over segments of
    the mean |error| over each segment's second half (after settling); a missing value (a run
    that terminated before it) fails its bar.

    - ``true_mpc_beats_pid``: per schedule, mpc-true's mean |depth error| and mean |heading error|
      both below the PID's (``schedules.SCHED.{depth,heading}`` with both values and ``passed``);
      ``passed``: on every schedule.
    - ``surrogates.KIND``: per schedule, (a) ``return_within_10pct``: |return - mpc-true's return|
      <= 0.1 |mpc-true's return| (the return is the sum of the depth-heading task rewards, each
      at most 1, so a terminated run also scores low); (b) ``depth_ok``: mean |depth error| <= 0.3 m;
      (c) ``heading_ok``: mean |heading error| <= 3 deg; ``passed`` per schedule (all three) and
      over all schedules.
    - ``plan_time``: ``limit_seconds`` 0.1 (real time at 0.5 s with margin for the plant), per
      controller the median plan seconds per step (``median_seconds``), and per kind whether it is
      within the limit (``within_limit``).
    - ``best_kind``: the kind with the highest mean return over the schedules (``best_return``;
      ``mean_return`` per kind).
    - ``passed``: true_mpc_beats_pid and the best kind's bars and plan time (the targets are
      those of the best surrogate; every kind's own are beside it); ``thresholds``: the
      numbers above.

Outputs (``--out``, default ``bench-out/planning``)
    ``planning.json`` (the JSON printed: config, machine, data, models, schedules, controllers,
    bars, files, wall seconds); ``planning_SCHED.png`` per schedule (rows sharing t: depth with
    the set-point dashed, y down; heading [deg] with its set-point dashed; rudder (solid) and
    stern plane (dotted) [deg]; propeller [rpm]; one colour per controller); ``episodes/CTRL_SCHED.json``
    per episode (:meth:`remus_control.episode.Episode.to_dict`, so figures can be redrawn:
    :func:`figure` takes the episodes). Every file is written atomically (temporary file and
    rename) and strict JSON (NaN / inf become null, :func:`remus_env.files.write_json`), so a rerun over an
    existing folder replaces it file by file, and an interrupted one leaves whole files.

Other options: ``--threads`` (torch threads), ``--progress`` (a tqdm bar per episode on stderr).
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

#: a kind whose 256-candidate means-only predict takes longer than this [s] plans with --fast-iterations
FAST_THRESHOLD_S = 0.05
#: the bars
RETURN_TOLERANCE = 0.10
DEPTH_BAR_M = 0.3
HEADING_BAR_DEG = 3.0
PLAN_LIMIT_S = 0.1
SAMPLE_TIME = 0.5
#: the least samples of a held-out calibration tail (as surrogates.horizon.split_for_calibration)
CALIBRATION_SAMPLES = 40
DEFAULT_KINDS = ("greybox", "rnn1", "mogp_fitc")


def fmt(value: "float | None", spec: str) -> str:
    """``value`` formatted, or "n/a" (a run that ended before the window)."""
    return "n/a" if value is None else format(value, spec)


def log(msg: str) -> None:
    print(f"[bench_planning {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def schedules_for(names: Sequence[str]) -> dict[str, Any]:
    """The schedules named (``quick`` or those of :func:`standard_schedules`), by name."""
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


def figure(path: Path, episodes: Sequence[Any], schedule: Any) -> None:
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
    fig.suptitle(f"planning benchmark: schedule {schedule.name!r}", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)


def _below(a: "float | None", b: "float | None") -> bool:
    return a is not None and b is not None and a < b


def _at_most(a: "float | None", limit: float) -> bool:
    return a is not None and a <= limit


def bars(controllers: dict[str, Any], kinds: Sequence[str], schedules: Sequence[str]) -> dict[str, Any]:
    """The ``bars`` section (module docstring) from the per-controller results."""
    pid, true = controllers["pid"]["schedules"], controllers["mpc-true"]["schedules"]
    beats: dict[str, Any] = {"schedules": {}}
    for s in schedules:
        row = {}
        for name, key in (("depth", "depth_abs_error_m"), ("heading", "heading_abs_error_deg")):
            row[name] = {"key": key, "mpc-true": true[s][key], "pid": pid[s][key],
                         "passed": _below(true[s][key], pid[s][key])}
        row["passed"] = all(row[n]["passed"] for n in ("depth", "heading"))
        beats["schedules"][s] = row
    beats["passed"] = all(r["passed"] for r in beats["schedules"].values())

    surrogates: dict[str, Any] = {}
    for kind in kinds:
        runs = controllers[f"mpc-{kind}"]["schedules"]
        per = {}
        for s in schedules:
            m, r_true = runs[s], true[s]["return"]
            row = {"return": m["return"], "true_return": r_true,
                   "return_gap": m["return"] - r_true,
                   "return_within_10pct": bool(abs(m["return"] - r_true) <= RETURN_TOLERANCE * abs(r_true)),
                   "depth_abs_error_m": m["depth_abs_error_m"], "depth_ok": _at_most(m["depth_abs_error_m"], DEPTH_BAR_M),
                   "heading_abs_error_deg": m["heading_abs_error_deg"],
                   "heading_ok": _at_most(m["heading_abs_error_deg"], HEADING_BAR_DEG),
                   "termination": m["termination"]}
            row["passed"] = bool(row["return_within_10pct"] and row["depth_ok"] and row["heading_ok"])
            per[s] = row
        surrogates[kind] = {"schedules": per, "passed": all(r["passed"] for r in per.values())}

    median = {name: c["plan_seconds_median"] for name, c in controllers.items()}
    plan = {"limit_seconds": PLAN_LIMIT_S, "median_seconds": median,
            "within_limit": {kind: _at_most(median[f"mpc-{kind}"], PLAN_LIMIT_S) for kind in kinds}}
    mean_return = {kind: controllers[f"mpc-{kind}"]["summary"]["return"] for kind in kinds}
    best = max(kinds, key=lambda k: mean_return[k]) if kinds else None
    return {"true_mpc_beats_pid": beats,
            "surrogates": surrogates, "plan_time": plan,
            "thresholds": {"return_tolerance": RETURN_TOLERANCE, "depth_abs_error_m": DEPTH_BAR_M,
                           "heading_abs_error_deg": HEADING_BAR_DEG, "plan_seconds": PLAN_LIMIT_S},
            "mean_return": mean_return, "best_kind": best,
            "best_return": None if best is None else mean_return[best],
            "passed": bool(beats["passed"] and best is not None and surrogates[best]["passed"]
                           and plan["within_limit"][best])}


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 x 300 s of training data and quick training settings")
    ap.add_argument("--out", default="bench-out/planning", help="output folder (default bench-out/planning)")
    ap.add_argument("--kinds", nargs="+", default=list(DEFAULT_KINDS))
    ap.add_argument("--schedules", nargs="+", default=None,
                    help="names of standard_schedules() (default: all), or quick")
    ap.add_argument("--episodes", type=int, default=None, help="training episodes (default 12, quick 4)")
    ap.add_argument("--record-seconds", type=float, default=None, help="length of each (default 600, quick 300)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--planner", choices=("cem", "mppi"), default="cem")
    ap.add_argument("--candidates", type=int, default=256)
    ap.add_argument("--horizon", type=int, default=24)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--fast-iterations", type=int, default=1,
                    help=f"iterations of kinds whose 256 x horizon predict takes > {FAST_THRESHOLD_S} s (default 1)")
    ap.add_argument("--threads", type=int, default=None, help="torch threads")
    ap.add_argument("--progress", action="store_true", help="a tqdm bar per episode on stderr")
    args = ap.parse_args(argv)
    for key in ("candidates", "horizon", "iterations", "fast_iterations"):
        if getattr(args, key) < 1:
            ap.error(f"--{key.replace('_', '-')} must be >= 1")

    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    from remus_control.autopilot import PIDAutopilot
    from remus_control.backends import SurrogateModel, TrueModel
    from remus_control.episode import run_episode
    from remus_control.metrics import summary, tracking_metrics
    from remus_control.mpc import RATE_DAMPING, make_mpc
    from remus_control.objective import TrackingObjective
    from remus_control.schedules import standard_schedules
    from remus_env.control_data import collect_control
    from remus_env.files import machine_info
    from surrogates.registry import PLANNING_NOMINAL
    from surrogates.training import Calibrate
    from surrogates.training import train as train_model

    t_start = time.perf_counter()
    schedules = schedules_for(args.schedules or list(standard_schedules()))
    episodes = args.episodes or (4 if args.quick else 12)
    seconds = args.record_seconds or (300.0 if args.quick else 600.0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()
    data = collect_control(episodes, sample_time=SAMPLE_TIME, record_seconds=seconds, seed=args.seed)
    train, held, fraction = calibration_split(data)
    n_train, n_held = sum(len(d) for d in train), sum(len(d) for d in held)
    collect_s = time.perf_counter() - t0
    log(f"data: {episodes} episodes of {seconds:g} s -> {len(train)} training + {len(held)} calibration records, "
        f"{n_train} training samples ({collect_s:.1f} s)")

    doc: dict[str, Any] = {
        "benchmark": "planning", "quick": args.quick,
        "config": {"episodes": episodes, "record_seconds": seconds, "sample_time": SAMPLE_TIME, "seed": args.seed,
                   "kinds": list(args.kinds), "schedules": list(schedules), "planner": args.planner,
                   "candidates": args.candidates, "horizon": args.horizon, "horizon_seconds": args.horizon * SAMPLE_TIME,
                   "iterations": args.iterations, "fast_iterations": min(args.iterations, args.fast_iterations),
                   "fast_threshold_seconds": FAST_THRESHOLD_S, "threads": torch.get_num_threads(),
                   "objective": TrackingObjective().to_dict(), "inner_loop": RATE_DAMPING.to_dict(),
                   "nominal": {"spec": PLANNING_NOMINAL,
                               "what": "every hydrodynamic and fin coefficient off by +/-30 % (the grey-box's "
                                       "nominal physics; it identifies them)"}},
        "machine": machine_info(),
        "data": {"records": len(data), "calibration_fraction": fraction, "training_records": len(train),
                 "calibration_records": len(held),
                 "training_samples": int(n_train), "calibration_samples": int(n_held),
                 "training_minutes": n_train * SAMPLE_TIME / 60.0,
                 "vehicle_minutes": (n_train + n_held) * SAMPLE_TIME / 60.0, "collect_seconds": collect_s},
        "models": {},
        "schedules": {name: s.to_dict() for name, s in schedules.items()},
        "controllers": {},
    }

    probe = next(iter(schedules.values()))
    trained: dict[str, Any] = {}
    for kind in args.kinds:
        log(f"training {kind} ...")
        model = train_model(kind, train, narx="planning", budget="quick" if args.quick else "full", seed=args.seed,
                            calibrate=Calibrate(args.horizon, held=held, if_variance=True))
        train_s, cal_s = model.provenance["train_seconds"], model.provenance.get("calibration_seconds", 0.0)
        roll_s = predict_seconds(SurrogateModel(model), probe, args.horizon)
        fast = roll_s > FAST_THRESHOLD_S
        iters = min(args.iterations, args.fast_iterations) if fast else args.iterations
        trained[kind] = (model, iters)
        doc["models"][kind] = {"train_seconds": train_s, "calibration_seconds": cal_s, "rollout_seconds_256": roll_s,
                               "fast": fast, "iterations": iters}
        log(f"{kind}: trained in {train_s:.1f} s (+{cal_s:.1f} s calibration); 256 x {args.horizon} predict "
            f"{roll_s * 1e3:.1f} ms -> {iters} iteration(s) per step")

    def factories() -> list[tuple[str, int, Any]]:
        """(name, planner iterations, schedule -> fresh controller) of every controller."""
        common = {"planner": args.planner, "horizon": args.horizon, "candidates": args.candidates, "seed": args.seed}
        rows: list[tuple[str, int, Any]] = [
            ("pid", 0, lambda s: PIDAutopilot(SAMPLE_TIME)),
            ("mpc-true", args.iterations, lambda s: make_mpc(TrueModel(SAMPLE_TIME, current=s.current),
                                                             iterations=args.iterations, **common))]
        for kind, (model, iters) in trained.items():
            rows.append((f"mpc-{kind}", iters,
                         lambda s, m=model, i=iters, k=kind: make_mpc(SurrogateModel(m), iterations=i,
                                                                       name=f"mpc-{k}", **common)))
        return rows

    episodes_dir = out / "episodes"
    episodes_dir.mkdir(parents=True, exist_ok=True)
    recorded: dict[str, list[Any]] = {name: [] for name in schedules}
    files: dict[str, Any] = {"json": str(out / "planning.json"), "figures": [], "episodes": []}
    for name, iters, make in factories():
        entry: dict[str, Any] = {"iterations": iters, "schedules": {}}
        plan_all: list[float] = []
        for sname, schedule in schedules.items():
            controller = make(schedule)
            controller.name = name
            t0 = time.perf_counter()
            ep = run_episode(controller, schedule, SAMPLE_TIME, progress=args.progress)
            wall = time.perf_counter() - t0
            m = tracking_metrics(ep, schedule)
            path = episodes_dir / f"{name}_{sname}.json"
            write_json(path, ep.to_dict())
            files["episodes"].append(str(path))
            m["wall_seconds"] = wall
            m["episode_file"] = str(path)
            entry["schedules"][sname] = m
            plan_all.extend(np.asarray(ep.plan_seconds, dtype=float).tolist())
            recorded[sname].append(ep)
            log(f"{name} on {sname}: return {m['return']:.1f}, |depth err| {fmt(m['depth_abs_error_m'], '.3f')} m, "
                f"|heading err| {fmt(m['heading_abs_error_deg'], '.2f')} deg, plan {m['plan_seconds_median'] * 1e3:.1f} ms"
                f"/step{', ' + ep.termination if ep.termination else ''} ({wall:.1f} s)")
        entry["summary"] = summary([{k: v for k, v in m.items() if k != "episode_file"}
                                    for m in entry["schedules"].values()])
        entry["plan_seconds_median"] = statistics.median(plan_all) if plan_all else None
        doc["controllers"][name] = entry

    for sname, schedule in schedules.items():
        path = out / f"planning_{sname}.png"
        figure(path, recorded[sname], schedule)
        files["figures"].append(str(path))
    doc["bars"] = bars(doc["controllers"], list(trained), list(schedules))
    doc["files"] = files
    doc["wall_seconds"] = time.perf_counter() - t_start
    write_json(out / "planning.json", doc)
    sys.stdout.write(dumps(doc))
    sys.stdout.flush()
    b = doc["bars"]
    log(f"done in {doc['wall_seconds']:.0f} s: true MPC beats PID {b['true_mpc_beats_pid']['passed']}, "
        f"surrogates {({k: v['passed'] for k, v in b['surrogates'].items()})}, best kind {b['best_kind']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
