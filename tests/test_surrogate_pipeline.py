"""NARX data, free-run API, metrics, model files and the train/evaluate CLI."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch

from remus_env.collect import collect
from remus_env.dataset import Dataset, split_dataset
from remus_env.experiments import paper_experiment
from surrogates.metrics import evaluate
from surrogates.mogp import MOGP, MOGPConfig
from surrogates.narx import NARXConfig, Scaler, regressors, training_data
from surrogates.persistence import ModelFileError
from surrogates.registry import load
from surrogates.simulate import FreeRun, simulate


@pytest.fixture(scope="module")
def record() -> Dataset:
    return collect(paper_experiment(4, record_seconds=150.0))  # 100 samples


@pytest.fixture(scope="module")
def small_model(record) -> MOGP:
    train, _ = split_dataset(record)
    cfg = MOGPConfig(restarts=1, max_iter=8, max_iter_independent=15)
    return MOGP(cfg).fit([train])


def synthetic(n: int = 12) -> Dataset:
    t = np.arange(n) * 1.5
    states = np.zeros((n, 12))
    states[:, :6] = np.arange(n)[:, None] * 10 + np.arange(6)[None]  # v_d(k) = 10 k + d
    commands = np.stack([1000 + np.arange(n), 0.01 * np.arange(n), -0.01 * np.arange(n)], axis=1)
    return Dataset(t, commands, states, {"name": "synthetic", "sample_time": 1.5})


# ----------------------------------------------------------------------------- NARX
def test_regressor_layout_follows_eq_3_16() -> None:
    ds = synthetic()
    cfg = NARXConfig()
    sc = Scaler(lo=(0.0,) * 9, hi=(2.0,) * 9)  # x_s = x - 1
    X, Y = regressors(ds, cfg, sc)
    assert X.shape == (12 - 3, 27) and Y.shape == (9, 6)
    k = 3  # first target row
    v = ds.velocities - 1.0
    c = ds.commands - 1.0
    np.testing.assert_allclose(X[0, :6], v[k - 1])
    np.testing.assert_allclose(X[0, 6:12], v[k - 2])
    np.testing.assert_allclose(X[0, 12:18], v[k - 3])
    np.testing.assert_allclose(X[0, 18:21], c[k - 1])
    np.testing.assert_allclose(X[0, 24:27], c[k - 3])
    np.testing.assert_allclose(Y[0], v[k])
    Xc, _ = regressors(ds, NARXConfig(command_lags="current"), sc)
    np.testing.assert_allclose(Xc[0, 18:21], c[k])  # c_k first
    _, Yd = regressors(ds, NARXConfig(target="delta"), sc)
    np.testing.assert_allclose(Yd[0], v[k] - v[k - 1])


def test_own_layout_columns_and_scaler() -> None:
    cols = NARXConfig(layout="own").columns()
    assert cols.shape == (6, 12)
    np.testing.assert_array_equal(cols[2, :3], [2, 8, 14])  # w_{k-1}, w_{k-2}, w_{k-3}
    np.testing.assert_array_equal(cols[2, 3:], np.arange(18, 27))
    ds = synthetic()
    sc = Scaler.fit([ds])
    scaled = sc.scale_outputs(ds.velocities)
    np.testing.assert_allclose(scaled.min(0), -1.0)
    np.testing.assert_allclose(scaled.max(0), 1.0)
    np.testing.assert_allclose(sc.unscale_outputs(scaled), ds.velocities)
    assert Scaler.from_dict(json.loads(json.dumps(sc.to_dict()))) == sc


def test_narx_bad_input_messages() -> None:
    ds = synthetic(4)
    with pytest.raises(ValueError, match="too few"):
        training_data([ds], NARXConfig())
    bad = synthetic()
    bad.states[3, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        training_data([bad], NARXConfig())
    wrong = Dataset(bad.t, bad.commands, bad.states[:, :9], {"name": "nine"})
    with pytest.raises(ValueError, match="mismatched channels"):
        training_data([wrong], NARXConfig())
    with pytest.raises(ValueError, match="layout"):
        NARXConfig(layout="mine")


# ----------------------------------------------------------------------------- metrics
def test_metrics_match_hand_computation() -> None:
    n = 10
    truth = np.tile(np.linspace(-1, 1, n)[:, None], (1, 6))
    mean = truth + 0.1
    mean[:, 1] = truth[:, 1] - 0.2
    var = np.full((n, 6), 0.01)  # sigma 0.1: |e| = 0.1 inside 2 sigma, 0.2 on the edge
    var[:, 2] = 0.0026  # sigma 0.051: |e| = 0.1 just inside 2 sigma
    var[:, 3] = 0.001
    sc = Scaler(lo=(-1.0,) * 9, hi=(1.0,) * 9)
    run = FreeRun(np.arange(n) * 1.5, mean, var, np.zeros((n, 6, 6)), truth, sc, 0, "naive", True)
    out = evaluate(run, "all")
    po = out["per_output"]
    assert po["u"]["rmse"] == pytest.approx(0.1) and po["v"]["rmse"] == pytest.approx(0.2)
    assert po["u"]["mae"] == pytest.approx(0.1) and po["u"]["sse"] == pytest.approx(n * 0.01)
    assert po["u"]["coverage_2sigma"] == 1.0 and po["w"]["coverage_2sigma"] == 1.0
    assert po["p"]["coverage_2sigma"] == 0.0
    expected_nlpd = 0.5 * np.log(2 * np.pi * 0.01) + 0.01 / (2 * 0.01)
    assert po["u"]["nlpd"] == pytest.approx(expected_nlpd)
    fit = 100 * (1 - np.linalg.norm(np.full(n, 0.1)) / np.linalg.norm(truth[:, 0]))
    assert po["u"]["fit_percent"] == pytest.approx(fit)
    assert out["metrics"]["rmse"] == pytest.approx((5 * 0.1 + 0.2) / 6)
    assert out["physical"]["metrics"]["rmse"] == pytest.approx(out["metrics"]["rmse"])  # unit scaler
    val = evaluate(run, "validation")
    assert val["range"]["start"] == 5 and val["range"]["samples"] == 5


# ----------------------------------------------------------------------------- free run
class _Exploding:
    """A NARX 'model' whose mean doubles every step: it must be reported as diverged. It poses as
    a trained ``mogp`` (a Gaussian step model with a mean Jacobian) for the propagator."""

    kind = "mogp"
    trained = True
    sample_time = None  # no record of its own: simulate() has nothing to check it against
    noise_variance = np.zeros(6)

    def __init__(self, scaler: Scaler) -> None:
        self.narx, self.scaler = NARXConfig(), scaler
        self.calibration: dict = {}  # uncalibrated (the contract's horizon calibrations)
        self.hyper = type("H", (), {"noise": torch.zeros(6)})()

    def predict_mean(self, X):
        return torch.as_tensor(X[:, :6] * 2.0 + 1.0)

    def predict(self, X, full_cov=True):
        B = len(X)
        return {"mean": self.predict_mean(X), "cov_f": torch.eye(6).repeat(B, 1, 1) * 1e-4,
                "cov_y": torch.eye(6).repeat(B, 1, 1) * 1e-4}

    def mean_jacobian(self, X):
        J = torch.zeros(len(X), 6, 27)
        J[:, :, :6] = 2.0 * torch.eye(6)
        return J


@pytest.mark.parametrize("prop", ["naive", "mc", "taylor"])
def test_divergence_is_detected_not_nan(prop, record) -> None:
    model = _Exploding(Scaler.fit([record]))
    run = simulate(model, record, prop, particles=8)
    assert run.diverged and 3 < run.diverged_step < 20
    out = evaluate(run)
    assert out["diverged"] and out["diverged_step"] == run.diverged_step
    assert out["metrics"]["rmse"] == np.inf


def test_free_run_seeds_window_with_truth_and_feeds_back(small_model, record) -> None:
    run = simulate(small_model, record, "naive")
    L = small_model.narx.max_lag
    np.testing.assert_allclose(run.mean[:L], run.truth[:L])
    assert np.all(run.var[:L] == 0) and np.all(run.var[L:] > 0)
    # step L uses only true lags: equals the one-step prediction
    X, _ = regressors(record, small_model.narx, small_model.scaler)
    np.testing.assert_allclose(run.mean[L], small_model.predict_mean(X[:1])[0].numpy(), rtol=1e-10)
    # later steps feed back the model's own output, not the truth
    assert not np.allclose(run.mean[L + 5], small_model.predict_mean(X[5:6])[0].numpy(), rtol=1e-12, atol=0)
    assert np.isfinite(run.mean).all()
    with pytest.raises(ValueError, match="propagation"):
        simulate(small_model, record, "exact")


def test_mc_is_reproducible_and_seed_dependent(small_model, record) -> None:
    a = simulate(small_model, record, "mc", particles=16, seed=3)
    b = simulate(small_model, record, "mc", particles=16, seed=3)
    c = simulate(small_model, record, "mc", particles=16, seed=4)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert not np.array_equal(a.mean, c.mean)


# ----------------------------------------------------------------------------- model files
def test_save_load_round_trip_identical_predictions(small_model, record, tmp_path) -> None:
    small_model.save(tmp_path / "m")
    loaded = load(tmp_path / "m")
    X, _ = regressors(record, small_model.narx, small_model.scaler)
    a, b = small_model.predict(X[:7]), loaded.predict(X[:7])
    for key in ("mean", "cov_y", "cov_f"):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    assert meta["kind"] == "mogp" and meta["scaler"]["lo"] == list(small_model.scaler.lo)
    assert loaded.scaler == small_model.scaler


def test_bad_model_directories(small_model, tmp_path) -> None:
    d = tmp_path / "m"
    small_model.save(d)
    with pytest.raises(ModelFileError, match="not found"):
        load(tmp_path / "nothing")
    meta = json.loads((d / "model.json").read_text())
    (d / "model.json").write_text(json.dumps({**meta, "schema_version": 99}))
    with pytest.raises(ModelFileError, match="schema_version 99"):
        load(d)
    (d / "model.json").write_text(json.dumps({**meta, "kind": "oracle"}))
    with pytest.raises(ModelFileError, match="unknown model kind"):
        load(d)
    (d / "model.json").write_text(json.dumps(meta))
    data = (d / "tensors.pt").read_bytes()
    (d / "tensors.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="corrupt"):
        load(d)
    (d / "tensors.pt").unlink()
    with pytest.raises(ModelFileError, match="tensors.pt is missing"):
        load(d)
    # a pickled object is refused (weights_only=True), never executed
    import datetime

    torch.save({"X": torch.zeros(1), "evil": datetime.timedelta(days=1)}, d / "tensors.pt")
    with pytest.raises(ModelFileError, match="corrupt or not a plain tensor file"):
        load(d)
    small_model.save(tmp_path / "other")
    (d / "tensors.pt").write_bytes((tmp_path / "other" / "tensors.pt").read_bytes())
    other_meta = json.loads((tmp_path / "other" / "model.json").read_text())
    (d / "model.json").write_text(json.dumps({**other_meta, "tensors_sha256": "0" * 64}))
    with pytest.raises(ModelFileError, match="checksum"):
        load(d)


# ----------------------------------------------------------------------------- CLI
def test_cli_train_and_evaluate(tmp_path, capsys) -> None:
    from remus_app.cli import main

    data = tmp_path / "data"
    assert main(["collect", "--experiment", "4", "--out", str(data), "--record-seconds", "150", "--quiet",
                 "--no-plots"]) == 0
    npz = data / "exp4_chirp_ramp_all.npz"
    assert main(["train", "--model", "independent_gp", "--data", str(npz), "--out", str(tmp_path / "gp"),
                 "--restarts", "1", "--max-iter", "5", "--quiet"]) == 0
    assert "independent_gp trained on 50 samples" in capsys.readouterr().out
    assert main(["evaluate", "--model", str(tmp_path / "gp"), "--data", str(npz), "--propagation", "taylor",
                 "--out", str(tmp_path / "ev")]) == 0
    doc = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert doc["model"] == "independent_gp" and doc["propagation"] == "taylor"
    assert set(doc["metrics"]) >= {"rmse", "mae", "sse", "nlpd", "coverage_2sigma", "fit_percent"}
    assert set(doc["per_output"]) == {"u", "v", "w", "p", "q", "r"} and "physical" in doc
    assert len(doc["press_loo"]["per_output"]) == 6
    assert (tmp_path / "ev" / "freerun_taylor.png").stat().st_size > 20_000
    assert main(["train", "--model", "independent_gp", "--data", str(npz), "--out", str(tmp_path / "gpd"),
                 "--target", "delta", "--restarts", "1", "--max-iter", "5", "--quiet"]) == 0
    assert load(tmp_path / "gpd").narx.target == "delta"
    assert main(["evaluate", "--model", str(tmp_path / "gpd"), "--data", str(npz), "--propagation", "mc",
                 "--particles", "8", "--out", str(tmp_path / "evd")]) == 0
    assert json.loads((tmp_path / "evd" / "metrics.json").read_text())["metrics"]["coverage_2sigma"] > 0
    capsys.readouterr()
    assert main(["evaluate", "--model", str(tmp_path / "none"), "--data", str(npz), "--out", str(tmp_path / "x")]) == 2
    assert re.fullmatch(r"remus evaluate: model .*none: directory not found\n", capsys.readouterr().err)
    assert main(["train", "--model", "mogp", "--data", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "y")]) == 2
    assert re.fullmatch(r"remus train: dataset .*missing.npz: file not found\n", capsys.readouterr().err)
