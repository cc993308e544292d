"""The SB3 VecEnv adapter of the native vector envs (remus_control.sb3_vec_env): same-step autoreset
against DummyVecEnv over single envs, terminal observations at truncation and termination,
seeds/options, attributes, VecNormalize + VecMonitor, PPO through it, the surrogate vector env."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import load_script  # noqa: E402

pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize  # noqa: E402

import remus_env  # noqa: E402,F401
from remus_control.sb3_vec_env import NativeVecEnv, make_sb3_vec_env  # noqa: E402

KW = dict(task="depth_heading", dt=0.5, max_episode_steps=6)
N = 3


def start_options() -> list[dict]:
    """Env 0 starts 1 m deep, nose up 0.3 rad: it surfaces (terminates) before the time limit."""
    opts = []
    for i in range(N):
        s = np.zeros(12)
        s[0], s[8] = 1.5436, 10.0 + i
        if i == 0:
            s[8], s[10] = 1.0, 0.3
        opts.append({"state": s, "depth_setpoint": 5.0 + i, "heading_setpoint": 0.1 * i})
    return opts


def test_matches_dummy_vec_env_over_single_envs() -> None:
    native = make_sb3_vec_env("Remus100-v0", N, **KW)
    dummy = DummyVecEnv([lambda: gym.make("Remus100-v0", **KW) for _ in range(N)])
    for venv in (native, dummy):
        venv.seed(3)
        venv.set_options(start_options())
    np.testing.assert_allclose(native.reset(), dummy.reset(), atol=1e-6)
    rng = np.random.default_rng(0)
    ended = {"terminated": 0, "truncated": 0}
    for t in range(14):
        actions = rng.uniform(-1, 1, (N, 3)).astype(np.float32)
        actions[0] = [1.0, 0.0, -1.0]
        o1, r1, d1, i1 = native.step(actions)
        o2, r2, d2, i2 = dummy.step(actions)
        np.testing.assert_allclose(o1, o2, atol=1e-6, err_msg=f"step {t}")
        np.testing.assert_array_equal(d1, d2)
        assert r1.dtype == np.float32 and d1.dtype == bool
        if t < 4:  # the first episode of every sub-env: set-points from the options, rewards equal
            np.testing.assert_allclose(r1, r2, atol=1e-6, err_msg=f"step {t}")
        for a, b in zip(i1, i2):
            assert a["TimeLimit.truncated"] == b["TimeLimit.truncated"]
            assert ("terminal_observation" in a) == ("terminal_observation" in b)
            if "terminal_observation" in a:
                np.testing.assert_allclose(a["terminal_observation"], b["terminal_observation"], atol=1e-6)
                ended["truncated" if a["TimeLimit.truncated"] else "terminated"] += 1
                assert a["termination"] == b["termination"]
    assert ended["terminated"] >= 1 and ended["truncated"] >= 2


def test_terminal_observation_at_truncation_and_termination() -> None:
    env = make_sb3_vec_env("Remus100-v0", N, **KW)
    raw = gym.make_vec("Remus100-v0", num_envs=N, vectorization_mode="vector_entry_point", **KW)
    env.seed(7)
    env.set_options(start_options())
    first = env.reset()
    raw_obs, _ = raw.reset(seed=7, options={k: np.stack([o[k] for o in start_options()]) for k in start_options()[0]})
    np.testing.assert_allclose(first, raw_obs, atol=0)
    actions = np.tile(np.array([1.0, 0.0, -1.0], np.float32), (N, 1))
    terminated_at = None
    for t in range(6):
        obs, rewards, dones, infos = env.step(actions)
        raw_obs, raw_rew, term, trunc, _ = raw.step(actions)
        np.testing.assert_allclose(rewards, raw_rew, atol=1e-6)
        for i in range(N):
            if term[i] or trunc[i]:
                assert dones[i]
                np.testing.assert_allclose(infos[i]["terminal_observation"], raw_obs[i], atol=0)
                assert infos[i]["TimeLimit.truncated"] == bool(trunc[i] and not term[i])
                # the row returned is the new episode's first observation: the default cruise start
                assert obs[i][8] == pytest.approx(10.0) and obs[i][0] == pytest.approx(1.5436, abs=1e-3)
            else:
                assert not dones[i] and "terminal_observation" not in infos[i]
                np.testing.assert_allclose(obs[i], raw_obs[i], atol=0)
        if term[0] and terminated_at is None:
            terminated_at = t
            assert infos[0]["termination"] == "surfaced" and infos[0]["terminal_observation"][8] < 0
        if term[0] or trunc[0]:
            raw.reset(options={"reset_mask": np.asarray(term | trunc)})
    assert terminated_at is not None and terminated_at < 5
    # sub-envs 1 and 2 were truncated at step 6 (the time limit), not terminated
    assert dones[1] and dones[2] and infos[1]["TimeLimit.truncated"] and infos[2]["TimeLimit.truncated"]
    assert env.venv.steps.tolist() == [env.venv.steps[0], 0, 0]


def test_no_action_is_ignored_after_an_autoreset() -> None:
    """The vector env's NEXT_STEP autoreset must not swallow the step after a same-step reset."""
    env = make_sb3_vec_env("Remus100-v0", 2, task="free", dt=0.1, max_episode_steps=2)
    env.reset()
    full, stop = np.ones((2, 3), np.float32), np.zeros((2, 3), np.float32)
    env.step(stop)
    _, _, dones, infos = env.step(stop)
    assert dones.all()
    _, _, _, infos = env.step(full)
    assert infos[0]["command"][0] == pytest.approx(2000.0)  # applied, not ignored


