"""Closed-loop horizon benchmark: what a planner under the inner loop predicts, per kind; prints one JSON object.

The planners (``remus_control``) choose outer offsets a_t; what is applied, in their predictions
and on the vehicle, is ``clip(a_t + K(s_t), -1, 1)`` with K the rate damping of
:class:`remus_control.feedback.RateDamping`. This benchmark asks every model the planner's question:
from a held-out record's state and lag window, given the outer sequence of the next H steps, where
does the vehicle go when K is closed around the model's own predicted state?
(:func:`surrogates.horizon.predict_closed_loop`, through :func:`surrogates.rollout.rollout` with
``inner_loop=K``, the planning backend's call.)

Test records (never trained on), all flown by the true simulator through K
(:func:`surrogates.horizon.fly_closed_loop`) at the 0.5 s loop period:

- ``standard``: the five standard manoeuvres of :mod:`remus_env.manoeuvres` (zigzags, turning
  circle, depth steps, speed steps), their recorded commands turned into outer sequences
  (:func:`surrogates.horizon.outer_of`: flown through K they give the same commands back);
- ``random``: ``--random`` (default 20) seeded random outer sequences: the commands of
  ``collect_control`` episodes (random depth, heading and rpm set-point schedules flown by the
  autopilot, with fin and propeller perturbations) drawn with seed :data:`RANDOM_SEED_BASE`,
  which the training data (seed ``--seed``, a small number) never uses. A planner's outer plan
  is of this kind: an open-loop sequence that was a set-point controller's output;
- ``new``: four manoeuvres of this benchmark (:func:`new_manoeuvres`): ``dive_turn`` (a 20 m
  dive with 8 deg of rudder), ``rudder_steps`` (rudder steps of 3-12 deg either side, 15 s
  each), ``zigzag_15_15_slow`` (a 15/15 zigzag at 1200 rpm) and ``turning_circle_8_slow`` (8 deg
  of rudder at 1200 rpm).

A record stops where the vehicle leaves the envelope (surfaced, deeper than 100 m, |pitch| >
30 deg). Training data: ``collect_control`` episodes (autopilot-flown, seed ``--seed``), every
5th held out for the horizon calibration (training data only: :func:`surrogates.training.train`
with ``Calibrate``). Each model is trained once by :func:`surrogates.training.train` (``planning``
regressors, ``quick`` or ``full`` budget); a kind whose cost (:attr:`surrogates.registry.ModelKind.cost`)
for the whole training set exceeds ``--kind-seconds`` and that has no inducing points (the exact
GPs, ``mogp`` and ``independent_gp``) trains on evenly spread 20 s windows of it, as many as that
estimate allows (at full size about 900 samples in 240 s; the JSON records the samples each model
trained on); every other kind trains on the whole set.

Per kind, record and group (``standard``, ``random``, ``new``, ``turns``: zigzags and turning
circle, ``straight``: depth and speed steps, and all pooled), at 4 s, 12 s and 30 s ahead
(``--horizons`` steps, one run of the longest, scored on its prefixes): velocity RMSE over the
steps in training-scaled units; depth and heading error at the horizon (median, p90); ±2σ
coverage per output over the steps and NLPD, raw and calibrated; training seconds and the
seconds of all closed-loop predictions. ``open_loop``: the 12 s open-loop table of
``bench_horizon.py`` on the standard manoeuvres from the same models, beside it.
References: ``true_physics`` (the simulator that flew the records: zero error, the benchmark's
own check) and ``nominal_physics`` (every hydrodynamic and fin coefficient off by ±30 %: the
floor a learned model must beat). ``test_records`` says how far each lies from the training
data (``outside_training``). Figures in ``--out``: ``closed_loop.png`` (the kind with the lowest
pooled 12 s heading p90) and ``closed_loop_KIND.png``: predicted against true depth, heading and
yaw rate with ±2σ (calibrated) over 12 s from every 24th start of four records.

Run: ``python benchmarks/bench_closed_loop.py [--quick] [--out DIR] [--kinds ...]``. Default
``--kinds``: every registry kind with a predictive variance, ``rnn1`` and the
``greybox_added_mass`` preset (a kind registered later runs by its name with no change here).
Full size: 25 episodes of 600 s (24 000 training samples), 20 random records of 180 s, starts
every 4th sample; ``--quick``: 5 episodes of 120 s, 20 random records of 60 s, the ``quick``
budget, starts every 12th sample.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from surrogates.horizon_report import (
    figure,
    outside_training,
    pooled,
    rollout_seconds,
    scores,
    track_of,
    variant_scores,
    variant_variances,
    write_result,
)

#: the horizons [steps of 0.5 s]: 4 s, 12 s, 30 s
HORIZONS = (8, 24, 60)
#: the seed of the random outer sequences' episodes (training data use ``--seed``, default 0)
RANDOM_SEED_BASE = 90_000
#: the records of the figures
FIGURE_RECORDS = ("zigzag_20_20", "turning_circle", "dive_turn", "random_00")
TURNS = ("zigzag_10_10", "zigzag_20_20", "turning_circle", "rudder_steps", "zigzag_15_15_slow", "turning_circle_8_slow")
STRAIGHT = ("depth_steps", "speed_steps")


def log(msg: str) -> None:
    print(f"[bench_closed_loop {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def default_kinds() -> list[str]:
    """Every registry kind with a predictive variance, then ``rnn1`` and ``greybox_added_mass``."""
    from surrogates.registry import KINDS

    kinds = [name for name, kind in KINDS.items() if kind.has_variance]
    return kinds + [k for k in ("rnn1", "greybox_added_mass") if k not in kinds]


def new_manoeuvres() -> list:
    """The benchmark's own manoeuvres (:class:`remus_env.manoeuvres.Manoeuvre`, see the module docstring)."""
    import dataclasses

    from remus_env.manoeuvres import Manoeuvre
    from remus_env.signals import Constant
    from remus_env.signals import Sequence as Segments

    return [
        Manoeuvre("dive_turn", "dive 30 -> 50 m with 8 deg of rudder from 20 s", 150.0, Constant(1500.0),
                  Segments(((0.0, Constant(30.0)), (20.0, Constant(50.0)))), rudder="turn", rudder_deg=8.0,
                  turn_start=20.0),
        Manoeuvre.rudder_sequence("rudder_steps", (6.0, -6.0, 12.0, -12.0, 3.0, -3.0), 15.0, straight_seconds=10.0),
        dataclasses.replace(Manoeuvre.zigzag(15.0, 15.0, rpm=1200.0), name="zigzag_15_15_slow",
                            title="15/15 zigzag at 1200 rpm"),
        dataclasses.replace(Manoeuvre.turning_circle(8.0, rpm=1200.0, turn_seconds=110.0),
                            name="turning_circle_8_slow", title="turning circle, 8 deg rudder, 1200 rpm"),
    ]


