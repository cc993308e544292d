"""MATLAB ``.mat`` logs: v4/v5/v7 through :func:`scipy.io.loadmat`, v7.3 (HDF5) through h5py.

:func:`read_mat` returns one :class:`~remus_io.series.Series` per requested key, all stamped by
the time variable. The version is detected from the file: an HDF5 signature at byte 512 (where
MATLAB puts it after its 512-byte text header) or at byte 0 means v7.3, anything else is read
by scipy. Decisions:

- A key names a variable (``"u"``), a field of a struct (``"nav.u"``, nested ``"s.a.b"``), or a
  column of a 2-D numeric array: ``"pose[:, 2]"`` (0-based, as in Python; spaces optional).
  A vector (1-D, ``n x 1`` or ``1 x n``) is used as is; a 2-D array without a column index is
  an error that tells the columns to use.
- The time variable is a key like the others (a vector, or a column), in ``time_unit`` (s, ms,
  us, ns); MATLAB ``datenum`` days are not converted (give seconds).
- Every requested series must have as many samples as the time vector (a MAT file holds
  synchronous arrays; channels at other rates go in other files or a bag).
- v7.3 stores arrays transposed (MATLAB is column-major): they are transposed back, so keys
  mean the same in both versions. Only numeric and logical data are read.
- ``keys=None`` returns every numeric vector and every column of every 2-D array (and the
  same inside structs) as long as the time vector; others (a table of settings) are left out.
"""

from __future__ import annotations

import importlib
import os
import re
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from remus_env.limits import check_allocation

from .mapping import LogError
from .series import Series
from .units import FACTORS

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_KEY = re.compile(r"^\s*([A-Za-z_][\w.]*)\s*(?:\[\s*:\s*,\s*(\d+)\s*\])?\s*$")


def is_mat73(path: "str | os.PathLike[str]") -> bool:
    """Whether ``path`` is a MATLAB v7.3 (HDF5) file."""
    with open(path, "rb") as f:
        head = f.read(520)
    return head[:8] == HDF5_SIGNATURE or head[512:520] == HDF5_SIGNATURE


def read_mat(path: "str | os.PathLike[str]", time: str = "t", time_unit: str = "s",
             keys: "list[str] | None" = None) -> dict[str, Series]:
    """The requested variables of a MAT file as series stamped by its ``time`` variable.

    :param path: the ``.mat`` file
    :param time: the key of the time stamps
    :param time_unit: their unit (s, ms, us, ns)
    :param keys: the keys to read (module docstring); ``None``: every numeric vector and column
    :raises LogError: for a missing or unreadable file, a missing variable or field, a column out
        of range, a non-numeric variable, lengths that differ from the time vector
    """
    p = Path(path)
    where = f"log {p}"
    if not p.is_file():
        raise LogError(f"{where}: file not found" if not p.exists() else f"{where}: not a regular file")
    if time_unit not in FACTORS["time"]:
        raise LogError(f"{where}: time unit {time_unit!r} is not one of {list(FACTORS['time'])}")
    needed = None if keys is None else [time, *keys]
    tree = _load73(p, where, needed) if is_mat73(p) else _load5(p, where, needed)
    stamps = _resolve(tree, time, where) * FACTORS["time"][time_unit]
    listing = keys is None
    if keys is None:
        keys = [k for k in _all_keys(tree) if k != time]
    out: dict[str, Series] = {}
    for key in keys:
        if key == time:
            continue
        values = _resolve(tree, key, where)
        if listing and values.size != stamps.size:
            continue  # not a series of this time vector (a table, a setting)
        if values.size != stamps.size:
            raise LogError(f"{where}: {key!r} has {values.size} samples but the time variable {time!r} has "
                           f"{stamps.size}")
        out[key] = Series(key, stamps, values)
    return out


def _variables(keys: "list[str] | None") -> "set[str] | None":
    """The top-level variable names ``keys`` address (None: every variable)."""
    if keys is None:
        return None
    return {m.group(1).split(".")[0] for m in map(_KEY.match, keys) if m}


def _check_size(nbytes: float, what: str, where: str) -> None:
    check_allocation(nbytes, f"{where}: reading {what}", "map fewer or smaller variables", LogError)


