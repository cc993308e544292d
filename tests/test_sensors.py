"""The sensor layer (remus_env.sensors): SensorObservation and the batched SensorSuite.

- both env checkers (Gymnasium's and SB3's, warnings as errors) on the wrapped env;
- the layout, the rates (held values, ``fresh`` flags and ages), GPS only at the surface, the
  DVL's bottom lock by altitude and its over-ground velocity in a current;
- noise, biases, dropouts and the AHRS bias random walk match their configuration
  statistically (thousands of vehicles of the batched suite);
- seeded reproducibility, the env's own draws untouched, the true state in ``info``;
- configuration errors naming the sensor and the setting.
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import remus_env  # noqa: F401  (registers Remus100-v0)
from remus_env.env import Remus100Env
from remus_env.sensors import OBSERVATION_NAMES, SensorObservation, SensorSuite, body_from_ned
from remus_env.state import PSI, Z

CRUISE = np.array([0.5, 0.0, 0.0], np.float32)
COL = {name: j for j, name in enumerate(OBSERVATION_NAMES)}
QUIET = {"depth": {"noise": 0.0}, "dvl": {"noise": 0.0, "dropout": 0.0},
         "ahrs": {"rate_noise": 0.0, "attitude_noise": 0.0, "rate_bias_walk": 0.0, "attitude_bias_walk": 0.0},
         "gps": {"noise": 0.0}}


def start(z: float = 10.0, psi: float = 0.0) -> list[float]:
    return [1.5, 0, 0, 0, 0, 0, 0, 0, z, 0, 0, psi]


def test_both_env_checkers_pass() -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check

    gm = {"model": "gauss_markov", "mean_speed": 0.2, "mu": 0.05, "sigma": 0.05}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check(SensorObservation(Remus100Env(task="depth_heading", current=gm)), warn=True)
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version")  # a wrapper, on purpose
        check_env(SensorObservation(gym.make("Remus100-v0", task="depth_heading", reset_noise_scale=1.0)),
                  skip_render_check=True)
        check_env(SensorObservation(gym.make("Remus100-v0", task="path_following", current=gm)),
                  skip_render_check=True)


def test_layout_and_true_state_in_info() -> None:
    env = SensorObservation(gym.make("Remus100-v0"), sensors={"dvl": {"dropout": 0.0}})
    assert env.observation_space.shape == (20,) and len(env.observation_names) == 20
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    np.testing.assert_array_equal(info["state"], env.unwrapped.state)
    # at reset (10 m deep, 20 m above the 30 m seabed): depth, DVL and AHRS read, no GPS fix yet
    assert [obs[COL[f"{s}_fresh"]] for s in ("depth", "dvl", "ahrs", "gps")] == [1, 1, 1, 0]
    assert [obs[COL[f"{s}_age"]] for s in ("depth", "dvl", "ahrs", "gps")] == [0, 0, 0, -1]
    assert obs[COL["gps_x"]] == obs[COL["gps_y"]] == 0.0
    assert obs[COL["depth"]] == pytest.approx(10.0, abs=0.2)
    *_, info = env.step(CRUISE)
    np.testing.assert_array_equal(info["state"], env.unwrapped.state)
    assert {"command", "time", "termination", "current", "state"} <= set(info)


def fresh_and_age(env: SensorObservation, steps: int, options: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    obs, _ = env.reset(seed=0, options=options)
    rows = [obs]
    for _ in range(steps):
        rows.append(env.step(CRUISE)[0])
    o = np.array(rows)
    fresh = o[:, [COL[f"{s}_fresh"] for s in ("depth", "dvl", "ahrs", "gps")]]
    age = o[:, [COL[f"{s}_age"] for s in ("depth", "dvl", "ahrs", "gps")]]
    return o, fresh, age


def test_rates_hold_the_last_value_and_count_its_age() -> None:
    """dt 0.1 s: depth 10 Hz every step, DVL 5 Hz every 2nd, AHRS 2.5 Hz every 4th, GPS 1 Hz
    every 10th at the surface; between readings the value is held."""
    sensors = {**QUIET, "ahrs": {**QUIET["ahrs"], "rate": 2.5}}
    env = SensorObservation(gym.make("Remus100-v0", params="neutral"), sensors=sensors)
    o, fresh, age = fresh_and_age(env, 20, {"state": start(z=0.2)})
    k = np.arange(21)
    np.testing.assert_array_equal(fresh[:, 0], 1)
    np.testing.assert_array_equal(fresh[:, 1], k % 2 == 0)
    np.testing.assert_array_equal(fresh[:, 2], k % 4 == 0)
    np.testing.assert_array_equal(fresh[:, 3], k % 10 == 0)
    np.testing.assert_allclose(age[:, 1], 0.1 * (k % 2), atol=1e-6)
    np.testing.assert_allclose(age[:, 3], 0.1 * (k % 10), atol=1e-6)
    held = o[:, COL["imu_q"]]
    for j in range(21):
        assert held[j] == held[4 * (j // 4)]
    assert o[10, COL["gps_x"]] == pytest.approx(env.unwrapped.state[0], abs=2.0)  # the fix at t = 1 s
    assert o[10, COL["gps_x"]] > 1.0


def test_gps_only_at_the_surface() -> None:
    env = SensorObservation(gym.make("Remus100-v0"))
    _, fresh, age = fresh_and_age(env, 30, {"state": start(z=5.0)})
    assert not fresh[:, 3].any() and (age[:, 3] == -1).all()


def test_dvl_bottom_lock_by_altitude() -> None:
    suite = SensorSuite(4, {"dvl": {"dropout": 0.0}}, seabed_depth=30.0)
    states = np.array([start(z=z) for z in (0.0, 10.0, 29.4, 29.6)], dtype=float)
    obs = suite.measure(states, np.zeros(4), None, np.random.default_rng(0))
    np.testing.assert_array_equal(obs[:, COL["dvl_fresh"]], [1, 1, 1, 0])  # altitude 30, 20, 0.6, 0.4 m
    none = SensorSuite(1, seabed_depth=None)
    assert none.measure(states[:1], np.zeros(1), None, np.random.default_rng(0))[0, COL["dvl_fresh"]] == 0
    far = SensorSuite(1, seabed_depth=100.0)
    assert far.measure(states[1:2], np.zeros(1), None, np.random.default_rng(0))[0, COL["dvl_fresh"]] == 0


def test_dvl_measures_over_the_ground_in_body_axes() -> None:
    """A 0.2 m/s current to the north seen from a vehicle heading east is 0.2 m/s to port (-y)."""
    env = SensorObservation(gym.make("Remus100-v0", current=[0.2, 0.0, 0.0]), sensors=QUIET)
    obs, info = env.reset(options={"state": start(psi=math.pi / 2)})
    np.testing.assert_allclose(obs[[COL["dvl_u"], COL["dvl_v"], COL["dvl_w"]]], [1.5, -0.2, 0.0], atol=1e-6)
    assert info["state"][PSI] == pytest.approx(math.pi / 2)


def test_noise_biases_dropouts_and_walks_match_the_configuration() -> None:
    n, steps, dt = 4000, 50, 0.1
    cfg = {"depth": {"noise": 0.05, "bias": 0.3}, "dvl": {"noise": 0.02, "bias": [0.1, -0.05, 0.0], "dropout": 0.25},
           "ahrs": {"rate_noise": 0.001, "rate_bias_walk": 0.01, "attitude_noise": 0.002, "attitude_bias_walk": 0.02},
           "gps": {"noise": 1.5}}
    suite = SensorSuite(n, cfg, seabed_depth=30.0)
    rng = np.random.default_rng(5)
    state = np.tile(np.array(start(z=0.1), dtype=float), (n, 1))
    suite.start(np.arange(n), np.zeros(n))
    depth, dvl, dvl_fresh = [], [], []
    for k in range(steps):
        obs = suite.measure(state, np.full(n, k * dt), None, rng).astype(float)
        depth.append(obs[:, COL["depth"]] - 0.1)
        if k % 2 == 0:  # a DVL ping is due (5 Hz)
            dvl_fresh.append(obs[:, COL["dvl_fresh"]])
            dvl.append(obs[obs[:, COL["dvl_fresh"]] == 1][:, [COL["dvl_u"], COL["dvl_v"], COL["dvl_w"]]])
    d = np.concatenate(depth)
    assert d.mean() == pytest.approx(0.3, abs=0.002) and d.std() == pytest.approx(0.05, rel=0.02)
    v = np.concatenate(dvl) - [1.5, 0.0, 0.0]
    np.testing.assert_allclose(v.mean(axis=0), [0.1, -0.05, 0.0], atol=0.001)
    np.testing.assert_allclose(v.std(axis=0), 0.02, rtol=0.02)
    assert np.mean(dvl_fresh) == pytest.approx(0.75, abs=0.01)
    # the AHRS biases after 4.9 s of walk: variance walk^2 t, across the vehicles
    t = (steps - 1) * dt
    np.testing.assert_allclose(suite.bias[:, :3].std(axis=0), 0.01 * math.sqrt(t), rtol=0.05)
    np.testing.assert_allclose(suite.bias[:, 3:].std(axis=0), 0.02 * math.sqrt(t), rtol=0.05)
    att = obs[:, [COL["ahrs_phi"], COL["ahrs_theta"], COL["ahrs_psi"]]]
    np.testing.assert_allclose(att.std(axis=0), math.sqrt(0.02 ** 2 * t + 0.002 ** 2), rtol=0.05)
    gps = obs[:, [COL["gps_x"], COL["gps_y"]]]  # the fix of t = 4 s at the surface
    np.testing.assert_allclose(gps.std(axis=0), 1.5, rtol=0.05)
    assert np.abs(gps.mean(axis=0)).max() < 0.1


def test_seeded_and_leaves_the_env_draws_alone() -> None:
    def run(seed: int) -> tuple[np.ndarray, float]:
        env = SensorObservation(gym.make("Remus100-v0", task="depth_heading"))
        obs, info = env.reset(seed=seed)
        rows = [obs] + [env.step(CRUISE)[0] for _ in range(10)]
        return np.array(rows), info["depth_setpoint"]

    a, sa = run(3)
    b, _ = run(3)
    c, _ = run(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[:, COL["depth"]], c[:, COL["depth"]])
    _, plain = gym.make("Remus100-v0", task="depth_heading").reset(seed=3)
    assert sa == plain["depth_setpoint"]  # the task's draw is the unwrapped env's


@pytest.mark.parametrize("kwargs, match", [
    ({"sensors": {"sonar": {}}}, "unknown sensor.*'sonar'"),
    ({"sensors": {"dvl": {"range": 10}}}, "unknown setting.*'range'.*sensor 'dvl'"),
    ({"sensors": {"gps": {"rate": 0.0}}}, "sensors\\['gps'\\]\\['rate'\\] must be > 0"),
    ({"sensors": {"dvl": {"dropout": 1.5}}}, "sensors\\['dvl'\\]\\['dropout'\\]"),
    ({"sensors": {"dvl": {"bias": [0.1, 0.2]}}}, "sensors\\['dvl'\\]\\['bias'\\] must be 3 finite numbers"),
    ({"sensors": {"depth": {"noise": math.inf}}}, "sensors\\['depth'\\]\\['noise'\\]"),
    ({"sensors": {"dvl": {"min_altitude": 5.0, "max_altitude": 2.0}}}, "min_altitude 5 m is above max_altitude"),
    ({"sensors": {"ahrs": 3}}, "sensors\\['ahrs'\\] must be a dict"),
    ({"seabed_depth": 0.0}, "seabed_depth must be > 0"),
    ({"seabed_depth": "deep"}, "seabed_depth must be a finite number"),
])
def test_bad_configurations_are_refused(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        SensorObservation(gym.make("Remus100-v0"), **kwargs)


def test_depth_reading_follows_the_vehicle() -> None:
    env = SensorObservation(gym.make("Remus100-v0"), sensors=QUIET)
    env.reset(options={"state": start(z=12.0)})
    for _ in range(20):
        obs, *_ = env.step(np.array([0.8, 0.0, 0.5], np.float32))
    assert obs[COL["depth"]] == pytest.approx(env.unwrapped.state[Z], abs=1e-5)


def test_dvl_rotation_matches_the_euler_kinematics() -> None:
    """Any attitude: the DVL reads v_r + R(Theta)^T V_c, R the zyx rotation body -> NED."""
    rng = np.random.default_rng(2)
    n = 50
    states = np.tile(np.array(start(z=10.0), dtype=float), (n, 1))
    states[:, :3] = rng.normal(size=(n, 3))
    states[:, 9:] = rng.uniform(-1.0, 1.0, size=(n, 3))
    current = rng.normal(size=(n, 3))
    suite = SensorSuite(n, QUIET)
    obs = suite.measure(states, np.zeros(n), current, np.random.default_rng(0))
    phi, theta, psi = states[:, 9], states[:, 10], states[:, 11]
    for i in range(n):
        cz, sz, cy, sy, cx, sx = (math.cos(psi[i]), math.sin(psi[i]), math.cos(theta[i]), math.sin(theta[i]),
                                  math.cos(phi[i]), math.sin(phi[i]))
        R = (np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]) @ np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
             @ np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]]))
        want = states[i, :3] + R.T @ current[i]
        np.testing.assert_allclose(obs[i, 1:4], want, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(body_from_ned(states[i:i + 1, 9:], current[i:i + 1])[0], R.T @ current[i],
                                   atol=1e-12)


def test_the_spec_round_trips_through_json() -> None:
    """Constructor kwargs (a Gauss-Markov current, the sensors' settings) are JSON: the wrapped
    env's spec rebuilds the same env, reading for reading."""
    gm = {"model": "gauss_markov", "mean_speed": 0.3, "mu": 0.05, "sigma": 0.05}
    env = SensorObservation(gym.make("Remus100-v0", current=gm), sensors={"gps": {"rate": 2.0}}, seabed_depth=50.0)
    assert env.spec is not None
    again = gym.make(gym.envs.registration.EnvSpec.from_json(env.spec.to_json()))
    assert isinstance(again, SensorObservation) and again.suite.seabed_depth == 50.0
    a, b = env.reset(seed=1)[0], again.reset(seed=1)[0]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(env.step(CRUISE)[0], again.step(CRUISE)[0])
