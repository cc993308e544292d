"""The PID baseline: :class:`PIDAutopilot`, a :class:`~remus_control.controller.Controller`.

Fins: the cascaded depth -> pitch -> stern plane and heading -> rudder law of
:class:`remus_env.control_data.ScheduledAutopilot` (its :meth:`command`, gain-scheduled on the
surge speed; its gains were tuned at 1500 rpm and are stable from about 1300 to 2000 rpm at a
0.5 s period), with two additions around it (the law itself is called, not copied):

- an integral zone: the depth-error integral runs only while |z - z_ref| <= 1 m
  (:data:`DEPTH_INTEGRAL_ZONE`). The bare law integrates through the whole of a 10 m dive, winds
  up (its only anti-windup is the pitch limit) and overshoots by about 3 m, recovering over a
  minute; on the benchmark's schedules (then with 60 s segments; dt = 0.5 s) the
  zone brings the mean |depth error| over the second halves of the segments from 1.21 m to 0.28 m
  and every depth step then settles into 0.5 m (in 35 s on average).
- a trimmed start (``trim_start``): the integrals start at their values in steady level cruise
  (:meth:`PIDAutopilot.trim`), not 0. The schedules start straight and level with the fins at 0,
  which is not a trim (the 7 N buoyancy needs about -9 deg of stern plane at 1500 rpm); from a
  zero integral the depth loop needs ~16 m s of error to build the trim. With it, the mean
  |depth error| above falls to 0.22 m.

Propeller: a speed loop on the surge speed through the water u::

    rpm = rpm_ff(u_ref) + k_p (u_ref - u) + k_i integral(u_ref - u) dt,   clipped to [0, max_rpm]

``rpm_ff`` is the steady straight-and-level rpm of ``u_ref`` from the parameter set: the inverse
of :func:`~remus_env.simulator.cruise_speed`, u = sqrt(X_prop(rpm) / -Xuu). Both thruster laws
with an n|n| thrust (``prestero_scaled``, ``ariza``) make that speed linear in rpm (u = c rpm for
rpm >= 0), inverted in closed form; any other law (``prestero_constant``: thrust independent of
rpm) is inverted numerically (:func:`scipy.optimize.brentq` over [0, max_rpm], clipped at the
ends). ``cruise_speed`` ignores the trim drag (pitch and stern plane held against the buoyancy):
the trimmed vehicle makes about 1.48 m/s at 1500 rpm, not 1.54, so the integral term supplies
the last ~4 % of rpm. Anti-windup: the integral does not grow while the rpm is saturated in the
direction of the error, and is clipped to +/- max_rpm / k_i.

The speed gains (:data:`K_P_SPEED` = 1500 rpm per m/s, :data:`K_I_SPEED` = 150 rpm per m, i.e. per
(m/s) s) were tuned on the Appendix B model at a 0.5 s period: a speed step 1.54 -> 1.9 m/s at
20 m (the propeller saturates at 2000 rpm for the first seconds) enters and stays in the 2 %
band (|u - 1.9| < 0.038 m/s) after 6.0 s, the 1 % band after 7.0 s, overshoots by 0.011 m/s
(0.6 %), and holds depth within 0.18 m meanwhile; the same at 0.1 and 0.2 s.
``tests/test_control_episode.py`` checks 3 % after 30 s.

The physical command maps to the normalised action with the simulator's own
:meth:`~remus_env.simulator.Remus100Simulator.physical_to_action` (that of ``Remus100-v0`` and
its backends), of a one-vehicle simulator of the same parameter set.

``plan_seconds`` records the wall time of each :meth:`~PIDAutopilot.act` (about 0.1 ms).
"""

from __future__ import annotations

import math
import time
from typing import Any, Mapping

import numpy as np
from scipy.optimize import brentq

from remus_env.control_data import ScheduledAutopilot
from remus_env.numbers import finite_real
from remus_env.params import Remus100Params, resolve_params
from remus_env.simulator import Remus100Simulator, cruise_speed, default_state, positive_seconds
from remus_env.state import U, Z

from .controller import DEPTH, HEADING, SPEED, checked_inputs

__all__ = ["PIDAutopilot", "feedforward_rpm", "K_P_SPEED", "K_I_SPEED", "DEPTH_INTEGRAL_ZONE"]

