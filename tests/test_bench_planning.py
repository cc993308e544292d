"""The planning benchmark runs end to end on tiny data and reports what it documents.

``benchmarks/bench_planning.py`` at full size takes hours; here it runs on three 60 s control
episodes with the grey-box only, on the 60 s ``quick`` schedule (a 5 m dive and a 30 deg turn),
with a small planner (32 candidates x 8 steps x 1 iteration): the JSON printed is the JSON
written, every documented key is there, the PID and the true-model MPC fly the schedule to the
end and reach the set-points (the measured final quarters: PID 0.13 m / 0.9 deg, mpc-true
0.14 m / 0.5 deg), the bars are booleans beside the numbers they compare, and the figure and the
episode files exist (and the episodes load back). Stale files of an earlier run in the output
folder are replaced.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

from helpers import load_script  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ARGS = ["--quick", "--episodes", "3", "--record-seconds", "60", "--kinds", "greybox", "--schedules", "quick",
        "--candidates", "32", "--horizon", "8", "--iterations", "1"]
CONTROLLERS = {"pid", "mpc-true", "mpc-greybox"}


def _run(out: Path) -> int:
    return load_script("benchmarks/bench_planning.py").main(ARGS + ["--out", str(out)])


def test_bench_planning_tiny(tmp_path, capsys) -> None:
    from remus_control.episode import Episode

    out = tmp_path / "planning"
    (out / "episodes").mkdir(parents=True)
    for stale in (out / "planning.json", out / "episodes" / "pid_quick.json", out / "planning_quick.png"):
        stale.write_text("stale")  # an earlier (here: broken) run's files are overwritten
    assert _run(out) == 0
    printed = capsys.readouterr().out
    doc = json.loads((out / "planning.json").read_text())
    assert doc == json.loads(printed)
    assert {"benchmark", "quick", "config", "machine", "data", "models", "schedules", "controllers", "bars", "files",
            "wall_seconds"} <= set(doc)
    assert doc["benchmark"] == "planning" and doc["quick"] is True
    cfg = doc["config"]
    assert (cfg["candidates"], cfg["horizon"], cfg["iterations"], cfg["planner"]) == (32, 8, 1, "cem")
    assert cfg["kinds"] == ["greybox"] and cfg["schedules"] == ["quick"]
    # data: 3 x 120 samples, a third of each record held out for the calibration (20 % is under 40)
    data = doc["data"]
    assert data["training_samples"] + data["calibration_samples"] == 3 * 120
    assert data["calibration_samples"] >= 3 * 40 and data["training_samples"] > 0
    assert data["vehicle_minutes"] == pytest.approx(3.0)
    grey = doc["models"]["greybox"]
    assert grey["train_seconds"] > 0 and grey["rollout_seconds_256"] > 0
    assert grey["iterations"] == 1 and isinstance(grey["fast"], bool)

    controllers = doc["controllers"]
    assert set(controllers) == CONTROLLERS
    for name, entry in controllers.items():
        m = entry["schedules"]["quick"]
        assert m["controller"] == name and m["schedule"] == "quick"
        for key in ("return", "depth_abs_error_m", "heading_abs_error_deg", "plan_seconds_median", "wall_seconds",
                    "segments", "termination"):
            assert key in m, (name, key)
        assert entry["summary"]["runs"] == 1 and entry["summary"]["return"] == pytest.approx(m["return"])
        assert entry["plan_seconds_median"] > 0
        assert Path(m["episode_file"]) == out / "episodes" / f"{name}_quick.json"
        ep = Episode.from_dict(json.loads(Path(m["episode_file"]).read_text()))
        assert ep.controller == name and ep.schedule == "quick"
        assert float(np.sum(ep.rewards)) == pytest.approx(m["return"])
    for name in ("pid", "mpc-true"):
        m = controllers[name]["schedules"]["quick"]
        assert m["termination"] == "" and m["steps"] == 120
        # from 5 m and 30 deg off: on the set-points over the last quarter (measured 0.13-0.14 m, 0.5-0.9 deg)
        assert m["last_quarter_depth_abs_error_m"] < 0.5 and m["last_quarter_heading_abs_error_deg"] < 2.0
        assert m["return"] > 100.0  # of at most 120 (one per step)
    true = controllers["mpc-true"]["schedules"]["quick"]
    assert true["depth_abs_error_m"] < 1.0 and true["heading_abs_error_deg"] < 2.0
    # the planner is the slow part: an MPC plans in far more time per step than the PID computes
    assert controllers["mpc-true"]["plan_seconds_median"] > 5 * controllers["pid"]["plan_seconds_median"]

    bars = doc["bars"]
    beats = bars["true_mpc_beats_pid"]
    assert isinstance(beats["passed"], bool)
    for channel, key in (("depth", "depth_abs_error_m"), ("heading", "heading_abs_error_deg")):
        row = beats["schedules"]["quick"][channel]
        assert row["mpc-true"] == true[key] and row["pid"] == controllers["pid"]["schedules"]["quick"][key]
        assert row["passed"] is (row["mpc-true"] < row["pid"])
    assert beats["passed"] is beats["schedules"]["quick"]["passed"]
    sur = bars["surrogates"]["greybox"]["schedules"]["quick"]
    for key in ("return_within_10pct", "depth_ok", "heading_ok", "passed"):
        assert isinstance(sur[key], bool), key
    assert sur["true_return"] == true["return"]
    assert sur["return_within_10pct"] is (abs(sur["return"] - sur["true_return"]) <= 0.1 * abs(sur["true_return"]))
    assert sur["depth_ok"] is (sur["depth_abs_error_m"] <= 0.3)
    assert sur["heading_ok"] is (sur["heading_abs_error_deg"] <= 3.0)
    plan = bars["plan_time"]
    assert plan["limit_seconds"] == 0.1 and set(plan["median_seconds"]) == CONTROLLERS
    assert plan["within_limit"]["greybox"] is (plan["median_seconds"]["mpc-greybox"] <= 0.1)
    assert bars["best_kind"] == "greybox" and isinstance(bars["passed"], bool)

    assert (out / "planning_quick.png").stat().st_size > 10_000
    assert doc["files"]["figures"] == [str(out / "planning_quick.png")]
    assert {Path(p).name for p in doc["files"]["episodes"]} == {f"{c}_quick.json" for c in CONTROLLERS}


def test_bench_planning_rejects_unknown_schedule(tmp_path) -> None:
    bench_planning = load_script("benchmarks/bench_planning.py")
    with pytest.raises(SystemExit, match="unknown schedule"):
        bench_planning.main(["--schedules", "nosuch", "--out", str(tmp_path)])
