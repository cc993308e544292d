"""The planners' objective: one cost for every model the controller plans on.

:class:`TrackingObjective` scores predicted trajectories, whatever predicted them (the
first-principles simulator or a learned surrogate, see :mod:`remus_control.backends`): per
step t of a candidate's horizon, with e_z = z - z_ref, e_psi = wrap(psi - psi_ref),
e_u = u - u_ref and the normalised actions a_t::

    c_t = w_depth huber(e_z / depth_scale) + w_heading huber(e_psi / heading_scale)
          + w_speed huber(e_u / speed_scale)                          # the set-point terms
          + pitch_weight max(|theta| - pitch_limit, 0) / 1 deg         # soft pitch limit
          + rate_weight |a_t - a_t-1|^2                                 # action-rate smoothing
          + effort_weight (a_rudder^2 + a_stern^2) / 2                 # the task's fin-effort term
          + fin_rate_weight sum_fins max(|d fin_t| - fin_rate_target, 0) / 1 deg   # fin chatter
          + uncertainty_weight mean(std_scaled_t)                       # where the model is unsure

    huber(e) = e^2 for |e| < 1, else 2 |e| - 1

and a candidate that leaves the task's envelope (surfaced, deeper than 100 m, |pitch| > 30 deg,
a blown-up state) pays ``terminal_cost`` instead of the state terms for that step and each one
after it (the rate and effort terms of its actions still count). The return is
``-sum_t c_t``. Quadratic near the set-point (smooth holding), linear far from it (no runaway
aggression for a 15 m depth change); the soft pitch limit keeps plans inside the attitude
range the identification data cover and away from the 30 deg abort.

Constraints (:meth:`TrackingObjective.violations`), hard, apart from the costs: a candidate
violates them when, at any step of its horizon, it has left the envelope, its pitch exceeds
``pitch_max`` by the chance bound ``|theta| + k sigma_theta``, its depth leaves
[``depth_min``, ``depth_max``] by ``z -/+ k sigma_z`` (k = ``chance_sigmas``, 2: about 95 %
one-sided per step), or (given a velocity box) a predicted velocity leaves the model's training
range by more than ``data_margin`` of that range. sigma_theta and sigma_z come from the model's
(calibrated) velocity std along the horizon, the integration of independent per-step errors
(a random walk) plus the depth drift of the pitch error at the surge speed::

    sigma_theta_t = dt sqrt(sum_{k<=t} sigma_q,k^2)
    sigma_z_t     = dt sqrt(sum_{k<=t} sigma_w,k^2) + dt sum_{k<=t} u_k sigma_theta,k

a first-order bound (kinematics linearised about level flight, the pitch error fully correlated
in its effect on depth: conservative). The margins apply over the first ``chance_steps`` steps
(4 s at 0.5 s), the part of a plan flown before several replans correct it; beyond them the
limits hold on the mean (a horizon-calibrated std at 12 s is of the size of the whole envelope
and would leave no candidate). A model without variance gets sigma = 0: its constraints hold on
the mean.

The effort term is the one of :class:`remus_env.tasks.DepthHeadingTask` (its depth and
heading terms are the set-point terms above, made sharper near zero: the task's linear reward
would leave a planner indifferent to the last metre). The uncertainty term uses the model's
velocity std in its training-scaled units (every velocity's training range is [-1, 1]), so one
weight serves all six outputs; a model without variance (or the true model) has no such term.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from remus_env.numbers import finite_real
from remus_env.state import PSI, THETA, U, Z
from remus_env.tasks import wrap_angle

from .controller import DEPTH, HEADING, SPEED

__all__ = ["TrackingObjective", "huber"]


def huber(e: np.ndarray) -> np.ndarray:
    """e^2 for |e| < 1, else 2 |e| - 1 (quadratic near zero, linear beyond, continuous slope)."""
    a = np.abs(e)
    return np.where(a < 1.0, a * a, 2.0 * a - 1.0)


@dataclass(frozen=True)
class TrackingObjective:
    """Depth, heading and speed tracking cost of predicted trajectories (see the module docstring).

    :param depth_scale: depth error of one unit of cost [m]
    :param heading_scale: heading error of one unit of cost [rad]
    :param speed_scale: surge-speed error of one unit of cost [m/s]
    :param w_depth: weight of the depth term
    :param w_heading: weight of the heading term
    :param w_speed: weight of the speed term
    :param pitch_limit: soft pitch limit [rad]
    :param pitch_weight: cost per degree of pitch beyond the limit
    :param rate_weight: weight of the squared change of the normalised actions per step
    :param effort_weight: weight of the fin effort (the task's 0.05)
    :param uncertainty_weight: weight of the mean scaled std of the predicted velocities
    :param terminal_cost: cost of each step at or after leaving the envelope
    :param fin_rate_weight: cost per degree of fin change per step beyond ``fin_rate_target_deg``
    :param fin_rate_target_deg: the fin change per step that costs nothing [deg]
    :param fin_range_deg: the fin angle of one normalised action unit [deg] (the fins' 13.6 deg)
    :param pitch_max: the hard (chance-constrained) pitch limit [rad]
    :param depth_min: the hard shallowest depth [m]
    :param depth_max: the hard deepest depth [m]
    :param chance_sigmas: k, the constraints' margin in predicted standard deviations
    :param data_margin: how far a predicted velocity may leave the training range, as a share of it
    :param chance_steps: the steps of the horizon the chance margins apply to (beyond them the
        pitch and depth limits hold on the mean)
    """

    depth_scale: float = 0.5
    heading_scale: float = math.radians(10.0)
    speed_scale: float = 0.1
    w_depth: float = 1.0
    w_heading: float = 1.0
    w_speed: float = 0.5
    pitch_limit: float = math.radians(15.0)
    pitch_weight: float = 1.0
    rate_weight: float = 0.3
    effort_weight: float = 0.05
    uncertainty_weight: float = 0.0
    terminal_cost: float = 100.0
    fin_rate_weight: float = 0.0
    fin_rate_target_deg: float = 1.0
    fin_range_deg: float = 13.6
    pitch_max: float = math.radians(25.0)
    depth_min: float = 0.5
    depth_max: float = 99.0
    chance_sigmas: float = 2.0
    data_margin: float = 0.1
    chance_steps: float = 8.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = finite_real(getattr(self, f.name))
            if value is None:
                raise ValueError(f"TrackingObjective.{f.name} must be a finite number, got {getattr(self, f.name)!r}")
            positive = f.name.endswith("_scale") or f.name in ("pitch_limit", "fin_range_deg", "pitch_max")
            if (value <= 0.0) if positive else (value < 0.0):
                raise ValueError(f"TrackingObjective.{f.name} must be {'> 0' if positive else '>= 0'}, got {value!r}")

    def step_costs(self, states: np.ndarray, alive: np.ndarray, actions: np.ndarray, previous: np.ndarray,
                   setpoint: np.ndarray, std_scaled: "np.ndarray | None" = None) -> np.ndarray:
        """Per-step costs (C, H) of C candidates.

        :param states: predicted states (C, H, 12) after each action
        :param alive: (C, H) True where the candidate is still inside the envelope after step t
        :param actions: the normalised actions (C, H, 3)
        :param previous: the normalised action applied before the plan (3,)
        :param setpoint: [depth m, heading rad, speed m/s]
        :param std_scaled: the model's predicted velocity std (C, H, 6) in scaled units, or None
        """
        e_z = (states[..., Z] - setpoint[DEPTH]) / self.depth_scale
        e_psi = wrap_angle(states[..., PSI] - setpoint[HEADING]) / self.heading_scale
        e_u = (states[..., U] - setpoint[SPEED]) / self.speed_scale
        cost = self.w_depth * huber(e_z) + self.w_heading * huber(e_psi) + self.w_speed * huber(e_u)
        cost += self.pitch_weight * np.maximum(np.abs(states[..., THETA]) - self.pitch_limit, 0.0) / math.radians(1.0)
        if std_scaled is not None and self.uncertainty_weight:
            cost += self.uncertainty_weight * std_scaled.mean(axis=-1)
        cost = np.where(alive, np.nan_to_num(cost, nan=self.terminal_cost, posinf=self.terminal_cost),
                        self.terminal_cost)
        steps = np.concatenate([np.broadcast_to(previous, (actions.shape[0], 1, actions.shape[2])), actions], axis=1)
        cost += self.rate_weight * (np.diff(steps, axis=1) ** 2).sum(axis=2)
        cost += self.effort_weight * 0.5 * (actions[..., 1] ** 2 + actions[..., 2] ** 2)
        if self.fin_rate_weight:
            fin_rate = np.abs(np.diff(steps[..., 1:], axis=1)) * self.fin_range_deg
            cost += self.fin_rate_weight * np.maximum(fin_rate - self.fin_rate_target_deg, 0.0).sum(axis=2)
        return cost

    def chance_sigmas_of(self, states: np.ndarray, std: "np.ndarray | None", dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(sigma_theta, sigma_z), each (C, H), of the module docstring (zeros without ``std``).

        :param states: predicted states (C, H, 12)
        :param std: the predicted velocity std (C, H, 6) in physical units, or None
        :param dt: the sample time [s]
        """
        if std is None:
            zeros = np.zeros(states.shape[:2])
            return zeros, zeros
        sigma_theta = dt * np.sqrt(np.cumsum(std[..., 4] ** 2, axis=1))
        sigma_z = dt * np.sqrt(np.cumsum(std[..., 2] ** 2, axis=1))
        sigma_z = sigma_z + dt * np.cumsum(np.abs(states[..., U]) * sigma_theta, axis=1)
        return sigma_theta, sigma_z

    def violations(self, states: np.ndarray, alive: np.ndarray, dt: float, std: "np.ndarray | None" = None,
                   velocity_box: "tuple[np.ndarray, np.ndarray] | None" = None) -> dict[str, np.ndarray]:
        """Which candidates violate each constraint (module docstring): ``{name: (C,) bool}`` for
        ``envelope``, ``pitch``, ``depth`` and ``data_range``.

        :param states: predicted states (C, H, 12)
        :param alive: (C, H) inside the envelope after each step
        :param dt: the sample time [s]
        :param std: the predicted velocity std (C, H, 6) in physical units, or None
        :param velocity_box: the (6,) low and high of the training velocities, or None
        """
        k = self.chance_sigmas
        sigma_theta, sigma_z = self.chance_sigmas_of(states, std, dt)
        near = np.arange(states.shape[1]) < self.chance_steps
        sigma_theta, sigma_z = sigma_theta * near, sigma_z * near
        with np.errstate(invalid="ignore"):
            pitch = np.abs(states[..., THETA]) + k * sigma_theta > self.pitch_max
            z = states[..., Z]
            depth = (z - k * sigma_z < self.depth_min) | (z + k * sigma_z > self.depth_max)
            out = {"envelope": ~alive[:, -1], "pitch": (pitch & alive).any(axis=1),
                   "depth": (depth & alive).any(axis=1)}
            if velocity_box is None:
                out["data_range"] = np.zeros(len(states), dtype=bool)
            else:
                lo, hi = (np.asarray(b, dtype=float) for b in velocity_box)
                pad = self.data_margin * (hi - lo)
                v = states[..., :6]
                outside = ((v < lo - pad) | (v > hi + pad)).any(axis=2)
                out["data_range"] = (outside & alive).any(axis=1)
        return out

    def returns(self, states: np.ndarray, alive: np.ndarray, actions: np.ndarray, previous: np.ndarray,
                setpoint: np.ndarray, std_scaled: "np.ndarray | None" = None) -> np.ndarray:
        """Returns (C,) to maximise: ``-sum_t c_t`` (arguments as :meth:`step_costs`)."""
        return -self.step_costs(states, alive, actions, previous, setpoint, std_scaled).sum(axis=1)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
