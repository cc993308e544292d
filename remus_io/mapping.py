"""The mapping: which logged signal is which dataset channel, in what unit and role.

A mapping is a TOML file (read with :mod:`tomllib`; on Python 3.10 install ``tomli``), the
same content as a dict (Python API, :meth:`Mapping.from_dict`) or command-line flags
(:func:`apply_flags`: ``--channel u=dvl_u:knots:output``, ``--time t:ms``, ``--sample-time 0.5``)::

    sample_time = 0.5            # s, the resampling target (required)
    name = "my_vehicle_run1"     # dataset name (default: the file's stem)
    [time]
    from = "t"                   # CSV column / MAT variable holding the stamps (bags: message stamps)
    unit = "s"                   # s | ms | us | ns  (default "s"; a CSV column of date-times is read as such)
    [channels.u]                 # the dataset channel's name is the key
    from = "dvl_u"               # the source key (CSV column, MAT variable, "topic:field.path")
    unit = "knots"               # the unit in the log (remus_io.units), converted to SI
    role = "output"              # output | state | auxiliary | input
    [cleaning]                   # optional
    max_gap = 2.0                # s; a hole longer than this splits the record (default 5 sample times)
    outliers = "flag"            # flag | drop | none (default "flag")
    outlier_threshold = 8.0      # robust z-score (default 8)
    min_segment = 10             # samples; shorter segments are dropped (default 10)
    fill = "split"               # split | interpolate: a missing sample of a channel logged at
                                 # the grid's rate (a dropped row) splits the record (default)
                                 # or is interpolated from its neighbours

Decisions:

- Channels keep the order of the file (TOML tables keep it). For the REMUS channel names
  (``u v w p q r x y z phi theta psi rpm delta_r delta_s``) ``unit`` defaults to the SI unit and
  ``role`` to the REMUS one (velocities output, pose state, commands input); every other channel
  must give both (a silent default would hide a unit mistake).
- Unknown keys anywhere are an error naming them (a typo must not be ignored).
- ``time.from`` defaults to ``"t"``; ``from`` of a channel defaults to the channel's name.
- A flag ``--channel NAME=FROM[:UNIT][:ROLE]`` adds or replaces one channel; UNIT and ROLE are
  read from the right (a bag key holds colons itself: ``u=/dvl:twist.linear.x:m/s:output``).
- :func:`dump_toml` writes a mapping back as TOML (the exporters write one beside the data).
- A mapping file ending in ``.json`` is read as JSON with the same structure; anything else as
  TOML (every exporter, the bag writer included, writes TOML: ``mapping.toml`` in a bag folder).

Every problem raises :class:`MappingError` (a ``ValueError``) naming the file and the key.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from remus_env.limits import check_document, load_json, load_toml
from remus_env.simulator import COMMAND_NAMES, OBSERVATION_NAMES

from .units import FACTORS, REMUS_QUANTITIES, UnitError, quantity_of, si_unit

#: the roles a channel may have (``input`` goes to ``commands``, the others to ``states``)
ROLES = ("output", "state", "auxiliary", "input")
#: REMUS channel roles
REMUS_ROLES = {**{n: ("output" if j < 6 else "state") for j, n in enumerate(OBSERVATION_NAMES)},
               **{n: "input" for n in COMMAND_NAMES}}
OUTLIER_MODES = ("flag", "drop", "none")
#: what a missing sample of a channel at the grid's rate becomes (remus_io.timeline, step 6)
FILL_MODES = ("split", "interpolate")
#: defaults of ``[cleaning]``: ``max_gap`` in sample times, the outlier threshold (robust z-score
#: of the differences, see :mod:`remus_io.timeline`), the shortest segment kept [samples]
MAX_GAP_SAMPLES = 5.0
OUTLIER_THRESHOLD = 8.0
MIN_SEGMENT = 10
#: the largest mapping file read
MAX_MAPPING_BYTES = 1 << 20


class LogError(ValueError):
    """A log that cannot be imported: a file, a column, a variable, its values (the message says which)."""


class MappingError(LogError):
    """A mapping that is incomplete or inconsistent (the message names the key)."""


@dataclass(frozen=True)
class ChannelSpec:
    """One dataset channel of a mapping.

    :param name: the dataset channel's name
    :param source: the source key (``from``) in the reader's series
    :param unit: the unit in the log
    :param role: one of :data:`ROLES`
    """

    name: str
    source: str
    unit: str
    role: str

    @property
    def quantity(self) -> str:
        """The channel's quantity (:func:`remus_io.units.quantity_of`)."""
        return quantity_of(self.unit, self.name)

    @property
    def si_unit(self) -> str:
        """The dataset unit of the channel."""
        return si_unit(self.quantity)


