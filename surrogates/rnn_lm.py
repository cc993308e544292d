"""Levenberg-Marquardt least squares in the manner of MATLAB's ``trainlm``.

The parameters are one flat float64 vector theta; the user supplies the residual vector
r(theta) (predictions minus targets, any length M). Per epoch::

    J = dr/dtheta (M x P, autograd)          g = J^T r          A = J^T J
    repeat:  solve (A + mu I) delta = -g;  if SSE(theta + delta) < SSE(theta): accept,
             mu <- mu * mu_dec, next epoch;  else mu <- mu * mu_inc  (until mu > mu_max)

Early stopping (``trainlm``'s validation check): after every accepted step a validation
score is computed; ``max_fail`` epochs in a row without improving on the best score stop the
training, and the parameters of the best validation epoch are returned (as MATLAB does).
Without a validation function the last parameters are returned.

Defaults are MATLAB's ``trainlm`` defaults (R2015+ documentation: mu 0.001, mu_dec 0.1,
mu_inc 10, mu_max 1e10, max_fail 6, min_grad 1e-7, goal 0) except ``epochs`` (MATLAB 1000;
ours 200, ``docs/paper-protocol.md`` section 5, item 21).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import torch

ResidualFn = Callable[[torch.Tensor], torch.Tensor]
JacobianFn = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class LMConfig:
    """Levenberg-Marquardt settings (MATLAB ``trainlm`` names and defaults).

    :param epochs: maximum number of epochs (one Jacobian each); MATLAB 1000, ours 200
    :param mu: initial damping (MATLAB 1e-3)
    :param mu_dec: factor applied to mu after an accepted step (MATLAB 0.1)
    :param mu_inc: factor applied to mu after a rejected step (MATLAB 10)
    :param mu_max: training stops when mu exceeds this (MATLAB 1e10)
    :param max_fail: validation checks in a row without improvement before stopping (MATLAB 6)
    :param min_grad: stop when ||J^T r|| / M falls below this (MATLAB 1e-7, on the MSE gradient)
    :param goal: stop when the training MSE reaches this (MATLAB 0)
    """

    epochs: int = 200
    mu: float = 1e-3
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    max_fail: int = 6
    min_grad: float = 1e-7
    goal: float = 0.0

    def __post_init__(self) -> None:
        numbers = (self.mu, self.mu_dec, self.mu_inc, self.mu_max, self.min_grad, self.goal)
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in numbers):
            # an infinite mu_max would let a step that never improves raise mu for ever
            raise ValueError(f"mu, mu_dec, mu_inc, mu_max, min_grad and goal must be finite numbers, got {numbers}")
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in (self.epochs, self.max_fail)):
            raise ValueError(f"epochs and max_fail must be integers, got {self.epochs!r}, {self.max_fail!r}")
        if self.epochs < 0 or self.max_fail < 1:
            raise ValueError(f"epochs must be >= 0 and max_fail >= 1, got {self.epochs}, {self.max_fail}")
        if not (0 < self.mu_dec < 1 < self.mu_inc) or not (0 < self.mu <= self.mu_max):
            raise ValueError("need 0 < mu_dec < 1 < mu_inc and 0 < mu <= mu_max")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class LMResult:
    """Outcome of :func:`levenberg_marquardt`.

    :param theta: the returned parameters (best validation epoch, or the last one)
    :param history: training MSE after each epoch; ``history[0]`` is the initial MSE
    :param val_history: validation score after each epoch (``[0]`` initial), empty without one
    :param best_epoch: the epoch whose parameters are returned
    :param stop_reason: why the training stopped
    :param mu: the final damping
    """

    theta: torch.Tensor
    history: list[float] = field(default_factory=list)
    val_history: list[float] = field(default_factory=list)
    best_epoch: int = 0
    stop_reason: str = ""
    mu: float = 0.0

    @property
    def epochs(self) -> int:
        return len(self.history) - 1


def autograd_jacobian(residual_fn: ResidualFn) -> JacobianFn:
    """J(theta) = d r / d theta (M x P) by reverse-mode autograd (``torch.func.jacrev``).

    :param residual_fn: theta (P,) -> r (M,)
    """
    jac = torch.func.jacrev(residual_fn)

    def jacobian(theta: torch.Tensor) -> torch.Tensor:
        return jac(theta).reshape(-1, theta.numel())

    return jacobian


def damped_step(A: torch.Tensor, g: torch.Tensor, mu: float) -> torch.Tensor:
    """delta solving (A + mu I) delta = -g; Cholesky, least squares if that fails.

    :param A: J^T J (P x P)
    :param g: J^T r (P,)
    :param mu: damping
    """
    M = A.clone()
    M.diagonal().add_(mu)
    L, info = torch.linalg.cholesky_ex(M)
    if int(info) == 0:
        return -torch.cholesky_solve(g[:, None], L)[:, 0]
    return -torch.linalg.lstsq(M, g[:, None]).solution[:, 0]


def _mse(r: torch.Tensor) -> float:
    return _finite(torch.mean(r * r)) if r.numel() else 0.0


def _finite(value: "float | torch.Tensor") -> float:
    value = float(value)
    return value if math.isfinite(value) else math.inf


def levenberg_marquardt(residual_fn: ResidualFn, theta0: torch.Tensor, config: "LMConfig | None" = None,
                        jacobian_fn: "JacobianFn | None" = None,
                        validation_fn: "Callable[[torch.Tensor], float] | None" = None,
                        callback: "Callable[[int, float], None] | None" = None) -> LMResult:
    """Minimise ||r(theta)||^2 with MATLAB-``trainlm``-like Levenberg-Marquardt.

    :param residual_fn: theta (P,) float64 -> residuals (M,)
    :param theta0: initial parameters (P,)
    :param config: settings (defaults: :class:`LMConfig`)
    :param jacobian_fn: theta -> J (M x P); default :func:`autograd_jacobian` of ``residual_fn``
    :param validation_fn: theta -> validation score (lower is better) for early stopping
    :param callback: called as ``callback(epoch, training_mse)`` after every epoch
    :returns: :class:`LMResult`; the training MSE in ``history`` never increases
    """
    config = config or LMConfig()
    jacobian_fn = jacobian_fn or autograd_jacobian(residual_fn)
    theta = theta0.detach().to(torch.float64).clone()
    with torch.no_grad():
        r = residual_fn(theta)
    perf = _mse(r)
    if not math.isfinite(perf):
        raise ValueError("Levenberg-Marquardt: the initial residuals are not finite")
    result = LMResult(theta.clone(), [perf], [], 0, "epochs", config.mu)
    best_val = math.inf
    if validation_fn is not None:
        best_val = _finite(validation_fn(theta))
        result.val_history.append(best_val)
    mu, fails = config.mu, 0
    for epoch in range(1, config.epochs + 1):
        if perf <= config.goal:
            result.stop_reason = "goal"
            break
        J = jacobian_fn(theta).detach()
        g = J.T @ r
        if float(torch.linalg.vector_norm(g)) / max(r.numel(), 1) < config.min_grad:
            result.stop_reason = "min_grad"
            break
        A = J.T @ J
        del J
        accepted = False
        while mu <= config.mu_max:
            candidate = theta + damped_step(A, g, mu)
            with torch.no_grad():
                r2 = residual_fn(candidate)
            perf2 = _mse(r2)
            if perf2 < perf:
                theta, r, perf = candidate, r2, perf2
                mu = max(mu * config.mu_dec, 1e-20)
                accepted = True
                break
            mu *= config.mu_inc
        if not accepted:
            result.stop_reason = "mu_max"
            break
        result.history.append(perf)
        if callback is not None:
            callback(epoch, perf)
        if validation_fn is None:
            result.theta, result.best_epoch = theta.clone(), epoch
            continue
        val = _finite(validation_fn(theta))
        result.val_history.append(val)
        if val < best_val:
            best_val, fails = val, 0
            result.theta, result.best_epoch = theta.clone(), epoch
        else:
            fails += 1
            if fails >= config.max_fail:
                result.stop_reason = "max_fail"
                break
    result.mu = mu
    return result
