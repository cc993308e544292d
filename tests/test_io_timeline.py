"""remus_io.timeline: sorting, duplicates, clock jumps, holes and gaps, rates, anti-aliasing, outliers,
constant and too-short data, on small synthetic series with known values."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from remus_io.mapping import LogError, Mapping
from remus_io.series import Series
from remus_io.timeline import build_dataset, find_spikes


def mapping(dt: float = 0.5, cleaning: "dict[str, Any] | None" = None, **channels: Any) -> Mapping:
    spec = channels or {"y": {"from": "y", "unit": "m", "role": "output"},
                        "cmd": {"from": "cmd", "unit": "1", "role": "input"}}
    return Mapping.from_dict({"sample_time": dt, "channels": spec, "cleaning": cleaning or {}})


def slow_sine(t: np.ndarray) -> np.ndarray:
    return np.sin(2 * math.pi * 0.02 * t)


def pair(t: np.ndarray, y: "np.ndarray | None" = None) -> dict[str, Series]:
    return {"y": Series("y", t, slow_sine(t) if y is None else y), "cmd": Series("cmd", t, np.cos(0.1 * t))}


def test_clean_uniform_series_pass_through() -> None:
    t = np.arange(0, 60, 0.5)
    ds = build_dataset(pair(t), mapping(), name="clean")
    assert len(ds) == 120 and ds.meta["segments"] == [[0, 120]] and ds.source == "log"
    np.testing.assert_allclose(ds.states[:, 0], slow_sine(t), atol=1e-12)
    np.testing.assert_allclose(ds.t, t - t[0])
    assert ds.output_names == ["y"] and ds.input_names == ["cmd"] and ds.name == "clean"
    rep = ds.meta["import"]["report"]
    assert rep["grid"]["t0"] == 0.0 and rep["segments"] == 1 and rep["channels"]["y"]["anti_aliased"] is False


def test_unsorted_and_duplicate_stamps() -> None:
    t = np.arange(0, 30, 0.5)
    order = np.arange(t.size).reshape(-1, 2)[:, ::-1].reshape(-1)  # rows written pairwise swapped
    # out-of-order rows plus a duplicate stamp at 10 s whose two values average to the truth
    tt, y = t[order], slow_sine(t[order])
    k = int(np.flatnonzero(tt == 10.0)[0])
    tt = np.insert(tt, k + 1, 10.0)
    y = np.insert(y, k + 1, y[k] + 0.2)
    y[k] -= 0.2
    series = {"y": Series("y", tt, y), "cmd": Series("cmd", t, np.cos(0.1 * t))}
    ds = build_dataset(series, mapping())
    np.testing.assert_allclose(ds.states[:, 0], slow_sine(t), atol=1e-12)
    info = ds.meta["import"]["report"]["channels"]["y"]
    assert info["duplicates"] == 1 and info["out_of_order"] == 30


def test_clock_jumping_back_is_an_error() -> None:
    t = np.concatenate([np.arange(0, 20, 0.5), np.arange(0, 20, 0.5)])  # a logger restart
    with pytest.raises(LogError, match=r"channel 'y' \(from 'y'\): the clock jumps back by 19.5 s at row 40"):
        build_dataset(pair(t), mapping())


def test_short_holes_interpolated_long_ones_split() -> None:
    t = np.arange(0, 100, 0.5)
    y = slow_sine(t)
    y[20:22] = np.nan          # 1.5 s hole: interpolated with fill="interpolate" (max_gap 2.5 s)
    keep = (t < 40) | (t >= 50)  # 10 s of missing rows: a gap
    series = {"y": Series("y", t[keep], y[keep]), "cmd": Series("cmd", t, np.cos(0.1 * t))}
    # the default (fill="split"): the short hole splits too, nothing is invented
    split = build_dataset(series, mapping())
    assert split.meta["segments"] == [[0, 20], [20, 78], [78, 178]]
    assert np.isin(t[20:22], split.t).sum() == 0 and split.t[19] == 9.5 and split.t[20] == 11.0
    ds = build_dataset(series, mapping(cleaning={"fill": "interpolate"}))
    assert ds.meta["segments"] == [[0, 80], [80, 180]]
    assert ds.t[79] == 39.5 and ds.t[80] == 50.0
    # the hole is filled by linear interpolation: within the curvature bound (1.5 s)^2/8 |y''|
    bound = 1.5 ** 2 / 8 * (2 * math.pi * 0.02) ** 2
    np.testing.assert_allclose(ds.states[20:22, 0], slow_sine(t[20:22]), atol=bound)
    assert [len(s) for s in ds.segments()] == [80, 100]
    info = ds.meta["import"]["report"]["channels"]["y"]
    assert info["nan_values"] == 2 and info["gaps"] == 1 and info["gap_times"] == [[39.5, 50.0]]


def test_different_rates_aligned_and_anti_aliased() -> None:
    """A 10 Hz channel (slow sine + a 2.25 Hz ripple above the 1 Hz Nyquist of the 0.5 s grid) and a
    2 Hz one: both land on one grid over their overlap; the ripple is filtered out, not aliased."""
    fast_t = np.arange(0.0, 120.0, 0.1)
    slow_t = np.arange(1.0, 110.0, 0.5)
    ripple = 0.3 * np.sin(2 * math.pi * 2.25 * fast_t + 0.3)
    series = {"y": Series("y", fast_t, slow_sine(fast_t) + ripple),
              "cmd": Series("cmd", slow_t, np.cos(0.1 * slow_t))}
    ds = build_dataset(series, mapping())
    rep = ds.meta["import"]["report"]
    assert rep["grid"]["t0"] == 1.0 and len(ds) == 218  # 1.0 .. 109.5 s
    assert rep["channels"]["y"]["anti_aliased"] and not rep["channels"]["cmd"]["anti_aliased"]
    grid = 1.0 + ds.t
    np.testing.assert_allclose(ds.commands[:, 0], np.cos(0.1 * grid), atol=1e-12)
    err = ds.states[:, 0] - slow_sine(grid)
    # plain sampling keeps the full 0.3 ripple (2.25 Hz aliases onto 0.25 Hz at 2 Hz sampling)
    plain = np.interp(grid, fast_t, slow_sine(fast_t) + ripple) - slow_sine(grid)
    assert np.max(np.abs(plain)) > 0.25
    assert np.max(np.abs(err[10:-10])) < 0.01  # the filter's reach from the ends: 10 samples
    assert np.max(np.abs(err)) < 0.1  # at the ends (no data beyond) some ripple is left
    # without the ripple the filter passes the slow sine to the very ends
    series["y"] = Series("y", fast_t, slow_sine(fast_t))
    ds = build_dataset(series, mapping())
    np.testing.assert_allclose(ds.states[:, 0], slow_sine(1.0 + ds.t), atol=1e-3)


def test_jittered_stamps() -> None:
    t = np.arange(0, 60, 0.5)
    rng = np.random.default_rng(1)
    tj = t + rng.uniform(-0.02, 0.02, t.size)
    tj[0] = 0.0
    series = {"y": Series("y", tj, slow_sine(t)), "cmd": Series("cmd", t, np.cos(0.1 * t))}
    ds = build_dataset(series, mapping())
    slope = 2 * math.pi * 0.02
    np.testing.assert_allclose(ds.states[:, 0], slow_sine(t[: len(ds)]), atol=2 * 0.02 * slope)


def test_outliers_flagged_and_dropped() -> None:
    t = np.arange(0, 60, 0.5)
    y = slow_sine(t) + np.random.default_rng(2).normal(0, 0.001, t.size)
    y[50] += 5.0
    ds = build_dataset(pair(t, y), mapping())
    info = ds.meta["import"]["report"]["channels"]["y"]
    assert info["outliers"] == 1 and info["outlier_times"] == [25.0]
    assert ds.states[50, 0] == pytest.approx(y[50])  # flagged, kept
    ds = build_dataset(pair(t, y), mapping(cleaning={"outliers": "drop", "fill": "interpolate"}))
    assert abs(ds.states[50, 0] - slow_sine(t[50:51])[0]) < 0.01  # dropped, interpolated
    split = build_dataset(pair(t, y), mapping(cleaning={"outliers": "drop"}))
    assert split.meta["segments"] == [[0, 50], [50, 119]] and 25.0 not in split.t  # dropped, split there
    assert ds.meta["import"]["report"]["channels"]["y"]["outliers_dropped"] == 1
    # a step is not a spike
    step = np.where(t < 30, 0.0, 1.0) + slow_sine(t) * 0.01
    assert find_spikes(step, 8.0).size == 0


def test_constant_channels() -> None:
    t = np.arange(0, 30, 0.5)
    series = {"y": Series("y", t, slow_sine(t)), "cmd": Series("cmd", t, np.full(t.size, 1500.0))}
    with pytest.raises(LogError, match=r"channel 'cmd' \(input, from 'cmd'\) is constant \(1500 1\)"):
        build_dataset(series, mapping())
    series["aux"] = Series("aux", t, np.ones(t.size))
    m = mapping(y={"from": "y", "unit": "m", "role": "output"}, aux={"from": "aux", "unit": "1", "role": "auxiliary"})
    ds = build_dataset(series, m)
    assert ds.states.shape == (60, 2) and ds.commands.shape == (60, 0)


def test_too_little_data() -> None:
    t = np.arange(0, 4, 0.5)  # 8 samples < min_segment 10
    with pytest.raises(LogError, match=r"no segment of at least 10 samples"):
        build_dataset(pair(t), mapping())
    t = np.concatenate([np.arange(0, 3, 0.5), np.arange(20, 40, 0.5)])  # 6 samples, gap, 40 samples
    ds = build_dataset(pair(t), mapping())
    assert len(ds) == 40 and ds.meta["segments"] == [[0, 40]]
    assert "dropped a segment of 6 samples at t = 0 s" in ds.meta["import"]["report"]["notes"][0]


def test_missing_source_and_no_overlap() -> None:
    t = np.arange(0, 30, 0.5)
    with pytest.raises(LogError, match=r"channel 'cmd': 'cmd' is not in the log; it holds 1 series: y"):
        build_dataset({"y": Series("y", t, slow_sine(t))}, mapping())
    series = {"y": Series("y", t, slow_sine(t)), "cmd": Series("cmd", t + 100, np.cos(t))}
    with pytest.raises(LogError, match=r"do not overlap"):
        build_dataset(series, mapping())


def test_channel_slower_than_max_gap() -> None:
    t = np.arange(0, 100, 0.5)
    series = {"y": Series("y", t, slow_sine(t)), "cmd": Series("cmd", t[::10], np.cos(t[::10]))}
    with pytest.raises(LogError, match=r"channel 'cmd' .* sampled every 5 s \(median\), more than max_gap 2.5 s"):
        build_dataset(series, mapping())


def test_units_converted_and_degrees_detected() -> None:
    t = np.arange(0, 30, 0.5)
    deg = np.degrees(0.5 * slow_sine(t)) * 20
    series = {"r": Series("r", t, deg), "delta_r": Series("delta_r", t, np.cos(0.1 * t) * 10)}
    m = Mapping.from_dict({"sample_time": 0.5, "channels": {"r": {"unit": "deg/s"}, "delta_r": {"unit": "deg"}}})
    ds = build_dataset(series, m)
    np.testing.assert_allclose(ds.states[:, 0], np.radians(deg), atol=1e-12)
    assert ds.meta["channels"]["states"]["units"] == ["rad/s"] and ds.meta["channels"]["commands"]["units"] == ["rad"]
    m = Mapping.from_dict({"sample_time": 0.5, "channels": {"r": {"unit": "rad/s"}, "delta_r": {"unit": "deg"}}})
    with pytest.raises(LogError, match="looks like degrees per second"):
        build_dataset(series, m)


def test_stamp_jitter_at_the_grid_rate_is_snapped_not_interpolated() -> None:
    """Values sampled on schedule but stamped +/-20 ms off (a logger's jitter) come back exactly;
    a dropped row is interpolated from its snapped neighbours (fill="interpolate") or splits the
    record (the default)."""
    rng = np.random.default_rng(4)
    t = np.arange(0, 60, 0.5)
    y, cmd = slow_sine(t) + 0.3 * np.sin(2.0 * t), np.cos(0.7 * t)
    stamps = t + 5.0 + rng.uniform(-0.02, 0.02, t.size)  # the log's clock starts at 5 s
    keep = np.ones(t.size, bool)
    keep[50] = False
    series = {"y": Series("y", stamps[keep], y[keep]), "cmd": Series("cmd", stamps, cmd)}
    split = build_dataset(series, mapping())
    assert split.meta["segments"] == [[0, 50], [50, 119]]
    np.testing.assert_allclose(split.states[:, 0], y[keep], atol=1e-12)
    ds = build_dataset(series, mapping(cleaning={"fill": "interpolate"}))
    rep = ds.meta["import"]["report"]
    assert len(ds) == 120 and rep["grid"]["phase_from_stamps"] is True
    assert rep["channels"]["y"]["snapped"] is True and abs(rep["grid"]["t0"] - 5.0) < 0.01
    others = np.arange(120) != 50
    np.testing.assert_allclose(ds.states[others, 0], y[others], atol=1e-12)
    np.testing.assert_allclose(ds.commands[:, 0], cmd, atol=1e-12)
    np.testing.assert_allclose(ds.states[50, 0], (y[49] + y[51]) / 2, atol=1e-12)


def test_irregular_sampling_at_the_grid_rate_is_interpolated() -> None:
    """Stamps spread over +/-0.2 s at 0.5 s are not jitter on a schedule: the piece is interpolated."""
    rng = np.random.default_rng(5)
    t = np.sort(np.arange(0, 60, 0.5) + rng.uniform(-0.2, 0.2, 120))
    ds = build_dataset(pair(t), mapping())
    assert ds.meta["import"]["report"]["channels"]["y"]["snapped"] is False
    grid = ds.meta["import"]["report"]["grid"]["t0"] + ds.t
    np.testing.assert_allclose(ds.states[:, 0], np.interp(grid, t, slow_sine(t)), atol=1e-12)
