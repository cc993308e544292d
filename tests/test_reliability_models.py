"""Reliability of the learned models: no hangs, no silently wrong runs, loaders that
raise only ``ModelFileError``, model content checked where it enters, interrupted overwrites
recovered, clear errors for bad start histories.

Everything runs on tiny models fitted to synthetic records (no simulator, no numba), so the
whole file takes a few seconds. Each test says in its docstring which failure it guards.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import shutil
import threading
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import pytest

torch = pytest.importorskip("torch")

import surrogates  # noqa: E402,F401  (registers Remus100Surrogate-v0)
from remus_env import files  # noqa: E402
from remus_env.dataset import Dataset  # noqa: E402
from surrogates import registry  # noqa: E402
from surrogates.linalg import CholeskyError, NonFiniteMatrixError, robust_cholesky  # noqa: E402
from surrogates.mogp import MOGP, MOGPConfig  # noqa: E402
from surrogates.narx import NARXConfig, Scaler, training_data  # noqa: E402
from surrogates.persistence import ModelFileError, tensors_sha256  # noqa: E402
from surrogates.propagation import Propagator  # noqa: E402
from surrogates.rnn import RNN1, RNN1Config  # noqa: E402
from surrogates.rnn_lm import LMConfig  # noqa: E402
from surrogates.rollout import rollout  # noqa: E402
from surrogates.simulate import simulate  # noqa: E402
from surrogates.surrogate_vehicles import prepare_model  # noqa: E402

ENV_ID = "Remus100Surrogate-v0"
GP = {"restarts": 1, "max_iter": 2, "max_iter_independent": 3}


def record(name: str, n: int = 50, dt: float = 1.5, seed: int = 0) -> Dataset:
    """A smooth synthetic record (velocities driven by the commands), no simulator needed."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    commands = np.stack([1500 + 300 * np.sin(0.05 * t + seed), 0.1 * np.sin(0.03 * t), 0.05 * np.cos(0.04 * t)], 1)
    states = np.zeros((n, 12))
    v = np.zeros(6)
    for k in range(n):
        v = 0.8 * v + 0.2 * np.array([commands[k, 0] / 1000, commands[k, 1], commands[k, 2], 0.1 * commands[k, 1],
                                      0.1 * commands[k, 2], 0.2 * commands[k, 1]]) + 0.001 * rng.normal(size=6)
        states[k, :6] = v
    states[:, 8] = 10.0
    return Dataset(t, commands, states, {"name": name, "sample_time": dt})


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def train() -> Dataset:
    return record("train")


@pytest.fixture(scope="module")
def mogp(train) -> MOGP:
    return MOGP(MOGPConfig(**GP)).fit([train])


@pytest.fixture(scope="module")
def rnn1(train) -> RNN1:
    return RNN1(RNN1Config(hidden=(4, 4), lm=LMConfig(epochs=0), restarts=1)).fit([train])  # its start: enough here


@pytest.fixture()
def saved(mogp, tmp_path) -> Path:
    """A fresh copy of the saved MOGP per test."""
    return Path(mogp.save(tmp_path / "mogp"))


def rewrite(directory: Path, tensors: "dict[str, Any] | None" = None,
            meta: "Callable[[dict], Any] | None" = None) -> None:
    """Replace a model directory's tensors (with a *valid* checksum) and/or edit its model.json."""
    doc = json.loads((directory / "model.json").read_text())
    if tensors is not None:
        torch.save(tensors, directory / "tensors.pt")
        doc["tensors"] = {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in tensors.items()}
        try:
            doc["tensors_sha256"] = tensors_sha256(tensors)
        except TypeError:  # a dtype numpy lacks (bfloat16): the loader refuses it before the checksum
            doc["tensors_sha256"] = "0" * 64
    if meta is not None:
        doc = meta(doc) or doc
    (directory / "model.json").write_text(json.dumps(doc))


