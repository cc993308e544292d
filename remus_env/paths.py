"""3-D paths for path following: waypoint paths, their geometry and the errors of a vehicle to them.

A :class:`Path3D` goes through NED waypoints ``(m, 3)`` ``[x north, y east, z down]`` (m). Its
horizontal track is the polyline through the waypoints' (x, y), optionally with every interior
corner rounded by a circular arc of radius ``radius`` (a fillet tangent to both legs: the
"smooth curves" of the path; ``radius=0``, the default, keeps straight segments and sharp
corners). Its depth is a function of the horizontal arc length s: linear in s between the
waypoints, each waypoint's depth holding at the point of the track nearest to it (the corner
itself, or the middle of its fillet).

The track is a list of **elements**, each a line or an arc, each with depth linear along it
(a fillet is cut in two at its middle, where the depth profile has its knot). For a position
p = (x, y, z) projected onto element k (started at along-track distance s_k):

line from p_k with unit tangent t = (cos pi_h, sin pi_h)::

    a   = (p - p_k) . t                                       along the element
    y_e = -(x - x_k) sin pi_h + (y - y_k) cos pi_h            cross-track (Fossen 2021, ch. 12)

arc of centre c, radius R, turning sigma = +1 (starboard: psi increasing) or -1 (port), from
the polar angle phi_0 (phi = atan2(y - c_y, x - c_x))::

    a    = R sigma wrap(phi - phi_0)
    y_e  = -sigma (|p - c| - R)
    pi_h = phi + sigma pi / 2,    curvature kappa = sigma / R

and then, for both, the along-track distance, the path's depth and elevation there, and the
vertical-track error::

    s     = s_k + a
    z_p   = z_k + (dz/ds)_k a,     pi_v = -atan((dz/ds)_k)    (pi_v > 0: the path climbs)
    z_e   = z - z_p                                           (> 0: below the path)

Decisions:

- **Signs** are Fossen's: the cross-track error y_e is positive to starboard of the path
  direction (east of a path going north), the vertical-track error z_e positive below the
  path (deeper, z down), the path azimuth pi_h from north towards east.
- **Errors are horizontal and vertical**, not measured in the path-tangential frame rotated
  by the elevation (Fossen's 3-D e = R_y(pi_v)^T R_z(pi_h)^T (p - p_k)): z_e is the depth
  difference a depth sensor sees and y_e the horizontal distance. For the gentle slopes of an
  AUV path the two differ by the factor cos(pi_v) (0.4 % at 5 deg).
- **Progress, not nearest point.** Which element a vehicle is on is state
  (:class:`PathTracker`): it starts on the first and moves on to the next, never back, once
  the along-track distance passes the element's end (Fossen's "passed the normal plane of the
  next waypoint" switching criterion) or once it is ahead of the next element's start and
  nearer to that element's line than to the current one's (a vehicle that cut a corner on the
  inside, which never passes the normal plane of a 90 deg corner). The nearest-point projection would jump
  between the parallel legs of a lawnmower or across a self-crossing path. On the first
  element a is not clipped (s < 0 before the start) and on the last it runs past the end (the
  path is complete once s >= the path's length); at a sharp corner s and y_e jump when the
  element changes (a fillet removes the jump).
- A fillet must fit: its tangent length R tan(turn / 2) at both ends of every leg together at
  most the leg's horizontal length; otherwise :class:`ValueError` names the waypoint. A
  U-turn (a turn of 180 deg at one waypoint) cannot be filleted; make it two 90 deg corners.
  Consecutive waypoints must be at least 0.01 m apart horizontally (vertical-only legs are
  refused: the vehicle cannot follow them).
- :class:`PathTracker` is batched: n vehicles, each with its own path (of any number of
  elements), packed into padded arrays, so one :meth:`PathTracker.update` projects every
  vehicle with a handful of numpy operations.

Paths: :func:`lawnmower_path` (a survey pattern: parallel legs joined by short cross legs, a
depth change on every cross leg) and :func:`random_path` (seeded random legs from a start pose).
``Path3D.from_option`` parses what ``reset(options={"path": ...})`` accepts.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numba
import numpy as np

__all__ = ["Path3D", "PathTracker", "PathErrors", "lawnmower_path", "random_path", "random_waypoints",
           "line_elements", "parse_paths", "LINE", "ARC", "MIN_LEG"]

LINE, ARC = 0, 1
#: shortest horizontal leg between consecutive waypoints [m]
MIN_LEG = 0.01
#: largest coordinate accepted in a waypoint [m]
MAX_COORDINATE = 1e7


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class Path3D:
    """A 3-D waypoint path (see the module docstring).

    :param waypoints: (m, 3) NED waypoints [x north, y east, z down] in m, m >= 2
    :param radius: fillet radius at the interior corners [m] (0: sharp corners)
    :raises ValueError: naming the problem (shape, non-finite values, a waypoint too close to
        the previous one, a fillet that does not fit)
    """

    waypoints: np.ndarray
    radius: float = 0.0
    #: (E,) LINE or ARC
    kind: np.ndarray = field(init=False, repr=False)
    #: (E, 2) line start point, or arc centre
    point: np.ndarray = field(init=False, repr=False)
    #: (E, 2) line unit tangent, or (arc start polar angle phi_0, turn sign sigma)
    shape: np.ndarray = field(init=False, repr=False)
    #: (E,) element lengths (horizontal) [m]
    length: np.ndarray = field(init=False, repr=False)
    #: (E,) along-track distance at each element's start [m]
    start: np.ndarray = field(init=False, repr=False)
    #: (E,) path depth at each element's start [m] and (E,) its slope dz/ds
    depth: np.ndarray = field(init=False, repr=False)
    slope: np.ndarray = field(init=False, repr=False)
    #: depth profile knots: (m,) along-track distance and depth of each waypoint
    knot_s: np.ndarray = field(init=False, repr=False)
    knot_z: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        try:
            w = np.array(self.waypoints, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"path waypoints must be an (m, 3) array of numbers [x, y, z] (m), got "
                             f"{self.waypoints!r}"[:300]) from None
        if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 2:
            raise ValueError(f"path waypoints must have shape (m, 3) with m >= 2 [x north, y east, z down], "
                             f"got shape {w.shape}")
        if not np.isfinite(w).all() or np.abs(w).max() > MAX_COORDINATE:
            raise ValueError(f"path waypoints must be finite and within {MAX_COORDINATE:g} m, got {w.tolist()}"[:300])
        r = float(self.radius)
        if not (math.isfinite(r) and 0.0 <= r <= MAX_COORDINATE):
            raise ValueError(f"path radius must be a finite number >= 0 (m), got {self.radius!r}")
        w.setflags(write=False)
        object.__setattr__(self, "waypoints", w)
        object.__setattr__(self, "radius", r)
        self._build()

    # ------------------------------------------------------------------ construction
    def _build(self) -> None:
        w = self.waypoints
        if self.radius == 0.0:  # sharp corners: straight elements only, built as a batch of one
            point, shape, length, start, depth, slope, knot_s = (a[0] for a in line_elements(w[None]))
            for name, value in (("kind", np.full(len(length), LINE, dtype=np.int64)), ("point", point),
                                ("shape", shape), ("length", length), ("start", start), ("depth", depth),
                                ("slope", slope), ("knot_s", knot_s), ("knot_z", w[:, 2].copy())):
                value.setflags(write=False)
                object.__setattr__(self, name, value)
            return
        xy = w[:, :2]
        legs = np.diff(xy, axis=0)
        leg_len = np.hypot(legs[:, 0], legs[:, 1])
        short = np.flatnonzero(leg_len < MIN_LEG)
        if short.size:
            i = int(short[0]) + 1
            raise ValueError(f"path waypoint {i} {w[i].tolist()} is within {MIN_LEG} m (horizontally) of "
                             f"waypoint {i - 1}: legs must have a horizontal length")
        tangents = legs / leg_len[:, None]
        heading = np.arctan2(tangents[:, 1], tangents[:, 0])
        m = len(w)
        turn = np.zeros(m)  # signed turn at each interior waypoint
        turn[1:-1] = _wrap(heading[1:] - heading[:-1])
        cut = np.zeros(m)  # tangent length of each fillet
        if self.radius > 0:
            for i in range(1, m - 1):
                if abs(turn[i]) > np.pi - 1e-6:
                    raise ValueError(f"path waypoint {i} {w[i].tolist()} turns back by 180 deg: a fillet cannot "
                                     f"round it; split the U-turn into two corners")
                cut[i] = self.radius * math.tan(abs(turn[i]) / 2.0)
            for j in range(m - 1):
                if cut[j] + cut[j + 1] > leg_len[j] + 1e-9:
                    bad = j + 1 if cut[j + 1] > 0 else j
                    raise ValueError(f"path radius {self.radius:g} m does not fit at waypoint {bad} {w[bad].tolist()}: "
                                     f"the fillets need {cut[j] + cut[j + 1]:.3g} m of the {leg_len[j]:.3g} m leg "
                                     f"between waypoints {j} and {j + 1}")
        kinds: list[int] = []
        points: list[tuple[float, float]] = []
        shapes: list[tuple[float, float]] = []
        lengths: list[float] = []
        knot_s = np.zeros(m)
        s = 0.0
        for j in range(m - 1):
            # the straight part of leg j, then the fillet at waypoint j + 1 in two halves
            p0 = xy[j] + tangents[j] * cut[j]
            straight = leg_len[j] - cut[j] - cut[j + 1]
            if straight > 1e-12 or not kinds:
                kinds.append(LINE)
                points.append((float(p0[0]), float(p0[1])))
                shapes.append((float(tangents[j, 0]), float(tangents[j, 1])))
                lengths.append(max(straight, 0.0))
                s += lengths[-1]
            if j + 1 < m - 1 and cut[j + 1] > 0:
                sigma = 1.0 if turn[j + 1] > 0 else -1.0
                normal = sigma * np.array([-tangents[j, 1], tangents[j, 0]])  # towards the centre
                entry = xy[j + 1] - tangents[j] * cut[j + 1]
                centre = entry + self.radius * normal
                phi0 = math.atan2(entry[1] - centre[1], entry[0] - centre[0])
                half = self.radius * abs(turn[j + 1]) / 2.0
                for k in range(2):
                    kinds.append(ARC)
                    points.append((float(centre[0]), float(centre[1])))
                    shapes.append((phi0 + sigma * k * abs(turn[j + 1]) / 2.0, sigma))
                    lengths.append(half)
                    if k == 0:
                        s += half
                        knot_s[j + 1] = s
                    else:
                        s += half
            else:
                knot_s[j + 1] = s
        kind = np.array(kinds, dtype=np.int64)
        length = np.array(lengths)
        start = np.concatenate([[0.0], np.cumsum(length)[:-1]])
        # depth linear in s between the knots; each element lies between two knots
        depth = np.interp(start, knot_s, w[:, 2])
        end_depth = np.interp(start + length, knot_s, w[:, 2])
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = np.where(length > 0, (end_depth - depth) / np.where(length > 0, length, 1.0), 0.0)
        if len(length) and length[0] == 0.0:  # a zero-length first line (a path that starts in a fillet)
            slope[0] = 0.0
        for name, value in (("kind", kind), ("point", np.array(points)), ("shape", np.array(shapes)),
                            ("length", length), ("start", start), ("depth", depth), ("slope", slope),
                            ("knot_s", knot_s), ("knot_z", w[:, 2].copy())):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ queries
    @property
    def total_length(self) -> float:
        """The horizontal length of the track [m]."""
        return float(self.start[-1] + self.length[-1])

    @property
    def elements(self) -> int:
        """The number of elements (lines and half-arcs)."""
        return int(len(self.kind))

    def depth_at(self, s: "float | np.ndarray") -> np.ndarray:
        """The path depth z_p [m] at along-track distance(s) ``s`` (held at the ends)."""
        return np.interp(s, self.knot_s, self.knot_z)

    def sample(self, spacing: float = 0.5) -> np.ndarray:
        """Points (N, 3) along the path every ``spacing`` m of track (for plots)."""
        pts: list[np.ndarray] = []
        for e in range(self.elements):
            a = np.linspace(0.0, self.length[e], max(2, int(math.ceil(self.length[e] / spacing)) + 1))
            if self.kind[e] == LINE:
                xy = self.point[e] + a[:, None] * self.shape[e]
            else:
                phi0, sigma = self.shape[e]
                r = self.radius
                phi = phi0 + sigma * a / r
                xy = self.point[e] + r * np.stack([np.cos(phi), np.sin(phi)], axis=1)
            z = self.depth[e] + self.slope[e] * a
            pts.append(np.column_stack([xy, z]))
        return np.concatenate(pts)

    def to_dict(self) -> dict[str, Any]:
        """The path as JSON-ready values (what :meth:`from_option` reads back)."""
        return {"waypoints": self.waypoints.tolist(), "radius": self.radius}

    @classmethod
    def from_option(cls, value: Any, where: str = "options['path']") -> "Path3D":
        """One path from what ``reset(options={"path": ...})`` takes: a :class:`Path3D`, (m, 3)
        waypoints, or ``{"waypoints": (m, 3), "radius": r}``.

        :param value: the value
        :param where: what to name in an error
        :raises ValueError: naming ``where`` and the problem
        """
        if isinstance(value, Path3D):
            return value
        try:
            if isinstance(value, Mapping):
                unknown = set(value) - {"waypoints", "radius"}
                if unknown or "waypoints" not in value:
                    raise ValueError(f"a path dict has keys 'waypoints' and optionally 'radius', "
                                     f"got {sorted(map(str, value))}")
                return cls(value["waypoints"], value.get("radius", 0.0))
            return cls(value)
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from None


def parse_paths(value: Any, rows: np.ndarray, n: int, where: str = "options['path']") -> "list[Path3D]":
    """The paths of vehicles ``rows`` (k of n) from a ``"path"`` option: one path for all of them
    (a :class:`Path3D`, (m, 3) waypoints or a path dict), or one per vehicle, a sequence of k
    paths (those being reset) or of n (all vehicles: cut to ``rows``); an (n or k, m, 3) array
    is one path per vehicle.

    :raises ValueError: naming ``where``, the vehicle and the problem
    """
    k = len(rows)
    if isinstance(value, (Path3D, Mapping)):
        return [Path3D.from_option(value, where)] * k
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        arr = None
    if arr is not None and arr.ndim == 2:
        return [Path3D.from_option(arr, where)] * k
    if arr is not None and arr.ndim != 3:
        raise ValueError(f"{where} must be one path ((m, 3) waypoints) or one per vehicle, got shape {arr.shape}")
    items = list(arr) if arr is not None else (list(value) if isinstance(value, Sequence) and
                                                not isinstance(value, (str, bytes)) else None)
    if items is None:
        raise ValueError(f"{where} must be a path ((m, 3) waypoints, a dict or a Path3D) or a list of them, "
                         f"got {value!r}"[:300])
    if len(items) == k:
        chosen = items
    elif len(items) == n:
        chosen = [items[int(i)] for i in rows]
    else:
        raise ValueError(f"{where} holds {len(items)} paths: give one path, or {k} (one per vehicle being reset)"
                         + (f" or {n} (one per vehicle)" if n != k else ""))
    return [Path3D.from_option(p, f"{where}[{int(rows[i]) if len(items) == n else i}]") for i, p in enumerate(chosen)]


def line_elements(waypoints: np.ndarray) -> tuple[np.ndarray, ...]:
    """The elements of k sharp-cornered paths at once (one straight element per leg): from
    waypoints (k, m, 3) (checked finite and within :data:`MAX_COORDINATE` by the caller),
    ``(point, shape, length, start, depth, slope, knot_s)`` shaped (k, m-1, 2), (k, m-1, 2),
    (k, m-1) x 4 and (k, m) as the :class:`Path3D` fields of the same names (the numbers of
    :meth:`PathTracker.set_lines`: both are :func:`_line_legs`).

    :raises ValueError: naming the waypoint within :data:`MIN_LEG` of the previous one
    """
    w = np.ascontiguousarray(waypoints, dtype=np.float64)
    k, m = w.shape[:2]
    elements = np.empty((k, m - 1, _ELEMENT_FIELDS))
    knot_s = np.empty((k, m))
    _check_legs(waypoints, _line_legs(w, elements, knot_s))
    return (elements[:, :, 0:2], elements[:, :, 2:4], elements[:, :, 4], elements[:, :, 5], elements[:, :, 6],
            elements[:, :, 7], knot_s)


def _check_legs(waypoints: np.ndarray, bad: int) -> None:
    """The error of :func:`_line_legs`'s ``bad`` (-1: none): path ``bad // m``, leg ``bad % m``."""
    if bad >= 0:
        m = waypoints.shape[1]
        k, i = bad // m, bad % m + 1
        raise ValueError(f"path waypoint {i} {waypoints[k, i].tolist()} is within {MIN_LEG} m (horizontally) of "
                         f"waypoint {i - 1}: legs must have a horizontal length")


