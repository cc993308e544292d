"""Remus100Surrogate-v0, its vector env, the batched rollout and the shared propagation code.

Tiny models (a 300 s record, 200 samples; a few optimiser iterations / epochs) so that the
whole file runs in well under a minute on 2 cores:

- both env checkers (warnings as errors) with a saved MOGP (Monte Carlo: seeded sampling) and
  a saved RNN1; every model kind of the registry (the GPs, RNN1, the recurrent RNN2 and GRU)
  made, stepped and autoreset in the single and the vector env;
- seeded Monte Carlo runs repeat exactly; info keys identical at reset and every step;
- reset options ``state`` / ``history`` and their error messages;
- one code path: an env episode from a record's lag window, driven by its commands, gives the
  metrics of ``evaluate(simulate(...))`` (naive, Taylor, Monte Carlo, RNN1, RNN2, GRU);
- ``rollout`` of a batch equals single-env steps, with one prediction per time step;
- uncertainty penalty and ``max_std`` termination; the native vector env;
- bad model directories fail at ``gym.make``; the exact-GP engine equals the general block code;
- the env under a float32 torch default (SB3) gives the same results and leaves it alone;
- the pose kinematics against the first-principles simulator; a smoke run of the CEM example.
"""

from __future__ import annotations

import json
import shutil
import warnings

import gymnasium as gym
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from helpers import block_code, tiny_config  # noqa: E402  (the engine's reference; fast network configurations)

import surrogates  # noqa: E402,F401  (registers Remus100Surrogate-v0)
from remus_env import state as ix  # noqa: E402  (named state indices)
from remus_env.collect import collect  # noqa: E402
from remus_env.dataset import split_dataset  # noqa: E402
from remus_env.experiments import paper_experiment  # noqa: E402
from remus_env.simulator import default_state  # noqa: E402
from remus_env.state import POSE, VELOCITIES, U, Z  # noqa: E402
from surrogates import exact_predictor, registry  # noqa: E402
from surrogates.exact_predictor import ExactPredictor  # noqa: E402
from surrogates.kernels import Hyper  # noqa: E402
from surrogates.metrics import evaluate  # noqa: E402
from surrogates.mogp import MOGP, MOGPConfig  # noqa: E402
from surrogates.narx import NARXConfig, regressors  # noqa: E402
from surrogates.persistence import ModelFileError  # noqa: E402
from surrogates.pose import integrate_pose  # noqa: E402
from surrogates.rnn import RNN1, RNN1Config  # noqa: E402
from surrogates.rnn_lm import LMConfig  # noqa: E402
from surrogates.rollout import rollout  # noqa: E402
from surrogates.simulate import FreeRun, simulate  # noqa: E402
from surrogates.surrogate_vehicles import SurrogateBatch, prepare_model  # noqa: E402

ENV_ID = "Remus100Surrogate-v0"
#: tiny training budgets of the GP kinds (the networks: tiny_config)
GP_SETTINGS = {"restarts": 1, "max_iter": 3, "max_iter_independent": 5}
SPARSE_SETTINGS = {**GP_SETTINGS, "num_inducing": 20}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def record():
    return collect(paper_experiment(4, record_seconds=300.0))  # 200 samples at 1.5 s


@pytest.fixture(scope="module")
def models(record, tmp_path_factory):
    """Saved tiny MOGP, RNN1, RNN2 and GRU trained on the first half; {"mogp": dir, ..., "mogp_obj": model, ...}."""
    train, _ = split_dataset(record)
    root = tmp_path_factory.mktemp("models")
    trained = {
        "mogp": MOGP(MOGPConfig(restarts=1, max_iter=10, max_iter_independent=20)),
        "rnn1": RNN1(RNN1Config(hidden=(8, 8), lm=LMConfig(epochs=30), restarts=1)),
        "rnn2": registry.get("rnn2").cls(tiny_config("rnn2", lm=LMConfig(epochs=20))),
        "gru": registry.get("gru").cls(tiny_config("gru", epochs=20)),
    }
    out = {"root": root, "train": train}
    for kind, model in trained.items():
        model.fit([train]).save(root / kind)
        out[kind], out[f"{kind}_obj"] = str(root / kind), model
    return out


