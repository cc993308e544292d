"""examples/rllib_ppo.py: RLlib PPO stepping the native ``Remus100VectorEnv``.

The quick tests build the example's config and run RLlib's own ``SingleAgentEnvRunner`` in this
process (no Ray cluster): it must create the native vector env through the vector entry point
and sample through the tracking-observation connector. The training test (in the default run:
measured 18 s on two cores, 29 s while other jobs shared them, most of it starting Ray and the
runner actors) trains 3 iterations on a local Ray cluster of 2 env runners x 8 vehicles and
checks the JSON and the class the runners step.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterator

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("ray.rllib")
pytest.importorskip("torch")

from helpers import load_script  # noqa: E402

rllib_ppo = load_script("examples/rllib_ppo.py")

import remus_env  # noqa: E402,F401  registers Remus100-v0
from remus_control.wrappers import TrackingObservation  # noqa: E402
from remus_env.vector_env import Remus100VectorEnv  # noqa: E402


@pytest.fixture
def no_ray_left() -> Iterator[None]:
    """Shut down any Ray this test started, even when it fails."""
    yield
    import ray

    if ray.is_initialized():
        ray.shutdown()


def test_config_asks_for_the_vector_entry_point() -> None:
    config = rllib_ppo.build_config(env_runners=2, envs_per_runner=8, train_batch=1024, minibatch=256, epochs=1,
                                    seed=4)
    assert config.env == "remus_env:Remus100-v0"
    assert config.env_config == {"task": "depth_heading", "dt": 0.5, "max_episode_steps": 200}
    assert gym.VectorizeMode(config.gym_env_vectorize_mode) is gym.VectorizeMode.VECTOR_ENTRY_POINT
    assert (config.num_env_runners, config.num_envs_per_env_runner) == (2, 8)
    assert config.get_rollout_fragment_length() == 1024 // 16
    assert (config.train_batch_size_per_learner, config.minibatch_size, config.num_epochs) == (1024, 256, 1)
    assert config.seed == 4 and config.framework_str == "torch"


@pytest.mark.parametrize("kwargs, match", [
    (dict(env_runners=0), "env_runners must be a positive integer"),
    (dict(envs_per_runner=2.5), "envs_per_runner must be a positive integer"),
    (dict(env_runners=2, envs_per_runner=8, train_batch=15), r"train_batch \(15\) must be at least"),
    (dict(train_batch=256, minibatch=512), r"minibatch \(512\) must not exceed train_batch \(256\)"),
])
def test_bad_sizes_are_refused(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        rllib_ppo.build_config(**kwargs)


@pytest.mark.parametrize("argv, message", [
    (["--iterations", "0"], "--iterations must be at least 1, got 0"),
    (["--train-batch", "10"], "train_batch (10) must be at least env_runners x envs_per_runner (64)"),
    (["--out", "{tmp}"], "is a folder; give a file name"),
])
def test_bad_arguments_exit_before_ray_starts(argv: list[str], message: str, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    import ray

    with pytest.raises(SystemExit) as e:
        rllib_ppo.main([a.replace("{tmp}", str(tmp_path)) for a in argv])
    assert e.value.code == 2 and message in capsys.readouterr().err
    assert not ray.is_initialized()


def test_preprocessor_gives_the_tracking_observation() -> None:
    """The connector's observation equals ``TrackingObservation``'s on the same seeded episode."""
    from ray.rllib.env.single_agent_episode import SingleAgentEpisode

    raw = gym.make("Remus100-v0", **rllib_ppo.ENV_KWARGS)
    pre = rllib_ppo.tracking_preprocessor()("depth_heading", input_observation_space=raw.observation_space,
                                            input_action_space=raw.action_space)
    assert pre.observation_space.shape == (12,) and pre.observation_space.dtype == np.float32
    wrapped = TrackingObservation(gym.make("Remus100-v0", **rllib_ppo.ENV_KWARGS))
    obs, info = raw.reset(seed=7)
    expected, _ = wrapped.reset(seed=7)
    episode = SingleAgentEpisode(observation_space=raw.observation_space, action_space=raw.action_space)
    episode.add_env_reset(observation=obs, infos=info)
    got = [pre.preprocess(obs, episode)]
    want = [expected]
    action = np.array([0.6, 0.1, -0.05], np.float32)
    for _ in range(5):
        obs, reward, terminated, truncated, info = raw.step(action)
        w_obs, *_ = wrapped.step(action)
        episode.add_env_step(observation=obs, action=action, reward=float(reward), infos=info,
                             terminated=terminated, truncated=truncated)
        got.append(pre.preprocess(obs, episode))
        want.append(w_obs)
    np.testing.assert_allclose(np.array(got), np.array(want), atol=1e-5)
    assert np.array(got)[:, 9].std() > 0  # the heading-error features move: a real comparison


def test_preprocessor_names_a_missing_setpoint() -> None:
    from ray.rllib.env.single_agent_episode import SingleAgentEpisode

    pre = rllib_ppo.tracking_preprocessor()("depth_heading")
    episode = SingleAgentEpisode()
    episode.add_env_reset(observation=np.zeros(12, np.float32), infos={"time": 0.0})
    with pytest.raises(KeyError, match="depth_setpoint"):
        pre.preprocess(np.zeros(12, np.float32), episode)


def test_env_runner_samples_the_native_vector_env() -> None:
    """RLlib's env runner, in this process: the env it steps is ``Remus100VectorEnv`` itself
    (under RLlib's ``DictInfoToList`` only), and it samples 12-float observations."""
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    config = rllib_ppo.build_config(env_runners=1, envs_per_runner=4, train_batch=64, minibatch=32, epochs=1,
                                    seed=1)
    config.env_runners(num_env_runners=0)
    runner = SingleAgentEnvRunner(config=config)
    try:
        env: Any = runner.env
        assert type(env.unwrapped) is Remus100VectorEnv
        assert type(env).__name__ == "DictInfoToList" and env.env is env.unwrapped
        assert env.unwrapped.num_envs == 4 and env.unwrapped.max_episode_steps == 200
        episodes = runner.sample(num_timesteps=80, explore=True)
        assert sum(len(e) for e in episodes) >= 80
        obs = np.concatenate([np.asarray(e.get_observations()) for e in episodes])
        assert obs.shape[1] == 12 and np.isfinite(obs).all()
        module: Any = runner.module
        assert module.observation_space.shape == (12,)
    finally:
        runner.stop()


def test_example_trains_three_iterations_on_local_ray(tmp_path: Path, no_ray_left: None) -> None:
    out = tmp_path / "rllib_ppo.json"
    record = rllib_ppo.main(["--iterations", "3", "--env-runners", "2", "--envs-per-runner", "8",
                             "--train-batch", "1024", "--minibatch", "256", "--epochs", "2", "--seed", "3",
                             "--out", str(out)])
    on_disk = json.loads(out.read_text())
    assert on_disk == record
    rows = record["iterations"]
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    for r in rows:
        assert r["num_env_steps_sampled"] >= 1024
        assert np.isfinite(r["episode_return_mean"]) and r["episodes"] > 0
        assert r["env_steps_per_s"] > 0
    assert record["env_steps_sampled"] == rows[-1]["num_env_steps_sampled_lifetime"] >= 3 * 1024
    assert record["collection"]["env_steps"] >= 1024 and record["collection"]["env_steps_per_s"] > 0
    assert [e["class"] for e in record["env_runner_envs"]] == ["remus_env.vector_env.Remus100VectorEnv"] * 2
    assert all(e["num_envs"] == 8 and e["wrappers"] == ["DictInfoToList"] for e in record["env_runner_envs"])
    assert record["config"]["gym_env_vectorize_mode"] == "vector_entry_point"
    import ray

    assert not ray.is_initialized()  # the example shut its cluster down
