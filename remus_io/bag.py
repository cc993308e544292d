"""ROS 2 bags: read any numeric message field as a :class:`~remus_io.series.Series`, write a dataset as a bag.

Reading and writing go through the pure-Python ``rosbags`` package (the ``import`` extra:
``pip install remus100-gym[import]``); it is imported when a function here is called, never at
``import remus_io``.

**What can be read.** ROS 2 bags in both storage formats, sqlite3 (``.db3``) and MCAP
(``.mcap``), compressed (zstd, file or message mode) or not: either the bag *folder* (the one
holding ``metadata.yaml``, what ``ros2 bag record`` writes) or a bare ``.db3`` / ``.mcap`` storage
file without its ``metadata.yaml`` (``rosbags`` reads the topics from the file itself), which
is also what a folder without ``metadata.yaml`` holding exactly one such file is read as (a
recording killed before it wrote its metadata). ROS 1
``.bag`` files are refused with a hint (``rosbags-convert`` turns them into ROS 2 bags).

**Keys.** A key is ``"topic:field.path"``: the topic name, one colon, then the path of a numeric
field inside the message, e.g. ``"/odom:twist.twist.linear.x"`` (nav_msgs/msg/Odometry),
``"/imu:angular_velocity.z"`` (sensor_msgs/msg/Imu), ``"/dvl:twist.linear.x"``
(geometry_msgs/msg/TwistStamped), ``"/depth:data"`` (std_msgs/msg/Float64). A path segment may
index an array or sequence: ``"/cmd:data[2]"`` (std_msgs/msg/Float64MultiArray),
``"/imu:orientation_covariance[0]"``, ``"/arr:items[1].value"``. Numeric means any integer or
floating-point field, and ``bool`` (read as 0/1); a string is refused. Two kinds of field are
computed rather than read:

- on a quaternion (any message type with float fields ``x y z w``, e.g.
  geometry_msgs/msg/Quaternion, and no real field of that name): ``.roll``, ``.pitch``, ``.yaw``,
  the **zyx Euler angles** [rad] of the rotation the quaternion describes (Hamilton convention,
  ``w`` the scalar part; the rotation is ``Rz(yaw) Ry(pitch) Rx(roll)``, the REMUS ``phi theta
  psi`` convention, :mod:`remus_env.dynamics`); the quaternion is normalised first, and a zero
  (unset) quaternion gives NaN. ``.yaw`` is **unwrapped** along the topic (continuous, like the
  simulator's ``psi``; it starts in (-pi, pi]); ``.yaw_wrapped`` is the raw angle in (-pi, pi].
  Roll is in (-pi, pi], pitch in [-pi/2, pi/2];
- on a ``builtin_interfaces/msg/Time`` or ``Duration`` (``"/imu:header.stamp"``): the seconds,
  ``sec + nanosec * 1e-9``.

**The frames are the log's.** Values come back as the bag holds them: ROS convention (REP 103) is
ENU / FLU (x forward, y left, z up), the REMUS model's NED / FRD (y starboard, z down). For a
vehicle logging in ROS conventions: ``v, w, q, r`` change sign, ``theta = -pitch`` and
``psi = pi/2 - yaw`` (ENU yaw from east, counter-clockwise), and earth-frame vectors swap x and y
and flip z; :mod:`remus_io.velocity` (``frd_from_flu``, ``ned_from_enu``, ``attitude_from_ros``)
does that conversion, not the reader.

**Time stamps.** With ``stamp="header"`` (the default) a message type with a top-level ``header``
(std_msgs/msg/Header) is stamped with ``header.stamp``, the time the data was taken; a message
without a header gets the bag's receive time (the time the recorder got it). A topic whose header
stamps are all zero (a driver that never fills them) falls back to the receive time with a
``UserWarning``. ``stamp="receive"`` uses the receive time for every topic. Times are float64
seconds as logged (epoch seconds for a real bag: about 0.2 microseconds of resolution), in the
order the bag holds the messages (receive-time order), not re-sorted: :mod:`remus_io.timeline`
cleans them.

**Message types.** A message is decoded with its type definition: the definitions the bag
carries (MCAP bags always do, so do sqlite3 bags of rosbag2 metadata version 8 and later and
every bag ``rosbags`` writes),
then those passed as ``msg_definitions`` (``{"my_msgs/msg/Dvl": "<the .msg text>"}``, nested
custom types given the same way or inlined in the ``ros2 interface show``-style text with
``===``/``MSG:`` separators), then the standard types of ``distro`` (a ``rosbags`` type store:
``"latest"``, ``"humble"``, ``"jazzy"``, ...). A custom message in an old sqlite3 bag therefore
needs its ``.msg`` text in ``msg_definitions``; the error says so.

**Errors** (:class:`BagError`, a :class:`remus_io.mapping.LogError` and so a ``ValueError``,
naming the bag and the key): a path that is no bag, a malformed key, a topic that is not in the
bag (the message lists the topics and their types), a topic that holds no messages, a field path
that does not exist in the message type (which segment, and the fields that do), a field that is
not numeric (a string, a message, an unindexed array), an index out of range (with the message's
time), a type without definition, an undecodable message. A missing path is a
``FileNotFoundError``.

**Writing** (:func:`write_bag`): see its docstring. The bag written is a folder with
``metadata.yaml`` (rosbag2 metadata version 8), the storage file and ``mapping.toml``, the import
mapping that reads it back into the same channels (``remus_io.import_log(BAG, BAG / "mapping.toml")``).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence

import numpy as np

from remus_env.dataset import Dataset
from remus_env.files import atomic_write
from remus_env.simulator import OBSERVATION_NAMES, OBSERVATION_UNITS

from .export import import_mapping
from .mapping import LogError, dump_toml
from .series import Series

#: how ``write_bag`` names the mapping file inside the bag folder
MAPPING_FILE = "mapping.toml"
#: frames of the odometry ``write_bag`` writes (REP 105 names with the REP 103 suffixes: the
#: pose is in a NED earth frame, the twist in the body's forward-right-down frame)
ODOM_FRAME = "odom_ned"
BODY_FRAME = "base_link_frd"
ODOM_TOPIC = "/odom"
COMMAND_TOPIC = "/command"
#: the rosbag2 metadata version written (the oldest ``rosbags`` writes)
BAG_VERSION: Literal[8] = 8
STORAGES = ("mcap", "sqlite3")
STAMPS = ("header", "receive")

_INSTALL_HINT = "ROS 2 bags need the rosbags package: pip install 'remus100-gym[import]' (or pip install rosbags)"
_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?")
_TOPIC = re.compile(r"/?[A-Za-z_~{][A-Za-z0-9_/{}~]*")
_NUMERIC = {"bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
            "float32", "float64", "octet"}
_TIME_TYPES = ("builtin_interfaces/msg/Time", "builtin_interfaces/msg/Duration")
_EULER = ("roll", "pitch", "yaw", "yaw_wrapped")
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4  # rosbags.interfaces.Nodetype



class BagError(LogError):
    """A bag cannot be read as asked (the message names the bag, the key and the problem)."""


def _rosbags() -> None:
    try:
        import rosbags  # noqa: F401
    except ImportError:  # pragma: no cover - the test extra installs it
        raise ImportError(_INSTALL_HINT) from None


# ---------------------------------------------------------------------------------------------
# quaternions (zyx Euler convention of the REMUS model)


def quaternion_from_euler(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """The unit quaternions ``[x y z w]`` (n, 4) of the zyx Euler angles: ``q = qz(psi) qy(theta) qx(phi)``.

    :param phi: roll [rad] (n,)
    :param theta: pitch [rad] (n,)
    :param psi: yaw [rad] (n,)
    """
    cr, sr = np.cos(np.asarray(phi) / 2), np.sin(np.asarray(phi) / 2)
    cp, sp = np.cos(np.asarray(theta) / 2), np.sin(np.asarray(theta) / 2)
    cy, sy = np.cos(np.asarray(psi) / 2), np.sin(np.asarray(psi) / 2)
    return np.stack([sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy,
                     cr * cp * cy + sr * sp * sy], axis=-1)


def euler_from_quaternion(q: np.ndarray) -> np.ndarray:
    """The zyx Euler angles ``[phi theta psi]`` (n, 3) of quaternions ``[x y z w]`` (n, 4).

    The quaternions are normalised first; a zero quaternion gives NaN. ``psi`` is wrapped to
    (-pi, pi] (unwrap it along a record with ``np.unwrap``).
    """
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    norm = np.linalg.norm(q, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / np.where(norm > 0, norm, np.nan)[:, None]
    x, y, z, w = q.T
    phi = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    psi = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([phi, theta, psi], axis=1)


# ---------------------------------------------------------------------------------------------
# keys and field paths


@dataclass
class _Field:
    """A key resolved against its message type: the steps to the value and what it is."""

    key: str
    topic: str
    steps: list[tuple[str, int]]  # (attribute, index or -1), in order
    virtual: str = ""  # "" | "roll" | "pitch" | "yaw" | "yaw_wrapped" | "time"
    sequence_steps: set[int] = field(default_factory=set)  # the steps that index a sequence (checked per message)


def _split_key(key: Any, where: str) -> tuple[str, str]:
    if not isinstance(key, str) or key.count(":") != 1:
        raise BagError(f"{where}: key {key!r} is not 'topic:field.path' (one colon), e.g. '/odom:twist.twist.linear.x' "
                       f"or '/depth:data'")
    topic, path = key.split(":")
    if not _TOPIC.fullmatch(topic):
        raise BagError(f"{where}: key {key!r}: {topic!r} is not a ROS topic name")
    if not path:
        raise BagError(f"{where}: key {key!r} names no field; e.g. '{topic}:data' for a std_msgs/msg/Float64")
    return topic, path


def _fields_of(fielddefs: Mapping[str, Any], msgtype: str) -> list[tuple[str, Any]]:
    return list(fielddefs[msgtype][1])


def _is_quaternion(fielddefs: Mapping[str, Any], msgtype: str) -> bool:
    kinds = {name: desc for name, desc in _fields_of(fielddefs, msgtype)}
    return all(c in kinds and kinds[c][0] == _BASE and kinds[c][1][0] in ("float32", "float64") for c in "xyzw")


def _describe(desc: Any) -> str:
    kind, detail = desc
    if kind == _BASE:
        return str(detail[0])
    if kind == _NAME:
        return str(detail)
    inner = _describe(detail[0])
    return f"{inner}[{detail[1]}]" if kind == _ARRAY else f"{inner}[]"


def _resolve(key: str, topic: str, path: str, msgtype: str, fielddefs: Mapping[str, Any], where: str) -> _Field:
    """Walk ``path`` through the type definitions: every problem is found here, before any message is read."""
    segments = path.split(".")
    out = _Field(key, topic, [])
    current: Any = (_NAME, msgtype)
    done = ""
    for i, segment in enumerate(segments):
        m = _SEGMENT.fullmatch(segment)
        if not m:
            raise BagError(f"{where}: key {key!r}: {segment!r} is not a field name (letters, digits, '_', "
                           f"optionally one index like data[2])")
        name, index = m.group(1), m.group(2)
        here = f"'{done}'" if done else "the message"
        if current[0] != _NAME:
            raise BagError(f"{where}: key {key!r}: {here} is a {_describe(current)}, it has no field {name!r}")
        typename = current[1]
        fields = dict(_fields_of(fielddefs, typename))
        last = i == len(segments) - 1
        if name not in fields:
            if last and index is None and name in _EULER and _is_quaternion(fielddefs, typename):
                out.virtual = name
                return out
            raise BagError(f"{where}: key {key!r}: {here} ({typename}) has no field {name!r}; its fields are "
                           f"{', '.join(fields) or 'none'}"
                           + ("; a quaternion's computed fields are roll, pitch, yaw, yaw_wrapped"
                              if _is_quaternion(fielddefs, typename) else ""))
        desc = fields[name]
        done = f"{done}.{name}" if done else name
        if index is not None:
            if desc[0] not in (_ARRAY, _SEQUENCE):
                raise BagError(f"{where}: key {key!r}: '{done}' is a {_describe(desc)}, not an array: it cannot be "
                               f"indexed with [{index}]")
            if desc[0] == _ARRAY and int(index) >= desc[1][1]:
                raise BagError(f"{where}: key {key!r}: index {index} is out of range for '{done}', a "
                               f"{_describe(desc)}")
            if desc[0] == _SEQUENCE:
                out.sequence_steps.add(len(out.steps))
            out.steps.append((name, int(index)))
            done = f"{done}[{index}]"
            desc = desc[1][0]
        else:
            out.steps.append((name, -1))
        current = desc
    if current[0] == _BASE:
        if current[1][0] not in _NUMERIC:
            raise BagError(f"{where}: key {key!r}: '{done}' is a {current[1][0]}, not a number")
        return out
    if current[0] == _NAME:
        if current[1] in _TIME_TYPES:
            out.virtual = "time"
            return out
        names = [n for n, _ in _fields_of(fielddefs, current[1])]
        extra = " (or roll, pitch, yaw)" if _is_quaternion(fielddefs, current[1]) else ""
        raise BagError(f"{where}: key {key!r}: '{done}' is a message ({current[1]}), not a number; name one of its "
                       f"fields: {', '.join(names)}{extra}")
    raise BagError(f"{where}: key {key!r}: '{done}' is an array ({_describe(current)}), not a number; index it, e.g. "
                   f"'{topic}:{path}[0]'")


def _value(msg: Any, f: _Field, where: str, when: float) -> Any:
    obj = msg
    for j, (name, index) in enumerate(f.steps):
        obj = getattr(obj, name)
        if index >= 0:
            if j in f.sequence_steps and index >= len(obj):
                raise BagError(f"{where}: key {f.key!r}: the message at t = {when:.9f} s holds {len(obj)} elements "
                               f"in '{name}', index {index} is out of range")
            obj = obj[index]
    if f.virtual == "time":
        return obj.sec + obj.nanosec * 1e-9
    if f.virtual:
        return (obj.x, obj.y, obj.z, obj.w)
    return obj


# ---------------------------------------------------------------------------------------------
# reading


def _bag_path(path: "str | os.PathLike[str]") -> tuple[Path, str]:
    p = Path(path)
    where = f"bag {p}"
    if not p.exists():
        raise FileNotFoundError(f"{where}: no such file or folder")
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            files = sorted(f for f in p.iterdir() if f.suffix.lower() in (".db3", ".mcap") and f.is_file())
            if len(files) == 1:  # a recording killed before it wrote its metadata
                return files[0], where
            raise BagError(f"{where}: a ROS 2 bag folder holds metadata.yaml, this one does not, and it holds "
                           f"{len(files)} .db3/.mcap files (pass the one to read)")
    elif p.suffix.lower() == ".bag":
        raise BagError(f"{where}: a ROS 1 bag; convert it to ROS 2 first (rosbags-convert --src {p.name} --dst DIR)")
    elif p.suffix.lower() not in (".db3", ".mcap"):
        raise BagError(f"{where}: not a ROS 2 bag (a folder with metadata.yaml, a .db3 or an .mcap file)")
    return p, where


def _store_name(distro: str) -> Any:
    from rosbags.typesys import Stores

    name = distro.lower()
    for s in Stores:
        if s.value in (name, f"ros2_{name}") and s.value != "ros1_noetic":
            return s
    names = sorted(s.value.removeprefix("ros2_") for s in Stores if s.value.startswith("ros2_")) + ["latest"]
    raise ValueError(f"distro {distro!r} is not a rosbags ROS 2 type store; one of {', '.join(names)}")


def _definitions(conn: Any) -> dict[str, Any]:
    """The type definitions a connection carries (empty for a bag without them)."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    fmt, data = conn.msgdef.format, conn.msgdef.data
    if fmt == MessageDefinitionFormat.MSG and data:
        return dict(get_types_from_msg(data, conn.msgtype))
    if fmt == MessageDefinitionFormat.IDL and data:
        sep = "=" * 80 + "\n"
        typs: dict[str, Any] = {}
        parts = data.split(sep)[1:] if data.startswith(f"{sep}IDL: ") else [data]
        for part in parts:
            typs.update(get_types_from_idl(part.split("\n", 1)[1] if part.startswith("IDL: ") else part))
        return typs
    return {}


