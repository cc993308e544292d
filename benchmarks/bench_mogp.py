"""MOGP speed and quality on the paper-size problem; prints one JSON object.

Data: the paper's experiment 4 (chirp+ramp on all inputs, 2000 s at 1.5 s, open loop),
first half for training (664 NARX rows x 6 outputs = 3984 stacked targets, 27 regressors).

- ``train``: wall time of exact MOGP training (defaults of ``MOGPConfig``), of the independent-GP
  baseline and of sparse PITC and FITC with 200 inducing points.
- ``step``: one free-run step with variance at paper size: a single ``predict`` (full 6x6
  covariance, B = 1), the amortised per-step time of a whole naive free run (means first,
  covariances batched), and one 256-particle Monte Carlo step; medians of repeats.
- ``quality``: free-run over the whole record, metrics on the validation half (and whole
  record) for naive, Taylor and Monte Carlo propagation; MOGP vs independent GP NLPD. Both GPs
  twice: with the paper's absolute targets (``MOGPConfig()``, the default) and with increment
  targets v_k - v_{k-1} (``NARXConfig(target="delta")``, ``remus train --target delta``;
  ``docs/mogp-math.md`` section 5.2), with per-output validation coverage.
- ``calibration``: why the validation band is narrow. Per output, one-step (teacher-forced)
  mean z^2 = (y - mu)^2 / var_y and +-2 sigma coverage on the validation half, against the same
  on a temporal hold-out *inside* the training half (the GP conditioned on its first 75 % with
  the trained hyperparameters, tested on the last 25 %); and the fraction of validation
  commands outside the training range (scaled |c| > 1).

Run: ``python benchmarks/bench_mogp.py [--quick] [--particles 100] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import numpy as np
import torch

from remus_env.timing import median_time


def log(msg: str) -> None:
    print(f"[bench_mogp {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def one_step_calibration(model, data, holdout: float = 0.25) -> dict:
    """One-step z^2 and coverage on the validation half and on a temporal hold-out inside the
    training half (see the module docstring); the validation commands' range."""
    from surrogates.mogp import MOGP
    from surrogates.narx import regressors

    X, Y = regressors(data, model.narx, model.scaler)
    half = model.data.N  # the NARX rows of the validation half follow the training rows

    def scores(m, Xs, Ys) -> dict:
        p = m.predict(Xs)
        z2 = (Ys - p["mean"].numpy()) ** 2 / p["var_y"].numpy()
        return {"mean_z2": z2.mean(0).tolist(), "median_z2": np.median(z2, 0).tolist(),
                "coverage_2sigma": (z2 <= 4.0).mean(0).tolist()}

    Xt, Yt = model.data.X_full.numpy(), model.data.Y.numpy()
    k = int(round((1.0 - holdout) * len(Xt)))
    inner = MOGP(model.config)
    inner.scaler, inner.hyper = model.scaler, model.hyper
    inner._set_data(Xt[:k], Yt[:k])
    inner._precompute()
    narx = model.narx
    cmd = X[half:, narx.n_outputs * narx.output_lags:][:, :narx.n_inputs]  # the newest command of each regressor
    return {"validation": scores(model, X[half:], Y[half:]),
            "training_holdout": {"conditioned_rows": k, **scores(inner, Xt[k:], Yt[k:])},
            "validation_commands_outside_training_range": (np.abs(cmd) > 1.0).mean(0).tolist()}


