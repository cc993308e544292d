"""Physical parameters and hydrodynamic coefficients of the REMUS 100 (Prestero 2001).

:class:`Remus100Params` is a frozen dataclass holding every number the dynamics use. Its default
is the thesis's Appendix B set, the one Prestero simulated and the seed paper used (W 299 N,
B 306 N, body origin at the centre of buoyancy so x_B = 0, CG 19.6 mm below the CB).

Names follow the thesis: ``Xuu`` multiplies u|u| in the X equation, ``Yuudr`` multiplies
u^2 delta_r in the Y equation, ``Xudot`` is the added mass X_{u dot}, and so on. Units are SI,
angles in radians (see ``docs/remus100-model.md`` sections 2 and 3).

Named variants live in :data:`PARAMETER_SETS`, each with its provenance; :func:`resolve_params`
turns a name, a dict of overrides (``{"B": 299.0}``) or a dict with a ``"set"`` key plus
overrides into a :class:`Remus100Params`.

Thruster laws (``thruster_law``):

- ``"prestero_scaled"`` (default): X_prop = Xprop (n/1500)|n/1500|, K_prop = Kprop (n/1500)|n/1500|,
  i.e. Prestero's 3.86 N / -0.543 N m exactly at 1500 rpm, quadratic in rpm.
- ``"ariza"``: the seed author's law, X = 1.569759e-4 omega|omega| N, K = -2.242e-5 omega|omega| N m,
  omega = 2 pi n / 60 rad/s.
- ``"prestero_constant"``: the thesis's constant 3.86 N / -0.543 N m whatever the rpm (valid only
  at 1500 rpm; rpm then does not matter).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .numbers import finite_real, is_real

THRUSTER_LAWS = ("prestero_scaled", "ariza", "prestero_constant")

#: largest magnitude accepted for any numeric parameter. The largest Appendix B value is
#: |Yvv| = 1.31e3 kg/m (max_rpm is 2e3); a bound a thousand times above every tabulated number
#: catches typos such as 1e300 while leaving any plausible variant of a 30 kg vehicle possible.
MAX_MAGNITUDE = 1.0e6

#: parameters that must be > 0 (a mass, an inertia, a density, a limit or a reference rpm)
POSITIVE = ("W", "B", "g", "rho", "Ixx", "Iyy", "Izz", "max_fin", "max_rpm", "thruster_ref_rpm")

#: coefficients whose sign the physics fixes (Prestero 2001, Appendix B and Tables C.2-C.10):
#: they must be <= 0 (zero is allowed: the ideal-fluid checks remove drag)
NON_POSITIVE = {
    "Xuu": "axial drag opposes the surge velocity", "Yvv": "crossflow drag opposes sway",
    "Zww": "crossflow drag opposes heave", "Kpp": "rolling resistance opposes roll",
    "Mqq": "crossflow drag opposes pitching", "Nrr": "crossflow drag opposes yawing",
    "Xudot": "added mass is positive, so X_udot is negative", "Yvdot": "added mass is positive, so Y_vdot is negative",
    "Zwdot": "added mass is positive, so Z_wdot is negative", "Kpdot": "added inertia is positive, so K_pdot is negative",
    "Mqdot": "added inertia is positive, so M_qdot is negative",
    "Nrdot": "added inertia is positive, so N_rdot is negative",
}

#: coefficients that must be >= 0: positive rpm thrusts forward (docs/remus100-model.md section 1)
NON_NEGATIVE = {"Xprop": "positive rpm gives forward thrust", "ariza_Kt": "positive rpm gives forward thrust"}

#: the parameters the mass matrix M = M_RB + M_A is built from, by degree of freedom
MASS_MATRIX_PARAMETERS = {
    "surge": ("W", "g", "y_G", "z_G", "Xudot"), "sway": ("W", "g", "x_G", "z_G", "Yvdot", "Yrdot"),
    "heave": ("W", "g", "x_G", "y_G", "Zwdot", "Zqdot"), "roll": ("Ixx", "y_G", "z_G", "Kpdot"),
    "pitch": ("Iyy", "x_G", "z_G", "Mqdot", "Mwdot"), "yaw": ("Izz", "x_G", "y_G", "Nrdot", "Nvdot"),
}


@dataclass(frozen=True)
class Remus100Params:
    """Every physical parameter of the REMUS 100 model (SI units, radians).

    Defaults are Prestero 2001, Appendix B, with W and B from Table 2.3. Use
    :meth:`replace` (or :func:`resolve_params`) for variants; instances are immutable.

    Checked at construction (``ValueError`` naming the parameter and the rule): every number
    finite and at most :data:`MAX_MAGNITUDE` in magnitude; :data:`POSITIVE` fields > 0 and
    ``max_fin`` <= pi/2; the quadratic drag (Xuu, Yvv, Zww, Kpp, Mqq, Nrr) and the diagonal added
    masses (Xudot ... Nrdot) <= 0, as the thesis tabulates them (:data:`NON_POSITIVE`; zero
    allowed for ideal-fluid checks); Xprop and ariza_Kt >= 0 (:data:`NON_NEGATIVE`); and a mass
    matrix M = M_RB + M_A that is positive definite and well conditioned.
    """

    # --- mass properties and environment (Prestero 2001, Table 2.3 / A.1) ---
    W: float = 299.0  #: weight [N]
    B: float = 306.0  #: buoyancy [N] (Table 2.3; Table A.1 prints 308 N)
    g: float = 9.81  #: gravity [m/s^2]
    rho: float = 1030.0  #: sea-water density [kg/m^3]
    x_G: float = 0.0  #: CG relative to the CB [m]
    y_G: float = 0.0
    z_G: float = 0.0196
    x_B: float = 0.0  #: CB position: the CB is the origin
    y_B: float = 0.0
    z_B: float = 0.0
    Ixx: float = 0.177  #: inertia about the CB [kg m^2]
    Iyy: float = 3.45
    Izz: float = 3.45

    # --- surge X (Appendix B) ---
    Xuu: float = -1.62
    Xudot: float = -0.930
    Xwq: float = -35.5
    Xqq: float = -1.93
    Xvr: float = 35.5
    Xrr: float = -1.93
    Xprop: float = 3.86  #: thrust at 1500 rpm [N]

    # --- sway Y ---
    Yvv: float = -1.31e3
    Yrr: float = 0.632
    Yuv: float = -28.6
    Yvdot: float = -35.5
    Yrdot: float = 1.93
    Yur: float = 5.22
    Ywp: float = 35.5
    Ypq: float = 1.93
    Yuudr: float = 9.64

    # --- heave Z ---
    Zww: float = -131.0
    Zqq: float = -0.632
    Zuw: float = -28.6
    Zwdot: float = -35.5
    Zqdot: float = -1.93
    Zuq: float = -5.22
    Zvp: float = -35.5
    Zrp: float = 1.93
    Zuuds: float = -9.64

    # --- roll K ---
    Kpp: float = -0.130
    Kpdot: float = -0.0704
    Kprop: float = -0.543  #: propeller torque at 1500 rpm [N m]

    # --- pitch M ---
    Mww: float = 3.18
    Mqq: float = -188.0
    Muw: float = 24.0
    Mwdot: float = -1.93
    Mqdot: float = -4.88
    Muq: float = -2.00
    Mvp: float = -1.93
    Mrp: float = 4.86
    Muuds: float = -6.15

    # --- yaw N ---
    Nvv: float = -3.18
    Nrr: float = -94.0
    Nuv: float = -24.0
    Nvdot: float = 1.93
    Nrdot: float = -4.88
    Nur: float = -2.00
    Nwp: float = -1.93
    Npq: float = -4.86
    Nuudr: float = -6.15

    # --- actuators ---
    max_fin: float = math.radians(13.6)  #: rudder and stern-plane limit [rad] (Table 2.2)
    max_rpm: float = 2000.0  #: top of the propeller action range [rpm] (rpm in [0, max_rpm])
    thruster_law: str = "prestero_scaled"
    thruster_ref_rpm: float = 1500.0  #: rpm at which Xprop and Kprop hold
    ariza_Kt: float = 1.569759e-4  #: Ariza's thrust coefficient [N s^2/rad^2]
    ariza_Kq: float = -2.242e-5  #: Ariza's torque coefficient [N m s^2/rad^2]

    name: str = field(default="prestero_appendixB", compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.thruster_law, str) or self.thruster_law not in THRUSTER_LAWS:
            raise ValueError(
                f"thruster_law={self.thruster_law!r} is not one of {THRUSTER_LAWS}"
            )
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("thruster_law", "name"):
                continue
            if not is_real(v):
                raise ValueError(f"parameter {f.name}={v!r} must be a number"[:300])
            if finite_real(v) is None:
                raise ValueError(f"parameter {f.name}={v!r} is not finite"[:300])
            if abs(v) > MAX_MAGNITUDE:
                raise ValueError(f"parameter {f.name}={v!r} is implausibly large: |{f.name}| must be at most "
                                 f"{MAX_MAGNITUDE:g} (the largest Appendix B value is |Yvv| = 1.31e3)")
        for key in POSITIVE:
            value = getattr(self, key)
            if not value > 0:
                raise ValueError(f"parameter {key}={value!r} must be positive")
        if self.max_fin > math.pi / 2:
            raise ValueError(f"parameter max_fin={self.max_fin!r} rad must be at most pi/2 (90 deg)")
        for key, why in NON_POSITIVE.items():
            value = getattr(self, key)
            if value > 0:
                raise ValueError(f"parameter {key}={value!r} must be <= 0 ({why}; Appendix B: "
                                 f"{_default(key)!r})")
        for key, why in NON_NEGATIVE.items():
            value = getattr(self, key)
            if value < 0:
                raise ValueError(f"parameter {key}={value!r} must be >= 0 ({why}; Appendix B: "
                                 f"{_default(key)!r})")
        _check_mass_matrix(self)

    # ------------------------------------------------------------------ derived
    @property
    def m(self) -> float:
        """Mass m = W / g [kg]."""
        return self.W / self.g

    def replace(self, **changes: Any) -> "Remus100Params":
        """Return a copy with some fields changed (unknown names raise ``ValueError``)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"unknown parameter(s) {sorted(unknown)} for Remus100Params")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """All fields as a JSON-serialisable dict (round-trips through :meth:`from_dict`)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Remus100Params":
        """Rebuild from :meth:`to_dict` output; unknown keys raise ``ValueError``."""
        return cls().replace(**dict(d))

    def mass_matrix(self) -> np.ndarray:
        """The 6x6 mass matrix M = M_RB + M_A about the CB (Prestero 2001, eq. 6.8).

        General CG offset r_G = (x_G, y_G, z_G): M_RB = [[m I, -m S(r_G)], [m S(r_G), I_b]];
        the added-mass matrix M_A has -Xudot...-Nrdot on the diagonal and the v-r and w-q
        couplings -Yrdot, -Nvdot, -Zqdot, -Mwdot.
        """
        return rigid_body_mass_matrix(self) + added_mass_matrix(self)

    def thrust_torque(self, rpm: float) -> tuple[float, float]:
        """Propeller thrust X_prop [N] and torque K_prop [N m] at ``rpm`` (the chosen law)."""
        return _thrust_torque(self, rpm)


def _default(key: str) -> Any:
    """The Appendix B (default) value of field ``key``."""
    return Remus100Params.__dataclass_fields__[key].default


def _check_mass_matrix(p: Remus100Params) -> None:
    """Refuse a mass matrix M = M_RB + M_A that is singular or not positive definite.

    The kinetic energy 1/2 nu^T M nu must be positive for every velocity, i.e. the symmetric
    part of M must be positive definite; its smallest eigenvalue must also stay above 1e-9 of
    the largest, so that M^-1 (which the dynamics apply every step) is well conditioned.

    :param p: the parameters to check
    :raises ValueError: naming the degrees of freedom and the parameters that make M invalid
    """
    M = p.mass_matrix()
    lam, vec = np.linalg.eigh(0.5 * (M + M.T))
    if lam[0] > 1e-9 * max(lam[-1], 0.0):
        return
    dofs = [name for name, weight in zip(MASS_MATRIX_PARAMETERS, np.abs(vec[:, 0])) if weight > 0.2]
    names = sorted({k for d in dofs for k in MASS_MATRIX_PARAMETERS[d]})
    raise ValueError(
        f"the mass matrix M = M_RB + M_A is {'singular' if abs(lam[0]) <= 1e-9 * abs(lam[-1]) else 'not positive definite'} "
        f"(smallest eigenvalue of its symmetric part {lam[0]:.4g}, in {'/'.join(dofs)}): check "
        f"{', '.join(names)}; the inertias about the CB must exceed m times the squared CG offset "
        f"(e.g. Ixx > m (y_G^2 + z_G^2)) and the cross added masses must be small beside the diagonal ones")


def skew(a: np.ndarray) -> np.ndarray:
    """Cross-product matrix S(a), S(a) b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def rigid_body_mass_matrix(p: Remus100Params) -> np.ndarray:
    """M_RB about the CB with CG offset r_G (Fossen's notation)."""
    r_G = np.array([p.x_G, p.y_G, p.z_G])
    M = np.zeros((6, 6))
    M[:3, :3] = p.m * np.eye(3)
    M[:3, 3:] = -p.m * skew(r_G)
    M[3:, :3] = p.m * skew(r_G)
    M[3:, 3:] = np.diag([p.Ixx, p.Iyy, p.Izz])
    return M


