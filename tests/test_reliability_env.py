"""Reliability of remus_env: no NaN observation from accepted parameters, no path traversal, every bad
dataset file a DatasetError, invalid numbers refused, interrupted overwrites recovered, and
clear errors for malformed API input. Each test names what it guards (what failed before)."""

from __future__ import annotations

import io
import json
import math
import os
import random
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import remus_env  # noqa: F401  (registers Remus100-v0)
import remus_env.files as files_mod
from remus_env.collect import DomainRandomization, collect_batch
from remus_env.dataset import MAX_SAMPLES, Dataset, DatasetError, arrays_sha256, load_dataset, save_dataset
from remus_env.experiments import Experiment, paper_experiment
from remus_env.params import Remus100Params
from remus_env.simulator import Remus100Simulator
from remus_env.state import Z
from remus_env.vehicle_env import NON_FINITE, OBS_BOUND

N = 12
META = {"name": "demo", "sample_time": 1.5, "params": {"set": "test", "values": {}}, "mode": "open",
        "seed": 7, "package_version": "0.0-test"}


def make_dataset(name: str = "demo", seed: int = 0) -> Dataset:
    """A small valid dataset built without the simulator."""
    rng = np.random.default_rng(seed)
    return Dataset(np.arange(N) * 1.5, rng.normal(size=(N, 3)), rng.normal(size=(N, 12)),
                   {**META, "name": name}, rng.normal(size=(N, 3)))


@pytest.fixture
def saved(tmp_path: Path) -> Path:
    return save_dataset(make_dataset(), tmp_path / "data")


def meta_of(npz: Path) -> dict[str, Any]:
    return json.loads(npz.with_suffix(".json").read_text())


def write_meta_text(npz: Path, text: str) -> None:
    npz.with_suffix(".json").write_text(text)


def edit_meta(npz: Path, **changes: Any) -> None:
    meta = meta_of(npz)
    meta.update(changes)
    write_meta_text(npz, json.dumps(meta))


def npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, a)
    return buf.getvalue()


def write_zip(npz: Path, members: dict[str, bytes]) -> None:
    with zipfile.ZipFile(npz, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)


def expect_dataset_error(npz: Path, problem: str, target: "Path | None" = None) -> None:
    """Loading raises DatasetError naming the .npz and ``problem``: no other exception type."""
    with pytest.raises(DatasetError, match=problem) as info:
        load_dataset(target if target is not None else npz)
    assert str(npz) in str(info.value)


def tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# =============================================================== 1. no NaN from accepted parameters

@pytest.mark.parametrize("override, name", [
    ({"Xuu": 1.62}, "Xuu"),  # u = NaN at reset (sqrt of a negative number)
    ({"Kpp": 0.13}, "Kpp"), ({"Mqq": 188.0}, "Mqq"), ({"Xudot": 0.93}, "Xudot"), ({"Nrdot": 4.88}, "Nrdot"),
    ({"Xprop": -3.86}, "Xprop"), ({"thruster_ref_rpm": 0.0}, "thruster_ref_rpm"),
    ({"thruster_ref_rpm": -1500.0}, "thruster_ref_rpm"), ({"W": 1e300}, "W"), ({"max_fin": 3.0}, "max_fin"),
])
def test_parameters_the_physics_forbids_are_refused(override: dict[str, float], name: str) -> None:
    # guards: these passed validation and gave NaN/inf observations or a ZeroDivisionError
    with pytest.raises(ValueError, match=rf"parameter {name}="):
        gym.make("Remus100-v0", params=override)


def test_sign_message_quotes_the_reference_value() -> None:
    with pytest.raises(ValueError, match=r"Xuu=1\.62 must be <= 0 \(axial drag.*Appendix B: -1\.62\)"):
        Remus100Params().replace(Xuu=1.62)


def test_mass_matrix_not_positive_definite_is_a_value_error_naming_parameters() -> None:
    # guards: numpy's LinAlgError (or a silently negative kinetic energy) from pack_params
    with pytest.raises(ValueError, match=r"mass matrix .* not positive definite.*roll.*Ixx.*z_G") as info:
        gym.make("Remus100-v0", params={"z_G": 0.5})
    assert type(info.value) is ValueError


def test_singular_mass_matrix_is_a_value_error() -> None:
    p = Remus100Params()
    m = p.m
    # the sway-roll block [[m - Yvdot, m z_G], [m z_G, Ixx - Kpdot]] made exactly singular
    ixx = (m * p.z_G) ** 2 / (m - p.Yvdot)
    with pytest.raises(ValueError, match=r"mass matrix .* (singular|not positive definite).*Ixx"):
        Remus100Simulator(params={"Ixx": ixx, "Kpdot": 0.0})


