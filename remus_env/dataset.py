"""Identification datasets: ``NAME.npz`` (arrays) + ``NAME.json`` (sidecar), written atomically.

Arrays (float64): ``t`` (n,), ``commands`` (n, n_inputs) = the exogenous inputs held from
``t[k]`` (the simulator's: the applied actuator values ``[rpm, delta_r, delta_s]``), ``states``
(n, n_states) = the recorded channels at ``t[k]`` (the simulator's: ``[u v w p q r x y z phi
theta psi]``, with sensor noise if there was any), and optionally ``demanded`` (n, n_inputs),
the inputs before the actuators (saturated, not lagged), and ``current`` (n, 3), the NED ocean
current [m/s] at ``t[k]`` (held over the next sample), written only for a current that varies
(:mod:`remus_env.currents`; a constant one stays ``meta["current"]``, 3 numbers, and a varying
one's configuration is ``meta["current"]`` too). The optional arrays need no schema change: a
file without them reads as before.

The sidecar (schema ``remus100-gym/dataset``, version :data:`SCHEMA_VERSION` = 2) records the
sample time, the channels, where the data came from, the segments and a SHA-256 of the arrays;
a simulator record also the parameter set with its provenance and every value, the excitation,
the seed, the mode (open/closed loop, controller) and the options. :func:`load_dataset` checks
all of it and raises :class:`DatasetError` naming the file and the problem; it never modifies
the file.

Schema 2 (decisions):

- ``meta["source"]`` is ``"simulator"``, ``"log"`` (imported by :mod:`remus_io`) or
  ``"other"``. A simulator record must also hold ``params``, ``mode`` and ``seed`` and its
  channels must carry the REMUS names and units (:func:`channel_metadata`); its roles may be
  changed (e.g. to learn a subset of the velocities). For ``"log"``/``"other"`` those keys are
  optional and the channels are whatever the data holds. :func:`save_dataset` writes
  ``source = "simulator"`` when ``meta`` has none (what the collectors produce).
- ``meta["channels"] = {"states": {"names", "units", "roles"}, "commands": {"names", "units",
  "roles"}}``: one entry per column of ``states``/``commands`` (the widths come from here,
  at most :data:`MAX_CHANNELS` each). Names are unique non-empty strings (unique across both
  groups), units strings; the roles of states columns are in :data:`STATE_ROLES`
  (``"output"``: what a NARX model predicts, ``"state"``: carried along, e.g. a pose,
  ``"auxiliary"``: anything else), those of commands columns are ``"input"``. At least one
  output. Saving a dataset whose ``meta`` has no ``channels`` writes the REMUS ones (roles
  u..r output, x..psi state, the commands input).
- ``meta["segments"] = [[start, stop], ...]``: half-open index ranges, sorted, non-empty,
  non-overlapping and covering ``0..n`` without holes (default: one segment ``[[0, n]]``;
  none for an empty record). Within a segment the times are spaced by ``sample_time`` (the
  loader's tolerance, rtol = atol = 1e-9); from one segment to the next time jumps forward by
  more than one sample. :meth:`Dataset.segments` returns the pieces, so that a learner
  trained on them never puts a NARX window across a gap. :meth:`Dataset.subset` (and so
  :func:`split_dataset`) clips the segments to the range it keeps: a piece outside is
  dropped, a piece cut in part is shortened.
- ``meta["import"]`` (optional, written by :mod:`remus_io`): the provenance of an imported log,
  ``{"file", "sha256", "format", "mapping", "report"}``; stored as given (any JSON object).
- Version 1 files (the six velocities and three commands of the simulator, no roles, no
  source) still load: the loader upgrades them in memory to ``source = "simulator"``, the
  default REMUS roles, one segment, ``schema_version`` 2 and ``upgraded_from`` 1. A save then
  writes version 2. Every new file is version 2.

Writing goes through :func:`remus_env.files.atomic_write_pair`: both files are written under
temporary names, the current ``.npz`` is kept as :func:`remus_env.files.previous_version`, then
the arrays and the sidecar are renamed into place. An interrupted write leaves the old pair, the
new pair, a ``.npz`` without sidecar (which the loader reports), or the new arrays beside the old
sidecar with the old arrays kept: the loader then loads the old arrays with a ``RuntimeWarning``
saying "interrupted write". Never a partial file.

Names (the file stem, the sidecar's ``name``) are :data:`NAME_PATTERN` and never ``.`` or
``..``, so a dataset is always written inside the folder it is saved to. The loader reads the
``.npz`` member by member: each must be a ``.npy`` of float64 whose header agrees with the
member's size (a crafted header cannot make it allocate memory) and at most :data:`MAX_SAMPLES`
rows of at most :data:`MAX_CHANNELS` columns.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .files import atomic_write_pair, pair_lock, previous_version
from .numbers import finite_real
from .simulator import COMMAND_NAMES, COMMAND_UNITS, OBSERVATION_NAMES, OBSERVATION_UNITS
from .state import VELOCITIES

SCHEMA = "remus100-gym/dataset"
SCHEMA_VERSION = 2
#: the older versions :func:`load_dataset` still reads (upgraded in memory)
READABLE_VERSIONS = (1, 2)
REQUIRED_ARRAYS = ("t", "commands", "states")
OPTIONAL_ARRAYS = ("demanded", "current")
#: the columns of the optional ``current`` array (NED [m/s])
CURRENT_NAMES = ("current_north", "current_east", "current_down")
#: what every sidecar holds (version 1 files have no ``source``: it is filled in on loading)
COMMON_META = ("schema", "schema_version", "name", "n_samples", "sample_time", "channels", "source",
               "package_version", "arrays_sha256")
#: what a simulator record holds besides
SIMULATOR_META = ("params", "mode", "seed")
#: the keys of a simulator record's sidecar
REQUIRED_META = COMMON_META + SIMULATOR_META
#: where the data came from (``meta["source"]``)
SOURCES = ("simulator", "log", "other")
#: roles of ``states`` columns; ``commands`` columns are :data:`INPUT_ROLE`
STATE_ROLES = ("output", "state", "auxiliary")
INPUT_ROLE = "input"
#: the most columns ``states`` or ``commands`` may have
MAX_CHANNELS = 64
#: "open"/"closed": :mod:`remus_env.collect`; "control": :mod:`remus_env.control_data`; "manoeuvre":
#: :mod:`remus_env.manoeuvres`
MODES = ("open", "closed", "control", "manoeuvre")

#: what a dataset name (the file stem, the sidecar's ``name``) may be: letters, digits, ``_``,
#: ``.`` and ``-``, at most 200 characters, and neither ``.`` nor ``..``; no separator, so
#: ``save(dir)`` writes inside ``dir`` whatever the name
NAME_PATTERN = re.compile(r"[A-Za-z0-9_.-]{1,200}")

#: the most samples a dataset may hold: 750 times the paper's 1334-sample record (1e6 s at the
#: paper's 1.5 s, or 27 hours at 0.1 s), 168 MB of float64 arrays; the loader refuses larger
#: claims before allocating anything, the collector longer records (it keeps every sample and
#: every control period's command in memory)
MAX_SAMPLES = 1_000_000

#: the largest sidecar read (a real one is a few kB)
MAX_SIDECAR_BYTES = 16 * 2 ** 20

#: the REMUS roles of the simulator's states: the velocities are predicted, the pose is carried along
REMUS_STATE_ROLES = tuple("output" if j < VELOCITIES.stop else "state" for j in range(len(OBSERVATION_NAMES)))


class DatasetError(ValueError):
    """A dataset file is missing, corrupt, truncated or inconsistent (the message says which)."""


def check_name(name: Any, where: str, error: type[ValueError] = ValueError) -> str:
    """``name`` checked as a dataset name (:data:`NAME_PATTERN`, not ``.`` or ``..``).

    :param name: the name to check
    :param where: what the message starts with (the dataset or file)
    :param error: the exception to raise (``ValueError`` at save, :class:`DatasetError` at load)
    :raises error: naming the name and what a name may be
    """
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name) or name in (".", ".."):
        raise error(f"{where}: dataset name {name!r} is not allowed; a name is 1 to 200 letters, digits, "
                    f"'_', '.' or '-' (no path separators) and not '.' or '..'")
    return name


@dataclass
class Dataset:
    """One identification record (a simulator record or an imported log; module docstring).

    :param t: sample times [s] (n,)
    :param commands: the inputs (n, n_inputs); the simulator's: applied actuator values
        [rpm, delta_r, delta_s] (n, 3)
    :param states: recorded channels (n, n_states); the simulator's: the 12 states
    :param meta: the sidecar's content (``channels``, ``segments``, ``source``, ...)
    :param demanded: inputs before the actuators (n, n_inputs), optional
    :param current: NED ocean current [m/s] at each sample (n, 3), optional (a varying current)
    """

    t: np.ndarray
    commands: np.ndarray
    states: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    demanded: "np.ndarray | None" = None
    current: "np.ndarray | None" = None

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

    def _roles(self, group: str) -> "list[str] | None":
        roles = self.meta.get("channels", {}).get(group, {}).get("roles")
        return None if roles is None else list(roles)

    @property
    def output_columns(self) -> list[int]:
        """Indices into ``states`` of the channels a NARX model predicts (role ``"output"``);
        without roles (schema 1, the simulator's records) the six body velocities."""
        roles = self._roles("states")
        if roles is None:
            return list(range(VELOCITIES.start, VELOCITIES.stop))
        return [j for j, r in enumerate(roles) if r == "output"]

    @property
    def outputs(self) -> np.ndarray:
        """The predicted channels (n, n_outputs): ``states[:, output_columns]``."""
        return self.states[:, self.output_columns]

    @property
    def inputs(self) -> np.ndarray:
        """The exogenous inputs (n, n_inputs): the ``commands`` array (REMUS: [rpm, delta_r, delta_s])."""
        return self.commands

    @property
    def output_names(self) -> list[str]:
        names = self.meta.get("channels", {}).get("states", {}).get("names", list(OBSERVATION_NAMES))
        return [str(names[j]) for j in self.output_columns]

    @property
    def input_names(self) -> list[str]:
        names = self.meta.get("channels", {}).get("commands", {}).get("names", list(COMMAND_NAMES))
        return [str(n) for n in names]

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"t": self.t, "commands": self.commands, "states": self.states}
        if self.demanded is not None:
            out["demanded"] = self.demanded
        if self.current is not None:
            out["current"] = self.current
        return out

    @property
    def channels(self) -> dict[str, Any]:
        """``meta["channels"]``, or the simulator's (:func:`channel_metadata`) when ``meta`` has none
        (a record not saved yet)."""
        channels = self.meta.get("channels")
        return channel_metadata() if channels is None else channels

    @property
    def source(self) -> str:
        """Where the data came from (:data:`SOURCES`); ``"simulator"`` when ``meta`` does not say."""
        return str(self.meta.get("source", "simulator"))

    @property
    def segment_bounds(self) -> list[tuple[int, int]]:
        """The segments as ``(start, stop)`` index ranges (``meta["segments"]``; default one
        segment over the whole record, none for an empty one)."""
        seg = self.meta.get("segments")
        if seg is None:
            return [(0, len(self))] if len(self) else []
        return [(int(a), int(b)) for a, b in seg]

    def segments(self) -> "list[Dataset]":
        """The contiguous pieces of the record, each a one-segment dataset named ``NAME.segK``
        (``meta["segment"]`` = ``{"index", "start", "stop"}`` in the parent's samples), so that a
        NARX window never spans a gap: train on ``[s for d in data for s in d.segments()]``."""
        out = []
        for k, (a, b) in enumerate(self.segment_bounds):
            piece = self.subset(a, b, "segment")
            piece.meta.pop("split")
            if "split" in self.meta:
                piece.meta["split"] = self.meta["split"]
            piece.meta.update(name=f"{self.name}.seg{k}", segment={"index": k, "start": a, "stop": b},
                              segments=[[0, b - a]])
            out.append(piece)
        return out

    def subset(self, start: int, stop: int, label: str) -> "Dataset":
        """Samples ``start:stop`` as a new dataset (times unchanged), ``meta["split"]`` = label;
        the segments are clipped to the range (a piece outside dropped, one cut in part shortened)."""
        n = len(self)
        start, stop = max(0, min(int(start), n)), max(0, min(int(stop), n))
        stop = max(start, stop)
        sl = slice(start, stop)
        meta = {**self.meta, "split": {"label": label, "start": start, "stop": stop}}
        meta["n_samples"] = stop - start
        if "segments" in self.meta:
            meta["segments"] = [[max(a, start) - start, min(b, stop) - start] for a, b in self.segment_bounds
                                if min(b, stop) > max(a, start)]
        return Dataset(self.t[sl].copy(), self.commands[sl].copy(), self.states[sl].copy(), meta,
                       None if self.demanded is None else self.demanded[sl].copy(),
                       None if self.current is None else self.current[sl].copy())

    @classmethod
    def from_channels(cls, t: np.ndarray, states: np.ndarray, commands: np.ndarray, *,
                      state_names: "list[str] | tuple[str, ...]", state_units: "list[str] | tuple[str, ...]",
                      state_roles: "list[str] | tuple[str, ...]",
                      command_names: "list[str] | tuple[str, ...]", command_units: "list[str] | tuple[str, ...]",
                      sample_time: float, name: str, source: str = "log",
                      segments: "list[list[int]] | list[tuple[int, int]] | None" = None,
                      extra_meta: "dict[str, Any] | None" = None) -> "Dataset":
        """A schema-2 dataset from arrays and channel descriptions (checked now, like a save would).

        :param t: sample times [s] (n,)
        :param states: (n, n_states), columns as ``state_names``
        :param commands: (n, n_inputs), columns as ``command_names`` (role ``"input"``)
        :param state_names: names of the states columns
        :param state_units: their units
        :param state_roles: their roles (:data:`STATE_ROLES`), at least one ``"output"``
        :param command_names: names of the commands columns
        :param command_units: their units
        :param sample_time: seconds between samples within a segment
        :param name: the dataset name (:data:`NAME_PATTERN`)
        :param source: :data:`SOURCES`
        :param segments: ``[[start, stop], ...]`` (default one segment)
        :param extra_meta: further sidecar keys (e.g. ``"import"``)
        :raises ValueError: for channels, segments, widths or times that are not consistent
        """
        from . import __version__

        t = np.asarray(t, dtype=np.float64)
        states = np.asarray(states, dtype=np.float64)
        commands = np.asarray(commands, dtype=np.float64)
        check_name(name, f"dataset {name!r}")
        meta: dict[str, Any] = {**(extra_meta or {}), "name": name, "sample_time": float(sample_time),
                                "source": source, "package_version": __version__,
                                "channels": {"states": {"names": list(state_names), "units": list(state_units),
                                                        "roles": list(state_roles)},
                                             "commands": {"names": list(command_names),
                                                          "units": list(command_units),
                                                          "roles": [INPUT_ROLE] * len(command_names)}}}
        if segments is not None:
            meta["segments"] = [[int(a), int(b)] for a, b in segments]
        ds = cls(t, commands, states, meta)
        check_dataset(ds)
        return ds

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
    """The simulator's channels: names, units and default roles (velocities output, pose state)."""
    return {"commands": {"names": list(COMMAND_NAMES), "units": list(COMMAND_UNITS),
                         "roles": [INPUT_ROLE] * len(COMMAND_NAMES)},
            "states": {"names": list(OBSERVATION_NAMES), "units": list(OBSERVATION_UNITS),
                       "roles": list(REMUS_STATE_ROLES)}}


