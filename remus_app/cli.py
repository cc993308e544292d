"""``remus``: the project's command line.

    remus collect --experiment 1..8|all --out DIR [--seed S] [--mode open|closed]
                  [--record-seconds T] [--sample-time DT]
    remus collect --list
    remus train --model mogp|independent-gp|mogp-pitc|mogp-fitc|rnn1|rnn2|gru --data FILE.. --out DIR
    remus evaluate --model DIR --data FILE --propagation naive|mc|taylor --out DIR
    remus reproduce --out DIR [--quick] [--jobs N] [--resume]
    remus bench --out DIR [--quick]

Each sub-command explains itself with ``--help``. torch is only imported by the commands that
need it, so ``remus --help`` is instant.
"""

from __future__ import annotations

import argparse
import sys

from remus_env import __version__
from remus_env.cli import add_collect_parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="remus",
        description="REMUS 100 simulator, identification datasets and learned surrogates.",
    )
    parser.add_argument("--version", action="version", version=f"remus100-gym {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    add_collect_parser(sub)
    add_train_parser(sub)
    add_evaluate_parser(sub)
    add_reproduce_parser(sub)
    add_bench_parser(sub)
    return parser


MODEL_CHOICES = ("mogp", "independent-gp", "mogp-pitc", "mogp-fitc", "rnn1", "rnn2", "gru")


def add_train_parser(sub) -> None:
    p = sub.add_parser("train", help="train a surrogate on the training split of datasets",
                       description="Fit a model on the first part (--split) of each dataset and write a "
                                   "model directory (model.json + tensors.pt) that load() and the "
                                   "surrogate env accept.")
    p.add_argument("--model", required=True, choices=MODEL_CHOICES)
    p.add_argument("--data", required=True, nargs="+", help="dataset files (.npz or .json)")
    p.add_argument("--out", required=True, help="model directory to write")
    p.add_argument("--split", type=float, default=0.5, help="training fraction of each record (default 0.5)")
    p.add_argument("--layout", choices=("all", "own"), default="all", help="NARX regressors (default all)")
    p.add_argument("--lags", type=int, default=3, help="output and input lags (default 3)")
    p.add_argument("--target", choices=("absolute", "delta"), default="absolute",
                   help="next-step velocities (default, the paper) or their increments v_k - v_{k-1}")
    p.add_argument("--restarts", type=int, default=1, help="starts of the GP's uncoupled stage (default 1)")
    p.add_argument("--max-iter", type=int, default=40, help="L-BFGS-B iterations of the coupled/sparse stage")
    p.add_argument("--inducing", type=int, default=200, help="inducing points (sparse models)")
    p.add_argument("--epochs", type=int, default=None, help="training epochs of the networks (default: the model's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run_train)


def add_evaluate_parser(sub) -> None:
    p = sub.add_parser("evaluate", help="free-run a trained model over a dataset and write metrics + figures",
                       description="Simulate the model free-run over the whole record (true commands, its "
                                   "own outputs fed back) and write OUT/metrics.json and +/-2 sigma figures.")
    p.add_argument("--model", required=True, help="model directory")
    p.add_argument("--data", required=True, help="dataset file")
    p.add_argument("--propagation", choices=("naive", "mc", "taylor"), default="naive")
    p.add_argument("--particles", type=int, default=100, help="Monte Carlo particles (default 100)")
    p.add_argument("--split", choices=("validation", "all"), default="validation",
                   help="samples the headline metrics cover (default: the validation part)")
    p.add_argument("--train-fraction", type=float, default=0.5)
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run_evaluate)


def _load_datasets(paths):
    from remus_env.dataset import DatasetError, load_dataset

    try:
        return [load_dataset(p) for p in paths]
    except DatasetError as e:
        raise SystemExit(f"remus: {e}") from None


def run_train(args) -> int:
    import time

    from remus_env.dataset import split_dataset

    from .mogp import MOGP, MOGPConfig
    from .narx import NARXConfig

    datasets = _load_datasets(args.data)
    train = [split_dataset(d, args.split)[0] for d in datasets]
    narx = NARXConfig(output_lags=args.lags, input_lags=args.lags, layout=args.layout, target=args.target)
    kind = args.model
    if kind in ("rnn1", "rnn2", "gru"):
        model, total, unit = _network(kind, narx, args)
    else:
        config = MOGPConfig(narx=narx, coupled=kind != "independent-gp",
                            inference={"mogp-pitc": "pitc", "mogp-fitc": "fitc"}.get(kind, "exact"),
                            restarts=args.restarts, max_iter=args.max_iter, num_inducing=args.inducing, seed=args.seed)
        model = MOGP(config)
        total = config.max_iter + (config.restarts * config.max_iter_independent if config.inference == "exact" else 0)
        unit = "eval"
    bar = None
    if not args.quiet:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=f"train {kind}", unit=unit, disable=None)

    def progress(i: int, loss: float) -> None:
        if bar is not None:
            bar.n = min(int(i), total)
            bar.set_postfix(log_lik=f"{-loss:.1f}") if unit == "eval" else bar.set_postfix(loss=f"{loss:.3g}")
            bar.refresh()

    t0 = time.perf_counter()
    try:
        model.fit(train, callback=progress)
    except ValueError as e:
        raise SystemExit(f"remus train: {e}") from None
    finally:
        if bar is not None:
            bar.close()
    out = model.save(args.out)
    score = f"log marginal likelihood {-model.nll():.2f}" if hasattr(model, "nll") else \
        f"final training loss {model.history[-1]:.4g}" if getattr(model, "history", None) else ""
    print(f"{out}: {model.name} trained on {sum(len(d) for d in train)} samples of {len(train)} record(s) "
          f"in {time.perf_counter() - t0:.1f} s, {score}")
    return 0


