"""The standard manoeuvres: held-out test records for learned models (never for training).

:func:`standard_manoeuvres` runs the five of :data:`STANDARD_MANOEUVRES` together on one
:class:`~remus_env.vector_env.Remus100VectorEnv` (one vehicle each; a shorter record simply stops
recording) and returns one :class:`~remus_env.dataset.Dataset` each, mode ``"manoeuvre"``:

- ``zigzag_10_10``, ``zigzag_20_20``: Kempf zigzags in the horizontal plane (:meth:`Manoeuvre.zigzag`),
- ``turning_circle``: a straight run, then full rudder (:meth:`Manoeuvre.turning_circle`),
- ``depth_steps``: depth set-point steps with the depth autopilot (:meth:`Manoeuvre.depth_steps`),
- ``speed_steps``: propeller steps, depth and heading held (:meth:`Manoeuvre.speed_steps`).

The rows mean what they mean in :mod:`remus_env.control_data` (same runner,
:func:`~remus_env.control_data.run_closed_loop`): the env steps ``sample_time`` (default 0.5 s;
at most :data:`~remus_env.control_data.MAX_CONTROL_SAMPLE_TIME`), every controller and every
scripted switch is evaluated once per sample at the sampled state, and row k holds
``(t_k, state at t_k, saturated command held over [t_k, t_k+1))``. Each manoeuvre starts from the
trim at its first rpm at 30 m depth, heading 0: the vehicle is placed in straight, level flight at
the cruise speed of that rpm and an unrecorded 30 s settle phase with the autopilot
(:class:`~remus_env.control_data.ScheduledAutopilot`) holding 30 m and heading 0 trims it; the
record starts (t = 0) where it ends. The stern plane is always the depth autopilot's; the rudder is
the heading autopilot's unless the manoeuvre scripts it.

Signs: +delta_r turns the nose to port, psi decreasing; the REMUS fins stop at 13.6 deg, so a
rudder angle above it (the 20/20 zigzag) is commanded and recorded as 13.6 deg, what the vehicle
can do. At 900 rpm (``speed_steps``) this model has no level trim (see
:mod:`remus_env.control_data`): the vehicle slows and rises while the autopilot saturates the stern
plane.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .collect import DepthHeadingAutopilot, check_seed
from .control_data import (
    SETTLE_SECONDS,
    ScheduledAutopilot,
    _settle_steps,
    check_control_sample_time,
    make_dataset,
    record_metadata,
    record_samples,
    run_closed_loop,
    start_states,
)
from .dataset import Dataset, check_name
from .params import resolve_params
from .signals import Constant, Signal
from .signals import Sequence as Segments
from .state import PSI
from .vector_env import Remus100VectorEnv

DEG = math.pi / 180.0

#: depth of every manoeuvre's start [m]
START_DEPTH = 30.0

#: propeller speed of the zigzags, the turning circle and the depth steps [rpm]
MANOEUVRE_RPM = 1500.0

#: the rudder modes of :class:`Manoeuvre`
RUDDER_MODES = ("autopilot", "turn", "zigzag")


def _steps(values: Sequence[float], hold_seconds: float) -> Signal:
    """``values[j]`` from ``j * hold_seconds`` on (a :class:`~remus_env.signals.Sequence` of constants)."""
    return Segments(tuple((j * hold_seconds, Constant(float(v))) for j, v in enumerate(values)))


@dataclass(frozen=True)
class Manoeuvre:
    """One scripted or closed-loop manoeuvre (build them with the class methods).

    :param name: dataset name, e.g. ``"zigzag_10_10"``
    :param title: what it is, in words
    :param record_seconds: record length [s]
    :param rpm: propeller command over time [rpm]
    :param depth: depth set-point over time [m] (stern plane by the depth autopilot)
    :param heading: heading set-point of the heading autopilot [rad]
    :param rudder: ``"autopilot"`` (heading autopilot), ``"turn"`` (``rudder_deg`` from
        ``turn_start`` on, heading autopilot before) or ``"zigzag"`` (Kempf switching)
    :param rudder_deg: scripted rudder angle [deg] (commanded; saturates at the fin limit)
    :param heading_deg: zigzag switching heading change [deg]
    :param turn_start: start of the scripted turn [s]
    :param start_depth: depth of the start and of the settle phase [m]
    """

    name: str
    title: str
    record_seconds: float
    rpm: Signal
    depth: Signal
    heading: float = 0.0
    rudder: str = "autopilot"
    rudder_deg: float = 0.0
    heading_deg: float = 0.0
    turn_start: float = 0.0
    start_depth: float = START_DEPTH

    def __post_init__(self) -> None:
        check_name(self.name, f"manoeuvre {self.name!r}")
        if self.rudder not in RUDDER_MODES:
            raise ValueError(f"rudder must be one of {RUDDER_MODES}, got {self.rudder!r}")
        if self.rudder == "zigzag" and not (self.rudder_deg > 0 and self.heading_deg > 0):
            raise ValueError(f"a zigzag needs rudder_deg > 0 and heading_deg > 0, got {self.rudder_deg!r}, "
                             f"{self.heading_deg!r}")

    @classmethod
    def zigzag(cls, rudder_deg: float = 10.0, heading_deg: float = 10.0, *, rpm: float = MANOEUVRE_RPM,
               record_seconds: float = 120.0, depth: float = START_DEPTH) -> "Manoeuvre":
        """Kempf zigzag ``rudder_deg``/``heading_deg``: rudder +rudder_deg (nose to port); once the
        heading has changed by -heading_deg from the base heading (the heading at t = 0), rudder
        -rudder_deg; once it has changed by +heading_deg, +rudder_deg again; and so on. The check
        runs once per sample, so a switch comes at the first sample past the threshold. Depth held
        by the stern-plane autopilot, rpm constant. 20 deg saturates at the 13.6 deg fin limit.

        :param rudder_deg: rudder angle [deg], > 0
        :param heading_deg: heading change that reverses the rudder [deg], > 0
        :param rpm: propeller [rpm]
        :param record_seconds: record length [s]
        :param depth: depth held [m]
        """
        return cls(f"zigzag_{rudder_deg:g}_{heading_deg:g}", f"{rudder_deg:g}/{heading_deg:g} zigzag",
                   float(record_seconds), Constant(float(rpm)), Constant(float(depth)), rudder="zigzag",
                   rudder_deg=float(rudder_deg), heading_deg=float(heading_deg))

    @classmethod
    def turning_circle(cls, rudder_deg: float = 13.6, *, rpm: float = MANOEUVRE_RPM, straight_seconds: float = 10.0,
                       turn_seconds: float = 120.0, depth: float = START_DEPTH) -> "Manoeuvre":
        """Straight run of ``straight_seconds`` (heading autopilot), then constant ``rudder_deg``
        (default full rudder, nose to port) for ``turn_seconds``; depth held."""
        return cls("turning_circle", f"turning circle, {rudder_deg:g} deg rudder",
                   float(straight_seconds + turn_seconds), Constant(float(rpm)), Constant(float(depth)),
                   rudder="turn", rudder_deg=float(rudder_deg), turn_start=float(straight_seconds))

    @classmethod
    def depth_steps(cls, depths: Sequence[float] = (40.0, 25.0, 35.0, 20.0), *, hold_seconds: float = 60.0,
                    rpm: float = MANOEUVRE_RPM) -> "Manoeuvre":
        """Depth set-point ``depths[j]`` from ``j * hold_seconds`` on (the first at t = 0, from the
        30 m start), tracked by the depth autopilot (pitch limited to 20 deg: about 0.5 m/s of
        climb or descent at 1500 rpm); heading held at 0."""
        return cls("depth_steps", "depth set-point steps " + " -> ".join(f"{d:g}" for d in depths) + " m",
                   float(len(depths) * hold_seconds), Constant(float(rpm)), _steps(depths, hold_seconds))

    @classmethod
    def speed_steps(cls, rpms: Sequence[float] = (1500.0, 900.0, 2000.0, 1200.0), *, hold_seconds: float = 40.0,
                    depth: float = START_DEPTH) -> "Manoeuvre":
        """Propeller steps ``rpms[j]`` from ``j * hold_seconds`` on; depth and heading held."""
        return cls("speed_steps", "propeller steps " + " -> ".join(f"{r:g}" for r in rpms) + " rpm",
                   float(len(rpms) * hold_seconds), _steps(rpms, hold_seconds), Constant(float(depth)))

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["rpm"] = self.rpm.to_dict()
        d["depth"] = self.depth.to_dict()
        return d


#: the five standard manoeuvres, in the order :func:`standard_manoeuvres` returns them
STANDARD_MANOEUVRES = (
    Manoeuvre.zigzag(10.0, 10.0),
    Manoeuvre.zigzag(20.0, 20.0),
    Manoeuvre.turning_circle(),
    Manoeuvre.depth_steps(),
    Manoeuvre.speed_steps(),
)


class _Rudder:
    """The scripted rudders of a batch, evaluated once per sample (the ``adjust`` hook of
    :func:`~remus_env.control_data.run_closed_loop`); records the zigzag switch times within
    each record (``samples`` per vehicle)."""

    def __init__(self, manoeuvres: Sequence[Manoeuvre], sample_time: float, samples: np.ndarray) -> None:
        self.sample_time = sample_time
        self.samples = samples
        self.zigzag = np.array([m.rudder == "zigzag" for m in manoeuvres])
        self.turn = np.array([m.rudder == "turn" for m in manoeuvres])
        self.angle = np.array([m.rudder_deg * DEG for m in manoeuvres])
        self.threshold = np.array([m.heading_deg * DEG for m in manoeuvres])
        self.turn_start = np.array([m.turn_start for m in manoeuvres])
        self.sign = np.ones(len(manoeuvres))
        self.base = np.zeros(len(manoeuvres))
        self.switches: list[list[float]] = [[] for _ in manoeuvres]

    def __call__(self, k: int, state: np.ndarray, demand: np.ndarray) -> np.ndarray:
        t = k * self.sample_time
        if k == 0:
            self.base = state[:, PSI].copy()
        change = state[:, PSI] - self.base  # psi is continuous: no wrapping
        flip = self.zigzag & (((self.sign > 0) & (change <= -self.threshold))
                              | ((self.sign < 0) & (change >= self.threshold)))
        for j in np.flatnonzero(flip & (k < self.samples)):
            self.switches[j].append(float(t))
        self.sign[flip] *= -1.0
        demand[self.zigzag, 1] = self.sign[self.zigzag] * self.angle[self.zigzag]
        turning = self.turn & (t >= self.turn_start - 1e-9)
        demand[turning, 1] = self.angle[turning]
        return demand


def run_manoeuvres(manoeuvres: Sequence[Manoeuvre], *, sample_time: float = 0.5, seed: int = 0, params: Any = None,
                   autopilot: "DepthHeadingAutopilot | None" = None,
                   settle_seconds: float = SETTLE_SECONDS) -> list[Dataset]:
    """Run ``manoeuvres`` together (one vehicle each) and return one dataset each.

    :param manoeuvres: what to run (:class:`Manoeuvre`)
    :param sample_time: sample and controller period [s], a multiple of 0.1 s, at most 0.5 s
    :param seed: recorded (the manoeuvres draw nothing), an integer >= 0
    :param params: parameter set name / overrides / :class:`~remus_env.params.Remus100Params`
    :param autopilot: the fin autopilot (default :class:`~remus_env.control_data.ScheduledAutopilot`)
    :param settle_seconds: unrecorded settle phase at the start [s]
    :raises ValueError: naming the argument and the problem
    """
    manoeuvres = list(manoeuvres)
    if not manoeuvres:
        raise ValueError("no manoeuvres to run")
    wrong = [m for m in manoeuvres if not isinstance(m, Manoeuvre)]
    if wrong:
        raise ValueError(f"manoeuvres must be remus_env.manoeuvres.Manoeuvre objects, got {type(wrong[0]).__name__}")
    sample_time = check_control_sample_time(sample_time)
    seed = check_seed(seed)
    samples = np.array([record_samples(m.record_seconds, sample_time)[1] for m in manoeuvres])
    settle = _settle_steps(settle_seconds, sample_time)
    pilot = autopilot or ScheduledAutopilot()
    p = resolve_params(params)
    n = len(manoeuvres)
    env = Remus100VectorEnv(num_envs=n, dt=sample_time, params=p, task="free", max_episode_steps=None)
    start = np.array([[m.start_depth, m.heading, float(m.rpm(0.0))] for m in manoeuvres])
    t = np.arange(int(samples.max())) * sample_time
    references = np.stack([np.column_stack([m.depth(t), np.full(t.shape, m.heading), m.rpm(t)])
                           for m in manoeuvres], axis=1)  # (steps, n, 3)
    env.reset(seed=seed, options={"state": start_states([p] * n, start),
                                  "command": np.column_stack([start[:, 2], np.zeros((n, 2))])})
    rudder = _Rudder(manoeuvres, sample_time, samples)
    rec = run_closed_loop(env, pilot, sample_time, settle, start, samples, lambda k: references[k], rudder)
    datasets = []
    for i, m in enumerate(manoeuvres):
        extra = {"manoeuvre": m.name, "spec": m.to_dict(), "rudder_switches": rudder.switches[i],
                 "start": {"depth": float(start[i, 0]), "heading": float(start[i, 1]), "rpm": float(start[i, 2])},
                 "randomization": None, "held_out": "a test record: never train on it"}
        meta = record_metadata(m.name, m.title, "manoeuvre", "manoeuvre", sample_time=sample_time,
                               record_seconds=m.record_seconds, seed=seed, params=p, current=[0.0, 0.0, 0.0],
                               pilot=pilot, settle_seconds=settle * sample_time, ended=rec.ended[i], extra=extra)
        datasets.append(make_dataset(rec, i, meta, sample_time))
    return datasets


def standard_manoeuvres(sample_time: float = 0.5, seed: int = 0, params: Any = None) -> list[Dataset]:
    """The five standard manoeuvres ``zigzag_10_10, zigzag_20_20, turning_circle, depth_steps,
    speed_steps`` (:data:`STANDARD_MANOEUVRES`), run together; see :func:`run_manoeuvres`."""
    return run_manoeuvres(STANDARD_MANOEUVRES, sample_time=sample_time, seed=seed, params=params)


def zigzag(rudder_deg: float = 10.0, heading_deg: float = 10.0, *, sample_time: float = 0.5, params: Any = None,
           **kwargs: Any) -> Dataset:
    """One zigzag record (:meth:`Manoeuvre.zigzag`; ``kwargs``: ``rpm``, ``record_seconds``, ``depth``)."""
    return run_manoeuvres([Manoeuvre.zigzag(rudder_deg, heading_deg, **kwargs)], sample_time=sample_time,
                          params=params)[0]


def turning_circle(rudder_deg: float = 13.6, *, sample_time: float = 0.5, params: Any = None,
                   **kwargs: Any) -> Dataset:
    """One turning-circle record (:meth:`Manoeuvre.turning_circle`)."""
    return run_manoeuvres([Manoeuvre.turning_circle(rudder_deg, **kwargs)], sample_time=sample_time,
                          params=params)[0]


def depth_steps(depths: Sequence[float] = (40.0, 25.0, 35.0, 20.0), *, sample_time: float = 0.5, params: Any = None,
                **kwargs: Any) -> Dataset:
    """One depth-steps record (:meth:`Manoeuvre.depth_steps`)."""
    return run_manoeuvres([Manoeuvre.depth_steps(depths, **kwargs)], sample_time=sample_time, params=params)[0]


def speed_steps(rpms: Sequence[float] = (1500.0, 900.0, 2000.0, 1200.0), *, sample_time: float = 0.5,
                params: Any = None, **kwargs: Any) -> Dataset:
    """One speed-steps record (:meth:`Manoeuvre.speed_steps`)."""
    return run_manoeuvres([Manoeuvre.speed_steps(rpms, **kwargs)], sample_time=sample_time, params=params)[0]
