"""Held-out manoeuvre benchmark: H-step-ahead predictions of every model kind; prints one JSON object.

Training data: ``collect_control`` episodes (closed loop, random depth/heading/rpm set-point
schedules with fin and propeller perturbations, 0.5 s, commands held over each sample); every
5th episode is held out for the horizon calibration (:func:`surrogates.horizon.split_for_calibration`),
the rest trains. Test data: the standard manoeuvres of :mod:`remus_env.manoeuvres` (10/10 and
20/20 zigzags, turning circle, depth steps, speed steps), which no training record contains.
For each test record the benchmark reports how far it lies outside the training data (share of
samples outside the per-channel training range, and the median nearest-training-sample distance
in standard deviations).

Models (``--kinds``): the grey-box (nominal physics with every hydrodynamic and fin coefficient
off by ±30 %, :func:`surrogates.greybox.perturbed_params`, its coefficients identified from the
data, an FITC GP on the residual), ``greybox_fixed`` (the same without the identification: the
GP learns the whole residual of the wrong physics), ``greybox_structural`` (identified, but the
nominal propeller law is also wrong, ``prestero_constant``: 3.86 N whatever the rpm, an error no
coefficient can fix: the GP must carry it), ``greybox_added_mass`` (identified, but the ten added
masses and inertias are off by ±30 % too, :func:`~surrogates.greybox.perturbed_params` with
``added_mass=True``: the identification does not correct them, so a small error of the
structure is left to the GP; noiseless records of an exactly right structure otherwise leave
the GP nothing to learn and no band to calibrate), the
pure-data sparse MOGP (FITC) and RNN1 / GRU, all with one velocity and one command lag and the
attitude (Markov regressors at 0.5 s). Each name is a registry kind or preset
(:data:`surrogates.registry.PRESETS`) trained by :func:`surrogates.training.train` with its
``planning`` regressors and ``quick`` or ``full`` budget, so ``remus train --model
greybox_added_mass`` (or ``--model greybox --nominal added_mass:0.3:1``) trains the same model
from the command line; beside them two references that are not learned: the
nominal physics alone and the true physics (the simulator that made the data: zero error up to
the integration step, a check of the benchmark itself).

Per model and manoeuvre, from every start, H = ``--horizon`` steps ahead (24 = 12 s):
velocity RMSE over the H steps in training-scaled units, depth and heading error at the
horizon (median, 90th percentile), 2-sigma coverage per output over the H steps and NLPD, raw
and calibrated; pooled over all manoeuvres too. Timings: training, and a batched 256-candidate x
24-step :func:`surrogates.rollout.rollout` with the naive variance (what the planner runs, whatever
``--propagation`` says). A figure ``horizon.png`` in ``--out``
shows predicted against true tracks with ±2 sigma for the model with the lowest pooled
heading error (90th percentile), ``horizon_KIND.png`` those of every learned model (the
tracks are computed once per model).

Run: ``python benchmarks/bench_horizon.py [--quick] [--out DIR] [--kinds greybox mogp_fitc ...]``.
Full size: 25 episodes of 600 s (30 000 samples, 24 000 of them training). ``--quick``: 5
episodes of 300 s.
"""

from __future__ import annotations

import argparse
import os
import platform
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
    tracks_for,
    variant_scores,
    variant_variances,
    write_result,
)

H_DEFAULT = 24


