"""Several latent processes, choices by validation and bad input of the MOGP (surrogates.mogp).

- With Q = 1 the model reproduces the one-latent model: NLL, predictive means and covariances at
  fixed hyperparameters equal stored references (``tests/data/mogp_q1_reference.json``, made by
  :func:`reference_values` with the one-latent code) to 1e-10, for exact, PITC and FITC.
- The general form: a second latent process with zero sensitivities changes nothing (exact: to
  1e-10; sparse: to the Cholesky jitter, 1e-8),
  and a trained Q = 2 model saves and loads.
- ``Q="auto"`` / ``noise_floor="auto"`` pick the candidate of lowest held-out NLPD and record it.
- Bad input: Q < 1, more inducing points than data, priors of non-positive scale.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from remus_env.dataset import Dataset  # noqa: E402
from surrogates.kernels import Hyper  # noqa: E402
from surrogates.mogp import MOGP, MOGPConfig  # noqa: E402
from surrogates.narx import NARXConfig  # noqa: E402

NARX1 = NARXConfig(output_lags=1, input_lags=1)  # 6 + 3 = 9 regressors
REFERENCE = Path(__file__).parent / "data" / "mogp_q1_reference.json"
INFERENCES = ("exact", "pitc", "fitc")


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def problem(seed: int = 7, N: int = 60, noise: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Training regressors (N, 9), six smooth targets (two coupled) and 8 test regressors."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 1.0, size=(N, 9))
    W = rng.normal(size=(9, 6)) / 3.0
    F = np.sin(1.5 * X @ W)
    F[:, 1] = -0.8 * F[:, 0] + 0.3 * np.sin(4.0 * X[:, 2])
    return X, F + noise * rng.normal(size=F.shape), rng.uniform(-1.0, 1.0, size=(8, 9))


def fixed_hyper(inference: str, Q: int = 1) -> Hyper:
    """Hyperparameters of a fixed draw (seed 3); sparse inference gets latent widths (gg)."""
    rng = np.random.default_rng(3)

    def t(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.float64)

    ell = t(np.exp(rng.uniform(math.log(0.6), math.log(2.0), size=(Q, 6, 9))))
    S = t(rng.uniform(0.4, 1.2, size=(Q, 6)) * rng.choice([-1.0, 1.0], size=(Q, 6)))
    noise = t(rng.uniform(0.01, 0.05, size=6))
    ell_u = t(np.exp(rng.uniform(math.log(0.6), math.log(2.0), size=(Q, 9)))) if inference != "exact" else None
    return Hyper(ell, S, noise, ell_u)


def conditioned(inference: str, h: Hyper, Q: int = 1) -> MOGP:
    """A model on :func:`problem`'s data at hyperparameters ``h`` (no training)."""
    X, Y, _ = problem()
    model = MOGP(MOGPConfig(narx=NARX1, inference=inference, Q=Q, num_inducing=20))
    model._set_data(X, Y)
    model._inference().prepare(np.random.default_rng(0))  # sparse: the inducing inputs
    model.hyper = h
    model._precompute()
    return model


def reference_values(inference: str) -> dict[str, list]:
    """NLL, predictive mean and observation covariance at :func:`fixed_hyper` (Q = 1)."""
    model = conditioned(inference, fixed_hyper(inference))
    pred = model.predict(problem()[2])
    return {"nll": model.nll(), "mean": pred["mean"].tolist(), "cov_y": pred["cov_y"].tolist()}


