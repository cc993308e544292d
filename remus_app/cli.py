"""``remus``: the project's command line.

    remus collect --experiment 1..8|all --out DIR [--seed S] [--mode open|closed]
                  [--record-seconds T] [--sample-time DT]
    remus collect --list
    remus train --model KIND --data FILE.. --out DIR     (KIND: a name of surrogates.registry.KINDS,
                                                          mogp, independent_gp, mogp_pitc, mogp_fitc,
                                                          rnn1, rnn2, gru)
    remus evaluate --model DIR --data FILE --propagation naive|mc|taylor --out DIR
    remus reproduce --out DIR [--quick] [--jobs N] [--resume]
    remus bench --out DIR [--quick]

Each sub-command explains itself with ``--help``. Importing this module imports neither torch
nor :mod:`surrogates`: ``remus --help`` is instant and ``remus collect`` runs in a base install.
The commands that learn import torch when they run; without it they print one line, how to
install it (:mod:`remus_app.requires`), and exit with status 2. The model kinds (``--model``)
and propagations come from :mod:`surrogates.registry` and :mod:`surrogates.propagation`, read
only when a command needs them.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable, Iterator, Sequence

from remus_env import __version__

from .collect_cli import add_collect_parser
from .requires import UsageError, require_torch


class _LazyChoices:
    """``choices=`` for argparse that reads the names from the model layer only when argparse
    checks a value or formats the sub-command's help (both need torch, which this module does not
    import): ``load()`` returns the names; without torch, :class:`MissingDependency` for ``who``."""

    def __init__(self, who: str, load: Callable[[], Sequence[str]]) -> None:
        self.who = who
        self._load = load

    def _names(self) -> Sequence[str]:
        require_torch(self.who)
        return self._load()

    def __contains__(self, value: object) -> bool:
        return value in self._names()

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())


def _kind_names() -> Sequence[str]:
    from surrogates.registry import KINDS

    return tuple(KINDS)


def _propagation_names() -> Sequence[str]:
    from surrogates.propagation import PROPAGATIONS

    return tuple(PROPAGATIONS)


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


#: ``remus train`` options that set a model kind's training settings (registry key -> option)
TRAIN_SETTINGS = {"restarts": "--restarts", "max_iter": "--max-iter", "num_inducing": "--inducing", "epochs": "--epochs"}


def add_train_parser(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = sub.add_parser("train", help="train a surrogate on the training split of datasets (needs torch)",
                       description="Fit a model on the first part (--split) of each dataset and write a "
                                   "model directory (model.json + tensors.pt) that load() and the "
                                   "surrogate env accept.")
    p.add_argument("--model", required=True, metavar="KIND", choices=_LazyChoices("remus train", _kind_names),
                   help="model kind: %(choices)s")
    p.add_argument("--data", required=True, nargs="+", help="dataset files (.npz or .json)")
    p.add_argument("--out", required=True, help="model directory to write")
    p.add_argument("--split", type=float, default=0.5, help="training fraction of each record (default 0.5)")
    p.add_argument("--layout", choices=("all", "own"), default="all", help="NARX regressors (default all)")
    p.add_argument("--lags", type=int, default=3, help="output and input lags (default 3)")
    p.add_argument("--target", choices=("absolute", "delta"), default="absolute",
                   help="next-step velocities (default, the paper) or their increments v_k - v_{k-1}")
    p.add_argument("--restarts", type=int, default=None,
                   help="training starts: the GP's uncoupled stage, the networks' seeded trainings (default: the model's)")
    p.add_argument("--max-iter", type=int, default=None,
                   help="L-BFGS-B iterations of the GP's coupled/sparse stage (default: the model's, 40)")
    p.add_argument("--inducing", dest="num_inducing", type=int, default=None,
                   help="inducing points of the sparse GPs (default: the model's, 200)")
    p.add_argument("--epochs", type=int, default=None, help="training epochs of the networks (default: the model's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run_train)


def add_evaluate_parser(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = sub.add_parser("evaluate", help="free-run a trained model over a dataset and write metrics + figures (needs torch)",
                       description="Simulate the model free-run over the whole record (true commands, its "
                                   "own outputs fed back) and write OUT/metrics.json and +/-2 sigma figures.")
    p.add_argument("--model", required=True, help="model directory")
    p.add_argument("--data", required=True, help="dataset file")
    p.add_argument("--propagation", default="naive", metavar="PROPAGATION",
                   choices=_LazyChoices("remus evaluate", _propagation_names),
                   help="uncertainty propagation: %(choices)s (default naive)")
    p.add_argument("--particles", type=int, default=100, help="Monte Carlo particles (default 100)")
    p.add_argument("--split", choices=("validation", "all"), default="validation",
                   help="samples the headline metrics cover (default: the validation part)")
    p.add_argument("--train-fraction", type=float, default=0.5)
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run_evaluate)


def _load_datasets(paths: Sequence[str]) -> list[Any]:
    from remus_env.dataset import DatasetError, load_dataset

    try:
        return [load_dataset(p) for p in paths]
    except DatasetError as e:
        raise SystemExit(f"remus: {e}") from None


def train_settings(kind: Any, args: argparse.Namespace) -> dict[str, Any]:
    """The registry settings of ``kind`` that the ``remus train`` options give (options left at
    their default are the model's own); an option the kind has no setting for is an error."""
    settings: dict[str, Any] = {}
    for key, option in TRAIN_SETTINGS.items():
        value = getattr(args, key)  # the option's dest is the setting's name
        if value is None:
            continue
        if key not in kind.settings:
            raise SystemExit(f"remus train: {option} does not apply to {kind.name} "
                             f"(its options: {', '.join(TRAIN_SETTINGS[k] for k in TRAIN_SETTINGS if k in kind.settings)})")
        settings[key] = value
    return settings


def run_train(args: argparse.Namespace) -> int:
    require_torch("remus train")
    import time

    from remus_env.dataset import split_dataset
    from surrogates import registry
    from surrogates.narx import NARXConfig

    kind = registry.get(args.model)
    settings = train_settings(kind, args)
    datasets = _load_datasets(args.data)
    train = [split_dataset(d, args.split)[0] for d in datasets]
    narx = NARXConfig(output_lags=args.lags, input_lags=args.lags, layout=args.layout, target=args.target)
    model = registry.make(kind.name, narx, args.seed, settings)
    if kind.family == "gp":  # the callback counts likelihood evaluations of both stages
        c = model.config
        total, unit = c.max_iter + (c.restarts * c.max_iter_independent if c.inference == "exact" else 0), "eval"
    else:  # epochs over all restarts
        total, unit = max(1, int(model.total_epochs)), "epoch"
    bar = None
    if not args.quiet:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, desc=f"train {kind.name}", unit=unit, disable=None)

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
    if kind.family == "gp":
        score = f"log marginal likelihood {-model.nll():.2f}"
    else:
        score = f"final training loss {model.history[-1]:.4g}" if model.history else ""
    print(f"{out}: {kind.name} trained on {sum(len(d) for d in train)} samples of {len(train)} record(s) "
          f"in {time.perf_counter() - t0:.1f} s, {score}")
    return 0