def _v1_channel_metadata() -> dict[str, Any]:
    return {"commands": {"names": list(COMMAND_NAMES), "units": list(COMMAND_UNITS)},
            "states": {"names": list(OBSERVATION_NAMES), "units": list(OBSERVATION_UNITS)}}


def check_channels(channels: Any, source: str, where: str, error: type[ValueError] = ValueError) -> None:
    """``meta["channels"]`` checked against the schema-2 rules (module docstring).

    :param channels: the value to check
    :param source: the dataset's source (a simulator record must carry the REMUS names and units)
    :param where: what the message starts with
    :param error: the exception to raise
    :raises error: naming the group, the column and the problem
    """
    if not isinstance(channels, dict) or set(channels) != {"states", "commands"}:
        raise error(f"{where}: channels must be an object with exactly 'states' and 'commands', "
                    f"got {str(channels)[:200]}")
    seen: set[str] = set()
    for group in ("states", "commands"):
        g = channels[group]
        if not isinstance(g, dict) or set(g) != {"names", "units", "roles"}:
            raise error(f"{where}: channels.{group} must be an object with exactly 'names', 'units' and 'roles', "
                        f"got {str(g)[:200]}")
        names, units, roles = g["names"], g["units"], g["roles"]
        for key, v in (("names", names), ("units", units), ("roles", roles)):
            if not isinstance(v, list):
                raise error(f"{where}: channels.{group}.{key} must be a list, got {str(v)[:80]}")
        if not len(names) == len(units) == len(roles):
            raise error(f"{where}: channels.{group} has {len(names)} names, {len(units)} units and "
                        f"{len(roles)} roles (one of each per column)")
        if len(names) > MAX_CHANNELS:
            raise error(f"{where}: channels.{group} has {len(names)} columns; at most {MAX_CHANNELS}")
        allowed = STATE_ROLES if group == "states" else (INPUT_ROLE,)
        for j, (nm, un, ro) in enumerate(zip(names, units, roles)):
            if not isinstance(nm, str) or not nm.strip():
                raise error(f"{where}: channels.{group} column {j}: name {nm!r} is not a non-empty string")
            if nm in seen:
                raise error(f"{where}: channel name {nm!r} appears twice (names must be unique)")
            seen.add(nm)
            if not isinstance(un, str):
                raise error(f"{where}: channel {nm!r}: unit {un!r} is not a string")
            if ro not in allowed:
                raise error(f"{where}: channel {nm!r}: role {ro!r} is not one of {allowed} (channels.{group})")
    if "output" not in channels["states"]["roles"]:
        raise error(f"{where}: no channel has the role 'output' (a model needs at least one to predict)")
    if source == "simulator":
        remus = channel_metadata()
        for group in ("states", "commands"):
            for key in ("names", "units"):
                if channels[group][key] != remus[group][key]:
                    raise error(f"{where}: channels {str(channels)[:300]} do not match the expected "
                                f"{remus} (a simulator record has the REMUS channels; an imported log has "
                                f"source 'log')")