def loaded_tensors(directory: Path) -> dict:
    return torch.load(directory / "tensors.pt", weights_only=True)


# ----------------------------------------------------------------------------- 1. hangs
def _finishes(call: Callable[[], Any], seconds: float = 5.0) -> Any:
    """``call()``'s result or exception, failing the test (not hanging it) when it does not return."""
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["value"] = call()
        except BaseException as e:  # handed to the test
            box["error"] = e

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"did not return within {seconds} s (an unbounded retry loop?)"
    if "error" in box:
        raise box["error"]
    return box["value"]


def test_robust_cholesky_terminates_on_degenerate_matrices() -> None:
    """Guards the hang: the jitter scaled by a NaN/inf/0 mean diagonal never reached the exit test
    (``robust_cholesky(torch.zeros(3, 3))`` never returned). Run with a deadline, so that a
    regression fails instead of hanging the suite."""
    t0 = time.perf_counter()
    with pytest.raises(CholeskyError, match="vanishing diagonal"):  # the one-line case
        _finishes(lambda: robust_cholesky(torch.zeros(3, 3, dtype=torch.float64)))
    assert time.perf_counter() - t0 < 1.0
    L, jitter = _finishes(lambda: robust_cholesky(torch.eye(3, dtype=torch.float64)))
    assert bool(torch.isfinite(L).all()) and jitter > 0
    for value in (math.nan, math.inf, -math.inf):
        K = torch.eye(3, dtype=torch.float64)
        K[0, 0] = value
        t0 = time.perf_counter()
        with pytest.raises(NonFiniteMatrixError, match="NaN or inf") as err:
            _finishes(lambda K=K: robust_cholesky(K, name="K_test"))
        assert time.perf_counter() - t0 < 1.0
        assert isinstance(err.value, CholeskyError) and isinstance(err.value, ValueError)
        assert "K_test" in str(err.value)
    with pytest.raises(CholeskyError, match="not positive definite even with jitter") as err:
        _finishes(lambda: robust_cholesky(-torch.eye(3, dtype=torch.float64)))
    assert not isinstance(err.value, NonFiniteMatrixError)


@pytest.mark.parametrize("name,value", [("noise", math.nan), ("noise", math.inf), ("noise", 0.0), ("noise", -1e-3),
                                        ("ell", math.nan), ("ell", 0.0), ("S", math.inf), ("S", 0.0)])
def test_bad_hyperparameters_are_refused_at_load(saved, name, value) -> None:
    """Guards the hang (and NaN predictions): MOGP.from_state now validates the hyperparameters and
    names the tensor; before, registry.load looped for ever in robust_cholesky."""
    tensors = loaded_tensors(saved)
    tensors[name] = torch.full_like(tensors[name], value)
    rewrite(saved, tensors)
    with pytest.raises(ModelFileError, match=rf"tensor '{name}'") as err:
        registry.load(saved)
    assert str(saved) in str(err.value)


def test_gym_make_refuses_nan_noise_without_hanging(saved) -> None:
    """Guards the hang of gym.make("Remus100Surrogate-v0") on a model with NaN noise."""
    tensors = loaded_tensors(saved)
    tensors["noise"][2] = math.nan
    rewrite(saved, tensors)
    with pytest.raises(ModelFileError, match="tensor 'noise' holds NaN or inf"):
        gym.make(ENV_ID, model=str(saved))


# ----------------------------------------------------------------------------- 2. silently wrong
def test_training_refuses_records_of_different_sample_times(train) -> None:
    """Guards training on mixed sample times (the first record's was kept): every kind's fit and
    training_data raise a ValueError naming both records and both sample times."""
    other = record("coarse", dt=3.0, seed=1)
    pattern = r"'train' \(sample time 1.5 s\) and 'coarse' \(sample time 3 s\)"
    with pytest.raises(ValueError, match=pattern):
        training_data([train, other], NARXConfig())
    with pytest.raises(ValueError, match=pattern):
        MOGP(MOGPConfig(**GP)).fit([train, other])
    with pytest.raises(ValueError, match=pattern):
        RNN1(RNN1Config(hidden=(4, 4), lm=LMConfig(epochs=1), restarts=1)).fit([train, other])
    with pytest.raises(ValueError, match=pattern):
        registry.make("gru", settings={"epochs": 1}).fit([train, other])


