"""Experiments, collection (open/closed loop, batch, randomisation) and ``remus collect``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from remus_env.collect import (
    PHYSICAL_ENVELOPE,
    DomainRandomization,
    collect,
    collect_batch,
    envelope_usage,
    n_samples_for,
)
from remus_env.dataset import arrays_sha256, load_dataset
from remus_env.env import Remus100Env
from remus_env.experiments import EXPERIMENT_NAMES, Excitation, paper_experiment, sensitivity_experiment
from remus_env.signals import Constant

DEG = np.pi / 180


@pytest.fixture(scope="module")
def paper_open():
    return collect_batch([paper_experiment(i) for i in range(1, 9)])


@pytest.fixture(scope="module")
def paper_closed():
    return collect_batch([paper_experiment(i) for i in range(1, 9)], mode="closed")


def test_eight_paper_datasets_are_complete_finite_and_physical(paper_open) -> None:
    assert [d.meta["experiment"]["number"] for d in paper_open] == list(range(1, 9))
    for d in paper_open:
        assert len(d) == 1334 == n_samples_for(2000.0, 1.5)
        np.testing.assert_allclose(d.t, np.arange(1334) * 1.5)
        assert np.isfinite(d.states).all() and np.isfinite(d.commands).all()
        assert d.meta["terminated"] is None and d.meta["mode"] == "open"
        usage = envelope_usage(d)
        assert set(usage) == set(PHYSICAL_ENVELOPE)
        assert max(usage.values()) < 1.0, (d.name, usage)


def test_open_loop_commands_are_the_excitation(paper_open) -> None:
    for d in paper_open:
        e = paper_experiment(d.meta["experiment"]["number"])
        expected = e.excitation(d.t)
        expected[:, 1:] = np.clip(expected[:, 1:], -13.6 * DEG, 13.6 * DEG)
        np.testing.assert_allclose(d.commands, expected, rtol=1e-6, atol=1e-7)


def test_paper_protocol_levels() -> None:
    e5, e2, e4 = paper_experiment(5), paper_experiment(2), paper_experiment(4)
    assert e5.excitation(1500.0)[0] == pytest.approx(1800.0)  # step at 1000 s
    assert e5.excitation(999.0)[0] != pytest.approx(1800.0)
    assert e2.excitation(1500.0)[1] == pytest.approx(6 * DEG)  # ramp 0 -> 12 deg over 1000 s
    assert e2.excitation(1500.0)[0] == 1500.0 and e2.excitation(1500.0)[2] == 0.0  # held inputs
    t = np.arange(0.0, 1000.0, 0.1)
    x = e4.excitation(t)
    corr = np.corrcoef(x.T)
    assert np.abs(corr[np.triu_indices(3, 1)]).max() < 0.3  # the three chirps are decorrelated
    assert np.abs(x[:, 1]).max() == pytest.approx(8 * DEG, rel=1e-3)
    assert sorted(EXPERIMENT_NAMES) == list(range(1, 9))
    with pytest.raises(ValueError, match="1..8"):
        paper_experiment(9)


def test_rows_sample_the_simulator_state() -> None:
    e = paper_experiment(8, record_seconds=30.0)
    d = collect(e)
    env = Remus100Env(dt=0.1)
    env.reset(options={"state": list(e.initial_state)})
    for k in range(len(d)):
        np.testing.assert_array_equal(env.state, d.states[k])
        for j in range(15):
            env.step(env.physical_to_action(e.excitation((15 * k + j) * 0.1)))


def test_same_seed_same_bytes_different_seed_different_noise() -> None:
    e = [paper_experiment(4, record_seconds=120.0)]
    a = collect_batch(e, seed=7, sensor_noise={"u": 0.01, "r": 0.001})[0]
    b = collect_batch(e, seed=7, sensor_noise={"u": 0.01, "r": 0.001})[0]
    c = collect_batch(e, seed=8, sensor_noise={"u": 0.01, "r": 0.001})[0]
    assert arrays_sha256(a.arrays()) == arrays_sha256(b.arrays())
    assert arrays_sha256(a.arrays()) != arrays_sha256(c.arrays())
    assert a.meta["sensor_noise"][0] == 0.01


def test_closed_loop_holds_depth_and_heading(paper_closed) -> None:
    """Documented band: depth within +/-2 m and heading within +/-0.3 rad of the start."""
    for d in paper_closed:
        assert d.meta["mode"] == "closed" and d.meta["controller"]["type"] == "DepthHeadingAutopilot"
        assert np.abs(d.states[:, 8] - 50.0).max() < 2.0, d.name
        assert np.abs(d.states[:, 11]).max() < 0.3, d.name
        assert max(envelope_usage(d).values()) < 1.0


def test_closed_loop_without_excitation_reaches_trim() -> None:
    e = paper_experiment(1, record_seconds=600.0)
    still = type(e)(name="hold", title="hold", excitation=Excitation(), record_seconds=600.0,
                    initial_state=e.initial_state)
    d = collect(still, mode="closed")
    late = d.states[d.t > 300]
    assert np.abs(late[:, 8] - 50.0).max() < 0.2
    assert np.abs(late[:, 4]).max() < 1e-3  # settled pitch rate


def test_batch_randomisation_is_recorded_and_seeded() -> None:
    e = [paper_experiment(4, record_seconds=60.0)] * 3
    r = DomainRandomization(coefficient_scale=0.1, current_speed=(0.1, 0.3))
    a = collect_batch(e, seed=1, randomization=r)
    b = collect_batch(e, seed=1, randomization=r)
    xuu = [d.meta["params"]["values"]["Xuu"] for d in a]
    assert len(set(xuu)) == 3 and all(abs(x / -1.62 - 1) <= 0.1 for x in xuu)
    assert [d.meta["current"] for d in a] == [d.meta["current"] for d in b]
    speeds = [np.hypot(*d.meta["current"][:2]) for d in a]
    assert all(0.1 <= s <= 0.3 for s in speeds)
    assert not np.allclose(a[0].states, a[1].states)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.states, y.states)


def test_actuator_lag_records_actuator_state() -> None:
    e = paper_experiment(6, record_seconds=60.0)
    d = collect(e, actuator_lag=True)
    assert np.abs(d.commands - d.demanded).max() > 1e-4  # lagged actuators trail the demand
    assert d.meta["actuator_lag"] == [1.0, 0.1, 0.1]


def test_sensitivity_experiment_lengths() -> None:
    for seconds in (500, 1000, 4000):
        e = sensitivity_experiment(seconds)
        assert e.record_seconds == seconds and e.name == f"sensitivity_{seconds}s"
        assert e.excitation(0.75 * seconds)[1] == pytest.approx(6 * DEG)  # ramp half-way


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="mode"):
        collect(paper_experiment(1, 30.0), mode="half-open")
    with pytest.raises(ValueError, match="multiple"):
        collect(paper_experiment(1, 30.0, sample_time=0.25))
    with pytest.raises(ValueError, match="sample_time"):
        collect_batch([paper_experiment(1, 30.0), paper_experiment(2, 30.0, sample_time=3.0)])


def test_excitation_json_round_trip() -> None:
    e = paper_experiment(8)
    again = Excitation.from_dict(json.loads(json.dumps(e.excitation.to_dict())))
    t = np.linspace(0, 2000, 777)
    np.testing.assert_array_equal(again(t), e.excitation(t))
    assert Excitation(rudder=Constant(0.1))(3.0)[1] == 0.1


def test_cli_collect_writes_valid_datasets(tmp_path, capsys) -> None:
    from remus_app.cli import main

    assert main(["collect", "--experiment", "1,8", "--out", str(tmp_path), "--record-seconds", "90",
                 "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "exp1_chirp_ramp_propeller.npz: 60 samples" in out and "collected 2 dataset(s)" in out
    for name in ("exp1_chirp_ramp_propeller", "exp8_chirp_step_all"):
        d = load_dataset(tmp_path / f"{name}.npz")
        assert len(d) == 60 and d.meta["seed"] == 0
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
    assert main(["collect", "--list"]) == 0
    assert "chirp+step all surfaces" in capsys.readouterr().out
    assert main(["collect", "--experiment", "9", "--out", str(tmp_path)]) == 2
    assert "unknown experiment" in capsys.readouterr().err


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_minari_export_round_trip(tmp_path, monkeypatch) -> None:
    minari = pytest.importorskip("minari")
    from remus_env.minari_export import export_minari

    d = collect(paper_experiment(4, record_seconds=60.0))
    m = export_minari([d], "remus100/test-v0", path=str(tmp_path))
    assert m.total_episodes == 1 and m.total_steps == len(d) - 1
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    ep = next(minari.load_dataset("remus100/test-v0").iterate_episodes())
    np.testing.assert_array_equal(ep.observations, d.states.astype(np.float32))
    env = Remus100Env()
    np.testing.assert_allclose(env.action_to_physical(ep.actions), d.commands[:-1], rtol=1e-6, atol=1e-6)
