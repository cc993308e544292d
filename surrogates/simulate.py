"""Free-run simulation: one API for every model (``simulate(model, dataset, propagation=...)``).

The model is given the true commands of a record and its own past outputs; the first
``max_lag`` samples seed the lag window with the true velocities (``docs/paper-protocol.md``
section 5, item 18) and are left out of the metrics.

Propagation (``docs/mogp-math.md`` section 9):

A record with gaps (``meta["segments"]``) is free-run segment by segment, each segment started
from its own first ``max_lag`` true samples (a free run never crosses a gap); the stitched run
marks the rows the metrics count in ``FreeRun.evaluated``.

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

from .device import DeviceLike, resolve_device
from .narx import check_dataset, check_sample_time, record_sample_time, record_segments
from .propagation import DIVERGENCE_BOUND, PROPAGATIONS, Propagator, known_pose

__all__ = ["FreeRun", "simulate", "PROPAGATIONS", "DIVERGENCE_BOUND"]


@dataclass
class FreeRun:
    """Result of :func:`simulate`; arrays over all samples of the record.

    Normalised (training-scaler) units: ``mean`` (n, D), ``var`` (n, D), ``cov`` (n, D, D),
    ``truth`` (n, D) for the model's D outputs (REMUS: the six velocities); physical units:
    ``mean_phys``, ``var_phys``, ``cov_phys``, ``truth_phys``.
    Rows before ``start`` are the initialisation window (true values, zero variance); rows
    from ``diverged_step`` on are NaN when the run diverged. ``pose`` (n, 6) is the
    [x y z phi theta psi] the recursion integrated from the predicted velocities (physical;
    the record's own before ``start``); None for a model whose outputs are not the REMUS velocities.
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
    #: (n,) bool: the rows the metrics count, for a record with gaps (each segment's own
    #: initialisation window and a segment too short to run are left out); None: every row
    #: from ``start`` on
    evaluated: "np.ndarray | None" = None

    @property
    def mean_phys(self) -> np.ndarray:
        return self.scaler.unscale_outputs(self.mean)

    @property
    def var_phys(self) -> np.ndarray:
        return self.scaler.unscale_variance(self.var)

    @property
    def cov_phys(self) -> np.ndarray:
        return self.scaler.unscale_covariance(self.cov)

    @property
    def truth_phys(self) -> np.ndarray:
        return self.scaler.unscale_outputs(self.truth)


def simulate(model: Any, dataset: Dataset, propagation: str = "naive", particles: int = 100,
             seed: int = 0, feedback: str = "latent", device: "DeviceLike | None" = None) -> FreeRun:
    """Free-run ``model`` over the whole of ``dataset`` with the given uncertainty propagation.

    :param model: a trained model of any registered kind (see the module docstring)
    :param dataset: the record whose commands drive the model and whose velocities are the truth
    :param propagation: ``"naive"``, ``"mc"`` or ``"taylor"``
    :param particles: Monte Carlo particles
    :param seed: Monte Carlo seed
    :param feedback: ``"latent"`` or ``"noisy"`` (see the module docstring)
    :param device: where the model predicts (:mod:`surrogates.device`); None: where it is. Given,
        the model is moved there first (``model.to(device)``, in place). The Monte Carlo draws
        come from a CPU generator seeded by ``seed`` whatever the device; the run is NumPy
        on the host between steps
    :raises surrogates.device.DeviceError: an unknown or unavailable device
    :raises ValueError: a propagation the model's kind does not have (the message lists those it
        has), a record of other channels, too short for the lags or sampled at another sample time
        than the model's
    """
    if propagation not in PROPAGATIONS:
        raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
    if feedback not in ("latent", "noisy"):
        raise ValueError(f"feedback must be 'latent' or 'noisy', got {feedback!r}")
    if device is not None:
        model.to(resolve_device(device))
    gen = torch.Generator().manual_seed(int(seed)) if propagation == "mc" else None
    prop = Propagator(model, 1, propagation, particles, gen, feedback,  # checks model and propagation
                      dt=record_sample_time(dataset))
    narx = model.narx
    scaler = model.scaler
    if scaler is None:
        raise ValueError(f"model {model.kind}: has no scaler (trained on arrays without one): it cannot "
                         f"scale a record")
    check_dataset(dataset, narx, scaler)  # channels, lengths, NaN, enough samples for the lags
    check_sample_time(model.sample_time, record_sample_time(dataset), f"model {model.kind}",
                      f"the sample time of record {dataset.name!r}")
    pieces = record_segments(dataset)
    if len(pieces) > 1:
        return _simulate_segments(model, dataset, pieces, propagation, particles, seed, feedback)
    truth = scaler.scale_outputs(dataset.outputs)
    cmds = scaler.scale_inputs(dataset.inputs)
    D = narx.n_outputs
    n, L = len(dataset), narx.max_lag
    ny, nu = prop.velocity_lags, prop.command_history + 1
    first = narx.command_offsets()[0]  # 1 ("previous") or 0 ("current")
    mean = np.full((n, D), np.nan)
    cov = np.full((n, D, D), np.nan)
    mean[:L] = truth[:L]
    cov[:L] = 0.0
    pose: "np.ndarray | None" = None
    start_pose = None
    unknown = np.zeros(6, dtype=bool)
    if prop.kinematics:  # the REMUS velocities: the pose too
        pose = np.full((n, 6), np.nan)
        pose[:L] = dataset.states[:L][:, POSE]
        start_pose, unknown = known_pose(dataset.states[L - 1, POSE][None])
    prop.start(np.stack([truth[L - j] for j in range(1, ny + 1)])[None],
               np.array([cmds[L - first - j] for j in range(1, nu)]).reshape(1, nu - 1, narx.n_inputs),
               pose=start_pose)
    diverged_at = None
    # naive: the variance does not feed back, so run the means first and evaluate all
    # covariances afterwards at the same (mean-fed) regressors in one batched (BLAS-3) pass
    batched_cov = propagation == "naive" and prop.variance and not prop.recurrent
    inputs = []
    for k in range(L, n):
        step = prop.step(cmds[k - first][None], need_cov=not batched_cov)
        mean[k] = step.mean[0]
        if step.pose is not None and pose is not None:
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
            cov[L + i: L + j] = model.predict(X[i:j])["cov_y"].cpu().numpy()
        if prop.calibration is not None:  # the same calibration the propagator applies step by step
            raw = np.sqrt(np.clip(np.diagonal(cov[L: L + len(X)], axis1=1, axis2=2), 0.0, None))
            s = prop.calibration.factors(np.arange(1, len(X) + 1), mean[L: L + len(X)], raw)
            cov[L: L + len(X)] *= s[:, :, None] * s[:, None, :]
    if pose is not None:
        pose[L:, unknown] = np.nan  # columns the record does not know
    has_var = prop.variance
    run = FreeRun(dataset.t.copy(), mean, np.diagonal(cov, axis1=1, axis2=2).copy(), cov, truth, scaler, L,
                  propagation, has_var, diverged_at is not None, diverged_at,
                  {"particles": particles if propagation == "mc" else None, "feedback": feedback, "seed": seed,
                   "calibrated": prop.calibration is not None}, pose)
    if diverged_at is not None:
        run.mean[diverged_at:], run.cov[diverged_at:], run.var[diverged_at:] = np.nan, np.nan, np.nan
        if pose is not None:
            pose[diverged_at:] = np.nan
    return run


def _simulate_segments(model: Any, dataset: Dataset, pieces: list[Dataset], propagation: str, particles: int,
                       seed: int, feedback: str) -> FreeRun:
    """A record with gaps: one free run per segment (each started from its own first ``max_lag``
    true samples), stitched into one :class:`FreeRun` over the whole record. ``evaluated``
    leaves out each segment's initialisation window and the segments too short to run; a
    divergence in a segment ends the stitched run there (the rows after it NaN)."""
    scaler = model.scaler
    L, D = model.narx.max_lag, model.narx.n_outputs
    n = len(dataset)
    truth = scaler.scale_outputs(dataset.outputs)
    mean, cov = np.full((n, D), np.nan), np.full((n, D, D), np.nan)
    evaluated = np.zeros(n, dtype=bool)
    pose: "np.ndarray | None" = None
    diverged_at: "int | None" = None
    has_var, info = False, {}
    offset = 0
    for piece in pieces:
        m = len(piece)
        if m > L + 1 and diverged_at is None:
            run = simulate(model, piece, propagation, particles, seed, feedback)
            mean[offset:offset + m], cov[offset:offset + m] = run.mean, run.cov
            evaluated[offset + L:offset + m] = True
            has_var, info = run.has_variance, dict(run.info)
            if run.pose is not None:
                if pose is None:
                    pose = np.full((n, 6), np.nan)
                pose[offset:offset + m] = run.pose
            if run.diverged_step is not None:
                diverged_at = offset + run.diverged_step
        offset += m
    info["segments"] = [[int(a), int(b)] for a, b in dataset.segment_bounds]
    out = FreeRun(dataset.t.copy(), mean, np.diagonal(cov, axis1=1, axis2=2).copy(), cov, truth, scaler, L,
                  propagation, has_var, diverged_at is not None, diverged_at, info, pose, evaluated)
    if diverged_at is not None:
        out.mean[diverged_at:], out.cov[diverged_at:], out.var[diverged_at:] = np.nan, np.nan, np.nan
        if pose is not None:
            pose[diverged_at:] = np.nan
    return out
