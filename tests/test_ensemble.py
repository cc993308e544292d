"""Deep ensembles of the networks (``rnn1_ensemble``, ``gru_ensemble``): the ensemble size is
checked, the predictive distribution is the members' mixture, the files round-trip bit for bit,
the surrogate env reports the variance, Monte Carlo draws one member per particle, and the
training entry point calibrates them as it does the GPs."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")
gym = pytest.importorskip("gymnasium")

import torch  # noqa: E402

import surrogates  # noqa: E402,F401  (registers Remus100Surrogate-v0)
from remus_app.cli import main  # noqa: E402
from remus_env.collect import collect  # noqa: E402
from remus_env.dataset import save_dataset, split_dataset  # noqa: E402
from remus_env.experiments import paper_experiment  # noqa: E402
from surrogates import registry  # noqa: E402
from surrogates.narx import regressors  # noqa: E402
from surrogates.networks.ensemble import GRUEnsembleConfig, mixture  # noqa: E402
from surrogates.propagation import Propagator  # noqa: E402
from surrogates.training import Calibrate, train  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")
ENSEMBLES = ("rnn1_ensemble", "gru_ensemble")
TINY = {"members": 3, "epochs": 6, "hidden": 8}


@pytest.fixture(scope="module")
def record():
    return collect(paper_experiment(4, record_seconds=300.0))  # 200 samples at 1.5 s


@pytest.fixture(scope="module")
def models(record):
    train_half = split_dataset(record)[0]
    return {kind: registry.make(kind, settings=TINY, seed=1).fit([train_half]) for kind in ENSEMBLES}


@pytest.mark.parametrize("kind", ENSEMBLES)
def test_an_ensemble_of_fewer_than_two_members_is_refused(kind: str) -> None:
    for members in (1, 0, 2.5, True):
        with pytest.raises(ValueError, match=r"members must be an integer >= 2 \(an ensemble of one has no spread\)"):
            registry.make(kind, settings={"members": members})
    assert registry.make(kind, settings={"members": 2}).members == 2
    assert registry.get(kind).has_variance and registry.get(kind).propagations == ("naive", "mc")


def test_the_predictive_distribution_is_the_members_mixture(models, record) -> None:
    m = models["rnn1_ensemble"]
    X, _ = regressors(record, m.narx, m.scaler)
    means, variances = (t.numpy() for t in m.predict_members(X[:20]))
    assert means.shape == variances.shape == (3, 20, 6) and (variances > 0).all()
    pred = m.predict(X[:20])
    np.testing.assert_allclose(pred["mean"].numpy(), means.mean(0), rtol=1e-12)
    # by hand: variance = mean of the variances + variance of the means (the mixture's, 1/K)
    var = variances.mean(0) + ((means - means.mean(0)) ** 2).mean(0)
    np.testing.assert_allclose(pred["var_y"].numpy(), var, rtol=1e-10)
    np.testing.assert_allclose(np.diagonal(pred["cov_y"].numpy(), axis1=1, axis2=2), var, rtol=1e-10)
    np.testing.assert_allclose(pred["var_f"].numpy(), means.var(0), rtol=1e-10)  # the epistemic part
    # two members by hand: N(0, 1) and N(2, 3) -> mean 1, variance 2 + 1
    mean, epistemic, total = mixture(torch.tensor([[[0.0]], [[2.0]]]), torch.tensor([[[1.0]], [[3.0]]]))
    assert (float(mean), float(epistemic), float(total)) == (1.0, 1.0, 3.0)
    # the GRU ensemble's step: the same moments
    g = models["gru_ensemble"]
    window = m.scaler.scale_outputs(record.outputs[:3])[None]
    h = g.initial_hidden(window)
    mu, s2, _ = g.step_members(h, m.scaler.scale_inputs(record.inputs[2:3]), window[:, -1])
    prop = Propagator(g, 1)
    prop.start(window[:, ::-1].copy(), np.zeros((1, 0, 3)))
    step = prop.step(m.scaler.scale_inputs(record.inputs[2:3]))
    np.testing.assert_allclose(step.mean, mu.mean(0), rtol=1e-12)
    np.testing.assert_allclose(np.diag(step.cov[0]), (s2.mean(0) + mu.var(0))[0], rtol=1e-10)


def test_the_stacked_gru_cell_is_torch_s_gru_per_member(models) -> None:
    g = models["gru_ensemble"]
    net, cfg = g.net, g.config
    assert isinstance(cfg, GRUEnsembleConfig)
    x, h = torch.randn(4, 9), torch.randn(4, cfg.hidden)
    means, _, h_new = net.cell(x.expand(3, -1, -1), h.expand(3, -1, -1))
    for k in range(3):
        ref = torch.nn.GRU(9, cfg.hidden)
        with torch.no_grad():
            for ours, theirs in (("weight_ih", "weight_ih_l0"), ("weight_hh", "weight_hh_l0"),
                                 ("bias_ih", "bias_ih_l0"), ("bias_hh", "bias_hh_l0")):
                getattr(ref, theirs).copy_(getattr(net, ours)[k])
            _, h_ref = ref(x[None], h[None])
        torch.testing.assert_close(h_new[k], h_ref[0], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(means[k], h_new[k] @ net.head_weight[k, :6].T + net.head_bias[k, :6])


@pytest.mark.parametrize("kind", ENSEMBLES)
def test_save_and_load_give_bit_equal_predictions(models, record, kind: str, tmp_path) -> None:
    from surrogates.simulate import simulate

    m = models[kind]
    m.save(tmp_path / kind)
    back = registry.load(tmp_path / kind)
    assert back.kind == kind and back.members == 3 and back.settings() == m.settings()
    for propagation in ("naive", "mc"):
        a = simulate(m, record, propagation, particles=6, seed=4)
        b = simulate(back, record, propagation, particles=6, seed=4)
        assert np.array_equal(a.mean, b.mean, equal_nan=True) and np.array_equal(a.cov, b.cov, equal_nan=True)
        assert not a.diverged and np.all(a.var[a.start:] > 0)


@pytest.mark.parametrize("kind", ENSEMBLES)
def test_the_surrogate_env_reports_the_ensemble_variance(models, kind: str, tmp_path) -> None:
    path = models[kind].save(tmp_path / kind)
    for propagation in ("naive", "mc"):
        env = gym.make("Remus100Surrogate-v0", model=str(path), propagation=propagation, particles=8)
        env.reset(seed=0)
        for _ in range(3):
            _, _, _, _, info = env.step(np.array([0.5, 0.05, -0.2], np.float32))
            assert np.all(info["variance"] > 0) and np.all(np.isfinite(info["covariance"]))
            np.testing.assert_allclose(info["variance"], np.diag(info["covariance"]))
        env.close()


@pytest.mark.parametrize("kind", ENSEMBLES)
def test_monte_carlo_draws_one_member_per_particle(models, record, kind: str) -> None:
    m = models[kind]
    P = 32
    prop = Propagator(m, 2, "mc", particles=P, generator=torch.Generator().manual_seed(0))
    window = np.repeat(m.scaler.scale_outputs(record.outputs[:prop.velocity_lags])[None, ::-1], 2, axis=0)
    old = np.repeat(m.scaler.scale_inputs(record.inputs[:prop.command_history])[None, ::-1], 2, axis=0)
    prop.start(window.copy(), old.copy())
    member = prop.member.copy()
    assert member.shape == (2, P) and set(np.unique(member)) == {0, 1, 2}  # every member is drawn
    assert not np.array_equal(member[0], member[1])  # each run draws its own
    command = np.repeat(m.scaler.scale_inputs(record.inputs[3:4]), 2, axis=0)
    for _ in range(4):
        prop.step(command)
    np.testing.assert_array_equal(prop.member, member)  # kept for the whole run (TS-infinity)
    v = prop.particle_windows[..., :6]
    for b in range(2):  # latent feedback: particles of one member follow one trajectory, members differ
        firsts = []
        for k in range(3):
            same = v[b, member[b] == k]
            np.testing.assert_allclose(same, np.broadcast_to(same[0], same.shape), rtol=0, atol=1e-12)
            firsts.append(same[0])
        assert not np.allclose(firsts[0], firsts[1]) and not np.allclose(firsts[1], firsts[2])
    restarted = member.copy()
    prop.start(window[:1].copy(), old[:1].copy(), rows=np.array([0]))
    assert np.array_equal(prop.member[1], restarted[1]) and not np.array_equal(prop.member[0], restarted[0])


@pytest.mark.parametrize("kind", ENSEMBLES)
def test_train_calibrates_an_ensemble_like_a_gp(record, kind: str, tmp_path) -> None:
    propagation = "mc" if kind == "rnn1_ensemble" else "naive"  # (the GRU's Monte Carlo: above)
    model = train(kind, [record], settings=TINY, calibrate=Calibrate(horizon=6, propagation=propagation))
    cal = model.calibration[propagation]
    assert cal.table.shape == (6, 6) and (cal.table > 0).all()
    assert model.provenance["calibration_horizon"] == 6
    back = registry.load(model.save(tmp_path / kind))
    np.testing.assert_array_equal(back.calibration[propagation].table, cal.table)


def test_remus_train_trains_an_ensemble(record, tmp_path) -> None:
    data = save_dataset(record, tmp_path / "data")
    out = tmp_path / "model"
    assert main(["train", "--model", "rnn1_ensemble", "--data", str(data), "--out", str(out), "--split", "1",
                 "--members", "2", "--epochs", "3", "--calibrate", "6", "--quiet"]) == 0
    model = registry.load(out)
    assert model.kind == "rnn1_ensemble" and model.members == 2 and "naive" in model.calibration
