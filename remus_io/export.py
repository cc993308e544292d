"""Datasets out to CSV and MATLAB, each with the mapping that imports it back.

- :func:`export_csv` writes one row per sample: a ``t`` column [s], then the ``states``
  channels, then the ``commands`` channels, under their plain channel names (decided: plain
  names, the units live in the mapping file beside; a header ``u [m/s]`` would have to be
  parsed back). Angles (unit ``rad``) and angular rates (``rad/s``) are written in degrees
  unless ``angle_unit="rad"``; everything else in the dataset's units (rpm stays rpm). Values
  are written with 17 significant digits (a float64 reads back bit for bit).
- :func:`export_mat` writes a column vector ``t`` and one column vector per channel, named
  after the channel (characters a MATLAB name cannot hold become ``_``; a name that does not
  start with a letter gets ``c_`` in front), plus ``segments`` (k x 2, the dataset's 0-based
  half-open ranges). ``version="5"`` (default) through :func:`scipy.io.savemat`,
  ``version="7.3"`` as HDF5 through h5py with MATLAB's 512-byte header and ``MATLAB_class``
  attributes (MATLAB and :func:`remus_io.matlab.read_mat` read it). Values in SI units.
- Both write ``PATH.with_suffix(".toml")``, the mapping that re-imports the file into the same
  dataset (``remus import PATH --mapping PATH.toml``), and return it as a dict. Its
  ``max_gap`` sits between one sample and the shortest jump between segments, so the segments
  come back as they were; its ``min_segment`` is at most the shortest segment. An angle whose
  values leave [-2 pi, 2 pi] (an unwrapped heading) is declared ``rad_unwrapped`` /
  ``deg_unwrapped``, which skips the "looks like degrees" check.

Every file is written atomically (:func:`remus_env.files.atomic_write`).
"""

from __future__ import annotations

import importlib
import io
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from remus_env.dataset import Dataset
from remus_env.files import atomic_write

from .mapping import MAX_GAP_SAMPLES, MIN_SEGMENT, dump_toml
from .units import FACTORS, quantity_of

ANGLE_UNITS = ("deg", "rad")
MAT_VERSIONS = ("5", "7.3")


def _channels(ds: Dataset) -> list[tuple[str, str, str, np.ndarray]]:
    """(name, unit, role, values) of every column: the states, then the commands."""
    st, cm = ds.channels["states"], ds.channels["commands"]
    s_names, c_names = st["names"], cm["names"]
    s_units, c_units = st["units"], cm["units"]
    s_roles = st.get("roles", ["output" if j < 6 else "state" for j in range(len(s_names))])
    out = [(str(n), str(u), str(r), ds.states[:, j]) for j, (n, u, r) in enumerate(zip(s_names, s_units, s_roles))]
    out += [(str(n), str(u), "input", ds.commands[:, j]) for j, (n, u) in enumerate(zip(c_names, c_units))]
    return out


def _log_unit(unit: str, name: str, values: np.ndarray, angle_unit: str) -> tuple[str, float]:
    """(unit written, factor from the dataset's values to it)."""
    try:
        q = quantity_of(unit, name)
    except ValueError:
        return "1", 1.0
    if unit not in FACTORS[q]:  # pragma: no cover - quantity_of checked it
        return "1", 1.0
    wrapped = bool(np.all(np.abs(values) <= 2 * math.pi))
    if q == "angle":
        base = "deg" if angle_unit == "deg" else "rad"
        return (base if wrapped else f"{base}_unwrapped"), (180.0 / math.pi if base == "deg" else 1.0)
    if q == "rate" and angle_unit == "deg":
        return "deg/s", 180.0 / math.pi
    return unit, 1.0


def import_mapping(ds: Dataset, columns: dict[str, str], units: dict[str, str],
                   time_from: str = "t") -> dict[str, Any]:
    """The mapping (dict form) that imports an export of ``ds`` back (module docstring).

    :param ds: the dataset exported
    :param columns: channel name -> the source key it was written under
    :param units: channel name -> the unit it was written in
    :param time_from: the key of the time stamps
    """
    dt = ds.sample_time
    bounds = ds.segment_bounds
    max_gap = MAX_GAP_SAMPLES * dt
    if len(bounds) > 1:
        jumps = [float(ds.t[a] - ds.t[a - 1]) for a, _ in bounds[1:]]
        max_gap = min(max_gap, 0.5 * (dt + min(jumps)))
    shortest = min((b - a for a, b in bounds), default=MIN_SEGMENT)
    channels = {name: {"from": columns[name], "unit": units[name], "role": role}
                for name, _, role, _ in _channels(ds)}
    return {"sample_time": dt, "name": ds.name, "time": {"from": time_from, "unit": "s"}, "channels": channels,
            "cleaning": {"max_gap": max_gap, "outliers": "flag", "min_segment": max(2, min(MIN_SEGMENT, shortest))}}


def _write_mapping(path: Path, mapping: dict[str, Any]) -> None:
    text = dump_toml(mapping)
    atomic_write(path.with_suffix(".toml"), lambda f: f.write(text.encode()))


#: characters a CSV column name may not hold: the reader's quote, comment and line breaks (and
#: the separator, checked besides)
CSV_SPECIAL = "\"#\r\n"


