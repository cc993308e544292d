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
``"vertical_current"``
    ``"depth_heading"``'s set-points in a constant current with a vertical component,
    :data:`VERTICAL_CURRENT`. The states' velocities are through the water and the current
    moves the position (:mod:`remus_env.dynamics`), so a horizontal current changes only the
    track (x, y) and not depth or heading tracking; the 0.08 m/s down-welling carries the
    vehicle down, and every controller must climb through the water to hold depth (an integral
    action, or a model that knows the water).
``"gauss_markov_current"``
    ``"depth_heading"``'s set-points in a time-varying Gauss-Markov current,
    :data:`GAUSS_MARKOV_CURRENT` (realisation seed ``current_seed`` 0): its vertical angle
    wanders, so the depth disturbance changes sign and size along the run. The true-model MPC
    knows the current's mean only (:attr:`Schedule.mean_current`).

Path following in a cross current (where a horizontal current matters) is
``benchmarks/bench_path_following.py``'s.

:func:`random_schedule` draws seeded schedules over :data:`ENVELOPE` (depth 3-95 m, near-surface
starts included, heading changes up to 180 deg, speeds 1.3-2.0 m/s, combined dive-and-turn legs).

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

from remus_env.currents import gauss_markov_spec, ned_velocity
from remus_env.numbers import finite_real
from remus_env.params import resolve_params
from remus_env.simulator import cruise_speed, default_state
from remus_env.state import PSI, U
from remus_env.tasks import wrap_angle

__all__ = ["Schedule", "standard_schedules", "quick_schedule", "random_schedule", "random_schedules", "check_envelope",
           "ENVELOPE", "DEPTH_RANGE", "SPEED_RANGE", "MAX_RPM_RANGE"]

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
    :param current: the ocean current given to the env: 3 constant NED components [m/s], a
        Gauss-Markov current ``{"model": "gauss_markov", ...}`` (:mod:`remus_env.currents`; its
        realisation seeded with ``current_seed``), or None (still water)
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
    current: "tuple[float, float, float] | Mapping[str, Any] | None" = None
    start_depth: float = 20.0
    start_heading: float = 0.0
    start_rpm: float = 1500.0
    current_seed: int = 0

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
        current: Any = None
        if isinstance(self.current, Mapping):
            current = gauss_markov_spec(self.current).to_dict()  # checked, every key spelt out
        elif self.current is not None:
            current = _floats("current", self.current)
            if len(current) != 3:
                raise ValueError(f"current must be 3 numbers [north, east, down] m/s, a Gauss-Markov "
                                 f"dict or None, got {self.current!r}"[:300])
        if isinstance(self.current_seed, bool) or not isinstance(self.current_seed, (int, np.integer)) \
                or self.current_seed < 0:
            raise ValueError(f"current_seed must be an integer >= 0, got {self.current_seed!r}")
        start_depth = _float("start_depth", self.start_depth)
        if not DEPTH_RANGE[0] <= start_depth <= DEPTH_RANGE[1]:
            raise ValueError(f"start_depth must be in [{DEPTH_RANGE[0]:g}, {DEPTH_RANGE[1]:g}] m, got {start_depth:g}")
        start_heading = _float("start_heading", self.start_heading)
        start_rpm = _float("start_rpm", self.start_rpm)
        if not MAX_RPM_RANGE[0] <= start_rpm <= MAX_RPM_RANGE[1]:
            raise ValueError(f"start_rpm must be in [{MAX_RPM_RANGE[0]:g}, {MAX_RPM_RANGE[1]:g}] rpm, got {start_rpm:g}")
        for key, value in {**fields, "duration": duration, "current": current, "start_depth": start_depth,
                           "start_heading": start_heading, "start_rpm": start_rpm,
                           "current_seed": int(self.current_seed)}.items():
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
    def mean_current(self) -> "tuple[float, float, float] | None":
        """The current's NED mean [m/s] (a constant current itself; a Gauss-Markov current's
        stationary means of speed, direction and vertical angle as a vector; None in still water):
        what a model that knows the water but not its realisation assumes."""
        if self.current is None or not isinstance(self.current, Mapping):
            return self.current
        c = self.current
        x = np.array([[c["mean_speed"], c["direction"], c["vertical_angle"]]], dtype=float)
        v = ned_velocity(x)[0]
        return (float(v[0]), float(v[1]), float(v[2]))

    @property
    def start_command(self) -> list[float]:
        """The actuators held before the start ``[start_rpm, 0, 0]`` (the env's ``options["command"]``)."""
        return [self.start_rpm, 0.0, 0.0]

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        """The schedule as JSON-ready Python values (lists and floats)."""
        return {"name": self.name, "times": list(self.times), "depth": list(self.depth),
                "heading": list(self.heading), "speed": list(self.speed), "duration": self.duration,
                "current": (None if self.current is None else dict(self.current) if isinstance(self.current, Mapping)
                            else list(self.current)),
                "start_depth": self.start_depth, "start_heading": self.start_heading, "start_rpm": self.start_rpm,
                "current_seed": self.current_seed}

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
        if current is not None and not isinstance(current, Mapping):
            current = tuple(current)
        return cls(**{**d, "current": current})