def log(msg: str) -> None:
    print(f"[bench_horizon {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="bench-out/horizon", help="folder for horizon.json and horizon.png "
                    "(default bench-out/horizon)")
    ap.add_argument("--kinds", nargs="+", default=["greybox", "greybox_fixed", "greybox_structural",
                                                    "greybox_added_mass", "mogp_fitc", "rnn1"])
    ap.add_argument("--horizon", type=int, default=H_DEFAULT)
    ap.add_argument("--propagation", choices=("naive", "mc"), default="naive",
                    help="how the variance is carried over the horizon (calibrated and reported); mc: 32 particles")
    ap.add_argument("--episodes", type=int, default=None)
    ap.add_argument("--record-seconds", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from remus_env.control_data import collect_control
    from remus_env.manoeuvres import standard_manoeuvres
    from remus_env.params import resolve_params
    from surrogates.calibration import common_scale
    from surrogates.greybox import nominal_from_spec
    from surrogates.horizon import physics_ahead, predict_ahead, split_for_calibration
    from surrogates.narx import Scaler
    from surrogates.registry import PLANNING_NOMINAL
    from surrogates.training import Calibrate
    from surrogates.training import train as train_model

    H = args.horizon
    episodes = args.episodes or (5 if args.quick else 25)
    seconds = args.record_seconds or (300.0 if args.quick else 600.0)
    t0 = time.perf_counter()
    data = collect_control(episodes, record_seconds=seconds, seed=args.seed)
    tests = standard_manoeuvres(sample_time=0.5, seed=args.seed + 1)
    train, held = split_for_calibration(data, 0.2)
    log(f"data: {len(train)} training + {len(held)} calibration episodes, "
        f"{sum(len(d) for d in train)} training samples, {len(tests)} manoeuvres ({time.perf_counter() - t0:.1f} s)")
    scaler = Scaler.fit(train)  # the common units of the velocity RMSE (every model's own: the same data)
    nominal = nominal_from_spec(PLANNING_NOMINAL)
    result: dict[str, Any] = {
        "benchmark": "horizon", "quick": args.quick, "horizon_steps": H, "sample_time": 0.5,
        "horizon_seconds": H * 0.5, "propagation": args.propagation, "training_samples": int(sum(len(d) for d in train)),
        "calibration_samples": int(sum(len(d) for d in held)), "episodes": episodes, "record_seconds": seconds,
        "test_records": {ds.name: {"samples": len(ds), **outside_training(train, ds)} for ds in tests},
        "nominal": {"spec": PLANNING_NOMINAL,
                    "what": "every hydrodynamic and fin coefficient off by +/-30 % (greybox, greybox_fixed); "
                            "greybox_structural: the same and a propeller law that ignores the rpm (3.86 N at any "
                            "rpm, prestero_constant); greybox_added_mass: the hydrodynamic and fin coefficients and "
                            "the added masses and inertias off by +/-30 %, only the former identified"},
        "machine": {"python": platform.python_version(), "torch": torch.__version__, "threads": torch.get_num_threads(),
                    "cpus": os.cpu_count()},
        "models": {},
    }

    def evaluate(name: str, runs: list[dict[str, np.ndarray]], extra: dict[str, Any]) -> None:
        per = {ds.name: variant_scores(scores(r["vel"], r["vel_true"], r["pose"], r["pose_true"], r.get("var"),
                                              r.get("var_raw")), r)
               for ds, r in zip(tests, runs)}
        allr = pooled(runs)
        result["models"][name] = {**extra, "pooled": variant_scores(scores(
            allr["vel"], allr["vel_true"], allr["pose"], allr["pose_true"], allr.get("var"), allr.get("var_raw")), allr),
                                  "manoeuvres": per}
        if per and all("scale_90_98_calibrated" in sc for sc in per.values()):
            # [max lo, min hi] over the manoeuvres: lo > hi where no one factor serves them all
            result["models"][name]["common_scale_90_98_calibrated"] = common_scale(
                [np.asarray(sc["scale_90_98_calibrated"]) for sc in per.values()]).tolist()
        p = result["models"][name]["pooled"]
        log(f"{name}: vel RMSE {p['velocity_rmse']:.3f}, depth {p['depth_error_median']:.3f}/{p['depth_error_p90']:.3f} m, "
            f"heading {p['heading_error_median_deg']:.2f}/{p['heading_error_p90_deg']:.2f} deg, "
            f"coverage {np.round(p.get('coverage_calibrated', []), 2).tolist()}")

    for label, params in (("true_physics", resolve_params(None)), ("nominal_physics", resolve_params(nominal))):
        runs = []
        for ds in tests:
            ph = physics_ahead(params, ds, H)  # the first-principles model's own H-step predictions
            runs.append({"vel": scaler.scale_outputs(ph["states"][..., :6]),
                         "vel_true": scaler.scale_outputs(ph["truth"][..., :6]),
                         "pose": ph["states"][..., 6:], "pose_true": ph["truth"][..., 6:]})
        evaluate(label, runs, {"learned": False})

    best = None
    for kind in args.kinds:
        log(f"training {kind} ...")
        model = train_model(kind, train, narx="planning", budget="quick" if args.quick else "full", seed=args.seed,
                            calibrate=Calibrate(H, held=held, propagation=args.propagation, if_variance=True))
        train_s, cal_s = model.provenance["train_seconds"], model.provenance.get("calibration_seconds", 0.0)
        runs = []
        for ds in tests:
            hp = predict_ahead(model, ds, H, args.propagation)
            raw = predict_ahead(model, ds, H, args.propagation, calibrated=False) if hp.calibrated else hp
            mean = scaler.scale_outputs(model.scaler.unscale_outputs(hp.mean))
            truth = scaler.scale_outputs(model.scaler.unscale_outputs(hp.truth))
            r = {"vel": mean, "vel_true": truth, "pose": hp.pose, "pose_true": hp.pose_truth}
            if hp.has_variance:
                ratio = (scaler.a[:6] / model.scaler.a[:6]) ** 2
                r["var"], r["var_raw"] = hp.var * ratio, raw.var * ratio
                for key, v in variant_variances(model, predict_ahead, args.propagation, ds, H,
                                                args.propagation).items():
                    r[key] = v * ratio
            runs.append(r)
        start = tests[0].states[10]
        roll_s = rollout_seconds(model, start, H)
        cal = model.calibration.get(args.propagation) if hp.has_variance else None
        evaluate(kind, runs, {"learned": True, "train_seconds": train_s, "calibration_seconds": cal_s,
                              "rollout_256x24_seconds": roll_s,
                              "calibration_factor_at_horizon": None if cal is None else cal.table[-1].tolist(),
                              "calibration_key": None if cal is None else cal.key,
                              "calibration_coverage_raw_held_out": None if cal is None else list(cal.coverage_raw)})
        p = result["models"][kind]["pooled"]
        tracks = tracks_for(model, tests, H, propagation=args.propagation) if args.out else None
        if args.out:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            figure(Path(args.out) / f"horizon_{kind}.png", tracks,
                   f"{kind}: {H}-step ({H * 0.5:g} s) predictions from every 24th sample, ±2σ calibrated "
                   f"(held-out manoeuvres)")
        if best is None or p["heading_error_p90_deg"] < best[1]:
            best = (kind, p["heading_error_p90_deg"], tracks)
    title = None if best is None else (f"{best[0]}: {H}-step ({H * 0.5:g} s) predictions from every 24th sample, "
                                       f"±2σ calibrated (held-out manoeuvres)")
    write_result(Path(args.out) if args.out else None, "horizon", result, best, title)
    return 0


if __name__ == "__main__":
    sys.exit(main())