def _closure(names: Sequence[str], known: Mapping[str, Any]) -> set[str]:
    """``names`` and every type their fields use, as far as ``known`` defines them."""
    todo, seen = list(names), set()
    while todo:
        name = todo.pop()
        if name in seen or name not in known:
            continue
        seen.add(name)
        for _, desc in known[name][1]:
            while desc[0] in (_ARRAY, _SEQUENCE):
                desc = desc[1][0]
            if desc[0] == _NAME:
                todo.append(desc[1])
    return seen


def _typestore(connections: Sequence[Any], msg_definitions: Mapping[str, str], distro: str, where: str) -> Any:
    """A type store for ``connections``: the bag's definitions, then the user's, then the distro's."""
    from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

    known: dict[str, Any] = dict(get_typestore(_store_name(distro)).fielddefs)
    for name, text in msg_definitions.items():
        try:
            known.update(get_types_from_msg(text, _type_name(name)))
        except Exception as e:  # noqa: BLE001 - the parser's errors are of several kinds
            raise BagError(f"{where}: msg_definitions[{name!r}] is not a .msg definition ({e})") from None
    for conn in connections:
        try:
            known.update(_definitions(conn))
        except Exception as e:  # noqa: BLE001
            raise BagError(f"{where}: the definition of {conn.msgtype} stored in the bag cannot be parsed ({e})") from None
    missing = sorted({c.msgtype for c in connections if c.msgtype not in known})
    if missing:
        raise BagError(f"{where}: no definition of {', '.join(missing)}: the bag does not carry it and it is not a "
                       f"standard type; pass msg_definitions={{'{missing[0]}': '<the .msg text>'}}")
    needed = _closure([c.msgtype for c in connections], known)
    store = get_typestore(Stores.EMPTY)
    undefined = sorted(_referenced(needed, known) - needed - set(store.fielddefs))
    if undefined:
        raise BagError(f"{where}: no definition of {', '.join(undefined)} (used by the topics' message types); pass "
                       f"msg_definitions={{'{undefined[0]}': '<the .msg text>'}}")
    try:
        store.register({k: known[k] for k in needed if k not in store.fielddefs})
    except TypesysError as e:
        raise BagError(f"{where}: the message definitions do not fit together ({e})") from None
    return store