def export_csv(ds: Dataset, path: "str | os.PathLike[str]", angle_unit: str = "deg", sep: str = ",") -> dict[str, Any]:
    """Write ``ds`` as a CSV (or TSV with ``sep="\\t"``) and its import mapping ``path.with_suffix(".toml")``.

    :param ds: the dataset
    :param path: the file to write
    :param angle_unit: ``"deg"`` (default) or ``"rad"`` for angles and angular rates
    :param sep: the separator
    :returns: the mapping (dict form) written beside
    :raises ValueError: for an unknown ``angle_unit``, a channel name that a CSV header cannot
        hold (the separator, a quote, ``#``, a line break, surrounding spaces, ``t``)
    """
    if angle_unit not in ANGLE_UNITS:
        raise ValueError(f"angle_unit must be one of {ANGLE_UNITS}, got {angle_unit!r}")
    path = Path(path)
    cols, names, units = [ds.t], ["t"], {}
    for name, unit, _, values in _channels(ds):
        bad = sorted(set(name) & (set(CSV_SPECIAL) | {sep}))
        if bad or name != name.strip() or not name or name == "t":
            why = (f"it holds {', '.join(repr(c) for c in bad)}" if bad else
                   "it is the time column's name" if name == "t" else "it is empty or starts or ends with a space")
            raise ValueError(f"export {path}: channel {name!r} cannot be a CSV column name ({why}, which the header "
                             f"would not keep); export as MAT or a bag, or rename the channel")
        written, factor = _log_unit(unit, name, values, angle_unit)
        cols.append(values * factor)
        names.append(name)
        units[name] = written
    table = np.column_stack(cols) if cols else np.zeros((0, 1))
    buf = io.StringIO()
    buf.write(sep.join(names) + "\n")
    np.savetxt(buf, table, fmt="%.17g", delimiter=sep)
    data = buf.getvalue().encode()
    atomic_write(path, lambda f: f.write(data))
    mapping = import_mapping(ds, {n: n for n in names[1:]}, units)
    _write_mapping(path, mapping)
    return mapping


def mat_name(name: str, taken: set[str]) -> str:
    """A MATLAB variable name for channel ``name`` (module docstring), distinct from ``taken``."""
    base = re.sub(r"[^A-Za-z0-9_]", "_", name)
    if not re.match(r"[A-Za-z]", base):
        base = "c_" + base
    base = base[:63]
    out, k = base, 1
    while out in taken:
        out = f"{base[:58]}_{k}"
        k += 1
    taken.add(out)
    return out


def export_mat(ds: Dataset, path: "str | os.PathLike[str]", version: str = "5") -> dict[str, Any]:
    """Write ``ds`` as a MAT file and its import mapping ``path.with_suffix(".toml")``.

    :param ds: the dataset
    :param path: the ``.mat`` file to write
    :param version: ``"5"`` (scipy) or ``"7.3"`` (HDF5, h5py)
    :returns: the mapping (dict form) written beside
    :raises ValueError: for an unknown version
    """
    if version not in MAT_VERSIONS:
        raise ValueError(f"MAT version must be one of {MAT_VERSIONS}, got {version!r}")
    path = Path(path)
    taken = {"t", "segments"}
    variables: dict[str, np.ndarray] = {"t": ds.t.reshape(-1, 1)}
    columns, units = {}, {}
    for name, unit, _, values in _channels(ds):
        var = mat_name(name, taken)
        variables[var] = values.reshape(-1, 1)
        columns[name] = var
        try:
            q = quantity_of(unit, name)
            wrapped = bool(np.all(np.abs(values) <= 2 * math.pi))
            units[name] = unit if q != "angle" or wrapped else f"{unit}_unwrapped"
        except ValueError:
            units[name] = "1"
    variables["segments"] = np.array(ds.segment_bounds, dtype=np.float64).reshape(-1, 2)
    if version == "5":
        from scipy.io import savemat

        atomic_write(path, lambda f: savemat(f, variables, do_compression=True))
    else:
        data = _mat73_bytes(variables)
        atomic_write(path, lambda f: f.write(data))
    mapping = import_mapping(ds, columns, units)
    _write_mapping(path, mapping)
    return mapping


def _mat73_bytes(variables: dict[str, np.ndarray]) -> bytes:
    """A MATLAB v7.3 file (HDF5 with MATLAB's 512-byte user block) holding ``variables`` (double arrays)."""
    try:
        h5py: Any = importlib.import_module("h5py")  # untyped: no stubs
    except ModuleNotFoundError as e:
        if e.name != "h5py":
            raise
        raise ModuleNotFoundError('writing MATLAB v7.3 needs h5py: pip install "remus100-gym[import]"',
                                  name="h5py") from None

    buf = io.BytesIO()
    with h5py.File(buf, "w", userblock_size=512) as f:
        for name, a in variables.items():
            d = f.create_dataset(name, data=np.ascontiguousarray(np.asarray(a, dtype=np.float64).T))
            d.attrs["MATLAB_class"] = np.bytes_("double")
    raw = bytearray(buf.getvalue())
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created by: remus100-gym HDF5 schema 1.00 ."
    header = text.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02" + b"IM"
    raw[:128] = header
    raw[128:512] = b"\x00" * 384
    return bytes(raw)
