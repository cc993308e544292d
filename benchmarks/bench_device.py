"""The models on every device this machine has: exact MOGP training and a planner's batched
rollout with variance, on the CPU always and on CUDA when it is available; prints one JSON object.

- ``train``: wall time of exact MOGP training (``MOGPConfig()`` defaults: one uncoupled start of
  100 L-BFGS-B iterations, 40 coupled ones) at paper size: the paper's experiment 4 (chirp+ramp
  on all inputs, 2000 s at 1.5 s), first half, 664 NARX rows x 6 outputs = 3984 stacked targets,
  27 regressors (``benchmarks/bench_mogp.py``'s problem). Median of ``--train-repeats`` fits,
  each from scratch, with the NLL reached.
- ``rollout``: one call of the planners' surrogate backend
  (:class:`remus_control.backends.SurrogateModel`, naive propagation *with* variance) on 4096
  candidate action sequences x 24 steps from a cruise start: per step one batched prediction
  of 4096 means and 6 x 6 covariances. Median of ``--rollout-repeats`` calls after one untimed
  warm-up call. The model is the CPU-trained one, moved to each device (``model.to``), so the
  devices roll out the same model and ``max_abs_diff_vs_cpu`` compares their numbers.

Each device's work ends with :func:`surrogates.device.synchronize` before the clock stops (CUDA
runs asynchronously). A device this machine lacks is reported as ``"not available"`` (the key
``devices.cuda`` always exists). Timings on a shared 2-core machine are noisy: quote medians.

Run: ``python benchmarks/bench_device.py [--quick] [--out FILE]``; ``--quick`` is a 600 s record
(196 rows, n = 1176), 256 candidates and one repeat of each, a few minutes on 2 cores. Smaller
settings for tests: ``--record-seconds``, ``--candidates``, ``--horizon``, ``--max-iter``,
``--max-iter-independent``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from typing import Any

import numpy as np
import torch


def log(msg: str) -> None:
    print(f"[bench_device {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _timed(fn: Any, device: torch.device) -> tuple[float, Any]:
    """(seconds, result) of ``fn()``, waiting for the device's queued work before the clock stops."""
    from surrogates.device import synchronize

    synchronize(device)
    t0 = time.perf_counter()
    out = fn()
    synchronize(device)
    return time.perf_counter() - t0, out


def _warm_up(device: torch.device) -> None:
    """Start the device's libraries (CUDA context, cuBLAS and cuSOLVER handles) outside the timings."""
    a = torch.randn(64, 64, dtype=torch.float64, device=device)
    torch.linalg.cholesky(a @ a.T + 64 * torch.eye(64, dtype=torch.float64, device=device))
    from surrogates.device import synchronize

    synchronize(device)