@numba.njit(cache=True)
def _line_legs(w: np.ndarray, elements: np.ndarray, knot_s: np.ndarray) -> int:  # pragma: no cover  (compiled)
    """The straight elements of k paths through waypoints ``w`` (k, m, 3) into ``elements[i, leg]``
    ([point (2), unit tangent (2), length, start, depth, slope, azimuth, elevation],
    :data:`_ELEMENT_FIELDS`) and
    the along-track distance of each waypoint into ``knot_s`` (k, m). Returns -1, or (writing
    nothing) ``i * m + leg`` of the first leg shorter than :data:`MIN_LEG` (horizontally)."""
    k, m = w.shape[0], w.shape[1]
    for i in range(k):
        for leg in range(m - 1):
            if math.hypot(w[i, leg + 1, 0] - w[i, leg, 0], w[i, leg + 1, 1] - w[i, leg, 1]) < MIN_LEG:
                return i * m + leg
    for i in range(k):
        s = 0.0
        knot_s[i, 0] = 0.0
        for leg in range(m - 1):
            dx, dy = w[i, leg + 1, 0] - w[i, leg, 0], w[i, leg + 1, 1] - w[i, leg, 1]
            length = math.hypot(dx, dy)
            e = elements[i, leg]
            e[0], e[1] = w[i, leg, 0], w[i, leg, 1]
            e[2], e[3] = dx / length, dy / length
            e[4], e[5] = length, s
            e[6] = w[i, leg, 2]
            e[7] = (w[i, leg + 1, 2] - w[i, leg, 2]) / length
            e[8] = math.atan2(e[3], e[2])
            e[9] = -math.atan(e[7])
            s += length
            knot_s[i, leg + 1] = s
    return -1


