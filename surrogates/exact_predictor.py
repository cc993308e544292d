"""The prediction engine of trained exact MOGPs: cached training-side factors, explicit L^-1.

:class:`surrogates.exact_gp.ExactInference` predicts (``predict``, ``predict_mean``,
``mean_jacobian``) through :class:`ExactPredictor` whenever the model uses the ``"all"`` layout
(every output sees the same regressor) and so has symmetric blocks; other exact models keep its
general block code. The formulas are those of ``docs/mogp-math.md`` section 7.1:

    mean                    mu_*  = K_* alpha
    latent covariance       S_f*  = k_** - V^T V,      V = L^-1 K_*^T     (D x D per point)
    mean Jacobian           d mu_d / dx = - sum_e sum_i alpha_ei k_de(x, x_i) C_de^-1 (x - x_i)

What is cached, once per trained model:

- the kernel blocks (c, d, e) that can be non-zero, with d <= e only: with the ``"all"``
  layout and the symmetric convolved kernel (C_de = C_ed, P_de = P_ed), k_de(x, X) = k_ed(x, X),
  so 21 blocks give all 36 (6 for independent GPs);
- the scaled training inputs X / sqrt(C_de) and their squared norms, per block;
- **L^-1, explicitly**, in row panels ``L^-1[i0:i1, :i1]``. A single test point needs
  V = L^-1 K_*^T with D = 6 right-hand sides. A triangular solve (``trsv``/``trsm``) runs that
  as a sequential, memory-bound sweep (3.4 ms at paper size, n = 3984, 2 threads); the same
  product as a few matrix products over the panels reads the same 64 MB in parallel
  (1.8 ms). The panels hold L^-1's lower triangle plus ~17 % of the upper one. From
  ``SOLVE_ROWS`` test rows on (free runs evaluating their naive covariances in one batch,
  Monte Carlo particles) the work is compute-bound, and one ``trsm`` with the Cholesky factor
  does it with no overhang: 15 % faster than the panels on the experiment-4 naive free run.

Precision: V from the explicit inverse agrees with the triangular solve to about 3e-8 of the
posterior variance at paper size (measured on the experiment-4 model, whose noise sits at
its 1e-6 floor), against 5e-9 between the solve and ``cholesky_solve``; a triangular inverse
is computed to about the accuracy of a solve (Higham 2002, ch. 8). ``tests/test_mogp.py``
checks the engine against the general block code (``tests/helpers.py``, ``block_code``).
"""

from __future__ import annotations

import torch

#: rows of test inputs whose kernel blocks are built together (keeps the (K, rows, N) temporaries in cache)
CHUNK = 32
#: rows of the L^-1 panels
PANEL = 512
#: test rows from which V = L^-1 K_*^T is one triangular solve with the Cholesky factor (BLAS-3
#: ``trsm``, compute-bound, no panel overhang) rather than products with the panels
#: (memory-bound, which pays only while L^-1 is read for a few right-hand sides)
SOLVE_ROWS = 16