def added_mass_matrix(p: Remus100Params) -> np.ndarray:
    """M_A: the added-mass coefficients as a matrix (rows X..N, columns u_dot..r_dot)."""
    M = np.diag([-p.Xudot, -p.Yvdot, -p.Zwdot, -p.Kpdot, -p.Mqdot, -p.Nrdot]).astype(float)
    M[1, 5] = -p.Yrdot
    M[5, 1] = -p.Nvdot
    M[2, 4] = -p.Zqdot
    M[4, 2] = -p.Mwdot
    return M


def _thrust_torque(p: Remus100Params, rpm: float) -> tuple[float, float]:
    if p.thruster_law == "prestero_scaled":
        s = (rpm / p.thruster_ref_rpm) * abs(rpm / p.thruster_ref_rpm)
        return p.Xprop * s, p.Kprop * s
    if p.thruster_law == "ariza":
        omega = 2.0 * math.pi * rpm / 60.0
        return p.ariza_Kt * omega * abs(omega), p.ariza_Kq * omega * abs(omega)
    return p.Xprop, p.Kprop  # prestero_constant


def thruster_coefficients(p: Remus100Params) -> tuple[float, float, float, float]:
    """(kX, kK, X0, K0) with X_prop = kX n|n| + X0 and K_prop = kK n|n| + K0 (n in rpm)."""
    if p.thruster_law == "prestero_scaled":
        return p.Xprop / p.thruster_ref_rpm**2, p.Kprop / p.thruster_ref_rpm**2, 0.0, 0.0
    if p.thruster_law == "ariza":
        c = (2.0 * math.pi / 60.0) ** 2
        return p.ariza_Kt * c, p.ariza_Kq * c, 0.0, 0.0
    return 0.0, 0.0, p.Xprop, p.Kprop


