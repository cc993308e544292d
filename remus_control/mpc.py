"""The receding-horizon controller: plan on a model every control period, apply the first action.

:class:`MPC` implements :class:`remus_control.controller.Controller`, so it steps any
``Remus100-v0``-like env (observation = the 12-state, ``info["command"]`` = the actuators
applied): each period it records the observation and the last applied command in its
:class:`~remus_control.backends.History`, scores candidate plans with ``objective`` on
``backend``'s predictions, lets ``planner`` (warm-started from the previous plan) pick one,
and returns that plan's first action. The wall time of each plan is in ``plan_seconds``.

Under the planner runs a pre-stabilising inner loop (``inner_loop``, default
:class:`~remus_control.feedback.RateDamping`): the planner chooses offsets a_t and what is
applied, in every prediction and on the vehicle, is ``clip(a_t + K s_t)`` (why, and what it
measured: :mod:`remus_control.feedback`). The objective's rate and effort terms see the
applied actions. ``inner_loop=None`` plans open-loop sequences.

The control period is the backend's sample time: a surrogate trained at 0.5 s plans (and must
be stepped) at 0.5 s; :func:`remus_control.episode.run_episode` is given that ``dt``.

Robustness (every candidate is checked against the objective's constraints,
:meth:`~remus_control.objective.TrackingObjective.violations`: the envelope, the pitch and depth
limits at ``chance_sigmas`` predicted standard deviations, the model's training velocity range):
a violating candidate's return is lowered by :data:`INFEASIBLE` (so the planner prefers any
feasible one); when the chosen plan still violates one, the step is flown by ``fallback``
(default: the PID autopilot, stepped every period so that its integrators are current) and
``fallbacks`` records ``(step, reason)``, the reason naming the violated constraints. A
variance penalty (``objective.uncertainty_weight > 0``) on a backend without variance is
refused. ``time_budget`` [s] stops the planner's iterations once that much of the step has
passed (the first iteration always runs).

The planned actions are kept in an action box: by default all of [-1, 1] for the true model
and the training commands' range for a surrogate (:meth:`SurrogateModel.command_box`: a
NARX model has no business being asked about fin angles it never saw).
"""

from __future__ import annotations

import time
from typing import Any, Mapping

import numpy as np

from remus_env.simulator import CRUISE_RPM, Remus100Simulator

from .backends import Backend, History, InnerLoop
from .controller import checked_inputs
from .feedback import RateDamping
from .objective import TrackingObjective
from .planners import CEM, MPPI, Planner

__all__ = ["MPC", "RATE_DAMPING", "PLANNERS", "INFEASIBLE", "make_mpc"]

#: the return lost by a candidate that violates a constraint
INFEASIBLE = 1e6

#: the command a plan starts from before its first warm start: cruise, fins at zero
CRUISE_COMMAND = (CRUISE_RPM, 0.0, 0.0)

#: the default inner loop (frozen: one instance serves every controller)
RATE_DAMPING = RateDamping()


