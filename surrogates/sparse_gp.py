"""Sparse inference of the convolved MOGP: PITC and FITC with inducing points on the latent.

``reference/mogp-math.md`` section 8. :class:`SparseGP` holds the sparse half of
:class:`surrogates.mogp.MOGP` (which inherits it), so that one model class and one API serve
exact and sparse inference:

- cross-covariances K_fu, K_uu in the gg standardised scaling (section 8.1);
- the PITC (block-diagonal per output) and FITC (diagonal) marginal likelihood in the whitened
  Woodbury form, B = I + V Sigma'^-1 V^T with V = L_uu^-1 K_uf, and its hand-derived gradient
  (the sparse analogue of the W trick), with the plain-autograd version kept as its reference;
- the PITC start from the per-output GPs its exact diagonal blocks are;
- prediction in whitened coordinates, PITC with the test value in its output's block (PIC).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .kernels import Hyper, _sqdist as _sq, components, cross_blocks, prior_cov
from .linalg import LOG_2PI, _differentiable_cholesky, robust_cholesky


class SparseGP:
    """PITC / FITC methods of :class:`surrogates.mogp.MOGP` (a mixin: it uses the model's
    ``X``, ``y``, ``Z``, ``config``, ``hyper``, ``comps``, ``_optimise`` and ``_package``)."""

    def _nll_sparse(self, h: Hyper, Z: torch.Tensor) -> torch.Tensor:
        """PITC/FITC negative log marginal likelihood (Woodbury form, section 8.2), plain autograd:
        the reference for :meth:`_nll_sparse_w`, which training uses.

        Whitened: with V = L_uu^-1 K_uf and B = I + V Sigma'^-1 V^T (= L_uu^-1 A L_uu^-T),
        log|K~| = log|Sigma'| + log|B| and y^T K~^-1 y = y^T Sigma'^-1 y - |L_B^-1 V Sigma'^-1 y|^2.
        B is far better conditioned than A = K_uu + K_uf Sigma'^-1 K_fu, whose relative jitter
        (1e-8 of a diagonal of order 1e5 at paper size) swamped K_uu's small eigenvalues and moved
        the NLL by hundreds of nats."""
        _, _, _, V, solve, logdet, _ = self._sparse_factors(h, Z)
        Sy = solve(self.y)
        B = V @ solve(V.T) + torch.eye(V.shape[0], dtype=V.dtype)
        LB = _differentiable_cholesky(B, "B")
        c = torch.linalg.solve_triangular(LB, (V @ Sy)[:, None], upper=False)
        logdet = logdet + 2.0 * torch.log(LB.diagonal()).sum()
        return 0.5 * self.y.numel() * LOG_2PI + 0.5 * (logdet + self.y @ Sy - c.square().sum())

    def _nll_sparse_w(self, h: Hyper, Z: torch.Tensor, need_grad: bool = True) -> float:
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
        solve or N x N element-wise op is taped. If ``need_grad``, gradients accumulate in
        ``h``'s leaves; returns the NLL.
        """
        D, N, p = self.X.shape
        n = D * N
        X = self.X
        pitc = self.config.inference == "pitc"
        fu = self._kfu_params(h)  # [(prefactor (D,), C (D, p))] per latent, tracked
        comps = components(h, coupled=True)  # K_ff components, tracked
        Kuu = self._Kuu(h, Z)  # (QM, QM), tracked (small)
        idx = torch.arange(D)
        with torch.no_grad():
            y = self.y
            Efu = []
            for q, (coef, C) in enumerate(fu):
                sc = torch.rsqrt(C.detach())[:, None, :]
                Efu.append(torch.exp(-0.5 * _sq(X * sc, Z[q][None] * sc)))  # (D, N, M)
            Kfu_ = [(coef.detach()[:, None, None] * E).reshape(n, -1) for (coef, _), E in zip(fu, Efu)]
            Kfu_ = Kfu_[0] if len(Kfu_) == 1 else torch.cat(Kfu_, 1)
            M = Kfu_.shape[1]
            Luu, _ = robust_cholesky(Kuu.detach().clone(), name="K_uu")
            V = torch.linalg.solve_triangular(Luu, Kfu_.T, upper=False)  # (M, n): Q = V^T V
            if pitc:
                Eff, Lam = self._diag_blocks(X, comps)
                Vd = V.reshape(M, D, N).transpose(0, 1)  # (D, M, N)
                Lam.baddbmm_(Vd.transpose(1, 2), Vd, alpha=-1.0)  # K_ff,dd - Q_dd
                Lam.diagonal(dim1=1, dim2=2).add_(h.noise.detach()[:, None])
                for d in range(D):
                    Lam[d] = robust_cholesky(Lam[d], name=f"Sigma'[{d}]")[0]
                Ls, Lam = Lam, None  # (D, N, N) Cholesky factors of the Lam_d
                logdet_lam = 2.0 * torch.log(Ls.diagonal(dim1=1, dim2=2)).sum()
                # Lam_d^-1 [I, V_d^T, y_d] in one batched solve (see _chol_inverse for why no potri)
                R = torch.cholesky_solve(torch.cat([torch.eye(N, dtype=y.dtype).expand(D, N, N), Vd.transpose(1, 2),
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
            Bi = self._chol_inverse(LB)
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
                g_ff = self._diag_block_weights(X, comps, Eff, Wdd)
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
        s = (G_uu * Kuu).sum() + (g_noise * h.noise).sum()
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

    @staticmethod
    def _diag_blocks(X: torch.Tensor, comps: list) -> tuple[list[torch.Tensor], torch.Tensor]:
        """SE factors E (D, N, N) of the diagonal blocks k_dd(X_d, X_d) per component, and the
        blocks sum_c P_dd E (D, N, N); no autograd."""
        idx = torch.arange(X.shape[0])
        Eff, K = [], None
        with torch.no_grad():
            for C, Pm in comps:
                sc = torch.rsqrt(C.detach()[idx, idx])[:, None, :]
                E = torch.exp(-0.5 * _sq(X * sc, X * sc))
                Eff.append(E)
                blk = Pm.detach()[idx, idx][:, None, None] * E
                K = blk if K is None else K + blk
        return Eff, K

    @staticmethod
    def _diag_block_weights(X: torch.Tensor, comps: list, Eff: list[torch.Tensor], W: torch.Tensor) -> list:
        """For the weights 1/2 W (D, N, N, symmetric) on the diagonal blocks, per component
        (dNLL/dP_dd (D,), dNLL/dC_dd (D, p)): 1/2 sum(W * E) and P / (4 C^2) sum(W * E * tau^2).
        Overwrites the E in ``Eff``."""
        idx = torch.arange(X.shape[0])
        X2 = X * X
        out = []
        with torch.no_grad():
            for (C, Pm), E in zip(comps, Eff):
                H = E.mul_(W)
                h1 = H.sum(2)  # (D, N); H is symmetric
                tau2 = 2.0 * (X2 * h1[:, :, None]).sum(1) - 2.0 * ((H @ X) * X).sum(1)  # sum H tau_j^2 (D, p)
                out.append((0.5 * h1.sum(1), 0.25 * Pm.detach()[idx, idx][:, None] * tau2 / C.detach()[idx, idx] ** 2))
        return out

    def _nll_independent_w(self, h: Hyper, X: torch.Tensor, Y: torch.Tensor) -> float:
        """NLL of one exact GP per output (the uncoupled model: the diagonal blocks k_dd only) on
        inputs X (D, N, p) and targets Y (N, D), with the W-trick gradient contracted analytically
        as in :meth:`_nll_sparse_w` (W_d = K_d^-1 - alpha_d alpha_d^T); the first stage of sparse
        training. With the gg kernel only C_dd = 2 l_d^2 + lu^2 enters, so it is fitted in the
        ggwhite form (``ell_u`` None). Gradients accumulate in ``h``'s leaves; returns the NLL."""
        D, N, _ = X.shape
        comps = components(h, coupled=False)
        idx = torch.arange(D)
        with torch.no_grad():
            Eff, K = self._diag_blocks(X, comps)
            K.diagonal(dim1=1, dim2=2).add_(h.noise.detach()[:, None])
            for d in range(D):
                K[d] = robust_cholesky(K[d], name=f"K_y[{d}]")[0]
            y = Y.T.reshape(D, N, 1)
            R = torch.cholesky_solve(torch.cat([torch.eye(N, dtype=y.dtype).expand(D, N, N), y], 2), K)
            alpha = R[:, :, -1]
            nll = 0.5 * (y[:, :, 0] * alpha).sum() + torch.log(K.diagonal(dim1=1, dim2=2)).sum() + 0.5 * D * N * LOG_2PI
            del K
            W = R[:, :, :N].baddbmm_(alpha[:, :, None], alpha[:, None, :], alpha=-1.0)  # K_d^-1 - alpha alpha^T
            g_noise = 0.5 * W.diagonal(dim1=1, dim2=2).sum(-1)
            g_ff = self._diag_block_weights(X, comps, Eff, W)
            del Eff, W, R
        s = (g_noise * h.noise).sum()
        for (C, Pm), (g_P, g_C) in zip(comps, g_ff):
            s = s + (g_P * Pm[idx, idx]).sum() + (g_C * C[idx, idx]).sum()
        if s.requires_grad:
            s.backward()
        return float(nll)

    @staticmethod
    def _chol_inverse(L: torch.Tensor) -> torch.Tensor:
        """(L L^T)^-1 by ``cholesky_solve`` on the identity (triangular solves, level-3 BLAS).
        ``torch.cholesky_inverse`` (MKL potri) is faster on an idle machine (4.8 against 8.9 ms
        at N = 664) but was measured 100x slower (0.8 s at N = 664, 2 threads) whenever another
        process shares the 2 cores; the solves stay at about 25 ms."""
        return torch.cholesky_solve(torch.eye(L.shape[-1], dtype=L.dtype), L)

    def _sparse_factors(self, h: Hyper, Z: torch.Tensor):
        """K_fu, K_uu (with the jitter its Cholesky needed), chol(K_uu), V = L_uu^-1 K_uf, a
        solver for Sigma' = D + noise, log|Sigma'| and (PITC) the per-output factors of Sigma'
        (D, N, N), else None.

        PITC: D = blockdiag_d[K_{f_d f_d} - Q_dd] (D factorisations of N x N);
        FITC: D = diag[K_ff - Q_ff], computed without any N x N matrix (O(D N M^2)).
        """
        D, N, _ = self.X.shape
        Kff_d, Kfu, Kuu = self._sparse_blocks(h, Z, with_kff=self.config.inference == "pitc")
        Lj, jit = robust_cholesky(Kuu.detach().clone(), name="K_uu")
        Kuu = Kuu + jit * torch.eye(Kuu.shape[0], dtype=Kuu.dtype)  # the matrix factorised, also used in A
        Luu = torch.linalg.cholesky(Kuu) if Kuu.requires_grad else Lj
        V = torch.linalg.solve_triangular(Luu, Kfu.T, upper=False)  # (QM, DN): Q_ff = V^T V
        noise = h.noise.repeat_interleave(N)
        if self.config.inference == "fitc":
            kss = prior_cov(components(h, coupled=True)).diagonal().repeat_interleave(N)
            diag = (kss - (V * V).sum(0)).clamp_min(0.0) + noise
            return Kfu, Kuu, Luu, V, (lambda B: B / (diag if B.ndim == 1 else diag[:, None])), torch.log(diag).sum(), None
        Vd = V.reshape(V.shape[0], D, N)
        Ls, logdet = [], 0.0
        for d in range(D):
            # dtype: a 0-d float64 tensor times a float32 eye is float32 (rounded the noise to 3e-8)
            Sd = Kff_d[d] - Vd[:, d].T @ Vd[:, d] + h.noise[d] * torch.eye(N, dtype=Kff_d.dtype)
            Ld = _differentiable_cholesky(Sd, f"Sigma'[{d}]")
            Ls.append(Ld)
            logdet = logdet + 2.0 * torch.log(Ld.diagonal()).sum()

        def solve(B: torch.Tensor) -> torch.Tensor:
            B2 = B.reshape(D, N, -1)
            return torch.cat([torch.cholesky_solve(B2[d], Ls[d]) for d in range(D)]).reshape(B.shape)

        return Kfu, Kuu, Luu, V, solve, logdet, torch.stack(Ls)

    def _sparse_blocks(self, h: Hyper, Z: torch.Tensor, with_kff: bool = True):
        """Diagonal blocks K_{f_d f_d} (D, N, N) (or None), K_fu (DN, QM), K_uu (QM, QM) (section 8.1)."""
        Kff_d = cross_blocks(self.X, self.X, components(h, coupled=True), diagonal_only=True) if with_kff else None
        Kfu = self._Kfu(self.X, h, Z)
        return Kff_d, Kfu, self._Kuu(h, Z)

    @staticmethod
    def _kfu_params(h: Hyper) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per latent q: the prefactors S_dq prod_j (2l^2+lu^2)^1/4 lu^1/2 / (l^2+lu^2)^1/2 (D,)
        and the squared widths C = l^2 + lu^2 (D, p) of k_{f_d u_q}."""
        out = []
        for q in range(h.Q):
            l2, lu2 = h.ell[q] ** 2, h.ell_u[q] ** 2  # (D, p), (p,)
            C = l2 + lu2
            logc = (0.25 * torch.log(2 * l2 + lu2) + 0.25 * torch.log(lu2) - 0.5 * torch.log(C)).sum(-1)  # (D,)
            out.append((h.S[q] * torch.exp(logc), C))
        return out

    @staticmethod
    def _Kfu(X: torch.Tensor, h: Hyper, Z: torch.Tensor) -> torch.Tensor:
        """k_{f_d u_q}(x, z) = S_dq prod_j (2l^2+lu^2)^1/4 lu^1/2 / (l^2+lu^2)^1/2 exp(-1/2 sum (x-z)^2/(l^2+lu^2))."""
        D, N, p = X.shape
        cols = []
        for q, (coef, C) in enumerate(SparseGP._kfu_params(h)):
            s = torch.rsqrt(C)[:, None, :]
            K = coef[:, None, None] * torch.exp(-0.5 * _sq(X * s, Z[q][None] * s))  # (D, N, M)
            cols.append(K.reshape(D * N, -1))
        return torch.cat(cols, dim=1)

    def _Kuu(self, h: Hyper, Z: torch.Tensor) -> torch.Tensor:
        """K_uu (QM, QM): block-diagonal over the latents, exp(-1/2 sum (z-z')^2/lu^2)."""
        return torch.block_diag(*[torch.exp(-0.5 * _sq(Z[q] / h.ell_u[q], Z[q] / h.ell_u[q])) for q in range(h.Q)])

    def _inducing(self, rng: np.random.Generator) -> torch.Tensor:
        """Inducing inputs on each latent: k-means++ seeded centres of the training inputs (fixed)."""
        X = self.X[0].numpy()
        M = min(self.config.num_inducing, X.shape[0])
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
        return torch.as_tensor(np.tile(Z, (self.config.Q, 1, 1)))

    def _sparse_start(self, h0: Hyper, rng: np.random.Generator, callback=None) -> Hyper:
        """Stage 1 of sparse training, the counterpart of the exact model's uncoupled stage.

        The PITC covariance keeps every diagonal block exact (Q_dd + K_dd - Q_dd), so its
        per-output marginals are those of independent GPs with the squared widths
        C_dd = 2 l_d^2 + lu^2: fit these (ggwhite form, :meth:`_nll_independent_w`, with
        ``restarts`` starts) on at most ``_sparse_stage1_rows`` rows, then split C_dd into
        lu^2 = share * min_d C_dd and l_d^2 = (C_dd - lu^2) / 2 and take the coupling signs from
        the leading eigenvector of the target covariance.

        At paper size (stage 1: 117 evaluations on 332 rows, ~3 s) this start is at NLL -15697
        (the median-heuristic start: -8049) and 40 PITC iterations reach -16014, against -15740
        from the median heuristic (about -15918 after 300). Not used for FITC: the fitted widths
        differ so much between outputs that the standardised K_fu nearly vanishes (its width
        factor prod_j (2 l^2 + lu^2)^1/4 lu^1/2 / (l^2 + lu^2)^1/2 leaves max |K_fu| ~ 3e-6), and
        FITC, whose diagonal blocks are not exact, then sits on a flat plateau (NLL +2827; L-BFGS
        stops after 20 evaluations).
        """
        D, N, p = self.X.shape
        step = max(1, math.ceil(N / self._sparse_stage1_rows))
        Xs, Ys = self.X[:, ::step].contiguous(), self.Y[::step].contiguous()

        def ggwhite(h: Hyper) -> Hyper:  # the same C_dd: lt^2 = l^2 + lu^2 / 2
            lt = torch.sqrt(h.ell ** 2 + 0.5 * h.ell_u[:, None, :] ** 2)
            return Hyper(lt, h.S, h.noise, None, h.ind_var, h.ind_ell)

        best = None
        for r in range(max(1, self.config.restarts)):
            start = ggwhite(h0 if r == 0 else self.initial_hyper(rng, perturb=0.5))
            h, nll = self._optimise(start, coupled=False, max_iter=self.config.max_iter_independent, callback=callback,
                                    objective=lambda hh: self._nll_independent_w(hh, Xs, Ys))
            if best is None or nll < best[1]:
                best = (h, nll)
        h = best[0]
        c = 2.0 * h.ell ** 2  # (Q, D, p)
        lu2 = self._sparse_latent_share * c.min(dim=1).values  # (Q, p)
        ell = torch.sqrt((c - lu2[:, None, :]) / 2.0)
        return self._with_coupling_signs(Hyper(ell, h.S, h.noise, torch.sqrt(lu2), h.ind_var, h.ind_ell))

    def _precompute_sparse(self, h: Hyper) -> None:
        """Prediction factors of the sparse models, in the whitened coordinates of :meth:`_whitened`;
        for PITC with the test point in its output's block (PIC).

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
        Everything is evaluated in the whitened coordinates of :meth:`_whitened`
        (c -> a = L_uu^-1 k_u*, K_fu -> V^T, G -> V Lambda^-1 V^T, A -> B). Training (the PITC
        likelihood) is unchanged.
        """
        D, N, _ = self.X.shape
        _, _, self.Luu, V, solve, _, Ls = self._sparse_factors(h, self.Z)
        Pt = solve(V.T)  # Sigma'^-1 V^T (n, M)
        G = self._whitened(V, Pt, solve(self.y))
        if self.config.inference == "pitc":
            M = V.shape[0]
            self.pic_beta = solve(self.y - V.T @ self.w_white).reshape(D, N)
            self.pic_V = V.reshape(M, D, N).transpose(0, 1).contiguous()  # V_d (D, M, N)
            self.pic_P, self.pic_L, self.pic_G = Pt.reshape(D, N, M), Ls, G

    def _whitened(self, V: torch.Tensor, Pt: torch.Tensor, Sy: torch.Tensor) -> torch.Tensor:
        """Woodbury factors in whitened coordinates (a = L_uu^-1 k_u*, V = L_uu^-1 K_uf):
        B = I + V Sigma'^-1 V^T = L_B L_B^T and w~ = B^-1 V Sigma'^-1 y, so that
        mu_* = a^T w~ and K_*u A^-1 K_u* = |L_B^-1 a|^2 (A = K_uu + K_uf Sigma'^-1 K_fu = L_uu B L_uu^T).
        A itself has condition numbers of 1e12-1e14 at paper size, and a jitter large enough to
        factorise it swamps K_uu; B is a Gram matrix plus I, well conditioned by construction.

        :param V: (M, n); :param Pt: Sigma'^-1 V^T (n, M); :param Sy: Sigma'^-1 y (n,)
        :returns: V Sigma'^-1 V^T (M, M), the whitened K_uf Sigma'^-1 K_fu
        """
        G = V @ Pt
        G = 0.5 * (G + G.T)
        self.LB, _ = robust_cholesky(G + torch.eye(G.shape[0], dtype=G.dtype), name="I + V Sigma'^-1 V^T")
        self.w_white = torch.cholesky_solve((V @ Sy)[:, None], self.LB)[:, 0]
        return G

    def _whiten(self, Xs: torch.Tensor) -> torch.Tensor:
        """a = L_uu^-1 k_u* for inputs (D, B, p): (B, D, M)."""
        D, B, _ = Xs.shape
        Ksu = self._Kfu(Xs, self.hyper, self.Z).reshape(D * B, -1)  # rows (d, b)
        a = torch.linalg.solve_triangular(self.Luu, Ksu.T, upper=False)  # (M, D B)
        return a.T.reshape(D, B, -1).transpose(0, 1)

    def _pic_terms(self, Xs: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """e_d = k_dd(x_*, X) - Q_{*d, f_d} = k_dd(x_*, X) - a_d^T V_d (D, B, N) and the block
        mean term e_d . beta_d (B, D), from the whitened a (B, D, M)."""
        own = cross_blocks(Xs, self.X, self.comps, diagonal_only=True)  # (D, B, N)
        e = torch.baddbmm(own, a.transpose(0, 1), self.pic_V, beta=1.0, alpha=-1.0)
        return e, torch.bmm(e, self.pic_beta[:, :, None])[..., 0].T

    def _predict_sparse(self, Xs: torch.Tensor, full_cov: bool) -> dict[str, torch.Tensor]:
        """Section 8.2 in whitened coordinates (see :meth:`_whitened`); PITC with PIC blocks."""
        D, B, _ = Xs.shape
        a = self._whiten(Xs)  # (B, D, M)
        mean = a @ self.w_white
        if self.config.inference == "pitc":  # PIC (see _precompute_sparse)
            e, block_mean = self._pic_terms(Xs, a)
            H = torch.bmm(e, self.pic_P).transpose(0, 1)  # V_d Lambda_d^-1 e_d (B, D, M)
            u = torch.linalg.solve_triangular(self.pic_L, e.transpose(1, 2), upper=False)  # L_d^-1 e_d (D, N, B)
            aG = a @ self.pic_G
            S1 = aG @ a.transpose(1, 2) + a @ H.transpose(1, 2) + H @ a.transpose(1, 2) \
                + torch.diag_embed((u * u).sum(1).T)
            R = torch.linalg.solve_triangular(self.LB, (aG + H).reshape(B * D, -1).T, upper=False).T.reshape(B, D, -1)
            return self._package(mean + block_mean, self.kss[None] - S1 + R @ R.transpose(1, 2), full_cov)
        c = torch.linalg.solve_triangular(self.LB, a.reshape(B * D, -1).T, upper=False).T.reshape(B, D, -1)
        cov_f = self.kss[None] - a @ a.transpose(1, 2) + c @ c.transpose(1, 2)  # k** - Q** + K*u A^-1 Ku*
        return self._package(mean, cov_f, full_cov)
