"""remus_env.dataset: round trips, every loader error, read-only loading, atomic writes, splits, checksums."""

from __future__ import annotations

import json
import os
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import remus_env.dataset as dataset_mod
from remus_env.dataset import (
    REQUIRED_META,
    SCHEMA,
    SCHEMA_VERSION,
    Dataset,
    DatasetError,
    arrays_sha256,
    channel_metadata,
    load_dataset,
    save_dataset,
    split_dataset,
)

N = 20
USER_META = {"name": "demo", "sample_time": 1.5, "params": {"set": "test", "values": {"m": 30.48}},
             "mode": "open", "seed": 7, "package_version": "0.0-test", "note": "kept as is"}


def make_dataset(n: int = N, name: str = "demo", demanded: bool = True, seed: int = 0) -> Dataset:
    """A small valid dataset built without the simulator."""
    rng = np.random.default_rng(seed)
    return Dataset(np.arange(n) * 1.5, rng.normal(size=(n, 3)), rng.normal(size=(n, 12)),
                   {**USER_META, "name": name}, rng.normal(size=(n, 3)) if demanded else None)


@pytest.fixture
def ds() -> Dataset:
    return make_dataset()


@pytest.fixture
def saved(tmp_path: Path, ds: Dataset) -> Path:
    """A valid dataset on disk; returns its .npz path."""
    return save_dataset(make_dataset(), tmp_path)


def sidecar(npz: Path) -> Path:
    return npz.with_suffix(".json")


def read_meta(npz: Path) -> dict[str, Any]:
    return json.loads(sidecar(npz).read_text())


def write_meta(npz: Path, meta: Any) -> None:
    sidecar(npz).write_text(json.dumps(meta))


def read_arrays(npz: Path) -> dict[str, np.ndarray]:
    with np.load(npz) as z:
        return {k: z[k] for k in z.files}


def write_arrays(npz: Path, arrays: dict[str, np.ndarray], update_checksum: bool = True) -> None:
    """Replace the .npz by ``arrays`` (np.savez); optionally re-sign the sidecar so later checks fire."""
    with open(npz, "wb") as f:
        np.savez(f, **arrays)
    if update_checksum:
        meta = read_meta(npz)
        meta["arrays_sha256"] = arrays_sha256(arrays)
        write_meta(npz, meta)


def expect_error(npz: Path, problem: str, target: "Path | None" = None) -> DatasetError:
    """Loading ``target`` (default ``npz``) raises DatasetError naming the .npz path and ``problem``."""
    with pytest.raises(DatasetError, match=problem) as info:
        load_dataset(target if target is not None else npz)
    assert str(npz) in str(info.value)
    assert isinstance(info.value, ValueError)
    return info.value


def snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.iterdir())}


def assert_same_arrays(a: Dataset, b: Dataset) -> None:
    assert np.array_equal(a.t, b.t) and np.array_equal(a.commands, b.commands)
    assert np.array_equal(a.states, b.states)
    assert (a.demanded is None) == (b.demanded is None)
    if a.demanded is not None:
        assert np.array_equal(a.demanded, b.demanded)


# ---------------------------------------------------------------- 1. round trip

def test_round_trip_arrays_and_meta(tmp_path: Path, ds: Dataset) -> None:
    """Arrays come back bit for bit, the user's meta is kept, the sidecar gains the schema keys."""
    original = make_dataset()
    npz = save_dataset(ds, tmp_path)
    assert npz == tmp_path / "demo.npz" and sidecar(npz).exists()
    back = load_dataset(npz)
    assert_same_arrays(original, back)
    assert back.t.dtype == back.states.dtype == np.float64
    for key, value in USER_META.items():
        assert back.meta[key] == value
    assert back.meta["schema"] == SCHEMA and back.meta["schema_version"] == SCHEMA_VERSION
    assert back.meta["n_samples"] == N and back.meta["channels"] == channel_metadata()
    assert back.meta["arrays_sha256"] == arrays_sha256(original.arrays())
    assert set(REQUIRED_META) <= set(back.meta)
    assert back.meta == read_meta(npz) == ds.meta
    assert back.name == "demo" and back.sample_time == 1.5 and len(back) == N
    assert np.array_equal(back.velocities, original.states[:, :6])