# ----------------------------------------------------------------------------- batch projection
#: floats per packed element (:attr:`PathTracker.elements`): point (2), shape (2), length, start, depth, slope,
#: and, computed once when packed, a line's azimuth pi_h and every element's elevation pi_v
_ELEMENT_FIELDS = 10

@dataclass
class PathErrors:
    """Where n vehicles are relative to their paths (each (n,)).

    ``s`` along-track distance [m]; ``cross_track`` y_e [m] (+ starboard); ``vertical_track``
    z_e [m] (+ below); ``azimuth`` pi_h [rad] (the path's direction); ``elevation`` pi_v [rad]
    (+ climbing); ``curvature`` kappa [1/m] (+ turning to starboard); ``depth`` z_p [m], the
    path's depth at s; ``length`` the path's total length [m]; ``element`` the element index.
    """

    s: np.ndarray
    cross_track: np.ndarray
    vertical_track: np.ndarray
    azimuth: np.ndarray
    elevation: np.ndarray
    curvature: np.ndarray
    depth: np.ndarray
    length: np.ndarray
    element: np.ndarray


class PathTracker:
    """Paths and progress of n vehicles (see the module docstring: progress is state).

    :param n: number of vehicles
    :param switch_distance: move on from a line to a following line this far [m] before the
        line's end (Fossen's radius of acceptance, for guidance laws that turn early at sharp
        corners); 0 (the task's geometry): at the end. Never applied to arcs.
    """

    def __init__(self, n: int, switch_distance: float = 0.0) -> None:
        self.n = int(n)
        self._all = np.arange(self.n)
        self.switch_distance = float(switch_distance)
        self._paths: list["Path3D | None"] = [None] * self.n
        #: the waypoints of the paths given by :meth:`set_lines` (their Path3D made when asked for)
        self._waypoints: list["np.ndarray | None"] = [None] * self.n
        self.width = 0
        #: (n, width) padded element arrays: the Path3D fields of the same names; the float ones
        #: are views of one (n, width, :data:`_ELEMENT_FIELDS`) block, :attr:`elements` (what the
        #: compiled projection reads)
        self.elements: np.ndarray
        self.kind: np.ndarray
        self.point: np.ndarray
        self.shape: np.ndarray
        self.length: np.ndarray
        self.start: np.ndarray
        self.depth: np.ndarray
        self.slope: np.ndarray
        self._alloc(1)
        self.element = np.zeros(self.n, dtype=np.int64)
        self.count = np.ones(self.n, dtype=np.int64)
        #: (n, 2) per-vehicle [total length, radius]; ``total`` and ``radius`` are its columns
        self.lengths = np.zeros((self.n, 2))
        self.lengths[:, 1] = 1.0
        self.total = self.lengths[:, 0]
        self.radius = self.lengths[:, 1]

    @property
    def paths(self) -> "list[Path3D | None]":
        """Every vehicle's path (None before its first)."""
        for i, w in enumerate(self._waypoints):
            if w is not None:
                self._paths[i] = Path3D(w)
                self._waypoints[i] = None
        return self._paths

    def _alloc(self, width: int) -> None:
        """Room for ``width`` elements per vehicle, the paths packed so far kept."""
        old = self.width
        kind = np.zeros((self.n, width), dtype=np.int64)
        elements = np.zeros((self.n, width, _ELEMENT_FIELDS))
        elements[:, :, 2] = 1.0  # shape[0]: a unit tangent for the padding
        if old:
            kind[:, :old] = self.kind
            elements[:, :old] = self.elements
        self.kind, self.elements = kind, elements
        self.point = elements[:, :, 0:2]
        self.shape = elements[:, :, 2:4]
        self.length = elements[:, :, 4]
        self.start = elements[:, :, 5]
        self.depth = elements[:, :, 6]
        self.slope = elements[:, :, 7]
        self.width = width

    def _pack(self, i: int, path: Path3D) -> None:
        e = path.elements
        for name in ("kind", "point", "shape", "length", "start", "depth", "slope"):
            getattr(self, name)[i, :e] = getattr(path, name)

    def set_paths(self, rows: np.ndarray, paths: "Sequence[Path3D]") -> None:
        """Give vehicles ``rows`` new paths (and put them on their first element)."""
        rows = np.asarray(rows, dtype=np.int64)
        need = max((p.elements for p in paths), default=1)
        if need > self.width:
            self._alloc(need)
        for i, p in zip(rows, paths):
            self._paths[int(i)] = p
            self._waypoints[int(i)] = None
            self._pack(int(i), p)
            self.count[i] = p.elements
            self.total[i] = p.total_length
            self.radius[i] = p.radius if p.radius > 0 else 1.0
        _angles(rows, self.kind, self.elements, self.count)
        self.element[rows] = 0

    def set_lines(self, rows: np.ndarray, waypoints: np.ndarray) -> None:
        """Give vehicles ``rows`` the sharp-cornered paths through ``waypoints`` (k, m, 3) at once
        (:func:`line_elements`; as ``set_paths(rows, [Path3D(w) for w in waypoints])``, whose
        Path3D objects are made only when :attr:`paths` is read).

        :raises ValueError: for waypoints that are not finite or beyond :data:`MAX_COORDINATE`,
            or a leg shorter than :data:`MIN_LEG`
        """
        rows = np.asarray(rows, dtype=np.int64)
        w = np.ascontiguousarray(waypoints, dtype=np.float64)
        e = w.shape[1] - 1
        if e > self.width:
            self._alloc(e)
        bad = _pack_lines(w, rows, self.kind, self.elements, self.count, self.lengths, self.element)
        if bad == -2:
            raise ValueError(f"path waypoints must be finite and within {MAX_COORDINATE:g} m, got "
                             f"{waypoints.tolist()}"[:300])
        _check_legs(w, bad)
        for i, w in zip(rows.tolist(), waypoints):
            self._paths[i] = None
            self._waypoints[i] = w

    def update(self, positions: np.ndarray, rows: "np.ndarray | None" = None) -> PathErrors:
        """Project ``positions`` (k, 3) of vehicles ``rows`` (default all) onto their paths, moving
        each on to its next element by the switching rule (module docstring)."""
        rows = self._all if rows is None else np.asarray(rows, dtype=np.int64)
        pos = positions if isinstance(positions, np.ndarray) and positions.dtype == np.float64 else \
            np.asarray(positions, dtype=np.float64)
        if pos.shape != (len(rows), 3):
            raise ValueError(f"positions must have shape ({len(rows)}, 3), got {pos.shape}")
        out = np.empty((8, len(rows)))
        _project(pos, rows, self.kind, self.elements, self.count, self.lengths, self.element, self.switch_distance, out)
        element = self.element.copy() if rows is self._all else self.element[rows]
        return PathErrors(out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], element)


