"""SIGKILL at random points of ``remus collect`` and ``remus reproduce``; all slow.

Each command runs as a real subprocess in its own session and is killed with SIGKILL (the whole
process group, children included) at a seeded random time. After every kill:

- nothing finished is lost: a dataset that existed before the overwrite still loads (as the old
  or the new content); a study unit finished before the kill still verifies (its result.json,
  fingerprint and artefact checksums), byte-identical when the run was a ``--resume``;
- nothing loads with wrong content: every dataset that loads equals the old or the new reference
  arrays; every model that loads predicts exactly like the uninterrupted reference run's model;
- what does not load raises the documented error (DatasetError, ModelFileError).

After the kills, a final ``remus reproduce --resume`` must complete. The whole file takes a few
minutes on 2 cores (each command is timed once uninterrupted to place the kills).
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from remus_env.dataset import DatasetError, load_dataset

pytestmark = pytest.mark.slow

torch = pytest.importorskip("torch")

from remus_app.units import artefact_problem  # noqa: E402
from surrogates import registry  # noqa: E402
from surrogates.persistence import ModelFileError  # noqa: E402

KILLS = 10
#: collect: every experiment, the old and the new record lengths (old and new arrays differ)
COLLECT = ["collect", "--experiment", "all", "--quiet", "--no-plots"]
OLD_SECONDS, NEW_SECONDS = "900", "1200"
#: the smallest study the command line runs: one experiment, no sensitivity study, one thread (5 units)
REPRODUCE = ["reproduce", "--quick", "--experiments", "4", "--no-sensitivity", "--threads", "1", "--quiet"]
#: ``remus reproduce --quick`` takes minutes even on one record, too long for ten kills; the command
#: runs through the real ``remus_app.cli.main`` with its QUICK study cut to a 240 s record and the
#: tiny training budgets of tests/test_study.py (the code paths are those of the real command)
TINY_QUICK = """
import dataclasses, sys
import remus_app.study as study
study.QUICK = dataclasses.replace(study.QUICK, record_seconds=240.0, budget={
    "mogp": {"restarts": 1, "max_iter": 3, "max_iter_independent": 8},
    "independent_gp": {"restarts": 1, "max_iter_independent": 8},
    "rnn1": {"restarts": 1, "epochs": 3}, "rnn2": {"restarts": 1, "epochs": 2}, "gru": {"restarts": 1, "epochs": 3}})
from remus_app.cli import main
sys.exit(main(sys.argv[1:]))
"""
COMMAND_TIMEOUT = 400.0


def remus(args: list[str], kill_after: "float | None" = None) -> "tuple[int | None, float]":
    """Run ``python -m remus_app ARGS`` (``reproduce``: through :data:`TINY_QUICK`) in a new session;
    SIGKILL its process group after ``kill_after`` seconds (if still running). Returns (exit status,
    or None when killed, and the seconds it ran)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}
    entry = ["-c", TINY_QUICK] if args[0] == "reproduce" else ["-m", "remus_app"]
    with tempfile.TemporaryFile() as err:
        start = time.monotonic()
        proc = subprocess.Popen([sys.executable, *entry, *args], stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True, env=env)
        try:
            proc.wait(timeout=COMMAND_TIMEOUT if kill_after is None else kill_after)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            _reap_group(proc.pid)
            if kill_after is None:
                raise AssertionError(f"remus {' '.join(args)} did not finish within {COMMAND_TIMEOUT} s") from None
            return None, time.monotonic() - start
        seconds = time.monotonic() - start
        _reap_group(proc.pid)
        if proc.returncode != 0:
            err.seek(0)
            text = err.read().decode(errors="replace")
            raise AssertionError(f"remus {' '.join(args)} exited {proc.returncode}: {text[-2000:]}")
    return proc.returncode, seconds


def _reap_group(pgid: int) -> None:
    """Make sure nothing of the killed process group is left (e.g. pool workers)."""
    try:
        os.killpg(pgid, signal.SIGKILL)
    except ProcessLookupError:
        return
    time.sleep(0.2)


def dataset_arrays(folder: Path) -> dict[str, dict[str, np.ndarray]]:
    """{dataset name: its arrays} of every dataset in ``folder`` (all must load)."""
    out = {}
    for npz in sorted(folder.glob("*.npz")):
        ds = load_dataset(npz)
        out[npz.stem] = {k: v.copy() for k, v in ds.arrays().items()}
    return out


