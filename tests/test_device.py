"""``device=`` of the models, the free run, the surrogate env and the planners' backend
(:mod:`surrogates.device`), tested without a GPU.

- Every kind of the registry trained with ``device="cpu"`` equals the default bit for bit
  (predictions, naive free runs; Taylor and Monte Carlo for the MOGP). The explicit-CPU run
  happens under ``with torch.device("meta")``, which makes every tensor created without an
  explicit device a shape-only "meta" tensor: any such tensor meeting the model's CPU tensors
  raises, and any that reaches a number is not a number. So this also proves that the models
  create each tensor on their own device, which is what a CUDA run needs.
- The tensors are where they were asked to be (``cpu``; ``meta`` for the networks' weights and
  the kernel blocks, which need no numbers).
- :func:`~surrogates.device.resolve_device`: the one-line errors (CUDA availability
  monkeypatched, so the tests mean the same on a machine with a GPU).
- A model recorded as trained on ``cuda:0`` loads on the CPU; ``registry.load(device=...)``
  checks the device first (a :class:`~surrogates.device.DeviceError`, not a ``ModelFileError``).
- The surrogate env, ``rollout`` and :class:`remus_control.backends.SurrogateModel` with
  ``device="cpu"`` equal the default.
- ``remus train/evaluate --device cpu`` work and equal the default; ``--device cuda`` without a
  GPU is one line on stderr, exit status 2.

Tiny models (a 300 s record, a few optimiser iterations / epochs), about 20 s on 2 cores.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from helpers import tiny_config  # noqa: E402  (fast network configurations)

import surrogates  # noqa: E402,F401  (registers Remus100Surrogate-v0)
from remus_app.cli import main  # noqa: E402
from remus_control.backends import History, SurrogateModel  # noqa: E402
from remus_env.collect import collect  # noqa: E402
from remus_env.dataset import save_dataset, split_dataset  # noqa: E402
from remus_env.experiments import paper_experiment  # noqa: E402
from remus_env.params import resolve_params  # noqa: E402
from remus_env.simulator import CRUISE_RPM, default_state  # noqa: E402
from surrogates import registry  # noqa: E402
from surrogates.device import DeviceError, available_devices, resolve_device  # noqa: E402
from surrogates.inference import TrainingData  # noqa: E402
from surrogates.kernels import Hyper, components, cross_blocks  # noqa: E402
from surrogates.narx import regressors  # noqa: E402
from surrogates.rnn_lm import LMConfig  # noqa: E402
from surrogates.rollout import rollout  # noqa: E402
from surrogates.simulate import simulate  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

GP = {"restarts": 1, "max_iter": 3, "max_iter_independent": 5}
SPARSE = {**GP, "num_inducing": 20}
#: tiny budgets per kind: registry settings for the GPs, configurations for the networks
SETTINGS: dict[str, dict[str, Any]] = {
    "mogp": GP, "independent_gp": GP, "mogp_pitc": SPARSE, "mogp_fitc": SPARSE,
    "greybox": {**SPARSE, "inference": "exact", "identify": False}, "gpytorch_lmc": {"max_iter": 3},
    "rnn1_ensemble": {"members": 2, "epochs": 3, "hidden": 8}, "gru_ensemble": {"members": 2, "epochs": 3, "hidden": 8},
    "mogp_svgp": {"num_inducing": 16, "epochs": 3}}
NETWORKS = {"rnn1": {"lm": LMConfig(epochs=5)}, "rnn2": {"lm": LMConfig(epochs=3)}, "gru": {"epochs": 3}}
NO_CUDA = "--device cuda: no CUDA device is available (torch.cuda.is_available() is False)"


def make(kind: str, **device: Any) -> Any:
    """An untrained tiny model of ``kind`` (``device=`` passed on only when given)."""
    if kind in NETWORKS:
        return registry.get(kind).cls(tiny_config(kind, **NETWORKS[kind]), **device)
    return registry.make(kind, settings=SETTINGS[kind], **device)


@pytest.fixture(scope="module")
def record():
    return collect(paper_experiment(4, record_seconds=300.0))  # 200 samples at 1.5 s


@pytest.fixture(scope="module")
def train(record):
    return split_dataset(record)[0]


@pytest.fixture
def no_cuda(monkeypatch: pytest.MonkeyPatch) -> None:
    """This machine has no CUDA device (also on one that has)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def _all_tensors(model: Any) -> list[torch.Tensor]:
    """The model's saved tensors and, for the GPs, its training set and cached factors."""
    out = list(model.state()[1].values())
    gp = model.residual if model.kind == "greybox" else model  # the grey-box holds its GP as .residual
    if model.kind == "gpytorch_lmc":  # GPyTorch's modules (saved as the state) and the cached factor
        return [t for t in out + [model._blocks.L, model._blocks.alpha] if isinstance(t, torch.Tensor)]
    if model.kind == "mogp_svgp":  # keeps no training set: its hyperparameters and prediction factors
        out += [*model.hyper.__dict__.values(), *model.factors]
    elif kind_family(model) == "gp":
        out += [gp.data.X_full, gp.data.X, gp.data.Y, *gp.hyper.__dict__.values()]
        factors = gp.inference.factors
        out += [v for v in factors.__dict__.values() if isinstance(v, torch.Tensor)]
    return [t for t in out if isinstance(t, torch.Tensor)]


