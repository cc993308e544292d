"""The variational convolved MOGP (kind ``mogp_svgp``, surrogates.svgp) on tiny records.

- training lowers the negative ELBO, with one and with two latent processes;
- the final q(v) is the optimum of the bound: the ELBO at it is the collapsed bound (Titsias),
  computed here densely from K_fu, K_uu and the noise;
- predictions: the 6 x 6 covariances are symmetric positive definite and the mean and
  covariance equal the dense formulas;
- save/load gives the same predictions; the registry trains, calibrates and rolls it out with
  its variance, and ``Remus100Surrogate-v0`` steps it;
- a minibatch larger than the data and more inducing points than data are refused.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

torch = pytest.importorskip("torch")

import surrogates  # noqa: E402,F401  (registers Remus100Surrogate-v0)
from remus_env.dataset import Dataset  # noqa: E402
from surrogates import registry  # noqa: E402
from surrogates.kernels import components, prior_cov  # noqa: E402
from surrogates.narx import NARXConfig, regressors  # noqa: E402
from surrogates.rollout import rollout  # noqa: E402
from surrogates.sparse_gp import Kfu, Kuu  # noqa: E402
from surrogates.svgp import JITTER, SVGP, SVGPConfig  # noqa: E402
from surrogates.training import Calibrate, train  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

D = 6
NARX = NARXConfig(output_lags=1, input_lags=1, attitude="sin", target="delta")
TINY = {"num_inducing": 12, "batch_size": 64, "epochs": 12, "lr": 0.03}


def _record(rng: np.random.Generator, n: int, name: str) -> Dataset:
    """A smooth nonlinear six-output response to random commands (0.5 s samples)."""
    A = 0.8 * np.eye(D) + 0.05 * np.random.default_rng(1).normal(size=(D, D))
    B = 0.4 * np.random.default_rng(2).normal(size=(D, 3))
    c = rng.uniform(-1.0, 1.0, size=(n, 3)) * np.array([500.0, 0.2, 0.2]) + np.array([1000.0, 0.0, 0.0])
    cs = (c - np.array([1000.0, 0.0, 0.0])) / np.array([500.0, 0.2, 0.2])
    v = np.zeros((n, D))
    for k in range(1, n):
        v[k] = np.tanh(A @ v[k - 1] + B @ cs[k - 1]) + 0.02 * rng.normal(size=D)
    pose = np.cumsum(0.01 * rng.normal(size=(n, 6)), axis=0)
    return Dataset(np.arange(n) * 0.5, c, np.concatenate([v, pose], axis=1), {"name": name, "sample_time": 0.5})


@pytest.fixture(scope="module")
def records():
    rng = np.random.default_rng(0)
    return [_record(rng, 160, "a"), _record(rng, 160, "b")]


@pytest.fixture(scope="module")
def fitted(records):
    """{Q: model} trained with one and two latent processes."""
    return {Q: SVGP(SVGPConfig(narx=NARX, Q=Q, **TINY)).fit(records) for Q in (1, 2)}


@pytest.mark.parametrize("Q", [1, 2])
def test_training_lowers_the_negative_elbo(fitted, Q: int) -> None:
    m = fitted[Q]
    assert len(m.history) == TINY["epochs"]
    assert m.history[-1] < m.history[0] - 0.5
    assert m.hyper is not None and m.hyper.Q == Q and m.Z is not None and m.Z.shape == (Q, 12, NARX.n_regressors)


@pytest.mark.parametrize("Q", [1, 2])
def test_final_q_is_the_optimum_of_the_bound(fitted, records, Q: int) -> None:
    """The ELBO at the final q(v) equals the collapsed bound log N(y | 0, Q_ff + Sigma) - tr(K_ff - Q_ff) / (2 sigma^2)."""
    m = fitted[Q]
    X, Y = [], []
    for r in records:
        x, y = regressors(r, m.narx, m.scaler)
        X.append(x), Y.append(y)
    Xs = m.inputs(np.vstack(X))
    y = torch.as_tensor(np.vstack(Y)).T.reshape(-1)
    h, Z = m.hyper, m.Z
    K = Kfu(Xs, h, Z)
    Kuu_ = Kuu(h, Z) + JITTER * torch.eye(K.shape[1], dtype=torch.float64)
    Qff = K @ torch.linalg.solve(Kuu_, K.T)
    N = Xs.shape[1]
    noise = h.noise.repeat_interleave(N)
    C = Qff + torch.diag(noise)
    dist = torch.distributions.MultivariateNormal(torch.zeros_like(y), covariance_matrix=C)
    kdiag = prior_cov(components(h)).diagonal().repeat_interleave(N)
    bound = float(dist.log_prob(y)) - 0.5 * float(((kdiag - Qff.diagonal()) / noise).sum())
    assert m.elbo == pytest.approx(bound, rel=1e-7, abs=1e-6)


@pytest.mark.parametrize("Q", [1, 2])
def test_predictions_are_psd_and_equal_the_dense_formulas(fitted, records, Q: int) -> None:
    m = fitted[Q]
    X, _ = regressors(records[1], m.narx, m.scaler)
    pred = m.predict(X[:40])
    cov_y, cov_f = pred["cov_y"], pred["cov_f"]
    assert cov_y.shape == (40, D, D) and pred["mean"].shape == (40, D)
    assert torch.allclose(cov_y, cov_y.transpose(1, 2))
    assert float(torch.linalg.eigvalsh(cov_y).min()) > 0.0
    assert float(torch.linalg.eigvalsh(cov_f).min()) > -1e-9
    assert torch.allclose(pred["var_y"], cov_y.diagonal(dim1=1, dim2=2))
    assert torch.allclose(m.predict_mean(X[:40]), pred["mean"])
    # dense: u = L v, q(v) = N(m, R R^T): mean K_*u K_uu^-1 L m, cov k_** - K_*u K_uu^-1 (K_uu - L S L^T) K_uu^-1 K_u*
    h, Z, q = m.hyper, m.Z, m.q
    Kuu_ = Kuu(h, Z) + JITTER * torch.eye(Z.shape[0] * Z.shape[1], dtype=torch.float64)
    L = torch.linalg.cholesky(Kuu_)
    Ks = Kfu(m.inputs(X[:3]), h, Z).reshape(D, 3, -1).transpose(0, 1)  # (3, D, QM)
    Sigma_u = L @ q.q_sqrt @ q.q_sqrt.T @ L.T
    G = torch.linalg.solve(Kuu_, Ks.transpose(1, 2))  # K_uu^-1 K_u*
    mean = G.transpose(1, 2) @ (L @ q.q_mu)
    cov = prior_cov(components(h))[None] - Ks @ G + G.transpose(1, 2) @ Sigma_u @ G
    assert torch.allclose(pred["mean"][:3], mean, atol=1e-9)
    assert torch.allclose(cov_f[:3], cov, atol=1e-9)


def test_save_load_predicts_the_same(fitted, records, tmp_path) -> None:
    m = fitted[2]
    m.save(tmp_path / "svgp")
    back = registry.load(tmp_path / "svgp")
    assert isinstance(back, SVGP) and back.kind == "mogp_svgp" and back.config == m.config
    X, _ = regressors(records[0], m.narx, m.scaler)
    a, b = m.predict(X[:20]), back.predict(X[:20])
    for key in ("mean", "cov_y", "cov_f"):
        assert torch.equal(a[key], b[key])
    assert back.nll() == m.nll() and math.isfinite(back.nll())
    tensors = torch.load(tmp_path / "svgp" / "tensors.pt", weights_only=True)
    assert "X" not in tensors and set(tensors) == {"ell", "S", "noise", "ell_u", "Z", "q_mu", "q_sqrt"}


def test_registry_training_rollout_and_env(records, tmp_path) -> None:
    """surrogates.training.train with a calibration, a batched rollout with its variance and the env's step."""
    kind = registry.get("mogp_svgp")
    assert kind.has_variance and set(kind.budgets) >= {"quick", "full", "loop", "sweep"}
    model = train("mogp_svgp", records, narx="planning", settings={**TINY, "epochs": 4},
                  calibrate=Calibrate(horizon=6, held=[records[1]]))
    assert "naive" in model.calibration and model.provenance["kind"] == "mogp_svgp"
    model.save(tmp_path / "m")
    rng = np.random.default_rng(3)
    start = np.zeros(12)
    start[0] = 1.0
    out = rollout(str(tmp_path / "m"), np.tile(start, (5, 1)), rng.uniform(-0.3, 0.3, size=(5, 4, 3)))
    assert out.covariances is not None and out.covariances.shape == (5, 4, 6, 6)
    assert np.all(np.isfinite(out.variances)) and np.all(out.variances > 0)
    env = gym.make("Remus100Surrogate-v0", model=str(tmp_path / "m"), task="depth_heading")
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert np.all(np.isfinite(info["std"])) and np.all(np.asarray(info["std"]) > 0)


