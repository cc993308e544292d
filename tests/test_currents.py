"""Gauss-Markov currents (remus_env.currents) in the simulator, the envs and the datasets.

- the process: stationary mean, standard deviation and lag-1 autocorrelation exp(-mu dt) of
  speed, direction and vertical angle over long runs; the bounds; the NED components;
- a Gauss-Markov current with sigma 0 is the constant current (the same states to 1e-12);
- ``info["current"]`` at reset and every step, the position drifting with it, seeded
  reproducibility, ``current_seed``, the vector env equal to N single envs (1e-6);
- the constant current and still water unchanged; the errors naming the key;
- collection records the current as the optional ``current`` array (save/load, subset).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import remus_env  # noqa: F401  (registers Remus100-v0)
from remus_env.collect import DomainRandomization, collect_batch
from remus_env.currents import GaussMarkovCurrent, gauss_markov_spec, ned_velocity
from remus_env.dataset import load_dataset, save_dataset
from remus_env.env import Remus100Env
from remus_env.experiments import paper_experiment
from remus_env.state import X, Y
from remus_env.vector_env import Remus100VectorEnv

GM = {"model": "gauss_markov", "mean_speed": 0.3, "mu": 0.05, "sigma": 0.05, "direction": 0.5,
      "direction_sigma": 0.2, "direction_mu": 0.02, "vertical_angle": 0.05, "vertical_sigma": 0.02,
      "vertical_range": [-0.3, 0.3]}
CRUISE = np.array([0.5, 0.0, 0.0], np.float32)


def run_process(spec: dict, n: int = 100, steps: int = 5000, dt: float = 1.0) -> np.ndarray:
    proc = GaussMarkovCurrent(gauss_markov_spec(spec), n, dt)
    proc.start(np.arange(n), np.arange(n) + 100)
    out = np.empty((steps, n, 3))
    for k in range(steps):
        out[k] = proc.x
        proc.advance()
    return out


def test_stationary_mean_variance_and_correlation_match_the_configuration() -> None:
    """100 vehicles x 5000 s, time constants 20-50 s: the mean within 0.1 sigma, the standard
    deviation within 5 %, the lag-1 autocorrelation exp(-mu dt) within 0.01."""
    x = run_process(GM)
    spec = gauss_markov_spec(GM)
    for j, (mean, sigma, mu) in enumerate(zip(spec.means, spec.sigmas, spec.mus)):
        v = x[:, :, j]
        assert abs(v.mean() - mean) < 0.1 * sigma, j
        assert v.std() == pytest.approx(sigma, rel=0.05), j
        d = v - v.mean()
        rho = (d[1:] * d[:-1]).mean() / (d * d).mean()
        assert rho == pytest.approx(math.exp(-mu * 1.0), abs=0.01), j


def test_the_statistics_do_not_depend_on_the_period() -> None:
    """Exact discretisation: at dt = 0.1 s the same stationary standard deviation."""
    x = run_process({**GM, "mu": 0.5}, n=50, steps=4000, dt=0.1)
    assert x[:, :, 0].std() == pytest.approx(0.05, rel=0.06)


def test_bounds_clip_speed_and_vertical_angle() -> None:
    x = run_process({"model": "gauss_markov", "mean_speed": 0.05, "mu": 0.1, "sigma": 0.1, "vertical_sigma": 0.5,
                     "vertical_range": [-0.1, 0.2]}, n=20, steps=2000)
    assert x[:, :, 0].min() == 0.0 and x[:, :, 0].max() > 0.2
    assert x[:, :, 2].min() == pytest.approx(-0.1) and x[:, :, 2].max() == pytest.approx(0.2)
    # a bound near the mean (0.5 sigma): clipped often, and the mean biased upwards (documented)
    assert (x[:, :, 0] == 0.0).mean() > 0.1 and x[:, :, 0].mean() > 0.07


def test_ned_components_are_spherical() -> None:
    v = ned_velocity(np.array([[2.0, math.pi / 2, 0.0], [1.0, 0.0, math.pi / 6], [1.0, math.pi, 0.0]]))
    np.testing.assert_allclose(v, [[0, 2, 0], [math.cos(math.pi / 6), 0, 0.5], [-1, 0, 0]], atol=1e-12)


def test_zero_sigma_is_the_constant_current() -> None:
    spec = {"model": "gauss_markov", "mean_speed": 0.3, "direction": 0.5, "vertical_angle": 0.1}
    const = 0.3 * np.array([math.cos(0.1) * math.cos(0.5), math.cos(0.1) * math.sin(0.5), math.sin(0.1)])
    a, b = Remus100Env(current=spec), Remus100Env(current=const.tolist())
    _, ia = a.reset(seed=0)
    _, ib = b.reset(seed=0)
    np.testing.assert_allclose(ia["current"], const, atol=1e-15)
    for _ in range(50):
        oa, *_, ia = a.step(CRUISE)
        ob, *_, ib = b.step(CRUISE)
        np.testing.assert_allclose(a.state, b.state, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ia["current"], ib["current"], rtol=0, atol=1e-15)


def test_info_current_varies_and_moves_the_vehicle() -> None:
    """The current is in info at reset and each step; over ground the vehicle moves with
    the water: the difference to still water is the sum of the held currents times dt."""
    env, still = Remus100Env(params="neutral", current=GM), Remus100Env(params="neutral")
    _, info = env.reset(seed=4)
    still.reset(seed=4)
    currents = [info["current"]]
    for _ in range(100):
        *_, info = env.step(CRUISE)
        still.step(CRUISE)
        currents.append(info["current"])
        assert set(info) == {"command", "time", "termination", "current"}
    c = np.array(currents)
    assert np.ptp(c[:, 0]) > 1e-3 and np.all(np.linalg.norm(c, axis=1) > 0.1)
    drift = 0.1 * c[:-1].sum(axis=0)
    np.testing.assert_allclose(env.state[[X, Y]] - still.state[[X, Y]], drift[:2], atol=1e-6)


def test_still_water_and_constant_current_report_their_current() -> None:
    _, info = Remus100Env().reset(seed=0)
    assert info["current"].tolist() == [0.0, 0.0, 0.0]
    env = Remus100Env(current=[0.2, -0.1, 0.0])
    env.reset(seed=0)
    *_, info = env.step(CRUISE)
    assert info["current"].tolist() == [0.2, -0.1, 0.0]


def currents_of(env: gym.Env, seed: "int | None", steps: int = 30, options: "dict | None" = None) -> np.ndarray:
    _, info = env.reset(seed=seed, options=options)
    out = [info["current"]]
    for _ in range(steps):
        out.append(env.step(CRUISE)[4]["current"])
    return np.array(out)


def test_seeded_reproducibility_and_current_seed() -> None:
    env = gym.make("Remus100-v0", current=GM)
    a, b, c = currents_of(env, 3), currents_of(env, 3), currents_of(env, 4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    d, e = currents_of(env, 1, options={"current_seed": 9}), currents_of(env, 2, options={"current_seed": 9})
    np.testing.assert_array_equal(d, e)  # the current's own seed: the env seed does not matter
    assert "current_seed" in env.unwrapped.option_names


def test_vector_env_equals_single_envs() -> None:
    n, steps = 4, 40
    rng = np.random.default_rng(1)
    starts = np.tile([1.5, 0, 0, 0, 0, 0, 0, 0, 20.0, 0, 0, 0], (n, 1)) + 0.05 * rng.normal(size=(n, 12))
    actions = (CRUISE + rng.uniform(-0.3, 0.3, size=(steps, n, 3))).astype(np.float32)
    seeds = [11, 12, 13, 14]
    venv = gym.make_vec("Remus100-v0", num_envs=n, vectorization_mode="vector_entry_point", current=GM)
    obs_v, info_v = venv.reset(seed=0, options={"state": starts, "current_seed": seeds})
    assert len({tuple(c) for c in info_v["current"]}) == n  # each vehicle its own realisation
    vec = [(obs_v, info_v["current"])]
    for k in range(steps):
        obs_v, _, _, _, info_v = venv.step(actions[k])
        vec.append((obs_v, info_v["current"]))
    for i in range(n):
        env = gym.make("Remus100-v0", current=GM)
        obs, info = env.reset(seed=99, options={"state": starts[i], "current_seed": seeds[i]})
        np.testing.assert_allclose(obs, vec[0][0][i], atol=1e-6)
        np.testing.assert_allclose(info["current"], vec[0][1][i], atol=1e-12)
        for k in range(steps):
            obs, _, _, _, info = env.step(actions[k, i])
            np.testing.assert_allclose(obs, vec[k + 1][0][i], rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(info["current"], vec[k + 1][1][i], atol=1e-12)


def test_vector_env_partial_reset_restarts_only_those_currents() -> None:
    venv = Remus100VectorEnv(num_envs=3, current=GM)
    _, info = venv.reset(seed=0, options={"current_seed": [1, 2, 3]})
    first = info["current"].copy()
    venv.step(np.tile(CRUISE, (3, 1)))
    _, info = venv.reset(options={"current_seed": [1, 5, 3], "reset_mask": [False, True, False]})
    again = Remus100VectorEnv(num_envs=3, current=GM)
    _, ref = again.reset(seed=0, options={"current_seed": [1, 5, 3]})
    np.testing.assert_array_equal(info["current"][1], ref["current"][1])
    assert not np.allclose(info["current"][0], first[0])  # advanced one period, not restarted


@pytest.mark.parametrize("current, match", [
    ({"model": "gauss_markov"}, "mean_speed.*required"),
    ({"model": "random", "mean_speed": 0.3}, "current\\['model'\\] must be 'gauss_markov'"),
    ({**GM, "speed": 1.0}, "unknown current key.*'speed'"),
    ({**GM, "mu": 0.0}, "current\\['mu'\\] must be a finite number in \\(0"),
    ({**GM, "sigma": -0.1}, "current\\['sigma'\\]"),
    ({**GM, "mean_speed": 11.0}, "current\\['mean_speed'\\]"),
    ({**GM, "speed_range": [0.4, 1.0]}, "speed_range.*must contain current\\['mean_speed'\\] = 0.3"),
    ({**GM, "speed_range": 1.0}, "speed_range.*pair"),
    ({**GM, "vertical_angle": 2.0}, "vertical_angle"),
    ({**GM, "direction_sigma": math.nan}, "direction_sigma"),
])
def test_bad_gauss_markov_currents_are_refused(current, match) -> None:
    with pytest.raises(ValueError, match=match):
        gym.make("Remus100-v0", current=current)


def test_bad_current_seeds_and_options() -> None:
    env = gym.make("Remus100-v0", current=GM)
    for bad in (-1, 1.5, [1, 2], "3"):
        with pytest.raises(ValueError, match="current_seed"):
            env.reset(options={"current_seed": bad})
    with pytest.raises(ValueError, match="unknown reset option.*current_seed"):
        gym.make("Remus100-v0").reset(options={"current_seed": 1})  # a constant current has no seed
    venv = Remus100VectorEnv(num_envs=2, current=GM)
    with pytest.raises(ValueError, match="set_current sets a constant current"):
        venv.set_current([0.1, 0.0, 0.0])


def test_collection_records_the_varying_current(tmp_path) -> None:
    e = [paper_experiment(4, record_seconds=60.0)] * 2
    a = collect_batch(e, seed=2, current=GM)
    b = collect_batch(e, seed=2, current=GM)
    for d in a:
        assert d.current is not None and d.current.shape == (len(d), 3)
        assert d.meta["current"] == gauss_markov_spec(GM).to_dict()
        assert np.ptp(d.current[:, 0]) > 1e-4
    assert not np.allclose(a[0].current, a[1].current)  # each vehicle its own realisation
    np.testing.assert_array_equal(a[0].current, b[0].current)
    back = load_dataset(save_dataset(a[0], tmp_path))
    np.testing.assert_array_equal(back.current, a[0].current)
    half = back.subset(10, 20, "part")
    np.testing.assert_array_equal(half.current, a[0].current[10:20])
    constant = collect_batch(e[:1], seed=2, current=[0.1, 0.0, 0.0])[0]
    assert constant.current is None and constant.meta["current"] == [0.1, 0.0, 0.0]
    with pytest.raises(ValueError, match="cannot be combined with a Gauss-Markov current"):
        collect_batch(e, current=GM, randomization=DomainRandomization(current_speed=(0.0, 0.2)))
    r = collect_batch(e, seed=2, current=GM, randomization=DomainRandomization(coefficient_scale=0.05))
    assert r[0].current is not None