@numba.njit(cache=True)
def _pack_lines(w: np.ndarray, rows: np.ndarray, kind: np.ndarray, elements: np.ndarray, count: np.ndarray,
                lengths: np.ndarray, element: np.ndarray) -> int:  # pragma: no cover  (compiled)
    """:meth:`PathTracker.set_lines` in one pass: the legs of the k paths ``w`` (k, m, 3)
    (:func:`_line_legs`, straight into the padded arrays of vehicles ``rows``), their count,
    total length and radius 1, each vehicle put on its first element. Returns what
    :func:`_line_legs` does (-1, or the short leg), or -2 for a coordinate that is not finite
    or beyond :data:`MAX_COORDINATE`; nothing is written then."""
    k, m = w.shape[0], w.shape[1]
    for j in range(k):
        for q in range(m):
            for c in range(3):
                if not abs(w[j, q, c]) <= MAX_COORDINATE:  # NaN fails it too
                    return -2
    knot_s = np.empty((k, m))
    packed = np.empty((k, m - 1, elements.shape[2]))
    bad = _line_legs(w, packed, knot_s)
    if bad >= 0:
        return bad
    for j in range(k):
        r = rows[j]
        for leg in range(m - 1):
            kind[r, leg] = LINE
            elements[r, leg, :] = packed[j, leg, :]
        count[r] = m - 1
        lengths[r, 0] = knot_s[j, m - 1]
        lengths[r, 1] = 1.0
        element[r] = 0
    return -1


