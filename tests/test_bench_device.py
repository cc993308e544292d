"""The device benchmark runs end to end on a tiny setting and reports what it documents.

``benchmarks/bench_device.py`` at paper size takes minutes per device; here it trains an exact
MOGP on a 150 s record (47 NARX rows) with a few optimiser iterations and rolls out 8
candidates x 3 steps, twice: the JSON printed is the JSON written, every device this machine
has has its timings (medians of the repeats), the others say ``"not available"``.
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from helpers import load_script  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ARGS = ["--record-seconds", "150", "--candidates", "8", "--horizon", "3", "--max-iter", "2",
        "--max-iter-independent", "3", "--rollout-repeats", "3", "--threads", "1"]


def _run(argv: list[str]) -> dict:
    return load_script("benchmarks/bench_device.py").main(argv)


def test_bench_device_tiny(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "device.json"
    result = _run(ARGS + ["--out", str(out)])
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text()) == json.loads(json.dumps(result))
    assert result["benchmark"] == "device"
    assert result["settings"]["candidates"] == 8 and result["settings"]["horizon"] == 3
    devices = result["devices"]
    assert set(devices) == {"cpu", "cuda"}
    if not torch.cuda.is_available():
        assert devices["cuda"] == "not available" and "speedup_cuda_over_cpu" not in result
    cpu = devices["cpu"]
    train, roll = cpu["train"], cpu["rollout"]
    assert len(train["seconds"]) == 1 and train["seconds_median"] == train["seconds"][0] > 0
    assert train["rows"] == 47 and train["stacked_targets"] == 47 * 6  # 100 samples, first half, 3 lags
    assert train["evaluations"] > 0 and math.isfinite(train["nll"])
    assert len(roll["seconds"]) == 3 and roll["seconds_median"] == statistics.median(roll["seconds"]) > 0
    assert roll["candidate_steps_per_second"] == pytest.approx(8 * 3 / roll["seconds_median"])
    assert 0.0 <= roll["alive_fraction_at_end"] <= 1.0


def test_bench_device_rejects_bad_settings(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        _run(ARGS + ["--candidates", "0"])
    assert e.value.code == 2
    assert "--candidates must be >= 1" in capsys.readouterr().err