def test_zero_drag_is_allowed_without_thrust_and_refused_with_it() -> None:
    # the ideal-fluid checks of test_physics need Xuu = 0; with thrust there is no cruise speed
    # (guards: sqrt(X / -0.0) gave inf or a ZeroDivisionError)
    Remus100Simulator(params={"Xuu": 0.0, "Xprop": 0.0})
    with pytest.raises(ValueError, match=r"Xuu = 0 .*no steady cruise speed"):
        Remus100Simulator(params={"Xuu": 0.0})


@pytest.mark.parametrize("kwargs, problem", [
    ({"current": [1e300, 0.0, 0.0]}, "current speed"), ({"current": [11.0, 0.0, 0.0]}, "current speed"),
    ({"current": [np.nan, 0.0, 0.0]}, "current must be 3 finite"),
    ({"sensor_noise": {"x": 1e300}}, "sensor_noise for 'x'"), ({"sensor_noise": [1e300] * 12}, "sensor_noise for 'u'"),
    ({"sensor_noise": {"u": "loud"}}, "sensor_noise must be"),
    ({"reset_noise_scale": -1.0}, "reset_noise_scale"), ({"reset_noise_scale": math.nan}, "reset_noise_scale"),
    ({"reset_noise_scale": math.inf}, "reset_noise_scale"), ({"reset_noise_scale": 1e6}, "reset_noise_scale"),
])
def test_out_of_range_env_options_are_refused(kwargs: dict[str, Any], problem: str) -> None:
    # guards: 1e300 current / noise gave inf observations with terminated=False; a negative or
    # NaN reset_noise_scale was accepted
    with pytest.raises(ValueError, match=problem):
        gym.make("Remus100-v0", **kwargs)
    with pytest.raises(ValueError, match=problem):
        gym.make_vec("Remus100-v0", num_envs=2, vectorization_mode="vector_entry_point", **kwargs)


def test_plausible_current_and_noise_still_accepted() -> None:
    env = gym.make("Remus100-v0", current=[9.0, 0.0, 0.0], sensor_noise={"z": 100.0, "psi": 3.0},
                   reset_noise_scale=10.0)
    obs, _ = env.reset(seed=0)
    assert np.isfinite(obs).all()


def test_non_finite_observation_terminates_single_env(monkeypatch: pytest.MonkeyPatch) -> None:
    # guards the contract "never a non-finite observation without terminated", whatever the cause
    env = gym.make("Remus100-v0")
    env.reset(seed=0)
    physics = env.unwrapped.physics  # type: ignore[attr-defined]
    monkeypatch.setattr(physics, "observe", lambda rng: np.full((1, 12), np.nan, dtype=np.float32))
    obs, _, terminated, truncated, info = env.step(np.array([0.5, 0.0, 0.0], np.float32))
    assert terminated and not truncated
    assert info["termination"] == NON_FINITE
    assert np.isfinite(obs).all() and env.observation_space.contains(obs)


