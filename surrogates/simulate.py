"""Free-run simulation: one API for every model (``simulate(model, dataset, propagation=...)``).

The model is given the true commands of a record and its own past outputs; the first
``max_lag`` samples seed the lag window with the true velocities (``docs/paper-protocol.md``
section 5, item 18) and are left out of the metrics.

Propagation (``docs/mogp-math.md`` section 9):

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

Models: every kind of :mod:`surrogates.registry` (the GPs; RNN1, naive only; RNN2 and the
GRU, recurrent, naive only) runs through the one recursion of
:class:`surrogates.propagation.Propagator` -- the same step-by-step code the surrogate env and
the batched rollout use, so an env episode driven by a record's commands reproduces this free
run. Divergence (non-finite or |scaled value| > 1e3) stops the run and is reported, never NaN
silently.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from remus_env.dataset import Dataset
from remus_env.state import POSE

from .narx import N_OUT, check_dataset, check_sample_time, record_sample_time
from .propagation import DIVERGENCE_BOUND, PROPAGATIONS, Propagator, known_pose

__all__ = ["FreeRun", "simulate", "PROPAGATIONS", "DIVERGENCE_BOUND"]


@dataclass
class FreeRun:
    """Result of :func:`simulate`; arrays over all samples of the record.

    Normalised (training-scaler) units: ``mean`` (n, 6), ``var`` (n, 6), ``cov`` (n, 6, 6),
    ``truth`` (n, 6); physical units: ``mean_phys``, ``var_phys``, ``cov_phys``, ``truth_phys``.
    Rows before ``start`` are the initialisation window (true values, zero variance); rows
    from ``diverged_step`` on are NaN when the run diverged. ``pose`` (n, 6) is the
    [x y z phi theta psi] the recursion integrated from the predicted velocities (physical;
    the record's own before ``start``).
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
    pose: "np.ndarray | None" = None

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

    :param model: a trained model of any registered kind (see the module docstring)
    :param dataset: the record whose commands drive the model and whose velocities are the truth
    :param propagation: ``"naive"``, ``"mc"`` or ``"taylor"``
    :param particles: Monte Carlo particles
    :param seed: Monte Carlo seed
    :param feedback: ``"latent"`` or ``"noisy"`` (see the module docstring)
    :raises ValueError: a propagation the model's kind does not have (the message lists those it
        has), a record of other channels, too short for the lags or sampled at another sample time
        than the model's
    """
    if propagation not in PROPAGATIONS:
        raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
    if feedback not in ("latent", "noisy"):
        raise ValueError(f"feedback must be 'latent' or 'noisy', got {feedback!r}")
    gen = torch.Generator().manual_seed(int(seed)) if propagation == "mc" else None
    prop = Propagator(model, 1, propagation, particles, gen, feedback,  # checks model and propagation
                      dt=record_sample_time(dataset))
    narx = model.narx
    check_dataset(dataset, narx)  # channels, lengths, NaN, enough samples for the lags
    check_sample_time(model.sample_time, record_sample_time(dataset), f"model {model.kind}",
                      f"the sample time of record {dataset.name!r}")
    scaler = model.scaler
    if scaler is None:
        raise ValueError(f"model {model.kind}: has no scaler (trained on arrays without one): it cannot "
                         f"scale a record")
    truth = scaler.scale_velocities(dataset.velocities)
    cmds = scaler.scale_commands(dataset.commands)
    n, L = len(dataset), narx.max_lag
    ny, nu = prop.velocity_lags, prop.command_history + 1
    first = narx.command_offsets()[0]  # 1 ("previous") or 0 ("current")
    mean = np.full((n, N_OUT), np.nan)
    cov = np.full((n, N_OUT, N_OUT), np.nan)
    mean[:L] = truth[:L]
    cov[:L] = 0.0
    pose = np.full((n, 6), np.nan)
    pose[:L] = dataset.states[:L][:, POSE]
    start_pose, unknown = known_pose(dataset.states[L - 1, POSE][None])
    prop.start(np.stack([truth[L - j] for j in range(1, ny + 1)])[None],
               np.array([cmds[L - first - j] for j in range(1, nu)]).reshape(1, nu - 1, 3),
               pose=start_pose)
    diverged_at = None
    # naive: the variance does not feed back, so run the means first and evaluate all
    # covariances afterwards at the same (mean-fed) regressors in one batched (BLAS-3) pass
    batched_cov = propagation == "naive" and prop.variance
    inputs = []
    for k in range(L, n):
        step = prop.step(cmds[k - first][None], need_cov=not batched_cov)
        mean[k] = step.mean[0]
        if step.pose is not None:
            pose[k] = step.pose[0]
        if step.cov is not None:
            cov[k] = step.cov[0]
        if batched_cov:
            assert step.inputs is not None  # naive steps report their regressors
            inputs.append(step.inputs[0])
        if step.diverged[0]:
            diverged_at = k
            break
    if batched_cov and inputs:
        X = np.array(inputs)
        for i in range(0, len(X), 256):
            j = min(i + 256, len(X))
            cov[L + i: L + j] = model.predict(X[i:j])["cov_y"].numpy()
        if prop.calibration is not None:  # the same calibration the propagator applies step by step
            s = prop.calibration.factors(np.arange(1, len(X) + 1))
            cov[L: L + len(X)] *= s[:, :, None] * s[:, None, :]
    pose[L:, unknown] = np.nan  # columns the record does not know
    has_var = prop.variance
    run = FreeRun(dataset.t.copy(), mean, np.diagonal(cov, axis1=1, axis2=2).copy(), cov, truth, scaler, L,
                  propagation, has_var, diverged_at is not None, diverged_at,
                  {"particles": particles if propagation == "mc" else None, "feedback": feedback, "seed": seed,
                   "calibrated": prop.calibration is not None}, pose)
    if diverged_at is not None:
        run.mean[diverged_at:], run.cov[diverged_at:], run.var[diverged_at:] = np.nan, np.nan, np.nan
        pose[diverged_at:] = np.nan
    return run
