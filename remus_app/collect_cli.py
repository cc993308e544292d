"""``remus collect``: the simulator side of the command line.

    remus collect --experiment 1..8|all --out DIR [--mode open|closed] [--record-seconds T] [--sample-time DT]
    remus collect --experiment control --out DIR [--episodes N] [--record-seconds T] [--sample-time DT]
                  [--randomize]
    remus collect --experiment manoeuvres --out DIR [--sample-time DT]
    remus collect --experiment zigzag_10_10|zigzag_20_20|turning_circle|spiral[,...] --out DIR [--sample-time DT]

(all with ``[--seed S] [--params SET] [--no-plots] [--quiet]``; ``--list`` lists what there is).
The paper's experiments default to 2000 s at 1.5 s (:mod:`remus_env.experiments`); ``control``
(closed-loop control episodes, :mod:`remus_env.control_data`) to 8 episodes of 600 s at 0.5 s;
``manoeuvres`` (the five standard manoeuvres, :mod:`remus_env.manoeuvres`, fixed lengths) to 0.5 s.
``--episodes`` and ``--randomize`` apply to ``control`` only, ``--mode`` to the paper's
experiments only, ``--record-seconds`` not to ``manoeuvres`` nor to a named manoeuvre: anything
else is a usage error.

The standard manoeuvres by name (:data:`MANOEUVRE_NAMES`, one or a comma list, run together):
the 10/10 and 20/20 zigzags, the turning circle and the spiral
(:data:`remus_env.manoeuvres.MANOEUVRE_EXPERIMENTS`). They default to **0.1 s** samples, not
0.5 s: their measures (overshoot angles, advance, transfer) depend on when the rudder switches,
and the zigzag's switch comes at the first sample past the heading threshold, so at 0.5 s an
overshoot could be up to ~5 deg too large (the vehicle turns at ~10 deg/s). Whenever a collected
record is a manoeuvre with measures (zigzags, turning circle, spiral; also those of
``--experiment manoeuvres``), ``DIR/manoeuvre_report.json`` holds them
(:func:`remus_env.manoeuvres.manoeuvre_metrics`), one line each is printed, and (unless
``--no-plots``) ``DIR/NAME_manoeuvre.png`` shows the manoeuvre
(:func:`remus_env.plots.plot_manoeuvre`).

Adds the ``collect`` sub-command to the ``remus`` parser (:mod:`remus_app.cli`). It uses only
:mod:`remus_env` (base dependencies): it never imports :mod:`surrogates` or torch, so it runs
in a base install without the ``learn`` extra. Its option values are checked when parsed
(:mod:`remus_app.argtypes`), ``--out`` before any work, and the collector's own refusals (a
sample time that is not a multiple of the simulator's control period) are one line, exit 2.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any, Callable, Iterable

from remus_env.dataset import Dataset
from remus_env.experiments import EXPERIMENT_NAMES, PROTOCOL, paper_experiment

from . import argtypes
from .requires import UsageError, check_out_dir, reported

#: ``--experiment control`` defaults: episodes, record length [s] and sample time [s] (the sample
#: time is also the longest accepted: :data:`remus_env.control_data.MAX_CONTROL_SAMPLE_TIME`)
CONTROL_EPISODES = 8
CONTROL_RECORD_SECONDS = 600.0
CONTROL_SAMPLE_TIME = 0.5

#: what ``--list`` says about the two closed-loop families
FAMILY_LINES = (
    "control     control_s{SEED}_{I:03d}        closed-loop control episodes: random depth/heading/rpm set-points, "
    "perturbed autopilot (default 8 x 600 s at 0.5 s)",
    "manoeuvres  zigzag_10_10 zigzag_20_20 turning_circle depth_steps speed_steps   standard manoeuvres (test "
    "records, at 0.5 s)",
    "zigzag_10_10 | zigzag_20_20 | turning_circle | spiral   one standard manoeuvre by name (or a comma list), "
    "with its measures in manoeuvre_report.json (at 0.1 s)",
)

#: the manoeuvres ``--experiment`` takes by name (the keys of
#: :data:`remus_env.manoeuvres.MANOEUVRE_EXPERIMENTS`; spelled out here so that parsing the
#: command line imports no simulator module)
MANOEUVRE_NAMES = ("zigzag_10_10", "zigzag_20_20", "turning_circle", "spiral")

#: the sample time of the named manoeuvres [s] (module docstring)
MANOEUVRE_SAMPLE_TIME = 0.1

#: the file of the manoeuvres' measures in ``--out``
REPORT_NAME = "manoeuvre_report.json"


def experiment_choice(text: str) -> "list[int] | str | tuple[str, ...]":
    """``type=`` for ``remus collect --experiment``: a name or comma list of
    :data:`MANOEUVRE_NAMES` (returned as a tuple of names), else what
    :func:`remus_app.argtypes.experiment_spec` takes.

    :param text: the option's value
    """
    words = tuple(w.strip().lower() for w in text.split(","))
    if any(w in MANOEUVRE_NAMES for w in words):
        wrong = [w for w in words if w not in MANOEUVRE_NAMES]
        if wrong:
            raise argparse.ArgumentTypeError(f"{wrong[0]!r} is not a manoeuvre; a list of manoeuvres takes "
                                             f"{', '.join(MANOEUVRE_NAMES)}")
        return tuple(dict.fromkeys(words))
    try:
        return argtypes.experiment_spec(text)
    except argparse.ArgumentTypeError as e:
        raise argparse.ArgumentTypeError(f"{e}, or a manoeuvre: {', '.join(MANOEUVRE_NAMES)}") from None


def add_collect_parser(subparsers: "argparse._SubParsersAction") -> argparse.ArgumentParser:
    """Add ``remus collect`` to the sub-parsers of ``remus``; returns its parser.

    :param subparsers: what :meth:`argparse.ArgumentParser.add_subparsers` returned
    """
    p = subparsers.add_parser(
        "collect",
        help="record identification datasets: the seed paper's experiments (1..8), closed-loop control "
             "episodes, the standard manoeuvres",
        description="Run the paper's excitation experiments, closed-loop control episodes (--experiment control) "
                    "or the standard manoeuvres (--experiment manoeuvres) on Remus100-v0 and write "
                    "DIR/NAME.npz + DIR/NAME.json (+ DIR/NAME.png) per dataset.",
    )
    p.add_argument("--experiment", default=None, type=experiment_choice,
                   help="1..8, a comma list such as 1,4,8, 'all', 'control', 'manoeuvres', or standard "
                        f"manoeuvres by name ({', '.join(MANOEUVRE_NAMES)}; a comma list runs them together)")
    p.add_argument("--out", default=None, help="output folder (created if missing)")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="seed for sensor noise/randomisation (default 0)")
    p.add_argument("--mode", choices=("open", "closed"), default=None,
                   help="experiments 1..8: open loop (paper, default) or closed loop (depth/heading autopilot + "
                        "excitation)")
    p.add_argument("--episodes", type=argtypes.positive_int, default=None,
                   help=f"--experiment control: number of episodes (default {CONTROL_EPISODES})")
    p.add_argument("--randomize", action="store_true",
                   help="--experiment control: per-episode domain randomisation (coefficients +/-10 %%, current "
                        "up to 0.2 m/s)")
    p.add_argument("--record-seconds", type=argtypes.record_seconds, default=None,
                   help=f"record length [s], at most {argtypes.MAX_RECORD_SECONDS:g} (default 2000 for 1..8, the "
                        f"switch from chirp to step/ramp at half; {CONTROL_RECORD_SECONDS:g} for control)")
    p.add_argument("--sample-time", type=argtypes.sample_time, default=None,
                   help="sample time [s], a multiple of the 0.1 s control period (default 1.5 for 1..8; "
                        f"{CONTROL_SAMPLE_TIME:g}, at most {CONTROL_SAMPLE_TIME:g}, for control and manoeuvres; "
                        f"{MANOEUVRE_SAMPLE_TIME:g} for a named manoeuvre)")
    p.add_argument("--params", default=None, type=argtypes.parameter_set,
                   help="parameter set name (default prestero_appendixB)")
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG figure of each dataset")
    p.add_argument("--list", action="store_true", help="list the experiments and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_collect)
    return p


def parse_experiments(text: str) -> "list[int] | str | tuple[str, ...]":
    """What an ``--experiment`` value names: experiment numbers (``all``, ``4`` or ``1,4,8``),
    one of :data:`remus_app.argtypes.FAMILIES` (``control``, ``manoeuvres``) or manoeuvres by
    name (a tuple of :data:`MANOEUVRE_NAMES`).

    :param text: the value
    :raises UsageError: not such a value
    """
    try:
        return experiment_choice(text)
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
        for line in FAMILY_LINES:
            print(line)
        return 0
    if args.experiment is None or args.out is None:
        raise UsageError(f"{who}: --experiment and --out are required (or use --list)")
    what = parse_experiments(args.experiment) if isinstance(args.experiment, str) else args.experiment
    _check_applicable(who, what, args)
    if isinstance(what, tuple):
        return _collect_manoeuvres(who, what, args)
    if what in argtypes.FAMILIES:
        return _collect_family(who, str(what), args)
    from remus_env.collect import collect_batch

    numbers = list(what)
    record_seconds = PROTOCOL["record_seconds"] if args.record_seconds is None else args.record_seconds
    sample_time = PROTOCOL["sample_time"] if args.sample_time is None else args.sample_time
    mode = args.mode or "open"
    if sample_time > record_seconds / 2:
        raise UsageError(f"{who}: --record-seconds {record_seconds:g} holds fewer than 2 samples of "
                         f"--sample-time {sample_time:g}")
    with reported(who, ValueError):  # what the experiment and signal definitions refuse
        experiments = [paper_experiment(n, record_seconds, sample_time) for n in numbers]
    out = check_out_dir(args.out, who)
    t0 = time.perf_counter()
    with reported(who, ValueError):  # the collector's refusals: a sample time off the control period, ...
        datasets = collect_batch(experiments, mode=mode, seed=args.seed, params=args.params,
                                 progress=not args.quiet)
    _write(datasets, out, args, lambda ds: f"{mode} loop")
    print(f"collected {len(datasets)} dataset(s) in {time.perf_counter() - t0:.1f} s -> {out}/")
    return 0


def _check_applicable(who: str, what: "list[int] | str | tuple[str, ...]", args: argparse.Namespace) -> None:
    """Refuse the options that do not apply to ``what`` (one line, exit 2)."""
    named = isinstance(what, tuple)
    if isinstance(what, tuple):
        label = f"--experiment {','.join(what)}"
    else:
        label = f"--experiment {what}" if isinstance(what, str) else "experiments 1..8"
    misplaced = []
    if what != "control":
        misplaced += [o for o, given in (("--episodes", args.episodes is not None), ("--randomize", args.randomize))
                      if given]
    if (named or what in argtypes.FAMILIES) and args.mode is not None:
        misplaced.append("--mode")
    if (named or what == "manoeuvres") and args.record_seconds is not None:
        misplaced.append("--record-seconds")
    if misplaced:
        where = {"--episodes": "control", "--randomize": "control", "--mode": "experiments 1..8",
                 "--record-seconds": "experiments 1..8 and control"}
        raise UsageError(f"{who}: {misplaced[0]} does not apply to {label} (only to {where[misplaced[0]]})")


def _collect_family(who: str, what: str, args: argparse.Namespace) -> int:
    """``--experiment control`` or ``--experiment manoeuvres``."""
    from remus_env.control_data import DEFAULT_RANDOMIZATION, check_control_sample_time, control_episodes, record_samples
    from remus_env.manoeuvres import standard_manoeuvres

    sample_time = CONTROL_SAMPLE_TIME if args.sample_time is None else args.sample_time
    record_seconds = CONTROL_RECORD_SECONDS if args.record_seconds is None else args.record_seconds
    with reported(who, ValueError):  # before --out is made: sample time off 0.1 s or above 0.5 s, < 2 samples
        check_control_sample_time(sample_time)
        if what == "control":
            record_samples(record_seconds, sample_time)
    out = check_out_dir(args.out, who)
    t0 = time.perf_counter()
    with reported(who, ValueError):  # the collectors' own refusals
        if what == "control":  # checked now, simulated chunk by chunk while _write saves them
            datasets: "Iterable[Dataset]" = control_episodes(
                CONTROL_EPISODES if args.episodes is None else args.episodes, sample_time=sample_time,
                record_seconds=record_seconds, seed=args.seed, params=args.params,
                randomization=DEFAULT_RANDOMIZATION if args.randomize else None, progress=not args.quiet)
        else:
            datasets = standard_manoeuvres(sample_time=sample_time, seed=args.seed, params=args.params)
    count = _write(datasets, out, args, lambda ds: str(ds.meta.get("title", what)), who)
    if what == "manoeuvres":
        _report(list(datasets), out, args)
    print(f"collected {count} dataset(s) in {time.perf_counter() - t0:.1f} s -> {out}/")
    return 0


def _collect_manoeuvres(who: str, names: "tuple[str, ...]", args: argparse.Namespace) -> int:
    """``--experiment zigzag_10_10,spiral,...``: the named manoeuvres, run together, and their report."""
    from remus_env.control_data import check_control_sample_time
    from remus_env.manoeuvres import manoeuvre, run_manoeuvres

    sample_time = MANOEUVRE_SAMPLE_TIME if args.sample_time is None else args.sample_time
    with reported(who, ValueError):  # before --out is made: sample time off 0.1 s or above 0.5 s
        check_control_sample_time(sample_time)
    out = check_out_dir(args.out, who)
    t0 = time.perf_counter()
    with reported(who, ValueError):
        datasets = run_manoeuvres([manoeuvre(n) for n in names], sample_time=sample_time, seed=args.seed,
                                  params=args.params)
    _write(datasets, out, args, lambda ds: str(ds.meta.get("title", ds.name)))
    _report(datasets, out, args)
    print(f"collected {len(datasets)} manoeuvre(s) in {time.perf_counter() - t0:.1f} s -> {out}/")
    return 0


def summary_line(m: "dict[str, Any]") -> str:
    """One line of a manoeuvre's measures (:func:`remus_env.manoeuvres.manoeuvre_metrics`)."""
    def f(v: Any, fmt: str = ".1f") -> str:
        return "n/a" if v is None else format(v, fmt)

    name = m["manoeuvre"]
    if "first_overshoot_deg" in m:
        return (f"{name}: overshoots {f(m['first_overshoot_deg'])} / {f(m['second_overshoot_deg'])} deg, "
                f"initial turning time {f(m['initial_turning_time_s'], '.2f')} s, period {f(m['period_s'])} s "
                f"(rudder applied {m['rudder_applied_deg']:.1f} deg)")
    if "tactical_diameter_m" in m:
        return (f"{name}: advance {f(m['advance_m'])} m, transfer {f(m['transfer_m'])} m, tactical diameter "
                f"{f(m['tactical_diameter_m'])} m, steady diameter {f(m['steady_diameter_m'])} m, "
                f"{f(m['steady_turn_rate_deg_s'])} deg/s at {f(m['steady_speed'], '.2f')} m/s")
    loop = (f"hysteresis loop over rudder {min(m['loop_rudder_deg']):g}..{max(m['loop_rudder_deg']):g} deg"
            if m["hysteresis"] else "no hysteresis loop")
    zero = m["zero_rudder_turn_rate_deg_s"]
    return (f"{name}: {len(m['points'])} steady points, {loop}, at 0 deg rudder r = {f(zero['down'])} / "
            f"{f(zero['up'])} deg/s (down / up leg)")


