"""Closed-loop control episodes, the standard manoeuvres and ``remus collect --experiment control|manoeuvres``."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from remus_app.cli import main
from remus_env.collect import DepthHeadingAutopilot, envelope_usage
from remus_env.control_data import (
    DEFAULT_RANDOMIZATION,
    ControlExcitation,
    ScheduledAutopilot,
    SetpointSchedule,
    collect_control,
)
from remus_env.dataset import load_dataset
from remus_env.manoeuvres import STANDARD_MANOEUVRES, Manoeuvre, run_manoeuvres, standard_manoeuvres
from remus_env.simulator import Remus100Simulator
from remus_env.state import PSI, R, U, Z

DEG = math.pi / 180
MAX_FIN = 13.6 * DEG
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def control():
    return collect_control(3, record_seconds=120.0, seed=3)


@pytest.fixture(scope="module")
def violent():
    """Every fin perturbation at the full fin range, fast holds."""
    return collect_control(2, record_seconds=120.0, seed=1,
                           excitation=ControlExcitation(fin_amplitude=(1.0, 1.0), perturbation_hold=(0.5, 4.0)))


@pytest.fixture(scope="module")
def manoeuvres():
    return {d.name: d for d in standard_manoeuvres()}


def _next_states(ds) -> np.ndarray:
    """Each row's state stepped once over one sample time from its recorded state and command."""
    m = len(ds) - 1
    sim = Remus100Simulator(num_vehicles=m, dt=ds.sample_time, integration_step=0.02)
    sim.set_state(np.arange(m), ds.states[:-1], ds.commands[:-1])
    sim.step(ds.commands[:-1])
    return sim.state


def test_control_records_shapes_times_and_metadata(control) -> None:
    assert [d.name for d in control] == ["control_s3_000", "control_s3_001", "control_s3_002"]
    for d in control:
        assert len(d) == 240 and d.states.shape == (240, 12) and d.commands.shape == (240, 3)
        np.testing.assert_allclose(d.t, np.arange(240) * 0.5)
        m = d.meta
        assert m["mode"] == m["family"] == "control" and m["terminated"] is None
        assert m["sample_time"] == m["control_period"] == 0.5 and m["integration_step"] == 0.02
        assert m["record_seconds"] == 120.0 and m["sensor_noise"] is None and m["actuator_lag"] == [0.0, 0.0, 0.0]
        assert m["controller"]["type"] == "ScheduledAutopilot" and m["settle_seconds"] == 30.0
        assert set(m["perturbation"]) == {"propeller", "rudder", "stern"}
        assert m["params"]["set"] == "prestero_appendixB" and "Xuu" in m["params"]["values"]
        assert d.demanded is not None and np.array_equal(d.demanded, d.commands)


def test_control_rows_hold_the_command_over_the_interval(control, manoeuvres) -> None:
    """Row k+1 is row k's state integrated over one sample time with row k's command held."""
    for d in (control[0], control[2], manoeuvres["zigzag_20_20"], manoeuvres["speed_steps"]):
        np.testing.assert_allclose(_next_states(d), d.states[1:], rtol=0, atol=1e-9)


def test_control_is_seeded() -> None:
    a = collect_control(2, record_seconds=60.0, seed=5)
    b = collect_control(2, record_seconds=60.0, seed=5)
    c = collect_control(2, record_seconds=60.0, seed=6)
    for x, y in zip(a, b):
        assert np.array_equal(x.states, y.states) and np.array_equal(x.commands, y.commands)
        assert x.meta["setpoints"] == y.meta["setpoints"]
    assert not np.allclose(a[0].states, c[0].states)
    assert c[0].name == "control_s6_000"


def test_domain_randomisation_is_drawn_per_episode_and_recorded() -> None:
    a = collect_control(3, record_seconds=30.0, seed=2, randomization=DEFAULT_RANDOMIZATION)
    b = collect_control(3, record_seconds=30.0, seed=2, randomization=DEFAULT_RANDOMIZATION)
    xuu = [d.meta["params"]["values"]["Xuu"] for d in a]
    assert len(set(xuu)) == 3 and all(abs(x / -1.62 - 1) <= 0.1 for x in xuu)
    assert all(np.hypot(*d.meta["current"][:2]) <= 0.2 for d in a)
    assert a[0].meta["randomization"]["coefficient_scale"] == 0.1
    for x, y in zip(a, b):
        assert np.array_equal(x.states, y.states)