@pytest.fixture(scope="module")
def saved_kind(models):
    """``saved_kind(kind)``: directory of a tiny trained model of any registered kind (made once)."""
    budgets = {"independent_gp": GP_SETTINGS, "mogp_pitc": SPARSE_SETTINGS, "mogp_fitc": SPARSE_SETTINGS,
               "greybox": {**SPARSE_SETTINGS, "inference": "exact"}, "gpytorch_lmc": {"max_iter": 3},
               "rnn1_ensemble": {"members": 2, "epochs": 5, "hidden": 8},
               "gru_ensemble": {"members": 2, "epochs": 5, "hidden": 8},
               "mogp_svgp": {"num_inducing": 16, "epochs": 3}}

    def get(kind: str) -> str:
        if kind not in models:
            registry.make(kind, settings=budgets[kind]).fit([models["train"]]).save(models["root"] / kind)
            models[kind] = str(models["root"] / kind)
        return models[kind]

    return get


def as_actions(env, commands: np.ndarray) -> np.ndarray:
    """Physical commands -> float64 normalised actions (float32 would round the commands)."""
    p = env.unwrapped.batch.sim.params
    c = np.asarray(commands, dtype=float)
    return np.stack([2.0 * c[..., 0] / p.max_rpm - 1.0, c[..., 1] / p.max_fin, c[..., 2] / p.max_fin], axis=-1)


# ----------------------------------------------------------------------------- checkers
@pytest.mark.parametrize("kind,propagation", [("mogp", "mc"), ("mogp", "taylor"), ("rnn1", "naive")])
def test_gymnasium_and_sb3_env_checkers_pass(models, kind, propagation) -> None:
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = gym.make(ENV_ID, model=models[kind], propagation=propagation, particles=4, task="depth_heading")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check(env.unwrapped, skip_render_check=True)
        sb3_check(env.unwrapped, warn=True)
    rendered = gym.make(ENV_ID, model=models[kind], render_mode="rgb_array")
    rendered.reset(seed=0)
    rendered.step(rendered.action_space.sample())
    frame = rendered.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3
    assert env.unwrapped.metadata["render_fps"] == 1  # dt = 1.5 s


def test_seeded_monte_carlo_runs_repeat_exactly(models) -> None:
    def run(seed: int):
        env = gym.make(ENV_ID, model=models["mogp"], propagation="mc", particles=6)
        obs, info = env.reset(seed=seed)
        env.action_space.seed(0)
        out = [obs]
        for _ in range(4):
            obs, r, te, tr, info = env.step(env.action_space.sample())
            out += [obs, info["covariance"]]
        return out

    a, b, c = run(3), run(3), run(4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a[1:], c[1:]))


def test_info_keys_identical_and_units(models) -> None:
    env = gym.make(ENV_ID, model=models["mogp"], propagation="taylor", task="depth_heading",
                   uncertainty_penalty=0.5)
    obs, info = env.reset(seed=0)
    keys = set(info)
    assert {"mean", "variance", "std", "covariance", "command", "time", "raw_reward", "std_scaled",
            "uncertainty_penalty", "termination", "depth_setpoint", "reward_depth"} <= keys
    assert np.all(info["covariance"] == 0) and info["time"] == 0.0
    np.testing.assert_array_equal(info["mean"], env.unwrapped.state[VELOCITIES])
    scaler = env.unwrapped.model.scaler
    for k in range(3):
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        assert set(info) == keys and obs.dtype == np.float32 and isinstance(reward, float)
        assert info["covariance"].shape == (6, 6) and info["mean"].shape == (6,)
        np.testing.assert_allclose(info["variance"], np.diag(info["covariance"]))
        np.testing.assert_allclose(info["std"], np.sqrt(info["variance"]))
        np.testing.assert_allclose(info["std"] * scaler.a[:6], info["std_scaled"], rtol=1e-12)  # physical vs scaled
        np.testing.assert_allclose(obs[VELOCITIES], info["mean"], rtol=1e-6)
        assert info["time"] == pytest.approx(1.5 * (k + 1))
        assert np.all(info["variance"] > 0)


