"""RNN1, the seed paper's NARX MLP: series-parallel Levenberg-Marquardt training, free-run evaluation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np
import torch

from ..narx import (
    NARXConfig,
    regressors,
)
from ..rnn_lm import LMConfig

if TYPE_CHECKING:
    pass
from .base import (
    F64,
    ParamLayout,
    _check_common,
    _ConfigIO,
    _is_int,
    _LMNetwork,
    _mse_or_inf,
    _Record,
    _uniform,
)


@dataclass(frozen=True)
class RNN1Config(_ConfigIO):
    """RNN1 (protocol item 21): NARX MLP trained one step ahead with Levenberg-Marquardt.

    :param hidden: logistic-sigmoid hidden layer sizes (paper: two layers, sizes unknown;
        ours 20 + 20)
    :param lm: Levenberg-Marquardt settings (MATLAB ``trainlm`` defaults, 200 epochs)
    :param val_fraction: last fraction of every record held out for early stopping (15 %,
        MATLAB's validation share, taken as one block [ours])
    :param restarts: seeded trainings, the best on the validation blocks kept [ours]
    :param seed: seed of the first restart
    :param narx: lag layout (paper: 3 + 3 lags, all six velocities, c_{k-1..k-3}); ``layout``
        must be ``"all"`` (one MLP sees the whole regressor)
    """

    hidden: tuple[int, ...] = (20, 20)
    lm: LMConfig = field(default_factory=LMConfig)
    val_fraction: float = 0.15
    restarts: int = 3
    seed: int = 0
    narx: NARXConfig = field(default_factory=NARXConfig)

    def __post_init__(self) -> None:
        check_mlp(self, "RNN1")
        _check_common(self)


def check_mlp(config: Any, who: str) -> None:
    """The MLP fields of a configuration: ``hidden`` one or more positive integer sizes (stored as
    a tuple of int), the full NARX regressor (``layout="all"``); ``ValueError`` otherwise."""
    if isinstance(config.hidden, (str, bytes)) or not all(_is_int(h) for h in config.hidden):
        raise ValueError(f"hidden must be one or more integer sizes, got {config.hidden!r}")
    object.__setattr__(config, "hidden", tuple(int(h) for h in config.hidden))
    if not config.hidden or min(config.hidden) < 1:
        raise ValueError(f"hidden must be one or more positive sizes, got {config.hidden}")
    if config.narx.layout != "all":
        raise ValueError(f"{who} uses the full NARX regressor: narx.layout must be 'all'")


# ----------------------------------------------------------------------------- RNN1
def mlp(params: dict[str, torch.Tensor], X: torch.Tensor, n_layers: int) -> torch.Tensor:
    """Logistic-sigmoid MLP with a linear output layer: ``W{i}``, ``b{i}``, i < n_layers."""
    h = X
    for i in range(n_layers - 1):
        h = torch.sigmoid(h @ params[f"W{i}"].T + params[f"b{i}"])
    return h @ params[f"W{n_layers - 1}"].T + params[f"b{n_layers - 1}"]


class RNN1(_LMNetwork):
    """NARX MLP (paper's RNN1): series-parallel LM training, free-run evaluation.

    ``one_step(X)`` gives the one-step predictions of full NARX regressors (no ``predict``:
    that name would make :func:`surrogates.simulate.simulate` treat it as a GP).
    """

    kind = "rnn1"
    config_cls = RNN1Config
    narx_attitude = True
    description = ("NARX MLP: input [v_{k-1..k-ny}, c lags] (27), logistic-sigmoid hidden layers, linear output; "
                   "Levenberg-Marquardt, series-parallel; free-run evaluation")

    def _layout(self) -> ParamLayout:
        sizes = (self.narx.n_regressors, *self.config.hidden, self.narx.n_outputs)
        shapes = []
        for i in range(len(sizes) - 1):
            shapes += [(f"W{i}", (sizes[i + 1], sizes[i])), (f"b{i}", (sizes[i + 1],))]
        return ParamLayout(tuple(shapes))

    @property
    def n_layers(self) -> int:
        return len(self.config.hidden) + 1

    def forward(self, theta: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
        """Network output (B, 6) for scaled full regressors X (B, 27) with parameters theta."""
        return mlp(self.layout.unflatten(theta), X, self.n_layers)

    def _output(self, params: dict[str, torch.Tensor], X: torch.Tensor) -> torch.Tensor:
        """The network's (mean) output (B, D) at regressors (B, p) for the named weights ``params``."""
        return mlp(params, X, self.n_layers)

    def one_step(self, X: np.ndarray) -> np.ndarray:
        """One-step-ahead predictions (B, 6) of the scaled velocities from regressors (B, 27)."""
        x = torch.as_tensor(np.asarray(X, dtype=float), dtype=F64, device=self.device)
        if x.ndim != 2 or x.shape[1] != self.narx.n_regressors:
            raise ValueError(f"regressors must have shape (B, {self.narx.n_regressors}), got {tuple(x.shape)}")
        if self.theta is None:
            raise RuntimeError("rnn1: the model is not trained")
        with torch.no_grad():
            y = self.forward(self.theta, x)
        if self.narx.target == "delta":
            y = y + x[:, :self.narx.n_outputs]
        return y.cpu().numpy().copy()

    def jacobian_fn(self, X: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        """theta -> d(residuals)/d theta ((B * 6) x P), per sample with vmap(jacrev)."""
        def single(theta: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
            return self.forward(theta, x[None])[0]

        per_sample = torch.func.vmap(torch.func.jacrev(single), in_dims=(None, 0))

        def jac(theta: torch.Tensor) -> torch.Tensor:
            return per_sample(theta, X).reshape(-1, theta.numel())

        return jac

    def init_params(self, gen: torch.Generator) -> torch.Tensor:
        """Initial theta: U(+-1/sqrt(fan_in)) weights and biases (torch's default) [ours;
        MATLAB uses Nguyen-Widrow]."""
        parts = []
        for name, shape in self.layout.shapes:
            fan_in = shape[1] if len(shape) == 2 else dict(self.layout.shapes)[name.replace("b", "W")][1]
            parts.append(_uniform(gen, shape, 1.0 / math.sqrt(fan_in)).reshape(-1))
        return torch.cat(parts).to(self.device)

    def _rows(self, records: Sequence[_Record]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(X_fit, Y_fit, X_val, Y_val) one-step rows, split at each record's validation block."""
        L = self.init_window
        assert self.scaler is not None  # set by _records
        parts: dict[str, list[torch.Tensor]] = {"Xf": [], "Yf": [], "Xv": [], "Yv": []}
        for rec in records:
            X, Y = (torch.as_tensor(a, dtype=F64, device=self.device)
                    for a in regressors(rec.dataset, self.narx, self.scaler))
            i = rec.n_fit - L  # row i predicts sample i + L
            for key, part in (("Xf", X[:i]), ("Yf", Y[:i]), ("Xv", X[i:]), ("Yv", Y[i:])):
                parts[key].append(part)
        Xf, Yf, Xv, Yv = (torch.cat(parts[k]) for k in ("Xf", "Yf", "Xv", "Yv"))
        return Xf, Yf, Xv, Yv

    def _train_once(self, records, gen, callback):
        Xf, Yf, Xv, Yv = self._rows(records)

        def residuals(theta: torch.Tensor) -> torch.Tensor:
            return (self.forward(theta, Xf) - Yf).reshape(-1)

        def validation(theta: torch.Tensor) -> float:
            with torch.no_grad():
                return _mse_or_inf(self.forward(theta, Xv), Yv)

        return self._run_lm(residuals, self.init_params(gen), self.jacobian_fn(Xf),
                            validation if len(Xv) else None, callback)

    def _run(self, theta: torch.Tensor, c: torch.Tensor, v0: torch.Tensor,
             attitude: "torch.Tensor | None" = None) -> torch.Tensor:
        L, ny = self.init_window, self.narx.output_lags
        offsets = list(self.narx.command_offsets())
        delta = self.narx.target == "delta"
        params = self.layout.unflatten(theta)
        out = torch.empty((c.shape[0], self.narx.n_outputs), dtype=F64, device=c.device)
        out[:L] = v0
        window = [v0[L - j] for j in range(1, ny + 1)]  # [v_{k-1}, ..., v_{k-ny}]
        if self.narx.n_attitude and attitude is None:
            raise ValueError("rnn1 with attitude regressors: this free run has no pose; use surrogates.simulate")
        for k in range(L, c.shape[0]):
            parts = window + [c[k - j] for j in offsets]
            if attitude is not None:
                parts.append(attitude[k - 1])
            x = torch.cat(parts)[None]
            y = self._output(params, x)[0]
            if delta:
                y = y + window[0]
            out[k] = y
            window = [y] + window[:-1]
        return out