def main(argv: "list[str] | None" = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="600 s record instead of 2000 s")
    parser.add_argument("--particles", type=int, default=50, help="particles of the quality MC run")
    parser.add_argument("--out", default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    torch.set_num_threads(2)

    from remus_env.collect import collect
    from remus_env.dataset import split_dataset
    from remus_env.experiments import paper_experiment
    from surrogates.metrics import evaluate
    from surrogates.narx import regressors
    from surrogates.simulate import simulate
    from surrogates.training import train as train_model

    record = 600.0 if args.quick else 2000.0
    data = collect(paper_experiment(4, record_seconds=record))
    train, _ = split_dataset(data)
    result: dict = {"benchmark": "mogp", "record_seconds": record,
                    "machine": {"platform": platform.platform(), "torch": torch.__version__,
                                "threads": torch.get_num_threads()}}

    models = {}
    timing = {}
    delta = {"target": "delta"}
    for name, kind, narx in (("mogp", "mogp", None), ("independent_gp", "independent_gp", None),
                             ("mogp_delta", "mogp", delta), ("independent_gp_delta", "independent_gp", delta),
                             ("mogp_pitc", "mogp_pitc", None), ("mogp_fitc", "mogp_fitc", None)):
        models[name] = train_model(kind, [train], narx=narx)  # the kind's defaults (sparse: 200 inducing, 40 its)
        timing[name] = {"seconds": models[name].provenance["train_seconds"], "evaluations": len(models[name].history),
                        "nll": models[name].nll(), "rows": models[name].data.N}
        log(f"trained {name}: {timing[name]}")
    timing["bars"] = {"mogp": 120.0, "mogp_pitc": 20.0, "mogp_fitc": 20.0}
    result["train"] = timing

    m = models["mogp"]
    X, _ = regressors(data, m.narx, m.scaler)
    k = min(400, len(X) - 1)  # a validation-half row at paper size; the last row of a --quick record
    x1 = X[k:k + 1]
    xs = np.repeat(x1, 256, axis=0) + 0.01 * np.random.default_rng(0).normal(size=(256, X.shape[1]))
    t0 = time.perf_counter()
    run_naive = simulate(m, data, "naive")
    naive_total = time.perf_counter() - t0
    steps = len(data) - m.narx.max_lag
    result["step"] = {
        "predict_one_point_full_cov_ms": 1e3 * median_time(lambda: m.predict(x1), 15),
        "predict_mean_one_point_ms": 1e3 * median_time(lambda: m.predict_mean(x1), 15),
        "naive_free_run_amortised_ms_per_step": 1e3 * naive_total / steps,
        "mc_256_particles_step_ms": 1e3 * median_time(lambda: m.predict(xs), 3),
        "mc_256_particles_step_ms_pitc": 1e3 * median_time(lambda: models["mogp_pitc"].predict(xs), 15),
        "mc_256_particles_step_ms_fitc": 1e3 * median_time(lambda: models["mogp_fitc"].predict(xs), 15),
        "sparse_predict_one_point_full_cov_ms": 1e3 * median_time(lambda: models["mogp_pitc"].predict(x1), 15),
        "bars_ms": {"one_step_with_variance_exact": 2.0, "mc_256_step": 20.0},
    }

    quality = {}
    for name in ("mogp", "independent_gp", "mogp_delta", "independent_gp_delta"):
        model = models[name]
        for prop in ("naive", "taylor", "mc"):
            t0 = time.perf_counter()
            run = run_naive if (name == "mogp" and prop == "naive") else \
                simulate(model, data, prop, particles=args.particles)
            seconds = time.perf_counter() - t0
            log(f"free run {name}/{prop}: {seconds:.1f} s")
            validation = evaluate(run, "validation")
            quality[f"{name}/{prop}"] = {"validation": validation["metrics"],
                                         "validation_coverage_per_output": {k: v["coverage_2sigma"] for k, v in
                                                                            validation["per_output"].items()},
                                         "whole_record": evaluate(run, "all")["metrics"],
                                         "seconds": seconds, "diverged": run.diverged}
    quality["mogp_nlpd_better_than_independent"] = {
        f"{'delta' if suffix else 'absolute'}/{prop}": quality[f"mogp{suffix}/{prop}"]["validation"]["nlpd"]
        < quality[f"independent_gp{suffix}/{prop}"]["validation"]["nlpd"]
        for suffix in ("", "_delta") for prop in ("naive", "taylor", "mc")}
    for name in ("mogp_pitc", "mogp_fitc"):
        quality[f"{name}/naive"] = {"validation": evaluate(simulate(models[name], data, "naive"), "validation")["metrics"]}
    quality["press_loo"] = {name: models[name].press_loo().tolist() for name in ("mogp", "independent_gp", "mogp_delta")}
    quality["bars"] = {"coverage_2sigma_validation": [0.85, 0.99], "mogp_nlpd_better_than_independent": True}
    result["quality"] = quality
    result["calibration"] = {name: one_step_calibration(models[name], data)
                             for name in ("mogp", "independent_gp", "mogp_delta")}
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return result


if __name__ == "__main__":
    main()
