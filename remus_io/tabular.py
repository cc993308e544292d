"""CSV/TSV logs: one header row, one row per time stamp, a time column and numeric channel columns.

:func:`read_table` reads the file with pandas and returns one :class:`~remus_io.series.Series`
per numeric column (every column but the time column), all with the time column's stamps in
seconds. Decisions:

- The separator is sniffed (pandas' Python engine with :class:`csv.Sniffer`) unless given;
  ``.tsv`` files default to a tab. Lines starting with ``#`` are comments.
- The first row must be a header: a first row made only of numbers is refused ("no header
  row"), since the mapping addresses columns by name.
- Empty cells and ``NaN``/``nan``/``NA`` are holes (NaN), which the timeline interpolates or
  splits at. Any other text in a column that is asked for (``columns``) is an error naming the
  column, the line and the text; columns not asked for that are not numeric are left out.
- The time column holds numbers in ``time_unit`` (s, ms, us, ns) or date-times
  (``2024-05-01T12:00:00.250``, anything :func:`pandas.to_datetime` reads; then ``time_unit``
  is ignored): the stamps are returned in seconds (date-times: since 1970-01-01 UTC). A row
  whose stamp is empty is kept with a NaN stamp (the timeline drops it and counts it).
"""

from __future__ import annotations

import csv
import importlib
import os
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from remus_env.limits import check_allocation

from .mapping import LogError
from .series import Series
from .units import FACTORS

#: the largest file read (a day at 100 Hz with 30 columns is about 2 GB: refuse silently huge reads)
MAX_TABLE_BYTES = 4 * 2 ** 30


#: what :func:`read_table` reckons a cell of the file costs in memory, as a multiple of its bytes
#: on disk (pandas holds every cell read as a Python string of about 50-60 bytes; a cell is at
#: least 2 bytes with its separator)
MEMORY_PER_BYTE = 40
#: the most columns :func:`read_table` converts when asked for every column (``columns=None``);
#: with ``columns`` given, a file may have any number: only those are read
MAX_ALL_COLUMNS = 1000
#: the separators :func:`read_table` sniffs from the header row (in this order of preference)
SEPARATORS = ",\t;| "


def read_table(path: "str | os.PathLike[str]", time: str = "t", time_unit: str = "s", sep: "str | None" = None,
               columns: "list[str] | None" = None) -> dict[str, Series]:
    """The numeric columns of a CSV/TSV log as series stamped by its ``time`` column.

    Only the time column and ``columns`` are read (the header names every column; the others
    are skipped by the parser, whatever their number). Before reading, the memory the read will
    take is estimated from the file's size and the share of the columns read
    (:data:`MEMORY_PER_BYTE`) and checked against the process's budget
    (:func:`remus_env.limits.check_allocation`). A UTF-8 byte-order mark before the header is
    dropped.

    :param path: the file
    :param time: the time column's name
    :param time_unit: its unit when numeric (s, ms, us, ns)
    :param sep: the separator (default: sniffed from the header row; tab for ``.tsv``)
    :param columns: the columns the mapping needs (each must exist and be numeric); ``None``:
        every numeric column
    :raises LogError: for a missing or unreadable file, no header (an empty, blank or
        comment-only file included), a missing or non-numeric column, a time column that is
        neither numbers nor date-times, a read beyond the memory budget
    """
    pd = _pandas()

    p = Path(path)
    where = f"log {p}"
    if not p.is_file():
        raise LogError(f"{where}: file not found" if not p.exists() else f"{where}: not a regular file")
    size = p.stat().st_size
    if size > MAX_TABLE_BYTES:
        raise LogError(f"{where}: larger than {MAX_TABLE_BYTES} bytes")
    if time_unit not in FACTORS["time"]:
        raise LogError(f"{where}: time unit {time_unit!r} is not one of {list(FACTORS['time'])}")
    if sep is None and p.suffix.lower() == ".tsv":
        sep = "\t"
    header, sep = _header(p, sep, where)
    names = [c.strip() for c in header]
    if all(_is_number(c) for c in names):
        raise LogError(f"{where}: no header row (the first row is all numbers: {', '.join(names[:8])}); the "
                       f"first row must name the columns")
    dup = sorted(c for c, k in Counter(names).items() if k > 1)
    if dup:
        raise LogError(f"{where}: columns {dup[:20]} appear twice in the header")
    if time not in names:
        raise LogError(f"{where}: no time column {time!r}; the columns are: {_listing(names)}")
    wanted = [c for c in (columns or []) if c != time]
    present = set(names)
    missing = [c for c in wanted if c not in present]
    if missing:
        raise LogError(f"{where}: no column {', '.join(repr(c) for c in missing)}; the columns are: "
                       f"{_listing(names)}")
    if columns is None and len(names) > MAX_ALL_COLUMNS:
        raise LogError(f"{where}: {len(names)} columns; reading every column is limited to {MAX_ALL_COLUMNS}: "
                       f"name the columns the mapping needs")
    keep = set(wanted) | {time} if columns is not None else set(names)
    check_allocation(size * MEMORY_PER_BYTE * len(keep) / len(names), f"{where}: reading {len(keep)} of its "
                     f"{len(names)} columns", "split the log into smaller files", LogError)
    try:
        frame = pd.read_csv(p, sep=sep, engine="c" if len(sep) == 1 else "python", comment="#", dtype=str,
                            keep_default_na=False, skipinitialspace=True, encoding="utf-8-sig",
                            usecols=lambda c: str(c).strip() in keep, skip_blank_lines=True)
    except pd.errors.EmptyDataError:
        raise LogError(f"{where}: the file is empty") from None
    except (pd.errors.ParserError, UnicodeDecodeError, OSError, ValueError, csv.Error) as e:
        raise LogError(f"{where}: cannot be read as CSV ({' '.join(str(e).split())[:300]})") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    stamps = _time_seconds(frame[time], time_unit, where, time)
    out: dict[str, Series] = {}
    for c in (n for n in names if n in keep and n != time):
        values, bad = _numeric(frame[c])
        if bad is not None:
            if c in wanted:
                raise LogError(f"{where}: column {c!r} is not numeric: line {bad + 2} holds "
                               f"{str(frame[c].iloc[bad])[:40]!r}")
            continue
        out[c] = Series(c, stamps, values)
    return out


