"""task="path_following" on Remus100-v0, its vector env and Remus100Surrogate-v0; LOS/ALOS guidance.

- both env checkers (warnings as errors), TaskObservation, info keys at reset and every step;
- the reward recomputed from the reported errors and progress, the terminations (corridor,
  path complete, envelope), seeded random paths, the reset options and their errors;
- the vector env equals N single envs (per-vehicle paths of different lengths), autoreset and
  partial resets restart the task state by rows;
- the surrogate env does the task through the shared TaskBatch (a tiny RNN1);
- the guidance laws' signs and adaptation; the LOS/ALOS baseline on a short 3-D lawnmower
  (the full benchmark path under ``-m slow``); ALOS removes the offset a cross current leaves.
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from helpers import load_script, tiny_config  # noqa: E402

import remus_env  # noqa: F401
from remus_control.guidance import LOSGuidance, adapt, los_heading, los_pitch
from remus_control.path_autopilot import PathAutopilot, path_start_state, run_path_episode
from remus_env.env import Remus100Env
from remus_env.paths import Path3D, lawnmower_path
from remus_env.state import PSI, X, Y, Z
from remus_env.tasks import PathFollowingTask, TermBlock, make_task, term_layout
from remus_env.vector_env import Remus100VectorEnv

KEYS = ("cross_track_error", "vertical_track_error", "along_track", "path_length", "path_azimuth",
        "path_elevation", "path_depth", "reward_path", "reward_effort")
START = np.array([1.5, 0, 0, 0, 0, 0, 0, 0, 20.0, 0, 0, 0])
NORTH = [[0, 0, 20], [200, 0, 20]]
CRUISE = np.array([0.5, 0.0, 0.0], np.float32)


# ----------------------------------------------------------------------------- the env
def test_gymnasium_and_sb3_checkers_pass() -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check

    from remus_env.wrappers import TaskObservation

    env = gym.make("Remus100-v0", task="path_following", render_mode="rgb_array", sensor_noise={"u": 0.01},
                   reset_noise_scale=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
        sb3_check(Remus100Env(task="path_following", reset_noise_scale=1.0), warn=True)
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version")  # a wrapper, on purpose
        wrapped = TaskObservation(gym.make("Remus100-v0", task="path_following"))
        check_env(wrapped, skip_render_check=True)
    obs, _ = wrapped.reset(seed=0, options={"state": START, "path": [[0, 0, 20], [100, 10, 25]]})
    assert obs.shape == (19,)
    # [y_e / 10, z_e / 5, sin(pi_h - psi), cos(pi_h - psi), pi_v, 10 kappa, 1 - s / L] at the start
    np.testing.assert_allclose(obs[12:], [0, 0, math.sin(math.atan(0.1)), math.cos(math.atan(0.1)),
                                          -math.atan2(5, math.hypot(100, 10)), 0, 1], atol=1e-6)


def test_info_keys_and_values_at_reset_and_every_step() -> None:
    env = gym.make("Remus100-v0", task="path_following")
    _, info = env.reset(options={"state": START, "path": [[0, 3, 18], [100, 3, 28]]})
    keys = set(info)
    assert set(KEYS) <= keys
    assert info["cross_track_error"] == pytest.approx(-3.0)  # 3 m west of a northbound path: port
    assert info["vertical_track_error"] == pytest.approx(2.0)  # 2 m below it
    assert info["along_track"] == 0.0 and info["path_length"] == pytest.approx(100.0)
    assert info["path_elevation"] == pytest.approx(-math.atan(0.1)) and info["path_depth"] == pytest.approx(18.0)
    for _ in range(3):
        _, _, terminated, _, info = env.step(CRUISE)
        assert set(info) == keys and not terminated



def test_info_terms_are_one_block_read_as_a_mapping_or_one_vehicle_at_once() -> None:
    vec = Remus100VectorEnv(3, task="path_following")
    vec.reset(seed=1)
    _, _, _, _, info = vec.step(np.tile(CRUISE, (3, 1)))
    terms = vec.task.score(vec.vehicles.state, np.zeros((3, 3)), vec.setpoints, **vec._state_kw)[1]
    assert isinstance(terms, TermBlock) and list(terms) == [k for k in info if k in terms]
    for i in range(3):
        one = dict(terms.at(i))
        assert one == {key: terms[key][i] for key in terms} and all(type(v) is float for v in one.values())
    block = TermBlock(np.arange(6.0).reshape(3, 2), term_layout({"b": 2}))
    assert dict(block.at(1)) == {"b": 5.0} and "b" in block and "a" not in block and block.get("a") is None
    with pytest.raises(KeyError):
        block["a"]

def test_reward_is_progress_times_closeness_minus_effort() -> None:
    env = gym.make("Remus100-v0", task="path_following")
    _, info = env.reset(options={"state": START, "path": [[0, 2, 21], [300, 2, 21]]})
    s0 = info["along_track"]
    action = np.array([0.5, 0.2, -0.1], np.float32)
    _, reward, _, _, info = env.step(action)
    progress = np.clip((info["along_track"] - s0) / (1.5 * 0.1), -1, 2)
    closeness = 1 - min(math.hypot(info["cross_track_error"], info["vertical_track_error"]) / 10.0, 1.0)
    assert progress > 0.9 and 0.7 < closeness < 0.8
    assert info["reward_path"] == pytest.approx(progress * closeness)
    assert info["reward_effort"] == pytest.approx(-0.05 * (0.2 ** 2 + 0.1 ** 2) / 2, rel=1e-6)
    assert reward == pytest.approx(info["reward_path"] + info["reward_effort"])
    backwards = gym.make("Remus100-v0", task="path_following")
    backwards.reset(options={"state": START, "path": [[0, 0, 20], [-300, 0, 20]]})  # the path points south
    _, reward, *_ = backwards.step(CRUISE)
    assert reward == pytest.approx(-1.0)  # progress -1.03 clipped; no closeness discount going backwards


@pytest.mark.parametrize("path,state_change,reason", [
    ([[0, 12, 20], [300, 12, 20]], {}, "left corridor"),  # 12 m port of the path: beyond the 10 m corridor
    ([[0, 0, 26], [300, 0, 26]], {}, "left corridor"),  # 6 m above it: beyond 5 m
    ([[0, 0, 20], [0.1, 0, 20]], {}, "path complete"),
    ([[0, 0, 0.5], [300, 0, 0.5]], {Z: 0.02, 2: -1.0}, "surfaced"),
])
def test_terminations(path, state_change, reason) -> None:
    env = gym.make("Remus100-v0", task="path_following")
    start = START.copy()
    for i, v in state_change.items():
        start[i] = v
    env.reset(options={"state": start, "path": path})
    _, _, terminated, _, info = env.step(CRUISE)
    assert terminated and info["termination"] == reason


def test_random_paths_are_seeded_and_start_at_the_vehicle() -> None:
    def first(seed: int):
        env = gym.make("Remus100-v0", task="path_following", reset_noise_scale=1.0)
        env.reset(seed=seed)
        return env.unwrapped.task_state.paths[0], env.unwrapped.state

    (a, sa), (b, _), (c, _) = first(5), first(5), first(6)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    assert not np.allclose(a.waypoints, c.waypoints)
    np.testing.assert_allclose(a.waypoints[0], sa[[X, Y, Z]])
    d = a.waypoints[1] - a.waypoints[0]
    assert math.atan2(d[1], d[0]) == pytest.approx(float(np.angle(np.exp(1j * sa[PSI]))))


def test_bad_path_options_raise_naming_them() -> None:
    env = gym.make("Remus100-v0", task="path_following")
    with pytest.raises(ValueError, match=r"options\['path'\]: .*shape \(m, 3\)"):
        env.reset(options={"path": [[0, 0], [1, 1]]})
    with pytest.raises(ValueError, match=r"options\['path'\]: .*radius 30 m does not fit at waypoint 1"):
        env.reset(options={"path": {"waypoints": [[0, 0, 5], [20, 0, 5], [20, 20, 5]], "radius": 30.0}})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"paths": NORTH})
    with pytest.raises(ValueError, match="unknown task"):
        make_task("path")
    with pytest.raises(ValueError, match="corridor"):
        PathFollowingTask(corridor=(10.0, -1.0))


def test_vector_env_equals_single_envs() -> None:
    n, steps = 4, 40
    rng = np.random.default_rng(1)
    starts = np.tile(START, (n, 1)) + 0.05 * rng.normal(size=(n, 12))
    paths = [{"waypoints": [[0, 0, 20], [30, 0, 22], [30, 30, 22]], "radius": 5.0}, [[0, 1, 20], [100, 1, 20]],
             [[0, -1, 19], [10, -1, 19], [20, 5, 21], [60, 5, 21]], Path3D([[0, 0, 20], [3, 0.1, 20]])]
    actions = (CRUISE + rng.uniform(-0.3, 0.3, size=(steps, n, 3))).astype(np.float32)
    venv = gym.make_vec("Remus100-v0", num_envs=n, vectorization_mode="vector_entry_point", task="path_following")
    assert isinstance(venv.unwrapped, Remus100VectorEnv)
    obs_v, info_v = venv.reset(seed=0, options={"state": starts, "path": paths})
    vec = [(obs_v, None, None, info_v)]
    for k in range(steps):
        obs_v, rew, term, _, info_v = venv.step(actions[k])
        vec.append((obs_v, rew, term, info_v))
    assert any(t[2][3] for t in vec[1:])  # vehicle 3's 3 m path completes within the run: autoreset follows
    for i in range(n):
        env = gym.make("Remus100-v0", task="path_following")
        obs, info = env.reset(options={"state": starts[i], "path": paths[i]})
        np.testing.assert_allclose(obs, vec[0][0][i], atol=1e-6)
        for k in range(steps):
            obs, reward, terminated, _, info = env.step(actions[k, i])
            obs_k, rew_k, term_k, info_k = vec[k + 1]
            np.testing.assert_allclose(obs, obs_k[i], rtol=1e-6, atol=1e-6)
            assert reward == pytest.approx(rew_k[i], abs=1e-6) and terminated == term_k[i]
            for key in KEYS:
                assert info[key] == pytest.approx(info_k[key][i], abs=1e-6), key
            if terminated:
                assert info["termination"] == info_k["termination"][i] == "path complete"
                break


def test_vector_env_restarts_task_state_by_rows() -> None:
    venv = Remus100VectorEnv(num_envs=3, task="path_following")
    venv.reset(seed=0, options={"state": START, "path": [[0, 0, 20], [0.05, 0, 20]]})  # done after one step
    _, _, term, _, info = venv.step(np.tile(CRUISE, (3, 1)))
    assert term.all() and (info["termination"] == "path complete").all()
    _, rew, term, _, info = venv.step(np.tile(CRUISE, (3, 1)))  # NEXT_STEP autoreset: new random paths
    np.testing.assert_array_equal(rew, 0.0)
    assert not term.any() and (info["along_track"] == 0.0).all() and (info["path_length"] > 100).all()
    paths = venv.task_state.paths
    assert not np.allclose(paths[0].waypoints, paths[1].waypoints)
    # a partial reset takes the rows of per-vehicle paths (a list of all N, ragged)
    mine = [NORTH, [[0, 0, 20], [50, 0, 20], [50, 50, 20]], [[0, 5, 20], [40, 5, 20]]]
    before = paths[0]
    _, info = venv.reset(options={"reset_mask": np.array([False, True, True]), "state": START, "path": mine})
    assert venv.task_state.paths[0] is before
    np.testing.assert_allclose(info["path_length"][1:], [100.0, 40.0])
    np.testing.assert_allclose(info["cross_track_error"][2], -5.0)


# ----------------------------------------------------------------------------- the surrogate env
@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    torch = pytest.importorskip("torch")

    from remus_env.collect import collect
    from remus_env.experiments import paper_experiment
    from surrogates.rnn import RNN1

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        where = tmp_path_factory.mktemp("model") / "rnn1"
        RNN1(tiny_config("rnn1")).fit([collect(paper_experiment(4, record_seconds=150.0))]).save(where)
    finally:
        torch.set_num_threads(threads)
    return str(where)


def test_surrogate_env_does_the_task(tiny_model) -> None:
    from gymnasium.utils.env_checker import check_env

    import surrogates  # noqa: F401  (registers Remus100Surrogate-v0)

    env = gym.make("Remus100Surrogate-v0", model=tiny_model, task="path_following")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    _, info = env.reset(options={"path": [[0, 0, 10], [300, 4, 10]]})
    assert set(KEYS) <= set(info) and info["path_length"] == pytest.approx(math.hypot(300, 4))
    _, reward, _, _, info = env.step(CRUISE)
    assert info["along_track"] > 1.0  # 1.5 s of cruise
    assert reward == pytest.approx(info["reward_path"] + info["reward_effort"])
    venv = gym.make_vec("Remus100Surrogate-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        model=tiny_model, task="path_following")
    _, vinfo = venv.reset(seed=0)
    assert vinfo["path_length"].shape == (2,) and (vinfo["path_length"] > 100).all()


# ----------------------------------------------------------------------------- guidance
def test_los_laws_signs_and_adaptation() -> None:
    assert los_heading(0.0, 10.0, 10.0) == pytest.approx(-math.pi / 4)  # starboard of the path: steer to port
    assert los_heading(0.5, 0.0, 10.0, crab=0.1) == pytest.approx(0.4)
    assert los_pitch(0.0, 10.0, 10.0) == pytest.approx(math.pi / 4)  # below the path: nose up
    assert los_pitch(-0.1, 0.0, 10.0, attack=0.05) == pytest.approx(-0.05)
    # d/dt x = gamma Delta / sqrt(Delta^2 + e^2) e: one Euler step, then the projection at the bound
    assert adapt(0.0, 3.0, 4.0, 0.01, 2.0, 1.0) == pytest.approx(2.0 * 0.01 * 4 / 5 * 3)
    assert adapt(0.2, 5.0, 10.0, 1.0, 1.0, 0.2) == 0.2 and adapt(0.2, -5.0, 10.0, 0.01, 1.0, 0.2) < 0.2
    with pytest.raises(ValueError, match="lookahead"):
        LOSGuidance(NORTH, 0.1, lookahead=0.0)


def test_guidance_depth_reference_looks_ahead_and_rate_feedforward_on_arcs() -> None:
    path = Path3D([[0, 0, 10], [100, 0, 20], [100, 100, 20]], radius=20.0)
    g = LOSGuidance(path, 0.1, vertical_lookahead=12.5)
    knot = 80.0 + 20.0 * math.pi / 4  # the corner's depth (20 m) holds mid-fillet, 80 m + 1/8 circle along
    out = g(np.array([50.0, 0.0, 15.0]), 1.5)
    assert out.along_track == pytest.approx(50.0)
    assert out.vertical_track == pytest.approx(15.0 - (10.0 + 10.0 * 50.0 / knot))
    assert out.depth == pytest.approx(10.0 + 10.0 * 62.5 / knot)  # the path's depth 12.5 m ahead
    centre = np.array([80.0, 20.0])  # the fillet's centre: the turn to starboard
    on_arc = centre + 20 * np.array([math.cos(-math.pi / 4), math.sin(-math.pi / 4)])
    out = g(np.array([*on_arc, 20.0]), 1.5)
    assert out.yaw_rate == pytest.approx(1.5 / 20) and out.heading == pytest.approx(math.pi / 4)


def test_los_baseline_follows_a_short_3d_lawnmower() -> None:
    path = lawnmower_path(legs=3, leg_length=60.0, spacing=30.0, depth=12.0, depth_step=3.0, radius=12.0)
    ep = run_path_episode(PathAutopilot(path, 0.5), path, 0.5)
    s = ep.summary()
    assert s["termination"] == "path complete" and s["along_track_end_m"] >= path.total_length
    assert s["mean_cross_track_m"] <= 1.0 and s["mean_vertical_track_m"] <= 0.5
    assert s["mean_speed_over_ground"] == pytest.approx(1.5, abs=0.05)
    np.testing.assert_allclose(ep.states[0, [X, Y, Z]], path.waypoints[0])
    assert path_start_state(path)[PSI] == pytest.approx(0.0)


def test_alos_removes_the_offset_of_a_cross_current() -> None:
    path = Path3D([[0, 0, 15], [300, 0, 15]])
    tail = {}
    for adaptive in (False, True):
        ctl = PathAutopilot(path, 0.5, guidance=LOSGuidance(path, 0.5, adaptive=adaptive))
        ep = run_path_episode(ctl, path, 0.5, env_kwargs={"current": [0.0, 0.3, 0.0]})
        assert ep.termination == "path complete"
        tail[adaptive] = float(np.mean(ep.cross_track[-40:]))
    assert tail[False] > 1.5  # LOS: carried 1.9 m downstream, atan(y_e / 10) = the 11 deg crab angle
    assert abs(tail[True]) < 0.5 * tail[False]


@pytest.mark.slow
def test_benchmark_lawnmower_meets_the_bar() -> None:
    path = lawnmower_path(legs=4, leg_length=150.0, spacing=40.0, depth=15.0, depth_step=5.0)
    s = run_path_episode(PathAutopilot(path, 0.1, speed=1.5), path, 0.1).summary()
    assert s["termination"] == "path complete"
    assert s["mean_cross_track_m"] <= 1.0 and s["mean_vertical_track_m"] <= 0.5


def test_benchmark_quick_writes_its_json_and_figure(tmp_path, capsys) -> None:
    import json

    bench_path_following = load_script("benchmarks/bench_path_following.py")
    assert bench_path_following.main(["--quick", "--out", str(tmp_path)]) == 0
    printed = json.loads(capsys.readouterr().out)
    doc = json.loads((tmp_path / "path_following.json").read_text())
    assert printed["bar"] == doc["bar"] and doc["benchmark"] == "path_following" and doc["quick"] is True
    bar = doc["bar"]
    assert bar["passed"] and bar["mean_cross_track_m"] <= 1.0 and bar["mean_vertical_track_m"] <= 0.5
    assert set(doc["runs"]["lawnmower"]) == {"alos", "los"}
    assert doc["speed"]["single_env_steps_per_second"]["path_following"] > 0
    assert (tmp_path / "path_following.png").stat().st_size > 10_000
