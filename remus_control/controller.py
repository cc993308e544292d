"""The controller contract: what steps a ``Remus100-v0``-like env towards set-points.

A set-point is a (3,) array ``[depth z_ref (m, down), heading psi_ref (rad), speed u_ref
(m/s, surge through the water)]``, the order of :data:`SETPOINT_NAMES`. A controller sees
what an env gives (the observation, the 12-state ``[u v w p q r x y z phi theta psi]``, and
``info["command"]``, the actuators applied over the last interval) and returns a normalised
action (3,) in [-1, 1] (``[propeller, rudder, stern plane]``, as ``Remus100-v0``'s action
space). Both the PID autopilot (:mod:`remus_control.autopilot`) and the receding-horizon
controller (:mod:`remus_control.mpc`) implement it; :func:`remus_control.episode.run_episode`
steps any of them through an env.
"""

from __future__ import annotations

from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np

__all__ = ["Controller", "SETPOINT_NAMES", "DEPTH", "HEADING", "SPEED"]

#: the set-point vector's entries
SETPOINT_NAMES = ("depth", "heading", "speed")
DEPTH, HEADING, SPEED = range(3)


@runtime_checkable
class Controller(Protocol):
    """Anything that turns observations and set-points into actions, one control period at a time.

    ``plan_seconds`` holds the wall time of each :meth:`act` call since the last :meth:`reset`
    (0 for controllers that do not plan).
    """

    name: str
    plan_seconds: list[float]

    def reset(self, obs: np.ndarray, info: Mapping[str, Any]) -> None:
        """Start an episode at the env's first observation (12,) and reset ``info``
        (``info["command"]``: the actuators held before the start)."""

    def act(self, obs: np.ndarray, info: Mapping[str, Any], setpoint: np.ndarray) -> np.ndarray:
        """The normalised action (3,) for the coming interval.

        :param obs: the current observation (12,)
        :param info: the env's info of the last step (or of the reset): ``info["command"]`` is
            the [rpm, delta_r, delta_s] applied over the interval that just ended
        :param setpoint: [depth m, heading rad, speed m/s] to track
        """