@numba.njit(cache=True)
def _angles(rows: np.ndarray, kind: np.ndarray, elements: np.ndarray,
            count: np.ndarray) -> None:  # pragma: no cover  (compiled)
    """The packed elements' angles of vehicles ``rows``: a line's azimuth from its tangent,
    every element's elevation from its slope (what :func:`_line_legs` computes for lines)."""
    for i in rows:
        for k in range(count[i]):
            e = elements[i, k]
            if kind[i, k] == LINE:
                e[8] = math.atan2(e[3], e[2])
            e[9] = -math.atan(e[7])


@numba.njit(cache=True, inline="always")
def _local(x: float, y: float, kind: int, px: float, py: float, s0: float, s1: float, azimuth: float,
           radius: float) -> tuple[float, float, float, float]:
    """(a, y_e, pi_h, kappa) of (x, y) on one element (a line: point p, tangent (s0, s1), its
    azimuth; an arc: centre p, (phi_0, sigma))."""
    dx, dy = x - px, y - py
    if kind == LINE:
        return dx * s0 + dy * s1, -dx * s1 + dy * s0, azimuth, 0.0
    phi = math.atan2(dy, dx)
    sigma = s1
    wrapped = (phi - s0 + math.pi) % (2.0 * math.pi) - math.pi
    return (radius * sigma * wrapped, -sigma * (math.hypot(dx, dy) - radius), phi + sigma * math.pi / 2.0,
            sigma / radius)