# ---------------------------------------------------------------------- registry
@dataclass(frozen=True)
class ParameterSet:
    """A named coefficient set and where it comes from."""

    name: str
    params: Remus100Params
    provenance: str


_APPENDIX_B = Remus100Params()

PARAMETER_SETS: dict[str, ParameterSet] = {
    "prestero_appendixB": ParameterSet(
        "prestero_appendixB",
        _APPENDIX_B,
        "Prestero 2001, Appendix B coefficients (the set the thesis simulated) with W = 299 N, "
        "B = 306 N from Table 2.3; the seed paper's Table 1.",
    ),
    "prestero_symmetric": ParameterSet(
        "prestero_symmetric",
        _APPENDIX_B.replace(
            Yvv=-131.0, Zww=-131.0, Mqq=-9.40, Nrr=-9.40, Yuv=-38.2, Zuw=-38.2,
            Mrp=4.81, Npq=-4.81, name="prestero_symmetric",
        ),
        "Appendix B made axisymmetric as the errata note suggests: Yvv = Zww = -131 kg/m, "
        "Mqq = Nrr = -9.40 kg m^2/rad^2, Yuv = Zuw = -38.2 kg/m (body + fin lift, eq. 4.48, "
        "Tables C.4 and C.10), Mrp/Npq = +/-4.81 (Kirchhoff).",
    ),
    "prestero_table82": ParameterSet(
        "prestero_table82",
        _APPENDIX_B.replace(Zww=-1310.0, Mqq=-117.5, name="prestero_table82"),
        "Appendix B with the adjustments of Prestero 2001, Table 8.2: Zww = -1310 kg/m, "
        "Mqq = 12.5 x -9.40 = -117.5 kg m^2/rad^2.",
    ),
    "neutral": ParameterSet(
        "neutral",
        _APPENDIX_B.replace(B=299.0, name="neutral"),
        "Appendix B with B = W = 299 N (neutrally buoyant, as in Ariza's Simulink copy and "
        "Prestero's rudder-step figures).",
    ),
    "payload": ParameterSet(
        "payload",
        _APPENDIX_B.replace(W=329.0, B=320.0, Xuu=-1.62 * 1.3, Yuudr=9.64 * 0.6, Nuudr=-6.15 * 0.6,
                            name="payload"),
        "Appendix B carrying a payload section: W = 329 N (+3.1 kg), B = 320 N (its 1.4 L of "
        "displacement: 9 N heavy in water instead of 7 N buoyant), axial drag Xuu x 1.3 (-2.11 kg/m), "
        "and the rudder's effectiveness Yuudr, Nuudr x 0.6 (a fouled or damaged rudder); inertias "
        "and added masses as Appendix B.",
    ),
}