@dataclass(frozen=True)
class Cleaning:
    """The ``[cleaning]`` table (module docstring).

    :param max_gap: seconds; ``None``: :data:`MAX_GAP_SAMPLES` sample times
    :param outliers: one of :data:`OUTLIER_MODES`
    :param outlier_threshold: robust z-score above which a spike is an outlier
    :param min_segment: shortest segment kept [samples]
    :param fill: one of :data:`FILL_MODES`
    """

    max_gap: "float | None" = None
    outliers: str = "flag"
    outlier_threshold: float = OUTLIER_THRESHOLD
    min_segment: int = MIN_SEGMENT
    fill: str = "split"


@dataclass(frozen=True)
class Mapping:
    """A whole mapping (module docstring).

    :param sample_time: the resampling target [s]
    :param channels: the channels, in order
    :param name: the dataset name, ``None``: the file's stem
    :param time_from: the source key of the time stamps
    :param time_unit: their unit (s, ms, us, ns)
    :param cleaning: the cleaning settings
    """

    sample_time: float
    channels: tuple[ChannelSpec, ...]
    name: "str | None" = None
    time_from: str = "t"
    time_unit: str = "s"
    cleaning: Cleaning = field(default_factory=Cleaning)

    @property
    def max_gap(self) -> float:
        """The gap [s] beyond which the record is split."""
        if self.cleaning.max_gap is not None:
            return self.cleaning.max_gap
        return MAX_GAP_SAMPLES * self.sample_time

    def sources(self) -> list[str]:
        """The source keys of the channels (what a reader must provide), in order, without repeats."""
        return list(dict.fromkeys(c.source for c in self.channels))

    def to_dict(self) -> dict[str, Any]:
        """The mapping as the JSON/TOML structure of the module docstring (stored in ``meta["import"]``)."""
        clean: dict[str, Any] = {"outliers": self.cleaning.outliers,
                                 "outlier_threshold": self.cleaning.outlier_threshold,
                                 "min_segment": self.cleaning.min_segment, "fill": self.cleaning.fill}
        if self.cleaning.max_gap is not None:
            clean["max_gap"] = self.cleaning.max_gap
        out: dict[str, Any] = {"sample_time": self.sample_time}
        if self.name is not None:
            out["name"] = self.name
        out["time"] = {"from": self.time_from, "unit": self.time_unit}
        out["channels"] = {c.name: {"from": c.source, "unit": c.unit, "role": c.role} for c in self.channels}
        out["cleaning"] = clean
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str = "mapping") -> "Mapping":
        """Check and build a mapping from its dict form.

        :param data: the parsed TOML (or a dict written like it)
        :param where: what the messages start with (the file)
        :raises MappingError: naming the key and the problem
        """
        if not isinstance(data, dict):
            raise MappingError(f"{where}: a mapping must be a table (dict), got {type(data).__name__}")
        check_document(data, where, MappingError)
        _unknown(data, ("sample_time", "name", "time", "channels", "cleaning"), where)
        if "sample_time" not in data:
            raise MappingError(f"{where}: sample_time (the resampling target, seconds) is required")
        dt = _positive(data["sample_time"], f"{where}: sample_time")
        name = data.get("name")
        if name is not None and (not isinstance(name, str) or not name):
            raise MappingError(f"{where}: name must be a non-empty string, got {name!r}")
        time = data.get("time", {})
        if not isinstance(time, dict):
            raise MappingError(f"{where}: [time] must be a table, got {time!r}")
        _unknown(time, ("from", "unit"), f"{where}: [time]")
        time_from = _string(time.get("from", "t"), f"{where}: time.from")
        time_unit = _string(time.get("unit", "s"), f"{where}: time.unit")
        if time_unit not in FACTORS["time"]:
            raise MappingError(f"{where}: time.unit {time_unit!r} is not one of {list(FACTORS['time'])}")
        channels = data.get("channels")
        if not isinstance(channels, dict) or not channels:
            raise MappingError(f"{where}: [channels] must name at least one channel ([channels.NAME] tables)")
        specs = tuple(_channel(k, v, f"{where}: channels.{k}") for k, v in channels.items())
        cleaning = _cleaning(data.get("cleaning", {}), f"{where}: [cleaning]")
        mapping = cls(dt, specs, name, time_from, time_unit, cleaning)
        mapping.check(where)
        return mapping

    def check(self, where: str = "mapping") -> None:
        """The checks across channels: unique names, at least one output.

        :param where: what the messages start with
        :raises MappingError: naming the problem
        """
        names = [c.name for c in self.channels]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise MappingError(f"{where}: channel names {dup} appear twice")
        if not any(c.role == "output" for c in self.channels):
            raise MappingError(f"{where}: no channel has role 'output' (a model needs at least one to predict); "
                               f"channels: {', '.join(f'{c.name} ({c.role})' for c in self.channels)}")
        if self.cleaning.max_gap is not None and self.cleaning.max_gap <= self.sample_time:
            raise MappingError(f"{where}: cleaning.max_gap {self.cleaning.max_gap:g} s must be longer than the "
                               f"sample_time {self.sample_time:g} s")


