"""Long studies (``make test-slow`` = ``pytest -m slow``): the full-length benchmarks' correctness
parts and the quick study end to end. Each takes minutes; none is in the default run."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import load_script

pytestmark = pytest.mark.slow


def test_integration_matches_solve_ivp_over_the_60_s_manoeuvre() -> None:
    """RK4 at the default 0.02 s step against DOP853 (rtol 1e-10) over bench_env's 60 s
    rudder-and-stern-plane manoeuvre: the README's <= 1e-4 bar, on every velocity."""
    result = load_script("benchmarks/bench_env.py").accuracy(60.0)
    assert set(result["relative_error"]) == {"u", "v", "w", "p", "q", "r"}
    assert result["max_relative_error"] <= 1e-4, result["relative_error"]


def test_all_eight_paper_experiments_stay_in_the_physical_envelope(tmp_path: Path) -> None:
    """``remus collect --experiment all`` at full length: 8 records of 1334 samples that load,
    with every channel inside the documented envelope (the README's table: worst use 72 %)."""
    from remus_env.collect import envelope_usage
    from remus_env.dataset import load_dataset

    proc = subprocess.run([sys.executable, "-m", "remus_app", "collect", "--experiment", "all", "--out",
                           str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    files = sorted(tmp_path.glob("exp*.npz"))
    assert len(files) == 8
    for f in files:
        ds = load_dataset(f)
        assert len(ds) == 1334 and ds.sample_time == 1.5
        usage = envelope_usage(ds)
        assert max(usage.values()) < 1.0, (f.name, usage)


def test_quick_study_end_to_end(tmp_path: Path) -> None:
    """``remus reproduce --quick`` (what ``make demo`` runs): every unit finishes, the MOGP beats
    a constant predictor by far, the report and figures exist, and ``--resume`` redoes nothing."""
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "remus_app", "reproduce", "--quick", "--quiet", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    results = json.loads((out / "results.json").read_text())
    assert results["schema"] == 1 and [e["id"] for e in results["experiments"]] == [4, 8]
    for e in results["experiments"]:
        for name, r in e["models"].items():
            assert not r.get("error"), (e["id"], name, r)
            assert math.isfinite(r["rmse"]), (e["id"], name)
        # scaled units: each velocity's training range is [-1, 1]; a useful model is far below 0.1
        assert e["models"]["mogp"]["rmse"] < 0.1
        assert 0.0 <= e["models"]["mogp"]["coverage_2sigma"] <= 1.0
    assert [s["record_seconds"] for s in results["sensitivity"]] == [400.0, 700.0, 1000.0]
    assert (out / "report.md").read_text().count("|") > 50
    assert list((out / "figures").glob("*.png"))
    before = {p: p.stat().st_mtime_ns for p in out.rglob("result.json")}
    proc = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert {p: p.stat().st_mtime_ns for p in out.rglob("result.json")} == before
    again = json.loads((out / "results.json").read_text())
    np.testing.assert_equal(again["experiments"], results["experiments"])