class ExactPredictor:
    """Cached exact-GP predictor for the ``"all"`` layout (see the module docstring).

    :param X: training regressors (N, p), the same for every output
    :param comps: kernel components [(C (D, D, p), P (D, D))] of :func:`surrogates.kernels.components`
    :param alpha: K_y^-1 y, stacked output-major (D N,)
    :param L: Cholesky factor of K_y: (D N, D N) if ``coupled``, else (D, N, N), one per output
    :param kss: prior covariance k_** (D, D)
    :param coupled: False for the independent-GP baseline (no cross-covariances)
    """

    def __init__(self, X: torch.Tensor, comps: list, alpha: torch.Tensor, L: torch.Tensor, kss: torch.Tensor,
                 coupled: bool) -> None:
        N, p = X.shape
        D = kss.shape[0]
        dev = X.device
        self.D, self.N, self.p = D, N, p
        blocks = [(C[d, e], P[d, e], d, e) for C, P in comps for d in range(D) for e in range(d, D)
                  if float(P[d, e]) != 0.0]
        self.s = torch.stack([torch.rsqrt(b[0]) for b in blocks])  # (K, p)
        self.Cinv = torch.stack([1.0 / b[0] for b in blocks])  # (K, p)
        self.P = torch.stack([b[1] for b in blocks])  # (K,)
        self.d = torch.tensor([b[2] for b in blocks], device=dev)
        self.e = torch.tensor([b[3] for b in blocks], device=dev)
        self.off = self.d != self.e
        # Z[e, :, :, d] = k_de = k_ed, summed over the components: pair_sum (pairs, K) adds up the
        # blocks of each pair d <= e (None when every pair is exactly one block, the Q = 1 case),
        # pair_T[e, d] is the pair's row
        pd, pe = torch.triu_indices(D, D, device=dev)
        pair_sum = ((self.d[None] == pd[:, None]) & (self.e[None] == pe[:, None])).to(torch.float64)
        one_each = bool((pair_sum.sum(1) == 1).all())  # every block has d <= e, so then K = pairs
        self.pair_sum = None if one_each else pair_sum
        pair = torch.empty(D, D, dtype=torch.long, device=dev)
        pair[pd, pe] = pair[pe, pd] = pair_sum.argmax(1) if one_each else torch.arange(len(pd), device=dev)
        self.pair_T = pair.T.contiguous()
        # mean: block k's two contributions (to outputs d and e) summed per output by one product
        self.to_out = torch.zeros(len(blocks), 2, D, dtype=torch.float64, device=dev)
        self.to_out[torch.arange(len(blocks), device=dev), 0, self.d] = 1.0
        self.to_out[self.off.nonzero()[:, 0], 1, self.e[self.off]] = 1.0
        self.to_out = self.to_out.reshape(-1, D)
        Xs = X[None] * self.s[:, None, :]  # (K, N, p)
        self.XsT = Xs.transpose(1, 2).contiguous()  # (K, p, N)
        self.half_Xn = -0.5 * (Xs * Xs).sum(-1)  # (K, N)
        alpha = alpha.reshape(D, N)
        # mean weights: block (d, e) adds P alpha_e to output d and, if d != e, P alpha_d to output e
        A = torch.stack([alpha[self.e], torch.where(self.off[:, None], alpha[self.d], 0.0)], dim=2)  # (K, N, 2)
        self.A = A * self.P[:, None, None]
        self.X = X
        self.coupled = coupled
        self.kss = kss
        eye = torch.eye(L.shape[-1], dtype=L.dtype, device=dev).expand_as(L)
        Linv = torch.linalg.solve_triangular(L, eye, upper=False)
        self.L = L
        if coupled:
            n = Linv.shape[0]
            self.panels = [(i0, min(n, i0 + PANEL), Linv[i0:min(n, i0 + PANEL), :min(n, i0 + PANEL)].contiguous())
                           for i0 in range(0, n, PANEL)]
        else:
            self.Linv = Linv  # (D, N, N)

    # ------------------------------------------------------------------ kernel
    def _exp_blocks(self, x: torch.Tensor) -> torch.Tensor:
        """exp(-1/2 |x - X_i|^2_{C_de}) for every cached block: (K, B, N) (without P)."""
        xs = x[None] * self.s[:, None, :]  # (K, B, p)
        xn = (xs * xs).sum(-1)  # (K, B)
        # -1/2 (|x|^2 + |X|^2 - 2 x.X), the -1/2 (a power of two: exact) folded into the terms
        arg = torch.baddbmm((-0.5 * xn)[:, :, None] + self.half_Xn[:, None, :], xs, self.XsT)
        return arg.clamp_max_(0.0).exp_()

    def _mean_from(self, E: torch.Tensor) -> torch.Tensor:
        """Mean (B, D) from the block exponentials (K, B, N)."""
        S = torch.bmm(E, self.A)  # (K, B, 2): contributions to outputs d and e
        return S.transpose(0, 1).reshape(E.shape[1], -1) @ self.to_out

    def _solve(self, Z: torch.Tensor) -> torch.Tensor:
        """V = L^-1 Z for Z (D N, m): panel by panel for a few columns, else one ``trsm``."""
        if Z.shape[1] >= SOLVE_ROWS * self.D:
            return torch.linalg.solve_triangular(self.L, Z, upper=False)
        V = torch.empty_like(Z)
        for i0, i1, panel in self.panels:
            torch.mm(panel, Z[:i1], out=V[i0:i1])
        return V

    # ------------------------------------------------------------------ API
    @torch.no_grad()
    def predict_mean(self, X: torch.Tensor) -> torch.Tensor:
        """Predictive mean (B, D) at regressors ``X`` (B, p)."""
        if not X.shape[0]:
            return torch.zeros(0, self.D, dtype=torch.float64, device=self.X.device)
        if X.shape[0] <= CHUNK:
            return self._mean_from(self._exp_blocks(X))
        return torch.cat([self._mean_from(self._exp_blocks(X[i:i + CHUNK])) for i in range(0, X.shape[0], CHUNK)])

    @torch.no_grad()
    def predict(self, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean (B, D) and latent covariance k_** - V^T V (B, D, D) at regressors ``X`` (B, p)."""
        B, D, N = X.shape[0], self.D, self.N
        E = self._exp_blocks(X)  # (K, B, N)
        mean = self._mean_from(E)
        E.mul_(self.P[:, None, None])
        Et = E.transpose(1, 2)  # (K, N, B)
        if not self.coupled:  # one GP per output: D factors, variances only
            Kd = torch.zeros(D, N, B, dtype=E.dtype, device=E.device)
            Kd.index_add_(0, self.d, Et)
            V = torch.bmm(self.Linv, Kd)  # (D, N, B)
            return mean, torch.diag_embed(self.kss.diagonal()[None] - (V * V).sum(1).T)
        if self.pair_sum is not None:
            Et = (self.pair_sum @ E.reshape(E.shape[0], -1)).reshape(-1, B, N).transpose(1, 2)
        Z = Et[self.pair_T].permute(0, 2, 3, 1)  # [e, i, b, d] = k_de(x_b, X_i)
        V = self._solve(Z.reshape(D * N, B * D)).reshape(D * N, B, D)
        return mean, self.kss[None] - torch.einsum("nbd,nbe->bde", V, V)

    @torch.no_grad()
    def mean_jacobian(self, X: torch.Tensor) -> torch.Tensor:
        """d mean / d regressor (B, D, p), analytic: -sum_e sum_i alpha_ei k_de(x, x_i) C_de^-1 (x - x_i)."""
        B = X.shape[0]
        E = self._exp_blocks(X)  # (K, B, N)
        J = torch.zeros(B, self.D, self.p, dtype=E.dtype, device=E.device)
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