def _network(kind: str, narx, args):
    """An untrained RNN1/RNN2/GRU with the CLI's seed and epochs; (model, total epochs, unit)."""
    import dataclasses

    from .rnn import make_model

    model = make_model(kind)
    changes = {"seed": args.seed, "narx": narx}
    if args.epochs is not None:
        if kind == "gru":
            changes["epochs"] = args.epochs
        else:
            changes["lm"] = dataclasses.replace(model.config.lm, epochs=args.epochs)
    model = make_model(kind, dataclasses.replace(model.config, **changes))
    total = getattr(model, "total_epochs", None) or 1
    return model, int(total), "epoch"


def run_evaluate(args) -> int:
    import json
    from pathlib import Path

    from .metrics import evaluate
    from .persistence import ModelFileError, load
    from .plots import plot_freerun, plot_one_step
    from .simulate import simulate

    try:
        model = load(args.model)
    except ModelFileError as e:
        raise SystemExit(f"remus evaluate: {e}") from None
    (ds,) = _load_datasets([args.data])
    run = simulate(model, ds, args.propagation, particles=args.particles, seed=args.seed)
    result = evaluate(run, args.split, args.train_fraction)
    result_all = evaluate(run, "all", args.train_fraction)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"model": model.name, "propagation": args.propagation, "dataset": ds.name, **result,
           "whole_record": {k: result_all[k] for k in ("metrics", "physical", "range")}}
    if hasattr(model, "press_loo") and model.config.inference == "exact":
        doc["press_loo"] = {"per_output": dict(zip(("u", "v", "w", "p", "q", "r"), map(float, model.press_loo()))),
                            "note": "leave-one-time-step-out on the training rows, normalised units"}
    from remus_env.dataset import atomic_write

    text = json.dumps(doc, indent=2, allow_nan=True) + "\n"
    atomic_write(out / "metrics.json", lambda f: f.write(text.encode()))
    title = f"{model.name} on {ds.name}: free run, {args.propagation} propagation"
    plot_freerun(run, out / f"freerun_{args.propagation}.png", title, args.train_fraction)
    if hasattr(model, "predict"):
        plot_one_step(model, ds, out / "one_step.png", f"{model.name} on {ds.name}: one-step-ahead", args.train_fraction)
    m = result["metrics"]
    print(f"{out / 'metrics.json'}: {model.name} {args.propagation} on {ds.name} ({args.split}): "
          f"rmse {m['rmse']:.4g}, mae {m['mae']:.4g}, sse {m['sse']:.4g}"
          + (f", coverage {m['coverage_2sigma']:.1%}, nlpd {m['nlpd']:.3g}" if "nlpd" in m else "")
          + (f", DIVERGED at step {result['diverged_step']}" if result["diverged"] else ""))
    return 0