@pytest.mark.parametrize("kind", tuple(registry.KINDS))
def test_every_model_kind_steps_in_the_env(saved_kind, kind) -> None:
    """Every registered kind makes and steps Remus100Surrogate-v0 (the recurrent RNN2 and GRU
    through the propagator's hidden state), single and vector, with the same info keys."""
    path = saved_kind(kind)
    has_variance = registry.get(kind).has_variance
    env = gym.make(ENV_ID, model=path, task="depth_heading")
    obs, info = env.reset(seed=0)
    keys = set(info)
    assert {"mean", "variance", "std", "covariance", "std_scaled", "raw_reward", "uncertainty_penalty", "command",
            "time", "termination", "depth_setpoint", "reward_depth"} <= keys
    for k in range(3):  # (a stern plane of -0.05 pitches the true vehicle past the 30 deg abort in 4.5 s, -0.6
        # keeps it within 10 deg: the grey-box, whose physics is right, follows the truth)
        obs, reward, terminated, truncated, info = env.step(np.array([0.5, 0.05, -0.6], np.float32))
        assert obs.dtype == np.float32 and np.isfinite(obs).all() and np.isfinite(reward)
        assert set(info) == keys and info["time"] == pytest.approx(1.5 * (k + 1)) and info["termination"] == ""
        assert info["covariance"].shape == (6, 6) and np.isfinite(info["covariance"]).all()
        np.testing.assert_allclose(obs[VELOCITIES], info["mean"], rtol=1e-6)
        assert np.all(info["variance"] > 0) if has_variance else np.all(info["covariance"] == 0)
    vec = gym.make_vec(ENV_ID, num_envs=2, model=path, task="depth_heading", max_episode_steps=2)
    obs, info = vec.reset(seed=0)
    for _ in range(3):  # the third step autoresets both (a recurrent model restarts its hidden state)
        obs, reward, terminated, truncated, info = vec.step(np.tile([0.6, -0.1, 0.1], (2, 1)))
        assert np.isfinite(obs).all() and set(info) == keys | {"_" + key for key in keys}
    np.testing.assert_allclose(obs, np.tile(default_state(vec.unwrapped.batch.sim.params), (2, 1)), rtol=1e-6)
    assert np.all(info["time"] == 0) and np.all(info["covariance"] == 0)


# ----------------------------------------------------------------------------- reset options
def test_reset_options_state_and_history(models, record) -> None:
    env = gym.make(ENV_ID, model=models["mogp"])
    state = record.states[40]
    obs, info = env.reset(options={"state": state})
    np.testing.assert_allclose(obs, state.astype(np.float32))
    k = 60
    hist = {"states": record.states[k - 2:k + 1], "commands": record.commands[k - 2:k]}
    obs, info = env.reset(options={"history": hist})
    np.testing.assert_allclose(obs, record.states[k].astype(np.float32))
    np.testing.assert_array_equal(info["command"], record.commands[k - 1])
    obs, _, _, _, info = env.step(as_actions(env, record.commands[k]))
    m = models["mogp_obj"]
    X, _ = regressors(record, m.narx, m.scaler)  # row i predicts sample i + 3: the one-step prediction
    expected = m.scaler.unscale_outputs(m.predict_mean(X[k + 1 - 3:k + 2 - 3]).numpy())[0]
    np.testing.assert_allclose(info["mean"], expected, rtol=1e-9, atol=1e-12)
    # velocities-only history: pose from "state"
    env.reset(options={"history": {"velocities": record.velocities[k - 2:k + 1], "commands": record.commands[k - 2:k]},
                       "state": record.states[k]})
    with pytest.raises(ValueError, match="needs the last 3"):
        env.reset(options={"history": {"states": record.states[k - 1:k + 1], "commands": record.commands[k - 2:k]}})
    with pytest.raises(ValueError, match="needs the last 2"):
        env.reset(options={"history": {"states": record.states[k - 2:k + 1], "commands": record.commands[k - 1:k]}})
    with pytest.raises(ValueError, match="last history row"):
        env.reset(options={"history": hist, "state": record.states[k - 1]})
    with pytest.raises(ValueError, match="unknown keys"):
        env.reset(options={"history": {**hist, "actions": hist["commands"]}})
    with pytest.raises(ValueError, match="12 finite floats"):
        env.reset(options={"state": [1.0, 2.0]})


# ----------------------------------------------------------------------------- one code path
@pytest.mark.parametrize("kind,propagation", [("mogp", "naive"), ("mogp", "taylor"), ("mogp", "mc"), ("rnn1", "naive"),
                                             ("rnn2", "naive"), ("gru", "naive")])