@pytest.mark.parametrize("inference", INFERENCES)
def test_one_latent_reproduces_stored_reference(inference: str) -> None:
    want = json.loads(REFERENCE.read_text())[inference]
    got = reference_values(inference)
    assert abs(got["nll"] - want["nll"]) <= 1e-10 * max(1.0, abs(want["nll"]))
    np.testing.assert_allclose(got["mean"], want["mean"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(got["cov_y"], want["cov_y"], rtol=0, atol=1e-10)


@pytest.mark.parametrize("inference", INFERENCES)
def test_silent_second_latent_changes_nothing(inference: str) -> None:
    one = fixed_hyper(inference)
    two = fixed_hyper(inference, Q=2)  # other widths for both latents ...
    two.ell[0], two.S[0], two.noise[:] = one.ell[0], one.S[0], one.noise  # ... latent 0 as in `one`
    if two.ell_u is not None and one.ell_u is not None:
        two.ell_u[0] = one.ell_u[0]
    two.S[1] = 0.0  # latent 1 reaches no output
    m1, m2 = conditioned(inference, one), conditioned(inference, two, Q=2)
    Xt = problem()[2]
    p1, p2 = m1.predict(Xt), m2.predict(Xt)
    # exact: the same matrices to the bit; sparse: B = I + V Lam^-1 V^T gains an identity block,
    # which moves the Cholesky's first relative jitter (1e-8 of B's mean diagonal): 1e-9 relative
    tol = 1e-10 if inference == "exact" else 1e-8
    assert abs(m1.nll() - m2.nll()) <= tol * max(1.0, abs(m1.nll()))
    np.testing.assert_allclose(p2["mean"].numpy(), p1["mean"].numpy(), rtol=0, atol=tol)
    np.testing.assert_allclose(p2["cov_y"].numpy(), p1["cov_y"].numpy(), rtol=0, atol=tol)
    # and a second latent that does reach the outputs changes the model
    two.S[1] = 0.5
    assert abs(conditioned(inference, two, Q=2).nll() - m1.nll()) > 1e-3


def record(n: int = 120, seed: int = 5) -> Dataset:
    """A record of a stable linear system driven by random commands (1.5 s samples)."""
    rng = np.random.default_rng(seed)
    A = 0.6 * np.eye(6) + 0.05 * rng.normal(size=(6, 6))
    B = 0.3 * rng.normal(size=(6, 3))
    c = rng.uniform(-1.0, 1.0, size=(n, 3))
    v = np.zeros((n, 6))
    for k in range(1, n):
        v[k] = A @ np.tanh(v[k - 1]) + B @ c[k - 1] + 0.02 * rng.normal(size=6)
    states = np.concatenate([v, rng.normal(size=(n, 6))], axis=1)
    return Dataset(np.arange(n) * 1.5, c * np.array([500.0, 0.2, 0.2]) + np.array([1000.0, 0, 0]), states,
                   {"name": "linear", "sample_time": 1.5})


def test_two_latents_train_save_and_load(tmp_path: Path) -> None:
    from surrogates.registry import load

    model = MOGP(MOGPConfig(narx=NARX1, inference="fitc", Q=2, num_inducing=24, max_iter=15)).fit([record()])
    assert model.hyper is not None and tuple(model.hyper.S.shape) == (2, 6)
    assert model.history[-1] < model.history[0]
    model.save(tmp_path / "m")
    back = load(tmp_path / "m")
    Xt = model._data().X_full[:7]
    np.testing.assert_allclose(back.predict(Xt)["mean"].numpy(), model.predict(Xt)["mean"].numpy(), atol=1e-10)


def test_auto_chooses_by_held_out_nlpd(tmp_path: Path) -> None:
    from surrogates.mogp import AUTO_NOISE_FLOORS, AUTO_Q
    from surrogates.registry import load

    ds = record(151)
    model = MOGP(MOGPConfig(narx=NARX1, inference="fitc", Q="auto", noise_floor="auto", num_inducing=20,
                            max_iter=10)).fit([ds])
    X, Y = model._data().X_full.numpy(), model._data().Y.numpy()
    sel = model.selection
    assert sel is not None and sel["validation_rows"] == 30
    assert set(sel["Q"]) == {str(q) for q in AUTO_Q} and len(sel["noise_floor"]) == len(AUTO_NOISE_FLOORS)
    q_best = min(sel["Q"], key=lambda q: sel["Q"][q])
    f_best = min(sel["noise_floor"], key=lambda f: sel["noise_floor"][f])
    assert sel["chosen"] == {"Q": int(q_best), "noise_floor": float(f_best)}
    assert model.config.Q == int(q_best) and model.config.noise_floor == float(f_best)
    assert float(model.hyper.noise.min()) >= float(f_best) * (1 - 1e-9)
    # the scores are the NLPD of candidate models on the last rows: a model trained on the first
    # 80 % with the chosen Q scores the recorded value
    sub = MOGP(MOGPConfig(narx=NARX1, inference="fitc", Q=int(q_best), num_inducing=20, max_iter=10)).fit(
        (X[:-30], Y[:-30]), model.scaler)
    assert sub.nlpd(X[-30:], Y[-30:]) == pytest.approx(sel["Q"][q_best], abs=1e-9)
    model.save(tmp_path / "m")
    assert load(tmp_path / "m").selection == sel


@pytest.mark.parametrize("config, match", [
    ({"Q": 0}, "Q .latent processes. must be an integer >= 1 or 'auto', got 0"),
    ({"Q": -2}, "Q .latent processes. must be an integer >= 1"),
    ({"Q": 1.5}, "Q .latent processes. must be an integer >= 1"),
    ({"Q": "two"}, "Q .latent processes. must be an integer >= 1"),
    ({"noise_floor": 0.0}, "noise_floor must be a positive number or 'auto'"),
    ({"noise_floor": "automatic"}, "noise_floor must be a positive number or 'auto'"),
    ({"hyperprior": "ell=0"}, "the scale must be a positive number"),
    ({"hyperprior": "ell=0.5,noise=-1"}, "the scale must be a positive number"),
    ({"hyperprior": "S=nan"}, "the scale must be a positive number"),
])
def test_bad_configuration_one_error(config: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match) as err:
        MOGPConfig(narx=NARX1, **config)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("inference", ["pitc", "fitc"])
def test_more_inducing_points_than_data_refused(inference: str) -> None:
    X, Y, _ = problem(N=40)
    with pytest.raises(ValueError, match="num_inducing 41 is more inducing points than the 40 training rows") as err:
        MOGP(MOGPConfig(narx=NARX1, inference=inference, num_inducing=41)).fit((X, Y))
    assert "\n" not in str(err.value)
