"""``remus sweep``: a hyperparameter sweep of one model kind with Ray Tune.

    remus sweep --model KIND --data TRAIN.npz [...] --validation VAL.npz [...] --out DIR
                [--trials N] [--space SPACE.toml|json] [--seed S] [--cpus-per-trial C]
                [--address ADDR] [--horizon H] [--stride K] [--quiet]

Trains ``--trials`` configurations of ``KIND`` (trial 0: the defaults of ``remus train``) on
the whole ``--data`` records and scores each on the ``--validation`` records (the H-step
score of :mod:`remus_app.sweep`), with Ray Tune's random search over the kind's default space
or ``--space`` on top of it. Writes ``DIR/trials.csv``, ``DIR/trials.json``, ``DIR/best/``
(the best trial's model directory) and ``DIR/summary.json`` (best against the default); Tune's
own files go to ``DIR/tune``. Everything about the search, the score and the files is in
:mod:`remus_app.sweep`.

Ray: without ``--address`` a local Ray cluster is started for the sweep (all the machine's
CPUs, no dashboard) and shut down after it; ``--address`` (e.g. ``auto`` or ``ray://host:10001``)
joins a running cluster, which is left running (its nodes need this package installed; with
several nodes ``DIR`` must be a folder every node sees at the same path, since Tune keeps the
trials' checkpoints there). If this process is already connected to Ray (a script or test that
called ``ray.init``), that connection is used and left open.

Checks before Ray starts (each a one-line error, exit status 2): the kind (a name of the registry), ``--trials`` >= 1,
the data files (``DatasetError``), the training records (channels, one sample time, long enough
for the default configuration's lags) and the validation records (the same channels and sample
time, long enough for the default configuration's lags and the horizon: trial 0 can always be
scored; a drawn configuration the records are too short for fails and is recorded), the space
file (:func:`remus_app.sweep.load_space`),
``--out`` (writable, and not already holding a sweep: reruns are refused, see
:mod:`remus_app.sweep`). After ``ray.init``: a cluster with fewer CPUs than ``--cpus-per-trial``
(the trials would wait for ever). Exit status 0 when some trial scored, 1 when none did (the
table still records every error). Ray, Tune and torch are imported only when the command runs.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from . import argtypes
from .requires import UsageError, check_out_dir, reported, require, require_torch

#: default ``--trials``
TRIALS = 20
WHO = "remus sweep"


def add_sweep_parser(sub: "argparse._SubParsersAction[Any]") -> None:
    """Add ``remus sweep`` to the sub-parsers of ``remus``.

    :param sub: what ``add_subparsers`` returned
    """
    p = sub.add_parser("sweep", help="hyperparameter sweep of one model kind on Ray Tune, scored on a validation "
                                     "record (needs torch and ray[tune])",
                       description="Train --trials configurations of a model kind (trial 0: the remus train defaults; "
                                   "the others drawn at random from the kind's space or --space) on the whole --data "
                                   "records, score each by the RMSE of its H-step-ahead predictions on the "
                                   "--validation records, and write DIR/trials.csv, DIR/trials.json, DIR/best/ (the "
                                   "best model) and DIR/summary.json (best against the default).")
    p.add_argument("--model", dest="kind", required=True, metavar="KIND",
                   help="model kind: a name of surrogates.registry.KINDS (remus train --help lists them), e.g. "
                        "mogp_fitc, rnn1")
    argtypes.renamed(p, "--kind", "--model")
    p.add_argument("--data", required=True, nargs="+", help="training dataset files (whole records), one sample time")
    p.add_argument("--validation", required=True, nargs="+", help="validation dataset file(s): the score's records")
    p.add_argument("--out", required=True, help="sweep folder (created; must not hold a sweep already)")
    p.add_argument("--trials", type=argtypes.positive_int, default=TRIALS,
                   help=f"trials, the default configuration (trial 0) included, >= 1 (default {TRIALS})")
    p.add_argument("--space", default=None, metavar="FILE",
                   help="a .toml or .json space: entries that replace the default space's, key by key "
                        "(key = value | [choices] | {randint|uniform|loguniform = [lo, hi]}; see remus_app.sweep)")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the random search (default 0)")
    p.add_argument("--cpus-per-trial", type=argtypes.positive_int, default=1, metavar="C",
                   help="CPUs (and torch threads) per trial (default 1)")
    p.add_argument("--address", default=None,
                   help="a running Ray cluster to join (e.g. auto, ray://HOST:10001); default: start a local one")
    p.add_argument("--horizon", type=argtypes.int_at_least(1, 1000), default=None, metavar="H",
                   help="steps ahead of the score (default 24: 12 s at 0.5 s)")
    p.add_argument("--stride", type=argtypes.positive_int, default=1, metavar="K",
                   help="score from every K-th start of the validation records (default 1: every start)")
    p.add_argument("--quiet", action="store_true", help="no Tune progress table")
    p.set_defaults(func=run_sweep)


def _check_data(args: argparse.Namespace, space: dict[str, Any], horizon: int) -> tuple[list[Any], list[Any]]:
    """The training and validation records, checked against the kind's default model."""
    from remus_env.dataset import DatasetError, load_dataset
    from surrogates.narx import check_dataset, check_training, common_sample_time

    from .sweep import build_model, default_config

    seen: dict[Path, str] = {}
    for name in [*args.data, *args.validation]:  # X.npz and X.json are one record
        path = Path(name)
        key = (path.with_suffix("") if path.suffix.lower() in (".npz", ".json") else path).resolve()
        if key in seen:
            raise UsageError(f"{WHO}: --data and --validation name the record {key.name} twice ({seen[key]} and "
                             f"{name}): a validation record must not be a training record")
        seen[key] = name
    with reported(WHO, DatasetError):  # missing, corrupt or foreign files
        train = [load_dataset(p) for p in args.data]
        validation = [load_dataset(p) for p in args.validation]
    model = build_model(args.kind, default_config(args.kind, space))
    with reported(WHO, ValueError):  # other channels, sample times, records too short for the default lags
        narx = check_training(train, model.narx)
        for ds in validation:
            check_dataset(ds, narx)
        common_sample_time([*train, *validation])
    need = max(model.narx.max_lag, 1) + horizon + 1
    short = [f"{ds.name} ({len(ds)})" for ds in validation if len(ds) < need]
    if short:
        raise UsageError(f"{WHO}: validation record(s) {', '.join(short)} have fewer than {need} samples, the default "
                         f"configuration's lags + --horizon {horizon} + 1; use longer records or a smaller --horizon")
    return train, validation