def _unknown(table: dict[str, Any], allowed: tuple[str, ...], where: str) -> None:
    extra = [k for k in table if k not in allowed]
    if extra:
        raise MappingError(f"{where}: unknown keys {extra} (allowed: {list(allowed)})")


def _string(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise MappingError(f"{where} must be a non-empty string, got {value!r}")
    return value


def _positive(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise MappingError(f"{where} must be a positive number, got {value!r}")
    return float(value)


def _channel(name: Any, spec: Any, where: str) -> ChannelSpec:
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.-]{0,62}", name):
        raise MappingError(f"{where}: channel name {name!r} must be a letter or '_' then up to 62 letters, "
                           f"digits, '_', '.' or '-'")
    if isinstance(spec, str):  # channels.u = "dvl_u": only the source
        spec = {"from": spec}
    if not isinstance(spec, dict):
        raise MappingError(f"{where}: must be a table with from/unit/role, got {spec!r}")
    _unknown(spec, ("from", "unit", "role"), where)
    source = _string(spec.get("from", name), f"{where}.from")
    remus = name in REMUS_QUANTITIES
    if "unit" not in spec and not remus:
        raise MappingError(f"{where}: unit is required for a channel that is not a REMUS channel "
                           f"({', '.join(REMUS_QUANTITIES)})")
    if "role" not in spec and not remus:
        raise MappingError(f"{where}: role is required for a channel that is not a REMUS channel "
                           f"(one of {list(ROLES)})")
    unit = _string(spec["unit"], f"{where}.unit") if "unit" in spec else si_unit(REMUS_QUANTITIES[name])
    role = spec.get("role", REMUS_ROLES.get(name))
    if role not in ROLES:
        raise MappingError(f"{where}.role {role!r} is not one of {list(ROLES)}")
    try:
        quantity_of(unit, name)
    except UnitError as e:
        raise MappingError(f"{where}: {e}") from None
    return ChannelSpec(name, source, unit, str(role))


def _cleaning(table: Any, where: str) -> Cleaning:
    if not isinstance(table, dict):
        raise MappingError(f"{where} must be a table, got {table!r}")
    _unknown(table, ("max_gap", "outliers", "outlier_threshold", "min_segment", "fill"), where)
    max_gap = _positive(table["max_gap"], f"{where} max_gap") if "max_gap" in table else None
    outliers = table.get("outliers", "flag")
    if outliers not in OUTLIER_MODES:
        raise MappingError(f"{where} outliers {outliers!r} is not one of {list(OUTLIER_MODES)}")
    threshold = _positive(table.get("outlier_threshold", OUTLIER_THRESHOLD), f"{where} outlier_threshold")
    min_segment = table.get("min_segment", MIN_SEGMENT)
    if isinstance(min_segment, bool) or not isinstance(min_segment, int) or min_segment < 2:
        raise MappingError(f"{where} min_segment must be an integer >= 2, got {min_segment!r}")
    fill = table.get("fill", "split")
    if fill not in FILL_MODES:
        raise MappingError(f"{where} fill {fill!r} is not one of {list(FILL_MODES)}")
    return Cleaning(max_gap, str(outliers), threshold, int(min_segment), str(fill))


def load_mapping(path: "str | os.PathLike[str]") -> Mapping:
    """Read and check a mapping file (TOML; JSON when it ends in ``.json``).

    :param path: the ``.toml`` (or ``.json``) file
    :raises MappingError: for a missing or unreadable file, invalid TOML or an invalid mapping
    """
    p = Path(path)
    where = f"mapping {p}"
    try:
        raw = p.read_bytes()[: MAX_MAPPING_BYTES + 1]
    except FileNotFoundError:
        raise MappingError(f"{where}: file not found") from None
    except OSError as e:
        raise MappingError(f"{where}: cannot read ({e.strerror or e})") from None
    if len(raw) > MAX_MAPPING_BYTES:
        raise MappingError(f"{where}: larger than {MAX_MAPPING_BYTES} bytes")
    load = load_json if p.suffix.lower() == ".json" else load_toml  # bounded: depth, finite numbers, int64
    return Mapping.from_dict(load(raw, where, MappingError), where)


def as_mapping(mapping: "Mapping | dict[str, Any] | str | os.PathLike[str]") -> Mapping:
    """A :class:`Mapping` from a mapping, its dict form or a TOML file path."""
    if isinstance(mapping, Mapping):
        return mapping
    if isinstance(mapping, dict):
        return Mapping.from_dict(mapping)
    return load_mapping(mapping)


def parse_channel_flag(text: str) -> ChannelSpec:
    """``NAME=FROM[:UNIT][:ROLE]`` (module docstring) as a channel.

    :param text: the flag's value
    :raises MappingError: for a malformed value, an unknown unit or role
    """
    where = f"--channel {text!r}"
    if "=" not in text:
        raise MappingError(f"{where}: expected NAME=FROM[:UNIT][:ROLE], e.g. u=dvl_u:knots:output")
    name, rest = text.split("=", 1)
    parts = rest.split(":")
    spec: dict[str, str] = {}
    if len(parts) > 1 and parts[-1] in ROLES:
        spec["role"] = parts.pop()
    units = {u for table in FACTORS.values() for u in table if u}
    if len(parts) > 1 and parts[-1] in units:
        spec["unit"] = parts.pop()
    spec["from"] = ":".join(parts)
    if not spec["from"]:
        raise MappingError(f"{where}: FROM (the source key) is empty")
    return _channel(name.strip(), spec, where)


def apply_flags(base: "Mapping | None", channels: "list[str] | None" = None, time: "str | None" = None,
                sample_time: "float | None" = None, name: "str | None" = None, max_gap: "float | None" = None,
                outliers: "str | None" = None) -> Mapping:
    """The mapping ``base`` (or none) with the command line's flags applied on top.

    :param base: the mapping file's content, or ``None`` (then ``--sample-time`` and at least
        one ``--channel`` with role output are needed)
    :param channels: ``--channel`` values (each adds a channel or replaces the one of that name)
    :param time: ``--time FROM[:UNIT]``
    :param sample_time: ``--sample-time``
    :param name: ``--name``
    :param max_gap: ``--max-gap``
    :param outliers: ``--outliers``
    :raises MappingError: for a malformed flag or an incomplete result
    """
    if base is None:
        if sample_time is None:
            raise MappingError("no mapping: give --mapping FILE.toml or --sample-time and --channel options")
        base = Mapping(sample_time, ())
    specs = {c.name: c for c in base.channels}
    for text in channels or []:
        c = parse_channel_flag(text)
        specs[c.name] = c
    time_from, time_unit = base.time_from, base.time_unit
    if time is not None:
        head, _, tail = time.rpartition(":")
        if head and tail in FACTORS["time"]:
            time_from, time_unit = head, tail
        else:
            time_from = time
        if not time_from:
            raise MappingError(f"--time {time!r}: expected FROM[:UNIT], e.g. t:ms")
    cleaning = base.cleaning
    if max_gap is not None:
        cleaning = replace(cleaning, max_gap=_positive(max_gap, "--max-gap"))
    if outliers is not None:
        if outliers not in OUTLIER_MODES:
            raise MappingError(f"--outliers {outliers!r} is not one of {list(OUTLIER_MODES)}")
        cleaning = replace(cleaning, outliers=outliers)
    dt = _positive(sample_time, "--sample-time") if sample_time is not None else base.sample_time
    if not specs:
        raise MappingError("no channels: give them in the mapping file or with --channel NAME=FROM[:UNIT][:ROLE]")
    mapping = Mapping(dt, tuple(specs.values()), name if name is not None else base.name, time_from, time_unit,
                      cleaning)
    mapping.check("mapping (with the command-line options)")
    return mapping


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    raise TypeError(f"cannot write {v!r} as a TOML value")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else _toml_value(k)


def dump_toml(mapping: "Mapping | dict[str, Any]") -> str:
    """The mapping (or its dict form) as TOML text that :func:`load_mapping` reads back.

    :param mapping: the mapping
    """
    data = mapping.to_dict() if isinstance(mapping, Mapping) else mapping
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if not isinstance(v, dict):
            continue
        if k == "channels":
            for cname, spec in v.items():
                lines += ["", f"[channels.{_toml_key(cname)}]"]
                lines += [f"{_toml_key(a)} = {_toml_value(b)}" for a, b in spec.items()]
        else:
            lines += ["", f"[{_toml_key(k)}]"]
            lines += [f"{_toml_key(a)} = {_toml_value(b)}" for a, b in v.items()]
    return "\n".join(lines) + "\n"