def add_reproduce_parser(sub) -> None:
    p = sub.add_parser(
        "reproduce", help="re-run the seed paper's study end to end (tables, figures, sensitivity)",
        description="Collect the paper's 8 experiments, train MOGP, independent GP, RNN1, RNN2 and GRU on the "
                    "first half of each, free-run them over the whole record, run the training-size study "
                    "(500..4000 s) and write OUT/results.json, OUT/report.md and figures. The full study takes "
                    "about an hour on 2 cores; --quick (experiments 4 and 8 on 1000 s records, 400/700/1000 s "
                    "sensitivity, smaller budgets) about 3 minutes. Every finished unit is saved as it completes; "
                    "--resume skips them.")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quick", action="store_true", help="the reduced study (make demo)")
    p.add_argument("--jobs", type=int, default=1, help="units trained in parallel processes (default 1)")
    p.add_argument("--resume", action="store_true", help="skip units already finished with the same settings")
    p.add_argument("--threads", type=int, default=None, help="torch threads per job (default: cores / jobs)")
    p.add_argument("--experiments", type=int, nargs="+", default=None, help="subset of experiments 1..8")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="training seeds of the networks (default 0); the GPs are fitted once")
    p.add_argument("--no-sensitivity", action="store_true", help="skip the training-size study")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run_reproduce)


def run_reproduce(args) -> int:
    import dataclasses

    from .study import FULL, QUICK, run_study

    config = QUICK if args.quick else FULL
    changes = {}
    if args.experiments:
        changes["experiments"] = tuple(args.experiments)
    if args.seeds:
        changes["seeds"] = tuple(args.seeds)
    if args.no_sensitivity:
        changes["sensitivity_seconds"] = ()
    if args.jobs < 1:
        raise SystemExit("remus reproduce: --jobs must be >= 1")
    try:
        config = dataclasses.replace(config, **changes)
    except ValueError as e:
        raise SystemExit(f"remus reproduce: {e}") from None
    results = run_study(config, args.out, jobs=args.jobs, resume=args.resume, progress=not args.quiet,
                        threads=args.threads)
    failed = sum(a["failed_or_diverged"] for a in results["average"].values())
    errors = [m for e in results["experiments"] + results["sensitivity"] for m, r in e["models"].items() if r.get("error")]
    if errors:
        print(f"remus reproduce: {len(errors)} unit(s) failed; see runs/*/*/result.json; rerun with --resume to retry them")
        return 1
    if failed:
        print(f"remus reproduce: {failed} model run(s) diverged in free run (reported as such)")
    return 0


def add_bench_parser(sub) -> None:
    p = sub.add_parser("bench", help="run every benchmark and write one JSON with machine information",
                       description="Run the env, MOGP, RNN and surrogate-env benchmarks (benchmarks/*.py) one "
                                   "after another (never in parallel: timings on a shared machine are noisy) and "
                                   "write OUT/bench.json.")
    p.add_argument("--out", required=True)
    p.add_argument("--quick", action="store_true", help="short versions of each benchmark")
    p.add_argument("--only", nargs="+", default=None, help="benchmark names (env mogp rnn surrogate)")
    p.set_defaults(func=run_bench)


def run_bench(args) -> int:
    from .bench import run_benchmarks

    doc = run_benchmarks(args.out, quick=args.quick, only=args.only)
    bad = [name for name, r in doc["benchmarks"].items() if "error" in r]
    print(f"{doc['path']}: {len(doc['benchmarks'])} benchmark(s)" + (f", FAILED: {', '.join(bad)}" if bad else ""))
    return 1 if bad else 0


def main(argv: "list[str] | None" = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
