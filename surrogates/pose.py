"""Pose from body velocities: the exact REMUS 100 kinematics integrated over one sample interval.

A learned model predicts the body velocities nu = [u v w p q r] at the sample times; the pose
eta = [x y z phi theta psi] follows from the zyx Euler kinematics of the first-principles
model, :func:`remus_env.dynamics.kinematics` (``docs/remus100-model.md`` section 4.5)::

    eta_dot = J(eta) nu(t)

integrated here with fixed-step RK4 over [t_k, t_k + dt] in ``n_sub`` sub-steps, the
velocities **interpolated linearly** between the previous sample nu_k and the new prediction
nu_{k+1}: nu(t) = nu_k + (t - t_k) / dt (nu_{k+1} - nu_k). Holding nu_k (zero-order hold)
would be first-order accurate in dt and biased at the 1.5 s sample time of the paper's data
(a pitch change over one sample would only act on the depth one sample late); the linear
interpolation is second-order, the best the sampled velocities support. No ocean current is
added (the learned models are trained on current-free records).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from remus_env.dynamics import kinematics

#: largest RK4 sub-step of the pose integration [s] (the first-principles env's control period)
POSE_STEP = 0.1


@numba.njit(cache=True)
def _eta_dot(eta, nu0, nu1, frac, out):
    u = nu0[0] + frac * (nu1[0] - nu0[0])
    v = nu0[1] + frac * (nu1[1] - nu0[1])
    w = nu0[2] + frac * (nu1[2] - nu0[2])
    p = nu0[3] + frac * (nu1[3] - nu0[3])
    q = nu0[4] + frac * (nu1[4] - nu0[4])
    r = nu0[5] + frac * (nu1[5] - nu0[5])
    sphi, cphi = math.sin(eta[3]), math.cos(eta[3])
    sth, cth = math.sin(eta[4]), math.cos(eta[4])
    spsi, cpsi = math.sin(eta[5]), math.cos(eta[5])
    d = kinematics(u, v, w, p, q, r, sphi, cphi, sth, cth, spsi, cpsi)
    for j in range(6):
        out[j] = d[j]


@numba.njit(cache=True)
def _integrate(pose, nu0, nu1, dt, n_sub):
    h = dt / n_sub
    k1 = np.empty(6)
    k2 = np.empty(6)
    k3 = np.empty(6)
    k4 = np.empty(6)
    tmp = np.empty(6)
    for b in range(pose.shape[0]):
        eta = pose[b]
        for s in range(n_sub):
            f0 = s / n_sub
            fh = (s + 0.5) / n_sub
            f1 = (s + 1.0) / n_sub
            _eta_dot(eta, nu0[b], nu1[b], f0, k1)
            for j in range(6):
                tmp[j] = eta[j] + 0.5 * h * k1[j]
            _eta_dot(tmp, nu0[b], nu1[b], fh, k2)
            for j in range(6):
                tmp[j] = eta[j] + 0.5 * h * k2[j]
            _eta_dot(tmp, nu0[b], nu1[b], fh, k3)
            for j in range(6):
                tmp[j] = eta[j] + h * k3[j]
            _eta_dot(tmp, nu0[b], nu1[b], f1, k4)
            for j in range(6):
                eta[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


def integrate_pose(pose: np.ndarray, nu0: np.ndarray, nu1: np.ndarray, dt: float,
                   max_step: float = POSE_STEP) -> np.ndarray:
    """Advance poses over one sample interval (in place) and return them.

    :param pose: (B, 6) float64 [x y z phi theta psi] at t_k, modified in place
    :param nu0: (B, 6) body velocities at t_k
    :param nu1: (B, 6) body velocities at t_k + dt
    :param dt: sample interval [s]
    :param max_step: largest RK4 sub-step [s]
    """
    n_sub = max(1, int(math.ceil(dt / max_step - 1e-9)))
    _integrate(pose, np.ascontiguousarray(nu0, dtype=np.float64), np.ascontiguousarray(nu1, dtype=np.float64),
               float(dt), n_sub)
    return pose
