"""The Python API: :func:`import_log` (a log file -> a :class:`~remus_env.dataset.Dataset`) and
:func:`export_dataset` (a dataset -> CSV, MAT or a ROS 2 bag).

The format comes from the path unless given (:func:`detect_format`): ``.csv``, ``.tsv``,
``.txt`` -> ``"csv"`` (:func:`remus_io.tabular.read_table`); ``.mat`` -> ``"mat"``
(:func:`remus_io.matlab.read_mat`); ``.db3``, ``.mcap`` or a folder (a ROS 2 bag directory) ->
``"bag"`` (:func:`remus_io.bag.read_bag`, imported only then). The reader is asked for the
mapping's source keys only, the series go through :func:`remus_io.timeline.build_dataset`, and
the provenance is added to ``meta["import"]``: ``file`` (the absolute path), ``sha256`` (of the
file; of a bag folder: over its files' relative names and bytes, in sorted order), ``format``,
``mapping`` and ``report`` (the timeline's). The dataset name defaults to the file's stem.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

from remus_env.dataset import Dataset

from .mapping import LogError, Mapping, as_mapping
from .series import Series
from .timeline import build_dataset

FORMATS = ("csv", "mat", "bag")
#: file extensions of each format (a folder is a bag)
EXTENSIONS = {".csv": "csv", ".tsv": "csv", ".txt": "csv", ".mat": "mat", ".db3": "bag", ".mcap": "bag"}


def detect_format(path: "str | os.PathLike[str]") -> str:
    """The format of ``path`` from its extension (a folder: ``"bag"``).

    :raises LogError: for an extension that names no format
    """
    p = Path(path)
    if p.is_dir():
        return "bag"
    fmt = EXTENSIONS.get(p.suffix.lower())
    if fmt is None:
        raise LogError(f"log {p}: cannot tell the format from the extension {p.suffix!r} "
                       f"(known: {', '.join(EXTENSIONS)} or a bag folder); give the format")
    return fmt


def file_sha256(path: "str | os.PathLike[str]") -> str:
    """SHA-256 of a file, or of a folder's files (relative names and bytes, sorted)."""
    p = Path(path)
    h = hashlib.sha256()
    files = sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]
    for q in files:
        if p.is_dir():
            h.update(str(q.relative_to(p)).encode() + b"\0")
        with open(q, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def read_log(path: "str | os.PathLike[str]", mapping: Mapping, format: "str | None" = None) -> dict[str, Series]:
    """The raw series of the keys ``mapping`` needs from the log at ``path``.

    :param path: the log file (or bag folder)
    :param mapping: the mapping
    :param format: one of :data:`FORMATS` (default: :func:`detect_format`)
    :raises LogError: for an unknown format or whatever the reader refuses
    """
    fmt = format or detect_format(path)
    if fmt == "csv":
        from .tabular import read_table

        return read_table(path, mapping.time_from, mapping.time_unit, columns=mapping.sources())
    if fmt == "mat":
        from .matlab import read_mat

        return read_mat(path, mapping.time_from, mapping.time_unit, keys=mapping.sources())
    if fmt == "bag":
        from .bag import read_bag

        return read_bag(path, mapping.sources())
    raise LogError(f"log {path}: unknown format {fmt!r} (one of {FORMATS})")


def import_log(path: "str | os.PathLike[str]", mapping: "Mapping | dict[str, Any] | str | os.PathLike[str]",
               format: "str | None" = None) -> Dataset:
    """Read, clean, align and resample a log into a schema-2 dataset (``source = "log"``).

    :param path: the log file (or bag folder)
    :param mapping: a :class:`~remus_io.mapping.Mapping`, its dict form or a TOML file
    :param format: one of :data:`FORMATS` (default: from the path)
    :raises LogError: (a ``ValueError``) for a file, mapping or data that cannot be imported;
        the message names the file and the problem
    """
    p = Path(path)
    m = as_mapping(mapping)
    if not p.exists():
        raise LogError(f"log {p}: file not found")
    fmt = format or detect_format(p)
    if fmt not in FORMATS:
        raise LogError(f"log {p}: unknown format {fmt!r} (one of {FORMATS})")
    series = read_log(p, m, fmt)
    ds = build_dataset(series, m, name=p.stem if p.is_file() else p.name, where=f"log {p}")
    ds.meta["import"] = {"file": str(p.resolve()), "sha256": file_sha256(p), "format": fmt,
                         **ds.meta["import"]}
    return ds


def export_dataset(ds: Dataset, path: "str | os.PathLike[str]", format: "str | None" = None,
                   angle_unit: str = "deg", mat_version: str = "5") -> Path:
    """Write ``ds`` as CSV (+ its mapping), MAT (+ its mapping) or a ROS 2 bag; returns the path written.

    :param ds: the dataset
    :param path: the file (a bag: the folder :func:`remus_io.bag.write_bag` creates, with its
        ``mapping.toml``)
    :param format: one of :data:`FORMATS` (default: from the extension; no extension: bag)
    :param angle_unit: CSV only: ``"deg"`` or ``"rad"``
    :param mat_version: MAT only: ``"5"`` or ``"7.3"``
    :raises ValueError: for an unknown format or option
    """
    p = Path(path)
    fmt = format or (EXTENSIONS.get(p.suffix.lower()) if p.suffix else "bag")
    if fmt == "csv":
        from .export import export_csv

        export_csv(ds, p, angle_unit=angle_unit, sep="\t" if p.suffix.lower() == ".tsv" else ",")
        return p
    if fmt == "mat":
        from .export import export_mat

        export_mat(ds, p, version=mat_version)
        return p
    if fmt == "bag":
        from .bag import write_bag

        write_bag(ds, p)
        return p
    raise ValueError(f"export {p}: unknown format {fmt!r} (one of {FORMATS})")