def test_env_episode_reproduces_free_run_metrics(models, record, kind, propagation) -> None:
    """From the record's first lag window, driven by its commands, the env gives the free run of
    ``simulate`` (``remus evaluate``'s code) step by step, hence the same metrics."""
    model = models[f"{kind}_obj"]
    particles, seed = 8, 5
    env = gym.make(ENV_ID, model=models[kind], propagation=propagation, particles=particles,
                   max_episode_steps=-1)
    L = model.narx.max_lag
    env.reset(options={"history": {"states": record.states[:L], "commands": record.commands[:L - 1]}})
    if propagation == "mc":  # the generator simulate(seed=...) uses
        env.unwrapped.batch.prop.generator = torch.Generator().manual_seed(seed)
    n = len(record)
    mean, cov = np.zeros((n, 6)), np.zeros((n, 6, 6))
    mean[:L] = record.velocities[:L]
    for k in range(L, n):
        obs, _, terminated, _, info = env.step(as_actions(env, record.commands[k - 1]))
        # the velocity recursion never reads the pose: a pose that leaves the Euler range (a
        # drifting pitch of a tiny model) ends the episode but not this comparison
        assert info["termination"] in ("", "blown up")
        mean[k], cov[k] = info["mean"], info["covariance"]
    run = simulate(model, record, propagation, particles=particles, seed=seed)
    np.testing.assert_allclose(mean, run.mean_phys, rtol=1e-12, atol=1e-14)
    # simulate's naive run evaluates all covariances in one batch (a triangular solve; the env's
    # single rows use products with L^-1): same maths, other rounding, visible only on
    # near-zero cross-covariances, hence the absolute tolerance on the covariance's scale
    np.testing.assert_allclose(cov, run.cov_phys, rtol=1e-7, atol=1e-9 * np.abs(run.cov_phys).max())
    sc = model.scaler
    mine = FreeRun(run.t, sc.scale_outputs(mean), np.diagonal(cov, axis1=1, axis2=2) * sc.a[:6] ** 2,
                   cov * np.multiply.outer(sc.a[:6], sc.a[:6]), run.truth, sc, L, propagation, run.has_variance)
    for split in ("all", "validation"):
        a, b = evaluate(mine, split), evaluate(run, split)
        for units in ("metrics", "physical"):
            got = a[units] if units == "metrics" else a[units]["metrics"]
            want = b[units] if units == "metrics" else b[units]["metrics"]
            assert got.keys() == want.keys()
            for key in want:
                # the NLPD reads the covariance, equal above only to its rtol of 1e-7
                rel = 1e-7 if "nlpd" in key else 1e-8
                assert got[key] == pytest.approx(want[key], rel=rel, abs=1e-12), (split, units, key)


# ----------------------------------------------------------------------------- rollout
class _Counting:
    """Wraps a model and counts its prediction calls."""

    def __init__(self, inner) -> None:
        self.inner, self.calls = inner, 0

    def __getattr__(self, name):
        attr = getattr(self.inner, name)
        if name in ("predict", "predict_mean", "mean_jacobian"):
            def counted(*args, **kwargs):
                self.calls += 1
                return attr(*args, **kwargs)
            return counted
        return attr


