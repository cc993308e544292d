"""Six-degree-of-freedom REMUS 100 dynamics (Prestero 2001), batched and JIT-compiled.

State of one vehicle, SI units, NED earth frame, body x forward / y starboard / z down, origin at
the centre of buoyancy::

    [u, v, w, p, q, r, x, y, z, phi, theta, psi]

followed internally by the three actuator states ``[n (rpm), delta_r, delta_s]`` (equal to the
command when the actuators have no lag). With an ocean current the velocity part is the
velocity *through the water* nu_r = nu - nu_c (``docs/remus100-model.md`` section 4.7): the
whole force model is evaluated with nu_r unchanged and only the position kinematics add the
current, x_dot = R(Theta) v_r + V_c.

The equations are written as the reference writes them:

- :func:`rigid_body_forces` -- the rigid-body Coriolis/centripetal terms of eq. 3.8 moved to the
  right-hand side (general CG offset r_G), i.e. -C_RB(nu) nu;
- :func:`hydrodynamic_forces` -- Appendix B's quadratic damping, body lift and added-mass cross
  terms (section 4.3 without the rigid-body and control parts);
- :func:`restoring_forces` -- gravity and buoyancy, general form of section 4.4;
- :func:`control_forces` -- fins (Yuudr u^2 delta_r, ...) and propeller thrust and torque;
- :func:`kinematics` -- zyx Euler-angle kinematics (section 4.5);
- nu_dot = M^-1 (sum of the above) with the constant mass matrix of eq. 6.8.

:func:`integrate` advances a batch of vehicles by one control period with fixed-step RK4 and a
zero-order hold on the commands. It is the one integrator of the project: the single env is
the batch of one.
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np

from . import state as st  # named state indices (the force code below uses X, Y, Z, K, M, N for forces)
from .params import Remus100Params, thruster_coefficients

#: LLVM fast-math flags for the kernels: reassociation and contraction (FMA), but no
#: "no-NaN/no-inf" assumptions, so a blown-up state still propagates as inf/NaN and is caught.
_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}

N_STATE = 12
N_ACT = 3

# Coefficients the JIT kernels read, as fields of a numpy record (attribute access in numba
# reads like the equations: c.Xuu * u * abs(u)).
_DERIVED = ("m", "kX", "kK", "X0", "K0")
_FLOAT_FIELDS = tuple(
    f.name for f in dataclasses.fields(Remus100Params) if f.type in ("float", float)
)
COEF_DTYPE = np.dtype([(name, np.float64) for name in _FLOAT_FIELDS + _DERIVED])


def coefficient_record(params: Remus100Params) -> np.ndarray:
    """Pack ``params`` into a one-element structured array of :data:`COEF_DTYPE`."""
    rec = np.zeros(1, dtype=COEF_DTYPE)
    for name in _FLOAT_FIELDS:
        rec[name] = getattr(params, name)
    rec["m"] = params.m
    rec["kX"], rec["kK"], rec["X0"], rec["K0"] = thruster_coefficients(params)
    return rec


def pack_params(params_list: "list[Remus100Params]") -> tuple[np.ndarray, np.ndarray]:
    """Coefficient records ``(k,)`` and inverse mass matrices ``(k, 6, 6)`` for k parameter sets."""
    coef = np.concatenate([coefficient_record(p) for p in params_list])
    Minv = np.stack([np.linalg.inv(p.mass_matrix()) for p in params_list])
    return coef, Minv


# ----------------------------------------------------------------------------- sin and cos
# One argument reduction for both, instead of two libm calls: the trigonometric functions are
# half the cost of a derivative evaluation. Cody-Waite reduction by pi/2 (fdlibm's split of
# pi/2) and the Cephes minimax polynomials on [-pi/4, pi/4]: ~1 ulp for |x| < 2 pi. Inside the
# fast-math kernels numba compiles it with the caller's flags (numba#7168) and LLVM may merge
# the two-part reduction, so the documented bound is |error| <= 2.3e-16 + 5e-17 |x| (5e-14 at
# |x| = 1000 rad: immaterial for the physics; tested against numpy).
_PIO2_1 = 1.57079632673412561417e00
_PIO2_1T = 6.07710050650619224932e-11
_TWO_OVER_PI = 6.36619772367581382433e-01


@numba.njit(cache=True)
def sincos(x):
    """(sin x, cos x) with one shared range reduction."""
    k = round(x * _TWO_OVER_PI)
    r = (x - k * _PIO2_1) - k * _PIO2_1T
    z = r * r
    s = r + r * z * (-1.66666666666666307295e-1 + z * (8.33333333332211858878e-3 + z * (
        -1.98412698295895385996e-4 + z * (2.75573136213857245213e-6 + z * (
            -2.50507477628578072866e-8 + z * 1.58962301576546568060e-10)))))
    c = 1.0 - 0.5 * z + z * z * (4.16666666666665929218e-2 + z * (-1.38888888888730564116e-3 + z * (
        2.48015872888517045348e-5 + z * (-2.75573141792967388112e-7 + z * (
            2.08757008419747316778e-9 + z * -1.13585365213876817300e-11)))))
    quadrant = int(k) & 3
    if quadrant == 0:
        return s, c
    if quadrant == 1:
        return c, -s
    if quadrant == 2:
        return -s, -c
    return -c, s


# ----------------------------------------------------------------------------- force terms
@numba.njit(cache=True, inline="always", fastmath=_FASTMATH, error_model="numpy")
def rigid_body_forces(u, v, w, p, q, r, c):
    """-C_RB(nu) nu: the rigid-body terms of eq. 3.8 not in the mass matrix (general r_G)."""
    m, xG, yG, zG = c.m, c.x_G, c.y_G, c.z_G
    X = m * (v * r - w * q + xG * (q * q + r * r) - yG * p * q - zG * p * r)
    Y = m * (w * p - u * r + yG * (r * r + p * p) - zG * q * r - xG * q * p)
    Z = m * (u * q - v * p + zG * (p * p + q * q) - xG * r * p - yG * r * q)
    K = -(c.Izz - c.Iyy) * q * r - m * (yG * (v * p - u * q) - zG * (u * r - w * p))
    M = -(c.Ixx - c.Izz) * r * p - m * (zG * (w * q - v * r) - xG * (v * p - u * q))
    N = -(c.Iyy - c.Ixx) * p * q - m * (xG * (u * r - w * p) - yG * (w * q - v * r))
    return X, Y, Z, K, M, N


@numba.njit(cache=True, inline="always", fastmath=_FASTMATH, error_model="numpy")
def hydrodynamic_forces(u, v, w, p, q, r, c):
    """Appendix B damping, lift and added-mass cross terms (section 4.3, Prestero eq. 6.7)."""
    X = c.Xuu * u * abs(u) + c.Xwq * w * q + c.Xqq * q * q + c.Xvr * v * r + c.Xrr * r * r
    Y = (c.Yvv * v * abs(v) + c.Yrr * r * abs(r) + c.Yuv * u * v
         + c.Ywp * w * p + c.Yur * u * r + c.Ypq * p * q)
    Z = (c.Zww * w * abs(w) + c.Zqq * q * abs(q) + c.Zuw * u * w
         + c.Zuq * u * q + c.Zvp * v * p + c.Zrp * r * p)
    K = c.Kpp * p * abs(p)
    M = (c.Mww * w * abs(w) + c.Mqq * q * abs(q) + c.Mrp * r * p
         + c.Muq * u * q + c.Muw * u * w + c.Mvp * v * p)
    N = (c.Nvv * v * abs(v) + c.Nrr * r * abs(r) + c.Nuv * u * v
         + c.Npq * p * q + c.Nwp * w * p + c.Nur * u * r)
    return X, Y, Z, K, M, N


@numba.njit(cache=True, inline="always", fastmath=_FASTMATH, error_model="numpy")
def restoring_forces(sphi, cphi, sth, cth, c):
    """Gravity at r_G and buoyancy at r_B on the right-hand side (section 4.4)."""
    WmB = c.W - c.B
    yW = c.y_G * c.W - c.y_B * c.B
    zW = c.z_G * c.W - c.z_B * c.B
    xW = c.x_G * c.W - c.x_B * c.B
    X = -WmB * sth
    Y = WmB * cth * sphi
    Z = WmB * cth * cphi
    K = yW * cth * cphi - zW * cth * sphi
    M = -zW * sth - xW * cth * cphi
    N = xW * cth * sphi + yW * sth
    return X, Y, Z, K, M, N


@numba.njit(cache=True, inline="always", fastmath=_FASTMATH, error_model="numpy")
def control_forces(u, n, delta_r, delta_s, c):
    """Fin lift (Yuudr u^2 delta_r, ...) and propeller thrust/torque (X_prop, K_prop)."""
    uu = u * u
    nn = n * abs(n)
    X = c.kX * nn + c.X0
    K = c.kK * nn + c.K0
    Y = c.Yuudr * uu * delta_r
    N = c.Nuudr * uu * delta_r
    Z = c.Zuuds * uu * delta_s
    M = c.Muuds * uu * delta_s
    return X, Y, Z, K, M, N


@numba.njit(cache=True, inline="always", fastmath=_FASTMATH, error_model="numpy")
def kinematics(u, v, w, p, q, r, sphi, cphi, sth, cth, spsi, cpsi):
    """eta_dot for zyx Euler angles: [x_dot, y_dot, z_dot] = R(Theta) [u, v, w] (section 4.5)."""
    xd = cpsi * cth * u + (-spsi * cphi + cpsi * sth * sphi) * v + (spsi * sphi + cpsi * cphi * sth) * w
    yd = spsi * cth * u + (cpsi * cphi + sphi * sth * spsi) * v + (-cpsi * sphi + sth * spsi * cphi) * w
    zd = -sth * u + cth * sphi * v + cth * cphi * w
    phid = p + (sphi * q + cphi * r) * sth / cth
    thd = cphi * q - sphi * r
    psid = (sphi * q + cphi * r) / cth
    return xd, yd, zd, phid, thd, psid


@numba.njit(cache=True, inline="always", fastmath=_FASTMATH, error_model="numpy")
def derivative(s, cmd, c, Minv, Vc, T, out):
    """Time derivative of one vehicle's 15-vector ``s`` (12 states + 3 actuators) into ``out``.

    :param s: state [u v w p q r x y z phi theta psi n delta_r delta_s]
    :param cmd: saturated command [n, delta_r, delta_s] held over the step
    :param c: coefficient record (see :func:`coefficient_record`)
    :param Minv: inverse mass matrix (6, 6)
    :param Vc: constant ocean current in NED (3,)
    :param T: actuator time constants (3,); 0 means instantaneous (actuator = command)
    """
    u, v, w, p, q, r = s[st.U], s[st.V], s[st.W], s[st.P], s[st.Q], s[st.R]
    sphi, cphi = sincos(s[st.PHI])
    sth, cth = sincos(s[st.THETA])
    spsi, cpsi = sincos(s[st.PSI])
    # actuators: first-order lag towards the command, or the command itself
    n = s[12] if T[0] > 0.0 else cmd[0]
    dr = s[13] if T[1] > 0.0 else cmd[1]
    ds = s[14] if T[2] > 0.0 else cmd[2]

    F1 = rigid_body_forces(u, v, w, p, q, r, c)
    F2 = hydrodynamic_forces(u, v, w, p, q, r, c)
    F3 = restoring_forces(sphi, cphi, sth, cth, c)
    F4 = control_forces(u, n, dr, ds, c)
    F = (F1[0] + F2[0] + F3[0] + F4[0], F1[1] + F2[1] + F3[1] + F4[1],
         F1[2] + F2[2] + F3[2] + F4[2], F1[3] + F2[3] + F3[3] + F4[3],
         F1[4] + F2[4] + F3[4] + F4[4], F1[5] + F2[5] + F3[5] + F4[5])
    for i in range(6):  # nu_dot = M^-1 F
        acc = 0.0
        for j in range(6):
            acc += Minv[i, j] * F[j]
        out[i] = acc
    eta_dot = kinematics(u, v, w, p, q, r, sphi, cphi, sth, cth, spsi, cpsi)
    out[st.X] = eta_dot[0] + Vc[0]  # eta_dot = J(eta) nu_r + [V_c, 0] (current on the position only)
    out[st.Y] = eta_dot[1] + Vc[1]
    out[st.Z] = eta_dot[2] + Vc[2]
    out[st.PHI] = eta_dot[3]
    out[st.THETA] = eta_dot[4]
    out[st.PSI] = eta_dot[5]
    for k in range(3):
        out[12 + k] = (cmd[k] - s[12 + k]) / T[k] if T[k] > 0.0 else 0.0


@numba.njit(cache=True, inline="always", fastmath=_FASTMATH, error_model="numpy")
def rk4_vehicle(i, state, act, cmd, coef, Minv, pidx, Vc, T, h, n_sub, work):
    """RK4 with a zero-order hold: ``n_sub`` steps of ``h`` for vehicle ``i`` (in place)."""
    c = coef[pidx[i]]
    Mi = Minv[pidx[i]]
    s, k1, k2, k3, k4, tmp = work[i, 0], work[i, 1], work[i, 2], work[i, 3], work[i, 4], work[i, 5]
    s[:12] = state[i]
    s[12:] = act[i]
    ci = cmd[i]
    Vi = Vc[i]
    for _ in range(n_sub):
        derivative(s, ci, c, Mi, Vi, T, k1)
        for j in range(15):
            tmp[j] = s[j] + 0.5 * h * k1[j]
        derivative(tmp, ci, c, Mi, Vi, T, k2)
        for j in range(15):
            tmp[j] = s[j] + 0.5 * h * k2[j]
        derivative(tmp, ci, c, Mi, Vi, T, k3)
        for j in range(15):
            tmp[j] = s[j] + h * k3[j]
        derivative(tmp, ci, c, Mi, Vi, T, k4)
        for j in range(15):
            s[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    state[i] = s[:12]
    for k in range(3):
        act[i, k] = s[12 + k] if T[k] > 0.0 else ci[k]


@numba.njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def _integrate_serial(state, act, cmd, coef, Minv, pidx, Vc, T, h, n_sub, work):
    for i in range(state.shape[0]):
        rk4_vehicle(i, state, act, cmd, coef, Minv, pidx, Vc, T, h, n_sub, work)


@numba.njit(cache=True, fastmath=_FASTMATH, error_model="numpy", parallel=True)
def _integrate_parallel(state, act, cmd, coef, Minv, pidx, Vc, T, h, n_sub, work):
    for i in numba.prange(state.shape[0]):
        rk4_vehicle(i, state, act, cmd, coef, Minv, pidx, Vc, T, h, n_sub, work)


#: batch size from which the multi-threaded kernel is used
PARALLEL_THRESHOLD = 256
#: rows of 15 of a vehicle's scratch buffer: the RK4 stages (6) and the state before the step (1)
WORK_ROWS = 7


def integrate(state, act, cmd, coef, Minv, pidx, Vc, T, dt: float, integration_step: float,
              work: "np.ndarray | None" = None) -> None:
    """Advance every vehicle by ``dt`` seconds in place (RK4, ZOH commands).

    :param state: (n, 12) float64, modified in place
    :param act: (n, 3) float64 actuator states, modified in place
    :param cmd: (n, 3) float64 saturated commands held over the period
    :param coef: coefficient records (k,), see :func:`pack_params`
    :param Minv: (k, 6, 6) inverse mass matrices
    :param pidx: (n,) int64 index of each vehicle's parameter set
    :param Vc: (n, 3) ocean current in NED [m/s]
    :param T: (3,) actuator time constants [s], 0 = instantaneous
    :param dt: control period [s]
    :param integration_step: largest internal RK4 step [s]
    :param work: optional scratch buffer (n, :data:`WORK_ROWS`, 15) reused between calls
    """
    if work is None or work.shape[0] != state.shape[0]:
        work = np.empty((state.shape[0], WORK_ROWS, 15))
    n_sub = substeps(dt, integration_step)
    kernel = _integrate_parallel if state.shape[0] >= PARALLEL_THRESHOLD else _integrate_serial
    kernel(state, act, cmd, coef, Minv, pidx, Vc, T, dt / n_sub, n_sub, work)


def substeps(dt: float, integration_step: float) -> int:
    """The number of RK4 sub-steps of one period ``dt``: the fewest of at most ``integration_step``."""
    return max(1, int(math.ceil(dt / integration_step - 1e-9)))


# ---------------------------------------------------------------------- Python-level helpers
def state_derivative(
    state: np.ndarray,
    command: np.ndarray,
    params: Remus100Params,
    current: "np.ndarray | None" = None,
) -> np.ndarray:
    """d/dt of the 12-state for instantaneous actuators (for tests and ``solve_ivp``).

    :param state: (12,) state; :param command: (3,) [rpm, delta_r, delta_s] (not clipped here)
    :param params: parameters; :param current: NED current (3,) or None
    """
    coef, Minv = pack_params([params])
    s = np.zeros(15)
    s[:12] = state
    out = np.empty(15)
    Vc = np.zeros(3) if current is None else np.asarray(current, dtype=float)
    derivative(s, np.asarray(command, dtype=float), coef[0], Minv[0], Vc, np.zeros(3), out)
    return out[:12]


@numba.njit(cache=True)
def _force_terms(nu, eta, cmd, c):
    out = np.empty((4, 6))
    sphi, cphi = math.sin(eta[3]), math.cos(eta[3])
    sth, cth = math.sin(eta[4]), math.cos(eta[4])
    terms = (
        rigid_body_forces(nu[0], nu[1], nu[2], nu[3], nu[4], nu[5], c),
        hydrodynamic_forces(nu[0], nu[1], nu[2], nu[3], nu[4], nu[5], c),
        restoring_forces(sphi, cphi, sth, cth, c),
        control_forces(nu[0], cmd[0], cmd[1], cmd[2], c),
    )
    for k in range(4):
        for i in range(6):
            out[k, i] = terms[k][i]
    return out


def force_terms(nu, eta, command, params: Remus100Params) -> dict[str, np.ndarray]:
    """The four parts of the force sum [X, Y, Z, K, M, N] for one state (for tests and study).

    :returns: dict with keys ``"rigid_body"``, ``"hydrodynamic"``, ``"restoring"``, ``"control"``.
    """
    coef, _ = pack_params([params])
    out = _force_terms(np.asarray(nu, float), np.asarray(eta, float),
                       np.asarray(command, float), coef[0])
    return dict(zip(("rigid_body", "hydrodynamic", "restoring", "control"), out))