def test_setpoints_within_their_ranges(control) -> None:
    for d in control:
        sp = d.meta["setpoints"]
        times = np.array(sp["times"])
        assert times[0] == 0.0 and np.all((np.diff(times) >= 20.0) & (np.diff(times) <= 120.0))
        assert 10.0 <= sp["depth"][0] <= 90.0 and all(5.0 <= z <= 95.0 for z in sp["depth"])
        assert all(800.0 <= r <= 2000.0 for r in sp["rpm"])
        assert np.all(np.abs(np.diff(sp["heading"])) <= math.pi)
        schedule = SetpointSchedule(tuple(times), tuple(sp["depth"]), tuple(sp["heading"]), tuple(sp["rpm"]))
        rpm_ref = schedule(d.t)[:, 2]
        assert np.all(np.abs(d.commands[:, 0] - rpm_ref) <= 300.0 + 1e-6)  # propeller perturbation +/-300 rpm
        assert np.all((d.commands[:, 0] >= 0.0) & (d.commands[:, 0] <= 2000.0))
        assert np.all(np.abs(d.commands[:, 1:]) <= MAX_FIN + 1e-12)


def test_control_stays_in_the_physical_envelope(control, violent) -> None:
    for d in control + violent:
        usage = envelope_usage(d)
        assert max(usage.values()) <= 1.0, (d.name, usage)


def test_violent_episode_reaches_hard_over_fins(violent) -> None:
    for d in violent:
        hard = np.abs(d.commands[:, 1:]) >= MAX_FIN - 1e-9
        assert hard[:, 0].mean() > 0.05 and hard[:, 1].mean() > 0.05, d.name
        assert (d.commands[:, 1] > MAX_FIN - 1e-9).any() and (d.commands[:, 1] < -MAX_FIN + 1e-9).any()


def test_records_save_and_load(control, manoeuvres, tmp_path: Path) -> None:
    for d in (control[0], manoeuvres["turning_circle"]):
        back = load_dataset(d.save(tmp_path))
        assert np.array_equal(back.states, d.states) and np.array_equal(back.commands, d.commands)
        assert back.meta["mode"] == d.meta["mode"] and back.meta["family"] == d.meta["family"]


def test_scheduled_autopilot_is_stable_at_top_speed() -> None:
    """The base gains limit-cycle at a 0.5 s hold at 2000 rpm; the speed-scheduled ones hold still."""
    flat = [Manoeuvre.speed_steps((2000.0,), hold_seconds=120.0)]
    for pilot, stable in ((ScheduledAutopilot(), True), (DepthHeadingAutopilot(), False)):
        d = run_manoeuvres(flat, autopilot=pilot)[0]
        late = d.states[d.t >= 60.0]
        assert (late[:, R].std() < 1e-3) == stable, (pilot, late[:, R].std())


def test_standard_manoeuvres_names_and_metadata(manoeuvres) -> None:
    assert list(manoeuvres) == ["zigzag_10_10", "zigzag_20_20", "turning_circle", "depth_steps", "speed_steps"]
    assert [m.name for m in STANDARD_MANOEUVRES] == list(manoeuvres)
    for name, d in manoeuvres.items():
        assert d.meta["mode"] == d.meta["family"] == "manoeuvre" and d.meta["manoeuvre"] == name
        assert d.meta["terminated"] is None and d.sample_time == 0.5
        assert max(envelope_usage(d).values()) < 1.0
        assert abs(d.states[0, Z] - 30.0) < 1.0 and abs(d.states[0, PSI]) < 2 * DEG  # trimmed at 30 m, heading 0


@pytest.mark.parametrize("name,angle,threshold", [("zigzag_10_10", 10 * DEG, 10 * DEG),
                                                  ("zigzag_20_20", MAX_FIN, 20 * DEG)])
def test_zigzag_switches_when_the_heading_crosses_the_threshold(manoeuvres, name, angle, threshold) -> None:
    d = manoeuvres[name]
    rudder = d.commands[:, 1]
    np.testing.assert_allclose(np.abs(rudder), angle, rtol=1e-6)  # 20 deg is commanded as the 13.6 deg limit
    change = d.states[:, PSI] - d.states[0, PSI]
    sign = np.sign(rudder)
    assert sign[0] > 0
    for k in range(1, len(d)):
        crossed = change[k] <= -threshold if sign[k - 1] > 0 else change[k] >= threshold
        assert (sign[k] != sign[k - 1]) == crossed, (name, k, change[k])
    switches = np.flatnonzero(np.diff(sign) != 0) + 1
    assert len(switches) >= 4
    np.testing.assert_allclose(d.meta["rudder_switches"], d.t[switches])


def test_turning_circle_reaches_a_steady_yaw_rate(manoeuvres) -> None:
    d = manoeuvres["turning_circle"]
    assert np.all(d.commands[d.t >= 10.0, 1] == pytest.approx(MAX_FIN))
    r = d.states[d.t >= 70.0, R]
    assert r.mean() < -0.1 and r.std() < 0.005  # +rudder turns to port: r < 0
    assert d.states[-1, PSI] < -4 * math.pi  # more than two full circles