def test_seed_options_attributes_and_render() -> None:
    env = make_sb3_vec_env("Remus100-v0", 4, task="depth_heading", task_observation=True)
    assert env.observation_space.shape == (15,)
    env.seed(5)
    a = env.reset()
    env.seed(5)
    b = env.reset()
    np.testing.assert_array_equal(a, b)
    c = env.reset()  # seeds are used once: the next reset continues the generator
    assert not np.array_equal(a[:, 12:], c[:, 12:])
    env.set_options({"depth_setpoint": 12.0})
    obs = env.reset()
    np.testing.assert_allclose(obs[:, 12], (10.0 - 12.0) / 10.0, atol=1e-6)
    assert env.reset_infos[2]["depth_setpoint"] == pytest.approx(12.0)
    assert env.get_attr("dt") == [0.1] * 4 and env.get_attr("dt", [1]) == [0.1]
    env.set_attr("max_episode_steps", 50)
    assert env.venv.max_episode_steps == 50
    with pytest.raises(NotImplementedError, match="all of them"):
        env.set_attr("max_episode_steps", 3, indices=[0])
    with pytest.raises(NotImplementedError, match="env_method"):
        env.env_method("set_current", [0.1, 0.0, 0.0], indices=[1, 2])
    env.env_method("set_current", [0.2, 0.0, 0.0])
    _, _, _, infos = env.step(np.zeros((4, 3), np.float32))
    assert infos[3]["current"][0] == pytest.approx(0.2)
    assert env.env_is_wrapped(gym.Wrapper) == [False] * 4
    assert env.render() is None
    env.close()


def test_bad_input_is_named() -> None:
    with pytest.raises(ValueError, match="num_envs"):
        make_sb3_vec_env("Remus100-v0", 0)
    with pytest.raises(TypeError, match="VectorEnv"):
        NativeVecEnv(gym.make("Remus100-v0"))  # type: ignore[arg-type]
    env = make_sb3_vec_env("Remus100-v0", 2)
    env.set_options([{"depth_setpoint": 3.0}, {}])
    with pytest.raises(ValueError, match="same keys"):
        env.reset()


