"""``remus reproduce`` (remus_app.study, remus_app.report) and ``remus bench`` on tiny inputs."""

from __future__ import annotations

import dataclasses
import json
import os
import re

import numpy as np
import pytest

from remus_app import study
from remus_app.paper_results import PAPER, PAPER_AVERAGE, sample_std
from remus_app.study import MODELS, StudyConfig, make_model, run_study

TINY_BUDGET = {
    "mogp": {"restarts": 1, "max_iter": 3, "max_iter_independent": 8},
    "independent_gp": {"restarts": 1, "max_iter_independent": 8},
    "rnn1": {"restarts": 1, "epochs": 3},
    "rnn2": {"restarts": 1, "epochs": 2},
    "gru": {"restarts": 1, "epochs": 3},
}
TINY = StudyConfig(experiments=(4, 8), record_seconds=240.0, sensitivity_seconds=(240.0, 360.0),
                   budget=TINY_BUDGET, quick=True)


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
    real = study._train_and_evaluate
    monkeypatch.setattr(study, "_train_and_evaluate", lambda unit, folder: calls.append(unit.folder) or real(unit, folder))
    again = run_study(TINY, out, resume=True, progress=False, log=lambda s: None)
    assert calls == [str(broken.parent.relative_to(out))]
    for f in files:
        if f != broken:
            assert f.stat().st_mtime_ns == mtimes[f]
    assert again["experiments"][0]["models"] == json.loads(json.dumps(results["experiments"][0]["models"]))


def test_failed_unit_is_recorded_and_others_kept(tmp_path, monkeypatch):
    cfg = dataclasses.replace(TINY, experiments=(4,), models=("mogp", "rnn1"), sensitivity_seconds=(), calibration=())
    real = study._train_and_evaluate

    def flaky(unit, folder):
        if unit.model == "rnn1":
            raise RuntimeError("simulated crash")
        return real(unit, folder)

    monkeypatch.setattr(study, "_train_and_evaluate", flaky)
    results = run_study(cfg, tmp_path, progress=False, log=lambda s: None)
    models = results["experiments"][0]["models"]
    assert models["rnn1"]["error"] == "RuntimeError: simulated crash"
    assert np.isfinite(models["mogp"]["rmse"])
    assert results["average"]["rnn1"]["failed_or_diverged"] == 1 and "rmse" not in results["average"]["rnn1"]
    assert "failed" in (tmp_path / "report.md").read_text()
    # a resumed run retries only the failed unit
    monkeypatch.setattr(study, "_train_and_evaluate", real)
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
        make_model("rnn1", {"lr": 0.1})
    assert make_model("rnn2", {"epochs": 7, "restarts": 1}, seed=3).config.lm.epochs == 7
    assert make_model("independent_gp").config.coupled is False


def test_cli_reproduce_rejects_bad_experiment(capsys):
    from remus_app.cli import main

    with pytest.raises(SystemExit, match="experiments must be in 1..8"):
        main(["reproduce", "--out", "/nonexistent/never", "--experiments", "12"])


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

    scripts = tmp_path / "benchmarks"
    scripts.mkdir()
    (scripts / "bench_env.py").write_text(
        "import json, sys\nprint('warming up', file=sys.stderr)\n"
        "print(json.dumps({'steps_per_second': 123.0, 'quick': '--quick' in sys.argv}))\n")
    (scripts / "bench_mogp.py").write_text("raise SystemExit('boom')\n")
    monkeypatch.setattr(bench, "benchmarks_dir", lambda: scripts)
    doc = bench.run_benchmarks(tmp_path / "out", quick=True, only=["env", "mogp", "rnn"])
    written = json.loads((tmp_path / "out" / "bench.json").read_text())
    assert written["benchmarks"]["env"]["steps_per_second"] == 123.0 and written["benchmarks"]["env"]["quick"]
    assert "exit status 1" in written["benchmarks"]["mogp"]["error"] and "boom" in written["benchmarks"]["mogp"]["stderr"]
    assert "not found" in written["benchmarks"]["rnn"]["error"]
    assert written["machine"]["cpu_count"] == os.cpu_count()
    assert doc["path"] == str(tmp_path / "out" / "bench.json")
    with pytest.raises(SystemExit, match="unknown benchmark"):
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
