"""Convolved squared-exponential multi-output kernel, standardised form (torch, float64).

Devices: every function computes on the device of its inputs (:mod:`surrogates.device`).

Model (Alvarez & Lawrence, JMLR 2011, eqs. 7-9): f_d(x) = sum_q int G_dq(x - z) u_q(z) dz with
Gaussian smoothing kernels of widths l_{q,d,j} and SE latents u_q of widths lu_{q,j}. In the
standardised ("gg") form of ``docs/mogp-math.md`` section 3, with the latent variance
fixed to 1, one latent contributes to block (d, e)::

    C_de,j = l_dj^2 + l_ej^2 + lu_j^2
    k_de(tau) = S_d S_e prod_j sqrt( sqrt((2 l_dj^2 + lu_j^2)(2 l_ej^2 + lu_j^2)) / C_de,j )
                * exp(-1/2 sum_j tau_j^2 / C_de,j)

so k_dd(0) = S_d^2. With lu = 0 this is the white-noise-latent ("ggwhite") kernel
(section 4.1); with one latent and exact inference the two span the same family (section 4.2),
so exact models use ggwhite and the sparse models (which need a latent to put inducing points
on) use gg. Sensitivities S_{q,d} are signed, so couplings can be negative. An optional
independent SE term per output (multigp's ``includeInd``) adds s_d^2 exp(-1/2 sum tau^2/m_dj^2)
to the diagonal blocks only. ``coupled=False`` zeroes every cross block: one independent GP per
output through the same code (the baseline).

Everything is expressed as a list of *components*, each a pair (C, P): per-block squared widths
C (D, D, p) and prefactors P (D, D); the kernel is sum_c P_de exp(-1/2 sum_j tau_j^2 / C_de,j).
Blocks are built by scaling the inputs by 1/sqrt(C_de) and one matrix product each (section
5.1): never an N x N x p tensor.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

Tensor = torch.Tensor


@dataclass
class Hyper:
    """Hyperparameters in natural units (tensors, float64).

    :param ell: smoothing widths l (Q, D, p)
    :param S: sensitivities (Q, D), signed
    :param noise: noise variances sigma_d^2 (D,)
    :param ell_u: latent widths (Q, p); None means the white-noise latent (ggwhite)
    :param ind_var: independent-term variances s_d^2 (D,) or None
    :param ind_ell: independent-term widths m (D, p) or None
    """

    ell: Tensor
    S: Tensor
    noise: Tensor
    ell_u: "Tensor | None" = None
    ind_var: "Tensor | None" = None
    ind_ell: "Tensor | None" = None

    @property
    def D(self) -> int:
        return int(self.S.shape[1])

    @property
    def Q(self) -> int:
        return int(self.S.shape[0])


def components(h: Hyper, coupled: bool = True) -> list[tuple[Tensor, Tensor]]:
    """The kernel as (C (D, D, p), P (D, D)) components (see the module docstring)."""
    comps = []
    D = h.D
    eye = torch.eye(D, dtype=h.S.dtype, device=h.S.device)
    for q in range(h.Q):
        l2 = h.ell[q] ** 2  # (D, p)
        lu2 = torch.zeros_like(l2[0]) if h.ell_u is None else h.ell_u[q] ** 2  # (p,)
        C = l2[:, None, :] + l2[None, :, :] + lu2  # C_de,j
        a = 2.0 * l2 + lu2  # 2 l_dj^2 + lu_j^2
        # log of prod_j sqrt(sqrt(a_dj a_ej) / C_dej)
        log_w = 0.25 * (torch.log(a)[:, None, :] + torch.log(a)[None, :, :]).sum(-1) - 0.5 * torch.log(C).sum(-1)
        P = h.S[q][:, None] * h.S[q][None, :] * torch.exp(log_w)
        if not coupled:
            P = P * eye
        comps.append((C, P))
    if h.ind_var is not None and h.ind_ell is not None:
        m2 = h.ind_ell ** 2  # (D, p)
        C = torch.ones(D, D, m2.shape[1], dtype=m2.dtype, device=m2.device)
        C = C * m2[:, None, :]  # only the diagonal blocks matter (P is diagonal)
        comps.append((C, torch.diag(h.ind_var)))
    return comps


def _sqdist(A: Tensor, B: Tensor) -> Tensor:
    """Batched squared distances |a - b|^2 = |a|^2 + |b|^2 - 2 a.b, clamped at 0."""
    d2 = (A * A).sum(-1)[..., :, None] + (B * B).sum(-1)[..., None, :] - 2.0 * A @ B.transpose(-1, -2)
    return d2.clamp_min(0.0)


def cross_blocks(X1: Tensor, X2: Tensor, comps: list[tuple[Tensor, Tensor]], diagonal_only: bool = False) -> Tensor:
    """Kernel blocks between two input sets.

    :param X1: inputs (D, N1, p): output d's regressors in row block d (layout "all" repeats X)
    :param X2: inputs (D, N2, p)
    :param comps: from :func:`components`
    :param diagonal_only: only the d = e blocks (independent GPs): returns (D, N1, N2)
    :returns: (D, D, N1, N2) with block [d, e] = k_de(X1_d, X2_e)
    """
    out = None
    for C, P in comps:
        if diagonal_only:
            idx = torch.arange(C.shape[0], device=C.device)
            Cd, Pd = C[idx, idx], P[idx, idx]  # (D, p), (D,)
            s = torch.rsqrt(Cd)[:, None, :]
            blk = Pd[:, None, None] * torch.exp(-0.5 * _sqdist(X1 * s, X2 * s))
        else:
            s = torch.rsqrt(C)[:, :, None, :]  # (D, D, 1, p)
            A = X1[:, None] * s  # (D, D, N1, p): X1_d / sqrt(C_de)
            B = X2[None, :] * s  # (D, D, N2, p): X2_e / sqrt(C_de)
            blk = P[:, :, None, None] * torch.exp(-0.5 * _sqdist(A, B))
        out = blk if out is None else out + blk
    assert out is not None, "no kernel components"
    return out


def upper_pairs(D: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices (d, e) with d <= e: the D (D + 1) / 2 distinct blocks of a symmetric K (on the
    CPU: loops read them; :func:`pair_blocks` moves them to the inputs' device)."""
    d, e = torch.triu_indices(D, D, device="cpu")
    return d, e