def check_segments(segments: Any, t: np.ndarray, dt: float, where: str, error: type[ValueError] = ValueError) -> None:
    """``meta["segments"]`` checked against the times (module docstring): sorted, non-empty,
    contiguous ranges covering ``0..n``, spacing ``dt`` inside, a jump of more than one sample
    between.

    :param segments: the value to check
    :param t: the sample times (n,)
    :param dt: the sample time [s]
    :param where: what the message starts with
    :param error: the exception to raise
    :raises error: naming the segment and the problem
    """
    n = int(t.shape[0])
    if not isinstance(segments, list):
        raise error(f"{where}: segments must be a list of [start, stop] pairs, got {str(segments)[:80]}")
    if n == 0 and segments == []:
        return
    expect = 0
    for k, seg in enumerate(segments):
        if (not isinstance(seg, (list, tuple)) or len(seg) != 2
                or not all(_is_int(v) or isinstance(v, np.integer) for v in seg)):
            raise error(f"{where}: segment {k} must be a pair of integers [start, stop], got {str(seg)[:80]}")
        a, b = int(seg[0]), int(seg[1])
        if a != expect:
            raise error(f"{where}: segment {k} starts at {a}, expected {expect} (segments must be sorted, "
                        f"non-overlapping and cover 0..{n} without holes)")
        if b <= a:
            raise error(f"{where}: segment {k} [{a}, {b}) is empty")
        if b > n:
            raise error(f"{where}: segment {k} [{a}, {b}) runs past the {n} samples")
        expect = b
    if expect != n:
        raise error(f"{where}: the segments end at {expect} but there are {n} samples")
    for k, (a, b) in enumerate(segments):
        if b - a > 1 and not np.allclose(np.diff(t[a:b]), dt, rtol=1e-9, atol=1e-9):
            bad = a + 1 + int(np.argmax(~np.isclose(np.diff(t[a:b]), dt, rtol=1e-9, atol=1e-9)))
            raise error(f"{where}: sample times in segment {k} are not spaced by the sidecar's sample_time {dt} s "
                        f"(at sample {bad}, t = {t[bad]:.6g} s)")
        if k and not t[a] - t[a - 1] > dt * (1 + 1e-9) + 1e-9:
            raise error(f"{where}: segment {k} starts at t = {t[a]:.6g} s, not more than one sample_time after "
                        f"the previous segment's last sample ({t[a - 1]:.6g} s): that is no gap")


