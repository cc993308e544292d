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

Sparse (section 8): PITC / FITC with inducing points on the latent, in
:mod:`surrogates.sparse_gp` (:class:`MOGP` inherits its methods; one class, one API).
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
from .kernels import (Hyper, assemble, assemble_symmetric, components, cross_blocks, mean_jacobian, pair_blocks,
                      prior_cov, upper_pairs)
from .linalg import LOG_2PI, CholeskyError, _one_blas_thread, robust_cholesky
from .narx import N_OUT, VELOCITY_NAMES, VELOCITY_UNITS, NARXConfig, Scaler, training_data
from .persistence import ModelFileError, save_model_files
from .sparse_gp import SparseGP

__all__ = ["MOGP", "MOGPConfig", "CholeskyError", "robust_cholesky", "LOG_2PI"]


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


class MOGP(SparseGP):
    """Convolved multi-output GP of the six body velocities (see the module docstring).

    Typical use::

        model = MOGP(MOGPConfig()).fit([train_dataset])
        pred = model.predict(X)          # X: (B, 27) scaled regressors
        pred["mean"], pred["cov_y"]      # (B, 6), (B, 6, 6)
    """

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
        self.sample_time: "float | None" = None
        self.trained_on: list[str] = []

    @property
    def kind(self) -> str:
        """Registry name: ``mogp``, ``independent_gp``, ``mogp_pitc`` or ``mogp_fitc``."""
        if not self.config.coupled:
            return "independent_gp"
        return "mogp" if self.config.inference == "exact" else f"mogp_{self.config.inference}"

    @property
    def name(self) -> str:
        """The kind (for messages and titles)."""
        return self.kind

    @property
    def trained(self) -> bool:
        return self.hyper is not None

    @property
    def noise_variance(self) -> np.ndarray:
        """(6,) observation-noise variances sigma_d^2 (scaled units)."""
        if self.hyper is None:
            raise RuntimeError("the model is not trained")
        return self.hyper.noise.detach().numpy().copy()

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

    #: sparse stage 1 fits the independent GPs on at most this many regressor rows (every k-th row)
    _sparse_stage1_rows = 400
    #: share of the smallest effective squared width min_d (2 l_dj^2 + lu_j^2) given to the latent
    #: when the stage-1 (ggwhite) widths are split into smoothing and latent widths
    _sparse_latent_share = 0.5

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
                    self.L, _ = robust_cholesky(Ky)
                    self.alpha = torch.cholesky_solve(self.y[:, None], self.L)[:, 0]
                else:
                    Kd = cross_blocks(self.X, self.X, self.comps, diagonal_only=True) + h.noise[:, None, None] * torch.eye(N)
                    Ls = [robust_cholesky(Kd[d], name=f"K_y[{d}]")[0] for d in range(D)]
                    self.L = torch.stack(Ls)
                    self.alpha = torch.cat([torch.cholesky_solve(self.Y[:, d:d + 1], Ls[d])[:, 0] for d in range(D)])
            else:
                self._precompute_sparse(h)
        self._engine: "ExactPredictor | None" = None

    def _exact_engine(self) -> "ExactPredictor | None":
        """The cached prediction engine, built at the first prediction, or None where it does
        not apply (sparse inference, the ``"own"`` layout)."""
        if not self._use_engine:
            return None
        if self._engine is None and self._engine_applies():
            self._engine = ExactPredictor(self.X[0], self.comps, self.alpha, self.L, self.kss, bool(self.config.coupled))
        return self._engine

    def _engine_applies(self) -> bool:
        """Exact inference with the ``"all"`` layout: every output then sees the same regressor,
        and :func:`~surrogates.kernels.components` builds symmetric blocks (C_de = C_ed,
        P_de = P_ed), which is what the engine assumes."""
        return self.config.inference == "exact" and self.narx.layout == "all"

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
                             "nll": self.nll(), "datasets": self.trained_on,
                             "sample_time": self.sample_time},
                "predictive_variance": "var_y/cov_y include the noise variance; var_f/cov_f are latent"}
        return meta, tensors

    def save(self, directory) -> "Any":
        """Write the model to ``directory`` (``model.json`` + ``tensors.pt``)."""
        meta, tensors = self.state()
        return save_model_files(directory, meta, tensors)

    @classmethod
    def from_state(cls, meta: dict[str, Any], tensors: dict[str, torch.Tensor], where: str = "model") -> "MOGP":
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
