"""Sparse inference of the convolved MOGP: PITC and FITC with inducing points on the latent.

``docs/mogp-math.md`` section 8. :class:`PITCInference` and :class:`FITCInference` are the
two sparse :class:`~surrogates.inference.Inference` objects of :class:`surrogates.mogp.MOGP`;
what they share is in :class:`SparseInference` and in the functions of this module:

- cross-covariances K_fu, K_uu in the gg standardised scaling (section 8.1);
- the PITC (block-diagonal per output) and FITC (diagonal) marginal likelihood in the whitened
  Woodbury form, B = I + V Sigma'^-1 V^T with V = L_uu^-1 K_uf, with its hand-derived gradient
  (the sparse analogue of the W trick, :func:`sparse_nll`; ``tests/helpers.py`` keeps the
  plain-autograd version it is tested against);
- the PITC start from the per-output GPs its exact diagonal blocks are (:func:`independent_nll`);
- prediction in whitened coordinates, PITC with the test value in its output's block (PIC).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from .inference import IndependentStage, Inference, TrainingData, not_trained, prior
from .kernels import Hyper, components, cross_blocks, prior_cov
from .kernels import _sqdist as _sq
from .linalg import LOG_2PI, robust_cholesky

Tensor = torch.Tensor


# ----------------------------------------------------------------------------- kernels (section 8.1)
def kfu_params(h: Hyper) -> list[tuple[Tensor, Tensor]]:
    """Per latent q: the prefactors S_dq prod_j (2l^2+lu^2)^1/4 lu^1/2 / (l^2+lu^2)^1/2 (D,)
    and the squared widths C = l^2 + lu^2 (D, p) of k_{f_d u_q}."""
    assert h.ell_u is not None, "K_fu needs the latent widths (gg)"
    out = []
    for q in range(h.Q):
        l2, lu2 = h.ell[q] ** 2, h.ell_u[q] ** 2  # (D, p), (p,)
        C = l2 + lu2
        logc = (0.25 * torch.log(2 * l2 + lu2) + 0.25 * torch.log(lu2) - 0.5 * torch.log(C)).sum(-1)  # (D,)
        out.append((h.S[q] * torch.exp(logc), C))
    return out


def Kfu(X: Tensor, h: Hyper, Z: Tensor) -> Tensor:
    """k_{f_d u_q}(x, z) = S_dq prod_j (2l^2+lu^2)^1/4 lu^1/2 / (l^2+lu^2)^1/2 exp(-1/2 sum (x-z)^2/(l^2+lu^2))."""
    D, N, p = X.shape
    cols = []
    for q, (coef, C) in enumerate(kfu_params(h)):
        s = torch.rsqrt(C)[:, None, :]
        K = coef[:, None, None] * torch.exp(-0.5 * _sq(X * s, Z[q][None] * s))  # (D, N, M)
        cols.append(K.reshape(D * N, -1))
    return torch.cat(cols, dim=1)


def Kuu(h: Hyper, Z: Tensor) -> Tensor:
    """K_uu (QM, QM): block-diagonal over the latents, exp(-1/2 sum (z-z')^2/lu^2)."""
    assert h.ell_u is not None, "K_uu needs the latent widths (gg)"
    return torch.block_diag(*[torch.exp(-0.5 * _sq(Z[q] / h.ell_u[q], Z[q] / h.ell_u[q])) for q in range(h.Q)])


def sparse_blocks(X: Tensor, h: Hyper, Z: Tensor, with_kff: bool = True) -> tuple["Tensor | None", Tensor, Tensor]:
    """Diagonal blocks K_{f_d f_d} (D, N, N) (or None), K_fu (DN, QM), K_uu (QM, QM) (section 8.1).

    :param X: inputs (D, N, p)
    :param h: hyperparameters (gg)
    :param Z: inducing inputs (Q, M, p)
    :param with_kff: also the diagonal blocks of K_ff
    """
    Kff_d = cross_blocks(X, X, components(h, coupled=True), diagonal_only=True) if with_kff else None
    return Kff_d, Kfu(X, h, Z), Kuu(h, Z)


def inducing_inputs(X: np.ndarray, M: int, Q: int, rng: np.random.Generator,
                    device: "torch.device | str" = "cpu") -> Tensor:
    """Inducing inputs on each latent (Q, M', p), M' = min(M, N): k-means++ seeded centres of
    the training inputs ``X`` (N, p), refined by 10 Lloyd iterations (NumPy, on the host);
    fixed during training; returned on ``device``."""
    M = min(M, X.shape[0])
    centres = [X[rng.integers(X.shape[0])]]
    d2 = ((X - centres[0]) ** 2).sum(1)
    for _ in range(M - 1):
        i = rng.choice(X.shape[0], p=d2 / d2.sum()) if d2.sum() > 0 else rng.integers(X.shape[0])
        centres.append(X[i])
        d2 = np.minimum(d2, ((X - X[i]) ** 2).sum(1))
    Z = np.array(centres)
    for _ in range(10):  # Lloyd iterations
        lab = ((X[:, None, :] - Z[None]) ** 2).sum(-1).argmin(1)
        for m in range(M):
            if (lab == m).any():
                Z[m] = X[lab == m].mean(0)
    return torch.as_tensor(np.tile(Z, (Q, 1, 1)), device=device)


# ----------------------------------------------------------------------------- likelihood (section 8.2)
def sparse_nll(data: TrainingData, h: Hyper, Z: Tensor, pitc: bool, need_grad: bool = False) -> float:
    """PITC/FITC NLL with a hand-derived gradient: the sparse analogue of the W trick.

    Whitened Woodbury form: V = L_uu^-1 K_uf (QM x n), so Q = K_fu K_uu^-1 K_uf = V^T V and
    K~ = V^T V + Lam with Lam = bd(K_ff - Q) + Sigma (bd: the diagonal blocks for PITC, the
    diagonal for FITC). With B = I + V Lam^-1 V^T (eigenvalues >= 1; far better conditioned
    than A = K_uu + K_uf Lam^-1 K_fu, measured cond 6e4 against 1e12-1e14 at paper size):

        log|K~| = log|Lam| + log|B|,   y^T K~^-1 y = y^T Lam^-1 y - |L_B^-1 V Lam^-1 y|^2.

    Gradient, with W = K~^-1 - alpha alpha^T and R = W - bd(W):

        dNLL = sum(R V^T L_uu^-1 * dK_fu) - 1/2 sum(L_uu^-T V R V^T L_uu^-1 * dK_uu)
               + 1/2 sum(bd(W) * dK_ff) + 1/2 sum_d tr(W_dd) dsigma_d^2

    where W V^T = Lam^-1 V^T B^-1 - alpha (V alpha)^T and, per output block,
    W_dd V_d^T = Lam_d^-1 V_d^T (I - B^-1 V_d Lam_d^-1 V_d^T) - alpha_d (V_d alpha_d)^T: no n x n
    matrix; PITC forms W_dd = Lam_d^-1 - Lam_d^-1 V_d^T B^-1 V_d Lam_d^-1 - alpha_d alpha_d^T
    (N x N) for dK_ff. The weights G on the kernel matrices are contracted with the analytic
    derivatives of the SE blocks, sum(G * dK) = sum(G * E) dP + P / (2 C_j^2) sum(G * E * tau_j^2) dC_j
    with sum(H tau_j^2) = sum_i x_ij^2 (H 1)_i + sum_m z_mj^2 (1^T H)_m - 2 x_j^T H z_j, so
    autograd only sees the small prefactor / squared-width tensors and K_uu: no Cholesky,
    solve or N x N element-wise op is taped.

    :param data: the training set
    :param h: hyperparameters (gg: with latent widths)
    :param Z: inducing inputs (Q, M, p)
    :param pitc: Lam block-diagonal per output (PITC) or diagonal (FITC)
    :param need_grad: accumulate dNLL/dh in ``h``'s leaves
    :returns: the NLL
    """
    D, N, p = data.X.shape
    n = D * N
    X = data.X
    fu = kfu_params(h)  # [(prefactor (D,), C (D, p))] per latent, tracked
    comps = components(h, coupled=True)  # K_ff components, tracked
    Kuu_ = Kuu(h, Z)  # (QM, QM), tracked (small)
    idx = torch.arange(D, device=X.device)
    with torch.no_grad():
        y = data.y
        Efu = []
        for q, (_coef, C) in enumerate(fu):
            sc = torch.rsqrt(C.detach())[:, None, :]
            Efu.append(torch.exp(-0.5 * _sq(X * sc, Z[q][None] * sc)))  # (D, N, M)
        parts = [(coef.detach()[:, None, None] * E).reshape(n, -1) for (coef, _), E in zip(fu, Efu)]
        Kfu_ = parts[0] if len(parts) == 1 else torch.cat(parts, 1)
        M = Kfu_.shape[1]
        Luu, _ = robust_cholesky(Kuu_.detach().clone(), name="K_uu")
        V = torch.linalg.solve_triangular(Luu, Kfu_.T, upper=False)  # (M, n): Q = V^T V
        if pitc:
            Eff, Lam = diag_blocks(X, comps)
            Vd = V.reshape(M, D, N).transpose(0, 1)  # (D, M, N)
            Lam.baddbmm_(Vd.transpose(1, 2), Vd, alpha=-1.0)  # K_ff,dd - Q_dd
            Lam.diagonal(dim1=1, dim2=2).add_(h.noise.detach()[:, None])
            for d in range(D):
                Lam[d] = robust_cholesky(Lam[d], name=f"Sigma'[{d}]")[0]
            Ls = Lam  # (D, N, N) Cholesky factors of the Lam_d
            del Lam
            logdet_lam = 2.0 * torch.log(Ls.diagonal(dim1=1, dim2=2)).sum()
            # Lam_d^-1 [I, V_d^T, y_d] in one batched solve (see chol_inverse for why no potri)
            R = torch.cholesky_solve(torch.cat([torch.eye(N, dtype=y.dtype, device=y.device).expand(D, N, N),
                                                Vd.transpose(1, 2),
                                                y.reshape(D, N, 1)], 2), Ls)
            del Ls
            Li, LVd = R[:, :, :N], R[:, :, N:N + M]  # Lam_d^-1, Lam_d^-1 V_d^T (D, N, M)
            LV = LVd.reshape(n, M)
            Sy = R[:, :, -1].reshape(n)
        else:
            lam_raw = prior_cov(comps).detach().diagonal().repeat_interleave(N) - (V * V).sum(0)
            mask = (lam_raw > 0).to(y.dtype)  # where clamped, Lam_ii = noise: no gradient into K_ff, Q
            lam = lam_raw.clamp_min(0.0) + h.noise.detach().repeat_interleave(N)
            logdet_lam = torch.log(lam).sum()
            LV = V.T / lam[:, None]
            Sy = y / lam
        Bm = V @ LV
        Bm.diagonal().add_(1.0)
        LB, _ = robust_cholesky(Bm, name="B")
        c = torch.linalg.solve_triangular(LB, (V @ Sy)[:, None], upper=False)  # L_B^-1 V Lam^-1 y
        logdet = logdet_lam + 2.0 * torch.log(LB.diagonal()).sum()
        nll = 0.5 * n * LOG_2PI + 0.5 * (logdet + y @ Sy - c.square().sum())
        if not need_grad:
            return float(nll)
        alpha = Sy - LV @ torch.linalg.solve_triangular(LB.T, c, upper=True)[:, 0]  # K~^-1 y
        Bi = chol_inverse(LB)
        LVBi = LV @ Bi
        Va = V @ alpha
        Rv = LVBi - torch.outer(alpha, Va)  # W V^T
        if pitc:
            ad = alpha.reshape(D, N)
            LVBid = LVBi.reshape(D, N, M)
            T = Vd @ LVd  # (D, M, M): V_d Lam_d^-1 V_d^T
            WbdV = LVd - LVBid @ T - ad[:, :, None] * (Vd @ ad[:, :, None]).transpose(1, 2)  # W_dd V_d^T
            Rv -= WbdV.reshape(n, M)
            Wdd = Li.baddbmm_(torch.cat([LVBid, ad[:, :, None]], 2),
                              torch.cat([LVd, ad[:, :, None]], 2).transpose(1, 2), alpha=-1.0)  # (D, N, N): W_dd
            g_noise = 0.5 * Wdd.diagonal(dim1=1, dim2=2).sum(-1)
            g_ff = diag_block_weights(X, comps, Eff, Wdd)
            del Eff, Wdd, Li, R
        else:
            w = 1.0 / lam - (LVBi * LV).sum(1) - alpha * alpha  # diag(W)
            Rv -= (mask * w)[:, None] * V.T
            g_noise = 0.5 * w.reshape(D, N).sum(1)
            g_kss = 0.5 * (mask * w).reshape(D, N).sum(1)
        RBt = torch.linalg.solve_triangular(Luu.T, Rv.T, upper=True).T  # R K_fu K_uu^-1 = Rv L_uu^-1
        VR = torch.linalg.solve_triangular(Luu.T, V @ Rv, upper=True)  # L_uu^-T V R V^T
        G_uu = torch.linalg.solve_triangular(Luu.T, VR.T, upper=True)  # L_uu^-T V R V^T L_uu^-1 (symmetric)
        G_uu = -0.25 * (G_uu + G_uu.T)
        Mq = M // len(fu)
        g_fu = []  # (dNLL/dprefactor (D,), dNLL/dC (D, p)) per latent
        for q, ((coef, C), E) in enumerate(zip(fu, Efu)):
            H = E.mul_(RBt[:, q * Mq:(q + 1) * Mq].reshape(D, N, Mq))  # G_fu * E
            Zq = Z[q]
            tau2 = (X * X * H.sum(2)[:, :, None]).sum(1) + H.sum(1) @ (Zq * Zq) - 2.0 * (X * (H @ Zq)).sum(1)
            g_fu.append((H.sum((1, 2)), 0.5 * coef.detach()[:, None] * tau2 / C.detach() ** 2))
    s = (G_uu * Kuu_).sum() + (g_noise * h.noise).sum()
    for (coef, C), (g_c, g_C) in zip(fu, g_fu):
        s = s + (g_c * coef).sum() + (g_C * C).sum()
    if pitc:
        for (C, Pm), (g_P, g_C) in zip(comps, g_ff):
            s = s + (g_P * Pm[idx, idx]).sum() + (g_C * C[idx, idx]).sum()
    else:
        s = s + (g_kss * prior_cov(comps).diagonal()).sum()
    if s.requires_grad:
        s.backward()
    return float(nll)



def diag_blocks(X: Tensor, comps: list[tuple[Tensor, Tensor]]) -> tuple[list[Tensor], Tensor]:
    """SE factors E (D, N, N) of the diagonal blocks k_dd(X_d, X_d) per component, and the
    blocks sum_c P_dd E (D, N, N); no autograd."""
    idx = torch.arange(X.shape[0], device=X.device)
    Eff, K = [], None
    with torch.no_grad():
        for C, Pm in comps:
            sc = torch.rsqrt(C.detach()[idx, idx])[:, None, :]
            E = torch.exp(-0.5 * _sq(X * sc, X * sc))
            Eff.append(E)
            blk = Pm.detach()[idx, idx][:, None, None] * E
            K = blk if K is None else K + blk
    assert K is not None
    return Eff, K



def diag_block_weights(X: Tensor, comps: list[tuple[Tensor, Tensor]], Eff: list[Tensor],
                       W: Tensor) -> list[tuple[Tensor, Tensor]]:
    """For the weights 1/2 W (D, N, N, symmetric) on the diagonal blocks, per component
    (dNLL/dP_dd (D,), dNLL/dC_dd (D, p)): 1/2 sum(W * E) and P / (4 C^2) sum(W * E * tau^2).
    Overwrites the E in ``Eff``."""
    idx = torch.arange(X.shape[0], device=X.device)
    X2 = X * X
    out = []
    with torch.no_grad():
        for (C, Pm), E in zip(comps, Eff):
            H = E.mul_(W)
            h1 = H.sum(2)  # (D, N); H is symmetric
            tau2 = 2.0 * (X2 * h1[:, :, None]).sum(1) - 2.0 * ((H @ X) * X).sum(1)  # sum H tau_j^2 (D, p)
            out.append((0.5 * h1.sum(1), 0.25 * Pm.detach()[idx, idx][:, None] * tau2 / C.detach()[idx, idx] ** 2))
    return out



def independent_nll(h: Hyper, X: Tensor, Y: Tensor) -> float:
    """NLL of one exact GP per output (the uncoupled model: the diagonal blocks k_dd only) on
    inputs X (D, N, p) and targets Y (N, D), with the W-trick gradient contracted analytically
    as in :func:`sparse_nll` (W_d = K_d^-1 - alpha_d alpha_d^T); the first stage of PITC
    training. With the gg kernel only C_dd = 2 l_d^2 + lu^2 enters, so it is fitted in the
    ggwhite form (``ell_u`` None). Gradients accumulate in ``h``'s leaves; returns the NLL."""
    D, N, _ = X.shape
    comps = components(h, coupled=False)
    idx = torch.arange(D, device=X.device)
    with torch.no_grad():
        Eff, K = diag_blocks(X, comps)
        K.diagonal(dim1=1, dim2=2).add_(h.noise.detach()[:, None])
        for d in range(D):
            K[d] = robust_cholesky(K[d], name=f"K_y[{d}]")[0]
        y = Y.T.reshape(D, N, 1)
        R = torch.cholesky_solve(torch.cat([torch.eye(N, dtype=y.dtype, device=y.device).expand(D, N, N), y], 2), K)
        alpha = R[:, :, -1]
        nll = 0.5 * (y[:, :, 0] * alpha).sum() + torch.log(K.diagonal(dim1=1, dim2=2)).sum() + 0.5 * D * N * LOG_2PI
        del K
        W = R[:, :, :N].baddbmm_(alpha[:, :, None], alpha[:, None, :], alpha=-1.0)  # K_d^-1 - alpha alpha^T
        g_noise = 0.5 * W.diagonal(dim1=1, dim2=2).sum(-1)
        g_ff = diag_block_weights(X, comps, Eff, W)
        del Eff, W, R
    s = (g_noise * h.noise).sum()
    for (C, Pm), (g_P, g_C) in zip(comps, g_ff):
        s = s + (g_P * Pm[idx, idx]).sum() + (g_C * C[idx, idx]).sum()
    if s.requires_grad:
        s.backward()
    return float(nll)


def chol_inverse(L: Tensor) -> Tensor:
    """(L L^T)^-1 by ``cholesky_solve`` on the identity (triangular solves, level-3 BLAS).
    ``torch.cholesky_inverse`` (MKL potri) is faster on an idle machine (4.8 against 8.9 ms
    at N = 664) but was measured 100x slower (0.8 s at N = 664, 2 threads) whenever another
    process shares the 2 cores; the solves stay at about 25 ms."""
    return torch.cholesky_solve(torch.eye(L.shape[-1], dtype=L.dtype, device=L.device), L)


# ----------------------------------------------------------------------------- prediction factors
@dataclass(frozen=True)
class SparseFactors:
    """The Woodbury pieces of PITC / FITC at one set of hyperparameters (section 8.2), from
    :func:`sparse_factors`: Sigma~ = V^T V + Lambda, Lambda = bd(K_ff - Q_ff) + Sigma.

    :param Luu: chol(K_uu + jitter I) (QM, QM)
    :param V: L_uu^-1 K_uf (QM, D N): Q_ff = V^T V
    :param logdet: log|Lambda|
    :param lam: FITC: the diagonal of Lambda (D N,); None for PITC
    :param lam_chol: PITC: Cholesky factors of the output blocks Lambda_d (D, N, N); None for FITC
    """

    Luu: Tensor
    V: Tensor
    logdet: Tensor
    lam: "Tensor | None" = None
    lam_chol: "Tensor | None" = None

    def solve(self, B: Tensor) -> Tensor:
        """Lambda^-1 B for B (D N,) or (D N, m)."""
        if self.lam is not None:
            return B / (self.lam if B.ndim == 1 else self.lam[:, None])
        assert self.lam_chol is not None
        L = self.lam_chol
        D, N = L.shape[0], L.shape[1]
        B2 = B.reshape(D, N, -1)
        return torch.cat([torch.cholesky_solve(B2[d], L[d]) for d in range(D)]).reshape(B.shape)


def sparse_factors(data: TrainingData, h: Hyper, Z: Tensor, pitc: bool) -> SparseFactors:
    """:class:`SparseFactors` at ``h`` (no autograd).

    PITC: Lambda = blockdiag_d[K_{f_d f_d} - Q_dd] + Sigma (D factorisations of N x N);
    FITC: Lambda = diag[K_ff - Q_ff] + Sigma, computed without any N x N matrix (O(D N M^2)).

    :param data: the training set
    :param h: hyperparameters (gg)
    :param Z: inducing inputs (Q, M, p)
    :param pitc: PITC (else FITC)
    """
    D, N = data.D, data.N
    Kff_d, Kfu_, Kuu_ = sparse_blocks(data.X, h, Z, with_kff=pitc)
    Luu, _ = robust_cholesky(Kuu_.detach().clone(), name="K_uu")
    V = torch.linalg.solve_triangular(Luu, Kfu_.T, upper=False)  # (QM, DN): Q_ff = V^T V
    if not pitc:
        kss = prior_cov(components(h, coupled=True)).diagonal().repeat_interleave(N)
        lam = (kss - (V * V).sum(0)).clamp_min(0.0) + h.noise.repeat_interleave(N)
        return SparseFactors(Luu, V, torch.log(lam).sum(), lam=lam)
    assert Kff_d is not None
    Vd = V.reshape(V.shape[0], D, N)
    Ls, logdet = [], torch.zeros((), dtype=V.dtype, device=V.device)
    for d in range(D):
        # dtype: a 0-d float64 tensor times a float32 eye is float32 (rounded the noise to 3e-8)
        Sd = Kff_d[d] - Vd[:, d].T @ Vd[:, d] + h.noise[d] * torch.eye(N, dtype=Kff_d.dtype, device=Kff_d.device)
        Ld, _ = robust_cholesky(Sd, name=f"Sigma'[{d}]")
        Ls.append(Ld)
        logdet = logdet + 2.0 * torch.log(Ld.diagonal()).sum()
    return SparseFactors(Luu, V, logdet, lam_chol=torch.stack(Ls))


@dataclass(frozen=True)
class WhitenedFactors:
    """What sparse prediction caches, in whitened coordinates (a = L_uu^-1 k_u*, V = L_uu^-1 K_uf):
    B = I + V Sigma'^-1 V^T = L_B L_B^T and w~ = B^-1 V Sigma'^-1 y, so that mu_* = a^T w~ and
    K_*u A^-1 K_u* = |L_B^-1 a|^2 (A = K_uu + K_uf Sigma'^-1 K_fu = L_uu B L_uu^T).
    A itself has condition numbers of 1e12-1e14 at paper size, and a jitter large enough to
    factorise it swamps K_uu; B is a Gram matrix plus I, well conditioned by construction.

    :param hyper: the hyperparameters
    :param comps: their kernel components [(C, P)], detached
    :param kss: prior covariance k_** (D, D)
    :param Luu: chol(K_uu) (QM, QM)
    :param LB: chol(B) (QM, QM)
    :param w: w~ (QM,)
    """

    hyper: Hyper
    comps: list[tuple[Tensor, Tensor]]
    kss: Tensor
    Luu: Tensor
    LB: Tensor
    w: Tensor


@dataclass(frozen=True)
class PICFactors:
    """PITC's test-block factors (see :class:`PITCInference`), with Lambda_d the output blocks.

    :param beta: Lambda^-1 (y - K_fu w), per output (D, N)
    :param V: the V_d = L_uu^-1 K_{u f_d} (D, QM, N)
    :param P: Lambda_d^-1 V_d^T (D, N, QM)
    :param L: chol(Lambda_d) (D, N, N)
    :param G: V Lambda^-1 V^T (QM, QM)
    """

    beta: Tensor
    V: Tensor
    P: Tensor
    L: Tensor
    G: Tensor


# ----------------------------------------------------------------------------- inference objects
class SparseInference(Inference):
    """What PITC and FITC share: the inducing inputs, the likelihood and the whitened factors.

    :param data: the training set
    :param coupled: False drops the cross-covariances of the prior k_** (the likelihood is the
        coupled one either way)
    :param num_inducing: inducing points per latent (at most the training rows)
    :param Q: number of latent functions
    """

    latent = True
    #: Lambda block-diagonal per output (PITC) or diagonal (FITC)
    pitc: ClassVar[bool]

    def __init__(self, data: TrainingData, coupled: bool, num_inducing: int, Q: int) -> None:
        super().__init__(data, coupled)
        self.num_inducing = num_inducing
        self.Q = Q
        #: inducing inputs (Q, M, p), fixed by :meth:`prepare` or :meth:`load_tensors`
        self.Z: "Tensor | None" = None
        #: the factors of :meth:`precompute` (None before)
        self.factors: "WhitenedFactors | None" = None
        self._inverses: "tuple[Tensor, Tensor] | None" = None
        self._mean_weights: "Tensor | None" = None  # beta = L_uu^-T w~ (FITC means)

    def prepare(self, rng: np.random.Generator) -> None:
        """The inducing inputs: :func:`inducing_inputs` of the training inputs."""
        self.Z = inducing_inputs(self.data.X[0].cpu().numpy(), self.num_inducing, self.Q, rng, self.data.device)

    def _inducing(self) -> Tensor:
        if self.Z is None:
            raise RuntimeError("no inducing inputs: call prepare() or load_tensors() first")
        return self.Z

    def nll(self, h: Hyper, need_grad: bool = False) -> float:
        return sparse_nll(self.data, h, self._inducing(), self.pitc, need_grad)

    def _whitened(self, h: Hyper) -> tuple[SparseFactors, Tensor, Tensor]:
        """Cache the :class:`WhitenedFactors` at ``h``; returns the :class:`SparseFactors`,
        Sigma'^-1 V^T (n, M) and V Sigma'^-1 V^T (M, M), the whitened K_uf Sigma'^-1 K_fu."""
        comps, kss = prior(h, self.coupled)
        with torch.no_grad():
            f = sparse_factors(self.data, h, self._inducing(), self.pitc)
            V = f.V
            Pt = f.solve(V.T)  # Sigma'^-1 V^T (n, M)
            Sy = f.solve(self.data.y)
            G = V @ Pt
            G = 0.5 * (G + G.T)
            LB, _ = robust_cholesky(G + torch.eye(G.shape[0], dtype=G.dtype, device=G.device),
                                    name="I + V Sigma'^-1 V^T")
            w = torch.cholesky_solve((V @ Sy)[:, None], LB)[:, 0]
        self.factors = WhitenedFactors(h, comps, kss, f.Luu, LB, w)
        self._inverses = None
        self._mean_weights = None
        return f, Pt, G

    def _triangular_inverses(self) -> tuple[Tensor, Tensor]:
        """(L_uu^-1, L_B^-1), computed once per factorisation: a prediction then multiplies by
        them (one level-3 product each) instead of solving two triangular systems with D B right
        sides -- 8-15x faster for the batched planning predictions (``benchmarks/bench_horizon.py``,
        256 x 24 rollouts), the same numbers to rounding (the solves apply the same inverses)."""
        if self._inverses is None:
            f = self._ready()
            eye = torch.eye(f.Luu.shape[0], dtype=f.Luu.dtype, device=f.Luu.device)
            self._inverses = (torch.linalg.solve_triangular(f.Luu, eye, upper=False),
                              torch.linalg.solve_triangular(f.LB, eye, upper=False))
        return self._inverses

    def _ready(self) -> WhitenedFactors:
        if self.factors is None:
            raise not_trained()
        return self.factors

    def _whiten(self, Xs: Tensor) -> Tensor:
        """a = L_uu^-1 k_u* for inputs (D, B, p): (B, D, M)."""
        f = self._ready()
        D, B, _ = Xs.shape
        Ksu = Kfu(Xs, f.hyper, self._inducing()).reshape(D * B, -1)  # rows (d, b)
        a = Ksu @ self._triangular_inverses()[0].T  # (L_uu^-1 K_u*)^T, (D B, M)
        return a.reshape(D, B, -1).transpose(0, 1)

    def tensors(self) -> dict[str, Tensor]:
        """The inducing inputs, ``Z``."""
        return {"Z": self._inducing()}

    def tensor_names(self) -> tuple[str, ...]:
        return ("Z",)

    def load_tensors(self, tensors: dict[str, Tensor]) -> None:
        """The inducing inputs ``Z`` (Q, M, p), 1 <= M <= N, finite.

        :param tensors: a model file's tensors
        :raises KeyError: no ``Z``
        :raises ValueError: ``Z`` of the wrong shape or type, or with NaN or inf
        """
        Z = tensors["Z"]
        N, p = self.data.N, self.data.p
        if not (isinstance(Z, Tensor) and Z.is_floating_point()):
            raise ValueError(f"tensor 'Z' (inducing inputs) must be floating point, got {getattr(Z, 'dtype', Z)}")
        if Z.ndim != 3 or Z.shape[0] != self.Q or Z.shape[2] != p or not 1 <= Z.shape[1] <= N:
            raise ValueError(f"tensor 'Z' (inducing inputs) has shape {tuple(Z.shape)}, expected ({self.Q}, M, {p}) "
                             f"with 1 <= M <= {N}")
        if not bool(torch.isfinite(Z).all()):
            raise ValueError("tensor 'Z' (inducing inputs) holds NaN or inf")
        self.Z = Z.to(device=self.data.device, dtype=torch.float64)


class FITCInference(SparseInference):
    """FITC: Lambda = diag(K_ff - Q_ff) + Sigma (section 8.2), no stage 1 (see
    :meth:`PITCInference.independent_stage`)."""

    name = "fitc"
    pitc = False

    def precompute(self, h: Hyper) -> None:
        self._whitened(h)

    def predict_mean(self, Xs: Tensor) -> Tensor:
        """k_*u L_uu^-T w~: with beta = L_uu^-T w~ computed once per factorisation, one
        matrix-vector product per prediction instead of whitening every k_*u first (the
        planners' means-only rollouts spend most of their GP time here)."""
        f = self._ready()
        if self._mean_weights is None:
            self._mean_weights = self._triangular_inverses()[0].T @ f.w
        D, B, _ = Xs.shape
        Ksu = Kfu(Xs, f.hyper, self._inducing()).reshape(D * B, -1)  # rows (d, b)
        return (Ksu @ self._mean_weights).reshape(D, B).T

    def predict(self, Xs: Tensor) -> tuple[Tensor, Tensor]:
        """Section 8.2 in whitened coordinates (see :class:`WhitenedFactors`)."""
        f = self._ready()
        D, B, _ = Xs.shape
        a = self._whiten(Xs)  # (B, D, M)
        c = (a.reshape(B * D, -1) @ self._triangular_inverses()[1].T).reshape(B, D, -1)  # (L_B^-1 a)^T
        cov_f = f.kss[None] - a @ a.transpose(1, 2) + c @ c.transpose(1, 2)  # k** - Q** + K*u A^-1 Ku*
        return a @ f.w, cov_f


class PITCInference(SparseInference):
    """PITC, predictions PIC (section 8.2; see :meth:`precompute`).

    :param data: the training set
    :param coupled: see :class:`SparseInference`
    :param num_inducing: inducing points per latent
    :param Q: number of latent functions
    """

    name = "pitc"
    pitc = True
    #: stage 1 fits the independent GPs on at most this many regressor rows (every k-th row)
    stage1_rows = 400
    #: share of the smallest effective squared width min_d (2 l_dj^2 + lu_j^2) given to the latent
    #: when the stage-1 (ggwhite) widths are split into smoothing and latent widths
    latent_share = 0.5

    def __init__(self, data: TrainingData, coupled: bool, num_inducing: int, Q: int) -> None:
        super().__init__(data, coupled, num_inducing, Q)
        #: the test-block factors of :meth:`precompute` (None before)
        self.pic: "PICFactors | None" = None

    def independent_stage(self, max_iter: int) -> "IndependentStage | None":
        """Stage 1 of PITC training, the counterpart of the exact model's uncoupled stage; None
        (skipped) for ``max_iter`` 0.

        The PITC covariance keeps every diagonal block exact (Q_dd + K_dd - Q_dd), so its
        per-output marginals are those of independent GPs with the squared widths
        C_dd = 2 l_d^2 + lu^2: fit these (ggwhite form, :func:`independent_nll`) on at most
        :attr:`stage1_rows` rows, then split C_dd into lu^2 = share * min_d C_dd and
        l_d^2 = (C_dd - lu^2) / 2 (the model then takes the coupling signs from the leading
        eigenvector of the target covariance).

        At paper size (stage 1: 117 evaluations on 332 rows, ~3 s) this start is at NLL -15697
        (the median-heuristic start: -8049) and 40 PITC iterations reach -16014, against -15740
        from the median heuristic (about -15918 after 300). Not used for FITC: the fitted widths
        differ so much between outputs that the standardised K_fu nearly vanishes (its width
        factor prod_j (2 l^2 + lu^2)^1/4 lu^1/2 / (l^2 + lu^2)^1/2 leaves max |K_fu| ~ 3e-6), and
        FITC, whose diagonal blocks are not exact, then sits on a flat plateau (NLL +2827; L-BFGS
        stops after 20 evaluations).
        """
        if max_iter <= 0:
            return None
        step = max(1, math.ceil(self.data.N / self.stage1_rows))
        Xs, Ys = self.data.X[:, ::step].contiguous(), self.data.Y[::step].contiguous()
        share = self.latent_share

        def ggwhite(h: Hyper) -> Hyper:  # the same C_dd: lt^2 = l^2 + lu^2 / 2
            assert h.ell_u is not None
            lt = torch.sqrt(h.ell ** 2 + 0.5 * h.ell_u[:, None, :] ** 2)
            return Hyper(lt, h.S, h.noise, None, h.ind_var, h.ind_ell)

        def split(h: Hyper) -> Hyper:
            c = 2.0 * h.ell ** 2  # (Q, D, p)
            lu2 = share * c.min(dim=1).values  # (Q, p)
            ell = torch.sqrt((c - lu2[:, None, :]) / 2.0)
            return Hyper(ell, h.S, h.noise, torch.sqrt(lu2), h.ind_var, h.ind_ell)

        return IndependentStage(lambda hh: independent_nll(hh, Xs, Ys), start=ggwhite, finish=split)

    def precompute(self, h: Hyper) -> None:
        """The whitened factors and those of the test blocks (PIC).

        PITC's blocks are the outputs: Lambda = blockdiag_d(K_{f_d f_d} - Q_dd + sigma_d^2 I).
        The inducing-only predictor of section 8.2 (mu_* = K_*u w) treats a test value
        f_d(x_*) as a block of its own, so only K_fu's 200 inducing points carry the data to
        it; in 27 dimensions they do not, and that predictor misses even the training targets
        (one-step RMSE ~0.5 on experiment 4's first half). As in the partially independent
        conditional (PIC) of Snelson & Ghahramani (AISTATS 2007), f_d(x_*) here joins block d,
        whose covariances with it are exact, k_dd(x_*, X), and its covariances with the other
        blocks stay Q_*f. With e_d = k_dd(x_*, X) - Q_{*d, f_d} (nonzero in block d only),
        C = Q_ff + Lambda and w = A^-1 K_uf Lambda^-1 y, A = K_uu + K_uf Lambda^-1 K_fu:

            mu_*d      = K_{*d,u} w + e_d . beta_d,             beta = Lambda^-1 (y - K_fu w)
            Sigma_*    = k_** - a^T C^-1 a,                     a_d = K_fu c_d + e_d,  c_d = K_uu^-1 k_{u,*d}
            a^T C^-1 a = c^T G c + c^T H + H^T c + diag(|L_d^-1 e_d|^2) - R^T A^-1 R

        with G = K_uf Lambda^-1 K_fu, H_d = (Lambda^-1 K_fu)_d^T e_d and R = G c + H (derived
        here by Woodbury; ``tests/test_mogp.py`` checks it against the dense formulas).
        Everything is evaluated in the whitened coordinates of :class:`WhitenedFactors`
        (c -> a = L_uu^-1 k_u*, K_fu -> V^T, G -> V Lambda^-1 V^T, A -> B). Training (the PITC
        likelihood) is unchanged.
        """
        f, Pt, G = self._whitened(h)
        D, N = self.data.D, self.data.N
        M = f.V.shape[0]
        assert f.lam_chol is not None
        with torch.no_grad():
            beta = f.solve(self.data.y - f.V.T @ self._ready().w).reshape(D, N)
        self.pic = PICFactors(beta, f.V.reshape(M, D, N).transpose(0, 1).contiguous(), Pt.reshape(D, N, M),
                              f.lam_chol, G)

    def _pic(self) -> PICFactors:
        if self.pic is None:
            raise not_trained()
        return self.pic

    def _pic_terms(self, Xs: Tensor, a: Tensor) -> tuple[Tensor, Tensor]:
        """e_d = k_dd(x_*, X) - Q_{*d, f_d} = k_dd(x_*, X) - a_d^T V_d (D, B, N) and the block
        mean term e_d . beta_d (B, D), from the whitened a (B, D, M)."""
        pic = self._pic()
        own = cross_blocks(Xs, self.data.X, self._ready().comps, diagonal_only=True)  # (D, B, N)
        e = torch.baddbmm(own, a.transpose(0, 1), pic.V, beta=1.0, alpha=-1.0)
        return e, torch.bmm(e, pic.beta[:, :, None])[..., 0].T

    def predict_mean(self, Xs: Tensor) -> Tensor:
        a = self._whiten(Xs)
        return a @ self._ready().w + self._pic_terms(Xs, a)[1]

    def predict(self, Xs: Tensor) -> tuple[Tensor, Tensor]:
        """Section 8.2 in whitened coordinates, with PIC test blocks (see :meth:`precompute`)."""
        f, pic = self._ready(), self._pic()
        D, B, _ = Xs.shape
        a = self._whiten(Xs)  # (B, D, M)
        mean = a @ f.w
        e, block_mean = self._pic_terms(Xs, a)
        H = torch.bmm(e, pic.P).transpose(0, 1)  # V_d Lambda_d^-1 e_d (B, D, M)
        u = torch.linalg.solve_triangular(pic.L, e.transpose(1, 2), upper=False)  # L_d^-1 e_d (D, N, B)
        aG = a @ pic.G
        S1 = aG @ a.transpose(1, 2) + a @ H.transpose(1, 2) + H @ a.transpose(1, 2) \
            + torch.diag_embed((u * u).sum(1).T)
        R = torch.linalg.solve_triangular(f.LB, (aG + H).reshape(B * D, -1).T, upper=False).T.reshape(B, D, -1)
        return mean + block_mean, f.kss[None] - S1 + R @ R.transpose(1, 2)