def test_simulate_refuses_a_record_of_another_sample_time(mogp, rnn1) -> None:
    """Guards `remus evaluate` free-running a 1.5 s model on a 3.0 s record without a word; the
    env's dt check is the same function (same message)."""
    coarse = record("coarse", dt=3.0, seed=2)
    for model in (mogp, rnn1):
        with pytest.raises(ValueError, match=r"trained at a sample time of 1.5 s, but the sample time of record "
                                             r"'coarse' is 3 s"):
            simulate(model, coarse, "naive")
    with pytest.raises(ValueError, match=r"trained at a sample time of 1.5 s, but the given dt is 3 s"):
        prepare_model(mogp, dt=3.0)
    assert simulate(mogp, record("same", seed=3), "naive").mean.shape == (50, 6)


def test_short_or_ragged_record_is_a_value_error(mogp, rnn1) -> None:
    """Guards IndexError from simulate on a record too short for the lags or whose arrays have
    different lengths (len() counts the times)."""
    full = record("full", seed=4)
    short = Dataset(full.t[:4], full.commands[:4], full.states[:4], dict(full.meta, name="short"))
    ragged = Dataset(full.t, full.commands[:3], full.states[:3], dict(full.meta, name="ragged"))
    for model in (mogp, rnn1):
        with pytest.raises(ValueError, match="'short': 4 samples are too few for 3 lags"):
            simulate(model, short)
        with pytest.raises(ValueError, match="'ragged'.*same number of rows"):
            simulate(model, ragged)


def test_unavailable_propagation_lists_what_the_kind_has(rnn1) -> None:
    """Guards unclear errors for a propagation the kind lacks: the message lists its propagations."""
    with pytest.raises(ValueError, match="rnn1 has no predictive variance: propagation 'mc' is not available; "
                                         "rnn1 has only 'naive'"):
        simulate(rnn1, record("r", seed=5), "mc")
    with pytest.raises(ValueError, match="has only 'naive'"):
        Propagator(rnn1, 1, "taylor")
    with pytest.raises(ValueError, match="mogp_pitc has no analytic mean Jacobian.*has only 'naive', 'mc'"):
        registry.get("mogp_pitc").check_propagation("taylor")
    assert registry.get("mogp").propagations == ("naive", "mc", "taylor")


# ----------------------------------------------------------------------------- 3. loaders leak
META_EDITS: dict[str, Callable[[dict], Any]] = {
    "schema_version true": lambda d: d.update(schema_version=True),
    "schema_version string": lambda d: d.update(schema_version="1"),
    "kind list": lambda d: d.update(kind=["mogp"]),
    "config list": lambda d: d.update(config=[1, 2]),
    "scaler list": lambda d: d.update(scaler=[0.0, 1.0]),
    "training list": lambda d: d.update(training=[]),
    "outputs number": lambda d: d.update(outputs=6),
    "tensors list": lambda d: d.update(tensors=["X"]),
    "train_seconds text": lambda d: d["training"].update(train_seconds="long"),
    "train_seconds huge": lambda d: d["training"].update(train_seconds=10 ** 400),
    "sample_time negative": lambda d: d["training"].update(sample_time=-1.5),
    "datasets number": lambda d: d["training"].update(datasets=3),
    "narx not a dict": lambda d: d["config"].update(narx=3),
    "lags 0": lambda d: d["config"]["narx"].update(output_lags=0),
    "lags negative": lambda d: d["config"]["narx"].update(input_lags=-2),
    "lags huge": lambda d: d["config"]["narx"].update(output_lags=10 ** 30),
    "lags float": lambda d: d["config"]["narx"].update(output_lags=3.0),
    "lags bool": lambda d: d["config"]["narx"].update(input_lags=True),
    "unknown layout": lambda d: d["config"]["narx"].update(layout="diagonal"),
    "unknown target": lambda d: d["config"]["narx"].update(target=["absolute"]),
    "Q bool": lambda d: d["config"].update(Q=True),
    "coupled text": lambda d: d["config"].update(coupled="yes"),
    "unknown config key": lambda d: d["config"].update(colour="blue"),
    "kind not the config's": lambda d: d["config"].update(coupled=False),
    "no scaler": lambda d: d.update(scaler=None),
    "zero-width scaler": lambda d: d["scaler"].update(hi=list(d["scaler"]["lo"])),
    "short scaler": lambda d: d["scaler"].update(lo=[0.0] * 8),
    "scaler text": lambda d: d["scaler"].update(lo=["0"] * 9),
    "scaler variables": lambda d: d["scaler"].update(variables=["x"] * 9),
}

