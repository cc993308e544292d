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

Each sub-command explains itself with ``--help``. Every user error (a bad option value, a missing
or corrupt file, an output folder that cannot be written, a model that cannot do what is asked)
is one line on stderr, ``remus <command>: <message>``, and exit status 2, never a traceback:
argparse's errors through :class:`~remus_app.argtypes.RemusArgumentParser`, the rest as
:class:`~remus_app.requires.UsageError`, which :func:`main` prints. The library's documented
errors (:class:`remus_env.dataset.DatasetError`, :class:`surrogates.persistence.ModelFileError`,
the ``ValueError`` of a bad argument) are turned into that line around the calls that raise
them, and only there: anything else is a bug and shows its traceback. ``--out`` is checked
(created, written to) before any work. Importing this module imports neither torch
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

from . import argtypes
from .argtypes import RemusArgumentParser
from .collect_cli import add_collect_parser
from .requires import UsageError, check_out_dir, reported, require_torch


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
    """The ``remus`` parser with its five sub-commands (every parser a
    :class:`~remus_app.argtypes.RemusArgumentParser`)."""
    parser = RemusArgumentParser(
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


def add_train_parser(sub: "argparse._SubParsersAction[RemusArgumentParser]") -> None:
    """Add ``remus train`` to the sub-parsers of ``remus``.

    :param sub: what ``add_subparsers`` returned
    """
    p = sub.add_parser("train", help="train a surrogate on the training split of datasets (needs torch)",
                       description="Fit a model on the first part (--split) of each dataset and write a "
                                   "model directory (model.json + tensors.pt) that load() and the "
                                   "surrogate env accept.")
    p.add_argument("--model", required=True, metavar="KIND", choices=_LazyChoices("remus train", _kind_names),
                   help="model kind: %(choices)s")
    p.add_argument("--data", required=True, nargs="+", help="dataset files (.npz or .json)")
    p.add_argument("--out", required=True, help="model directory to write")
    p.add_argument("--split", type=argtypes.fraction, default=0.5,
                   help="training fraction of each record, in (0, 1) (default 0.5)")
    p.add_argument("--layout", choices=("all", "own"), default="all", help="NARX regressors (default all)")
    p.add_argument("--lags", type=argtypes.positive_int, default=3, help="output and input lags, >= 1 (default 3)")
    p.add_argument("--target", choices=("absolute", "delta"), default="absolute",
                   help="next-step velocities (default, the paper) or their increments v_k - v_{k-1}")
    p.add_argument("--restarts", type=argtypes.positive_int, default=None,
                   help="training starts: the GP's uncoupled stage, the networks' seeded trainings (default: the model's)")
    p.add_argument("--max-iter", type=argtypes.positive_int, default=None,
                   help="L-BFGS-B iterations of the GP's coupled/sparse stage (default: the model's, 40)")
    p.add_argument("--inducing", dest="num_inducing", type=argtypes.positive_int, default=None,
                   help="inducing points of the sparse GPs (default: the model's, 200)")
    p.add_argument("--epochs", type=argtypes.positive_int, default=None,
                   help="training epochs of the networks (default: the model's)")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="training seed (default 0)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run_train)


def add_evaluate_parser(sub: "argparse._SubParsersAction[RemusArgumentParser]") -> None:
    """Add ``remus evaluate`` to the sub-parsers of ``remus``.

    :param sub: what ``add_subparsers`` returned
    """
    p = sub.add_parser("evaluate", help="free-run a trained model over a dataset and write metrics + figures (needs torch)",
                       description="Simulate the model free-run over the whole record (true commands, its "
                                   "own outputs fed back) and write OUT/metrics.json and +/-2 sigma figures.")
    p.add_argument("--model", required=True, help="model directory")
    p.add_argument("--data", required=True, help="dataset file")
    p.add_argument("--propagation", default="naive", metavar="PROPAGATION",
                   choices=_LazyChoices("remus evaluate", _propagation_names),
                   help="uncertainty propagation: %(choices)s (default naive)")
    p.add_argument("--particles", type=argtypes.particles, default=100, help="Monte Carlo particles, >= 2 (default 100)")
    p.add_argument("--split", choices=("validation", "all"), default="validation",
                   help="samples the headline metrics cover (default: the validation part)")
    p.add_argument("--train-fraction", type=argtypes.fraction, default=0.5,
                   help="the model's training part of the record, in (0, 1) (default 0.5)")
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="Monte Carlo seed (default 0)")
    p.set_defaults(func=run_evaluate)


