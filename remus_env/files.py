"""Generic file helpers shared by every layer: atomic writes, figure files, machine information.

Nothing here knows about vehicles or models; :mod:`remus_env.dataset`,
:mod:`surrogates.persistence` and the application layer (:mod:`remus_app`) all write through
:func:`atomic_write`, so a crash mid-write leaves the previous file whole.
"""

from __future__ import annotations

import os
import platform
import tempfile
from pathlib import Path
from typing import IO, Any, Callable


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: "str | os.PathLike[str]", write: Callable[[IO[bytes]], Any]) -> None:
    """Write a file through ``write(fileobj)`` to a temporary name in the same folder, fsync
    it and rename it into place: readers see the old file or the whole new one, never a part."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual permissions
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_figure(fig: Any, path: "str | os.PathLike[str]", dpi: int = 100) -> Path:
    """Save a matplotlib figure as PNG atomically (temporary file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: fig.savefig(f, dpi=dpi, format="png"))
    return path


def machine_info() -> dict[str, Any]:
    """Where the numbers were measured: platform, Python, cores, memory, torch and its threads."""
    info: dict[str, Any] = {"platform": platform.platform(), "python": platform.python_version(),
                            "cpu_count": os.cpu_count(), "processor": platform.processor() or platform.machine()}
    try:
        import torch  # optional: the simulator does not need it
    except ImportError:
        pass
    else:
        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
    try:
        with open("/proc/meminfo") as f:
            info["memory_gib"] = round(int(f.readline().split()[1]) / 2 ** 20, 1)
    except OSError:
        pass
    return info