def check_dataset(ds: Dataset, error: type[ValueError] = ValueError) -> None:
    """The schema-2 checks of an in-memory dataset: source, channels, array widths and finiteness,
    times and segments (what :func:`save_dataset` checks before writing).

    :param ds: the dataset
    :param error: the exception for a bad ``meta`` (arrays raise :class:`DatasetError`)
    """
    name = str(ds.meta.get("name", "dataset"))
    where = f"dataset {name!r}"
    source = ds.meta.get("source", "simulator")
    if source not in SOURCES:
        raise error(f"{where}: source must be one of {SOURCES}, got {str(source)[:40]!r}")
    channels = ds.meta.get("channels", channel_metadata())
    check_channels(channels, source, where, error)
    arrays = {}
    for k, v in ds.arrays().items():
        try:
            arrays[k] = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            raise DatasetError(f"{where}: array {k!r} is not numeric") from None
    _validate_arrays(arrays, where, channels)
    dt = finite_real(ds.meta.get("sample_time"))
    if dt is None or dt <= 0:
        raise error(f"{where}: sample_time must be a positive, finite number of seconds, "
                    f"got {str(ds.meta.get('sample_time'))[:40]}")
    t = arrays["t"]
    segments = ds.meta.get("segments", [[0, int(t.shape[0])]] if t.shape[0] else [])
    check_segments(segments, t, float(dt), where, error)