def run_evaluate(args: argparse.Namespace) -> int:
    require_torch("remus evaluate")
    import json
    from pathlib import Path

    from remus_env.files import atomic_write
    from surrogates.metrics import evaluate
    from surrogates.persistence import ModelFileError
    from surrogates.plots import plot_freerun, plot_one_step
    from surrogates.registry import kind_of, load
    from surrogates.simulate import simulate

    try:
        model = load(args.model)
    except ModelFileError as e:
        raise SystemExit(f"remus evaluate: {e}") from None
    kind = kind_of(model)
    (ds,) = _load_datasets([args.data])
    try:
        run = simulate(model, ds, args.propagation, particles=args.particles, seed=args.seed)
    except ValueError as e:  # a propagation the kind does not have, a record that does not fit
        raise SystemExit(f"remus evaluate: {e}") from None
    result = evaluate(run, args.split, args.train_fraction)
    result_all = evaluate(run, "all", args.train_fraction)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"model": kind.name, "propagation": args.propagation, "dataset": ds.name, **result,
           "whole_record": {k: result_all[k] for k in ("metrics", "physical", "range")}}
    if kind.leave_one_out:
        doc["press_loo"] = {"per_output": dict(zip(("u", "v", "w", "p", "q", "r"), map(float, model.press_loo()))),
                            "note": "leave-one-time-step-out on the training rows, normalised units"}
    text = json.dumps(doc, indent=2, allow_nan=True) + "\n"
    atomic_write(out / "metrics.json", lambda f: f.write(text.encode()))
    title = f"{kind.name} on {ds.name}: free run, {args.propagation} propagation"
    plot_freerun(run, out / f"freerun_{args.propagation}.png", title, args.train_fraction)
    if kind.has_variance:
        plot_one_step(model, ds, out / "one_step.png", f"{kind.name} on {ds.name}: one-step-ahead", args.train_fraction)
    m = result["metrics"]
    print(f"{out / 'metrics.json'}: {kind.name} {args.propagation} on {ds.name} ({args.split}): "
          f"rmse {m['rmse']:.4g}, mae {m['mae']:.4g}, sse {m['sse']:.4g}"
          + (f", coverage {m['coverage_2sigma']:.1%}, nlpd {m['nlpd']:.3g}" if "nlpd" in m else "")
          + (f", DIVERGED at step {result['diverged_step']}" if result["diverged"] else ""))
    return 0