@numba.njit(cache=True)
def _project(pos: np.ndarray, rows: np.ndarray, kind: np.ndarray, elements: np.ndarray, count: np.ndarray,
             lengths: np.ndarray, element: np.ndarray, switch_distance: float,
             out: np.ndarray) -> None:  # pragma: no cover  (compiled; tested through PathTracker.update)
    """The batch projection of :meth:`PathTracker.update` (its arrays: ``elements`` (n, width,
    :data:`_ELEMENT_FIELDS`) [point, shape, length, start, depth, slope, azimuth, elevation],
    ``lengths`` (n, 2) [total, radius]): out[:, j] =
    [s, y_e, z_e, pi_h, pi_v, kappa, z_p, length] of vehicle rows[j]; ``element`` advanced in place."""
    for j in range(rows.shape[0]):
        _project_one(rows[j], pos[j, 0], pos[j, 1], pos[j, 2], kind, elements, count, lengths, element,
                     switch_distance, out, j)


@numba.njit(cache=True, inline="always")
def _project_one(i: int, x: float, y: float, z: float, kind: np.ndarray, elements: np.ndarray, count: np.ndarray,
                 lengths: np.ndarray, element: np.ndarray, switch_distance: float, out: np.ndarray,
                 j: int) -> None:  # pragma: no cover  (compiled)
    """Vehicle ``i`` at (x, y, z) projected (:func:`_project`) into ``out[:8, j]``."""
    k = element[i]
    r = lengths[i, 1]
    e = elements[i]
    a, ye, az, kap = _local(x, y, kind[i, k], e[k, 0], e[k, 1], e[k, 2], e[k, 3], e[k, 8], r)
    while k < count[i] - 1:
        end = e[k, 4]
        if switch_distance > 0.0 and kind[i, k] == LINE and kind[i, k + 1] == LINE:
            end -= switch_distance
        a2, ye2, az2, kap2 = _local(x, y, kind[i, k + 1], e[k + 1, 0], e[k + 1, 1], e[k + 1, 2], e[k + 1, 3],
                                    e[k + 1, 8], r)
        if a > end or (a2 >= 0.0 and abs(ye2) < abs(ye)):
            k += 1
            a, ye, az, kap = a2, ye2, az2, kap2
        else:
            break
    element[i] = k
    zp = e[k, 6] + e[k, 7] * a
    out[0, j] = e[k, 5] + a
    out[1, j] = ye
    out[2, j] = z - zp
    out[3, j] = az
    out[4, j] = e[k, 9]
    out[5, j] = kap
    out[6, j] = zp
    out[7, j] = lengths[i, 0]