def kind_family(model: Any) -> str:
    return registry.kind_of(model).family


# ----------------------------------------------------------------------------- resolve_device
def test_resolve_device_and_its_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_device("cpu") == resolve_device(torch.device("cpu")) == resolve_device(None) == torch.device("cpu")
    assert resolve_device("meta").type == "meta"
    with pytest.raises(DeviceError, match="not a torch device"):
        resolve_device("gpu0", "--device")
    with pytest.raises(DeviceError, match="must be a string"):
        resolve_device(3)  # type: ignore[arg-type]
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    for spec in ("cuda", "cuda:0", torch.device("cuda", 1)):
        with pytest.raises(DeviceError) as e:
            resolve_device(spec, "--device")
        assert str(e.value) == NO_CUDA.replace("--device cuda", f"--device {spec}")
    assert available_devices() == ["cpu"]
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    with pytest.raises(DeviceError, match=r"has 1 CUDA device\(s\), cuda:0 to cuda:0"):
        resolve_device("cuda:2")
    assert resolve_device("cuda:0") == torch.device("cuda", 0)  # a device object; nothing allocated
    assert available_devices() == ["cpu", "cuda"]


# ----------------------------------------------------------------------------- every kind
#: GPyTorch's per-call overhead makes the anchor's four free runs here about a minute and a half
@pytest.mark.parametrize("kind", [pytest.param(k, marks=pytest.mark.slow) if k == "gpytorch_lmc" else k
                                  for k in registry.KINDS])
def test_every_kind_on_explicit_cpu_equals_the_default(kind: str, record, train) -> None:
    default = make(kind).fit([train])
    with torch.device("meta"):  # no tensor may fall back to the ambient default device
        explicit = make(kind, device="cpu").fit([train])
        runs = {p: simulate(explicit, record, p, particles=8, seed=3)
                for p in registry.get(kind).propagations}
        X, _ = regressors(record, explicit.narx, explicit.scaler) if kind_family(explicit) == "gp" else (None, None)
        pred = explicit.predict(X[:40]) if X is not None else None
    assert explicit.device == default.device == torch.device("cpu")
    assert (explicit.residual if kind == "greybox" else explicit).trained_device == "cpu"
    for name, t in default.state()[1].items():  # the same trained numbers, bit for bit
        assert torch.equal(t, explicit.state()[1][name]), name
    for propagation, run in runs.items():
        ref = simulate(default, record, propagation, particles=8, seed=3)
        assert np.array_equal(run.mean, ref.mean, equal_nan=True), propagation
        assert np.array_equal(run.var, ref.var, equal_nan=True), propagation
        assert not run.diverged, propagation
    if pred is not None:
        ref_pred = default.predict(X[:40])
        for key in ("mean", "cov_y", "cov_f"):
            assert torch.equal(pred[key], ref_pred[key]), key
            assert pred[key].device.type == "cpu"
    tensors = _all_tensors(explicit)
    assert tensors and all(t.device.type == "cpu" for t in tensors)
    gp_dtypes = {t.dtype for t in tensors}
    if kind_family(explicit) == "gp" or kind in ("rnn1", "rnn2", "rnn1_ensemble"):
        assert gp_dtypes == {torch.float64}  # the dtype policy of surrogates.device
    else:
        assert gp_dtypes == {torch.float32}


