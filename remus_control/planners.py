"""Sampling-based trajectory optimisers: the cross-entropy method (iCEM) and MPPI, pure numpy.

A planner searches open-loop action sequences ``a`` of shape (H, A) (horizon H, action dim A)
inside the box ``[low, high]`` to maximise a *score*: any callable taking candidate sequences
(C, H, A) and returning their (C,) returns (higher is better). The planners know nothing of
vehicles or models: the score does the rollouts. NaN returns count as -inf (worst); a batch
where every candidate scored non-finite, or a +inf return, raises ``ValueError``.

Warm start (receding horizon): a planner keeps an internal mean plan (H, A), starting as the
``nominal`` action repeated (e.g. cruise ``[0.5, 0, 0]``). After each :meth:`Planner.plan`
the mean is shifted by one step, its last step repeated, so the next control period starts
from the remainder of this one's solution; :meth:`Planner.reset` forgets it (new episode).

Rate limit (``max_step``, structural smoothness): every candidate is projected onto the plans
whose action changes by at most ``max_step`` per step, from the first action of the previous
plan (the one applied; after a reset, the nominal action) on:
a_t <- a_{t-1} + clip(a_t - a_{t-1}, -max_step, max_step). Equivalent to planning in increments
with bounded increments (the actions are the integral of the steps), so the plan's action rate is
bounded whatever the sampling noise draws; the rate-limited plans form a convex set, so CEM's
mean of elites and MPPI's weighted mean stay inside it. ``inf`` leaves a dimension free.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from typing import Callable

import numpy as np
import numpy.typing as npt

__all__ = ["Score", "Planner", "CEM", "MPPI", "colored_noise"]

#: candidate action sequences (C, H, A) -> their returns (C,), to maximise
Score = Callable[[np.ndarray], np.ndarray]

#: action dimension when ``low``, ``high`` and ``nominal`` are all scalars (Remus100-v0's 3 actuators)
DEFAULT_ACTION_DIM = 3


def colored_noise(beta: float, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise with power spectrum ~ 1/f^beta along axis -2 (the time axis of (C, H, A)).

    Spectral synthesis (Timmer & Koenig 1995, as in iCEM): Gaussian Fourier coefficients scaled
    by f^(-beta/2) (the zero frequency given the lowest one's scale, 1/H), inverse real FFT, divided
    by the exact marginal std, so every entry has unit variance. beta=0 is white, beta=2 is
    red/Brownian-like (smooth in time). Written here (a few lines) rather than depending on the
    ``colorednoise`` package.

    :param beta: spectral exponent (finite)
    :param shape: output shape, at least 2-D; axis -2 is time
    :param rng: the random generator
    :return: noise of ``shape``
    """
    if not np.isfinite(beta):
        raise ValueError(f"noise_beta must be finite, got {beta!r}")
    if len(shape) < 2 or any(int(s) < 0 for s in shape):
        raise ValueError(f"shape must have >= 2 non-negative dimensions (time on axis -2), got {shape!r}")
    n = int(shape[-2])
    if n <= 1 or beta == 0:
        return rng.standard_normal(shape)
    f = np.fft.rfftfreq(n)
    s = np.maximum(f, 1.0 / n) ** (-beta / 2.0)  # amplitude ~ f^(-beta/2), f_0 set to f_min = 1/H
    freq_shape = (*shape[:-2], f.size, shape[-1])
    re = rng.standard_normal(freq_shape) * s[:, None]
    im = rng.standard_normal(freq_shape) * s[:, None]
    im[..., 0, :] = 0.0  # the DC coefficient is real ...
    re[..., 0, :] *= np.sqrt(2.0)  # ... with the power of a complex one
    mult = np.full(f.size, 2.0)  # each interior frequency appears twice in the full spectrum
    mult[0] = 1.0
    if n % 2 == 0:  # the Nyquist coefficient is real too
        im[..., -1, :] = 0.0
        re[..., -1, :] *= np.sqrt(2.0)
        mult[-1] = 1.0
    sigma = np.sqrt(np.sum(mult * 2.0 * s**2)) / n  # Var y_t = sum_k E|X_k|^2 / n^2
    noise: np.ndarray = np.fft.irfft(re + 1j * im, n=n, axis=-2) / sigma
    return noise