# ----------------------------------------------------------------------------- path makers
def lawnmower_path(legs: int = 4, leg_length: float = 150.0, spacing: float = 40.0, depth: float = 15.0,
                   depth_step: float = 5.0, start: Sequence[float] = (0.0, 0.0), heading: float = 0.0,
                   radius: float = 0.0, lead_in: float = 0.0) -> Path3D:
    """A 3-D lawnmower (survey) pattern: ``legs`` parallel legs of ``leg_length`` m, ``spacing`` m
    apart, joined by cross legs, turning alternately to starboard and to port; the depth
    changes by ``depth_step`` m along each cross leg (leg j at ``depth + j depth_step``).

    :param legs: number of parallel legs (>= 1)
    :param leg_length: length of each parallel leg [m]
    :param spacing: distance between the legs [m] (the cross legs' length)
    :param depth: depth of the first leg [m]
    :param depth_step: depth change between consecutive legs [m]
    :param start: (x, y) of the first waypoint [m]
    :param heading: direction of the first leg [rad from north]
    :param radius: fillet radius of the corners [m] (at most ``spacing / 2``)
    :param lead_in: a straight leg of this length [m] before the first leg, at its depth (0: none)
    """
    if int(legs) < 1:
        raise ValueError(f"legs must be >= 1, got {legs!r}")
    c, s_ = math.cos(heading), math.sin(heading)
    along, across = np.array([c, s_]), np.array([-s_, c])  # across: to starboard
    pts: list[np.ndarray] = []
    origin = np.asarray(start, dtype=float)
    if lead_in > 0:
        pts.append(np.append(origin - lead_in * along, depth))
    for j in range(int(legs)):
        z = depth + j * depth_step
        base = origin + j * spacing * across
        ends = (base, base + leg_length * along) if j % 2 == 0 else (base + leg_length * along, base)
        for p in ends:
            pts.append(np.append(p, z))
    return Path3D(np.array(pts), radius)


