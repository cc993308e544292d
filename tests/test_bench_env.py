"""The env benchmark's A/B plumbing: one run of a workload, and the summary of interleaved runs."""

from __future__ import annotations

import pytest
from helpers import load_script


@pytest.fixture(scope="module")
def bench_env():
    return load_script("benchmarks/bench_env.py")


@pytest.mark.parametrize("workload", ["single_free", "single_path_following"])
def test_one_run_reports_wall_and_cpu_rates(bench_env, workload):
    run = bench_env.worker(workload, 0.1)
    assert run["wall"] > 0 and run["cpu"] > 0
    assert run["calls"] >= 10  # the first, slow call is not what sets the number of timed calls (thousands on idle cores)


def test_summary_pairs_rounds_and_reports_failures(bench_env):
    runs = {"current": [{"wall": 4.0, "cpu": 8.0}, {"wall": 6.0, "cpu": 6.0}, {"wall": 9.0, "cpu": 9.0}],
            "old": [{"wall": 2.0, "cpu": 2.0}, {"wall": 2.0, "cpu": 3.0}, {"wall": 3.0, "cpu": 3.0}],
            "older": [{"error": "ValueError: unknown task 'path_following'"}] * 3}
    out = bench_env._summary(runs, ["old", "older"])
    assert out["current"] == {"wall_median": 6.0, "cpu_median": 8.0, "wall_best": 9.0, "cpu_best": 9.0}
    # medians of the per-round ratios (2, 3, 3 and 4, 2, 3), and the ratios of the best runs
    assert out["current_over_old"] == {"wall": 3.0, "cpu": 3.0, "wall_best": 3.0, "cpu_best": 3.0}
    assert out["older"] == {"error": "ValueError: unknown task 'path_following'"}
    assert "current_over_older" not in out


def test_peer_is_reported_when_missing(bench_env):
    reason = bench_env.peer_available()
    assert reason is None or "not importable" in reason
