"""Stochastic variational convolved MOGP (kind ``mogp_svgp``): minibatch training at planning scale.

The model is the convolved multi-output GP of :mod:`surrogates.kernels` (Alvarez & Lawrence,
``docs/mogp-math.md``): output d is a sum over Q latent processes u_q, each smoothed by its own
Gaussian kernel per output (widths l_{q,d}, sensitivities S_{q,d}), with SE latents of widths
lu_q. Inference is variational (``docs/mogp-math.md``, section "Variational MOGP"):

- M inducing inputs Z_q on each latent process, inducing variables u_q = u_q(Z_q), with the
  cross-covariances K_fu and the block-diagonal K_uu of :mod:`surrogates.sparse_gp` (Alvarez et
  al. 2010: the inducing variables live on the latents, not on the outputs);
- whitened inducing outputs: u = L v with L L^T = K_uu, q(v) = N(m, S) (Hensman et al. 2015),
  so the prior on v is N(0, I) whatever the hyperparameters;
- the evidence lower bound (ELBO) of Hensman et al. (2013) on minibatches of regressor rows,
  unbiased by the factor N / b:

      ELBO = sum_{i,d} ( log N(y_id | a_id^T m, sigma_d^2) - (k_dd - |a_id|^2 + a_id^T S a_id) / (2 sigma_d^2) )
             - KL(N(m, S) || N(0, I)),    a_id = L^-1 k_{u, f_d}(x_i);

- natural-gradient steps on q(v) (for a Gaussian likelihood the natural gradient step of size
  rho moves the natural parameters (S^-1 m, S^-1) a share rho towards their minibatch optimum
  (I + (N/b) sum a a^T / sigma^2, (N/b) sum a y / sigma^2)), alternating with Adam on the
  hyperparameters and inducing inputs (Salimbeni et al. 2018), rho_t = max(rho, 1 / (t + 1));
- after the last epoch one pass over all rows sets q(v) to its optimum at the trained
  hyperparameters (exact for a Gaussian likelihood: the bound of Titsias 2009), and the ELBO
  of that q is recorded.

Prediction (Gaussian protocol of :mod:`surrogates.contract`): with K_*u (D x QM) at a point,
beta = L^-T m and P = L^-T (I - S) L^-1 cached once,

    mu_* = K_*u beta,     Sigma_f* = k_** - K_*u P K_u*        (D x D per point, batched).

Written by hand, not on GPyTorch's ``VariationalStrategy``: the kernel's K_fu and K_uu are
already here (:func:`surrogates.sparse_gp.Kfu`, :func:`~surrogates.sparse_gp.Kuu`), the ELBO and
the natural-gradient step of a Gaussian likelihood are closed-form, and prediction needs the
D x D covariance of each point only. Measured against a plain GPyTorch SVGP on augmented
inputs [x, index] (RBF kernel, 384 inducing points, 13 + 1 inputs, one torch thread, shared
cores): the one-point 6 x 6 covariance took 3.6 ms there against 0.5 ms by matrix products, a
batch of 256 points 537 ms against 42 ms (GPyTorch forms the joint covariance of every point).

The model keeps no training set: its file holds the hyperparameters, the inducing inputs and
q(v) (``Z``, ``q_mu``, ``q_sqrt``), whatever the number of training rows.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import torch

from remus_env.dataset import Dataset

from .calibration import HorizonCalibration
from .device import DeviceLike, resolve_device
from .inference import TrainingData, package
from .kernels import Hyper, components, prior_cov
from .linalg import LOG_2PI, _one_blas_thread
from .narx import NARXConfig, Scaler, common_sample_time, training_data
from .persistence import ModelFileError, SavedModel, checked_tensor
from .sparse_gp import Kfu, Kuu, inducing_inputs

Tensor = torch.Tensor

#: jitter added to K_uu's diagonal (its diagonal is 1 in the standardised form)
JITTER = 1e-6
#: rows the inducing-input k-means and the heuristic start see at most (every row beyond adds nothing)
START_ROWS = 4000
#: rows per block of the final full pass (memory: block x D x QM floats)
PASS_ROWS = 4096


@dataclass
class SVGPConfig:
    """Structure and training settings of a :class:`SVGP` (stored with the model).

    :param narx: NARX lags and layout
    :param Q: latent processes (each with its own smoothing kernel per output and its own
        inducing points)
    :param num_inducing: inducing points per latent process (at most the training rows)
    :param batch_size: regressor rows per minibatch (at most the training rows); None:
        :func:`default_batch` of the training rows
    :param epochs: passes over the training rows
    :param lr: Adam's step on the hyperparameters and inducing inputs
    :param ngd_step: the smallest natural-gradient step rho on q(v) (in (0, 1])
    :param learn_inducing: train the inducing inputs (True) or keep the k-means centres
    :param noise_floor: lower bound of the noise variances (scaled units)
    :param seed: seed of the start, the inducing inputs and the minibatch order
    """

    narx: NARXConfig = field(default_factory=NARXConfig)
    Q: int = 2
    num_inducing: int = 64
    batch_size: "int | None" = None
    epochs: int = 30
    lr: float = 0.03
    ngd_step: float = 0.1
    learn_inducing: bool = True
    noise_floor: float = 1e-6
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.narx, NARXConfig):
            raise ValueError(f"narx must be a NARXConfig, got {type(self.narx).__name__}")
        for name, least in (("Q", 1), ("num_inducing", 1), ("batch_size", 1), ("epochs", 0), ("seed", 0)):
            value = getattr(self, name)
            if name == "batch_size" and value is None:
                continue
            if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)) or value < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
            setattr(self, name, int(value))
        for name, upper in (("lr", math.inf), ("ngd_step", 1.0), ("noise_floor", math.inf)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0 < value <= upper) \
                    or not math.isfinite(value):
                raise ValueError(f"{name} must be a number in (0, {upper}], got {value!r}")
            setattr(self, name, float(value))
        if not isinstance(self.learn_inducing, (bool, np.bool_)):
            raise ValueError(f"learn_inducing must be true or false, got {self.learn_inducing!r}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["narx"] = self.narx.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SVGPConfig":
        d = dict(d)
        d["narx"] = NARXConfig(**d["narx"])
        return cls(**d)


def default_batch(rows: int) -> int:
    """The minibatch of ``rows`` training rows when none is given: N / 16 rows (16 steps an
    epoch) within [64, 512], at most N. Above 512 rows a step's fixed cost (the QM x QM
    factorisations) is small beside its rows' (measured: 170 us a row at 1 024, 340-430 us at 256)."""
    return min(rows, 512, max(64, rows // 16))


@dataclass(frozen=True)
class Variational:
    """q(v) = N(m, R R^T) of the whitened inducing outputs, and the prediction factors.

    :param q_mu: m (QM,)
    :param q_sqrt: R, lower triangular (QM, QM)
    """

    q_mu: Tensor
    q_sqrt: Tensor


def whitening(h: Hyper, Z: Tensor) -> Tensor:
    """L = chol(K_uu + jitter I) (QM, QM), block-diagonal over the latents (differentiable)."""
    K = Kuu(h, Z)
    return torch.linalg.cholesky(K + JITTER * torch.eye(K.shape[0], dtype=K.dtype, device=K.device))


def projections(L: Tensor, q: "Variational") -> tuple[Tensor, Tensor, Tensor]:
    """(L^-1, beta = L^-T m, P = L^-T (I - R R^T) L^-1): with them mu = K_fu beta and
    var_f = k_ff - diag(K_fu P K_uf), so no (D B x QM) triangular solve enters a step."""
    eye = torch.eye(L.shape[0], dtype=L.dtype, device=L.device)
    Li = torch.linalg.solve_triangular(L, eye, upper=False)
    W = Li.T @ q.q_sqrt
    P = Li.T @ Li - W @ W.T
    return Li, Li.T @ q.q_mu, 0.5 * (P + P.T)


def expected_log_lik(K: Tensor, y: Tensor, kdiag: Tensor, noise: Tensor, beta: Tensor, P: Tensor) -> Tensor:
    """sum_{i,d} E_q[log N(y_id | f_id, sigma_d^2)] for K_fu (D B, QM), targets y (D B,), prior
    variances kdiag (D B,), noise variances (D B,) and the :func:`projections` beta, P."""
    mu = K @ beta
    var = kdiag - ((K @ P) * K).sum(1)
    return -0.5 * (LOG_2PI * y.numel() + torch.log(noise).sum() + (((y - mu) ** 2 + var) / noise).sum())


def data_term_backward(K: Tensor, y: Tensor, kdiag: Tensor, noise: Tensor, beta: Tensor, P: Tensor, G: Tensor,
                       scale: float) -> float:
    """-scale x :func:`expected_log_lik` with its gradient sent back by hand into K (D B, QM),
    beta, P, kdiag and noise (those that require it); returns the value.

    Written out because autograd spends two more (D B x QM x QM) products on it: with
    r = y - mu, g_mu = -scale r / sigma^2 and g_var = scale / (2 sigma^2),

        dK = g_mu beta^T - 2 g_var (K P),   dbeta = K^T g_mu,   dP = -K^T diag(g_var) K = -scale/2 G,

    where K P is the forward pass's own product and G = K^T diag(1/sigma^2) K the one the
    natural-gradient step forms anyway: two such products a step instead of four.
    """
    with torch.no_grad():
        Kd, bd, nd = K.detach(), beta.detach(), noise.detach()
        KP = Kd @ P.detach()
        r = y - Kd @ bd
        e = r * r + kdiag.detach() - (KP * Kd).sum(1)
        loss = 0.5 * scale * (LOG_2PI * y.numel() + torch.log(nd).sum() + (e / nd).sum())
        g_mu = -scale * r / nd
        g_var = 0.5 * scale / nd
        grads = {"K": (K, g_mu[:, None] * bd[None, :] - 2.0 * g_var[:, None] * KP), "beta": (beta, Kd.T @ g_mu),
                 "P": (P, -0.5 * scale * G), "kdiag": (kdiag, g_var),
                 "noise": (noise, 0.5 * scale * (1.0 / nd - e / (nd * nd)))}
    live = [(t, g) for t, g in grads.values() if t.requires_grad]
    if live:
        torch.autograd.backward([t for t, _ in live], [g for _, g in live])
    return float(loss)


def kl_whitened(v: "Variational") -> Tensor:
    """KL(N(m, R R^T) || N(0, I)) = 1/2 (tr(R R^T) + m^T m - QM - log|R R^T|)."""
    R = v.q_sqrt
    return 0.5 * (R.square().sum() + v.q_mu.square().sum() - R.shape[0]
                  - 2.0 * torch.log(R.diagonal().abs()).sum())


class NaturalParameters:
    """The natural parameters (theta = S^-1 m, Lam = S^-1) of q(v), their step and q(v) itself.

    :param size: QM
    :param like: a tensor of the dtype and device to use
    """

    def __init__(self, size: int, like: Tensor) -> None:
        self.theta = torch.zeros(size, dtype=like.dtype, device=like.device)
        self.lam = torch.eye(size, dtype=like.dtype, device=like.device)

    @staticmethod
    def statistics(K: Tensor, y: Tensor, noise: Tensor) -> tuple[Tensor, Tensor]:
        """(K^T y / sigma^2, G = K^T diag(1/sigma^2) K) of the rows of K_fu (D B, QM)."""
        Kw = K / noise[:, None]
        return Kw.T @ y, K.T @ Kw

    @staticmethod
    def optimum(Ky: Tensor, G: Tensor, Li: Tensor, scale: float) -> tuple[Tensor, Tensor]:
        """(theta, Lam) of the optimal q(v) for rows of :meth:`statistics` (Ky, G), A = K_fu L^-T,
        scaled by ``scale`` (N / b on a minibatch): (scale A^T y / sigma^2, I + scale A^T A / sigma^2)."""
        lam = scale * (Li @ G @ Li.T)
        lam = 0.5 * (lam + lam.T)
        lam.diagonal().add_(1.0)
        return scale * (Li @ Ky), lam

    def step(self, theta: Tensor, lam: Tensor, rho: float) -> None:
        """Move a share ``rho`` towards (theta, Lam): the natural-gradient step of a Gaussian likelihood."""
        self.theta = (1.0 - rho) * self.theta + rho * theta
        self.lam = (1.0 - rho) * self.lam + rho * lam

    def distribution(self) -> Variational:
        """q(v): m = Lam^-1 theta and a lower-triangular square root R of S = Lam^-1."""
        lam = 0.5 * (self.lam + self.lam.T)
        C = torch.linalg.cholesky(lam)
        m = torch.cholesky_solve(self.theta[:, None], C)[:, 0]
        S = torch.cholesky_inverse(C)
        return Variational(m, torch.linalg.cholesky(0.5 * (S + S.T)))


class SVGP(SavedModel):
    """Stochastic variational convolved MOGP (see the module docstring).

    Typical use::

        model = SVGP(SVGPConfig(narx=narx, Q=2)).fit(records)
        pred = model.predict(X)          # X: (B, p) scaled regressors
        pred["mean"], pred["cov_y"]      # (B, D), (B, D, D)

    :param config: structure and training settings (default ``SVGPConfig()``)
    :param device: where the model computes (:mod:`surrogates.device`)
    """

    kind = "mogp_svgp"

    def __init__(self, config: "SVGPConfig | None" = None, device: DeviceLike = "cpu") -> None:
        self.config = config or SVGPConfig()
        self.device = resolve_device(device)
        self.trained_device: "str | None" = None
        self.narx = self.config.narx
        self.scaler: "Scaler | None" = None
        self.hyper: "Hyper | None" = None
        #: inducing inputs (Q, M, p)
        self.Z: "Tensor | None" = None
        self.q: "Variational | None" = None
        #: negative ELBO per training row after each epoch
        self.history: list[float] = []
        #: ELBO of the final q(v) over every training row (None before training)
        self.elbo: "float | None" = None
        self.rows = 0
        self.train_seconds = 0.0
        self.sample_time: "float | None" = None
        self.trained_on: list[str] = []
        self.calibration: dict[str, HorizonCalibration] = {}
        self._cols = torch.as_tensor(self.narx.columns(), device=self.device)
        #: the prediction factors (beta (QM,), P (QM, QM), k_** (D, D)), cached by training and loading
        self.factors: "tuple[Tensor, Tensor, Tensor] | None" = None

    # ------------------------------------------------------------------ registry
    @property
    def name(self) -> str:
        return self.kind

    def settings(self) -> dict[str, Any]:
        """The registry settings of this model's configuration."""
        c = self.config
        return {"Q": c.Q, "num_inducing": c.num_inducing, "batch_size": c.batch_size, "epochs": c.epochs,
                "lr": c.lr}

    def training_steps(self) -> tuple[int, str]:
        """(epochs, ``"epoch"``): ``fit``'s callback reports once per epoch."""
        return self.config.epochs, "epoch"

    @property
    def trained(self) -> bool:
        return self.q is not None

    @property
    def noise_variance(self) -> np.ndarray:
        """(D,) observation-noise variances sigma_d^2 (scaled units)."""
        return self._trained()[0].noise.detach().cpu().numpy().copy()

    def nll(self) -> float:
        """The negative ELBO of the trained model over its training rows: an upper bound of the
        negative log marginal likelihood (no training set is kept to evaluate more)."""
        self._trained()
        assert self.elbo is not None
        return -self.elbo

    # ------------------------------------------------------------------ layout
    def inputs(self, X: "np.ndarray | Tensor") -> Tensor:
        """Full regressors (B, n_regressors) -> per-output inputs (D, B, p).

        :raises ValueError: wrong shape
        """
        X = torch.as_tensor(X, dtype=torch.float64, device=self.device)
        n = self.narx.n_regressors
        if X.ndim != 2 or X.shape[1] != n:
            raise ValueError(f"prediction inputs must have shape (B, {n}), got {tuple(X.shape)}")
        return X[:, self._cols].permute(1, 0, 2)

    def _resize(self, narx: NARXConfig) -> None:
        if narx is not self.narx:
            self.config = dataclasses.replace(self.config, narx=narx)
            self.narx = narx
            self._cols = torch.as_tensor(narx.columns(), device=self.device)

    # ------------------------------------------------------------------ training
    def fit(self, data: "Sequence[Dataset] | tuple[np.ndarray, np.ndarray]", scaler: "Scaler | None" = None,
            callback: "Callable[[int, float], None] | None" = None) -> "SVGP":
        """Train on records (their NARX regressors) or on ``(X, Y)`` already scaled.

        :param data: training datasets or a tuple (X (N, p), Y (N, D))
        :param scaler: for ``(X, Y)``, the scaler that produced them (stored with the model)
        :param callback: ``callback(epoch, negative ELBO per row)`` after every epoch
        :raises ValueError: a minibatch or more inducing points than training rows, too little data
        """
        t0 = time.perf_counter()
        if isinstance(data, tuple):
            X, Y = data
            self.scaler = scaler
            if scaler is not None:
                self._resize(self.narx.sized(scaler.n_outputs, scaler.n_inputs))
        else:
            records = list(data)
            self._resize(self.narx.sized_for(records))
            X, Y, self.scaler = training_data(records, self.narx, scaler)
            self.trained_on = [d.name for d in records]
            self.sample_time = common_sample_time(records)
        X, Y = np.asarray(X, float), np.asarray(Y, float)
        c = self.config
        data_t = TrainingData.from_arrays(self.narx, X, Y, self.device)  # shapes, NaN and inf checked
        N = data_t.N
        if N < 2:
            raise ValueError(f"too little data: {N} regressor rows")
        if c.batch_size is not None and c.batch_size > N:
            raise ValueError(f"batch_size {c.batch_size} is larger than the {N} training rows: give at most {N}")
        if c.num_inducing > N:
            raise ValueError(f"num_inducing {c.num_inducing} is more inducing points than the {N} training rows: "
                             f"give at most {N}")
        rng = np.random.default_rng(c.seed)
        gen = torch.Generator().manual_seed(c.seed)
        self.history = []
        with _one_blas_thread():
            h0, Z0 = self._start(X, Y, rng)
            h, Z, q = self._train(data_t, h0, Z0, gen, callback)
        self.hyper, self.Z, self.q = h, Z, q
        self.rows = N
        self._precompute()
        self.train_seconds = time.perf_counter() - t0
        self.trained_device = str(self.device)
        return self

    def _start(self, X: np.ndarray, Y: np.ndarray, rng: np.random.Generator) -> tuple[Hyper, Tensor]:
        """The data-driven start of the FITC MOGP with Q latents (:meth:`surrogates.mogp.MOGP.initial_hyper`:
        median-heuristic widths split between smoothing kernel and latent, sensitivities from the
        leading eigenvector, noise 1 % of the variance) on at most :data:`START_ROWS` rows, and the
        k-means inducing inputs of :func:`surrogates.sparse_gp.inducing_inputs` on the same rows."""
        from .mogp import MOGP, MOGPConfig, make_inference

        c = self.config
        rows = rng.choice(X.shape[0], size=min(X.shape[0], START_ROWS), replace=False)
        fitc = MOGP(MOGPConfig(narx=self.narx, Q=c.Q, inference="fitc", num_inducing=c.num_inducing,
                               noise_floor=c.noise_floor), self.device)
        fitc.data = TrainingData.from_arrays(self.narx, X[rows], Y[rows], self.device)
        fitc.inference = make_inference(fitc.config, fitc.data)
        h = fitc.initial_hyper(rng)
        Z = inducing_inputs(fitc.data.X[0].cpu().numpy(), c.num_inducing, c.Q, rng, self.device)
        return h, Z

    def _train(self, data: TrainingData, h0: Hyper, Z0: Tensor, gen: torch.Generator,
               callback: "Callable[[int, float], None] | None") -> tuple[Hyper, Tensor, Variational]:
        """Alternating natural-gradient steps on q(v) and Adam steps on the hyperparameters and
        inducing inputs over minibatches (module docstring); then the full pass."""
        c = self.config
        N = data.N
        floor = c.noise_floor
        assert h0.ell_u is not None
        raw = {"log_ell": torch.log(h0.ell).clone(), "S": h0.S.clone(), "log_ell_u": torch.log(h0.ell_u).clone(),
               "log_noise": torch.log((h0.noise - floor).clamp_min(floor)).clone()}
        Z = Z0.clone()
        leaves = list(raw.values()) + ([Z] if c.learn_inducing else [])
        for t in leaves:
            t.requires_grad_(True)

        def hyper() -> Hyper:
            return Hyper(torch.exp(raw["log_ell"]), raw["S"], floor + torch.exp(raw["log_noise"]),
                         torch.exp(raw["log_ell_u"]))

        nat = NaturalParameters(c.Q * Z.shape[1], Z)
        opt = torch.optim.Adam(leaves, lr=c.lr)
        b = c.batch_size or default_batch(N)
        scale = N / b
        step = 0
        for epoch in range(c.epochs):
            perm = torch.randperm(N, generator=gen, device="cpu").to(self.device)
            total = 0.0
            batches = N // b  # whole minibatches only: each the same size, each step unbiased
            for k in range(batches):
                idx = perm[k * b:(k + 1) * b]
                h = hyper()
                K, y, kdiag, noise = self._batch(data, idx, h, Z)
                L = whitening(h, Z)
                with torch.no_grad():
                    Li = torch.linalg.solve_triangular(L.detach(), torch.eye(L.shape[0], dtype=L.dtype,
                                                                             device=L.device), upper=False)
                    Ky, G = NaturalParameters.statistics(K.detach(), y, noise.detach())
                    nat.step(*NaturalParameters.optimum(Ky, G, Li, scale), max(c.ngd_step, 1.0 / (step + 1)))
                    q = nat.distribution()
                _, beta, P = projections(L, q)
                opt.zero_grad()
                total += data_term_backward(K, y, kdiag, noise, beta, P, G, scale) + float(kl_whitened(q))
                opt.step()
                step += 1
            self.history.append(total / batches / N)
            if callback is not None:
                callback(epoch + 1, self.history[-1])
        h = Hyper(*(t.detach().clone() for t in (torch.exp(raw["log_ell"]), raw["S"],
                                                 floor + torch.exp(raw["log_noise"]), torch.exp(raw["log_ell_u"]))))
        Z = Z.detach().clone()
        q, self.elbo = self._final_pass(data, h, Z)
        return h, Z, q

    def _batch(self, data: TrainingData, idx: Tensor, h: Hyper, Z: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """For the rows ``idx``: K_fu (D B, QM), targets y, prior variances and noise (D B,)."""
        B = int(idx.shape[0])
        K = Kfu(data.X[:, idx], h, Z)
        y = data.Y[idx].T.reshape(-1)
        kdiag = prior_cov(components(h)).diagonal().repeat_interleave(B)
        return K, y, kdiag, h.noise.repeat_interleave(B)

    @torch.no_grad()
    def _final_pass(self, data: TrainingData, h: Hyper, Z: Tensor) -> tuple[Variational, float]:
        """q(v) at its optimum over every row (natural parameters summed block by block) and its ELBO."""
        N = data.N
        nat = NaturalParameters(h.Q * Z.shape[1], Z)
        theta, lam = nat.theta, nat.lam
        L = whitening(h, Z)
        Li = torch.linalg.solve_triangular(L, torch.eye(L.shape[0], dtype=L.dtype, device=L.device), upper=False)
        blocks = [torch.arange(s, min(N, s + PASS_ROWS), device=self.device) for s in range(0, N, PASS_ROWS)]
        for idx in blocks:
            K, y, _, noise = self._batch(data, idx, h, Z)
            t, lm = NaturalParameters.optimum(*NaturalParameters.statistics(K, y, noise), Li, 1.0)
            lm.diagonal().sub_(1.0)
            theta, lam = theta + t, lam + lm
        nat.step(theta, lam, 1.0)
        q = nat.distribution()
        _, beta, P = projections(L, q)
        elbo = -kl_whitened(q)
        for idx in blocks:
            elbo = elbo + expected_log_lik(*self._batch(data, idx, h, Z), beta, P)
        return q, float(elbo)

    # ------------------------------------------------------------------ prediction
    def _trained(self) -> tuple[Hyper, Tensor, Variational]:
        if self.hyper is None or self.Z is None or self.q is None:
            raise RuntimeError("the model is not trained; call fit() or load()")
        return self.hyper, self.Z, self.q

    @torch.no_grad()
    def _precompute(self) -> None:
        """beta = L^-T m, P = L^-T (I - R R^T) L^-1 and k_** (module docstring)."""
        h, Z, q = self._trained()
        _, beta, P = projections(whitening(h, Z), q)
        self.factors = (beta, P, prior_cov(components(h)))

    def _cross(self, X: "np.ndarray | Tensor") -> Tensor:
        """K_*u (D, B, QM), as :func:`surrogates.sparse_gp.Kfu` lays it out (contiguous)."""
        h, Z, _ = self._trained()
        Xs = self.inputs(X)
        D, B, _ = Xs.shape
        return Kfu(Xs, h, Z).reshape(D, B, -1)

    @torch.no_grad()
    def predict_mean(self, X: "np.ndarray | Tensor") -> Tensor:
        """(B, D) predictive mean K_*u beta."""
        K = self._cross(X)
        assert self.factors is not None
        return (K @ self.factors[0]).T

    @torch.no_grad()
    def predict(self, X: "np.ndarray | Tensor", full_cov: bool = True) -> dict[str, Tensor]:
        """Predictive distribution of the next-step (scaled) outputs at regressors ``X`` (B, p):
        ``mean`` (B, D), ``var_f``/``var_y`` (B, D) and with ``full_cov`` ``cov_f``/``cov_y`` (B, D, D)."""
        h, _, _ = self._trained()
        K = self._cross(X)
        assert self.factors is not None
        beta, P, kss = self.factors
        D, B, M = K.shape
        T = (K.reshape(D * B, M) @ P).reshape(D, B, M)  # the one (D B x QM x QM) product of a prediction
        cov_f = kss[None] - torch.bmm(T.transpose(0, 1), K.permute(1, 2, 0))
        return package((K @ beta).T, cov_f, h.noise, full_cov)

    def to(self, device: DeviceLike) -> "SVGP":
        """Move the model to ``device`` in place (its tensors and cached factors); returns the model."""
        dev = resolve_device(device)
        if dev == self.device:
            return self
        self.device = dev
        self._cols = self._cols.to(dev)
        if self.hyper is not None and self.Z is not None and self.q is not None:
            h = self.hyper
            assert h.ell_u is not None
            self.hyper = Hyper(h.ell.to(dev), h.S.to(dev), h.noise.to(dev), h.ell_u.to(dev))
            self.Z = self.Z.to(dev)
            self.q = Variational(self.q.q_mu.to(dev), self.q.q_sqrt.to(dev))
            self._precompute()
        return self

    # ------------------------------------------------------------------ persistence
    def state(self) -> tuple[dict[str, Any], dict[str, Tensor]]:
        """(metadata, tensors) of the trained model (:mod:`surrogates.persistence`)."""
        h, Z, q = self._trained()
        assert h.ell_u is not None
        tensors = {"ell": h.ell, "S": h.S, "noise": h.noise, "ell_u": h.ell_u, "Z": Z, "q_mu": q.q_mu,
                   "q_sqrt": q.q_sqrt}
        meta = {"kind": self.kind, "config": self.config.to_dict(),
                "scaler": None if self.scaler is None else self.scaler.to_dict(),
                **({} if self.scaler is None else self.scaler.channels()),
                "training": {"rows": self.rows, "train_seconds": self.train_seconds, "elbo": self.elbo,
                             "datasets": self.trained_on, "sample_time": self.sample_time,
                             **({} if self.trained_device is None else {"device": self.trained_device})},
                "predictive_variance": "var_y/cov_y include the noise variance; var_f/cov_f are latent",
                "calibration": {k: v.to_dict() for k, v in self.calibration.items()}}
        return meta, tensors

    @classmethod
    def from_state(cls, meta: dict[str, Any], tensors: dict[str, Tensor], where: str = "model",
                   device: DeviceLike = "cpu") -> "SVGP":
        """Rebuild a saved model, checking the configuration, the scaler, every tensor's shape
        and values (widths and noise > 0, q_sqrt lower triangular with a non-zero diagonal) and
        the ELBO record.

        :raises ModelFileError: naming the problem
        """
        try:
            config = SVGPConfig.from_dict(meta["config"])
        except (KeyError, TypeError, ValueError, OverflowError) as e:
            raise ModelFileError(f"{where}: incompatible SVGP configuration ({e})") from None
        model = cls(config, device)
        try:
            training = model.restore_scaled(meta, config.narx)
            elbo, rows = training.get("elbo"), training.get("rows")
            if isinstance(elbo, bool) or not isinstance(elbo, (int, float)) or not math.isfinite(elbo):
                raise ValueError(f"training.elbo must be a number, got {str(elbo)[:40]!r}")
            if isinstance(rows, bool) or not isinstance(rows, int) or rows < 1:
                raise ValueError(f"training.rows must be a positive integer, got {str(rows)[:40]!r}")
        except (TypeError, ValueError) as e:
            raise ModelFileError(f"{where}: {e}") from None
        try:
            model._load_tensors(tensors)
        except (KeyError, ValueError) as e:
            raise ModelFileError(f"{where}: tensors do not fit the configuration ({e})") from None
        model.restore_training(training)
        model.elbo, model.rows = float(elbo), rows
        try:
            model._precompute()
        except RuntimeError as e:  # torch.linalg's failed factorisation
            raise ModelFileError(f"{where}: the saved hyperparameters give no valid factorisation "
                                 f"({str(e)[:200]})") from None
        return model

    def _load_tensors(self, tensors: dict[str, Tensor]) -> None:
        c = self.config
        Q, D, p = c.Q, self.narx.n_outputs, int(self._cols.shape[1])
        Z = checked_tensor(tensors, "Z")
        assert Z is not None
        if Z.ndim != 3 or Z.shape[0] != Q or Z.shape[2] != p or Z.shape[1] != c.num_inducing:
            raise ValueError(f"tensor 'Z' has shape {tuple(Z.shape)}, expected ({Q}, {c.num_inducing}, {p})")
        M = Q * c.num_inducing
        got = {"ell": checked_tensor(tensors, "ell", (Q, D, p), positive=True),
               "S": checked_tensor(tensors, "S", (Q, D)),
               "noise": checked_tensor(tensors, "noise", (D,), positive=True),
               "ell_u": checked_tensor(tensors, "ell_u", (Q, p), positive=True),
               "q_mu": checked_tensor(tensors, "q_mu", (M,)),
               "q_sqrt": checked_tensor(tensors, "q_sqrt", (M, M))}
        unknown = sorted(set(tensors) - set(got) - {"Z"})
        if unknown:
            raise ValueError(f"tensors {unknown} are not part of a {self.kind} model")
        f = {k: v.to(device=self.device, dtype=torch.float64) for k, v in got.items() if v is not None}
        R = f["q_sqrt"]
        if bool((torch.triu(R, 1) != 0).any()) or not bool((R.diagonal() != 0).all()):
            raise ValueError("tensor 'q_sqrt' must be lower triangular with a non-zero diagonal")
        if not bool((f["S"] ** 2).sum(0).gt(0).all()):
            raise ValueError("tensor 'S': an output has all its sensitivities 0 (no signal)")
        self.hyper = Hyper(f["ell"], f["S"], f["noise"], f["ell_u"])
        self.Z = Z.to(device=self.device, dtype=torch.float64)
        self.q = Variational(f["q_mu"], R)
