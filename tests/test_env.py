"""Remus100-v0 and Remus100VectorEnv: the Gymnasium contract, bad input, tasks, thesis facts."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import remus_env  # noqa: F401
from remus_env.env import Remus100Env
from remus_env.simulator import cruise_speed
from remus_env.state import THETA, VELOCITIES, P, R, U, X, Y, Z
from remus_env.vector_env import Remus100VectorEnv

DEG = np.pi / 180
TASKS = ("free", "depth_heading")


@pytest.mark.parametrize("task", TASKS)
def test_gymnasium_check_env_passes_without_warnings(task: str) -> None:
    from gymnasium.utils.env_checker import check_env

    env = gym.make("Remus100-v0", task=task, render_mode="rgb_array", sensor_noise={"u": 0.01},
                   reset_noise_scale=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


@pytest.mark.parametrize("task", TASKS)
def test_sb3_check_env_passes_without_warnings(task: str) -> None:
    from stable_baselines3.common.env_checker import check_env

    env = Remus100Env(task=task, reset_noise_scale=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, warn=True)


def test_spaces_names_and_info_keys() -> None:
    env = gym.make("Remus100-v0", task="depth_heading")
    assert env.action_space == gym.spaces.Box(-1, 1, (3,), np.float32)
    assert env.observation_space.shape == (12,) and env.observation_space.dtype == np.float32
    assert env.unwrapped.observation_names == ("u", "v", "w", "p", "q", "r", "x", "y", "z", "phi", "theta", "psi")
    obs, info0 = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == (12,)
    obs, reward, terminated, truncated, info1 = env.step(env.action_space.sample())
    assert set(info0) == set(info1)
    for key in ("command", "time", "termination", "reward_depth", "reward_heading", "reward_effort",
                "depth_setpoint", "heading_setpoint"):
        assert key in info1
    assert info1["time"] == pytest.approx(0.1)
    assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
    assert reward == pytest.approx(info1["reward_depth"] + info1["reward_heading"] + info1["reward_effort"])


def test_default_start_state_is_cruise_at_10m() -> None:
    env = gym.make("Remus100-v0")
    obs, info = env.reset(seed=0)
    assert obs[U] == pytest.approx(np.sqrt(3.86 / 1.62), rel=1e-6)
    assert obs[U] == pytest.approx(cruise_speed(env.unwrapped.params), rel=1e-6)
    assert obs[Z] == pytest.approx(10.0)
    np.testing.assert_array_equal(np.delete(obs, [U, Z]), 0.0)
    np.testing.assert_allclose(info["command"], [1500.0, 0.0, 0.0])


def test_action_mapping_round_trip_and_clipping() -> None:
    env = gym.make("Remus100-v0").unwrapped
    max_fin = 13.6 * DEG
    np.testing.assert_allclose(env.action_to_physical([-1, -1, -1]), [0.0, -max_fin, -max_fin])
    np.testing.assert_allclose(env.action_to_physical([1, 1, 1]), [2000.0, max_fin, max_fin])
    np.testing.assert_allclose(env.action_to_physical([0.5, 0, 0]), [1500.0, 0, 0])
    c = np.array([1234.0, 0.1, -0.05])
    np.testing.assert_allclose(env.action_to_physical(env.physical_to_action(c)), c, rtol=1e-6)
    # out-of-range actions are clipped, both signs
    np.testing.assert_allclose(env.action_to_physical([5.0, -7.0, 3.0]), [2000.0, -max_fin, max_fin])
    env.reset(seed=0)
    *_, info = env.step(np.array([5.0, -7.0, 3.0]))
    np.testing.assert_allclose(info["command"], [2000.0, -max_fin, max_fin])
    np.testing.assert_allclose(env.physical_to_action([3000.0, 1.0, -1.0]), [1, 1, -1])


@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf]])
def test_non_finite_action_raises(bad) -> None:
    env = gym.make("Remus100-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array(bad, dtype=np.float32))


def test_wrong_shapes_raise_with_expected_shape() -> None:
    env = gym.make("Remus100-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        env.step(np.zeros(4, dtype=np.float32))
    with pytest.raises(ValueError, match=r"shape \(12,\)"):
        env.reset(options={"state": np.zeros(11)})
    with pytest.raises(ValueError, match="NaN"):
        env.reset(options={"state": [np.nan] * 12})
    venv = Remus100VectorEnv(num_envs=3)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        venv.step(np.zeros((2, 3)))


def test_bad_kwargs_raise() -> None:
    with pytest.raises(ValueError, match="unknown task"):
        gym.make("Remus100-v0", task="swim")
    with pytest.raises(ValueError, match="unknown parameter"):
        gym.make("Remus100-v0", params={"Xfoo": 1.0})
    with pytest.raises(ValueError, match="unknown parameter set"):
        gym.make("Remus100-v0", params="fossen")
    with pytest.raises(ValueError, match="sensor_noise"):
        gym.make("Remus100-v0", sensor_noise={"speed": 1.0})


def test_reset_to_exact_state() -> None:
    env = gym.make("Remus100-v0")
    state = np.array([1.2, 0.1, -0.05, 0.01, 0.02, -0.03, 5.0, -3.0, 20.0, 0.05, -0.1, 1.0])
    obs, _ = env.reset(options={"state": state})
    np.testing.assert_allclose(obs, state.astype(np.float32))
    np.testing.assert_array_equal(env.unwrapped.state, state)


def test_blow_up_terminates_without_nan_observation() -> None:
    # a huge propeller torque makes roll explode within one step (a positive damping
    # coefficient, which this test used before, is now refused by Remus100Params)
    env = gym.make("Remus100-v0", params={"Kprop": 1.0e5})
    state = np.zeros(12)
    state[U], state[P], state[Z] = 1.5, 2.0, 10.0
    obs, _ = env.reset(options={"state": state})
    obs, reward, terminated, truncated, info = env.step(np.array([0.5, 0, 0], np.float32))
    assert terminated and info["termination"] == "blown up"
    assert np.isfinite(obs).all()
    np.testing.assert_allclose(obs, state.astype(np.float32))  # the last finite state


@pytest.mark.parametrize("state_change, reason", [({Z: -0.5}, "surfaced"), ({Z: 100.5}, "too deep"),
                                                  ({THETA: 0.6}, "pitch abort")])
def test_depth_heading_envelope_termination(state_change, reason) -> None:
    env = gym.make("Remus100-v0", task="depth_heading")
    state = np.zeros(12)
    state[U], state[Z] = 1.5, 20.0
    for k, v in state_change.items():
        state[k] = v
    env.reset(seed=0, options={"state": state})
    *_, terminated, truncated, info = env.step(np.array([0.5, 0, 0], np.float32))
    assert terminated and info["termination"] == reason


def test_free_task_has_no_envelope() -> None:
    env = gym.make("Remus100-v0", task="free")
    state = np.zeros(12)
    state[U], state[Z] = 1.5, -0.5
    env.reset(options={"state": state})
    *_, reward, terminated, truncated, info = env.step(np.array([0.5, 0, 0], np.float32))
    assert not terminated and info["termination"] == "" and reward == 0.0


def test_truncated_by_time_limit() -> None:
    env = gym.make("Remus100-v0", max_episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(np.array([0.5, 0, 0], np.float32))[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


def test_seeded_determinism_and_seed_sensitivity() -> None:
    def run(seed: int) -> np.ndarray:
        env = gym.make("Remus100-v0", task="depth_heading", reset_noise_scale=1.0,
                       sensor_noise=[0.01] * 12)
        obs, info = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [np.r_[obs, info["depth_setpoint"]]]
        for _ in range(20):
            obs, *_ = env.step(env.action_space.sample())
            out.append(np.r_[obs, info["depth_setpoint"]])
        return np.array(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.allclose(run(3), run(4))


def test_setpoints_from_options() -> None:
    env = gym.make("Remus100-v0", task="depth_heading")
    _, info = env.reset(seed=0, options={"depth_setpoint": 25.0, "heading_setpoint": 1.0})
    assert info["depth_setpoint"] == 25.0 and info["heading_setpoint"] == 1.0
    assert info["depth_error"] == pytest.approx(10.0 - 25.0)


def test_params_override_reaches_dynamics() -> None:
    env = gym.make("Remus100-v0", params={"B": 299.0})
    assert env.unwrapped.params.B == 299.0 and env.unwrapped.params.W == 299.0
    # neutral buoyancy at rest with no thrust: no heave force, the vehicle stays put
    env.reset(options={"state": [0, 0, 0, 0, 0, 0, 0, 0, 10, 0, 0, 0], "command": [0, 0, 0]})
    for _ in range(10):
        obs, *_ = env.step(np.array([-1, 0, 0], np.float32))
    assert abs(obs[Z] - 10.0) < 1e-9


def test_sensor_noise_changes_observation_not_state() -> None:
    env = gym.make("Remus100-v0", sensor_noise={"z": 0.5})
    obs, _ = env.reset(seed=0)
    assert obs[Z] != np.float32(10.0)
    assert env.unwrapped.state[Z] == 10.0
    np.testing.assert_array_equal(np.delete(obs, Z), np.delete(env.unwrapped.state, Z).astype(np.float32))


def test_actuator_lag_delays_the_applied_command() -> None:
    env = gym.make("Remus100-v0", actuator_lag={"rudder": 1.0})
    env.reset(seed=0)
    *_, info = env.step(np.array([0.5, 1.0, 0.0], np.float32))
    max_fin = 13.6 * DEG
    # first-order lag over one 0.1 s period: 1 - exp(-0.1 / 1.0)
    assert info["command"][1] == pytest.approx(max_fin * (1 - np.exp(-0.1)), rel=1e-6)


def test_current_moves_the_vehicle_over_ground() -> None:
    still = {"state": [0, 0, 0, 0, 0, 0, 0, 0, 10, 0, 0, 0], "command": [0, 0, 0]}
    env = gym.make("Remus100-v0", params="neutral", current=[0.3, -0.2, 0.0])
    env.reset(options=still)
    for _ in range(50):
        obs, *_ = env.step(np.array([-1, 0, 0], np.float32))
    np.testing.assert_allclose(obs[[X, Y]], [1.5, -1.0], atol=1e-5)
    np.testing.assert_allclose(obs[VELOCITIES], 0.0, atol=1e-9)


def test_render_rgb_array() -> None:
    env = gym.make("Remus100-v0", task="depth_heading", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 10  # a picture, not a blank canvas
    assert env.metadata["render_fps"] == 10


def test_vector_env_matches_single_envs() -> None:
    n, steps = 5, 30
    rng = np.random.default_rng(0)
    starts = np.tile([1.5, 0, 0, 0, 0, 0, 0, 0, 20.0, 0, 0, 0], (n, 1)) + 0.05 * rng.normal(size=(n, 12))
    actions = (np.array([0.5, 0, 0]) + rng.uniform(-0.3, 0.3, size=(steps, n, 3))).astype(np.float32)
    opts = {"depth_setpoint": 15.0, "heading_setpoint": 0.5}
    venv = gym.make_vec("Remus100-v0", num_envs=n, vectorization_mode="vector_entry_point",
                        task="depth_heading")
    assert isinstance(venv.unwrapped, Remus100VectorEnv)
    obs_v, _ = venv.reset(seed=0, options={"state": starts, **opts})
    vec_obs, vec_rew = [obs_v], []
    for k in range(steps):
        obs_v, rew, term, trunc, info_v = venv.step(actions[k])
        assert not term.any() and not trunc.any()
        vec_obs.append(obs_v)
        vec_rew.append(rew)
    for i in range(n):
        env = gym.make("Remus100-v0", task="depth_heading")
        obs, _ = env.reset(options={"state": starts[i], **opts})
        np.testing.assert_allclose(obs, vec_obs[0][i], atol=1e-6)
        for k in range(steps):
            obs, reward, *_ = env.step(actions[k, i])
            np.testing.assert_allclose(obs, vec_obs[k + 1][i], rtol=1e-6, atol=1e-6)
            assert reward == pytest.approx(vec_rew[k][i], abs=1e-6)


def test_vector_env_info_truncation_and_next_step_autoreset() -> None:
    venv = Remus100VectorEnv(num_envs=3, max_episode_steps=3)
    obs, info = venv.reset(seed=0)
    assert obs.shape == (3, 12) and obs.dtype == np.float32
    assert info["command"].shape == (3, 3) and info["_command"].all()
    a = np.tile([0.5, 0, 0], (3, 1)).astype(np.float32)
    for _ in range(2):
        _, _, term, trunc, _ = venv.step(a)
        assert not trunc.any()
    _, _, term, trunc, info = venv.step(a)
    assert trunc.all() and not term.any()
    obs, rew, term, trunc, info = venv.step(a)  # NEXT_STEP: this step resets
    np.testing.assert_allclose(obs[:, Z], 10.0)
    np.testing.assert_array_equal(rew, 0.0)
    np.testing.assert_array_equal(info["time"], 0.0)


def test_vector_env_partial_reset_and_domain_randomisation() -> None:
    venv = Remus100VectorEnv(num_envs=4)
    venv.reset(seed=0)
    venv.set_params([None, {"B": 299.0}])  # alternate vehicles: Appendix B, neutral
    assert [venv.sim.params_list[i].B for i in venv.sim._pidx] == [306.0, 299.0, 306.0, 299.0]
    still = np.tile([0, 0, 0, 0, 0, 0, 0, 0, 10.0, 0, 0, 0], (4, 1))
    venv.reset(options={"state": still, "command": [0, 0, 0]})
    for _ in range(20):
        obs, *_ = venv.step(np.tile([-1, 0, 0], (4, 1)).astype(np.float32))
    assert obs[0, Z] < 10.0 - 1e-3 and obs[2, Z] < 10.0 - 1e-3  # buoyant ones rise
    np.testing.assert_allclose(obs[[1, 3], Z], 10.0, atol=1e-9)  # neutral ones stay
    obs, _ = venv.reset(options={"reset_mask": np.array([True, False, False, False])})
    assert obs[0, Z] == 10.0 and obs[2, Z] != 10.0


def test_vector_env_partial_reset_takes_the_rows_of_per_vehicle_options() -> None:
    venv = Remus100VectorEnv(num_envs=3, task="depth_heading")
    venv.reset(seed=0, options={"depth_setpoint": 20.0})
    states = np.tile([1.5, 0, 0, 0, 0, 0, 0, 0, 10.0, 0, 0, 0], (3, 1))
    states[:, Z] = [11.0, 12.0, 13.0]
    obs, info = venv.reset(options={"reset_mask": np.array([False, True, True]), "state": states,
                                    "depth_setpoint": np.array([30.0, 31.0, 32.0]), "command": [1000.0, 0, 0]})
    np.testing.assert_allclose(obs[:, Z], [10.0, 12.0, 13.0])
    np.testing.assert_array_equal(info["depth_setpoint"], [20.0, 31.0, 32.0])
    np.testing.assert_array_equal(info["command"][:, 0], [1500.0, 1000.0, 1000.0])
    with pytest.raises(ValueError, match=r"\(3, 12\)"):
        venv.reset(options={"state": np.zeros((2, 12))})


def test_thesis_rudder_step_turn_rates() -> None:
    """Prestero 2001 Figs. 8-1..8-3 (W = B, +4 deg rudder 10-40 s, -4 deg 40-70 s)."""
    env = gym.make("Remus100-v0", params="neutral", max_episode_steps=-1).unwrapped
    env.reset(seed=0)
    log = []
    for k in range(700):
        t = k * 0.1
        dr = 4 * DEG if 10 <= t < 40 else (-4 * DEG if t >= 40 else 0.0)
        env.step(env.physical_to_action([1500.0, dr, 0.0]))
        log.append(np.r_[t + 0.1, env.state])
    log = np.array(log)
    t, states = log[:, 0], log[:, 1:]
    first, second = (t >= 25) & (t <= 38), (t >= 50) & (t <= 68)
    assert np.degrees(states[first, R].mean()) == pytest.approx(-9.0, abs=0.5)
    assert np.degrees(states[second, R].mean()) == pytest.approx(9.3, abs=0.7)
    assert 1.33 < states[first, U].min() and states[first, U].max() < 1.42


def test_task_observation_wrapper_appends_errors() -> None:
    from remus_env.wrappers import TaskObservation

    env = TaskObservation(gym.make("Remus100-v0", task="depth_heading"))
    obs, info = env.reset(seed=0, options={"depth_setpoint": 20.0, "heading_setpoint": 0.0})
    assert obs.shape == (15,) and env.observation_space.shape == (15,)
    assert obs[12] == pytest.approx((10.0 - 20.0) / 10.0)
    assert obs[13] == pytest.approx(0.0) and obs[14] == pytest.approx(1.0)
