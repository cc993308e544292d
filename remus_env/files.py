"""Generic file helpers shared by every layer: atomic writes, figure files, machine information.

Nothing here knows about vehicles or models; :mod:`remus_env.dataset`,
:mod:`surrogates.persistence` and the application layer (:mod:`remus_app`) all write through
:func:`atomic_write`, so a crash mid-write leaves the previous file whole. A file that only means
something together with its JSON sidecar (a dataset's ``.npz``, a model's ``tensors.pt``) is
written with :func:`atomic_write_pair`, which keeps the previous data file until the new sidecar
is in place; :func:`previous_version` lets a loader recognise, and recover from, an interrupted
overwrite.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Callable, Iterator, Sequence

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: pairs are written unlocked
    fcntl = None  # type: ignore[assignment]

import numpy as np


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


#: age [s] beyond which a temporary file of :func:`atomic_write_pair` is taken for the remains
#: of a killed write (a write of these files takes seconds)
STALE_SECONDS = 600.0


def previous_version(data: "str | os.PathLike[str]") -> "Path | None":
    """The copy of ``data`` that :func:`atomic_write_pair` keeps while it overwrites the pair
    (``.NAME.previous`` beside it), or ``None`` when there is none. A loader whose data file does
    not match its sidecar and finds this copy knows that an overwrite was interrupted between the
    two renames: the copy is the data that the (old) sidecar describes."""
    backup = _backup_path(Path(data))
    return backup if backup.is_file() else None


def _backup_path(data: Path) -> Path:
    return data.with_name(f".{data.name}.previous")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover  (platforms without directory file descriptors)
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _write_temporary(path: Path, write: Callable[[IO[bytes]], Any]) -> str:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp


@contextmanager
def pair_lock(data: "str | os.PathLike[str]", exclusive: bool = True) -> Iterator[None]:
    """Hold the advisory lock (:func:`fcntl.flock`) of the folder holding the pair whose data file
    is ``data``: exclusive for a writer (:func:`atomic_write_pair` takes it around its backup
    rotation and renames, so concurrent writers of one name take turns), shared for a reader (the
    loaders take it around reading both files, so no writer replaces the pair between the two
    reads). The lock is on the folder itself, so it adds no file and a loader changes nothing on
    disk; where it cannot be taken (a platform without :mod:`fcntl`, a file system without
    ``flock``) the block runs unlocked, as before locks existed.

    :param data: the pair's data file
    :param exclusive: a writer's lock (True) or a reader's (False)
    """
    fd = -1
    if fcntl is not None:
        try:
            fd = os.open(Path(data).parent, os.O_RDONLY)
        except OSError:
            fd = -1
    if fd >= 0:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        except OSError:  # pragma: no cover - a file system without flock
            os.close(fd)
            fd = -1
    try:
        yield
    finally:
        if fd >= 0:
            os.close(fd)  # releases the lock


def atomic_write_pair(data: "str | os.PathLike[str]", write_data: Callable[[IO[bytes]], Any],
                      sidecar: "str | os.PathLike[str]", write_sidecar: Callable[[IO[bytes]], Any]) -> None:
    """Write a data file and the JSON sidecar that describes it (its checksum) so that a crash
    at any point leaves a pair that loads with its right content: the old pair, or the new one.

    1. both files are written and fsynced under temporary names;
    2. the current data file, if any, is hard-linked (copied where links fail) to
       :func:`previous_version`'s name;
    3. the data file, then the sidecar are renamed into place (the sidecar's rename commits);
    4. the previous copy is removed.

    A crash between the two renames leaves the new data beside the old sidecar *and* the old
    data under the previous-version name; the loaders find it there and say "interrupted write".
    Temporary files of an earlier killed write (``.NAME.*.tmp`` older than
    :data:`STALE_SECONDS`: a younger one may belong to another process writing the same pair
    right now) are removed first. Steps 2-4 run under :func:`pair_lock` (the folder's lock), so
    concurrent writers of one pair (threads or processes) take turns: each keeps the backup to
    itself, every save succeeds (or raises its own ``OSError``) and the last one's pair stands."""
    data, sidecar = Path(data), Path(sidecar)
    tmp_data = _write_temporary(data, write_data)
    try:
        tmp_sidecar = _write_temporary(sidecar, write_sidecar)
    except BaseException:
        os.unlink(tmp_data)
        raise
    try:
        with pair_lock(data):
            _replace_pair(data, sidecar, tmp_data, tmp_sidecar)
    except BaseException:
        for tmp in (tmp_data, tmp_sidecar):
            if os.path.exists(tmp):
                os.unlink(tmp)
        raise


def _replace_pair(data: Path, sidecar: Path, tmp_data: str, tmp_sidecar: str) -> None:
    """Steps 2-4 of :func:`atomic_write_pair` (the caller holds the pair's lock and removes the
    temporary files if this raises)."""
    now = time.time()
    for stale in (*data.parent.glob(f".{data.name}.*.tmp"), *sidecar.parent.glob(f".{sidecar.name}.*.tmp")):
        try:
            if now - stale.stat().st_mtime > STALE_SECONDS:
                stale.unlink()
        except OSError:  # removed meanwhile by its own writer
            pass
    backup = _backup_path(data)
    backup.unlink(missing_ok=True)
    if data.is_file() and sidecar.is_file():
        try:
            os.link(data, backup)
        except OSError:  # a file system without hard links
            shutil.copy2(data, backup)
    os.replace(tmp_data, data)
    os.replace(tmp_sidecar, sidecar)
    _fsync_dir(data.parent)
    backup.unlink(missing_ok=True)


def same_file(a: "str | os.PathLike[str]", b: "str | os.PathLike[str]") -> bool:
    """Whether ``a`` and ``b`` name the same file: :func:`os.path.samefile` where both exist (so a
    hard link or a symbolic link counts), else their resolved absolute paths are equal."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return os.path.realpath(a) == os.path.realpath(b)


def clash(outputs: "Sequence[str | os.PathLike[str]]",
          inputs: "Sequence[str | os.PathLike[str]]") -> "tuple[Path, Path, bool] | None":
    """The first ``(output, other, other_is_input)`` where a file a command is about to write is one of its
    ``inputs`` (or lies inside an input folder, such as a bag), or is another of its ``outputs``;
    ``None`` when every output is distinct from everything else. A command calls this before it
    writes, so that no output destroys an input or another output of the same run.

    :param outputs: the files the command writes
    :param inputs: the files (or folders) it reads
    """
    outs = [Path(p) for p in outputs]
    for i, out in enumerate(outs):
        for other in outs[:i]:
            if same_file(out, other):
                return out, other, False
        for src in map(Path, inputs):
            if same_file(out, src) or (src.is_dir() and Path(os.path.realpath(out)).is_relative_to(os.path.realpath(src))):
                return out, src, True
    return None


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


# ----------------------------------------------------------------------------- strict JSON
def finite(x: Any) -> Any:
    """``x`` with every non-finite float replaced by None, numpy scalars and arrays turned into
    Python numbers and lists, tuples into lists (JSON without NaN/Infinity: Python's :mod:`json`
    writes ``NaN`` and ``Infinity`` by default, which strict parsers such as ``jq`` reject; a
    diverged free run's metrics become ``null`` beside the word that says so).

    :param x: a JSON-like document (dicts, lists, numbers, strings, numpy values)
    """
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return finite(x.tolist())
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite(v) for v in x]
    return x


def dumps(doc: Any) -> str:
    """Strict JSON text of ``doc`` (see :func:`finite`), indented, with a final newline.

    :param doc: the document
    """
    return json.dumps(finite(doc), indent=2, allow_nan=False) + "\n"


def write_json(path: "str | os.PathLike[str]", doc: Any) -> None:
    """Write :func:`dumps` ``(doc)`` to ``path`` atomically (:func:`atomic_write`).

    :param path: the file
    :param doc: the document
    """
    data = dumps(doc).encode()
    atomic_write(path, lambda f: f.write(data))
