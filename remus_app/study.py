"""The seed paper's study as a resumable set of work units (``remus reproduce``).

Stages (``docs/paper-protocol.md`` sections 2, 4 and 4.3):

1. **collect**: the eight experiments (2000 s at 1.5 s) and the training-size records (500,
   1000, 1500, 2000, 4000 s, chirp then ramp on all inputs), open loop, noise-free;
2. **experiments**: every model of :data:`MODELS` (names of :data:`surrogates.registry.KINDS`)
   trained on the first half of every experiment and free-run simulated over the whole record
   (naive propagation, as the paper);
3. **sensitivity**: the paper's three models on each training-size record, the same way;
4. **report**: ``results.json`` (docs/design.md schema), ``report.md`` and figures
   (:mod:`remus_app.report`).

A *unit* is one (dataset, model, seed): train, simulate, evaluate, draw. Each unit writes
into its own folder ``runs/<dataset>/<model>_seed<s>/``: the model directory, ``freerun.npz``
(the free-run arrays the report's figures are drawn from), its figures and, last,
``result.json``, all atomically. ``result.json`` carries the unit's *fingerprint*, a hash of
everything its result depends on (the dataset's arrays hash, model kind, budget, seed, NARX
layout, split, package version and the number of torch threads per job), and the SHA-256 of
every artefact file the unit wrote (``"artefacts"``: the model files, ``freerun.npz``, the
figures). With ``resume=True`` a unit is skipped only when its ``result.json`` has the current
fingerprint and every artefact it lists is there with that checksum; otherwise it is rerun and
one line says why (e.g. ``model/tensors.pt is missing``, ``freerun.npz has changed``). A crash
or Ctrl-C loses at most the units in flight; finished units and earlier results stay intact.
Without ``resume`` every unit is recomputed, each result replaced only when its new one is
complete: a unit is built in ``.<folder>.staging`` beside its folder and swapped in whole
(:func:`run_unit`), and a swap a crash interrupted is undone at the next start
(:func:`recover_unit_folder`). Units with the same fingerprint (the 2000 s sensitivity record is experiment 4's
record) run once.

**The thread count is part of the fingerprint**: the MOGP's results differ measurably (up to a
few per cent of RMSE) between 1 and 2 torch threads (the order of floating-point reductions
changes), so a result is only reused with the same threads per job. Changing ``--threads``, or
``--jobs`` while the threads are left to their default (cores / jobs), or moving to a machine
with another number of cores, reruns every unit on ``--resume``.

**Where the units run** (:mod:`remus_app.executors`, ``executor=``, ``--executor``): ``"local"``
(the default: this process, or a pool of ``jobs`` processes) or ``"ray"`` (each unit a Ray task
on a local cluster or the one at ``address``, with the unit's threads as its CPUs and a memory
estimate; a unit whose worker died is rerun by Ray). Both run :func:`run_unit` into the same
folder layout, so the results, fingerprints and ``--resume`` do not depend on the executor.

``results.json`` and ``report.md`` are written together at the end, only after every file they
need was read and checked: a unit whose artefacts fail the check is reported as failed (rerun
it with ``--resume``), and a figure input that cannot be read stops the run with one line
(:class:`remus_app.report.ArtefactError`) before either file is touched, so the two never
disagree.

Budgets [ours] (the paper does not give its optimiser budgets): :data:`FULL` keeps each
model's own training defaults except one restart/seeded training per unit, so that the
whole study fits the hour on two cores; :data:`QUICK` (``--quick``, ``make demo``) runs
experiments 4 and 8 on 1000 s records, the 400/700/1000 s sensitivity points and smaller
training budgets, in about three minutes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from remus_env import __version__
from remus_env.dataset import Dataset, load_dataset, save_dataset
from remus_env.experiments import EXPERIMENT_NAMES, Experiment, paper_experiment, sensitivity_experiment
from remus_env.files import atomic_write, machine_info
from surrogates import registry

from .report import render_report
from .units import (
    NOT_RUN,
    Unit,
    _bar,
    _write_json,
    estimate_seconds,
    read_result,
    recover_unit_folder,
    unit_problem,
)

if TYPE_CHECKING:
    from .executors import Executor

#: the study's choice of models for the experiment tables (registry names, in table order);
#: titles, families and what each can do come from :mod:`surrogates.registry`
MODELS = ("mogp", "independent_gp", "rnn1", "rnn2", "gru")
#: the models of the paper's training-size study (registry names)
SENSITIVITY_MODELS = ("mogp", "rnn1", "rnn2")
RESULTS_SCHEMA = 1


@dataclass(frozen=True)
class StudyConfig:
    """What ``remus reproduce`` runs (written into ``results.json["config"]``).

    :param experiments: paper experiment numbers (1..8)
    :param record_seconds: length of the experiment records [s] (paper: 2000)
    :param sample_time: dataset sample time [s] (paper: 1.5)
    :param train_fraction: first part of each record used for training (paper: half)
    :param models: models of the experiment tables
    :param sensitivity_seconds: record lengths of the training-size study (paper: 500 ... 4000)
    :param sensitivity_models: models of the training-size study (paper: GP, RNN1, RNN2)
    :param seeds: training seeds of the networks per record (metrics are averaged over them;
        the GPs are fitted once, with the first seed: see :func:`seeds_for`)
    :param data_seed: collection seed (only matters with sensor noise; none here)
    :param calibration: experiments where the GP models are also simulated with Taylor
        propagation, to report calibrated (propagated) uncertainty beside the naive one
    :param budget: per-model training settings (the registry kind's settings, :func:`surrogates.registry.make`)
    :param quick: the reduced study
    """

    experiments: tuple[int, ...] = tuple(range(1, 9))
    record_seconds: float = 2000.0
    sample_time: float = 1.5
    train_fraction: float = 0.5
    models: tuple[str, ...] = MODELS
    sensitivity_seconds: tuple[float, ...] = (500.0, 1000.0, 1500.0, 2000.0, 4000.0)
    sensitivity_models: tuple[str, ...] = SENSITIVITY_MODELS
    seeds: tuple[int, ...] = (0,)
    data_seed: int = 0
    calibration: tuple[int, ...] = (4,)
    budget: dict[str, dict[str, Any]] = field(default_factory=dict)
    quick: bool = False

    def __post_init__(self) -> None:
        bad = [e for e in self.experiments if e not in EXPERIMENT_NAMES]
        if bad:
            raise ValueError(f"experiments must be in 1..8, got {bad}")
        for name in (*self.models, *self.sensitivity_models):
            registry.get(name)  # ValueError "unknown model kind ..." naming the known ones
        if not self.seeds:
            raise ValueError("at least one seed is needed")
        if not 0.1 <= self.train_fraction <= 0.9:
            raise ValueError(f"train_fraction must be in [0.1, 0.9], got {self.train_fraction}")
        if any(s < 100 * self.sample_time for s in (self.record_seconds, *self.sensitivity_seconds)):
            raise ValueError("records shorter than 100 samples leave too little data to train on")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: full study budgets: each model's defaults, one seeded training (restart) per unit
FULL_BUDGET: dict[str, dict[str, Any]] = {
    "mogp": {"restarts": 1, "max_iter": 40},
    "independent_gp": {"restarts": 1},
    "rnn1": {"restarts": 1},
    "rnn2": {"restarts": 1},
    "gru": {"restarts": 1},
}
#: quick study budgets (``--quick``)
QUICK_BUDGET: dict[str, dict[str, Any]] = {
    "mogp": {"restarts": 1, "max_iter": 25, "max_iter_independent": 60},
    "independent_gp": {"restarts": 1, "max_iter_independent": 60},
    "rnn1": {"restarts": 1, "epochs": 60},
    "rnn2": {"restarts": 1, "epochs": 40},
    "gru": {"restarts": 1, "epochs": 80},
}

FULL = StudyConfig(budget=FULL_BUDGET)
QUICK = StudyConfig(experiments=(4, 8), record_seconds=1000.0, sensitivity_seconds=(400.0, 700.0, 1000.0),
                    budget=QUICK_BUDGET, quick=True)


# --------------------------------------------------------------------------- datasets
def study_experiments(config: StudyConfig) -> tuple[list[Experiment], list[Experiment]]:
    """(paper experiments, training-size records) of the study."""
    exps = [paper_experiment(n, config.record_seconds, config.sample_time) for n in config.experiments]
    if config.record_seconds != 2000.0:  # keep the names honest about the record length
        exps = [dataclasses.replace(e, name=f"{e.name}_{int(config.record_seconds)}s") for e in exps]
    sens = [sensitivity_experiment(s, config.sample_time) for s in config.sensitivity_seconds]
    return exps, sens


def collect_datasets(config: StudyConfig, data_dir: Path, progress: bool = True) -> dict[str, Path]:
    """Collect every record of the study into ``data_dir``; returns ``{name: path}``.

    Collection is cheap (seconds), so it is always redone; a file already there is left
    untouched when its arrays are identical, otherwise replaced atomically (and every unit
    trained on it gets a new fingerprint).
    """
    from remus_env.collect import collect_batch

    exps, sens = study_experiments(config)
    groups: dict[float, list[Experiment]] = {}
    for e in exps + sens:
        groups.setdefault(e.record_seconds, []).append(e)
    paths: dict[str, Path] = {}
    data_dir.mkdir(parents=True, exist_ok=True)
    bar = _bar(len(exps) + len(sens), "collect", "record", progress)
    for _, batch in sorted(groups.items()):
        for ds in collect_batch(batch, seed=config.data_seed):
            path = data_dir / f"{ds.name}.npz"
            old = _try_load(path)
            if old is None or old.meta.get("arrays_sha256") != _arrays_sha(ds):
                path = save_dataset(ds, data_dir)
            paths[ds.name] = Path(path)
            bar.update(1)
    bar.close()
    return paths


def _arrays_sha(ds: Dataset) -> str:
    from remus_env.dataset import arrays_sha256

    return arrays_sha256({k: np.ascontiguousarray(v, dtype=np.float64) for k, v in ds.arrays().items()})


def _try_load(path: Path) -> "Dataset | None":
    from remus_env.dataset import DatasetError

    if not path.exists():
        return None
    try:
        return load_dataset(path)
    except DatasetError:
        return None


# --------------------------------------------------------------------------- units
@dataclass
class Plan:
    """The units of each stage (``"experiments"``, ``"sensitivity"``) and, for every
    (record, model, seed) of the study, the unit that holds its result: a unit whose
    fingerprint already appears earlier is not repeated but shared."""

    stages: dict[str, list[Unit]]
    index: dict[tuple[str, str, int], Unit]

    @property
    def units(self) -> list[Unit]:
        return [u for us in self.stages.values() for u in us]


def plan_units(config: StudyConfig, paths: dict[str, Path], threads: int = 1) -> Plan:
    """Plan the study's units on the collected records ``paths``.

    :param config: the study
    :param paths: ``{record name: dataset file}`` (:func:`collect_datasets`)
    :param threads: torch threads per job the units will run with (part of the fingerprint:
        results differ with the thread count)
    """
    exps, sens = study_experiments(config)
    shas = {name: load_dataset(p).meta["arrays_sha256"] for name, p in paths.items()}
    # records that get the Taylor-propagated run too (a sensitivity record equal to one of
    # them shares its unit)
    calibrated = {shas[e.name] for e in exps if e.number in config.calibration}
    seen: dict[str, Unit] = {}
    plan = Plan({"experiments": [], "sensitivity": []}, {})
    for stage, records, models in (("experiments", exps, config.models), ("sensitivity", sens, config.sensitivity_models)):
        for e in records:
            for model in models:
                budget = dict(config.budget.get(model, {}))
                for seed in seeds_for(config, model):
                    taylor = registry.get(model).taylor and shas[e.name] in calibrated
                    fp = _fingerprint({"sha": shas[e.name], "model": model, "seed": seed, "budget": budget,
                                       "train_fraction": config.train_fraction, "taylor": taylor,
                                       "version": __version__, "threads": int(threads)})
                    if fp not in seen:
                        seen[fp] = Unit(e.name, str(paths[e.name]), model, seed, budget, config.train_fraction, taylor,
                                        fp, int(threads))
                        plan.stages[stage].append(seen[fp])
                    plan.index[(e.name, model, seed)] = seen[fp]
    return plan


def seeds_for(config: StudyConfig, model: str) -> tuple[int, ...]:
    """The training seeds of ``model``: all of ``config.seeds`` for the networks, whose random
    initial weights make their results vary from seed to seed; only the first for the GPs
    [ours]. A GP fit with one restart starts from the data (median heuristic, whose only
    randomness is the 400-row subsample it takes the median over) and an exact GP fit costs
    minutes, so its seed-to-seed spread is not bought with the study's hour."""
    if not registry.get(model).seeded:
        return config.seeds[:1]
    return tuple(config.seeds)


def _fingerprint(d: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


# --------------------------------------------------------------------------- driver
def run_study(config: StudyConfig, out: "str | os.PathLike[str]", jobs: int = 1, resume: bool = False,
              progress: bool = True, log: Callable[[str], None] = print, threads: "int | None" = None,
              executor: str = "local", address: "str | None" = None,
              unit_memory: "int | None" = None) -> dict[str, Any]:
    """Run (or resume) the whole study into ``out`` and write ``results.json`` and ``report.md``.

    :param config: what to run (:data:`FULL`, :data:`QUICK` or a custom one)
    :param out: output folder
    :param jobs: units trained in parallel (processes); torch threads are split between them (with
        Ray: units per node, through the default thread count)
    :param resume: skip units already finished with the same fingerprint
    :param progress: tqdm bars (one per stage)
    :param log: where the stage messages go
    :param threads: torch threads per job (default: the cores divided between the jobs; with Ray
        the smallest node's CPUs divided by ``jobs``); part of every unit's fingerprint, so a
        different count reruns the units on ``resume``
    :param executor: where the units run (:mod:`remus_app.executors`): ``"local"`` (this process
        or a pool of ``jobs`` processes) or ``"ray"`` (one Ray task per unit)
    :param address: Ray only: the cluster to join (default: start a local one for the run)
    :param unit_memory: Ray only: the ``memory`` resource of every unit [bytes] (default: an
        estimate per unit, :func:`remus_app.executors.unit_memory`)
    :returns: the ``results.json`` document
    :raises remus_app.executors.ExecutorError: the Ray cluster cannot be reached, or no node has
        the resources a unit asks for
    :raises remus_app.report.ArtefactError: a file the report needs cannot be read (neither
        ``results.json`` nor ``report.md`` is then written)
    """
    from .executors import open_executor

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    with open_executor(executor, jobs, address, unit_memory, log) as runner:
        cores = runner.cores
        threads = int(threads or runner.default_threads())
        paths = collect_datasets(config, out / "data", progress)
        plan = plan_units(config, paths, threads)
        for u in plan.units:  # a unit rerun that an earlier crash interrupted: its previous folder back in place
            recover_unit_folder(out / u.folder)
        todo: dict[str, list[Unit]] = {}
        for stage, units in plan.stages.items():
            todo[stage] = []
            for u in units:
                why = unit_problem(out, u) if resume else NOT_RUN
                if why is None:
                    continue
                if why != NOT_RUN:
                    log(f"remus reproduce: rerunning {u.folder}: {why}")
                todo[stage].append(u)
        n_all = len(plan.units)
        n_todo = sum(map(len, todo.values()))
        eta = estimate_seconds([u for us in todo.values() for u in us], cores)
        log(f"remus reproduce: {n_all} units ({n_all - n_todo} already done), {runner.describe(threads)}; "
            f"rough estimate {eta / 60:.0f} min ({'quick' if config.quick else 'full'} study)")
        _run_units(todo, out, runner, threads, progress)
    results = collect_results(config, out, plan, wall_seconds=time.perf_counter() - t_start)
    text = render_report(results, out)  # reads every freerun.npz it needs, draws the figures
    _write_json(out / "results.json", results)
    report = out / "report.md"
    atomic_write(report, lambda f: f.write(text.encode()))
    failed = [f"{e['dataset']}/{m}" for e in results["experiments"] + results["sensitivity"]
              for m, r in e["models"].items() if r.get("error")]
    log(f"remus reproduce: {out / 'results.json'} and {report} written in {results['wall_seconds'] / 60:.1f} min"
        + (f"; FAILED units: {', '.join(failed)}" if failed else ""))
    return results


def _run_units(stages: dict[str, list[Unit]], out: Path, runner: "Executor", threads: int, progress: bool) -> None:
    """Run every unit on ``runner`` (an open :class:`remus_app.executors.Executor`), the most
    expensive first, with one progress bar per stage (:func:`remus_app.executors.run_units`)."""
    from .executors import run_units

    run_units(runner, stages, out, threads, progress)


def _summary(result: "dict[str, Any] | None") -> dict[str, Any]:
    """The results.json entry of one finished unit: whole-record naive metrics (normalised),
    their physical-unit values, the validation half, timings and the Taylor variant."""
    if result is None:
        return {"error": "missing (not run)"}
    if "error" in result:
        return {"error": result["error"]}
    allr, val = result["naive"]["all"], result["naive"]["validation"]
    entry: dict[str, Any] = {**allr["metrics"], "train_seconds": result["train_seconds"],
                             "simulate_seconds": result["simulate_seconds"], "diverged": allr["diverged"],
                             "train_samples": result["train_samples"],
                             "physical": allr["physical"]["metrics"],
                             "validation": {**val["metrics"], "physical": val["physical"]["metrics"]},
                             "per_output": allr["per_output"]}
    if "log_marginal_likelihood" in result:
        entry["log_marginal_likelihood"] = result["log_marginal_likelihood"]
    if "press_loo" in result:
        entry["press_loo"] = float(np.mean(result["press_loo"]))
    if "taylor" in result:
        t = result["taylor"]
        entry["taylor"] = {**t["all"]["metrics"], "validation": t["validation"]["metrics"],
                           "simulate_seconds": t["simulate_seconds"]}
    return entry


SEED_KEYS = ("rmse", "mae", "sse", "nlpd", "coverage_2sigma", "fit_percent")


def _merge_seeds(entries: list[dict[str, Any]], seeds: Sequence[int]) -> dict[str, Any]:
    """One model entry from its seeds: the mean over seeds of every metric (normalised,
    ``physical`` and ``validation``) and of ``train_seconds``; with several seeds also
    ``per_seed`` values and their sample standard deviation ``seed_std`` (normalised). A
    metric that is null (diverged) for any seed is null; ``diverged`` is true if any seed
    diverged. Per-output values are those of the first seed."""
    if len(entries) == 1:
        return {**entries[0], "seeds": list(seeds)}
    good = [e for e in entries if "error" not in e]
    if len(good) < len(entries):
        return {"error": "; ".join(e["error"] for e in entries if "error" in e), "seeds": list(seeds)}

    def mean_of(dicts: list[dict[str, Any]], keys: Sequence[str]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key in keys:
            vals = [d.get(key) for d in dicts]
            if all(v is None for v in vals) and not any(key in d for d in dicts):
                continue
            finite = [float(v) for v in vals if v is not None]
            out[key] = float(np.mean(finite)) if len(finite) == len(vals) else None
        return out

    merged = dict(good[0])
    merged.update(mean_of(good, SEED_KEYS + ("train_seconds", "simulate_seconds")))
    merged["physical"] = mean_of([e["physical"] for e in good], SEED_KEYS)
    merged["validation"] = {**mean_of([e["validation"] for e in good], SEED_KEYS),
                            "physical": mean_of([e["validation"]["physical"] for e in good], SEED_KEYS)}
    merged["per_seed"] = {k: [e.get(k) for e in good] for k in SEED_KEYS if k in good[0]}
    merged["seed_std"] = {k: (float(np.std(v, ddof=1)) if None not in v else None) for k, v in merged["per_seed"].items()}
    merged["diverged"] = any(e.get("diverged") for e in good)
    merged["seeds"] = list(seeds)
    return merged


def unit_entry(out: Path, unit: Unit) -> dict[str, Any]:
    """The results.json entry of ``unit`` (:func:`_summary`), from a result that is checked
    first: one with other settings, or whose artefacts are missing or changed, is an error entry
    saying so (rerun it with ``--resume``).

    :param out: the study folder
    :param unit: the unit
    """
    result = read_result(out, unit)
    if result is not None and result.get("fingerprint") == unit.fingerprint and "error" in result:
        return _summary(result)  # the unit's own error
    why = unit_problem(out, unit)
    if why == NOT_RUN:
        return _summary(None)
    if why is not None:
        return {"error": f"{why}; rerun with --resume"}
    return _summary(result)


def collect_results(config: StudyConfig, out: Path, plan: Plan, wall_seconds: float = 0.0) -> dict[str, Any]:
    """Assemble ``results.json`` (docs/design.md schema) from the finished units' results
    (each checked by :func:`unit_entry`).

    :param config: the study
    :param out: the study folder
    :param plan: its units
    :param wall_seconds: the invocation's wall time
    """
    exps, sens = study_experiments(config)

    def entry(name: str, model: str) -> dict[str, Any]:
        seeds = seeds_for(config, model)
        return _merge_seeds([unit_entry(out, plan.index[(name, model, seed)]) for seed in seeds], seeds)

    experiments = [{"id": e.number, "name": EXPERIMENT_NAMES[e.number], "dataset": e.name,
                    "record_seconds": e.record_seconds, "models": {m: entry(e.name, m) for m in config.models}}
                   for e in exps]
    sensitivity = [{"record_seconds": e.record_seconds, "dataset": e.name,
                    "models": {m: entry(e.name, m) for m in config.sensitivity_models}} for e in sens]
    return {"schema": RESULTS_SCHEMA, "experiments": experiments, "average": _averages(experiments, config.models),
            "sensitivity": sensitivity,
            "config": {**config.to_dict(), "package_version": __version__,
                       "protocol": {e.name: e.to_dict() for e in exps + sens},
                       "units": {f"{k[0]}/{k[1]}/seed{k[2]}": u.folder for k, u in plan.index.items()},
                       "metrics": "free run (naive propagation) over the whole record after the 3-sample "
                                  "initialisation window; normalised units (training-half min-max scaling to "
                                  "[-1, 1]) at the top level, physical units under 'physical'"},
            "machine": machine_info(), "wall_seconds": wall_seconds,
            "unit_seconds": _unit_seconds(out, plan)}


def _unit_seconds(out: Path, plan: Plan) -> float:
    """Training + simulation seconds summed over every finished unit (whatever invocation ran
    it; ``wall_seconds`` covers only the last, possibly resumed, invocation)."""
    total = 0.0
    for u in plan.units:
        r = read_result(out, u) or {}
        if r.get("fingerprint") != u.fingerprint:
            continue
        total += (r.get("train_seconds") or 0.0) + (r.get("simulate_seconds") or 0.0) + \
            ((r.get("taylor") or {}).get("simulate_seconds") or 0.0)
    return total


def _averages(experiments: list[dict[str, Any]], models: Sequence[str]) -> dict[str, Any]:
    """Arithmetic mean and sample (n - 1) standard deviation over the experiments, per model,
    normalised and physical. A model that diverged or failed anywhere gets null averages and
    the count, plus the mean over its finite experiments under ``finite_only``."""
    out: dict[str, Any] = {}
    for m in models:
        entries = [e["models"][m] for e in experiments]
        doc: dict[str, Any] = {"experiments": len(entries)}
        for units in ("normalised", "physical"):
            target = doc if units == "normalised" else doc.setdefault("physical", {})
            for key in ("rmse", "mae", "sse", "nlpd", "coverage_2sigma"):
                vals = [(e if units == "normalised" else e.get("physical", {})).get(key) for e in entries]
                if all(v is None for v in vals):
                    continue
                finite = [v for v in vals if v is not None and np.isfinite(v)]
                complete = len(finite) == len(vals)
                target[key] = float(np.mean(finite)) if complete and finite else None
                target.setdefault("std", {})[key] = float(np.std(finite, ddof=1)) if complete and len(finite) > 1 else None
                if not complete:
                    target.setdefault("finite_only", {})[key] = {"mean": float(np.mean(finite)) if finite else None,
                                                                  "n": len(finite)}
        per_seed = [e.get("per_seed") for e in entries]
        if all(per_seed):  # the average over experiments, seed by seed, and its spread
            doc["per_seed"], doc["seed_std"] = {}, {}
            for key in ("rmse", "mae", "sse"):
                runs = np.array([[np.nan if v is None else v for v in p[key]] for p in per_seed], float)  # (exp, seed)
                avg_by_seed = runs.mean(axis=0)
                doc["per_seed"][key] = [float(v) if np.isfinite(v) else None for v in avg_by_seed]
                doc["seed_std"][key] = float(np.std(avg_by_seed, ddof=1)) if np.all(np.isfinite(avg_by_seed)) else None
        doc["train_seconds"] = float(np.sum([e.get("train_seconds") or 0.0 for e in entries]))
        doc["failed_or_diverged"] = int(sum(1 for e in entries if e.get("error") or e.get("diverged")))
        out[m] = doc
    return out