RAW_JSON: dict[str, str] = {
    "deep nesting": "[" * 100_000 + "]" * 100_000,
    "huge integer": '{"schema": "remus100-gym/model", "schema_version": 1' + ', "x": ' + "9" * 5000 + "}",
    "huge float": '{"schema": "remus100-gym/model", "schema_version": 1e999}',
    "NaN": '{"schema": "remus100-gym/model", "schema_version": NaN}',
    "not an object": "[1, 2, 3]",
    "not UTF-8": "\udcff",
}


@pytest.mark.parametrize("case", sorted(META_EDITS))
def test_bad_model_json_fields_raise_only_model_file_error(saved, case) -> None:
    """Guards TypeError/AttributeError/OverflowError/IndexError leaking out of registry.load, and
    wrong types passing (schema_version true is not 1); the message names the directory."""
    rewrite(saved, meta=META_EDITS[case])
    with pytest.raises(ModelFileError) as err:
        registry.load(saved)
    assert str(saved) in str(err.value)


@pytest.mark.parametrize("case", sorted(RAW_JSON))
def test_unparsable_model_json_raises_only_model_file_error(saved, case) -> None:
    """Guards RecursionError, ValueError of huge integers, NaN and non-dict JSON leaking or passing."""
    text = RAW_JSON[case]
    (saved / "model.json").write_bytes(text.encode("utf-8", "surrogateescape"))
    with pytest.raises(ModelFileError):
        registry.load(saved)


def test_directories_in_place_of_files_raise_model_file_error(saved) -> None:
    """Guards IsADirectoryError leaking when model.json or tensors.pt is a folder."""
    for name in ("model.json", "tensors.pt"):
        moved = saved / f"{name}.bak"
        (saved / name).rename(moved)
        (saved / name).mkdir()
        with pytest.raises(ModelFileError, match=f"{name} is not a file"):
            registry.load(saved)
        (saved / name).rmdir()
        moved.rename(saved / name)
    registry.load(saved)


@pytest.mark.parametrize("case", ["int keys", "not tensors", "bfloat16", "extra tensor", "X shape", "S shape",
                                  "Z in exact"])
def test_bad_tensor_files_raise_only_model_file_error(saved, case) -> None:
    """Guards TypeError from the checksum of odd tensor files and wrongly shaped tensors (other than
    the widths) loading and failing later."""
    tensors = loaded_tensors(saved)
    if case == "int keys":
        torch.save({1: torch.zeros(2)}, saved / "tensors.pt")
    elif case == "not tensors":
        torch.save({"X": [1.0, 2.0]}, saved / "tensors.pt")
    else:
        if case == "bfloat16":
            tensors["S"] = tensors["S"].to(torch.bfloat16)
        elif case == "extra tensor":
            tensors["W9"] = torch.zeros(3, dtype=torch.float64)
        elif case == "X shape":
            tensors["X"] = tensors["X"][:, :-1].contiguous()
        elif case == "S shape":
            tensors["S"] = tensors["S"][:, :5].contiguous()
        else:
            tensors["Z"] = torch.zeros(1, 4, 27, dtype=torch.float64)
        rewrite(saved, tensors)
    with pytest.raises(ModelFileError):
        registry.load(saved)


