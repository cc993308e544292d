"""Multi-output Gaussian process in NARX form: exact (Cholesky) and sparse (PITC / FITC).

Written as the textbook writes it (Rasmussen & Williams 2006, Alg. 2.1; ``reference/mogp-math.md``):

    K_y   = K + blockdiag(sigma_1^2 I, ..., sigma_D^2 I)            stacked output-major, n = D N
    L     = chol(K_y)             (relative jitter 1e-8 mean(diag K), x10 up to 1e-5, with a warning)
    alpha = K_y^-1 y
    NLL   = 1/2 y^T alpha + sum_i log L_ii + n/2 log 2 pi              (section 5.6)
    dNLL/dtheta = 1/2 tr(W dK_y/dtheta),   W = K_y^-1 - alpha alpha^T  (the "W trick")

Training maximises the log marginal likelihood with L-BFGS-B over log-widths, log-noise and
signed sensitivities inside box bounds (section 5.4), from a data-driven start (median
heuristic widths, leading-eigenvector sensitivities, noise 1 % of the variance), in two
stages: (1) the uncoupled model (one GP per output, cheap: D factorisations of N x N) with
random restarts; (2) the coupled model from the best stage-1 solution. The gradient uses the
W trick: autograd only traverses the kernel construction, never the Cholesky.

Prediction (section 7.1): mean K_* alpha, latent covariance k_** - V^T V with V = L^-1 K_*^T,
and the observation covariance adding the noise; all D x D per point. Exact models with the
``"all"`` layout predict through the cached engine of :mod:`surrogates.exact_predictor`
(explicit L^-1 in panels); the general block code below serves the others and is the
reference the engine is tested against.

Leave-one-out (section 7.2): with P = K_y^-1 (exact models), per time step i the block
residuals r_-i = P_BB^-1 [P y]_B and covariances P_BB^-1.

Sparse (section 8): inducing points Z on the latent of the gg kernel (SE latent with widths
lu): K_fu, K_uu in the same standardised scaling, PITC (block-diagonal correction per output)
or FITC (diagonal), Woodbury marginal likelihood, predictive mean K_*u A^-1 K_uf Sigma'^-1 y.
Sparse training uses the whitened Woodbury form (B = I + V Sigma'^-1 V^T, V = L_uu^-1 K_uf) with a
hand-derived gradient (the sparse analogue of the W trick, :meth:`MOGP._nll_sparse_w`); PITC first
fits the independent GPs that its exact diagonal blocks are (:meth:`MOGP._sparse_start`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import torch

from remus_env.dataset import Dataset

from .exact_predictor import ExactPredictor
from .kernels import (Hyper, _sqdist as _sq, assemble, assemble_symmetric, components, cross_blocks, mean_jacobian,
                      pair_blocks, prior_cov, upper_pairs)
from .narx import N_OUT, VELOCITY_NAMES, VELOCITY_UNITS, NARXConfig, Scaler, training_data

LOG_2PI = math.log(2.0 * math.pi)


def _one_blas_thread():
    """Context: numpy's and scipy's OpenBLAS limited to one thread (no-op without threadpoolctl).

    scipy's L-BFGS-B calls OpenBLAS between objective evaluations; its threads then busy-wait
    and take the 2 cores from torch's OpenMP threads. Measured on sparse training at paper size
    (2 cores, torch 2 threads): stage-1 evaluations 57 -> 22 ms, PITC evaluations 290 -> 230 ms.
    torch's own BLAS (MKL, linked into libtorch) is not affected."""
    import scipy.optimize  # noqa: F401  (load scipy's OpenBLAS first: only loaded libraries are limited)

    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


class CholeskyError(RuntimeError):
    """K_y could not be factorised even with the largest jitter."""


def robust_cholesky(K: torch.Tensor, rel_jitter: float = 1e-8, max_rel_jitter: float = 1e-5,
                    name: str = "K_y") -> tuple[torch.Tensor, float]:
    """Cholesky with escalating relative jitter (x10 per try); warns when more than the first
    jitter was needed. ``K`` is left unchanged.

    :returns: (L, jitter added)
    """
    scale = float(K.diagonal().mean())
    jitter = rel_jitter * scale
    diag = K.diagonal()
    original = diag.clone()
    try:
        while True:
            diag.copy_(original + jitter)
            L, info = torch.linalg.cholesky_ex(K)
            if int(info) == 0:
                if jitter > rel_jitter * scale * 1.01:
                    warnings.warn(f"{name}: Cholesky needed jitter {jitter:.3g} ({jitter / scale:.1g} x mean diagonal)",
                                  RuntimeWarning, stacklevel=2)
                return L, jitter
            jitter *= 10.0
            if jitter > max_rel_jitter * scale * 1.01:
                raise CholeskyError(f"{name} is not positive definite even with jitter {jitter / 10:.3g}")
    finally:
        diag.copy_(original)


def _differentiable_cholesky(K: torch.Tensor, name: str) -> torch.Tensor:
    """chol(K + jitter I) with the jitter found by :func:`robust_cholesky`; differentiable
    (plain torch Cholesky) when ``K`` requires grad."""
    L, jitter = robust_cholesky(K.detach().clone(), name=name)
    if not K.requires_grad:
        return L
    return torch.linalg.cholesky(K + jitter * torch.eye(K.shape[-1], dtype=K.dtype))


