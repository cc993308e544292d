"""Exact (Cholesky) inference of the convolved MOGP, as the textbook writes it (Rasmussen &
Williams 2006, Alg. 2.1; ``docs/mogp-math.md`` sections 5-7):

    K_y   = K + blockdiag(sigma_1^2 I, ..., sigma_D^2 I)            stacked output-major, n = D N
    L     = chol(K_y)             (relative jitter 1e-8 mean(diag K), x10 up to 1e-5, with a warning)
    alpha = K_y^-1 y
    NLL   = 1/2 y^T alpha + sum_i log L_ii + n/2 log 2 pi              (section 5.6)
    dNLL/dtheta = 1/2 tr(W dK_y/dtheta),   W = K_y^-1 - alpha alpha^T  (the "W trick")

The gradient uses the W trick: autograd only traverses the kernel construction, never the
Cholesky. The uncoupled model (one GP per output: D factorisations of N x N) is both the
independent-GP baseline and the first stage of training the coupled one.

Prediction (section 7.1): mean K_* alpha, latent covariance k_** - V^T V with V = L^-1 K_*^T,
all D x D per point. Models with the ``"all"`` layout predict through the cached engine of
:mod:`surrogates.exact_predictor` (explicit L^-1 in panels); the general block code below
serves the others (the ``"own"`` layout) and is the reference the engine is tested against.

Leave-one-out (section 7.2): with P = K_y^-1, per time step i the block residuals
r_-i = P_BB^-1 [P y]_B and covariances P_BB^-1.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .exact_predictor import ExactPredictor
from .inference import IndependentStage, Inference, TrainingData, not_trained, prior
from .kernels import Hyper, assemble, assemble_symmetric, components, cross_blocks, pair_blocks, upper_pairs
from .kernels import mean_jacobian as kernel_mean_jacobian
from .linalg import LOG_2PI, robust_cholesky

Tensor = torch.Tensor


def exact_nll(data: TrainingData, h: Hyper, coupled: bool, need_grad: bool = False) -> float:
    """NLL of the exact GP (section 5.6); if ``need_grad``, back-propagates 1/2 sum(W * K_y)
    into ``h``'s leaves (the W trick).

    :param data: the training set
    :param h: hyperparameters
    :param coupled: the coupled model (one n x n factorisation) or the uncoupled one (D of N x N)
    :param need_grad: accumulate dNLL/dh in ``h``'s leaves
    """
    comps = components(h, coupled)
    X, N, D = data.X, data.N, data.D
    if coupled:
        # only the D(D+1)/2 distinct blocks carry gradients; sum(W * K_y) counts the
        # off-diagonal ones twice (W and K_y are symmetric)
        d, e = upper_pairs(D)
        Kb = pair_blocks(X, comps, d, e)
        noise = h.noise.repeat_interleave(N)
        with torch.no_grad():
            Ky = assemble_symmetric(Kb.detach(), d, e, D)
            Ky.diagonal().add_(noise.detach())
            L, _ = robust_cholesky(Ky)
            del Ky
            alpha = torch.cholesky_solve(data.y[:, None], L)[:, 0]
            nll = 0.5 * data.y @ alpha + torch.log(L.diagonal()).sum() + 0.5 * data.y.numel() * LOG_2PI
            if need_grad:
                W = torch.cholesky_inverse(L)
                W.sub_(torch.outer(alpha, alpha))
                Wd = W.reshape(D, N, D, N)
                weight = torch.where(d == e, 1.0, 2.0).to(W.device)[:, None, None]
                Wb = torch.stack([Wd[int(i), :, int(j), :] for i, j in zip(d, e)]) * weight
                Wdiag = W.diagonal().clone()
                del W, Wd
        if need_grad:
            (0.5 * ((Wb * Kb).sum() + (Wdiag * noise).sum())).backward()
        return float(nll)
    # uncoupled: D independent N x N problems
    Kd = cross_blocks(X, X, comps, diagonal_only=True) + h.noise[:, None, None] * torch.eye(N, device=X.device)
    Yd = data.Y.T  # (D, N)
    total = 0.0
    Ws = []
    with torch.no_grad():
        for k in range(D):
            L, _ = robust_cholesky(Kd[k].detach().clone(), name=f"K_y[{k}]")
            alpha = torch.cholesky_solve(Yd[k][:, None], L)[:, 0]
            total += float(0.5 * Yd[k] @ alpha + torch.log(L.diagonal()).sum() + 0.5 * N * LOG_2PI)
            if need_grad:
                Ws.append(torch.cholesky_inverse(L) - torch.outer(alpha, alpha))
    if need_grad:
        (0.5 * (torch.stack(Ws) * Kd).sum()).backward()
    return total


@dataclass(frozen=True)
class ExactFactors:
    """The training-side factors of exact prediction (R&W Alg. 2.1, lines 2-3).

    :param comps: kernel components [(C, P)], detached
    :param kss: prior covariance k_** (D, D)
    :param L: chol(K_y): (D N, D N) if coupled, else (D, N, N), one per output
    :param alpha: K_y^-1 y, stacked output-major (D N,)
    """

    comps: list[tuple[Tensor, Tensor]]
    kss: Tensor
    L: Tensor
    alpha: Tensor


class ExactInference(Inference):
    """Exact inference (see the module docstring).

    :param data: the training set
    :param coupled: False gives the independent-GP baseline (no cross-covariances)
    """

    name = "exact"
    latent = False  # ggwhite: with one latent and exact inference gg spans the same family (section 4.2)

    def __init__(self, data: TrainingData, coupled: bool) -> None:
        super().__init__(data, coupled)
        #: the factors of :meth:`precompute` (None before)
        self.factors: "ExactFactors | None" = None
        #: the prediction engine, built at the first prediction of an ``"all"``-layout model
        self.engine: "ExactPredictor | None" = None
        #: False: every prediction runs the general block code instead of the cached engine (the
        #: engine's reference, what the tests and the surrogate benchmark compare it with)
        self.use_engine = True

    # ------------------------------------------------------------------ training
    @property
    def joint_stage(self) -> bool:
        """The coupled stage runs for the coupled model only: the uncoupled one is stage 1."""
        return self.coupled

    def independent_stage(self, max_iter: int) -> IndependentStage:
        """The uncoupled exact NLL on every row (also with ``max_iter`` 0: it then keeps the start)."""
        return IndependentStage(lambda h: exact_nll(self.data, h, coupled=False, need_grad=True))

    def nll(self, h: Hyper, need_grad: bool = False) -> float:
        return exact_nll(self.data, h, self.coupled, need_grad)

    # ------------------------------------------------------------------ prediction
    def precompute(self, h: Hyper) -> None:
        """Cache L = chol(K_y) and alpha = K_y^-1 y (R&W Alg. 2.1, lines 2-3)."""
        comps, kss = prior(h, self.coupled)
        X, Y, N = self.data.X, self.data.Y, self.data.N
        with torch.no_grad():
            if self.coupled:
                Ky = assemble(cross_blocks(X, X, comps)) + torch.diag(h.noise.repeat_interleave(N))
                L, _ = robust_cholesky(Ky)
                alpha = torch.cholesky_solve(self.data.y[:, None], L)[:, 0]
            else:
                Kd = cross_blocks(X, X, comps, diagonal_only=True) + h.noise[:, None, None] * torch.eye(N, device=X.device)
                Ls = [robust_cholesky(Kd[d], name=f"K_y[{d}]")[0] for d in range(self.data.D)]
                L = torch.stack(Ls)
                alpha = torch.cat([torch.cholesky_solve(Y[:, d:d + 1], Ls[d])[:, 0] for d in range(self.data.D)])
        self.factors = ExactFactors(comps, kss, L, alpha)
        self.engine = None

    def _ready(self) -> ExactFactors:
        if self.factors is None:
            raise not_trained()
        return self.factors

    def prediction_engine(self) -> "ExactPredictor | None":
        """The cached prediction engine, built at the first prediction, or None where it does not
        apply. It needs the ``"all"`` layout: every output then sees the same regressor, and
        :func:`~surrogates.kernels.components` builds symmetric blocks (C_de = C_ed, P_de = P_ed),
        which is what the engine assumes. None while :attr:`use_engine` is False."""
        f = self._ready()
        if not self.use_engine:
            return None
        if self.engine is None and self.data.shared:
            self.engine = ExactPredictor(self.data.X[0], f.comps, f.alpha, f.L, f.kss, bool(self.coupled))
        return self.engine

    def _kstar(self, Xs: Tensor) -> Tensor:
        """Cross-covariance blocks (D, D, B, N), or their diagonal (D, B, N) when uncoupled."""
        return cross_blocks(Xs, self.data.X, self._ready().comps, diagonal_only=not self.coupled)

    def predict_mean(self, Xs: Tensor) -> Tensor:
        """mu_* = K_* alpha (B, D), without the variance's triangular solve."""
        engine = self.prediction_engine()
        if engine is not None:
            return engine.predict_mean(Xs[0])
        alpha = self._ready().alpha.reshape(self.data.D, self.data.N)
        if self.coupled:
            return torch.einsum("debi,ei->bd", self._kstar(Xs), alpha)
        return torch.einsum("dbi,di->bd", self._kstar(Xs), alpha)

    def predict(self, Xs: Tensor) -> tuple[Tensor, Tensor]:
        engine = self.prediction_engine()
        if engine is not None:
            return engine.predict(Xs[0])
        return self._predict_blocks(Xs)

    def _predict_blocks(self, Xs: Tensor) -> tuple[Tensor, Tensor]:
        """Mean (B, D) and latent covariance (B, D, D) from the general kernel blocks (any layout);
        one triangular solve with B D right-hand sides."""
        f = self._ready()
        D, B, _ = Xs.shape
        N = self.data.N
        Ks = self._kstar(Xs)  # (D, D, B, N) coupled, (D, B, N) uncoupled
        if self.coupled:
            mean = torch.einsum("debi,ei->bd", Ks, f.alpha.reshape(D, N))
            KsT = Ks.permute(1, 3, 2, 0).reshape(D * N, B * D)  # columns (b, d)
            V = torch.linalg.solve_triangular(f.L, KsT, upper=False).reshape(D * N, B, D)
            cov_f = f.kss[None] - torch.einsum("nbd,nbe->bde", V, V)
        else:
            mean = torch.einsum("dbi,di->bd", Ks, f.alpha.reshape(D, N))
            V = torch.linalg.solve_triangular(f.L, Ks.transpose(1, 2), upper=False)  # (D, N, B)
            var = f.kss.diagonal()[None] - (V * V).sum(1).T
            cov_f = torch.diag_embed(var)
        return mean, cov_f

    def mean_jacobian(self, Xs: Tensor) -> Tensor:
        """Analytic d mu_d / dx = - sum_e sum_i alpha_ei k_de(x, x_i) C_de^-1 (x - x_i) (section 7.1),
        scattered into the full regressor (B, D, n_out ny + n_in nu)."""
        engine = self.prediction_engine()
        if engine is not None:
            return engine.mean_jacobian(Xs[0])  # "all" layout: the regressor is the input
        f, X, N, cols = self._ready(), self.data.X, self.data.N, self.data.cols
        xs = Xs.permute(1, 0, 2)  # (B, D, p)
        D = self.data.D
        Jd = kernel_mean_jacobian(xs, X, f.alpha.reshape(D, N), f.comps, self.coupled)
        J = torch.zeros(xs.shape[0], D, self.data.X_full.shape[1], dtype=torch.float64, device=xs.device)
        for d in range(D):
            J[:, d, cols[d]] = Jd[:, d]
        return J

    # ------------------------------------------------------------------ diagnostics
    def loo(self) -> dict[str, Tensor]:
        """Closed-form leave-one-time-step-out residuals (N, D) and covariances (N, D, D)
        (``docs/mogp-math.md`` section 7.2, block version)."""
        L, D, N, Y = self._ready().L, self.data.D, self.data.N, self.data.Y
        if self.coupled:
            P = torch.cholesky_inverse(L)
            Py = (P @ self.data.y).reshape(D, N).T  # (N, D)
            dev = L.device
            idx = torch.arange(N, device=dev)[:, None] + N * torch.arange(D, device=dev)[None, :]  # (N, D) stacked
            PBB = P[idx[:, :, None], idx[:, None, :]]  # (N, D, D)
            cov = torch.linalg.inv(PBB)
            r = (cov @ Py[:, :, None])[:, :, 0]
        else:
            Ps = torch.stack([torch.cholesky_inverse(L[d]) for d in range(D)])
            Py = torch.stack([Ps[d] @ Y[:, d] for d in range(D)], 1)
            diag = torch.stack([Ps[d].diagonal() for d in range(D)], 1)
            r = Py / diag
            cov = torch.diag_embed(1.0 / diag)
        return {"residual": r, "cov": cov}