@pytest.mark.parametrize("propagation", ["naive", "taylor"])
def test_rollout_batch_equals_single_env_steps(models, propagation) -> None:
    rng = np.random.default_rng(0)
    B, T = 5, 6
    starts = np.tile(np.array([1.5, 0, 0, 0, 0, 0, 0, 0, 20.0, 0, 0, 0.3]), (B, 1))
    starts[:, U] += rng.uniform(-0.2, 0.2, B)
    starts[:, Z] += rng.uniform(-2, 2, B)
    actions = rng.uniform(-1, 1, (B, T, 3))
    actions[:, :, 0] = rng.uniform(0.2, 0.8, (B, T))
    setpoints = np.stack([np.full(B, 22.0), np.full(B, 0.5)], axis=1)
    prepared = prepare_model(models["mogp"], propagation)
    counter = _Counting(prepared.model)
    prepared.model = counter
    res = rollout(prepared, starts, actions, propagation, task="depth_heading", setpoints=setpoints)
    assert counter.calls == T * (2 if propagation == "taylor" else 1)  # one batched prediction per step
    assert res.states.shape == (B, T + 1, 12) and res.variances.shape == (B, T, 6)
    env = gym.make(ENV_ID, model=models["mogp"], propagation=propagation, task="depth_heading")
    for b in range(B):
        env.reset(options={"state": starts[b], "depth_setpoint": 22.0, "heading_setpoint": 0.5})
        for t in range(T):
            obs, reward, terminated, _, info = env.step(actions[b, t])
            if res.termination_step[b] < t:
                break
            np.testing.assert_allclose(env.unwrapped.state, res.states[b, t + 1], rtol=1e-9, atol=1e-10)
            np.testing.assert_allclose(info["variance"], res.variances[b, t], rtol=1e-7, atol=1e-15)
            assert reward == pytest.approx(res.rewards[b, t], rel=1e-9, abs=1e-12)
            assert terminated == (res.termination_step[b] == t)
    if propagation == "naive":  # means only: same trajectory, no variance
        fast = rollout(prepared, starts, actions, task="depth_heading", setpoints=setpoints, variance=False)
        assert fast.variances is None
        np.testing.assert_allclose(fast.states, res.states, rtol=1e-12, atol=1e-12)


def test_uncertainty_penalty_and_max_std(models) -> None:
    def episode(**kw):
        env = gym.make(ENV_ID, model=models["mogp"], task="depth_heading", **kw)
        env.reset(seed=2)
        env.action_space.seed(1)
        return [env.step(env.action_space.sample()) for _ in range(4)]

    plain, penalised = episode(), episode(uncertainty_penalty=2.0)
    for (o1, r1, *_, i1), (o2, r2, *_, i2) in zip(plain, penalised):
        np.testing.assert_array_equal(o1, o2)
        assert i2["raw_reward"] == r1 and i1["uncertainty_penalty"] == 0.0
        assert r2 == pytest.approx(r1 - 2.0 * np.mean(i2["std_scaled"]))
        assert i2["uncertainty_penalty"] == pytest.approx(2.0 * np.mean(i2["std_scaled"])) and r2 < r1
    smallest = min(float(np.max(i["std_scaled"])) for *_, i in plain)
    strict = episode(max_std=0.5 * smallest)
    assert strict[0][2] is True and strict[0][4]["termination"] == "uncertain"
    loose = episode(max_std=100.0)
    assert not any(step[2] for step in loose)
    with pytest.raises(ValueError, match="max_std"):
        gym.make(ENV_ID, model=models["mogp"], max_std=-1.0)


def test_vector_env_matches_single_envs_and_autoresets(models) -> None:
    N = 3
    vec = gym.make_vec(ENV_ID, num_envs=N, model=models["mogp"], task="depth_heading", max_episode_steps=4)
    starts = np.tile(np.array([1.5, 0, 0, 0, 0, 0, 0, 0, 15.0, 0, 0, 0.0]), (N, 1))
    starts[:, Z] += np.arange(N)
    obs, info = vec.reset(seed=0, options={"state": starts, "depth_setpoint": 18.0, "heading_setpoint": 0.2})
    assert obs.shape == (N, 12) and info["covariance"].shape == (N, 6, 6) and info["_mean"].all()
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (4, N, 3))
    singles = [gym.make(ENV_ID, model=models["mogp"], task="depth_heading") for _ in range(N)]
    for i, env in enumerate(singles):
        env.reset(options={"state": starts[i], "depth_setpoint": 18.0, "heading_setpoint": 0.2})
    for t in range(4):
        obs, rew, term, trunc, info = vec.step(actions[t])
        for i, env in enumerate(singles):
            o, r, te, _, inf = env.step(actions[t, i])
            np.testing.assert_allclose(obs[i], o, rtol=1e-6)
            assert rew[i] == pytest.approx(r, rel=1e-9) and term[i] == te
            np.testing.assert_allclose(info["variance"][i], inf["variance"], rtol=1e-7, atol=1e-15)
    assert trunc.all()  # max_episode_steps = 4
    obs, rew, term, trunc, info = vec.step(actions[0])  # NEXT_STEP autoreset: back at the default start
    cruise = default_state(vec.unwrapped.batch.sim.params)  # u = 1.5436 m/s at 10 m
    np.testing.assert_allclose(obs, np.tile(cruise, (N, 1)), atol=1e-4)
    assert np.all(rew == 0) and not term.any() and np.all(info["time"] == 0)