@pytest.mark.parametrize("layout,coupled", [("own", True), ("all", False)])
def test_the_other_gp_code_paths_on_explicit_cpu_equal_the_default(layout: str, coupled: bool, record, train) -> None:
    """The general block code ("own" layout), the uncoupled engine, the independent term, the
    mean Jacobian and the closed-form leave-one-out, under the ambient meta device."""
    from surrogates.mogp import MOGP, MOGPConfig
    from surrogates.narx import NARXConfig

    config = MOGPConfig(narx=NARXConfig(layout=layout), coupled=coupled, independent_term=True, max_iter=3,
                        max_iter_independent=5)
    default = MOGP(config).fit([train])
    X, _ = regressors(record, default.narx, default.scaler)
    with torch.device("meta"):
        explicit = MOGP(config, device="cpu").fit([train])
        got = (explicit.predict(X[:30])["cov_y"], explicit.mean_jacobian(X[:30]), explicit.press_loo())
    want = (default.predict(X[:30])["cov_y"], default.mean_jacobian(X[:30]), default.press_loo())
    assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1]) and np.array_equal(got[2], want[2])
    assert got[1].abs().sum() > 0 and (got[2] > 0).all()


@pytest.mark.parametrize("kind", ["mogp", "mogp_pitc", "greybox"])
def test_a_gp_moved_back_to_the_cpu_rebuilds_the_same_factors(kind: str, record, train) -> None:
    """``to`` copies the training set, hyperparameters and inducing inputs and refactorises: a
    model marked as being elsewhere and moved to the CPU predicts exactly as before."""
    model = make(kind).fit([train])
    X, _ = regressors(record, model.narx, model.scaler)
    before = model.predict(X[:25])
    gp = model.residual if kind == "greybox" else model
    old_factors = gp.inference.factors
    gp.device = torch.device("meta")  # pretend it lives elsewhere: the move rebuilds everything
    with torch.device("meta"):
        assert model.to("cpu") is model
        after = model.predict(X[:25])
    assert gp.inference.factors is not old_factors and model.device == torch.device("cpu")
    for key in ("mean", "cov_y"):
        assert torch.equal(before[key], after[key]), key


def test_tensors_follow_to_the_meta_device(train) -> None:
    """Shapes-only devices show where tensors go without computing: the networks' weights move
    with ``to``; the GP's training set and kernel blocks are built on the data's device."""
    for kind in NETWORKS:
        model = make(kind).fit([train])
        weights = dict(model.state()[1])
        assert model.to("meta") is model and model.device.type == "meta"
        moved = model.state()[1]
        assert all(t.device.type == "meta" and t.shape == weights[k].shape and t.dtype == weights[k].dtype
                   for k, t in moved.items())
    gp = make("mogp").fit([train])
    assert gp.data is not None and gp.hyper is not None
    data = TrainingData.from_arrays(gp.narx, gp.data.X_full.numpy(), gp.data.Y.numpy(), device="meta")
    assert {t.device.type for t in (data.X_full, data.X, data.Y, data.y, data.cols)} == {"meta"}
    h = Hyper(*(None if t is None else t.to("meta") for t in gp.hyper.__dict__.values()))
    K = cross_blocks(data.X, data.X, components(h))
    assert K.device.type == "meta" and K.shape == (data.D, data.D, data.N, data.N) and K.dtype == torch.float64
    assert data.inputs(gp.data.X_full[:5].numpy()).device.type == "meta"