# ----------------------------------------------------------------------------- the benchmark
DEG = math.pi / 180.0
CRUISE = 1.54  # m/s: cruise at 1500 rpm, 1.5436 m/s untrimmed
TIMES = (0.0, 90.0, 180.0, 270.0)
DURATION = 360.0


#: the ``"vertical_current"`` schedule's current [m/s, NED]: 0.2 m/s across the start track and
#: 0.08 m/s downwards (a down-welling: the vehicle must climb through the water to hold depth)
VERTICAL_CURRENT = (0.0, 0.2, 0.08)
#: the ``"gauss_markov_current"`` schedule's current: 0.3 m/s mean towards the east, its speed,
#: direction and vertical angle wandering with time constants of 50 s (sigma 0.1 m/s, 0.5 rad,
#: 0.2 rad: a vertical component of about +/-0.06 m/s)
GAUSS_MARKOV_CURRENT = {"model": "gauss_markov", "mean_speed": 0.3, "mu": 0.02, "sigma": 0.1,
                        "speed_range": [0.0, 0.8], "direction": math.pi / 2, "direction_sigma": 0.5,
                        "vertical_sigma": 0.2, "vertical_range": [-0.6, 0.6]}


def standard_schedules() -> dict[str, Schedule]:
    """The planning benchmark's named schedules (see the module docstring)."""
    def depth_heading(name: str, current: Any = None) -> Schedule:
        """The depth and heading steps at 1.54 m/s, named ``name``, in ``current``.

        :param name: the schedule's name; :param current: the current (as :class:`Schedule` takes it)
        """
        return Schedule(name, times=TIMES, depth=(30.0, 30.0, 15.0, 22.0), heading=(0.0, 45 * DEG, 45 * DEG, -30 * DEG),
                        speed=(CRUISE,) * 4, duration=DURATION, current=current)

    return {
        "depth_heading": depth_heading("depth_heading"),
        "speed_heading": Schedule("speed_heading", times=TIMES, depth=(20.0, 20.0, 28.0, 20.0),
                                  heading=(0.0, 60 * DEG, 60 * DEG, 0.0), speed=(1.9, 1.9, 1.35, CRUISE),
                                  duration=DURATION),
        "vertical_current": depth_heading("vertical_current", VERTICAL_CURRENT),
        "gauss_markov_current": depth_heading("gauss_markov_current", GAUSS_MARKOV_CURRENT),
    }


# ----------------------------------------------------------------------------- random schedules
#: the envelope the random schedules (and the benchmark's schedules) stay in: depth set-points
#: [m], the largest heading change of one leg [deg], speed set-points [m/s] (above the 1.25 m/s
#: below which no level trim exists, below the propeller's 2.03 m/s)
ENVELOPE: dict[str, Any] = {"depth": (3.0, 95.0), "heading_change_deg": 180.0, "speed": (1.3, 2.0)}
#: the kinds of leg a random schedule draws, with their weights
LEG_KINDS = {"dive_turn": 0.45, "dive": 0.2, "turn": 0.2, "speed": 0.15}


def check_envelope(schedule: Schedule) -> None:
    """Refuse a schedule whose set-points leave :data:`ENVELOPE` (``ValueError`` naming the first).

    :param schedule: the schedule
    """
    lo, hi = (float(v) for v in ENVELOPE["depth"])
    for z in (schedule.start_depth, *schedule.depth):
        if not lo <= z <= hi:
            raise ValueError(f"schedule {schedule.name!r}: depth {z:g} m is outside the envelope [{lo:g}, {hi:g}] m")
    lo, hi = (float(v) for v in ENVELOPE["speed"])
    for u in schedule.speed:
        if not lo - 1e-9 <= u <= hi + 1e-9:
            raise ValueError(f"schedule {schedule.name!r}: speed {u:g} m/s is outside the envelope [{lo:g}, {hi:g}] m/s")


