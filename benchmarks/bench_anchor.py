"""Our exact MOGP against the GPyTorch anchor (exact LMC) on the paper's experiment 4; prints one JSON object.

Data: the paper's experiment 4 (chirp+ramp on all inputs, open loop, 1.5 s), first half for
training, the paper's regressors (3 lags of each). Models (``--kinds``): registry kinds trained by
:func:`surrogates.training.train` with their defaults (``mogp``: exact, ML-II, 40 + 100
L-BFGS-B iterations; ``gpytorch_lmc``: exact below 1 000 rows, 40 L-BFGS iterations). Per model:
training time and the free run (naive propagation) over the whole record, scored on the
validation half by :func:`surrogates.metrics.evaluate` (RMSE, NLPD, ±2 sigma coverage, per
output too).

Run: ``python benchmarks/bench_anchor.py [--record-seconds 600] [--kinds mogp gpytorch_lmc] [--out FILE]``.
The default 2000 s is the paper's record (664 training rows); 600 s gives 197.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import torch


def log(msg: str) -> None:
    print(f"[bench_anchor {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record-seconds", type=float, default=2000.0)
    ap.add_argument("--kinds", nargs="+", default=["mogp", "gpytorch_lmc"])
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    from remus_env.collect import collect
    from remus_env.dataset import split_dataset
    from remus_env.experiments import paper_experiment
    from surrogates.metrics import evaluate
    from surrogates.simulate import simulate
    from surrogates.training import train as train_model

    data = collect(paper_experiment(4, record_seconds=args.record_seconds))
    train, _ = split_dataset(data)
    result: dict = {"benchmark": "anchor", "experiment": 4, "record_seconds": args.record_seconds,
                    "training_samples": len(train), "propagation": "naive", "scored_on": "validation half",
                    "machine": {"python": platform.python_version(), "torch": torch.__version__,
                                "threads": torch.get_num_threads(), "cpus": os.cpu_count()},
                    "models": {}}
    for kind in args.kinds:
        log(f"training {kind} ...")
        model = train_model(kind, [train])
        run = simulate(model, data, "naive")
        scored = evaluate(run, "validation")
        meta = model.state()[0]
        result["models"][kind] = {
            "train_seconds": model.provenance["train_seconds"], "rows": int(model.provenance["training_samples"]),
            "inference": meta.get("inference", meta["config"].get("inference")),
            "validation": scored["metrics"],
            "validation_per_output": {k: {m: v[m] for m in ("rmse", "nlpd", "coverage_2sigma")}
                                      for k, v in scored["per_output"].items()},
            "diverged": bool(run.diverged)}
        m = result["models"][kind]["validation"]
        log(f"{kind}: {m} ({result['models'][kind]['train_seconds']:.1f} s)")
    text = json.dumps(result, indent=1, default=float)
    print(text)
    if args.out:
        tmp = args.out + ".tmp"
        with open(tmp, "w") as f:
            f.write(text + "\n")
        os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
