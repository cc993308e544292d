"""What the planners plan on: the first-principles model or a learned surrogate, behind one call.

A backend predicts, for C candidate action sequences (C, H, 3) (normalised actions, held over
one sample interval each, as ``Remus100-v0`` holds them), the states after each step
(C, H, 12), whether each candidate is still inside the task's envelope, and, where the model
has one, its velocity std in scaled units: :class:`Prediction`. Two backends:

- :class:`TrueModel`: the batched RK4 of :class:`remus_env.simulator.Remus100Simulator` with a
  given parameter set and current, from the measured state: the "perfect model" (upper bound);
- :class:`SurrogateModel`: :func:`surrogates.rollout.rollout` (one batched model prediction
  per step for all candidates, the pose from the exact kinematics), from the measured state and
  the recorded lag window (:class:`History`).

The envelope is :class:`remus_env.tasks.DepthHeadingTask`'s for both (surfaced, deeper than
100 m, |pitch| > 30 deg) plus a blown-up state. ``surrogates`` (and torch) are imported only by
:class:`SurrogateModel`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from remus_env.params import resolve_params
from remus_env.simulator import Remus100Simulator
from remus_env.state import PSI, Z
from remus_env.tasks import DepthHeadingTask

__all__ = ["Prediction", "History", "Backend", "InnerLoop", "TrueModel", "SurrogateModel"]

#: a state feedback added to the planned actions: states (C, 12) -> normalised offsets (C, 3)
InnerLoop = Callable[[np.ndarray], np.ndarray]


@dataclass
class Prediction:
    """Predicted trajectories of C candidates over H steps.

    :param states: (C, H, 12) the state after each step
    :param alive: (C, H) True while the candidate is inside the envelope (False from the step
        that left it on)
    :param actions: (C, H, 3) the normalised actions applied: the candidates plus the inner
        loop's feedback, clipped to [-1, 1]
    :param std_scaled: (C, H, 6) predicted velocity std in the model's scaled units, or None
    :param std: (C, H, 6) the same std in physical units, calibrated over the horizon where the
        model carries a horizon calibration of its propagation (:mod:`surrogates.calibration`),
        or None
    """

    states: np.ndarray
    alive: np.ndarray
    actions: np.ndarray
    std_scaled: "np.ndarray | None" = None
    std: "np.ndarray | None" = None


@dataclass
class History:
    """What the vehicle did so far in an episode: the lag window a NARX model starts from.

    ``states`` s_0 .. s_k (the last is the current sample) and ``commands`` c_-1 .. c_k-1: c_-1
    the actuators held before the start, c_j the command applied over [t_j, t_j+1) (the env's
    ``info["command"]`` after step j). Only the newest ``keep`` of each are kept.
    """

    states: list[np.ndarray] = field(default_factory=list)
    commands: list[np.ndarray] = field(default_factory=list)
    keep: int = 16

    def start(self, state: np.ndarray, command: np.ndarray) -> None:
        """Begin at the first sample ``state`` (12,) with ``command`` (3,) held before it."""
        self.states = [np.array(state, dtype=np.float64)]
        self.commands = [np.array(command, dtype=np.float64)]

    def append(self, state: np.ndarray, command: np.ndarray) -> None:
        """Add the next sample ``state`` and the ``command`` applied over the interval up to it."""
        self.states = (self.states + [np.array(state, dtype=np.float64)])[-self.keep:]
        self.commands = (self.commands + [np.array(command, dtype=np.float64)])[-self.keep:]

    def window(self, states: int, commands: int) -> dict[str, np.ndarray]:
        """The newest ``states`` states and ``commands`` commands, oldest first; before the start
        the first sample and the command held before it repeat (a steady history)."""
        if states < 1 or commands < 0:
            raise ValueError(f"a lag window needs >= 1 state and >= 0 commands, got {states} and {commands}")
        s = [self.states[0]] * max(states - len(self.states), 0) + self.states[-states:]
        c = [self.commands[0]] * max(commands - len(self.commands), 0) + (self.commands[-commands:] if commands else [])
        return {"states": np.array(s), "commands": np.array(c).reshape(commands, 3)}


class Backend(Protocol):
    """A model the planners can score candidates on."""

    #: sample time of one step [s]
    dt: float
    #: name for reports
    name: str
    #: whether predictions carry a std (:attr:`Prediction.std`)
    has_variance: bool

    def predict(self, history: History, actions: np.ndarray, inner_loop: "InnerLoop | None" = None) -> Prediction:
        """Trajectories of the candidates ``actions`` (C, H, 3) from the newest state of ``history``;
        each step applies ``clip(actions[:, t] + inner_loop(s_t), -1, 1)``."""

    def command_box(self) -> "tuple[np.ndarray, np.ndarray]":
        """(low, high) physical commands [rpm, delta_r, delta_s] the model may be asked about."""

    def velocity_box(self) -> "tuple[np.ndarray, np.ndarray] | None":
        """(low, high) velocities the model may be trusted on (None: everywhere)."""


def _check_actions(actions: np.ndarray) -> np.ndarray:
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"actions must have shape (C, H, 3), got {a.shape}")
    return a


class TrueModel:
    """The first-principles model as a planning backend (batched RK4, fresh for each call).

    :param dt: sample time [s] (the controller's period)
    :param params: parameter set (name, overrides or :class:`~remus_env.params.Remus100Params`)
    :param current: the NED current [m/s] the model assumes (None: still water)
    :param integration_step: the largest RK4 step [s]
    """

    name = "true"
    #: the first-principles model predicts no std
    has_variance = False

    def __init__(self, dt: float, params: Any = None, current: Any = None, integration_step: float = 0.02) -> None:
        self.dt = float(dt)
        self.params = params
        self.current = current
        self.integration_step = integration_step
        self._task = DepthHeadingTask()
        self._sims: dict[int, Remus100Simulator] = {}

    def command_box(self) -> "tuple[np.ndarray, np.ndarray]":
        """The actuators' whole range: [0, max_rpm] rpm and +/- max_fin on both fins."""
        p = resolve_params(self.params)
        return np.array([0.0, -p.max_fin, -p.max_fin]), np.array([p.max_rpm, p.max_fin, p.max_fin])

    def velocity_box(self) -> None:
        """None: the first-principles model holds everywhere (no training range)."""
        return None

    def _sim(self, n: int) -> Remus100Simulator:
        sim = self._sims.get(n)
        if sim is None:
            sim = Remus100Simulator(n, self.dt, self.integration_step, self.params, self.current)
            self._sims[n] = sim
        return sim

    def predict(self, history: History, actions: np.ndarray, inner_loop: "InnerLoop | None" = None) -> Prediction:
        a = _check_actions(actions)
        C, H, _ = a.shape
        sim = self._sim(C)
        sim.set_state(np.arange(C), np.tile(history.states[-1], (C, 1)), np.tile(history.commands[-1], (C, 1)))
        states = np.empty((C, H, 12))
        alive = np.empty((C, H), dtype=bool)
        ok = np.ones(C, dtype=bool)
        applied = np.empty_like(a)
        for t in range(H):
            a_t = a[:, t] if inner_loop is None else a[:, t] + inner_loop(sim.state)
            applied[:, t] = np.clip(a_t, -1.0, 1.0)
            blown = sim.step_actions(applied[:, t].copy())
            states[:, t] = sim.state
            ok &= (self._task.termination(sim.state) == "") & ~blown
            alive[:, t] = ok
        return Prediction(states, alive, applied)


class SurrogateModel:
    """A learned model (any registry kind) as a planning backend, through :func:`surrogates.rollout.rollout`.

    :param model: model directory, loaded model or :class:`surrogates.rollout.PreparedModel`
    :param propagation: ``"naive"``, ``"mc"`` or ``"taylor"``
    :param variance: predict the std too (needed by the objective's uncertainty term; means
        only is faster)
    :param particles: Monte Carlo particles per candidate (``"mc"``)
    :param device: where the model predicts (``"cpu"``, ``"cuda"``; :mod:`surrogates.device`):
        a directory is loaded there, a model object moved there in place; None (the default):
        a directory loads on the CPU, an object stays where it is. The C candidates of a call
        are one batched prediction per step on that device; the rest of the rollout is NumPy
    """

    def __init__(self, model: Any, propagation: str = "naive", variance: bool = False, particles: int = 16,
                 device: "str | None" = None) -> None:
        from surrogates.rollout import SurrogateBatch, prepare_model

        self.prepared = prepare_model(model, propagation, device=device)
        self.dt = float(self.prepared.dt)
        self.name = self.prepared.spec.name
        self.propagation = propagation
        self.variance = bool(variance) and self.prepared.has_variance
        #: whether predictions carry a std (the model has one and ``variance`` asked for it)
        self.has_variance = self.variance
        model = self.prepared.model
        table = model.calibration.get(propagation) if self.variance else None  # every kind with a variance has one
        #: the horizon calibration the rollout applies to the std (None: the raw std)
        self.calibration = table
        self.particles = particles
        probe = SurrogateBatch(self.prepared, 1, propagation, particles)
        self.lags = (max(probe.ny, 1), probe.nu - 1)  # state rows and command rows of the lag window
        self._calls = 0

    def command_box(self) -> "tuple[np.ndarray, np.ndarray]":
        """The (low, high) physical commands [rpm, delta_r, delta_s] of the model's training data."""
        scaler = self.prepared.model.scaler
        if scaler is None:
            raise RuntimeError(f"the {self.name} model is not trained (no scaler)")
        return np.asarray(scaler.lo[6:], dtype=float), np.asarray(scaler.hi[6:], dtype=float)

    def velocity_box(self) -> "tuple[np.ndarray, np.ndarray]":
        """The (low, high) velocities [u v w p q r] of the model's training data."""
        scaler = self.prepared.model.scaler
        if scaler is None:
            raise RuntimeError(f"the {self.name} model is not trained (no scaler)")
        return np.asarray(scaler.lo[:6], dtype=float), np.asarray(scaler.hi[:6], dtype=float)

    def predict(self, history: History, actions: np.ndarray, inner_loop: "InnerLoop | None" = None) -> Prediction:
        from surrogates.rollout import rollout

        a = _check_actions(actions)
        state = history.states[-1]
        self._calls += 1
        res = rollout(self.prepared, state, a, self.propagation, task="depth_heading",
                      setpoints=[state[Z], state[PSI]], history=history.window(*self.lags),
                      particles=self.particles, seed=self._calls, variance=self.variance, inner_loop=inner_loop)
        H = a.shape[1]
        alive = np.arange(H)[None, :] < res.termination_step[:, None]
        if not self.variance or res.variances is None:
            return Prediction(res.states[:, 1:], alive, res.actions)
        std = np.sqrt(np.clip(res.variances, 0.0, None))  # calibrated by the rollout's propagator, step by step
        return Prediction(res.states[:, 1:], alive, res.actions, res.std_scaled, std)