def same_arrays(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return set(a) == set(b) and all(a[k].shape == b[k].shape and np.array_equal(a[k], b[k]) for k in a)


# ----------------------------------------------------------------------------- remus collect
def test_sigkill_during_collect_overwrite(tmp_path: Path) -> None:
    """Ten overwrites of an old collection (1500 s records) by a new one (2000 s), each killed at a
    random time: every dataset loads afterwards and equals the old or the new reference."""
    old_dir, new_dir = tmp_path / "old", tmp_path / "new"
    remus([*COLLECT, "--record-seconds", OLD_SECONDS, "--out", str(old_dir)])
    _, seconds = remus([*COLLECT, "--record-seconds", NEW_SECONDS, "--out", str(new_dir)])
    old, new = dataset_arrays(old_dir), dataset_arrays(new_dir)
    assert set(old) == set(new) and len(old) == 8
    assert not any(same_arrays(old[k], new[k]) for k in old), "old and new references must differ"
    rng = random.Random(14)
    problems: list[str] = []
    killed = 0
    for run in range(KILLS):
        work = tmp_path / f"run{run}"
        shutil.copytree(old_dir, work)
        at = rng.uniform(0.3, seconds)
        status, _ = remus([*COLLECT, "--record-seconds", NEW_SECONDS, "--out", str(work)], kill_after=at)
        killed += status is None
        for name in sorted(old):
            try:
                ds = load_dataset(work / f"{name}.npz")
            except DatasetError as e:
                problems.append(f"run {run} (killed at {at:.2f} s): {name} no longer loads (finished result lost): {e}")
                continue
            except Exception as e:  # noqa: BLE001 - an undocumented error type is a failure of its own
                problems.append(f"run {run} (killed at {at:.2f} s): {name} raises {type(e).__name__}: {e}")
                continue
            arrays = ds.arrays()
            if not (same_arrays(arrays, old[name]) or same_arrays(arrays, new[name])):
                problems.append(f"run {run} (killed at {at:.2f} s): {name} loads with arrays that are neither old nor new")
        extra = sorted(p.name for p in work.glob("*.npz") if p.stem not in old)
        if extra:
            problems.append(f"run {run}: unexpected datasets {extra}")
    assert killed >= KILLS // 2, f"only {killed} of {KILLS} runs were killed before they finished"
    assert not problems, "\n".join(problems)


# ----------------------------------------------------------------------------- remus reproduce
def unit_folders(out: Path) -> list[Path]:
    return sorted(p.parent for p in (out / "runs").glob("*/*/result.json"))


def finished_units(out: Path) -> dict[str, dict[str, Any]]:
    """{unit folder (relative): {"result": result.json, "files": {name: bytes}}} of every unit that
    finished (no error) and verifies."""
    done = {}
    for folder in unit_folders(out):
        try:
            result = json.loads((folder / "result.json").read_text())
        except (OSError, ValueError):
            continue
        if not isinstance(result, dict) or "error" in result or artefact_problem(folder, result) is not None:
            continue
        files = {name: (folder / name).read_bytes() for name in result["artefacts"]}
        files["result.json"] = (folder / "result.json").read_bytes()
        done[str(folder.relative_to(out))] = {"result": result, "files": files}
    return done


def predictions(model: Any) -> list[np.ndarray]:
    """The model's one-step outputs at fixed in-range inputs (through its stepping protocol)."""
    entry = registry.kind_of(model)
    rng = np.random.default_rng(0)
    if entry.stepping == "recurrent":
        v = rng.uniform(-1, 1, (2, model.init_window, 6))
        h = model.initial_hidden(v)
        y, h2 = model.step_hidden(h, rng.uniform(-1, 1, (2, 3)), v[:, -1])
        outs = [y, h2]
    else:
        X = rng.uniform(-1, 1, (4, model.narx.n_regressors))
        if entry.stepping == "gaussian":
            p = model.predict(X)
            outs = [p["mean"], p["cov_y"]]
        else:
            outs = [model.one_step(X)]
    return [o.detach().numpy() if isinstance(o, torch.Tensor) else np.asarray(o) for o in outs]


def check_study_files(out: Path, ref: Path, ref_predictions: dict[str, list[np.ndarray]],
                      ref_datasets: dict[str, dict[str, np.ndarray]], label: str) -> list[str]:
    """Every dataset and model under ``out`` either fails with the documented error or equals the
    reference's."""
    problems = []
    for npz in sorted((out / "data").glob("*.npz")) if (out / "data").is_dir() else []:
        try:
            arrays = load_dataset(npz).arrays()
        except DatasetError:
            continue
        except Exception as e:  # noqa: BLE001
            problems.append(f"{label}: dataset {npz.name} raises {type(e).__name__}: {e}")
            continue
        if npz.stem not in ref_datasets or not same_arrays(arrays, ref_datasets[npz.stem]):
            problems.append(f"{label}: dataset {npz.name} loads with content unlike the reference")
    for model_dir in sorted((out / "runs").glob("*/*/model")) if (out / "runs").is_dir() else []:
        key = str(model_dir.relative_to(out))
        unit = model_dir.parent.name
        if unit.startswith(".") and unit.endswith(".staging"):  # a unit the kill interrupted, built aside:
            key = str(model_dir.parent.with_name(unit[1:-len(".staging")]).relative_to(out) / "model")  # its unit's
        try:
            model = registry.load(model_dir)
        except ModelFileError:
            continue
        except Exception as e:  # noqa: BLE001
            problems.append(f"{label}: model {key} raises {type(e).__name__}: {e}")
            continue
        try:
            got = predictions(model)
        except Exception as e:  # noqa: BLE001
            problems.append(f"{label}: model {key} loads but cannot predict: {type(e).__name__}: {e}")
            continue
        want = ref_predictions.get(key)
        if want is None or len(got) != len(want) or not all(
                a.shape == b.shape and np.allclose(a, b, rtol=1e-9, atol=1e-12) for a, b in zip(got, want)):
            problems.append(f"{label}: model {key} loads but predicts unlike the reference run's model")
    return problems


def test_sigkill_during_reproduce_then_resume(tmp_path: Path) -> None:
    """Ten runs of the smallest study (alternately ``--resume`` and a plain rerun over the previous
    results) killed at random times, then a ``--resume`` that must complete and agree with an
    uninterrupted reference run."""
    ref = tmp_path / "ref"
    _, seconds = remus([*REPRODUCE, "--out", str(ref)])
    ref_units = finished_units(ref)
    assert len(ref_units) == 5, sorted(ref_units)
    ref_predictions = {str(d.relative_to(ref)): predictions(registry.load(d)) for d in sorted(ref.glob("runs/*/*/model"))}
    ref_datasets = dataset_arrays(ref / "data")
    out = tmp_path / "killed"
    rng = random.Random(1414)
    problems: list[str] = []
    killed = 0
    for run in range(KILLS):
        resume = run % 2 == 0  # the first run starts an empty study; odd runs recompute (overwrite) everything
        before = finished_units(out) if out.exists() else {}
        at = rng.uniform(2.0, seconds)
        args = [*REPRODUCE, "--out", str(out), *(["--resume"] if resume else [])]
        status, _ = remus(args, kill_after=at)
        killed += status is None
        label = f"run {run} ({'--resume' if resume else 'rerun'}, killed at {at:.1f} s)"
        after = finished_units(out)
        for unit, old in before.items():
            if unit not in after:
                problems.append(f"{label}: unit {unit}, finished before the kill, no longer verifies (lost)")
            elif resume and after[unit]["files"] != old["files"]:
                problems.append(f"{label}: unit {unit} was finished and skipped, but its files changed")
        for unit, done in after.items():
            if done["result"].get("fingerprint") != ref_units.get(unit, {}).get("result", {}).get("fingerprint"):
                problems.append(f"{label}: unit {unit} has a fingerprint unlike the reference run's")
        problems += check_study_files(out, ref, ref_predictions, ref_datasets, label)
    assert killed >= KILLS // 2, f"only {killed} of {KILLS} runs were killed before they finished"
    remus([*REPRODUCE, "--out", str(out), "--resume"])
    final = finished_units(out)
    assert set(final) == set(ref_units), f"after the final --resume: {sorted(final)} vs {sorted(ref_units)}"
    problems += check_study_files(out, ref, ref_predictions, ref_datasets, "after the final --resume")
    results = json.loads((out / "results.json").read_text())
    ref_results = json.loads((ref / "results.json").read_text())
    for e, r in zip(results["experiments"], ref_results["experiments"]):
        for m in r["models"]:
            for key in ("rmse", "mae", "sse"):
                if e["models"][m].get(key) != pytest.approx(r["models"][m].get(key), rel=1e-9):
                    problems.append(f"after the final --resume: {m} {key} {e['models'][m].get(key)} "
                                    f"differs from the reference's {r['models'][m].get(key)}")
    assert not problems, "\n".join(problems)
