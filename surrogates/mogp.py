"""Multi-output Gaussian process in NARX form: exact (Cholesky) and sparse (PITC / FITC).

Written as the textbook writes it (Rasmussen & Williams 2006; ``docs/mogp-math.md``).
:class:`MOGP` is the model: its data, hyperparameters theta, training and public API. The
inference is an object behind the interface of :mod:`surrogates.inference`, made from
``MOGPConfig.inference``:

- ``"exact"``: :class:`~surrogates.exact_gp.ExactInference` (Cholesky, R&W Alg. 2.1, the W-trick
  gradient; the cached engine of :mod:`surrogates.exact_predictor` for the ``"all"`` layout);
- ``"pitc"`` / ``"fitc"``: :class:`~surrogates.sparse_gp.PITCInference` (predictions PIC) and
  :class:`~surrogates.sparse_gp.FITCInference`, inducing points on the latent (section 8).

Training maximises the log marginal likelihood log p(y | X, theta) (R&W eq. 5.8) with L-BFGS-B
over log-widths, log-noise and signed sensitivities inside box bounds (section 5.4), from a
data-driven start (median heuristic widths, leading-eigenvector sensitivities, noise 1 % of the
variance), in two stages: (1) the uncoupled model (one GP per output, cheap: D factorisations
of N x N) with random restarts, the inference's :meth:`~surrogates.inference.Inference.independent_stage`;
(2) the coupled model (the inference's NLL) from the best stage-1 solution, with the coupling
signs of the target covariance.

Prediction (section 7.1): mean mu_* and latent covariance S_f* (D x D per point) from the
inference, the observation covariance S_y* = S_f* + diag(sigma_d^2) added by
:func:`~surrogates.inference.package`.

Devices (:mod:`surrogates.device`): ``MOGP(config, device="cuda")`` keeps its training set,
hyperparameters and factors on that device, in float64 (the GP numerics need it; a device never
changes the dtype). The optimiser (scipy's L-BFGS-B) runs on the host: each evaluation copies
the parameter vector (a few dozen numbers) to the device and the gradient back. The data-driven
start (median heuristic, eigenvectors) and the inducing-point selection are NumPy on the host,
so every device starts from the same numbers. ``model.to(device)`` moves a trained model
(rebuilding its factors there); ``predict`` returns tensors on the model's device.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import torch

from remus_env.dataset import Dataset

from .calibration import HorizonCalibration
from .device import DeviceLike, resolve_device
from .exact_gp import ExactInference
from .hyperprior import HyperPrior
from .inference import Inference, TrainingData, package
from .kernels import Hyper
from .linalg import LOG_2PI, CholeskyError, _one_blas_thread, robust_cholesky
from .narx import NARXConfig, Scaler, common_sample_time, training_data
from .persistence import ModelFileError, SavedModel, checked_tensor
from .sparse_gp import FITCInference, PITCInference

__all__ = ["MOGP", "MOGPConfig", "INFERENCE", "make_inference", "CholeskyError", "robust_cholesky", "LOG_2PI",
           "AUTO_Q", "AUTO_NOISE_FLOORS", "VALIDATION_SHARE"]

#: the inference classes by ``MOGPConfig.inference``
INFERENCE: dict[str, type[Inference]] = {"exact": ExactInference, "pitc": PITCInference, "fitc": FITCInference}
#: the numbers of latent processes ``Q="auto"`` chooses among (held-out NLPD, :meth:`MOGP.fit`)
AUTO_Q = (1, 2, 3, 4)
#: the noise floors (scaled units) ``noise_floor="auto"`` chooses among (held-out NLPD)
AUTO_NOISE_FLOORS = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2)
#: the share of the training rows (the last ones: a temporal hold-out) an ``"auto"`` choice is scored on
VALIDATION_SHARE = 0.2
#: ``MOGPConfig.num_inducing``'s default: with fewer training rows, one per row (a number set
#: above the rows otherwise is an error)
DEFAULT_INDUCING = 200
#: the value of ``MOGPConfig.Q`` / ``noise_floor`` that asks for a choice by validation
AUTO = "auto"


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
    :param Q: number of latent processes u_q (each output a sum over them, each smoothed by its
        own kernel per output; ``docs/mogp-math.md`` section 4), or ``"auto"``: chosen among
        :data:`AUTO_Q` by the one-step NLPD on the last :data:`VALIDATION_SHARE` of the training
        rows (:meth:`MOGP.fit`; the trained model's configuration then holds the number chosen)
    :param ard: one width per output and input dimension (True) or one per output (False)
    :param coupled: False gives the independent-GP baseline (no cross-covariances)
    :param independent_term: add a per-output independent SE term (multigp ``includeInd``)
    :param inference: ``"exact"``, ``"pitc"`` or ``"fitc"``
    :param num_inducing: inducing points per latent process for sparse inference, at most the
        training rows: more is an error at :meth:`MOGP.fit`, except for the default
        (:data:`DEFAULT_INDUCING`), which then takes one per row
    :param restarts: starts of the uncoupled stage, the best kept: the first from the data
        (median heuristic), the others perturbed at random. Default 1 [ours]: at paper size each
        extra start costs 20-30 s of training; ``remus reproduce`` uses one
    :param max_iter: L-BFGS-B iterations of the coupled stage
    :param max_iter_independent: L-BFGS-B iterations per restart of the uncoupled stage (exact
        and PITC; 0 skips it for PITC)
    :param noise_floor: lower bound of the noise variances (scaled units), or ``"auto"``: chosen
        among :data:`AUTO_NOISE_FLOORS` by the held-out NLPD (as ``Q``; the band's width then
        comes from the model's own likelihood, not only from a post-hoc calibration factor)
    :param seed: seed of the restarts and the inducing-point selection
    :param hyperprior: ``"none"`` (ML-II, the default and the paper's protocol) or a MAP prior
        on the hyperparameters centred on the data set's heuristic start, e.g.
        ``"ell=0.5,S=0.5,noise=0.5"`` or ``"gamma_ell=3"`` (:mod:`surrogates.hyperprior`)
    """

    narx: NARXConfig = field(default_factory=NARXConfig)
    Q: "int | str" = 1
    ard: bool = True
    coupled: bool = True
    independent_term: bool = False
    inference: str = "exact"
    num_inducing: int = DEFAULT_INDUCING
    restarts: int = 1
    max_iter: int = 40
    max_iter_independent: int = 100
    noise_floor: "float | str" = 1e-6
    seed: int = 0
    hyperprior: str = "none"

    def __post_init__(self) -> None:
        if not isinstance(self.narx, NARXConfig):
            raise ValueError(f"narx must be a NARXConfig, got {type(self.narx).__name__}")
        if not isinstance(self.inference, str) or self.inference not in INFERENCE:
            raise ValueError(f"inference must be 'exact', 'pitc' or 'fitc', got {self.inference!r}")
        if self.Q != AUTO:
            Q = self.Q
            if not isinstance(Q, (int, np.integer)) or isinstance(Q, (bool, np.bool_)) or Q < 1:
                raise ValueError(f"Q (latent processes) must be an integer >= 1 or 'auto', got {Q!r}")
            self.Q = int(Q)
        for name, least in (("num_inducing", 1), ("restarts", 0), ("max_iter", 0),
                            ("max_iter_independent", 0), ("seed", 0)):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)) or value < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
            setattr(self, name, int(value))
        for name in ("ard", "coupled", "independent_term"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        floor = self.noise_floor
        if floor != AUTO and (isinstance(floor, bool) or not isinstance(floor, (int, float))
                              or not (0 < floor < math.inf)):
            raise ValueError(f"noise_floor must be a positive number or 'auto', got {floor!r}")
        HyperPrior.parse(self.hyperprior)  # ValueError naming the problem

    @property
    def auto(self) -> bool:
        """Whether ``Q`` or ``noise_floor`` is left to the validation of :meth:`MOGP.fit`."""
        return self.Q == AUTO or self.noise_floor == AUTO

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["narx"] = self.narx.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MOGPConfig":
        d = dict(d)
        d["narx"] = NARXConfig(**d["narx"])
        return cls(**d)


def make_inference(config: MOGPConfig, data: TrainingData) -> Inference:
    """The inference object of ``config.inference`` on ``data``.

    :param config: the model's configuration
    :param data: its training set
    """
    if config.inference == "exact":
        return ExactInference(data, config.coupled)
    if config.auto:
        raise ValueError("an 'auto' Q or noise floor is chosen by MOGP.fit before the inference is made")
    sparse = PITCInference if config.inference == "pitc" else FITCInference
    return sparse(data, config.coupled, config.num_inducing, int(config.Q))


class MOGP(SavedModel):
    """Convolved multi-output GP of the NARX outputs (REMUS: the six body velocities; see the
    module docstring). Its outputs and inputs are those of its training records: ``fit`` sizes
    the NARX configuration from them (:meth:`surrogates.narx.NARXConfig.sized_for`).

    Typical use::

        model = MOGP(MOGPConfig()).fit([train_dataset])
        pred = model.predict(X)          # X: (B, 27) scaled regressors (REMUS, 3 + 3 lags)
        pred["mean"], pred["cov_y"]      # (B, 6), (B, 6, 6): (B, D), (B, D, D) for D outputs

    :param config: structure and training settings (default ``MOGPConfig()``)
    :param device: where the model computes (``"cpu"``, ``"cuda"``, ...; :mod:`surrogates.device`)
    """

    def __init__(self, config: "MOGPConfig | None" = None, device: DeviceLike = "cpu") -> None:
        self.config = config or MOGPConfig()
        #: where the tensors live and the model computes
        self.device = resolve_device(device)
        #: the device ``fit`` ran on (recorded in ``model.json``; None before training)
        self.trained_device: "str | None" = None
        self.narx = self.config.narx
        self.scaler: "Scaler | None" = None
        self.hyper: "Hyper | None" = None
        self.history: list[float] = []
        self.train_seconds = 0.0
        self.sample_time: "float | None" = None
        self.trained_on: list[str] = []
        #: the training set (None before :meth:`fit` or :meth:`from_state`)
        self.data: "TrainingData | None" = None
        #: the inference on it, made from ``config.inference``
        self.inference: "Inference | None" = None
        #: horizon calibrations by propagation (:mod:`surrogates.calibration`)
        self.calibration: dict[str, HorizonCalibration] = {}
        #: (hyperprior, its centre) while :meth:`fit` trains by MAP
        self._prior: "tuple[HyperPrior, Hyper] | None" = None
        #: the centre of the last fit's hyperprior (its heuristic start; None without one; not saved)
        self.prior_centre: "Hyper | None" = None
        #: how an ``"auto"`` Q / noise floor was chosen (held-out NLPD per candidate; saved), or None
        self.selection: "dict[str, Any] | None" = None

    @property
    def kind(self) -> str:
        """Registry name: ``mogp``, ``independent_gp``, ``mogp_pitc`` or ``mogp_fitc``."""
        if not self.config.coupled:
            return "independent_gp"
        return "mogp" if self.config.inference == "exact" else f"mogp_{self.config.inference}"

    def settings(self) -> dict[str, Any]:
        """The registry settings of this model's configuration (training budget)."""
        c = self.config
        return {"restarts": c.restarts, "max_iter": c.max_iter, "max_iter_independent": c.max_iter_independent,
                "num_inducing": c.num_inducing, "hyperprior": c.hyperprior, "Q": c.Q, "noise_floor": c.noise_floor}

    def training_steps(self) -> tuple[int, str]:
        """(steps ``fit``'s callback counts up to, their unit): likelihood evaluations of both stages."""
        c = self.config
        return c.max_iter + (c.restarts * c.max_iter_independent if c.inference == "exact" else 0), "eval"

    @property
    def name(self) -> str:
        """The kind (for messages and titles)."""
        return self.kind

    @property
    def trained(self) -> bool:
        return self.hyper is not None

    @property
    def noise_variance(self) -> np.ndarray:
        """(D,) observation-noise variances sigma_d^2 (scaled units)."""
        if self.hyper is None:
            raise RuntimeError("the model is not trained")
        return self.hyper.noise.detach().cpu().numpy().copy()

    # ------------------------------------------------------------------ data
    def _set_data(self, X: np.ndarray, Y: np.ndarray) -> None:
        """Set the training set (scaled regressors X (N, p), targets Y (N, D)) and a fresh inference on it."""
        self.data = TrainingData.from_arrays(self.narx, X, Y, self.device)
        self.inference = make_inference(self.config, self.data)

    def _resize(self, narx: NARXConfig) -> None:
        """Take the NARX configuration sized for the training data (into ``config`` too, so it is saved)."""
        if narx is not self.narx:
            self.config = dataclasses.replace(self.config, narx=narx)
            self.narx = narx

    def _data(self) -> TrainingData:
        if self.data is None:
            raise RuntimeError("the model has no training data; call fit() or load()")
        return self.data

    def _inference(self) -> Inference:
        if self.inference is None:
            raise RuntimeError("the model has no training data; call fit() or load()")
        return self.inference

    def _trained(self) -> tuple[Inference, Hyper]:
        if self.hyper is None or self.inference is None:
            raise RuntimeError("the model is not trained; call fit() or load()")
        return self.inference, self.hyper

    # ------------------------------------------------------------------ parameters
    def _specs(self, init: Hyper) -> list[ParamSpec]:
        """The blocks of the flat parameter vector for hyperparameters shaped like ``init``, with
        bounds: widths within x100 of their start, S in [-10, 10], noise in [noise_floor, 10]."""
        c = self.config
        D, Q, p = self._data().D, int(c.Q), init.ell.shape[-1]
        w = p if c.ard else 1
        ell0 = np.log(init.ell.detach().cpu().numpy())
        specs = [ParamSpec("ell", (Q, D, w), True, ell0[..., :w] - math.log(100.0), ell0[..., :w] + math.log(100.0)),
                 ParamSpec("S", (Q, D), False, np.full((Q, D), -10.0), np.full((Q, D), 10.0)),
                 ParamSpec("noise", (D,), True, np.full(D, math.log(float(c.noise_floor))),
                           np.full(D, math.log(10.0)))]
        if init.ell_u is not None:
            lu0 = np.log(init.ell_u.detach().cpu().numpy())
            specs.append(ParamSpec("ell_u", (Q, w), True, lu0[..., :w] - math.log(100.0), lu0[..., :w] + math.log(100.0)))
        if init.ind_var is not None and init.ind_ell is not None:
            m0 = np.log(init.ind_ell.detach().cpu().numpy())
            specs.append(ParamSpec("ind_var", (D,), True, np.full(D, math.log(1e-6)), np.full(D, math.log(10.0))))
            specs.append(ParamSpec("ind_ell", (D, w), True, m0[..., :w] - math.log(100.0), m0[..., :w] + math.log(100.0)))
        return specs

    def _pack(self, h: Hyper, specs: list[ParamSpec]) -> np.ndarray:
        parts = []
        for s in specs:
            v = getattr(h, s.name).detach().cpu().numpy()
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
        eigenvector of the target covariance, noise at 1 % of each output's variance; gg (with
        latent widths) where the inference needs a latent, else ggwhite.

        :param rng: random generator (the median's subsample, the signs of further latents)
        :param perturb: log-normal spread of random perturbations of widths and noise (restarts)
        """
        c = self.config
        Q = int(c.Q)
        data = self._data()
        D, N, p = data.X.shape
        Xs = data.X[0].cpu().numpy()
        idx = rng.choice(N, size=min(N, 400), replace=False)
        diffs = np.abs(Xs[idx][:, None, :] - Xs[idx][None, :, :])
        med = np.median(diffs.reshape(-1, p), axis=0)
        med = np.where(med > 1e-6, med, 1.0)
        ell_eff = med * math.sqrt(p)
        if not self._inference().latent:
            ell = np.tile(ell_eff / math.sqrt(2.0), (Q, D, 1))  # ggwhite: l_d^2 = l_eff^2 / 2
            ell_u = None
        else:  # gg: split the effective width between smoothing kernel and latent
            ell = np.tile(ell_eff / 2.0, (Q, D, 1))
            ell_u = np.tile(ell_eff / math.sqrt(2.0), (Q, 1))
        if not c.ard:
            ell[:] = np.exp(np.log(ell).mean(axis=-1, keepdims=True))
            if ell_u is not None:
                ell_u[:] = np.exp(np.log(ell_u).mean(axis=-1, keepdims=True))
        Y = data.Y.cpu().numpy()
        var = Y.var(axis=0)
        lam, vec = np.linalg.eigh(np.cov(Y.T))
        v1 = vec[:, -1] * np.sign(vec[:, -1].sum() or 1.0)
        S = np.zeros((Q, D))
        S[0] = np.sign(np.where(v1 == 0, 1.0, v1)) * np.sqrt(var)
        for q in range(1, Q):
            S[q] = 0.3 * np.sqrt(var) * rng.choice([-1.0, 1.0], size=D)
        noise = np.maximum(0.01 * var, 10 * float(c.noise_floor))
        if perturb > 0:
            ell = ell * np.exp(perturb * rng.normal(size=ell.shape))
            noise = noise * np.exp(perturb * rng.normal(size=noise.shape))

        def t(a: "np.ndarray | None") -> "torch.Tensor | None":
            return None if a is None else torch.as_tensor(a, dtype=torch.float64, device=self.device)

        ind_var = ind_ell = None
        if c.independent_term:
            ind_var, ind_ell = 0.1 * var, ell_eff[None, :].repeat(D, 0)
        ell_t, S_t, noise_t = t(ell), t(S), t(noise)
        assert ell_t is not None and S_t is not None and noise_t is not None
        return Hyper(ell_t, S_t, noise_t, t(ell_u), t(ind_var), t(ind_ell))

    # ------------------------------------------------------------------ training
    def fit(self, data: "Sequence[Dataset] | tuple[np.ndarray, np.ndarray]", scaler: "Scaler | None" = None,
            callback: "Callable[[int, float], None] | None" = None) -> "MOGP":
        """Train on datasets (their NARX regressors) or on ``(X, Y)`` already scaled.

        :param data: training datasets (e.g. first halves) or a tuple (X (N, p), Y (N, D))
        :param scaler: for ``(X, Y)`` input, the scaler that produced them (stored with the model;
            its channel counts size the model, else the configuration's counts are kept)
        :param callback: called as ``callback(evaluation, nll)`` after every objective evaluation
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
            self.sample_time = common_sample_time(data)  # training_data checked they agree
        X, Y = np.asarray(X, float), np.asarray(Y, float)
        self.data = TrainingData.from_arrays(self.narx, X, Y, self.device)  # checked (the inference follows)
        rows = self.data.N
        if rows < 2 * self.narx.n_regressors // 3 + 2:
            raise ValueError(f"too little data: {rows} regressor rows for {self.narx.n_regressors} inputs")
        c = self.config  # the default number of inducing points takes one per row where the rows are fewer
        if c.inference != "exact" and c.num_inducing > rows and c.num_inducing != DEFAULT_INDUCING:
            raise ValueError(f"num_inducing {c.num_inducing} is more inducing points than the {rows} training rows: "
                             f"give at most {rows}")
        self.selection = None
        if self.config.auto:
            self._choose_by_validation(X, Y)
        self.inference = make_inference(self.config, self.data)
        c, inference = self.config, self._inference()
        rng = np.random.default_rng(c.seed)
        self.history = []
        with _one_blas_thread():
            inference.prepare(rng)
            h = self.initial_hyper(rng)
            prior = HyperPrior.parse(c.hyperprior)
            self._prior = None if prior is None else (prior, h)  # centred on this data set's own start
            self.prior_centre = None if prior is None else h
            stage = inference.independent_stage(c.max_iter_independent)
            if stage is not None:
                best = None
                for r in range(max(1, c.restarts)):
                    start = h if r == 0 else self.initial_hyper(rng, perturb=0.5)
                    hr, nll = self._optimise(stage.start(start), stage.objective, c.max_iter_independent, callback)
                    if best is None or nll < best[1]:
                        best = (hr, nll)
                assert best is not None
                h = best[0]
                if inference.joint_stage:
                    h = self._with_coupling_signs(stage.finish(h))
            if inference.joint_stage:
                h, _ = self._optimise(h, lambda hh: inference.nll(hh, need_grad=True), c.max_iter, callback)
        self._prior = None
        self.hyper = h
        self._precompute()
        self.train_seconds = time.perf_counter() - t0
        self.trained_device = str(self.device)
        return self

    def _choose_by_validation(self, X: np.ndarray, Y: np.ndarray) -> None:
        """Resolve an ``"auto"`` Q and / or noise floor (``docs/models.md``, MOGP section).

        The last :data:`VALIDATION_SHARE` of the rows (a temporal hold-out: for records, the end
        of the last ones) is held out; a model of each candidate Q in :data:`AUTO_Q` (the given Q
        if it is not ``"auto"``) is trained on the rest with the configuration's budget, prior and
        seed and scored by its one-step NLPD on the held-out rows (``var_y``, per output, mean over
        rows and outputs); the lowest wins. Then each noise floor of :data:`AUTO_NOISE_FLOORS`
        (when ``"auto"``) is scored on the winner without retraining (noise variances raised to at
        least the floor, the factors rebuilt). The final model trains on every row with the
        chosen values, which replace the ``"auto"`` in its configuration; the scores (and the
        held-out one-step +-2 sigma coverage of the winner as trained and at each floor) are kept
        in :attr:`selection` (and the model file)."""
        c = self.config
        n_val = max(1, int(round(VALIDATION_SHARE * len(X))))
        Xa, Ya, Xv, Yv = X[:-n_val], Y[:-n_val], X[-n_val:], Y[-n_val:]
        candidates = AUTO_Q if c.Q == AUTO else (int(c.Q),)
        floor = AUTO_NOISE_FLOORS[0] if c.noise_floor == AUTO else float(c.noise_floor)
        q_scores: dict[str, float] = {}
        best: "tuple[float, int, MOGP] | None" = None
        for q in candidates:
            sub_config = dataclasses.replace(c, Q=q, noise_floor=floor, num_inducing=min(c.num_inducing, len(Xa)))
            sub = MOGP(sub_config, self.device).fit((Xa, Ya), self.scaler)
            score = sub.nlpd(Xv, Yv)
            q_scores[str(q)] = score
            if best is None or score < best[0]:
                best = (score, q, sub)
        assert best is not None
        _, q_best, winner = best
        floor_scores: dict[str, float] = {}
        coverage = {"trained": winner.coverage(Xv, Yv)}
        if c.noise_floor == AUTO:
            h = winner._trained()[1]
            for f in AUTO_NOISE_FLOORS:
                winner.hyper = dataclasses.replace(h, noise=h.noise.clamp_min(f))
                winner._precompute()
                floor_scores[repr(f)] = winner.nlpd(Xv, Yv)
                coverage[repr(f)] = winner.coverage(Xv, Yv)
            floor = float(min(floor_scores, key=lambda k: floor_scores[k]))
        self.selection = {"validation_rows": n_val, "criterion": "one-step NLPD on the last rows",
                          "Q": q_scores, "noise_floor": floor_scores, "chosen": {"Q": q_best, "noise_floor": floor},
                          "coverage_2sigma": coverage}
        self.config = dataclasses.replace(c, Q=q_best, noise_floor=floor)

    @torch.no_grad()
    def nlpd(self, X: np.ndarray, Y: np.ndarray) -> float:
        """One-step negative log predictive density of targets ``Y`` (N, D) at regressors ``X``
        (both scaled), per output with ``var_y``, averaged over rows and outputs."""
        pred = self.predict(X, full_cov=False)
        var = pred["var_y"].cpu().numpy()
        err = Y - pred["mean"].cpu().numpy()
        return float(np.mean(0.5 * (LOG_2PI + np.log(var) + err ** 2 / var)))

    @torch.no_grad()
    def coverage(self, X: np.ndarray, Y: np.ndarray) -> list[float]:
        """One-step +-2 sigma coverage (``var_y``) of targets ``Y`` (N, D) at regressors ``X``, per output."""
        pred = self.predict(X, full_cov=False)
        z = np.abs(Y - pred["mean"].cpu().numpy()) / np.sqrt(pred["var_y"].cpu().numpy())
        return [float(v) for v in (z <= 2.0).mean(0)]

    def to(self, device: DeviceLike) -> "MOGP":
        """Move the model to ``device`` (in place, like ``torch.nn.Module.to``; returns the model):
        its training set, hyperparameters and inducing inputs are copied there and the
        prediction factors rebuilt there (one factorisation).

        :param device: ``"cpu"``, ``"cuda"``, ... (:func:`surrogates.device.resolve_device`)
        :raises surrogates.device.DeviceError: an unknown or unavailable device
        """
        dev = resolve_device(device)
        if dev == self.device:
            return self
        self.device = dev
        if self.data is None or self.inference is None:
            return self
        saved = self.inference.tensors() if self._has_tensors() else {}  # sparse: the inducing inputs
        self._set_data(self.data.X_full.cpu().numpy(), self.data.Y.cpu().numpy())
        if saved:
            self._inference().load_tensors(saved)
        if self.hyper is not None:
            h = self.hyper

            def move(t: "torch.Tensor | None") -> "torch.Tensor | None":
                return None if t is None else t.detach().to(dev)

            self.hyper = Hyper(h.ell.detach().to(dev), h.S.detach().to(dev), h.noise.detach().to(dev),
                               move(h.ell_u), move(h.ind_var), move(h.ind_ell))
            self._precompute()
        return self

    def _has_tensors(self) -> bool:
        """Whether the inference has what :meth:`Inference.tensors` saves (sparse: inducing inputs chosen)."""
        try:
            self._inference().tensors()
        except RuntimeError:
            return False
        return True

    def _with_coupling_signs(self, h: Hyper) -> Hyper:
        """Stage 2 start: stage-1 widths/noise, |S| from stage 1 with the signs of the leading
        eigenvector of the target covariance (so that K(0) ~ S S^T matches it)."""
        lam, vec = np.linalg.eigh(np.cov(self._data().Y.cpu().numpy().T))
        v1 = vec[:, -1] * np.sign(vec[:, -1].sum() or 1.0)
        S = h.S.detach().clone()
        S[0] = S[0].abs() * torch.as_tensor(np.where(v1 >= 0, 1.0, -1.0), device=S.device)
        return Hyper(h.ell.detach(), S, h.noise.detach(), None if h.ell_u is None else h.ell_u.detach(),
                     None if h.ind_var is None else h.ind_var.detach(), None if h.ind_ell is None else h.ind_ell.detach())

    def _optimise(self, h0: Hyper, objective: Callable[[Hyper], float], max_iter: int,
                  callback: "Callable[[int, float], None] | None" = None) -> tuple[Hyper, float]:
        """L-BFGS-B from ``h0`` on ``objective(h)`` (returns the NLL, gradients accumulated in
        ``h``'s leaves), plus the negative log hyperprior while :meth:`fit` trains with one;
        returns the best hyperparameters seen and their objective."""
        from scipy.optimize import minimize

        if self._prior is not None:
            prior, centre = self._prior
            likelihood = objective

            def objective(h: Hyper) -> float:
                pen = prior.neg_log_prior(h, centre)  # first, keeping the graph theta -> h for the NLL's backward
                if pen.requires_grad:
                    pen.backward(retain_graph=True)
                return likelihood(h) + float(pen.detach())

        specs = self._specs(h0)
        p = self._data().p
        theta0 = self._pack(h0, specs)
        bounds = self._bounds(specs)
        theta0 = np.clip(theta0, [b[0] for b in bounds], [b[1] for b in bounds])
        best = {"nll": np.inf, "theta": theta0}

        def fun(theta: np.ndarray):
            t = torch.tensor(theta, dtype=torch.float64, requires_grad=True, device=self.device)
            h = self._unpack(t, specs, p)
            try:
                nll = objective(h)
            except CholeskyError as e:
                warnings.warn(f"objective evaluation failed ({e}); returning a large value", RuntimeWarning,
                              stacklevel=2)
                return 1e25, np.zeros_like(theta)
            assert t.grad is not None
            grad = t.grad.cpu().numpy().copy()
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
            h = self._unpack(torch.as_tensor(best["theta"], device=self.device), specs, p)
        def own(v: "torch.Tensor | None") -> "torch.Tensor | None":
            return None if v is None else v.detach().clone().contiguous()

        h = Hyper(h.ell.detach().clone().contiguous(), h.S.detach().clone().contiguous(),
                  h.noise.detach().clone().contiguous(), own(h.ell_u), own(h.ind_var), own(h.ind_ell))
        return h, float(best["nll"])

    # ------------------------------------------------------------------ prediction
    def _precompute(self) -> None:
        """Cache the inference's prediction factors at ``hyper``."""
        inference, h = self._trained()
        inference.precompute(h)

    @torch.no_grad()
    def predict_mean(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        """Predictive mean only (B, D), without the variance's solves."""
        inference, _ = self._trained()
        return inference.predict_mean(self._data().inputs(X))

    @torch.no_grad()
    def predict(self, X: "np.ndarray | torch.Tensor", full_cov: bool = True) -> dict[str, torch.Tensor]:
        """Predictive distribution of the next-step (scaled) velocities at regressors ``X`` (B, p).

        :returns: ``mean`` (B, D), ``var_f``/``var_y`` (B, D) without/with noise, and with
            ``full_cov`` the D x D ``cov_f``/``cov_y`` (B, D, D)
        """
        inference, h = self._trained()
        mean, cov_f = inference.predict(self._data().inputs(X))
        return package(mean, cov_f, h.noise, full_cov)

    @torch.no_grad()
    def mean_jacobian(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        """d mean / d (full regressor) (B, D, n_out ny + n_in nu), analytic (exact inference only)."""
        inference, _ = self._trained()
        return inference.mean_jacobian(self._data().inputs(X))

    # ------------------------------------------------------------------ diagnostics
    def nll(self) -> float:
        """Negative log marginal likelihood at the trained hyperparameters."""
        inference, h = self._trained()
        with torch.no_grad():
            return inference.nll(h)

    @torch.no_grad()
    def loo(self) -> dict[str, torch.Tensor]:
        """Closed-form leave-one-time-step-out residuals (N, D) and covariances (N, D, D)
        (``docs/mogp-math.md`` section 7.2, block version; exact inference)."""
        return self._trained()[0].loo()

    def press_loo(self) -> np.ndarray:
        """True PRESS per output: sum over time steps of the squared LOO residuals (scaled units)."""
        return (self.loo()["residual"] ** 2).sum(0).cpu().numpy()

    # ------------------------------------------------------------------ persistence
    def state(self) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
        """(metadata, tensors) describing the trained model (see :mod:`surrogates.persistence`)."""
        if self.hyper is None:
            raise RuntimeError("the model is not trained")
        inference, data = self._inference(), self._data()
        tensors = {"X": data.X_full, "Y": data.Y, "ell": self.hyper.ell, "S": self.hyper.S, "noise": self.hyper.noise}
        for name in ("ell_u", "ind_var", "ind_ell"):
            if getattr(self.hyper, name) is not None:
                tensors[name] = getattr(self.hyper, name)
        tensors.update(inference.tensors())
        meta = {"kind": self.name, "config": self.config.to_dict(),
                "scaler": None if self.scaler is None else self.scaler.to_dict(),
                **({} if self.scaler is None else self.scaler.channels()),
                "training": {"rows": data.N, "train_seconds": self.train_seconds,
                             "nll": self.nll(), "datasets": self.trained_on,
                             "sample_time": self.sample_time,
                             **({} if self.trained_device is None else {"device": self.trained_device})},
                "predictive_variance": "var_y/cov_y include the noise variance; var_f/cov_f are latent",
                "calibration": {k: v.to_dict() for k, v in self.calibration.items()},
                **({} if self.selection is None else {"selection": self.selection})}
        return meta, tensors


    @classmethod
    def from_state(cls, meta: dict[str, Any], tensors: dict[str, torch.Tensor], where: str = "model",
                   device: DeviceLike = "cpu") -> "MOGP":
        """Rebuild a saved model, checking everything that enters: the configuration, the scaler
        (required: the model scales records with it), the training set and the hyperparameters
        (finite; widths, noise and independent-term variances > 0; every output with a non-zero
        sensitivity), their shapes against the configuration, and the factorisation.

        :param meta: ``model.json``'s content
        :param tensors: ``tensors.pt``'s content
        :param where: the model, for messages (``"model DIR"``)
        :param device: where the rebuilt model computes (whatever device it was trained on)
        :raises ModelFileError: naming the problem
        """
        try:
            config = MOGPConfig.from_dict(meta["config"])
        except (KeyError, TypeError, ValueError, OverflowError) as e:
            raise ModelFileError(f"{where}: incompatible MOGP configuration ({e})") from None
        model = cls(config, device)
        try:
            training = model.restore_scaled(meta, config.narx)
        except (TypeError, ValueError) as e:
            raise ModelFileError(f"{where}: {e}") from None
        try:
            model._load_hyper(tensors)
        except (KeyError, ValueError) as e:
            raise ModelFileError(f"{where}: tensors do not fit the configuration ({e})") from None
        model.restore_training(training)
        selection = meta.get("selection")
        model.selection = selection if isinstance(selection, dict) else None
        try:
            model._precompute()
        except CholeskyError as e:
            raise ModelFileError(f"{where}: the saved hyperparameters give no valid factorisation ({e})") from None
        return model

    def conditioned(self, records: Sequence[Dataset]) -> "MOGP":
        """A model with this one's hyperparameters and scaler conditioned on ``records`` (no
        training: the saved state with another training set, one factorisation): how much the
        data alone move the predictions, whatever the optimiser does."""
        meta, tensors = self.state()
        X, Y, _ = training_data(list(records), self.narx, self.scaler)
        tensors = {**tensors, "X": torch.as_tensor(X, dtype=torch.float64), "Y": torch.as_tensor(Y, dtype=torch.float64)}
        return type(self).from_state(meta, tensors, where="conditioned model", device=self.device)

    def _load_hyper(self, tensors: dict[str, torch.Tensor]) -> None:
        """Training set, hyperparameters and inference tensors from a model file, each checked.

        :param tensors: ``tensors.pt``'s content
        :raises ValueError: naming the tensor and the problem
        """
        c = self.config
        X, Y = checked_tensor(tensors, "X"), checked_tensor(tensors, "Y")
        assert X is not None and Y is not None
        self._set_data(X.to(torch.float64).cpu().numpy(), Y.to(torch.float64).cpu().numpy())
        Q, D, p = int(c.Q), self._data().D, self._data().p
        inference = self._inference()
        ell = checked_tensor(tensors, "ell", (Q, D, p), positive=True)
        S = checked_tensor(tensors, "S", (Q, D))
        noise = checked_tensor(tensors, "noise", (D,), positive=True)
        for name, wanted in (("ell_u", inference.latent), ("ind_var", c.independent_term),
                             ("ind_ell", c.independent_term)):
            if name in tensors and not wanted:
                raise ValueError(f"tensor {name!r} is not part of this {self.kind} configuration "
                                 f"(latent widths: sparse inference; independent terms: independent_term)")
        ell_u = checked_tensor(tensors, "ell_u", (Q, p), positive=True, optional=not inference.latent)
        ind_var = checked_tensor(tensors, "ind_var", (D,), positive=True, optional=not c.independent_term)
        ind_ell = checked_tensor(tensors, "ind_ell", (D, p), positive=True, optional=not c.independent_term)
        assert ell is not None and S is not None and noise is not None
        # the kernel's amplitude of output d is sum_q S_qd^2: zero, or so small that it
        # underflows (|S| ~ 1e-300), leaves the output without a kernel term
        names = self.scaler.outputs if self.scaler is not None else tuple(f"output {d}" for d in range(D))
        silent = [names[d] for d in range(D) if not float((S[:, d].double() ** 2).sum()) > 0.0]
        if silent:
            raise ValueError(f"tensor 'S': the sensitivities of outputs {silent} are all 0 or vanishing "
                             f"(their squares underflow): no signal")
        known = {"X", "Y", "ell", "S", "noise", "ell_u", "ind_var", "ind_ell", *inference.tensor_names()}
        unknown = sorted(set(tensors) - known)
        if unknown:
            raise ValueError(f"tensors {unknown} are not part of a {self.kind} model")

        def f64(t: "torch.Tensor | None") -> "torch.Tensor | None":
            return None if t is None else t.to(device=self.device, dtype=torch.float64)

        ell64, S64, noise64 = f64(ell), f64(S), f64(noise)
        assert ell64 is not None and S64 is not None and noise64 is not None
        self.hyper = Hyper(ell64, S64, noise64, f64(ell_u), f64(ind_var), f64(ind_ell))
        inference.load_tensors(tensors)
