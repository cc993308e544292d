"""Physics tests of the REMUS 100 model (remus_env.params, remus_env.dynamics).

Every expected value is derived here from the equations of ``docs/remus100-model.md``
(sections cited per test) or from Fossen's textbook constructions, independently of the code
under test: the Coriolis matrices come from Fossen's ``m2c`` construction applied to mass
matrices built in this file, the rotation matrix from a product of elementary rotations, and the
restoring forces from r x f.

State order: [u v w p q r x y z phi theta psi]; command: [rpm, delta_r, delta_s].
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from remus_env import dynamics  # noqa: E402
from remus_env.dynamics import (  # noqa: E402
    force_terms,
    integrate,
    pack_params,
    sincos,
    state_derivative,
)
from remus_env.params import (  # noqa: E402
    PARAMETER_SETS,
    Remus100Params,
    added_mass_matrix,
    provenance,
    resolve_params,
)
from remus_env.state import (  # noqa: E402
    ATTITUDE,
    PHI,
    POSITION,
    PSI,
    THETA,
    VELOCITIES,
    P,
    Q,
    R,
    U,
    V,
    W,
    X,
    Y,
    Z,
)

# --------------------------------------------------------------------------- constants
P_DEFAULT = Remus100Params()
U_CRUISE = math.sqrt(3.86 / 1.62)  # sqrt(Xprop / -Xuu) = 1.5436 m/s (section 11)
CRUISE_RPM = 1500.0
DEG = math.pi / 180.0
ODD = [V, P, R, Y, PHI, PSI]  # change sign under the port/starboard mirror
EVEN = [U, W, Q, X, Z, THETA]

#: Appendix B and Table 2.3, transcribed from reference sections 2 and 3.
APPENDIX_B: dict[str, float] = {
    "W": 299.0, "B": 306.0, "g": 9.81, "rho": 1030.0,
    "x_G": 0.0, "y_G": 0.0, "z_G": 0.0196, "x_B": 0.0, "y_B": 0.0, "z_B": 0.0,
    "Ixx": 0.177, "Iyy": 3.45, "Izz": 3.45,
    "Xuu": -1.62, "Xudot": -0.930, "Xwq": -35.5, "Xqq": -1.93, "Xvr": 35.5, "Xrr": -1.93,
    "Xprop": 3.86,
    "Yvv": -1310.0, "Yrr": 0.632, "Yuv": -28.6, "Yvdot": -35.5, "Yrdot": 1.93, "Yur": 5.22,
    "Ywp": 35.5, "Ypq": 1.93, "Yuudr": 9.64,
    "Zww": -131.0, "Zqq": -0.632, "Zuw": -28.6, "Zwdot": -35.5, "Zqdot": -1.93, "Zuq": -5.22,
    "Zvp": -35.5, "Zrp": 1.93, "Zuuds": -9.64,
    "Kpp": -0.130, "Kpdot": -0.0704, "Kprop": -0.543,
    "Mww": 3.18, "Mqq": -188.0, "Muw": 24.0, "Mwdot": -1.93, "Mqdot": -4.88, "Muq": -2.00,
    "Mvp": -1.93, "Mrp": 4.86, "Muuds": -6.15,
    "Nvv": -3.18, "Nrr": -94.0, "Nuv": -24.0, "Nvdot": 1.93, "Nrdot": -4.88, "Nur": -2.00,
    "Nwp": -1.93, "Npq": -4.86, "Nuudr": -6.15,
}


# --------------------------------------------------------------------------- helpers
def S(a: Sequence[float]) -> np.ndarray:
    """Cross-product matrix: S(a) b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def m2c(M: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Fossen's C(nu) from a 6x6 mass matrix (Fossen 2011 eq. 3.57 / MSS ``m2c``)."""
    M = 0.5 * (M + M.T)
    M11, M12, M22 = M[:3, :3], M[:3, 3:], M[3:, 3:]
    M21 = M12.T
    nu1, nu2 = nu[:3], nu[3:]
    d1 = M11 @ nu1 + M12 @ nu2
    d2 = M21 @ nu1 + M22 @ nu2
    C = np.zeros((6, 6))
    C[:3, 3:] = -S(d1)
    C[3:, :3] = -S(d1)
    C[3:, 3:] = -S(d2)
    return C


def my_rigid_body_mass(p: Remus100Params) -> np.ndarray:
    """M_RB about the CB with CG offset r_G (reference section 4.1)."""
    m = p.W / p.g
    rG = np.array([p.x_G, p.y_G, p.z_G])
    M = np.zeros((6, 6))
    M[:3, :3] = m * np.eye(3)
    M[:3, 3:] = -m * S(rG)
    M[3:, :3] = m * S(rG)
    M[3:, 3:] = np.diag([p.Ixx, p.Iyy, p.Izz])
    return M


def my_added_mass(p: Remus100Params) -> np.ndarray:
    """M_A from the coefficients (reference section 12.3)."""
    M = np.diag([-p.Xudot, -p.Yvdot, -p.Zwdot, -p.Kpdot, -p.Mqdot, -p.Nrdot])
    M[1, 5], M[5, 1] = -p.Yrdot, -p.Nvdot
    M[2, 4], M[4, 2] = -p.Zqdot, -p.Mwdot
    return M


def rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """Body-to-NED rotation R = Rz(psi) Ry(theta) Rx(phi) (zyx Euler angles)."""
    c, s = math.cos, math.sin
    Rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    Ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    Rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def kirchhoff_cross_terms(p: Remus100Params, nu: np.ndarray) -> np.ndarray:
    """The added-mass cross terms of reference section 3.8 written out, [X Y Z K M N]."""
    u, v, w, pp, q, r = nu
    Xu, Yv, Zw, Kp, Mq, Nr = p.Xudot, p.Yvdot, p.Zwdot, p.Kpdot, p.Mqdot, p.Nrdot
    Yr, Zq = p.Yrdot, p.Zqdot
    X = Zw * w * q + Zq * q * q - Yv * v * r - Yr * r * r
    Y = Xu * u * r - Zw * w * pp - Zq * pp * q
    Z = -Xu * u * q + Yv * v * pp + Yr * r * pp
    K = 0.0  # Table C.7: no K cross terms
    M = -(Zw - Xu) * u * w - Zq * u * q - Yr * v * pp + (Kp - Nr) * r * pp
    N = -(Xu - Yv) * u * v + Yr * u * r + Zq * w * pp - (Kp - Mq) * pp * q
    return np.array([X, Y, Z, K, M, N])


def ideal_fluid(p: Remus100Params) -> Remus100Params:
    """Drag, lift, fins, Kpp and propeller removed; cross terms from the Kirchhoff relations
    (section 3.8) computed from the added masses (section 12.6)."""
    zero = dict.fromkeys(
        ["Xuu", "Yvv", "Yrr", "Yuv", "Zww", "Zqq", "Zuw", "Kpp", "Mww", "Mqq", "Nvv", "Nrr",
         "Yuudr", "Zuuds", "Muuds", "Nuudr", "Xprop", "Kprop"], 0.0)
    Xu, Yv, Zw, Kp, Mq, Nr = p.Xudot, p.Yvdot, p.Zwdot, p.Kpdot, p.Mqdot, p.Nrdot
    Yr, Zq = p.Yrdot, p.Zqdot
    cross = dict(
        Xwq=Zw, Xqq=Zq, Xvr=-Yv, Xrr=-Yr,
        Yur=Xu, Ywp=-Zw, Ypq=-Zq,
        Zuq=-Xu, Zvp=Yv, Zrp=Yr,
        Muw=-(Zw - Xu), Muq=-Zq, Mvp=-Yr, Mrp=Kp - Nr,
        Nuv=-(Xu - Yv), Nur=Yr, Nwp=Zq, Npq=-(Kp - Mq),
    )
    return p.replace(**zero, **cross)


def cruise_state(u: float = U_CRUISE, depth: float = 10.0) -> np.ndarray:
    """Straight and level at depth with surge speed u."""
    x = np.zeros(12)
    x[U], x[Z] = u, depth
    return x


def simulate(
    params: Remus100Params,
    x0: Sequence[float],
    command_fn: Callable[[int], Sequence[float]],
    seconds: float,
    dt: float = 0.1,
    h: float = 0.02,
    T: Sequence[float] = (0.0, 0.0, 0.0),
    current: Sequence[float] = (0.0, 0.0, 0.0),
    act0: Sequence[float] = (0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Run one vehicle with ``integrate``; ``command_fn(k)`` is the command held over period k.

    :returns: (states (n+1, 12), actuator states (n+1, 3)), sampled every ``dt``.
    """
    coef, Minv = pack_params([params])
    s = np.array(x0, dtype=float).reshape(1, 12).copy()
    act = np.array(act0, dtype=float).reshape(1, 3).copy()
    Vc = np.array(current, dtype=float).reshape(1, 3)
    Tv = np.array(T, dtype=float)
    pidx = np.zeros(1, dtype=np.int64)
    n = int(round(seconds / dt))
    xs, acts = [s[0].copy()], [act[0].copy()]
    for k in range(n):
        cmd = np.array(command_fn(k), dtype=float).reshape(1, 3)
        integrate(s, act, cmd, coef, Minv, pidx, Vc, Tv, dt, h)
        xs.append(s[0].copy())
        acts.append(act[0].copy())
    return np.array(xs), np.array(acts)


def const(cmd: Sequence[float]) -> Callable[[int], Sequence[float]]:
    """Constant command."""
    return lambda k: cmd


def printed(value: float, text: str) -> bool:
    """True when ``value`` rounds to the printed number ``text`` (half a unit of its last digit)."""
    digits = len(text.split(".")[1]) if "." in text else 0
    return abs(value - float(text)) <= 0.5 * 10.0 ** (-digits) + 1e-12


def random_nu(rng: np.random.Generator) -> np.ndarray:
    """A random body-velocity vector of moderate size."""
    return rng.uniform(-1, 1, 6) * np.array([2.0, 0.5, 0.5, 1.0, 0.5, 0.5])


# --------------------------------------------------------------------------- 1 mass matrix
def test_mass_matrix_matches_section_4_2() -> None:
    """Section 4.2 / 12.1: M entry by entry, symmetric, positive definite; the inverse the
    kernels use belongs to the same matrix."""
    p = P_DEFAULT
    _, Minv = pack_params([p])
    for M in (p.mass_matrix(), np.linalg.inv(Minv[0])):
        for i, text in enumerate(["31.41", "65.98", "65.98", "0.2474", "8.33", "8.33"]):
            assert printed(M[i, i], text), (i, M[i, i], text)
        assert printed(M[0, 4], "0.5974") and printed(M[4, 0], "0.5974")
        assert printed(-M[1, 3], "0.5974") and printed(-M[3, 1], "0.5974")
        assert printed(M[1, 5], "-1.93") and printed(M[5, 1], "-1.93")
        assert printed(M[2, 4], "1.93") and printed(M[4, 2], "1.93")
        expected_nonzero = {(i, i) for i in range(6)} | {
            (0, 4), (4, 0), (1, 3), (3, 1), (1, 5), (5, 1), (2, 4), (4, 2)}
        for i in range(6):
            for j in range(6):
                if (i, j) not in expected_nonzero:
                    assert abs(M[i, j]) < 1e-12, (i, j, M[i, j])
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(0.5 * (M + M.T)) > 0)
    # exact formula of eq. 6.8 from the coefficients
    m, zG = p.W / p.g, p.z_G
    E = np.array([
        [m - p.Xudot, 0, 0, 0, m * zG, 0],
        [0, m - p.Yvdot, 0, -m * zG, 0, -p.Yrdot],
        [0, 0, m - p.Zwdot, 0, -p.Zqdot, 0],
        [0, -m * zG, 0, p.Ixx - p.Kpdot, 0, 0],
        [m * zG, 0, -p.Mwdot, 0, p.Iyy - p.Mqdot, 0],
        [0, -p.Nvdot, 0, 0, 0, p.Izz - p.Nrdot],
    ])
    np.testing.assert_allclose(p.mass_matrix(), E, rtol=1e-15, atol=1e-15)
    assert printed(p.m, "30.48")


# --------------------------------------------------------------------------- 2 rigid body
@pytest.mark.parametrize("offset", [False, True], ids=["appendixB", "random_rG"])
def test_rigid_body_terms_equal_minus_C_RB_nu(offset: bool) -> None:
    """Section 4.1 / 12.2: force_terms()['rigid_body'] == -C_RB(nu) nu, C_RB = m2c(M_RB)."""
    rng = np.random.default_rng(11 if offset else 12)
    p = P_DEFAULT
    if offset:
        p = p.replace(x_G=0.031, y_G=-0.017, z_G=0.044, Ixx=0.31, Iyy=2.7, Izz=3.9)
    MRB = my_rigid_body_mass(p)
    for _ in range(25):
        nu = random_nu(rng)
        eta = rng.uniform(-0.5, 0.5, 6)
        got = force_terms(nu, eta, [0.0, 0.0, 0.0], p)["rigid_body"]
        want = -m2c(MRB, nu) @ nu
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


# --------------------------------------------------------------------------- 3 added mass
def test_minus_C_A_nu_gives_section_3_8_cross_terms() -> None:
    """Section 3.8 / 12.3: -C_A(nu) nu with M_A from the added masses is the Kirchhoff set."""
    rng = np.random.default_rng(3)
    p = P_DEFAULT
    MA = my_added_mass(p)
    np.testing.assert_array_equal(MA, added_mass_matrix(p))
    for _ in range(25):
        nu = random_nu(rng)
        want = kirchhoff_cross_terms(p, nu)
        got = -m2c(MA, nu) @ nu
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_printed_cross_terms_follow_kirchhoff_relations() -> None:
    """Sections 3.1-3.8: printed Appendix B cross terms equal the section 3.8 relations to
    printed precision, except the documented Mrp/Npq 1 % discrepancy and Muw_a/Nuv_a rounding."""
    p = P_DEFAULT
    Xu, Yv, Zw, Kp, Mq, Nr = p.Xudot, p.Yvdot, p.Zwdot, p.Kpdot, p.Mqdot, p.Nrdot
    Yr, Zq, Mw, Nv = p.Yrdot, p.Zqdot, p.Mwdot, p.Nvdot
    # symmetry of the added masses used in section 4.2
    assert Yr == Nv and Zq == Mw
    relations = {  # name: (printed value as text, relation value)
        "Xwq": ("-35.5", Zw), "Xqq": ("-1.93", Zq), "Xvr": ("35.5", -Yv), "Xrr": ("-1.93", -Yr),
        "Ywp": ("35.5", -Zw), "Ypq": ("1.93", -Zq),
        "Zvp": ("-35.5", Yv), "Zrp": ("1.93", Yr),
        "Mvp": ("-1.93", -Yr), "Nwp": ("-1.93", Zq),
    }
    for name, (text, rel) in relations.items():
        assert getattr(p, name) == float(text), name
        assert printed(rel, text), (name, rel, text)
    # added-mass parts of section 3.7
    assert printed(Xu, "-0.93")  # Yur_a = Xudot
    assert printed(-Xu, "0.93")  # Zuq_a = -Xudot
    assert printed(-Zq, "1.93")  # Muq_a
    assert printed(Yr, "1.93")  # Nur_a
    # Muw_a, Nuv_a: 34.57 printed 34.6 (three significant figures)
    assert printed(-(Zw - Xu), "34.6") and printed(-(Xu - Yv), "-34.6")
    assert abs(-(Zw - Xu) - 34.57) < 1e-9 and abs(-(Xu - Yv) + 34.57) < 1e-9
    # printed totals = a + l + f breakdown of section 3.7
    assert printed(-0.93 + 6.15, "5.22") and p.Yur == 5.22
    assert printed(0.93 - 6.15, "-5.22") and p.Zuq == -5.22
    assert printed(1.93 - 3.93, "-2.00") and p.Muq == -2.00 and p.Nur == -2.00
    assert printed(34.6 - 4.47 - 6.15, "24.0") and p.Muw == 24.0
    assert printed(-34.6 + 4.47 + 6.15, "-24.0") and p.Nuv == -24.0
    # the documented discrepancy: Kirchhoff gives +-4.81, Appendix B prints +-4.86 (~1 %)
    mrp_k, npq_k = Kp - Nr, -(Kp - Mq)
    assert printed(mrp_k, "4.81") and printed(npq_k, "-4.81")
    assert p.Mrp == 4.86 and p.Npq == -4.86
    assert 0.009 < (p.Mrp - mrp_k) / mrp_k < 0.012
    assert 0.009 < (p.Npq - npq_k) / npq_k < 0.012


def test_ideal_fluid_hydrodynamics_equal_minus_C_A_nu() -> None:
    """Section 12.3 / 12.6: with drag, lift, fins, Kpp and propeller removed and Kirchhoff
    cross terms, hydrodynamic forces == -C_A(nu) nu."""
    rng = np.random.default_rng(4)
    p = ideal_fluid(P_DEFAULT)
    MA = my_added_mass(p)
    for _ in range(25):
        nu = random_nu(rng)
        got = force_terms(nu, np.zeros(6), [0.0, 0.0, 0.0], p)["hydrodynamic"]
        want = -m2c(MA, nu) @ nu
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


# --------------------------------------------------------------------------- 4 hydrostatics
def test_hydrostatics_at_rest() -> None:
    """Section 12.4: at nu = 0, rpm 0, Kprop = 0 the total force is the restoring force
    K = -z_G W cos(theta) sin(phi), M = -z_G W sin(theta), Z = (W-B) cos(theta) cos(phi),
    X = -(W-B) sin(theta), Y = (W-B) cos(theta) sin(phi), N = 0; nose-up gives M < 0."""
    rng = np.random.default_rng(5)
    p = P_DEFAULT.replace(Kprop=0.0)
    W, B, zG = p.W, p.B, p.z_G
    for _ in range(20):
        phi, theta, psi = rng.uniform(-1.2, 1.2, 3)
        eta = np.array([1.0, 2.0, 10.0, phi, theta, psi])
        terms = force_terms(np.zeros(6), eta, [0.0, 0.0, 0.0], p)
        total = sum(terms.values())
        ct, st, cf, sf = math.cos(theta), math.sin(theta), math.cos(phi), math.sin(phi)
        want = np.array([-(W - B) * st, (W - B) * ct * sf, (W - B) * ct * cf,
                         -zG * W * ct * sf, -zG * W * st, 0.0])
        np.testing.assert_allclose(total, want, rtol=1e-12, atol=1e-12)
        for key in ("rigid_body", "hydrodynamic", "control"):
            assert np.all(terms[key] == 0.0), key
    nose_up = force_terms(np.zeros(6), [0, 0, 10, 0, 0.2, 0], [0, 0, 0], p)["restoring"]
    assert nose_up[4] < 0
    heel_stbd = force_terms(np.zeros(6), [0, 0, 10, 0.2, 0, 0], [0, 0, 0], p)["restoring"]
    assert heel_stbd[3] < 0
    assert force_terms(np.zeros(6), np.zeros(6), [0, 0, 0], p)["restoring"][2] == W - B < 0


def test_general_restoring_form_is_r_cross_f() -> None:
    """Section 4.4: with r_G and r_B non-zero, restoring = [f_G + f_B; r_G x f_G + r_B x f_B],
    f_G = R^T [0,0,W], f_B = -R^T [0,0,B]."""
    rng = np.random.default_rng(6)
    p = P_DEFAULT.replace(x_G=0.02, y_G=-0.013, z_G=0.03, x_B=-0.05, y_B=0.011, z_B=-0.007,
                          W=301.0, B=297.0)
    rG = np.array([p.x_G, p.y_G, p.z_G])
    rB = np.array([p.x_B, p.y_B, p.z_B])
    for _ in range(20):
        phi, theta, psi = rng.uniform(-1.2, 1.2, 3)
        Rt = rotation(phi, theta, psi).T
        fG = Rt @ np.array([0.0, 0.0, p.W])
        fB = -Rt @ np.array([0.0, 0.0, p.B])
        want = np.concatenate([fG + fB, np.cross(rG, fG) + np.cross(rB, fB)])
        got = force_terms(np.zeros(6), [0, 0, 5, phi, theta, psi], [0, 0, 0], p)["restoring"]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_state_derivative_assembly_and_kinematics() -> None:
    """Sections 4.3 and 4.5: nu_dot = M^-1 (sum of force terms), position rate = R v, and the
    zyx Euler-angle rates, at random states."""
    rng = np.random.default_rng(7)
    p = P_DEFAULT
    M = p.mass_matrix()
    for _ in range(20):
        nu = random_nu(rng)
        eta = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-1.0, 1.0, 3)])
        cmd = [rng.uniform(0, 2000), rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2)]
        xd = state_derivative(np.concatenate([nu, eta]), cmd, p)
        F = sum(force_terms(nu, eta, cmd, p).values())
        np.testing.assert_allclose(xd[VELOCITIES], np.linalg.solve(M, F), rtol=1e-10,
                                   atol=1e-12 * np.abs(F).max())
        phi, th, psi = eta[3:]
        np.testing.assert_allclose(xd[POSITION], rotation(phi, th, psi) @ nu[:3], rtol=1e-12,
                                   atol=1e-13)
        pp, q, r = nu[3:]
        att = [pp + math.sin(phi) * math.tan(th) * q + math.cos(phi) * math.tan(th) * r,
               math.cos(phi) * q - math.sin(phi) * r,
               (math.sin(phi) * q + math.cos(phi) * r) / math.cos(th)]
        np.testing.assert_allclose(xd[ATTITUDE], att, rtol=1e-12, atol=1e-13)


def test_state_derivative_does_not_clip_commands() -> None:
    """state_derivative is linear in the fin angle beyond max_fin (no clipping there)."""
    p = P_DEFAULT
    x = cruise_state()
    big = 3.0 * p.max_fin
    a0 = state_derivative(x, [CRUISE_RPM, 0.0, 0.0], p)
    a1 = state_derivative(x, [CRUISE_RPM, 0.1, 0.0], p)
    ab = state_derivative(x, [CRUISE_RPM, big, 0.0], p)
    np.testing.assert_allclose(ab - a0, (a1 - a0) * big / 0.1, rtol=1e-9, atol=1e-14)
    assert abs(ab[1] - a0[1]) > abs(a1[1] - a0[1])


# --------------------------------------------------------------------------- 5 ascent
def test_positive_buoyancy_makes_vehicle_rise() -> None:
    """Sections 2 and 4.4: B > W, zero commands, from rest at depth: w_dot < 0, the vehicle
    rises (z decreases) and w stays negative."""
    p = P_DEFAULT
    x0 = cruise_state(u=0.0, depth=10.0)
    xd = state_derivative(x0, [0.0, 0.0, 0.0], p)
    np.testing.assert_allclose(
        xd[VELOCITIES], np.linalg.solve(p.mass_matrix(), [0, 0, p.W - p.B, 0, 0, 0]), rtol=1e-12,
        atol=1e-15)
    assert xd[W] < 0
    xs, _ = simulate(p, x0, const([0.0, 0.0, 0.0]), 10.0)
    assert np.all(xs[1:, W] < 0), "w must stay negative (upward)"
    assert np.all(np.diff(xs[:, Z]) < 0), "z must decrease monotonically"
    assert xs[-1, Z] < 9.0


# --------------------------------------------------------------------------- 6 signs
def test_control_force_signs() -> None:
    """Section 1 / 12.7: +delta_r -> Y > 0, N < 0; +delta_s -> Z < 0, M < 0;
    +rpm -> X > 0, K < 0."""
    p = P_DEFAULT
    nu, eta = np.array([U_CRUISE, 0, 0, 0, 0, 0]), np.array([0, 0, 10, 0, 0, 0])
    c0 = force_terms(nu, eta, [0.0, 0.0, 0.0], p)["control"]
    assert np.all(c0 == 0.0)
    cr = force_terms(nu, eta, [0.0, 5 * DEG, 0.0], p)["control"]
    assert cr[1] > 0 and cr[5] < 0 and cr[0] == cr[2] == cr[3] == cr[4] == 0
    np.testing.assert_allclose(cr[[1, 5]], [9.64 * U_CRUISE**2 * 5 * DEG,
                                            -6.15 * U_CRUISE**2 * 5 * DEG], rtol=1e-12)
    cs = force_terms(nu, eta, [0.0, 0.0, 5 * DEG], p)["control"]
    assert cs[2] < 0 and cs[4] < 0 and cs[0] == cs[1] == cs[3] == cs[5] == 0
    cn = force_terms(nu, eta, [CRUISE_RPM, 0.0, 0.0], p)["control"]
    assert cn[0] > 0 and cn[3] < 0


def test_manoeuvre_signs_from_cruise() -> None:
    """Section 1 / 12.7 on short runs from cruise (u = 1.5436 m/s, 1500 rpm).

    With W = B and Kprop = 0 straight level flight is an exact equilibrium, so signs are
    absolute; with the default set (B > W, Kprop) they are taken relative to the zero-fin run.
    """
    pn = resolve_params("neutral").replace(Kprop=0.0)
    x0 = cruise_state()
    base, _ = simulate(pn, x0, const([CRUISE_RPM, 0, 0]), 3.0)
    np.testing.assert_allclose(base[:, VELOCITIES], np.tile(x0[VELOCITIES], (len(base), 1)), atol=1e-12)
    rud, _ = simulate(pn, x0, const([CRUISE_RPM, 5 * DEG, 0]), 3.0)
    assert np.all(rud[5:, R] < 0), "+delta_r: nose to port, r < 0"
    assert rud[-1, PSI] < 0 and rud[-1, Y] < 0
    stern, _ = simulate(pn, x0, const([CRUISE_RPM, 0, 5 * DEG]), 3.0)
    assert np.all(stern[5:, Q] < 0) and np.all(stern[5:, THETA] < 0), "+delta_s: nose down"
    assert stern[-1, Z] > x0[Z] + 0.05, "+delta_s: the vehicle dives"

    p = P_DEFAULT
    base, _ = simulate(p, x0, const([CRUISE_RPM, 0, 0]), 5.0)
    rud, _ = simulate(p, x0, const([CRUISE_RPM, 5 * DEG, 0]), 5.0)
    stern, _ = simulate(p, x0, const([CRUISE_RPM, 0, 5 * DEG]), 5.0)
    assert np.all(rud[5:, R] - base[5:, R] < 0)
    assert np.all(stern[5:, THETA] - base[5:, THETA] < 0)
    assert stern[-1, Z] - base[-1, Z] > 0.1


def test_propeller_heels_vehicle_to_port() -> None:
    """Section 1: +rpm gives X > 0 (u grows) and K < 0 (phi < 0, heel to port)."""
    xs, _ = simulate(P_DEFAULT, cruise_state(u=0.0), const([CRUISE_RPM, 0, 0]), 5.0)
    assert np.all(xs[1:, U] > 0)
    assert np.all(xs[1:, PHI] < 0)
    assert xs[1, P] < 0


# --------------------------------------------------------------------------- 7 thrusters
def test_thruster_laws() -> None:
    """Section 5: prestero_scaled (3.86 N, -0.543 N m at 1500 rpm, n|n|), ariza
    (3.873 N, -0.553 N m), prestero_constant; the kernels use the same law."""
    p = P_DEFAULT
    assert p.thruster_law == "prestero_scaled"
    assert p.thrust_torque(1500.0) == (3.86, -0.543)
    for n in (0.0, 300.0, 750.0, 1500.0, 2000.0, -1500.0, 3000.0):
        s = (n / 1500.0) * abs(n / 1500.0)
        X, K = p.thrust_torque(n)
        assert X == pytest.approx(3.86 * s, rel=1e-14, abs=1e-15)
        assert K == pytest.approx(-0.543 * s, rel=1e-14, abs=1e-15)
    assert p.thrust_torque(3000.0)[0] == pytest.approx(4 * 3.86, rel=1e-14)
    assert p.thrust_torque(-1500.0)[0] == pytest.approx(-3.86, rel=1e-14)

    pa = p.replace(thruster_law="ariza")
    X, K = pa.thrust_torque(1500.0)
    assert round(X, 3) == 3.873 and round(K, 3) == -0.553
    om = 2 * math.pi * 1000.0 / 60.0
    assert pa.thrust_torque(1000.0)[0] == pytest.approx(1.569759e-4 * om * om, rel=1e-14)

    pc = p.replace(thruster_law="prestero_constant")
    for n in (0.0, 500.0, 1500.0, 2000.0):
        assert pc.thrust_torque(n) == (3.86, -0.543)

    nu, eta = [U_CRUISE, 0, 0, 0, 0, 0], [0, 0, 10, 0, 0, 0]
    for params in (p, pa, pc):
        for n in (0.0, 800.0, 1500.0, 1900.0):
            c = force_terms(nu, eta, [n, 0, 0], params)["control"]
            np.testing.assert_allclose(c[[0, 3]], params.thrust_torque(n), rtol=1e-13, atol=1e-15)

    with pytest.raises(ValueError):
        p.replace(thruster_law="bogus")


# --------------------------------------------------------------------------- 8 mirror
def test_mirror_symmetry() -> None:
    """Section 12.5: with Kprop = 0 and a symmetric start, delta_r(t) and -delta_r(t) give
    mirrored runs: v p r y phi psi negated, u w q x z theta identical."""
    p = P_DEFAULT.replace(Kprop=0.0)
    x0 = cruise_state(u=1.2)
    x0[W], x0[Q], x0[THETA] = 0.05, 0.02, 0.05  # symmetric: only longitudinal states non-zero

    def cmd(k: int, sign: float = 1.0) -> list[float]:
        t = 0.1 * k
        dr = 8 * DEG * math.sin(0.5 * t) + (3 * DEG if t > 10 else 0.0)
        return [1200 + 300 * math.sin(0.3 * t), sign * dr, 4 * DEG * math.cos(0.2 * t)]

    a, _ = simulate(p, x0, cmd, 30.0)
    b, _ = simulate(p, x0, lambda k: cmd(k, -1.0), 30.0)
    assert np.abs(a[:, [V, R, Y]]).max() > 1e-2, "the manoeuvre must excite the lateral states"
    np.testing.assert_allclose(b[:, ODD], -a[:, ODD], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b[:, EVEN], a[:, EVEN], rtol=0, atol=1e-12)
    # Kprop != 0 breaks the symmetry by design (so the check above is not vacuous)
    c, _ = simulate(P_DEFAULT, x0, cmd, 10.0)
    d, _ = simulate(P_DEFAULT, x0, lambda k: cmd(k, -1.0), 10.0)
    assert np.abs(c[:, ODD] + d[:, ODD]).max() > 1e-3


# --------------------------------------------------------------------------- 9 energy
def test_energy_conservation_in_ideal_fluid() -> None:
    """Section 12.6: ideal fluid, W = B, no propeller or fins: E = 1/2 nu^T M nu + (B-W) z
    - z_G W cos(phi) cos(theta) is constant up to RK4 error, which shrinks with the step."""
    p = ideal_fluid(P_DEFAULT.replace(B=P_DEFAULT.W))
    M = my_rigid_body_mass(p) + my_added_mass(p)
    # moderate start: from u ~ 1 the undamped Munk moments make the vehicle tumble within
    # 20 s (|p| of several rad/s) and the h = 0.02 drift then grows to ~1e-6..1e-5
    x0 = cruise_state(u=0.6)
    x0[V:R + 1] = [0.05, -0.05, 0.02, 0.03, -0.03]

    def energy(x: np.ndarray) -> float:
        nu = x[VELOCITIES]
        return (0.5 * nu @ M @ nu + (p.B - p.W) * x[Z]
                - p.z_G * p.W * math.cos(x[PHI]) * math.cos(x[THETA]))

    kinetic0 = 0.5 * x0[VELOCITIES] @ M @ x0[VELOCITIES]
    drift = {}
    for h in (0.02, 0.01):
        xs, _ = simulate(p, x0, const([0.0, 0.0, 0.0]), 20.0, h=h)
        e = np.array([energy(x) for x in xs])
        drift[h] = np.abs(e - e[0]).max() / kinetic0
        assert np.abs(xs[:, [V, P, R]]).max() > 0.03  # the motion is not trivial
    assert drift[0.02] < 1e-6, drift
    assert drift[0.01] < drift[0.02] / 8, drift  # ~h^4 (RK4)
    # with the Appendix B damping the same start loses energy (sanity of the measure)
    pd = P_DEFAULT.replace(B=P_DEFAULT.W, Xprop=0.0, Kprop=0.0)
    xs, _ = simulate(pd, x0, const([0.0, 0.0, 0.0]), 5.0)
    assert energy(xs[-1]) < energy(xs[0]) - 0.1 * kinetic0


# --------------------------------------------------------------------------- 10 heading
def test_heading_invariance() -> None:
    """Sections 4.3 and 4.5: the dynamics do not depend on psi, x, y; two runs that differ only
    in initial heading and position have identical nu, phi, theta, z and rotated tracks."""
    p = P_DEFAULT

    def cmd(k: int) -> list[float]:
        t = 0.1 * k
        return [1500.0, 6 * DEG * math.sin(0.4 * t), 3 * DEG * math.sin(0.25 * t)]

    x1 = cruise_state(u=1.4)
    x2 = x1.copy()
    x2[X], x2[Y], x2[PSI] = 120.0, -40.0, 2.1
    a, _ = simulate(p, x1, cmd, 20.0)
    b, _ = simulate(p, x2, cmd, 20.0)
    np.testing.assert_allclose(b[:, VELOCITIES], a[:, VELOCITIES], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b[:, [Z, PHI, THETA]], a[:, [Z, PHI, THETA]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b[:, PSI] - a[:, PSI], 2.1, rtol=0, atol=1e-12)
    c, s = math.cos(2.1), math.sin(2.1)
    rot = np.array([[c, -s], [s, c]])
    xy = slice(X, Y + 1)
    want = (rot @ (a[:, xy] - x1[xy]).T).T + x2[xy]
    np.testing.assert_allclose(b[:, xy], want, rtol=0, atol=1e-9)
    assert np.ptp(a[:, PSI]) > 0.1  # it did turn


# --------------------------------------------------------------------------- 11 surge
def test_straight_level_cruise_is_equilibrium_at_1_5436() -> None:
    """Section 11: with W = B and Kprop = 0, u = sqrt(Xprop/-Xuu) = 1.5436 m/s at 1500 rpm,
    all else zero, is an exact equilibrium of the full model."""
    assert printed(U_CRUISE, "1.5436")
    p = resolve_params("neutral").replace(Kprop=0.0)
    xd = state_derivative(cruise_state(), [CRUISE_RPM, 0, 0], p)
    np.testing.assert_allclose(xd[VELOCITIES], 0.0, atol=1e-12)
    assert xd[X] == pytest.approx(U_CRUISE, rel=1e-14)
    np.testing.assert_allclose(xd[Y:], 0.0, atol=1e-15)


def test_surge_only_converges_to_cruise_speed() -> None:
    """Section 11 / 12.10: pure surge from u = 0.5 at 1500 rpm converges to 1.5436 m/s.

    z_G = 0 here: with the Appendix B z_G the m z_G entry of M couples u_dot into q_dot, the
    acceleration excites the unstable heave-pitch mode (section 10) and the full model
    porpoises (u(120 s) ~ 1.48 m/s, |theta| up to ~18 deg), so pure surge is only an invariant
    subspace when z_G = 0.
    """
    p = resolve_params("neutral").replace(Kprop=0.0, z_G=0.0)
    xs, _ = simulate(p, cruise_state(u=0.5), const([CRUISE_RPM, 0, 0]), 120.0, dt=0.5)
    assert abs(xs[-1, 0] - U_CRUISE) < 1e-3
    assert np.all(xs[:, [1, 2, 3, 4, 5, 9, 10, 11]] == 0.0)


def test_surge_only_matches_analytic_tanh_solution() -> None:
    """Section 12.10: (m - Xudot) u_dot = Xuu u|u| + X_prop has u(t) = U tanh(t/tau +
    atanh(u0/U)), U = sqrt(X/-Xuu), tau = (m - Xudot)/sqrt(-Xuu X); W = B, Kprop = 0, z_G = 0
    (see the test above for why z_G must vanish)."""
    p = resolve_params("neutral").replace(Kprop=0.0, z_G=0.0)
    u0, thrust = 0.5, 3.86  # X_prop at 1500 rpm
    u_max = math.sqrt(thrust / -p.Xuu)  # U of the docstring
    tau = (p.W / p.g - p.Xudot) / math.sqrt(-p.Xuu * thrust)
    xs, _ = simulate(p, cruise_state(u=u0), const([CRUISE_RPM, 0, 0]), 30.0)
    t = 0.1 * np.arange(len(xs))
    u_exact = u_max * np.tanh(t / tau + math.atanh(u0 / u_max))
    np.testing.assert_allclose(xs[:, U], u_exact, rtol=0, atol=1e-8)
    x_exact = 0.0 + u_max * tau * (np.log(np.cosh(t / tau + math.atanh(u0 / u_max)))
                                   - math.log(math.cosh(math.atanh(u0 / u_max))))
    np.testing.assert_allclose(xs[:, X], x_exact, rtol=0, atol=1e-7)


# --------------------------------------------------------------------------- 12 heel
def test_static_heel_from_propeller_torque() -> None:
    """Section 11: sin(phi) = Kprop/(z_G W) = -5.32 deg balances the roll moment at cruise
    (force sum zero, exact equilibrium with W = B), and the free roll oscillation from phi = 0
    is centred on it."""
    p = resolve_params("neutral")
    phi_s = math.asin(p.Kprop / (p.z_G * p.W))
    assert printed(math.degrees(phi_s), "-5.32")
    nu = np.array([U_CRUISE, 0, 0, 0, 0, 0])
    eta = np.array([0, 0, 10, phi_s, 0, 0])
    F = sum(force_terms(nu, eta, [CRUISE_RPM, 0, 0], p).values())
    np.testing.assert_allclose(F, 0.0, atol=1e-12)
    xd = state_derivative(np.concatenate([nu, eta]), [CRUISE_RPM, 0, 0], p)
    np.testing.assert_allclose(xd[VELOCITIES], 0.0, atol=1e-12)
    np.testing.assert_allclose(xd[ATTITUDE], 0.0, atol=1e-15)
    # dynamic: the (lightly damped) roll oscillation about phi_s, before the yaw drift builds
    xs, _ = simulate(p, cruise_state(), const([CRUISE_RPM, 0, 0]), 5.0, dt=0.01)
    assert abs(xs[:, PHI].mean() - phi_s) < 0.3 * DEG
    assert xs[:, PHI].max() <= 1e-12 and xs[:, PHI].min() < 1.8 * phi_s


# --------------------------------------------------------------------------- 13 instability
def _jacobian(p: Remus100Params, x: np.ndarray, cmd: Sequence[float], idx: list[int],
              eps: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of state_derivative rows/columns ``idx``."""
    J = np.zeros((len(idx), len(idx)))
    for j, k in enumerate(idx):
        xp, xm = x.copy(), x.copy()
        xp[k] += eps
        xm[k] -= eps
        J[:, j] = (state_derivative(xp, cmd, p)[idx] - state_derivative(xm, cmd, p)[idx]) / (2 * eps)
    return J


@pytest.mark.parametrize("name", ["neutral", "prestero_appendixB"])
def test_open_loop_instability_at_cruise(name: str) -> None:
    """Section 10: about straight level flight at 1500 rpm the sway-yaw subsystem (v, r) has a
    real root > 0 and the heave-pitch subsystem (w, q, theta) an oscillatory pair with positive
    real part. Kprop = 0 (and W = B for 'neutral') make the point an exact equilibrium; the
    Jacobian does not depend on these constant forces at phi = theta = 0 except via W - B in
    the theta column of X."""
    p = resolve_params(name).replace(Kprop=0.0)
    x = cruise_state()
    cmd = [CRUISE_RPM, 0.0, 0.0]
    ev_vr = np.linalg.eigvals(_jacobian(p, x, cmd, [1, 5]))
    assert np.all(np.isreal(ev_vr)) and ev_vr.real.max() > 0.5
    assert ev_vr.real.min() < 0
    ev_wq = np.linalg.eigvals(_jacobian(p, x, cmd, [2, 4, 10]))
    unstable = ev_wq[ev_wq.real > 0]
    assert len(unstable) == 2 and np.all(np.abs(unstable.imag) > 0.05)
    # the full linearisation (u..r, phi, theta) keeps both instabilities
    idx = [0, 1, 2, 3, 4, 5, 9, 10]
    J = _jacobian(p, x, cmd, idx)
    lat, lon = [1, 3, 5, 6], [0, 2, 4, 7]
    assert np.abs(J[np.ix_(lat, lon)]).max() < 1e-8 and np.abs(J[np.ix_(lon, lat)]).max() < 1e-8
    ev = np.linalg.eigvals(J)
    assert np.any((ev.real > 0.5) & (np.abs(ev.imag) < 1e-9))
    assert np.sum((ev.real > 0.1) & (np.abs(ev.imag) > 0.05)) == 2


# --------------------------------------------------------------------------- 14 solve_ivp
def test_integrator_matches_solve_ivp_dop853() -> None:
    """Section 6 (integration): RK4 h = 0.02 s with ZOH over 0.1 s equals DOP853 (rtol 1e-10)
    on state_derivative over a 60 s rudder/stern-plane manoeuvre to < 1e-4 relative."""
    p = P_DEFAULT

    def cmd(k: int) -> list[float]:  # k = index of the 0.1 s period
        dr = 10 * DEG if 50 <= k < 250 else (-10 * DEG if 250 <= k < 450 else 0.0)
        ds = 5 * DEG if 100 <= k < 300 else (-5 * DEG if 300 <= k < 500 else 0.0)
        return [CRUISE_RPM, dr, ds]

    x0 = cruise_state()
    xs, _ = simulate(p, x0, cmd, 60.0, dt=0.1, h=0.02)
    y = x0.copy()
    ref = [y.copy()]
    for k in range(600):
        c = np.array(cmd(k))
        sol = solve_ivp(lambda t, s, c=c: state_derivative(s, c, p), (0.0, 0.1), y,
                        method="DOP853", rtol=1e-10, atol=1e-12)
        assert sol.success
        y = sol.y[:, -1]
        ref.append(y.copy())
    ref = np.array(ref)
    assert np.abs(ref[:, [1, 5]]).max() > 0.05  # a real manoeuvre
    for i in range(6):
        err = np.abs(xs[:, i] - ref[:, i]).max() / np.abs(ref[:, i]).max()
        assert err < 1e-4, (i, err)
    for i in range(6, 12):
        err = np.abs(xs[:, i] - ref[:, i]).max() / np.abs(ref[:, i]).max()
        assert err < 1e-4, (i, err)


# --------------------------------------------------------------------------- 15 batch
@pytest.mark.parametrize("reps", [1, 60], ids=["serial", "parallel"])
def test_batched_equals_single(reps: int) -> None:
    """integrate on a batch (serial and parallel kernels) equals integrating each vehicle
    alone: 5 vehicles, two parameter sets, lags and currents."""
    rng = np.random.default_rng(21)
    params = [P_DEFAULT, resolve_params("prestero_symmetric").replace(thruster_law="ariza")]
    coef, Minv = pack_params(params)
    base = np.zeros((5, 12))
    base[:, U] = rng.uniform(0.8, 1.6, 5)
    base[:, V:R + 1] = rng.uniform(-0.05, 0.05, (5, 5))
    base[:, Z] = 10.0
    base[:, ATTITUDE] = rng.uniform(-0.2, 0.2, (5, 3))
    cmds = np.column_stack([rng.uniform(800, 1800, 5), rng.uniform(-0.2, 0.2, 5),
                            rng.uniform(-0.2, 0.2, 5)])
    pid = np.array([0, 1, 0, 1, 1], dtype=np.int64)
    Vc = rng.uniform(-0.3, 0.3, (5, 3))
    T = np.array([0.3, 0.1, 0.1])
    n = 5 * reps
    assert (n >= dynamics.PARALLEL_THRESHOLD) == (reps > 1)
    st, ac = np.tile(base, (reps, 1)), np.zeros((n, 3))
    cm, pi, cur = np.tile(cmds, (reps, 1)), np.tile(pid, reps), np.tile(Vc, (reps, 1))
    for _ in range(20):
        integrate(st, ac, cm, coef, Minv, pi, cur, T, 0.1, 0.02)
    for i in range(5):
        s, a = base[i:i + 1].copy(), np.zeros((1, 3))
        for _ in range(20):
            integrate(s, a, cmds[i:i + 1].copy(), coef, Minv, pid[i:i + 1].copy(),
                      Vc[i:i + 1].copy(), T, 0.1, 0.02)
        for row in range(i, n, 5):
            np.testing.assert_allclose(st[row], s[0], rtol=1e-14, atol=1e-14)
            np.testing.assert_allclose(ac[row], a[0], rtol=1e-14, atol=1e-14)
    assert not np.allclose(st[0], st[1])  # the vehicles differ


# --------------------------------------------------------------------------- 16 lag
def test_actuator_first_order_lag() -> None:
    """Section 6: with T = [0.5, 0.1, 0.1] a step from act = 0 follows 1 - exp(-t/T); with
    h = 0.02 the states equal the RK4 recurrence of the linear lag to round-off."""
    T = np.array([0.5, 0.1, 0.1])
    cmd = np.array([1000.0, 0.2, -0.1])
    x0 = cruise_state(u=1.0)
    _, acts = simulate(P_DEFAULT, x0, const(cmd), 1.0, dt=0.05, h=0.001, T=T)
    t = 0.05 * np.arange(len(acts))[:, None]
    np.testing.assert_allclose(acts / cmd, 1 - np.exp(-t / T), rtol=0, atol=1e-8)
    _, acts = simulate(P_DEFAULT, x0, const(cmd), 1.0, dt=0.1, h=0.02, T=T)
    z = -0.02 / T
    R = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24  # RK4 amplification of x' = -x/T
    k = 5 * np.arange(len(acts))[:, None]  # 5 RK4 steps per period
    np.testing.assert_allclose(acts, cmd * (1 - R**k), rtol=1e-12, atol=1e-13)
    # the lagged rpm drives the dynamics: less thrust early than with instantaneous rpm
    fast, _ = simulate(P_DEFAULT, cruise_state(u=0.0), const(cmd), 0.5)
    slow, _ = simulate(P_DEFAULT, cruise_state(u=0.0), const(cmd), 0.5, T=T)
    assert 0 < slow[-1, 0] < fast[-1, 0]


# --------------------------------------------------------------------------- 17 current
def test_constant_current_drift_and_relative_motion() -> None:
    """Section 4.7: nu is through the water; at rest (W = B, zero commands) the vehicle drifts
    with the current, and any run with a current is the run without it plus V_c t."""
    p = resolve_params("neutral")
    Vc = np.array([0.3, -0.2, 0.05])
    x0 = cruise_state(u=0.0)
    xs, _ = simulate(p, x0, const([0, 0, 0]), 20.0, current=Vc)
    t = 0.1 * np.arange(len(xs))[:, None]
    np.testing.assert_array_equal(xs[:, VELOCITIES], 0.0)
    np.testing.assert_array_equal(xs[:, ATTITUDE], 0.0)
    np.testing.assert_allclose(xs[:, POSITION], x0[POSITION] + Vc * t, rtol=0, atol=1e-12)

    def cmd(k: int) -> list[float]:
        return [1500.0, 5 * DEG * math.sin(0.3 * k * 0.1), 2 * DEG]

    a, _ = simulate(P_DEFAULT, cruise_state(), cmd, 15.0)
    b, _ = simulate(P_DEFAULT, cruise_state(), cmd, 15.0, current=Vc)
    t = 0.1 * np.arange(len(a))[:, None]
    np.testing.assert_array_equal(b[:, VELOCITIES], a[:, VELOCITIES])
    np.testing.assert_array_equal(b[:, ATTITUDE], a[:, ATTITUDE])
    np.testing.assert_allclose(b[:, POSITION], a[:, POSITION] + Vc * t, rtol=0, atol=1e-10)


# --------------------------------------------------------------------------- 18 params
def test_default_parameters_are_appendix_b() -> None:
    """Sections 2 and 3: resolve_params(None) and Remus100Params() are Appendix B exactly."""
    for p in (resolve_params(None), Remus100Params(), resolve_params("prestero_appendixB")):
        for key, value in APPENDIX_B.items():
            assert getattr(p, key) == value, key
        assert p.m == 299.0 / 9.81
        assert p.max_fin == pytest.approx(math.radians(13.6), rel=1e-15)
        assert p.thruster_law == "prestero_scaled" and p.thruster_ref_rpm == 1500.0


def test_parameter_sets_and_resolution() -> None:
    """Section 9: the named variants, dict overrides, errors, provenance and round trip."""
    base = resolve_params(None).to_dict()
    sym = resolve_params("prestero_symmetric")
    assert sym.Yvv == sym.Zww == -131.0
    assert sym.Mqq == sym.Nrr == -9.40 and sym.Yuv == sym.Zuw == -38.2
    assert sym.Mrp == 4.81 and sym.Npq == -4.81
    changed = {"Yvv", "Mqq", "Nrr", "Yuv", "Zuw", "Mrp", "Npq", "name"}  # Zww is -131 already
    assert {k for k, v in sym.to_dict().items() if v != base[k]} == changed

    t82 = resolve_params("prestero_table82")
    assert t82.Zww == -1310.0 and t82.Mqq == -117.5
    assert {k for k, v in t82.to_dict().items() if v != base[k]} == {"Zww", "Mqq", "name"}
    assert resolve_params("neutral").B == resolve_params("neutral").W == 299.0

    b299 = resolve_params({"B": 299.0})
    assert b299.B == 299.0
    assert {k for k, v in b299.to_dict().items() if v != base[k]} == {"B", "name"}

    mixed = resolve_params({"set": "prestero_table82", "B": 300})
    assert mixed.B == 300.0 and mixed.Zww == -1310.0 and mixed.Mqq == -117.5
    assert mixed.Yvv == -1310.0 and mixed.W == 299.0
    assert "Table 8.2" in provenance(mixed) and "B" in provenance(mixed)

    for bad in ("no_such_set", {"no_such_field": 1.0}, {"set": "no_such_set"},
                {"B": "heavy"}, {"thruster_law": "bogus"}):
        with pytest.raises(ValueError):
            resolve_params(bad)
    with pytest.raises(ValueError):
        P_DEFAULT.replace(no_such_field=1.0)
    with pytest.raises(ValueError):
        Remus100Params.from_dict({**base, "extra": 1.0})

    assert set(PARAMETER_SETS) >= {"prestero_appendixB", "prestero_symmetric",
                                   "prestero_table82"}
    for name, entry in PARAMETER_SETS.items():
        assert entry.name == name == entry.params.name
        assert isinstance(entry.provenance, str) and entry.provenance.strip()
        assert provenance(entry.params) == entry.provenance
        assert resolve_params(name) is entry.params
        again = Remus100Params.from_dict(entry.params.to_dict())
        assert again == entry.params and again.name == entry.params.name
    p = resolve_params({"set": "prestero_symmetric", "thruster_law": "ariza", "x_G": 0.01})
    assert Remus100Params.from_dict(p.to_dict()) == p


# --------------------------------------------------------------------------- 19 sincos
SINCOS_ARGS = np.concatenate([
    np.linspace(-1e4, 1e4, 20001),
    np.random.default_rng(19).uniform(-1e4, 1e4, 5000),
    np.random.default_rng(20).uniform(-4.0, 4.0, 5000),
    np.random.default_rng(21).normal(0.0, 1e-3, 1000),
    np.arange(-200, 201) * (math.pi / 4),  # octant boundaries
    [0.0, -0.0, 1e-300, math.pi, -math.pi, math.pi / 2],
])


def test_sincos_matches_numpy() -> None:
    """dynamics.sincos equals numpy sin/cos to its documented bound 2.3e-16 + 5e-17 |x| on
    [-1e4, 1e4] and random values (the kernels' fast-math reassociation may merge the two-part
    argument reduction; for the angles met in practice, |x| < 1e3, that is < 5e-14).

    The force kernel is compiled first, as in any real use: numba compiles a callee with the
    flags of the caller that triggers its compilation (numba/numba#7168), and that variant is
    what later direct calls (and the on-disk cache) get. Without this the result depended on
    test order and on the state of remus_env/__pycache__.
    """
    state_derivative(cruise_state(), [CRUISE_RPM, 0.0, 0.0], P_DEFAULT)
    xs = SINCOS_ARGS
    out = np.array([sincos(float(x)) for x in xs])
    err_s = np.abs(out[:, 0] - np.sin(xs))
    err_c = np.abs(out[:, 1] - np.cos(xs))
    bound = 2.3e-16 + 5e-17 * np.abs(xs)
    assert np.all(err_s <= bound), (xs[np.argmax(err_s - bound)], err_s.max())
    assert np.all(err_c <= bound), (xs[np.argmax(err_c - bound)], err_c.max())
    small = np.abs(xs) < 7.0  # |angle| < 2 pi: ~1 ulp
    assert err_s[small].max() <= 4e-16 and err_c[small].max() <= 4e-16


def test_kernel_trigonometry_matches_numpy() -> None:
    """Section 4.5 through the kernel: with nu = [1,0,0,0,0,0] and phi = theta = 0 the
    position rates are (cos psi, sin psi, 0); they must match numpy to the sincos bound
    2.3e-16 + 5e-17 |psi| for |psi| <= 1e4."""
    x = cruise_state(u=1.0)
    errs = []
    for psi in SINCOS_ARGS[::10]:
        x[PSI] = psi
        xd = state_derivative(x, [0.0, 0.0, 0.0], P_DEFAULT)
        errs.append(max(abs(xd[X] - math.cos(psi)), abs(xd[Y] - math.sin(psi))))
    errs = np.array(errs)
    bound = 2.3e-16 + 5e-17 * np.abs(SINCOS_ARGS[::10])
    assert np.all(errs <= bound), (SINCOS_ARGS[::10][np.argmax(errs - bound)], errs.max())
