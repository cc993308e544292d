"""The pre-stabilising inner loop under the planners: rate damping on the fins.

The REMUS 100 is open-loop unstable in sway-yaw (the Munk moment; about +1 s^-1 at cruise) and
lightly damped in pitch. A sampling planner that picks open-loop fin sequences over a 12 s
horizon fights that instability with random samples: every small difference early in a
sequence is amplified about e^12 by its end, the returns are dominated by the unstable mode,
and the first action (the one applied) is close to random. Measured on the true model
(CEM, 256 x 3 per step, 24 steps, the first 120 s of ``"depth_heading"``): mean |heading
error| 5-8 deg over the second half of each segment, against 0.9 deg for the PID autopilot;
more samples help slowly (1024 x 10: 4.2 deg) and a shorter horizon trades heading for depth
(12 steps: 2 deg, but the 10 m dive is then planned too late, 2.9 m off).

The remedy is the closed-loop prediction paradigm of MPC (Rossiter, Kouvaritakis & Rice 1998,
"A numerically robust state-space approach to stable-predictive control strategies"): the
planner chooses offsets a_t, and what is applied -- in the predictions and on the vehicle --
is a_t + K s_t with K a fixed stabilising feedback::

    delta_r = g(u) k_r r        (yaw-rate damping, the heading loop's inner term)
    delta_s = g(u) k_q q        (pitch-rate damping, the depth loop's inner term)

the inner terms of :class:`remus_env.collect.DepthHeadingAutopilot` (k_r = k_q = 2 s), without
its set-point terms, gain-scheduled on the surge speed as the autopilot is
(:meth:`remus_env.control_data.ScheduledAutopilot.gain`, g = (1.54 m/s / u)^2 clipped: the fin
forces go with u^2). The planner still decides where to go; the damping only keeps each
sampled trajectory from diverging. With it the same planner holds 0.6 deg and 0.04-0.12 m on
the true model. Unscheduled, the damping was too strong at 1.9 m/s with the 0.5 s hold: the
heading oscillated by +/-6 deg (std 2.6 deg) where the PID held a steady 1.3 deg offset. The
propeller gets no feedback.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from remus_env.control_data import ScheduledAutopilot
from remus_env.numbers import finite_real
from remus_env.params import resolve_params
from remus_env.state import Q, R

__all__ = ["RateDamping"]


@dataclass(frozen=True)
class RateDamping:
    """Fin feedback on the body rates, in normalised actions: ``(n, 12) states -> (n, 3)``.

    :param k_r: rudder per yaw rate [rad per rad/s] (delta_r = k_r r; +delta_r turns the nose to port)
    :param k_q: stern plane per pitch rate [rad per rad/s] (delta_s = k_q q; +delta_s: nose down)
    :param max_fin: the fin limit of the action mapping [rad] (default: the Appendix B 13.6 deg)
    :param schedule: the speed schedule g(u) of the gains (its :meth:`gain`); None: g = 1
    """

    k_r: float = 2.0
    k_q: float = 2.0
    max_fin: float = float(resolve_params(None).max_fin)
    schedule: "ScheduledAutopilot | None" = field(default_factory=ScheduledAutopilot)

    def __post_init__(self) -> None:
        for name in ("k_r", "k_q", "max_fin"):
            value = finite_real(getattr(self, name))
            if value is None or value < 0:
                raise ValueError(f"RateDamping.{name} must be a finite number >= 0, got {getattr(self, name)!r}")
        if self.max_fin <= 0:
            raise ValueError(f"RateDamping.max_fin must be > 0, got {self.max_fin!r}")

    def __call__(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        if s.ndim < 1 or s.shape[-1] != 12:
            raise ValueError(f"states must have shape (..., 12), got {s.shape}")
        flat = s.reshape(-1, 12)
        g = 1.0 if self.schedule is None else self.schedule.gain(flat)
        out = np.zeros((len(flat), 3))
        out[:, 1] = g * self.k_r * flat[:, R] / self.max_fin
        out[:, 2] = g * self.k_q * flat[:, Q] / self.max_fin
        return out.reshape(s.shape[:-1] + (3,))

    def to_dict(self) -> dict[str, Any]:
        return {"type": "RateDamping", "k_r": self.k_r, "k_q": self.k_q, "max_fin": self.max_fin,
                "schedule": None if self.schedule is None else self.schedule.to_dict()}