def add_reproduce_parser(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = sub.add_parser(
        "reproduce", help="re-run the seed paper's study end to end (tables, figures, sensitivity; needs torch)",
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
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="training seeds of the networks (default 0); the GPs are fitted once")
    p.add_argument("--no-sensitivity", action="store_true", help="skip the training-size study")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run_reproduce)


def run_reproduce(args: argparse.Namespace) -> int:
    require_torch("remus reproduce")
    import dataclasses

    from .study import FULL, QUICK, run_study

    config = QUICK if args.quick else FULL
    changes: dict[str, Any] = {}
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


def add_bench_parser(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    from .bench import BENCHMARKS

    p = sub.add_parser("bench", help="run every benchmark and write one JSON with machine information "
                                     "(source checkout; needs torch)",
                       description="Run the env, MOGP, RNN and surrogate-env benchmarks (benchmarks/*.py of a "
                                   "source checkout) one after another (never in parallel: timings on a shared "
                                   "machine are noisy) and write OUT/bench.json.")
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.add_argument("--quick", action="store_true", help="short versions of each benchmark")
    p.add_argument("--only", nargs="+", default=None, choices=tuple(BENCHMARKS), metavar="NAME",
                   help="benchmark names: %(choices)s (default all)")
    p.set_defaults(func=run_bench)


def run_bench(args: argparse.Namespace) -> int:
    from .bench import check_bench, run_benchmarks

    check_bench(args.out, args.only)
    doc = run_benchmarks(args.out, quick=args.quick, only=args.only)
    bad = [name for name, r in doc["benchmarks"].items() if "error" in r]
    print(f"{doc['path']}: {len(doc['benchmarks'])} benchmark(s)" + (f", FAILED: {', '.join(bad)}" if bad else ""))
    return 1 if bad else 0


def main(argv: "Sequence[str] | None" = None) -> int:
    """Run ``remus`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status. A
    :class:`~remus_app.requires.UsageError` (a missing optional dependency, a command that needs
    a source checkout) is printed as one line on stderr and returns 2."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except UsageError as e:
        print(e, file=sys.stderr)
        return e.exit_status


if __name__ == "__main__":
    sys.exit(main())