def save_dataset(ds: Dataset, directory: "str | os.PathLike[str]") -> Path:
    """Write ``ds`` as ``directory/NAME.npz`` + ``NAME.json`` (:func:`remus_env.files.atomic_write_pair`).

    Filled in when ``meta`` lacks them: ``source`` (``"simulator"``), ``channels`` (the REMUS
    ones, :func:`channel_metadata`), ``segments`` (one); always: the schema keys, ``n_samples``
    and ``arrays_sha256``. Everything is checked (:func:`check_dataset`) before anything is written.

    :param ds: the dataset; its ``meta`` must hold the keys of :data:`REQUIRED_META` (a
        simulator record) or :data:`COMMON_META` (a log) that :func:`save_dataset` does not fill
        in itself, and its name must be :data:`NAME_PATTERN`
    :param directory: the folder (created if needed); nothing is written outside it
    :raises ValueError: for a name that is not allowed, missing metadata, channels or segments
        that break the schema-2 rules, or metadata that is not JSON (NaN and inf included)
    :raises DatasetError: for arrays of the wrong shape or with NaN/inf
    """
    name = check_name(ds.meta.get("name", "dataset"), f"dataset {ds.meta.get('name', 'dataset')!r}")
    directory = Path(directory)
    arrays = {}
    for k, v in ds.arrays().items():
        try:
            arrays[k] = np.ascontiguousarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            raise DatasetError(f"dataset {name!r}: array {k!r} is not numeric") from None
    source = ds.meta.get("source", "simulator")
    n = int(np.shape(arrays["t"])[0]) if "t" in arrays and np.ndim(arrays["t"]) == 1 else 0
    meta = {**ds.meta, "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "name": name, "source": source,
            "n_samples": n, "channels": ds.meta.get("channels", channel_metadata()),
            "segments": ds.meta.get("segments", [[0, n]] if n else [])}
    meta["arrays_sha256"] = arrays_sha256(arrays)
    missing = [k for k in (REQUIRED_META if source == "simulator" else COMMON_META) if k not in meta]
    if missing:
        raise ValueError(f"dataset {name!r}: metadata lacks {missing}")
    if not set(REQUIRED_ARRAYS) <= set(arrays):
        _validate_arrays(arrays, f"dataset {name!r}")  # names what is missing
    check_dataset(Dataset(arrays["t"], arrays["commands"], arrays["states"], meta, arrays.get("demanded"),
                          arrays.get("current")))
    meta["segments"] = [[int(a), int(b)] for a, b in meta["segments"]]
    try:
        text = json.dumps(meta, indent=2, sort_keys=True, allow_nan=False) + "\n"
    except (TypeError, ValueError) as e:
        raise ValueError(f"dataset {name!r}: metadata cannot be written as JSON ({e})") from None
    directory.mkdir(parents=True, exist_ok=True)
    npz_path, json_path = directory / f"{name}.npz", directory / f"{name}.json"
    if npz_path.resolve().parent != directory.resolve():  # pragma: no cover - NAME_PATTERN rules it out
        raise ValueError(f"dataset {name!r}: {npz_path} would be written outside {directory}")
    # the stub lets **arrays bind allow_pickle (numpy >= 2.1); the keys are array names, and passing
    # allow_pickle=False instead would store an extra array on numpy < 2.1
    atomic_write_pair(npz_path, lambda f: np.savez_compressed(f, **arrays),  # type: ignore[arg-type]
                      json_path, lambda f: f.write(text.encode()))
    ds.meta = meta
    return npz_path


