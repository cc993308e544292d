"""The planning benchmark runs end to end on tiny data and reports what it documents.

``benchmarks/bench_planning.py`` at full size takes hours; here it runs on three 60 s control
episodes with the grey-box only, on one tuning and two reporting random schedules of one 30 s
leg and the 60 s ``quick`` named schedule, with a small planner (16 candidates x 6 steps x 1
iteration): the JSON printed is the JSON written, every documented key is there, the PID flies
every schedule to the end, the report's medians and gap shares are those of the per-schedule
numbers, the bars are booleans beside the numbers they compare, and the figures and the
episode files exist (and the episodes load back); a resumed run reports the same from the
recorded episodes. Bad input gets one clear error each.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import pytest

pytest.importorskip("torch")

from helpers import load_script  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ARGS = ["--quick", "--episodes", "3", "--record-seconds", "60", "--kinds", "greybox", "--named", "quick",
        "--reporting", "2", "--tuning", "1", "--legs", "1", "--leg-seconds", "30",
        "--candidates", "16", "--horizon", "6", "--iterations", "1"]
CONTROLLERS = {"pid", "mpc-true", "mpc-greybox"}


def test_bench_planning_tiny(tmp_path, capsys) -> None:
    from remus_control.episode import Episode

    out = tmp_path / "planning"
    (out / "episodes").mkdir(parents=True)
    (out / "planning.json").write_text("stale")  # an earlier (here: broken) run's file is overwritten
    assert load_script("benchmarks/bench_planning.py").main(ARGS + ["--out", str(out)]) == 0
    doc = json.loads((out / "planning.json").read_text())
    assert doc == json.loads(capsys.readouterr().out)
    assert {"benchmark", "config", "machine", "data", "models", "schedules", "controllers", "tuning", "report",
            "named", "bars", "files", "wall_seconds"} <= set(doc)
    cfg = doc["config"]
    assert cfg["tuning_seeds"] == [1000] and cfg["reporting_seeds"] == [0, 1]
    assert cfg["fin_step_deg"] == 1.0 and cfg["objective"]["w_heading"] == 3.0
    assert cfg["rate_weight"] == cfg["objective"]["rate_weight"] == 3.0
    splits = {n: s["split"] for n, s in doc["schedules"].items()}
    assert splits == {"random_1000": "tuning", "random_0": "reporting", "random_1": "reporting", "quick": "named"}
    assert doc["models"]["greybox"]["rollout_seconds"] > 0
    controllers = doc["controllers"]
    assert set(controllers) == CONTROLLERS
    for name, entry in controllers.items():
        assert set(entry["schedules"]) == set(splits)
        for m in entry["schedules"].values():
            for key in ("depth_abs_error_m", "depth_p90_error_m", "heading_p90_error_deg", "speed_p90_error_mps",
                        "fin_rate_deg", "fin_effort_deg2", "return", "termination", "fallback_steps"):
                assert key in m, (name, key)
            ep = Episode.from_dict(json.loads(Path(m["episode_file"]).read_text()))
            assert ep.controller == name
    for m in controllers["pid"]["schedules"].values():
        assert m["termination"] == ""
    rep = doc["report"]
    reporting = ["random_0", "random_1"]
    for name in CONTROLLERS:
        values = [controllers[name]["schedules"][n]["depth_abs_error_m"] for n in reporting]
        if None not in values:
            assert rep[name]["depth"]["median"] == pytest.approx(statistics.median(values))
            assert rep[name]["depth"]["worst"] == pytest.approx(max(values))
        assert rep[name]["runs"] == 2
    pid, true = rep["pid"]["depth"]["median"], rep["mpc-true"]["depth"]["median"]
    share = rep["mpc-greybox"]["gap_closed"]["depth"]["of_medians"]
    if share is not None:
        assert share == pytest.approx((pid - rep["mpc-greybox"]["depth"]["median"]) / (pid - true))
    assert rep["pid"]["gap_closed"]["depth"]["of_medians"] in (None, 0.0)
    assert doc["tuning"]["best_kind"] == "greybox"
    bar = doc["bars"]["greybox"]
    for key in ("completes", "below_pid", "gap_half", "fin_rate", "plan_time"):
        passed = bar[key] if isinstance(bar[key], bool) else bar[key]["passed"]
        assert isinstance(passed, bool), key
    assert bar["fin_rate"]["passed"] is (bar["fin_rate"]["median_deg"] <= 1.0)
    assert set(doc["named"]["quick"]) == CONTROLLERS
    assert (out / "planning_quick.png").stat().st_size > 10_000
    assert all(Path(p).exists() for p in doc["files"]["figures"])
    # a resumed run reads the recorded episodes back instead of flying them again
    assert load_script("benchmarks/bench_planning.py").main(ARGS + ["--out", str(out), "--resume"]) == 0
    again = json.loads((out / "planning.json").read_text())
    assert again["controllers"] == doc["controllers"] and again["report"] == doc["report"]


@pytest.mark.parametrize("args, message", [
    (["--named", "nosuch"], "unknown schedule"),
    (["--tuning-seed0", "0", "--reporting-seed0", "0"], "must be disjoint"),
    (["--kinds", "nosuch"], "unknown model kind"),
    (["--fin-step-deg", "-1"], "--fin-step-deg must be >= 0 degrees"),
])
def test_bench_planning_rejects_bad_input(tmp_path, args, message) -> None:
    bench_planning = load_script("benchmarks/bench_planning.py")
    with pytest.raises(SystemExit, match=message):
        bench_planning.main(args + ["--out", str(tmp_path)])