# ----------------------------------------------------------------------------- parameters
@dataclass
class ParamSpec:
    """One block of the flat parameter vector: name, shape, log-transformed or not, bounds."""

    name: str
    shape: tuple[int, ...]
    log: bool
    lower: np.ndarray
    upper: np.ndarray

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))


@dataclass
class MOGPConfig:
    """Structure and training settings of a :class:`MOGP` (stored with the model).

    :param narx: NARX lags and layout
    :param Q: number of latent functions
    :param ard: one width per output and input dimension (True) or one per output (False)
    :param coupled: False gives the independent-GP baseline (no cross-covariances)
    :param independent_term: add a per-output independent SE term (multigp ``includeInd``)
    :param inference: ``"exact"``, ``"pitc"`` or ``"fitc"``
    :param num_inducing: inducing points for sparse inference
    :param restarts: starts of the uncoupled stage, the best kept: the first from the data
        (median heuristic), the others perturbed at random. Default 1 [ours]: at paper size each
        extra start costs 20-30 s of training; ``remus reproduce`` uses one
    :param max_iter: L-BFGS-B iterations of the coupled stage
    :param max_iter_independent: L-BFGS-B iterations per restart of the uncoupled stage (exact
        and PITC; 0 skips it for PITC)
    :param noise_floor: lower bound of the noise variances (scaled units)
    :param seed: seed of the restarts and the inducing-point selection
    """

    narx: NARXConfig = field(default_factory=NARXConfig)
    Q: int = 1
    ard: bool = True
    coupled: bool = True
    independent_term: bool = False
    inference: str = "exact"
    num_inducing: int = 200
    restarts: int = 1
    max_iter: int = 40
    max_iter_independent: int = 100
    noise_floor: float = 1e-6
    seed: int = 0

    def __post_init__(self) -> None:
        if self.inference not in ("exact", "pitc", "fitc"):
            raise ValueError(f"inference must be 'exact', 'pitc' or 'fitc', got {self.inference!r}")
        if self.Q < 1:
            raise ValueError(f"Q must be >= 1, got {self.Q}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["narx"] = self.narx.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MOGPConfig":
        d = dict(d)
        d["narx"] = NARXConfig(**d["narx"])
        return cls(**d)


class MOGP:
    """Convolved multi-output GP of the six body velocities (see the module docstring).

    Typical use::

        model = MOGP(MOGPConfig()).fit([train_dataset])
        pred = model.predict(X)          # X: (B, 27) scaled regressors
        pred["mean"], pred["cov_y"]      # (B, 6), (B, 6, 6)
    """

    kind = "mogp"
    #: predict exact "all"-layout models through :class:`~surrogates.exact_predictor.ExactPredictor`
    #: (False: the general block code, which the tests compare it with)
    _use_engine = True

    def __init__(self, config: "MOGPConfig | None" = None) -> None:
        self.config = config or MOGPConfig()
        self.narx = self.config.narx
        self.scaler: "Scaler | None" = None
        self.hyper: "Hyper | None" = None
        self.history: list[float] = []
        self.train_seconds = 0.0

    @property
    def name(self) -> str:
        if not self.config.coupled:
            return "independent_gp"
        return "mogp" if self.config.inference == "exact" else f"mogp_{self.config.inference}"

    # ------------------------------------------------------------------ data
    def _set_data(self, X: np.ndarray, Y: np.ndarray) -> None:
        if X.ndim != 2 or X.shape[1] != self.narx.n_regressors:
            raise ValueError(f"regressors must have {self.narx.n_regressors} columns, got shape {X.shape}")
        if Y.shape != (X.shape[0], N_OUT):
            raise ValueError(f"targets must have shape ({X.shape[0]}, {N_OUT}), got {Y.shape}")
        if not (np.isfinite(X).all() and np.isfinite(Y).all()):
            raise ValueError("NaN or inf in the training regressors or targets")
        self.cols = torch.as_tensor(self.narx.columns())
        self.X_full = torch.as_tensor(X, dtype=torch.float64)
        self.X = self.X_full[:, self.cols].permute(1, 0, 2).contiguous()  # (D, N, p)
        self.Y = torch.as_tensor(Y, dtype=torch.float64)
        self.y = self.Y.T.reshape(-1)  # output-major stacking

    def _inputs(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        """Full regressors (B, 6 ny + 3 nu) -> per-output inputs (D, B, p)."""
        X = torch.as_tensor(X, dtype=torch.float64)
        if X.ndim != 2 or X.shape[1] != self.narx.n_regressors:
            raise ValueError(f"prediction inputs must have shape (B, {self.narx.n_regressors}), got {tuple(X.shape)}")
        return X[:, self.cols].permute(1, 0, 2)

    # ------------------------------------------------------------------ parameters
    def _specs(self, init: Hyper) -> list[ParamSpec]:
        c = self.config
        D, Q, p = N_OUT, c.Q, init.ell.shape[-1]
        w = p if c.ard else 1
        ell0 = np.log(init.ell.detach().numpy())
        specs = [ParamSpec("ell", (Q, D, w), True, ell0[..., :w] - math.log(100.0), ell0[..., :w] + math.log(100.0)),
                 ParamSpec("S", (Q, D), False, np.full((Q, D), -10.0), np.full((Q, D), 10.0)),
                 ParamSpec("noise", (D,), True, np.full(D, math.log(c.noise_floor)), np.full(D, math.log(10.0)))]
        if init.ell_u is not None:
            lu0 = np.log(init.ell_u.detach().numpy())
            specs.append(ParamSpec("ell_u", (Q, w), True, lu0[..., :w] - math.log(100.0), lu0[..., :w] + math.log(100.0)))
        if init.ind_var is not None:
            m0 = np.log(init.ind_ell.detach().numpy())
            specs.append(ParamSpec("ind_var", (D,), True, np.full(D, math.log(1e-6)), np.full(D, math.log(10.0))))
            specs.append(ParamSpec("ind_ell", (D, w), True, m0[..., :w] - math.log(100.0), m0[..., :w] + math.log(100.0)))
        return specs

    def _pack(self, h: Hyper, specs: list[ParamSpec]) -> np.ndarray:
        parts = []
        for s in specs:
            v = getattr(h, s.name).detach().numpy()
            v = np.log(v) if s.log else v
            parts.append(v[..., : s.shape[-1]].reshape(-1) if s.name in ("ell", "ell_u", "ind_ell") else v.reshape(-1))
        return np.concatenate(parts)

    def _unpack(self, theta: torch.Tensor, specs: list[ParamSpec], p: int) -> Hyper:
        values: dict[str, torch.Tensor] = {}
        i = 0
        for s in specs:
            v = theta[i: i + s.size].reshape(s.shape)
            i += s.size
            v = torch.exp(v) if s.log else v
            if s.name in ("ell", "ell_u", "ind_ell") and s.shape[-1] == 1:
                v = v.expand(*s.shape[:-1], p)
            values[s.name] = v
        return Hyper(**values)

    def _bounds(self, specs: list[ParamSpec]) -> list[tuple[float, float]]:
        lo = np.concatenate([np.ravel(s.lower) for s in specs])
        hi = np.concatenate([np.ravel(s.upper) for s in specs])
        return list(zip(lo, hi))

    # ------------------------------------------------------------------ initialisation
    def initial_hyper(self, rng: np.random.Generator, perturb: float = 0.0) -> Hyper:
        """Data-driven start (section 5.5): median-heuristic widths x sqrt(p), S from the leading
        eigenvector of the target covariance, noise at 1 % of each output's variance."""
        c = self.config
        D, N, p = self.X.shape
        Xs = self.X[0].numpy()
        idx = rng.choice(N, size=min(N, 400), replace=False)
        diffs = np.abs(Xs[idx][:, None, :] - Xs[idx][None, :, :])
        med = np.median(diffs.reshape(-1, p), axis=0)
        med = np.where(med > 1e-6, med, 1.0)
        ell_eff = med * math.sqrt(p)
        if c.inference == "exact":
            ell = np.tile(ell_eff / math.sqrt(2.0), (c.Q, D, 1))  # ggwhite: l_d^2 = l_eff^2 / 2
            ell_u = None
        else:  # gg: split the effective width between smoothing kernel and latent
            ell = np.tile(ell_eff / 2.0, (c.Q, D, 1))
            ell_u = np.tile(ell_eff / math.sqrt(2.0), (c.Q, 1))
        if not c.ard:
            ell[:] = np.exp(np.log(ell).mean(axis=-1, keepdims=True))
            if ell_u is not None:
                ell_u[:] = np.exp(np.log(ell_u).mean(axis=-1, keepdims=True))
        Y = self.Y.numpy()
        var = Y.var(axis=0)
        lam, vec = np.linalg.eigh(np.cov(Y.T))
        v1 = vec[:, -1] * np.sign(vec[:, -1].sum() or 1.0)
        S = np.zeros((c.Q, D))
        S[0] = np.sign(np.where(v1 == 0, 1.0, v1)) * np.sqrt(var)
        for q in range(1, c.Q):
            S[q] = 0.3 * np.sqrt(var) * rng.choice([-1.0, 1.0], size=D)
        noise = np.maximum(0.01 * var, 10 * c.noise_floor)
        if perturb > 0:
            ell = ell * np.exp(perturb * rng.normal(size=ell.shape))
            noise = noise * np.exp(perturb * rng.normal(size=noise.shape))
        t = lambda a: None if a is None else torch.as_tensor(a, dtype=torch.float64)  # noqa: E731
        ind_var = ind_ell = None
        if c.independent_term:
            ind_var, ind_ell = 0.1 * var, ell_eff[None, :].repeat(D, 0)
        return Hyper(t(ell), t(S), t(noise), t(ell_u), t(ind_var), t(ind_ell))

    # ------------------------------------------------------------------ objective
    def _noise_diag(self, h: Hyper) -> torch.Tensor:
        N = self.X.shape[1]
        return h.noise.repeat_interleave(N)

    def _nll_exact(self, h: Hyper, coupled: bool, need_grad: bool) -> float:
        """NLL; if ``need_grad``, back-propagates 1/2 sum(W * K_y) into ``h``'s leaves."""
        comps = components(h, coupled)
        N = self.X.shape[1]
        if coupled:
            # only the D(D+1)/2 distinct blocks carry gradients; sum(W * K_y) counts the
            # off-diagonal ones twice (W and K_y are symmetric)
            d, e = upper_pairs(N_OUT)
            Kb = pair_blocks(self.X, comps, d, e)
            noise = self._noise_diag(h)
            with torch.no_grad():
                Ky = assemble_symmetric(Kb.detach(), d, e, N_OUT)
                Ky.diagonal().add_(noise.detach())
                L, _ = robust_cholesky(Ky)
                del Ky
                alpha = torch.cholesky_solve(self.y[:, None], L)[:, 0]
                nll = 0.5 * self.y @ alpha + torch.log(L.diagonal()).sum() + 0.5 * self.y.numel() * LOG_2PI
                if need_grad:
                    W = torch.cholesky_inverse(L)
                    W.sub_(torch.outer(alpha, alpha))
                    Wd = W.reshape(N_OUT, N, N_OUT, N)
                    weight = torch.where(d == e, 1.0, 2.0)[:, None, None]
                    Wb = torch.stack([Wd[int(i), :, int(j), :] for i, j in zip(d, e)]) * weight
                    Wdiag = W.diagonal().clone()
                    del W, Wd
            if need_grad:
                (0.5 * ((Wb * Kb).sum() + (Wdiag * noise).sum())).backward()
            return float(nll)
        # uncoupled: D independent N x N problems
        Kd = cross_blocks(self.X, self.X, comps, diagonal_only=True) + h.noise[:, None, None] * torch.eye(N)
        Yd = self.Y.T  # (D, N)
        total = 0.0
        Ws = []
        with torch.no_grad():
            for d in range(N_OUT):
                L, _ = robust_cholesky(Kd[d].detach().clone(), name=f"K_y[{d}]")
                alpha = torch.cholesky_solve(Yd[d][:, None], L)[:, 0]
                total += float(0.5 * Yd[d] @ alpha + torch.log(L.diagonal()).sum() + 0.5 * N * LOG_2PI)
                if need_grad:
                    Ws.append(torch.cholesky_inverse(L) - torch.outer(alpha, alpha))
        if need_grad:
            (0.5 * (torch.stack(Ws) * Kd).sum()).backward()
        return total

    def _nll_sparse(self, h: Hyper, Z: torch.Tensor) -> torch.Tensor:
        """PITC/FITC negative log marginal likelihood (Woodbury form, section 8.2), plain autograd:
        the reference for :meth:`_nll_sparse_w`, which training uses.

        Whitened: with V = L_uu^-1 K_uf and B = I + V Sigma'^-1 V^T (= L_uu^-1 A L_uu^-T),
        log|K~| = log|Sigma'| + log|B| and y^T K~^-1 y = y^T Sigma'^-1 y - |L_B^-1 V Sigma'^-1 y|^2.
        B is far better conditioned than A = K_uu + K_uf Sigma'^-1 K_fu, whose relative jitter
        (1e-8 of a diagonal of order 1e5 at paper size) swamped K_uu's small eigenvalues and moved
        the NLL by hundreds of nats."""
        Kfu, Kuu, Luu, solve, logdet = self._sparse_factors(h, Z)
        Sy = solve(self.y)
        V = torch.linalg.solve_triangular(Luu, Kfu.T, upper=False)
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
        """K_fu, K_uu (with the jitter its Cholesky needed), chol(K_uu), a solver for
        Sigma' = D + noise, and log|Sigma'|.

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
            return Kfu, Kuu, Luu, (lambda B: B / (diag if B.ndim == 1 else diag[:, None])), torch.log(diag).sum()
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

        return Kfu, Kuu, Luu, solve, logdet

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
        for q, (coef, C) in enumerate(MOGP._kfu_params(h)):
            s = torch.rsqrt(C)[:, None, :]
            K = coef[:, None, None] * torch.exp(-0.5 * _sq(X * s, Z[q][None] * s))  # (D, N, M)
            cols.append(K.reshape(D * N, -1))
        return torch.cat(cols, dim=1)

    def _Kuu(self, h: Hyper, Z: torch.Tensor) -> torch.Tensor:
        """K_uu (QM, QM): block-diagonal over the latents, exp(-1/2 sum (z-z')^2/lu^2)."""
        return torch.block_diag(*[torch.exp(-0.5 * _sq(Z[q] / h.ell_u[q], Z[q] / h.ell_u[q])) for q in range(h.Q)])

    # ------------------------------------------------------------------ training
    def fit(self, data: "Sequence[Dataset] | tuple[np.ndarray, np.ndarray]", scaler: "Scaler | None" = None,
            callback: "Callable[[int, float], None] | None" = None) -> "MOGP":
        """Train on datasets (their NARX regressors) or on ``(X, Y)`` already scaled.

        :param data: training datasets (e.g. first halves) or a tuple (X (N, p), Y (N, 6))
        :param scaler: for ``(X, Y)`` input, the scaler that produced them (stored with the model)
        :param callback: called as ``callback(evaluation, nll)`` after every objective evaluation
        """
        import time

        t0 = time.perf_counter()
        if isinstance(data, tuple):
            X, Y = data
            self.scaler = scaler
        else:
            data = list(data)
            X, Y, self.scaler = training_data(data, self.narx, scaler)
            self.trained_on = [d.name for d in data]
            self.sample_time = data[0].sample_time
        self._set_data(np.asarray(X, float), np.asarray(Y, float))
        if self.X.shape[1] < 2 * self.narx.n_regressors // 3 + 2:
            raise ValueError(f"too little data: {self.X.shape[1]} regressor rows for {self.narx.n_regressors} inputs")
        rng = np.random.default_rng(self.config.seed)
        self.history = []
        if self.config.inference == "exact":
            best = None
            with _one_blas_thread():
                for r in range(max(1, self.config.restarts)):
                    h0 = self.initial_hyper(rng, perturb=0.0 if r == 0 else 0.5)
                    h, nll = self._optimise(h0, coupled=False, max_iter=self.config.max_iter_independent,
                                            callback=callback)
                    if best is None or nll < best[1]:
                        best = (h, nll)
                h = best[0]
                if self.config.coupled:
                    h = self._with_coupling_signs(h)
                    h, _ = self._optimise(h, coupled=True, max_iter=self.config.max_iter, callback=callback)
            self.hyper = h
        else:
            with _one_blas_thread():
                self.Z = self._inducing(rng)
                h0 = self.initial_hyper(rng)
                if self.config.inference == "pitc" and self.config.max_iter_independent > 0:
                    h0 = self._sparse_start(h0, rng, callback)
                self.hyper, _ = self._optimise(h0, coupled=True, max_iter=self.config.max_iter, callback=callback,
                                               sparse=True)
        self._precompute()
        self.train_seconds = time.perf_counter() - t0
        return self

    def _with_coupling_signs(self, h: Hyper) -> Hyper:
        """Stage 2 start: stage-1 widths/noise, |S| from stage 1 with the signs of the leading
        eigenvector of the target covariance (so that K(0) ~ S S^T matches it)."""
        lam, vec = np.linalg.eigh(np.cov(self.Y.numpy().T))
        v1 = vec[:, -1] * np.sign(vec[:, -1].sum() or 1.0)
        S = h.S.detach().clone()
        S[0] = S[0].abs() * torch.as_tensor(np.where(v1 >= 0, 1.0, -1.0))
        return Hyper(h.ell.detach(), S, h.noise.detach(), None if h.ell_u is None else h.ell_u.detach(),
                     None if h.ind_var is None else h.ind_var.detach(), None if h.ind_ell is None else h.ind_ell.detach())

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

    #: sparse stage 1 fits the independent GPs on at most this many regressor rows (every k-th row)
    _sparse_stage1_rows = 400
    #: share of the smallest effective squared width min_d (2 l_dj^2 + lu_j^2) given to the latent
    #: when the stage-1 (ggwhite) widths are split into smoothing and latent widths
    _sparse_latent_share = 0.5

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

    def _optimise(self, h0: Hyper, coupled: bool, max_iter: int, callback=None, sparse: bool = False,
                  objective: "Callable[[Hyper], float] | None" = None):
        """L-BFGS-B from ``h0``; the objective is the exact NLL (``coupled`` or not), the sparse NLL
        (``sparse``) or ``objective(h)`` (returns the NLL, gradients accumulated in ``h``'s leaves)."""
        from scipy.optimize import minimize

        specs = self._specs(h0)
        p = self.X.shape[-1]
        theta0 = self._pack(h0, specs)
        bounds = self._bounds(specs)
        theta0 = np.clip(theta0, [b[0] for b in bounds], [b[1] for b in bounds])
        best = {"nll": np.inf, "theta": theta0}

        def fun(theta: np.ndarray):
            t = torch.tensor(theta, dtype=torch.float64, requires_grad=True)
            h = self._unpack(t, specs, p)
            try:
                if objective is not None:
                    nll = objective(h)
                elif sparse:
                    nll = self._nll_sparse_w(h, self.Z)
                else:
                    nll = self._nll_exact(h, coupled, need_grad=True)
            except CholeskyError as e:
                warnings.warn(f"objective evaluation failed ({e}); returning a large value", RuntimeWarning)
                return 1e25, np.zeros_like(theta)
            grad = t.grad.numpy().copy()
            if not np.all(np.isfinite(grad)) or not math.isfinite(nll):
                return 1e25, np.zeros_like(theta)
            if nll < best["nll"]:
                best["nll"], best["theta"] = nll, theta.copy()
            self.history.append(nll)
            if callback is not None:
                callback(len(self.history), nll)
            return nll, grad

        minimize(fun, theta0, jac=True, method="L-BFGS-B", bounds=bounds,
                 options={"maxiter": max_iter, "maxfun": int(max_iter * 1.5) + 10})
        with torch.no_grad():
            h = self._unpack(torch.as_tensor(best["theta"]), specs, p)
        h = Hyper(*(None if v is None else v.detach().clone().contiguous() for v in
                    (h.ell, h.S, h.noise, h.ell_u, h.ind_var, h.ind_ell)))
        return h, best["nll"]

    # ------------------------------------------------------------------ prediction
    def _precompute(self) -> None:
        """Cache L and alpha (exact) or the Woodbury factors (sparse) for prediction."""
        h = self.hyper
        self.comps = [(C.detach(), P.detach()) for C, P in components(h, self.config.coupled)]
        self.kss = prior_cov(self.comps)
        D, N, _ = self.X.shape
        with torch.no_grad():
            if self.config.inference == "exact":
                if self.config.coupled:
                    Ky = assemble(cross_blocks(self.X, self.X, self.comps)) + torch.diag(self._noise_diag(h))
                    self.L, self.jitter = robust_cholesky(Ky)
                    self.alpha = torch.cholesky_solve(self.y[:, None], self.L)[:, 0]
                else:
                    Kd = cross_blocks(self.X, self.X, self.comps, diagonal_only=True) + h.noise[:, None, None] * torch.eye(N)
                    Ls = [robust_cholesky(Kd[d], name=f"K_y[{d}]")[0] for d in range(D)]
                    self.L = torch.stack(Ls)
                    self.alpha = torch.cat([torch.cholesky_solve(self.Y[:, d:d + 1], Ls[d])[:, 0] for d in range(D)])
                    self.jitter = 0.0
            elif self.config.inference == "pitc":
                self._precompute_pic(h)
            else:
                Kfu, Kuu, self.Luu, solve, _ = self._sparse_factors(h, self.Z)
                V = torch.linalg.solve_triangular(self.Luu, Kfu.T, upper=False)  # (M, n): Q_ff = V^T V
                self._whitened(V, solve(V.T), solve(self.y))
                self.jitter = 0.0
        self._engine: "ExactPredictor | None" = None

    def _precompute_pic(self, h: Hyper) -> None:
        """PITC prediction factors, with the test point in its output's block (PIC).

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
        Kff_d, Kfu, Kuu = self._sparse_blocks(h, self.Z)
        M = Kfu.shape[1]
        self.Luu, jit = robust_cholesky(Kuu, name="K_uu")
        V = torch.linalg.solve_triangular(self.Luu, Kfu.T, upper=False)  # (M, n): Q_ff = V^T V
        Vd = V.reshape(M, D, N).permute(1, 0, 2)  # (D, M, N)
        Lam = Kff_d - Vd.transpose(1, 2) @ Vd + h.noise[:, None, None] * torch.eye(N, dtype=Kfu.dtype)
        Ls = torch.stack([robust_cholesky(Lam[d], name=f"Lambda[{d}]")[0] for d in range(D)])  # (D, N, N)
        Pt = torch.cholesky_solve(Vd.transpose(1, 2), Ls)  # Lambda_d^-1 V_d^T (D, N, M)
        self._whitened(V, Pt.reshape(D * N, M), torch.cholesky_solve(self.y.reshape(D, N, 1), Ls).reshape(-1))
        self.pic_beta = torch.cholesky_solve((self.y - V.T @ self.w_white).reshape(D, N, 1), Ls)[..., 0]
        self.pic_V, self.pic_P, self.pic_L = Vd.contiguous(), Pt, Ls
        self.jitter = float(jit)

    def _whitened(self, V: torch.Tensor, Pt: torch.Tensor, Sy: torch.Tensor) -> None:
        """Woodbury factors in whitened coordinates (a = L_uu^-1 k_u*, V = L_uu^-1 K_uf):
        B = I + V Sigma'^-1 V^T = L_B L_B^T and w~ = B^-1 V Sigma'^-1 y, so that
        mu_* = a^T w~ and K_*u A^-1 K_u* = |L_B^-1 a|^2 (A = K_uu + K_uf Sigma'^-1 K_fu = L_uu B L_uu^T).
        A itself has condition numbers of 1e12-1e14 at paper size, and a jitter large enough to
        factorise it swamps K_uu; B is a Gram matrix plus I, well conditioned by construction.

        :param V: (M, n); :param Pt: Sigma'^-1 V^T (n, M); :param Sy: Sigma'^-1 y (n,)
        """
        Bw = V @ Pt
        Bw = 0.5 * (Bw + Bw.T)
        Bw.diagonal().add_(1.0)
        self.LB, _ = robust_cholesky(Bw, name="I + V Sigma'^-1 V^T")
        self.Bw_minus_I = Bw - torch.eye(Bw.shape[0], dtype=Bw.dtype)  # V Sigma'^-1 V^T (PIC)
        self.w_white = torch.cholesky_solve((V @ Sy)[:, None], self.LB)[:, 0]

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

    def _exact_engine(self) -> "ExactPredictor | None":
        """The cached prediction engine, built at the first prediction, or None where it does
        not apply (sparse inference, the ``"own"`` layout, asymmetric blocks)."""
        if not self._use_engine:
            return None
        if self._engine is None and self._engine_applies():
            self._engine = ExactPredictor(self.X[0], self.comps, self.alpha, self.L, self.kss, bool(self.config.coupled))
        return self._engine

    def _engine_applies(self) -> bool:
        if self.config.inference != "exact" or self.narx.layout != "all":
            return False
        if not all(torch.equal(self.X[d], self.X[0]) for d in range(1, self.X.shape[0])):
            return False
        for C, P in self.comps:
            nz = P != 0
            if not torch.equal(P, P.T) or not torch.equal(C[nz], C.transpose(0, 1)[nz]):
                return False
        return True

    def _kstar(self, Xs: torch.Tensor) -> torch.Tensor:
        """Exact cross-covariance blocks (D, D, B, N) or diagonal (D, B, N) when uncoupled."""
        return cross_blocks(Xs, self.X, self.comps, diagonal_only=not self.config.coupled)

    @torch.no_grad()
    def predict_mean(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        """Predictive mean only (B, D): K_* alpha, without the variance's triangular solve."""
        if self.hyper is None:
            raise RuntimeError("the model is not trained; call fit() or load()")
        Xs = self._inputs(X)
        D, N = Xs.shape[0], self.X.shape[1]
        engine = self._exact_engine()
        if engine is not None:
            return engine.predict_mean(Xs[0])
        if self.config.inference != "exact":
            a = self._whiten(Xs)
            mean = a @ self.w_white
            return mean + self._pic_terms(Xs, a)[1] if self.config.inference == "pitc" else mean
        if self.config.coupled:
            return torch.einsum("debi,ei->bd", self._kstar(Xs), self.alpha.reshape(D, N))
        return torch.einsum("dbi,di->bd", self._kstar(Xs), self.alpha.reshape(D, N))

    @torch.no_grad()
    def predict(self, X: "np.ndarray | torch.Tensor", full_cov: bool = True) -> dict[str, torch.Tensor]:
        """Predictive distribution of the next-step (scaled) velocities at regressors ``X`` (B, p).

        :returns: ``mean`` (B, D), ``var_f``/``var_y`` (B, D) without/with noise, and with
            ``full_cov`` the D x D ``cov_f``/``cov_y`` (B, D, D)
        """
        if self.hyper is None:
            raise RuntimeError("the model is not trained; call fit() or load()")
        Xs = self._inputs(X)  # (D, B, p)
        engine = self._exact_engine()
        if engine is not None:
            return self._package(*engine.predict(Xs[0]), full_cov)
        if self.config.inference != "exact":
            return self._predict_sparse(Xs, full_cov)
        return self._package(*self._predict_blocks(Xs), full_cov)

    def _predict_blocks(self, Xs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Exact mean (B, D) and latent covariance (B, D, D) from the general kernel blocks
        (any layout); one triangular solve with B D right-hand sides."""
        D, B, _ = Xs.shape
        N = self.X.shape[1]
        if self.config.coupled:
            Ks = self._kstar(Xs)  # (D, D, B, N)
            mean = torch.einsum("debi,ei->bd", Ks, self.alpha.reshape(D, N))
            KsT = Ks.permute(1, 3, 2, 0).reshape(D * N, B * D)  # columns (b, d)
            V = torch.linalg.solve_triangular(self.L, KsT, upper=False).reshape(D * N, B, D)
            cov_f = self.kss[None] - torch.einsum("nbd,nbe->bde", V, V)
        else:
            Ks = self._kstar(Xs)  # (D, B, N)
            mean = torch.einsum("dbi,di->bd", Ks, self.alpha.reshape(D, N))
            V = torch.linalg.solve_triangular(self.L, Ks.transpose(1, 2), upper=False)  # (D, N, B)
            var = self.kss.diagonal()[None] - (V * V).sum(1).T
            cov_f = torch.diag_embed(var)
        return mean, cov_f

    def _predict_sparse(self, Xs: torch.Tensor, full_cov: bool) -> dict[str, torch.Tensor]:
        """Section 8.2 in whitened coordinates (see :meth:`_whitened`); PITC with PIC blocks."""
        D, B, _ = Xs.shape
        a = self._whiten(Xs)  # (B, D, M)
        mean = a @ self.w_white
        if self.config.inference == "pitc":  # (see _precompute_pic; whitened: c -> a, G -> V Lambda^-1 V^T)
            e, block_mean = self._pic_terms(Xs, a)
            H = torch.bmm(e, self.pic_P).transpose(0, 1)  # V_d Lambda_d^-1 e_d (B, D, M)
            u = torch.linalg.solve_triangular(self.pic_L, e.transpose(1, 2), upper=False)  # L_d^-1 e_d (D, N, B)
            aG = a @ self.Bw_minus_I
            S1 = aG @ a.transpose(1, 2) + a @ H.transpose(1, 2) + H @ a.transpose(1, 2) \
                + torch.diag_embed((u * u).sum(1).T)
            R = torch.linalg.solve_triangular(self.LB, (aG + H).reshape(B * D, -1).T, upper=False).T.reshape(B, D, -1)
            return self._package(mean + block_mean, self.kss[None] - S1 + R @ R.transpose(1, 2), full_cov)
        c = torch.linalg.solve_triangular(self.LB, a.reshape(B * D, -1).T, upper=False).T.reshape(B, D, -1)
        cov_f = self.kss[None] - a @ a.transpose(1, 2) + c @ c.transpose(1, 2)  # k** - Q** + K*u A^-1 Ku*
        return self._package(mean, cov_f, full_cov)

    def _package(self, mean: torch.Tensor, cov_f: torch.Tensor, full_cov: bool) -> dict[str, torch.Tensor]:
        cov_f = 0.5 * (cov_f + cov_f.transpose(1, 2))
        idx = torch.arange(cov_f.shape[-1])
        cov_f[:, idx, idx] = cov_f[:, idx, idx].clamp_min(1e-10)  # cancellation floor (section 7.1)
        cov_y = cov_f + torch.diag(self.hyper.noise)[None]
        out = {"mean": mean, "var_f": cov_f.diagonal(dim1=1, dim2=2).clone(),
               "var_y": cov_y.diagonal(dim1=1, dim2=2).clone()}
        if full_cov:
            out["cov_f"], out["cov_y"] = cov_f, cov_y
        return out

    @torch.no_grad()
    def mean_jacobian(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        """d mean / d (full regressor) (B, D, 6 ny + 3 nu), analytic (exact inference only)."""
        if self.config.inference != "exact":
            raise NotImplementedError("the analytic mean Jacobian is implemented for exact inference")
        engine = self._exact_engine()
        if engine is not None:
            return engine.mean_jacobian(self._inputs(X)[0])  # "all" layout: the regressor is the input
        Xs = self._inputs(X).permute(1, 0, 2)  # (B, D, p)
        D, N, _ = self.X.shape
        Jd = mean_jacobian(Xs, self.X, self.alpha.reshape(D, N), self.comps, self.config.coupled)
        J = torch.zeros(Xs.shape[0], D, self.narx.n_regressors, dtype=torch.float64)
        for d in range(D):
            J[:, d, self.cols[d]] = Jd[:, d]
        return J

    # ------------------------------------------------------------------ diagnostics
    def nll(self) -> float:
        """Negative log marginal likelihood at the trained hyperparameters."""
        with torch.no_grad():
            if self.config.inference == "exact":
                return self._nll_exact(self.hyper, self.config.coupled, need_grad=False)
            return self._nll_sparse_w(self.hyper, self.Z, need_grad=False)

    @torch.no_grad()
    def loo(self) -> dict[str, torch.Tensor]:
        """Closed-form leave-one-time-step-out residuals (N, D) and covariances (N, D, D)
        (``reference/mogp-math.md`` section 7.2, block version; exact inference)."""
        if self.config.inference != "exact":
            raise NotImplementedError("leave-one-out is implemented for exact inference")
        D, N, _ = self.X.shape
        if self.config.coupled:
            P = torch.cholesky_inverse(self.L)
            Py = (P @ self.y).reshape(D, N).T  # (N, D)
            idx = torch.arange(N)[:, None] + N * torch.arange(D)[None, :]  # (N, D) stacked indices
            PBB = P[idx[:, :, None], idx[:, None, :]]  # (N, D, D)
            cov = torch.linalg.inv(PBB)
            r = (cov @ Py[:, :, None])[:, :, 0]
        else:
            Ps = torch.stack([torch.cholesky_inverse(self.L[d]) for d in range(D)])
            Py = torch.stack([Ps[d] @ self.Y[:, d] for d in range(D)], 1)
            diag = torch.stack([Ps[d].diagonal() for d in range(D)], 1)
            r = Py / diag
            cov = torch.diag_embed(1.0 / diag)
        return {"residual": r, "cov": cov}

    def press_loo(self) -> np.ndarray:
        """True PRESS per output: sum over time steps of the squared LOO residuals (scaled units)."""
        return (self.loo()["residual"] ** 2).sum(0).numpy()


    # ------------------------------------------------------------------ persistence
    def state(self) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
        """(metadata, tensors) describing the trained model (see :mod:`surrogates.persistence`)."""
        if self.hyper is None:
            raise RuntimeError("the model is not trained")
        tensors = {"X": self.X_full, "Y": self.Y, "ell": self.hyper.ell, "S": self.hyper.S, "noise": self.hyper.noise}
        for name in ("ell_u", "ind_var", "ind_ell"):
            if getattr(self.hyper, name) is not None:
                tensors[name] = getattr(self.hyper, name)
        if self.config.inference != "exact":
            tensors["Z"] = self.Z
        meta = {"kind": self.name, "config": self.config.to_dict(),
                "scaler": None if self.scaler is None else self.scaler.to_dict(),
                "outputs": list(VELOCITY_NAMES), "units": list(VELOCITY_UNITS),
                "training": {"rows": int(self.X.shape[1]), "train_seconds": self.train_seconds,
                             "nll": self.nll(), "datasets": getattr(self, "trained_on", []),
                             "sample_time": getattr(self, "sample_time", None)},
                "predictive_variance": "var_y/cov_y include the noise variance; var_f/cov_f are latent"}
        return meta, tensors

    def save(self, directory) -> "Any":
        """Write the model to ``directory`` (``model.json`` + ``tensors.pt``)."""
        from .persistence import save_model_files

        meta, tensors = self.state()
        return save_model_files(directory, meta, tensors)

    @classmethod
    def from_state(cls, meta: dict[str, Any], tensors: dict[str, torch.Tensor], where: str = "model") -> "MOGP":
        from .persistence import ModelFileError

        try:
            config = MOGPConfig.from_dict(meta["config"])
        except (KeyError, TypeError, ValueError) as e:
            raise ModelFileError(f"{where}: incompatible MOGP configuration ({e})") from None
        model = cls(config)
        try:
            model.scaler = None if meta.get("scaler") is None else Scaler.from_dict(meta["scaler"])
            model._set_data(tensors["X"].numpy(), tensors["Y"].numpy())
            model.hyper = Hyper(tensors["ell"], tensors["S"], tensors["noise"], tensors.get("ell_u"),
                                tensors.get("ind_var"), tensors.get("ind_ell"))
            if config.inference != "exact":
                model.Z = tensors["Z"]
            expected = (config.Q, N_OUT, model.X.shape[-1])
            if tuple(model.hyper.ell.shape) != expected:
                raise ValueError(f"widths have shape {tuple(model.hyper.ell.shape)}, expected {expected}")
        except (KeyError, ValueError) as e:
            raise ModelFileError(f"{where}: tensors do not fit the configuration ({e})") from None
        model.train_seconds = float(meta.get("training", {}).get("train_seconds", 0.0))
        model.trained_on = meta.get("training", {}).get("datasets", [])
        model.sample_time = meta.get("training", {}).get("sample_time")
        model._precompute()
        return model