def dataset_files(path: "str | os.PathLike[str]") -> tuple[Path, Path]:
    """``(NAME.npz, NAME.json)`` of a dataset named by either file or the stem.

    :param path: the ``.npz``, the ``.json`` or their common stem
    """
    return _paths(path)


def _paths(path: "str | os.PathLike[str]") -> tuple[Path, Path]:
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    # by name, not with_suffix: a stem with a dot ("a.b") keeps it
    return stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".json")


def _check_dtype(dtype: np.dtype, key: str, where: str) -> None:
    """The format stores float64 only: refuse anything else (float16 would lose the data silently)."""
    if not np.issubdtype(dtype, np.floating):
        raise DatasetError(f"{where}: '{key}' must be floating point, got {dtype} (the format stores float64)")
    if dtype != np.float64:
        raise DatasetError(f"{where}: '{key}' must be float64, got {dtype}")


def _validate_arrays(arrays: dict[str, np.ndarray], where: str, channels: "dict[str, Any] | None" = None) -> None:
    """Names, shapes (widths from ``channels``, default the REMUS ones), dtypes, finiteness, order of ``t``."""
    channels = channel_metadata() if channels is None else channels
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
    state_names = list(channels["states"]["names"])
    command_names = list(channels["commands"]["names"])
    for key, width in (("commands", len(command_names)), ("states", len(state_names)),
                       ("demanded", len(command_names)), ("current", len(CURRENT_NAMES))):
        if key not in arrays:
            continue
        a = arrays[key]
        if a.ndim != 2 or a.shape[1] != width:
            raise DatasetError(f"{where}: '{key}' must have shape (n, {width}), got {a.shape}")
        if a.shape[0] != n:
            raise DatasetError(f"{where}: '{key}' has {a.shape[0]} rows but 't' has {n} (truncated arrays?)")
    names = {"t": ["t"], "commands": command_names, "states": state_names, "demanded": command_names,
             "current": list(CURRENT_NAMES)}
    for key, a in arrays.items():
        _check_dtype(a.dtype, key, where)
        bad = ~np.isfinite(a)
        if bad.any():
            row, *col = np.argwhere(bad)[0]
            channel = names[key][col[0]] if col else "t"
            raise DatasetError(f"{where}: '{key}' has {int(bad.sum())} non-finite values "
                               f"(first at sample {row}, channel '{channel}')")
    if n and np.any(np.diff(t) <= 0):
        raise DatasetError(f"{where}: 't' is not strictly increasing")


def _is_file(path: Path, where: str, what: str) -> bool:
    """Whether ``path`` exists; a DatasetError when it exists but is not a regular file."""
    try:
        if not path.exists():
            return False
        if not path.is_file():
            raise DatasetError(f"{where}: {what} {path.name} is not a regular file (a directory?)")
    except OSError as e:  # a name too long, a permission problem
        raise DatasetError(f"{where}: cannot read {what} {path.name} ({type(e).__name__}: {e})") from None
    return True


def _refuse_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number (remus100-gym never writes NaN or Infinity)")


