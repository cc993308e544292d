"""A faster prediction path for trained exact MOGPs: same formulas, cached training-side factors.

:class:`~surrogates.mogp.MOGP` builds every kernel block from scratch at each call: it rescales
the whole training set by 1/sqrt(C_de) for all D x D blocks, loops over blocks in Python for
the mean Jacobian, and so spends milliseconds per test point before the triangular solve even
starts. :class:`ExactPredictor` wraps a trained exact model and caches, once:

- the blocks (c, d, e) that can be non-zero, with d <= e only: with the ``"all"`` layout every
  output sees the same regressor, and the convolved kernel is symmetric (C_de = C_ed,
  P_de = P_ed), so k_de(x, X) = k_ed(x, X) and 21 blocks give all 36 (6 for independent GPs);
- the scaled training inputs X / sqrt(C_de) and their squared norms, per block.

Each call then does one batched matrix product for all blocks, one ``exp``, a batched product
with [alpha_e, alpha_d] for the mean, the same triangular solve as the model for the
covariance, and a vectorised analytic Jacobian (``reference/mogp-math.md`` section 7.1). The
squared distances are formed exactly as :func:`surrogates.kernels._sqdist` forms them; only the
summation order differs, so results agree with the model's own methods to rounding
(``tests/test_surrogate_env.py`` checks 1e-10).

Models it does not cover (sparse inference, the ``"own"`` layout, asymmetric components) are
returned unchanged by :func:`fast_predictor`, so callers can always write
``predictor = fast_predictor(model)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .narx import N_OUT

#: rows of test inputs processed together (keeps the (blocks, rows, N) temporaries in cache)
CHUNK = 32


class ExactPredictor:
    """Cached predictor of a trained exact :class:`~surrogates.mogp.MOGP` (``"all"`` layout).

    Exposes the model's prediction API (``predict``, ``predict_mean``, ``mean_jacobian``) and
    its ``narx``, ``scaler``, ``hyper``, ``sample_time``, ``name`` and ``kind``.

    :param model: a trained exact MOGP or independent GP with ``narx.layout == "all"``
    """

    def __init__(self, model: Any) -> None:
        if not supports_fast_path(model):
            raise ValueError("ExactPredictor needs a trained exact MOGP with the 'all' layout and a symmetric kernel")
        self.model = model
        self.narx = model.narx
        self.scaler = model.scaler
        self.hyper = model.hyper
        self.sample_time = getattr(model, "sample_time", None)
        self.name = model.name
        self.kind = model.kind
        D, N, p = model.X.shape
        self.D, self.N, self.p = D, N, p
        X = model.X[0]  # (N, p): the same for every output
        blocks = [(C[d, e], P[d, e], d, e) for C, P in model.comps for d in range(D) for e in range(d, D)
                  if float(P[d, e]) != 0.0]
        self.s = torch.stack([torch.rsqrt(b[0]) for b in blocks])  # (K, p)
        self.Cinv = torch.stack([1.0 / b[0] for b in blocks])  # (K, p)
        self.P = torch.stack([b[1] for b in blocks])  # (K,)
        self.d = torch.tensor([b[2] for b in blocks])
        self.e = torch.tensor([b[3] for b in blocks])
        self.off = self.d != self.e
        Xs = X[None] * self.s[:, None, :]  # (K, N, p)
        self.XsT = Xs.transpose(1, 2).contiguous()  # (K, p, N)
        self.half_Xn = -0.5 * (Xs * Xs).sum(-1)  # (K, N)
        alpha = model.alpha.reshape(D, N)
        # mean weights: block (d, e) adds P alpha_e to output d and, if d != e, P alpha_d to output e
        A = torch.stack([alpha[self.e], torch.where(self.off[:, None], alpha[self.d], 0.0)], dim=2)  # (K, N, 2)
        self.A = A * self.P[:, None, None]
        self.X = X
        self.coupled = bool(model.config.coupled)
        self.L = model.L
        self.kss = model.kss
        self.noise = model.hyper.noise

    # ------------------------------------------------------------------ kernel
    def _exp_blocks(self, x: torch.Tensor) -> torch.Tensor:
        """exp(-1/2 |x - X_i|^2_{C_de}) for every cached block: (K, B, N) (without P)."""
        xs = x[None] * self.s[:, None, :]  # (K, B, p)
        xn = (xs * xs).sum(-1)  # (K, B)
        # -1/2 (|x|^2 + |X|^2 - 2 x.X), the -1/2 (a power of two: exact) folded into the terms
        arg = torch.baddbmm((-0.5 * xn)[:, :, None] + self.half_Xn[:, None, :], xs, self.XsT)
        return arg.clamp_max_(0.0).exp_()

    def _check(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        X = torch.as_tensor(X, dtype=torch.float64)
        if X.ndim != 2 or X.shape[1] != self.narx.n_regressors:
            raise ValueError(f"prediction inputs must have shape (B, {self.narx.n_regressors}), got {tuple(X.shape)}")
        return X

    def _mean_from(self, E: torch.Tensor) -> torch.Tensor:
        """Mean (B, D) from the block exponentials (K, B, N)."""
        S = torch.bmm(E, self.A)  # (K, B, 2): contributions to outputs d and e
        mean = torch.zeros(E.shape[1], self.D, dtype=E.dtype)
        mean.index_add_(1, self.d, S[:, :, 0].T)
        mean.index_add_(1, self.e[self.off], S[self.off, :, 1].T)
        return mean

    # ------------------------------------------------------------------ API
    @torch.no_grad()
    def predict_mean(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        """Predictive mean (B, D) of the scaled next-step velocities."""
        X = self._check(X)
        return torch.cat([self._mean_from(self._exp_blocks(X[i:i + CHUNK])) for i in range(0, X.shape[0], CHUNK)]) \
            if X.shape[0] else torch.zeros(0, self.D, dtype=torch.float64)

    @torch.no_grad()
    def predict(self, X: "np.ndarray | torch.Tensor", full_cov: bool = True) -> dict[str, torch.Tensor]:
        """As :meth:`surrogates.mogp.MOGP.predict`: ``mean``, ``var_f``, ``var_y`` and with
        ``full_cov`` the D x D ``cov_f`` and ``cov_y`` (B, D, D)."""
        X = self._check(X)
        B, D, N = X.shape[0], self.D, self.N
        E = self._exp_blocks(X)  # (K, B, N)
        mean = self._mean_from(E)
        E.mul_(self.P[:, None, None])
        Et = E.transpose(1, 2)  # (K, N, B)
        if not self.coupled:  # one GP per output: D factors L_d (D, N, N), variances only
            Kd = torch.zeros(D, N, B, dtype=E.dtype)
            Kd.index_add_(0, self.d, Et)
            V = torch.linalg.solve_triangular(self.L, Kd, upper=False)  # (D, N, B)
            cov_f = torch.diag_embed(self.kss.diagonal()[None] - (V * V).sum(1).T)
            return self.model._package(mean, cov_f, full_cov)
        Z = torch.zeros(D, N, B, D, dtype=E.dtype)  # [e, i, b, d] = k_de(x_b, X_i)
        Zv = Z.permute(0, 3, 1, 2)  # (e, d, i, b) view
        Zv.index_put_((self.e, self.d), Et, accumulate=True)
        Zv.index_put_((self.d[self.off], self.e[self.off]), Et[self.off], accumulate=True)
        V = torch.linalg.solve_triangular(self.L, Z.reshape(D * N, B * D), upper=False).reshape(D * N, B, D)
        cov_f = self.kss[None] - torch.einsum("nbd,nbe->bde", V, V)
        return self.model._package(mean, cov_f, full_cov)

    @torch.no_grad()
    def mean_jacobian(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        """d mean / d regressor (B, D, p), analytic: -sum_e sum_i alpha_ei k_de(x, x_i) C_de^-1 (x - x_i)."""
        X = self._check(X)
        B = X.shape[0]
        E = self._exp_blocks(X)  # (K, B, N)
        J = torch.zeros(B, self.D, self.p, dtype=E.dtype)
        for col, target, mask in ((0, self.d, None), (1, self.e, self.off)):
            w = E * self.A[:, :, col][:, None, :]  # (K, B, N): P alpha k
            if mask is not None:
                w, target, Cinv = w[mask], target[mask], self.Cinv[mask]
            else:
                Cinv = self.Cinv
            s = w.sum(-1)  # (K', B)
            t = w @ self.X  # (K', B, p)
            contrib = -(s[:, :, None] * X[None] - t) * Cinv[:, None, :]  # (K', B, p)
            J.index_add_(1, target, contrib.transpose(0, 1))
        return J


def supports_fast_path(model: Any) -> bool:
    """True for a trained exact MOGP / independent GP with the ``"all"`` layout and symmetric blocks."""
    config = getattr(model, "config", None)
    if getattr(model, "kind", None) != "mogp" or config is None or getattr(model, "hyper", None) is None:
        return False
    if config.inference != "exact" or model.narx.layout != "all" or not hasattr(model, "alpha"):
        return False
    if model.X.shape[0] != N_OUT or not all(torch.equal(model.X[d], model.X[0]) for d in range(1, N_OUT)):
        return False
    for C, P in model.comps:
        nz = P != 0
        if not torch.equal(P, P.T) or not torch.equal(C[nz], C.transpose(0, 1)[nz]):
            return False
    return True


def fast_predictor(model: Any) -> Any:
    """An :class:`ExactPredictor` for models it supports, else ``model`` itself."""
    if isinstance(model, ExactPredictor):
        return model
    return ExactPredictor(model) if supports_fast_path(model) else model
