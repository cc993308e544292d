"""Recurrent baselines (surrogates.rnn, surrogates.rnn_lm): Levenberg-Marquardt, Jacobians,
training, free run, persistence, divergence and input validation.

Tiny networks on a 150 s record (100 samples) or synthetic data; the whole file runs in well
under a minute on 2 cores.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")


from helpers import tiny_config  # noqa: E402

from remus_env.collect import collect  # noqa: E402
from remus_env.dataset import Dataset  # noqa: E402
from remus_env.experiments import paper_experiment  # noqa: E402
from surrogates import registry  # noqa: E402
from surrogates.metrics import evaluate  # noqa: E402
from surrogates.narx import regressors  # noqa: E402
from surrogates.persistence import ModelFileError  # noqa: E402
from surrogates.rnn import GRU, RNN1, RNN2, RNN1Config, RNN2Config  # noqa: E402
from surrogates.rnn_lm import LMConfig, autograd_jacobian, levenberg_marquardt  # noqa: E402
from surrogates.simulate import simulate  # noqa: E402

F64 = torch.float64
KINDS = ("rnn1", "rnn2", "gru")


def make_model(kind: str, config=None):
    """An untrained network of ``kind`` with a full configuration (through the registry's class)."""
    return registry.get(kind).cls(config)


def model_from_state(meta: dict, tensors: dict):
    return registry.get(meta["kind"]).cls.from_state(meta, tensors)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def record() -> Dataset:
    return collect(paper_experiment(4, record_seconds=150.0))  # 100 samples


@pytest.fixture(scope="module")
def trained(record) -> dict:
    """One small trained network of each kind (with validation block and two restarts)."""
    return {kind: make_model(kind, tiny_config(kind, restarts=2)).fit([record]) for kind in KINDS}


def central_jacobian(f, theta: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    cols = []
    for i in range(theta.numel()):
        e = torch.zeros_like(theta)
        e[i] = eps
        cols.append((f(theta + e) - f(theta - e)) / (2 * eps))
    return torch.stack(cols, 1)


# ----------------------------------------------------------------------------- LM
def toy_problem():
    """Extended Rosenbrock as least squares (minimum 0 at all ones; LM needs ~15 epochs)."""
    def residuals(th: torch.Tensor) -> torch.Tensor:
        return torch.stack([10.0 * (th[1:] - th[:-1] ** 2), 1.0 - th[:-1]]).reshape(-1)

    return residuals, torch.tensor([-1.2, 1.0, -1.2, 1.0, 0.5], dtype=F64)


def test_lm_decreases_loss_monotonically_on_smooth_toy_problems() -> None:
    x = torch.linspace(-2, 2, 60, dtype=F64)
    y = 1.5 * torch.exp(-0.7 * x) + 0.3 * torch.sin(2.0 * x)

    def curve(th: torch.Tensor) -> torch.Tensor:
        return th[0] * torch.exp(th[1] * x) + th[2] * torch.sin(th[3] * x) - y

    rosenbrock, th0 = toy_problem()
    for residuals, start, solution in ((curve, torch.tensor([1.0, 0.0, 0.1, 1.5], dtype=F64), [1.5, -0.7, 0.3, 2.0]),
                                       (rosenbrock, th0, [1.0] * 5)):
        seen = []
        res = levenberg_marquardt(residuals, start, LMConfig(epochs=100), callback=lambda e, loss, seen=seen: seen.append(e))
        h = np.array(res.history)
        assert np.all(np.diff(h) < 0), "accepted steps only: the training MSE must strictly fall"
        assert h[-1] < 1e-12 * h[0] and res.stop_reason in ("min_grad", "goal")
        assert seen == list(range(1, len(h)))
        np.testing.assert_allclose(res.theta.numpy(), solution, atol=1e-6)


def test_lm_early_stopping_returns_best_validation_epoch() -> None:
    residuals, th0 = toy_problem()
    scores = iter([5.0, 4.0, 3.0] + [3.5] * 50)  # improves at epochs 1 and 2, then never again
    thetas = []

    def validation(th: torch.Tensor) -> float:
        thetas.append(th.clone())
        return next(scores)

    res = levenberg_marquardt(residuals, th0, LMConfig(epochs=50, max_fail=6), validation_fn=validation)
    assert res.stop_reason == "max_fail" and res.best_epoch == 2 and res.epochs == 8
    assert torch.equal(res.theta, thetas[2]) and res.val_history[:3] == [5.0, 4.0, 3.0]


def test_lm_autograd_jacobian_matches_central_differences() -> None:
    x = torch.linspace(0, 1, 7, dtype=F64)
    f = lambda th: torch.tanh(th[0] * x + th[1]) * th[2] - x ** 2  # noqa: E731
    th = torch.tensor([0.7, -0.2, 1.3], dtype=F64)
    torch.testing.assert_close(autograd_jacobian(f)(th), central_jacobian(f, th), atol=1e-8, rtol=1e-7)


def test_rnn1_jacobian_matches_central_differences(record) -> None:
    m = RNN1(tiny_config("rnn1", hidden=(4, 3)))
    m._records([record])  # fits the scaler
    X, Y = (torch.as_tensor(a, dtype=F64) for a in regressors(record, m.narx, m.scaler))
    X, Y = X[:10], Y[:10]
    th = m.init_params(torch.Generator().manual_seed(1))
    J = m.jacobian_fn(X)(th)
    assert J.shape == (10 * 6, m.layout.size)
    torch.testing.assert_close(J, central_jacobian(lambda t: (m.forward(t, X) - Y).reshape(-1), th),
                               atol=1e-8, rtol=1e-6)


def test_rnn2_jacobian_through_time_matches_autograd_and_central_differences() -> None:
    m = RNN2(tiny_config("rnn2", hidden=5))
    gen = torch.Generator().manual_seed(2)
    th = m.init_params(gen) * 3.0  # away from the linear regime
    c = torch.rand((25, 3), generator=gen, dtype=F64) * 2 - 1
    v_last = torch.rand(6, generator=gen, dtype=F64) * 2 - 1
    Y, J = m.sequence_jacobian(th, c, v_last, 25)
    torch.testing.assert_close(Y, m.simulate_sequence(th, c, v_last, 25), atol=1e-14, rtol=0)
    torch.testing.assert_close(J, m.autograd_jacobian(th, c, v_last, 25), atol=1e-12, rtol=1e-10)
    fd = central_jacobian(lambda t: m.simulate_sequence(t, c, v_last, 25).reshape(-1), th)
    torch.testing.assert_close(J, fd, atol=1e-7, rtol=1e-6)


# ----------------------------------------------------------------------------- training
@pytest.mark.parametrize("kind", KINDS)
def test_each_network_overfits_a_tiny_record(record, kind) -> None:
    extra = {"gru": {"epochs": 150, "val_every": 150, "lr": 1e-2, "hidden": 32, "window": 16}}.get(
        kind, {"lm": LMConfig(epochs=40)})
    m = make_model(kind, tiny_config(kind, val_fraction=0.0, **extra)).fit([record])
    assert m.history[0] / m.history[-1] >= 100.0, f"{kind}: loss {m.history[0]:.3g} -> {m.history[-1]:.3g}"
    assert m.train_seconds > 0 and m.name == kind


@pytest.mark.parametrize("kind", KINDS)
def test_seeded_training_is_reproducible(record, kind) -> None:
    cfg = tiny_config(kind, **({"epochs": 10} if kind == "gru" else {"lm": LMConfig(epochs=5)}))
    a, b = (make_model(kind, cfg).fit([record]) for _ in range(2))
    c = make_model(kind, type(cfg)(**{**cfg.__dict__, "seed": 7})).fit([record])
    ta, tb, tc = a.state()[1], b.state()[1], c.state()[1]
    assert all(torch.equal(ta[k], tb[k]) for k in ta)
    assert not all(torch.equal(ta[k], tc[k]) for k in ta)


def test_restarts_keep_the_best_validation_score(trained) -> None:
    for kind, m in trained.items():
        runs = m.training["restarts"]
        assert len(runs) == 2 and [r["seed"] for r in runs] == [0, 1]
        assert m.training["selected"] == int(np.argmin([r["val_score"] for r in runs])), kind


def test_callback_sees_every_epoch_across_restarts(record) -> None:
    seen = []
    m = RNN2(tiny_config("rnn2", restarts=2, lm=LMConfig(epochs=4), val_fraction=0.0))
    m.fit([record], callback=lambda e, loss, seen=seen: seen.append(e))
    assert seen == list(range(1, len(seen) + 1)) and len(seen) <= m.total_epochs == 8


# ----------------------------------------------------------------------------- free run
def test_rnn1_free_run_agrees_with_one_step_at_the_start(trained, record) -> None:
    m = trained["rnn1"]
    L = m.init_window
    X, Y = regressors(record, m.narx, m.scaler)
    truth = m.scaler.scale_outputs(record.velocities)
    out = m.free_run(m.scaler.scale_inputs(record.commands), truth[:L])
    assert out.shape == truth.shape and np.array_equal(out[:L], truth[:L])
    assert np.array_equal(out[L], m.one_step(X[:1])[0]), "the first free-run step is the first one-step prediction"
    one = m.one_step(X)
    np.testing.assert_allclose(out[L], one[0], rtol=0, atol=1e-12)
    err_one = np.abs(one[:4] - Y[:4]).max()
    assert np.abs(out[L:L + 4] - one[:4]).max() < 5 * err_one + 1e-3
    run = simulate(m, record, "naive")
    np.testing.assert_array_equal(run.mean, out)
    assert not run.diverged and run.start == L and not run.has_variance


@pytest.mark.parametrize("kind", KINDS)
def test_free_run_is_evaluated_by_simulate(trained, record, kind) -> None:
    run = simulate(trained[kind], record, "naive")
    res = evaluate(run)
    assert not res["diverged"] and math.isfinite(res["metrics"]["rmse"])
    assert res["metrics"]["rmse"] < 0.5
    with pytest.raises(ValueError, match="naive"):
        simulate(trained[kind], record, "mc")


@pytest.mark.parametrize("kind", KINDS)
def test_divergence_is_reported_not_hidden(trained, record, kind, tmp_path) -> None:
    meta, tensors = trained[kind].state()
    out_w = {"rnn1": "W2", "rnn2": "Wo", "gru": "head.weight"}[kind]
    for bad in (1e8, math.nan):
        broken = {k: v.clone() for k, v in tensors.items()}
        broken[out_w] = broken[out_w] * bad if bad == bad else torch.full_like(broken[out_w], bad)
        if bad == bad:
            m = model_from_state(meta, broken)
        else:  # NaN weights are refused at load: poison a loaded model in memory instead
            m = model_from_state(meta, tensors)
            m._load_tensors(broken, "test")
        out = m.free_run(m.scaler.scale_inputs(record.commands),
                         m.scaler.scale_outputs(record.velocities)[:m.init_window])  # must not raise
        assert out.shape == (len(record), 6)
        run = simulate(m, record, "naive")
        res = evaluate(run)
        assert res["diverged"] is True and res["diverged_step"] == m.init_window
        assert np.isnan(run.mean[m.init_window:]).all() and res["metrics"]["rmse"] == math.inf


# ----------------------------------------------------------------------------- persistence
@pytest.mark.parametrize("kind", KINDS)
def test_save_load_round_trip_is_bitwise(trained, record, kind, tmp_path) -> None:
    m = trained[kind]
    m.save(tmp_path / kind)
    back = registry.load(tmp_path / kind)
    assert type(back) is type(m) and back.name == kind and back.config == m.config
    assert back.scaler == m.scaler and back.train_seconds == m.train_seconds
    a = simulate(m, record, "naive").mean
    b = simulate(back, record, "naive").mean
    assert np.array_equal(a, b)
    meta = json.loads((tmp_path / kind / "model.json").read_text())
    assert meta["kind"] == kind and meta["protocol_key"] == f"model.{kind}" and meta["init_window"] == 3


@pytest.mark.parametrize("kind", KINDS)
def test_loading_mismatched_shapes_raises_model_file_error(trained, kind, tmp_path) -> None:
    m = trained[kind]
    m.save(tmp_path / kind)
    path = tmp_path / kind / "model.json"
    meta = json.loads(path.read_text())
    meta["config"]["hidden"] = [5, 5] if kind == "rnn1" else 5
    path.write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="shape"):
        registry.load(tmp_path / kind)
    meta2, tensors = m.state()
    tensors.pop(next(iter(tensors)))
    with pytest.raises(ModelFileError, match="do not match"):
        model_from_state(meta2, tensors)


def test_loading_an_unknown_kind_raises_model_file_error(trained, tmp_path) -> None:
    trained["rnn1"].save(tmp_path / "m")
    path = tmp_path / "m" / "model.json"
    path.write_text(path.read_text().replace('"kind": "rnn1"', '"kind": "lstm"'))
    with pytest.raises(ModelFileError, match="unknown model kind 'lstm'"):
        registry.load(tmp_path / "m")


@pytest.mark.parametrize("kind", ("rnn2", "gru"))
def test_step_api_reproduces_free_run(trained, record, kind) -> None:
    """initial_hidden / step_hidden (what the surrogate env steps) = the training-time free run."""
    m = trained[kind]
    c = m.scaler.scale_inputs(record.commands)
    v = m.scaler.scale_outputs(record.velocities)
    L, off = m.init_window, m.narx.command_offsets()[0]
    ref = m.free_run(c, v[:L])
    h = m.initial_hidden(v[None, :L])
    prev, out = v[None, L - 1], []
    for k in range(L, len(record)):
        prev, h = m.step_hidden(h, c[None, k - off], prev)
        out.append(prev[0])
    tol = 1e-12 if kind == "rnn2" else 1e-5  # the GRU computes in float32
    np.testing.assert_allclose(np.array(out), ref[L:], rtol=0, atol=tol)
    run = simulate(m, record, "naive")  # the Propagator's recurrent path
    np.testing.assert_allclose(run.mean[L:], ref[L:], rtol=0, atol=tol)


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize("kind", KINDS)
def test_bad_training_data_raises_value_error(record, kind) -> None:
    m = make_model(kind, tiny_config(kind))
    states = record.states.copy()
    states[10, 2] = np.nan
    nan_ds = Dataset(record.t, record.commands, states, dict(record.meta))
    with pytest.raises(ValueError, match="NaN"):
        m.fit([nan_ds])
    with pytest.raises(ValueError, match="too few"):
        m.fit([record.subset(0, 5, "five")])  # passes check_dataset, no room for a validation block
    with pytest.raises(ValueError, match="too few"):
        m.fit([record.subset(0, 3, "three")])
    with pytest.raises(ValueError, match="no training data"):
        m.fit([])


def test_bad_configs_and_free_run_inputs(trained) -> None:
    with pytest.raises(ValueError, match="layout"):
        RNN1Config(narx=RNN1Config().narx.__class__(layout="own"))
    with pytest.raises(ValueError, match="val_fraction"):
        RNN2Config(val_fraction=0.7)
    with pytest.raises(ValueError, match="unknown model kind"):
        registry.make("lstm")
    with pytest.raises(RuntimeError, match="not trained"):
        GRU().free_run(np.zeros((10, 3)), np.zeros((3, 6)))
    m = trained["rnn2"]
    with pytest.raises(ValueError, match="initial velocities"):
        m.free_run(np.zeros((10, 3)), np.zeros((2, 6)))
