"""Free-run simulation: one API for every model (``simulate(model, dataset, propagation=...)``).

The model is given the true commands of a record and its own past outputs; the first
``max_lag`` samples seed the lag window with the true velocities (``reference/paper-protocol.md``
section 5, item 18) and are left out of the metrics.

Propagation (``reference/mogp-math.md`` section 9):

- ``"naive"`` (the paper): the predicted mean is fed back; the variance is the one-step
  predictive variance at the mean-fed input, so it stays one-step sized (over-confident).
- ``"mc"``: ``particles`` lag windows, each step sampled jointly across outputs from the full
  D x D predictive covariance (``torch.Generator`` seeded by ``seed``); reported as the
  particles' mean and covariance.
- ``"taylor"``: first-order Taylor propagation of a Gaussian over the 18 lagged velocities
  with the analytic mean Jacobian, keeping the cross-covariances between lags.

What is fed back: with ``feedback="latent"`` (default, right for noise-free simulator records)
the uncertainty propagated through the lags is that of the latent function; the reported
``var``/``cov`` always add the noise variance, i.e. they are predictive distributions of the
recorded velocities. ``feedback="noisy"`` propagates the noisy predictive instead.

Models: anything with ``narx`` (:class:`~surrogates.narx.NARXConfig`), ``scaler`` and
``predict(X) -> {"mean", "cov_f", "cov_y"}`` (and ``mean_jacobian(X)`` for Taylor) runs through
the NARX loop here; a model with ``free_run(commands_scaled, initial_velocities_scaled)``
(recurrent networks, which carry their own state) runs its own recursion, naive only.
Divergence (non-finite or |scaled value| > 1e3) stops the run and is reported, never NaN
silently.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from remus_env.dataset import Dataset

from .narx import N_OUT, check_dataset

PROPAGATIONS = ("naive", "mc", "taylor")
DIVERGENCE_BOUND = 1e3


@dataclass
class FreeRun:
    """Result of :func:`simulate`; arrays over all samples of the record.

    Normalised (training-scaler) units: ``mean`` (n, 6), ``var`` (n, 6), ``cov`` (n, 6, 6),
    ``truth`` (n, 6); physical units: ``mean_phys``, ``var_phys``, ``cov_phys``, ``truth_phys``.
    Rows before ``start`` are the initialisation window (true values, zero variance); rows
    from ``diverged_step`` on are NaN when the run diverged.
    """

    t: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    cov: np.ndarray
    truth: np.ndarray
    scaler: Any
    start: int
    propagation: str
    has_variance: bool
    diverged: bool = False
    diverged_step: "int | None" = None
    info: dict = field(default_factory=dict)

    @property
    def mean_phys(self) -> np.ndarray:
        return self.scaler.unscale_velocities(self.mean)

    @property
    def var_phys(self) -> np.ndarray:
        return self.scaler.unscale_variance(self.var)

    @property
    def cov_phys(self) -> np.ndarray:
        return self.scaler.unscale_covariance(self.cov)

    @property
    def truth_phys(self) -> np.ndarray:
        return self.scaler.unscale_velocities(self.truth)


def simulate(model: Any, dataset: Dataset, propagation: str = "naive", particles: int = 100,
             seed: int = 0, feedback: str = "latent") -> FreeRun:
    """Free-run ``model`` over the whole of ``dataset`` with the given uncertainty propagation.

    :param model: a trained NARX model (MOGP) or a recurrent model (see the module docstring)
    :param dataset: the record whose commands drive the model and whose velocities are the truth
    :param propagation: ``"naive"``, ``"mc"`` or ``"taylor"``
    :param particles: Monte Carlo particles
    :param seed: Monte Carlo seed
    :param feedback: ``"latent"`` or ``"noisy"`` (see the module docstring)
    """
    if propagation not in PROPAGATIONS:
        raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
    if feedback not in ("latent", "noisy"):
        raise ValueError(f"feedback must be 'latent' or 'noisy', got {feedback!r}")
    scaler = model.scaler
    truth = scaler.scale_velocities(dataset.velocities)
    cmds = scaler.scale_commands(dataset.commands)
    if not hasattr(model, "predict"):
        if propagation != "naive":
            raise ValueError(f"{type(model).__name__} has no predictive variance: only propagation='naive'")
        return _recurrent(model, dataset, truth, cmds)
    narx = model.narx
    check_dataset(dataset, narx)
    n, L = len(dataset), narx.max_lag
    ny = narx.output_lags
    mean = np.full((n, N_OUT), np.nan)
    cov = np.full((n, N_OUT, N_OUT), np.nan)
    mean[:L] = truth[:L]
    cov[:L] = 0.0
    offsets = list(narx.command_offsets())
    delta = narx.target == "delta"
    key = "cov_f" if feedback == "latent" else "cov_y"
    noise = np.diag(model.hyper.noise.numpy()) if feedback == "latent" else 0.0

    def command_part(k: int, batch: int) -> np.ndarray:
        return np.tile(np.concatenate([cmds[k - j] for j in offsets]), (batch, 1))

    window = np.concatenate([truth[L - j] for j in range(1, ny + 1)])  # [v_{k-1}, ..., v_{k-ny}]
    diverged_at = None
    if propagation == "naive":
        # the variance does not feed back: run the means first, then all covariances in one
        # batched (BLAS-3) pass at the mean-fed inputs
        inputs = []
        for k in range(L, n):
            x = np.concatenate([window, command_part(k, 1)[0]])[None]
            mu = model.predict_mean(x)[0].numpy() + (window[:N_OUT] if delta else 0.0)
            inputs.append(x[0])
            mean[k] = mu
            if _diverged(mu):
                diverged_at = k
                break
            window = np.concatenate([mu, window[:-N_OUT]])
        X = np.array(inputs)
        for i in range(0, len(X), 256):
            j = min(i + 256, len(X))
            cov[L + i: L + j] = model.predict(X[i:j])["cov_y"].numpy()
    elif propagation == "mc":
        gen = torch.Generator().manual_seed(int(seed))
        W = np.tile(window, (particles, 1))
        for k in range(L, n):
            x = np.concatenate([W, command_part(k, particles)], axis=1)
            pred = model.predict(x)
            Sig = pred[key]
            Sig = 0.5 * (Sig + Sig.transpose(1, 2)) + 1e-12 * torch.eye(N_OUT)
            chol, info = torch.linalg.cholesky_ex(Sig)
            if bool((info != 0).any()):  # fall back to the diagonal where a covariance is singular
                chol = torch.where((info != 0)[:, None, None], torch.diag_embed(Sig.diagonal(dim1=1, dim2=2).clamp_min(0).sqrt()), chol)
            xi = torch.randn(particles, N_OUT, 1, generator=gen)
            v = (pred["mean"] + (chol @ xi)[:, :, 0]).numpy() + (W[:, :N_OUT] if delta else 0.0)
            mean[k] = v.mean(0)
            cov[k] = np.cov(v.T) + noise
            if _diverged(v):
                diverged_at = k
                break
            W = np.concatenate([v, W[:, :-N_OUT]], axis=1)
    else:  # taylor
        m_s = window.copy()
        S_s = np.zeros((ny * N_OUT, ny * N_OUT))
        for k in range(L, n):
            x = np.concatenate([m_s, command_part(k, 1)[0]])[None]
            pred = model.predict(x)
            J = model.mean_jacobian(x)[0].numpy()[:, : ny * N_OUT]  # (6, 18)
            if delta:
                J[:, :N_OUT] += np.eye(N_OUT)
            mu = pred["mean"][0].numpy() + (m_s[:N_OUT] if delta else 0.0)
            S_v = pred[key][0].numpy() + J @ S_s @ J.T
            C_sv = S_s @ J.T  # cov(lags, v_k)
            mean[k], cov[k] = mu, S_v + noise
            if _diverged(mu):
                diverged_at = k
                break
            keep = (ny - 1) * N_OUT
            S_new = np.empty_like(S_s)
            S_new[:N_OUT, :N_OUT] = S_v
            S_new[:N_OUT, N_OUT:] = C_sv[:keep].T
            S_new[N_OUT:, :N_OUT] = C_sv[:keep]
            S_new[N_OUT:, N_OUT:] = S_s[:keep, :keep]
            m_s = np.concatenate([mu, m_s[:keep]])
            S_s = 0.5 * (S_new + S_new.T)
    run = FreeRun(dataset.t.copy(), mean, np.diagonal(cov, axis1=1, axis2=2).copy(), cov, truth, scaler, L,
                  propagation, True, diverged_at is not None, diverged_at,
                  {"particles": particles if propagation == "mc" else None, "feedback": feedback, "seed": seed})
    if diverged_at is not None:
        run.mean[diverged_at:], run.cov[diverged_at:], run.var[diverged_at:] = np.nan, np.nan, np.nan
    return run


def _diverged(x: np.ndarray) -> bool:
    return not np.all(np.isfinite(x)) or float(np.max(np.abs(x))) > DIVERGENCE_BOUND


def _recurrent(model: Any, dataset: Dataset, truth: np.ndarray, cmds: np.ndarray) -> FreeRun:
    """Free run of a model that carries its own state (recurrent networks), naive only."""
    L = int(getattr(model, "init_window", 1))
    out = np.asarray(model.free_run(cmds, truth[:L]), dtype=float)  # (n, 6), rows < L = truth
    n = len(dataset)
    bad = ~np.isfinite(out).all(axis=1) | (np.abs(np.nan_to_num(out, nan=np.inf)).max(axis=1) > DIVERGENCE_BOUND)
    diverged_at = int(np.argmax(bad)) if bad.any() else None
    if diverged_at is not None:
        out[diverged_at:] = np.nan
    zeros = np.zeros((n, N_OUT, N_OUT))
    return FreeRun(dataset.t.copy(), out, np.zeros((n, N_OUT)), zeros, truth, model.scaler, L, "naive", False,
                   diverged_at is not None, diverged_at, {})