def _listing(names: "list[str]", most: int = 60) -> str:
    """The column names for a message, the first ``most`` of them."""
    return ", ".join(names[:most]) + (f" ... ({len(names)} in all)" if len(names) > most else "")


#: the longest header row read [bytes] (a million columns of 16-character names)
MAX_HEADER_BYTES = 16 * 2 ** 20


def _header(p: Path, sep: "str | None", where: str) -> "tuple[list[str], str]":
    """The header row's fields (the first line that is neither blank nor a ``#`` comment) and the
    separator (``sep``, or sniffed from that line among :data:`SEPARATORS`; a single field: ``,``)."""
    try:
        with open(p, encoding="utf-8-sig", newline="") as f:
            while True:
                line = f.readline(MAX_HEADER_BYTES + 1)
                if not line:
                    raise LogError(f"{where}: the file is empty (no header row: it holds only blank or comment lines)"
                                   if f.tell() else f"{where}: the file is empty")
                if len(line) > MAX_HEADER_BYTES:
                    raise LogError(f"{where}: the header row is longer than {MAX_HEADER_BYTES} bytes")
                text = line.split("#", 1)[0].strip("\r\n")
                if text.strip():
                    break
    except UnicodeDecodeError as e:
        raise LogError(f"{where}: cannot be read as CSV (not UTF-8 text: {e})") from None
    except OSError as e:
        raise LogError(f"{where}: cannot be read ({e.strerror or e})") from None
    if sep is None:
        try:
            sep = csv.Sniffer().sniff(text, delimiters=SEPARATORS).delimiter
        except csv.Error:
            sep = ","  # one column, or nothing a sniffer can tell: the CSV default
    try:
        fields = next(csv.reader([text], delimiter=sep, skipinitialspace=True)) if len(sep) == 1 else text.split(sep)
    except csv.Error as e:
        raise LogError(f"{where}: the header row cannot be read ({e})") from None
    return fields, sep


def _pandas() -> Any:
    """pandas (untyped, imported by name), or ModuleNotFoundError with the install hint."""
    try:
        return importlib.import_module("pandas")
    except ModuleNotFoundError as e:
        if e.name != "pandas":
            raise
        raise ModuleNotFoundError('reading CSV logs needs pandas: pip install "remus100-gym[import]"',
                                  name="pandas") from None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


#: cells read as a hole
NA_TEXT = frozenset({"", "nan", "NaN", "NAN", "NA", "N/A", "null", "NULL", "None"})


def _numeric(column: "object") -> "tuple[np.ndarray, int | None]":
    """(values, index of the first cell that is neither a number nor a hole, or None)."""
    pd = _pandas()

    text = pd.Series(column).str.strip()
    na = text.isin(NA_TEXT).to_numpy()
    values = pd.to_numeric(text.where(~na), errors="coerce").to_numpy(dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(values) & ~na & ~text.str.lower().isin({"inf", "-inf", "+inf"}).to_numpy())
    return values, (int(bad[0]) if bad.size else None)


def _time_seconds(column: "object", unit: str, where: str, name: str) -> np.ndarray:
    """The time column in seconds: numbers in ``unit``, or date-times (seconds since the epoch)."""
    pd = _pandas()

    values, bad = _numeric(column)
    if bad is None:
        return values * FACTORS["time"][unit]
    text = pd.Series(column).str.strip()
    na = text.isin(NA_TEXT)
    try:
        stamps = pd.to_datetime(text.where(~na), utc=True, format="mixed")
    except (ValueError, TypeError):
        raise LogError(f"{where}: time column {name!r} is neither numbers nor date-times: line {bad + 2} holds "
                       f"{str(text.iloc[bad])[:40]!r}") from None
    ns = stamps.to_numpy(dtype="datetime64[ns]").astype("int64").astype(np.float64)
    out = ns * 1e-9
    out[na.to_numpy() | stamps.isna().to_numpy()] = np.nan
    return np.asarray(out, dtype=np.float64)