def _read_sidecar(json_path: Path, where: str) -> dict[str, Any]:
    """The sidecar's JSON object, or DatasetError saying why it cannot be one."""
    try:
        with open(json_path, "rb") as f:
            raw = f.read(MAX_SIDECAR_BYTES + 1)
    except OSError as e:
        raise DatasetError(f"{where}: cannot read sidecar {json_path.name} ({type(e).__name__}: {e})") from None
    if len(raw) > MAX_SIDECAR_BYTES:
        raise DatasetError(f"{where}: sidecar {json_path.name} is larger than {MAX_SIDECAR_BYTES} bytes")
    try:
        meta = json.loads(raw.decode("utf-8"), parse_constant=_refuse_constant)
    except RecursionError:
        raise DatasetError(f"{where}: sidecar {json_path.name} is not valid JSON (nested too deeply)") from None
    except (ValueError, UnicodeDecodeError) as e:  # JSONDecodeError is a ValueError; so are huge integers
        raise DatasetError(f"{where}: sidecar {json_path.name} is not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{where}: sidecar {json_path.name} must hold a JSON object")
    return meta


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_meta(meta: dict[str, Any], where: str) -> float:
    """Check the sidecar's keys and types, upgrading a version-1 sidecar in place (in memory:
    module docstring); returns the sample time [s]."""
    if meta.get("schema") != SCHEMA:
        raise DatasetError(f"{where}: sidecar schema is {meta.get('schema')!r}, expected {SCHEMA!r}")
    version = meta.get("schema_version")
    if not _is_int(version) or version not in READABLE_VERSIONS:
        raise DatasetError(f"{where}: schema_version {version!r}; this version of remus100-gym reads versions "
                           f"{' and '.join(map(str, READABLE_VERSIONS))} (an integer)")
    if version == 1:
        required: tuple[str, ...] = tuple(k for k in REQUIRED_META if k != "source")
    else:
        required = COMMON_META + (SIMULATOR_META if meta.get("source") == "simulator" else ())
    missing = [k for k in required if k not in meta]
    if missing:
        raise DatasetError(f"{where}: sidecar lacks {missing}")
    dt = meta["sample_time"]
    seconds = finite_real(dt)
    if seconds is None or seconds <= 0:
        raise DatasetError(f"{where}: sample_time must be a positive, finite number of seconds, got {str(dt)[:40]}")
    n = meta["n_samples"]
    if not _is_int(n) or not 0 <= n <= MAX_SAMPLES:
        raise DatasetError(f"{where}: n_samples must be an integer in [0, {MAX_SAMPLES}], got {str(n)[:40]}")
    check_name(meta["name"], where, DatasetError)
    if version == 1:
        if meta["channels"] != _v1_channel_metadata():
            raise DatasetError(f"{where}: channels {str(meta['channels'])[:300]} do not match the expected "
                               f"{_v1_channel_metadata()}")
        meta.update(schema_version=SCHEMA_VERSION, upgraded_from=1, source="simulator", channels=channel_metadata())
    source = meta["source"]
    if source not in SOURCES:
        raise DatasetError(f"{where}: source must be one of {SOURCES}, got {str(source)[:40]!r}")
    check_channels(meta["channels"], source, where, DatasetError)
    if source == "simulator":
        if not isinstance(meta["params"], dict):
            raise DatasetError(f"{where}: params must be a JSON object, got {str(meta['params'])[:40]}")
        if meta["mode"] not in MODES:
            raise DatasetError(f"{where}: mode must be one of {MODES}, got {str(meta['mode'])[:40]}")
        if not _is_int(meta["seed"]) or meta["seed"] < 0:
            raise DatasetError(f"{where}: seed must be a non-negative integer, got {str(meta['seed'])[:40]}")
    if not isinstance(meta["package_version"], str):
        raise DatasetError(f"{where}: package_version must be a string, got {str(meta['package_version'])[:40]}")
    sha = meta["arrays_sha256"]
    if not isinstance(sha, str) or not re.fullmatch(r"[0-9a-f]{64}", sha):
        raise DatasetError(f"{where}: arrays_sha256 must be 64 hexadecimal digits, got {str(sha)[:80]!r}")
    if "import" in meta and not isinstance(meta["import"], dict):
        raise DatasetError(f"{where}: import must be a JSON object, got {str(meta['import'])[:40]}")
    return float(dt)


def _read_member(z: zipfile.ZipFile, info: zipfile.ZipInfo, where: str) -> tuple[str, np.ndarray]:
    """One ``.npy`` member: its header is checked against the member's size and
    :data:`MAX_SAMPLES` before anything is allocated; only float64 is read."""
    if not info.filename.endswith(".npy") or info.is_dir():
        raise DatasetError(f"{where}: member {info.filename!r} of the .npz is not a .npy array")
    key = info.filename[:-4]
    with z.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f, max_header_size=10000)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f, max_header_size=10000)
        else:
            raise DatasetError(f"{where}: array {key!r} has .npy format version {version}, not 1.0 or 2.0")
        _check_dtype(dtype, key, where)
        if len(shape) not in (1, 2) or shape[0] > MAX_SAMPLES or any(d > MAX_CHANNELS for d in shape[1:]):
            raise DatasetError(f"{where}: array {key!r} has shape {shape}; at most {MAX_SAMPLES} rows of "
                               f"at most {MAX_CHANNELS} columns")
        size = int(np.prod(shape)) * dtype.itemsize
        header = f.tell()
        if info.file_size - header != size:
            raise DatasetError(f"{where}: array {key!r}: its header says shape {shape} ({size} bytes) but the "
                               f"member holds {info.file_size - header} bytes (corrupt or truncated)")
        data = f.read(size + 1)  # reading to the end checks the CRC
    if len(data) != size:
        raise DatasetError(f"{where}: array {key!r} holds {len(data)} bytes, not {size} (truncated)")
    a = np.frombuffer(bytearray(data), dtype=dtype).reshape(shape, order="F" if fortran else "C")
    return key, a


def _read_arrays(npz_path: Path, where: str) -> dict[str, np.ndarray]:
    """The arrays of ``npz_path``, every problem of the zip or of a member as a DatasetError."""
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(npz_path) as z:
            for info in z.infolist():
                key, a = _read_member(z, info, where)
                if key in arrays:
                    raise DatasetError(f"{where}: array {key!r} appears twice in the .npz")
                arrays[key] = a
    except DatasetError:
        raise
    except Exception as e:  # noqa: BLE001 - any failure of the zip or .npy parsers on a damaged file
        raise DatasetError(f"{where}: corrupt or truncated arrays ({type(e).__name__}: {str(e)[:200]})") from None
    return arrays


