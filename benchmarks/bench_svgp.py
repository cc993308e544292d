"""Training and prediction cost of the variational MOGP (``mogp_svgp``) at planning scale; prints one JSON object.

Data: ``collect_control`` episodes of 600 s at 0.5 s (closed loop, random set-point schedules,
the training data of ``bench_horizon.py``), as many as each size needs; the ``planning``
regressors. For each ``--rows`` size the model is fitted with the kind's defaults for
``--epochs`` epochs (E >= 2), the end of every epoch timed by ``fit``'s callback: one epoch costs
(t_E - t_1) / (E - 1), and a training of the ``full`` budget's epochs is estimated as the
measured total + (epochs_full - E) x that (the extrapolation is stated in the JSON). A tiny fit
first warms up the imports.

Prediction, beside an FITC MOGP of the ``full`` budget's inducing points (its prediction cost
does not depend on its training, which is cut short here): the one-point step with the 6 x 6
covariance (``predict`` of one regressor row, and a ``Remus100Surrogate-v0`` step with
variance), and a 256-candidate x 24-step :func:`surrogates.rollout.rollout` with the naive
variance (what a planner runs), medians of repeated calls.

Run: ``python benchmarks/bench_svgp.py [--rows 24000 200000] [--epochs 1] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from remus_env.timing import median_time


def log(msg: str) -> None:
    print(f"[bench_svgp {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def prediction_costs(model, directory: Path, start: np.ndarray, x1: np.ndarray, repeats: int) -> dict[str, float]:
    """Median seconds of a one-row ``predict``, an env step with variance and a 256 x 24 rollout."""
    import gymnasium as gym

    import surrogates  # noqa: F401  (registers Remus100Surrogate-v0)
    from surrogates.rollout import prepare_model, rollout

    model.save(directory)
    env = gym.make("Remus100Surrogate-v0", model=str(directory), task="depth_heading")
    env.reset(seed=0)
    action = np.zeros(3, dtype=np.float32)
    prepared = prepare_model(str(directory))
    actions = np.random.default_rng(0).uniform(-1, 1, (256, 24, 3))
    return {"predict_one_row_seconds": median_time(lambda: model.predict(x1), repeats=repeats),
            "env_step_with_variance_seconds": median_time(lambda: env.step(action), repeats=repeats),
            "rollout_256x24_variance_seconds": median_time(lambda: rollout(prepared, start, actions, variance=True),
                                                           repeats=5)}


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, nargs="+", default=[24000, 200000], help="training rows (regressor rows)")
    ap.add_argument("--epochs", type=int, default=2, help="epochs timed at each size (at least 2)")
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    if args.epochs < 2:
        ap.error("--epochs must be at least 2 (one epoch's time is the difference of two epoch ends)")
    E = args.epochs
    from remus_env.control_data import collect_control
    from surrogates import registry
    from surrogates.narx import regressors
    from surrogates.training import train

    kind = registry.get("mogp_svgp")
    full_epochs = int(kind.budget("full")["epochs"])
    result: dict = {"benchmark": "svgp", "defaults": kind.defaults(), "full_epochs": full_epochs,
                    "machine": {"python": platform.python_version(), "torch": torch.__version__,
                                "threads": torch.get_num_threads(), "cpus": os.cpu_count()},
                    "sizes": {}}
    model = None
    for rows in args.rows:
        episodes = math.ceil(rows / 1199)
        t0 = time.perf_counter()
        data = collect_control(episodes, record_seconds=600.0, seed=0)
        log(f"{episodes} episodes, {sum(len(d) for d in data)} samples ({time.perf_counter() - t0:.1f} s)")
        train("mogp_svgp", data[:1], narx="planning", settings={"epochs": 1})  # warm-up
        ends: list[float] = []

        def epoch_end(done: int, total: int, unit: str, loss: float, ends: list[float] = ends) -> None:
            ends.append(time.perf_counter())

        t0 = time.perf_counter()
        model = train("mogp_svgp", data, narx="planning", settings={"epochs": E}, progress=epoch_end)
        total = time.perf_counter() - t0
        per_epoch = (ends[-1] - ends[0]) / (E - 1)
        log(f"{model.rows} rows, {E} epochs: {total:.1f} s, {per_epoch:.1f} s per epoch")
        result["sizes"][str(model.rows)] = {
            "rows": model.rows, "epochs": E, "seconds": total, "seconds_per_epoch": per_epoch,
            "seconds_before_first_epoch_end": ends[0] - t0, "seconds_after_last_epoch": t0 + total - ends[-1],
            "estimated_full_budget_seconds": total + (full_epochs - E) * per_epoch,
            "estimate": f"measured {E} epochs + {full_epochs - E} x seconds_per_epoch",
            "negative_elbo_per_row": model.history}
    assert model is not None
    fitc = train("mogp_fitc", data[:2], narx="planning", settings={**registry.get("mogp_fitc").budget("full"),
                                                                  "max_iter": 2})
    start = data[0].states[10]
    x1 = regressors(data[0], model.narx, model.scaler)[0][:1]
    with tempfile.TemporaryDirectory() as tmp:
        result["prediction"] = {"mogp_svgp": prediction_costs(model, Path(tmp) / "svgp", start, x1, args.repeats),
                                "mogp_fitc": prediction_costs(fitc, Path(tmp) / "fitc", start, x1, args.repeats)}
    text = json.dumps(result, indent=1)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
