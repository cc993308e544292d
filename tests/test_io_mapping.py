"""remus_io.units and remus_io.mapping: factors, unit-mistake detection, the TOML file, flags, dump."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from remus_io.mapping import (
    Mapping,
    MappingError,
    apply_flags,
    dump_toml,
    load_mapping,
    parse_channel_flag,
)
from remus_io.units import UnitError, quantity_of, to_si

MAPPING = """
sample_time = 0.5
name = "my_vehicle_run1"
[time]
from = "stamp"
unit = "ms"
[channels.u]
from = "dvl_u"
unit = "knots"
[channels.r]
from = "gyro_z"
unit = "deg/s"
[channels.psi]
from = "heading"
unit = "deg"
[channels.rpm]
from = "prop"
unit = "rps"
[channels.battery]
from = "volts"
unit = "1"
role = "auxiliary"
[cleaning]
max_gap = 2.0
outliers = "drop"
"""


def test_to_si_factors() -> None:
    np.testing.assert_allclose(to_si(np.array([1.0, 2.0]), "knots", "speed"), [0.514444, 1.028889], rtol=1e-5)
    np.testing.assert_allclose(to_si(np.array([180.0]), "deg", "angle"), [math.pi])
    np.testing.assert_allclose(to_si(np.array([90.0]), "deg/s", "rate"), [math.pi / 2])
    np.testing.assert_allclose(to_si(np.array([25.0]), "rps", "shaft"), [1500.0])
    np.testing.assert_allclose(to_si(np.array([2 * math.pi]), "rad/s", "shaft"), [60.0])
    np.testing.assert_allclose(to_si(np.array([36.0]), "km/h", "speed"), [10.0])
    np.testing.assert_allclose(to_si(np.array([10.0]), "ft", "length"), [3.048])
    np.testing.assert_allclose(to_si(np.array([1500.0]), "ms", "time"), [1.5])
    out = to_si(np.array([np.nan, 1.0]), "cm", "length")
    assert np.isnan(out[0]) and out[1] == 0.01


def test_looks_like_degrees() -> None:
    heading_deg = np.linspace(0.0, 350.0, 100)
    with pytest.raises(UnitError, match=r"channel 'psi': declared 'rad' but .* looks like degrees"):
        to_si(heading_deg, "rad", "angle", "psi")
    with pytest.raises(UnitError, match=r"channel 'r': declared 'rad/s' but .* looks like degrees per second"):
        to_si(np.linspace(-40.0, 40.0, 100), "rad/s", "rate", "r")
    # a few excursions (under 5 %) and an unwrapped heading declared as such pass
    ok = np.zeros(100)
    ok[:3] = 7.0
    assert to_si(ok, "rad", "angle", "psi")[0] == 7.0
    assert to_si(np.linspace(0, 40, 100), "rad_unwrapped", "angle", "psi")[-1] == 40.0


def test_unit_errors() -> None:
    with pytest.raises(UnitError, match=r"channel 'u': unit 'deg' is not a unit of speed"):
        quantity_of("deg", "u")
    with pytest.raises(UnitError, match=r"channel 'battery': unknown unit 'volt'"):
        quantity_of("volt", "battery")
    assert quantity_of("rad/s", "spin") == "rate" and quantity_of("rad/s", "rpm") == "shaft"


def test_load_mapping_file(tmp_path: Path) -> None:
    path = tmp_path / "m.toml"
    path.write_text(MAPPING)
    m = load_mapping(path)
    assert m.sample_time == 0.5 and m.name == "my_vehicle_run1"
    assert (m.time_from, m.time_unit) == ("stamp", "ms")
    assert [c.name for c in m.channels] == ["u", "r", "psi", "rpm", "battery"]
    assert [c.role for c in m.channels] == ["output", "output", "state", "input", "auxiliary"]
    assert [c.si_unit for c in m.channels] == ["m/s", "rad/s", "rad", "rpm", "1"]
    assert m.max_gap == 2.0 and m.cleaning.outliers == "drop"
    assert m.sources() == ["dvl_u", "gyro_z", "heading", "prop", "volts"]
    # dump_toml writes what load_mapping reads back
    again = tmp_path / "again.toml"
    again.write_text(dump_toml(m))
    assert load_mapping(again) == m
    assert Mapping.from_dict(m.to_dict()) == m


def test_remus_defaults_and_default_gap() -> None:
    m = Mapping.from_dict({"sample_time": 0.2, "channels": {"u": {}, "rpm": "prop_rpm"}})
    assert [(c.source, c.unit, c.role) for c in m.channels] == [("u", "m/s", "output"), ("prop_rpm", "rpm", "input")]
    assert m.max_gap == pytest.approx(1.0) and m.time_from == "t" and m.time_unit == "s"


@pytest.mark.parametrize("text, problem", [
    ("name = 'x'\n[channels.u]\n", r"sample_time \(the resampling target, seconds\) is required"),
    ("sample_time = -1\n[channels.u]\n", r"sample_time must be a positive number, got -1"),
    ("sample_time = 1\nsampletime = 2\n[channels.u]\n", r"unknown keys \['sampletime'\]"),
    ("sample_time = 1\n", r"\[channels\] must name at least one channel"),
    ("sample_time = 1\n[channels.volts]\nfrom = 'v'\nrole = 'auxiliary'\n", r"channels.volts: unit is required"),
    ("sample_time = 1\n[channels.volts]\nunit = '1'\n", r"channels.volts: role is required"),
    ("sample_time = 1\n[channels.u]\nrole = 'predicted'\n", r"channels.u.role 'predicted' is not one of"),
    ("sample_time = 1\n[channels.u]\nunit = 'furlong'\n", r"channels.u: channel 'u': unit 'furlong' is not a unit of speed"),
    ("sample_time = 1\n[channels.u]\nfrm = 'x'\n", r"channels.u: unknown keys \['frm'\]"),
    ("sample_time = 1\n[channels.x]\n", r"no channel has role 'output'"),
    ("sample_time = 1\n[time]\nunit = 'min'\n[channels.u]\n", r"time.unit 'min' is not one of"),
    ("sample_time = 1\n[channels.u]\n[cleaning]\noutliers = 'fix'\n", r"outliers 'fix' is not one of"),
    ("sample_time = 1\n[channels.u]\n[cleaning]\nmax_gap = 0.5\n", r"max_gap 0.5 s must be longer than the sample_time"),
    ("sample_time = 1\n[channels.u]\n[cleaning]\nmin_segment = 1\n", r"min_segment must be an integer >= 2"),
    ("sample_time = = 1\n", r"not valid TOML"),
])
def test_mapping_errors(tmp_path: Path, text: str, problem: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(MappingError, match=problem) as info:
        load_mapping(path)
    assert str(path) in str(info.value)


def test_missing_mapping_file(tmp_path: Path) -> None:
    with pytest.raises(MappingError, match=r"nope.toml: file not found"):
        load_mapping(tmp_path / "nope.toml")


def test_channel_flags() -> None:
    c = parse_channel_flag("u=dvl_u:knots:output")
    assert (c.name, c.source, c.unit, c.role) == ("u", "dvl_u", "knots", "output")
    c = parse_channel_flag("r=/imu:angular_velocity.z:deg/s")
    assert (c.source, c.unit, c.role) == ("/imu:angular_velocity.z", "deg/s", "output")
    c = parse_channel_flag("depth=/nav:pose.z:m:state")
    assert (c.source, c.unit, c.role) == ("/nav:pose.z", "m", "state")
    assert parse_channel_flag("rpm=prop").unit == "rpm"
    with pytest.raises(MappingError, match=r"expected NAME=FROM\[:UNIT\]\[:ROLE\]"):
        parse_channel_flag("u")
    with pytest.raises(MappingError, match=r"unit is required"):
        parse_channel_flag("volts=v:auxiliary")


def test_apply_flags(tmp_path: Path) -> None:
    path = tmp_path / "m.toml"
    path.write_text(MAPPING)
    m = apply_flags(load_mapping(path), ["u=speed_ms:m/s", "q=gyro_y:deg/s:output"], "t:us", 1.0, "other", 3.0, "flag")
    assert [c.name for c in m.channels] == ["u", "r", "psi", "rpm", "battery", "q"]
    assert m.channels[0].source == "speed_ms" and m.channels[0].unit == "m/s"
    assert (m.time_from, m.time_unit, m.sample_time, m.name, m.max_gap, m.cleaning.outliers) == (
        "t", "us", 1.0, "other", 3.0, "flag")
    flags_only = apply_flags(None, ["u=a:m/s", "rpm=b"], "time", 0.5)
    assert flags_only.time_from == "time" and flags_only.time_unit == "s"
    with pytest.raises(MappingError, match="give --mapping FILE.toml or --sample-time"):
        apply_flags(None, ["u=a"])
    with pytest.raises(MappingError, match="no channels"):
        apply_flags(None, [], None, 0.5)
