"""``remus``: the project's command line.

    remus collect --experiment 1..8|all --out DIR [--seed S] [--mode open|closed]
                  [--record-seconds T] [--sample-time DT]
    remus collect --experiment control --out DIR [--episodes N] [--record-seconds T]
                  [--sample-time DT] [--randomize]      (closed-loop control episodes, 0.5 s)
    remus collect --experiment manoeuvres --out DIR     (the standard manoeuvres, test records)
    remus collect --list
    remus train --model KIND --data FILE.. --out DIR [--split F|1] [--lags N | --output-lags N
                [--input-lags N]] [--layout all|own] [--target absolute|delta] [--attitude none|sin]
                [--restarts N] [--max-iter N] [--max-iter-independent N] [--inducing M] [--epochs N] [--members K]
                [--calibrate H [--calibration-fraction F]] [--seed S] [--device cpu|cuda]
                (KIND: a name of surrogates.registry.KINDS: mogp, independent_gp, mogp_pitc,
                 mogp_fitc, mogp_svgp, greybox, rnn1, rnn2, gru, rnn1_ensemble, gru_ensemble,
                 gpytorch_lmc, or of its PRESETS: greybox_fixed, greybox_structural, greybox_added_mass,
                 mogp_fitc_auto, mogp_fitc_map, mogp_fitc_auto_map)
    remus train --model greybox --data DIR/control_s0_*.npz --split 1 --out DIR
                [--nominal SET|FILE.json|perturbed:REL:SEED|added_mass:REL:SEED|structural:REL:SEED]
                [--inference exact|fitc|pitc]
                [--coupled|--independent] [--identify|--no-identify] [--calibrate H]
    remus evaluate --model DIR --data FILE --propagation naive|mc|taylor --out DIR [--device cpu|cuda]
    remus reproduce --out DIR [--quick] [--jobs N] [--resume] [--executor local|ray [--address ADDR]]
    remus sweep --model KIND --data FILE.. --validation FILE.. --out DIR [--trials N] [--space FILE]
                [--seed S] [--cpus-per-trial C] [--address ADDR]    (Ray Tune, remus_app.sweep)
    remus bench --out DIR [--quick]

``remus train --split 1`` trains on whole records (the control episodes have no validation
half); the default 0.5 is the paper's halves. The options of one kind only (``--epochs``: the
networks; ``--inducing``: the sparse GPs and the grey-box; ``--nominal``, ``--inference``,
``--coupled``/``--independent``, ``--identify``/``--no-identify``: the grey-box; ``--calibrate``: the kinds with a predictive
variance; ``--attitude sin``: not the recurrent rnn2 and gru) are a usage error with any other
kind. The grey-box model always has ``--attitude sin`` and defaults to one lag of each (3
for the others). ``--calibrate H`` holds out part of the
training records (:func:`surrogates.horizon.split_for_calibration`), fits on the rest, stores
the naive propagation's calibration in the model (:func:`surrogates.training.train`, the one
training entry point) and prints the raw 2-sigma coverage and the calibrated factor at step H.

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
from .io_cli import add_io_parsers
from .requires import UsageError, check_out_dir, reported, require, require_torch
from .sweep_cli import add_sweep_parser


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
    from surrogates.registry import KINDS, PRESETS

    return (*KINDS, *PRESETS)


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
    add_io_parsers(sub)
    add_train_parser(sub)
    add_evaluate_parser(sub)
    add_reproduce_parser(sub)
    add_bench_parser(sub)
    add_sweep_parser(sub)
    return parser


#: ``remus train`` options that set a model kind's training settings (registry key -> option)
TRAIN_SETTINGS = {"restarts": "--restarts", "max_iter": "--max-iter", "max_iter_independent": "--max-iter-independent",
                  "num_inducing": "--inducing", "epochs": "--epochs", "nominal": "--nominal",
                  "inference": "--inference", "coupled": "--coupled/--independent",
                  "identify": "--identify/--no-identify", "members": "--members"}
#: the two-way switches among them: setting -> (option when true, option when false)
SWITCHES = {"coupled": ("--coupled", "--independent"), "identify": ("--identify", "--no-identify")}
#: the grey-box kind (named in the help texts of its options)
GREYBOX = "greybox"
#: ``--calibration-fraction`` default: the share of the training records held out for the calibration
CALIBRATION_FRACTION = 0.2
#: the largest ``--nominal`` JSON file read (a full parameter set is about 2 kB)
MAX_NOMINAL_BYTES = 1 << 20


def add_train_parser(sub: "argparse._SubParsersAction[RemusArgumentParser]") -> None:
    """Add ``remus train`` to the sub-parsers of ``remus``.

    :param sub: what ``add_subparsers`` returned
    """
    p = sub.add_parser("train", help="train a surrogate on the training split of datasets (needs torch)",
                       description="Fit a model on the first part (--split) of each dataset (or on whole "
                                   "records, --split 1) and write a model directory (model.json + tensors.pt) "
                                   "that load() and the surrogate env accept. With --calibrate H (the GP kinds, "
                                   "the ensembles) part of the training records is held out and the model's predictive "
                                   "std is calibrated over H-step predictions on it (stored in the model).")
    p.add_argument("--model", required=True, metavar="KIND", choices=_LazyChoices("remus train", _kind_names),
                   help="model kind or preset (a named variant, e.g. greybox_added_mass): %(choices)s")
    argtypes.renamed(p, "--kind", "--model")
    p.add_argument("--data", required=True, nargs="+",
                   help="dataset files (.npz or .json), all at one sample time, e.g. DIR/control_s0_*.npz")
    p.add_argument("--out", required=True, help="model directory to write")
    p.add_argument("--split", type=argtypes.split_fraction, metavar="F", default=0.5,
                   help="training fraction of each record, in (0, 1]; 1: the whole records (data collected for "
                        "training only, e.g. remus collect --experiment control) (default 0.5, the paper's halves)")
    p.add_argument("--layout", choices=("all", "own"), default="all", help="NARX regressors (default all)")
    p.add_argument("--lags", type=argtypes.positive_int, metavar="N", default=None,
                   help=f"output and input lags, >= 1 (default: the kind's regressors, 3; 1 for {GREYBOX})")
    p.add_argument("--output-lags", type=argtypes.positive_int, metavar="N", default=None,
                   help="velocity lags ny alone, >= 1 (not with --lags)")
    p.add_argument("--input-lags", type=argtypes.positive_int, metavar="N", default=None,
                   help="command lags nu alone, >= 1 (not with --lags)")
    p.add_argument("--target", choices=("absolute", "delta"), default="absolute",
                   help="next-step velocities (default, the paper) or their increments v_k - v_{k-1} "
                        f"(not {GREYBOX}: its GP learns the residual of the absolute nominal step)")
    p.add_argument("--attitude", choices=("none", "sin"), default=None,
                   help="'sin' appends [sin phi_{k-1}, sin theta_{k-1}] to the regressors (needs records with roll "
                        f"and pitch; not the recurrent rnn2/gru); default none, and always sin for {GREYBOX} "
                        "(its nominal physics starts from roll and pitch)")
    p.add_argument("--restarts", type=argtypes.positive_int, default=None,
                   help="training starts: the GP's uncoupled stage, the networks' seeded trainings (default: the model's)")
    p.add_argument("--max-iter", type=argtypes.positive_int, default=None,
                   help="L-BFGS-B iterations of the GP's coupled/sparse stage (default: the model's, 40)")
    p.add_argument("--max-iter-independent", type=argtypes.positive_int, metavar="N", default=None,
                   help="L-BFGS-B iterations of the GP's uncoupled stage, per restart (default: the model's)")
    p.add_argument("--inducing", dest="num_inducing", type=argtypes.positive_int, default=None,
                   help=f"inducing points of the sparse GPs and of {GREYBOX} (default: the model's)")
    p.add_argument("--epochs", type=argtypes.positive_int, default=None,
                   help="training epochs of the networks (default: the model's)")
    p.add_argument("--members", type=argtypes.ensemble_size, metavar="K", default=None,
                   help="members of the deep ensembles (rnn1_ensemble, gru_ensemble), >= 2 (default: the model's, 5)")
    p.add_argument("--nominal", default=None, metavar="SPEC",
                   help=f"{GREYBOX}: its nominal parameter set: a set name (remus_env.params.PARAMETER_SETS), a "
                        "JSON file of overrides such as {\"set\": \"prestero_appendixB\", \"Xuu\": -2.0}, or "
                        "perturbed:REL:SEED (every hydrodynamic coefficient off by REL, signs drawn with SEED; "
                        "surrogates.greybox.perturbed_params), added_mass:REL:SEED (the added masses too) or "
                        "structural:REL:SEED (and a propeller law that ignores the rpm) (default prestero_appendixB)")
    p.add_argument("--inference", choices=("exact", "fitc", "pitc"), default=None,
                   help=f"{GREYBOX}: inference of its residual GP (default: the model's, fitc)")
    coupling = p.add_mutually_exclusive_group()
    coupling.add_argument("--coupled", dest="coupled", action="store_const", const=True, default=None,
                          help=f"{GREYBOX}: a coupled (multi-output) residual GP")
    coupling.add_argument("--independent", dest="coupled", action="store_const", const=False,
                          help=f"{GREYBOX}: one residual GP per output (the model's default)")
    identify = p.add_mutually_exclusive_group()
    identify.add_argument("--identify", dest="identify", action="store_const", const=True, default=None,
                          help=f"{GREYBOX}: fit least-squares corrections of the nominal hydrodynamic coefficients "
                               "before the residual GP (the model's default)")
    identify.add_argument("--no-identify", dest="identify", action="store_const", const=False,
                          help=f"{GREYBOX}: keep the --nominal coefficients as given")
    p.add_argument("--calibrate", type=argtypes.positive_int, default=None, metavar="H",
                   help="the kinds with a predictive variance (the GPs, greybox): hold out part of the training "
                        "records (--calibration-fraction), fit on the rest and store the horizon calibration of the "
                        "naive propagation over H steps (default off)")
    p.add_argument("--calibration-fraction", type=argtypes.fraction, metavar="F", default=None,
                   help=f"with --calibrate: the share held out, in (0, 1): every round(1/F)-th record with 5 or more "
                        f"records, else the last F of each (default {CALIBRATION_FRACTION:g})")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="training seed (default 0)")
    p.add_argument("--device", default="cpu", metavar="DEVICE",
                   help="where the model trains: cpu, cuda or cuda:N (default cpu; the GPs stay float64 on every "
                        "device; the saved model loads on any device)")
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
    argtypes.renamed(p, "--kind", "--model")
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
    p.add_argument("--device", default="cpu", metavar="DEVICE",
                   help="where the model predicts: cpu, cuda or cuda:N (default cpu), whatever it was trained on")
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


def nominal_overrides(spec: str, who: str = "remus train") -> "str | dict[str, Any]":
    """What ``--nominal SPEC`` names, as :class:`surrogates.greybox.GreyBoxConfig` ``nominal``:
    a parameter set name (returned as is), the overrides object of a JSON file, or
    a preset ``perturbed:REL:SEED``, ``added_mass:REL:SEED`` or ``structural:REL:SEED``
    (``SEED`` may be left out: 0; :func:`surrogates.greybox.nominal_from_spec`). The result is checked with
    :func:`remus_env.params.resolve_params` (every value finite).

    :param spec: the option's value
    :param who: the command (the message's prefix)
    :raises UsageError: an unknown set, a missing or unreadable file, a file that is not a JSON
        object, an unknown parameter or a value that is not a finite number, a bad ``perturbed:``
    """
    import math
    from pathlib import Path

    from remus_env.params import PARAMETER_SETS, resolve_params

    where = f"{who}: --nominal {spec}"
    nominal: "str | dict[str, Any]"
    from surrogates.greybox import NOMINAL_PRESETS, nominal_from_spec

    if spec.partition(":")[0] in NOMINAL_PRESETS:
        with reported(where, ValueError):  # a malformed spec, REL outside [0, 1)
            nominal = nominal_from_spec(spec)
    elif spec in PARAMETER_SETS:
        nominal = spec
    elif spec.lower().endswith(".json") or "/" in spec or "\\" in spec or Path(spec).exists():
        path = Path(spec)
        if not path.is_file():
            raise UsageError(f"{where}: no such file" if not path.exists() else f"{where}: not a file")
        try:
            with path.open("rb") as f:
                raw = f.read(MAX_NOMINAL_BYTES + 1)
        except OSError as e:
            raise UsageError(f"{where}: cannot read the file: {e.strerror or e}") from None
        if len(raw) > MAX_NOMINAL_BYTES:
            raise UsageError(f"{where}: the file is larger than {MAX_NOMINAL_BYTES} bytes; a parameter file is a few kB")
        from remus_env.limits import load_json

        doc = load_json(raw, where, UsageError)  # bounded: nesting, finite numbers, int64
        if not isinstance(doc, dict):
            raise UsageError(f"{where}: the file must hold a JSON object of parameter overrides, e.g. "
                             f"{{\"set\": \"prestero_appendixB\", \"Xuu\": -2.0}}, not a {type(doc).__name__}")
        nominal = doc
    else:
        raise UsageError(f"{where}: unknown parameter set (known: {', '.join(sorted(PARAMETER_SETS))}); "
                         f"SPEC is a set name, a JSON file of overrides or perturbed:REL:SEED, added_mass:REL:SEED, "
                         f"structural:REL:SEED")
    with reported(where, ValueError):  # an unknown set or parameter, a value that is not a number
        params = resolve_params(nominal)
    bad = sorted(k for k, v in params.to_dict().items() if isinstance(v, float) and not math.isfinite(v))
    if bad:
        raise UsageError(f"{where}: parameter(s) {', '.join(bad)} are not finite")
    return nominal


def train_settings(kind: Any, args: argparse.Namespace) -> dict[str, Any]:
    """The registry settings of ``kind`` that the ``remus train`` options give (options left at
    their default are the model's own); an option the kind has no setting for is an error.
    ``--nominal`` becomes the set name or overrides dict of :func:`nominal_overrides`.

    :param kind: the registry entry (:class:`surrogates.registry.ModelKind`)
    :param args: the parsed ``remus train`` options
    :raises UsageError: an option that does not apply to ``kind``, a bad ``--nominal``
    """
    settings: dict[str, Any] = {}
    for key, option in TRAIN_SETTINGS.items():
        value = getattr(args, key, None)  # the option's dest is the setting's name
        if value is None:
            continue
        if key not in kind.settings:
            given = SWITCHES[key][0 if value else 1] if key in SWITCHES else option
            raise UsageError(f"remus train: {given} does not apply to {kind.name} "
                             f"(its options: {', '.join(TRAIN_SETTINGS[k] for k in TRAIN_SETTINGS if k in kind.settings)})")
        settings[key] = nominal_overrides(value) if key == "nominal" else value
    return settings


def narx_options(kind: Any, args: argparse.Namespace) -> dict[str, Any]:
    """The :class:`surrogates.narx.NARXConfig` fields that the ``remus train`` options give
    for ``kind`` over its default regressors (:meth:`surrogates.registry.ModelKind.narx`): the
    lags (``--lags`` or ``--output-lags``/``--input-lags``), ``--layout``, ``--target`` and
    ``--attitude``; a field the kind fixes (:attr:`~surrogates.registry.ModelKind.fixed`) or a
    value it refuses (:attr:`~surrogates.registry.ModelKind.refused`) is a usage error.

    :param kind: the registry entry
    :param args: the parsed options
    :raises UsageError: ``--lags`` with ``--output-lags`` or ``--input-lags``; an ``--attitude``
        or ``--target`` the kind cannot use
    """
    who = "remus train"
    separate = [o for o, v in (("--output-lags", args.output_lags), ("--input-lags", args.input_lags)) if v is not None]
    if args.lags is not None and separate:
        raise UsageError(f"{who}: --lags sets both lags; give it or {' and '.join(separate)}, not both")
    fields = dict(kind.regressors["default"])
    given = {"layout": args.layout, "target": args.target, "attitude": args.attitude,
             "output_lags": args.output_lags if args.output_lags is not None else args.lags,
             "input_lags": args.input_lags if args.input_lags is not None else args.lags}
    for key, value in given.items():
        if value is None:
            continue
        option = f"--{key.replace('_', '-')}"
        if key in kind.fixed and value != kind.fixed[key][0]:
            raise UsageError(f"{who}: {option} {value} does not apply to {kind.name} ({kind.fixed[key][1]})")
        if key in kind.refused and value == kind.refused[key][0]:
            raise UsageError(f"{who}: {option} {value} does not apply to {kind.name} ({kind.refused[key][1]})")
        fields[key] = value
    return fields


def _calibration_options(kind: Any, args: argparse.Namespace) -> "tuple[int, float] | None":
    """(H, fraction) of ``--calibrate``/``--calibration-fraction``, or None without calibration.

    :raises UsageError: calibration of a kind without predictive variance, a horizon beyond
        :data:`surrogates.calibration.MAX_HORIZON`, a fraction without ``--calibrate``
    """
    from surrogates.calibration import MAX_HORIZON

    who = "remus train"
    if args.calibrate is None:
        if args.calibration_fraction is not None:
            raise UsageError(f"{who}: --calibration-fraction applies only with --calibrate H")
        return None
    if not kind.has_variance:
        raise UsageError(f"{who}: --calibrate does not apply to {kind.name}: it has no predictive variance to "
                         f"calibrate (only the GP kinds and the ensembles have)")
    if args.calibrate > MAX_HORIZON:
        raise UsageError(f"{who}: --calibrate {args.calibrate}: the horizon must be in 1..{MAX_HORIZON}")
    fraction = CALIBRATION_FRACTION if args.calibration_fraction is None else args.calibration_fraction
    return args.calibrate, fraction


def _distinct_records(paths: Sequence[str], who: str) -> None:
    """Refuse a record given twice (``X.npz`` and ``X.json`` are one record, e.g. from ``DIR/*``)."""
    from pathlib import Path

    seen: dict[Path, str] = {}
    for p in paths:
        path = Path(p)
        key = (path.with_suffix("") if path.suffix.lower() in (".npz", ".json") else path).resolve()
        if key in seen:
            raise UsageError(f"{who}: --data names the record {key.name} twice ({seen[key]} and {p}; X.npz and "
                             f"X.json are one record): list the .npz files, e.g. DIR/control_s0_*.npz")
        seen[key] = p


def run_train(args: argparse.Namespace) -> int:
    """``remus train``: check everything (options, data, ``--out``), then
    :func:`surrogates.training.train` (fit, calibrate, provenance) and save.

    :param args: the parsed options
    """
    who = "remus train"
    require_torch(who)
    from remus_env.dataset import split_dataset
    from surrogates import registry
    from surrogates.device import DeviceError, resolve_device
    from surrogates.training import Calibrate, prepare

    with reported(who, DeviceError):  # an unknown device, or cuda without one
        device = resolve_device(args.device, "--device")
    kind, _ = registry.resolve(args.model)
    narx_args = narx_options(kind, args)
    calibration = _calibration_options(kind, args)
    settings = train_settings(kind, args)
    _distinct_records(args.data, who)
    datasets = _load_datasets(args.data, who)
    with reported(who, ValueError):  # a split leaving too little data
        records = list(datasets) if args.split == 1.0 else [split_dataset(d, args.split)[0] for d in datasets]
    plan = None if calibration is None else Calibrate(calibration[0], fraction=calibration[1])
    # records of other channels or sample times, too short, a bad NARX or budget setting, a
    # calibration no held-out record is long enough for: all before --out is made
    with reported(who, ValueError):
        training = prepare(args.model, records, narx=narx_args, settings=settings, calibrate=plan, seed=args.seed,
                           device=device)
    check_out_dir(args.out, who)
    bar = None

    def progress(done: int, total: int, unit: str, loss: float) -> None:
        nonlocal bar
        if args.quiet:
            return
        if bar is None:
            from tqdm.auto import tqdm

            bar = tqdm(total=total, desc=f"train {args.model}", unit=unit, disable=None)
        bar.n = done
        bar.set_postfix(log_lik=f"{-loss:.1f}") if unit == "eval" else bar.set_postfix(loss=f"{loss:.3g}")
        bar.refresh()

    try:
        with reported(who, ValueError):  # data the model cannot use (not finite, ...)
            model = training.run(progress)
    finally:
        if bar is not None:
            bar.close()
    with reported(who, OSError):  # a write error after the --out check (disk full, a folder in a file's place)
        out = model.save(args.out)
    record = model.provenance
    print(f"{out}: {args.model} trained on {record['training_samples']} samples of {len(record['training_records'])} "
          f"record(s) in {record['train_seconds']:.1f} s" + ("" if device.type == "cpu" else f" on {device}")
          + f", {kind.training_score(model)}")
    cal = model.calibration.get("naive") if plan is not None else None
    if cal is not None:
        coverage = ", ".join(f"{n} {c:.0%}" for n, c in zip(cal.outputs, cal.coverage_raw))
        factors = ", ".join(f"{n} {s:.3g}" for n, s in zip(cal.outputs, cal.table[-1]))
        print(f"{out}: naive calibration over {cal.horizon} steps on {cal.runs} run(s) of {len(cal.records)} held-out "
              f"record(s) ({model.provenance['calibration_samples']} samples): raw 2-sigma coverage {coverage}; "
              f"calibrated std factor at step {cal.horizon}: {factors}")
    return 0


def run_evaluate(args: argparse.Namespace) -> int:
    """``remus evaluate``: check everything (model, data, propagation, ``--out``), free-run,
    write ``metrics.json`` (strict JSON: a diverged run's metrics are null) and the figures.

    :param args: the parsed options
    """
    who = "remus evaluate"
    require_torch(who)
    from surrogates.anchors import MissingExtra
    from surrogates.device import DeviceError, resolve_device
    from surrogates.metrics import evaluate
    from surrogates.narx import check_dataset
    from surrogates.persistence import ModelFileError
    from surrogates.plots import plot_freerun, plot_one_step
    from surrogates.registry import kind_of, load
    from surrogates.simulate import simulate

    from .jsonio import write_json

    with reported(who, DeviceError):  # an unknown device, or cuda without one
        device = resolve_device(args.device, "--device")
    with reported(who, ModelFileError, MissingExtra):  # MissingExtra: a kind whose optional library is missing
        model = load(args.model, device)
    kind = kind_of(model)
    (ds,) = _load_datasets([args.data], who)
    with reported(who, ValueError):  # a propagation the kind does not offer (the registry says which)
        kind.check_propagation(args.propagation)
    with reported(who, ValueError):  # a record of other channels, too short for the model's lags, or not finite
        check_dataset(ds, model.narx, model.scaler)
    out = check_out_dir(args.out, who)
    with reported(who, ValueError):  # what simulate and evaluate refuse about this record
        run = simulate(model, ds, args.propagation, particles=args.particles, seed=args.seed)
        result = evaluate(run, args.split, args.train_fraction)
        result_all = evaluate(run, "all", args.train_fraction)
    doc = {"model": kind.name, "propagation": args.propagation, "dataset": ds.name, **result,
           "whole_record": {k: result_all[k] for k in ("metrics", "physical", "range")}}
    if kind.leave_one_out:
        doc["press_loo"] = {"per_output": dict(zip(model.scaler.outputs, map(float, model.press_loo()))),
                            "note": "leave-one-time-step-out on the training rows, normalised units"}
    with reported(who, OSError):  # a write error after the --out check (disk full, a folder in a file's place)
        write_json(out / "metrics.json", doc)
        title = f"{kind.name} on {ds.name}: free run, {args.propagation} propagation"
        plot_freerun(run, out / f"freerun_{args.propagation}.png", title, args.train_fraction)
        if kind.has_variance and kind.stepping == "gaussian":  # a one-step prediction of NARX regressors
            plot_one_step(model, ds, out / "one_step.png", f"{kind.name} on {ds.name}: one-step-ahead",
                          args.train_fraction)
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

    def gib(text: str) -> float:  # --unit-memory
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number of GiB, got {text!r}") from None
        if not 0.0 < value < float("inf"):
            raise argparse.ArgumentTypeError(f"must be a positive number of GiB, got {text!r}")
        return value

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
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="where the units run: local (default: this process, or --jobs processes) or ray (each unit "
                        "a Ray task with --threads CPUs; a local Ray cluster unless --address; with ray, --jobs N "
                        "sets the default threads to node CPUs / N; needs the scale extra)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="with --executor ray: the Ray cluster to join (head host:port, auto or ray://host:port); "
                        "every node must see --out at the same path")
    p.add_argument("--unit-memory", type=gib, default=None, metavar="GIB",
                   help="with --executor ray: the memory Ray reserves per unit, GiB (default: an estimate per unit)")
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
    for option, value in (("--address", args.address), ("--unit-memory", args.unit_memory)):
        if value is not None and args.executor != "ray":
            raise UsageError(f"{who}: {option} is only for --executor ray")
    if args.executor == "ray":
        require("ray", who)
    check_out_dir(args.out, who)
    from .executors import ExecutorError

    memory = None if args.unit_memory is None else int(args.unit_memory * 2**30)
    with reported(who, ExecutorError):  # no Ray cluster at --address, or resources no node has
        results = run_study(config, args.out, jobs=args.jobs, resume=args.resume, progress=not args.quiet,
                            threads=args.threads, executor=args.executor, address=args.address, unit_memory=memory)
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

    :param argv: the arguments after ``remus``; None (the program itself) also applies the thread
        policy of :mod:`remus_app.threads` first
    """
    parser = build_parser()
    try:
        if argv is None:
            from . import threads
            with reported("remus", ValueError):  # a bad REMUS_THREADS
                threads.configure()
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