class MPC:
    """Model predictive control on ``backend`` with ``planner`` and ``objective``.

    :param backend: what the candidates are scored on (:class:`~remus_control.backends.TrueModel`
        or :class:`~remus_control.backends.SurrogateModel`)
    :param planner: the optimiser (:class:`~remus_control.planners.CEM` or ``MPPI``)
    :param objective: the cost (:class:`~remus_control.objective.TrackingObjective`)
    :param name: name in reports (default ``"mpc-" + backend.name``)
    :param params: parameter set of the normalised <-> physical action mapping
    :param inner_loop: the state feedback under the planner (default rate damping; None: none)
    :param fallback: what flies a step whose every candidate violates a constraint (default
        :class:`~remus_control.autopilot.PIDAutopilot` at the backend's dt; None: fly the plan anyway)
    :param constrained: check the constraints (False: costs only, as before constraints existed)
    :param time_budget: planning seconds per step after which no further planner iteration
        starts (None: every iteration runs)
    :raises ValueError: a variance penalty on a backend without variance
    """

    def __init__(self, backend: Backend, planner: Planner, objective: "TrackingObjective | None" = None,
                 name: "str | None" = None, params: Any = None, inner_loop: "InnerLoop | None" = RATE_DAMPING,
                 fallback: Any = "pid", constrained: bool = True, time_budget: "float | None" = None) -> None:
        objective = objective or TrackingObjective()
        if objective.uncertainty_weight > 0 and not getattr(backend, "has_variance", False):
            raise ValueError(f"a variance penalty (uncertainty_weight={objective.uncertainty_weight:g}) needs a model "
                             f"with a predictive variance; {backend.name!r} predicts none here (a kind without "
                             f"variance, or variance=False): set uncertainty_weight=0")
        if time_budget is not None and not (np.isfinite(time_budget) and time_budget > 0):
            raise ValueError(f"time_budget must be a number of seconds > 0 or None, got {time_budget!r}")
        if isinstance(fallback, str):
            if fallback != "pid":
                raise ValueError(f"fallback must be 'pid', a controller or None, got {fallback!r}")
            from .autopilot import PIDAutopilot

            fallback = PIDAutopilot(backend.dt, params=params)
        self.fallback = fallback
        self.constrained = bool(constrained)
        self.time_budget = time_budget
        #: (step, reason) of every step flown by the fallback
        self.fallbacks: list[tuple[int, str]] = []
        self.backend = backend
        self.inner_loop = inner_loop
        self.planner = planner
        self.objective = objective
        self.name = name or f"mpc-{backend.name}"
        self._mapping = Remus100Simulator(1, backend.dt, params=params)  # the action <-> command mapping
        self.dt = backend.dt
        self.history = History()
        self.plan_seconds: list[float] = []
        self.plan: "np.ndarray | None" = None
        self._previous = np.zeros(3)
        self._fresh = True

    def _normalised(self, command: Any) -> np.ndarray:
        return self._mapping.physical_to_action(np.asarray(command, dtype=np.float64)).astype(np.float64)

    def reset(self, obs: np.ndarray, info: Mapping[str, Any]) -> None:
        """Start at ``obs`` with ``info["command"]`` held before it; the planner forgets its warm start."""
        self.history.start(np.asarray(obs, dtype=np.float64), np.asarray(info["command"], dtype=np.float64))
        self._previous = self._normalised(info["command"])
        self.planner.reset(np.clip(self._previous, self.planner.low, self.planner.high))
        self.plan_seconds = []
        self.plan = None
        self._fresh = True
        self.fallbacks = []
        self._step = 0
        if self.fallback is not None:
            self.fallback.reset(obs, info)

    def act(self, obs: np.ndarray, info: Mapping[str, Any], setpoint: np.ndarray) -> np.ndarray:
        """Plan from ``obs`` (after the interval whose applied command is ``info["command"]``) and
        return the first action (3,) float32 of the plan."""
        t0 = time.perf_counter()
        obs, sp = checked_inputs(obs, setpoint)
        if not self._fresh:  # a new sample (the first act plans from the one reset saw)
            self.history.append(obs, np.asarray(info["command"], dtype=np.float64))
            self._previous = self._normalised(info["command"])
        self._fresh = False
        previous, objective, backend, history = self._previous, self.objective, self.backend, self.history
        inner, dt, constrained = self.inner_loop, self.dt, self.constrained
        box_of = getattr(backend, "velocity_box", None)  # a backend without one is trusted everywhere
        box = box_of() if constrained and box_of is not None else None

        def violated(pred: Any) -> dict[str, np.ndarray]:
            return objective.violations(pred.states, pred.alive, dt, pred.std, box)

        def score(actions: np.ndarray) -> np.ndarray:
            pred = backend.predict(history, actions, inner)
            ret = objective.returns(pred.states, pred.alive, pred.actions, previous, sp, pred.std_scaled)
            if constrained:
                bad = np.logical_or.reduce(list(violated(pred).values()))
                ret = ret - INFEASIBLE * bad
            return ret

        fallback_action = None if self.fallback is None else self.fallback.act(obs, info, sp)
        self.planner.deadline = None if self.time_budget is None else t0 + self.time_budget
        self.plan = self.planner.plan(score)
        action = self.plan[0] if inner is None else self.plan[0] + inner(obs[None])[0]
        if constrained and fallback_action is not None and self.planner.last_return <= -0.5 * INFEASIBLE:
            pred = backend.predict(history, self.plan[None], inner)
            reasons = [name for name, bad in violated(pred).items() if bad[0]]
            self.fallbacks.append((self._step, "every candidate violates: " + ", ".join(reasons or ["(rescored ok)"])))
            action = np.asarray(fallback_action, dtype=np.float64)
        self._step += 1
        self.plan_seconds.append(time.perf_counter() - t0)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


