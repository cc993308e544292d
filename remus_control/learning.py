"""Learn to control from little data: the model-based loop (fit, plan on the vehicle, add, refit).

:func:`learn_to_control` starts from a few minutes of closed-loop identification data
(:func:`remus_env.control_data.collect_control`: the autopilot with fin and propeller
perturbations; 5 min by default) and then iterates::

    fit the surrogate on all data so far  ->  run the MPC on the vehicle (Remus100-v0) through
    the task's schedule  ->  score that episode  ->  add its record to the data

so each point of the learning curve is the tracking of an episode run with a model fitted only
on the data recorded before it (the vehicle minutes on the curve's x axis). The episodes are
the task itself (as in PETS and the model-based RL literature): the loop's data come from the
manoeuvres it has to fly, which is what a user with a vehicle would do.

Refits: the grey-box starts its coefficient identification at the previous fit's coefficients
(its warm start, ``model.warm_start()``: the grey-box's ``nominal`` = the identified set);
other kinds are refitted from scratch (the registry has no warm start for networks or GPs; on
these data sizes a refit takes seconds to a minute).

The PID autopilot on the same schedule is the reference line (:func:`pid_reference`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from remus_env.dataset import Dataset

from .autopilot import PIDAutopilot
from .backends import SurrogateModel
from .episode import Episode, run_episode
from .metrics import tracking_metrics
from .mpc import make_mpc
from .schedules import Schedule

__all__ = ["LearningPoint", "episode_dataset", "learn_to_control", "pid_reference", "KINDS"]

#: model kinds the loop trains (grey-box: physics with identified coefficients plus a GP residual;
#: rnn1 / mogp_fitc: pure data)
KINDS = ("greybox", "rnn1", "mogp_fitc")

#: the numbers of a point of the curve (from :func:`remus_control.metrics.tracking_metrics`)
CURVE_KEYS = ("return", "depth_abs_error_m", "heading_abs_error_deg", "speed_abs_error_mps", "max_abs_pitch_deg")


@dataclass
class LearningPoint:
    """One iteration: the model fitted on ``vehicle_minutes`` of data and the episode it flew.

    :param iteration: 0 for the model of the initial data
    :param vehicle_minutes: minutes of vehicle data the model was fitted on
    :param samples: their samples
    :param train_seconds: the fit's wall time
    :param metrics: :func:`~remus_control.metrics.tracking_metrics` of the episode
    """

    iteration: int
    vehicle_minutes: float
    samples: int
    train_seconds: float
    metrics: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"iteration": self.iteration, "vehicle_minutes": self.vehicle_minutes, "samples": self.samples,
                "train_seconds": self.train_seconds, **{k: self.metrics.get(k) for k in CURVE_KEYS},
                "termination": self.metrics.get("termination", "")}


def episode_dataset(episode: Episode, sample_time: float, name: str, seed: int = 0) -> Dataset:
    """The record of an episode as a training :class:`~remus_env.dataset.Dataset`: the states
    s_0 .. s_N-1 and the commands applied over [t_k, t_k+1) (``episode.commands[k + 1]``).

    :param episode: the run
    :param sample_time: its control period [s]
    :param name: the record's name
    :param seed: recorded in the metadata
    """
    n = episode.steps
    t = np.asarray(episode.t[:n], dtype=np.float64)
    commands = np.asarray(episode.commands[1:n + 1], dtype=np.float64)
    states = np.asarray(episode.states[:n], dtype=np.float64)
    meta = {"name": name, "title": f"{episode.controller} on {episode.schedule}", "family": "mpc",
            "sample_time": float(sample_time), "control_period": float(sample_time), "mode": "control",
            "seed": int(seed), "controller": episode.controller, "schedule": episode.schedule,
            "commands": "applied actuator values (saturated), held over [t_k, t_k+1)",
            "initial_state": states[0].tolist() if n else None, "terminated": episode.termination or None}
    return Dataset(t, commands, states, meta, commands.copy())


def _minutes(data: Sequence[Dataset], sample_time: float) -> float:
    return sum(len(d) for d in data) * sample_time / 60.0


def fit_model(kind: str, data: Sequence[Dataset], *, nominal: Any, previous: Any = None, seed: int = 0,
              settings: "dict[str, Any] | None" = None) -> Any:
    """A ``kind`` model fitted on ``data`` (:func:`surrogates.training.train`: the kind's
    ``"planning"`` regressors, one lag of each and the attitude, and its ``"loop"`` budget).

    :param kind: one of :data:`KINDS`
    :param data: the records
    :param nominal: the grey-box's given parameter set (ignored by other kinds; None: the
        ``"loop"`` budget's, every coefficient off by +/-30 %)
    :param previous: the previous iteration's model: the grey-box's identification starts at its
        coefficients
    :param seed: the model's seed
    :param settings: registry settings overriding the defaults
    """
    from surrogates import registry
    from surrogates.training import train

    if kind not in KINDS:
        raise ValueError(f"unknown kind {kind!r}; the loop trains {KINDS}")
    base: dict[str, Any] = {}
    if previous is not None:  # the kind's warm start (the grey-box: the previous iteration's coefficients)
        base = previous.warm_start()
    elif nominal is not None and "nominal" in registry.get(kind).settings:
        base = {"nominal": nominal}
    return train(kind, list(data), narx="planning", budget="loop", settings={**base, **(settings or {})}, seed=seed)


def pid_reference(schedule: Schedule, sample_time: float = 0.5) -> dict[str, Any]:
    """The PID autopilot's tracking of ``schedule`` (the curve's reference line)."""
    return tracking_metrics(run_episode(PIDAutopilot(sample_time), schedule, sample_time), schedule)


def learn_to_control(schedule: Schedule, *, kind: str = "greybox", initial_seconds: float = 300.0,
                     iterations: int = 5, sample_time: float = 0.5, seed: int = 0, nominal: Any = None,
                     settings: "dict[str, Any] | None" = None, mpc: "dict[str, Any] | None" = None,
                     callback: "Callable[[LearningPoint], None] | None" = None) -> list[LearningPoint]:
    """Run the loop (module docstring) and return its learning curve.

    :param schedule: the task the vehicle flies each iteration
    :param kind: the surrogate kind (:data:`KINDS`)
    :param initial_seconds: seconds of initial identification data (one closed-loop record)
    :param iterations: episodes flown (= points of the curve)
    :param sample_time: the control period [s]
    :param seed: seeds the initial data, the models and the planners
    :param nominal: the grey-box's given parameter set (default: the ``"loop"`` budget's, every
        coefficient off by +/-30 %, ``perturbed:0.3:1``, :func:`surrogates.greybox.nominal_from_spec`)
    :param settings: registry settings of the model (budgets)
    :param mpc: :func:`~remus_control.mpc.make_mpc` keyword arguments (planner, horizon,
        candidates, iterations)
    :param callback: called with each point as it is made (progress, saving)
    """
    from remus_env.control_data import collect_control

    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
    data: list[Dataset] = list(collect_control(1, sample_time=sample_time, record_seconds=initial_seconds, seed=seed))
    model: Any = None
    curve: list[LearningPoint] = []
    for i in range(iterations):
        t0 = time.perf_counter()
        model = fit_model(kind, data, nominal=nominal, previous=model, seed=seed + i, settings=settings)
        train_s = time.perf_counter() - t0
        controller = make_mpc(SurrogateModel(model), seed=seed + i, name=f"mpc-{kind}", **(mpc or {}))
        episode = run_episode(controller, schedule, sample_time)
        point = LearningPoint(i, _minutes(data, sample_time), sum(len(d) for d in data), train_s,
                              tracking_metrics(episode, schedule))
        curve.append(point)
        if callback is not None:
            callback(point)
        data.append(episode_dataset(episode, sample_time, f"mpc_{kind}_{i}", seed + i))
    return curve