def pair_blocks(X: torch.Tensor, comps: list[tuple[Tensor, Tensor]], d: Tensor, e: Tensor) -> Tensor:
    """Training blocks k_de(X_d, X_e) for the listed pairs only: (len(d), N, N)."""
    out = None
    d, e = d.to(X.device), e.to(X.device)
    for C, P in comps:
        s = torch.rsqrt(C[d, e])[:, None, :]  # (Pn, 1, p)
        blk = P[d, e][:, None, None] * torch.exp(-0.5 * _sqdist(X[d] * s, X[e] * s))
        out = blk if out is None else out + blk
    assert out is not None, "no kernel components"
    return out


def assemble_symmetric(blocks: Tensor, d: Tensor, e: Tensor, D: int) -> Tensor:
    """Stacked (D N, D N) matrix from the upper-triangle blocks (len(d), N, N)."""
    N = blocks.shape[-1]
    K = torch.empty(D, N, D, N, dtype=blocks.dtype, device=blocks.device)
    for k in range(len(d)):
        i, j = int(d[k]), int(e[k])
        K[i, :, j, :] = blocks[k]
        if i != j:
            K[j, :, i, :] = blocks[k].T
    return K.reshape(D * N, D * N)


def prior_cov(comps: list[tuple[Tensor, Tensor]]) -> Tensor:
    """k_** (D, D): the kernel at zero lag (the same at every input)."""
    total = comps[0][1].clone()
    for _, P in comps[1:]:
        total = total + P
    return total


def assemble(blocks: Tensor) -> Tensor:
    """(D, D, N1, N2) blocks -> the stacked (D N1, D N2) matrix, output-major."""
    D1, D2, N1, N2 = blocks.shape
    return blocks.permute(0, 2, 1, 3).reshape(D1 * N1, D2 * N2)


def mean_jacobian(x: Tensor, X: Tensor, alpha: Tensor, comps: list[tuple[Tensor, Tensor]],
                  coupled: bool = True) -> Tensor:
    """Analytic d mu_d / d x for test inputs (section 7.1).

    d mu_d/dx = - sum_e sum_i alpha_{e,i} k_de(x, x_i) C_de^-1 (x - x_i)

    :param x: test inputs (B, D, p) (output d's regressor in row d)
    :param X: training inputs (D, N, p)
    :param alpha: K_y^-1 y reshaped (D, N)
    :returns: (B, D, p): derivative of mean d w.r.t. output d's own input vector
    """
    B = x.shape[0]
    D, N, p = X.shape
    J = torch.zeros(B, D, p, dtype=x.dtype, device=x.device)
    for C, P in comps:
        for d in range(D):
            es = range(D) if coupled else (d,)
            for e in es:
                if P[d, e] == 0:
                    continue
                s = torch.rsqrt(C[d, e])  # (p,)
                k = P[d, e] * torch.exp(-0.5 * _sqdist(x[:, d] * s, X[e] * s))  # (B, N)
                w = k * alpha[e]  # (B, N)
                J[:, d] -= (x[:, d] * w.sum(1, keepdim=True) - w @ X[e]) / C[d, e]
    return J
