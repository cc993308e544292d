"""remus_env.dataset schema 2: v1 files upgraded, other channel counts, segments, every bad-input error."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from remus_env.dataset import (
    SCHEMA_VERSION,
    Dataset,
    DatasetError,
    arrays_sha256,
    channel_metadata,
    load_dataset,
    save_dataset,
    split_dataset,
)

DT = 0.5


def small_log(n1: int = 10, n2: int = 15, seed: int = 0) -> Dataset:
    """Two segments (a 3-sample hole between them), 2 outputs + 1 auxiliary, 1 input."""
    rng = np.random.default_rng(seed)
    t = np.concatenate([np.arange(n1) * DT, (n1 + 3 + np.arange(n2)) * DT])
    n = t.size
    return Dataset.from_channels(
        t, rng.normal(size=(n, 3)), rng.normal(size=(n, 1)),
        state_names=["speed", "yaw_rate", "battery"], state_units=["m/s", "rad/s", "1"],
        state_roles=["output", "output", "auxiliary"], command_names=["thrust"], command_units=["1"],
        sample_time=DT, name="boat_run", segments=[[0, n1], [n1, n]],
        extra_meta={"import": {"file": "x.csv", "report": {"note": "test"}}})


def sim_like(n: int = 20) -> Dataset:
    rng = np.random.default_rng(1)
    meta = {"name": "sim", "sample_time": DT, "params": {"set": "test"}, "mode": "open", "seed": 1,
            "package_version": "0-test"}
    return Dataset(np.arange(n) * DT, rng.normal(size=(n, 3)), rng.normal(size=(n, 12)), meta)


def edit_sidecar(npz: Path, change: Callable[[dict[str, Any]], None]) -> None:
    side = npz.with_suffix(".json")
    meta = json.loads(side.read_text())
    change(meta)
    side.write_text(json.dumps(meta))


# ------------------------------------------------------------------ version 1 files

def test_version1_file_loads_upgraded(tmp_path: Path) -> None:
    """A sidecar in the old layout (version 1: no source, no roles, no segments) still loads."""
    ds = sim_like()
    npz = save_dataset(ds, tmp_path)

    def to_v1(m: dict[str, Any]) -> None:
        m["schema_version"] = 1
        for key in ("source", "segments"):
            del m[key]
        for group in m["channels"].values():
            del group["roles"]
    edit_sidecar(npz, to_v1)
    back = load_dataset(npz)
    assert back.meta["schema_version"] == SCHEMA_VERSION == 2 and back.meta["upgraded_from"] == 1
    assert back.source == "simulator" and back.meta["channels"] == channel_metadata()
    assert back.meta["segments"] == [[0, 20]] and back.segment_bounds == [(0, 20)]
    assert back.output_columns == [0, 1, 2, 3, 4, 5] and back.input_names == ["rpm", "delta_r", "delta_s"]
    np.testing.assert_array_equal(back.states, ds.states)
    # saved again, it is a version-2 file
    npz2 = back.save(tmp_path / "again")
    assert json.loads(npz2.with_suffix(".json").read_text())["schema_version"] == 2


def test_version1_with_other_channels_refused(tmp_path: Path) -> None:
    npz = save_dataset(sim_like(), tmp_path)

    def to_v1(m: dict[str, Any]) -> None:
        m["schema_version"] = 1
        del m["source"], m["segments"]
        m["channels"] = {g: {"names": v["names"], "units": v["units"]} for g, v in m["channels"].items()}
        m["channels"]["states"]["names"][0] = "surge"
    edit_sidecar(npz, to_v1)
    with pytest.raises(DatasetError, match=r"channels .*'surge'.* do not match the expected"):
        load_dataset(npz)


def test_simulator_save_writes_v2_with_remus_channels(tmp_path: Path) -> None:
    npz = save_dataset(sim_like(), tmp_path)
    meta = json.loads(npz.with_suffix(".json").read_text())
    assert meta["schema_version"] == 2 and meta["source"] == "simulator"
    assert meta["channels"]["states"]["roles"] == ["output"] * 6 + ["state"] * 6
    assert meta["channels"]["commands"]["roles"] == ["input"] * 3 and meta["segments"] == [[0, 20]]


# ------------------------------------------------------------------ other channel counts, segments

def test_round_trip_two_outputs_one_input_two_segments(tmp_path: Path) -> None:
    ds = small_log()
    npz = ds.save(tmp_path)
    back = load_dataset(npz)
    np.testing.assert_array_equal(back.t, ds.t)
    np.testing.assert_array_equal(back.states, ds.states)
    np.testing.assert_array_equal(back.commands, ds.commands)
    assert back.states.shape == (25, 3) and back.commands.shape == (25, 1)
    assert back.source == "log" and "params" not in back.meta
    assert back.output_columns == [0, 1] and back.output_names == ["speed", "yaw_rate"]
    assert back.input_names == ["thrust"] and back.outputs.shape == (25, 2)
    assert back.meta["segments"] == [[0, 10], [10, 25]]
    assert back.meta["import"]["report"] == {"note": "test"}
    pieces = back.segments()
    assert [p.name for p in pieces] == ["boat_run.seg0", "boat_run.seg1"]
    assert [len(p) for p in pieces] == [10, 15]
    np.testing.assert_array_equal(pieces[1].t, ds.t[10:])
    np.testing.assert_allclose(np.diff(pieces[1].t), DT)
    assert pieces[1].meta["segment"] == {"index": 1, "start": 10, "stop": 25}
    assert pieces[1].meta["segments"] == [[0, 15]]
    for p in pieces:  # each piece is a valid one-segment dataset of its own
        assert len(load_dataset(p.save(tmp_path / "pieces")).segments()) == 1


def test_subset_and_split_clip_segments() -> None:
    ds = small_log()
    sub = ds.subset(5, 20, "mid")
    assert sub.meta["segments"] == [[0, 5], [5, 15]] and len(sub) == 15
    inside = ds.subset(12, 20, "inner")
    assert inside.meta["segments"] == [[0, 8]]
    train, val = split_dataset(ds, 0.2)  # 5 samples, all in the first segment
    assert train.meta["segments"] == [[0, 5]]
    assert val.meta["segments"] == [[0, 5], [5, 20]]
    assert [len(s) for s in val.segments()] == [5, 15]


def test_no_inputs_allowed(tmp_path: Path) -> None:
    n = 12
    ds = Dataset.from_channels(np.arange(n) * DT, np.sin(np.arange(n))[:, None], np.zeros((n, 0)),
                               state_names=["y"], state_units=["m"], state_roles=["output"],
                               command_names=[], command_units=[], sample_time=DT, name="series")
    back = load_dataset(ds.save(tmp_path))
    assert back.commands.shape == (n, 0) and back.input_names == []


# ------------------------------------------------------------------ bad input, at save

def _with(ds: Dataset, **changes: Any) -> Dataset:
    meta = json.loads(json.dumps(ds.meta))
    for path, value in changes.items():
        node = meta
        keys = path.split("__")
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node[k]
        last = keys[-1]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return Dataset(ds.t, ds.commands, ds.states, meta, ds.demanded)


BAD_META = {
    "duplicate name": ({"channels__states__names": ["speed", "speed", "battery"]}, r"'speed' appears twice"),
    "name shared by both groups": ({"channels__commands__names": ["speed"]}, r"'speed' appears twice"),
    "empty name": ({"channels__states__names": ["speed", " ", "battery"]}, r"column 1: name ' ' is not a non-empty"),
    "bad state role": ({"channels__states__roles": ["output", "input", "auxiliary"]},
                       r"channel 'yaw_rate': role 'input' is not one of \('output', 'state', 'auxiliary'\)"),
    "bad input role": ({"channels__commands__roles": ["output"]}, r"channel 'thrust': role 'output'"),
    "no output": ({"channels__states__roles": ["state", "auxiliary", "auxiliary"]}, r"no channel has the role 'output'"),
    "roles too short": ({"channels__states__roles": ["output"]}, r"3 names, 3 units and 1 roles"),
    "unit not a string": ({"channels__states__units": ["m/s", 1, "1"]}, r"channel 'yaw_rate': unit 1 is not"),
    "missing roles key": ({"channels__states": {"names": ["a", "b", "c"], "units": ["1", "1", "1"]}},
                          r"channels.states must be an object with exactly"),
    "unknown source": ({"source": "satellite"}, r"source must be one of \('simulator', 'log', 'other'\)"),
    "simulator with other channels": ({"source": "simulator", "params": {}, "mode": "open", "seed": 0},
                                      r"do not match the expected"),
    "segments overlap": ({"segments": [[0, 12], [10, 25]]}, r"segment 1 starts at 10, expected 12"),
    "segments leave a hole": ({"segments": [[0, 8], [10, 25]]}, r"segment 1 starts at 10, expected 8"),
    "segments short of n": ({"segments": [[0, 10], [10, 20]]}, r"the segments end at 20 but there are 25"),
    "segment past n": ({"segments": [[0, 10], [10, 30]]}, r"segment 1 \[10, 30\) runs past the 25 samples"),
    "empty segment": ({"segments": [[0, 10], [10, 10], [10, 25]]}, r"segment 1 \[10, 10\) is empty"),
    "segment not a pair": ({"segments": [[0, 10, 3], [10, 25]]}, r"segment 0 must be a pair of integers"),
    "gap inside a segment": ({"segments": [[0, 25]]},
                             r"sample times in segment 0 are not spaced by .* 0.5 s \(at sample 10"),
    "split without a gap": ({"segments": [[0, 5], [5, 10], [10, 25]]}, r"segment 1 starts at t = 2.5 s, not more than one"),
    "sample time": ({"sample_time": -1}, r"sample_time must be a positive"),
}


@pytest.mark.parametrize("case", list(BAD_META))
def test_save_refuses_bad_meta(tmp_path: Path, case: str) -> None:
    changes, problem = BAD_META[case]
    with pytest.raises(ValueError, match=problem):
        save_dataset(_with(small_log(), **changes), tmp_path)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("case", list(BAD_META))
def test_load_refuses_bad_meta(tmp_path: Path, case: str) -> None:
    """The same problems in a sidecar edited on disk: DatasetError naming the file."""
    changes, problem = BAD_META[case]
    npz = small_log().save(tmp_path)
    bad = _with(small_log(), **changes).meta
    edit_sidecar(npz, lambda m: m.update({k.split("__")[0]: bad[k.split("__")[0]] for k in changes}))
    with pytest.raises(DatasetError, match=problem) as info:
        load_dataset(npz)
    assert str(npz) in str(info.value)


def test_width_mismatch(tmp_path: Path) -> None:
    ds = small_log()
    wide = Dataset(ds.t, ds.commands, np.column_stack([ds.states, ds.states[:, :1]]), ds.meta)
    with pytest.raises(DatasetError, match=r"'states' must have shape \(n, 3\), got \(25, 4\)"):
        save_dataset(wide, tmp_path)
    npz = ds.save(tmp_path)
    with np.load(npz) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["commands"] = np.column_stack([arrays["commands"]] * 2)
    with open(npz, "wb") as f:
        np.savez(f, **arrays)
    edit_sidecar(npz, lambda m: m.update(arrays_sha256=arrays_sha256(arrays)))
    with pytest.raises(DatasetError, match=r"'commands' must have shape \(n, 1\), got \(25, 2\)"):
        load_dataset(npz)


def test_nonfinite_names_the_log_channel(tmp_path: Path) -> None:
    ds = small_log()
    ds.states[4, 1] = np.nan
    with pytest.raises(DatasetError, match=r"first at sample 4, channel 'yaw_rate'"):
        save_dataset(ds, tmp_path)


def test_log_needs_no_simulator_keys_but_simulator_does(tmp_path: Path) -> None:
    npz = small_log().save(tmp_path)
    assert load_dataset(npz).source == "log"
    sim = sim_like()
    del sim.meta["params"]
    with pytest.raises(ValueError, match=r"metadata lacks \['params'\]"):
        save_dataset(sim, tmp_path)
    npz = save_dataset(sim_like(), tmp_path)
    edit_sidecar(npz, lambda m: m.pop("mode"))
    with pytest.raises(DatasetError, match=r"sidecar lacks \['mode'\]"):
        load_dataset(npz)


def test_from_channels_checks_now() -> None:
    with pytest.raises(ValueError, match="no channel has the role 'output'"):
        Dataset.from_channels(np.arange(3.0), np.ones((3, 1)), np.ones((3, 1)), state_names=["a"],
                              state_units=["1"], state_roles=["state"], command_names=["b"], command_units=["1"],
                              sample_time=1.0, name="x")
