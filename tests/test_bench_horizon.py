"""The held-out manoeuvre benchmark runs end to end on tiny data and reports what it says.

``benchmarks/bench_horizon.py`` at full size takes about 20 minutes; here it runs on five
60 s control episodes with the grey-box only: the JSON has every documented number, the true
physics scores zero (the benchmark's own check: same integrator, same commands, same starts),
the nominal ±30 % physics does not, the identified grey-box beats it, and the figures exist.
"""

from __future__ import annotations

import json

import pytest
from helpers import load_script

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_bench_horizon_tiny(tmp_path, capsys) -> None:
    bench_horizon = load_script("benchmarks/bench_horizon.py")
    out = tmp_path / "horizon"
    assert bench_horizon.main(["--quick", "--episodes", "5", "--record-seconds", "60", "--kinds", "greybox",
                               "--horizon", "8", "--out", str(out)]) == 0
    doc = json.loads((out / "horizon.json").read_text())
    assert doc == json.loads(capsys.readouterr().out)
    assert doc["horizon_steps"] == 8 and doc["training_samples"] == 4 * 120
    assert set(doc["test_records"]) == {"zigzag_10_10", "zigzag_20_20", "turning_circle", "depth_steps", "speed_steps"}
    models = doc["models"]
    assert set(models) == {"true_physics", "nominal_physics", "greybox"}
    truth, nominal, grey = (models[k]["pooled"] for k in ("true_physics", "nominal_physics", "greybox"))
    assert truth["velocity_rmse"] < 1e-9 and truth["heading_error_p90_deg"] < 1e-6
    assert nominal["velocity_rmse"] > 0.05
    assert grey["velocity_rmse"] < 0.5 * nominal["velocity_rmse"]
    assert grey["heading_error_median_deg"] < nominal["heading_error_median_deg"]
    for key in ("coverage_raw", "coverage_calibrated"):
        assert len(grey[key]) == 6 and all(0.0 <= c <= 1.0 for c in grey[key])
    assert models["greybox"]["train_seconds"] > 0 and models["greybox"]["rollout_256x24_seconds"] > 0
    assert len(models["greybox"]["calibration_factor_at_horizon"]) == 6
    assert (out / "horizon.png").stat().st_size > 10_000 and (out / "horizon_greybox.png").is_file()


def test_horizon_sensitivity_measures_the_open_loop_amplification(tmp_path, capsys) -> None:
    """studies/horizon_sensitivity.py: the sway-yaw mode at cruise is unstable at about +1/s
    (the thesis' vehicle is directionally unstable), so a start state off by a
    thousandth of the sensor noise already misses the 8 deg heading bar on the straight runs, and so
    does a model with every coefficient off by 0.1 %; on the zigzags both stay far inside it."""
    horizon_sensitivity = load_script("studies/horizon_sensitivity.py")
    out = tmp_path / "hs"
    assert horizon_sensitivity.main(["--noise-scales", "0.001", "--coefficient-errors", "0.001",
                                     "--out", str(out)]) == 0
    doc = json.loads((out / "horizon_sensitivity.json").read_text())
    assert doc == json.loads(capsys.readouterr().out)
    g = doc["growth"]
    assert 0.9 < max(g["sway_yaw_eigenvalues"]) < 1.1 and min(g["sway_yaw_eigenvalues"]) < 0
    assert g["amplification_over_horizon"] > 1e4
    assert doc["sensor_sigma"]["r"] == 0.001 and doc["sensor_sigma"]["x"] == 0.0
    truth = doc["true_physics"]["pooled"]
    assert truth["heading_error_p90_deg"] < 1e-6 and all(truth["meets_bars"].values())
    for case in (doc["start_noise"]["0.001"], doc["coefficient_error"]["0.001"]):
        per = case["manoeuvres"]
        assert per["depth_steps"]["heading_error_p90_deg"] > 8.0 and per["speed_steps"]["heading_error_p90_deg"] > 8.0
        assert per["zigzag_10_10"]["heading_error_p90_deg"] < 1.0
        assert not case["pooled"]["meets_bars"]["heading_error_p90_deg"]
