"""remus_env.paths: path geometry, projection with progress, lawnmower and random paths, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from remus_env.paths import ARC, LINE, Path3D, PathTracker, lawnmower_path, parse_paths, random_path, random_waypoints


def project(path: Path3D, points, switch_distance: float = 0.0):
    """Errors of a vehicle visiting ``points`` in turn (one tracker, progress kept)."""
    tracker = PathTracker(1, switch_distance)
    tracker.set_paths(np.arange(1), [path])
    return [tracker.update(np.asarray(p, dtype=float).reshape(1, 3)) for p in points]


def test_straight_segment_errors_and_signs() -> None:
    path = Path3D([[0, 0, 10], [100, 0, 20]])  # north, diving 10 m over 100 m
    assert path.total_length == pytest.approx(100.0) and path.elements == 1
    east, west = project(path, [[30, 4, 14]])[0], project(path, [[30, -4, 12]])[0]
    assert east.s[0] == pytest.approx(30.0)
    assert east.cross_track[0] == pytest.approx(4.0)  # starboard of a path going north
    assert west.cross_track[0] == pytest.approx(-4.0)
    assert east.depth[0] == pytest.approx(13.0) and east.vertical_track[0] == pytest.approx(1.0)  # below
    assert west.vertical_track[0] == pytest.approx(-1.0)
    assert east.elevation[0] == pytest.approx(-math.atan(0.1))  # diving: pi_v < 0
    assert east.azimuth[0] == pytest.approx(0.0) and east.curvature[0] == 0.0
    east_going = project(Path3D([[0, 0, 5], [0, 50, 5]]), [[10, 20, 5]])[0]  # path east, vehicle north of it
    assert east_going.azimuth[0] == pytest.approx(math.pi / 2)
    assert east_going.cross_track[0] == pytest.approx(-10.0)  # north of an eastbound path is port


def test_fillet_geometry() -> None:
    path = Path3D([[0, 0, 10], [50, 0, 10], [50, 50, 20]], radius=10.0)  # north, then a starboard turn east
    assert list(path.kind) == [LINE, ARC, ARC, LINE]
    assert path.total_length == pytest.approx(40 + 10 * math.pi / 2 + 40)
    assert path.knot_s[1] == pytest.approx(40 + 10 * math.pi / 4)  # the corner's depth knot: mid-fillet
    centre = np.array([40.0, 10.0])
    mid = centre + 10 * np.array([math.cos(-math.pi / 4), math.sin(-math.pi / 4)])
    on, inside = project(path, [[39, 0, 10], [*mid, 10], [*(centre + 0.8 * (mid - centre)), 10]])[1:]
    assert on.element[0] in (1, 2) and on.cross_track[0] == pytest.approx(0.0, abs=1e-9)
    assert on.azimuth[0] == pytest.approx(math.pi / 4)
    assert on.curvature[0] == pytest.approx(0.1)  # starboard turn of radius 10 m
    assert on.s[0] == pytest.approx(path.knot_s[1]) and on.depth[0] == pytest.approx(10.0)
    assert inside.cross_track[0] == pytest.approx(2.0)  # inside a starboard turn = starboard of the path
    port = Path3D([[0, 0, 10], [50, 0, 10], [50, -50, 10]], radius=10.0)
    e = project(port, [[39, 0, 10], [45, -2, 10]])[1]
    assert e.curvature[0] == pytest.approx(-0.1)


@pytest.mark.parametrize("radius", [0.0, 8.0])
def test_sampled_points_lie_on_the_path_with_progress_equal_to_arc_length(radius: float) -> None:
    path = lawnmower_path(legs=3, leg_length=60.0, spacing=20.0, depth=10.0, depth_step=4.0, radius=radius)
    pts = path.sample(0.25)
    errors = project(path, pts)
    cross = np.array([e.cross_track[0] for e in errors])
    vert = np.array([e.vertical_track[0] for e in errors])
    s = np.array([e.s[0] for e in errors])
    np.testing.assert_allclose(cross, 0.0, atol=1e-6)
    np.testing.assert_allclose(vert, 0.0, atol=1e-6)
    assert np.all(np.diff(s) >= -1e-9)
    assert s[-1] == pytest.approx(path.total_length)
    np.testing.assert_allclose(np.diff(s), np.hypot(*np.diff(pts[:, :2], axis=0).T), atol=2e-3)


def test_lawnmower_layout_and_depths() -> None:
    path = lawnmower_path(legs=4, leg_length=150.0, spacing=40.0, depth=15.0, depth_step=5.0)
    w = path.waypoints
    assert w.shape == (8, 3)
    np.testing.assert_allclose(w[:, 2], [15, 15, 20, 20, 25, 25, 30, 30])
    np.testing.assert_allclose(w[:, 1], [0, 0, 40, 40, 80, 80, 120, 120])  # legs stepping east
    np.testing.assert_allclose(w[:, 0], [0, 150, 150, 0, 0, 150, 150, 0])
    assert path.total_length == pytest.approx(4 * 150 + 3 * 40)
    # depth changes along the cross legs: halfway along the first cross leg the path is at 17.5 m
    assert path.depth_at(150 + 20) == pytest.approx(17.5)


def test_progress_is_kept_where_the_nearest_leg_is_another() -> None:
    path = lawnmower_path(legs=2, leg_length=100.0, spacing=40.0, depth=10.0, depth_step=0.0)
    e = project(path, [[50, 25, 10]])[0]  # 25 m towards leg 2 (15 m from it): still on leg 1
    assert e.element[0] == 0 and e.cross_track[0] == pytest.approx(25.0) and e.s[0] == pytest.approx(50.0)


def test_switching_at_the_corner_and_with_a_radius_of_acceptance() -> None:
    path = Path3D([[0, 0, 10], [50, 0, 10], [50, 50, 10]])
    at_corner = project(path, [[45, 0, 10], [49, 1, 10], [50.5, 1, 10]])
    assert [int(e.element[0]) for e in at_corner] == [0, 0, 1]
    assert at_corner[2].s[0] == pytest.approx(51.0)
    assert at_corner[2].cross_track[0] == pytest.approx(-0.5)  # north of the eastbound leg: port
    inside = project(path, [[45, 0, 10], [45, 10, 10]])[1]  # cut the corner: never past leg 1's end
    assert inside.element[0] == 1 and inside.s[0] == pytest.approx(60.0) and inside.cross_track[0] == pytest.approx(5.0)
    early = project(path, [[45, 0, 10]], switch_distance=8.0)[0]
    assert early.element[0] == 1 and early.cross_track[0] == pytest.approx(5.0)  # on the second leg, 5 m short
    never_back = project(path, [[50.5, 1, 10], [30, 0, 10]])
    assert never_back[1].element[0] == 1


def test_batch_tracker_equals_one_tracker_per_vehicle() -> None:
    rng = np.random.default_rng(3)
    paths = [random_path(rng, [0, 0, 20], 0.3 * i, legs=2 + i, radius=5.0 * (i % 2)) for i in range(4)]
    batch = PathTracker(4)
    batch.set_paths(np.array([0, 1]), paths[:2])
    batch.set_paths(np.array([2, 3]), paths[2:])  # wider paths: the packed arrays grow
    singles = [PathTracker(1) for _ in paths]
    for t, p in zip(singles, paths):
        t.set_paths(np.arange(1), [p])
    walk = np.cumsum(rng.normal(size=(60, 4, 3)) + [2.0, 0.5, 0.0], axis=0) + [0.0, 0.0, 20.0]
    for pos in walk:
        b = batch.update(pos)
        for i, t in enumerate(singles):
            s = t.update(pos[i:i + 1])
            for name in ("s", "cross_track", "vertical_track", "azimuth", "depth", "curvature", "element"):
                np.testing.assert_allclose(getattr(b, name)[i], getattr(s, name)[0], atol=1e-12, err_msg=name)


def test_random_paths_are_seeded_and_within_their_ranges() -> None:
    a = random_path(np.random.default_rng(7), [5, 6, 30], 1.0, legs=5)
    b = random_path(np.random.default_rng(7), [5, 6, 30], 1.0, legs=5)
    c = random_path(np.random.default_rng(8), [5, 6, 30], 1.0, legs=5)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    assert not np.allclose(a.waypoints, c.waypoints)
    w = a.waypoints
    np.testing.assert_allclose(w[0], [5, 6, 30])
    legs = np.diff(w, axis=0)
    assert math.atan2(legs[0, 1], legs[0, 0]) == pytest.approx(1.0)
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    assert np.all((lengths >= 40) & (lengths <= 80))
    assert np.all(np.abs(legs[:, 2]) <= 5.0 + 1e-12) and np.all((w[1:, 2] >= 5) & (w[1:, 2] <= 95))
    turns = np.diff(np.unwrap(np.arctan2(legs[:, 1], legs[:, 0])))
    assert np.all(np.abs(turns) <= math.radians(60) + 1e-12)


@pytest.mark.parametrize("waypoints,radius,match", [
    ([[0, 0, 0]], 0.0, r"shape \(m, 3\) with m >= 2"),
    ([[0, 0], [1, 1]], 0.0, r"shape \(m, 3\)"),
    ([[0, 0, 0], [np.nan, 1, 1]], 0.0, "finite"),
    ([[0, 0, 0], [0, 0, 5]], 0.0, "waypoint 1 .* horizontal length"),
    ([[0, 0, 0], [10, 0, 0], [10, 10, 0]], 12.0, "radius 12 m does not fit at waypoint 1"),
    ([[0, 0, 0], [10, 0, 0], [0, 0, 0]], 1.0, "waypoint 1 .* turns back by 180 deg"),
    ([[0, 0, 0], [1, 0, 0]], -1.0, "radius must be a finite number >= 0"),
    ("abc", 0.0, "waypoints must be"),
])
def test_bad_paths_raise_naming_the_problem(waypoints, radius, match) -> None:
    with pytest.raises(ValueError, match=match):
        Path3D(waypoints, radius)


def test_parse_paths_forms() -> None:
    one = [[0, 0, 10], [50, 0, 10]]
    rows = np.array([1, 2])
    shared = parse_paths(one, rows, 3)
    assert len(shared) == 2 and shared[0] is shared[1]
    assert parse_paths({"waypoints": one, "radius": 0.0}, rows, 3)[0].total_length == pytest.approx(50.0)
    ragged = [one, [[0, 0, 10], [20, 0, 10], [20, 20, 10]], one + [[50, 30, 10]]]
    picked = parse_paths(ragged, rows, 3)  # n paths cut to the rows
    assert [p.elements for p in picked] == [2, 2]
    assert [len(p.waypoints) for p in picked] == [3, 3]
    assert len(parse_paths(ragged[:2], rows, 3)) == 2  # k paths
    with pytest.raises(ValueError, match=r"options\['path'\] holds 4 paths: give one path, or 2"):
        parse_paths(ragged + [one], rows, 3)
    with pytest.raises(ValueError, match=r"options\['path'\]\[1\]: .*shape"):
        parse_paths([one, [[1, 2]]], np.arange(2), 2)
    with pytest.raises(ValueError, match=r"options\['path'\]: a path dict has keys"):
        parse_paths({"points": one}, rows, 3)
    assert Path3D.from_option(Path3D(one).to_dict()).total_length == pytest.approx(50.0)


def test_packed_lines_equal_packed_paths_and_bad_waypoints_change_nothing() -> None:
    rng = np.random.default_rng(4)
    w = random_waypoints(rng, np.tile([0.0, 0.0, 10.0], (3, 1)), np.array([0.0, 1.0, -2.0]))
    lines, paths = PathTracker(3), PathTracker(3)
    lines.set_lines(np.arange(3), w)
    paths.set_paths(np.arange(3), [Path3D(x) for x in w])
    for name in ("elements", "kind", "count", "lengths", "element"):
        assert np.array_equal(getattr(lines, name), getattr(paths, name)), name
    before = lines.elements.copy()
    bad = w.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        lines.set_lines(np.arange(3), bad)
    short = w.copy()
    short[2, 3, :2] = short[2, 2, :2]
    with pytest.raises(ValueError, match="waypoint 3 .* within"):
        lines.set_lines(np.arange(3), short)
    assert np.array_equal(lines.elements, before)