def _check_int(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_float(name: str, value: float, low: float, high: float, *, open_low: bool, open_high: bool) -> float:
    v = float(value)
    ok = np.isfinite(v) and (v > low if open_low else v >= low) and (v < high if open_high else v <= high)
    if not ok:
        interval = f"{'(' if open_low else '['}{low}, {high}{')' if open_high else ']'}"
        raise ValueError(f"{name} must be in {interval}, got {value!r}")
    return v


class Planner(ABC):
    """Base of the planners: horizon, action box, random generator, warm start.

    :param horizon: H, steps of a plan (>= 1)
    :param candidates: C, action sequences scored per iteration (>= 1)
    :param low: lower bound of the actions, scalar or (A,)
    :param high: upper bound of the actions, scalar or (A,) (low <= high); A comes from the first
        non-scalar of ``low``, ``high``, ``nominal``, else :data:`DEFAULT_ACTION_DIM`
    :param nominal: (A,) action the first plan starts from, clipped to the box (default: the box centre)
    :param seed: seed or generator of the sampling noise (same seed, same plans)
    :param max_step: the largest change of each action per step, scalar or (A,) (> 0, ``inf``:
        free; None: no rate limit), see the module docstring
    """

    def __init__(
        self,
        horizon: int,
        candidates: int,
        low: npt.ArrayLike = -1.0,
        high: npt.ArrayLike = 1.0,
        *,
        nominal: npt.ArrayLike | None = None,
        seed: int | np.random.Generator = 0,
        max_step: npt.ArrayLike | None = None,
    ) -> None:
        self.horizon = _check_int("horizon", horizon, 1)
        self.candidates = _check_int("candidates", candidates, 1)
        arrays = [np.asarray(x, dtype=float) for x in (low, high) + (() if nominal is None else (nominal,))]
        dims = [x.shape for x in arrays if x.ndim > 0]
        if any(x.ndim > 1 for x in arrays) or len(set(dims)) > 1:
            shapes = [x.shape for x in arrays]
            raise ValueError(f"low, high and nominal must be scalars or (A,) of one A, got shapes {shapes}")
        shape = dims[0] if dims else (DEFAULT_ACTION_DIM,)
        self.low, self.high = (np.broadcast_to(x, shape).copy() for x in arrays[:2])
        if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high)) and np.all(self.low <= self.high)):
            raise ValueError(f"low <= high (finite) is required, got low={self.low}, high={self.high}")
        self.action_dim = shape[0]
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.last_return = float("nan")
        self.evaluations = 0
        #: a ``time.perf_counter()`` time after which :meth:`plan` starts no further iteration (the
        #: first always runs); None: every iteration runs. Set by the caller before each plan
        self.deadline: "float | None" = None
        self.max_step: "np.ndarray | None" = None
        if max_step is not None:
            step = np.asarray(max_step, dtype=float)
            if step.shape not in ((), (self.action_dim,)) or np.any(np.isnan(step)) or np.any(step <= 0):
                raise ValueError(f"max_step must be None or > 0 (inf: free), a scalar or ({self.action_dim},), "
                                 f"got {max_step!r}")
            self.max_step = np.broadcast_to(step, (self.action_dim,)).copy()
        self.reset(nominal)

    def _limit(self, seqs: np.ndarray) -> np.ndarray:
        """``seqs`` (..., H, A) projected onto the rate limit from :attr:`anchor` (unchanged without one)."""
        if self.max_step is None:
            return seqs
        out = np.array(seqs, dtype=float, copy=True)
        prev = np.broadcast_to(self.anchor, out[..., 0, :].shape)
        for t in range(out.shape[-2]):  # a loop over time only, H steps
            out[..., t, :] = prev + np.clip(out[..., t, :] - prev, -self.max_step, self.max_step)
            prev = out[..., t, :]
        return out

    def _out_of_time(self) -> bool:
        """Whether :attr:`deadline` has passed."""
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def reset(self, nominal: npt.ArrayLike | None = None) -> None:
        """Forget the warm start (new episode): the mean plan becomes the nominal action repeated.

        :param nominal: a new (A,) nominal action (clipped to the box); None keeps the current one
        """
        if nominal is not None:
            nom = np.asarray(nominal, dtype=float)
            if nom.shape not in ((), (self.action_dim,)):
                raise ValueError(f"nominal must be a scalar or ({self.action_dim},), got shape {nom.shape}")
            nom = np.broadcast_to(nom, (self.action_dim,))
            if not np.all(np.isfinite(nom)):
                raise ValueError(f"nominal must be finite, got {nom}")
            self.nominal = np.clip(nom, self.low, self.high)
        elif not hasattr(self, "nominal"):
            self.nominal = (self.low + self.high) / 2.0
        self.mean = np.tile(self.nominal, (self.horizon, 1))
        #: the action the rate limit starts from: the first of the previous plan (the nominal after a reset)
        self.anchor = self.nominal.copy()

    def _score(self, score: Score, seqs: np.ndarray, *, require_finite: bool = True) -> np.ndarray:
        """Returns of ``seqs`` (C, H, A) as (C,) floats, NaN -> -inf; counts the evaluations.

        :param require_finite: raise if no candidate scored finite (off for a lone re-evaluation)
        """
        returns = np.asarray(score(seqs), dtype=float)
        if returns.shape != (len(seqs),):
            raise ValueError(f"score returned shape {returns.shape}, expected ({len(seqs)},): one return per candidate")
        if np.any(returns == np.inf):
            raise ValueError("score returned +inf: returns must be finite (NaN / -inf count as worst)")
        self.evaluations += len(seqs)
        returns = np.where(np.isnan(returns), -np.inf, returns)
        if require_finite and not np.any(np.isfinite(returns)):
            raise ValueError(f"every candidate scored non-finite (NaN or -inf) in a batch of {len(seqs)}")
        return returns

    @staticmethod
    def _shift(seqs: np.ndarray) -> np.ndarray:
        """Shift plans (..., H, A) one step earlier, the last step repeated (the warm start)."""
        return np.concatenate([seqs[..., 1:, :], seqs[..., -1:, :]], axis=-2)

    @abstractmethod
    def plan(self, score: Score) -> np.ndarray:
        """Optimise the plan for this control period.

        Sets ``last_return`` (the returned plan's score) and ``evaluations`` (sequences scored in
        this call), then shifts the internal mean one step (the next call's warm start).

        :param score: candidate sequences (C, H, A) -> returns (C,), to maximise
        :return: the plan (H, A), inside the box
        """


