"""Correctness of the convolved multi-output GP (surrogates.kernels, surrogates.mogp, simulate).

Every expected value is computed here independently of the code under test, following the
cross-checks of ``docs/mogp-math.md`` section 12:

- single-output / independent case against scikit-learn (12.1, 12.2);
- equal widths => Kronecker (ICM rank 1) structure (12.3);
- symmetry, PSD, standardised-form facts and the gg <-> ggwhite flat direction (3, 4.2, 12.6);
- brute-force 1-D convolution of the density form, standardised by quadrature (12.4);
- W-trick gradient vs finite differences and plain autograd through Cholesky (5.6, 12.5);
- analytic mean Jacobian vs torch.func.jacrev (7.1, 12.9);
- block leave-one-time-step-out vs brute-force refits (7.2, 12.8);
- Monte Carlo vs Taylor vs naive propagation through ``simulate`` (9, 12.10);
- sparse consistency and PITC/FITC vs dense formulas (8, 12.7);
- input validation and a small training smoke test.

The textbook references the fast code is compared with (plain-autograd likelihoods, the block
code the exact engine replaces) are in ``tests/helpers.py``.

Float64 throughout; the whole file runs in well under a minute on 2 cores.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("sklearn")


from helpers import block_code, block_code_mean, exact_nll_autograd, sparse_nll_autograd  # noqa: E402

from remus_env.dataset import Dataset  # noqa: E402
from surrogates import kernels, sparse_gp  # noqa: E402
from surrogates.exact_gp import exact_nll  # noqa: E402
from surrogates.kernels import Hyper  # noqa: E402
from surrogates.mogp import MOGP, MOGPConfig  # noqa: E402
from surrogates.narx import N_OUT, NARXConfig, Scaler, regressors  # noqa: E402
from surrogates.simulate import simulate  # noqa: E402
from surrogates.sparse_gp import PITCInference  # noqa: E402

D = N_OUT
NARX1 = NARXConfig(output_lags=1, input_lags=1)  # full width 6 + 3 = 9
P1 = NARX1.n_regressors
LOG_2PI = math.log(2.0 * math.pi)


# ----------------------------------------------------------------------------- helpers
@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """The problems here are tiny (n <= 360); one intra-op thread avoids the heavy slow-down of
    OpenMP spinning on a busy 2-core box. Restored afterwards."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def t64(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, dtype=float), dtype=torch.float64)