def _referenced(names: set[str], known: Mapping[str, Any]) -> set[str]:
    """Every type the fields of ``names`` use (defined or not)."""
    out: set[str] = set()
    for name in names:
        for _, desc in known[name][1]:
            while desc[0] in (_ARRAY, _SEQUENCE):
                desc = desc[1][0]
            if desc[0] == _NAME:
                out.add(desc[1])
    return out


def _type_name(name: str) -> str:
    """``pkg/Type`` as ROS 2 spells it in a bag, ``pkg/msg/Type``."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def _topic_list(reader: Any) -> str:
    topics = reader.topics
    if not topics:
        return "the bag holds no topics"
    return "topics: " + ", ".join(f"{name} ({info.msgtype}, {info.msgcount} messages)"
                                  for name, info in sorted(topics.items()))


def _has_header(fielddefs: Mapping[str, Any], msgtype: str) -> bool:
    return any(name == "header" and desc == (_NAME, "std_msgs/msg/Header") for name, desc in fielddefs[msgtype][1])


def _unwrap(a: np.ndarray) -> np.ndarray:
    out = a.copy()
    ok = np.isfinite(a)
    out[ok] = np.unwrap(a[ok])
    return out


def _messages(reader: Any, connections: list[Any], where: str) -> Any:
    """``reader.messages(connections=...)``, a damaged storage file (rosbags' ``ReaderError``,
    sqlite's and the MCAP parser's errors, met while iterating) as one :class:`BagError`."""
    it = reader.messages(connections=connections)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as e:  # noqa: BLE001 - ReaderError, sqlite3 and mcap errors of a damaged file
            raise BagError(f"{where}: the storage cannot be read past a point ({type(e).__name__}: "
                           f"{' '.join(str(e).split())[:200]})") from None
        yield item


def read_bag(path: "str | os.PathLike[str]", keys: Sequence[str], *, stamp: str = "header",
             msg_definitions: "Mapping[str, str] | None" = None, distro: str = "latest") -> dict[str, Series]:
    """Read message fields of a ROS 2 bag as raw series (the module docstring has the details).

    :param path: the bag folder (with ``metadata.yaml``) or a bare ``.db3`` / ``.mcap`` file
    :param keys: ``"topic:field.path"`` keys, e.g. ``"/odom:twist.twist.linear.x"``,
        ``"/imu:orientation.yaw"``, ``"/cmd:data[2]"``
    :param stamp: ``"header"``: ``header.stamp`` where the message has a header, else the receive
        time; ``"receive"``: the receive time always
    :param msg_definitions: ``.msg`` texts of custom types the bag does not carry, by type name
        (``"pkg/msg/Type"``)
    :param distro: the ``rosbags`` type store of the standard types for bags without definitions
    :returns: one :class:`~remus_io.series.Series` per key (t in seconds, float64 values)
    :raises FileNotFoundError: no such path
    :raises BagError: see the module docstring
    """
    _rosbags()
    from rosbags.rosbag2 import Reader

    p, where = _bag_path(path)
    if stamp not in STAMPS:
        raise ValueError(f"stamp must be one of {STAMPS}, got {stamp!r}")
    keys = list(keys)
    if not keys:
        raise BagError(f"{where}: no keys to read")
    parsed = {key: _split_key(key, where) for key in keys}
    alias = None
    if p.is_file() and p.suffix != p.suffix.lower():  # rosbags tells the storage by the exact suffix: X.MCAP
        alias = Path(tempfile.mkdtemp(prefix=".remus-bag-"))
        (alias / (p.stem + p.suffix.lower())).symlink_to(p.resolve())
    try:
        reader = Reader(alias / (p.stem + p.suffix.lower()) if alias else p)
        reader.open()
    except Exception as e:  # noqa: BLE001 - rosbags raises ReaderError, yaml, sqlite and mcap errors
        if alias:
            shutil.rmtree(alias, ignore_errors=True)
        raise BagError(f"{where}: cannot open ({type(e).__name__}: {e})") from None
    try:
        by_topic: dict[str, list[Any]] = {}
        for conn in reader.connections:
            by_topic.setdefault(conn.topic, []).append(conn)
        wanted = sorted({topic for topic, _ in parsed.values()})
        for topic in wanted:
            if topic not in by_topic:
                raise BagError(f"{where}: no topic {topic!r} (asked for by {[k for k in keys if parsed[k][0] == topic]});"
                               f" {_topic_list(reader)}")
            types = sorted({c.msgtype for c in by_topic[topic]})
            if len(types) > 1:
                raise BagError(f"{where}: topic {topic!r} carries several message types {types}; cannot read it")
        connections = [c for t in wanted for c in by_topic[t]]
        store = _typestore(connections, dict(msg_definitions or {}), distro, where)
        msgtype = {t: by_topic[t][0].msgtype for t in wanted}
        fields = {key: _resolve(key, topic, path_, msgtype[topic], store.fielddefs, where)
                  for key, (topic, path_) in parsed.items()}
        use_header = {t: stamp == "header" and _has_header(store.fielddefs, msgtype[t]) for t in wanted}
        receive: dict[str, list[float]] = {t: [] for t in wanted}
        header: dict[str, list[float]] = {t: [] for t in wanted}
        values: dict[str, list[Any]] = {key: [] for key in keys}
        per_topic = {t: [fields[k] for k in keys if parsed[k][0] == t] for t in wanted}
        for conn, ns, raw in _messages(reader, connections, where):
            topic = conn.topic
            when = ns // 10 ** 9 + (ns % 10 ** 9) * 1e-9  # as a header stamp is: the same float for the same time
            try:
                msg = store.deserialize_cdr(raw, conn.msgtype)
            except Exception as e:  # noqa: BLE001
                raise BagError(f"{where}: topic {topic!r}: the message received at t = {when:.9f} s cannot be "
                               f"decoded as {conn.msgtype} ({type(e).__name__}: {e})") from None
            receive[topic].append(when)
            if use_header[topic]:
                header[topic].append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
            for f in per_topic[topic]:
                values[f.key].append(_value(msg, f, where, when))
    finally:
        reader.close()
        if alias:
            shutil.rmtree(alias, ignore_errors=True)
    for topic in wanted:
        if not receive[topic]:
            raise BagError(f"{where}: topic {topic!r} ({msgtype[topic]}) holds no messages")
    times: dict[str, np.ndarray] = {}
    for topic in wanted:
        t = np.array(header[topic] if use_header[topic] else receive[topic], dtype=np.float64)
        if use_header[topic] and not np.any(t):
            warnings.warn(f"{where}: topic {topic!r}: every header.stamp is zero; using the receive time",
                          UserWarning, stacklevel=2)
            t = np.array(receive[topic], dtype=np.float64)
        times[topic] = t
    out: dict[str, Series] = {}
    for key in keys:
        f = fields[key]
        if f.virtual in _EULER:
            euler = euler_from_quaternion(np.array(values[key], dtype=np.float64))
            column = {"roll": 0, "pitch": 1, "yaw": 2, "yaw_wrapped": 2}[f.virtual]
            v = euler[:, column]
            if f.virtual == "yaw":
                v = _unwrap(v)
        else:
            v = np.array(values[key], dtype=np.float64)
        out[key] = Series(key, times[f.topic], v)
    return out


# ---------------------------------------------------------------------------------------------
# writing


def _channels(ds: Dataset, group: str) -> tuple[list[str], list[str]]:
    """Names and units of the ``states`` or ``commands`` columns (schema 1: the simulator's)."""
    meta = ds.channels.get(group, {})
    width = (ds.states if group == "states" else ds.commands).shape[1]
    names = [str(n) for n in meta.get("names", [])]
    units = [str(u) for u in meta.get("units", [])]
    if not len(names) == len(units) == width:
        raise ValueError(f"dataset {ds.name!r}: {group} has {width} columns but the channels give {len(names)} names "
                         f"and {len(units)} units")
    return names, units


def _topic_for(name: str, used: set[str], where: str) -> str:
    topic = "/" + re.sub(r"[^A-Za-z0-9_]", "_", name)
    if topic[1].isdigit():
        topic = "/_" + topic[1:]
    if topic in used:
        raise ValueError(f"{where}: channel {name!r} would be written on topic {topic}, which another channel uses")
    used.add(topic)
    return topic


def _fsync_tree(folder: Path) -> None:
    for p in folder.iterdir():
        if p.is_file():
            with open(p, "rb") as f:
                os.fsync(f.fileno())


def write_bag(ds: Dataset, path: "str | os.PathLike[str]", storage: str = "mcap", *,
              overwrite: bool = False) -> dict[str, Any]:
    """Write a dataset as a ROS 2 bag folder, atomically; return the mapping that imports it back.

    What is written (receive time = ``header.stamp`` = the sample time ``t``, in nanoseconds):

    - states that are the REMUS 12 (the simulator's names ``u v w p q r x y z phi theta psi`` in SI
      units and radians): one nav_msgs/msg/Odometry per sample on ``/odom``, ``header.frame_id``
      :data:`ODOM_FRAME` (NED), ``child_frame_id`` :data:`BODY_FRAME` (forward-right-down): pose
      position ``x y z``, orientation the quaternion of ``phi theta psi`` (zyx), twist linear
      ``u v w`` and angular ``p q r`` in the body frame, as ROS defines Odometry's twist;
      covariances zero (unknown). Read back with ``.roll/.pitch/.yaw`` of the orientation (psi
      unwrapped: a record whose ``psi`` starts outside (-pi, pi] comes back shifted by 2 pi k);
    - any other states: one std_msgs/msg/Float64 per channel on ``/<name>`` (characters other
      than letters, digits and ``_`` replaced by ``_``), in the dataset's units;
    - the commands (when there are any): std_msgs/msg/Float64MultiArray on :data:`COMMAND_TOPIC`,
      ``data`` the commands in the dataset's units, ``layout.dim`` one dimension labelled with the
      comma-separated channel names (size and stride the number of commands).

    The optional ``demanded`` array is not written. The mapping is
    :func:`remus_io.export.import_mapping`'s, as for the CSV and MAT exports (sample time, name,
    channels ``{"from", "unit", "role"}``, ``[cleaning]`` that brings the segments back; a ``rad``
    channel whose values leave +-2 pi, an unwrapped heading, is declared ``rad_unwrapped``); it is
    returned and written as :data:`MAPPING_FILE` (TOML, :func:`remus_io.mapping.load_mapping`) in the
    bag folder. The bag is built in a temporary folder beside ``path`` and renamed into place:
    readers see no bag, the old one or the whole new one.

    :param ds: the dataset (schema 1 or 2)
    :param path: the bag folder to create
    :param storage: ``"mcap"`` or ``"sqlite3"``
    :param overwrite: replace an existing ``path`` (else it is an error)
    :returns: the mapping
    :raises ValueError: a bad storage, times that are negative or do not increase, non-finite
        values, channels that do not match the arrays, or channel names that collide as topics
    :raises FileExistsError: ``path`` exists and ``overwrite`` is false
    """
    _rosbags()
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    where = f"bag {path}"
    if storage not in STORAGES:
        raise ValueError(f"{where}: storage must be one of {STORAGES}, got {storage!r}")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{where}: exists already (pass overwrite=True to replace it)")
    t = np.asarray(ds.t, dtype=np.float64).reshape(-1)
    states = np.asarray(ds.states, dtype=np.float64)
    commands = np.asarray(ds.commands, dtype=np.float64)
    if states.ndim != 2 or commands.ndim != 2 or len(states) != t.size or len(commands) != t.size:
        raise ValueError(f"{where}: dataset {ds.name!r}: states {states.shape} and commands {commands.shape} "
                         f"must have one row per time ({t.size})")
    if t.size == 0:
        raise ValueError(f"{where}: dataset {ds.name!r} has no samples")
    for label, a in (("t", t), ("states", states), ("commands", commands)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: dataset {ds.name!r}: '{label}' has non-finite values")
    if t[0] < 0 or np.any(np.diff(t) <= 0) or t[-1] >= 2.0 ** 31:
        raise ValueError(f"{where}: dataset {ds.name!r}: times must be >= 0 s, below 2**31 s and increasing (ROS time)")
    state_names, state_units = _channels(ds, "states")
    command_names, command_units = _channels(ds, "commands")
    remus = state_names == list(OBSERVATION_NAMES) and state_units == list(OBSERVATION_UNITS)
    columns: dict[str, str] = {}
    units: dict[str, str] = {}
    used = {ODOM_TOPIC, COMMAND_TOPIC}
    if remus:
        odom_fields = ("twist.twist.linear.x", "twist.twist.linear.y", "twist.twist.linear.z",
                       "twist.twist.angular.x", "twist.twist.angular.y", "twist.twist.angular.z",
                       "pose.pose.position.x", "pose.pose.position.y", "pose.pose.position.z",
                       "pose.pose.orientation.roll", "pose.pose.orientation.pitch", "pose.pose.orientation.yaw")
        sources = [f"{ODOM_TOPIC}:{f}" for f in odom_fields]
    else:
        sources = [f"{_topic_for(n, used, where)}:data" for n in state_names]
    sources += [f"{COMMAND_TOPIC}:data[{j}]" for j in range(len(command_names))]
    for name, src, unit, values in zip(state_names + command_names, sources, state_units + command_units,
                                       np.column_stack([states, commands]).T):
        if name in columns:
            raise ValueError(f"{where}: channel name {name!r} appears twice (states and commands)")
        columns[name] = src
        # an angle beyond +-2 pi is a heading unwrapped over turns: declared so (remus_io.units)
        units[name] = "rad_unwrapped" if unit == "rad" and np.any(np.abs(values) > 2 * np.pi) else unit
    mapping = import_mapping(ds, columns, units)

    store = get_typestore(Stores.LATEST)
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    ns = np.round(t * 1e9).astype(np.int64)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        staged = tmp / path.name
        with Writer(staged, version=BAG_VERSION, storage_plugin=plugin) as writer:
            if remus:
                odom = writer.add_connection(ODOM_TOPIC, "nav_msgs/msg/Odometry", typestore=store)
            else:
                scalar = {name: writer.add_connection(src.split(":")[0], "std_msgs/msg/Float64", typestore=store)
                          for name, src in zip(state_names, sources)}
            if command_names:
                command = writer.add_connection(COMMAND_TOPIC, "std_msgs/msg/Float64MultiArray", typestore=store)
                layout = T["std_msgs/msg/MultiArrayLayout"](
                    dim=[T["std_msgs/msg/MultiArrayDimension"](label=",".join(command_names), size=len(command_names),
                                                               stride=len(command_names))], data_offset=0)
            if remus:
                quat = quaternion_from_euler(states[:, 9], states[:, 10], states[:, 11])
            V3, zeros36 = T["geometry_msgs/msg/Vector3"], np.zeros(36)
            for k in range(t.size):
                stamp = Time(sec=int(ns[k] // 10 ** 9), nanosec=int(ns[k] % 10 ** 9))
                if remus:
                    s = states[k]
                    msg = T["nav_msgs/msg/Odometry"](
                        header=Header(stamp=stamp, frame_id=ODOM_FRAME), child_frame_id=BODY_FRAME,
                        pose=T["geometry_msgs/msg/PoseWithCovariance"](
                            pose=T["geometry_msgs/msg/Pose"](
                                position=T["geometry_msgs/msg/Point"](x=s[6], y=s[7], z=s[8]),
                                orientation=T["geometry_msgs/msg/Quaternion"](
                                    x=quat[k, 0], y=quat[k, 1], z=quat[k, 2], w=quat[k, 3])),
                            covariance=zeros36),
                        twist=T["geometry_msgs/msg/TwistWithCovariance"](
                            twist=T["geometry_msgs/msg/Twist"](linear=V3(x=s[0], y=s[1], z=s[2]),
                                                               angular=V3(x=s[3], y=s[4], z=s[5])),
                            covariance=zeros36))
                    writer.write(odom, int(ns[k]), store.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
                else:
                    for j, name in enumerate(state_names):
                        writer.write(scalar[name], int(ns[k]),
                                     store.serialize_cdr(T["std_msgs/msg/Float64"](data=float(states[k, j])),
                                                         "std_msgs/msg/Float64"))
                if command_names:
                    msg = T["std_msgs/msg/Float64MultiArray"](layout=layout, data=commands[k].copy())
                    writer.write(command, int(ns[k]), store.serialize_cdr(msg, "std_msgs/msg/Float64MultiArray"))
        text = dump_toml(mapping)
        atomic_write(staged / MAPPING_FILE, lambda f: f.write(text.encode()))
        _fsync_tree(staged)
        if path.exists() or path.is_symlink():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            os.replace(path, old / path.name)
            os.replace(staged, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(staged, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return mapping


def mapping_keys(mapping: Mapping[str, Any]) -> list[str]:
    """The source keys (``"from"``) of a mapping, in channel order: what :func:`read_bag` is given."""
    return [str(c["from"]) for c in mapping["channels"].values()]

