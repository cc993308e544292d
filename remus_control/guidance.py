"""Line-of-sight guidance: turn a 3-D path into heading, pitch and depth references.

The laws are those of Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*
(2nd ed., Wiley 2021), ch. 12 ("Guidance systems"), for path following along straight lines
(and, with the path's local tangent, along the fillet arcs of :mod:`remus_env.paths`), in the
3-D form of Fossen & Aguiar, "A uniform semiglobal exponential stable adaptive line-of-sight
(ALOS) guidance law for 3-D path following", Automatica 163 (2024), which MSS's REMUS 100
path-following demo uses. With the errors of :mod:`remus_env.paths` (cross-track y_e, + to
starboard; vertical-track z_e, + below the path; path azimuth pi_h and elevation pi_v, + climbing):

**LOS (lookahead-based) steering law**, horizontal plane, lookahead distance Delta_h::

    psi_d = pi_h - atan(y_e / Delta_h)                                        (LOS)

**ALOS** adds the crab-angle estimate beta_hat (the sideslip, plus a current's drift, that
makes the course differ from the heading), adapted with the projection Proj onto
[-beta_max, beta_max]::

    psi_d          = pi_h - beta_hat - atan(y_e / Delta_h)                    (ALOS, heading)
    d/dt beta_hat  = gamma_h Delta_h / sqrt(Delta_h^2 + y_e^2) Proj(beta_hat, y_e)

**Vertical LOS / ALOS**, vertical plane, lookahead Delta_v, angle-of-attack estimate alpha_hat
(the pitch that differs from the flight-path angle: the trim pitch of a buoyant vehicle)::

    theta_d        = pi_v + alpha_hat + atan(z_e / Delta_v)                   (ALOS, pitch)
    d/dt alpha_hat = gamma_v Delta_v / sqrt(Delta_v^2 + z_e^2) Proj(alpha_hat, z_e)

The estimates are integrated with forward Euler over the guidance period ``dt`` (as MSS does).
Proj(x, e) is e, or 0 where x is at its bound and e would push it further.

**Depth form of the vertical law.** The baseline autopilot
(:class:`remus_control.autopilot.PIDAutopilot`) takes a depth, not a pitch: its outer loop is
theta_ref = k_z (z - z_ref) + k_i integral(z - z_ref) dt with k_z = 0.08 rad/m. Given the
depth of the path a lookahead Delta_v ahead, z_ref = z_p(s + Delta_v) ~ z_p(s) - Delta_v tan pi_v,
it commands theta_ref ~ k_z z_e - k_z Delta_v pi_v + k_i integral, which with Delta_v = 1 / k_z =
12.5 m is the vertical LOS law above linearised (atan(z_e / Delta_v) ~ k_z z_e), the integral
term playing alpha_hat's part. :attr:`GuidanceOutput.depth` is that depth reference (read off
the path's depth profile, so that it also anticipates the depth change at the next waypoint);
:attr:`GuidanceOutput.pitch` is the ALOS pitch for an autopilot that takes a pitch.

**Waypoint switching.** The guidance keeps its own :class:`remus_env.paths.PathTracker` with a
radius of acceptance ``switch_distance`` (Fossen's R_switch): at a sharp corner it moves on to
the next leg that far before the corner (the task's tracker, scoring the vehicle, moves on at
the corner itself). On a fillet arc pi_h is the tangent at the vehicle's projection, and
:attr:`GuidanceOutput.yaw_rate` the path's turn rate there (U kappa, for a rate feed-forward).

Defaults (``Delta_h`` = 10 m, ``Delta_v`` = 12.5 m, gamma_h = 0.001, gamma_v = 0.0005 per m s,
beta_max = 20 deg, alpha_max = 15 deg, R_switch = 8 m) were set on the REMUS 100 at 1.5 m/s on
the lawnmower paths of ``benchmarks/bench_path_following.py`` (legs 40 m apart). gamma_h is a
trade-off there: 0.003 to 0.005 cut the mean |y_e| in a 0.2 m/s cross current from 1.23 m to
0.95 to 0.73 m (the crab angle flips with every leg, and a slow estimate lags it), but raise it
on the sharp-cornered path without current from 0.26 m to 0.36 m (the corner transients wind the
estimate up); 0.001 keeps the sharp-cornered lawnmower without current best. With Delta_h = 10 m and U = 1.5 m/s the
linearised cross-track loop y'' + (U / Delta_h) y' + U gamma_h y = 0 (heading tracked perfectly)
is stable for every gamma_h > 0 and critically damped at gamma_h = U / (4 Delta_h^2) = 0.0037.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from remus_env.numbers import finite_real
from remus_env.paths import Path3D, PathTracker

__all__ = ["GuidanceOutput", "LOSGuidance", "los_heading", "los_pitch", "adapt", "projection"]


def los_heading(azimuth: float, cross_track: float, lookahead: float, crab: float = 0.0) -> float:
    """The (A)LOS desired heading psi_d = pi_h - beta_hat - atan(y_e / Delta_h) [rad].

    :param azimuth: path azimuth pi_h [rad]
    :param cross_track: cross-track error y_e [m] (+ to starboard)
    :param lookahead: Delta_h > 0 [m]
    :param crab: the crab-angle estimate beta_hat [rad] (0: plain LOS)
    """
    return azimuth - crab - math.atan(cross_track / lookahead)


def los_pitch(elevation: float, vertical_track: float, lookahead: float, attack: float = 0.0) -> float:
    """The (A)LOS desired pitch theta_d = pi_v + alpha_hat + atan(z_e / Delta_v) [rad] (+ nose up).

    :param elevation: path elevation pi_v [rad] (+ climbing)
    :param vertical_track: vertical-track error z_e [m] (+ below the path)
    :param lookahead: Delta_v > 0 [m]
    :param attack: the angle-of-attack estimate alpha_hat [rad] (0: plain LOS)
    """
    return elevation + attack + math.atan(vertical_track / lookahead)


def projection(estimate: float, error: float, limit: float) -> float:
    """Proj(x, e): e, or 0 where x is at +/- ``limit`` and e points outwards."""
    if (estimate >= limit and error > 0) or (estimate <= -limit and error < 0):
        return 0.0
    return error


def adapt(estimate: float, error: float, lookahead: float, gain: float, dt: float, limit: float) -> float:
    """One forward-Euler step of d/dt x = gamma Delta / sqrt(Delta^2 + e^2) Proj(x, e), clipped to +/- ``limit``.

    :param estimate: x (beta_hat or alpha_hat) [rad]
    :param error: e (y_e or z_e) [m]
    :param lookahead: Delta [m]
    :param gain: gamma [1 / (m s)]
    :param dt: the step [s]
    :param limit: the bound of the projection [rad]
    """
    rate = gain * lookahead / math.sqrt(lookahead ** 2 + error ** 2) * projection(estimate, error, limit)
    return float(min(max(estimate + dt * rate, -limit), limit))


@dataclass
class GuidanceOutput:
    """One guidance step.

    ``heading`` psi_d [rad]; ``pitch`` theta_d [rad]; ``depth`` the depth reference z_p(s +
    Delta_v) [m]; ``yaw_rate`` the path's turn rate U kappa at the projection [rad/s];
    ``cross_track`` y_e, ``vertical_track`` z_e, ``along_track`` s [m] (the guidance's own
    tracker); ``crab`` beta_hat and ``attack`` alpha_hat [rad]; ``complete``: s >= the path's length.
    """

    heading: float
    pitch: float
    depth: float
    yaw_rate: float
    cross_track: float
    vertical_track: float
    along_track: float
    crab: float
    attack: float
    complete: bool


def _positive(name: str, value: float, zero: bool = False) -> float:
    v = finite_real(value)
    if v is None or v < 0 or (v == 0 and not zero):
        raise ValueError(f"{name} must be a finite number {'>=' if zero else '>'} 0, got {value!r}")
    return float(v)


class LOSGuidance:
    """LOS / ALOS guidance along one path (see the module docstring).

    :param path: the path (:class:`~remus_env.paths.Path3D`, or what ``Path3D.from_option`` reads)
    :param dt: the guidance period [s] (the adaptation's Euler step)
    :param lookahead: Delta_h [m]
    :param vertical_lookahead: Delta_v [m]
    :param adaptive: ALOS (adapt beta_hat and alpha_hat) or plain LOS (both stay 0)
    :param gain: gamma_h [1 / (m s)]
    :param vertical_gain: gamma_v [1 / (m s)]
    :param max_crab: beta_max [rad]
    :param max_attack: alpha_max [rad]
    :param switch_distance: R_switch [m] (0: switch at the corner)
    :raises ValueError: for a bad path or a non-positive lookahead, a negative gain or bound
    """

    def __init__(self, path: object, dt: float, lookahead: float = 10.0, vertical_lookahead: float = 12.5,
                 adaptive: bool = True, gain: float = 0.001, vertical_gain: float = 0.0005,
                 max_crab: float = math.radians(20.0), max_attack: float = math.radians(15.0),
                 switch_distance: float = 8.0) -> None:
        self.path = Path3D.from_option(path, "path")
        self.dt = _positive("dt", dt)
        self.lookahead = _positive("lookahead", lookahead)
        self.vertical_lookahead = _positive("vertical_lookahead", vertical_lookahead)
        self.adaptive = bool(adaptive)
        self.gain = _positive("gain", gain, zero=True)
        self.vertical_gain = _positive("vertical_gain", vertical_gain, zero=True)
        self.max_crab = _positive("max_crab", max_crab, zero=True)
        self.max_attack = _positive("max_attack", max_attack, zero=True)
        self.switch_distance = _positive("switch_distance", switch_distance, zero=True)
        self.reset()

    def reset(self) -> None:
        """Back to the path's first element, the estimates at 0."""
        self.tracker = PathTracker(1, self.switch_distance)
        self.tracker.set_paths(np.arange(1), [self.path])
        self.crab = 0.0
        self.attack = 0.0

    def __call__(self, position: np.ndarray, speed: float) -> GuidanceOutput:
        """The references for a vehicle at ``position`` (x, y, z) moving at ``speed`` [m/s] along
        the path; advances the tracker and (ALOS) the estimates by one period."""
        e = self.tracker.update(np.asarray(position, dtype=np.float64).reshape(1, 3))
        y_e, z_e = float(e.cross_track[0]), float(e.vertical_track[0])
        s = float(e.s[0])
        out = GuidanceOutput(
            heading=los_heading(float(e.azimuth[0]), y_e, self.lookahead, self.crab),
            pitch=los_pitch(float(e.elevation[0]), z_e, self.vertical_lookahead, self.attack),
            depth=float(self.path.depth_at(s + self.vertical_lookahead)),
            yaw_rate=float(speed * e.curvature[0]),
            cross_track=y_e, vertical_track=z_e, along_track=s, crab=self.crab, attack=self.attack,
            complete=s >= self.path.total_length)
        if self.adaptive:
            self.crab = adapt(self.crab, y_e, self.lookahead, self.gain, self.dt, self.max_crab)
            self.attack = adapt(self.attack, z_e, self.vertical_lookahead, self.vertical_gain, self.dt,
                                self.max_attack)
        return out

    def to_dict(self) -> dict:
        """The guidance settings (JSON-ready)."""
        return {"type": "ALOS" if self.adaptive else "LOS", "dt": self.dt, "lookahead": self.lookahead,
                "vertical_lookahead": self.vertical_lookahead, "gain": self.gain,
                "vertical_gain": self.vertical_gain, "max_crab": self.max_crab, "max_attack": self.max_attack,
                "switch_distance": self.switch_distance}