def random_data(rng: np.random.Generator, N: int, p: int, noise: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Inputs uniform in [-1, 1]^p, six smooth targets (two of them coupled) plus noise."""
    X = rng.uniform(-1.0, 1.0, size=(N, p))
    W = rng.normal(size=(p, D)) / math.sqrt(p)
    F = np.sin(1.5 * X @ W)
    F[:, 1] = -0.8 * F[:, 0] + 0.3 * F[:, 1]
    Y = F + noise * rng.normal(size=F.shape)
    return X, Y


def random_hyper(rng: np.random.Generator, p: int, Q: int = 1, gg: bool = False, ind: bool = False,
                 lo: float = 0.7, hi: float = 2.5, noise: tuple[float, float] = (0.05, 0.2)) -> Hyper:
    ell = t64(np.exp(rng.uniform(math.log(lo), math.log(hi), size=(Q, D, p))))
    S = t64(rng.uniform(0.4, 1.3, size=(Q, D)) * rng.choice([-1.0, 1.0], size=(Q, D)))
    nz = t64(rng.uniform(*noise, size=D))
    ell_u = t64(np.exp(rng.uniform(math.log(lo), math.log(hi), size=(Q, p)))) if gg else None
    ind_var = t64(rng.uniform(0.1, 0.5, size=D)) if ind else None
    ind_ell = t64(np.exp(rng.uniform(math.log(lo), math.log(hi), size=(D, p)))) if ind else None
    return Hyper(ell, S, nz, ell_u, ind_var, ind_ell)


def fixed_model(X: np.ndarray, Y: np.ndarray, h: Hyper, narx: NARXConfig = NARX1, Z: "torch.Tensor | None" = None,
                **cfg) -> MOGP:
    """A model with fixed hyperparameters (no training)."""
    m = MOGP(MOGPConfig(narx=narx, **cfg))
    m._set_data(X, Y)
    m.hyper = h
    if Z is not None:
        m.inference.Z = Z
    m._precompute()
    return m


def se_ard(A: np.ndarray, B: np.ndarray, amp2: float, ls: np.ndarray) -> np.ndarray:
    """amp2 * exp(-1/2 sum_j (a_j - b_j)^2 / ls_j^2), computed directly (N x M x p tensor)."""
    diff = (A[:, None, :] - B[None, :, :]) / ls
    return amp2 * np.exp(-0.5 * (diff ** 2).sum(-1))


def ggwhite_block(A: np.ndarray, B: np.ndarray, Sd: float, Se: float, ld: np.ndarray, le: np.ndarray) -> np.ndarray:
    """Section 4.1 formula written out: S_d S_e prod sqrt(2 l_d l_e / (l_d^2 + l_e^2)) exp(...)."""
    C = ld ** 2 + le ** 2
    pref = Sd * Se * np.prod(np.sqrt(2.0 * ld * le / C))
    return se_ard(A, B, pref, np.sqrt(C))


def full_K(model: MOGP, h: Hyper) -> torch.Tensor:
    """Assembled noise-free kernel on the model's training inputs."""
    comps = kernels.components(h, model.config.coupled)
    return kernels.assemble(kernels.cross_blocks(model.data.X, model.data.X, comps))


def min_eig_ratio(K: np.ndarray) -> float:
    ev = np.linalg.eigvalsh(0.5 * (K + K.T))
    return ev.min() / ev.max()


def sklearn_gp(X: np.ndarray, y: np.ndarray, S2: float, ls: np.ndarray, noise: float, alpha: float):
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    k = ConstantKernel(S2, constant_value_bounds="fixed") * RBF(ls, length_scale_bounds="fixed") \
        + WhiteKernel(noise, noise_level_bounds="fixed")
    return GaussianProcessRegressor(kernel=k, optimizer=None, normalize_y=False, alpha=alpha).fit(X, y)


# ----------------------------------------------------------------------------- 1. scikit-learn
def test_independent_outputs_match_sklearn() -> None:
    """Section 12.1/12.2: coupled=False is six SE-ARD GPs with amplitude S_d^2 and length-scales
    sqrt(2) l_d; the NLL is the sum of the six and predictions match output by output."""
    rng = np.random.default_rng(1)
    X, Y = random_data(rng, 60, P1)
    Xs = rng.uniform(-1.2, 1.2, size=(15, P1))
    h = random_hyper(rng, P1)
    m = fixed_model(X, Y, h, coupled=False)
    pred = m.predict(Xs)
    lml = 0.0
    for d in range(D):
        S2, ld, nz = float(h.S[0, d]) ** 2, h.ell[0, d].numpy(), float(h.noise[d])
        jitter = 1e-8 * (S2 + nz)  # the model's relative jitter: 1e-8 mean(diag K_y[d])
        gp = sklearn_gp(X, Y[:, d], S2, math.sqrt(2.0) * ld, nz, jitter)
        lml += gp.log_marginal_likelihood_value_
        mu, sd = gp.predict(Xs, return_std=True)
        np.testing.assert_allclose(pred["mean"][:, d].numpy(), mu, rtol=1e-6, atol=1e-9, err_msg=f"mean {d}")
        np.testing.assert_allclose(np.sqrt(pred["var_y"][:, d].numpy()), sd, rtol=1e-6, err_msg=f"std {d}")
        np.testing.assert_allclose(pred["var_y"][:, d] - pred["var_f"][:, d], nz, rtol=1e-9)
        # the latent variance excludes the noise: sklearn's std^2 minus the white-noise level
        np.testing.assert_allclose(pred["var_f"][:, d].numpy(), sd ** 2 - nz, rtol=1e-6, atol=1e-9)
    assert -m.nll() == pytest.approx(lml, rel=1e-6)
    # uncoupled: the full 6 x 6 predictive covariance is diagonal
    off = pred["cov_y"] - torch.diag_embed(pred["var_y"])
    assert float(off.abs().max()) == 0.0


def test_one_output_of_coupled_model_matches_sklearn() -> None:
    """Coupled model with S_e = 0 for every e != d: output d is a single GP and the others pure
    noise, so mean/var of d equal scikit-learn's and the NLL splits accordingly."""
    rng = np.random.default_rng(2)
    X, Y = random_data(rng, 50, P1)
    Xs = rng.uniform(-1.0, 1.0, size=(10, P1))
    for d in (0, 3):
        h = random_hyper(rng, P1)
        S = torch.zeros_like(h.S)
        S[0, d] = h.S[0, d]
        h = Hyper(h.ell, S, h.noise)
        m = fixed_model(X, Y, h, coupled=True)
        S2, nz = float(S[0, d]) ** 2, h.noise.numpy()
        jitter = 1e-8 * (S2 + nz.sum()) / D  # 1e-8 mean(diag K_y) over the stacked matrix
        gp = sklearn_gp(X, Y[:, d], S2, math.sqrt(2.0) * h.ell[0, d].numpy(), float(nz[d]), jitter)
        mu, sd = gp.predict(Xs, return_std=True)
        pred = m.predict(Xs)
        np.testing.assert_allclose(pred["mean"][:, d].numpy(), mu, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(np.sqrt(pred["var_y"][:, d].numpy()), sd, rtol=1e-6)
        others = [e for e in range(D) if e != d]
        np.testing.assert_allclose(pred["mean"][:, others].numpy(), 0.0, atol=1e-12)
        lml = gp.log_marginal_likelihood_value_
        for e in others:
            v = nz[e] + jitter
            lml += -0.5 * (Y[:, e] ** 2).sum() / v - 0.5 * len(Y) * (math.log(v) + LOG_2PI)
        assert -m.nll() == pytest.approx(lml, rel=1e-6)


# ----------------------------------------------------------------------------- 2. Kronecker
def test_equal_widths_give_kronecker_structure() -> None:
    """Section 12.3: Q = 1, l_d = l for all d => K = (S S^T) kron K_SE(sqrt(2) l)."""
    rng = np.random.default_rng(3)
    X, Y = random_data(rng, 30, P1)
    ell = np.exp(rng.uniform(-0.3, 0.8, size=P1))
    S = rng.normal(size=D)
    h = Hyper(t64(np.tile(ell, (1, D, 1))), t64(S[None]), t64(np.full(D, 0.1)))
    m = fixed_model(X, Y, h, coupled=True)
    K = full_K(m, h).numpy()
    expected = np.kron(np.outer(S, S), se_ard(X, X, 1.0, math.sqrt(2.0) * ell))
    np.testing.assert_allclose(K, expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def test_ggwhite_blocks_match_formula_and_assemblies_agree() -> None:
    """Every block of the assembled K equals section 4.1's formula (different widths), and the
    training path (pair_blocks + assemble_symmetric) equals the prediction path (cross_blocks +
    assemble), also for the own-output layout with different inputs per output."""
    rng = np.random.default_rng(4)
    X, Y = random_data(rng, 20, P1)
    h = random_hyper(rng, P1)
    m = fixed_model(X, Y, h)
    K = full_K(m, h).numpy()
    N = len(X)
    for d in range(D):
        for e in range(D):
            exp_blk = ggwhite_block(X, X, float(h.S[0, d]), float(h.S[0, e]), h.ell[0, d].numpy(), h.ell[0, e].numpy())
            np.testing.assert_allclose(K[d * N:(d + 1) * N, e * N:(e + 1) * N], exp_blk, rtol=1e-12, atol=1e-14)
    own = NARXConfig(output_lags=2, input_lags=1, layout="own")
    Xo = rng.uniform(-1, 1, size=(20, own.n_regressors))
    ho = random_hyper(rng, own.columns().shape[1], Q=2, gg=True, ind=True)
    mo = fixed_model(Xo, Y, ho, narx=own)
    comps = kernels.components(ho, True)
    d, e = kernels.upper_pairs(D)
    K1 = kernels.assemble_symmetric(kernels.pair_blocks(mo.data.X, comps, d, e), d, e, D)
    K2 = kernels.assemble(kernels.cross_blocks(mo.data.X, mo.data.X, comps))
    np.testing.assert_allclose(K1.numpy(), K2.numpy(), rtol=1e-12, atol=1e-14)
    assert len(d) == D * (D + 1) // 2
    # the independent term adds s_d^2 exp(-1/2 sum tau^2 / m_d^2) to the diagonal blocks only
    hi = random_hyper(rng, P1, ind=True)
    Ki = full_K(m, hi).numpy()
    for d in range(D):
        for e in range(D):
            exp_blk = ggwhite_block(X, X, float(hi.S[0, d]), float(hi.S[0, e]), hi.ell[0, d].numpy(),
                                    hi.ell[0, e].numpy())
            if d == e:
                exp_blk = exp_blk + se_ard(X, X, float(hi.ind_var[d]), hi.ind_ell[d].numpy())
            np.testing.assert_allclose(Ki[d * N:(d + 1) * N, e * N:(e + 1) * N], exp_blk, rtol=1e-12, atol=1e-14)


# ----------------------------------------------------------------------------- 3. PSD
@pytest.mark.parametrize("Q,gg,ind", [(1, False, False), (2, False, False), (2, False, True), (2, True, True),
                                      (1, True, False)])
def test_kernel_symmetric_psd(Q: int, gg: bool, ind: bool) -> None:
    rng = np.random.default_rng(10 + 3 * Q + gg + 2 * ind)
    X, Y = random_data(rng, 40, P1)
    for _ in range(3):
        h = random_hyper(rng, P1, Q=Q, gg=gg, ind=ind, lo=0.3, hi=3.0)
        m = fixed_model(X, Y, h)
        K = full_K(m, h).numpy()
        np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-13 * np.abs(K).max())
        assert min_eig_ratio(K) > -1e-9


# ----------------------------------------------------------------------------- 4. standardised form
def test_standardised_form_facts() -> None:
    """Section 3/4: k_dd(0) = S_d^2 (plus s_d^2), |k_de(0)| <= |S_d S_e| with the sign of S_d S_e at
    every lag (Q = 1), and the gg flat direction / gg(Q=1) == ggwhite mapping (section 4.2)."""
    rng = np.random.default_rng(5)
    p = 4
    for gg in (False, True):
        h = random_hyper(rng, p, gg=gg, lo=0.2, hi=3.0)
        comps = kernels.components(h, True)
        k0 = kernels.prior_cov(comps).numpy()
        S = h.S[0].numpy()
        np.testing.assert_allclose(np.diag(k0), S ** 2, rtol=1e-13)
        SS = np.outer(S, S)
        assert np.all(np.abs(k0) <= np.abs(SS) * (1 + 1e-12))
        assert np.all(np.sign(k0) == np.sign(SS))
        x = t64(rng.uniform(-2, 2, size=(D, 7, p)))
        blocks = kernels.cross_blocks(x, x.flip(1), comps).numpy()
        assert np.all(np.sign(blocks) * np.sign(SS)[:, :, None, None] >= 0)
    # with an independent term and Q = 2 the diagonal is sum_q S_qd^2 + s_d^2
    h = random_hyper(rng, p, Q=2, ind=True)
    k0 = kernels.prior_cov(kernels.components(h, True)).numpy()
    np.testing.assert_allclose(np.diag(k0), (h.S.numpy() ** 2).sum(0) + h.ind_var.numpy(), rtol=1e-13)
    # gg with latent width lu == ggwhite with l~^2 = l^2 + lu^2 / 2
    h = random_hyper(rng, p, gg=True)
    hw = Hyper(torch.sqrt(h.ell ** 2 + 0.5 * h.ell_u[:, None, :] ** 2), h.S, h.noise)
    x1, x2 = t64(rng.uniform(-1, 1, size=(D, 9, p))), t64(rng.uniform(-1, 1, size=(D, 5, p)))
    Kg = kernels.cross_blocks(x1, x2, kernels.components(h, True))
    Kw = kernels.cross_blocks(x1, x2, kernels.components(hw, True))
    np.testing.assert_allclose(Kg.numpy(), Kw.numpy(), rtol=1e-12, atol=1e-15)
    # flat direction: l^2 -> l^2 - delta, lu^2 -> lu^2 + 2 delta leaves the kernel unchanged
    delta = 0.5 * (h.ell.min(1).values ** 2)  # (Q, p), keeps every l^2 positive
    h2 = Hyper(torch.sqrt(h.ell ** 2 - delta[:, None, :]), h.S, h.noise, torch.sqrt(h.ell_u ** 2 + 2 * delta))
    K2 = kernels.cross_blocks(x1, x2, kernels.components(h2, True))
    np.testing.assert_allclose(Kg.numpy(), K2.numpy(), rtol=1e-12, atol=1e-15)


# ----------------------------------------------------------------------------- 5. brute-force 1-D
def _gauss(x: np.ndarray, var: float) -> np.ndarray:
    return np.exp(-0.5 * x ** 2 / var) / math.sqrt(2 * math.pi * var)


GRID = np.linspace(-14.0, 14.0, 1401)  # step 0.02: trapezoid on Gaussians is exact to round-off
H = GRID[1] - GRID[0]


def _conv_ff(tau: float, ld: float, le: float, lu: float) -> float:
    """Density-form cov[f_d(tau), f_e(0)] = int int G_d(tau - z) G_e(-z') k_u(z - z') dz dz' with
    unit sensitivities; white latent (lu = 0) gives the single integral int G_d(tau-z) G_e(-z) dz."""
    a, b = _gauss(tau - GRID, ld ** 2), _gauss(-GRID, le ** 2)
    if lu == 0.0:
        return float(H * (a * b).sum())
    Ku = _gauss(GRID[:, None] - GRID[None, :], lu ** 2)
    return float(H * H * a @ Ku @ b)


def _conv_fu(tau: float, ld: float, lu: float) -> float:
    """Density-form cov[f_d(tau), u(0)] = int G_d(tau - z') k_u(z' - 0) dz'."""
    return float(H * (_gauss(tau - GRID, ld ** 2) * _gauss(GRID, lu ** 2)).sum())


@pytest.mark.parametrize("lu", [0.0, 0.8])
def test_brute_force_convolution_1d(lu: float) -> None:
    """Section 12.4: the standardised kernel equals the numerically convolved density form divided
    by the processes' standard deviations (both obtained by quadrature), and so does k_fu."""
    ells = np.array([0.45, 1.1, 0.7, 0.6, 0.9, 1.3])
    S = np.array([0.8, -1.3, 0.5, 1.0, -0.7, 1.2])
    h = Hyper(t64(ells[None, :, None]), t64(S[None]), t64(np.full(D, 0.1)), None if lu == 0 else t64([[lu]]))
    comps = kernels.components(h, True)
    sd = np.array([math.sqrt(_conv_ff(0.0, l, l, lu)) for l in ells])
    taus = [0.0, 0.3, -0.9, 1.7]
    x1 = t64(np.tile(np.array(taus)[None, :, None], (D, 1, 1)))
    x2 = torch.zeros(D, 1, 1)
    K = kernels.cross_blocks(x1, x2, comps)[..., 0].numpy()  # (D, D, len(taus))
    for d, e in [(0, 1), (0, 0), (1, 2), (3, 5), (4, 4)]:
        for t, tau in enumerate(taus):
            expected = S[d] * S[e] * _conv_ff(tau, ells[d], ells[e], lu) / (sd[d] * sd[e])
            assert K[d, e, t] == pytest.approx(expected, rel=1e-8, abs=1e-12), (d, e, tau)
    if lu > 0:
        sd_u = math.sqrt(_gauss(np.zeros(1), lu ** 2)[0])
        Z = torch.zeros(1, 1, 1)
        Kfu = sparse_gp.Kfu(x1, h, Z).reshape(D, len(taus)).numpy()
        for d in range(D):
            for t, tau in enumerate(taus):
                expected = S[d] * _conv_fu(tau, ells[d], lu) / (sd[d] * sd_u)
                assert Kfu[d, t] == pytest.approx(expected, rel=1e-8, abs=1e-12), (d, tau)


# ----------------------------------------------------------------------------- 6. gradient
def _leaf_hyper(h: Hyper) -> Hyper:
    return Hyper(*(None if v is None else v.detach().clone().requires_grad_(True)
                   for v in (h.ell, h.S, h.noise, h.ell_u, h.ind_var, h.ind_ell)))


FIELDS = ("ell", "S", "noise", "ell_u", "ind_var", "ind_ell")


def _grads(h: Hyper) -> dict[str, np.ndarray]:
    return {f: getattr(h, f).grad.numpy().copy() for f in FIELDS if getattr(h, f) is not None}


@pytest.mark.parametrize("coupled,Q,gg,ind", [(True, 1, False, False), (False, 1, False, False),
                                              (True, 2, False, True), (True, 1, True, False)])
def test_w_trick_gradient(coupled: bool, Q: int, gg: bool, ind: bool) -> None:
    """Section 5.6/12.5: the W-trick gradient equals plain autograd through Cholesky (1e-8) and
    central finite differences in log space for the positive parameters (1e-5)."""
    rng = np.random.default_rng(20 + Q + 2 * gg + 4 * ind + 8 * coupled)
    # own layout (p_d = 1 + 3 = 4 inputs, different per output) for the coupled cases, full (9) otherwise
    narx = NARXConfig(output_lags=1, input_lags=1, layout="own" if coupled else "all")
    p = narx.columns().shape[1]
    X, Y = random_data(rng, 40, narx.n_regressors)
    h0 = random_hyper(rng, p, Q=Q, gg=gg, ind=ind, lo=0.5, hi=2.0, noise=(0.08, 0.2))
    m = fixed_model(X, Y, h0, narx=narx, coupled=coupled)
    h = _leaf_hyper(h0)
    nll = exact_nll(m.data, h, coupled, need_grad=True)
    g_trick = _grads(h)
    ha = _leaf_hyper(h0)
    nll_a = exact_nll_autograd(m, ha, coupled)
    nll_a.backward()
    g_auto = _grads(ha)
    assert nll == pytest.approx(float(nll_a.detach()), rel=1e-10)
    for f in g_trick:
        scale = max(np.abs(g_auto[f]).max(), 1e-3)
        np.testing.assert_allclose(g_trick[f], g_auto[f], rtol=1e-8, atol=1e-8 * scale, err_msg=f)
    # the jitter's own (tiny) dependence on the parameters, seen by finite differences only
    hl = _leaf_hyper(h0)
    exact_nll_autograd(m, hl, coupled, live_jitter=True).backward()
    g_jit = {f: v - g_auto[f] for f, v in _grads(hl).items()}
    for f in g_jit:
        assert np.abs(g_jit[f]).max() <= 1e-4 * max(np.abs(g_auto[f]).max(), 1.0), f
    # central differences: log space for positive parameters, plain for the signed S
    eps = 1e-5
    base = {f: getattr(h0, f).detach().clone() for f in FIELDS if getattr(h0, f) is not None}
    for f, v in base.items():
        flat = v.reshape(-1)
        idx = range(flat.numel()) if flat.numel() <= 12 else rng.choice(flat.numel(), 12, replace=False)
        for i in idx:
            vals = []
            for sgn in (+1, -1):
                w = flat.clone()
                if f == "S":
                    w[i] = w[i] + sgn * eps
                else:
                    w[i] = w[i] * math.exp(sgn * eps)
                hh = Hyper(**{**base, f: w.reshape(v.shape)})
                vals.append(exact_nll(m.data, hh, coupled, need_grad=False))
            fd = (vals[0] - vals[1]) / (2 * eps)
            g = g_trick[f].reshape(-1)[i] + g_jit[f].reshape(-1)[i]
            an = g * (1.0 if f == "S" else float(flat[i]))  # chain rule to log space
            assert fd == pytest.approx(an, rel=1e-5, abs=1e-7 * max(1.0, abs(nll))), (f, int(i))


# ----------------------------------------------------------------------------- 7. Jacobian
@pytest.mark.parametrize("layout,coupled,ind", [("all", True, False), ("all", False, False), ("own", True, True),
                                                ("own", False, False)])
def test_mean_jacobian_matches_jacrev(layout: str, coupled: bool, ind: bool) -> None:
    from torch.func import jacrev

    rng = np.random.default_rng(30)
    narx = NARXConfig(output_lags=2, input_lags=1, layout=layout)
    X, Y = random_data(rng, 40, narx.n_regressors)
    p = narx.columns().shape[1]
    h = random_hyper(rng, p, Q=2 if coupled else 1, ind=ind, lo=1.0, hi=3.0)
    m = fixed_model(X, Y, h, narx=narx, coupled=coupled)
    Xs = t64(rng.uniform(-1, 1, size=(5, narx.n_regressors)))
    J_auto = jacrev(lambda x: block_code_mean(m, x))(Xs)  # (B, D, B, p_full)
    J_auto = torch.stack([J_auto[b, :, b] for b in range(len(Xs))])
    with block_code(m):
        J_blocks = m.mean_jacobian(Xs)
    J = m.mean_jacobian(Xs)  # the analytic Jacobians of the engine ("all" layout) and of the block code
    assert (m.inference.engine is not None) == (layout == "all")
    for jac in (J, J_blocks):
        assert jac.shape == (5, D, narx.n_regressors)
        np.testing.assert_allclose(jac.numpy(), J_auto.numpy(), rtol=1e-8, atol=1e-10 * float(J_auto.abs().max()))
    # and the mean itself agrees with predict()
    np.testing.assert_allclose(m.predict_mean(Xs).numpy(), m.predict(Xs)["mean"].numpy(), rtol=1e-12, atol=1e-13)
    if layout == "own":  # output d's mean does not depend on the other outputs' lags
        mask = np.zeros((D, narx.n_regressors), bool)
        for d, cols in enumerate(narx.columns()):
            mask[d, cols] = True
        assert np.all(J.numpy()[:, ~mask] == 0.0)


# ----------------------------------------------------------------------------- 8. LOO
@pytest.mark.parametrize("coupled", [True, False])
def test_block_loo_matches_refits(coupled: bool) -> None:
    """Section 7.2/12.8: block leave-one-time-step-out residuals and covariances equal refits
    with fixed hyperparameters on the data without row i."""
    rng = np.random.default_rng(40)
    X, Y = random_data(rng, 25, P1)
    h = random_hyper(rng, P1, Q=2 if coupled else 1, ind=coupled, lo=1.0, hi=3.0)
    m = fixed_model(X, Y, h, coupled=coupled)
    loo = m.loo()
    r, C = loo["residual"].numpy(), loo["cov"].numpy()
    assert r.shape == (25, D) and C.shape == (25, D, D)
    res_bf = np.empty_like(r)
    for i in range(len(X)):
        keep = np.arange(len(X)) != i
        mi = fixed_model(X[keep], Y[keep], h, coupled=coupled)
        pred = mi.predict(X[i:i + 1])
        res_bf[i] = Y[i] - pred["mean"][0].numpy()
        np.testing.assert_allclose(r[i], res_bf[i], rtol=1e-6, atol=1e-8, err_msg=f"residual {i}")
        np.testing.assert_allclose(C[i], pred["cov_y"][0].numpy(), rtol=1e-6, atol=1e-9, err_msg=f"cov {i}")
    np.testing.assert_allclose(m.press_loo(), (res_bf ** 2).sum(0), rtol=1e-6)


# ----------------------------------------------------------------------------- 9. propagation
NARX2 = NARXConfig(output_lags=2, input_lags=1)  # two velocity lags: exercises the lag-window shift


def _linear_record(rng: np.random.Generator, n: int, A: np.ndarray, B: np.ndarray, name: str,
                   noise: float = 0.02) -> Dataset:
    c = rng.uniform(-1.0, 1.0, size=(n, 3)) * np.array([500.0, 0.2, 0.2]) + np.array([1000.0, 0, 0])
    cs = (c - np.array([1000.0, 0, 0])) / np.array([500.0, 0.2, 0.2])
    v = np.zeros((n, D))
    for k in range(1, n):
        v[k] = A @ v[k - 1] + B @ cs[k - 1] + noise * rng.normal(size=D)
    states = np.concatenate([v, rng.normal(size=(n, 6))], axis=1)
    return Dataset(np.arange(n) * 1.5, c, states, {"name": name, "sample_time": 1.5})


@pytest.fixture(scope="module")
def linear_model():
    """A nearly linear coupled model of linear dynamics, fixed hyperparameters: long length-scales
    with large amplitudes make the GP close to Bayesian linear regression, so the mean is nearly
    linear and the predictive variance nearly flat over the spread of the propagated inputs."""
    rng = np.random.default_rng(50)
    A = 0.85 * np.eye(D) + 0.05 * rng.normal(size=(D, D))  # slow dynamics: the fed-back variance dominates
    B = 0.4 * rng.normal(size=(D, 3))
    train = _linear_record(rng, 62, A, B, "train", noise=0.15)  # process noise excites every direction
    test = _linear_record(rng, 12, A, B, "test", noise=0.15)
    scaler = Scaler.fit([train])
    X, Y = regressors(train, NARX2, scaler)
    p = NARX2.n_regressors
    h = Hyper(t64(np.full((1, D, p), 10.0)), t64(np.full((1, D), 1.0)), t64(np.full(D, 3e-3)), None,
              t64(np.full(D, 1e3)), t64(np.full((D, p), 50.0)))
    m = fixed_model(X, Y, h, narx=NARX2, coupled=True, independent_term=True)
    m.scaler = scaler
    return m, test


@pytest.mark.parametrize("feedback,rtol", [("latent", 0.15), ("noisy", 0.15)])
def test_mc_and_taylor_agree_on_nearly_linear_model(linear_model, feedback: str, rtol: float) -> None:
    """Section 12.10: Monte Carlo with many particles and first-order Taylor agree (variances
    within 15 %, means within MC error) on a nearly linear model. (MC also sees the curvature
    of the predictive variance, Girard's second-order term, so it runs a few % above Taylor.)"""
    m, test = linear_model
    mc = simulate(m, test, "mc", particles=2000, seed=3, feedback=feedback)
    ty = simulate(m, test, "taylor", feedback=feedback)
    s = ty.start
    assert s == 2 and not mc.diverged and not ty.diverged
    assert mc.info["particles"] == 2000
    v_mc, v_ty = mc.var[s:], ty.var[s:]
    assert len(v_ty) == 10 and np.all(v_ty > 0)
    np.testing.assert_allclose(v_mc, v_ty, rtol=rtol)
    assert np.mean(v_mc / v_ty) == pytest.approx(1.0, abs=0.1)
    # the fed-back uncertainty matters (Taylor is well above the naive one-step variance), and the
    # propagated parts (variance above naive) agree too
    v_nv = simulate(m, test, "naive", feedback=feedback).var[s:]
    assert np.all(v_ty[-1] > 1.3 * v_nv[-1])
    np.testing.assert_allclose((v_mc - v_nv)[3:], (v_ty - v_nv)[3:], rtol=0.3)
    # means: within a few Monte Carlo standard errors plus a small nonlinearity allowance
    err = np.abs(mc.mean[s:] - ty.mean[s:])
    assert np.all(err <= 4.0 * np.sqrt(v_ty / 2000) + 0.05 * np.sqrt(v_ty)), err.max()
    # full covariances agree too (cross-output correlations kept by the joint sampling)
    c_mc, c_ty = mc.cov[s:], ty.cov[s:]
    scale = np.sqrt(np.einsum("kii,kjj->kij", c_ty, c_ty))
    assert np.all(np.abs(c_mc - c_ty) <= rtol * scale)
    # the initialisation window holds the truth with zero variance
    np.testing.assert_allclose(mc.mean[:s], mc.truth[:s])
    assert np.all(mc.var[:s] == 0.0)


def test_mc_first_step_samples_the_joint_predictive() -> None:
    """From the true initial window, the first Monte Carlo step is a sample of the joint 6 x 6
    predictive: its mean and full covariance (off-diagonals included, strongly correlated here by a
    Q = 1 coupled model) match predict() within Monte Carlo error."""
    rng = np.random.default_rng(55)
    A = 0.8 * np.eye(D)
    B = 0.4 * rng.normal(size=(D, 3))
    train = _linear_record(rng, 41, A, B, "train", noise=0.1)
    test = _linear_record(rng, 3, A, B, "test")
    scaler = Scaler.fit([train])
    X, Y = regressors(train, NARX1, scaler)
    h = Hyper(t64(np.full((1, D, P1), 1.5)), t64(rng.choice([-1.0, 1.0], (1, D))), t64(np.full(D, 1e-2)))
    m = fixed_model(X, Y, h, coupled=True)
    m.scaler = scaler
    P = 4000
    mc = simulate(m, test, "mc", particles=P, seed=1)
    x0 = np.concatenate([mc.truth[0], scaler.scale_inputs(test.commands)[0]])[None]
    pred = m.predict(x0)
    Cf, Cy = pred["cov_f"][0].numpy(), pred["cov_y"][0].numpy()
    corr = Cf / np.sqrt(np.outer(np.diag(Cf), np.diag(Cf)))
    assert np.abs(corr[~np.eye(D, dtype=bool)]).min() > 0.5  # the check below is about real correlations
    se = np.sqrt((np.outer(np.diag(Cf), np.diag(Cf)) + Cf ** 2) / P)  # standard error of a sample covariance
    assert np.all(np.abs(mc.cov[1] - Cy) <= 5 * se)
    assert np.all(np.abs(mc.mean[1] - pred["mean"][0].numpy()) <= 5 * np.sqrt(np.diag(Cf) / P))


def test_naive_variance_below_taylor(linear_model) -> None:
    """Section 9.2/9.4: naive and Taylor share the mean-fed trajectory; naive variance is the
    one-step variance, so naive <= Taylor elementwise, with equality at the first step."""
    m, test = linear_model
    nv = simulate(m, test, "naive")
    ty = simulate(m, test, "taylor")
    s = ty.start
    np.testing.assert_allclose(nv.mean[s:], ty.mean[s:], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(nv.var[s], ty.var[s], rtol=1e-9)
    assert np.all(nv.var[s + 1:] <= ty.var[s + 1:] * (1 + 1e-10))
    assert np.all(ty.var[s + 3:] > nv.var[s + 3:])
    np.testing.assert_allclose(nv.mean[:s], nv.truth[:s])
    # the first step of every method is the one-step prediction from the true window
    x0 = np.concatenate([nv.truth[1], nv.truth[0], m.scaler.scale_inputs(test.commands)[1]])[None]
    pred = m.predict(x0)
    np.testing.assert_allclose(nv.mean[s], pred["mean"][0].numpy(), rtol=1e-12)
    # the covariances (~1e-4) are differences of prior terms ~1e3 (amplitudes 1e3): rounding of
    # ~1e-12 absolute, whose exact value depends on the BLAS blocking (thread count, load)
    np.testing.assert_allclose(nv.cov[s], pred["cov_y"][0].numpy(), rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("feedback", ["latent", "noisy"])
def test_taylor_recursion_matches_reference(linear_model, feedback: str) -> None:
    """The Taylor run equals the recursion of section 9.1/9.4 written out here, with the lag
    window s = [v_{k-1}; v_{k-2}] and its full covariance (cross-lag terms kept), and the mean
    Jacobian taken by autograd of predict_mean (independent of the analytic one)."""
    from torch.func import jacrev

    m, test = linear_model
    ty = simulate(m, test, "taylor", feedback=feedback)
    cmds = m.scaler.scale_inputs(test.commands)
    truth = m.scaler.scale_outputs(test.velocities)
    noise = np.diag(m.hyper.noise.numpy())
    key = "cov_f" if feedback == "latent" else "cov_y"
    mean_fn = lambda x: block_code_mean(m, x)  # noqa: E731
    ms = np.concatenate([truth[1], truth[0]])
    Ss = np.zeros((2 * D, 2 * D))
    for k in range(2, len(test)):
        x = np.concatenate([ms, cmds[k - 1]])[None]
        pred = m.predict(x)
        J = jacrev(mean_fn)(t64(x))[0, :, 0, :2 * D].numpy()  # (6, 12)
        Sv = pred[key][0].numpy() + J @ Ss @ J.T
        Csv = Ss @ J.T  # cov(window, v_k) (12, 6)
        mu = pred["mean"][0].numpy()
        np.testing.assert_allclose(ty.mean[k], mu, rtol=1e-10, atol=1e-12, err_msg=f"mean {k}")
        expected = Sv + (noise if feedback == "latent" else 0.0)
        np.testing.assert_allclose(ty.cov[k], expected, rtol=1e-6, atol=1e-12, err_msg=f"cov {k}")
        Ss = np.block([[Sv, Csv[:D].T], [Csv[:D], Ss[:D, :D]]])
        ms = np.concatenate([mu, ms[:D]])


# ----------------------------------------------------------------------------- 10. sparse
def _sparse_setup(rng, N=40, M=15, Q=1, inference="pitc", Z=None):
    X, Y = random_data(rng, N, P1)
    h = random_hyper(rng, P1, Q=Q, gg=True, lo=0.6, hi=2.0)
    if Z is None:
        Z = t64(rng.uniform(-1, 1, size=(Q, M, P1)))
    m = fixed_model(X, Y, h, Z=Z, inference=inference)
    return m, h, X, Y


def test_sparse_correction_psd() -> None:
    """Section 8.1/12.7: K_ff - K_fu K_uu^-1 K_uf is PSD per diagonal block (and in full): the
    gg cross-covariances use the same standardisation as K_ff and K_uu."""
    rng = np.random.default_rng(60)
    setups = [_sparse_setup(rng, Q=Q) for Q in (1, 2, 1)]
    # inducing points on the training inputs with smoothing widths short against the latent's:
    # Q_ff is then close to K_ff, so any inconsistent scaling of K_fu or K_uu shows up as a
    # negative eigenvalue
    X, Y = random_data(rng, 40, P1)
    lu = np.exp(rng.uniform(math.log(0.8), math.log(2.5), size=(1, P1)))
    h = Hyper(t64(0.3 * lu[:, None, :] * np.ones((1, D, 1))), t64(rng.uniform(0.5, 1.5, (1, D))),
              t64(np.full(D, 0.1)), t64(lu))
    setups.append((fixed_model(X, Y, h, Z=t64(X[None]), inference="pitc"), h, X, Y))
    for m, h, X, _Y in setups:
        Q = h.Q
        Kff_d, Kfu, Kuu = sparse_gp.sparse_blocks(m.data.X, h, m.inference.Z)
        Kuu = Kuu + 1e-10 * torch.eye(Kuu.shape[0])
        Qff = (Kfu @ torch.linalg.solve(Kuu, Kfu.T)).numpy()
        N = len(X)
        for d in range(D):
            corr = Kff_d[d].numpy() - Qff[d * N:(d + 1) * N, d * N:(d + 1) * N]
            ev = np.linalg.eigvalsh(0.5 * (corr + corr.T))
            assert ev.min() > -1e-9 * np.abs(Kff_d[d].numpy()).max(), (Q, d, ev.min())
        # the joint covariance of [f; u] is PSD
        Kff = full_K(m, h).numpy()
        J = np.block([[Kff, Kfu.numpy()], [Kfu.numpy().T, Kuu.numpy()]])
        assert min_eig_ratio(J) > -1e-9
        # and Kff_d are the diagonal blocks of the full (coupled) K
        for d in range(D):
            np.testing.assert_allclose(Kff_d[d].numpy(), Kff[d * N:(d + 1) * N, d * N:(d + 1) * N], rtol=1e-12)


@pytest.mark.parametrize("inference", ["pitc", "fitc"])
def test_sparse_matches_dense_formulas(inference: str) -> None:
    """Section 8.2: the Woodbury NLL and predictive mean/covariance equal the dense formulas with
    Sigma_approx = Q_ff + blockdiag/diag(K_ff - Q_ff) + Sigma built explicitly here; for PITC
    the test value of output d is in block d (PIC, ``PITCInference.precompute``)."""
    rng = np.random.default_rng(61)
    m, h, X, Y = _sparse_setup(rng, Q=2, inference=inference)
    N = len(X)
    Kff = full_K(m, h).numpy()
    Kfu = sparse_gp.Kfu(m.data.X, h, m.inference.Z).numpy()
    Zq = m.inference.Z.numpy()
    Kuu = np.zeros((2 * Zq.shape[1],) * 2)
    for q in range(2):
        sl = slice(q * Zq.shape[1], (q + 1) * Zq.shape[1])
        Kuu[sl, sl] = se_ard(Zq[q], Zq[q], 1.0, h.ell_u[q].numpy())
    Kuu_inv = np.linalg.inv(Kuu)
    Qff = Kfu @ Kuu_inv @ Kfu.T
    corr = np.zeros_like(Kff)
    for d in range(D):
        sl = slice(d * N, (d + 1) * N)
        corr[sl, sl] = Kff[sl, sl] - Qff[sl, sl]
    if inference == "fitc":
        corr = np.diag(np.diag(corr))
    Sigma = Qff + corr + np.diag(np.repeat(h.noise.numpy(), N))
    y = Y.T.reshape(-1)
    sign, logdet = np.linalg.slogdet(Sigma)
    assert sign > 0
    nll = 0.5 * y @ np.linalg.solve(Sigma, y) + 0.5 * logdet + 0.5 * len(y) * LOG_2PI
    assert m.nll() == pytest.approx(nll, rel=1e-6)
    Xs = rng.uniform(-1, 1, size=(6, P1))
    pred = m.predict(Xs)
    Xs_t = t64(np.tile(Xs[None], (D, 1, 1)))
    Ksu = sparse_gp.Kfu(Xs_t, h, m.inference.Z).numpy().reshape(D, 6, -1).transpose(1, 0, 2)  # (B, D, QM)
    kss = kernels.prior_cov(kernels.components(h, True)).numpy()
    Sinv = np.linalg.inv(Sigma)
    Ks_own = kernels.cross_blocks(Xs_t, m.data.X, kernels.components(h, True), diagonal_only=True).numpy()  # (D, B, N)
    for b in range(6):
        Ksf = Ksu[b] @ Kuu_inv @ Kfu.T  # (D, DN): Q_*f
        if inference == "pitc":  # PIC: f_d(x_*) joins block d, where its covariances are exact
            for d in range(D):
                Ksf[d, d * N:(d + 1) * N] = Ks_own[d, b]
        mu = Ksf @ Sinv @ y
        cov_f = kss - Ksf @ Sinv @ Ksf.T  # K** - K~*f (Q_ff + Lambda)^-1 K~f*
        np.testing.assert_allclose(pred["mean"][b].numpy(), mu, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(pred["cov_f"][b].numpy(), cov_f, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(pred["cov_y"][b].numpy(), cov_f + np.diag(h.noise.numpy()), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(m.predict_mean(Xs).numpy(), pred["mean"].numpy(), rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("inference", ["pitc", "fitc"])
def test_sparse_with_inducing_at_training_inputs_approaches_exact(inference: str) -> None:
    """With Z = training inputs and smoothing widths much shorter than the latent width, f_d ~ S_d u,
    so K_fu K_uu^-1 K_uf ~ K_ff and PITC/FITC reproduce the exact gg predictive mean."""
    rng = np.random.default_rng(62)
    X, Y = random_data(rng, 40, P1)
    lu = np.full((1, P1), 2.0)
    h = Hyper(t64(np.full((1, D, P1), 2e-3)), t64(rng.uniform(0.5, 1.2, (1, D)) * rng.choice([-1, 1], (1, D))),
              t64(np.full(D, 0.05)), t64(lu))
    exact = fixed_model(X, Y, h)
    sparse = fixed_model(X, Y, h, Z=t64(X[None]), inference=inference)
    Xs = rng.uniform(-1, 1, size=(8, P1))
    np.testing.assert_allclose(sparse.predict_mean(Xs).numpy(), exact.predict_mean(Xs).numpy(), atol=1e-4)
    np.testing.assert_allclose(sparse.predict(Xs)["var_y"].numpy(), exact.predict(Xs)["var_y"].numpy(), atol=1e-4)
    assert sparse.nll() == pytest.approx(exact.nll(), rel=1e-4)


@pytest.mark.parametrize("inference,Q,ind", [("pitc", 1, False), ("pitc", 2, True), ("fitc", 1, False),
                                             ("fitc", 2, True)])
def test_sparse_hand_gradient(inference: str, Q: int, ind: bool) -> None:
    """The hand-derived sparse gradient (``sparse_gp.sparse_nll``, the sparse W trick) equals plain
    autograd through the same whitened Woodbury form's Cholesky factors (``sparse_nll_autograd``,
    the same jitters held constant) and central finite differences in log space."""
    rng = np.random.default_rng(63 + Q + 2 * ind)
    m, _, X, Y = _sparse_setup(rng, Q=Q, inference=inference)
    h0 = random_hyper(rng, P1, Q=Q, gg=True, ind=ind, lo=0.6, hi=2.0)
    def grads(hh: Hyper) -> dict[str, np.ndarray]:  # FITC: K_ff enters by its diagonal only, ind_ell not at all
        return {f: np.zeros(tuple(v.shape)) if v.grad is None else v.grad.numpy().copy()
                for f in FIELDS if (v := getattr(hh, f)) is not None}

    h = _leaf_hyper(h0)
    nll = m.inference.nll(h, need_grad=True)
    g_hand = grads(h)
    ha = _leaf_hyper(h0)
    nll_a = sparse_nll_autograd(m, ha)
    nll_a.backward()
    g_auto = grads(ha)
    assert nll == pytest.approx(float(nll_a.detach()), rel=1e-11)
    assert m.inference.nll(h0) == pytest.approx(nll, rel=1e-12)
    for f in g_auto:
        scale = max(np.abs(g_auto[f]).max(), 1.0)
        np.testing.assert_allclose(g_hand[f], g_auto[f], rtol=0, atol=1e-7 * scale, err_msg=f)
    eps = 1e-5
    base = {f: getattr(h0, f).detach().clone() for f in FIELDS if getattr(h0, f) is not None}
    for f, v in base.items():
        flat = v.reshape(-1)
        for i in rng.choice(flat.numel(), min(flat.numel(), 4), replace=False):
            vals = []
            for sgn in (+1, -1):
                w = flat.clone()
                w[i] = w[i] + sgn * eps if f == "S" else w[i] * math.exp(sgn * eps)
                vals.append(m.inference.nll(Hyper(**{**base, f: w.reshape(v.shape)})))
            fd = (vals[0] - vals[1]) / (2 * eps)
            an = g_hand[f].reshape(-1)[i] * (1.0 if f == "S" else float(flat[i]))  # log space
            assert fd == pytest.approx(an, rel=1e-5, abs=1e-6 * max(1.0, np.abs(g_hand[f]).max())), (f, int(i))


@pytest.mark.parametrize("gg,ind,Q", [(False, False, 1), (True, False, 1), (False, True, 2)])
def test_independent_stage_objective_matches_uncoupled_exact(gg: bool, ind: bool, Q: int) -> None:
    """Sparse stage 1 (``sparse_gp.independent_nll``: one GP per output, hand-contracted W trick) equals
    the uncoupled exact NLL and its W-trick gradient (autograd through the kernel)."""
    rng = np.random.default_rng(64 + Q + 2 * gg + 4 * ind)
    X, Y = random_data(rng, 40, P1)
    h0 = random_hyper(rng, P1, Q=Q, gg=gg, ind=ind)
    m = fixed_model(X, Y, h0, coupled=False)
    he, hw = _leaf_hyper(h0), _leaf_hyper(h0)
    nll_e = exact_nll(m.data, he, False, need_grad=True)
    nll_w = sparse_gp.independent_nll(hw, m.data.X, m.data.Y)
    assert nll_w == pytest.approx(nll_e, rel=1e-12)
    ge, gw = _grads(he), _grads(hw)
    for f in ge:
        np.testing.assert_allclose(gw[f], ge[f], rtol=0, atol=1e-9 * max(np.abs(ge[f]).max(), 1.0), err_msg=f)


@pytest.mark.parametrize("inference", ["pitc", "fitc"])
def test_sparse_training_smoke(inference: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A short sparse fit (M = 15) lowers the NLL from the median-heuristic start; PITC first fits
    the independent GPs (stage 1) on every other row when the rows exceed ``PITCInference.stage1_rows``,
    and the reported NLL is the training objective's."""
    rng = np.random.default_rng(81)
    X, Y = random_data(rng, 60, P1, noise=0.05)
    cfg = MOGPConfig(narx=NARX1, inference=inference, num_inducing=15, max_iter=15, max_iter_independent=15, seed=0)
    m = MOGP(cfg)
    monkeypatch.setattr(PITCInference, "stage1_rows", 30)  # stage 1 on X[::2]
    stage1 = []
    orig = sparse_gp.independent_nll
    monkeypatch.setattr(sparse_gp, "independent_nll",
                        lambda h, Xs, Ys: (stage1.append(Xs.shape[1]), orig(h, Xs, Ys))[1])
    m.fit((X, Y))
    probe = MOGP(cfg)
    probe._set_data(X, Y)
    r = np.random.default_rng(0)
    probe.inference.prepare(r)
    Z = probe.inference.Z
    nll0 = probe.inference.nll(probe.initial_hyper(r))
    assert torch.equal(Z, m.inference.Z)
    nll = m.nll()
    assert np.isfinite(nll) and nll < nll0 - 1.0
    assert nll == pytest.approx(float(sparse_nll_autograd(m, m.hyper).detach()), rel=1e-10)
    if inference == "pitc":
        assert len(stage1) > 3 and set(stage1) == {30}
        assert len(m.history) > len(stage1)
    else:
        assert not stage1
    pred = m.predict(X[:5])
    assert torch.isfinite(pred["mean"]).all() and torch.isfinite(pred["cov_y"]).all()


# ----------------------------------------------------------------------------- 11. bad input
def test_bad_input_raises() -> None:
    rng = np.random.default_rng(70)
    X, Y = random_data(rng, 30, P1)
    cfg = MOGPConfig(narx=NARX1, restarts=1, max_iter=2, max_iter_independent=2)
    Xn = X.copy()
    Xn[3, 2] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        MOGP(cfg).fit((Xn, Y))
    Yn = Y.copy()
    Yn[0, 0] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        MOGP(cfg).fit((X, Yn))
    with pytest.raises(ValueError, match="too little data"):
        MOGP(cfg).fit((X[:5], Y[:5]))
    with pytest.raises(ValueError, match="columns"):
        MOGP(cfg).fit((X[:, :-1], Y))
    with pytest.raises(ValueError, match="targets"):
        MOGP(cfg).fit((X, Y[:, :5]))
    m = fixed_model(X, Y, random_hyper(rng, P1))
    with pytest.raises(ValueError, match=r"\(B, 9\)"):
        m.predict(X[:4, :-1])
    with pytest.raises(ValueError, match=r"\(B, 9\)"):
        m.predict_mean(X[0])
    with pytest.raises(RuntimeError, match="not trained"):
        MOGP(cfg).predict(X[:2])
    with pytest.raises(ValueError, match="inference"):
        MOGPConfig(inference="dtc")
    with pytest.raises(ValueError, match="propagation"):
        simulate(m, None, "exact")


# ----------------------------------------------------------------------------- 12. training smoke
def test_training_decreases_nll_and_finds_negative_coupling() -> None:
    """A short fit of the coupled model on y_1 = -y_0 + noise lowers the NLL from the data-driven
    start and expresses the coupling with opposite signs of S_0 and S_1."""
    rng = np.random.default_rng(80)
    N = 80
    X = rng.uniform(-1, 1, size=(N, P1))
    g = np.sin(2.0 * X[:, 0]) + 0.5 * np.cos(1.5 * X[:, 6])
    Y = 0.3 * rng.normal(size=(N, D))
    Y[:, 0] = g + 0.05 * rng.normal(size=N)
    Y[:, 1] = -g + 0.05 * rng.normal(size=N)
    cfg = MOGPConfig(narx=NARX1, restarts=1, max_iter=15, max_iter_independent=20, seed=0)
    m = MOGP(cfg).fit((X, Y))
    probe = MOGP(cfg)
    probe._set_data(X, Y)
    h0 = probe.initial_hyper(np.random.default_rng(0))
    nll0 = exact_nll(probe.data, h0, True)
    nll_fit = m.nll()
    assert np.isfinite(nll_fit) and nll_fit < nll0 - 1.0
    assert nll_fit == pytest.approx(exact_nll(m.data, m.hyper, True), rel=1e-12)
    assert len(m.history) > 5
    S = m.hyper.S[0].numpy()
    assert S[0] * S[1] < 0
    assert abs(S[0]) > 0.3 and abs(S[1]) > 0.3
    # the coupled model predicts the shared function well at new inputs
    Xs = rng.uniform(-1, 1, size=(40, P1))
    gs = np.sin(2.0 * Xs[:, 0]) + 0.5 * np.cos(1.5 * Xs[:, 6])
    mu = m.predict(Xs)["mean"].numpy()
    assert np.sqrt(np.mean((mu[:, 0] - gs) ** 2)) < 0.3 * gs.std()
    assert np.sqrt(np.mean((mu[:, 1] + gs) ** 2)) < 0.3 * gs.std()
    assert np.all(np.isfinite(m.hyper.noise.numpy())) and np.all(m.hyper.noise.numpy() >= cfg.noise_floor * 0.999)
