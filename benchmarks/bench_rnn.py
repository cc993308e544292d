"""RNN baselines (RNN1, RNN2, GRU) on the paper-size problem; prints one JSON object.

Data: the paper's experiment 4 (chirp+ramp on all inputs, 2000 s at 1.5 s = 1334 samples,
open loop), first half for training (the last 15 % of it as the validation block of early
stopping and restart selection), the whole record free-run for the metrics. ``--all`` adds
experiments 1 and 8.

Per network and experiment:

- ``train_seconds`` (all restarts) against the target of 300 s on a 2-core machine, the epochs,
  stop reasons and validation scores of the restarts, the selected restart, the parameter
  count;
- free-run metrics (``rmse``, ``mae``, ``sse`` = the paper's "PRESS"), whole record and
  validation half, normalised (training-scaler) units, plus the whole-record physical ones;
- ``diverged`` / ``diverged_step`` of the free run.

With ``--seeds N`` every network is trained N times (seeds 0, 100, 200, ...) and the mean and
sample (n - 1) standard deviation of the metrics are added.

Run: ``python benchmarks/bench_rnn.py [--all | --experiments 1,8] [--quick] [--kinds rnn1,rnn2,gru] [--seeds 1]
[--threads 2] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

BAR_SECONDS = 300.0
METRIC_KEYS = ("rmse", "mae", "sse")


def _clean(x):
    """JSON-safe: non-finite floats become strings."""
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def n_parameters(model) -> int:
    return sum(int(t.numel()) for t in model.state()[1].values())


def run_one(kind: str, seed: int, train, data) -> dict:
    """Train one network, free-run it over the whole record and collect timings and metrics."""
    from surrogates import registry
    from surrogates.metrics import evaluate
    from surrogates.simulate import simulate
    from surrogates.training import train as train_model

    if registry.get(kind).likelihood:
        raise SystemExit(f"bench_rnn: {kind} is not a network kind")
    model = train_model(kind, [train], seed=seed)
    run = simulate(model, data, "naive")
    whole, val = evaluate(run, "all"), evaluate(run, "validation")
    restarts = model.training["restarts"]
    return {
        "seed": seed,
        "train_seconds": model.train_seconds,
        "within_bar": model.train_seconds <= BAR_SECONDS,
        "parameters": n_parameters(model),
        "restarts": [{k: r.get(k) for k in ("seed", "epochs", "best_epoch", "stop_reason", "val_score")}
                     for r in restarts],
        "selected_restart": model.training["selected"],
        "final_train_mse": model.history[-1] if model.history else None,
        "free_run": {"all": {k: whole["metrics"][k] for k in METRIC_KEYS},
                     "validation": {k: val["metrics"][k] for k in METRIC_KEYS},
                     "all_physical": {k: whole["physical"]["metrics"][k] for k in METRIC_KEYS},
                     "range_all": whole["range"], "range_validation": val["range"]},
        "diverged": whole["diverged"], "diverged_step": whole["diverged_step"],
    }


def summarise(runs: list[dict]) -> dict:
    """Mean and sample standard deviation of the metrics over seeds."""
    out = {}
    for split in ("all", "validation"):
        for k in METRIC_KEYS:
            vals = [r["free_run"][split][k] for r in runs]
            out[f"{split}.{k}"] = {"mean": statistics.fmean(vals),
                                   "std_sample": statistics.stdev(vals) if len(vals) > 1 else None}
    out["train_seconds_max"] = max(r["train_seconds"] for r in runs)
    out["diverged_runs"] = sum(bool(r["diverged"]) for r in runs)
    return out


def main(argv: "list[str] | None" = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--all", action="store_true", help="experiments 1, 4 and 8 instead of 4 only")
    parser.add_argument("--experiments", default=None, help="comma-separated paper experiments (overrides --all)")
    parser.add_argument("--quick", action="store_true", help="600 s record instead of 2000 s")
    parser.add_argument("--kinds", default="rnn1,rnn2,gru", help="comma-separated networks")
    parser.add_argument("--seeds", type=int, default=1, help="trainings per network (seeds 0, 100, ...)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (the target is for 2 cores)")
    parser.add_argument("--out", default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    from remus_env.collect import collect
    from remus_env.dataset import split_dataset
    from remus_env.experiments import paper_experiment

    record = 600.0 if args.quick else 2000.0
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    result: dict = {"benchmark": "rnn", "record_seconds": record, "bar_train_seconds": BAR_SECONDS,
                    "units": "metrics in normalised (training-scaler [-1, 1]) units unless *_physical",
                    "machine": {"platform": platform.platform(), "torch": torch.__version__,
                                "threads": torch.get_num_threads()},
                    "experiments": {}}
    t_all = time.perf_counter()
    numbers = (1, 4, 8) if args.all else (4,)
    if args.experiments:
        numbers = tuple(int(x) for x in args.experiments.split(","))
    for number in numbers:
        data = collect(paper_experiment(number, record_seconds=record))
        train, _ = split_dataset(data)
        exp = {"samples": len(data), "train_samples": len(train)}
        for kind in kinds:
            runs = [run_one(kind, 100 * s, train, data) for s in range(args.seeds)]
            exp[kind] = runs[0] if len(runs) == 1 else {"runs": runs, "summary": summarise(runs)}
            print(f"exp {number} {kind}: {max(r['train_seconds'] for r in runs):.1f} s, "
                  f"rmse(all) {runs[0]['free_run']['all']['rmse']:.3g}", file=sys.stderr, flush=True)
        result["experiments"][data.name] = exp
    result["total_seconds"] = time.perf_counter() - t_all
    text = json.dumps(_clean(result), indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return result


if __name__ == "__main__":
    main()