#: the planners :func:`make_mpc` builds, by name
PLANNERS = ("cem", "mppi")


def make_mpc(backend: Backend, *, planner: str = "cem", horizon: int = 24, candidates: int = 256, iterations: int = 3,
             objective: "TrackingObjective | None" = None, seed: int = 0, params: Any = None,
             inner_loop: "InnerLoop | None" = RATE_DAMPING, name: "str | None" = None, fallback: Any = "pid",
             constrained: bool = True, time_budget: "float | None" = None, fin_step_deg: "float | None" = None,
             **planner_kwargs: Any) -> MPC:
    """The benchmark's MPC on ``backend``: the planner over the backend's action box (its first
    plan starts from the command held at :meth:`MPC.reset`, cruise before that).

    The box is all of [-1, 1] for the true model, and the commands of a surrogate's training
    data (:meth:`~remus_control.backends.SurrogateModel.command_box`) for a learned model.

    :param backend: :class:`~remus_control.backends.TrueModel` or ``SurrogateModel``
    :param planner: ``"cem"`` (:class:`~remus_control.planners.CEM`) or ``"mppi"``
    :param horizon: planning horizon [steps of the backend's dt]
    :param candidates: candidate sequences per iteration
    :param iterations: planner iterations per control step
    :param objective: the cost (default :class:`~remus_control.objective.TrackingObjective`)
    :param seed: the planner's seed
    :param params: parameter set of the action mapping
    :param inner_loop: the feedback under the planner (see :class:`MPC`)
    :param name: report name (default ``"mpc-" + backend.name``)
    :param fallback: see :class:`MPC`
    :param constrained: see :class:`MPC`
    :param time_budget: see :class:`MPC`
    :param fin_step_deg: the planner's rate limit on the fins [deg per step] (the planner's
        ``max_step``, the propeller free; None: no limit): the planned fin offsets change by at most
        this much per step, the applied fins by that plus the inner loop's change
    :param planner_kwargs: passed to the planner (e.g. ``elites``, default min(25, candidates / 4) for
        CEM; ``noise_beta``, ``temperature``)
    """
    if planner not in PLANNERS:
        raise ValueError(f"unknown planner {planner!r}; known: {PLANNERS}")
    mapping = Remus100Simulator(1, backend.dt, params=params)
    lo, hi = backend.command_box()
    low, high = mapping.physical_to_action(lo).astype(float), mapping.physical_to_action(hi).astype(float)
    if planner == "cem":  # 25 elites of 256 (about 10 %), fewer for small populations
        planner_kwargs.setdefault("elites", max(1, min(25, candidates // 4)))
    if fin_step_deg is not None:
        if not (np.isfinite(fin_step_deg) and fin_step_deg > 0):
            raise ValueError(f"fin_step_deg must be a number of degrees > 0 or None, got {fin_step_deg!r}")
        fin = float(mapping.physical_to_action(np.array([0.0, np.radians(fin_step_deg), 0.0]))[1])
        planner_kwargs["max_step"] = np.array([np.inf, fin, fin])
    cls = CEM if planner == "cem" else MPPI
    opt = cls(horizon, candidates, low, high, iterations=iterations, seed=seed,
              nominal=mapping.physical_to_action(np.array(CRUISE_COMMAND)).astype(float), **planner_kwargs)
    return MPC(backend, opt, objective, name=name, params=params, inner_loop=inner_loop, fallback=fallback,
               constrained=constrained, time_budget=time_budget)
