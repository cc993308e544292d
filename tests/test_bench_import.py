"""benchmarks/bench_import.py on a short record: the MAT and bag round trips give the native model
exactly; the messy CSV comes back in two segments (its 30 s gap) with fewer samples."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

pytest.importorskip("pandas")
pytest.importorskip("rosbags")


def test_bench_import_round_trips(tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    try:
        import bench_import
    finally:
        sys.path.pop(0)
    bench_import.main(["--out", str(tmp_path), "--seconds", "240"])
    doc = json.loads((tmp_path / "import.json").read_text())
    rows = doc["rows"]
    assert rows["native"]["samples"] == 80
    for fmt in ("mat_v5", "mat_v73", "bag_mcap"):
        assert rows[fmt]["samples"] == 80 and rows[fmt]["segments"] == 1
        assert rows[fmt]["nrmse"] == rows["native"]["nrmse"]  # the same data, the same model
        assert rows[fmt]["relative_to_native"] == 0.0
    csv = rows["csv_messy"]
    assert csv["segments"] == 2 and csv["dropped_rows"] == 1 and csv["gap_s"] == 30.0
    assert 80 - 20 - 2 <= csv["samples"] < 80  # the 20 samples of the gap are gone, the dropped row is filled
    assert rows["native_without_the_gap"]["samples"] == 60
    assert doc["bar"]["worst_relative"] == max(abs(rows[f]["relative_to_native"]) for f in bench_import.FORMATS)
