"""Closed-loop horizon predictions, the state-adaptive calibration and the closed-loop benchmark.

- a record flown through the rate damping is reproduced exactly by the true physics under the
  same protocol (zero error: the benchmark's own check) and not by the nominal ±30 % physics;
- a learned model's closed-loop prediction is the planners' rollout with the inner loop closed
  around the model (the same numbers as the planning backend's call);
- the calibration picks factors per turn-rate regime from held-out errors, applies them by the
  predicted state, and survives the model file; a file without regimes still loads;
- a model of another sample time and a horizon beyond the records get one clear error each;
- the quick benchmark runs end to end on a tiny network and reports every documented number.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from helpers import load_script

from remus_control.backends import History, SurrogateModel
from remus_control.feedback import RateDamping
from remus_env.control_data import collect_control
from remus_env.manoeuvres import turning_circle, zigzag
from remus_env.params import resolve_params
from surrogates import registry, training
from surrogates.calibration import HorizonCalibration, Regimes, SpreadRegimes, common_scale, scale_interval
from surrogates.greybox import nominal_from_spec
from surrogates.horizon import (
    calibrate,
    choose_key,
    closed_loop_starts,
    fly_closed_loop,
    outer_of,
    physics_ahead,
    predict_closed_loop,
    regime_factors,
    spread_factors,
)
from surrogates.narx import Scaler
from surrogates.registry import PLANNING_NOMINAL

pytestmark = pytest.mark.usefixtures("one_torch_thread")
K = RateDamping()
TINY_GP = {"restarts": 1, "max_iter": 3, "max_iter_independent": 3, "num_inducing": 16}


@pytest.fixture(scope="module")
def flown():
    ds = zigzag(20.0, 20.0, record_seconds=60.0)
    return fly_closed_loop("zz", ds.states[0], outer_of(ds, K), K)


@pytest.fixture(scope="module")
def records():
    return collect_control(3, record_seconds=120, seed=0)


@pytest.fixture(scope="module")
def network(records):
    return training.train("rnn1", records, narx="planning", settings={"epochs": 3, "restarts": 1}, seed=0)


def test_true_physics_has_zero_closed_loop_error_and_the_nominal_does_not(flown) -> None:
    ds = flown.dataset
    assert len(ds) == 120 and ds.meta["mode"] == "closed_loop"
    # flown through the loop, the outer sequence gives back the recorded commands
    np.testing.assert_allclose(outer_of(ds, K), flown.outer, atol=1e-12)
    ks = closed_loop_starts(len(ds), 24, 5)
    true = physics_ahead(resolve_params(None), ds, 24, outer=flown.outer, inner_loop=K, starts=ks)
    assert np.abs(true["states"] - true["truth"]).max() == 0.0
    nominal = physics_ahead(resolve_params(nominal_from_spec(PLANNING_NOMINAL)), ds, 24, outer=flown.outer,
                            inner_loop=K, starts=ks)
    assert np.degrees(np.abs(nominal["states"][:, -1, 11] - nominal["truth"][:, -1, 11])).max() > 1.0


def test_closed_loop_prediction_is_the_planning_backends(flown, network) -> None:
    ds = flown.dataset
    ks = np.array([20, 50])
    hp = predict_closed_loop(network, flown, 12, K, starts=ks)
    backend = SurrogateModel(network)
    for b, k1 in enumerate(ks):
        hist = History()
        hist.start(ds.states[0], ds.commands[0])
        for j in range(1, k1):
            hist.append(ds.states[j], ds.commands[j - 1])
        pred = backend.predict(hist, flown.outer[k1 - 1: k1 + 11][None], inner_loop=K)
        np.testing.assert_allclose(hp.pose[b], pred.states[0, :, 6:12], rtol=0, atol=1e-9)
        np.testing.assert_allclose(network.scaler.unscale_outputs(hp.mean[b]), pred.states[0, :, :6], atol=1e-9)
    assert not hp.has_variance


def test_the_calibration_chooses_factors_per_regime() -> None:
    rng = np.random.default_rng(0)
    runs, H, D = 3000, 4, 6
    scaler = Scaler(np.full(9, -1.0), np.full(9, 1.0))  # identity scaling
    mean = np.zeros((runs, H, D))
    mean[:, :, 5] = rng.uniform(-0.2, 0.2, (runs, 1))  # yaw rate [rad/s]
    spread = np.where(np.abs(mean[..., 5:6]) > 0.1, 3.0, 0.5)  # turning runs err more
    z = np.abs(rng.standard_normal((runs, H, D))) * spread
    pooled = np.quantile(z, 0.95, axis=0) / 2.0
    reg = regime_factors(z, mean, pooled, 5, scaler, (0.5,))
    assert reg.tables.shape == (2, H, D) and reg.edges == pytest.approx((0.1,), abs=0.01)
    straight, turning = reg.tables[0, -1], reg.tables[1, -1]
    assert (turning > 4.0 * straight).all()  # about 3 / 0.5, not one factor for both
    assert (straight < pooled[-1]).all() and (turning > pooled[-1]).all()
    cal = HorizonCalibration("naive", pooled, regimes=reg)
    m = np.zeros((2, D))
    m[1, 5] = 0.15
    f = cal.factors(np.array([H, H]), m)
    np.testing.assert_array_equal(f, reg.tables[[0, 1], H - 1])
    np.testing.assert_array_equal(cal.factors(np.array([H])), pooled[[H - 1]])  # no state: the pooled factor
    back = HorizonCalibration.from_dict(json.loads(json.dumps(cal.to_dict())))
    assert back.regimes is not None and back.regimes.edges == reg.edges
    np.testing.assert_array_equal(back.regimes.tables, reg.tables)
    old = {k: v for k, v in cal.to_dict().items() if k != "regimes"}  # a file written before the regimes
    assert HorizonCalibration.from_dict(old).regimes is None
    bad = cal.to_dict()
    bad["regimes"]["tables"] = bad["regimes"]["tables"][:1]
    with pytest.raises(ValueError, match="regimes: tables must have shape"):
        HorizonCalibration.from_dict(bad)


def test_the_spread_bins_choose_factors_where_the_errors_differ() -> None:
    rng = np.random.default_rng(1)
    runs, H, D = 3000, 3, 6
    std = np.exp(rng.uniform(-2.0, 0.0, (runs, H, D)))  # the model's raw spread
    wide = std > np.exp(-1.0)  # where it is wide it is honest; where narrow, over-confident 4x
    z = np.abs(rng.standard_normal((runs, H, D))) * np.where(wide, 1.0, 4.0)
    pooled = np.quantile(z, 0.95, axis=0) / 2.0
    sp = spread_factors(z, std, pooled, (0.5,))
    assert sp.edges.shape == (H, D, 1) and sp.tables.shape == (2, H, D)
    np.testing.assert_allclose(sp.edges[..., 0], np.exp(-1.0), atol=0.05)
    assert (sp.tables[0] > 3.0 * sp.tables[1]).all()  # the narrow bin gets about 4x the factor
    cal = HorizonCalibration("naive", pooled, spread=sp, key="spread")
    f = cal.factors(np.array([2, 2]), std=np.array([[0.2] * D, [0.9] * D]))
    np.testing.assert_array_equal(f, sp.tables[[0, 1], 1])
    np.testing.assert_array_equal(cal.factors(np.array([2])), pooled[[1]])  # no spread given: pooled
    # calibrated by bin, the two halves are covered alike; one factor for all is not
    band = sp.factors(np.full(runs, H - 1), std[:, -1])
    for sel in (wide[:, -1], ~wide[:, -1]):
        assert 0.92 < (z[:, -1][sel] <= 2 * band[sel]).mean() < 0.98
    assert (z[:, -1] <= 2 * pooled[-1])[wide[:, -1]].mean() > 0.99
    back = HorizonCalibration.from_dict(json.loads(json.dumps(cal.to_dict())))
    assert back.spread is not None
    np.testing.assert_array_equal(back.spread.tables, sp.tables)
    old = {k: v for k, v in cal.to_dict().items() if k not in ("spread", "key")}  # written before the spread bins
    assert HorizonCalibration.from_dict(old).spread is None and HorizonCalibration.from_dict(old).key == "regimes"
    bad = cal.to_dict()
    bad["spread"]["edges"] = bad["spread"]["edges"][:1]
    with pytest.raises(ValueError, match="spread regimes: edges must have shape"):
        HorizonCalibration.from_dict(bad)
    # the key is chosen on the held-out records: the one whose factors carry over to a record left out
    scaler = Scaler(np.full(9, -1.0), np.full(9, 1.0))
    n = 600
    narrow = [i < 2 for i in range(4)]  # records 0, 1: narrow spread (over-confident), 2, 3: wide
    turning = [i % 2 == 1 for i in range(4)]  # records 1, 3 turn
    sd = [np.exp(rng.uniform(-2.0, -1.2, (n, H, D)) if a else rng.uniform(-0.8, 0.0, (n, H, D))) for a in narrow]
    mn = [np.zeros((n, H, D)) for _ in range(4)]
    for m, t in zip(mn, turning):
        m[:, :, 5] = rng.uniform(0.12, 0.2, (n, 1)) if t else rng.uniform(-0.05, 0.05, (n, 1))
    by_spread = [np.abs(rng.standard_normal((n, H, D))) * (4.0 if a else 1.0) for a in narrow]
    by_turn = [np.abs(rng.standard_normal((n, H, D))) * (4.0 if t else 1.0) for t in turning]
    assert choose_key(by_spread, sd, mn, 5, scaler, (0.5,), (0.5,)) == "spread"
    assert choose_key(by_turn, sd, mn, 5, scaler, (0.5,), (0.5,)) == "regimes"
    keyed = HorizonCalibration("naive", pooled, spread=sp, key="spread")
    assert HorizonCalibration.from_dict(json.loads(json.dumps(keyed.to_dict()))).key == "spread"
    np.testing.assert_array_equal(keyed.factors(np.array([2]), std=np.array([[0.2] * D])), sp.tables[[0], 1])
    # the room an oracle factor has per record, and whether one factor serves two records
    err = rng.standard_normal((4000, 1, 1))
    one, two = scale_interval(err, np.ones_like(err)), scale_interval(err, np.full_like(err, 0.25))
    np.testing.assert_allclose(one[0], [1.645 / 2, 2.326 / 2], atol=0.05)
    both = common_scale([one, two])
    assert both[0, 0] > both[0, 1]  # 4x apart: no one factor puts both at 90-98 %


def test_a_trained_models_regime_calibration_is_in_its_file_and_applied(records, tmp_path) -> None:
    model = training.train("mogp_fitc", records, narx="planning", settings=TINY_GP,
                           calibrate=training.Calibrate(6, fraction=0.5), seed=0)
    cal = model.calibration["naive"]
    assert isinstance(cal.regimes, Regimes) and len(cal.regimes.edges) == 2
    assert not np.allclose(cal.regimes.tables[0], cal.regimes.tables[-1])  # per regime, not one for all
    loaded = registry.load(model.save(tmp_path / "m"))
    got = loaded.calibration["naive"].regimes
    assert got is not None and got.edges == cal.regimes.edges
    np.testing.assert_array_equal(got.tables, cal.regimes.tables)
    # applied by the predicted state wherever calibrated variances are reported
    flown = fly_closed_loop("tc", *(lambda d: (d.states[0], outer_of(d, K)))(turning_circle(turn_seconds=30.0)), K)
    ks = np.array([20, 40, 60])
    cald = predict_closed_loop(loaded, flown, 6, K, starts=ks)
    raw = predict_closed_loop(loaded, flown, 6, K, starts=ks, calibrated=False)
    ratio = np.sqrt(cald.var / raw.var)
    spread = loaded.calibration["naive"].spread
    assert isinstance(spread, SpreadRegimes) and loaded.calibration["naive"].key == cal.key
    if cal.key == "spread":  # the raw spread picks the factors where it is known
        expect = np.stack([spread.factors(np.full(3, h), np.sqrt(raw.var[:, h])) for h in range(6)], axis=1)
    else:
        expect = np.stack([got.tables[got.index(cald.mean[:, h]), h] for h in range(6)], axis=1)
    np.testing.assert_allclose(ratio, expect, rtol=1e-6)
    for key in ("regimes", "spread"):  # either key is applied where the calibrated variances are reported
        loaded.calibration["naive"] = dataclasses.replace(cal, key=key)
        ratio = np.sqrt(predict_closed_loop(loaded, flown, 6, K, starts=ks).var / raw.var)
        f = [spread.factors(np.full(3, h), np.sqrt(raw.var[:, h])) if key == "spread"
             else got.tables[got.index(cald.mean[:, h]), h] for h in range(6)]
        np.testing.assert_allclose(ratio, np.stack(f, axis=1), rtol=1e-6)
    loaded.calibration["naive"] = cal
    # the planning backend reports the same calibrated band, applied once
    d = flown.dataset
    hist = History()
    hist.start(d.states[0], d.commands[0])
    for j in range(1, 40):
        hist.append(d.states[j], d.commands[j - 1])
    pred = SurrogateModel(loaded, variance=True).predict(hist, flown.outer[39: 45][None], inner_loop=K)
    np.testing.assert_allclose(pred.std_scaled[0], np.sqrt(cald.var[1]), rtol=1e-6)
    # calibrated in the closed loop instead: the held-out records flown through the same loop
    held = [d.subset(60, 120, "held") for d in records]
    closed = calibrate(loaded, held, 6, inner_loop=K)
    assert closed.table.shape == (6, 6) and closed.runs == 3 * (60 - 16 - 6 + 1)
    assert not np.allclose(closed.table, cal.table)


def test_bad_input_gets_one_clear_error_each(records, network, flown) -> None:
    fine = collect_control(1, record_seconds=30, seed=0, sample_time=0.2)
    other = training.train("rnn1", fine, narx="planning", settings={"epochs": 1, "restarts": 1}, seed=0)
    with pytest.raises(ValueError, match=r"trained at a sample time of 0.2 s, but the inner loop .* every 0.5 s"):
        predict_closed_loop(other, flown, 8, K)
    with pytest.raises(ValueError, match=r"a horizon of 200 steps \(100 s\) is beyond record 'zz'"):
        predict_closed_loop(network, flown, 200, K)


def test_closed_loop_bench_quick_on_a_tiny_network(tmp_path, capsys) -> None:
    bench = load_script("benchmarks/bench_closed_loop.py")
    out = tmp_path / "cl"
    assert bench.main(["--quick", "--episodes", "5", "--record-seconds", "60", "--random", "2", "--random-seconds",
                       "40", "--kinds", "rnn1", "--horizons", "4", "8", "--stride", "16", "--out", str(out)]) == 0
    doc = json.loads((out / "closed_loop.json").read_text())
    assert doc == json.loads(capsys.readouterr().out)
    assert doc["horizons_seconds"] == [2.0, 4.0] and set(doc["models"]) == {"true_physics", "nominal_physics", "rnn1"}
    groups = {r["group"] for r in doc["test_records"].values()}
    assert groups == {"standard", "random", "new"} and "random_01" in doc["test_records"]
    truth, nominal = doc["models"]["true_physics"], doc["models"]["nominal_physics"]
    for name, rec in truth["records"].items():
        assert rec["4s"]["velocity_rmse"] == 0.0 and rec["4s"]["heading_error_p90_deg"] == 0.0, name
    assert nominal["pooled"]["4s"]["velocity_rmse"] > 0.01
    net = doc["models"]["rnn1"]
    assert net["train_seconds"] > 0 and net["closed_loop_predict_seconds"] > 0
    assert set(net["groups"]) == {"standard", "random", "new", "turns", "straight"}
    assert set(net["open_loop_12s"]["manoeuvres"]) == {"zigzag_10_10", "zigzag_20_20", "turning_circle",
                                                       "depth_steps", "speed_steps"}
    assert (out / "closed_loop.png").stat().st_size > 10_000
    assert bench.main(["--quick", "--horizons", "2000", "--random", "0", "--kinds", "rnn1", "--out", ""]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("bench_closed_loop: error: a horizon of 2000 steps (1000 s) is beyond record")
