"""Surrogate-env speed at paper size; prints one JSON object.

Model: the exact MOGP (``MOGPConfig(restarts=1)``) trained on the first half of the paper's
experiment 4 (2000 s at 1.5 s, open loop: 664 NARX rows x 6 outputs = 3984 stacked targets),
trained once and cached in ``--model-dir`` (about 100-160 s on 2 cores); a sparse PITC model
(200 inducing points) is cached beside it for comparison.

- ``step``: median wall time of one ``Remus100Surrogate-v0`` step *with variance* (full 6x6
  covariance in ``info``), naive propagation, through the model's prediction engine
  (:mod:`surrogates.exact_predictor`), with ``--threads`` and with one thread, and through
  the general block code (``ExactInference.use_engine = False``); Taylor and Monte Carlo (32 particles)
  steps; the same for the PITC model. Bar: <= 2 ms (exact).
- ``free_run``: the exact model's naive free run over the whole record (``simulate``, what
  ``remus evaluate`` and the study run), per step, covariances included. Bar: <= 2 ms.
- ``profile``: where one exact single-point prediction spends its time: kernel blocks, the
  product with the panels of L^-1 (against a triangular solve with the 3984 x 3984 Cholesky
  factor), the rest.
- ``rollout``: :func:`surrogates.rollout.rollout` of 256 candidates x 20 steps: means only
  (``variance=False``, what the CEM planner uses) and with the naive variance. Bar: <= 0.5 s.

Run: ``python benchmarks/bench_surrogate.py --model-dir bench-out/surrogate [--threads 2] [--quick] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from remus_env.timing import median_time


def use_block_code(model):
    """``model`` predicting through the general block code of exact inference from now on (the
    engine's reference; ``ExactInference.use_engine``), its factors shared; returns the model."""
    model.inference.use_engine = False
    return model


def log(msg: str) -> None:
    print(f"[bench_surrogate {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def cached_models(model_dir: Path) -> tuple[Path, Path, Path]:
    """(exact model dir, PITC model dir, dataset .npz): trained and written once, then reused."""
    from remus_env.collect import collect
    from remus_env.dataset import split_dataset
    from remus_env.experiments import paper_experiment
    from surrogates.training import train as train_model

    exact, pitc, data_dir = model_dir / "mogp", model_dir / "mogp_pitc", model_dir / "data"
    files = sorted(data_dir.glob("*.npz")) if data_dir.is_dir() else []
    if files:
        from remus_env.dataset import load_dataset

        ds = load_dataset(files[0])
    else:
        ds = collect(paper_experiment(4))
        files = [ds.save(data_dir)]
    train, _ = split_dataset(ds)
    for path, kind, settings in ((exact, "mogp", {"restarts": 1}), (pitc, "mogp_pitc", {"num_inducing": 200})):
        if not (path / "model.json").exists():
            log(f"training {path.name} on {len(train)} samples (cached in {path})")
            t0 = time.perf_counter()
            train_model(kind, [train], settings=settings).save(path)
            log(f"trained {path.name} in {time.perf_counter() - t0:.1f} s")
    return exact, pitc, files[0]


def env_step_time(model: "Path | object", repeats: int, **kwargs) -> float:
    import gymnasium as gym

    import surrogates  # noqa: F401

    model = str(model) if isinstance(model, Path) else model
    env = gym.make("Remus100Surrogate-v0", model=model, max_episode_steps=-1, **kwargs)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = np.column_stack([rng.uniform(0.3, 0.7, 4096), rng.uniform(-0.3, 0.3, (4096, 2))])
    i = [0]

    def step() -> None:
        env.step(actions[i[0] % len(actions)])
        i[0] += 1
        if i[0] % 50 == 0:  # stay near the training data
            env.reset()

    return median_time(step, repeats, warmup=2)


def profile_single_point(model_dir: Path, data_file: Path, repeats: int) -> dict:
    from remus_env.dataset import load_dataset
    from surrogates.narx import regressors
    from surrogates.registry import load

    model = load(model_dir)
    t0 = time.perf_counter()
    engine = model.inference.prediction_engine()
    build = time.perf_counter() - t0
    X, _ = regressors(load_dataset(data_file), model.narx, model.scaler)
    x = torch.as_tensor(X[700:701])
    D, N, L = 6, model.data.N, model.inference.factors.L
    rhs = torch.randn(D * N, D, dtype=torch.float64)
    kernel = median_time(lambda: engine._exp_blocks(x), repeats, warmup=2)
    panels = median_time(lambda: engine._solve(rhs), repeats, warmup=2)
    solve = median_time(lambda: torch.linalg.solve_triangular(L, rhs, upper=False), repeats, warmup=2)
    total = median_time(lambda: model.predict(x), repeats, warmup=2)
    few, many = X[600:604], X[600:664]  # products with the panels; one triangular solve (>= SOLVE_ROWS rows)
    ours = [model.predict(few), model.mean_jacobian(X[600:632]), model.predict(many)]
    use_block_code(model)
    blocks_total = median_time(lambda: model.predict(x), repeats, warmup=2)
    theirs = [model.predict(few), model.mean_jacobian(X[600:632]), model.predict(many)]
    cov_scale = float(theirs[0]["var_f"].min())
    return {"stacked_n": D * N, "cholesky_MB": L.numel() * 8 / 1e6,
            "engine_build_s": build, "panels_MB": sum(p.numel() for _, _, p in engine.panels) * 8 / 1e6,
            "predict_ms": 1e3 * total, "block_code_predict_ms": 1e3 * blocks_total,
            "kernel_blocks_ms": 1e3 * kernel, "panel_product_ms": 1e3 * panels,
            "triangular_solve_ms": 1e3 * solve, "other_ms": 1e3 * max(0.0, total - kernel - panels),
            "max_abs_diff_engine_vs_block_code": {
                "mean": float((ours[0]["mean"] - theirs[0]["mean"]).abs().max()),
                "var_f_relative": float(((ours[0]["var_f"] - theirs[0]["var_f"]) / theirs[0]["var_f"]).abs().max()),
                "cov_f": float((ours[0]["cov_f"] - theirs[0]["cov_f"]).abs().max()),
                "smallest_var_f": cov_scale,
                "jacobian": float((ours[1] - theirs[1]).abs().max()),
                "cov_f_batched_solve": float((ours[2]["cov_f"] - theirs[2]["cov_f"]).abs().max())}}


def free_run_step_time(model_dir: Path, data_file: Path, repeats: int = 3) -> dict:
    """``simulate(model, record, "naive")`` over the whole experiment-4 record, per step: the mean
    recursion step by step, then every step's covariance in one batch (section 9.2: the naive
    variance does not feed back)."""
    from remus_env.dataset import load_dataset
    from surrogates.registry import load
    from surrogates.simulate import simulate

    model, record = load(model_dir), load_dataset(data_file)
    steps = len(record) - model.narx.max_lag
    seconds = median_time(lambda: simulate(model, record, "naive"), repeats, warmup=1)
    return {"steps": steps, "naive_with_covariance_ms_per_step": 1e3 * seconds / steps, "bar_ms": 2.0}


def block_code_model(model_dir: Path):
    """The saved model, predicting through the general block code instead of its engine."""
    from surrogates.registry import load

    return use_block_code(load(model_dir))


def rollout_time(model_dir: Path, repeats: int, variance: bool, B: int = 256, T: int = 20) -> float:
    from surrogates.rollout import prepare_model, rollout

    prepared = prepare_model(str(model_dir))
    rng = np.random.default_rng(1)
    start = np.array([1.5436, 0, 0, 0, 0, 0, 0, 0, 50.0, 0, 0, 0])
    actions = np.concatenate([rng.uniform(0.3, 0.7, (B, T, 1)), rng.uniform(-0.5, 0.5, (B, T, 2))], axis=2)
    return median_time(lambda: rollout(prepared, start, actions, "naive", task="depth_heading",
                                       setpoints=[52.0, 0.3], variance=variance), repeats, warmup=1)


def main(argv: "list[str] | None" = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model-dir", default="bench-out/surrogate", help="cache of the trained models and data")
    parser.add_argument("--threads", type=int, default=2,
                        help="torch intra-op threads (default 2: the cores of these machines)")
    parser.add_argument("--repeats", type=int, default=50, help="timed env steps per measurement")
    parser.add_argument("--out", default=None, help="also write the JSON here")
    parser.add_argument("--quick", action="store_true", help="10 repeats, no exact rollout with variance (~10 s)")
    args = parser.parse_args(argv)
    if args.quick:
        args.repeats = min(args.repeats, 10)
    torch.set_num_threads(args.threads)
    exact, pitc, data_file = cached_models(Path(args.model_dir))
    result: dict = {"benchmark": "surrogate",
                    "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "torch": torch.__version__,
                                "threads": torch.get_num_threads(), "load_average": list(os.getloadavg())},
                    "model": {"exact": str(exact), "pitc": str(pitc), "data": str(data_file)}}
    r = args.repeats
    log("env steps")
    step = {
        "exact_naive_ms": 1e3 * env_step_time(exact, r),
        "exact_naive_block_code_ms": 1e3 * env_step_time(block_code_model(exact), r),
        "exact_taylor_ms": 1e3 * env_step_time(exact, r, propagation="taylor"),
        "exact_mc32_ms": 1e3 * env_step_time(exact, max(5, r // 5), propagation="mc", particles=32),
        "pitc_naive_ms": 1e3 * env_step_time(pitc, r),
        "pitc_mc32_ms": 1e3 * env_step_time(pitc, r, propagation="mc", particles=32),
        "bar_ms": 2.0,
    }
    torch.set_num_threads(1)
    step["exact_naive_1thread_ms"] = 1e3 * env_step_time(exact, r)
    torch.set_num_threads(args.threads)
    step["exact_meets_bar"] = step["exact_naive_ms"] <= step["bar_ms"]
    result["step"] = step
    log(f"step: {step}")
    result["free_run"] = free_run_step_time(exact, data_file)
    log(f"free run: {result['free_run']}")
    result["profile"] = profile_single_point(exact, data_file, r)
    log(f"profile: {result['profile']}")
    log("rollouts")
    roll = {"candidates": 256, "steps": 20,
            "exact_means_s": rollout_time(exact, 3, variance=False),
            "pitc_means_s": rollout_time(pitc, 3, variance=False),
            "pitc_with_variance_s": rollout_time(pitc, 3, variance=True),
            "exact_with_variance_s": None if args.quick else rollout_time(exact, 1, variance=True),
            "bar_s": 0.5}
    roll["exact_means_meets_bar"] = roll["exact_means_s"] <= roll["bar_s"]
    result["rollout"] = roll
    result["machine"]["load_average_end"] = list(os.getloadavg())
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        from remus_env.files import atomic_write

        atomic_write(Path(args.out), lambda f: f.write((text + "\n").encode()))
    return result


if __name__ == "__main__":
    main()
