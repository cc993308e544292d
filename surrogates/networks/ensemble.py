"""Deep ensembles of the networks: K members with Gaussian output heads (probabilistic ensembles,
PETS: Chua et al., *Deep reinforcement learning in a handful of trials using probabilistic
dynamics models*, NeurIPS 2018; Lakshminarayanan et al., *Simple and scalable predictive
uncertainty estimation using deep ensembles*, NeurIPS 2017).

- :class:`RNN1Ensemble` (kind ``rnn1_ensemble``): K NARX MLPs of RNN1's architecture
  (logistic-sigmoid hidden layers on the same regressors), each with a mean and a log-variance
  output per velocity. Trained one step ahead, series-parallel, like RNN1.
- :class:`GRUEnsemble` (kind ``gru_ensemble``): K GRUs of the GRU baseline's architecture
  (a learned map of the true window to the hidden state, a GRU cell on [command, previous
  velocity], a linear head), each with a mean and a log-variance head; trained on free-run
  windows like the GRU, each member feeding back its own mean. The hidden state is carried per
  member: the step API's hidden state is the K members' states side by side (B, K * H).

Each member k predicts a Gaussian N(mu_k(x), diag sigma_k^2(x)). The log-variance is bounded
softly as in PETS, ``log s2 = max - softplus(max - raw)``, then ``min + softplus(log s2 - min)``,
with learned per-member, per-output bounds (initial ``max`` 0.5, ``min`` -10, in standardised
target units) and the regulariser ``0.01 (sum max - sum min)`` added to the loss, so the
variance can neither collapse on the training rows nor blow up away from them. The loss is the
Gaussian negative log-likelihood ``mean((y - mu)^2 / s2 + log s2)`` summed over the members.
RNN1's targets (velocities or their increments) are standardised per output on the training
rows for the training (their mean and standard deviation are saved with the weights); the GRU's
are the scaled velocities in [-1, 1] already.

Diversity: every member starts from its own random weights and sees its own random order of the
training rows (GRU: of the free-run windows) -- the members are independent trainings in one
batched computation. ``bootstrap=True`` also resamples each member's rows with replacement
(PETS's choice); the default is off: each bootstrap sample leaves out about 37 % of the rows,
which costs accuracy on records this size, and random initialisation alone gives ensembles
at least as well calibrated (Lakshminarayanan et al. 2017, section 3.1).

The predictive distribution is the members' mixture, reported by its first two moments
(:func:`mixture`): mean = mean of the member means; covariance = mean of the member
(diagonal) covariances (aleatoric) + covariance of the member means (epistemic), i.e. per output
variance = mean of the variances + variance of the means. The epistemic part is what grows
where the inputs leave the training data (the members disagree there).

Batched training [ours]: the K members are one module whose weights carry a leading member
axis (K, out, in), so one forward pass computes all members (``torch.baddbmm``) and one Adam
step updates them. ``torch.func.stack_module_state`` + ``vmap`` would do the same for RNN1's
MLP, but ``vmap`` has no batching rule for ``torch.nn.GRU`` (aten::gru), so the GRU cell is
written out here in ``torch.nn.GRU``'s equations and weight layout; both ensembles use the
same stacked layers. On one core this costs far less than K separate trainings: the per-step
Python and dispatch overhead of these small networks is paid once.

Monte Carlo propagation (:mod:`surrogates.propagation`) samples members: each particle keeps
one member drawn at its start for the whole run (trajectory sampling TS-infinity, PETS). The
registry entry says ``ensemble=True``; the propagator then reads the members' moments
(:meth:`RNN1Ensemble.predict_members`, :meth:`GRUEnsemble.step_members`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..calibration import HorizonCalibration, tables_from_dict
from ..device import DeviceLike
from ..narx import NARXConfig
from ..persistence import ModelFileError
from .base import (
    F32,
    F64,
    Callback,
    ParamLayout,
    _check_common,
    _check_ints,
    _ConfigIO,
    _is_int,
    _is_number,
    _Record,
    one_thread,
)
from .gru import GRU, GRUConfig
from .rnn1 import RNN1, check_mlp

#: the fewest members an ensemble may have (one member has no spread)
MIN_MEMBERS = 2
#: PETS's initial soft bounds of the log-variance (standardised units) and their regulariser
MAX_LOGVAR0, MIN_LOGVAR0, BOUND_WEIGHT = 0.5, -10.0, 0.01


def check_members(value: Any) -> int:
    """The ensemble size as an int; ``ValueError`` unless an integer >= 2."""
    if not _is_int(value) or value < MIN_MEMBERS:
        raise ValueError(f"members must be an integer >= {MIN_MEMBERS} (an ensemble of one has no spread), "
                         f"got {value!r}")
    return int(value)


# ----------------------------------------------------------------------------- shared maths
def mixture(means: torch.Tensor, variances: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """First two moments of an equally weighted mixture of K diagonal Gaussians.

    :param means: (K, B, D) member means
    :param variances: (K, B, D) member variances
    :returns: mean (B, D); epistemic covariance (B, D, D) (the members' means' covariance, 1/K);
        total covariance (B, D, D) = epistemic + diag(mean of the variances)
    """
    mean = means.mean(0)
    dev = means - mean
    epistemic = torch.einsum("kbi,kbj->bij", dev, dev) / means.shape[0]
    total = epistemic + torch.diag_embed(variances.mean(0))
    return mean, epistemic, total


def bounded_logvar(raw: torch.Tensor, max_logvar: torch.Tensor, min_logvar: torch.Tensor) -> torch.Tensor:
    """PETS's soft bounds of a log-variance head: raw (K, ..., D), bounds (K, D)."""
    shape = (max_logvar.shape[0],) + (1,) * (raw.dim() - 2) + (max_logvar.shape[1],)
    hi, lo = max_logvar.reshape(shape), min_logvar.reshape(shape)
    lv = hi - F.softplus(hi - raw)
    return lo + F.softplus(lv - lo)


