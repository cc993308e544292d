"""A unit of the study: one (record, model, seed), its folder, fingerprint check and atomic run.

:func:`run_unit` trains, free-runs, evaluates and draws one :class:`Unit` into
``runs/<record>/<model>_seed<s>/`` of the study folder: the new folder is built beside the old
one (``.<name>.staging``) and swapped in only when complete, so a crash at any point leaves the
previous result (:func:`recover_unit_folder` puts an old folder renamed aside back).
:func:`unit_problem` says why a unit must be rerun on ``--resume`` (no result, another
fingerprint, an error, a ``result.json`` whose :func:`result_checksum` differs, a missing or
changed artefact). :func:`unit_cost` is the rough single-job
cost the executors order units by. This module is what both :mod:`remus_app.study` (the plan,
the results) and :mod:`remus_app.executors` (where the units run) use, so neither imports the
other's machinery.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from remus_env.dataset import load_dataset, split_dataset
from remus_env.files import atomic_write
from surrogates import registry, training

from .jsonio import dumps, write_json


@dataclass(frozen=True)
class Unit:
    """One (record, model, seed): train on the first part, free-run the whole record."""

    dataset: str
    path: str
    model: str
    seed: int
    budget: dict[str, Any]
    train_fraction: float
    taylor: bool
    fingerprint: str
    threads: int = 1

    @property
    def folder(self) -> str:
        return f"runs/{self.dataset}/{self.model}_seed{self.seed}"


#: :func:`unit_problem` of a unit that has never written a ``result.json``
NOT_RUN = "not run yet"
#: artefacts every finished unit has (the model directory's files are checked as listed)
REQUIRED_ARTEFACTS = ("freerun.npz",)


def unit_done(out: Path, unit: Unit) -> bool:
    """Whether ``unit`` has a complete result with the current fingerprint under ``out`` and
    every artefact it lists is intact (:func:`unit_problem` is None).

    :param out: the study folder
    :param unit: the unit
    """
    return unit_problem(out, unit) is None


def unit_problem(out: Path, unit: Unit) -> "str | None":
    """Why ``unit`` must be (re)run, in a few words, or None when its result can be reused: it
    has no or an unreadable ``result.json``, other settings (fingerprint), an error, a document
    whose :data:`CHECKSUM` is missing or differs (an edited metric, a file of an older version),
    or an artefact that is missing or whose SHA-256 differs from the one recorded.

    :param out: the study folder
    :param unit: the unit
    """
    path = out / unit.folder / "result.json"
    if not path.exists():
        return NOT_RUN
    result = read_result(out, unit)
    if result is None:
        return "result.json is unreadable"
    if result.get("fingerprint") != unit.fingerprint:
        return "its settings changed (fingerprint)"
    if "error" in result:
        return f"it failed before ({result['error']})"
    if result.get(CHECKSUM) != result_checksum(result):
        return "result.json has been edited or damaged (its metrics checksum differs)"
    return artefact_problem(out / unit.folder, result)


#: the key of :func:`result_checksum` in a unit's ``result.json``
CHECKSUM = "result_sha256"


def result_checksum(result: dict[str, Any]) -> str:
    """SHA-256 over a unit's result document as written (every metric, setting and artefact
    checksum; :data:`CHECKSUM` itself left out): canonical JSON with sorted keys, so an edit of
    any number in ``result.json`` makes ``--resume`` rerun the unit instead of reusing it.

    :param result: the document (as returned by :func:`run_unit` or read back)
    """
    doc = json.loads(dumps({k: v for k, v in result.items() if k != CHECKSUM}))  # as the file holds it
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def artefact_problem(folder: Path, result: dict[str, Any]) -> "str | None":
    """The first artefact of ``result["artefacts"]`` (``{relative path: SHA-256}``) that is
    missing or changed under ``folder``, in words, or None when all are intact.

    :param folder: the unit's folder
    :param result: its ``result.json``
    """
    artefacts = result.get("artefacts")
    if not isinstance(artefacts, dict) or not artefacts:
        return "result.json lists no artefact checksums (written by an older version)"
    missing = [name for name in REQUIRED_ARTEFACTS if name not in artefacts]
    if missing or not any(str(name).startswith("model/") for name in artefacts):
        return f"result.json does not list {', '.join(missing) or 'the model files'}"
    for name, sha in artefacts.items():
        path = folder / name
        if not path.is_file():
            return f"{name} is missing"
        try:
            actual = sha256_file(path)
        except OSError as e:
            return f"{name} is unreadable ({e.strerror or e})"
        if actual != sha:
            return f"{name} has changed (SHA-256 differs from result.json)"
    return None


def sha256_file(path: Path) -> str:
    """The SHA-256 (hex) of a file's bytes.

    :param path: the file
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_result(out: Path, unit: Unit) -> "dict[str, Any] | None":
    """The unit's ``result.json``, or None when it is missing or not a JSON object.

    :param out: the study folder
    :param unit: the unit
    """
    path = out / unit.folder / "result.json"
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def run_unit(unit: Unit, out: str, threads: "int | None" = None) -> dict[str, Any]:
    """Train, simulate, evaluate and draw one unit; writes its folder and returns the result.

    Exceptions are caught and written as ``{"error": ...}`` so that one failing unit does
    not stop the study (the report marks it). A finished unit's ``result.json`` lists the
    SHA-256 of every artefact it wrote (``"artefacts"``), which :func:`unit_problem` checks.

    :param unit: the unit
    :param out: the study folder
    :param threads: torch threads (default the unit's own, the count its fingerprint holds)
    """
    import torch

    threads = threads or unit.threads
    if threads:
        torch.set_num_threads(int(threads))
    folder = Path(out) / unit.folder
    recover_unit_folder(folder)
    staging = _staging(folder)
    staging.mkdir(parents=True)
    base = {"fingerprint": unit.fingerprint, "dataset": unit.dataset, "model": unit.model, "seed": unit.seed,
            "budget": unit.budget, "train_fraction": unit.train_fraction}
    try:
        result = {**base, **_train_and_evaluate(unit, staging)}
        result["artefacts"] = {name: sha256_file(staging / name) for name in sorted(result.get("artefacts") or ())}
    except Exception as e:  # noqa: BLE001 - recorded, reported, never silent
        result = {**base, "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()}
    result[CHECKSUM] = result_checksum(result)
    _write_json(staging / "result.json", result)
    _swap_in(staging, folder)
    return result


def _staging(folder: Path) -> Path:
    """Where :func:`run_unit` builds a unit's new folder before swapping it in."""
    return folder.with_name(f".{folder.name}.staging")


def _previous(folder: Path) -> Path:
    """Where the old folder of a unit waits during the swap."""
    return folder.with_name(f".{folder.name}.previous")


def _swap_in(staging: Path, folder: Path) -> None:
    """Replace ``folder`` by the complete ``staging``: the old folder is renamed aside, the new one
    into place, then the old one removed. A directory cannot be renamed over a non-empty one, so
    there is a moment with only the old folder aside; :func:`recover_unit_folder` puts it back."""
    previous = _previous(folder)
    if previous.exists():
        shutil.rmtree(previous)
    if folder.exists():
        os.rename(folder, previous)
    os.rename(staging, folder)
    shutil.rmtree(previous, ignore_errors=True)


def recover_unit_folder(folder: Path) -> None:
    """Undo what a crash (SIGKILL, power cut) left of a unit's rerun: a half-built staging folder
    is removed, and an old folder renamed aside but not yet replaced is put back, so a rerun
    killed at any point leaves the unit's previous result in place.

    :param folder: the unit's folder (``runs/<dataset>/<model>_seed<s>``)
    """
    previous = _previous(folder)
    if previous.is_dir():
        if folder.exists():
            shutil.rmtree(previous)
        else:
            os.rename(previous, folder)
    staging = _staging(folder)
    if staging.exists():
        shutil.rmtree(staging)


def _train_and_evaluate(unit: Unit, folder: Path) -> dict[str, Any]:
    from surrogates.metrics import evaluate
    from surrogates.plots import plot_freerun, plot_one_step
    from surrogates.simulate import simulate

    ds = load_dataset(unit.path)
    train, _ = split_dataset(ds, unit.train_fraction)
    kind = registry.get(unit.model)
    model = training.train(unit.model, [train], settings=unit.budget, seed=unit.seed)
    train_seconds = model.provenance["train_seconds"]
    model.save(folder / "model")
    t0 = time.perf_counter()
    run = simulate(model, ds, "naive")
    simulate_seconds = time.perf_counter() - t0
    result: dict[str, Any] = {
        "train_seconds": train_seconds, "simulate_seconds": simulate_seconds, "samples": len(ds),
        "train_samples": len(train), "threads": _threads(),
        "naive": {"all": evaluate(run, "all", unit.train_fraction),
                  "validation": evaluate(run, "validation", unit.train_fraction)},
    }
    arrays = {"t": run.t, "truth": run.truth_phys, "mean": run.mean_phys, "var": run.var_phys}
    if kind.likelihood:
        result["log_marginal_likelihood"] = -float(model.nll())
    if kind.leave_one_out:
        result["press_loo"] = [float(x) for x in model.press_loo()]
    if unit.taylor:
        t0 = time.perf_counter()
        taylor = simulate(model, ds, "taylor")
        result["taylor"] = {"all": evaluate(taylor, "all", unit.train_fraction),
                            "validation": evaluate(taylor, "validation", unit.train_fraction),
                            "simulate_seconds": time.perf_counter() - t0}
        arrays.update(taylor_mean=taylor.mean_phys, taylor_var=taylor.var_phys)
        plot_freerun(taylor, folder / "freerun_taylor.png", f"{kind.name} on {ds.name}: free run, Taylor propagation",
                     unit.train_fraction)
    atomic_write(folder / "freerun.npz", lambda f: np.savez(f, **arrays))  # type: ignore[arg-type]
    plot_freerun(run, folder / "freerun_naive.png", f"{kind.name} on {ds.name}: free run (naive)", unit.train_fraction)
    written = ["freerun.npz", "freerun_naive.png"] + (["freerun_taylor.png"] if unit.taylor else [])
    if kind.has_variance and kind.stepping == "gaussian":  # a one-step prediction of NARX regressors
        plot_one_step(model, ds, folder / "one_step.png",
                      f"{kind.name} on {ds.name}: training fit and validation (one step ahead)", unit.train_fraction)
        written.append("one_step.png")
    model_files = sorted(f"model/{p.name}" for p in (folder / "model").iterdir()
                         if p.is_file() and not p.name.startswith("."))
    result["artefacts"] = model_files + written  # run_unit replaces the names by their SHA-256
    return result


def _threads() -> int:
    import torch

    return int(torch.get_num_threads())


def _write_json(path: Path, doc: Any) -> None:
    """Strict JSON (non-finite numbers as null), atomically: :func:`remus_app.jsonio.write_json`."""
    write_json(path, doc)


def unit_cost(unit: Unit) -> float:
    """Rough single-job wall time of ``unit`` [s] on a 2-core machine: the kind's cost
    (:class:`surrogates.registry.Cost`, measured at paper size, 667 training samples) scaled
    with the training-set size and budget."""
    n = load_dataset(unit.path).meta["n_samples"] * unit.train_fraction
    return registry.get(unit.model).cost.seconds_for(n, unit.budget)


def estimate_seconds(units: Sequence[Unit], cores: int) -> float:
    """Rough wall time of ``units`` [s]: the total cost (measured on 2 cores) shared by the
    machine's cores, or the largest single unit if that is longer."""
    costs = [unit_cost(u) for u in units]
    return max([sum(costs) * 2.0 / max(cores, 2)] + costs) if costs else 0.0


def _bar(total: int, desc: str, unit: str, enabled: bool, position: "int | None" = None):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled or None, position=position)
