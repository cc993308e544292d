"""Trajectories of the envs against stored references: the same seeds and actions give the same
numbers, bit for bit, as the code that recorded ``tests/data/trajectories.npz``.

The references were recorded with ``python tests/test_trajectories.py OUT.npz`` (this file's
``__main__``), which drives only the public API (``gym.make``, ``gym.make_vec``, ``reset``,
``step``), so the same scenarios run unchanged against any version of the package.

The kernels are compiled with fast-math contraction for the host CPU: the last bits of a
trajectory may differ on a CPU with another instruction set (fused multiply-add or not). The
stored file names the CPU it was recorded on; on that CPU the comparison is exact, on any other
it allows a relative 1e-9 (still far below any physical difference).
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import remus_env  # noqa: F401  (registers the envs)

DATA = Path(__file__).parent / "data" / "trajectories.npz"

#: (name, gym.make kwargs, steps); each single-env scenario resets on termination/truncation
SINGLE = (
    ("free", {"dt": 0.1, "task": "free"}, 300),
    ("free_noise_lag_current", {"dt": 0.1, "task": "free", "reset_noise_scale": 1.0, "actuator_lag": True,
                                "current": [0.2, -0.1, 0.0], "sensor_noise": [0.01] * 12}, 300),
    ("depth_heading", {"dt": 0.2, "task": "depth_heading", "reset_noise_scale": 0.5, "max_episode_steps": 120}, 300),
    ("path_following", {"dt": 0.1, "task": "path_following", "max_episode_steps": 150}, 400),
    ("gauss_markov", {"dt": 0.1, "task": "free", "current": {"model": "gauss_markov", "mean_speed": 0.3},
                      "max_episode_steps": 100}, 250),
)
#: (name, gym.make_vec kwargs, num_envs, steps)
VECTOR = (
    ("vec_path_following", {"task": "path_following", "max_episode_steps": 60, "reset_noise_scale": 0.5}, 6, 150),
    ("vec_depth_heading", {"task": "depth_heading", "max_episode_steps": 40, "actuator_lag": True}, 5, 100),
)
#: float info keys recorded when an env reports them
INFO_KEYS = ("time", "command", "current", "along_track", "cross_track_error", "vertical_track_error",
             "reward_path", "depth_error", "heading_error")


def _actions(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Random float32 actions, a tenth of them beyond [-1, 1] (clipped by the env)."""
    return (rng.uniform(-1.0, 1.0, shape) * np.where(rng.uniform(size=shape) < 0.1, 1.5, 1.0)).astype(np.float32)


def _single(kwargs: dict, steps: int) -> dict[str, np.ndarray]:
    env = gym.make("Remus100-v0", **kwargs)
    rng = np.random.default_rng(7)
    obs, info = env.reset(seed=3)
    rows: dict[str, list] = {"obs": [obs], "state": [env.unwrapped.state], "reward": [], "terminated": [],
                             "truncated": [], "termination": []}
    for key in INFO_KEYS:
        if key in info:
            rows["info_" + key] = [np.asarray(info[key], dtype=np.float64)]
    episode = 0
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(_actions(rng, (3,)))
        rows["reward"].append(reward)
        rows["terminated"].append(terminated)
        rows["truncated"].append(truncated)
        rows["termination"].append(hash_reason(info["termination"]))
        for key in INFO_KEYS:
            if "info_" + key in rows:
                rows["info_" + key].append(np.asarray(info[key], dtype=np.float64))
        if terminated or truncated:
            episode += 1
            obs, info = env.reset(seed=100 + episode if episode % 2 else None)
        rows["obs"].append(obs)
        rows["state"].append(env.unwrapped.state)
    return {k: np.array(v) for k, v in rows.items()}


def _vector(kwargs: dict, num_envs: int, steps: int) -> dict[str, np.ndarray]:
    env = gym.make_vec("Remus100-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    rng = np.random.default_rng(11)
    obs, info = env.reset(seed=5)
    rows: dict[str, list] = {"obs": [obs], "reward": [], "terminated": [], "truncated": [], "termination": []}
    for key in INFO_KEYS:
        if key in info:
            rows["info_" + key] = [np.asarray(info[key], dtype=np.float64)]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(_actions(rng, (num_envs, 3)))
        rows["obs"].append(obs)
        rows["reward"].append(reward)
        rows["terminated"].append(terminated)
        rows["truncated"].append(truncated)
        rows["termination"].append([hash_reason(r) for r in info["termination"]])
        for key in INFO_KEYS:
            if "info_" + key in rows:
                rows["info_" + key].append(np.asarray(info[key], dtype=np.float64))
    return {k: np.array(v) for k, v in rows.items()}


def hash_reason(reason: str) -> int:
    """A termination reason as a small stable integer (its characters' sum; '' is 0)."""
    return sum(map(ord, reason))


def trajectories() -> dict[str, np.ndarray]:
    """Every scenario's arrays, as ``{scenario/key: array}``."""
    out: dict[str, np.ndarray] = {}
    for name, kwargs, steps in SINGLE:
        out.update({f"{name}/{k}": v for k, v in _single(kwargs, steps).items()})
    for name, kwargs, num_envs, steps in VECTOR:
        out.update({f"{name}/{k}": v for k, v in _vector(kwargs, num_envs, steps).items()})
    return out


def host_cpu() -> str:
    """The CPU the kernels are compiled for (numba's LLVM host name and features)."""
    import llvmlite.binding as llvm

    return f"{llvm.get_host_cpu_name()} {llvm.get_host_cpu_features().flatten()}"


@pytest.fixture(scope="module")
def current() -> dict[str, np.ndarray]:
    return trajectories()


@pytest.fixture(scope="module")
def stored() -> dict[str, np.ndarray]:
    with np.load(DATA, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def test_scenarios_are_all_stored(current, stored):
    assert set(current) == set(stored) - {"_cpu"}


@pytest.mark.parametrize("name", [s[0] for s in SINGLE] + [s[0] for s in VECTOR])
def test_trajectory_matches_the_reference(name, current, stored):
    exact = str(stored["_cpu"]) == host_cpu()
    keys = sorted(k for k in current if k.startswith(name + "/"))
    assert keys
    for key in keys:
        got, want = current[key], stored[key]
        assert got.shape == want.shape, key
        if exact or got.dtype.kind in "biu":
            assert np.array_equal(got, want), (key, np.flatnonzero(got.ravel() != want.ravel())[:5])
        else:
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9, err_msg=key)


def test_the_comparison_can_fail(current, stored):
    """One changed last bit of one action is a different trajectory: the check above sees it."""
    env = gym.make("Remus100-v0", dt=0.1, task="free")
    env.reset(seed=3)
    a = _actions(np.random.default_rng(7), (3,))
    a[1] = np.nextafter(a[1], np.float32(2.0))
    env.step(a)
    assert not np.array_equal(env.unwrapped.state, stored["free/state"][1])


if __name__ == "__main__":
    arrays = trajectories()
    np.savez_compressed(sys.argv[1], _cpu=np.array(host_cpu()), **arrays)
    print(f"{len(arrays)} arrays -> {sys.argv[1]}")
