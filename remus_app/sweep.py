"""Hyperparameter sweeps of one model kind with Ray Tune: the space, the trial, the score, the table.

``remus sweep`` (:mod:`remus_app.sweep_cli`) asks: which NARX and model settings of one kind
predict a held-out record best? Every trial trains the kind on the training records (whole
records, as ``remus train --split 1``) with the settings Ray Tune drew, and is scored on the
validation record(s). Decisions, each written here because nobody is there to ask:

**The score** (:func:`horizon_score`, lower is better): the mean normalised RMSE of H-step-ahead
predictions, :func:`surrogates.horizon.predict_ahead` from every ``stride``-th start of each
validation record, H = :data:`HORIZON` = 24 steps by default (12 s at the control data's 0.5 s;
the planners' question, the ``velocity_rmse`` of ``benchmarks/bench_horizon.py``): the root of
the mean squared error over all runs, steps and outputs, in the [-1, 1] units of the training
records' scaler (:meth:`surrogates.narx.Scaler.fit` on the training records, the same for every
trial, so that scores of different lags and targets compare). Per-output RMSEs are kept beside
it. A free-run score was not chosen: one diverging step decides it, and the H-step score is what
the model-based controllers use. A prediction that is not finite scores ``None`` (``"diverged"``)
and ranks last; runs that diverged within H are counted (``diverged_runs``).

**The space** (:data:`SPACES`, per kind; :func:`load_space` reads a user's TOML or JSON file):
the output and input lags (1..3), the target (absolute / delta), the attitude regressors (none /
sin) for the kinds that take them, the inducing points of the sparse GPs and the grey-box, the
hidden size (and layers, RNN1) of the networks, the inference and coupling of the grey-box's GP,
and the seed where it matters (it changes nothing for an exact GP with one restart: not searched
there). A space file **overrides the default space key by key**: a key it names replaces the
default's (a constant fixes it, a list or a distribution searches it), the keys it does not name
keep the default's. Entries: ``key = value`` (constant), ``key = [a, b, c]`` (``tune.choice``),
``key = {randint = [lo, hi]}`` (``tune.randint``, hi excluded), ``{uniform = [lo, hi]}``,
``{loguniform = [lo, hi]}``, ``{choice = [...]}``, ``{value = X}`` (a constant that is itself a
list or table, e.g. a grey-box ``nominal`` override table). The file may hold the entries at its
top level or under a ``space`` table. Every key and every value (each choice, constant and
bound) is checked before Ray starts by building the model with it (:func:`check_space`).

**The budget** (:func:`budget`): every trial, the default one included, trains under the same
small budget (one restart; GPs 20-25 L-BFGS-B iterations per stage, networks 20 LM epochs or 40
Adam epochs), so that a sweep of 20 or more trials runs in a few minutes on two cores on small
data (2-4 min of control data, a few hundred samples; measured: 24 trials of ``mogp_fitc`` on
480 training samples in under two minutes, docs/results/sweep/). The budget keys can be set or
searched by the space file like any other. The exact GPs (``mogp``, ``independent_gp``) cost
(6 N)^3 per likelihood evaluation: on N = 480 one trial takes one to three minutes, so sweep
them on fewer samples or with more CPUs.

**The default** (:func:`default_config`): trial 0 is always what ``remus train --model KIND``
gives without options for every key the space searches (3 + 3 lags, absolute target, no
attitude; 1 + 1 lags and the attitude for the grey-box; the model's own inducing points, hidden
sizes and seed 0), under the sweep's budget and with the space's constants (a constant fixes a
setting of every trial, this one included, like the budget). Tune's
``BasicVariantGenerator(points_to_evaluate=[default])`` runs it first and counts it as one of
the ``--trials``. The other trials are that generator's random draws, seeded by ``--seed`` (the
same seed and space give the same configurations). A trial's ``is_default`` says whether its
configuration is the default's.

**Trials**: each is a Ray Tune function trial (:func:`tune_trial`) with ``cpus_per_trial``
CPUs and as many torch threads; the data travel in Ray's object store
(``tune.with_parameters``), so a remote cluster needs this package installed, not the files. A
trial that raises records its error (type, message, traceback) and the sweep goes on; a trial
that Ray itself loses is recorded with Ray's error. The trained model of each trial is saved by
its own ``save`` into the trial's Tune checkpoint; the best one is loaded with
:func:`surrogates.registry.load`, scored again (``best_rescored`` in the summary: the same
number) and saved to ``DIR/best``.

**Files** (written by :func:`remus_app.sweep_cli.run_sweep` through
:func:`remus_env.files.atomic_write`; the model's own ``save`` writes its pair atomically too):
``DIR/trials.csv`` (one row per trial: number, status, score, seconds, each searched key, the
error), ``DIR/trials.json`` (the same plus the whole configuration, per-output RMSEs and
tracebacks), ``DIR/best/`` (a model directory: ``remus evaluate --model DIR/best`` and the
surrogate env load it) and ``DIR/summary.json`` (best against the default). Tune's own files
live in ``DIR/tune``.

**Rerunning into the same DIR is refused** (:func:`check_fresh`): a table is the product of one
search over one space; mixing two would make "best" meaningless, and a sweep is minutes. Choose
a new folder (Tune's experiment folder ``DIR/tune/sweep`` stays for ``Tuner.restore`` by hand).

Ray, Tune and torch are imported inside the functions that use them.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import time
import traceback
from pathlib import Path
from typing import Any, Mapping, Sequence

from remus_env.files import atomic_write
from remus_env.limits import INT_MAX, INT_MIN, load_json, load_toml

#: H of the score: steps ahead of every prediction (12 s at 0.5 s)
HORIZON = 24
#: the NARX keys a space may hold (:class:`surrogates.narx.NARXConfig` fields)
NARX_KEYS = ("output_lags", "input_lags", "target", "attitude", "layout")
#: the distributions of a space file (a table with one of these keys)
DISTRIBUTIONS = ("choice", "randint", "uniform", "loguniform", "value")
#: the name of Tune's experiment folder under ``DIR/tune``
EXPERIMENT = "sweep"
#: what ``DIR`` must not hold for a new sweep
RESULT_NAMES = ("trials.csv", "trials.json", "summary.json", "best", "tune")
#: the seeds a space draws from (``tune.randint(0, SEEDS)``)
SEEDS = 10_000

_LAGS = [1, 2, 3]
_COMMON = {"output_lags": _LAGS, "input_lags": _LAGS, "target": ["absolute", "delta"], "attitude": ["none", "sin"]}
_INDUCING = [32, 64, 128, 192, 256]
_SEED = {"randint": [0, SEEDS]}
#: the default search space of each kind (in the space file's notation; see the module docstring)
SPACES: dict[str, dict[str, Any]] = {
    "mogp": dict(_COMMON),
    "independent_gp": dict(_COMMON),
    "mogp_pitc": {**_COMMON, "num_inducing": _INDUCING, "seed": _SEED},
    "mogp_fitc": {**_COMMON, "num_inducing": _INDUCING, "seed": _SEED},
    "mogp_svgp": {**_COMMON, "Q": [1, 2, 3], "num_inducing": [32, 64, 128], "seed": _SEED},
    "greybox": {"output_lags": [1, 2], "input_lags": [1, 2], "num_inducing": _INDUCING,
                "inference": ["fitc", "pitc"], "coupled": [False, True], "seed": _SEED},
    "rnn1": {**_COMMON, "hidden": [5, 10, 20, 40], "layers": [1, 2], "seed": _SEED},
    "rnn2": {"output_lags": _LAGS, "input_lags": _LAGS, "hidden": [10, 20, 40, 80], "seed": _SEED},
    "gru": {"output_lags": _LAGS, "input_lags": _LAGS, "hidden": [16, 32, 64, 128], "seed": _SEED},
    "rnn1_ensemble": {**_COMMON, "hidden": [10, 20, 40], "members": [3, 5], "seed": _SEED},
    "gru_ensemble": {"output_lags": _LAGS, "input_lags": _LAGS, "hidden": [16, 32, 64], "members": [3, 5],
                     "seed": _SEED},
    "gpytorch_lmc": {**_COMMON, "num_inducing": _INDUCING, "seed": _SEED},
}
# ----------------------------------------------------------------------------- configurations
def allowed_keys(kind: str) -> tuple[str, ...]:
    """The keys a configuration of ``kind`` may hold: the NARX keys the kind does not fix, the
    kind's registry settings and ``seed``.

    :param kind: a registry kind name
    """
    from surrogates import registry

    entry = registry.get(kind)
    narx = tuple(k for k in NARX_KEYS if k not in entry.fixed)
    return (*narx, *sorted(entry.settings), "seed")


def budget(kind: str) -> dict[str, Any]:
    """The training budget of every trial of ``kind`` (the default trial's too): the kind's
    ``"sweep"`` budget (:attr:`surrogates.registry.ModelKind.budgets`)."""
    from surrogates import registry

    return registry.get(kind).budget("sweep")


def train_default(kind: str, key: str) -> Any:
    """What ``remus train --model KIND`` uses for ``key`` without options (the kind's default
    regressors and settings, seed 0).

    :param kind: a registry kind name
    :param key: one of :func:`allowed_keys`
    """
    from surrogates import registry

    entry = registry.get(kind)
    if key in NARX_KEYS:
        return dataclasses.asdict(entry.narx())[key]
    if key == "seed":
        return 0
    return entry.defaults()[key]


def _is_constant(entry: Any) -> bool:
    return not isinstance(entry, (list, dict)) or (isinstance(entry, dict) and set(entry) == {"value"})


def _constant(entry: Any) -> Any:
    return entry["value"] if isinstance(entry, dict) else entry


def default_config(kind: str, space: "Mapping[str, Any] | None" = None) -> dict[str, Any]:
    """Trial 0 of a sweep of ``kind`` over ``space`` (default :data:`SPACES`): ``remus train
    --model KIND``'s default (:func:`train_default`) for every key the space searches, the
    :func:`budget` values, and the space's constants (they fix a setting of every trial, this
    one included).

    :param kind: a registry kind name
    :param space: the space (file notation)
    """
    space = SPACES[kind] if space is None else space
    trial_budget = budget(kind)
    config = {k: trial_budget[k] if k in trial_budget else train_default(kind, k)
              for k in dict.fromkeys([*space, *trial_budget])}
    config.update({k: _constant(e) for k, e in space.items() if _is_constant(e)})
    return config


def training_arguments(kind: str, config: Mapping[str, Any]) -> dict[str, Any]:
    """The :func:`surrogates.training.train` arguments (``narx``, ``settings``, ``seed``) of a
    configuration of ``kind`` (any subset of :func:`allowed_keys`; a missing key takes ``remus
    train``'s default: the kind's default regressors and its own settings, seed 0).

    :param kind: a registry kind name
    :param config: the trial's configuration
    :raises ValueError: an unknown key or a bad seed
    """
    from surrogates import registry

    entry = registry.get(kind)
    unknown = sorted(set(config) - set(allowed_keys(kind)))
    if unknown:
        raise ValueError(f"{kind} has no setting {', '.join(map(repr, unknown))}; its keys: "
                         f"{', '.join(allowed_keys(kind))}")
    seed = config.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    return {"narx": {k: config[k] for k in NARX_KEYS if k in config},
            "settings": {k: config[k] for k in entry.settings if k in config}, "seed": seed}


def build_model(kind: str, config: Mapping[str, Any]) -> Any:
    """An untrained model of ``kind`` with the settings of ``config`` (:func:`training_arguments`).

    :param kind: a registry kind name
    :param config: the trial's configuration
    :raises ValueError: an unknown key or a value the model refuses
    """
    from surrogates.training import build

    return build(kind, **training_arguments(kind, config))


def tune_space(space: Mapping[str, Any]) -> dict[str, Any]:
    """Ray Tune's ``param_space`` of a space in the file notation (module docstring).

    :param space: key -> constant, list or one-key distribution table
    """
    from ray import tune

    out: dict[str, Any] = {}
    for key, entry in space.items():
        if isinstance(entry, list):
            out[key] = tune.choice(entry)
        elif isinstance(entry, dict):
            (name, arg), = entry.items()
            out[key] = {"choice": lambda a: tune.choice(a), "randint": lambda a: tune.randint(a[0], a[1]),
                        "uniform": lambda a: tune.uniform(a[0], a[1]),
                        "loguniform": lambda a: tune.loguniform(a[0], a[1]),
                        "value": lambda a: a}[name](arg)
        else:
            out[key] = entry
    return out


def _candidates(key: str, entry: Any, where: str) -> list[Any]:
    """The values of one space entry to check by building a model (choices, constant, bounds)."""
    if isinstance(entry, list):
        if not entry:
            raise ValueError(f"{where}{key}: an empty list of choices")
        return list(entry)
    if not isinstance(entry, dict):
        return [entry]
    if len(entry) != 1 or next(iter(entry)) not in DISTRIBUTIONS:
        raise ValueError(f"{where}{key}: a table must have exactly one of the keys {', '.join(DISTRIBUTIONS)} "
                         f"(e.g. {{randint = [32, 129]}}), got {sorted(entry)}")
    (name, arg), = entry.items()
    if name == "value":
        return [arg]
    if name == "choice":
        return _candidates(key, arg if isinstance(arg, list) else None, where)
    numeric = isinstance(arg, list) and len(arg) == 2 and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in arg)
    if not numeric or not arg[0] < arg[1]:
        raise ValueError(f"{where}{key}: {name} takes [low, high] with finite low < high, got {arg!r}")
    if name == "randint":
        if not all(isinstance(v, int) for v in arg):
            raise ValueError(f"{where}{key}: randint takes whole numbers [low, high), got {arg!r}")
        if not all(INT_MIN <= v <= INT_MAX for v in arg):
            raise ValueError(f"{where}{key}: randint bounds must be 64-bit integers, got {arg!r}")
        return [arg[0], arg[1] - 1]
    if name == "loguniform" and arg[0] <= 0:
        raise ValueError(f"{where}{key}: loguniform needs low > 0, got {arg!r}")
    return [float(arg[0]), float(arg[1])]


def check_space(kind: str, space: Mapping[str, Any], where: str = "") -> dict[str, Any]:
    """Check every key and value of ``space`` for ``kind`` (each choice, constant and bound is
    built into a model with the default configuration's other values); returns ``space``.

    :param kind: a registry kind name
    :param space: the merged space (file notation)
    :param where: prefix of the messages (e.g. ``"space file S.toml: "``)
    :raises ValueError: an unknown key, a malformed entry, a value the model refuses
    """
    keys = allowed_keys(kind)
    unknown = sorted(set(space) - set(keys))
    if unknown:
        raise ValueError(f"{where}{kind} has no setting {', '.join(map(repr, unknown))}; its keys: {', '.join(keys)}")
    for key, entry in space.items():
        _candidates(key, entry, where)  # the entry's form, before any value is used
    base = default_config(kind, space)
    plain = {k: v for k, v in base.items() if not (k in space and _is_constant(space[k]))}  # no constant of the space
    for defaults in (plain, base):  # each value alone first, so a bad constant is blamed on its own key
        for key, entry in space.items():
            for value in _candidates(key, entry, where):
                try:
                    build_model(kind, {**defaults, key: value})
                except (ValueError, TypeError) as e:
                    raise ValueError(f"{where}{key} = {value!r}: {e}") from None
    return dict(space)


def load_space(path: "str | Path", kind: str) -> dict[str, Any]:
    """The default space of ``kind`` with the entries of the TOML or JSON file ``path`` on top
    (key by key), checked (:func:`check_space`).

    :param path: a ``.toml`` or ``.json`` file
    :param kind: a registry kind name
    :raises ValueError: a missing or unreadable file, bad TOML/JSON, a bad entry
    """
    path = Path(path)
    where = f"space file {path}: "
    if not path.is_file():
        raise ValueError(f"{where}no such file" if not path.exists() else f"{where}not a file")
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ValueError(f"{where}cannot read it: {e.strerror or e}") from None
    if len(raw) > 1 << 20:
        raise ValueError(f"{where}larger than 1 MiB; a space file is a few lines")
    loaders = {".json": load_json, ".toml": load_toml}  # bounded: nesting, finite numbers, int64
    if path.suffix.lower() not in loaders:
        raise ValueError(f"{where}the file must end in .toml or .json")
    doc = loaders[path.suffix.lower()](raw, where.rstrip(": "))
    if not isinstance(doc, dict):
        raise ValueError(f"{where}must hold a table (JSON object) of key = entry, not a {type(doc).__name__}")
    if set(doc) == {"space"} and isinstance(doc["space"], dict):
        doc = doc["space"]
    if not doc:
        raise ValueError(f"{where}holds no entries")
    return check_space(kind, {**SPACES[kind], **doc}, where)


# ----------------------------------------------------------------------------- one trial
def horizon_score(model: Any, records: Sequence[Any], scaler: Any, horizon: int = HORIZON,
                  stride: int = 1) -> dict[str, Any]:
    """The sweep's score of a trained model (module docstring): RMSE of its ``horizon``-step
    predictions from every ``stride``-th start of ``records`` in the units of ``scaler``.

    :param model: a trained model of any kind
    :param records: the validation records
    :param scaler: the training records' :class:`surrogates.narx.Scaler` (the common units)
    :param horizon: H, steps ahead
    :param stride: every stride-th start
    :returns: ``score`` (None if not finite), ``per_output``, ``runs``, ``diverged_runs``
    :raises ValueError: a record the model cannot predict (channels, sample time, too short)
    """
    import numpy as np

    from surrogates.horizon import predict_ahead

    errors, diverged = [], 0
    for ds in records:
        hp = predict_ahead(model, ds, horizon, stride=stride)
        mean = scaler.scale_outputs(model.scaler.unscale_outputs(hp.mean))
        truth = scaler.scale_outputs(model.scaler.unscale_outputs(hp.truth))
        errors.append(mean - truth)
        diverged += int(hp.diverged.sum())
    err = np.concatenate(errors)
    with np.errstate(over="ignore", invalid="ignore"):
        score = float(np.sqrt(np.mean(err ** 2)))
        per = np.sqrt(np.mean(err ** 2, axis=(0, 1)))
    return {"score": score if math.isfinite(score) else None,
            "per_output": {n: (float(v) if math.isfinite(v) else None) for n, v in zip(scaler.outputs, per)},
            "runs": int(len(err)), "diverged_runs": diverged}


def run_trial(kind: str, config: Mapping[str, Any], train: Sequence[Any], validation: Sequence[Any],
              horizon: int = HORIZON, stride: int = 1) -> tuple[Any, dict[str, Any]]:
    """Build, fit and score one configuration (no Ray): ``(model, result)``.

    :param kind: a registry kind name
    :param config: the trial's configuration
    :param train: the training records (whole records)
    :param validation: the validation records
    :param horizon: H of the score
    :param stride: every stride-th start of the score
    :returns: the trained model and ``score``, ``per_output``, ``runs``, ``diverged_runs``,
        ``train_seconds``, ``score_seconds``
    """
    from surrogates.narx import Scaler
    from surrogates.training import train as fit

    model = fit(kind, list(train), **training_arguments(kind, config))
    t1 = time.perf_counter()
    result = horizon_score(model, validation, Scaler.fit(list(train)), horizon, stride)
    return model, {**result, "train_seconds": model.provenance["train_seconds"],
                   "score_seconds": time.perf_counter() - t1}


def tune_trial(config: dict[str, Any], *, kind: str, train: Sequence[Any], validation: Sequence[Any],
               horizon: int, stride: int, threads: int) -> None:
    """The Ray Tune function trial: :func:`run_trial` with ``threads`` torch threads, the model
    saved into the reported checkpoint; an exception is reported as the trial's ``error``
    (``status`` ``"failed"``) instead of failing the trial, so that the table has its message.

    :param config: Tune's configuration of this trial
    :param kind: a registry kind name
    :param train: the training records
    :param validation: the validation records
    :param horizon: H of the score
    :param stride: every stride-th start of the score
    :param threads: torch threads (the trial's CPUs)
    """
    import tempfile

    import torch
    from ray import tune

    torch.set_num_threads(max(1, int(threads)))
    t0 = time.perf_counter()
    try:
        model, result = run_trial(kind, config, train, validation, horizon, stride)
    except Exception as e:  # a failing trial is recorded, not fatal (the module docstring)
        tune.report({"status": "failed", "score": None, "error": f"{type(e).__name__}: {' '.join(str(e).split())}",
                     "traceback": traceback.format_exc(limit=20), "trial_seconds": time.perf_counter() - t0})
        return
    metrics = {"status": "ok" if result["score"] is not None else "diverged", "error": None, **result,
               "trial_seconds": time.perf_counter() - t0}
    with tempfile.TemporaryDirectory(prefix="remus-sweep-") as tmp:
        model.save(Path(tmp) / "model")
        tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(tmp))


# ----------------------------------------------------------------------------- the search
def run_search(kind: str, space: Mapping[str, Any], train: Sequence[Any], validation: Sequence[Any], *,
               trials: int, out: Path, seed: int = 0, cpus_per_trial: int = 1, horizon: int = HORIZON,
               stride: int = 1, verbose: int = 1) -> list[dict[str, Any]]:
    """Run the sweep on the Ray cluster this process is connected to (``ray.init`` first).

    :param kind: a registry kind name
    :param space: the checked space (file notation)
    :param train: the training records
    :param validation: the validation records
    :param trials: the number of trials, the default (trial 0) included
    :param out: the sweep folder (Tune's files go to ``out/tune``)
    :param seed: the seed of Tune's random search
    :param cpus_per_trial: CPUs (and torch threads) of each trial
    :param horizon: H of the score
    :param stride: every stride-th start of the score
    :param verbose: Tune's verbosity (0 silent, 1 status table)
    :returns: one record per trial in creation order (``trial`` 0 is the default): ``trial``,
        ``trial_id``, ``status``, ``score``, ``config`` and the result's fields; ``checkpoint``
        (a path or None)
    """
    from ray import tune
    from ray.tune.search.basic_variant import BasicVariantGenerator

    default = default_config(kind, space)
    trainable = tune.with_resources(
        tune.with_parameters(tune_trial, kind=kind, train=list(train), validation=list(validation),
                             horizon=horizon, stride=stride, threads=cpus_per_trial),
        {"cpu": cpus_per_trial})
    param_space = {**{k: v for k, v in default.items() if k not in space}, **tune_space(space)}
    tuner = tune.Tuner(
        trainable, param_space=param_space,
        tune_config=tune.TuneConfig(num_samples=trials, reuse_actors=True,
                                    search_alg=BasicVariantGenerator(points_to_evaluate=[default],
                                                                     random_state=seed)),
        run_config=tune.RunConfig(name=EXPERIMENT, storage_path=str(Path(out).resolve() / "tune"), verbose=verbose,
                                  failure_config=tune.FailureConfig(max_failures=0, fail_fast=False)))
    grid = tuner.fit()
    records = []
    for i in range(len(grid)):
        result = grid[i]
        m = dict(result.metrics or {})
        config = dict(result.config or {})
        trial_id = str(m.get("trial_id") or Path(result.path).name)
        rec: dict[str, Any] = {"trial_id": trial_id, "config": config, "status": m.get("status"),
                               "score": m.get("score"), "error": m.get("error"), "traceback": m.get("traceback"),
                               **{k: m.get(k) for k in ("per_output", "runs", "diverged_runs", "train_seconds",
                                                        "score_seconds", "trial_seconds")},
                               "checkpoint": result.checkpoint.path if result.checkpoint is not None else None}
        if result.error is not None and rec["status"] is None:  # lost by Ray (a dead worker, ...)
            rec.update(status="failed", score=None, error=f"{type(result.error).__name__}: "
                                                          f"{' '.join(str(result.error).split())[:500]}")
        rec["_order"] = _trial_index(trial_id, Path(result.path).name)
        records.append(rec)
    records.sort(key=lambda r: r.pop("_order"))
    for i, rec in enumerate(records):
        rec["trial"] = i
        rec["is_default"] = rec["config"] == default
    return records


def _trial_index(trial_id: str, dirname: str) -> int:
    """The creation index of a Tune trial: its id is ``{5 hex digits}_{index:05d}``, which its
    folder's name holds too."""
    import re

    for text in (trial_id, dirname):
        found = re.search(r"(?:^|_)[0-9a-f]{5}_(\d{5})(?:_|$)", text)
        if found:
            return int(found.group(1))
    return 1 << 30


# ----------------------------------------------------------------------------- results
def best_trial(records: Sequence[Mapping[str, Any]]) -> "Mapping[str, Any] | None":
    """The trial with the lowest finite score (the earlier one of a tie), or None if none has one."""
    scored = [r for r in records if r.get("score") is not None and r.get("checkpoint")]
    return min(scored, key=lambda r: (r["score"], r["trial"])) if scored else None


def table_csv(records: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> str:
    """``trials.csv``: one row per trial, the searched ``keys`` as columns.

    :param records: the trial records of :func:`run_search`
    :param keys: the configuration keys to show
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["trial", "status", "score", "is_default", *keys, "diverged_runs", "train_seconds", "score_seconds",
                "trial_seconds", "trial_id", "error"])
    for r in records:
        w.writerow([r["trial"], r["status"], "" if r["score"] is None else f"{r['score']:.6g}", r["is_default"],
                    *(json.dumps(r["config"].get(k)) if isinstance(r["config"].get(k), (list, dict))
                      else r["config"].get(k) for k in keys),
                    "" if r.get("diverged_runs") is None else r["diverged_runs"],
                    *("" if r.get(k) is None else f"{r[k]:.3f}" for k in ("train_seconds", "score_seconds",
                                                                          "trial_seconds")),
                    r["trial_id"], r.get("error") or ""])
    return buf.getvalue()


def save_best(best: Mapping[str, Any], out: Path, validation: Sequence[Any], train: Sequence[Any],
              horizon: int, stride: int) -> tuple[Path, dict[str, Any]]:
    """Load the best trial's model from its checkpoint, score it again and save it to
    ``out/best`` with its own ``save``; returns the folder and the new score.

    :param best: the best trial's record
    :param out: the sweep folder
    :param validation: the validation records
    :param train: the training records (the score's units)
    :param horizon: H of the score
    :param stride: every stride-th start of the score
    """
    from surrogates.narx import Scaler
    from surrogates.registry import load

    model = load(Path(best["checkpoint"]) / "model")
    again = horizon_score(model, validation, Scaler.fit(list(train)), horizon, stride)
    return model.save(out / "best"), again


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    data = text.encode()
    atomic_write(path, lambda f: f.write(data))


def check_fresh(out: Path) -> None:
    """Refuse a folder that already holds a sweep (module docstring: reruns are refused).

    :raises ValueError: naming what is there
    """
    there = [n for n in RESULT_NAMES if (out / n).exists()]
    if there:
        raise ValueError(f"{out} already holds a sweep ({', '.join(there)}); a sweep is not resumed or "
                         f"extended: choose a new --out folder (or delete this one)")


def summary(kind: str, records: Sequence[Mapping[str, Any]], best: "Mapping[str, Any] | None",
            default: "Mapping[str, Any] | None", *, space: Mapping[str, Any], metric: str, horizon: int, stride: int,
            train: Sequence[Any], validation: Sequence[Any], seed: int, cpus_per_trial: int, cluster_cpus: float,
            wall_seconds: float, best_dir: "Path | None", rescored: "Mapping[str, Any] | None") -> dict[str, Any]:
    """``summary.json``: the sweep's settings and data, the best trial against the default (trial 0).

    :param kind: the kind swept
    :param records: every trial's record
    :param best: the best trial (:func:`best_trial`) or None
    :param default: trial 0 or None
    :param space: the space searched (file notation)
    :param metric: the score's description
    :param horizon: H of the score
    :param stride: every stride-th start of the score
    :param train: the training records
    :param validation: the validation records
    :param seed: the search's seed
    :param cpus_per_trial: CPUs per trial
    :param cluster_cpus: CPUs of the Ray cluster
    :param wall_seconds: the search's wall time
    :param best_dir: where the best model was saved
    :param rescored: the best model's score after saving and loading
    """
    from remus_env import __version__

    def brief(r: "Mapping[str, Any] | None") -> "dict[str, Any] | None":
        if r is None:
            return None
        return {k: r.get(k) for k in ("trial", "trial_id", "status", "score", "per_output", "config", "error",
                                      "train_seconds", "trial_seconds")}

    d_score = None if default is None else default.get("score")
    b_score = None if best is None else best.get("score")
    gain = None if d_score is None or b_score is None else d_score - b_score
    return {
        "schema": 1, "kind": kind, "metric": metric, "horizon_steps": horizon, "stride": stride,
        "sample_time": None if not train else train[0].sample_time,
        "horizon_seconds": None if not train else horizon * train[0].sample_time,
        "training": {"records": [d.name for d in train], "samples": int(sum(len(d) for d in train))},
        "validation": {"records": [d.name for d in validation], "samples": int(sum(len(d) for d in validation))},
        "space": dict(space), "budget": budget(kind), "search": "ray.tune BasicVariantGenerator (random), "
        "trial 0 = the default (points_to_evaluate)", "seed": seed, "trials": len(records),
        "failed": sum(r.get("status") == "failed" for r in records),
        "diverged": sum(r.get("status") == "diverged" for r in records),
        "cpus_per_trial": cpus_per_trial, "cluster_cpus": cluster_cpus, "wall_seconds": wall_seconds,
        "best": brief(best), "default": brief(default),
        "best_beats_default": None if gain is None else bool(gain > 0),
        "improvement": gain, "improvement_percent": None if gain is None or not d_score else 100.0 * gain / d_score,
        "best_model": None if best_dir is None else str(best_dir),
        "best_rescored": None if rescored is None else rescored.get("score"),
        "package_version": __version__,
    }