def random_path(rng: np.random.Generator, start: "Sequence[float] | np.ndarray", heading: float, legs: int = 4,
                leg_range: tuple[float, float] = (40.0, 80.0), max_turn: float = math.radians(60.0),
                max_depth_change: float = 5.0, depth_range: tuple[float, float] = (5.0, 95.0),
                radius: float = 0.0) -> Path3D:
    """A random path of ``legs`` legs from ``start`` (x, y, z): the first leg along ``heading``,
    each next one turned by U(-max_turn, max_turn); leg lengths U(leg_range); each waypoint's depth
    the previous one's + U(-max_depth_change, max_depth_change), clipped to ``depth_range``.

    :param rng: the generator (the env's)
    :param start: the first waypoint (the vehicle's start position) [m]
    :param heading: direction of the first leg [rad from north]
    :param legs: number of legs (>= 1)
    :param leg_range: (min, max) leg length [m]
    :param max_turn: largest turn at a waypoint [rad]
    :param max_depth_change: largest depth change per leg [m]
    :param depth_range: (min, max) depth of the waypoints [m] (the start's depth is kept)
    :param radius: fillet radius [m] (0: sharp corners)
    """
    starts = np.asarray(start, dtype=float)[None, :3]
    waypoints = random_waypoints(rng, starts, np.array([float(heading)]), legs, leg_range, max_turn,
                                 max_depth_change, depth_range)
    return Path3D(waypoints[0], radius)


@functools.lru_cache(maxsize=16)
def _draw_bounds(legs: int, shortest: float, longest: float, max_turn: float,
                 max_depth_change: float) -> tuple[np.ndarray, np.ndarray]:
    """(low, high - low) of the 3 legs - 1 uniform draws of a random path (:func:`random_waypoints`)."""
    low = np.tile([-max_turn, shortest, -max_depth_change], legs)[1:]
    width = np.tile([max_turn - -max_turn, longest - shortest, max_depth_change - -max_depth_change], legs)[1:]
    low.setflags(write=False)
    width.setflags(write=False)
    return low, width


def random_waypoints(rng: np.random.Generator, starts: np.ndarray, headings: np.ndarray, legs: int = 4,
                     leg_range: tuple[float, float] = (40.0, 80.0), max_turn: float = math.radians(60.0),
                     max_depth_change: float = 5.0, depth_range: tuple[float, float] = (5.0, 95.0)) -> np.ndarray:
    """The waypoints (k, legs + 1, 3) of k random paths (:func:`random_path`) from ``starts``
    (k, 3) along ``headings`` (k,), drawn from ``rng`` in one call: the same numbers, in the same
    order, as k calls of :func:`random_path` (per path: the first leg's length and depth change,
    then the turn, length and depth change of each next leg)."""
    legs = int(legs)
    if legs < 1:
        raise ValueError(f"legs must be >= 1, got {legs!r}")
    k = len(starts)
    u = rng.random((k, 3 * legs - 1))  # as rng.uniform(low, high) draws: low + (high - low) * u
    low, width = _draw_bounds(legs, float(leg_range[0]), float(leg_range[1]), float(max_turn),
                              float(max_depth_change))
    out = np.empty((k, legs + 1, 3))
    _waypoints(u, low, width, np.asarray(starts, dtype=np.float64), np.asarray(headings, dtype=np.float64),
               float(depth_range[0]), float(depth_range[1]), out)
    return out


@numba.njit(cache=True)
def _waypoints(u: np.ndarray, low: np.ndarray, width: np.ndarray, starts: np.ndarray, headings: np.ndarray,
               shallowest: float, deepest: float, out: np.ndarray) -> None:  # pragma: no cover  (compiled)
    """The waypoints of :func:`random_waypoints` into ``out`` (k, legs + 1, 3) from its uniform
    draws ``u`` (k, 3 legs - 1), scaled to ``low + width * u``."""
    for i in range(out.shape[0]):
        x, y, z = starts[i, 0], starts[i, 1], starts[i, 2]
        out[i, 0, 0], out[i, 0, 1], out[i, 0, 2] = x, y, z
        course = headings[i]
        for j in range(out.shape[1] - 1):
            if j:
                course += low[3 * j - 1] + width[3 * j - 1] * u[i, 3 * j - 1]
            length = low[3 * j] + width[3 * j] * u[i, 3 * j]
            z = min(max(z + (low[3 * j + 1] + width[3 * j + 1] * u[i, 3 * j + 1]), shallowest), deepest)
            x, y = x + length * math.cos(course), y + length * math.sin(course)
            out[i, j + 1, 0], out[i, j + 1, 1], out[i, j + 1, 2] = x, y, z