def _load5(p: Path, where: str, keys: "list[str] | None" = None) -> dict[str, Any]:
    """The variables of a v4-v7 file that ``keys`` address (all for None), their declared sizes
    checked against the memory budget first (:func:`_v5_headers`), then read by
    :func:`scipy.io.loadmat` with ``variable_names`` (the others are skipped, never decompressed)."""
    from scipy.io import loadmat, whosmat
    from scipy.io.matlab import matfile_version

    names = _variables(keys)
    try:
        if matfile_version(p)[0] == 1:  # v5-v7: headers only, compressed variables not decompressed
            listing = _v5_headers(p)
        else:  # v4: never compressed
            listing = [(name, shape, 8) for name, shape, _ in whosmat(p)]
        for name, shape, itemsize in listing:
            if names is None or name in names:
                _check_size(float(np.prod(shape, dtype=np.float64)) * itemsize, f"variable {name!r} "
                            f"({'x'.join(map(str, shape))})", where)
        present = {name for name, _, _ in listing}
        wanted = None if names is None else sorted(names & present)
        data = loadmat(p, simplify_cells=True, variable_names=wanted) if wanted != [] else {}
    except LogError:
        raise
    except Exception as e:  # noqa: BLE001 - scipy raises many kinds on a damaged file
        raise LogError(f"{where}: cannot be read as a MAT file ({type(e).__name__}: {str(e)[:200]})") from None
    tree = {k: v for k, v in data.items() if not k.startswith("__")}
    for name in present - set(tree):  # named in the error messages, never read
        tree.setdefault(name, _UNREAD)
    return tree


#: bytes per element of the MATLAB numeric classes (mxDOUBLE_CLASS = 6 ... mxUINT64_CLASS = 15)
_ITEMSIZE = {6: 8, 7: 4, 8: 1, 9: 1, 10: 2, 11: 2, 12: 4, 13: 4, 14: 8, 15: 8}
_MI_COMPRESSED, _MI_MATRIX = 15, 14


def _v5_headers(p: Path) -> "list[tuple[str, tuple[int, ...], float]]":
    """(name, dimensions, bytes per element) of every top-level variable of a v5-v7 MAT file,
    read from the element headers alone: a compressed variable's first kilobyte is decompressed,
    never the rest. Hand-written because :func:`scipy.io.whosmat` decompresses every compressed
    variable whole (a 5 kB file can declare gigabytes of zeros). A struct, cell or other
    non-numeric class counts its stored bytes per element (an estimate).

    :raises ValueError: for headers that are not MAT v5 elements
    """
    import struct
    import zlib

    out: "list[tuple[str, tuple[int, ...], float]]" = []
    with open(p, "rb") as f:
        head = f.read(128)
        e = "<" if head[126:128] == b"IM" else ">"
        while True:
            tag = f.read(8)
            if len(tag) < 8:
                return out
            typ, n = struct.unpack(e + "II", tag)
            if typ >> 16:  # a small element: its data is in the tag
                continue
            start = f.tell()
            if typ == _MI_COMPRESSED:
                body = zlib.decompressobj().decompress(f.read(min(n, 1 << 16)), 1024)
            elif typ == _MI_MATRIX:
                body = tag + f.read(min(n, 1024))
            else:
                body = b""
            if len(body) >= 8 and struct.unpack(e + "I", body[:4])[0] == _MI_MATRIX:
                out.append(_matrix_header(body, e, n))
            f.seek(start + n + (0 if typ == _MI_COMPRESSED else (-n) % 8))


def _matrix_header(b: bytes, e: str, stored: int) -> "tuple[str, tuple[int, ...], float]":
    """(name, dimensions, bytes per element) of the miMATRIX element at the start of ``b``."""
    import struct

    pos = 8
    flags_type, flags_n = struct.unpack(e + "II", b[pos:pos + 8])
    cls = struct.unpack(e + "I", b[pos + 8:pos + 12])[0] & 0xFF
    pos += 8 + flags_n + (-flags_n) % 8
    dims_type, dims_n = struct.unpack(e + "II", b[pos:pos + 8])
    dims = struct.unpack(e + f"{dims_n // 4}i", b[pos + 8:pos + 8 + dims_n - dims_n % 4])
    pos += 8 + dims_n + (-dims_n) % 8
    first = struct.unpack(e + "I", b[pos:pos + 4])[0]
    if first >> 16:  # the name in the small-element format
        name = b[pos + 4:pos + 4 + (first >> 16)]
    else:
        size = struct.unpack(e + "I", b[pos + 4:pos + 8])[0]
        name = b[pos + 8:pos + 8 + size]
    count = max(1.0, float(np.prod(dims, dtype=np.float64)))
    return name.decode("latin-1"), tuple(int(d) for d in dims), _ITEMSIZE.get(cls, stored / count)


class _Unread:
    """A variable of the file that no key addresses: listed (for the messages), never read."""

    def __repr__(self) -> str:
        return "<not read>"


_UNREAD = _Unread()