def resolve_params(spec: "str | Mapping[str, Any] | Remus100Params | None") -> Remus100Params:
    """Turn a ``params`` argument into :class:`Remus100Params`.

    :param spec: ``None`` (default set), a registered set name, a :class:`Remus100Params`, or a
        dict of field overrides, optionally with ``"set": NAME`` naming the base set, e.g.
        ``{"set": "prestero_symmetric", "B": 299.0}``.
    :raises ValueError: for an unknown set name or field.
    """
    if spec is None:
        return _APPENDIX_B
    if isinstance(spec, Remus100Params):
        return spec
    if isinstance(spec, str):
        if spec not in PARAMETER_SETS:
            raise ValueError(f"unknown parameter set {spec!r}; known: {sorted(PARAMETER_SETS)}")
        return PARAMETER_SETS[spec].params
    if isinstance(spec, Mapping):
        overrides = dict(spec)
        base = resolve_params(overrides.pop("set", None))
        overrides.pop("name", None)
        if not overrides:
            return base
        label = f"{base.name}+" + ",".join(sorted(overrides))
        return base.replace(name=label, **{k: _as_field_value(k, v) for k, v in overrides.items()})
    raise ValueError(f"params must be a set name, a dict of overrides or Remus100Params, got {spec!r}")


def _as_field_value(key: str, value: Any) -> Any:
    if key == "thruster_law":
        return str(value)
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"parameter {key}={value!r} is not a number") from None


def provenance(p: Remus100Params) -> str:
    """Provenance string of the set a params object came from (overrides are listed)."""
    base = p.name.split("+", 1)[0]
    text = PARAMETER_SETS[base].provenance if base in PARAMETER_SETS else "user-defined"
    if "+" in p.name:
        text += f" Overridden: {p.name.split('+', 1)[1]}."
    return text