def test_records(seed: int, random_count: int, random_seconds: float, inner: Any) -> dict[str, tuple[str, Any]]:
    """{name: (group, FlownRecord)} of every closed-loop test record: each autopilot- or script-flown
    record's commands turned into its outer sequence (:func:`surrogates.horizon.outer_of`) and
    flown again through ``inner`` by the true simulator."""
    from remus_env.control_data import collect_control
    from remus_env.manoeuvres import run_manoeuvres, standard_manoeuvres
    from surrogates.horizon import fly_closed_loop, outer_of

    if random_count < 0:
        raise ValueError(f"--random must be >= 0, got {random_count}")
    sets = [("standard", standard_manoeuvres(sample_time=0.5, seed=seed + 1)),
            ("random", [ds for ds in (collect_control(random_count, record_seconds=random_seconds,
                                                      seed=RANDOM_SEED_BASE) if random_count else [])]),
            ("new", run_manoeuvres(new_manoeuvres(), sample_time=0.5, seed=seed + 2))]
    records: dict[str, tuple[str, Any]] = {}
    for group, datasets in sets:
        for i, ds in enumerate(datasets):
            name = f"random_{i:02d}" if group == "random" else ds.name
            records[name] = (group, fly_closed_loop(name, ds.states[0], outer_of(ds, inner), inner,
                                                    meta={"flown_from": ds.name}))
    return records


