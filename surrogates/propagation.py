"""The one free-run recursion of NARX models, stepped one sample at a time for a batch of runs.

:class:`Propagator` is what :func:`surrogates.simulate.simulate`, the surrogate env
(:mod:`surrogates.surrogate_env`), its vector env and :func:`surrogates.rollout.rollout` all
step, so that a free run over a record and an env episode driven by the same commands are the
same computation. Everything here is in the model's scaled units (``docs/mogp-math.md``
section 9).

Bookkeeping (section 9.1). The regressor predicting v_k is
``x = [v_{k-1}, ..., v_{k-ny}, c_{k-o}, ..., c_{k-o-nu+1}]`` with ``o = 1`` for
``command_lags="previous"`` (paper) and ``o = 0`` for ``"current"``. The propagator holds the
velocity part (a mean window, or particles, or a Gaussian) and the ``nu - 1`` older commands;
:meth:`Propagator.step` takes the newest command ``c_{k-o}``, predicts v_k and shifts both
windows. With ``"previous"`` lags that is the env's semantics: the command held over
[t_{k-1}, t_k) gives the velocity at t_k.

Propagation:

- ``"naive"``: mean feedback; the covariance is the one-step predictive covariance ``cov_y`` at
  the mean-fed regressor. It does not feed back, so ``step(..., need_cov=False)`` skips it and
  :func:`~surrogates.simulate.simulate` evaluates it afterwards at the same regressors in one
  batched pass (``Step.inputs``).
- ``"mc"``: ``particles`` lag windows per run, sampled jointly across outputs from the full
  D x D predictive covariance with ``generator`` (a ``torch.Generator``); reported as the
  particles' mean and sample covariance (plus the noise covariance with latent feedback).
- ``"taylor"``: first-order Taylor propagation of a Gaussian over the ny * 6 lagged velocities
  with the analytic mean Jacobian, keeping the cross-covariances between lags.

``feedback="latent"`` (default) propagates the latent covariance through the lags; the
reported covariance always includes the noise variance, i.e. it is the predictive distribution
of the recorded velocity. ``feedback="noisy"`` propagates ``cov_y`` instead.

Models: any kind of :mod:`surrogates.registry`, stepped through the protocol its entry names
(:mod:`surrogates.contract`): ``"gaussian"`` (the GPs: ``predict``, ``predict_mean``,
``mean_jacobian`` for Taylor, ``noise_variance``), ``"deterministic"`` (RNN1: ``one_step``,
naive only, zero covariance) or ``"recurrent"`` (RNN2, GRU: a hidden state started from the
last ``init_window`` true velocities by ``initial_hidden`` and advanced by ``step_hidden``;
naive only, zero covariance; the command window is empty since they carry their own memory).
Ensembles (registry ``ensemble=True``, :mod:`surrogates.networks.ensemble`) step through the
protocol of their network (``"gaussian"``: the RNN1 ensemble, ``predict`` giving the members'
mixture; ``"recurrent"``: the GRU ensemble, whose hidden state holds every member's) and have a
variance: naive propagation reports the mixture's covariance at the mean-fed input; Monte
Carlo draws one member per particle at its start and keeps it for the whole run (trajectory
sampling TS-infinity, as in PETS): with ``feedback="latent"`` a particle feeds back its member's
mean and the report adds the members' (input-dependent) variances; with ``"noisy"`` it feeds
back a draw from its member's Gaussian.
Divergence (non-finite or
|scaled value| > :data:`DIVERGENCE_BOUND`) is reported per run in ``Step.diverged``; a diverged
run's windows are left at their last finite values so it never poisons the others.

Pose. The recursion also carries each run's pose eta = [x y z phi theta psi] (physical units),
integrated over every sample interval from the previous and the new velocities with the exact
kinematics (:func:`surrogates.pose.integrate_pose`; linear interpolation of the velocities over
the interval), so that every caller -- ``simulate``, both surrogate envs, ``rollout`` -- gets
the same pose from the same code. Models with ``narx.attitude="sin"`` read their attitude
regressors [sin phi, sin theta] from it. Per propagation:

- naive: one pose per run, integrated from the fed-back mean velocities;
- Monte Carlo: one pose per particle, integrated from that particle's velocities, so each
  particle's attitude enters its own regressor; ``Step.pose`` is the particles' mean pose and
  ``Step.pose_cov`` their sample covariance;
- Taylor: the Gaussian is propagated over the lagged velocities only; the pose (and with it the
  attitude regressor) is the one integrated from the mean velocities, treated as known: its
  uncertainty is neither propagated nor reported (``Step.pose_cov`` is None), and the attitude
  columns of the mean Jacobian are not used.

A model whose outputs are not the six REMUS velocities (any other system) has no pose: the
propagator carries none (``Step.pose`` is None) and ignores a ``pose`` given to ``start``.

Sampled velocities do not fix the motion within an interval: linear interpolation over 0.5 s
misses up to 0.02 rad of roll over 12 s of a zigzag (the roll rate oscillates within a few
samples), and the attitude error feeds back through the restoring moments. A model with a
nominal physics step (the grey-box, registry ``physics=True``, ``nominal_pose``) integrates
the whole state over the interval anyway; its pose is then corrected by the defect of the
interpolation on the physics' own trajectory,
``eta_new = K(eta, v_prev, v_pred) + [eta_nom - K(eta, v_prev, v_nom)]`` (K: the interpolated
kinematics), which is the physics' own pose where the GP residual vanishes.

Calibration. A model may carry a horizon calibration (:mod:`surrogates.calibration`): per-step,
per-output factors s_{h,d} chosen on held-out training records, by which the reported standard
deviations of step h after the start are multiplied (``calibrated=True``, the default where the
model has one for the propagation); where it has regimes, the factors of the regime of each run's
predicted mean at that step (its turn rate). It scales what is reported, never what is fed back.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .narx import VELOCITY_NAMES, NARXConfig, attitude_regressors
from .networks.ensemble import mixture
from .registry import PROPAGATIONS, ModelKind, kind_of

__all__ = ["PROPAGATIONS", "FEEDBACKS", "DIVERGENCE_BOUND", "Propagator", "Step", "diverged_rows", "known_pose"]
FEEDBACKS = ("latent", "noisy")
DIVERGENCE_BOUND = 1e3


@dataclass
class Step:
    """One step of :meth:`Propagator.step` for B runs (scaled units).

    :param mean: (B, D) predicted (particle-mean) outputs (REMUS: the six velocities)
    :param cov: (B, D, D) reported predictive covariance (with noise), or None when not computed
    :param diverged: (B,) bool, runs whose prediction left the bound at this step
    :param inputs: (B, p) the regressors used (naive/Taylor: at the mean window; MC: None)
    :param pose: (B, 6) [x y z phi theta psi] at the predicted sample (physical; MC: particle mean;
        None for a model without kinematics, i.e. not of the REMUS velocities)
    :param pose_cov: (B, 6, 6) the particles' pose covariance (MC only, else None)
    """

    mean: np.ndarray
    cov: "np.ndarray | None"
    diverged: np.ndarray
    inputs: "np.ndarray | None"
    pose: "np.ndarray | None" = None
    pose_cov: "np.ndarray | None" = None


def diverged_rows(v: np.ndarray) -> np.ndarray:
    """(B,) bool: any value of the row (or of its trailing axes) non-finite or beyond the bound."""
    flat = v.reshape(v.shape[0], -1)
    with np.errstate(invalid="ignore"):  # NaN compares False; isfinite catches it
        return ~np.isfinite(flat).all(axis=1) | (np.abs(flat).max(axis=1) > DIVERGENCE_BOUND)


def known_pose(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(start pose with unknown entries set to 0, (6,) mask of the unknown columns) of recorded
    poses (k, 6): a record without position or heading (NaN there: e.g. velocities from a DVL)
    still free-runs; the callers report those pose columns as NaN. Roll and pitch are known
    wherever the model uses them (:func:`surrogates.narx.check_dataset`).

    :param pose: (k, 6) recorded [x y z phi theta psi]
    """
    pose = np.asarray(pose, dtype=float)
    unknown = ~np.isfinite(pose).all(axis=0)
    return np.where(np.isfinite(pose), pose, 0.0), unknown


