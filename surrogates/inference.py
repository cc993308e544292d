"""What exact, PITC and FITC inference share: the training data, the :class:`Inference` interface
and the packaging of a predictive distribution.

:class:`surrogates.mogp.MOGP` holds one inference object (``model.inference``), made from
``MOGPConfig.inference`` when the training data are set; everything that depends on the
approximation lives behind this interface (``docs/mogp-math.md`` sections 5-8):

- ``nll(h)``: the negative log marginal likelihood, -log p(y | X, theta) (R&W eq. 2.30 for the
  exact GP; the PITC / FITC approximate marginal likelihood, section 8.2), with its gradient
  accumulated in the leaves of ``h`` when ``need_grad``;
- ``independent_stage(max_iter)``: the uncoupled first stage of training (one GP per output),
  if the inference has one;
- ``precompute(h)``: the training-side factors of the predictive distribution (for the exact GP
  L = chol(K_y) and alpha = K_y^-1 y, R&W Alg. 2.1);
- ``predict(Xs)`` / ``predict_mean(Xs)``: predictive mean mu_* and latent covariance S_f*
  (D x D per test point, section 7.1); :func:`package` adds the noise;
- ``mean_jacobian(Xs)`` and ``loo()`` where the inference has them (exact only).

The model (:class:`~surrogates.mogp.MOGP`) keeps the hyperparameters, their parameterisation
and the optimiser; an inference object never reads the model.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable, ClassVar

import numpy as np
import torch

from .kernels import Hyper, components, prior_cov
from .narx import NARXConfig

Tensor = torch.Tensor


@dataclass(frozen=True)
class TrainingData:
    """The training set of a MOGP, in the kernel's layout (float64, on the model's device).

    :param X_full: the regressors as given (N, n_out ny + n_in nu)
    :param X: per-output inputs (D, N, p): output d sees ``X_full[:, cols[d]]``
    :param Y: targets (N, D)
    :param y: targets stacked output-major (D N,): y = [Y_:1; ...; Y_:D]
    :param cols: regressor columns of each output's input (D, p)
    :param shared: every output sees the same regressor (the ``"all"`` layout)
    """

    X_full: Tensor
    X: Tensor
    Y: Tensor
    y: Tensor
    cols: Tensor
    shared: bool

    @classmethod
    def from_arrays(cls, narx: NARXConfig, X: np.ndarray, Y: np.ndarray,
                    device: "torch.device | str" = "cpu") -> "TrainingData":
        """Checked and laid out: ``X`` (N, n_out ny + n_in nu) regressors and ``Y`` (N, n_out) targets, scaled.

        :param device: where the tensors live (:mod:`surrogates.device`); float64 on every device
        :raises ValueError: wrong shapes, NaN or inf
        """
        if X.ndim != 2 or X.shape[1] != narx.n_regressors:
            raise ValueError(f"regressors must have {narx.n_regressors} columns, got shape {X.shape}")
        D = narx.n_outputs
        if Y.shape != (X.shape[0], D):
            raise ValueError(f"targets must have shape ({X.shape[0]}, {D}), got {Y.shape}")
        if not (np.isfinite(X).all() and np.isfinite(Y).all()):
            raise ValueError("NaN or inf in the training regressors or targets")
        cols = torch.as_tensor(narx.columns(), device=device)
        X_full = torch.as_tensor(X, dtype=torch.float64, device=device)
        Yt = torch.as_tensor(Y, dtype=torch.float64, device=device)
        return cls(X_full=X_full, X=X_full[:, cols].permute(1, 0, 2).contiguous(), Y=Yt, y=Yt.T.reshape(-1),
                   cols=cols, shared=narx.layout == "all")

    @property
    def device(self) -> torch.device:
        """Where the tensors live."""
        return self.X_full.device

    @property
    def D(self) -> int:
        """Outputs."""
        return int(self.Y.shape[1])

    @property
    def N(self) -> int:
        """Training rows (time steps)."""
        return int(self.X.shape[1])

    @property
    def p(self) -> int:
        """Inputs per output."""
        return int(self.X.shape[2])

    def inputs(self, X: "np.ndarray | Tensor") -> Tensor:
        """Full regressors (B, n_out ny + n_in nu) -> per-output inputs (D, B, p).

        :raises ValueError: wrong shape
        """
        X = torch.as_tensor(X, dtype=torch.float64, device=self.X_full.device)
        n = self.X_full.shape[1]
        if X.ndim != 2 or X.shape[1] != n:
            raise ValueError(f"prediction inputs must have shape (B, {n}), got {tuple(X.shape)}")
        return X[:, self.cols].permute(1, 0, 2)


def _same(h: Hyper) -> Hyper:
    return h


@dataclass(frozen=True)
class IndependentStage:
    """Stage 1 of training (section 5.4): the uncoupled model, one GP per output (D factorisations
    of N x N), optimised from ``restarts`` starts before the coupled objective.

    :param objective: NLL at a :class:`~surrogates.kernels.Hyper`, gradients accumulated in its leaves
    :param start: a start of the model -> the stage's parameterisation (e.g. gg -> ggwhite)
    :param finish: the stage's optimum -> a start of the coupled stage (before the coupling signs)
    """

    objective: Callable[[Hyper], float]
    start: Callable[[Hyper], Hyper] = _same
    finish: Callable[[Hyper], Hyper] = _same


class Inference(ABC):
    """One inference of the convolved MOGP (see the module docstring).

    :param data: the training set
    :param coupled: False gives the independent-GP baseline (no cross-covariances)
    """

    #: ``MOGPConfig.inference`` of this class
    name: ClassVar[str]
    #: the kernel has an SE latent (gg: sparse inference puts its inducing points on it) rather
    #: than a white-noise one (ggwhite); section 4
    latent: ClassVar[bool]

    def __init__(self, data: TrainingData, coupled: bool) -> None:
        self.data = data
        self.coupled = coupled

    # ------------------------------------------------------------------ training
    def prepare(self, rng: np.random.Generator) -> None:
        """Choose what the inference fixes from the data before training (sparse: the inducing
        inputs); nothing by default.

        :param rng: the training's random generator
        """
        return None

    @property
    def joint_stage(self) -> bool:
        """Whether :meth:`nll` is optimised after the independent stage (the coupled stage)."""
        return True

    def independent_stage(self, max_iter: int) -> "IndependentStage | None":
        """Stage 1 of training, or None where there is none.

        :param max_iter: its L-BFGS-B iterations per restart (``MOGPConfig.max_iter_independent``)
        """
        return None

    @abstractmethod
    def nll(self, h: Hyper, need_grad: bool = False) -> float:
        """Negative log marginal likelihood at ``h``.

        :param h: hyperparameters (leaves with ``requires_grad`` where ``need_grad``)
        :param need_grad: accumulate dNLL/dh in ``h``'s leaves
        """

    # ------------------------------------------------------------------ prediction
    @abstractmethod
    def precompute(self, h: Hyper) -> None:
        """Cache the training-side factors of the predictive distribution at ``h``.

        :param h: trained hyperparameters
        """

    @abstractmethod
    def predict(self, Xs: Tensor) -> tuple[Tensor, Tensor]:
        """Predictive mean (B, D) and latent covariance S_f* (B, D, D) at per-output inputs ``Xs`` (D, B, p)."""

    @abstractmethod
    def predict_mean(self, Xs: Tensor) -> Tensor:
        """Predictive mean (B, D) at per-output inputs ``Xs`` (D, B, p)."""

    def mean_jacobian(self, Xs: Tensor) -> Tensor:
        """d mean / d (full regressor) (B, D, 6 ny + 3 nu) at per-output inputs ``Xs`` (D, B, p).

        :raises NotImplementedError: where the inference has no analytic Jacobian
        """
        raise NotImplementedError("the analytic mean Jacobian is implemented for exact inference")

    def loo(self) -> dict[str, Tensor]:
        """Leave-one-time-step-out residuals (N, D) and covariances (N, D, D) (section 7.2).

        :raises NotImplementedError: where the inference has no closed form
        """
        raise NotImplementedError("leave-one-out is implemented for exact inference")

    # ------------------------------------------------------------------ persistence
    def tensors(self) -> dict[str, Tensor]:
        """Tensors of the inference saved with the model (``tensors.pt``); none by default."""
        return {}

    def tensor_names(self) -> tuple[str, ...]:
        """Names of the tensors :meth:`tensors` saves (to tell a model file's unknown tensors)."""
        return ()

    def load_tensors(self, tensors: dict[str, Tensor]) -> None:
        """Restore what :meth:`tensors` saved.

        :param tensors: a model file's tensors
        :raises KeyError: a tensor is missing
        :raises ValueError: a tensor of the wrong shape, type or with NaN or inf
        """
        return None


def prior(h: Hyper, coupled: bool) -> tuple[list[tuple[Tensor, Tensor]], Tensor]:
    """The kernel components [(C, P)] of ``h``, detached, and the prior covariance k_** (D, D)."""
    comps = [(C.detach(), P.detach()) for C, P in components(h, coupled)]
    return comps, prior_cov(comps)


def not_trained() -> RuntimeError:
    """The error of a prediction before the factors are cached."""
    return RuntimeError("the model is not trained; call fit() or load()")


def package(mean: Tensor, cov_f: Tensor, noise: Tensor, full_cov: bool) -> dict[str, Tensor]:
    """The predictive distribution as :meth:`surrogates.mogp.MOGP.predict` returns it.

    S_f* symmetrised, its diagonal floored at 1e-10 (cancellation in k_** - V^T V, section 7.1);
    S_y* = S_f* + diag(sigma_d^2).

    :param mean: mu_* (B, D)
    :param cov_f: latent covariance (B, D, D)
    :param noise: noise variances sigma_d^2 (D,)
    :param full_cov: also return the D x D covariances
    :returns: ``mean``, ``var_f``, ``var_y`` (B, D) and with ``full_cov`` ``cov_f``, ``cov_y`` (B, D, D)
    """
    cov_f = 0.5 * (cov_f + cov_f.transpose(1, 2))
    idx = torch.arange(cov_f.shape[-1], device=cov_f.device)
    cov_f[:, idx, idx] = cov_f[:, idx, idx].clamp_min(1e-10)  # cancellation floor (section 7.1)
    cov_y = cov_f + torch.diag(noise)[None]
    out = {"mean": mean, "var_f": cov_f.diagonal(dim1=1, dim2=2).clone(),
           "var_y": cov_y.diagonal(dim1=1, dim2=2).clone()}
    if full_cov:
        out["cov_f"], out["cov_y"] = cov_f, cov_y
    return out