def test_depth_steps_reach_their_setpoints(manoeuvres) -> None:
    d = manoeuvres["depth_steps"]
    for j, target in enumerate((40.0, 25.0, 35.0, 20.0)):
        end = d.states[int(round((60.0 * (j + 1) - 0.5) / 0.5)), Z]
        assert abs(end - target) < 4.0, (j, end, target)
    assert np.abs(d.states[:, PSI]).max() < 3 * DEG


def test_speed_steps_change_the_speed(manoeuvres) -> None:
    d = manoeuvres["speed_steps"]
    u = [d.states[(d.t >= 40.0 * j + 30.0) & (d.t < 40.0 * (j + 1)), U].mean() for j in range(4)]  # 1500 900 2000 1200
    assert u[2] > u[0] > u[3] > u[1]
    assert u[2] > 1.9 and u[1] < 1.0
    np.testing.assert_allclose(d.commands[::80, 0], [1500.0, 900.0, 2000.0, 1200.0], rtol=1e-6)


def test_bad_arguments_are_refused_by_name() -> None:
    for kwargs, word in (({"episodes": 0}, "episodes"), ({"episodes": 1.5}, "episodes"), ({"episodes": True}, "episodes"),
                         ({"sample_time": 0.25}, "multiple"), ({"sample_time": 1.0}, "0.5 s"),
                         ({"record_seconds": 0}, "record_seconds"), ({"record_seconds": 2e6}, "record_seconds"),
                         ({"record_seconds": 0.4}, "fewer than 2 samples"), ({"seed": -1}, "seed"),
                         ({"settle_seconds": -1.0}, "settle_seconds"), ({"params": "nosuch"}, "nosuch")):
        args = {"episodes": 1, "record_seconds": 10.0, **kwargs}
        with pytest.raises(ValueError, match=word):
            collect_control(**args)
    with pytest.raises(ValueError, match="depth_range"):
        ControlExcitation(depth_range=(50.0, 10.0))
    with pytest.raises(ValueError, match="sample_time"):
        standard_manoeuvres(sample_time=1.5)
    with pytest.raises(ValueError, match="rudder"):
        Manoeuvre("x", "x", 10.0, Manoeuvre.zigzag().rpm, Manoeuvre.zigzag().depth, rudder="sideways")


def test_cli_writes_control_and_manoeuvres(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["collect", "--experiment", "control", "--episodes", "2", "--record-seconds", "60", "--seed", "4",
                 "--out", str(tmp_path / "c"), "--quiet", "--no-plots"]) == 0
    assert main(["collect", "--experiment", "manoeuvres", "--out", str(tmp_path / "m"), "--quiet", "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert out.count("samples x 0.5 s") == 7
    for name in ("control_s4_000", "control_s4_001"):
        d = load_dataset(tmp_path / "c" / f"{name}.npz")
        assert len(d) == 120 and d.meta["mode"] == "control"
    for name in ("zigzag_10_10", "zigzag_20_20", "turning_circle", "depth_steps", "speed_steps"):
        assert load_dataset(tmp_path / "m" / name).meta["manoeuvre"] == name
    assert main(["collect", "--list"]) == 0
    listed = capsys.readouterr().out
    assert "control" in listed and "manoeuvres" in listed and "exp4_chirp_ramp_all" in listed


@pytest.mark.parametrize("argv,word", [
    ("collect --experiment 4 --episodes 2 --out {tmp}/x", "--episodes"),
    ("collect --experiment manoeuvres --episodes 2 --out {tmp}/x", "--episodes"),
    ("collect --experiment 4 --randomize --out {tmp}/x", "--randomize"),
    ("collect --experiment manoeuvres --record-seconds 30 --out {tmp}/x", "--record-seconds"),
    ("collect --experiment control --mode closed --out {tmp}/x", "--mode"),
    ("collect --experiment control --sample-time 1.5 --out {tmp}/x", "0.5 s"),
    ("collect --experiment control --sample-time 0.25 --out {tmp}/x", "multiple"),
    ("collect --experiment control --episodes 0 --out {tmp}/x", "--episodes"),
    ("collect --experiment controls --out {tmp}/x", "--experiment"),
])
def test_cli_usage_errors(argv: str, word: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv.format(tmp=tmp_path).split()) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("remus collect: ") and word in err[0], err
    assert not (tmp_path / "x").exists()  # refused before --out is made


def test_collect_imports_no_torch() -> None:
    code = ("import sys, remus_app.cli, remus_env.control_data, remus_env.manoeuvres; "
            "bad = [m for m in ('torch', 'surrogates') if m in sys.modules]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