class CEM(Planner):
    """Cross-entropy method with the iCEM improvements (Pinneri et al. 2020, "Sample-efficient
    Cross-Entropy Method for Real-time Planning").

    Each iteration scores exactly ``candidates`` sequences: the incumbent mean mu, the kept
    elites (``round(keep_elites * elites)`` of the previous iteration's; in the first iteration
    of a call those of the previous call, shifted one step), the rest sampled
    clip(mu + sigma * colored noise, low, high). The top-K elites update
    mu <- alpha mu + (1 - alpha) mean(elites), sigma <- max(alpha sigma + (1 - alpha) std(elites), min_std).
    sigma restarts at ``init_std`` each call. Returned: the best sequence scored in the call
    (over all iterations, the mean included); ``evaluations == candidates * iterations``.

    :param horizon: H
    :param candidates: N, sequences scored per iteration
    :param low: lower action bound, scalar or (A,)
    :param high: upper action bound, scalar or (A,)
    :param elites: K, sequences refitting the distribution (1 <= K <= N)
    :param iterations: CEM iterations per call (>= 1; fewer when :attr:`Planner.deadline` passes)
    :param init_std: sigma_init, the sampling std at the start of each call (> 0)
    :param min_std: floor of sigma (> 0)
    :param alpha: momentum of the mean / std updates, 0 <= alpha < 1
    :param noise_beta: exponent beta of the colored noise along time (0: white, iCEM uses 2-3)
    :param keep_elites: xi, fraction of the elites carried to the next iteration / call (0..1)
    :param nominal: (A,) action of the first mean plan (default: box centre)
    :param seed: seed or generator
    :param max_step: the rate limit of :class:`Planner` (None: none)
    """

    def __init__(
        self,
        horizon: int,
        candidates: int = 256,
        low: npt.ArrayLike = -1.0,
        high: npt.ArrayLike = 1.0,
        *,
        elites: int = 25,
        iterations: int = 3,
        init_std: float = 0.5,
        min_std: float = 0.05,
        alpha: float = 0.1,
        noise_beta: float = 2.0,
        keep_elites: float = 0.3,
        nominal: npt.ArrayLike | None = None,
        seed: int | np.random.Generator = 0,
        max_step: npt.ArrayLike | None = None,
    ) -> None:
        super().__init__(horizon, candidates, low, high, nominal=nominal, seed=seed, max_step=max_step)
        self.elites = _check_int("elites", elites, 1)
        if self.elites > self.candidates:
            raise ValueError(f"elites must be <= candidates ({self.candidates}), got {elites!r}")
        self.iterations = _check_int("iterations", iterations, 1)
        self.init_std = _check_float("init_std", init_std, 0.0, np.inf, open_low=True, open_high=True)
        self.min_std = _check_float("min_std", min_std, 0.0, np.inf, open_low=True, open_high=True)
        self.alpha = _check_float("alpha", alpha, 0.0, 1.0, open_low=False, open_high=True)
        self.noise_beta = _check_float("noise_beta", noise_beta, -np.inf, np.inf, open_low=True, open_high=True)
        self.keep_elites = _check_float("keep_elites", keep_elites, 0.0, 1.0, open_low=False, open_high=False)
        # the mean takes one slot of each batch, the kept elites at most the others
        self.n_keep = min(int(round(self.keep_elites * self.elites)), self.candidates - 1)

    def reset(self, nominal: npt.ArrayLike | None = None) -> None:
        super().reset(nominal)
        self._kept: np.ndarray | None = None  # elites carried over (shifted at the end of a call)

    def plan(self, score: Score) -> np.ndarray:
        self.evaluations = 0
        mu = self._limit(self.mean)
        std = np.full_like(mu, self.init_std)  # sigma_t = sigma_init (iCEM Alg. 1)
        kept = None if self._kept is None else self._limit(self._kept)
        best, best_return = mu, -np.inf
        for i in range(self.iterations):
            if i and self._out_of_time():
                break
            carried = np.empty((0, self.horizon, self.action_dim)) if kept is None else kept[: self.n_keep]
            n_fresh = self.candidates - 1 - len(carried)
            noise = colored_noise(self.noise_beta, (n_fresh, self.horizon, self.action_dim), self.rng)
            fresh = self._limit(np.clip(mu + std * noise, self.low, self.high))  # a ~ clip(mu + C^beta sigma)
            seqs = np.concatenate([mu[None], carried, fresh])
            returns = self._score(score, seqs)
            order = np.argsort(-returns, kind="stable")
            elite = seqs[order[: self.elites]]  # the elite set E of the K best
            if returns[order[0]] > best_return:
                best, best_return = seqs[order[0]], float(returns[order[0]])
            mu = self.alpha * mu + (1.0 - self.alpha) * elite.mean(axis=0)  # mu <- alpha mu + (1 - alpha) mean(E)
            std = np.maximum(self.alpha * std + (1.0 - self.alpha) * elite.std(axis=0), self.min_std)
            kept = elite
        self.last_return = best_return
        self.mean = self._shift(mu)
        self._kept = None if kept is None or self.n_keep == 0 else self._shift(kept[: self.n_keep])
        self.anchor = np.array(best[0], dtype=float)
        return np.array(best, dtype=float)