def windows(train: list, samples: int, window: int = 40) -> list:
    """At most ``samples`` training samples as evenly spread ``window``-sample pieces of ``train``."""
    total = sum(len(d) for d in train)
    if samples >= total:
        return train
    pieces = max(1, samples // window)
    per = max(1, -(-pieces // len(train)))
    out = []
    for d in train:
        for j in np.linspace(0, len(d) - window, per).astype(int)[: max(pieces - len(out), 0)]:
            out.append(d.subset(int(j), int(j) + window, f"w{j}"))
    return out


def affordable(kind: str, train: list, budget_name: str, seconds: float) -> list:
    """The training records of ``kind``: all of them, or for a kind without inducing points (an
    exact GP, whose cost grows with the cube of the samples) whose registry cost estimate for them
    exceeds ``seconds``, the windows that estimate allows."""
    from surrogates.registry import resolve

    entry, _ = resolve(kind)
    total = sum(len(d) for d in train)
    budget = entry.budget(budget_name)
    if "num_inducing" in entry.settings or entry.cost.seconds_for(total, budget) <= seconds:
        return train
    lo, hi = 40, total
    while hi - lo > 40:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if entry.cost.seconds_for(mid, budget) <= seconds else (lo, mid)
    return windows(train, lo)


def score_horizons(runs: list[dict[str, np.ndarray]], horizons: "tuple[int, ...]") -> dict[str, Any]:
    """The scores of runs (B, Hmax, .) at each horizon (their first h steps)."""
    all_runs = pooled(runs)
    out = {}
    for h in horizons:
        cut = {k: v[:, :h] for k, v in all_runs.items()}
        out[f"{h * 0.5:g}s"] = with_pooled(scores(cut["vel"], cut["vel_true"], cut["pose"], cut["pose_true"],
                                                  cut.get("var"), cut.get("var_raw")), cut)
    return out


def with_pooled(sc: dict[str, Any], r: dict[str, np.ndarray]) -> dict[str, Any]:
    """``sc`` plus the scores of the calibration variants the runs carry
    (:func:`surrogates.horizon_report.variant_scores`)."""
    return variant_scores(sc, r)


def summarise(per_record: dict[str, dict[str, np.ndarray]], groups: dict[str, str],
              horizons: "tuple[int, ...]") -> dict[str, Any]:
    """Per record, per group and pooled scores at every horizon."""
    from surrogates.calibration import common_scale

    by_group: dict[str, list[str]] = {"standard": [], "random": [], "new": [],
                                      "turns": [n for n in TURNS if n in per_record],
                                      "straight": [n for n in STRAIGHT if n in per_record]}
    for name, group in groups.items():
        by_group[group].append(name)
    records = {n: score_horizons([r], horizons) for n, r in per_record.items()}
    groups_out = {g: score_horizons([per_record[n] for n in names], horizons) for g, names in by_group.items() if names}
    for g, names in by_group.items():  # [max lo, min hi] over the group's records: lo > hi, no one factor fits all
        for h, sc in groups_out.get(g, {}).items():
            parts = [records[n][h].get("scale_90_98_calibrated") for n in names]
            if parts and all(p is not None for p in parts):
                sc["common_scale_90_98_calibrated"] = common_scale([np.asarray(p) for p in parts]).tolist()
    return {"pooled": score_horizons(list(per_record.values()), horizons), "groups": groups_out,
            "records": records}


def tracks(model: Any, records: dict[str, tuple[str, Any]], inner: Any, horizon: int = 24) -> dict[str, Any]:
    """Closed-loop predicted and true depth, heading and yaw rate of runs started every 24 samples."""
    from surrogates.horizon import closed_loop_starts, predict_closed_loop

    out = {}
    for name in FIGURE_RECORDS:
        if name not in records:
            continue
        rec = records[name][1]
        ds = rec.dataset
        hp = predict_closed_loop(model, rec, horizon, inner, starts=closed_loop_starts(len(ds), horizon, 24))
        out[name] = track_of(ds, hp, model.scaler)
    return out


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="bench-out/closed_loop", help="folder for closed_loop.json and the figures")
    ap.add_argument("--kinds", nargs="+", default=None, help="registry kinds or presets (default: see the docstring)")
    ap.add_argument("--horizons", type=int, nargs="+", default=list(HORIZONS), help="steps ahead (0.5 s each)")
    ap.add_argument("--random", type=int, default=20, help="seeded random outer sequences (default 20)")
    ap.add_argument("--random-seconds", type=float, default=None)
    ap.add_argument("--episodes", type=int, default=None)
    ap.add_argument("--record-seconds", type=float, default=None)
    ap.add_argument("--stride", type=int, default=None, help="start a run every stride-th sample")
    ap.add_argument("--kind-seconds", type=float, default=None,
                    help="training-time estimate above which a kind trains on a subsample (default 240; quick 30)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        return run(args)
    except ValueError as e:
        print(f"bench_closed_loop: error: {e}", file=sys.stderr)
        return 2


def run(args: argparse.Namespace) -> int:
    from remus_control.feedback import RateDamping
    from remus_env.control_data import collect_control
    from remus_env.params import resolve_params
    from surrogates.greybox import nominal_from_spec
    from surrogates.horizon import (
        calibrate,
        closed_loop_starts,
        physics_ahead,
        predict_ahead,
        predict_closed_loop,
        split_for_calibration,
    )
    from surrogates.narx import Scaler
    from surrogates.registry import PLANNING_NOMINAL, resolve
    from surrogates.training import Calibrate
    from surrogates.training import train as train_model

    if args.seed == RANDOM_SEED_BASE:
        raise ValueError(f"--seed {args.seed} is the random test records' seed; train on another")
    horizons = tuple(sorted(set(args.horizons)))
    if horizons[0] < 1:
        raise ValueError(f"horizons must be >= 1 step, got {list(args.horizons)}")
    H = horizons[-1]
    kinds = args.kinds or default_kinds()
    for k in kinds:
        resolve(k)  # an unknown name fails before any work
    episodes = args.episodes or (5 if args.quick else 25)
    seconds = args.record_seconds or (120.0 if args.quick else 600.0)
    random_seconds = args.random_seconds or (60.0 if args.quick else 180.0)
    stride = args.stride or (12 if args.quick else 4)
    kind_seconds = args.kind_seconds or (30.0 if args.quick else 240.0)
    inner = RateDamping()
    t0 = time.perf_counter()
    records = test_records(args.seed, args.random, random_seconds, inner)
    starts, short = {}, {}
    for name, (group, rec) in list(records.items()):
        try:
            starts[name] = closed_loop_starts(len(rec.dataset), H, stride, name=name)
        except ValueError:
            if group == "standard":  # a horizon beyond the standard manoeuvres: the user's horizon is too long
                raise
            short[name] = len(rec.dataset)  # a generated record that left the envelope early
            del records[name]
    data = collect_control(episodes, record_seconds=seconds, seed=args.seed)
    train, held = split_for_calibration(data, 0.2)
    standard = [rec.dataset for g, rec in records.values() if g == "standard"]
    log(f"data: {len(train)} training + {len(held)} calibration episodes, {sum(len(d) for d in train)} training "
        f"samples, {len(records)} closed-loop records ({time.perf_counter() - t0:.1f} s)")
    scaler = Scaler.fit(train)
    groups = {name: g for name, (g, _) in records.items()}
    result: dict[str, Any] = {
        "benchmark": "closed_loop_horizon", "quick": args.quick, "horizons_steps": list(horizons),
        "horizons_seconds": [h * 0.5 for h in horizons], "sample_time": 0.5, "inner_loop": inner.to_dict(),
        "stride": stride, "training_samples": int(sum(len(d) for d in train)),
        "calibration_samples": int(sum(len(d) for d in held)), "episodes": episodes, "record_seconds": seconds,
        "training_seed": args.seed, "random_seed": RANDOM_SEED_BASE,
        "kind_seconds": kind_seconds, "records_too_short": short,
        "test_records": {name: {"group": g, "samples": len(rec.dataset), "runs": int(len(starts[name])),
                                **outside_training(train, rec.dataset)} for name, (g, rec) in records.items()},
        "nominal": {"spec": PLANNING_NOMINAL, "what": "every hydrodynamic and fin coefficient off by +/-30 %"},
        "machine": {"threads": torch.get_num_threads(), "cpus": os.cpu_count(),
                    "load_average": list(os.getloadavg())},
        "models": {},
    }

    def log_model(name: str) -> None:
        p = result["models"][name]["pooled"]["12s"] if "12s" in result["models"][name]["pooled"] else None
        if p:
            log(f"{name}: 12 s vel RMSE {p['velocity_rmse']:.3f}, depth p90 {p['depth_error_p90']:.3f} m, heading "
                f"p90 {p['heading_error_p90_deg']:.2f} deg, coverage {np.round(p.get('coverage_calibrated', []), 2)}")

    nominal = nominal_from_spec(PLANNING_NOMINAL)
    for label, params in (("true_physics", resolve_params(None)), ("nominal_physics", resolve_params(nominal))):
        per = {}
        for name, (_, rec) in records.items():
            ph = physics_ahead(params, rec.dataset, H, outer=rec.outer, inner_loop=inner, starts=starts[name])
            per[name] = {"vel": scaler.scale_outputs(ph["states"][..., :6]),
                         "vel_true": scaler.scale_outputs(ph["truth"][..., :6]),
                         "pose": ph["states"][..., 6:], "pose_true": ph["truth"][..., 6:]}
        result["models"][label] = {"learned": False, **summarise(per, groups, horizons)}
        log_model(label)

    best = None
    out = Path(args.out) if args.out else None
    for kind in kinds:
        fit_on = affordable(kind, train, "quick" if args.quick else "full", kind_seconds)
        log(f"training {kind} on {sum(len(d) for d in fit_on)} samples ...")
        model = train_model(kind, fit_on, narx="planning", budget="quick" if args.quick else "full", seed=args.seed,
                            calibrate=Calibrate(H, held=held, if_variance=True))
        has_var = resolve(kind)[0].has_variance
        t1 = time.perf_counter()
        per = {}
        ratio = (scaler.a[:6] / model.scaler.a[:6]) ** 2
        open_cal = getattr(model, "calibration", {}).get("naive")
        closed_cal = None
        if open_cal is not None:  # the same held-out training records, predicted in the closed loop
            t2 = time.perf_counter()
            closed_cal = calibrate(model, held, H, inner_loop=inner, stride=max(1, stride // 2))
            closed_cal_s = time.perf_counter() - t2
        for name, (_, rec) in records.items():
            hp = predict_closed_loop(model, rec, H, inner, starts=starts[name])
            r = {"vel": scaler.scale_outputs(model.scaler.unscale_outputs(hp.mean)),
                 "vel_true": scaler.scale_outputs(model.scaler.unscale_outputs(hp.truth)),
                 "pose": hp.pose, "pose_true": hp.pose_truth}
            if hp.has_variance:
                raw = predict_closed_loop(model, rec, H, inner, starts=starts[name], calibrated=False)
                r["var_open"], r["var_raw"] = hp.var * ratio, raw.var * ratio
                if closed_cal is not None:
                    model.calibration["naive"] = closed_cal
                    try:
                        r["var"] = predict_closed_loop(model, rec, H, inner, starts=starts[name]).var * ratio
                        vp = variant_variances(model, predict_closed_loop, "naive", rec, H, inner,
                                               starts=starts[name])
                    finally:
                        model.calibration["naive"] = open_cal
                    r.update({k: v * ratio for k, v in vp.items()})
                else:
                    r["var"] = r["var_open"]
            per[name] = r
        predict_s = time.perf_counter() - t1
        open_runs = []
        for ds in standard:
            hp = predict_ahead(model, ds, 24)
            r = {"vel": scaler.scale_outputs(model.scaler.unscale_outputs(hp.mean)),
                 "vel_true": scaler.scale_outputs(model.scaler.unscale_outputs(hp.truth)),
                 "pose": hp.pose, "pose_true": hp.pose_truth}
            if hp.has_variance:
                r["var"] = hp.var * ratio
                r["var_raw"] = predict_ahead(model, ds, 24, calibrated=False).var * ratio
                r.update({k: v * ratio for k, v in variant_variances(model, predict_ahead, "naive", ds, 24).items()})
            open_runs.append(r)
        open_groups = {"turns": [r for ds, r in zip(standard, open_runs) if ds.name in TURNS],
                       "straight": [r for ds, r in zip(standard, open_runs) if ds.name in STRAIGHT]}
        open_loop = {"pooled": with_pooled(scores(**_args(pooled(open_runs))), pooled(open_runs)),
                     "groups": {g: with_pooled(scores(**_args(pooled(rs))), pooled(rs))
                                for g, rs in open_groups.items() if rs},
                     "manoeuvres": {ds.name: with_pooled(scores(**_args(r)), r) for ds, r in zip(standard, open_runs)}}
        cal = getattr(model, "calibration", {}).get("naive")
        result["models"][kind] = {
            "learned": True, "has_variance": has_var, "trained_samples": int(sum(len(d) for d in fit_on)),
            "train_seconds": model.provenance["train_seconds"],
            "calibration_seconds": model.provenance.get("calibration_seconds", 0.0),
            "closed_loop_predict_seconds": predict_s,
            "rollout_256x24_seconds": rollout_seconds(model, records["depth_steps"][1].dataset.states[20], 24),
            "calibration_regime_edges_deg_s": None if cal is None or cal.regimes is None
            else np.degrees(cal.regimes.edges).tolist(),
            "closed_loop_calibration_seconds": closed_cal_s if closed_cal is not None else None,
            "calibration_key": None if cal is None else cal.key,
            "closed_loop_calibration_key": None if closed_cal is None else closed_cal.key,
            "closed_loop_calibration_regime_edges_deg_s": None if closed_cal is None or closed_cal.regimes is None
            else np.degrees(closed_cal.regimes.edges).tolist(),
            **summarise(per, groups, horizons), "open_loop_12s": open_loop}
        log_model(kind)
        p = result["models"][kind]["pooled"].get("12s") or next(iter(result["models"][kind]["pooled"].values()))
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            tr = tracks(model, records, inner, min(24, H))
            figure(out / f"closed_loop_{kind}.png", tr, f"{kind}: closed-loop {min(24, H) * 0.5:g} s predictions "
                   f"(rate damping around the model), ±2σ calibrated, held-out records")
            if best is None or p["heading_error_p90_deg"] < best[1]:
                best = (kind, p["heading_error_p90_deg"], tr)
    result["wall_seconds"] = time.perf_counter() - t0
    result["machine"]["load_average_end"] = list(os.getloadavg())
    write_result(out, "closed_loop", result, best, None if best is None else
                 f"{best[0]}: closed-loop {min(24, H) * 0.5:g} s predictions (rate damping around the model), "
                 f"±2σ calibrated, held-out records")
    return 0


def _args(r: dict[str, np.ndarray]) -> dict[str, Any]:
    return {"vel": r["vel"], "vel_true": r["vel_true"], "pose": r["pose"], "pose_true": r["pose_true"],
            "var": r.get("var"), "var_raw": r.get("var_raw")}


if __name__ == "__main__":
    sys.exit(main())
