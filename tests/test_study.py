"""``remus reproduce`` (remus_app.study, remus_app.report) and ``remus bench`` on tiny inputs."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import TINY, TINY_BUDGET

from remus_app import study, units
from remus_app.paper_results import PAPER, PAPER_AVERAGE, sample_std
from remus_app.study import MODELS, StudyConfig, run_study
from surrogates import registry


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    results = run_study(TINY, out, progress=False, log=lambda s: None)
    return out, results


def test_results_schema_and_averages(tiny_study):
    out, results = tiny_study
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk == json.loads(json.dumps(results))
    assert on_disk["schema"] == 1
    assert [e["id"] for e in on_disk["experiments"]] == [4, 8]
    for e in on_disk["experiments"]:
        assert set(e["models"]) == set(MODELS)
        for m, r in e["models"].items():
            assert "error" not in r, (m, r)
            for key in ("rmse", "mae", "sse", "train_seconds"):
                assert np.isfinite(r[key]) and r[key] >= 0
            assert set(r["physical"]) >= {"rmse", "mae", "sse"}
            assert ("nlpd" in r and "coverage_2sigma" in r) == (m in ("mogp", "independent_gp"))
    for m in MODELS:
        for key in ("rmse", "mae", "sse"):
            vals = [e["models"][m][key] for e in on_disk["experiments"]]
            assert on_disk["average"][m][key] == pytest.approx(np.mean(vals), rel=1e-12)
            assert on_disk["average"][m]["std"][key] == pytest.approx(np.std(vals, ddof=1), rel=1e-12)
            phys = [e["models"][m]["physical"][key] for e in on_disk["experiments"]]
            assert on_disk["average"][m]["physical"][key] == pytest.approx(np.mean(phys), rel=1e-12)
    assert [s["record_seconds"] for s in on_disk["sensitivity"]] == [240.0, 360.0]
    for s in on_disk["sensitivity"]:
        assert set(s["models"]) == {"mogp", "rnn1", "rnn2"}
    cfg = on_disk["config"]
    assert cfg["package_version"] and cfg["seeds"] == [0] and "protocol" in cfg and cfg["budget"] == TINY_BUDGET


def test_metrics_are_those_of_remus_evaluate(tiny_study):
    """The study's numbers are evaluate(simulate(model)) of the saved model (one code path)."""
    from remus_env.dataset import load_dataset
    from surrogates.metrics import evaluate
    from surrogates.registry import load
    from surrogates.simulate import simulate

    out, results = tiny_study
    e = results["experiments"][0]
    for m in ("mogp", "rnn1"):
        folder = out / results["config"]["units"][f"{e['dataset']}/{m}/seed0"]
        model = load(folder / "model")
        ds = load_dataset(out / "data" / f"{e['dataset']}.npz")
        metrics = evaluate(simulate(model, ds, "naive"), "all")["metrics"]
        for key in ("rmse", "mae", "sse"):
            assert e["models"][m][key] == pytest.approx(metrics[key], rel=1e-9)


