"""The GPyTorch anchor: a multitask GP of GPyTorch (linear model of coregionalisation) as a
registered Gaussian kind, ``gpytorch_lmc``, on the same NARX regressors, data and scoring as
our MOGP (``docs/models.md``, *GPyTorch anchor*).

It is what a user would build with GPyTorch instead of our convolved MOGP, wrapped in the
Gaussian stepping protocol (:class:`surrogates.contract.GaussianStepModel`): the predictive mean
and the D x D covariance of each of a batch of regressor rows. So ``remus train --model
gpytorch_lmc``, :func:`surrogates.training.train` with its horizon calibration, ``rollout``, the
horizon benchmarks and ``Remus100Surrogate-v0`` use it unchanged. The GPyTorch model,
likelihood and prediction are in :mod:`surrogates.anchors.lmc_models`.

Inference (``inference="auto"``): exact where the data fit, variational above
``exact_limit`` training rows.

- **Exact** (N <= ``exact_limit``, default 1 000 rows: N D = 6 000 stacked targets): the LCM
  kernel of Q = ``num_latents`` RBF-ARD kernels, the exact marginal likelihood (Cholesky; no
  conjugate gradients), maximised by L-BFGS (``torch.optim.LBFGS``, strong Wolfe line search)
  for ``max_iter`` iterations -- our exact MOGP's budget (40). A likelihood evaluation with its
  gradient costs (N D)^3: measured on two busy shared cores, 1.6 s at 197 rows and about 45 s
  at 640; the (N D)^2 covariance is 290 MB at 1 000 rows. Past that size the variational form
  is the one to use.
- **Variational** (N > ``exact_limit``): Q latent GPs with ``num_inducing`` inducing points
  each (initialised by k-means++ as our sparse GPs', :func:`surrogates.sparse_gp.inducing_inputs`,
  then learned), whitened, a full Cholesky variational covariance, mixed by a learned Q x D
  matrix; the ELBO maximised by Adam (learning rate 0.02) over ``epochs`` passes of
  ``minibatch`` rows (256).

Noise: one variance per output, bounded below by ``noise_floor`` (1e-6 in the scaled units, as
our MOGP's floor); the exact model starts it at 1 % of each output's variance (our MOGP's
start), the variational one at GPyTorch's default (0.69: a small start makes the first ELBO
steps of an untrained posterior very large). Everything is float64 (the GP numerics need it), on the model's device.

Saved as every model (:class:`~surrogates.persistence.SavedModel`): the GPyTorch
``state_dict`` of model and likelihood as tensors (``model.*``, ``likelihood.*``; the exact
model also its training set ``X``, ``Y``), the configuration and scaler as JSON; nothing
pickled.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from remus_env.dataset import Dataset

from ..calibration import HorizonCalibration
from ..device import DeviceLike, resolve_device
from ..inference import package
from ..narx import NARXConfig, Scaler, common_sample_time, training_data
from ..persistence import ModelFileError, SavedModel, checked_tensor
from . import require

KIND = "gpytorch_lmc"
INFERENCES = ("auto", "exact", "variational")
#: the state-dict buffers of GPyTorch's constraints (set by the configuration, may be inf)
_BOUNDS = ("_constraint.lower_bound", "_constraint.upper_bound")
F64 = torch.float64


@dataclass
class GPyTorchLMCConfig:
    """Structure and training settings of a :class:`GPyTorchLMC` (stored with the model).

    :param narx: NARX lags and layout (the kind's ``planning`` / ``default`` presets)
    :param num_latents: Q, latent processes (None: one per output)
    :param inference: ``"auto"`` (exact up to ``exact_limit`` rows, variational above),
        ``"exact"`` or ``"variational"``
    :param exact_limit: the most training rows ``"auto"`` fits exactly
    :param max_iter: L-BFGS iterations of the exact model
    :param num_inducing: inducing points per latent of the variational model
    :param epochs: passes over the training rows of the variational model
    :param minibatch: rows per Adam step of the variational model
    :param learning_rate: Adam's step size (variational)
    :param noise_floor: lower bound of the noise variances (scaled units)
    :param seed: seed of the initial weights, the inducing points and the minibatches
    """

    narx: NARXConfig = field(default_factory=NARXConfig)
    num_latents: "int | None" = None
    inference: str = "auto"
    exact_limit: int = 1000
    max_iter: int = 40
    num_inducing: int = 200
    epochs: int = 30
    minibatch: int = 256
    learning_rate: float = 0.02
    noise_floor: float = 1e-6
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.narx, NARXConfig):
            raise ValueError(f"narx must be a NARXConfig, got {type(self.narx).__name__}")
        if self.inference not in INFERENCES:
            raise ValueError(f"inference must be one of {INFERENCES}, got {self.inference!r}")
        ints = [("exact_limit", 1), ("max_iter", 1), ("num_inducing", 1), ("epochs", 1), ("minibatch", 1), ("seed", 0)]
        if self.num_latents is not None:
            ints.append(("num_latents", 1))
        for name, least in ints:
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)) or value < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
            setattr(self, name, int(value))
        for name in ("learning_rate", "noise_floor"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0 < value < math.inf):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
            setattr(self, name, float(value))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["narx"] = self.narx.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "GPyTorchLMCConfig":
        d = dict(d)
        d["narx"] = NARXConfig(**d["narx"])
        return cls(**d)

    def resolved(self, rows: int) -> str:
        """``"exact"`` or ``"variational"`` for ``rows`` training rows."""
        if self.inference != "auto":
            return self.inference
        return "exact" if rows <= self.exact_limit else "variational"


def _gpytorch() -> Any:
    return require("gpytorch", KIND)


class GPyTorchLMC(SavedModel):
    """GPyTorch's multitask GP (LMC) as a Gaussian step model (see the module docstring).

    Typical use::

        model = GPyTorchLMC(GPyTorchLMCConfig()).fit([train_dataset])
        pred = model.predict(X)          # X: (B, p) scaled regressors
        pred["mean"], pred["cov_y"]      # (B, D), (B, D, D)

    :param config: structure and training settings (default ``GPyTorchLMCConfig()``)
    :param device: where the model computes (:mod:`surrogates.device`)
    :raises surrogates.anchors.MissingExtra: GPyTorch is not installed
    """

    def __init__(self, config: "GPyTorchLMCConfig | None" = None, device: DeviceLike = "cpu") -> None:
        _gpytorch()
        self.config = config or GPyTorchLMCConfig()
        self.device = resolve_device(device)
        self.trained_device: "str | None" = None
        self.narx = self.config.narx
        self.scaler: "Scaler | None" = None
        self.history: list[float] = []
        self.train_seconds = 0.0
        self.sample_time: "float | None" = None
        self.trained_on: list[str] = []
        self.calibration: dict[str, HorizonCalibration] = {}
        #: ``"exact"`` or ``"variational"`` once trained or loaded
        self.inference: "str | None" = None
        #: the GPyTorch model and likelihood (:mod:`surrogates.anchors.lmc_models`)
        self.gp: Any = None
        self.likelihood: Any = None
        self._rows = 0
        self._blocks: Any = None

    # ------------------------------------------------------------------ registry
    @property
    def kind(self) -> str:
        return KIND

    @property
    def trained(self) -> bool:
        return self.gp is not None

    def settings(self) -> dict[str, Any]:
        c = self.config
        return {"max_iter": c.max_iter, "num_inducing": c.num_inducing, "epochs": c.epochs, "minibatch": c.minibatch,
                "num_latents": c.num_latents, "inference": c.inference, "exact_limit": c.exact_limit}

    def training_steps(self) -> tuple[int, str]:
        """(steps, ``"step"``): L-BFGS evaluations (exact) or epochs (variational) count up to
        ``max_iter`` or ``epochs``; before the data are seen, ``"auto"`` counts to the larger."""
        c = self.config
        steps = {"exact": c.max_iter, "variational": c.epochs}.get(self.inference or c.inference)
        return (max(c.max_iter, c.epochs) if steps is None else steps), "step"

    @property
    def noise_variance(self) -> np.ndarray:
        """(D,) observation-noise variances (scaled units)."""
        if self.likelihood is None:
            raise RuntimeError("the model is not trained")
        from .lmc_models import noise_variances

        return noise_variances(self.likelihood).cpu().numpy().copy()

    # ------------------------------------------------------------------ building
    def _build(self, inference: str, X: torch.Tensor, Y: torch.Tensor,
               inducing: "torch.Tensor | None" = None) -> None:
        """Make the GPyTorch modules (seeded, float64, on the model's device)."""
        from . import lmc_models

        D = int(Y.shape[1])
        Q = self.config.num_latents or D
        with torch.random.fork_rng(devices=[]), torch.device(self.device):
            torch.manual_seed(self.config.seed)
            lik = lmc_models.likelihood(D, self.config.noise_floor)
            if inference == "exact":
                # start: noise at 1 % of each output's variance (our MOGP's start), at least 10 floors
                lik.task_noises = (0.01 * Y.var(0)).clamp_min(10 * self.config.noise_floor).to(lik.raw_task_noises.dtype)
                gp = lmc_models.ExactLMC(X, Y, lik, Q)
            else:
                assert inducing is not None
                gp = lmc_models.VariationalLMC(inducing, D)
        self.gp, self.likelihood = gp.to(self.device, F64), lik.to(self.device, F64)
        self.inference = inference
        self._blocks = None

    # ------------------------------------------------------------------ training
    def fit(self, data: "Sequence[Dataset] | tuple[np.ndarray, np.ndarray]", scaler: "Scaler | None" = None,
            callback: "Callable[[int, float], None] | None" = None) -> "GPyTorchLMC":
        """Train on records (their NARX regressors) or on ``(X, Y)`` already scaled.

        :param data: training records, or a tuple (X (N, p), Y (N, D))
        :param scaler: for ``(X, Y)`` input, the scaler that produced them
        :param callback: ``callback(step, loss)`` after every L-BFGS evaluation (exact, the
            negative log marginal likelihood) or epoch (variational, the negative ELBO)
        """
        t0 = time.perf_counter()
        if isinstance(data, tuple):
            X, Y = data
            self.scaler = scaler
            if scaler is not None:
                self._resize(self.narx.sized(scaler.n_outputs, scaler.n_inputs))
        else:
            data = list(data)
            self._resize(self.narx.sized_for(data))
            X, Y, self.scaler = training_data(data, self.narx, scaler)
            self.trained_on = [d.name for d in data]
            self.sample_time = common_sample_time(data)
        X, Y = np.asarray(X, float), np.asarray(Y, float)
        if X.ndim != 2 or X.shape[1] != self.narx.n_regressors or Y.shape != (X.shape[0], self.narx.n_outputs):
            raise ValueError(f"regressors must be (N, {self.narx.n_regressors}) and targets (N, {self.narx.n_outputs}), "
                             f"got {X.shape} and {Y.shape}")
        if not (np.isfinite(X).all() and np.isfinite(Y).all()):
            raise ValueError("NaN or inf in the training regressors or targets")
        rows = X.shape[0]
        if rows < 2 * self.narx.n_regressors // 3 + 2:
            raise ValueError(f"too little data: {rows} regressor rows for {self.narx.n_regressors} inputs")
        inference = self.config.resolved(rows)
        if inference == "variational" and self.config.num_inducing > rows:
            raise ValueError(f"{self.config.num_inducing} inducing points for {rows} training rows: at most {rows}")
        Xt = torch.as_tensor(X, dtype=F64, device=self.device)
        Yt = torch.as_tensor(Y, dtype=F64, device=self.device)
        self.history = []
        self._rows = rows
        if inference == "exact":
            self._build("exact", Xt, Yt)
            self._fit_exact(Yt, callback)
        else:
            from ..sparse_gp import inducing_inputs

            Q = self.config.num_latents or Y.shape[1]
            Z = inducing_inputs(X, self.config.num_inducing, Q, np.random.default_rng(self.config.seed), self.device)
            self._build("variational", Xt, Yt, Z.to(F64))
            self._fit_variational(Xt, Yt, callback)
        self._precompute()
        self.train_seconds = time.perf_counter() - t0
        self.trained_device = str(self.device)
        return self

    def _resize(self, narx: NARXConfig) -> None:
        if narx is not self.narx:
            self.config = dataclasses.replace(self.config, narx=narx)
            self.narx = narx

    def _fit_exact(self, Y: torch.Tensor, callback: "Callable[[int, float], None] | None") -> None:
        """Maximise the exact marginal likelihood with L-BFGS (``max_iter`` iterations)."""
        gpytorch = _gpytorch()
        from .lmc_models import exact_settings

        gp, lik = self.gp, self.likelihood
        gp.train()
        lik.train()
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, gp)
        # the likelihood's parameters are among the model's (an ExactGP holds its likelihood)
        opt = torch.optim.LBFGS(list(gp.parameters()), lr=1.0, max_iter=self.config.max_iter,
                                line_search_fn="strong_wolfe")
        n = Y.numel()

        def closure() -> torch.Tensor:
            opt.zero_grad()
            loss = -mll(gp(*gp.train_inputs), Y)
            loss.backward()
            self.history.append(float(loss.detach()) * n)
            if callback is not None:
                callback(len(self.history), self.history[-1])
            return loss

        with torch.device(self.device), exact_settings(*Y.shape):
            opt.step(closure)

    def _fit_variational(self, X: torch.Tensor, Y: torch.Tensor, callback: "Callable[[int, float], None] | None") -> None:
        """Maximise the ELBO with Adam over minibatches (``epochs`` passes)."""
        gpytorch = _gpytorch()
        gp, lik, c = self.gp, self.likelihood, self.config
        gp.train()
        lik.train()
        N = int(X.shape[0])
        mll = gpytorch.mlls.VariationalELBO(lik, gp, num_data=N)
        opt = torch.optim.Adam(list(gp.parameters()) + list(lik.parameters()), lr=c.learning_rate)
        gen = torch.Generator().manual_seed(c.seed)
        batch = min(c.minibatch, N)
        with torch.device(self.device):
            for epoch in range(c.epochs):
                order = torch.randperm(N, generator=gen).to(self.device)
                total = 0.0
                for i in range(0, N, batch):
                    rows = order[i:i + batch]
                    opt.zero_grad()
                    loss = -mll(gp(X[rows]), Y[rows])
                    loss.backward()
                    opt.step()
                    total += float(loss.detach()) * len(rows)
                self.history.append(total)
                if callback is not None:
                    callback(epoch + 1, total)

    # ------------------------------------------------------------------ prediction
    def _precompute(self) -> None:
        from .lmc_models import ExactBlocks

        self.gp.eval()
        self.likelihood.eval()
        if self.inference == "exact":
            with torch.device(self.device):
                self._blocks = ExactBlocks(self.gp, self.likelihood)

    def _inputs(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        if self.gp is None:
            raise RuntimeError("the model is not trained; call fit() or load()")
        X = torch.as_tensor(X, dtype=F64, device=self.device)
        n = self.narx.n_regressors
        if X.ndim != 2 or X.shape[1] != n:
            raise ValueError(f"prediction inputs must have shape (B, {n}), got {tuple(X.shape)}")
        return X

    def _predict(self, X: "np.ndarray | torch.Tensor", full_cov: bool) -> tuple[torch.Tensor, "torch.Tensor | None"]:
        from .lmc_models import variational_blocks

        Xs = self._inputs(X)
        with torch.no_grad(), torch.device(self.device):
            if self.inference == "exact":
                return self._blocks.predict(Xs) if full_cov else (self._blocks.mean(Xs), None)
            return variational_blocks(self.gp, Xs, full_cov)

    def predict_mean(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        """(B, D) predictive means at regressors ``X`` (B, p)."""
        return self._predict(X, False)[0]

    def predict(self, X: "np.ndarray | torch.Tensor", full_cov: bool = True) -> dict[str, torch.Tensor]:
        """Predictive distribution of the next-step (scaled) targets at regressors ``X`` (B, p):
        ``mean`` (B, D), ``var_f``/``var_y`` (B, D) without/with noise and with ``full_cov`` the
        D x D ``cov_f``/``cov_y`` (B, D, D) (:func:`surrogates.inference.package`)."""
        mean, cov_f = self._predict(X, True)
        assert cov_f is not None
        return package(mean, cov_f, torch.as_tensor(self.noise_variance, dtype=F64, device=self.device), full_cov)

    def mean_jacobian(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        raise NotImplementedError(f"{KIND} has no analytic mean Jacobian (Taylor propagation)")

    def nll(self) -> float:
        """Exact: the negative log marginal likelihood at the trained hyperparameters; variational:
        the negative ELBO of the last epoch (an upper bound of it)."""
        if self.gp is None:
            raise RuntimeError("the model is not trained")
        if self.inference != "exact":
            return self.history[-1] if self.history else math.nan
        gpytorch = _gpytorch()
        from .lmc_models import exact_settings

        gp, lik = self.gp, self.likelihood
        gp.train()
        lik.train()
        try:
            Y = gp.train_targets
            with torch.no_grad(), torch.device(self.device), exact_settings(*Y.shape):
                value = -float(gpytorch.mlls.ExactMarginalLogLikelihood(lik, gp)(gp(*gp.train_inputs), Y)) * Y.numel()
        finally:
            gp.eval()
            lik.eval()
        return value

    # ------------------------------------------------------------------ devices
    def to(self, device: DeviceLike) -> "GPyTorchLMC":
        """Move the model to ``device`` in place (its modules and cached factor); returns it."""
        dev = resolve_device(device)
        if dev == self.device:
            return self
        self.device = dev
        if self.gp is not None:
            if self.inference == "exact":
                X, Y = self.gp.train_inputs[0].to(dev), self.gp.train_targets.to(dev)
                self.gp.set_train_data(X, Y, strict=False)
            self.gp.to(dev)
            self.likelihood.to(dev)
            self._precompute()
        return self

    # ------------------------------------------------------------------ persistence
    def state(self) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
        """(metadata, tensors): the GPyTorch state dicts as ``model.*`` / ``likelihood.*``
        tensors (the exact model also its training set ``X``, ``Y``)."""
        if self.gp is None:
            raise RuntimeError("the model is not trained")
        tensors = {f"model.{k}": v for k, v in self.gp.state_dict().items()}
        tensors.update({f"likelihood.{k}": v for k, v in self.likelihood.state_dict().items()})
        shapes: dict[str, Any] = {"rows": self._rows}
        if self.inference == "exact":
            tensors["X"], tensors["Y"] = self.gp.train_inputs[0], self.gp.train_targets
        else:
            Z = self.gp.variational_strategy.base_variational_strategy.inducing_points
            shapes["inducing"] = list(Z.shape)
        meta = {"kind": KIND, "config": self.config.to_dict(), "inference": self.inference, "shapes": shapes,
                "scaler": None if self.scaler is None else self.scaler.to_dict(),
                **({} if self.scaler is None else self.scaler.channels()),
                "training": {"rows": self._rows, "train_seconds": self.train_seconds,
                             "final_loss": self.history[-1] if self.history else None,
                             "datasets": self.trained_on, "sample_time": self.sample_time,
                             **({} if self.trained_device is None else {"device": self.trained_device})},
                "predictive_variance": "var_y/cov_y include the noise variance; var_f/cov_f are latent",
                "calibration": {k: v.to_dict() for k, v in self.calibration.items()}}
        return meta, tensors

    @classmethod
    def from_state(cls, meta: dict[str, Any], tensors: dict[str, torch.Tensor], where: str = "model",
                   device: DeviceLike = "cpu") -> "GPyTorchLMC":
        """Rebuild a saved model: the configuration, scaler and calibration checked, the GPyTorch
        modules rebuilt from the shapes and loaded with ``load_state_dict(strict=True)`` from
        finite tensors (constrained parameters are stored raw, so any finite value is valid).

        :raises ModelFileError: naming the problem
        :raises surrogates.anchors.MissingExtra: GPyTorch is not installed
        """
        try:
            config = GPyTorchLMCConfig.from_dict(meta["config"])
        except (KeyError, TypeError, ValueError, OverflowError) as e:
            raise ModelFileError(f"{where}: incompatible {KIND} configuration ({e})") from None
        model = cls(config, device)
        try:
            training = model.restore_scaled(meta, config.narx)
            inference = meta.get("inference")
            if inference not in ("exact", "variational"):
                raise ValueError(f"'inference' must be 'exact' or 'variational', got {str(inference)[:40]!r}")
            shapes = meta.get("shapes")
            if not isinstance(shapes, dict) or type(shapes.get("rows")) is not int or shapes["rows"] < 1:
                raise ValueError("'shapes' must hold the number of training rows")
        except (TypeError, ValueError) as e:
            raise ModelFileError(f"{where}: {e}") from None
        D, p = config.narx.n_outputs, config.narx.n_regressors
        try:
            for name, t in tensors.items():
                if t.is_floating_point() and not name.endswith(_BOUNDS):
                    checked_tensor(tensors, name)  # finite (a constraint's bound may be inf)
            if inference == "exact":
                X = checked_tensor(tensors, "X", (shapes["rows"], p))
                Y = checked_tensor(tensors, "Y", (shapes["rows"], D))
                assert X is not None and Y is not None
                Xt, Yt, Z = X.to(F64), Y.to(F64), None
            else:
                inducing = shapes.get("inducing")
                Q = config.num_latents or D
                if not (isinstance(inducing, list) and len(inducing) == 3 and inducing[0] == Q and inducing[2] == p
                        and type(inducing[1]) is int and 1 <= inducing[1] <= shapes["rows"]):
                    raise ValueError(f"'shapes.inducing' must be [{Q}, M, {p}], got {str(inducing)[:60]}")
                Xt = Yt = torch.zeros(1, D, dtype=F64)
                Z = torch.zeros(*inducing, dtype=F64)
            model._build(inference, Xt.to(model.device), Yt.to(model.device), None if Z is None else Z.to(model.device))
            own = {k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")}
            lik = {k[len("likelihood."):]: v for k, v in tensors.items() if k.startswith("likelihood.")}
            unknown = sorted(set(tensors) - {f"model.{k}" for k in own} - {f"likelihood.{k}" for k in lik} - {"X", "Y"})
            if unknown or (inference == "variational" and {"X", "Y"} & set(tensors)):
                raise ValueError(f"tensors {unknown or sorted({'X', 'Y'} & set(tensors))} are not part of a "
                                 f"{inference} {KIND} model")
            for modules, part in ((own, model.gp), (lik, model.likelihood)):
                built = part.state_dict()
                odd = [k for k, v in modules.items() if k.endswith(_BOUNDS) and k in built
                       and not torch.equal(v.to(built[k].device, built[k].dtype), built[k])]
                if odd:
                    raise ValueError(f"constraint bounds {odd[:4]} are not those of the configuration")
            model.gp.load_state_dict({k: v.to(model.device) for k, v in own.items()}, strict=True)
            model.likelihood.load_state_dict({k: v.to(model.device) for k, v in lik.items()}, strict=True)
            model._rows = shapes["rows"]
            model._precompute()
        except (KeyError, ValueError, RuntimeError) as e:
            raise ModelFileError(f"{where}: tensors do not fit the configuration ({str(e)[:300]})") from None
        model.restore_training(training)
        model.history = [] if training.get("final_loss") is None else [float(training["final_loss"])]
        return model


def build(narx: NARXConfig, seed: int, settings: Mapping[str, Any]) -> GPyTorchLMC:
    """The registry's builder of ``gpytorch_lmc``."""
    return GPyTorchLMC(GPyTorchLMCConfig(narx=narx, seed=seed, **settings))


__all__ = ["KIND", "GPyTorchLMC", "GPyTorchLMCConfig", "build"]
