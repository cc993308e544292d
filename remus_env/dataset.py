"""Identification datasets: ``NAME.npz`` (arrays) + ``NAME.json`` (sidecar), written atomically.

Arrays (float64): ``t`` (n,), ``commands`` (n, 3) = the applied actuator values
``[rpm, delta_r, delta_s]`` held from ``t[k]``, ``states`` (n, 12) = the recorded
``[u v w p q r x y z phi theta psi]`` at ``t[k]`` (with sensor noise if there was any), and
optionally ``demanded`` (n, 3), the commands before the actuators (saturated, not lagged).

The sidecar (schema ``remus100-gym/dataset``, version :data:`SCHEMA_VERSION`) records the
sample time, channel names and units, the parameter set with its provenance and every value,
the excitation, the seed, the mode (open/closed loop, controller), the options, the package
version and a SHA-256 of the arrays. :func:`load_dataset` checks all of it and raises
:class:`DatasetError` naming the file and the problem; it never modifies the file.

Write order: arrays first, then the sidecar, each to a temporary name in the same folder and
renamed into place. An interrupted write leaves either nothing or a ``.npz`` without sidecar
under the final names (which the loader reports), never a partial file.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .files import atomic_write
from .simulator import COMMAND_NAMES, COMMAND_UNITS, OBSERVATION_NAMES, OBSERVATION_UNITS
from .state import VELOCITIES

SCHEMA = "remus100-gym/dataset"
SCHEMA_VERSION = 1
REQUIRED_ARRAYS = ("t", "commands", "states")
OPTIONAL_ARRAYS = ("demanded",)
REQUIRED_META = ("schema", "schema_version", "name", "n_samples", "sample_time", "channels",
                 "params", "mode", "seed", "package_version", "arrays_sha256")


class DatasetError(ValueError):
    """A dataset file is missing, corrupt, truncated or inconsistent (the message says which)."""


@dataclass
class Dataset:
    """One identification record.

    :param t: sample times [s] (n,)
    :param commands: applied actuator values [rpm, delta_r, delta_s] (n, 3)
    :param states: recorded states (n, 12)
    :param meta: the sidecar's content
    :param demanded: commands before the actuators (n, 3), optional
    """

    t: np.ndarray
    commands: np.ndarray
    states: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    demanded: "np.ndarray | None" = None

    @property
    def name(self) -> str:
        return str(self.meta.get("name", "dataset"))

    @property
    def sample_time(self) -> float:
        return float(self.meta["sample_time"])

    @property
    def velocities(self) -> np.ndarray:
        """The six body velocities [u v w p q r] (n, 6)."""
        return self.states[:, VELOCITIES]

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"t": self.t, "commands": self.commands, "states": self.states}
        if self.demanded is not None:
            out["demanded"] = self.demanded
        return out

    def subset(self, start: int, stop: int, label: str) -> "Dataset":
        """Samples ``start:stop`` as a new dataset (times unchanged), ``meta["split"]`` = label."""
        sl = slice(start, stop)
        meta = {**self.meta, "split": {"label": label, "start": int(start), "stop": int(min(stop, len(self)))}}
        meta["n_samples"] = int(self.t[sl].shape[0])
        return Dataset(self.t[sl].copy(), self.commands[sl].copy(), self.states[sl].copy(), meta,
                       None if self.demanded is None else self.demanded[sl].copy())

    def save(self, directory: "str | os.PathLike[str]") -> Path:
        """Write ``directory/NAME.npz`` and ``NAME.json`` atomically; returns the ``.npz`` path."""
        return save_dataset(self, directory)


def arrays_sha256(arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the arrays' names, dtypes, shapes and bytes (independent of zip timestamps)."""
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{key}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def channel_metadata() -> dict[str, Any]:
    return {"commands": {"names": list(COMMAND_NAMES), "units": list(COMMAND_UNITS)},
            "states": {"names": list(OBSERVATION_NAMES), "units": list(OBSERVATION_UNITS)}}