def test_pickled_objects_are_refused_without_torchs_unsafe_advice(saved) -> None:
    """Guards relaying torch's advice to set weights_only=False: the message now says the file
    holds something other than plain tensors, names the object and that it is never unpickled."""
    torch.save({"X": torch.zeros(1), "evil": datetime.timedelta(days=1)}, saved / "tensors.pt")
    with pytest.raises(ModelFileError, match="corrupt or not a plain tensor file") as err:
        registry.load(saved)
    message = str(err.value)
    assert "datetime.timedelta" in message and "never unpickles" in message
    assert "weights_only" not in message and "safe_globals" not in message and "False" not in message


def test_incompatible_model_files_stay_clear(saved) -> None:
    """Guards the clarity of the "incompatible model file" errors (other kind, other schema)."""
    rewrite(saved, meta=lambda d: d.update(kind="lstm"))
    with pytest.raises(ModelFileError, match="unknown model kind 'lstm'; known kinds: mogp, independent_gp"):
        registry.load(saved)
    rewrite(saved, meta=lambda d: d.update(kind="mogp", schema="someone-else/model"))
    with pytest.raises(ModelFileError, match="not a remus100-gym/model file"):
        registry.load(saved)
    rewrite(saved, meta=lambda d: d.update(schema="remus100-gym/model", schema_version=2))
    with pytest.raises(ModelFileError, match="schema_version 2; this version of remus100-gym reads version 1"):
        registry.load(saved)


# ----------------------------------------------------------------------------- 4. content checks
def test_scaler_and_narx_config_are_checked_where_they_enter() -> None:
    """Guards NaN / zero-width scalers and lags <= 0 from JSON that loaded and failed later."""
    good = {"lo": [0.0] * 9, "hi": [1.0] * 9}
    assert Scaler.from_dict(good).a.tolist() == [2.0] * 9
    for bad in ({**good, "hi": [math.nan] + [1.0] * 8}, {**good, "hi": [0.0] * 9}, {**good, "hi": [-1.0] * 9},
                {**good, "lo": [-math.inf] + [0.0] * 8}, {"lo": [0.0] * 9}, [0.0, 1.0]):
        with pytest.raises(ValueError, match="scaler"):
            Scaler.from_dict(bad)  # type: ignore[arg-type]
    for kw in ({"output_lags": 0}, {"input_lags": -1}, {"output_lags": 2.5}, {"layout": "diag"}, {"target": "x"}):
        with pytest.raises(ValueError):
            NARXConfig(**kw)


def test_unbounded_levenberg_marquardt_damping_is_refused() -> None:
    """Guards an endless damping loop: with mu_max = inf, LM raises mu for ever when no step helps."""
    with pytest.raises(ValueError, match="mu_max"):
        RNN1Config(lm=LMConfig(mu_max=math.inf))


@pytest.mark.parametrize("kind", ["rnn1", "rnn2", "gru"])
def test_network_weights_and_shapes_are_checked_at_load(train, kind, tmp_path) -> None:
    """Guards networks with NaN weights or tensors that do not fit the configuration loading (and
    the GRU allocating a network from an absurd configuration before comparing shapes)."""
    settings = {"epochs": 0, "restarts": 1}  # the initial networks: enough to save and load
    directory = Path(registry.make(kind, settings=settings).fit([train]).save(tmp_path / kind))
    tensors = loaded_tensors(directory)
    name = next(iter(tensors))
    tensors[name] = torch.full_like(tensors[name], math.nan)
    rewrite(directory, tensors)
    with pytest.raises(ModelFileError, match=rf"\['{name}'\].*NaN or inf"):
        registry.load(directory)
    rewrite(directory, meta=lambda d: d["config"].update(hidden=[10 ** 6] if kind == "rnn1" else 10 ** 6))
    with pytest.raises(ModelFileError, match="shape"):
        registry.load(directory)