def gaussian_nll(mean: torch.Tensor, logvar: torch.Tensor, y: torch.Tensor, max_logvar: torch.Tensor,
                 min_logvar: torch.Tensor) -> torch.Tensor:
    """PETS's loss: the members' Gaussian NLL (mean over rows and outputs, summed over the K
    members; constants dropped) plus the bound regulariser."""
    per_member = ((mean - y) ** 2 * torch.exp(-logvar) + logvar).reshape(mean.shape[0], -1).mean(1)
    return per_member.sum() + BOUND_WEIGHT * (max_logvar.sum() - min_logvar.sum())


def stacked_linear(x: torch.Tensor, W: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """K linear layers at once: x (K, N, in), W (K, out, in), b (K, out) -> (K, N, out)."""
    return torch.baddbmm(b[:, None, :], x, W.transpose(1, 2))


def _uniform(gen: torch.Generator, shape: tuple[int, ...], bound: float, dtype: torch.dtype) -> torch.Tensor:
    return (torch.rand(shape, generator=gen, dtype=dtype, device=gen.device) * 2.0 - 1.0) * bound


def _check_ensemble(config: Any) -> None:
    object.__setattr__(config, "members", check_members(config.members))
    if not isinstance(config.bootstrap, bool):
        raise ValueError(f"bootstrap must be true or false, got {config.bootstrap!r}")
    if not all(_is_number(getattr(config, name)) for name in ("lr", "lr_final_factor")) or config.lr <= 0:
        raise ValueError("lr must be a finite number > 0 and lr_final_factor a finite number")
    if config.restarts != 1:
        raise ValueError(f"an ensemble trains its members once each: restarts must be 1, got {config.restarts!r}")
    _check_common(config)


class _Ensemble:
    """What both ensembles add to their network: the size, the settings, the calibration and the
    variance note in ``model.json``."""

    config: Any
    calibration: dict[str, HorizonCalibration]
    scaler: Any

    @property
    def members(self) -> int:
        """K, the number of members."""
        return int(self.config.members)

    @classmethod
    def configure(cls, narx: NARXConfig, seed: int, settings: Mapping[str, Any]) -> Any:
        """The network's configuration of ``settings`` with ``members`` (>= 2) and ``bootstrap``."""
        extra = {k: settings[k] for k in ("members", "bootstrap") if k in settings}
        config = super().configure(narx, seed, {k: v for k, v in settings.items() if k not in extra})  # type: ignore[misc]
        return dataclasses.replace(config, **extra)

    def settings(self) -> dict[str, Any]:
        out = super().settings()  # type: ignore[misc]
        out.pop("restarts", None)
        return {**out, "members": self.members, "bootstrap": bool(self.config.bootstrap)}

    def state(self) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
        meta, tensors = super().state()  # type: ignore[misc]
        meta["predictive_variance"] = ("mixture of the members' Gaussians: mean of the variances + variance of the "
                                       "means; Monte Carlo draws one member per particle")
        meta["calibration"] = {k: v.to_dict() for k, v in self.calibration.items()}
        return meta, tensors

    @classmethod
    def from_state(cls, meta: dict[str, Any], tensors: dict[str, torch.Tensor], where: str = "model",
                   device: DeviceLike = "cpu") -> Any:
        model = super().from_state(meta, tensors, where, device)  # type: ignore[misc]
        try:
            model.calibration = tables_from_dict(meta.get("calibration"), "calibration", model.scaler.outputs)
        except ValueError as e:
            raise ModelFileError(f"{where}: {e}") from None
        return model


# ----------------------------------------------------------------------------- RNN1 ensemble
@dataclass(frozen=True)
class RNN1EnsembleConfig(_ConfigIO):
    """RNN1 ensemble: K NARX MLPs with Gaussian heads, Adam on the Gaussian NLL, one step ahead.

    :param hidden: logistic-sigmoid hidden layer sizes of every member (RNN1's 20 + 20)
    :param members: K (>= 2)
    :param epochs: passes over the training rows (every member sees each row once per epoch)
    :param batch_size: rows per member per Adam step
    :param lr: Adam learning rate, cosine-annealed to ``lr * lr_final_factor``
    :param lr_final_factor: final learning-rate factor
    :param bootstrap: resample each member's rows with replacement (see the module docstring)
    :param val_every: epochs between validation checks; each member keeps its epoch of lowest
        validation NLL
    :param val_fraction: last fraction of every record held out as the validation block
    :param restarts: always 1 (the members are the restarts)
    :param seed: seed of the initial weights and the row orders
    :param narx: regressors (``layout`` must be ``"all"``, as RNN1's)
    """

    hidden: tuple[int, ...] = (20, 20)
    members: int = 5
    epochs: int = 100
    batch_size: int = 128
    lr: float = 3e-3
    lr_final_factor: float = 0.1
    bootstrap: bool = False
    val_every: int = 2
    val_fraction: float = 0.15
    restarts: int = 1
    seed: int = 0
    narx: NARXConfig = field(default_factory=NARXConfig)

    def __post_init__(self) -> None:
        check_mlp(self, "the RNN1 ensemble")
        _check_ints(self, ("batch_size", "val_every"))
        _check_ints(self, ("epochs",), least=0)
        _check_ensemble(self)


class RNN1Ensemble(_Ensemble, RNN1):
    """K RNN1 members with Gaussian heads (see the module docstring); stepped as a Gaussian NARX
    model: :meth:`predict` gives the mixture's moments, :meth:`predict_members` the members'.

    The weights are RNN1's flat parameter vector with a member axis on every layer
    (``W{i}`` (K, out, in), ``b{i}`` (K, out); the last layer has 2 D outputs: means, then raw
    log-variances), the log-variance bounds (K, D) and the targets' standardisation (D,).
    """

    kind = "rnn1_ensemble"
    config_cls = RNN1EnsembleConfig  # type: ignore[assignment]  # its own configuration, not RNN1's
    description = ("deep ensemble of K NARX MLPs (RNN1's layers) with Gaussian heads, Adam on the Gaussian NLL "
                   "(PETS); predictive distribution: the members' mixture")

    def __init__(self, config: "RNN1EnsembleConfig | None" = None, device: DeviceLike = "cpu") -> None:
        super().__init__(config, device)
        #: horizon calibrations by propagation (:mod:`surrogates.calibration`)
        self.calibration: dict[str, HorizonCalibration] = {}

    def _layout(self) -> ParamLayout:
        K, D = self.config.members, self.narx.n_outputs
        sizes = (self.narx.n_regressors, *self.config.hidden, 2 * D)
        shapes: list[tuple[str, tuple[int, ...]]] = []
        for i in range(len(sizes) - 1):
            shapes += [(f"W{i}", (K, sizes[i + 1], sizes[i])), (f"b{i}", (K, sizes[i + 1]))]
        shapes += [("max_logvar", (K, D)), ("min_logvar", (K, D)), ("y_mean", (D,)), ("y_std", (D,))]
        return ParamLayout(tuple(shapes))

    def _epochs_per_restart(self) -> int:
        return self.config.epochs

    # ------------------------------------------------------------------ prediction
    def _members(self, params: Mapping[str, torch.Tensor], X: torch.Tensor,
                 standardised: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """(means, log-variances) (K, N, D) of every member at regressors X (N, p) or (K, N, p),
        in target units (standardised units with ``standardised``)."""
        K, D = self.config.members, self.narx.n_outputs
        h = X if X.dim() == 3 else X.expand(K, *X.shape)
        n = self.n_layers
        for i in range(n - 1):
            h = torch.sigmoid(stacked_linear(h, params[f"W{i}"], params[f"b{i}"]))
        out = stacked_linear(h, params[f"W{n - 1}"], params[f"b{n - 1}"])
        mean, logvar = out[..., :D], bounded_logvar(out[..., D:], params["max_logvar"], params["min_logvar"])
        if standardised:
            return mean, logvar
        return mean * params["y_std"] + params["y_mean"], logvar + 2.0 * torch.log(params["y_std"])

    def _output(self, params: dict[str, torch.Tensor], X: torch.Tensor) -> torch.Tensor:
        return self._members(params, X)[0].mean(0)  # the mixture mean (RNN1's free run feeds it back)

    def forward(self, theta: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
        """The mixture mean (B, D) at regressors X (B, p) (what ``one_step`` and the free run use)."""
        return self._output(self.layout.unflatten(theta), X)

    def _inputs(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        x = torch.as_tensor(X, dtype=F64, device=self.device)
        if x.ndim != 2 or x.shape[1] != self.narx.n_regressors:
            raise ValueError(f"regressors must have shape (B, {self.narx.n_regressors}), got {tuple(x.shape)}")
        return x

    @torch.no_grad()
    def predict_members(self, X: "np.ndarray | torch.Tensor") -> tuple[torch.Tensor, torch.Tensor]:
        """Every member's (means, variances) (K, B, D) of the targets at regressors X (B, p)."""
        mean, logvar = self._members(self.params, self._inputs(X))
        return mean, torch.exp(logvar)

    def predict(self, X: "np.ndarray | torch.Tensor", full_cov: bool = True) -> dict[str, torch.Tensor]:
        """The mixture's moments at regressors X (B, p), as a GP's ``predict`` returns them:
        ``mean`` (B, D) (the targets: increments for ``target="delta"``), ``var_f``/``var_y``
        (B, D) the epistemic part / the total, with ``full_cov`` ``cov_f``/``cov_y`` (B, D, D)."""
        mean, epistemic, total = mixture(*self.predict_members(X))
        out = {"mean": mean, "var_f": epistemic.diagonal(dim1=1, dim2=2).clone(),
               "var_y": total.diagonal(dim1=1, dim2=2).clone()}
        if full_cov:
            out["cov_f"], out["cov_y"] = epistemic, total
        return out

    @torch.no_grad()
    def predict_mean(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        """(B, D) mixture mean of the targets."""
        return self._output(self.params, self._inputs(X))

    # ------------------------------------------------------------------ training
    def init_params(self, gen: torch.Generator) -> torch.Tensor:
        """Every member's weights U(+-1/sqrt(fan_in)) (RNN1's), PETS's initial bounds."""
        parts = {}
        for name, shape in self.layout.shapes:
            if name.startswith("W"):
                parts[name] = _uniform(gen, shape, 1.0 / math.sqrt(shape[2]), F64)
            elif name.startswith("b"):
                fan_in = dict(self.layout.shapes)["W" + name[1:]][2]
                parts[name] = _uniform(gen, shape, 1.0 / math.sqrt(fan_in), F64)
        K, D = self.config.members, self.narx.n_outputs
        host = gen.device
        parts.update(max_logvar=torch.full((K, D), MAX_LOGVAR0, dtype=F64, device=host),
                     min_logvar=torch.full((K, D), MIN_LOGVAR0, dtype=F64, device=host),
                     y_mean=torch.zeros(D, dtype=F64, device=host), y_std=torch.ones(D, dtype=F64, device=host))
        return self.layout.flatten(parts).to(self.device)

    def _train_once(self, records: Sequence[_Record], gen: torch.Generator,
                    callback: "Callback | None") -> tuple[torch.Tensor, dict[str, Any]]:
        with one_thread():
            return self._adam(records, gen, callback)

    def _adam(self, records: Sequence[_Record], gen: torch.Generator,
              callback: "Callback | None") -> tuple[torch.Tensor, dict[str, Any]]:
        cfg = self.config
        K = cfg.members
        Xf, Yf, Xv, Yv = self._rows(records)
        y_mean, y_std = Yf.mean(0), Yf.std(0).clamp_min(1e-8) if len(Yf) > 1 else torch.ones_like(Yf[0])
        Zf, Zv = (Yf - y_mean) / y_std, (Yv - y_mean) / y_std
        start = self.layout.unflatten(self.init_params(gen))
        trained = [name for name, _ in self.layout.shapes if name not in ("y_mean", "y_std")]
        params = {k: start[k].clone().requires_grad_(True) for k in trained}
        fixed = {"y_mean": y_mean, "y_std": y_std}
        opt = torch.optim.Adam(list(params.values()), lr=cfg.lr)
        N = len(Xf)
        steps = max(1, math.ceil(N / cfg.batch_size))
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(cfg.epochs * steps, 1),
                                                           eta_min=cfg.lr * cfg.lr_final_factor)
        pool = torch.randint(N, (K, N), generator=gen, device=gen.device).to(self.device) if cfg.bootstrap else None
        best = {k: v.detach().clone() for k, v in params.items()}
        best_score = torch.full((K,), math.inf, dtype=F64, device=self.device)
        best_epoch = [0] * K
        history: list[float] = []
        for epoch in range(1, cfg.epochs + 1):
            order = torch.argsort(torch.rand(K, N, generator=gen, device=gen.device), dim=1).to(self.device)
            if pool is not None:
                order = pool.gather(1, order)
            losses = []
            for s in range(steps):
                idx = order[:, s * cfg.batch_size:(s + 1) * cfg.batch_size]
                mean, logvar = self._members({**params, **fixed}, Xf[idx], standardised=True)
                loss = gaussian_nll(mean, logvar, Zf[idx], params["max_logvar"], params["min_logvar"])
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
                losses.append(loss.item() / K)
            history.append(float(np.mean(losses)))
            if callback is not None:
                callback(epoch, history[-1])
            if epoch % cfg.val_every == 0 or epoch == cfg.epochs:
                with torch.no_grad():
                    Xs, Zs = (Xv, Zv) if len(Xv) else (Xf, Zf)
                    mean, logvar = self._members({**params, **fixed}, Xs, standardised=True)
                    score = ((mean - Zs) ** 2 * torch.exp(-logvar) + logvar).mean(dim=(1, 2))
                    score = torch.where(torch.isfinite(score), score, torch.full_like(score, math.inf))
                    better = score < best_score
                    for k, v in params.items():
                        best[k] = torch.where(better.reshape(-1, *([1] * (v.dim() - 1))), v.detach(), best[k])
                    best_score = torch.where(better, score, best_score)
                    best_epoch = [epoch if bool(b) else e for b, e in zip(better, best_epoch)]
        theta = self.layout.flatten({**best, **fixed}).detach().clone()
        return theta, {"epochs": cfg.epochs, "history": history, "best_epoch": best_epoch,
                       "member_val_nll": [float(v) for v in best_score], "stop_reason": "epochs"}


# ----------------------------------------------------------------------------- GRU ensemble
@dataclass(frozen=True)
class GRUEnsembleConfig(GRUConfig):
    """GRU ensemble: K GRU baselines with Gaussian heads, Adam on the Gaussian NLL of free-run
    windows; the GRU's fields (``feedback`` must stay true, ``restarts`` 1) plus:

    :param members: K (>= 2)
    :param bootstrap: each member weights the windows of every batch by Poisson(1) counts
    """

    restarts: int = 1
    members: int = 5
    bootstrap: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.feedback is not True:
            raise ValueError("the GRU ensemble feeds back its previous velocity: feedback must be true")
        _check_ensemble(self)


class _GRUStack(nn.Module):
    """K GRU baselines at once (float32): encoder, GRU cell and head with a member axis, in
    ``torch.nn.GRU``'s equations and gate order (r, z, n)."""

    def __init__(self, members: int, hidden: int, window: int, n_out: int, n_in: int,
                 device: "torch.device | None" = None) -> None:
        super().__init__()
        K, H, D = members, hidden, n_out
        self.K, self.H, self.D = K, H, D

        def p(*shape: int) -> nn.Parameter:
            return nn.Parameter(torch.zeros(shape, dtype=F32, device=device))

        self.encoder_weight, self.encoder_bias = p(K, H, window * D), p(K, H)
        self.weight_ih, self.bias_ih = p(K, 3 * H, n_in + D), p(K, 3 * H)
        self.weight_hh, self.bias_hh = p(K, 3 * H, H), p(K, 3 * H)
        self.head_weight, self.head_bias = p(K, 2 * D, H), p(K, 2 * D)
        self.max_logvar, self.min_logvar = p(K, D), p(K, D)

    def encode(self, v_window: torch.Tensor) -> torch.Tensor:
        """Hidden states (K, B, H) from true windows (B, L, D)."""
        flat = v_window.reshape(v_window.shape[0], -1).expand(self.K, -1, -1)
        return torch.tanh(stacked_linear(flat, self.encoder_weight, self.encoder_bias))

    def cell(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step of every member: inputs (K, B, n_in + D), hidden (K, B, H) -> (means,
        log-variances (K, B, D), new hidden)."""
        gi = stacked_linear(x, self.weight_ih, self.bias_ih)
        gh = stacked_linear(h, self.weight_hh, self.bias_hh)
        H = self.H
        r = torch.sigmoid(gi[..., :H] + gh[..., :H])
        z = torch.sigmoid(gi[..., H:2 * H] + gh[..., H:2 * H])
        n = torch.tanh(gi[..., 2 * H:] + r * gh[..., 2 * H:])
        h = (1.0 - z) * n + z * h
        out = stacked_linear(h, self.head_weight, self.head_bias)
        return out[..., :self.D], bounded_logvar(out[..., self.D:], self.max_logvar, self.min_logvar), h

    def run(self, c: torch.Tensor, v_window: torch.Tensor, shared: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """Free runs of every member: (means, log-variances) (K, T, B, D) from commands (T, B, n_in)
        and true windows (B, L, D); each member feeds back its own mean, or with ``shared`` the
        mixture mean (the naive free run)."""
        h = self.encode(v_window)
        v = v_window[:, -1].expand(self.K, -1, -1)
        means, logvars = [], []
        for t in range(c.shape[0]):
            m, lv, h = self.cell(torch.cat([c[t].expand(self.K, -1, -1), v], dim=2), h)
            means.append(m)
            logvars.append(lv)
            v = m.mean(0).expand(self.K, -1, -1) if shared else m
        if not means:
            empty = torch.empty((self.K, 0, c.shape[1], self.D), dtype=c.dtype, device=c.device)
            return empty, empty
        return torch.stack(means, 1), torch.stack(logvars, 1)

    def forward(self, c: torch.Tensor, v_window: torch.Tensor) -> torch.Tensor:
        """The mixture-mean free run (T, B, D) (the GRU baseline's ``forward``)."""
        return self.run(c, v_window, shared=True)[0].mean(0)


class GRUEnsemble(_Ensemble, GRU):
    """K GRU members with Gaussian heads (see the module docstring); stepped as a recurrent model
    whose hidden state is the members' side by side (B, K * H), with a variance
    (:meth:`step_members`)."""

    kind = "gru_ensemble"
    config_cls = GRUEnsembleConfig
    description = ("deep ensemble of K GRUs (the GRU baseline's layers) with Gaussian heads, Adam on the Gaussian NLL "
                   "of free-run windows (PETS); predictive distribution: the members' mixture")

    def __init__(self, config: "GRUEnsembleConfig | None" = None, device: DeviceLike = "cpu") -> None:
        super().__init__(config, device)
        self.calibration: dict[str, HorizonCalibration] = {}

    def _new_net(self, gen: "torch.Generator | None" = None, device: "torch.device | None" = None) -> Any:
        cfg = self.config
        net = _GRUStack(cfg.members, cfg.hidden, self.init_window, self.narx.n_outputs, self.narx.n_inputs,
                        self.device if device is None else device)
        if gen is not None:  # torch's default U(+-1/sqrt(fan_in)) per member, PETS's initial bounds
            with torch.no_grad():
                for name, param in net.named_parameters():
                    if name.endswith("logvar"):
                        param.fill_(MAX_LOGVAR0 if name.startswith("max") else MIN_LOGVAR0)
                        continue
                    fan_in = net.encoder_weight.shape[2] if name.startswith("encoder") else cfg.hidden
                    param.copy_(_uniform(gen, tuple(param.shape), 1.0 / math.sqrt(fan_in), F32))
        return net

    def _loss(self, net: Any, c: torch.Tensor, w: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """The members' Gaussian NLL over a batch of free-run windows (each member feeding back
        its own mean). The members share the batch; with ``bootstrap`` each member weights the
        windows by its own Poisson(1) draw counts (the online bootstrap, Oza and Russell 2001)."""
        mean, logvar = net.run(c, w, shared=False)  # (K, T, B, D)
        per = (mean - y) ** 2 * torch.exp(-logvar) + logvar
        if self.config.bootstrap:
            counts = torch.poisson(torch.ones((net.K, y.shape[1]), dtype=F32, device="cpu"),
                                   generator=self._bootstrap_gen)
            counts = counts.to(per.device)[:, None, :, None]
            per_member = (per * counts).sum(dim=(1, 2, 3)) / (counts.sum(dim=(1, 2, 3)) * per.shape[1] * per.shape[3]
                                                              ).clamp_min(1.0)
        else:
            per_member = per.reshape(net.K, -1).mean(1)
        return per_member.sum() + BOUND_WEIGHT * (net.max_logvar.sum() - net.min_logvar.sum())

    def _train_once(self, records: Sequence[_Record], gen: torch.Generator,
                    callback: "Callback | None") -> tuple[Any, dict[str, Any]]:
        self._bootstrap_gen = torch.Generator().manual_seed(
            int(torch.randint(2 ** 31, (1,), generator=gen, device=gen.device)))
        return super()._train_once(records, gen, callback)

    # ------------------------------------------------------------------ step API
    def _stack(self) -> _GRUStack:
        if self.net is None:
            raise RuntimeError(f"{self.kind}: the model is not trained")
        return self.net  # type: ignore[return-value]

    @torch.no_grad()
    def initial_hidden(self, velocities: np.ndarray) -> np.ndarray:
        """Every member's hidden state from true windows (B, L, D): (B, K * H)."""
        net = self._stack()
        v = torch.as_tensor(np.array(velocities, dtype=np.float32), device=self.device)  # a copy: any strides
        h = net.encode(v)  # (K, B, H)
        return h.transpose(0, 1).reshape(v.shape[0], -1).to(F64).cpu().numpy()

    @torch.no_grad()
    def step_members(self, hidden: np.ndarray, command: np.ndarray,
                     previous: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step of every member: (means (K, B, D), variances (K, B, D), new hidden (B, K * H))
        from the hidden states (B, K * H), the command (B, n_in) and the previous velocities
        (B, D) fed to every member."""
        net = self._stack()
        B = hidden.shape[0]
        h = torch.as_tensor(np.array(hidden, dtype=np.float32), device=self.device).reshape(B, net.K, net.H)
        h = h.transpose(0, 1)
        x = torch.as_tensor(np.concatenate([command, previous], axis=1, dtype=np.float32), device=self.device)
        mean, logvar, h = net.cell(x.expand(net.K, -1, -1), h)
        return (mean.to(F64).cpu().numpy(), torch.exp(logvar).to(F64).cpu().numpy(),
                h.transpose(0, 1).reshape(B, -1).to(F64).cpu().numpy())

    def step_hidden(self, hidden: np.ndarray, command: np.ndarray,
                    previous: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One step: (the mixture mean (B, D), new hidden (B, K * H))."""
        mean, _, h = self.step_members(hidden, command, previous)
        return mean.mean(0), h
