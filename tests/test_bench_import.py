"""benchmarks/bench_import.py on a short record: the MAT and bag round trips give the native model
exactly; the messy CSV comes back split at its 30 s gap and its dropped row, without them."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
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


def test_import_sensitivity_cuts_bench_imports_block_and_summarises_spreads():
    """benchmarks/import_sensitivity.py (the +59 % diagnostic): its block at 0.5 is bench_import's
    gap, a block reaching an end is refused, and the summary's spreads come from the rows."""
    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    try:
        import bench_import
        import import_sensitivity
    finally:
        sys.path.pop(0)
    t = np.arange(334) * 1.5
    assert import_sensitivity.block_rows(t, 0.5) == bench_import.gap_rows(t)
    a, b = import_sensitivity.block_rows(t, 0.2)
    assert b - a == 20 and abs(t[a] - (t[int(0.2 * 334)] - 15.0)) <= 1.5
    with pytest.raises(ValueError, match="reaches its end"):
        import_sensitivity.block_rows(t, 0.01)
    rows = {"native_r1": {"restarts": 1, "max_iter": 40, "data": "native", "seed": 0,
                          "nrmse_mean": 0.25, "horizon_nrmse_mean": 0.2},
            "gap_0.5_r1": {"restarts": 1, "max_iter": 40, "data": "gapped", "seed": 0,
                           "nrmse_mean": 0.4, "horizon_nrmse_mean": 0.25}}
    s = import_sensitivity.summarise(rows)["restarts 1, max_iter 40"]
    assert s["gapped"]["nrmse_mean"] == [0.4, 0.4]
    assert s["gapped_vs_same_setting_native"]["gap_0.5_r1"]["free_run"] == pytest.approx(0.6)


def test_import_hyperprior_prior_pulls_the_fit_towards_its_own_heuristic_start():
    """benchmarks/import_hyperprior.py: the MAP variant's prior is centred on the fit's own
    heuristic start (0 there), the likelihood it reports is the likelihood, and a tight prior keeps
    the widths nearer that start than the ML-II fit of the same data does."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    try:
        import import_hyperprior
    finally:
        sys.path.pop(0)
    from remus_env.collect import collect
    from remus_env.experiments import paper_experiment
    from surrogates.mogp import MOGPConfig

    assert import_hyperprior.parse_prior("none") == {}
    assert import_hyperprior.parse_prior("ell=0.5,S=1,gamma_ell=3") == {"ell": 0.5, "S": 1.0, "gamma_ell": 3.0}
    with pytest.raises(ValueError, match="comma-separated"):
        import_hyperprior.parse_prior("width=1")
    record = collect(paper_experiment(4, 120.0, 1.5))
    cfg = MOGPConfig(restarts=1, seed=0, max_iter=15, max_iter_independent=15)
    ml = import_hyperprior.MOGP(cfg).fit([record])
    mapped = import_hyperprior.MAPMOGP(cfg, {"ell": 0.1, "S": 0.1}).fit([record])
    c = mapped.prior_centre
    assert float(mapped.neg_log_prior(c)) == pytest.approx(0.0, abs=1e-12)
    assert float(mapped.neg_log_prior(mapped.hyper)) > 0.0
    dev = np.abs(np.log(mapped.hyper.ell.numpy()) - np.log(c.ell.numpy())).max()
    dev_ml = np.abs(np.log(ml.hyper.ell.numpy()) - np.log(c.ell.numpy())).max()  # same data: same heuristic start
    assert dev < dev_ml
    assert mapped.nll() > ml.nll() - 1e-6  # the prior costs likelihood: ML-II maximises it


def test_bench_bag_import_times_a_long_log(tmp_path, capsys):
    """benchmarks/bench_bag_import.py on 30 s at 10 Hz: every sample comes back as a row on the
    log's own grid, the 0.5 s import has the resampled rows, and the JSON says what was timed."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    try:
        import bench_bag_import
    finally:
        sys.path.pop(0)
    assert bench_bag_import.main(["--seconds", "30", "--rate", "10", "--repeats", "1", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "bag_import.json").read_text())
    assert doc == json.loads(capsys.readouterr().out)
    assert doc["samples"] == 300 and doc["messages"] == 600 and doc["bag_bytes"] > 0
    own, coarse = doc["imports"]["own_grid"], doc["imports"]["resampled_0.5s"]
    assert own["rows"] == 300 and own["sample_time"] == pytest.approx(0.1)
    assert coarse["rows"] == 60 and coarse["seconds_median"] > 0