# ----------------------------------------------------------------------------- 5. interrupted overwrite
def test_interrupted_overwrite_loads_the_previous_version(mogp, train, tmp_path, monkeypatch) -> None:
    """Guards losing the previous model when a re-save dies between its two renames: the crash is
    simulated by os.replace failing on model.json; loading then gives the previous model with a
    RuntimeWarning saying "interrupted write"."""
    directory = tmp_path / "m"
    mogp.save(directory)
    before = loaded_tensors(directory)
    newer = MOGP(MOGPConfig(**GP)).fit([record("newer", seed=7)])
    real = os.replace

    def crash(src: Any, dst: Any) -> None:
        if Path(dst).name == "model.json":
            raise OSError("simulated crash between the renames")
        real(src, dst)

    monkeypatch.setattr(files.os, "replace", crash)
    with pytest.raises(OSError, match="simulated crash"):
        newer.save(directory)
    monkeypatch.setattr(files.os, "replace", real)
    assert not all(torch.equal(before[k], v) for k, v in loaded_tensors(directory).items() if k in before)
    with pytest.warns(RuntimeWarning, match="interrupted write"):
        back = registry.load(directory)
    assert torch.equal(back.hyper.noise, mogp.hyper.noise) and back.trained_on == ["train"]
    # without the previous copy nothing can be verified: say both possibilities, load nothing
    backup = files.previous_version(directory / "tensors.pt")
    assert backup is not None
    backup.unlink()
    with pytest.raises(ModelFileError, match="interrupted write or files from different saves"):
        registry.load(directory)
    newer.save(directory)  # a complete save leaves no previous copy and loads without a warning
    assert files.previous_version(directory / "tensors.pt") is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert registry.load(directory).trained_on == ["newer"]


# ----------------------------------------------------------------------------- 6. start history
def test_empty_or_misshaped_history_is_a_value_error(saved) -> None:
    """Guards IndexError on an empty surrogate history (env option and rollout argument): the error
    names the rows the model needs, or the expected shape."""
    env = gym.make(ENV_ID, model=str(saved))
    for history in ({"states": np.zeros((0, 12))}, {"velocities": np.zeros((0, 6)), "commands": np.zeros((0, 3))}):
        with pytest.raises(ValueError, match="holds 0 .* rows; the model needs the last 3"):
            env.reset(options={"history": history})
    with pytest.raises(ValueError, match=r"must have shape \(m, 12\) with m >= 3"):
        env.reset(options={"history": {"states": []}})
    with pytest.raises(ValueError, match=r"must have shape \(m, 6\) with m >= 3"):
        env.reset(options={"history": {"velocities": np.zeros((3, 5))}})
    with pytest.raises(ValueError, match=r"must have shape \(m, 3\) with m >= 2"):
        env.reset(options={"history": {"velocities": np.zeros((3, 6)), "commands": np.zeros(2)}})
    start = np.zeros(12)
    with pytest.raises(ValueError, match="the model needs the last 3"):
        rollout(str(saved), start, np.zeros((2, 3, 3)), history={"states": np.zeros((0, 12))})
    env.close()


def test_copy_of_saved_model_still_loads(saved, tmp_path) -> None:
    """The checks above refuse bad content only: a faithful copy of a saved model loads and predicts."""
    copy = tmp_path / "copy"
    shutil.copytree(saved, copy)
    model = registry.load(copy)
    assert model.scaler is not None and model.sample_time == 1.5