def test_vec_normalize_and_vec_monitor_on_top() -> None:
    env = VecNormalize(VecMonitor(make_sb3_vec_env("Remus100-v0", 4, task="depth_heading", dt=0.5,
                                                   max_episode_steps=5, task_observation=True)))
    env.seed(0)
    env.reset()
    episodes = []
    for _ in range(12):
        _, rewards, dones, infos = env.step(np.zeros((4, 3), np.float32))
        assert np.isfinite(rewards).all()
        episodes += [i["episode"] for i, d in zip(infos, dones) if d]
    assert len(episodes) == 8 and all(e["l"] == 5 for e in episodes)
    assert env.obs_rms.count > 40


def test_ppo_learns_through_the_adapter() -> None:
    from stable_baselines3 import PPO

    env = VecNormalize(VecMonitor(make_sb3_vec_env("Remus100-v0", 8, task="depth_heading", dt=0.5,
                                                   max_episode_steps=20, task_observation=True)))
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=512)
    assert model.num_timesteps == 512
    assert len(model.ep_info_buffer) >= 8  # VecMonitor reported the finished episodes
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape == (8, 3)


def test_ppo_example_runs_on_a_tiny_budget(capsys: pytest.CaptureFixture[str]) -> None:
    """examples/ppo_vec_env.py end to end: 1 CPU second of PPO on 4 vehicles, 1 evaluation episode."""

    ppo_vec_env = load_script("examples/ppo_vec_env.py")
    result = ppo_vec_env.main(["--seconds", "1", "--num-envs", "4", "--episodes", "1"])
    assert result["timesteps"] >= 4 * 128 and result["num_envs"] == 4
    assert np.isfinite(result["ppo_return_mean"]) and -10.0 <= result["ppo_return_mean"] <= 200.0
    assert result["zero_rudder_return_mean"] == pytest.approx(ppo_vec_env.evaluate(
        lambda o: np.array([0.5, 0.0, 0.0], np.float32), 1, 1000)[0])
    assert '"ppo_return_mean"' in capsys.readouterr().out


@pytest.fixture(scope="module")
def rnn1_dir(tmp_path_factory) -> str:
    """A tiny RNN1 trained on 150 s of paper experiment 4 (a few seconds)."""
    pytest.importorskip("torch")
    from remus_env.collect import collect
    from remus_env.experiments import paper_experiment
    from surrogates.rnn import RNN1, RNN1Config
    from surrogates.rnn_lm import LMConfig

    record = collect(paper_experiment(4, record_seconds=150.0))
    path = tmp_path_factory.mktemp("sb3") / "rnn1"
    RNN1(RNN1Config(hidden=(8,), lm=LMConfig(epochs=5), restarts=1)).fit([record]).save(path)
    return str(path)


def test_surrogate_vector_env_matches_dummy_vec_env(rnn1_dir: str) -> None:
    import surrogates  # noqa: F401  (registers Remus100Surrogate-v0)

    kw = dict(model=rnn1_dir, task="depth_heading", max_episode_steps=3)
    native = make_sb3_vec_env("Remus100Surrogate-v0", 2, **kw)
    dummy = DummyVecEnv([lambda: gym.make("Remus100Surrogate-v0", **kw) for _ in range(2)])
    options = {"depth_setpoint": 12.0, "heading_setpoint": 0.2}
    for venv in (native, dummy):
        venv.set_options(options)
    np.testing.assert_allclose(native.reset(), dummy.reset(), atol=1e-6)
    rng = np.random.default_rng(1)
    truncations = 0
    for t in range(7):
        actions = rng.uniform(-0.5, 0.5, (2, 3)).astype(np.float32)
        o1, r1, d1, i1 = native.step(actions)
        o2, r2, d2, i2 = dummy.step(actions)
        np.testing.assert_allclose(o1, o2, rtol=1e-5, atol=1e-5, err_msg=f"step {t}")
        np.testing.assert_array_equal(d1, d2)
        if t < 3:
            np.testing.assert_allclose(r1, r2, rtol=1e-5, atol=1e-5)
        for a, b in zip(i1, i2):
            if "terminal_observation" in b:
                truncations += a["TimeLimit.truncated"]
                np.testing.assert_allclose(a["terminal_observation"], b["terminal_observation"], rtol=1e-5,
                                           atol=1e-5)
    assert truncations == 4