def run_sweep(args: argparse.Namespace) -> int:
    """``remus sweep``: check everything, start (or join) Ray, sweep, write the results.

    :param args: the parsed options
    """
    require_torch(WHO)
    require("ray", WHO)  # the scale extra: Ray with Tune
    from surrogates import registry
    from surrogates.persistence import ModelFileError

    from . import sweep
    from .jsonio import write_json

    horizon = sweep.HORIZON if args.horizon is None else args.horizon
    with reported(WHO, ValueError):  # an unknown kind, a bad space file
        registry.get(args.kind)
        space = sweep.load_space(args.space, args.kind) if args.space else sweep.check_space(
            args.kind, sweep.SPACES[args.kind])
    train, validation = _check_data(args, space, horizon)
    out = check_out_dir(args.out, WHO)
    with reported(WHO, ValueError):
        sweep.check_fresh(out)

    import ray

    started = not ray.is_initialized()
    if started:
        local: dict[str, Any] = {} if args.address else {"include_dashboard": False}  # only when starting one
        with reported(WHO, ConnectionError, RuntimeError, ValueError):  # no cluster at --address
            ray.init(address=args.address or "local", log_to_driver=not args.quiet, **local)
    t0 = time.perf_counter()
    try:
        cpus = float(ray.cluster_resources().get("CPU", 0))
        if cpus < args.cpus_per_trial:
            raise UsageError(f"{WHO}: --cpus-per-trial {args.cpus_per_trial}: the Ray cluster has {cpus:g} CPU(s)")
        records = sweep.run_search(args.kind, space, train, validation, trials=args.trials, out=out, seed=args.seed,
                                   cpus_per_trial=args.cpus_per_trial, horizon=horizon, stride=args.stride,
                                   verbose=0 if args.quiet else 1)
    finally:
        if started:
            ray.shutdown()
    wall = time.perf_counter() - t0
    searched = [k for k, e in space.items() if not sweep._is_constant(e)]
    best = sweep.best_trial(records)
    best_dir, rescored = None, None
    if best is not None:
        with reported(WHO, ModelFileError, ValueError):
            best_dir, rescored = sweep.save_best(best, out, validation, train, horizon, args.stride)
    public = [{k: v for k, v in r.items() if k != "checkpoint"} for r in records]
    sweep.write_text(out / "trials.csv", sweep.table_csv(public, searched))
    starts = "every start" if args.stride == 1 else f"every {args.stride}th start"
    metric = (f"RMSE of {horizon}-step-ahead predictions from {starts} of the validation records, in the training "
              f"records' scaled units [-1, 1], pooled over runs, steps and outputs (lower is better)")
    write_json(out / "trials.json", {"kind": args.kind, "metric": metric, "trials": public})
    default = records[0] if records else None
    summary = sweep.summary(args.kind, records, best, default, space=space, metric=metric, horizon=horizon,
                            stride=args.stride, train=train, validation=validation, seed=args.seed,
                            cpus_per_trial=args.cpus_per_trial, cluster_cpus=cpus, wall_seconds=wall,
                            best_dir=best_dir, rescored=rescored)
    write_json(out / "summary.json", summary)
    failed = sum(r["status"] != "ok" for r in records)
    print(f"{out / 'trials.csv'}: {len(records)} trial(s) of {args.kind} in {wall:.1f} s, {failed} failed or diverged")
    if best is None:
        print(f"{WHO}: no trial scored; see the errors in {out / 'trials.csv'}")
        return 1
    print(f"{best_dir}: best trial {best['trial']} score {best['score']:.4g}; default (trial 0) "
          + ("failed" if summary["default"]["score"] is None else f"{summary['default']['score']:.4g}")
          + (f", {summary['improvement_percent']:.1f} % better" if summary["improvement_percent"] is not None else ""))
    return 0
