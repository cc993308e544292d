"""The standard manoeuvres: held-out test records for learned models (never for training), and their measures.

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

Besides the five, :meth:`Manoeuvre.spiral` (Dieudonne's spiral: rudder steps from hard over to
hard over and back, no heading control) and :meth:`Manoeuvre.rudder_sequence` (any rudder steps,
rudder mode ``"steps"``) run through the same runner; :data:`MANOEUVRE_EXPERIMENTS` names the four
of the manoeuvre report (``zigzag_10_10``, ``zigzag_20_20``, ``turning_circle``, ``spiral``), which
``remus collect --experiment NAME`` and ``benchmarks/bench_manoeuvres.py`` run.

**The measures** (:func:`zigzag_metrics`, :func:`turning_circle_metrics`, :func:`spiral_metrics`,
:func:`manoeuvre_metrics` by rudder mode) are computed from a record alone (its states, the
applied rudder column and the manoeuvre spec in its metadata), so a record loaded from its files
gives the same numbers. They follow the ITTC standard-manoeuvre definitions (initial turning time,
first and second overshoot angles, period; advance and transfer at 90 deg of heading change,
tactical diameter at 180 deg, steady diameter, turn rate and speed; the spiral's steady yaw rate
against rudder angle on both legs); each function's docstring gives the exact definition used.
Two decisions: (1) the zigzag's rudder reverses at the first *sample* past the heading threshold,
so the overshoots grow with the sample time (the 10/10 zigzag's first overshoot is 5.3 deg at
0.1 s and 7.9 deg at 0.5 s); the report runs at 0.1 s. (2) Distances and angles are reported as
magnitudes with the turn's direction named, since the REMUS's +delta_r turns to port.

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

#: the spiral's down leg [deg]: hard over to one side (nose to port) to hard over to the other,
#: closer steps near zero where a directionally unstable vehicle's curve jumps
SPIRAL_ANGLES_DEG = (13.6, 10.0, 7.0, 5.0, 4.0, 3.0, 2.0, 1.5, 1.0, 0.5, 0.0,
                     -0.5, -1.0, -1.5, -2.0, -3.0, -4.0, -5.0, -7.0, -10.0, -13.6)

#: hold time of each spiral step [s]
SPIRAL_HOLD_SECONDS = 60.0

#: the rudder modes of :class:`Manoeuvre`
RUDDER_MODES = ("autopilot", "turn", "zigzag", "steps")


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
    :param turn_start: start of the scripted turn (``"turn"``) or of the rudder steps (``"steps"``) [s]
    :param start_depth: depth of the start and of the settle phase [m]
    :param rudder_steps: ``"steps"``: the rudder angles [deg], ``rudder_steps[j]`` from
        ``turn_start + j * hold_seconds`` on (heading autopilot before ``turn_start``)
    :param hold_seconds: ``"steps"``: how long each rudder angle is held [s]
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
    rudder_steps: tuple[float, ...] = ()
    hold_seconds: float = 0.0

    def __post_init__(self) -> None:
        check_name(self.name, f"manoeuvre {self.name!r}")
        if self.rudder not in RUDDER_MODES:
            raise ValueError(f"rudder must be one of {RUDDER_MODES}, got {self.rudder!r}")
        if self.rudder == "zigzag" and not (self.rudder_deg > 0 and self.heading_deg > 0):
            raise ValueError(f"a zigzag needs rudder_deg > 0 and heading_deg > 0, got {self.rudder_deg!r}, "
                             f"{self.heading_deg!r}")
        object.__setattr__(self, "rudder_steps", tuple(float(a) for a in self.rudder_steps))
        if self.rudder == "steps":
            if not self.rudder_steps or not all(math.isfinite(a) for a in self.rudder_steps):
                raise ValueError(f"manoeuvre {self.name!r}: rudder steps need at least one finite angle, got "
                                 f"{self.rudder_steps!r}")
            if not (math.isfinite(self.hold_seconds) and self.hold_seconds > 0):
                raise ValueError(f"manoeuvre {self.name!r}: hold_seconds must be > 0, got {self.hold_seconds!r}")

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
    def rudder_sequence(cls, name: str, angles_deg: Sequence[float], hold_seconds: float, *,
                        rpm: float = MANOEUVRE_RPM, straight_seconds: float = 0.0, depth: float = START_DEPTH,
                        title: "str | None" = None) -> "Manoeuvre":
        """A straight run of ``straight_seconds`` (heading autopilot), then the rudder angles
        ``angles_deg`` [deg] one after another, each held ``hold_seconds``; depth held, rpm constant.

        :param name: dataset name
        :param angles_deg: rudder angles [deg] (commanded; saturate at the fin limit)
        :param hold_seconds: hold time of each angle [s], > 0
        :param rpm: propeller [rpm]
        :param straight_seconds: straight run before the first angle [s]
        :param depth: depth held [m]
        :param title: what it is (default: the angles)
        """
        angles = tuple(float(a) for a in angles_deg)
        return cls(name, title or "rudder steps " + " -> ".join(f"{a:g}" for a in angles) + " deg",
                   float(straight_seconds + len(angles) * hold_seconds), Constant(float(rpm)),
                   Constant(float(depth)), rudder="steps", turn_start=float(straight_seconds),
                   rudder_steps=angles, hold_seconds=float(hold_seconds))

    @classmethod
    def spiral(cls, angles_deg: Sequence[float] = SPIRAL_ANGLES_DEG, *, hold_seconds: float = SPIRAL_HOLD_SECONDS,
               rpm: float = MANOEUVRE_RPM, depth: float = START_DEPTH) -> "Manoeuvre":
        """Dieudonne's direct spiral: the rudder angles ``angles_deg`` down from hard over to one
        side to hard over to the other, then back up through the same angles (the turning point
        once), each held ``hold_seconds`` with no heading control, so that the yaw rate settles
        to its steady value; depth held, rpm constant. :func:`spiral_metrics` reads the steady yaw
        rate of each hold and the two legs' curves (the hysteresis loop of a directionally
        unstable vehicle).

        :param angles_deg: the down leg's rudder angles [deg], in order (default
            :data:`SPIRAL_ANGLES_DEG`); the up leg is the same reversed
        :param hold_seconds: hold time of each angle [s]
        :param rpm: propeller [rpm]
        :param depth: depth held [m]
        """
        down = [float(a) for a in angles_deg]
        angles = down + down[-2::-1]
        return cls.rudder_sequence("spiral", angles, hold_seconds, rpm=rpm, depth=depth,
                                   title=f"spiral, rudder {down[0]:g} -> {down[-1]:g} -> {down[0]:g} deg, "
                                         f"{hold_seconds:g} s holds")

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
        d["rudder_steps"] = list(self.rudder_steps)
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
        self.steps = np.array([m.rudder == "steps" for m in manoeuvres])
        self.step_angles = [np.asarray(m.rudder_steps) * DEG for m in manoeuvres]
        self.hold = np.array([m.hold_seconds for m in manoeuvres])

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
        for j in np.flatnonzero(self.steps & (t >= self.turn_start - 1e-9)):
            angles = self.step_angles[j]
            demand[j, 1] = angles[min(int((t - self.turn_start[j]) / self.hold[j] + 1e-9), len(angles) - 1)]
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


# ----------------------------------------------------------------------------- the report's measures
#: the manoeuvres ``remus collect --experiment NAME`` runs one by one (and ``bench_manoeuvres``
#: reports): name -> the :class:`Manoeuvre` with its defaults
MANOEUVRE_EXPERIMENTS = {
    "zigzag_10_10": lambda: Manoeuvre.zigzag(10.0, 10.0),
    "zigzag_20_20": lambda: Manoeuvre.zigzag(20.0, 20.0),
    "turning_circle": lambda: Manoeuvre.turning_circle(),
    "spiral": lambda: Manoeuvre.spiral(),
}

#: the fraction at the end of each spiral hold over which the steady values are averaged
STEADY_FRACTION = 1.0 / 3.0

#: a steady yaw rate smaller than this counts as no turn in the spiral's loop test [deg/s]
TURN_RATE_ZERO = 0.5


def manoeuvre(name: str) -> Manoeuvre:
    """The manoeuvre of :data:`MANOEUVRE_EXPERIMENTS` called ``name``.

    :param name: one of ``zigzag_10_10``, ``zigzag_20_20``, ``turning_circle``, ``spiral``
    :raises ValueError: an unknown name (the message lists the known ones)
    """
    try:
        return MANOEUVRE_EXPERIMENTS[name]()
    except KeyError:
        raise ValueError(f"unknown manoeuvre {name!r}; choose from {', '.join(MANOEUVRE_EXPERIMENTS)}") from None


def _spec(ds: Dataset, rudder: str) -> dict[str, Any]:
    """The manoeuvre spec in ``ds``'s metadata, checked to be a ``rudder`` manoeuvre."""
    spec = ds.meta.get("spec")
    if not isinstance(spec, dict) or spec.get("rudder") != rudder:
        got = spec.get("rudder") if isinstance(spec, dict) else None
        raise ValueError(f"dataset {ds.name!r} is not a {rudder!r} manoeuvre (its spec's rudder mode: {got!r}); "
                         f"record it with remus_env.manoeuvres")
    if len(ds) < 3:
        raise ValueError(f"dataset {ds.name!r} has {len(ds)} samples: too short for the manoeuvre's measures")
    return spec