def _report(datasets: "list[Dataset]", out: Path, args: argparse.Namespace) -> None:
    """The measures of the manoeuvres among ``datasets``: ``out/manoeuvre_report.json``, a line
    each, and (unless ``--no-plots``) a figure each."""
    from remus_env.manoeuvres import manoeuvre_metrics
    from remus_env.plots import plot_manoeuvre

    from .jsonio import write_json

    report: dict[str, Any] = {}
    for ds in datasets:
        m = manoeuvre_metrics(ds)
        if m is None:
            continue
        report[ds.name] = m
        print(summary_line(m))
        if not args.no_plots:
            plot_manoeuvre(ds, out / f"{ds.name}_manoeuvre.png", m)
    if report:
        write_json(out / REPORT_NAME, {"schema": "remus100-gym/manoeuvre-report", "version": 1,
                                       "params": datasets[0].meta.get("params", {}).get("set"),
                                       "manoeuvres": report})


def _write(datasets: "Iterable[Dataset]", out: Path, args: argparse.Namespace, describe: Callable[[Dataset], str],
           who: str = "remus collect") -> int:
    """Save ``datasets`` (and their figures) in ``out``, one line each; returns how many. A write
    error (disk full, a folder in a file's place) is ``who``'s one line."""
    from remus_env.collect import envelope_usage
    from remus_env.plots import plot_dataset

    count = 0
    for ds in datasets:
        with reported(who, OSError):
            path = ds.save(out)
        count += 1
        if not args.no_plots:
            plot_dataset(ds, out / f"{ds.name}.png")
        use = envelope_usage(ds)
        worst = max(use, key=lambda k: use[k])
        v = ds.velocities
        ended = f", ended at {ds.meta['terminated']['time']:.1f} s ({ds.meta['terminated']['reason']})" \
            if ds.meta.get("terminated") else ""
        print(f"{path}: {len(ds)} samples x {ds.sample_time:g} s, {describe(ds)}, "
              f"u {v[:, 0].min():.2f}..{v[:, 0].max():.2f} m/s, envelope use {use[worst]:.0%} ({worst}){ended}")
    return count