class MPPI(Planner):
    """Model predictive path integral control (Williams et al. 2017, "Information Theoretic MPC
    for Model-Based Reinforcement Learning").

    Each iteration scores ``candidates`` sequences V_k = clip(U + eps_k, low, high), eps_k
    ~ noise_std * colored noise (the first with eps = 0: the unperturbed plan), and sets
    U <- sum_k w_k V_k, w_k = exp((R_k - max R) / lambda) / eta (eta normalises; the clipped
    eps_k = V_k - U, so this is U + sum_k w_k eps_k), a convex combination: inside the box.
    ``smoothing`` s low-passes the new plan along time, U_t <- s U_{t-1} + (1 - s) U_t. The
    returned plan is the final U, scored once more for ``last_return``:
    ``evaluations == candidates * iterations + 1``.

    :param horizon: H
    :param candidates: K, sampled sequences per iteration
    :param low: lower action bound, scalar or (A,)
    :param high: upper action bound, scalar or (A,)
    :param iterations: updates per call (>= 1; fewer when :attr:`Planner.deadline` passes)
    :param noise_std: std of the perturbations eps (> 0)
    :param noise_beta: exponent of the colored perturbations along time (0: white)
    :param temperature: lambda (> 0); relative to the returns' std if ``relative_temperature``
    :param relative_temperature: lambda = temperature * (std(R) + 1e-9), the same setting across cost scales
    :param smoothing: s, exponential smoothing of the plan along time, 0 <= s < 1 (0: none)
    :param nominal: (A,) action of the first plan (default: box centre)
    :param seed: seed or generator
    """

    def __init__(
        self,
        horizon: int,
        candidates: int = 256,
        low: npt.ArrayLike = -1.0,
        high: npt.ArrayLike = 1.0,
        *,
        iterations: int = 1,
        noise_std: float = 0.3,
        noise_beta: float = 1.0,
        temperature: float = 0.1,
        relative_temperature: bool = True,
        smoothing: float = 0.0,
        nominal: npt.ArrayLike | None = None,
        seed: int | np.random.Generator = 0,
        max_step: npt.ArrayLike | None = None,
    ) -> None:
        super().__init__(horizon, candidates, low, high, nominal=nominal, seed=seed, max_step=max_step)
        self.iterations = _check_int("iterations", iterations, 1)
        self.noise_std = _check_float("noise_std", noise_std, 0.0, np.inf, open_low=True, open_high=True)
        self.noise_beta = _check_float("noise_beta", noise_beta, -np.inf, np.inf, open_low=True, open_high=True)
        self.temperature = _check_float("temperature", temperature, 0.0, np.inf, open_low=True, open_high=True)
        self.relative_temperature = bool(relative_temperature)
        self.smoothing = _check_float("smoothing", smoothing, 0.0, 1.0, open_low=False, open_high=True)

    def plan(self, score: Score) -> np.ndarray:
        self.evaluations = 0
        u = self._limit(self.mean)
        shape = (self.candidates, self.horizon, self.action_dim)
        for i in range(self.iterations):
            if i and self._out_of_time():
                break
            eps = self.noise_std * colored_noise(self.noise_beta, shape, self.rng)
            eps[0] = 0.0  # the unperturbed plan is a candidate
            seqs = self._limit(np.clip(u + eps, self.low, self.high))
            returns = self._score(score, seqs)
            finite = returns[np.isfinite(returns)]
            lam = self.temperature * (finite.std() + 1e-9) if self.relative_temperature else self.temperature
            w = np.exp((returns - finite.max()) / lam)  # exp(-(S_k - rho) / lambda), rho = min cost
            w /= w.sum()  # / eta
            u = np.einsum("k,kha->ha", w, seqs)  # U <- U + sum_k w_k eps_k
            if self.smoothing > 0:
                for t in range(1, self.horizon):  # a loop over time only, H steps
                    u[t] = self.smoothing * u[t - 1] + (1.0 - self.smoothing) * u[t]
        u = self._limit(np.clip(u, self.low, self.high))  # only rounding: u is a convex combination of in-box values
        self.last_return = float(self._score(score, u[None], require_finite=False)[0])
        self.mean = self._shift(u)
        self.anchor = np.array(u[0], dtype=float)
        return np.array(u, dtype=float)