class Propagator:
    """Batched free-run recursion of a NARX model (see the module docstring).

    :param model: a trained model of any registered kind (see the module docstring)
    :param batch: number of independent runs B
    :param propagation: ``"naive"``, ``"mc"`` or ``"taylor"``
    :param particles: Monte Carlo particles per run
    :param generator: ``torch.Generator`` for the Monte Carlo draws (default: seeded 0)
    :param feedback: ``"latent"`` or ``"noisy"``
    :param dt: sample interval [s] of the pose integration (default the model's sample time;
        required for a model that records none)
    :param pose_step: largest RK4 sub-step of the pose integration [s]
    :param calibrated: report calibrated standard deviations where the model carries a horizon
        calibration for ``propagation`` (see the module docstring)
    """

    def __init__(self, model: Any, batch: int = 1, propagation: str = "naive", particles: int = 100,
                 generator: "torch.Generator | None" = None, feedback: str = "latent",
                 dt: "float | None" = None, pose_step: float = 0.1, calibrated: bool = True) -> None:
        if propagation not in PROPAGATIONS:
            raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
        if feedback not in FEEDBACKS:
            raise ValueError(f"feedback must be 'latent' or 'noisy', got {feedback!r}")
        self.spec: ModelKind = kind_of(model)
        if not model.trained:
            raise ValueError(f"{self.spec.name}: the model is not trained")
        self.model = model
        self.variance = self.spec.has_variance
        self.recurrent = self.spec.stepping == "recurrent"
        #: a deep ensemble: Monte Carlo draws one member per particle
        self.ensemble = self.spec.ensemble
        self.spec.check_propagation(propagation)  # ValueError listing the kind's propagations
        if propagation == "mc" and int(particles) < 2:
            raise ValueError(f"Monte Carlo needs at least 2 particles, got {particles}")
        narx: NARXConfig = model.narx
        self.narx = narx
        self.B = int(batch)
        self.propagation = propagation
        self.particles = int(particles) if propagation == "mc" else 1
        self.generator = generator if generator is not None else torch.Generator().manual_seed(0)
        self.feedback = feedback
        # recurrent models: the hidden state starts from init_window velocities, no command window
        self.ny: int
        self.nu: int
        self.ny, self.nu = (model.init_window, 1) if self.recurrent else (narx.output_lags, narx.input_lags)
        self.delta = narx.target == "delta" and self.variance  # RNN1 adds its increments itself
        self.key = "cov_f" if feedback == "latent" else "cov_y"
        #: outputs and inputs of the model (REMUS: 6 velocities, 3 commands)
        self.D, self.n_in = narx.n_outputs, narx.n_inputs
        self.noise = np.diag(model.noise_variance) if self.variance and feedback == "latent" and not self.ensemble \
            else np.zeros((self.D, self.D))
        self.hidden: "np.ndarray | None" = None
        self.particle_hidden: "np.ndarray | None" = None
        ns = self.ny * self.D
        self.mean_window = np.zeros((self.B, ns))  # [v_{k-1}, ..., v_{k-ny}] (means)
        self.cmd_window = np.zeros((self.B, (self.nu - 1) * self.n_in))  # [c_{k-o-1}, ..., c_{k-o-nu+1}]
        if propagation == "mc":
            self.particle_windows = np.zeros((self.B, self.particles, ns))
            #: each particle's ensemble member (drawn at its run's start; 0 for other kinds)
            self.member = np.zeros((self.B, self.particles), dtype=np.int64)
        if propagation == "taylor":
            self.window_cov = np.zeros((self.B, ns, ns))
        scaler = model.scaler
        if scaler is None:
            raise ValueError(f"{self.spec.name}: the model has no scaler: the pose needs physical velocities")
        self._va, self._vb = scaler.a[:self.D], scaler.b[:self.D]
        #: the outputs are the REMUS body velocities: the pose is integrated from them (else no pose)
        self.kinematics = tuple(scaler.outputs) == VELOCITY_NAMES
        step = model.sample_time if dt is None else dt
        if self.kinematics and (step is None or not (np.isfinite(step) and step > 0)):
            raise ValueError(f"{self.spec.name}: the model records no sample time; pass dt=<seconds> for the pose")
        self.dt = float(step) if step is not None else float("nan")
        self.pose_step = float(pose_step)
        self.attitude = narx.n_attitude > 0 and not self.recurrent
        self.physics = self.spec.physics
        self.pose = np.zeros((self.B, 6))  # [x y z phi theta psi], physical
        if propagation == "mc":
            self.particle_pose = np.zeros((self.B, self.particles, 6))
        self.age = np.zeros(self.B, dtype=np.int64)  # steps since each run's start
        self.calibration = model.calibration.get(propagation) if (calibrated and self.variance) else None

    # ------------------------------------------------------------------ state
    @property
    def velocity_lags(self) -> int:
        """ny: past velocities the window holds."""
        return self.ny

    @property
    def command_history(self) -> int:
        """nu - 1: older commands held besides the one passed to :meth:`step`."""
        return self.nu - 1

    def start(self, velocities: np.ndarray, commands: np.ndarray, rows: "np.ndarray | slice | None" = None,
              pose: "np.ndarray | None" = None) -> None:
        """Set the lag windows of ``rows`` (default all) from known values (zero uncertainty).

        :param velocities: (k, ny, D) scaled, newest first: [v_{k-1}, ..., v_{k-ny}]
        :param commands: (k, nu - 1, n_in) scaled, newest first: [c_{k-o-1}, ..., c_{k-o-nu+1}]
        :param rows: which runs to (re)start
        :param pose: (k, 6) physical [x y z phi theta psi] at the newest velocity sample (default
            zeros: level, at the origin)
        """
        rows = slice(None) if rows is None else rows
        v = np.asarray(velocities, dtype=float)
        c = np.asarray(commands, dtype=float)
        k = self.mean_window[rows].shape[0]
        if v.shape != (k, self.ny, self.D):
            raise ValueError(f"velocity window must have shape ({k}, {self.ny}, {self.D}), got {v.shape}")
        if c.shape != (k, self.nu - 1, self.n_in):
            raise ValueError(f"command history must have shape ({k}, {self.nu - 1}, {self.n_in}), got {c.shape}")
        self.mean_window[rows] = v.reshape(k, -1)
        self.cmd_window[rows] = c.reshape(k, -1)
        eta = np.zeros((k, 6)) if pose is None else np.asarray(pose, dtype=float)
        if eta.shape != (k, 6):
            raise ValueError(f"pose must have shape ({k}, 6) [x y z phi theta psi], got {eta.shape}")
        if not np.isfinite(eta).all():
            raise ValueError("pose contains NaN or inf")
        if self.kinematics:
            self.pose[rows] = eta
        self.age[rows] = 0
        if self.propagation == "mc":
            self.particle_pose[rows] = eta[:, None, :]
        if self.recurrent:
            h = self.model.initial_hidden(v[:, ::-1].copy())  # oldest row first (a copy: positive strides)
            if self.hidden is None:
                self.hidden = np.zeros((self.B, h.shape[1]))
            self.hidden[rows] = h
            if self.propagation == "mc":
                if self.particle_hidden is None:
                    self.particle_hidden = np.zeros((self.B, self.particles, h.shape[1]))
                self.particle_hidden[rows] = h[:, None, :]
        if self.propagation == "mc":
            self.particle_windows[rows] = v.reshape(k, 1, -1)
            if self.ensemble:  # trajectory sampling: one member per particle for the whole run
                self.member[rows] = torch.randint(self.model.members, (k, self.particles),
                                                  generator=self.generator, device=self.generator.device).cpu().numpy()
        if self.propagation == "taylor":
            self.window_cov[rows] = 0.0

    # ------------------------------------------------------------------ step
    def step(self, command: np.ndarray, need_cov: bool = True) -> Step:
        """Predict the next velocities of all runs from their windows and the newest command.

        :param command: (B, n_in) scaled input c_{k-o} (the one held up to the predicted sample)
        :param need_cov: naive only: False skips the covariance (it does not feed back)
        """
        c = np.asarray(command, dtype=float)
        if c.shape != (self.B, self.n_in):
            raise ValueError(f"command must have shape ({self.B}, {self.n_in}), got {c.shape}")
        cmd_part = np.concatenate([c, self.cmd_window], axis=1)  # [c_{k-o}, ..., c_{k-o-nu+1}]
        if self.attitude and self.propagation != "mc":
            cmd_part = np.concatenate([cmd_part, attitude_regressors(self.pose[:, 3], self.pose[:, 4])], axis=1)
        previous = self.mean_window[:, :self.D].copy()
        if self.recurrent:
            out = self._step_recurrent_mc(c) if self.propagation == "mc" else self._step_recurrent(c, need_cov)
        elif self.propagation == "mc":
            out = self._step_mc(cmd_part)
        elif self.propagation == "taylor":
            out = self._step_taylor(cmd_part)
        else:
            out = self._step_naive(cmd_part, need_cov)
        keep = self.n_in * (self.nu - 2) if self.nu > 1 else 0
        if self.nu > 1:
            self.cmd_window = np.concatenate([c, self.cmd_window[:, :keep]], axis=1)
        if self.propagation != "mc" and self.kinematics:  # MC integrated each particle's pose in _step_mc
            self.pose = self._advance_pose(self.pose, previous, out.mean, out.inputs, out.diverged)
            out.pose = self.pose.copy()
        self.age += 1
        if self.calibration is not None and out.cov is not None:
            raw = np.sqrt(np.clip(np.diagonal(out.cov, axis1=1, axis2=2), 0.0, None))
            s = self.calibration.factors(self.age, out.mean, raw)  # (B, 6): by step and regime
            out.cov = out.cov * s[:, :, None] * s[:, None, :]
        return out

    def _advance_pose(self, pose: np.ndarray, nu0: np.ndarray, nu1: np.ndarray, x: "np.ndarray | None",
                      bad: np.ndarray) -> np.ndarray:
        """The pose (..., 6) one interval on: the kinematics integrated from the velocities; for a
        model with a nominal physics step (registry ``physics=True``) plus the defect of that
        integration on the physics' own trajectory (see the module docstring)."""
        new = self._integrate(pose, nu0, nu1, bad)
        if not self.physics or x is None:
            return new
        shape = pose.shape
        nom_v, nom_pose = self.model.nominal_pose(x.reshape(-1, x.shape[-1]), pose.reshape(-1, 6))
        kin_nom = self._integrate(pose, nu0, nom_v.reshape(nu1.shape), bad)
        corrected = new + (nom_pose.reshape(shape) - kin_nom)
        keep = bad.reshape((-1,) + (1,) * (len(shape) - 1))
        return np.where(keep, pose, corrected)

    def _integrate(self, pose: np.ndarray, nu0_scaled: np.ndarray, nu1_scaled: np.ndarray,
                   bad: np.ndarray) -> np.ndarray:
        """Poses (..., 6) advanced over one interval from scaled velocities (..., 6); rows ``bad``
        (the leading axis) keep their pose."""
        from .pose import integrate_pose  # numba: compiled on first use, not at import

        shape = pose.shape
        nu0 = (nu0_scaled - self._vb) / self._va
        nu1 = (nu1_scaled - self._vb) / self._va
        new = integrate_pose(np.ascontiguousarray(pose.reshape(-1, 6), dtype=np.float64).copy(),
                             nu0.reshape(-1, 6), nu1.reshape(-1, 6), self.dt, self.pose_step).reshape(shape)
        keep = bad.reshape((-1,) + (1,) * (len(shape) - 1))
        return np.where(keep, pose, new)

    def _step_recurrent(self, c: np.ndarray, need_cov: bool) -> Step:
        if self.hidden is None:
            raise RuntimeError("Propagator.start() must set the windows before the first step")
        W = self.mean_window
        cov = np.zeros((self.B, self.D, self.D)) if need_cov else None
        if self.variance:  # an ensemble: the members' mixture, every member fed the mixture mean
            means, variances, h = self.model.step_members(self.hidden, c, W[:, :self.D])
            mean_t, _, cov_t = mixture(torch.from_numpy(means), torch.from_numpy(variances))
            mu, cov = mean_t.numpy(), (cov_t.numpy() if need_cov else None)
        else:
            mu, h = self.model.step_hidden(self.hidden, c, W[:, :self.D])
        bad = diverged_rows(mu)
        self.mean_window = np.where(bad[:, None], W, self._shift(W, mu))
        self.hidden = np.where(bad[:, None], self.hidden, h)
        return Step(mu, cov, bad, None)

    def _draw_members(self, means: np.ndarray, variances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each particle's member's prediction: (fed-back values (N, D), variance left to report
        (N, D)) from every member's (means, variances) (K, N, D), N = B * particles (see the
        module docstring: latent feeds back the member mean, noisy a draw of its Gaussian)."""
        rows = np.arange(means.shape[1])
        idx = self.member.reshape(-1)
        m, s2 = means[idx, rows], np.clip(variances[idx, rows], 0.0, None)
        if self.feedback == "latent":
            return m, s2
        xi = torch.randn(m.shape, generator=self.generator, dtype=torch.float64,
                         device=self.generator.device).cpu().numpy()
        return m + np.sqrt(s2) * xi, np.zeros_like(s2)

    def _step_recurrent_mc(self, c: np.ndarray) -> Step:
        if self.particle_hidden is None:
            raise RuntimeError("Propagator.start() must set the windows before the first step")
        B, P = self.B, self.particles
        W = self.particle_windows
        hidden = self.particle_hidden.reshape(B * P, -1)
        means, variances, h = self.model.step_members(hidden, np.repeat(c, P, axis=0), W[:, :, :self.D].reshape(B * P, -1))
        v, left = self._draw_members(means, variances)
        out = self._mc_finish(W, v.reshape(B, P, self.D), None, left.reshape(B, P, self.D).mean(axis=1))
        self.particle_hidden = np.where(out.diverged[:, None, None], self.particle_hidden, h.reshape(B, P, -1))
        return out

    def _absolute_mean(self, x: np.ndarray, window: np.ndarray) -> np.ndarray:
        """Predicted mean velocities (B, 6) at regressors ``x`` (deltas added back)."""
        if not self.variance:
            return self.model.one_step(x)  # RNN1 adds the delta itself
        return self.model.predict_mean(x).cpu().numpy() + (window[:, :self.D] if self.delta else 0.0)

    def _shift(self, window: np.ndarray, new: np.ndarray) -> np.ndarray:
        return np.concatenate([new, window[..., :-self.D]], axis=-1)

    def _step_naive(self, cmd_part: np.ndarray, need_cov: bool) -> Step:
        W = self.mean_window
        x = np.concatenate([W, cmd_part], axis=1)
        cov = None
        if self.variance and need_cov:
            pred = self.model.predict(x)
            mu = pred["mean"].cpu().numpy() + (W[:, :self.D] if self.delta else 0.0)
            cov = pred["cov_y"].cpu().numpy()
        else:
            mu = self._absolute_mean(x, W)
            if need_cov:  # a deterministic network: no predictive variance
                cov = np.zeros((self.B, self.D, self.D))
        bad = diverged_rows(mu)
        self.mean_window = np.where(bad[:, None], W, self._shift(W, mu))
        return Step(mu, cov, bad, x)

    def _step_mc(self, cmd_part: np.ndarray) -> Step:
        B, P = self.B, self.particles
        W = self.particle_windows  # (B, P, ns)
        parts = [W, np.broadcast_to(cmd_part[:, None, :], (B, P, cmd_part.shape[1]))]
        if self.attitude:  # each particle's own attitude
            parts.append(attitude_regressors(self.particle_pose[..., 3], self.particle_pose[..., 4]))
        x = np.concatenate(parts, axis=2)
        if self.ensemble:
            means, variances = self.model.predict_members(x.reshape(B * P, -1))
            v, left = self._draw_members(means.cpu().numpy(), variances.cpu().numpy())
            v = v.reshape(B, P, self.D) + (W[:, :, :self.D] if self.delta else 0.0)
            return self._mc_finish(W, v, x, left.reshape(B, P, self.D).mean(axis=1))
        pred = self.model.predict(x.reshape(B * P, -1))
        Sig = pred[self.key]
        Sig = 0.5 * (Sig + Sig.transpose(1, 2)) + 1e-12 * torch.eye(self.D, dtype=torch.float64, device=Sig.device)
        chol, info = torch.linalg.cholesky_ex(Sig)
        if bool((info != 0).any()):  # fall back to the diagonal where a covariance is singular
            diag = torch.diag_embed(Sig.diagonal(dim1=1, dim2=2).clamp_min(0).sqrt())
            chol = torch.where((info != 0)[:, None, None], diag, chol)
        # drawn on the generator's device (the host) and moved: a seed gives the same particles on every device
        xi = torch.randn(B * P, self.D, 1, generator=self.generator, dtype=torch.float64,
                         device=self.generator.device).to(Sig.device)
        v = (pred["mean"] + (chol @ xi)[:, :, 0]).cpu().numpy().reshape(B, P, self.D)
        if self.delta:
            v = v + W[:, :, :self.D]
        return self._mc_finish(W, v, x, None)

    def _mc_finish(self, W: np.ndarray, v: np.ndarray, x: "np.ndarray | None", left: "np.ndarray | None") -> Step:
        """The particles' new values ``v`` (B, P, D) reported (mean, sample covariance plus the
        noise, or the variance ``left`` (B, D) by the ensemble draw) and fed back into the windows
        ``W`` and the particles' poses; ``x`` the regressors (B, P, p) where there are."""
        P = self.particles
        mean = v.mean(axis=1)
        dev = v - mean[:, None, :]
        extra = self.noise if left is None else np.einsum("bi,ij->bij", left, np.eye(self.D))
        cov = np.einsum("bpi,bpj->bij", dev, dev) / (P - 1) + extra
        bad = diverged_rows(v)
        self.particle_windows = np.where(bad[:, None, None], W, self._shift(W, v))
        if not self.kinematics:
            return Step(mean, cov, bad, None)
        self.particle_pose = self._advance_pose(self.particle_pose, W[:, :, :self.D], v, x, bad)
        pose = self.particle_pose.mean(axis=1)
        dev_pose = self.particle_pose - pose[:, None, :]
        pose_cov = np.einsum("bpi,bpj->bij", dev_pose, dev_pose) / (P - 1)
        self.pose = pose
        return Step(mean, cov, bad, None, pose.copy(), pose_cov)

    def _step_taylor(self, cmd_part: np.ndarray) -> Step:
        ms, Ss = self.mean_window, self.window_cov
        ns = self.ny * self.D
        x = np.concatenate([ms, cmd_part], axis=1)
        pred = self.model.predict(x)
        J = self.model.mean_jacobian(x).cpu().numpy()[:, :, :ns]  # (B, 6, ns)
        if self.delta:
            J[:, :, :self.D] += np.eye(self.D)
        mu = pred["mean"].cpu().numpy() + (ms[:, :self.D] if self.delta else 0.0)
        JT = J.transpose(0, 2, 1)
        S_v = pred[self.key].cpu().numpy() + J @ Ss @ JT
        C_sv = Ss @ JT  # cov(lags, v_k) (B, ns, 6)
        bad = diverged_rows(mu)
        keep = (self.ny - 1) * self.D
        S_new = np.empty_like(Ss)
        S_new[:, :self.D, :self.D] = S_v
        S_new[:, :self.D, self.D:] = C_sv[:, :keep].transpose(0, 2, 1)
        S_new[:, self.D:, :self.D] = C_sv[:, :keep]
        S_new[:, self.D:, self.D:] = Ss[:, :keep, :keep]
        S_new = 0.5 * (S_new + S_new.transpose(0, 2, 1))
        self.mean_window = np.where(bad[:, None], ms, self._shift(ms, mu))
        self.window_cov = np.where(bad[:, None, None], Ss, S_new)
        return Step(mu, S_v + self.noise, bad, x)
