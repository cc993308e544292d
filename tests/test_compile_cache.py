"""The numba compile cache: the fallback directory of a read-only install, and the one stderr
line when a kernel of the project is compiled (none when it comes from the cache)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from remus_env import compile_cache

ROOT = Path(__file__).resolve().parents[1]
NOTICE = "remus100-gym: compiling the numba kernels"
#: compiles (or loads) one small kernel of the package
SNIPPET = ("import numpy as np; from remus_env.vehicle_env import _all_rows_finite; "
           "assert _all_rows_finite(np.zeros((2, 3)))")


def test_fallback_dir_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache.fallback_dir() == tmp_path / "remus100-gym" / "numba"
    monkeypatch.setenv("XDG_CACHE_HOME", "")
    assert compile_cache.fallback_dir() == Path.home() / ".cache" / "remus100-gym" / "numba"


def test_configure_points_a_read_only_install_at_the_fallback(monkeypatch, tmp_path):
    import numba

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setattr(numba.config, "CACHE_DIR", numba.config.CACHE_DIR)
    unwritable = tmp_path / "a-file"  # no __pycache__ can be made under a file, even by root
    unwritable.write_text("")
    assert compile_cache.configure(unwritable) == str(tmp_path / "xdg" / "remus100-gym" / "numba")
    assert os.environ["NUMBA_CACHE_DIR"] == numba.config.CACHE_DIR == str(tmp_path / "xdg" / "remus100-gym" / "numba")


def test_configure_leaves_a_writable_install_and_a_given_dir_alone(monkeypatch, tmp_path):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert compile_cache.configure(tmp_path) is None
    assert "NUMBA_CACHE_DIR" not in os.environ
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    unwritable = tmp_path / "a-file"
    unwritable.write_text("")
    assert compile_cache.configure(unwritable) is None
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "mine")


def _run(cache: Path) -> str:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", SNIPPET], env=env, capture_output=True, text=True, timeout=300,
                          check=True)
    return done.stderr


def test_one_line_on_a_compile_none_from_the_cache(tmp_path):
    cold = _run(tmp_path / "cache")
    assert cold.count(NOTICE) == 1, cold
    assert str(tmp_path / "cache") in cold
    warm = _run(tmp_path / "cache")
    assert NOTICE not in warm, warm
    assert any((tmp_path / "cache").rglob("*.nbi"))  # numba's cache index was written there