#: speed-loop proportional gain [rpm per m/s]
K_P_SPEED = 1500.0
#: speed-loop integral gain [rpm per (m/s s)]
K_I_SPEED = 150.0
#: the depth-error integral of the fin law runs only within this distance of the set-point [m]
DEPTH_INTEGRAL_ZONE = 1.0
#: the trim run of :meth:`PIDAutopilot.trim`: depth [m], speed [m/s] and length [s]
TRIM_DEPTH = 50.0
TRIM_SPEED = 1.54
TRIM_SECONDS = 300.0


def feedforward_rpm(params: Remus100Params, speed: float) -> float:
    """The propeller speed [rpm] whose :func:`~remus_env.simulator.cruise_speed` is ``speed``,
    in [0, ``params.max_rpm``] (the nearest end when ``speed`` is out of reach).

    :param params: the parameter set
    :param speed: the surge speed [m/s]
    """
    top = float(params.max_rpm)
    u_top = cruise_speed(params, top)
    u_mid = cruise_speed(params, 0.5 * top)
    if u_top > 0.0 and math.isclose(2.0 * u_mid, u_top, rel_tol=1e-9) and cruise_speed(params, 0.0) == 0.0:
        return float(np.clip(speed / u_top * top, 0.0, top))  # linear (n|n| thrust): u = (u_top / top) rpm
    u_low = cruise_speed(params, 0.0)
    if speed <= u_low:
        return 0.0
    if speed >= u_top:
        return top
    return float(brentq(lambda rpm: cruise_speed(params, rpm) - speed, 0.0, top, xtol=1e-6))