def _load_datasets(paths: Sequence[str], who: str) -> list[Any]:
    """The datasets at ``paths``; a :class:`~remus_env.dataset.DatasetError` (missing, corrupt,
    foreign file) is ``who``'s one-line :class:`UsageError`.

    :param paths: dataset files (.npz or .json)
    :param who: the command
    """
    from remus_env.dataset import DatasetError, load_dataset

    with reported(who, DatasetError):
        return [load_dataset(p) for p in paths]


def train_settings(kind: Any, args: argparse.Namespace) -> dict[str, Any]:
    """The registry settings of ``kind`` that the ``remus train`` options give (options left at
    their default are the model's own); an option the kind has no setting for is an error.

    :param kind: the registry entry (:class:`surrogates.registry.ModelKind`)
    :param args: the parsed ``remus train`` options
    :raises UsageError: an option that does not apply to ``kind``
    """
    settings: dict[str, Any] = {}
    for key, option in TRAIN_SETTINGS.items():
        value = getattr(args, key)  # the option's dest is the setting's name
        if value is None:
            continue
        if key not in kind.settings:
            raise UsageError(f"remus train: {option} does not apply to {kind.name} "
                             f"(its options: {', '.join(TRAIN_SETTINGS[k] for k in TRAIN_SETTINGS if k in kind.settings)})")
        settings[key] = value
    return settings


def run_train(args: argparse.Namespace) -> int:
    """``remus train``: check everything (options, data, ``--out``), fit, save.

    :param args: the parsed options
    """
    who = "remus train"
    require_torch(who)
    import time

    from remus_env.dataset import split_dataset
    from surrogates import registry
    from surrogates.narx import NARXConfig

    kind = registry.get(args.model)
    settings = train_settings(kind, args)
    datasets = _load_datasets(args.data, who)
    with reported(who, ValueError):  # a split leaving too little data, a bad NARX or budget setting
        train = [split_dataset(d, args.split)[0] for d in datasets]
        narx = NARXConfig(output_lags=args.lags, input_lags=args.lags, layout=args.layout, target=args.target)
        model = registry.make(kind.name, narx, args.seed, settings)
    check_out_dir(args.out, who)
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
        with reported(who, ValueError):  # data the model cannot use (too short, not finite, ...)
            model.fit(train, callback=progress)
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
    """``remus evaluate``: check everything (model, data, propagation, ``--out``), free-run,
    write ``metrics.json`` (strict JSON: a diverged run's metrics are null) and the figures.

    :param args: the parsed options
    """
    who = "remus evaluate"
    require_torch(who)
    from surrogates.metrics import evaluate
    from surrogates.narx import check_dataset
    from surrogates.persistence import ModelFileError
    from surrogates.plots import plot_freerun, plot_one_step
    from surrogates.registry import kind_of, load
    from surrogates.simulate import simulate

    from .jsonio import write_json

    with reported(who, ModelFileError):
        model = load(args.model)
    kind = kind_of(model)
    (ds,) = _load_datasets([args.data], who)
    with reported(who, ValueError):  # a propagation the kind does not offer (the registry says which)
        kind.check_propagation(args.propagation)
    with reported(who, ValueError):  # a record too short for the model's lags, or not finite
        check_dataset(ds, model.narx)
    out = check_out_dir(args.out, who)
    with reported(who, ValueError):  # what simulate and evaluate refuse about this record
        run = simulate(model, ds, args.propagation, particles=args.particles, seed=args.seed)
        result = evaluate(run, args.split, args.train_fraction)
        result_all = evaluate(run, "all", args.train_fraction)
    doc = {"model": kind.name, "propagation": args.propagation, "dataset": ds.name, **result,
           "whole_record": {k: result_all[k] for k in ("metrics", "physical", "range")}}
    if kind.leave_one_out:
        doc["press_loo"] = {"per_output": dict(zip(("u", "v", "w", "p", "q", "r"), map(float, model.press_loo()))),
                            "note": "leave-one-time-step-out on the training rows, normalised units"}
    write_json(out / "metrics.json", doc)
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


