"""The rl-zoo-format hyperparameter files (hyperparams/*.yml) and their reader, remus_control.zoo."""

from __future__ import annotations

from pathlib import Path

import pytest

from remus_control.zoo import linear_schedule, load_zoo_hyperparams

ROOT = Path(__file__).resolve().parents[1]


def test_the_ppo_file_reads_as_rl_zoo_splits_it() -> None:
    hp = load_zoo_hyperparams(ROOT / "hyperparams" / "ppo.yml", "Remus100-v0")
    assert (hp.n_envs, hp.n_timesteps, hp.policy, hp.task_observation) == (32, 2_000_000, "MlpPolicy", True)
    assert hp.algo_kwargs == {"n_steps": 128, "batch_size": 512, "n_epochs": 5, "gamma": 0.98}
    assert hp.normalize == {"gamma": 0.98}  # rl-zoo: VecNormalize discounts with the algorithm's gamma


def test_every_key_of_the_files_is_an_argument_of_its_algorithm() -> None:
    """PPO built on the native vector env and SAC on a single env from the files' arguments
    (SB3 raises TypeError for an unknown keyword)."""
    import gymnasium as gym
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import VecNormalize

    from remus_control.sb3_vec_env import make_sb3_vec_env
    from remus_env.wrappers import TaskObservation

    env_kwargs = dict(task="depth_heading", dt=0.5, max_episode_steps=200)
    hp = load_zoo_hyperparams(ROOT / "hyperparams" / "ppo.yml", "Remus100-v0")
    venv = make_sb3_vec_env("Remus100-v0", 4, task_observation=hp.task_observation, **env_kwargs)
    assert hp.normalize is not None
    ppo = PPO(hp.policy, VecNormalize(venv, **hp.normalize), device="cpu", **hp.algo_kwargs)
    assert (ppo.n_steps, ppo.batch_size, ppo.n_epochs, ppo.gamma) == (128, 512, 5, 0.98)
    single = TaskObservation(gym.make("Remus100-v0", **env_kwargs))
    assert ppo.observation_space == single.observation_space  # the file's env_wrapper, applied natively
    hs = load_zoo_hyperparams(ROOT / "hyperparams" / "sac.yml", "Remus100-v0")
    assert hs.n_envs == 1 and hs.normalize is None
    sac = SAC(hs.policy, single, device="cpu", **hs.algo_kwargs)
    assert sac.learning_starts == 1000


def test_schedules_lists_and_normalize_mappings(tmp_path: Path) -> None:
    f = tmp_path / "a2c.yml"
    f.write_text("Remus100-v0:\n  n_timesteps: !!float 1e4\n  learning_rate: lin_0.001\n  clip_range: 0.2\n"
                 "  train_freq: [1, episode]\n  normalize: {norm_reward: false}\n  policy_kwargs: {net_arch: [8]}\n")
    hp = load_zoo_hyperparams(f, "Remus100-v0")
    assert hp.n_envs == 1 and hp.n_timesteps == 10_000 and not hp.task_observation
    assert hp.algo_kwargs["learning_rate"](1.0) == pytest.approx(1e-3)
    assert hp.algo_kwargs["learning_rate"](0.25) == pytest.approx(2.5e-4)
    assert hp.algo_kwargs["clip_range"] == 0.2
    assert hp.algo_kwargs["train_freq"] == (1, "episode")
    assert hp.algo_kwargs["policy_kwargs"] == {"net_arch": [8]}
    assert hp.normalize == {"norm_reward": False}
    assert linear_schedule(2.0)(0.5) == 1.0


@pytest.mark.parametrize("body, message", [
    ("Other-v0:\n  n_timesteps: 10\n", "no entry for 'Remus100-v0' (entries: Other-v0)"),
    ("Remus100-v0: 3\n", "must be a mapping"),
    ("Remus100-v0:\n  policy: MlpPolicy\n", "n_timesteps must be a positive integer, got None"),
    ("Remus100-v0:\n  n_timesteps: 10\n  n_envs: 0\n", "n_envs must be a positive integer, got 0"),
    ("Remus100-v0:\n  n_timesteps: 10\n  env_wrapper: gymnasium.wrappers.TimeAwareObservation\n",
     "applies only remus_env.wrappers.TaskObservation"),
    ("Remus100-v0:\n  n_timesteps: 10\n  frame_stack: 4\n", "'frame_stack' is not supported"),
    ("Remus100-v0:\n  n_timesteps: 10\n  policy_kwargs: \"dict(net_arch=[8])\"\n", "evaluates no code"),
    ("Remus100-v0:\n  n_timesteps: 10\n  normalize: \"dict(norm_obs=False)\"\n", "evaluates no code"),
    ("Remus100-v0:\n  n_timesteps: 10\n  learning_rate: exp_0.1\n", "linear schedule 'lin_<value>'"),
    ("Remus100-v0: [1, 2\n", "not a YAML file"),
])
def test_bad_files_are_refused_naming_the_problem(tmp_path: Path, body: str, message: str) -> None:
    f = tmp_path / "ppo.yml"
    f.write_text(body)
    with pytest.raises(ValueError, match="ppo.yml") as e:
        load_zoo_hyperparams(f, "Remus100-v0")
    assert message in str(e.value)


def test_a_missing_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="nothere.yml: no such hyperparameter file"):
        load_zoo_hyperparams(tmp_path / "nothere.yml", "Remus100-v0")