def main(argv: "list[str] | None" = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="600 s record, 256 candidates, one repeat each (the defaults below otherwise)")
    parser.add_argument("--record-seconds", type=float, default=None, help="record length [s] (default 2000)")
    parser.add_argument("--candidates", type=int, default=None, help="rollout candidates (default 4096)")
    parser.add_argument("--horizon", type=int, default=24, help="rollout steps (default 24)")
    parser.add_argument("--train-repeats", type=int, default=None, help="training runs per device (default 1)")
    parser.add_argument("--rollout-repeats", type=int, default=None, help="timed rollouts per device (default 3)")
    parser.add_argument("--max-iter", type=int, default=None, help="coupled-stage iterations (default: MOGPConfig's)")
    parser.add_argument("--max-iter-independent", type=int, default=None,
                        help="uncoupled-stage iterations (default: MOGPConfig's)")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    parser.add_argument("--out", default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    record = args.record_seconds if args.record_seconds is not None else (600.0 if args.quick else 2000.0)
    candidates = args.candidates if args.candidates is not None else (256 if args.quick else 4096)
    train_repeats = args.train_repeats if args.train_repeats is not None else 1
    rollout_repeats = args.rollout_repeats if args.rollout_repeats is not None else (1 if args.quick else 3)
    for name, value in (("--candidates", candidates), ("--horizon", args.horizon), ("--train-repeats", train_repeats),
                        ("--rollout-repeats", rollout_repeats), ("--threads", args.threads)):
        if value < 1:
            parser.error(f"{name} must be >= 1, got {value}")
    torch.set_num_threads(args.threads)

    from remus_control.backends import History, SurrogateModel
    from remus_env.collect import collect
    from remus_env.dataset import split_dataset
    from remus_env.experiments import paper_experiment
    from remus_env.params import resolve_params
    from remus_env.simulator import CRUISE_RPM, default_state
    from surrogates import training
    from surrogates.device import available_devices, resolve_device
    from surrogates.mogp import MOGP
    from surrogates.training import train as train_model

    data = collect(paper_experiment(4, record_seconds=record))
    train, _ = split_dataset(data)
    changes = {k: v for k, v in (("max_iter", args.max_iter), ("max_iter_independent", args.max_iter_independent))
               if v is not None}
    rng = np.random.default_rng(0)
    actions = np.clip(rng.normal(0.0, 0.4, size=(candidates, args.horizon, 3)), -1.0, 1.0)
    history = History()
    history.start(default_state(resolve_params(None)), np.array([CRUISE_RPM, 0.0, 0.0]))

    devices = available_devices()
    result: dict[str, Any] = {
        "benchmark": "device",
        "settings": {"record_seconds": record, "candidates": candidates, "horizon": args.horizon,
                     "train_repeats": train_repeats, "rollout_repeats": rollout_repeats,
                     "mogp_config": {k: v for k, v in training.build("mogp", settings=changes).config.to_dict().items()
                                     if k != "narx"},
                     "propagation": "naive with variance", "dtype": "float64"},
        "machine": {"platform": platform.platform(), "torch": torch.__version__, "threads": torch.get_num_threads(),
                    "cuda_device": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None},
        "devices": {"cpu": None, "cuda": "not available"},
    }
    reference: "dict[str, np.ndarray] | None" = None
    cpu_model: "MOGP | None" = None
    for name in devices:
        device = resolve_device(name)
        _warm_up(device)
        fits = []
        model = None
        for _ in range(train_repeats):
            seconds, model = _timed(lambda dev=device: train_model("mogp", [train], settings=changes, device=dev), device)
            fits.append(seconds)
            log(f"{name}: trained the exact MOGP in {seconds:.2f} s (NLL {model.nll():.2f})")
        assert model is not None
        if cpu_model is None:
            cpu_model = model
        entry: dict[str, Any] = {
            "train": {"seconds_median": statistics.median(fits), "seconds": fits, "nll": model.nll(),
                      "evaluations": len(model.history), "rows": model.data.N if model.data else 0,
                      "stacked_targets": (model.data.N * model.data.D) if model.data else 0}}
        rolled = MOGP.from_state(*cpu_model.state(), where="the CPU-trained model", device=device)
        backend = SurrogateModel(rolled, "naive", variance=True)
        backend.predict(history, actions[:, :1])  # warm-up (prediction engine, device kernels)
        times, pred = [], None
        for _ in range(rollout_repeats):
            seconds, pred = _timed(lambda b=backend: b.predict(history, actions), device)
            times.append(seconds)
            log(f"{name}: {candidates} x {args.horizon} rollout with variance in {seconds:.2f} s")
        assert pred is not None and pred.std_scaled is not None
        median = statistics.median(times)
        entry["rollout"] = {"seconds_median": median, "seconds": times,
                            "candidate_steps_per_second": candidates * args.horizon / median,
                            "alive_fraction_at_end": float(pred.alive[:, -1].mean())}
        numbers = {"states": pred.states, "std_scaled": pred.std_scaled}
        if reference is None:
            reference = numbers
        else:
            entry["rollout"]["max_abs_diff_vs_cpu"] = {
                k: float(np.nanmax(np.abs(numbers[k] - reference[k]))) for k in numbers}
        result["devices"][name] = entry
    cpu, cuda = result["devices"]["cpu"], result["devices"]["cuda"]
    if isinstance(cuda, dict):
        result["speedup_cuda_over_cpu"] = {"train": cpu["train"]["seconds_median"] / cuda["train"]["seconds_median"],
                                           "rollout": cpu["rollout"]["seconds_median"]
                                           / cuda["rollout"]["seconds_median"]}
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        from remus_env.files import atomic_write

        atomic_write(args.out, lambda f: f.write((text + "\n").encode()))
    return result


if __name__ == "__main__":
    main()
