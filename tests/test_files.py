"""remus_env.files: the pair writer keeps a loadable pair whatever rename a crash interrupts."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest

from remus_env import files
from remus_env.files import atomic_write_pair, previous_version


def _write(data: bytes, sidecar: bytes, folder: Path) -> None:
    atomic_write_pair(folder / "a.npz", lambda f: f.write(data), folder / "a.json", lambda f: f.write(sidecar))


def _crash_at_replace(monkeypatch: pytest.MonkeyPatch, n: int) -> None:
    """Make the n-th ``os.replace`` (1-based) of the next write raise, as a crash there would."""
    real = os.replace
    calls = {"n": 0}

    def replace(src: Any, dst: Any) -> None:
        calls["n"] += 1
        if calls["n"] == n:
            raise OSError("simulated crash")
        real(src, dst)

    monkeypatch.setattr(files.os, "replace", replace)


def test_pair_overwrite_leaves_only_the_pair(tmp_path: Path) -> None:
    _write(b"old", b"old-sidecar", tmp_path)
    _write(b"new", b"new-sidecar", tmp_path)
    assert (tmp_path / "a.npz").read_bytes() == b"new"
    assert (tmp_path / "a.json").read_bytes() == b"new-sidecar"
    assert previous_version(tmp_path / "a.npz") is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "a.npz"]


def test_crash_before_the_data_rename_keeps_the_old_pair(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _write(b"old", b"old-sidecar", tmp_path)
    _crash_at_replace(monkeypatch, 1)
    with pytest.raises(OSError, match="simulated crash"):
        _write(b"new", b"new-sidecar", tmp_path)
    assert (tmp_path / "a.npz").read_bytes() == b"old"
    assert (tmp_path / "a.json").read_bytes() == b"old-sidecar"
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*.tmp"))


def test_crash_between_the_renames_keeps_the_previous_data(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # guards the loss of the previous version: new data beside the old sidecar, old data gone
    _write(b"old", b"old-sidecar", tmp_path)
    _crash_at_replace(monkeypatch, 2)
    with pytest.raises(OSError, match="simulated crash"):
        _write(b"new", b"new-sidecar", tmp_path)
    assert (tmp_path / "a.json").read_bytes() == b"old-sidecar"
    assert (tmp_path / "a.npz").read_bytes() == b"new"
    prev = previous_version(tmp_path / "a.npz")
    assert prev is not None and prev.read_bytes() == b"old"
    monkeypatch.undo()
    _write(b"newer", b"newer-sidecar", tmp_path)  # the next complete write clears the copy
    assert previous_version(tmp_path / "a.npz") is None
    assert (tmp_path / "a.npz").read_bytes() == b"newer"


def test_stale_temporaries_of_a_killed_write_are_removed(tmp_path: Path) -> None:
    old = time.time() - files.STALE_SECONDS - 60
    for name in (".a.npz.abc123.tmp", ".a.json.def456.tmp"):
        (tmp_path / name).write_bytes(b"partial")
        os.utime(tmp_path / name, (old, old))
    (tmp_path / ".a.npz.young.tmp").write_bytes(b"another writer's, in progress")
    _write(b"new", b"new-sidecar", tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".a.npz.young.tmp", "a.json", "a.npz"]


def test_first_write_failing_in_the_writer_leaves_nothing(tmp_path: Path) -> None:
    def broken(f: Any) -> None:
        f.write(b"half")
        raise RuntimeError("writer failed")

    with pytest.raises(RuntimeError):
        atomic_write_pair(tmp_path / "a.npz", lambda f: f.write(b"x"), tmp_path / "a.json", broken)
    assert list(tmp_path.iterdir()) == []