def test_round_trip_without_demanded(tmp_path: Path) -> None:
    npz = save_dataset(make_dataset(demanded=False), tmp_path)
    assert set(read_arrays(npz)) == {"t", "commands", "states"}
    back = load_dataset(npz)
    assert back.demanded is None
    assert_same_arrays(make_dataset(demanded=False), back)


def test_load_accepts_npz_json_or_stem(saved: Path) -> None:
    stem = saved.with_suffix("")
    for target in (saved, sidecar(saved), stem, str(saved), str(sidecar(saved)), str(stem)):
        back = load_dataset(target)
        assert_same_arrays(make_dataset(), back)


def test_dataset_save_method_and_collect_round_trip(tmp_path: Path) -> None:
    """A real (short) collected record saves, loads back identically and splits into halves."""
    from remus_env.collect import collect
    from remus_env.experiments import paper_experiment

    rec = collect(paper_experiment(4, record_seconds=60.0))
    assert len(rec) == 40 and rec.demanded is not None
    npz = rec.save(tmp_path)
    assert npz.name == f"{rec.name}.npz"
    back = load_dataset(npz)
    assert_same_arrays(rec, back)
    assert back.meta == json.loads(json.dumps(rec.meta))
    assert back.meta["mode"] == "open" and back.meta["n_samples"] == 40
    train, val = split_dataset(back)
    assert (len(train), len(val)) == (20, 20)
    assert np.array_equal(np.concatenate([train.t, val.t]), rec.t)


# ---------------------------------------------------------------- 2. loader errors

def test_error_npz_missing(saved: Path) -> None:
    saved.unlink()
    expect_error(saved, "file not found")


def test_error_nothing_there(tmp_path: Path) -> None:
    expect_error(tmp_path / "nope.npz", "file not found", tmp_path / "nope")


def test_error_sidecar_missing(saved: Path) -> None:
    sidecar(saved).unlink()
    expect_error(saved, r"sidecar demo\.json is missing")


def test_error_sidecar_invalid_json(saved: Path) -> None:
    sidecar(saved).write_text('{"schema": "remus100-gym/dataset", ')
    expect_error(saved, r"sidecar demo\.json is not valid JSON")


def test_error_sidecar_not_utf8(saved: Path) -> None:
    sidecar(saved).write_bytes(b"\xff\xfe\x00garbage\x80")
    expect_error(saved, r"sidecar demo\.json is not valid JSON")


def test_error_sidecar_is_a_list(saved: Path) -> None:
    write_meta(saved, [read_meta(saved)])
    expect_error(saved, r"sidecar demo\.json must hold a JSON object")


def test_error_wrong_schema(saved: Path) -> None:
    meta = read_meta(saved)
    meta["schema"] = "someone-else/dataset"
    write_meta(saved, meta)
    expect_error(saved, r"schema is 'someone-else/dataset', expected 'remus100-gym/dataset'")


def test_error_schema_version_3(saved: Path) -> None:
    meta = read_meta(saved)
    meta["schema_version"] = 3
    write_meta(saved, meta)
    expect_error(saved, r"schema_version 3;.*reads versions 1 and 2")


@pytest.mark.parametrize("key", [k for k in REQUIRED_META if k not in ("schema", "schema_version")])
def test_error_missing_meta_key(saved: Path, key: str) -> None:
    meta = read_meta(saved)
    del meta[key]
    write_meta(saved, meta)
    expect_error(saved, rf"sidecar lacks \['{key}'\]")