def save_dataset(ds: Dataset, directory: "str | os.PathLike[str]") -> Path:
    """Write ``ds`` as ``directory/NAME.npz`` + ``NAME.json`` (atomic renames, arrays first)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in ds.arrays().items()}
    _validate_arrays(arrays, f"dataset {ds.name!r}")
    meta = {**ds.meta, "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "name": ds.name,
            "n_samples": int(arrays["t"].shape[0]), "channels": channel_metadata(),
            "arrays_sha256": arrays_sha256(arrays)}
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise ValueError(f"dataset {ds.name!r}: metadata lacks {missing}")
    npz_path, json_path = directory / f"{ds.name}.npz", directory / f"{ds.name}.json"
    # the stub lets **arrays bind allow_pickle (numpy >= 2.1); the keys are array names, and passing
    # allow_pickle=False instead would store an extra array on numpy < 2.1
    atomic_write(npz_path, lambda f: np.savez_compressed(f, **arrays))  # type: ignore[arg-type]
    text = json.dumps(meta, indent=2, sort_keys=True, allow_nan=False) + "\n"
    atomic_write(json_path, lambda f: f.write(text.encode()))
    ds.meta = meta
    return npz_path


def _paths(path: "str | os.PathLike[str]") -> tuple[Path, Path]:
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return stem.with_suffix(".npz"), stem.with_suffix(".json")


def _validate_arrays(arrays: dict[str, np.ndarray], where: str) -> None:
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise DatasetError(f"{where}: missing arrays {missing} (expected {list(REQUIRED_ARRAYS)})")
    unknown = set(arrays) - set(REQUIRED_ARRAYS) - set(OPTIONAL_ARRAYS)
    if unknown:
        raise DatasetError(f"{where}: unexpected arrays {sorted(unknown)}")
    t = arrays["t"]
    if t.ndim != 1:
        raise DatasetError(f"{where}: 't' must be 1-D, got shape {t.shape}")
    n = t.shape[0]
    for key, width in (("commands", 3), ("states", 12), ("demanded", 3)):
        if key not in arrays:
            continue
        a = arrays[key]
        if a.ndim != 2 or a.shape[1] != width:
            raise DatasetError(f"{where}: '{key}' must have shape (n, {width}), got {a.shape}")
        if a.shape[0] != n:
            raise DatasetError(f"{where}: '{key}' has {a.shape[0]} rows but 't' has {n} (truncated arrays?)")
    names = {"t": ("t",), "commands": COMMAND_NAMES, "states": OBSERVATION_NAMES, "demanded": COMMAND_NAMES}
    for key, a in arrays.items():
        if not np.issubdtype(a.dtype, np.floating):
            raise DatasetError(f"{where}: '{key}' must be floating point, got {a.dtype}")
        bad = ~np.isfinite(a)
        if bad.any():
            row, *col = np.argwhere(bad)[0]
            channel = names[key][col[0]] if col else "t"
            raise DatasetError(f"{where}: '{key}' has {int(bad.sum())} non-finite values "
                               f"(first at sample {row}, channel '{channel}')")
    if n and np.any(np.diff(t) <= 0):
        raise DatasetError(f"{where}: 't' is not strictly increasing")


def load_dataset(path: "str | os.PathLike[str]") -> Dataset:
    """Load and validate ``NAME.npz`` + ``NAME.json`` (``path`` may name either or the stem).

    :raises DatasetError: naming the file and what is wrong: missing file or sidecar, invalid
        JSON, schema mismatch, missing metadata, corrupt or truncated arrays, checksum
        mismatch, wrong shapes, NaN/inf values, sample times inconsistent with the sidecar.
    """
    npz_path, json_path = _paths(path)
    where = f"dataset {npz_path}"
    if not npz_path.exists():
        raise DatasetError(f"{where}: file not found")
    if not json_path.exists():
        raise DatasetError(f"{where}: sidecar {json_path.name} is missing")
    try:
        meta = json.loads(json_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{where}: sidecar {json_path.name} is not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{where}: sidecar {json_path.name} must hold a JSON object")
    if meta.get("schema") != SCHEMA:
        raise DatasetError(f"{where}: sidecar schema is {meta.get('schema')!r}, expected {SCHEMA!r}")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise DatasetError(f"{where}: schema_version {meta.get('schema_version')!r}; "
                           f"this version of remus100-gym reads version {SCHEMA_VERSION}")
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise DatasetError(f"{where}: sidecar lacks {missing}")
    dt = meta["sample_time"]
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (math.isfinite(dt) and dt > 0):
        raise DatasetError(f"{where}: sample_time must be a positive number of seconds, got {dt!r}")
    if isinstance(meta["n_samples"], bool) or not isinstance(meta["n_samples"], int):
        raise DatasetError(f"{where}: n_samples must be an integer, got {meta['n_samples']!r}")
    if meta["channels"] != channel_metadata():
        raise DatasetError(f"{where}: channels {meta['channels']} do not match the expected {channel_metadata()}")
    try:
        with np.load(npz_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as e:
        raise DatasetError(f"{where}: corrupt or truncated arrays ({type(e).__name__}: {e})") from None
    _validate_arrays(arrays, where)
    if arrays_sha256(arrays) != meta["arrays_sha256"]:
        raise DatasetError(f"{where}: arrays do not match the sidecar's checksum (file replaced or modified)")
    n = arrays["t"].shape[0]
    if n != meta["n_samples"]:
        raise DatasetError(f"{where}: {n} samples but the sidecar says {meta['n_samples']}")
    dt = float(dt)
    if n > 1 and not np.allclose(np.diff(arrays["t"]), dt, rtol=1e-9, atol=1e-9):
        raise DatasetError(f"{where}: sample times are not spaced by the sidecar's sample_time {dt} s")
    return Dataset(arrays["t"], arrays["commands"], arrays["states"], meta, arrays.get("demanded"))


def split_dataset(ds: Dataset, fraction: float = 0.5) -> tuple[Dataset, Dataset]:
    """(train, validation): the first ``fraction`` of the samples and the rest (paper: halves)."""
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must be in (0, 1), got {fraction}")
    k = int(round(fraction * len(ds)))
    return ds.subset(0, k, "train"), ds.subset(k, len(ds), "validation")