def add_reproduce_parser(sub: "argparse._SubParsersAction[RemusArgumentParser]") -> None:
    """Add ``remus reproduce`` to the sub-parsers of ``remus``.

    :param sub: what ``add_subparsers`` returned
    """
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
    p.add_argument("--jobs", type=argtypes.positive_int, default=1, help="units trained in parallel processes (default 1)")
    p.add_argument("--resume", action="store_true", help="skip units already finished with the same settings")
    p.add_argument("--threads", type=argtypes.positive_int, default=None,
                   help="torch threads per job (default: cores / jobs); part of each unit's fingerprint, so "
                        "changing it (or --jobs) reruns the units on --resume")
    p.add_argument("--experiments", type=argtypes.experiment_number, nargs="+", default=None,
                   help="subset of experiments 1..8")
    p.add_argument("--seeds", type=argtypes.seed, nargs="+", default=None,
                   help="training seeds of the networks (default 0); the GPs are fitted once")
    p.add_argument("--no-sensitivity", action="store_true", help="skip the training-size study")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run_reproduce)


def run_reproduce(args: argparse.Namespace) -> int:
    """``remus reproduce``: check the options and ``--out``, run (or resume) the study.

    :param args: the parsed options
    """
    who = "remus reproduce"
    require_torch(who)
    import dataclasses

    from .study import FULL, QUICK, run_study

    config = QUICK if args.quick else FULL
    changes: dict[str, Any] = {}
    for option, values in (("--experiments", args.experiments), ("--seeds", args.seeds)):
        if values and len(set(values)) < len(values):
            raise UsageError(f"{who}: {option} lists a value twice: {' '.join(map(str, values))}")
    if args.experiments:
        changes["experiments"] = tuple(args.experiments)
    if args.seeds:
        changes["seeds"] = tuple(args.seeds)
    if args.no_sensitivity:
        changes["sensitivity_seconds"] = ()
    with reported(who, ValueError):  # the study's own checks of its configuration
        config = dataclasses.replace(config, **changes)
    check_out_dir(args.out, who)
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


def add_bench_parser(sub: "argparse._SubParsersAction[RemusArgumentParser]") -> None:
    """Add ``remus bench`` to the sub-parsers of ``remus``.

    :param sub: what ``add_subparsers`` returned
    """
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
    """``remus bench``: check the checkout, torch and ``--out``, then run the benchmarks.

    :param args: the parsed options
    """
    from .bench import check_bench, run_benchmarks

    check_bench(args.out, args.only)
    doc = run_benchmarks(args.out, quick=args.quick, only=args.only)
    bad = [name for name, r in doc["benchmarks"].items() if "error" in r]
    print(f"{doc['path']}: {len(doc['benchmarks'])} benchmark(s)" + (f", FAILED: {', '.join(bad)}" if bad else ""))
    return 1 if bad else 0


def main(argv: "Sequence[str] | None" = None) -> int:
    """Run ``remus`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status. A
    :class:`~remus_app.requires.UsageError` (any user error: a bad option, a missing optional
    dependency, a bad input file, an output folder that cannot be written, a command that needs
    a source checkout) is printed as one line on stderr and returns 2 (its ``exit_status``).

    :param argv: the arguments after ``remus``
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except UsageError as e:
        print(" ".join(str(e).split()), file=sys.stderr)
        return e.exit_status


if __name__ == "__main__":
    sys.exit(main())
