"""The GPyTorch anchor (``gpytorch_lmc``): exact and variational fits on a tiny record, its
per-point predictive blocks against GPyTorch's own joint prediction, the save/load round trip,
the covariance's symmetry and positive semi-definiteness, its bad input and the one-line error
without the ``anchors`` extra."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch

pytest.importorskip("gpytorch")

from remus_env.collect import collect  # noqa: E402
from remus_env.dataset import split_dataset  # noqa: E402
from remus_env.experiments import paper_experiment  # noqa: E402
from surrogates import registry  # noqa: E402
from surrogates.anchors import MissingExtra  # noqa: E402
from surrogates.anchors.lmc_models import exact_settings  # noqa: E402
from surrogates.narx import regressors  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

EXACT = {"max_iter": 4}
VARIATIONAL = {"inference": "variational", "num_inducing": 12, "epochs": 4, "minibatch": 40}


@pytest.fixture(scope="module")
def record():
    return collect(paper_experiment(4, record_seconds=300.0))  # 200 samples at 1.5 s


@pytest.fixture(scope="module")
def fitted(record):
    train, _ = split_dataset(record)
    return {name: registry.make("gpytorch_lmc", settings=s).fit([train])
            for name, s in (("exact", EXACT), ("variational", VARIATIONAL))}


def _blocks(cov: torch.Tensor, B: int, D: int) -> torch.Tensor:
    """The B diagonal D x D blocks of a joint (B D, B D) covariance in GPyTorch's interleaved order."""
    return cov.reshape(B, D, B, D).diagonal(dim1=0, dim2=2).permute(2, 0, 1)


@pytest.mark.parametrize("path", ["exact", "variational"])
def test_fit_predict_equals_gpytorchs_own_prediction(fitted, record, path) -> None:
    model = fitted[path]
    assert model.inference == path and model.trained and model.kind == "gpytorch_lmc"
    assert len(model.history) == (model.config.epochs if path == "variational" else len(model.history)) > 0
    X, Y = regressors(record, model.narx, model.scaler)
    Xs = torch.as_tensor(X[100:110])
    pred = model.predict(Xs)
    B, D = Xs.shape[0], 6
    with torch.no_grad(), exact_settings(len(X), D):
        joint = model.gp(Xs)  # GPyTorch's prediction: the joint (B D x B D) latent distribution
    np.testing.assert_allclose(pred["mean"].numpy(), joint.mean.detach().numpy(), rtol=1e-7, atol=1e-9)
    want = _blocks(joint.covariance_matrix.detach(), B, D)
    if path == "variational":  # GPyTorch adds a Cholesky jitter to the diagonal of its LMC output
        want = want - model.gp.variational_strategy.jitter_val * torch.eye(D, dtype=want.dtype)
    np.testing.assert_allclose(pred["cov_f"].numpy(), want.numpy(), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(pred["cov_y"] - pred["cov_f"], torch.diag(torch.as_tensor(model.noise_variance))
                               .expand(B, D, D), atol=1e-12)
    assert (model.noise_variance >= 1e-6 * (1 - 1e-9)).all()
    torch.testing.assert_close(model.predict_mean(Xs), pred["mean"])
    # a fitted model predicts the training data better than their spread
    rmse = np.sqrt(((model.predict_mean(X[:90]).numpy() - Y[:90]) ** 2).mean())
    assert rmse < Y[:90].std()


@pytest.mark.parametrize("path", ["exact", "variational"])
def test_covariance_is_symmetric_positive_semidefinite(fitted, record, path) -> None:
    model = fitted[path]
    X, _ = regressors(record, model.narx, model.scaler)
    rng = np.random.default_rng(0)
    Xs = np.concatenate([X, X[:50] + 0.3 * rng.normal(size=(50, X.shape[1]))])  # also off the data
    cov = model.predict(Xs)["cov_y"]
    assert torch.equal(cov, cov.transpose(1, 2))
    eig = torch.linalg.eigvalsh(cov)
    assert (eig >= 0).all() and (eig >= 0.999e-6).all()  # at least the noise floor


@pytest.mark.parametrize("path", ["exact", "variational"])
def test_save_load_round_trip_predicts_the_same(fitted, record, path, tmp_path) -> None:
    model = fitted[path]
    model.save(tmp_path / "m")
    loaded = registry.load(tmp_path / "m")
    assert loaded.kind == "gpytorch_lmc" and loaded.inference == path
    X, _ = regressors(record, model.narx, model.scaler)
    a, b = model.predict(X[:30]), loaded.predict(X[:30])
    for key in ("mean", "cov_y"):
        torch.testing.assert_close(a[key], b[key], rtol=1e-10, atol=1e-12)
    meta = tmp_path / "m" / "model.json"
    assert '"inference": "' + path + '"' in meta.read_text()


def test_train_calibrates_and_bad_input_is_one_error(record) -> None:
    from surrogates.training import Calibrate, train

    train_half, _ = split_dataset(record)
    model = train("gpytorch_lmc", [record], settings=EXACT, calibrate=Calibrate(horizon=8, fraction=0.3))
    assert model.calibration["naive"].table.shape == (8, 6) and model.provenance["calibration_seconds"] > 0
    with pytest.raises(ValueError, match="inducing points for"):
        registry.make("gpytorch_lmc", settings={"inference": "variational", "num_inducing": 10_000}).fit([train_half])
    with pytest.raises(ValueError, match="inference must be one of"):
        registry.make("gpytorch_lmc", settings={"inference": "pitc"})
    with pytest.raises(ValueError, match="no analytic mean Jacobian"):
        registry.get("gpytorch_lmc").check_propagation("taylor")


def test_without_gpytorch_the_kind_is_one_line_naming_the_extra(fitted, record, tmp_path, monkeypatch, capsys) -> None:
    from remus_app.cli import main

    fitted["exact"].save(tmp_path / "saved")
    data = str(record.save(tmp_path))
    monkeypatch.setitem(sys.modules, "gpytorch", None)  # what an install without the extra looks like
    hint = 'gpytorch_lmc needs gpytorch; install with pip install "remus100-gym[anchors]"'
    with pytest.raises(MissingExtra, match=hint.replace("[", r"\[").replace("]", r"\]")):
        registry.make("gpytorch_lmc")
    with pytest.raises(MissingExtra, match="remus100-gym"):
        registry.load(tmp_path / "saved")
    assert main(["train", "--model", "gpytorch_lmc", "--data", data, "--out", str(tmp_path / "out"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"remus train: {hint}"]
    assert not (tmp_path / "out").exists()
    assert main(["evaluate", "--model", str(tmp_path / "saved"), "--data", data, "--out",
                 str(tmp_path / "eval")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"remus evaluate: {hint}"]