def test_env_works_under_either_default_dtype(models) -> None:
    """The models do their maths in float64 whatever torch's default (SB3 policies run under
    float32), with the same results, and never change the default."""
    def episode():
        env = gym.make(ENV_ID, model=models["mogp"], propagation="mc", particles=4)
        env.reset(seed=0)
        return [env.step(np.array([0.5, 0.1, -0.1]))[4]["covariance"] for _ in range(3)]

    assert torch.get_default_dtype() == torch.float32  # tests/conftest.py
    reference = episode()
    assert torch.get_default_dtype() == torch.float32
    torch.set_default_dtype(torch.float64)
    try:
        got = episode()
    finally:
        torch.set_default_dtype(torch.float32)
    for a, b in zip(reference, got):
        np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------- bad input
def test_bad_models_fail_at_make(models, record, tmp_path) -> None:
    with pytest.raises(ModelFileError, match="not found"):
        gym.make(ENV_ID, model=str(tmp_path / "nothing"))
    with pytest.raises(ValueError, match="needs model="):
        gym.make(ENV_ID)
    bad = tmp_path / "schema"
    shutil.copytree(models["mogp"], bad)
    meta = json.loads((bad / "model.json").read_text())
    (bad / "model.json").write_text(json.dumps({**meta, "schema": "someone-else/model"}))
    with pytest.raises(ModelFileError, match="not a remus100-gym/model file"):
        gym.make(ENV_ID, model=str(bad))
    with pytest.raises(ValueError, match="3 output and 3 input lags, the env expects 2 and 2"):
        gym.make(ENV_ID, model=models["mogp"], lags=2)
    gym.make(ENV_ID, model=models["mogp"], lags=[3, 3])
    current = tmp_path / "current"
    shutil.copytree(models["mogp"], current)
    (current / "model.json").write_text(json.dumps(
        {**meta, "config": {**meta["config"], "narx": {**meta["config"]["narx"], "command_lags": "current"}}}))
    with pytest.raises(ValueError, match="command_lags='current'"):
        gym.make(ENV_ID, model=str(current))
    channels = tmp_path / "channels"
    shutil.copytree(models["mogp"], channels)
    (channels / "model.json").write_text(json.dumps({**meta, "outputs": ["u", "v", "w", "x", "y", "z"]}))
    with pytest.raises(ValueError, match="outputs"):
        gym.make(ENV_ID, model=str(channels))
    with pytest.raises(ValueError, match="no predictive variance"):
        gym.make(ENV_ID, model=models["rnn1"], propagation="mc")
    with pytest.raises(ValueError, match="propagation"):
        gym.make(ENV_ID, model=models["mogp"], propagation="exact")
    with pytest.raises(ValueError, match="no predictive variance"):
        gym.make(ENV_ID, model=models["gru"], propagation="taylor")  # recurrent: naive only
    untimed = MOGP(MOGPConfig(restarts=1, max_iter=2, max_iter_independent=2))
    X, Y = regressors(models["train"], NARXConfig(), models["mogp_obj"].scaler)
    untimed.fit((X, Y), scaler=models["mogp_obj"].scaler)
    with pytest.raises(ValueError, match="no sample time"):
        gym.make(ENV_ID, model=untimed)
    assert gym.make(ENV_ID, model=untimed, dt=1.5).unwrapped.dt == 1.5


# ----------------------------------------------------------------------------- pieces
def _engine_vs_blocks(m: MOGP, X: np.ndarray) -> None:
    """Predictions through the engine equal those of the general block code, for a few rows
    (products with the panels of L^-1) and for many (one triangular solve)."""
    assert len(X) >= exact_predictor.SOLVE_ROWS
    for rows in (X[:3], X):
        with_engine = (m.predict(rows), m.predict_mean(rows), m.mean_jacobian(rows))
        assert isinstance(m.inference.engine, ExactPredictor)
        with block_code(m):
            blocks = (m.predict(rows), m.predict_mean(rows), m.mean_jacobian(rows))
        for key, value in blocks[0].items():
            scale = float(value.abs().max())
            torch.testing.assert_close(with_engine[0][key], value, rtol=0, atol=1e-10 * max(scale, 1e-3))
        for a, b in zip(with_engine[1:], blocks[1:]):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-10 * max(float(b.abs().max()), 1.0))


