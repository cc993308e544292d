"""Where the compiled kernels are cached, and the one line that says when they are compiled.

Every numba kernel of the project is compiled with ``cache=True``: the first process that
needs one compiles it (about 15-45 s for the simulator's, once) and later processes load it
from the cache in milliseconds. numba keeps the cache in ``__pycache__`` beside the sources;
for an install whose package directory is not writable (a system or read-only install) and no
``NUMBA_CACHE_DIR`` given, :func:`configure` points numba at
``$XDG_CACHE_HOME/remus100-gym/numba`` (``~/.cache/remus100-gym/numba`` by default) before any
kernel of the package is defined. ``NUMBA_CACHE_DIR`` overrides both (it then holds every
cached numba function of the process, as numba documents).

:func:`announce_compiles` prints one line on stderr when the first kernel of the project has
to be compiled in a process (a cold or stale cache), nothing when every kernel comes from
the cache: numba's ``numba:compile`` event fires only on a cache miss.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

#: the packages whose kernels :func:`announce_compiles` reports
PACKAGES = ("remus_env", "surrogates", "remus_control")


def fallback_dir() -> Path:
    """``$XDG_CACHE_HOME/remus100-gym/numba`` (``~/.cache`` when XDG_CACHE_HOME is unset or empty)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "remus100-gym" / "numba"


def _writable(directory: Path) -> bool:
    """Whether numba can write its cache beside the sources in ``directory`` (tried, as numba
    does: permissions alone do not tell for root or a read-only mount)."""
    cache = directory / "__pycache__"
    try:
        cache.mkdir(exist_ok=True)
        with tempfile.TemporaryFile(dir=cache):
            pass
    except OSError:
        return False
    return True


def configure(package_dir: "str | Path") -> "str | None":
    """Point numba's cache at :func:`fallback_dir` when ``NUMBA_CACHE_DIR`` is unset and
    ``package_dir`` is not writable; returns the cache directory set, or None (numba's
    default, or the user's ``NUMBA_CACHE_DIR``). Call before the package defines a kernel."""
    if os.environ.get("NUMBA_CACHE_DIR") or _writable(Path(package_dir)):
        return None
    target = str(fallback_dir())
    os.environ["NUMBA_CACHE_DIR"] = target  # read by numba's config, now and on every reload
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba was imported first: its config has already read the environment
        config.CACHE_DIR = target  # type: ignore[attr-defined]
    return target


def _notice(data: dict) -> None:
    """The compile notice, printed once per process for the first kernel of :data:`PACKAGES`."""
    global _ANNOUNCED
    func = getattr(data.get("dispatcher"), "py_func", None)
    if _ANNOUNCED or (getattr(func, "__module__", None) or "").split(".")[0] not in PACKAGES:
        return
    _ANNOUNCED = True
    where = os.environ.get("NUMBA_CACHE_DIR") or "__pycache__ beside the package's sources"
    print(f"remus100-gym: compiling the numba kernels (once, about 15-45 s; cached in {where})",
          file=sys.stderr, flush=True)


def announce_compiles() -> None:
    """Register the one-line compile notice with numba's ``numba:compile`` event (once)."""
    global _REGISTERED
    if _REGISTERED:
        return
    from numba.core import event

    class CompileNotice(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            _notice(ev.data)

        def on_end(self, ev: event.Event) -> None:
            pass

    event.register("numba:compile", CompileNotice())
    _REGISTERED = True


_REGISTERED = False
_ANNOUNCED = False
