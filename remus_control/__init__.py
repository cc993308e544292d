"""Model-based control of the REMUS 100: planners, the receding-horizon controller and its baselines.

Data flow (``docs/design.md``): a :class:`~remus_control.schedules.Schedule` gives set-points
``[depth, heading, speed]``; a :class:`~remus_control.controller.Controller` turns observations
into actions: :class:`~remus_control.autopilot.PIDAutopilot` (the cascaded PID baseline) or
:class:`~remus_control.mpc.MPC`, which scores candidate plans of a
:mod:`~remus_control.planners` optimiser (CEM / iCEM, MPPI) with one
:class:`~remus_control.objective.TrackingObjective` on a backend
(:class:`~remus_control.backends.TrueModel`: the first-principles model;
:class:`~remus_control.backends.SurrogateModel`: any learned model through
:func:`surrogates.rollout.rollout`); :func:`~remus_control.episode.run_episode` steps it on
``Remus100-v0`` and :mod:`~remus_control.metrics` scores the episode.

Nothing here imports torch until a :class:`~remus_control.backends.SurrogateModel` is made.
"""

from __future__ import annotations

from .autopilot import PIDAutopilot
from .backends import History, Prediction, SurrogateModel, TrueModel
from .controller import SETPOINT_NAMES, Controller
from .episode import Episode, run_episode
from .mpc import MPC
from .objective import TrackingObjective
from .planners import CEM, MPPI, Planner
from .schedules import Schedule, quick_schedule, standard_schedules

__all__ = ["CEM", "MPPI", "MPC", "Controller", "Episode", "History", "PIDAutopilot", "Planner", "Prediction",
           "SETPOINT_NAMES", "Schedule", "SurrogateModel", "TrackingObjective", "TrueModel", "quick_schedule",
           "run_episode", "standard_schedules"]
