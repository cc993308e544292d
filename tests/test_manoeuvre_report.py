"""The standard manoeuvres' measures (zigzag, turning circle, spiral), ``remus collect --experiment
NAME`` and ``benchmarks/bench_manoeuvres.py``."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import load_script  # noqa: E402

from remus_app.cli import main
from remus_app.collect_cli import MANOEUVRE_NAMES, REPORT_NAME
from remus_env.dataset import Dataset, load_dataset
from remus_env.manoeuvres import (
    MANOEUVRE_EXPERIMENTS,
    Manoeuvre,
    manoeuvre,
    manoeuvre_metrics,
    run_manoeuvres,
    spiral_metrics,
    turning_circle_metrics,
    zigzag_metrics,
)
from remus_env.plots import plot_manoeuvre
from remus_env.state import PSI

DEG = math.pi / 180
ROOT = Path(__file__).resolve().parents[1]


def synthetic(name: str, spec: Manoeuvre, t: np.ndarray, states: np.ndarray, rudder: np.ndarray) -> Dataset:
    """A record of known motion, with the metadata a manoeuvre record has."""
    commands = np.column_stack([np.full(len(t), 1500.0), rudder, np.zeros(len(t))])
    meta = {"name": name, "sample_time": float(t[1] - t[0]), "spec": spec.to_dict()}
    return Dataset(t, commands, states, meta, commands.copy())


@pytest.fixture(scope="module")
def real() -> dict[str, Dataset]:
    runs = [Manoeuvre.zigzag(10.0, 10.0, record_seconds=40.0), Manoeuvre.turning_circle(turn_seconds=80.0),
            Manoeuvre.spiral((13.6, 0.0, -13.6), hold_seconds=40.0)]
    return {d.name: d for d in run_manoeuvres(runs, sample_time=0.1)}


def test_zigzag_measures_of_a_known_heading_history() -> None:
    """Heading change 15 sin(w t) deg with the rudder reversed where it crosses +/-10 deg."""
    w = 2 * math.pi / 8.0
    t = np.arange(0.0, 30.0, 0.01)
    change = 15.0 * np.sin(w * t)
    rudder = np.empty_like(t)
    sign = 1.0
    for k, c in enumerate(change):  # the runner's rule: reverse at the first sample past the threshold
        if (sign > 0 and c >= 10.0) or (sign < 0 and c <= -10.0):
            sign = -sign
        rudder[k] = sign * 10 * DEG
    states = np.zeros((len(t), 12))
    states[:, PSI] = -np.radians(change)  # +rudder turns psi negative
    states[:, 0] = 1.5
    m = zigzag_metrics(synthetic("zigzag_10_10", Manoeuvre.zigzag(10.0, 10.0), t, states, rudder))
    assert m["initial_turning_time_s"] == pytest.approx(math.asin(10 / 15) / w, abs=1e-4)
    assert m["first_overshoot_deg"] == pytest.approx(5.0, abs=1e-3)
    assert m["second_overshoot_deg"] == pytest.approx(5.0, abs=1e-3)
    assert len(m["overshoots_deg"]) == len(m["rudder_switches_s"]) - 1 == 7
    assert m["period_s"] == pytest.approx(8.0, abs=0.02)
    assert m["time_to_first_check_s"] == pytest.approx(2.0 - math.asin(10 / 15) / w, abs=0.02)
    assert m["rudder_applied_deg"] == pytest.approx(10.0)


def test_turning_circle_measures_of_a_perfect_circle() -> None:
    """A turn to port on a circle of radius 5 m from t = 10 s: advance = transfer = R, tactical = 2 R."""
    radius, rate = 5.0, 10 * DEG
    t = np.arange(0.0, 130.0, 0.05)
    theta = np.clip(t - 10.0, 0.0, None) * rate
    states = np.zeros((len(t), 12))
    straight = t < 10.0
    states[:, 6] = np.where(straight, (t - 10.0) * radius * rate, radius * np.sin(theta))
    states[:, 7] = np.where(straight, 0.0, -radius * (1 - np.cos(theta)))
    states[:, PSI] = -theta
    states[:, 0] = radius * rate
    states[:, 5] = np.where(straight, 0.0, -rate)
    rudder = np.where(straight, 0.0, 13.6 * DEG)
    m = turning_circle_metrics(synthetic("turning_circle", Manoeuvre.turning_circle(), t, states, rudder))
    assert m["direction"] == "port"
    assert m["advance_m"] == pytest.approx(radius, abs=1e-3)
    assert m["transfer_m"] == pytest.approx(radius, abs=1e-3)
    assert m["tactical_diameter_m"] == pytest.approx(2 * radius, abs=1e-3)
    assert m["steady_diameter_m"] == pytest.approx(2 * radius, rel=1e-6)
    assert m["kinematic_diameter_m"] == pytest.approx(2 * radius, rel=1e-6)
    assert m["time_to_90_s"] == pytest.approx(9.0, abs=1e-3) and m["time_to_180_s"] == pytest.approx(18.0, abs=1e-3)
    assert m["steady_turn_rate_deg_s"] == pytest.approx(10.0) and m["steady_full_turn"]


def test_zigzag_of_the_vehicle(real: dict[str, Dataset]) -> None:
    d = real["zigzag_10_10"]
    m = manoeuvre_metrics(d)
    assert m is not None
    # the rudder column's switches are the runner's
    assert m["rudder_switches_s"] == pytest.approx(d.meta["rudder_switches"])
    assert m["rudder_switches_s"][0] - 0.1 <= m["initial_turning_time_s"] <= m["rudder_switches_s"][0]
    change = np.degrees(d.states[0, PSI] - d.states[:, PSI])
    k0, k1 = (int(round(s / 0.1)) for s in m["rudder_switches_s"][:2])
    assert m["first_overshoot_deg"] == pytest.approx(change[k0:k1].max() - 10.0)
    assert 2.0 < m["first_overshoot_deg"] < 10.0 and 2.0 < m["second_overshoot_deg"] < 10.0
    assert 5.0 < m["period_s"] < 12.0


def test_turning_circle_of_the_vehicle(real: dict[str, Dataset]) -> None:
    m = turning_circle_metrics(real["turning_circle"])
    assert m["direction"] == "port" and m["steady_full_turn"]
    assert m["steady_diameter_m"] == pytest.approx(m["kinematic_diameter_m"], rel=0.02)
    assert m["tactical_diameter_m"] == pytest.approx(m["steady_diameter_m"], rel=0.1)
    assert m["advance_m"] > m["transfer_m"] > 0
    assert m["steady_speed"] < m["approach_speed"]  # a turn costs speed
    assert abs(m["steady_depth_change_m"]) < 0.5


def test_spiral_of_the_unstable_vehicle_has_a_hysteresis_loop(real: dict[str, Dataset]) -> None:
    m = spiral_metrics(real["spiral"])
    assert [(p["rudder_deg"], p["leg"]) for p in m["points"]] == [(13.6, "down"), (0.0, "down"), (-13.6, "down"),
                                                                   (0.0, "up"), (13.6, "up")]
    r = {(p["rudder_deg"], p["leg"]): p["r_deg_s"] for p in m["points"]}
    assert r[(13.6, "down")] < -5 and r[(-13.6, "down")] > 5  # +rudder: nose to port, r < 0
    # at 0 deg the vehicle keeps turning the way it was turning
    assert r[(0.0, "down")] < -1 and r[(0.0, "up")] > 1
    assert m["hysteresis"] and m["loop_rudder_deg"] == [0.0] and m["loop_width_deg"] == 0.0
    assert m["zero_rudder_turn_rate_deg_s"] == {"down": r[(0.0, "down")], "up": r[(0.0, "up")]}
    assert all(p["r_std_deg_s"] < 0.2 for p in m["points"])  # settled


def test_measures_refuse_other_records(real: dict[str, Dataset]) -> None:
    with pytest.raises(ValueError, match="'zigzag_10_10' is not a 'steps' manoeuvre"):
        spiral_metrics(real["zigzag_10_10"])
    with pytest.raises(ValueError, match="not a 'zigzag'"):
        zigzag_metrics(real["turning_circle"])
    with pytest.raises(ValueError, match="steady_fraction"):
        spiral_metrics(real["spiral"], steady_fraction=0.0)
    assert manoeuvre_metrics(run_manoeuvres([Manoeuvre.depth_steps((35.0,), hold_seconds=5.0)])[0]) is None
    with pytest.raises(ValueError, match="unknown manoeuvre 'spirals'.*zigzag_10_10"):
        manoeuvre("spirals")
    with pytest.raises(ValueError, match="hold_seconds"):
        Manoeuvre.rudder_sequence("x", (1.0,), 0.0)
    with pytest.raises(ValueError, match="at least one"):
        Manoeuvre.rudder_sequence("x", (), 5.0)


def test_rudder_steps_follow_their_schedule() -> None:
    d = run_manoeuvres([Manoeuvre.rudder_sequence("steps", (4.0, -20.0), 3.0, straight_seconds=2.0)],
                       sample_time=0.5)[0]
    rudder = np.degrees(d.commands[:, 1])
    assert len(d) == 16
    np.testing.assert_allclose(rudder[4:10], 4.0, atol=1e-5)
    np.testing.assert_allclose(rudder[10:], -13.6, atol=1e-5)  # saturated at the fin limit


def test_figures(real: dict[str, Dataset], tmp_path: Path) -> None:
    for name, d in real.items():
        fig = plot_manoeuvre(d, tmp_path / f"{name}.png")
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000 and len(fig.axes) >= 2
    with pytest.raises(ValueError, match="not a zigzag, turning-circle or spiral"):
        plot_manoeuvre(run_manoeuvres([Manoeuvre.speed_steps((1500.0,), hold_seconds=5.0)])[0])


def test_cli_collects_named_manoeuvres_with_their_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert MANOEUVRE_NAMES == tuple(MANOEUVRE_EXPERIMENTS)
    out = tmp_path / "m"
    assert main(["collect", "--experiment", "zigzag_10_10,turning_circle", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert text.count("samples x 0.1 s") == 2
    assert "zigzag_10_10: overshoots" in text and "turning_circle: advance" in text
    report = json.loads((out / REPORT_NAME).read_text())
    assert report["schema"] == "remus100-gym/manoeuvre-report" and list(report["manoeuvres"]) == \
        ["zigzag_10_10", "turning_circle"]
    for name in ("zigzag_10_10", "turning_circle"):
        d = load_dataset(out / f"{name}.npz")
        assert report["manoeuvres"][name] == json.loads(json.dumps(manoeuvre_metrics(d)))  # the saved record's
        assert (out / f"{name}_manoeuvre.png").is_file() and (out / f"{name}.png").is_file()


@pytest.mark.parametrize("argv,word", [
    ("collect --experiment spiral --record-seconds 30 --out {tmp}/x", "--record-seconds"),
    ("collect --experiment zigzag_10_10 --mode open --out {tmp}/x", "--mode"),
    ("collect --experiment zigzag_10_10,4 --out {tmp}/x", "'4' is not a manoeuvre"),
    ("collect --experiment spirals --out {tmp}/x", "turning_circle"),
    ("collect --experiment spiral --sample-time 0.7 --out {tmp}/x", "0.5 s"),
])
def test_cli_usage_errors(argv: str, word: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv.format(tmp=tmp_path).split()) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("remus collect: ") and word in err[0], err
    assert not (tmp_path / "x").exists()


def test_benchmark_table(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    bench_manoeuvres = load_script("benchmarks/bench_manoeuvres.py")
    monkeypatch.setattr(bench_manoeuvres, "manoeuvres", lambda quick: [
        Manoeuvre.zigzag(10.0, 10.0, record_seconds=30.0), Manoeuvre.zigzag(20.0, 20.0, record_seconds=30.0),
        Manoeuvre.turning_circle(turn_seconds=70.0), Manoeuvre.spiral((13.6, 4.0, 0.0, -4.0), hold_seconds=20.0)])
    assert bench_manoeuvres.main(["--quick", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "manoeuvres.json").read_text())
    rows = {(r["manoeuvre"], r["quantity"]): r for r in doc["table"]}
    assert rows[("turning_circle", "tactical diameter")]["thesis"] is None
    step = rows[("thesis_rudder_steps", "mean yaw rate 25-38 s")]
    assert step["thesis"] == -9.0 and step["within"] == (abs(step["value"] + 9.0) <= 0.5)
    assert rows[("spiral", "steady yaw rate at +4 deg rudder (down leg)")]["thesis"] == -9.0
    assert doc["measures"]["zigzag_20_20"]["rudder_applied_deg"] == pytest.approx(13.6)
    for f in ("zigzag_10_10", "turning_circle", "spiral", "thesis_rudder_steps"):
        assert (tmp_path / f"{f}.png").is_file()
    sys.modules.pop("bench_manoeuvres", None)