def load_dataset(path: "str | os.PathLike[str]") -> Dataset:
    """Load and validate ``NAME.npz`` + ``NAME.json`` (``path`` may name either or the stem).

    When the arrays do not match the sidecar's checksum and the previous arrays that
    :func:`remus_env.files.atomic_write_pair` keeps during an overwrite are there and match it,
    the overwrite was interrupted between its two renames: those previous arrays are loaded, with
    a ``RuntimeWarning`` saying so.

    :param path: the ``.npz``, the ``.json`` or their common stem
    :raises DatasetError: naming the file and what is wrong: missing file or sidecar, a folder
        in its place, invalid JSON (NaN/Infinity, nesting, huge numbers included), schema
        mismatch, missing or mistyped metadata, a name that is not :data:`NAME_PATTERN`,
        corrupt or truncated arrays, members that are not float64 ``.npy`` arrays, headers that
        disagree with the data, checksum mismatch, wrong shapes, NaN/inf values, sample times
        inconsistent with the sidecar.
    """
    npz_path, json_path = _paths(path)
    where = f"dataset {npz_path}"
    if not _is_file(npz_path, where, "array file"):
        raise DatasetError(f"{where}: file not found")
    if not _is_file(json_path, where, "sidecar"):
        raise DatasetError(f"{where}: sidecar {json_path.name} is missing")
    with pair_lock(npz_path, exclusive=False):  # no writer replaces the pair between the two reads
        meta = _read_sidecar(json_path, where)
        dt = _check_meta(meta, where)
        arrays = _read_arrays(npz_path, where)
        _validate_arrays(arrays, where, meta["channels"])
        if arrays_sha256(arrays) != meta["arrays_sha256"]:
            arrays = _previous_arrays(npz_path, meta, where)
    n = arrays["t"].shape[0]
    if n != meta["n_samples"]:
        raise DatasetError(f"{where}: {n} samples but the sidecar says {meta['n_samples']}")
    if "segments" not in meta:  # version 1, or a version-2 file written without (one segment)
        if n > 1 and not np.allclose(np.diff(arrays["t"]), dt, rtol=1e-9, atol=1e-9):
            raise DatasetError(f"{where}: sample times are not spaced by the sidecar's sample_time {dt} s")
        meta["segments"] = [[0, n]] if n else []
    check_segments(meta["segments"], arrays["t"], dt, where, DatasetError)
    return Dataset(arrays["t"], arrays["commands"], arrays["states"], meta, arrays.get("demanded"),
                   arrays.get("current"))


def _previous_arrays(npz_path: Path, meta: dict[str, Any], where: str) -> dict[str, np.ndarray]:
    """The arrays of an interrupted overwrite: the previous version, if it matches the sidecar."""
    mismatch = (f"{where}: arrays do not match the sidecar's checksum "
                f"(interrupted write or files from different saves)")
    backup = previous_version(npz_path)
    if backup is None:
        raise DatasetError(mismatch)
    try:
        arrays = _read_arrays(backup, f"{where} (previous version {backup.name})")
        _validate_arrays(arrays, f"{where} (previous version {backup.name})", meta["channels"])
    except DatasetError:
        raise DatasetError(mismatch) from None
    if arrays_sha256(arrays) != meta["arrays_sha256"]:
        raise DatasetError(mismatch)
    warnings.warn(f"{where}: interrupted write: the arrays do not match the sidecar, the previous version "
                  f"{backup.name} does; the previous version was loaded (save the dataset again to finish "
                  f"the write)", RuntimeWarning, stacklevel=3)
    return arrays


def block_rows(t: np.ndarray, seconds: float, centre: float = 0.5) -> tuple[int, int]:
    """The rows [a, b) of a block of ``seconds`` centred at the sample ``int(centre * len(t))``
    (a gap to cut out of a record, :func:`without_rows`).

    :param t: the record's time stamps [s]
    :param seconds: the block's length
    :param centre: where the block's centre lies, as a fraction of the record, in (0, 1)
    :raises ValueError: a centre outside (0, 1), or a block that leaves no record on one side
    """
    if not 0.0 < centre < 1.0:
        raise ValueError(f"a position must be a fraction in (0, 1) of the record, got {centre}")
    t = np.asarray(t, dtype=float)
    start = t[int(centre * len(t))] - seconds / 2
    inside = np.flatnonzero((t >= start) & (t < start + seconds))
    a, b = int(inside[0]), int(inside[-1]) + 1
    if a == 0 or b == len(t):
        raise ValueError(f"a {seconds:g} s block at {centre} of a {t[-1] - t[0]:.0f} s record reaches its end: "
                         f"choose a position further inside")
    return a, b


def without_rows(ds: Dataset, a: int, b: int) -> list[Dataset]:
    """``ds`` without rows [a, b): the two segments around them (``before_gap``, ``after_gap``),
    as a log with a gap would be imported (no NARX window crosses it)."""
    return [ds.subset(0, a, "before_gap"), ds.subset(b, len(ds), "after_gap")]


def split_dataset(ds: Dataset, fraction: float = 0.5) -> tuple[Dataset, Dataset]:
    """(train, validation): the first ``fraction`` of the samples and the rest (paper: halves)."""
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must be in (0, 1), got {fraction}")
    k = int(round(fraction * len(ds)))
    return ds.subset(0, k, "train"), ds.subset(k, len(ds), "validation")
