"""remus_control.wrappers: the inner loop applies action + rate damping; the tracking observation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from helpers import load_script  # noqa: E402

import remus_env  # noqa: F401
from remus_control.feedback import RateDamping
from remus_control.wrappers import InnerLoop, TrackingObservation, make_tracking_env
from remus_env.state import PSI, Q, R, Z
from remus_env.tasks import wrap_angle


def test_inner_loop_applies_action_plus_damping_of_the_last_observation():
    env = InnerLoop(gym.make("Remus100-v0", dt=0.5, task="depth_heading"))
    obs, _ = env.reset(seed=3)
    damping = RateDamping()
    action = np.array([0.5, 0.1, -0.2], dtype=np.float32)
    for _ in range(4):
        expected = np.clip(action + damping(np.asarray(obs, dtype=np.float64)[None])[0], -1, 1)
        assert abs(obs[R]) + abs(obs[Q]) > 0 or _ == 0
        obs, _, terminated, _, info = env.step(action)
        applied = env.unwrapped.action_to_physical(expected.astype(np.float32))
        np.testing.assert_allclose(info["command"], applied, rtol=1e-6, atol=1e-9)
        assert not terminated
    # the damping is not zero once the vehicle turns: the applied rudder differs from the agent's
    assert abs(info["command"][1] - env.unwrapped.action_to_physical(action)[1]) > 1e-4


def test_inner_loop_needs_reset():
    env = InnerLoop(gym.make("Remus100-v0", dt=0.5))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3, dtype=np.float32))


def test_tracking_observation_is_the_body_frame_state_and_the_task_errors():
    env = TrackingObservation(gym.make("Remus100-v0", dt=0.5, task="depth_heading"))
    obs, info = env.reset(seed=0, options={"depth_setpoint": 14.0, "heading_setpoint": 0.5})
    state = env.unwrapped.state
    assert obs.shape == (12,) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:6], state[:6], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(obs[8], (state[Z] - 14.0) / 10.0, rtol=1e-6)
    e = wrap_angle(state[PSI] - 0.5)
    np.testing.assert_allclose(obs[9:11], [np.sin(e), np.cos(e)], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(obs[11], state[Z] / 100.0, rtol=1e-6)


def test_tracking_observation_refuses_the_free_task_and_takes_the_path_task():
    with pytest.raises(ValueError, match="depth_heading"):
        TrackingObservation(gym.make("Remus100-v0"))
    env = TrackingObservation(gym.make("Remus100-v0", dt=0.5, task="path_following"))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (16,) and env.observation_space.shape == (16,)
    np.testing.assert_allclose(obs[8:15], env.unwrapped.task_features(), rtol=1e-6)


def test_make_tracking_env_passes_the_env_checker_and_stays_in_the_envelope_at_cruise():
    env = make_tracking_env("Remus100-v0", dt=0.5, max_episode_steps=60)
    check_env(env, skip_render_check=True)
    env.reset(seed=1)
    for _ in range(60):  # fins at zero offset: the inner loop alone keeps it in the envelope
        _, _, terminated, truncated, info = env.step(np.array([0.5, 0.0, 0.0], dtype=np.float32))
        assert not terminated, info["termination"]
    assert truncated
    bare = make_tracking_env("Remus100-v0", inner_loop=False, dt=0.5, max_episode_steps=60)
    bare.reset(seed=1)
    ended = [bare.step(np.array([0.5, 0.0, 0.0], dtype=np.float32))[2] for _ in range(30)]
    assert any(ended)  # without it the vehicle pitches out (the reason for the wrapper)


def test_sb3_surrogate_example_runs(tmp_path):
    """examples/sb3_surrogate.py end to end on a tiny budget: a grey-box from 60 s of data, SAC on
    it and on the real env for 3 s each, SAC with the surrogate's 120 real steps, the evaluation."""
    import json

    sb3_surrogate = load_script("examples/sb3_surrogate.py")
    sb3_surrogate.main(["--out", str(tmp_path), "--budget", "3", "--initial-seconds", "60", "--episodes", "2",
                        "--episode-steps", "20"])
    doc = json.loads((tmp_path / "sb3_surrogate.json").read_text())
    runs = doc["training"]
    assert runs["sac_surrogate"]["real_env_steps"] == 120 and runs["sac_real_same_steps"]["train_steps"] == 120
    assert runs["sac_real"]["real_env_steps"] == runs["sac_real"]["train_steps"] > 0
    assert set(doc["results"]) == {"sac_surrogate", "sac_real", "sac_real_same_steps", "inner_loop_only"}
    for r in doc["results"].values():
        assert len(r["returns"]) == 2 and all(-1.0 <= x <= 20.0 for x in r["returns"])
    assert doc["bar"]["real_steps_ratio"] == 120 / runs["sac_real"]["real_env_steps"]
    assert (tmp_path / "sb3_surrogate.png").stat().st_size > 0


def test_sb3_path_following_example_runs(tmp_path):
    """examples/sb3_path_following.py on a tiny budget: SAC for 2 CPU seconds, then the SAC, ALOS
    and cruise policies on one seeded random path; the ALOS baseline completes it."""
    import json

    sb3_path_following = load_script("examples/sb3_path_following.py")
    sb3_path_following.main(["--out", str(tmp_path), "--budget", "2", "--episodes", "1"])
    doc = json.loads((tmp_path / "sb3_path_following.json").read_text())
    assert set(doc["results"]) == {"sac", "alos", "cruise"} and doc["sac_env_steps"] > 0
    alos = doc["results"]["alos"]
    assert alos["terminations"] == ["path complete"] and alos["covered"][0] > 0.95
    assert alos["cross_track_abs_mean_m"] < 1.0 and alos["return_mean"] > doc["results"]["cruise"]["return_mean"]
    assert (tmp_path / "sb3_path_following.png").stat().st_size > 0


def test_train_sac_needs_a_budget_and_stops_at_the_step_budget():
    from remus_control.rl import train_sac

    env = make_tracking_env("Remus100-v0", dt=0.5, max_episode_steps=20)
    with pytest.raises(ValueError, match="budget"):
        train_sac(env, 0)
    agent, steps, seconds = train_sac(env, 0, steps=64, log=lambda msg: None)
    assert steps == 64 and seconds > 0 and agent.learning_starts == 16