@pytest.mark.parametrize("setting,value,match", [
    ("batch_size", 10_000, "batch_size 10000 is larger than the 318 training rows"),
    ("num_inducing", 400, "num_inducing 400 is more inducing points than the 318 training rows"),
])
def test_bad_sizes_are_refused(records, setting: str, value: int, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SVGP(SVGPConfig(narx=NARX, **{**TINY, setting: value})).fit(records)


@pytest.mark.parametrize("bad", [{"Q": 0}, {"batch_size": 0}, {"ngd_step": 1.5}, {"lr": -1.0}])
def test_bad_settings_are_refused(bad) -> None:
    with pytest.raises(ValueError, match=next(iter(bad))):
        SVGPConfig(narx=NARX, **bad)


def test_hand_gradient_of_the_data_term_equals_autograd(fitted, records) -> None:
    """The minibatch step's hand-written backward (two products) against autograd through expected_log_lik."""
    from surrogates.kernels import Hyper
    from surrogates.svgp import NaturalParameters, data_term_backward, expected_log_lik, projections, whitening

    m = fitted[2]
    X, Y = regressors(records[0], m.narx, m.scaler)
    Xs, y = m.inputs(X[:50]), torch.as_tensor(Y[:50]).T.reshape(-1)
    grads = []
    for hand in (True, False):
        h0 = m.hyper
        leaves = [h0.ell.clone().requires_grad_(), h0.S.clone().requires_grad_(), h0.noise.clone().requires_grad_(),
                  h0.ell_u.clone().requires_grad_()]
        Z = m.Z.clone().requires_grad_()
        h = Hyper(*leaves)
        K = Kfu(Xs, h, Z)
        kdiag = prior_cov(components(h)).diagonal().repeat_interleave(50)
        noise = h.noise.repeat_interleave(50)
        _, beta, P = projections(whitening(h, Z), m.q)
        if hand:
            G = NaturalParameters.statistics(K.detach(), y, noise.detach())[1]
            value = data_term_backward(K, y, kdiag, noise, beta, P, G, 3.0)
        else:
            loss = -3.0 * expected_log_lik(K, y, kdiag, noise, beta, P)
            loss.backward()
            value = float(loss.detach())
        grads.append((value, [t.grad.clone() for t in leaves + [Z]]))
    assert grads[0][0] == pytest.approx(grads[1][0], rel=1e-12)
    for a, b in zip(grads[0][1], grads[1][1]):
        assert torch.allclose(a, b, rtol=1e-8, atol=1e-10)
