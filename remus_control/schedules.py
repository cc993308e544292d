"""Set-point schedules: piecewise-constant [depth, heading, speed] references for one episode.

A :class:`Schedule` holds the set-point changes (``times``, with the depth, heading and speed
that hold from each time on), the episode's ``duration``, the ocean ``current`` the env gets,
and the start (straight, level cruise at ``start_depth`` / ``start_heading``, u = the cruise
speed of ``start_rpm``, fins at 0: not a trim, since the 7 N buoyancy needs about -9 deg of stern
plane, so every run opens with a short trim transient). Calling it gives the set-point vector
of :mod:`remus_control.controller` (``[depth m, heading rad, speed m/s]``) at any time.

The planning benchmark (:func:`standard_schedules`), each starting at 20 m, heading 0 (north),
1500 rpm (u = 1.5436 m/s), changing the set-points at t = 0, 90, 180 and 270 s and ending at
360 s. 90 s segments, so that the second half of every segment (the metrics' "after settling"
window, :mod:`remus_control.metrics`) starts after the slowest change (a 15 m climb) has
been made by every controller:

``"depth_heading"`` (speed 1.54 m/s throughout)
    t = 0: 30 m, 0 deg (a 10 m dive); t = 90: 30 m, 45 deg (a turn); t = 180: 15 m, 45 deg
    (a 15 m climb); t = 270: 22 m, -30 deg (a 7 m dive and a 75 deg turn together).
``"speed_heading"`` (depth and heading changes with speed steps)
    t = 0: 20 m, 0 deg, 1.9 m/s (a speed step at constant depth and heading); t = 90: 20 m,
    60 deg, 1.9 m/s (a turn at speed); t = 180: 28 m, 60 deg, 1.35 m/s (slowing down while
    diving 8 m); t = 270: 20 m, 0 deg, 1.54 m/s (back to cruise: an 8 m climb and a 60 deg turn).
``"current"``
    ``"depth_heading"``'s set-points with a 0.3 m/s current towards the east, NED (0, 0.3, 0):
    across the initial (northward) track. The current is uniform and constant and the states'
    velocities are through the water, so it changes only the position (x, y): a controller
    that uses only depth, attitude and velocities through the water (the PID baseline) flies
    exactly the run of ``"depth_heading"``, carried 0.3 m/s east. It tests what models and
    controllers do with the position and ground velocity.

Why the slow leg runs at 1.35 m/s, not slower: on Prestero's Appendix B model the vehicle is
7 N positively buoyant and needs about -9 deg of stern plane at 1500 rpm (1.48 m/s trimmed) to
hold depth; the fin force goes with u^2, so below about 1.25 m/s (1250 rpm) the stern plane
saturates at 13.6 deg and no level trim exists (the vehicle pitches down, slows to a few tenths
of a m/s and still rises; see :mod:`remus_env.control_data`). 1.35 m/s leaves a margin. At
the top, 2000 rpm gives about 2.03 m/s trimmed, so 1.9 m/s is reachable with headroom.

Depth changes are 5-15 m and heading changes at most 90 deg: at the autopilot's 20 deg pitch
limit the vehicle dives at only about 0.3-0.5 m/s, so a 15 m change takes 40-50 s of the 90 s.

:func:`quick_schedule` is a 60 s schedule for tests: a 5 m dive and a 30 deg turn at t = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from remus_env.numbers import finite_real
from remus_env.params import resolve_params
from remus_env.simulator import cruise_speed, default_state
from remus_env.state import PSI, U

__all__ = ["Schedule", "standard_schedules", "quick_schedule", "DEPTH_RANGE", "SPEED_RANGE", "MAX_RPM_RANGE"]

#: accepted depth set-points [m]: the depth-heading task's set-point range, 2 m clear of the
#: surface (z < 0 terminates) and of the 100 m rating (z > 100 m terminates)
DEPTH_RANGE = (2.0, 98.0)

#: accepted speed set-points [m/s] (surge through the water): about 800-2000 rpm on the default
#: parameters, whose untrimmed cruise speed is 0.82 m/s at 800 rpm and 2.06 m/s at 2000 rpm (the
#: propeller's maximum), with a margin above for other parameter sets. This is a plausibility
#: check, not the feasible envelope: below about 1.25 m/s the Appendix B vehicle cannot hold a
#: depth and above about 2.03 m/s its propeller saturates (module docstring)
SPEED_RANGE = (0.8, 2.2)

#: accepted start propeller speeds [rpm]
MAX_RPM_RANGE = (0.0, 2000.0)


def _floats(name: str, value: Any) -> tuple[float, ...]:
    """``value`` as a non-empty tuple of finite floats.

    :param name: the field's name, for the message; :param value: what the caller gave
    :raises ValueError: naming ``name``
    """
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
        raise ValueError(f"{name} must be a sequence of numbers, got {value!r}"[:300])
    out = []
    for v in value:
        f = finite_real(v)
        if f is None:
            raise ValueError(f"{name} must hold finite numbers, got {v!r} in {list(value)!r}"[:300])
        out.append(f)
    if not out:
        raise ValueError(f"{name} must hold at least one value")
    return tuple(out)


def _float(name: str, value: Any) -> float:
    """``value`` as a finite float.

    :param name: the field's name, for the message; :param value: what the caller gave
    :raises ValueError: naming ``name``
    """
    f = finite_real(value)
    if f is None:
        raise ValueError(f"{name} must be a finite number, got {value!r}"[:300])
    return f


@dataclass(frozen=True)
class Schedule:
    """Piecewise-constant set-points: from ``times[i]`` on, ``[depth[i], heading[i], speed[i]]``.

    :param name: the schedule's name (in results)
    :param times: the change times [s], the first 0.0, strictly increasing
    :param depth: depth set-points [m, down], each in :data:`DEPTH_RANGE`
    :param heading: heading set-points [rad] (any finite value; the controllers wrap errors)
    :param speed: surge speed set-points [m/s, through the water], each in :data:`SPEED_RANGE`
    :param duration: episode length [s], after the last change time
    :param current: constant NED ocean current [m/s] given to the env, or None (still water)
    :param start_depth: the start's depth [m], in :data:`DEPTH_RANGE`
    :param start_heading: the start's heading [rad]
    :param start_rpm: the propeller speed held before the start [rpm], in [0, 2000]; the start
        surge speed is :func:`~remus_env.simulator.cruise_speed` of it
    :raises ValueError: naming the field and the problem
    """

    name: str
    times: tuple[float, ...]
    depth: tuple[float, ...]
    heading: tuple[float, ...]
    speed: tuple[float, ...]
    duration: float
    current: "tuple[float, float, float] | None" = None
    start_depth: float = 20.0
    start_heading: float = 0.0
    start_rpm: float = 1500.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        fields = {key: _floats(key, getattr(self, key)) for key in ("times", "depth", "heading", "speed")}
        n = len(fields["times"])
        for key in ("depth", "heading", "speed"):
            if len(fields[key]) != n:
                raise ValueError(f"{key} must have one value per change time ({n} times), got {len(fields[key])}")
        times = fields["times"]
        if times[0] != 0.0:
            raise ValueError(f"times must start at 0.0, got {times[0]!r}")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"times must be strictly increasing, got {list(times)}")
        lo, hi = DEPTH_RANGE
        if any(not lo <= z <= hi for z in fields["depth"]):
            raise ValueError(f"depth set-points must be in [{lo:g}, {hi:g}] m, got {list(fields['depth'])}")
        lo, hi = SPEED_RANGE
        if any(not lo <= u <= hi for u in fields["speed"]):
            raise ValueError(f"speed set-points must be in [{lo:g}, {hi:g}] m/s (about 800-2000 rpm), "
                             f"got {list(fields['speed'])}")
        duration = _float("duration", self.duration)
        if duration <= times[-1]:
            raise ValueError(f"duration must be longer than the last change time {times[-1]:g} s, got {duration:g}")
        current = None
        if self.current is not None:
            current = _floats("current", self.current)
            if len(current) != 3:
                raise ValueError(f"current must be 3 numbers [north, east, down] m/s or None, got {self.current!r}")
        start_depth = _float("start_depth", self.start_depth)
        if not DEPTH_RANGE[0] <= start_depth <= DEPTH_RANGE[1]:
            raise ValueError(f"start_depth must be in [{DEPTH_RANGE[0]:g}, {DEPTH_RANGE[1]:g}] m, got {start_depth:g}")
        start_heading = _float("start_heading", self.start_heading)
        start_rpm = _float("start_rpm", self.start_rpm)
        if not MAX_RPM_RANGE[0] <= start_rpm <= MAX_RPM_RANGE[1]:
            raise ValueError(f"start_rpm must be in [{MAX_RPM_RANGE[0]:g}, {MAX_RPM_RANGE[1]:g}] rpm, got {start_rpm:g}")
        for key, value in {**fields, "duration": duration, "current": current, "start_depth": start_depth,
                           "start_heading": start_heading, "start_rpm": start_rpm}.items():
            object.__setattr__(self, key, value)  # normalised: tuples of floats, floats

    # ------------------------------------------------------------------ set-points
    @property
    def values(self) -> np.ndarray:
        """The set-points (n_changes, 3) ``[depth, heading, speed]``, one row per change time."""
        return np.column_stack([self.depth, self.heading, self.speed])

    def index(self, t: "float | np.ndarray") -> np.ndarray:
        """The segment index of time(s) ``t`` (times before 0 are in the first segment, times after
        ``duration`` in the last).

        :param t: time(s) [s]
        """
        i = np.searchsorted(np.asarray(self.times), np.asarray(t, dtype=float), side="right") - 1
        return np.clip(i, 0, len(self.times) - 1)

    def __call__(self, t: "float | np.ndarray") -> np.ndarray:
        """The set-point ``[depth m, heading rad, speed m/s]`` at time ``t``: (3,) for a scalar
        ``t``, (n, 3) for n times.

        :param t: time(s) since the start [s]
        """
        return self.values[self.index(t)]

    def segments(self) -> list[tuple[float, float]]:
        """``(t_start, t_end)`` [s] of each set-point (the last ends at ``duration``)."""
        ends = (*self.times[1:], self.duration)
        return list(zip(self.times, ends))

    def start_state(self, params: Any = None) -> np.ndarray:
        """The start (12,): straight, level cruise at ``start_depth``, heading ``start_heading``,
        u = :func:`~remus_env.simulator.cruise_speed` of ``start_rpm`` (1.5436 m/s at 1500 rpm on
        the default parameters), every other state 0.

        :param params: parameter set name / overrides / :class:`~remus_env.params.Remus100Params`
            (None: the default set)
        """
        p = resolve_params(params)
        s = default_state(p, self.start_depth)
        s[U] = cruise_speed(p, self.start_rpm)
        s[PSI] = self.start_heading
        return s

    @property
    def start_command(self) -> list[float]:
        """The actuators held before the start ``[start_rpm, 0, 0]`` (the env's ``options["command"]``)."""
        return [self.start_rpm, 0.0, 0.0]

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        """The schedule as JSON-ready Python values (lists and floats)."""
        return {"name": self.name, "times": list(self.times), "depth": list(self.depth),
                "heading": list(self.heading), "speed": list(self.speed), "duration": self.duration,
                "current": None if self.current is None else list(self.current),
                "start_depth": self.start_depth, "start_heading": self.start_heading, "start_rpm": self.start_rpm}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Schedule":
        """The schedule of :meth:`to_dict`'s dictionary (checked as the constructor checks).

        :param d: the dictionary
        :raises ValueError: for unknown or missing keys, or invalid values
        """
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown schedule keys {sorted(unknown)}; known: {sorted(known)}")
        missing = {"name", "times", "depth", "heading", "speed", "duration"} - set(d)
        if missing:
            raise ValueError(f"missing schedule keys {sorted(missing)}")
        current = d.get("current")
        return cls(**{**d, "current": None if current is None else tuple(current)})


# ----------------------------------------------------------------------------- the benchmark
DEG = math.pi / 180.0
CRUISE = 1.54  # m/s: cruise at 1500 rpm, 1.5436 m/s untrimmed
TIMES = (0.0, 90.0, 180.0, 270.0)
DURATION = 360.0
#: the ``"current"`` schedule's current [m/s, NED]: 0.3 m/s towards the east
CROSS_CURRENT = (0.0, 0.3, 0.0)


def standard_schedules() -> dict[str, Schedule]:
    """The planning benchmark's schedules by name (see the module docstring)."""
    def depth_heading(name: str, current: "tuple[float, float, float] | None" = None) -> Schedule:
        """The depth and heading steps at 1.54 m/s, named ``name``, in ``current``.

        :param name: the schedule's name; :param current: the NED current [m/s] or None
        """
        return Schedule(name, times=TIMES, depth=(30.0, 30.0, 15.0, 22.0), heading=(0.0, 45 * DEG, 45 * DEG, -30 * DEG),
                        speed=(CRUISE,) * 4, duration=DURATION, current=current)

    return {
        "depth_heading": depth_heading("depth_heading"),
        "speed_heading": Schedule("speed_heading", times=TIMES, depth=(20.0, 20.0, 28.0, 20.0),
                                  heading=(0.0, 60 * DEG, 60 * DEG, 0.0), speed=(1.9, 1.9, 1.35, CRUISE),
                                  duration=DURATION),
        "current": depth_heading("current", CROSS_CURRENT),
    }


def quick_schedule() -> Schedule:
    """A 60 s schedule for tests: from 20 m, heading 0, to 25 m and 30 deg at t = 0, 1.54 m/s."""
    return Schedule("quick", times=(0.0,), depth=(25.0,), heading=(30 * DEG,), speed=(CRUISE,), duration=60.0)