def _load73(p: Path, where: str, keys: "list[str] | None" = None) -> dict[str, Any]:
    """The tree of a v7.3 (HDF5) file: every group and dataset name, but only the datasets that
    ``keys`` address are read (all for None), each after its declared size is checked against the
    memory budget. Soft and external links are never followed: a key that addresses one is an
    error; others are listed only."""
    try:
        h5py: Any = importlib.import_module("h5py")  # untyped: no stubs
    except ImportError:
        raise LogError(f"{where}: is a MATLAB v7.3 (HDF5) file; reading it needs h5py: "
                       f'pip install "remus100-gym[import]"') from None
    wanted = None if keys is None else [m.group(1).split(".") for m in map(_KEY.match, keys) if m]

    def needed(path: "list[str]") -> bool:
        return wanted is None or any(w[:len(path)] == path or path[:len(w)] == w for w in wanted)

    def walk(group: Any, path: "list[str]") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k in group:
            if not isinstance(k, str) or k.startswith("#"):  # MATLAB's own #refs#; a name that is not text
                continue
            here = [*path, k]
            link = group.get(k, getlink=True)
            if isinstance(link, (h5py.SoftLink, h5py.ExternalLink)):
                if needed(here) and wanted is not None:
                    kind = "a soft" if isinstance(link, h5py.SoftLink) else "an external"
                    raise LogError(f"{where}: {'.'.join(here)!r} is {kind} link; only data stored in the file "
                                   f"itself is read")
                continue
            node = group[k]
            if isinstance(node, h5py.Group):
                out[k] = walk(node, here)
            elif not isinstance(node, h5py.Dataset) or not needed(here):  # a committed datatype: no data
                out[k] = _UNREAD
            else:
                _check_size(float(np.prod(node.shape, dtype=np.float64)) * node.dtype.itemsize,
                            f"variable {'.'.join(here)!r} ({node.dtype}, {'x'.join(map(str, node.shape))})", where)
                a = node[()]
                out[k] = a.T if isinstance(a, np.ndarray) and a.ndim == 2 else a  # MATLAB is column-major
        return out

    try:
        with h5py.File(p, "r") as f:
            return walk(f, [])
    except LogError:
        raise
    except Exception as e:  # noqa: BLE001 - h5py raises many kinds on a damaged file
        raise LogError(f"{where}: cannot be read as a MATLAB v7.3 file ({type(e).__name__}: {str(e)[:200]})") from None


def _resolve(tree: dict[str, Any], key: str, where: str) -> np.ndarray:
    """The 1-D float64 values that ``key`` addresses in ``tree``."""
    m = _KEY.match(key)
    if not m:
        raise LogError(f"{where}: {key!r} is not a variable, struct field (s.f) or column (v[:, j]) key")
    path, col = m.group(1).split("."), m.group(2)
    node: Any = tree
    for depth, part in enumerate(path):
        if not isinstance(node, dict) or part not in node:
            here = ".".join(path[:depth]) or "the file"
            have = sorted(node) if isinstance(node, dict) else []
            raise LogError(f"{where}: no variable {'.'.join(path[:depth + 1])!r} ({here} holds: "
                           f"{', '.join(have[:60]) or 'nothing addressable'})")
        node = node[part]
    if isinstance(node, dict):
        raise LogError(f"{where}: {m.group(1)!r} is a struct; address a field: "
                       f"{', '.join(m.group(1) + '.' + k for k in list(node)[:20])}")
    a = np.asarray(node)
    if isinstance(node, _Unread) or a.dtype.kind not in "fiub":
        raise LogError(f"{where}: {m.group(1)!r} is not numeric ({'not read' if isinstance(node, _Unread) else a.dtype})")
    a = a.astype(np.float64)
    if a.ndim == 2 and 1 in a.shape and col is None:
        a = a.reshape(-1)
    if col is not None:
        if a.ndim != 2:
            raise LogError(f"{where}: {key!r}: {m.group(1)!r} has shape {a.shape}, not a 2-D array")
        j = int(col)
        if j >= a.shape[1]:
            raise LogError(f"{where}: {key!r}: {m.group(1)!r} has {a.shape[1]} columns (0-based index "
                           f"0..{a.shape[1] - 1})")
        return np.ascontiguousarray(a[:, j])
    if a.ndim == 0:
        raise LogError(f"{where}: {key!r} is a scalar, not a series")
    if a.ndim != 1:
        raise LogError(f"{where}: {key!r} has shape {a.shape}; address a column: {key}[:, 0] .. "
                       f"{key}[:, {a.shape[1] - 1}]" if a.ndim == 2 else f"{where}: {key!r} has shape {a.shape}")
    return a


def _all_keys(tree: dict[str, Any], prefix: str = "") -> Iterator[str]:
    for k, v in tree.items():
        if isinstance(v, dict):
            yield from _all_keys(v, f"{prefix}{k}.")
            continue
        a = np.asarray(v)
        if a.dtype.kind not in "fiub" or a.ndim == 0:
            continue
        if a.ndim == 1 or (a.ndim == 2 and 1 in a.shape):
            yield prefix + k
        elif a.ndim == 2:
            yield from (f"{prefix}{k}[:, {j}]" for j in range(a.shape[1]))