def _crossing(t: np.ndarray, y: np.ndarray, level: float, start: int = 0) -> "float | None":
    """The first time at or after sample ``start`` at which ``y`` reaches ``level`` from below
    (linear interpolation between samples), or None."""
    above = np.flatnonzero(y[start:] >= level)
    if not above.size:
        return None
    k = start + int(above[0])
    if k == 0 or y[k] == y[k - 1]:
        return float(t[k])
    return float(t[k - 1] + (level - y[k - 1]) * (t[k] - t[k - 1]) / (y[k] - y[k - 1]))


def _interp_at(t: np.ndarray, t_query: "float | None", y: np.ndarray) -> "float | None":
    return None if t_query is None else float(np.interp(t_query, t, y))


def zigzag_metrics(ds: Dataset) -> dict[str, Any]:
    """The zigzag's measures (ITTC standard manoeuvre definitions) from a zigzag record.

    The heading change is taken from the heading at t = 0 and signed so that the first rudder
    (+rudder_deg: nose to port, psi decreasing) gives positive values; the rudder switches are
    read from the recorded rudder column (the first sample of each new sign).

    - ``initial_turning_time_s``: from the first rudder execute (t = 0) to the heading change
      reaching ``heading_deg`` (interpolated between samples; the switch itself comes at the next
      sample, ``rudder_switches_s[0]``);
    - ``first_overshoot_deg``: the largest heading change between the first and second switch
      less ``heading_deg``; ``second_overshoot_deg``: the same to the other side between the second
      and third switch; ``overshoots_deg``: every complete half-cycle's overshoot in turn;
    - ``time_to_first_check_s``: from the first switch to the first overshoot's peak;
    - ``period_s``: the mean time between a switch and the next-but-one (a full cycle), over the
      record; ``periods_s`` each one;
    - ``rudder_applied_deg``: the largest |rudder| applied (20 deg is applied as 13.6 deg);
    - ``approach_speed``, ``mean_speed``: surge at t = 0 and its mean after the first switch [m/s].

    A measure the record is too short for is ``None``.

    :param ds: a zigzag record of :func:`run_manoeuvres` (or loaded from its files)
    :raises ValueError: not a zigzag record
    """
    spec = _spec(ds, "zigzag")
    t, psi, rudder = ds.t, ds.states[:, PSI], ds.commands[:, 1]
    first = float(np.sign(rudder[0])) or 1.0
    change = -first * np.degrees(psi - psi[0])  # +rudder turns psi negative: first turn positive
    threshold = float(spec["heading_deg"])
    sign = np.sign(rudder)
    switches = [k for k in range(1, len(t)) if sign[k] != sign[k - 1] and sign[k] != 0]
    overshoots: list[float] = []
    peaks_t: list[float] = []
    for j in range(len(switches) - 1):  # the half-cycle after the last switch is incomplete
        a, b = switches[j], switches[j + 1]
        side = 1.0 if j % 2 == 0 else -1.0
        seg = side * change[a:b]
        k = int(np.argmax(seg))
        overshoots.append(float(seg[k] - threshold))
        peaks_t.append(float(t[a + k]))
    periods = [float(t[switches[j + 2]] - t[switches[j]]) for j in range(len(switches) - 2)]
    after = ds.states[switches[0]:, 0] if switches else ds.states[:0, 0]
    return {
        "manoeuvre": ds.name,
        "rudder_deg": float(spec["rudder_deg"]),
        "heading_deg": threshold,
        "rudder_applied_deg": float(np.degrees(np.max(np.abs(rudder)))),
        "initial_turning_time_s": _crossing(t, change, threshold),
        "rudder_switches_s": [float(t[k]) for k in switches],
        "first_overshoot_deg": overshoots[0] if overshoots else None,
        "second_overshoot_deg": overshoots[1] if len(overshoots) > 1 else None,
        "overshoots_deg": overshoots,
        "time_to_first_check_s": peaks_t[0] - float(t[switches[0]]) if peaks_t else None,
        "period_s": float(np.mean(periods)) if periods else None,
        "periods_s": periods,
        "approach_speed": float(ds.states[0, 0]),
        "mean_speed": float(np.mean(after)) if after.size else None,
        "sample_time": float(ds.sample_time),
    }