def test_exact_engine_matches_block_code(models, record) -> None:
    m = models["mogp_obj"]
    X, _ = regressors(record, m.narx, m.scaler)
    X = X[::7]
    _engine_vs_blocks(m, X)
    # independent GPs, two latents and an independent term go through the same engine
    h = m.hyper
    for coupled, Q in ((False, 1), (True, 2)):
        cfg = MOGPConfig(Q=Q, coupled=coupled, independent_term=True)
        g = MOGP(cfg)
        g.scaler = m.scaler
        g._set_data(m.data.X_full.numpy(), m.data.Y.numpy())
        rng = np.random.default_rng(Q)
        g.hyper = Hyper(h.ell.repeat(Q, 1, 1) * torch.as_tensor(rng.uniform(0.8, 1.2, (Q, 6, 27))),
                        torch.as_tensor(rng.normal(size=(Q, 6))), h.noise, None, h.noise * 10,
                        h.ell[0] * 2.0)
        g._precompute()
        _engine_vs_blocks(g, X[:20])
    own = MOGP(MOGPConfig(narx=NARXConfig(layout="own"), restarts=1, max_iter=2, max_iter_independent=2))
    own.fit([models["train"]])
    own.predict(X[:3])
    assert own.inference.engine is None  # the "own" layout: block code only


def test_pose_kinematics_follow_the_simulator(record) -> None:
    """Integrating the kinematics over 1.5 s from the true velocities at both ends recovers the
    first-principles simulator's pose (linear interpolation of the velocities in between)."""
    s = record.states
    pose = s[:-1, POSE].copy()
    integrate_pose(pose, s[:-1, VELOCITIES], s[1:, VELOCITIES], 1.5)
    err = np.abs(pose - s[1:, POSE])  # (n, 6): position, then attitude
    held = s[:-1, POSE].copy()
    integrate_pose(held, s[:-1, VELOCITIES], s[:-1, VELOCITIES], 1.5)  # zero-order hold of the velocities
    err_held = np.abs(held - s[1:, POSE])
    # typical interval: millimetres and milliradians; the worst ones are where the roll rate jumps
    # within a sample (propeller torque at the start), which 1.5 s samples cannot resolve
    assert np.median(err[:, :3]) < 2e-3 and np.median(err[:, 3:]) < 5e-3
    assert np.median(err_held[:, :3]) > 3 * np.median(err[:, :3])  # linear beats holding
    assert err[:, :3].mean() < err_held[:, :3].mean() and err[:, 3:].mean() < err_held[:, 3:].mean()
    straight = np.zeros((1, 6))
    integrate_pose(straight, np.array([[1.0, 0, 0, 0, 0, 0.1]]), np.array([[1.0, 0, 0, 0, 0, 0.1]]), 2.0)
    assert straight[0, 5] == pytest.approx(0.2) and straight[0, 0] == pytest.approx(np.sin(0.2) / 0.1, rel=1e-8)


def test_batch_rejects_bad_actions(models) -> None:
    batch = SurrogateBatch(models["mogp"], 2)
    batch.reset(np.arange(2), np.random.default_rng(0))
    with pytest.raises(ValueError, match="shape"):
        batch.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        batch.step(np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="action_sequences"):
        rollout(models["mogp"], np.zeros(12), np.zeros((2, 3)))


def test_batch_blow_up_is_the_simulators(models) -> None:
    """A vehicle pitched to the Euler limit blows up (the simulator's numba test) and keeps its
    last state; the others step on."""
    batch = SurrogateBatch(models["mogp"], 2)
    start = np.tile(default_state(batch.sim.params), (2, 1))
    start[1, ix.THETA], start[1, ix.Q] = np.radians(84.9), 0.3
    batch.reset(np.arange(2), np.random.default_rng(0), {"state": start})
    out = batch.step(np.tile([0.5, 0.0, 0.0], (2, 1)))
    np.testing.assert_array_equal(out.failures["blown up"], [False, True])
    np.testing.assert_array_equal(batch.state[1], start[1])
    assert not np.array_equal(batch.state[0], start[0])
