"""benchmarks/bench_import.py on a short record: the MAT and bag round trips give the native model
exactly; the messy CSV comes back split at its 30 s gap and its dropped row, without them."""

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
    assert csv["segments"] >= 2 and csv["dropped_rows"] == 1 and csv["gap_s"] == 30.0
    # the 20 samples of the gap and the dropped row are gone (fill="split": nothing invented), and
    # with them any piece shorter than min_segment that the split left (the import's notes say so)
    short = sum(int(note.split()[4]) for note in csv["report"]["notes"] if note.startswith("dropped a segment"))
    assert csv["samples"] == 80 - 20 - 1 - short
    assert rows["native_without_the_gap"]["samples"] == 60
    assert doc["bar"]["worst_relative"] == max(abs(rows[f]["relative_to_native"]) for f in bench_import.FORMATS)
