"""Batched model-based rollouts: many candidate action sequences through a learned model at once.

:func:`rollout` is the planners' API. It steps the machinery the surrogate envs step: the
vehicles of :class:`surrogates.surrogate_vehicles.SurrogateBatch` (one batched model prediction
per time step for all candidates, the pose from the exact kinematics) doing a task of
:mod:`remus_env.tasks` through :class:`remus_env.vehicle_env.TaskBatch` (set-points, rewards,
terminations). No Python loop runs over candidates.

Units: states, commands, means and covariances are physical (SI, rad, rpm); ``std_scaled`` is
in the model's scaled units (every velocity's training range is [-1, 1]).

``prepare_model`` (load and check a model once, for repeated calls) and ``SurrogateBatch`` live
in :mod:`surrogates.surrogate_vehicles` and are importable from here too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, cast

import numpy as np

from remus_env.tasks import Task
from remus_env.vehicle_env import TaskBatch

from .narx import N_OUT
from .surrogate_vehicles import BatchStep, PreparedModel, SurrogateBatch, prepare_model

__all__ = ["RolloutResult", "rollout", "PreparedModel", "SurrogateBatch", "prepare_model"]


# ----------------------------------------------------------------------------- rollout
@dataclass
class RolloutResult:
    """Rollouts of B candidates over T steps (physical units; ``std_scaled`` scaled).

    ``states`` (B, T + 1, 12) including the start; ``means`` (B, T, 6); ``variances`` /
    ``std_scaled`` (B, T, 6) and ``covariances`` (B, T, 6, 6) (None without variance);
    ``commands`` (B, T, 3) physical and ``actions`` (B, T, 3) normalised, as applied (the
    sequences plus any ``inner_loop`` feedback, clipped to [-1, 1]); ``rewards`` (penalised) and
    ``raw_rewards`` (B, T), zero after a candidate's termination; ``returns`` (B,);
    ``terminated`` (B,) bool; ``termination_step`` (B,) index of the step that ended it (T if
    none); ``termination`` (B,) reasons; ``terms`` the task's terms (each (B, T)). After
    termination a candidate's state is frozen.
    """

    states: np.ndarray
    means: np.ndarray
    variances: "np.ndarray | None"
    covariances: "np.ndarray | None"
    std_scaled: "np.ndarray | None"
    commands: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    raw_rewards: np.ndarray
    returns: np.ndarray
    terminated: np.ndarray
    termination_step: np.ndarray
    termination: np.ndarray
    terms: dict = field(default_factory=dict)


def rollout(model: Any, initial_states: np.ndarray, action_sequences: np.ndarray, propagation: str = "naive",
            task: "str | Task" = "free", setpoints: Any = None, history: "Mapping[str, Any] | None" = None,
            particles: int = 32, seed: int = 0, uncertainty_penalty: float = 0.0, max_std: "float | None" = None,
            variance: bool = True, params: Any = None,
            inner_loop: "Callable[[np.ndarray], np.ndarray] | None" = None, **kwargs: Any) -> RolloutResult:
    """Roll out B candidate action sequences through the learned model, all candidates per step at once.

    :param model: model directory, loaded model or :class:`PreparedModel` (prepare once when
        calling repeatedly: ``prepare_model(path)``)
    :param initial_states: (B, 12) or (12,) start states [u v w p q r x y z phi theta psi]
    :param action_sequences: (B, T, 3) normalised actions (clipped to [-1, 1])
    :param propagation: ``"naive"``, ``"mc"`` or ``"taylor"``
    :param task: task name or instance, for the rewards and terminations
    :param setpoints: the task's set-points: (B, m) or (m,) array, or a dict such as
        ``{"depth_setpoint": 12.0, "heading_setpoint": 0.5}``; None draws them with ``seed``
    :param history: recorded lag window shared by (or (B, m, .) per) candidates, as the env's
        ``reset(options={"history": ...})``; default a steady history at the start state
    :param particles: Monte Carlo particles per candidate
    :param seed: seeds the Monte Carlo draws (and set-points drawn when none are given)
    :param uncertainty_penalty: lambda of ``reward = raw_reward - lambda * mean(std_scaled)``
    :param max_std: terminate candidates whose max(std_scaled) exceeds it
    :param variance: naive only: False predicts means only (fast; no variances returned)
    :param params: parameter set of the action mapping
    :param inner_loop: a state feedback ``states (B, 12) -> (B, 3)`` added to each step's
        actions before they are applied, ``a_t = clip(action_sequences[:, t] + inner_loop(s_t),
        -1, 1)`` (a pre-stabilising loop under a planner, e.g.
        :class:`remus_control.feedback.RateDamping`); the states are the predicted means
    :param kwargs: passed to :class:`~surrogates.surrogate_vehicles.SurrogateBatch` (``lags``,
        ``dt``, ``feedback``, ``pose_step``, ``device``: where the model predicts, None where it is;
        ``calibrated=False``: the raw covariances of a calibrated model)
    """
    actions = np.asarray(action_sequences, dtype=np.float64)
    if actions.ndim != 3 or actions.shape[2] != 3:
        raise ValueError(f"action_sequences must have shape (B, T, 3), got {actions.shape}")
    if not np.isfinite(actions).all():
        raise ValueError("action_sequences contain NaN or inf")
    B, T, _ = actions.shape
    vehicles = SurrogateBatch(model, B, propagation, particles, params, uncertainty_penalty, max_std, variance,
                              **kwargs)
    batch = TaskBatch(vehicles, task)
    rng = np.random.default_rng(seed)
    vehicles.seed(rng)
    options: dict[str, Any] = {"state": np.broadcast_to(np.asarray(initial_states, dtype=np.float64), (B, 12))}
    if history is not None:
        options["history"] = history
    names = batch.task.setpoint_names
    if setpoints is not None:
        if isinstance(setpoints, Mapping):
            options.update({k: setpoints[k] for k in names if k in setpoints})
        else:
            sp = np.broadcast_to(np.asarray(setpoints, dtype=np.float64), (B, len(names)))
            options.update({name: sp[:, i] for i, name in enumerate(names)})
    batch.start(np.arange(B), rng, options)

    states = np.empty((B, T + 1, 12))
    states[:, 0] = vehicles.state
    means = np.empty((B, T, N_OUT))
    commands = np.empty((B, T, 3))
    applied = np.empty((B, T, 3))
    rewards = np.zeros((B, T))
    raw = np.zeros((B, T))
    has_cov = vehicles.variance
    cov = np.zeros((B, T, N_OUT, N_OUT)) if has_cov else None
    std = np.zeros((B, T, N_OUT)) if has_cov else None
    terms: dict[str, np.ndarray] = {}
    alive = np.ones(B, dtype=bool)
    step_at = np.full(B, T)
    reasons = np.full(B, "", dtype=object)
    for t in range(T):
        a_t = actions[:, t] if inner_loop is None else actions[:, t] + np.asarray(inner_loop(vehicles.state), float)
        applied[:, t] = a_t = np.clip(a_t, -1.0, 1.0)
        out = batch.advance(a_t)
        step = cast(BatchStep, out.step)
        frozen = ~alive
        if frozen.any():  # ended candidates keep their terminal state
            vehicles.state[frozen] = states[frozen, t]
        states[:, t + 1] = vehicles.state
        means[:, t] = np.where(alive[:, None], step.mean, means[:, t - 1] if t else step.mean)
        commands[:, t] = step.command
        rewards[alive, t] = out.rewards[alive]
        raw[alive, t] = out.raw_rewards[alive]
        if cov is not None and std is not None:
            cov[:, t] = step.cov
            std[:, t] = step.std_scaled
        for key, value in out.terms.items():
            terms.setdefault(key, np.zeros((B, T)))[:, t] = value
        ended = alive & (out.reasons != "")
        step_at[ended] = t
        reasons[ended] = out.reasons[ended]
        alive &= ~ended
    variances = np.diagonal(cov, axis1=2, axis2=3).copy() if cov is not None else None
    return RolloutResult(states, means, variances, cov, std, commands, applied, rewards, raw, rewards.sum(axis=1),
                         step_at < T, step_at, reasons, terms)