class PIDAutopilot:
    """Cascaded PID autopilot on fins (:class:`~remus_env.control_data.ScheduledAutopilot`) with a
    feed-forward PI speed loop on the propeller (see the module docstring).

    :param dt: the control period [s] (that of the env it drives)
    :param params: parameter set name / overrides / :class:`~remus_env.params.Remus100Params` of
        the vehicle (feed-forward rpm, actuator ranges); None: the default set
    :param pilot: the fin law (default ``ScheduledAutopilot()``)
    :param k_p_speed: speed-loop proportional gain [rpm per m/s], >= 0
    :param k_i_speed: speed-loop integral gain [rpm per (m/s s)], >= 0
    :param depth_integral_zone: the pilot's depth-error integral runs only while |z - z_ref| <=
        this [m] (None: always, the plain law)
    :param trim_start: start every episode with the integrals at their trim values (:meth:`trim`)
        instead of 0
    :raises ValueError: for a non-positive ``dt``, negative gains or a non-positive zone
    """

    name = "pid"

    def __init__(self, dt: float, params: Any = None, pilot: "ScheduledAutopilot | None" = None,
                 k_p_speed: float = K_P_SPEED, k_i_speed: float = K_I_SPEED,
                 depth_integral_zone: "float | None" = DEPTH_INTEGRAL_ZONE, trim_start: bool = True) -> None:
        self.dt = positive_seconds("dt", dt)
        for key, value in (("k_p_speed", k_p_speed), ("k_i_speed", k_i_speed)):
            if finite_real(value) is None or value < 0.0:
                raise ValueError(f"{key} must be a finite number >= 0, got {value!r}")
        if depth_integral_zone is not None:
            zone = finite_real(depth_integral_zone)
            if zone is None or zone <= 0.0:
                raise ValueError(f"depth_integral_zone must be a finite number > 0 [m] or None, got {depth_integral_zone!r}")
        self.depth_integral_zone = None if depth_integral_zone is None else float(depth_integral_zone)
        self.trim_start = bool(trim_start)
        self.params = resolve_params(params)
        self.pilot = pilot if pilot is not None else ScheduledAutopilot()
        self.k_p_speed = float(k_p_speed)
        self.k_i_speed = float(k_i_speed)
        self.max_rpm = float(self.params.max_rpm)
        self._mapping = Remus100Simulator(1, self.dt, params=self.params)  # its physical_to_action
        self.plan_seconds: list[float] = []
        self.depth_integral = np.zeros(1)
        self.speed_integral = 0.0
        self._ff_cache: dict[float, float] = {}
        self._trim: "tuple[float, float] | None" = None

    def feedforward(self, speed: float) -> float:
        """:func:`feedforward_rpm` of ``speed`` for this parameter set (cached per set-point).

        :param speed: the surge speed set-point [m/s]
        """
        rpm = self._ff_cache.get(speed)
        if rpm is None:
            rpm = self._ff_cache[speed] = feedforward_rpm(self.params, speed)
        return rpm

    def trim(self) -> tuple[float, float]:
        """The (depth, speed) integrals of steady, level cruise at :data:`TRIM_SPEED`, computed once:
        this autopilot flies a one-vehicle simulator of its parameter set from straight and level
        at 50 m, holding 50 m, heading 0 and :data:`TRIM_SPEED`, for :data:`TRIM_SECONDS`.

        The depth integral supplies the stern-plane trim against the buoyancy (with the fin gain
        scheduled on u^2, about the same at every speed); the speed integral the rpm of the trim
        drag that :func:`feedforward_rpm` leaves out.
        """
        if self._trim is None:
            sim = Remus100Simulator(1, self.dt, params=self.params)
            sim.set_state(np.arange(1), default_state(self.params, TRIM_DEPTH)[None])
            setpoint = np.array([TRIM_DEPTH, 0.0, TRIM_SPEED])
            self.depth_integral, self.speed_integral = np.zeros(1), 0.0
            for _ in range(int(round(TRIM_SECONDS / self.dt))):
                sim.step_actions(self._mapping.physical_to_action(self.command(sim.state[0], setpoint))[None].astype(float))
            self._trim = (float(self.depth_integral[0]), float(self.speed_integral))
        return self._trim

    def reset(self, obs: np.ndarray, info: Mapping[str, Any]) -> None:
        """Start an episode: :attr:`plan_seconds` cleared, the integrals at :meth:`trim` (or 0
        without ``trim_start``).

        :param obs: the first observation (12,)
        :param info: the reset's info (unused)
        """
        depth, speed = self.trim() if self.trim_start else (0.0, 0.0)
        self.plan_seconds = []
        self.depth_integral = np.array([depth])
        self.speed_integral = speed

    def command(self, obs: np.ndarray, setpoint: np.ndarray) -> np.ndarray:
        """The physical command (3,) ``[rpm, delta_r, delta_s]`` (rpm in [0, max_rpm]; fins not yet
        saturated); advances the integrals by one period.

        :param obs: the observation (12,)
        :param setpoint: ``[depth m, heading rad, speed m/s]``
        """
        o, sp = checked_inputs(obs, setpoint)
        s = o.reshape(1, -1)
        zone = self.depth_integral_zone
        hold = zone is not None and not abs(s[0, Z] - sp[DEPTH]) <= zone
        # the pilot integrates e_z dt: a zero period holds its integral (outside the zone)
        fins = self.pilot.command(s, sp[None, [DEPTH, HEADING]], self.depth_integral, 0.0 if hold else self.dt)[0]
        u_ref = float(sp[SPEED])
        error = u_ref - float(s[0, U])
        ff = self.feedforward(u_ref)
        integral = self.speed_integral + error * self.dt
        if self.k_i_speed > 0:
            integral = float(np.clip(integral, -self.max_rpm / self.k_i_speed, self.max_rpm / self.k_i_speed))
        rpm = ff + self.k_p_speed * error + self.k_i_speed * integral
        saturated = (rpm > self.max_rpm and error > 0) or (rpm < 0.0 and error < 0)
        if not saturated:  # anti-windup: conditional integration
            self.speed_integral = integral
        else:
            rpm = ff + self.k_p_speed * error + self.k_i_speed * self.speed_integral
        return np.array([float(np.clip(rpm, 0.0, self.max_rpm)), fins[0], fins[1]])

    def act(self, obs: np.ndarray, info: Mapping[str, Any], setpoint: np.ndarray) -> np.ndarray:
        """The normalised action (3,) float32 for the coming period (its wall time is appended to
        :attr:`plan_seconds`).

        :param obs: the current observation (12,)
        :param info: the env's last info (unused)
        :param setpoint: ``[depth m, heading rad, speed m/s]``
        """
        t0 = time.perf_counter()
        action = self._mapping.physical_to_action(self.command(obs, setpoint))
        self.plan_seconds.append(time.perf_counter() - t0)
        return action

    def to_dict(self) -> dict[str, Any]:
        """The controller's settings (JSON-ready)."""
        return {"type": "PIDAutopilot", "dt": self.dt, "params": self.params.name, "pilot": self.pilot.to_dict(),
                "k_p_speed": self.k_p_speed, "k_i_speed": self.k_i_speed,
                "depth_integral_zone": self.depth_integral_zone, "trim_start": self.trim_start}