def test_report_numbers_come_from_results(tiny_study):
    out, results = tiny_study
    text = (out / "report.md").read_text()
    from remus_app.report import _fmt

    for e in results["experiments"]:
        row = next(line for line in text.splitlines() if line.startswith(f"| {e['id']} | {e['name']} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[2:7] == [_fmt(e["models"][m]["rmse"]) for m in MODELS]  # first table is RMSE
        assert cells[7] == _fmt(PAPER["rmse"]["mogp"][e["id"] - 1])
    assert "Does this run confirm the paper?" in text and "quick study" in text
    for rel in re.findall(r"\]\((figures/[^)]+)\)", text):
        assert (out / rel).stat().st_size > 10_000
    for e in results["experiments"]:
        for m in ("mogp", "independent_gp"):
            folder = out / results["config"]["units"][f"{e['dataset']}/{m}/seed0"]
            assert (folder / "one_step.png").exists() and (folder / "freerun_naive.png").exists()
    # experiment 4 is in the calibration list: Taylor-propagated band for the GPs
    assert "taylor" in results["experiments"][0]["models"]["mogp"]
    assert "| 4 | MOGP |" in text


def test_shared_units_run_once(tiny_study):
    """The 240 s sensitivity record is experiment 4's record: its RNNs are shared, not rerun."""
    out, results = tiny_study
    units = results["config"]["units"]
    exp4 = results["experiments"][0]["dataset"]
    assert units["sensitivity_240s/rnn1/seed0"] == units[f"{exp4}/rnn1/seed0"]
    assert results["sensitivity"][0]["models"]["rnn1"]["rmse"] == results["experiments"][0]["models"]["rnn1"]["rmse"]


def test_resume_skips_finished_and_redoes_broken(tiny_study, monkeypatch):
    out, results = tiny_study
    files = sorted(out.glob("runs/*/*/result.json"))
    mtimes = {f: f.stat().st_mtime_ns for f in files}
    broken = out / results["config"]["units"][f"{results['experiments'][1]['dataset']}/rnn2/seed0"] / "result.json"
    broken.write_text(broken.read_text()[:50])  # truncated by a crash
    calls = []
    real = units._train_and_evaluate
    monkeypatch.setattr(units, "_train_and_evaluate", lambda unit, folder: calls.append(unit.folder) or real(unit, folder))
    again = run_study(TINY, out, resume=True, progress=False, log=lambda s: None)
    assert calls == [str(broken.parent.relative_to(out))]
    for f in files:
        if f != broken:
            assert f.stat().st_mtime_ns == mtimes[f]
    assert again["experiments"][0]["models"] == json.loads(json.dumps(results["experiments"][0]["models"]))


def _strict_json(text):
    """json.loads that refuses NaN and Infinity, like strict parsers do."""
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def _folder(out, results, experiment, model):
    return out / results["config"]["units"][f"{results['experiments'][experiment]['dataset']}/{model}/seed0"]


def test_results_are_strict_json_and_units_record_artefact_checksums(tiny_study):
    out, results = tiny_study
    _strict_json((out / "results.json").read_text())
    files = sorted(out.glob("runs/*/*/result.json"))
    assert files
    for f in files:
        r = _strict_json(f.read_text())
        artefacts = r["artefacts"]
        assert {"model/model.json", "model/tensors.pt", "freerun.npz", "freerun_naive.png"} <= set(artefacts)
        assert ("one_step.png" in artefacts) == (r["model"] in ("mogp", "independent_gp"))
        for name, sha in artefacts.items():
            assert units.sha256_file(f.parent / name) == sha
        assert units.artefact_problem(f.parent, r) is None
        assert r["threads"] == (os.cpu_count() or 1)  # what the fingerprint holds: cores / 1 job


@pytest.mark.parametrize("damage", ["delete tensors.pt", "corrupt freerun.npz", "edit a metric in result.json"])
def test_resume_reruns_a_unit_whose_artefact_is_missing_or_changed(tiny_study, monkeypatch, damage):
    out, results = tiny_study
    folder = _folder(out, results, 1, "rnn1")
    rel = str(folder.relative_to(out))
    if damage == "edit a metric in result.json":
        doc = json.loads((folder / "result.json").read_text())
        metrics = doc["naive"]["all"]["metrics"]
        key = "rmse"
        metrics[key] = metrics[key] * 0.5 + 1e-3  # a better-looking number, every artefact intact
        (folder / "result.json").write_text(json.dumps(doc))
        assert units.artefact_problem(folder, doc) is None
        why = "result.json has been edited"
    elif damage == "delete tensors.pt":
        (folder / "model" / "tensors.pt").unlink()
        why = "model/tensors.pt is missing"
    else:
        (folder / "freerun.npz").write_bytes(b"PK\x03\x04 not a zip file")
        why = "freerun.npz has changed"
    calls, logs = [], []
    real = units._train_and_evaluate
    monkeypatch.setattr(units, "_train_and_evaluate", lambda unit, f: calls.append(unit.folder) or real(unit, f))
    again = run_study(TINY, out, resume=True, progress=False, log=logs.append)
    assert calls == [rel]
    reruns = [line for line in logs if "rerunning" in line]
    assert len(reruns) == 1 and reruns[0].startswith(f"remus reproduce: rerunning {rel}: {why}"), logs
    assert units.artefact_problem(folder, json.loads((folder / "result.json").read_text())) is None
    entry = again["experiments"][1]["models"]["rnn1"]
    assert "error" not in entry and np.isfinite(entry["rmse"])
    assert _strict_json((out / "results.json").read_text()) == json.loads(json.dumps(again))
    from remus_app.report import _fmt

    row = next(line for line in (out / "report.md").read_text().splitlines()
               if line.startswith(f"| {again['experiments'][1]['id']} | "))
    assert _fmt(entry["rmse"]) in row  # report.md and results.json from the same, complete read


def test_results_mark_a_unit_whose_artefact_changed(tiny_study):
    """collect_results checks the artefacts too: a changed file is a failed entry, never a stale number."""
    out, results = tiny_study
    paths = {name: out / "data" / f"{name}.npz" for name in {e["dataset"] for e in results["experiments"]}
             | {s["dataset"] for s in results["sensitivity"]}}
    plan = study.plan_units(TINY, paths, threads=os.cpu_count() or 1)
    npz = _folder(out, results, 1, "rnn2") / "freerun.npz"
    original = npz.read_bytes()
    try:
        npz.write_bytes(original[:100])
        doc = study.collect_results(TINY, out, plan)
        error = doc["experiments"][1]["models"]["rnn2"]["error"]
        assert "freerun.npz has changed" in error and "rerun with --resume" in error
        assert "error" not in doc["experiments"][0]["models"]["rnn2"]
    finally:
        npz.write_bytes(original)
    assert "error" not in study.collect_results(TINY, out, plan)["experiments"][1]["models"]["rnn2"]


def test_unreadable_figure_input_writes_neither_results_nor_report(tiny_study, monkeypatch):
    """A freerun.npz damaged after its unit was checked: one clean error, and results.json and
    report.md are left as they were (they are written together, after every read)."""
    from remus_app.report import ArtefactError
    from remus_app.requires import UsageError

    out, results = tiny_study
    npz = _folder(out, results, 0, "mogp") / "freerun.npz"
    original = npz.read_bytes()
    before = {name: (out / name).read_bytes() for name in ("results.json", "report.md")}
    monkeypatch.setattr(study, "unit_problem", lambda out, unit: None)  # checked before the damage
    try:
        npz.write_bytes(original[: len(original) // 2])
        with pytest.raises(ArtefactError, match=r"cannot read .*freerun\.npz .*rerun with --resume"):
            run_study(TINY, out, resume=True, progress=False, log=lambda s: None)
    finally:
        npz.write_bytes(original)
    assert {name: (out / name).read_bytes() for name in before} == before
    assert issubclass(ArtefactError, UsageError)  # the CLI prints it as one line, exit 2


class _Stop(Exception):
    pass


def test_fingerprint_follows_threads(tmp_path, monkeypatch):
    """MOGP results differ between 1 and 2 torch threads: the thread count per job is part of
    every unit's fingerprint, and run_study plans with the count its jobs get."""
    cfg = dataclasses.replace(TINY, experiments=(4,), sensitivity_seconds=())
    paths = study.collect_datasets(cfg, tmp_path / "data", progress=False)
    one = {u.folder: u for u in study.plan_units(cfg, paths, threads=1).units}
    two = {u.folder: u for u in study.plan_units(cfg, paths, threads=2).units}
    assert one.keys() == two.keys() and all(one[k].fingerprint != two[k].fingerprint for k in one)
    assert {u.threads for u in two.values()} == {2}
    seen = []

    def stop(config, paths, threads=1):
        seen.append(threads)
        raise _Stop

    monkeypatch.setattr(study, "plan_units", stop)
    for kwargs in ({"jobs": 2}, {"jobs": 2, "threads": 3}, {}):
        with pytest.raises(_Stop):
            run_study(cfg, tmp_path, progress=False, log=lambda s: None, **kwargs)
    cores = os.cpu_count() or 1
    assert seen == [max(1, cores // 2), 3, cores]


def test_failed_unit_is_recorded_and_others_kept(tmp_path, monkeypatch):
    cfg = dataclasses.replace(TINY, experiments=(4,), models=("mogp", "rnn1"), sensitivity_seconds=(), calibration=())
    real = units._train_and_evaluate

    def flaky(unit, folder):
        if unit.model == "rnn1":
            raise RuntimeError("simulated crash")
        return real(unit, folder)

    monkeypatch.setattr(units, "_train_and_evaluate", flaky)
    results = run_study(cfg, tmp_path, progress=False, log=lambda s: None)
    models = results["experiments"][0]["models"]
    assert models["rnn1"]["error"] == "RuntimeError: simulated crash"
    assert np.isfinite(models["mogp"]["rmse"])
    assert results["average"]["rnn1"]["failed_or_diverged"] == 1 and "rmse" not in results["average"]["rnn1"]
    assert "failed" in (tmp_path / "report.md").read_text()
    # a resumed run retries only the failed unit
    monkeypatch.setattr(units, "_train_and_evaluate", real)
    mogp_result = next(tmp_path.glob("runs/*/mogp_seed0/result.json"))
    before = mogp_result.stat().st_mtime_ns
    results = run_study(cfg, tmp_path, resume=True, progress=False, log=lambda s: None)
    assert "error" not in results["experiments"][0]["models"]["rnn1"]
    assert mogp_result.stat().st_mtime_ns == before


def test_fingerprint_follows_settings(tmp_path):
    cfg = dataclasses.replace(TINY, experiments=(4,), sensitivity_seconds=())
    paths = study.collect_datasets(cfg, tmp_path / "data", progress=False)
    a = study.plan_units(cfg, paths).units
    b = study.plan_units(dataclasses.replace(cfg, budget={**TINY_BUDGET, "rnn1": {"restarts": 2}}), paths).units
    c = study.plan_units(dataclasses.replace(cfg, seeds=(0, 1)), paths).units
    fa = {u.model: u.fingerprint for u in a}
    fb = {u.model: u.fingerprint for u in b}
    assert fa["rnn1"] != fb["rnn1"] and fa["mogp"] == fb["mogp"]
    networks = [u for u in a if u.model not in ("mogp", "independent_gp")]
    assert len(c) == len(a) + len(networks)  # a second seed for the networks only


def test_bad_config_and_budget():
    with pytest.raises(ValueError, match="experiments must be in 1..8"):
        StudyConfig(experiments=(9,))
    with pytest.raises(ValueError, match="unknown model"):
        StudyConfig(models=("svm",))
    with pytest.raises(ValueError, match="too little data"):
        StudyConfig(record_seconds=60.0)
    with pytest.raises(ValueError, match="rnn1: unknown settings \\[.lr.\\]"):
        registry.make("rnn1", settings={"lr": 0.1})
    assert registry.make("rnn2", seed=3, settings={"epochs": 7, "restarts": 1}).config.lm.epochs == 7
    assert registry.make("independent_gp").config.coupled is False


def test_cli_reproduce_rejects_bad_experiment(capsys):
    from remus_app.cli import main

    assert main(["reproduce", "--out", "/nonexistent/never", "--experiments", "12"]) == 2
    assert capsys.readouterr().err == "remus reproduce: argument --experiments: experiments are 1..8, got '12'\n"
    assert not os.path.exists("/nonexistent/never")


def test_paper_tables_copied_consistently():
    """The copied tables reproduce the paper's own printed averages and the reference's
    derived sample standard deviations (a check of the transcription)."""
    for metric, models in PAPER.items():
        for model, values in models.items():
            assert len(values) == 8
            assert np.mean(values) == pytest.approx(PAPER_AVERAGE[metric][model], rel=0.02)
    assert sample_std("rmse", "mogp") == pytest.approx(6.1e-3, rel=0.02)
    assert sample_std("sse", "rnn2") == pytest.approx(3.01, rel=0.02)


def test_bench_collects_json_and_errors(tmp_path, monkeypatch):
    from remus_app import bench
    from remus_app.requires import UsageError

    scripts = tmp_path / "benchmarks"
    scripts.mkdir()
    (scripts / "bench_env.py").write_text(
        "import json, sys\nprint('warming up', file=sys.stderr)\n"
        "print(json.dumps({'steps_per_second': 123.0, 'quick': '--quick' in sys.argv, 'ratio': float('nan')}))\n")
    (scripts / "bench_mogp.py").write_text("raise SystemExit('boom')\n")
    monkeypatch.setattr(bench, "benchmarks_dir", lambda: scripts)
    doc = bench.run_benchmarks(tmp_path / "out", quick=True, only=["env", "mogp", "rnn"])
    written = _strict_json((tmp_path / "out" / "bench.json").read_text())
    assert written["benchmarks"]["env"]["steps_per_second"] == 123.0 and written["benchmarks"]["env"]["quick"]
    assert written["benchmarks"]["env"]["ratio"] is None  # a benchmark's NaN is null: strict JSON
    assert "exit status 1" in written["benchmarks"]["mogp"]["error"] and "boom" in written["benchmarks"]["mogp"]["stderr"]
    assert "not found" in written["benchmarks"]["rnn"]["error"]
    assert written["machine"]["cpu_count"] == os.cpu_count()
    assert doc["path"] == str(tmp_path / "out" / "bench.json")
    with pytest.raises(UsageError, match="unknown benchmark"):
        bench.run_benchmarks(tmp_path / "out", only=["nope"])


def test_network_seeds_are_averaged_and_gps_fitted_once(tmp_path):
    cfg = dataclasses.replace(TINY, experiments=(4, 8), models=("mogp", "rnn1"), sensitivity_seconds=(), calibration=(),
                              seeds=(0, 1))
    results = run_study(cfg, tmp_path, progress=False, log=lambda s: None)
    assert sorted(p.parent.name for p in tmp_path.glob("runs/exp4*/*/result.json")) == \
        ["mogp_seed0", "rnn1_seed0", "rnn1_seed1"]
    for e in results["experiments"]:
        r = e["models"]["rnn1"]
        assert r["seeds"] == [0, 1] and len(r["per_seed"]["rmse"]) == 2
        assert r["rmse"] == pytest.approx(np.mean(r["per_seed"]["rmse"]), rel=1e-12)
        assert r["seed_std"]["rmse"] == pytest.approx(np.std(r["per_seed"]["rmse"], ddof=1), rel=1e-12)
        folder = tmp_path / "runs" / e["dataset"]
        phys = [json.loads((folder / f"rnn1_seed{s}" / "result.json").read_text())
                ["naive"]["all"]["physical"]["metrics"]["mae"] for s in (0, 1)]
        assert r["physical"]["mae"] == pytest.approx(np.mean(phys), rel=1e-12)
        assert e["models"]["mogp"]["seeds"] == [0]
    avg = results["average"]["rnn1"]
    by_seed = [np.mean([e["models"]["rnn1"]["per_seed"]["rmse"][s] for e in results["experiments"]]) for s in (0, 1)]
    assert avg["per_seed"]["rmse"] == pytest.approx(by_seed, rel=1e-12)
    assert avg["seed_std"]["rmse"] == pytest.approx(np.std(by_seed, ddof=1), rel=1e-12)
    assert "(2 seeds)" in (tmp_path / "report.md").read_text()


def test_rerun_swap_interrupted_at_any_rename_keeps_the_previous_unit(tmp_path: Path, monkeypatch) -> None:
    # guards the loss of a finished unit by a plain rerun killed mid-way: the new folder is built
    # aside and swapped in whole; a crash between the swap's renames is undone by the next start
    from remus_app import units

    folder = tmp_path / "runs" / "ds" / "mogp_seed0"
    real = os.rename
    for crash_at in (1, 2):
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        (folder / "result.json").write_text('{"old": true}')
        staging = units._staging(folder)
        staging.mkdir()
        (staging / "result.json").write_text('{"new": true}')
        calls = {"n": 0}

        def rename(src, dst, _n=crash_at, _calls=calls):
            _calls["n"] += 1
            if _calls["n"] == _n:
                raise OSError("simulated crash")
            real(src, dst)

        monkeypatch.setattr(units.os, "rename", rename)
        with pytest.raises(OSError, match="simulated crash"):
            units._swap_in(staging, folder)
        monkeypatch.setattr(units.os, "rename", real)
        units.recover_unit_folder(folder)
        assert json.loads((folder / "result.json").read_text()) == {"old": True}, crash_at
        assert sorted(p.name for p in folder.parent.iterdir()) == ["mogp_seed0"], crash_at
    staging = units._staging(folder)
    staging.mkdir()
    (staging / "result.json").write_text('{"new": true}')
    units._swap_in(staging, folder)
    assert json.loads((folder / "result.json").read_text()) == {"new": True}
    assert sorted(p.name for p in folder.parent.iterdir()) == ["mogp_seed0"]