def random_schedule(seed: int, *, legs: int = 3, leg_seconds: float = 60.0, near_surface: float = 0.25,
                    depth_rate: float = 0.2) -> Schedule:
    """A seeded random set-point schedule inside :data:`ENVELOPE`, named ``"random_SEED"``.

    The start: depth uniform over the envelope's depths, or with probability ``near_surface``
    uniform in 3-8 m; heading uniform in [-180, 180) deg; 1500 rpm. Each of ``legs`` legs of
    ``leg_seconds`` is a kind of :data:`LEG_KINDS` (drawn by weight): a depth change (``dive``,
    both signs) of 3 m up to ``depth_rate * leg_seconds`` m (so the change is made in the first
    half of the leg at the 20 deg pitch limit's 0.4-0.5 m/s), reflected into the envelope; a
    heading change of 20-180 deg either way (``turn``); both at once (``dive_turn``); or a speed
    set-point uniform in the envelope's speeds (``speed``). Other channels hold.

    :param seed: the generator's seed (>= 0)
    :param legs: number of legs (>= 1)
    :param leg_seconds: length of each [s] (>= 20)
    :param near_surface: probability of a near-surface start, in [0, 1]
    :param depth_rate: largest depth change per second of leg [m/s], in (0, 0.5]
    :raises ValueError: for an argument out of its range
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if isinstance(legs, bool) or not isinstance(legs, (int, np.integer)) or legs < 1:
        raise ValueError(f"legs must be an integer >= 1, got {legs!r}")
    leg_seconds = _float("leg_seconds", leg_seconds)
    if leg_seconds < 20.0:
        raise ValueError(f"leg_seconds must be >= 20 s, got {leg_seconds:g}")
    near_surface = _float("near_surface", near_surface)
    if not 0.0 <= near_surface <= 1.0:
        raise ValueError(f"near_surface must be in [0, 1], got {near_surface:g}")
    depth_rate = _float("depth_rate", depth_rate)
    if not 0.0 < depth_rate <= 0.5:
        raise ValueError(f"depth_rate must be in (0, 0.5] m/s, got {depth_rate:g}")
    rng = np.random.default_rng(int(seed))
    z_lo, z_hi = (float(v) for v in ENVELOPE["depth"])
    u_lo, u_hi = (float(v) for v in ENVELOPE["speed"])
    z = float(rng.uniform(z_lo, 8.0) if rng.random() < near_surface else rng.uniform(z_lo, z_hi))
    psi = float(rng.uniform(-math.pi, math.pi))
    start_depth, start_heading, u = z, psi, CRUISE
    kinds, weights = list(LEG_KINDS), np.array(list(LEG_KINDS.values()))
    depth, heading, speed = [], [], []
    max_dz = max(3.0, depth_rate * leg_seconds)
    for _ in range(int(legs)):
        kind = kinds[int(rng.choice(len(kinds), p=weights / weights.sum()))]
        if "dive" in kind:
            dz = float(rng.uniform(3.0, max_dz)) * (1.0 if rng.random() < 0.5 else -1.0)
            z = z + dz
            if not z_lo <= z <= z_hi:  # reflected into the envelope
                z = z - 2.0 * dz
            z = min(max(z, z_lo), z_hi)
        if "turn" in kind:
            dpsi = math.radians(float(rng.uniform(20.0, ENVELOPE["heading_change_deg"])))
            psi = float(wrap_angle(np.asarray(psi + (dpsi if rng.random() < 0.5 else -dpsi))))
        if kind == "speed":
            u = float(rng.uniform(u_lo, u_hi))
        depth.append(z)
        heading.append(psi)
        speed.append(u)
    times = tuple(i * leg_seconds for i in range(int(legs)))
    return Schedule(f"random_{int(seed)}", times=times, depth=tuple(depth), heading=tuple(heading),
                    speed=tuple(speed), duration=float(legs) * leg_seconds, start_depth=start_depth,
                    start_heading=start_heading)


def random_schedules(seeds: Sequence[int], **kwargs: Any) -> dict[str, Schedule]:
    """:func:`random_schedule` of every seed, by name (``kwargs`` as it takes them).

    :param seeds: distinct seeds
    :raises ValueError: for a repeated seed
    """
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct, got {list(seeds)}")
    out = {}
    for seed in seeds:
        schedule = random_schedule(seed, **kwargs)
        out[schedule.name] = schedule
    return out


def quick_schedule() -> Schedule:
    """A 60 s schedule for tests: from 20 m, heading 0, to 25 m and 30 deg at t = 0, 1.54 m/s."""
    return Schedule("quick", times=(0.0,), depth=(25.0,), heading=(30 * DEG,), speed=(CRUISE,), duration=60.0)