def test_error_channel_names_changed(saved: Path) -> None:
    meta = read_meta(saved)
    meta["channels"]["states"]["names"][0] = "surge"
    write_meta(saved, meta)
    expect_error(saved, r"channels .*'surge'.* do not match the expected")


def test_error_npz_truncated(saved: Path) -> None:
    data = saved.read_bytes()
    saved.write_bytes(data[: len(data) // 2])
    expect_error(saved, "corrupt or truncated arrays")


def test_error_npz_not_a_zip(saved: Path) -> None:
    saved.write_bytes(os.urandom(64) + b"definitely not a zip archive")
    expect_error(saved, "corrupt or truncated arrays")


def test_error_npz_empty(saved: Path) -> None:
    saved.write_bytes(b"")
    expect_error(saved, "corrupt or truncated arrays")


def test_error_npz_corrupted_compressed_payload(saved: Path) -> None:
    """Bit rot inside the compressed 'states' member must still be a DatasetError (any symptom)."""
    data = saved.read_bytes()
    with zipfile.ZipFile(saved) as z:
        info = z.getinfo("states.npy")
    # the local header's name and extra lengths (the central directory's extra may differ)
    name_len, extra_len = (int.from_bytes(data[info.header_offset + k:info.header_offset + k + 2], "little")
                           for k in (26, 28))
    start = info.header_offset + 30 + name_len + extra_len
    offsets = range(start + 8, start + info.compress_size - 8, max(1, info.compress_size // 40))
    escaped: list[str] = []
    for i in offsets:
        bad = bytearray(data)
        bad[i] ^= 0xFF
        saved.write_bytes(bytes(bad))
        try:
            load_dataset(saved)
        except DatasetError as e:
            assert str(saved) in str(e)
        except Exception as e:  # noqa: BLE001 - that is what this test looks for
            escaped.append(f"offset {i}: {type(e).__module__}.{type(e).__name__}: {e}")
        else:
            escaped.append(f"offset {i}: loaded corrupted data without error")
    assert not escaped, "corruption not reported as DatasetError:\n" + "\n".join(escaped[:5])


def test_error_checksum_mismatch(saved: Path) -> None:
    arrays = read_arrays(saved)
    arrays["states"] = arrays["states"].copy()
    arrays["states"][3, 4] += 1e-6
    write_arrays(saved, arrays, update_checksum=False)
    expect_error(saved, r"do not match the sidecar's checksum")


def test_error_array_missing(saved: Path) -> None:
    arrays = read_arrays(saved)
    del arrays["states"]
    write_arrays(saved, arrays)
    expect_error(saved, r"missing arrays \['states'\]")


def test_error_unexpected_array(saved: Path) -> None:
    arrays = read_arrays(saved)
    arrays["extra"] = np.zeros(N)
    write_arrays(saved, arrays)
    expect_error(saved, r"unexpected arrays \['extra'\]")


def test_error_states_11_columns(saved: Path) -> None:
    arrays = read_arrays(saved)
    arrays["states"] = arrays["states"][:, :11]
    write_arrays(saved, arrays)
    expect_error(saved, rf"'states' must have shape \(n, 12\), got \({N}, 11\)")


def test_error_rows_differ_from_t(saved: Path) -> None:
    arrays = read_arrays(saved)
    arrays["commands"] = arrays["commands"][:-3]
    write_arrays(saved, arrays)
    expect_error(saved, rf"'commands' has {N - 3} rows but 't' has {N} \(truncated arrays\?\)")


def test_error_t_not_1d(saved: Path) -> None:
    arrays = read_arrays(saved)
    arrays["t"] = arrays["t"][:, None]
    write_arrays(saved, arrays)
    expect_error(saved, r"'t' must be 1-D")


def test_error_integer_arrays(saved: Path) -> None:
    arrays = read_arrays(saved)
    arrays["commands"] = np.zeros((N, 3), dtype=np.int64)
    write_arrays(saved, arrays)
    expect_error(saved, r"'commands' must be floating point, got int64")


def test_error_nan_in_states_names_sample_and_channel(saved: Path) -> None:
    arrays = read_arrays(saved)
    arrays["states"][5, 0] = np.nan
    arrays["states"][9, 7] = np.nan
    write_arrays(saved, arrays)
    expect_error(saved, r"'states' has 2 non-finite values \(first at sample 5, channel 'u'\)")


def test_error_inf_in_commands(saved: Path) -> None:
    arrays = read_arrays(saved)
    arrays["commands"][11, 2] = -np.inf
    write_arrays(saved, arrays)
    expect_error(saved, r"'commands' has 1 non-finite values \(first at sample 11, channel 'delta_s'\)")


def test_error_nan_in_t(saved: Path) -> None:
    arrays = read_arrays(saved)
    arrays["t"][4] = np.nan
    write_arrays(saved, arrays)
    expect_error(saved, r"'t' has 1 non-finite values \(first at sample 4, channel 't'\)")


def test_error_t_not_increasing(saved: Path) -> None:
    arrays = read_arrays(saved)
    arrays["t"][[3, 4]] = arrays["t"][[4, 3]]
    write_arrays(saved, arrays)
    expect_error(saved, r"'t' is not strictly increasing")


def test_error_t_spacing_differs_from_sample_time(saved: Path) -> None:
    arrays = read_arrays(saved)
    arrays["t"] = np.arange(N) * 1.4
    write_arrays(saved, arrays)
    expect_error(saved, r"not spaced by the sidecar's sample_time 1\.5 s")


def test_error_sidecar_sample_time_changed(saved: Path) -> None:
    meta = read_meta(saved)
    meta["sample_time"] = 1.0
    write_meta(saved, meta)
    expect_error(saved, r"not spaced by the sidecar's sample_time 1\.0 s")


@pytest.mark.parametrize("value", ["fast", None, [1.5]])
def test_error_sidecar_sample_time_not_a_number(saved: Path, value: Any) -> None:
    """A malformed sidecar value is a bad file too: DatasetError, not a bare ValueError/TypeError."""
    meta = read_meta(saved)
    meta["sample_time"] = value
    write_meta(saved, meta)
    expect_error(saved, "sample_time")


def test_error_n_samples_mismatch(saved: Path) -> None:
    meta = read_meta(saved)
    meta["n_samples"] = N + 1
    write_meta(saved, meta)
    expect_error(saved, rf"{N} samples but the sidecar says {N + 1}")


# ---------------------------------------------------------------- 3. loading is read-only

def test_loader_never_modifies_files(saved: Path) -> None:
    folder = saved.parent
    before = snapshot(folder)
    load_dataset(saved)
    load_dataset(saved.with_suffix(""))
    assert snapshot(folder) == before
    data = saved.read_bytes()
    saved.write_bytes(data[: len(data) // 2])
    meta = read_meta(saved)
    meta["n_samples"] = 3
    write_meta(saved, meta)
    broken = snapshot(folder)
    with pytest.raises(DatasetError):
        load_dataset(saved)
    assert snapshot(folder) == broken
    assert sorted(broken) == ["demo.json", "demo.npz"]


# ---------------------------------------------------------------- 4. atomic writes

def test_save_leaves_no_temporary_files(tmp_path: Path) -> None:
    save_dataset(make_dataset(), tmp_path)
    save_dataset(make_dataset(seed=1), tmp_path)  # overwrite in place
    save_dataset(make_dataset(name="other"), tmp_path)
    assert sorted(os.listdir(tmp_path)) == ["demo.json", "demo.npz", "other.json", "other.npz"]
    assert_same_arrays(make_dataset(seed=1), load_dataset(tmp_path / "demo"))


def _crashing_savez(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Make np.savez_compressed (as dataset.py calls it) write part of a zip, then fail."""
    calls: list[int] = []

    def crash(file: Any, *args: Any, **kwargs: Any) -> None:
        calls.append(1)
        file.write(b"PK\x03\x04" + b"\x00" * 100)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(dataset_mod.np, "savez_compressed", crash)
    return calls


def test_crash_during_npz_write_new_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _crashing_savez(monkeypatch)
    with pytest.raises(OSError, match="No space left"):
        save_dataset(make_dataset(name="fresh"), tmp_path)
    assert calls == [1]
    assert os.listdir(tmp_path) == []  # no final names, no temporary file


def test_crash_during_npz_write_keeps_old_dataset(saved: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = saved.parent
    before = snapshot(folder)
    _crashing_savez(monkeypatch)
    with pytest.raises(OSError):
        save_dataset(make_dataset(seed=99), folder)  # same name, other data
    assert snapshot(folder) == before  # old files untouched, no temporary left
    monkeypatch.undo()
    assert_same_arrays(make_dataset(), load_dataset(saved))


def _crash_on_sidecar(monkeypatch: pytest.MonkeyPatch) -> None:
    """The .npz is renamed into place; the sidecar's rename dies (power cut between the two renames).

    save_dataset writes through remus_env.files.atomic_write_pair, so the crash is injected in
    its os.replace (the sidecar's rename is the one whose destination is the .json)."""
    import remus_env.files as files_mod

    real = os.replace

    def replace(src: Any, dst: Any) -> None:
        if str(dst).endswith(".json"):
            raise KeyboardInterrupt
        real(src, dst)

    monkeypatch.setattr(files_mod.os, "replace", replace)


def test_crash_before_sidecar_new_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _crash_on_sidecar(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        save_dataset(make_dataset(name="fresh"), tmp_path)
    assert sorted(os.listdir(tmp_path)) == ["fresh.npz"]
    expect_error(tmp_path / "fresh.npz", r"sidecar fresh\.json is missing")


def test_crash_before_sidecar_old_sidecar_new_npz(saved: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """An interrupted overwrite: the old pair stays loadable (the previous arrays were kept), with a warning.
    (Before, the loader could only say "replaced or modified" and the old data were lost.)"""
    old_json = sidecar(saved).read_bytes()
    _crash_on_sidecar(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        save_dataset(make_dataset(seed=5), saved.parent)
    monkeypatch.undo()
    assert sorted(os.listdir(saved.parent)) == [".demo.npz.previous", "demo.json", "demo.npz"]
    assert sidecar(saved).read_bytes() == old_json
    assert np.array_equal(read_arrays(saved)["states"], make_dataset(seed=5).states)
    with pytest.warns(RuntimeWarning, match=r"interrupted write.*previous version"):
        back = load_dataset(saved)
    assert_same_arrays(make_dataset(), back)


# ---------------------------------------------------------------- 5. save refuses bad data

def test_save_refuses_nan(tmp_path: Path) -> None:
    bad = make_dataset()
    bad.states[2, 1] = np.nan
    out = tmp_path / "out"
    with pytest.raises(DatasetError, match=r"dataset 'demo': 'states' has 1 non-finite values "
                                           r"\(first at sample 2, channel 'v'\)"):
        save_dataset(bad, out)
    assert not out.exists() or list(out.iterdir()) == []


def test_save_refuses_inf_demanded_and_bad_shapes(tmp_path: Path) -> None:
    bad = make_dataset()
    assert bad.demanded is not None
    bad.demanded[0, 0] = np.inf
    with pytest.raises(DatasetError, match=r"'demanded' has 1 non-finite.*channel 'rpm'"):
        save_dataset(bad, tmp_path)
    short = make_dataset()
    short.states = short.states[:-1]
    with pytest.raises(DatasetError, match=r"'states' has 19 rows"):
        save_dataset(short, tmp_path)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("key", ["sample_time", "params", "mode", "seed", "package_version"])
def test_save_requires_meta(tmp_path: Path, key: str) -> None:
    ds = make_dataset()
    del ds.meta[key]
    with pytest.raises(ValueError, match=rf"metadata lacks \['{key}'\]"):
        save_dataset(ds, tmp_path)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- 6. split

def test_split_default_halves() -> None:
    ds = make_dataset(n=1334)
    train, val = split_dataset(ds)
    assert (len(train), len(val)) == (667, 667)
    assert np.array_equal(train.t, ds.t[:667]) and np.array_equal(val.t, ds.t[667:])
    assert val.t[0] == 667 * 1.5  # times unchanged, not restarted at 0
    assert np.array_equal(train.states, ds.states[:667]) and np.array_equal(val.commands, ds.commands[667:])
    assert ds.demanded is not None and val.demanded is not None
    assert np.array_equal(val.demanded, ds.demanded[667:])
    assert train.meta["split"] == {"label": "train", "start": 0, "stop": 667}
    assert val.meta["split"] == {"label": "validation", "start": 667, "stop": 1334}
    assert train.meta["n_samples"] == val.meta["n_samples"] == 667
    assert "split" not in ds.meta and len(ds) == 1334
    train.states[0, 0] = 123.0  # copies, not views
    assert ds.states[0, 0] != 123.0


def test_split_fraction() -> None:
    ds = make_dataset(n=1334)
    train, val = split_dataset(ds, 0.3)
    assert (len(train), len(val)) == (400, 934)
    assert train.t[-1] + 1.5 == val.t[0]


@pytest.mark.parametrize("fraction", [0.0, 1.0, -0.1, 1.5, float("nan")])
def test_split_rejects_bad_fraction(fraction: float) -> None:
    with pytest.raises(ValueError, match="fraction must be in"):
        split_dataset(make_dataset(), fraction)


def test_split_parts_save_and_load(tmp_path: Path) -> None:
    train, val = split_dataset(make_dataset(n=101))
    val.meta["name"] = "demo_val"
    back = load_dataset(save_dataset(val, tmp_path))
    assert_same_arrays(val, back)
    assert back.meta["split"]["label"] == "validation" and back.meta["n_samples"] == len(val)


# ---------------------------------------------------------------- 7. determinism

def test_arrays_sha256_determinism() -> None:
    a = make_dataset().arrays()
    b = {k: v.copy() for k, v in reversed(list(a.items()))}
    assert arrays_sha256(a) == arrays_sha256(b)
    b["states"][7, 3] = np.nextafter(b["states"][7, 3], np.inf)
    assert arrays_sha256(a) != arrays_sha256(b)
    assert arrays_sha256(a) != arrays_sha256({**a, "t": a["t"].astype(np.float32)})
    assert arrays_sha256(a) != arrays_sha256({k: v for k, v in a.items() if k != "demanded"})
    assert re.fullmatch(r"[0-9a-f]{64}", arrays_sha256(a))


def test_saving_twice_gives_same_checksum(tmp_path: Path) -> None:
    save_dataset(make_dataset(), tmp_path / "one")
    save_dataset(make_dataset(), tmp_path / "two")
    first, second = read_meta(tmp_path / "one" / "demo.npz"), read_meta(tmp_path / "two" / "demo.npz")
    assert first["arrays_sha256"] == second["arrays_sha256"]
    assert (tmp_path / "one" / "demo.json").read_bytes() == (tmp_path / "two" / "demo.json").read_bytes()


def test_atomic_write_gives_usual_permissions(tmp_path: Path) -> None:
    """Files written atomically get 0666 minus the umask, not mkstemp's private 0600."""
    import os

    from remus_env.files import atomic_write

    old = os.umask(0o022)
    try:
        atomic_write(tmp_path / "a.txt", lambda f: f.write(b"x"))
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "a.txt").read_bytes() == b"x"