def test_non_finite_observation_terminates_only_that_vector_env(monkeypatch: pytest.MonkeyPatch) -> None:
    env = gym.make_vec("Remus100-v0", num_envs=3, vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    physics = env.unwrapped.physics  # type: ignore[attr-defined]
    real = physics.observe

    def observe(rng: np.random.Generator) -> np.ndarray:
        obs = real(rng)
        obs[1, Z] = np.inf
        return obs

    monkeypatch.setattr(physics, "observe", observe)
    obs, _, terminated, _, info = env.step(np.tile([0.5, 0.0, 0.0], (3, 1)).astype(np.float32))
    assert terminated.tolist() == [False, True, False]
    assert list(info["termination"]) == ["", NON_FINITE, ""]
    assert np.isfinite(obs).all() and obs[1, Z] == np.float32(OBS_BOUND)


def test_non_finite_observation_at_reset_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    env = gym.make("Remus100-v0")
    env.reset(seed=0)
    monkeypatch.setattr(env.unwrapped.physics, "observe",  # type: ignore[attr-defined]
                        lambda rng: np.full((1, 12), np.nan, dtype=np.float32))
    with pytest.raises(ValueError, match=r"reset gave 1 vehicle\(s\) a non-finite observation"):
        env.reset(seed=0)


def test_start_state_beyond_float32_is_refused() -> None:
    # guards: a finite float64 state of 1e300 became an inf float32 observation at reset
    env = gym.make("Remus100-v0")
    state = np.zeros(12)
    state[6] = 1e300
    with pytest.raises(ValueError, match=r"options\['state'\].*float32"):
        env.reset(options={"state": state})


# =============================================================== 2. path traversal

@pytest.mark.parametrize("name", ["../../x", "../x", "/tmp/x", "a/b", "a\\b", ".", "..", "", "x\x00y", "x" * 201, 5])
def test_save_refuses_names_that_leave_the_folder(tmp_path: Path, name: Any) -> None:
    # guards: Dataset.save(dir) wrote to dir/../../x.npz
    target = tmp_path / "a" / "b" / "out"
    with pytest.raises(ValueError, match="dataset name .* is not allowed"):
        make_dataset(name=name).save(target)
    assert tree(tmp_path) in ([], ["a", "a/b"], ["a", "a/b", "a/b/out"])
    assert not any(p.suffix in (".npz", ".json") for p in tmp_path.rglob("*"))


@pytest.mark.parametrize("name", ["../../x", "/etc/x", "..", "a/b", 7, None])
def test_load_refuses_a_sidecar_name_that_is_a_path(saved: Path, name: Any) -> None:
    # guards: a sidecar naming "../../x" loaded, and saving the loaded dataset then escaped
    edit_meta(saved, name=name)
    expect_dataset_error(saved, "dataset name .* is not allowed")


def test_ordinary_names_still_work(tmp_path: Path) -> None:
    for name in ("exp4_chirp_ramp_all", "a.b-c_1", "sensitivity_500s"):
        npz = make_dataset(name=name).save(tmp_path)
        assert npz == tmp_path / f"{name}.npz" and load_dataset(npz).name == name


# =============================================================== 3. loaders raise DatasetError only

def test_directory_in_place_of_sidecar(saved: Path) -> None:
    # guards: IsADirectoryError
    saved.with_suffix(".json").unlink()
    saved.with_suffix(".json").mkdir()
    expect_dataset_error(saved, r"sidecar demo\.json is not a regular file")


def test_directory_in_place_of_arrays(saved: Path) -> None:
    saved.unlink()
    saved.mkdir()
    expect_dataset_error(saved, r"array file demo\.npz is not a regular file")


@pytest.mark.parametrize("text", ["[" * 100000 + "]" * 100000, '{"a": ' + "[" * 50000 + "]" * 50000 + "}"])
def test_deeply_nested_sidecar(saved: Path, text: str) -> None:
    # guards: RecursionError
    write_meta_text(saved, text)
    expect_dataset_error(saved, "not valid JSON")


@pytest.mark.parametrize("value", ["1" + "0" * 400, "1e400", "-1e400", "NaN", "Infinity"])
def test_sample_time_beyond_float(saved: Path, value: str) -> None:
    # guards: OverflowError (an integer of 401 digits) and inf/NaN accepted from JSON
    meta = meta_of(saved)
    text = json.dumps(meta).replace('"sample_time": 1.5', f'"sample_time": {value}')
    assert value in text
    write_meta_text(saved, text)
    with pytest.raises(DatasetError, match="sample_time|not valid JSON"):
        load_dataset(saved)


def test_npz_member_that_is_not_npy(saved: Path) -> None:
    # guards: AttributeError ('bytes' object has no attribute 'ndim')
    with zipfile.ZipFile(saved) as z:
        members = {n: z.read(n) for n in z.namelist()}
    members["notes.txt"] = b"hello"
    write_zip(saved, members)
    expect_dataset_error(saved, r"member 'notes.txt' of the .npz is not a .npy array")


def _with_header(shape: tuple[int, ...], payload: bytes) -> bytes:
    header = {"descr": "<f8", "fortran_order": False, "shape": shape}
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue() + payload


@pytest.mark.parametrize("shape, problem", [
    ((8_000_000_000, 12), "at most"),  # 745 GiB claimed: guards MemoryError
    ((MAX_SAMPLES, 12), "header says shape"),  # plausible shape, 96 MB claimed, 96 bytes there
])
def test_crafted_npy_header_is_refused_before_allocating(saved: Path, shape: tuple[int, ...], problem: str) -> None:
    with zipfile.ZipFile(saved) as z:
        members = {n: z.read(n) for n in z.namelist()}
    members["states.npy"] = _with_header(shape, b"\x00" * 96)
    write_zip(saved, members)
    expect_dataset_error(saved, problem)


def test_random_corruption_is_always_a_dataset_error(tmp_path: Path) -> None:
    """Truncations and bit flips anywhere in either file: DatasetError, or (a flip in bytes the
    readers ignore) the original data; nothing else."""
    rng = random.Random(14)
    original = make_dataset()
    folder = tmp_path / "fuzz"
    npz = save_dataset(make_dataset(), folder)
    good = {p: p.read_bytes() for p in (npz, npz.with_suffix(".json"))}
    escaped: list[str] = []
    for trial in range(240):
        target = npz if trial % 3 else npz.with_suffix(".json")
        data = bytearray(good[target])
        if trial % 4 == 0:
            data = data[: rng.randrange(len(data))]
        else:
            for _ in range(rng.choice((1, 1, 2, 8))):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        target.write_bytes(bytes(data))
        try:
            back = load_dataset(npz)
        except DatasetError as e:
            assert str(npz) in str(e)
        except Exception as e:  # noqa: BLE001 - that is what this test looks for
            escaped.append(f"trial {trial} ({target.name}): {type(e).__name__}: {e}")
        else:
            if not np.array_equal(back.states, original.states):
                escaped.append(f"trial {trial}: corrupted data loaded")
        target.write_bytes(good[target])
    assert not escaped, "\n".join(escaped[:5])


def _random_value(rng: random.Random) -> Any:
    return rng.choice([None, True, False, -1, 0, 10 ** 30, 1e308, -0.0, "x", "", [], {}, [1.5], {"a": 1},
                       "../../x", 2 ** 70, [[[]]], 1.5])


def test_random_sidecar_edits_are_always_a_dataset_error(saved: Path) -> None:
    # guards: TypeError/AttributeError/OverflowError from values of the wrong type
    rng = random.Random(140)
    good = meta_of(saved)
    escaped: list[str] = []
    for trial in range(300):
        meta = json.loads(json.dumps(good))
        for _ in range(rng.choice((1, 2, 3))):
            key = rng.choice(sorted(meta))
            if rng.random() < 0.15:
                del meta[key]
            else:
                meta[key] = _random_value(rng)
        write_meta_text(saved, json.dumps(meta))
        try:
            load_dataset(saved)
        except DatasetError:
            pass
        except Exception as e:  # noqa: BLE001 - that is what this test looks for
            escaped.append(f"trial {trial}: {type(e).__name__}: {e}")
    assert not escaped, "\n".join(escaped[:5])


# =============================================================== 4. invalid numbers

@pytest.mark.parametrize("dtype, problem", [(np.float16, "must be float64, got float16"),
                                            (np.float32, "must be float64, got float32"),
                                            (np.int64, "must be floating point, got int64")])
def test_arrays_must_be_float64(saved: Path, dtype: Any, problem: str) -> None:
    # guards: float16/float32 arrays loaded silently where the format says float64
    with np.load(saved) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["states"] = arrays["states"].astype(dtype)
    with open(saved, "wb") as f:
        np.savez(f, **arrays)
    edit_meta(saved, arrays_sha256=arrays_sha256(arrays))
    expect_dataset_error(saved, rf"'states' {problem}")


@pytest.mark.parametrize("key, value, problem", [
    ("schema_version", True, "schema_version True"),  # guards: True == 1 was accepted
    ("schema_version", 1.0, "schema_version 1.0"),
    ("n_samples", True, "n_samples must be an integer"), ("n_samples", -1, "n_samples must be an integer"),
    ("n_samples", 10 ** 12, "n_samples must be an integer"),
    ("seed", -1, "seed must be a non-negative integer"), ("seed", "7", "seed must be"),
    ("mode", "half-open", "mode must be one of"), ("params", [], "params must be a JSON object"),
    ("arrays_sha256", 5, "arrays_sha256 must be"), ("package_version", 1, "package_version must be"),
    ("sample_time", True, "sample_time"), ("sample_time", 0, "sample_time"),
])
def test_sidecar_values_of_the_wrong_type(saved: Path, key: str, value: Any, problem: str) -> None:
    edit_meta(saved, **{key: value})
    expect_dataset_error(saved, problem)


@pytest.mark.parametrize("record_seconds", [0.0, -10.0, math.nan, math.inf, 1e12, True, "2000"])
def test_paper_experiment_record_seconds(record_seconds: Any) -> None:
    # guards: 0 / NaN / inf / 1e12 s records accepted (an empty, a NaN-timed or an out-of-memory run)
    with pytest.raises(ValueError, match="record_seconds"):
        paper_experiment(4, record_seconds)


@pytest.mark.parametrize("sample_time, problem", [
    (0.0, "positive"), (-1.5, "positive"), (math.nan, "positive"), (math.inf, "positive"),
    (0.15, r"whole multiple of the control period 0\.1 s"),
])
def test_paper_experiment_sample_time(sample_time: float, problem: str) -> None:
    with pytest.raises(ValueError, match=rf"sample_time.*{problem}"):
        paper_experiment(4, 100.0, sample_time)


def test_paper_experiment_sample_count_is_bounded() -> None:
    with pytest.raises(ValueError, match=rf"at most {MAX_SAMPLES}"):
        paper_experiment(4, 1e6, 0.1)


@pytest.mark.parametrize("number", [0, 9, True, 4.0, "4"])
def test_paper_experiment_number(number: Any) -> None:
    # guards: True and 4.0 were accepted (True == 1), 4.0 gave the file name "exp4.0_..."
    with pytest.raises(ValueError, match=r"experiment must be an integer 1\.\.8 \(1: chirp\+ramp propeller"):
        paper_experiment(number)


def test_collect_refuses_bad_arguments_with_clear_messages() -> None:
    e = paper_experiment(4, 3.0)
    with pytest.raises(ValueError, match=r"unknown parameter set 'bogus'; known: .*prestero_appendixB"):
        collect_batch([e], params="bogus")
    with pytest.raises(ValueError, match=r"seed must be a non-negative integer.*got -1"):
        collect_batch([e], seed=-1)
    with pytest.raises(ValueError, match=r"control_period must be a positive"):
        collect_batch([e], control_period=0.0)
    with pytest.raises(ValueError, match=r"sample_time 1\.5 s must be a whole multiple of the control period 0\.4 s"):
        collect_batch([e], control_period=0.4)
    with pytest.raises(TypeError, match="Experiment objects"):
        collect_batch([4])  # type: ignore[list-item]


def test_experiment_and_randomization_validate_themselves() -> None:
    with pytest.raises(ValueError, match="sample_time"):
        Experiment("x", "x", paper_experiment(4, 10.0).excitation, record_seconds=10.0, sample_time=-1.0)
    with pytest.raises(ValueError, match="dataset name"):
        Experiment("../x", "x", paper_experiment(4, 10.0).excitation)
    with pytest.raises(ValueError, match="coefficient_scale"):
        DomainRandomization(coefficient_scale=1.5)
    with pytest.raises(ValueError, match="current_speed"):
        DomainRandomization(current_speed=(0.0, 1e300))


# =============================================================== 5. interrupted overwrite

def _fail_sidecar_rename(monkeypatch: pytest.MonkeyPatch) -> None:
    real = os.replace

    def replace(src: Any, dst: Any) -> None:
        if str(dst).endswith(".json"):
            raise OSError("simulated power cut before the sidecar's rename")
        real(src, dst)

    monkeypatch.setattr(files_mod.os, "replace", replace)


def test_interrupted_overwrite_loads_the_previous_version(saved: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # guards: new arrays beside the old sidecar were reported "replaced or modified", data lost
    _fail_sidecar_rename(monkeypatch)
    with pytest.raises(OSError, match="simulated power cut"):
        save_dataset(make_dataset(seed=3), saved.parent)
    monkeypatch.undo()
    with pytest.warns(RuntimeWarning, match=r"interrupted write.*the previous version was loaded"):
        back = load_dataset(saved)
    assert np.array_equal(back.states, make_dataset().states)
    # a completed save then cleans up
    save_dataset(make_dataset(seed=3), saved.parent)
    assert sorted(os.listdir(saved.parent)) == ["demo.json", "demo.npz"]
    assert np.array_equal(load_dataset(saved).states, make_dataset(seed=3).states)


def test_files_from_different_saves(tmp_path: Path) -> None:
    a = save_dataset(make_dataset(), tmp_path / "a")
    b = save_dataset(make_dataset(seed=9), tmp_path / "b")
    b.with_suffix(".json").write_bytes(a.with_suffix(".json").read_bytes())
    expect_dataset_error(b, r"checksum \(interrupted write or files from different saves\)")


def test_previous_version_that_does_not_match_is_not_loaded(saved: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _fail_sidecar_rename(monkeypatch)
    with pytest.raises(OSError):
        save_dataset(make_dataset(seed=3), saved.parent)
    monkeypatch.undo()
    previous = files_mod.previous_version(saved)
    assert previous is not None
    previous.write_bytes(saved.read_bytes())  # the kept copy is not what the sidecar describes
    expect_dataset_error(saved, "interrupted write or files from different saves")


# =============================================================== 6. malformed API input

@pytest.mark.parametrize("options", [[1, 2], "state", 3, ("state",)])
def test_reset_options_must_be_a_dict(options: Any) -> None:
    # guards: AttributeError ('list' object has no attribute 'get')
    env = gym.make("Remus100-v0")
    with pytest.raises(TypeError, match="reset options must be a dict"):
        env.reset(options=options)
    vec = gym.make_vec("Remus100-v0", num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(TypeError, match="reset options must be a dict"):
        vec.reset(options=options)


def test_unknown_reset_options_are_named() -> None:
    # guards: a misspelt option ("sate") was silently ignored
    env = gym.make("Remus100-v0", task="depth_heading")
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['sate'\]; this env reads .*'depth_setpoint'"):
        env.reset(options={"sate": np.zeros(12)})
    vec = gym.make_vec("Remus100-v0", num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['mask'\].*'reset_mask'"):
        vec.reset(options={"mask": [True, False]})


@pytest.mark.parametrize("state, got", [(np.zeros((3, 12)), r"\(3, 12\)"), (np.zeros((5, 12)), r"\(5, 12\)"),
                                        (np.zeros((4, 11)), r"\(4, 11\)"),
                                        ([[0.0] * 12] * 3 + [[0.0] * 11], r"\[\[")])
def test_vector_state_option_of_the_wrong_shape(state: Any, got: str) -> None:
    vec = gym.make_vec("Remus100-v0", num_envs=4, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match=rf"options\['state'\].*\(12,\) or \(4, 12\).*{got}"):
        vec.reset(options={"state": state})
    with pytest.raises(ValueError, match=r"options\['command'\].*expected shape \(3,\) or \(4, 3\).*\(2, 3\)"):
        vec.reset(options={"command": np.zeros((2, 3))})
    with pytest.raises(ValueError, match=r"reset_mask'\] must be 4 booleans"):
        vec.reset(options={"reset_mask": [True, False]})


def test_setpoint_option_of_the_wrong_shape() -> None:
    vec = gym.make_vec("Remus100-v0", num_envs=3, task="depth_heading", vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match=r"options\['depth_setpoint'\] must be one number or 3 numbers.*\(2,\)"):
        vec.reset(options={"depth_setpoint": [10.0, 20.0]})
    with pytest.raises(ValueError, match=r"options\['heading_setpoint'\] must be one number"):
        vec.reset(options={"heading_setpoint": "north"})


@pytest.mark.parametrize("action, problem", [
    ([np.nan, 0.0, 0.0], "NaN or inf"), ([0.0, np.inf, 0.0], "NaN or inf"), (np.zeros(4), r"shape \(3,\)"),
    (np.zeros((2, 3)), r"shape \(3,\)"), (None, r"shape \(3,\)"), ("abc", r"numbers of shape \(3,\)"),
    ([[1.0, 2.0], [3.0]], r"numbers of shape \(3,\)"),
])
def test_bad_actions_are_value_errors(action: Any, problem: str) -> None:
    env = gym.make("Remus100-v0").unwrapped  # the checker wrappers of gym.make would warn first
    env.reset(seed=0)
    with pytest.raises(ValueError, match=problem):
        env.step(action)
    vec = gym.make_vec("Remus100-v0", num_envs=3, vectorization_mode="vector_entry_point")
    vec.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        vec.step(action)


def test_dt_and_integration_step_are_bounded():
    """A period of at most MAX_DT s and at most MAX_SUBSTEPS RK4 sub-steps per step, one ValueError line."""
    import gymnasium as gym

    from remus_env.simulator import MAX_DT, MAX_SUBSTEPS

    with pytest.raises(ValueError, match=r"^dt must be at most 60 s") as err:
        gym.make("Remus100-v0", dt=MAX_DT * 1.5)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match=r"^integration_step must be at least dt / 10000") as err:
        gym.make("Remus100-v0", dt=1.0, integration_step=1.0 / (MAX_SUBSTEPS + 1))
    assert "\n" not in str(err.value)
    gym.make("Remus100-v0", dt=MAX_DT, integration_step=MAX_DT / MAX_SUBSTEPS)  # both limits are accepted