def _circle_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least-squares circle through the points (Kasa's algebraic fit): centre x, y and radius."""
    a = np.column_stack([2.0 * x, 2.0 * y, np.ones_like(x)])
    (cx, cy, c), *_ = np.linalg.lstsq(a, x ** 2 + y ** 2, rcond=None)
    return float(cx), float(cy), float(math.sqrt(max(c + cx ** 2 + cy ** 2, 0.0)))


def turning_circle_metrics(ds: Dataset) -> dict[str, Any]:
    """The turning circle's measures (ITTC definitions) from a turning-circle record.

    From the rudder execute (``turn_start``: position, heading psi_0), distances along the
    approach heading (advance) and across it (transfer), both as magnitudes (``direction``
    says which way it turned: ``"port"`` for psi decreasing):

    - ``advance_m``, ``transfer_m``, ``time_to_90_s``: at 90 deg of heading change;
    - ``tactical_diameter_m``, ``time_to_180_s``: the transfer at 180 deg of heading change;
    - steady turn, over the last full turn of the record (the last 360 deg of heading change;
      ``steady_from_s`` says where it starts; when the record turns less than 540 deg, its last
      half is used and ``steady_full_turn`` is false): ``steady_diameter_m`` (least-squares
      circle through the track), ``steady_turn_rate_deg_s`` (mean |r|), ``steady_speed`` (mean
      surge [m/s]), ``steady_speed_over_ground`` (mean sqrt(u^2 + v^2 + w^2)), ``drift_angle_deg``
      (mean atan2(v, u)), ``steady_roll_deg``, ``steady_pitch_deg``, and the depth change over it;
      ``kinematic_diameter_m`` = 2 V / |r| from the steady means, a check on the fit.

    :param ds: a turning-circle record of :func:`run_manoeuvres` (or loaded from its files)
    :raises ValueError: not a turning-circle record
    """
    spec = _spec(ds, "turn")
    t, s = ds.t, ds.states
    k0 = int(np.searchsorted(t, float(spec["turn_start"]) - 1e-9))
    if k0 >= len(t) - 2:
        raise ValueError(f"dataset {ds.name!r} ends before its turn starts ({spec['turn_start']} s)")
    t1 = t[k0:]
    x, y, psi = s[k0:, 6] - s[k0, 6], s[k0:, 7] - s[k0, 7], s[k0:, PSI] - s[k0, PSI]
    c, sn = math.cos(s[k0, PSI]), math.sin(s[k0, PSI])
    along, across = x * c + y * sn, -x * sn + y * c
    direction = -1.0 if psi[-1] < 0 else 1.0
    turned = np.degrees(direction * psi)
    t90, t180 = _crossing(t1, turned, 90.0), _crossing(t1, turned, 180.0)
    total = float(turned[-1])
    if total >= 540.0:
        w = turned >= total - 360.0
        full = True
    else:
        w = np.arange(len(t1)) >= len(t1) // 2
        full = False
    sw = s[k0:][w]
    _, _, radius = _circle_fit(s[k0:, 6][w], s[k0:, 7][w])
    rate = float(np.mean(np.abs(sw[:, 5])))
    speed = float(np.mean(np.linalg.norm(sw[:, 0:3], axis=1)))
    tr90 = _interp_at(t1, t90, across)
    tr180 = _interp_at(t1, t180, across)
    return {
        "manoeuvre": ds.name,
        "rudder_deg": float(spec["rudder_deg"]),
        "rudder_applied_deg": float(np.degrees(np.abs(ds.commands[k0, 1]))),
        "direction": "port" if direction < 0 else "starboard",
        "approach_speed": float(s[k0, 0]),
        "advance_m": _interp_at(t1, t90, along),
        "transfer_m": None if tr90 is None else abs(tr90),
        "tactical_diameter_m": None if tr180 is None else abs(tr180),
        "time_to_90_s": None if t90 is None else t90 - float(t1[0]),
        "time_to_180_s": None if t180 is None else t180 - float(t1[0]),
        "steady_diameter_m": 2.0 * radius,
        "kinematic_diameter_m": 2.0 * speed / rate if rate > 0 else None,
        "steady_turn_rate_deg_s": math.degrees(rate),
        "steady_speed": float(np.mean(sw[:, 0])),
        "steady_speed_over_ground": speed,
        "drift_angle_deg": math.degrees(float(np.mean(np.arctan2(sw[:, 1], sw[:, 0])))),
        "steady_roll_deg": math.degrees(float(np.mean(sw[:, 9]))),
        "steady_pitch_deg": math.degrees(float(np.mean(sw[:, 10]))),
        "steady_depth_change_m": float(sw[-1, 8] - sw[0, 8]),
        "steady_from_s": float(t1[w][0]),
        "steady_full_turn": full,
        "heading_change_deg": total,
        "sample_time": float(ds.sample_time),
    }


def spiral_metrics(ds: Dataset, steady_fraction: float = STEADY_FRACTION) -> dict[str, Any]:
    """The spiral's curve: the steady yaw rate against the rudder angle, for both legs.

    Per hold (``rudder_steps[j]`` from ``turn_start + j * hold_seconds``), the means over the
    hold's last ``steady_fraction``: yaw rate r [deg/s], surge [m/s], roll [deg], and the
    spread of r there (``r_std_deg_s``: near 0 when the turn had settled). The leg is ``"down"``
    up to the turning point of the sequence (the smallest angle), ``"up"`` after it.

    The loop: at the rudder angles both legs visit, the legs turning opposite ways (both
    |r| >= :data:`TURN_RATE_ZERO`) mark a hysteresis loop (a directionally unstable vehicle:
    near zero rudder it keeps turning the way it was turning). ``loop_rudder_deg`` lists those
    angles and ``loop_width_deg`` is their span (0 with one angle, ``None`` with none): the
    span measured, so the true loop is wider by up to one step of the sequence at each end.
    ``zero_rudder_turn_rate_deg_s`` is the steady r at 0 deg on each leg (None where a leg
    does not visit 0 deg). Angles are the applied ones (rounded to 1e-6 deg), so that a
    commanded angle beyond the fin limit is matched with its saturated value.

    :param ds: a spiral (``"steps"``) record of :func:`run_manoeuvres`
    :param steady_fraction: the end fraction of each hold averaged, in (0, 1]
    :raises ValueError: not a rudder-steps record, or a bad fraction
    """
    spec = _spec(ds, "steps")
    if not (0.0 < steady_fraction <= 1.0):
        raise ValueError(f"steady_fraction must be in (0, 1], got {steady_fraction!r}")
    angles = [float(a) for a in spec["rudder_steps"]]
    hold, start = float(spec["hold_seconds"]), float(spec["turn_start"])
    turn = int(np.argmin(angles)) if angles[0] > min(angles) else int(np.argmax(angles))
    legs = ("down", "up") if angles[0] > min(angles) else ("up", "down")
    t, s = ds.t, ds.states
    points: list[dict[str, Any]] = []
    down: dict[float, float] = {}
    up: dict[float, float] = {}
    for j, a in enumerate(angles):
        end = start + (j + 1) * hold
        w = (t >= end - steady_fraction * hold - 1e-9) & (t < end - 1e-9)
        if not w.any():
            break  # the record ends before this hold
        applied = round(float(np.degrees(np.median(ds.commands[w, 1]))), 6)
        leg = legs[0] if j <= turn else legs[1]
        r = math.degrees(float(np.mean(s[w, 5])))
        points.append({"rudder_deg": a, "rudder_applied_deg": applied, "leg": leg, "r_deg_s": r,
                       "r_std_deg_s": math.degrees(float(np.std(s[w, 5]))),
                       "speed": float(np.mean(s[w, 0])), "roll_deg": math.degrees(float(np.mean(s[w, 9])))})
        (down if leg == "down" else up)[applied] = r
    both = sorted(set(down) & set(up))
    loop = [a for a in both if min(abs(down[a]), abs(up[a])) >= TURN_RATE_ZERO and down[a] * up[a] < 0]
    return {
        "manoeuvre": ds.name,
        "hold_seconds": hold,
        "steady_fraction": steady_fraction,
        "points": points,
        "loop_rudder_deg": loop,
        "loop_width_deg": (max(loop) - min(loop)) if loop else None,
        "hysteresis": bool(loop),
        "zero_rudder_turn_rate_deg_s": {"down": down.get(0.0), "up": up.get(0.0)},
        "sample_time": float(ds.sample_time),
    }


def manoeuvre_metrics(ds: Dataset) -> "dict[str, Any] | None":
    """The measures of a manoeuvre record by its rudder mode: :func:`zigzag_metrics`,
    :func:`turning_circle_metrics` or :func:`spiral_metrics`; None for the others (depth and
    speed steps, autopilot-only manoeuvres) and for records that are not manoeuvres."""
    spec = ds.meta.get("spec")
    rudder = spec.get("rudder") if isinstance(spec, dict) else None
    measure = {"zigzag": zigzag_metrics, "turn": turning_circle_metrics, "steps": spiral_metrics}.get(str(rudder))
    return None if measure is None else measure(ds)
