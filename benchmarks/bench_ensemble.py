"""Training cost of the deep ensembles: K members trained together against one network, same data,
same run; prints one JSON object.

Data: ``collect_control`` episodes at 0.5 s (the held-out manoeuvre benchmark's training data,
``benchmarks/bench_horizon.py``), the planning regressors. Timed, one after the other in one
process: RNN1 (Levenberg-Marquardt, one restart), the RNN1 ensemble with 2 and 5 members, the GRU
(Adam, one restart) and the GRU ensemble with 2 and 5 members at the GRU's epochs, and each
ensemble's 256-candidate x 24-step rollout with its variance. The ensembles' time grows with K
by the slope between the 2- and the 5-member runs; the time one member would take alone is
that line at K = 1.

Run: ``python benchmarks/bench_ensemble.py [--episodes 5] [--record-seconds 300] [--epochs E]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import Any

import numpy as np
import torch

from remus_env.timing import median_time


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--record-seconds", type=float, default=300.0)
    ap.add_argument("--rnn1-epochs", type=int, default=60, help="the RNN1 ensemble's Adam epochs (default 60)")
    ap.add_argument("--gru-epochs", type=int, default=150, help="the GRU's and the GRU ensemble's epochs (default 150)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from remus_env.control_data import collect_control
    from surrogates.horizon import split_for_calibration
    from surrogates.rollout import prepare_model, rollout
    from surrogates.training import train

    data = collect_control(args.episodes, record_seconds=args.record_seconds, seed=args.seed)
    records, _ = split_for_calibration(data, 0.2)
    runs = [("rnn1", {"restarts": 1, "epochs": 10}),
            ("rnn1_ensemble", {"members": 2, "epochs": args.rnn1_epochs}),
            ("rnn1_ensemble", {"members": 5, "epochs": args.rnn1_epochs}),
            ("gru", {"restarts": 1, "epochs": args.gru_epochs}),
            ("gru_ensemble", {"members": 2, "epochs": args.gru_epochs}),
            ("gru_ensemble", {"members": 5, "epochs": args.gru_epochs})]
    start = data[0].states[10]
    actions = np.random.default_rng(0).uniform(-1, 1, (256, 24, 3))
    out: list[dict[str, Any]] = []
    for kind, settings in runs:
        t0 = time.perf_counter()
        model = train(kind, records, narx="planning", settings=settings, seed=args.seed)
        seconds = time.perf_counter() - t0
        prepared = prepare_model(model)
        roll = median_time(lambda p=prepared: rollout(p, start, actions, variance=True), repeats=3)
        out.append({"kind": kind, "settings": settings, "train_seconds": seconds, "rollout_256x24_seconds": roll})
        print(f"[bench_ensemble] {kind} {settings}: {seconds:.1f} s, rollout {roll:.3f} s", file=sys.stderr, flush=True)

    def per_member(kind: str) -> dict[str, float]:
        two, five = (r["train_seconds"] for r in out if r["kind"] == kind)
        slope = (five - two) / 3.0
        return {"seconds_per_extra_member": slope, "one_member_alone_extrapolated": two - slope,
                "five_members": five, "five_over_one_extrapolated": five / max(two - slope, 1e-9)}

    result = {"benchmark": "ensemble_training_cost", "episodes": args.episodes, "record_seconds": args.record_seconds,
              "training_samples": int(sum(len(d) for d in records)), "runs": out,
              "scaling": {"rnn1_ensemble": per_member("rnn1_ensemble"), "gru_ensemble": per_member("gru_ensemble")},
              "machine": {"python": platform.python_version(), "torch": torch.__version__,
                          "threads": torch.get_num_threads(), "cpus": os.cpu_count()}}
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
