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

__all__ = ["Controller", "SETPOINT_NAMES", "DEPTH", "HEADING", "SPEED", "checked_inputs"]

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


def checked_inputs(obs: Any, setpoint: Any) -> tuple[np.ndarray, np.ndarray]:
    """``obs`` (12,) and ``setpoint`` (3,) as float64 arrays, checked: every controller's :meth:`act`
    calls it first, so a NaN set-point is an error naming it, not a silently bad plan.

    :raises ValueError: a wrong shape or a non-finite entry, naming which
    """
    o = np.asarray(obs, dtype=np.float64)
    sp = np.asarray(setpoint, dtype=np.float64)
    if o.shape != (12,) or not np.isfinite(o).all():
        raise ValueError(f"obs must be 12 finite numbers (the state), got shape {o.shape}: {o.tolist()}"[:300])
    if sp.shape != (3,) or not np.isfinite(sp).all():
        raise ValueError(f"setpoint must be 3 finite numbers [depth m, heading rad, speed m/s], got {sp.tolist()}")
    return o, sp
