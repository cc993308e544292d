"""benchmarks/bench_import.py on a short record: the MAT and bag round trips give the native model
exactly; the messy CSV comes back split at its 30 s gap and its dropped row, without them. Beside
it the gap cut (:func:`remus_env.dataset.block_rows`), the MOGP's MAP training
(``MOGPConfig.hyperprior``) and the two import studies under ``studies/``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import load_script

pytest.importorskip("pandas")
pytest.importorskip("rosbags")


def test_bench_import_round_trips(tmp_path):
    bench_import = load_script("benchmarks/bench_import.py")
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


def test_the_gap_cut_is_bench_imports_block_and_the_sensitivity_study_summarises_spreads():
    """:func:`remus_env.dataset.block_rows` at 0.5 is bench_import's gap, a block reaching an end
    is refused, :func:`~remus_env.dataset.without_rows` leaves the two sides; the +59 % study's
    summary (``studies/import_sensitivity.py``) takes its spreads from the rows."""
    from remus_env.collect import paper_halves
    from remus_env.dataset import block_rows, without_rows

    bench_import = load_script("benchmarks/bench_import.py")
    import_sensitivity = load_script("studies/import_sensitivity.py")
    t = np.arange(334) * 1.5
    assert block_rows(t, 30.0, 0.5) == bench_import.gap_rows(t)
    a, b = block_rows(t, 30.0, 0.2)
    assert b - a == 20 and abs(t[a] - (t[int(0.2 * 334)] - 15.0)) <= 1.5
    with pytest.raises(ValueError, match="reaches its end"):
        block_rows(t, 30.0, 0.01)
    record, train = paper_halves(4, 120.0, 1.5)
    assert len(train) == len(record) // 2
    before, after = without_rows(train, 10, 20)
    assert len(before) == 10 and len(after) == len(train) - 20
    np.testing.assert_array_equal(after.states, train.states[20:])
    rows = {"native_r1": {"restarts": 1, "max_iter": 40, "data": "native", "seed": 0,
                          "nrmse_mean": 0.25, "horizon_nrmse_mean": 0.2},
            "gap_0.5_r1": {"restarts": 1, "max_iter": 40, "data": "gapped", "seed": 0,
                           "nrmse_mean": 0.4, "horizon_nrmse_mean": 0.25}}
    s = import_sensitivity.summarise(rows)["restarts 1, max_iter 40"]
    assert s["gapped"]["nrmse_mean"] == [0.4, 0.4]
    assert s["gapped_vs_same_setting_native"]["gap_0.5_r1"]["free_run"] == pytest.approx(0.6)


def test_map_training_pulls_the_fit_towards_its_own_heuristic_start():
    """``MOGPConfig(hyperprior=...)``: the prior is centred on the fit's own heuristic start (0
    there), the likelihood the model reports is the likelihood, and a tight prior keeps the widths
    nearer that start than the ML-II fit of the same data does; a bad spec is refused."""
    from remus_env.collect import collect
    from remus_env.experiments import paper_experiment
    from surrogates.hyperprior import HyperPrior
    from surrogates.mogp import MOGP, MOGPConfig

    load_script("studies/import_hyperprior.py")  # the study loads (its imports are packages only)
    assert HyperPrior.parse("none") is None
    assert HyperPrior.parse("ell=0.5,S=1,gamma_ell=3").scales == {"ell": 0.5, "S": 1.0, "gamma_ell": 3.0}
    for bad, word in (("width=1", "comma-separated"), ("ell=0", "positive"), ("ell=-1", "positive"),
                      ("gamma_ell=1", "shape"), ("noise=x", "not a number")):
        with pytest.raises(ValueError, match=word):
            MOGPConfig(hyperprior=bad)
    record = collect(paper_experiment(4, 120.0, 1.5))
    cfg = MOGPConfig(restarts=1, seed=0, max_iter=15, max_iter_independent=15)
    ml = MOGP(cfg).fit([record])
    assert ml.prior_centre is None
    prior = HyperPrior.parse("ell=0.1,S=0.1")
    assert prior is not None
    mapped = MOGP(MOGPConfig(restarts=1, seed=0, max_iter=15, max_iter_independent=15,
                             hyperprior="ell=0.1,S=0.1")).fit([record])
    c = mapped.prior_centre
    assert c is not None
    assert float(prior.neg_log_prior(c, c)) == pytest.approx(0.0, abs=1e-12)
    assert float(prior.neg_log_prior(mapped.hyper, c)) > 0.0
    dev = np.abs(np.log(mapped.hyper.ell.numpy()) - np.log(c.ell.numpy())).max()
    dev_ml = np.abs(np.log(ml.hyper.ell.numpy()) - np.log(c.ell.numpy())).max()  # same data: same heuristic start
    assert dev < dev_ml
    assert mapped.nll() > ml.nll() - 1e-6  # the prior costs likelihood: ML-II maximises it


def test_bench_bag_import_times_a_long_log(tmp_path, capsys):
    """benchmarks/bench_bag_import.py on 30 s at 10 Hz: every sample comes back as a row on the
    log's own grid, the 0.5 s import has the resampled rows, and the JSON says what was timed."""
    bench_bag_import = load_script("benchmarks/bench_bag_import.py")
    assert bench_bag_import.main(["--seconds", "30", "--rate", "10", "--repeats", "1", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "bag_import.json").read_text())
    assert doc == json.loads(capsys.readouterr().out)
    assert doc["samples"] == 300 and doc["messages"] == 600 and doc["bag_bytes"] > 0
    own, coarse = doc["imports"]["own_grid"], doc["imports"]["resampled_0.5s"]
    assert own["rows"] == 300 and own["sample_time"] == pytest.approx(0.1)
    assert coarse["rows"] == 60 and coarse["seconds_median"] > 0
