"""``remus collect``: the simulator side of the command line.

Adds the ``collect`` sub-command to the ``remus`` parser (:mod:`remus_app.cli`). It uses only
:mod:`remus_env` (base dependencies): it never imports :mod:`surrogates` or torch, so it runs
in a base install without the ``learn`` extra. Its option values are checked when parsed
(:mod:`remus_app.argtypes`), ``--out`` before any work, and the collector's own refusals (a
sample time that is not a multiple of the simulator's control period) are one line, exit 2.
"""

from __future__ import annotations

import argparse
import time

from remus_env.experiments import EXPERIMENT_NAMES, PROTOCOL, paper_experiment

from . import argtypes
from .requires import UsageError, check_out_dir, reported


def add_collect_parser(subparsers: "argparse._SubParsersAction") -> argparse.ArgumentParser:
    """Add ``remus collect`` to the sub-parsers of ``remus``; returns its parser.

    :param subparsers: what :meth:`argparse.ArgumentParser.add_subparsers` returned
    """
    p = subparsers.add_parser(
        "collect",
        help="record the seed paper's identification experiments (1..8) as datasets",
        description="Run the paper's excitation experiments on Remus100-v0 and write "
                    "DIR/NAME.npz + DIR/NAME.json (+ DIR/NAME.png) per experiment.",
    )
    p.add_argument("--experiment", default=None, type=argtypes.experiment_list,
                   help="1..8, a comma list such as 1,4,8, or 'all'")
    p.add_argument("--out", default=None, help="output folder (created if missing)")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="seed for sensor noise/randomisation (default 0)")
    p.add_argument("--mode", choices=("open", "closed"), default="open",
                   help="open loop (paper) or closed loop (depth/heading autopilot + excitation)")
    p.add_argument("--record-seconds", type=argtypes.record_seconds, default=PROTOCOL["record_seconds"],
                   help=f"record length [s], at most {argtypes.MAX_RECORD_SECONDS:g} (default 2000; the switch "
                        "from chirp to step/ramp is at half)")
    p.add_argument("--sample-time", type=argtypes.sample_time, default=PROTOCOL["sample_time"],
                   help="sample time [s], a multiple of the 0.1 s control period (default 1.5)")
    p.add_argument("--params", default=None, type=argtypes.parameter_set,
                   help="parameter set name (default prestero_appendixB)")
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG figure of each dataset")
    p.add_argument("--list", action="store_true", help="list the experiments and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_collect)
    return p


def parse_experiments(text: str) -> list[int]:
    """The experiment numbers of an ``--experiment`` value (``all``, ``4`` or ``1,4,8``).

    :param text: the value
    :raises UsageError: not such a value
    """
    try:
        return argtypes.experiment_list(text)
    except argparse.ArgumentTypeError as e:
        raise UsageError(f"remus collect: --experiment {e}") from None


def run_collect(args: argparse.Namespace) -> int:
    """``remus collect``: check the options and ``--out``, collect, write the datasets.

    :param args: the parsed options
    """
    who = "remus collect"
    if args.list:
        for n, name in EXPERIMENT_NAMES.items():
            e = paper_experiment(n)
            print(f"{n}  {e.name:28s} {name}")
        return 0
    if args.experiment is None or args.out is None:
        raise UsageError(f"{who}: --experiment and --out are required (or use --list)")
    from remus_env.collect import collect_batch, envelope_usage
    from remus_env.plots import plot_dataset

    numbers = parse_experiments(args.experiment) if isinstance(args.experiment, str) else args.experiment
    if args.sample_time > args.record_seconds / 2:
        raise UsageError(f"{who}: --record-seconds {args.record_seconds:g} holds fewer than 2 samples of "
                         f"--sample-time {args.sample_time:g}")
    with reported(who, ValueError):  # what the experiment and signal definitions refuse
        experiments = [paper_experiment(n, args.record_seconds, args.sample_time) for n in numbers]
    out = check_out_dir(args.out, who)
    t0 = time.perf_counter()
    with reported(who, ValueError):  # the collector's refusals: a sample time off the control period, ...
        datasets = collect_batch(experiments, mode=args.mode, seed=args.seed, params=args.params,
                                 progress=not args.quiet)
    for ds in datasets:
        path = ds.save(out)
        if not args.no_plots:
            plot_dataset(ds, out / f"{ds.name}.png")
        use = envelope_usage(ds)
        worst = max(use, key=lambda k: use[k])
        v = ds.velocities
        ended = f", ended at {ds.meta['terminated']['time']:.1f} s ({ds.meta['terminated']['reason']})" \
            if ds.meta.get("terminated") else ""
        print(f"{path}: {len(ds)} samples x {ds.sample_time:g} s, {args.mode} loop, "
              f"u {v[:, 0].min():.2f}..{v[:, 0].max():.2f} m/s, envelope use {use[worst]:.0%} ({worst}){ended}")
    print(f"collected {len(datasets)} dataset(s) in {time.perf_counter() - t0:.1f} s -> {out}/")
    return 0