# ----------------------------------------------------------------------------- save / load
def test_a_model_trained_elsewhere_loads_on_the_cpu(train, record, tmp_path: Path, no_cuda: None) -> None:
    model = make("mogp").fit([train])
    model.save(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    assert meta["training"]["device"] == "cpu"
    meta["training"]["device"] = "cuda:0"  # as a GPU machine saves it (the tensors are saved from the host)
    (tmp_path / "m" / "model.json").write_text(json.dumps(meta))
    loaded = registry.load(tmp_path / "m")
    assert loaded.device == torch.device("cpu") and loaded.trained_device == "cuda:0"
    X, _ = regressors(record, model.narx, model.scaler)
    assert torch.equal(loaded.predict(X[:20])["cov_y"], model.predict(X[:20])["cov_y"])
    with pytest.raises(DeviceError, match="no CUDA device"):  # checked before the files are read
        registry.load(tmp_path / "nowhere", device="cuda")
    with pytest.raises(DeviceError, match="no CUDA device"):
        model.to("cuda")
    assert model.device == torch.device("cpu")  # a refused move leaves the model where it was


# ----------------------------------------------------------------------------- env, rollout, backend
def test_env_rollout_and_backend_on_explicit_cpu_equal_the_default(train, tmp_path: Path) -> None:
    model = make("mogp").fit([train])
    model.save(tmp_path / "m")
    d = str(tmp_path / "m")

    def episode(**kw: Any) -> np.ndarray:
        env = gym.make("Remus100Surrogate-v0", model=d, propagation="mc", particles=4, **kw)
        obs, info = env.reset(seed=1)
        out = [obs]
        for a in np.linspace(-0.5, 0.5, 6):
            obs, *_ = env.step(np.array([0.2, a, -a], dtype=np.float32))
            out.append(obs)
        assert env.unwrapped.model.device == torch.device("cpu")
        env.close()
        return np.array(out)

    with torch.device("meta"):
        explicit = episode(device="cpu")
    assert np.array_equal(explicit, episode())
    start = default_state(resolve_params(None))
    actions = np.random.default_rng(0).uniform(-0.5, 0.5, (16, 5, 3))
    with torch.device("meta"):
        res = rollout(model, start, actions, "mc", particles=4, seed=2, device="cpu")
    ref = rollout(model, start, actions, "mc", particles=4, seed=2)
    assert np.array_equal(res.states, ref.states) and np.array_equal(res.covariances, ref.covariances)
    history = History()
    history.start(start, np.array([CRUISE_RPM, 0.0, 0.0]))
    with torch.device("meta"):
        got = SurrogateModel(d, "naive", variance=True, device="cpu").predict(history, actions)
    want = SurrogateModel(d, "naive", variance=True).predict(history, actions)
    assert got.std_scaled is not None and want.std_scaled is not None
    assert np.array_equal(got.states, want.states) and np.array_equal(got.std_scaled, want.std_scaled)


def test_env_and_backend_refuse_cuda_without_one(train, tmp_path: Path, no_cuda: None) -> None:
    make("rnn1").fit([train]).save(tmp_path / "r")
    with pytest.raises(DeviceError, match="no CUDA device"):
        gym.make("Remus100Surrogate-v0", model=str(tmp_path / "r"), device="cuda")
    with pytest.raises(DeviceError, match="no CUDA device"):
        SurrogateModel(str(tmp_path / "r"), device="cuda")


# ----------------------------------------------------------------------------- the command line
def test_cli_device(record, tmp_path: Path, capsys: pytest.CaptureFixture[str], no_cuda: None) -> None:
    data = save_dataset(record, tmp_path / "data")
    common = ["train", "--model", "rnn1", "--data", str(data), "--epochs", "2", "--restarts", "1", "--quiet"]
    assert main(common + ["--out", str(tmp_path / "a"), "--device", "cpu"]) == 0
    assert main(common + ["--out", str(tmp_path / "b")]) == 0
    for name in ("a", "b"):
        assert main(["evaluate", "--model", str(tmp_path / name), "--data", str(data), "--out",
                     str(tmp_path / f"ev_{name}")] + (["--device", "cpu"] if name == "a" else [])) == 0
    a, b = (json.loads((tmp_path / f"ev_{n}" / "metrics.json").read_text()) for n in ("a", "b"))
    assert a["metrics"] == b["metrics"] and a["metrics"]["rmse"] > 0
    capsys.readouterr()
    for argv in (common + ["--out", str(tmp_path / "c"), "--device", "cuda"],
                 ["evaluate", "--model", str(tmp_path / "a"), "--data", str(data), "--out", str(tmp_path / "d"),
                  "--device", "cuda"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err == f"remus {argv[0]}: {NO_CUDA}\n"
        assert not (tmp_path / "c").exists() and not (tmp_path / "d").exists()  # refused before any work
    assert main(common + ["--out", str(tmp_path / "c"), "--device", "tpu"]) == 2
    assert "--device tpu" in capsys.readouterr().err
    shutil.rmtree(tmp_path / "data")
