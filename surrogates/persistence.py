"""Model directories: ``model.json`` (metadata) + ``tensors.pt`` (a flat dict of tensors).

Channels: ``model.json`` records ``n_outputs``, ``n_inputs``, the channel names (``outputs``,
``inputs``) and units (``units`` of the outputs, ``input_units``), copied from the model's scaler,
which is what a model is rebuilt from (``scaler`` holds the names, units and ``n_outputs``). A
file written before these keys existed has none of them, nor ``n_outputs`` in its scaler, nor
``n_outputs``/``n_inputs`` in its NARX configuration: it loads as a REMUS model (six velocities,
three commands). A model given a record of other channels refuses it, naming both
(:func:`surrogates.narx.check_channels`).

Nothing is pickled: tensors are saved as a plain ``dict[str, Tensor]`` and read back with
``torch.load(..., weights_only=True)``; everything else (kind, configuration, scaler,
training record, package version, tensor shapes and a SHA-256 of the tensors) is JSON.
The pair is written with :func:`remus_env.files.atomic_write_pair`: a crash at any point
leaves the old pair or the new one, and a crash between the two renames leaves the previous
tensors beside the new ones, which :func:`load_model_files` finds and loads (with a warning
saying "interrupted write"). :func:`load_model_files` checks the schema, the version, the
types of the metadata and the checksum, or raises :class:`ModelFileError` saying what is
wrong -- and nothing else, whatever the directory holds; :func:`surrogates.registry.load`
rebuilds the model through its kind's class, whose ``from_state`` validates the content
(:func:`checked_tensor`, :func:`read_training`).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import pickle
import re
import warnings
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import torch

from remus_env.files import atomic_write_pair, pair_lock, previous_version

if TYPE_CHECKING:
    from .narx import Scaler

SCHEMA = "remus100-gym/model"
SCHEMA_VERSION = 1

#: tensor element types a model file may hold
_DTYPES = frozenset({torch.float64, torch.float32, torch.float16, torch.int64, torch.int32, torch.int16,
                     torch.int8, torch.uint8, torch.bool})


class ModelFileError(ValueError):
    """A model directory is missing, corrupt, from another schema or of the wrong kind."""


def tensors_sha256(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 over the names, dtypes, shapes and bytes of ``tensors`` (sorted by name).

    :param tensors: a flat dict of dense tensors
    """
    h = hashlib.sha256()
    for key in sorted(tensors):
        t = tensors[key].detach().contiguous().cpu()
        h.update(f"{key}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def save_model_files(directory: "str | os.PathLike[str]", meta: dict[str, Any],
                     tensors: dict[str, torch.Tensor]) -> Path:
    """Write ``directory/tensors.pt`` and ``directory/model.json`` as one pair
    (:func:`remus_env.files.atomic_write_pair`: an interrupted overwrite never loses the previous model).

    :param directory: the model directory (made if missing)
    :param meta: the model's metadata (JSON-serialisable, no NaN)
    :param tensors: the model's tensors
    """
    from remus_env import __version__

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    buf = io.BytesIO()
    torch.save(tensors, buf)
    meta = {**meta, "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "package_version": __version__,
            "tensors": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in tensors.items()},
            "tensors_sha256": tensors_sha256(tensors)}
    text = json.dumps(meta, indent=2, allow_nan=False) + "\n"
    atomic_write_pair(directory / "tensors.pt", lambda f: f.write(buf.getvalue()),
                      directory / "model.json", lambda f: f.write(text.encode()))
    return directory


# ----------------------------------------------------------------------------- reading
def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number {text[:40]} is out of the float range")
    return value


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not allowed (a saved model never holds NaN or Infinity)")


def _read_meta(path: Path, where: str) -> dict[str, Any]:
    """model.json parsed and checked: a dict of the right schema and version with well-typed sections."""
    try:
        text = path.read_text(encoding="utf-8")
        meta = json.loads(text, parse_float=_finite_float, parse_constant=_no_constant)
    except OSError as e:
        raise ModelFileError(f"{where}: model.json cannot be read ({type(e).__name__}: {e.strerror or e})") from None
    except RecursionError:
        raise ModelFileError(f"{where}: model.json is nested too deeply to be a model file") from None
    except (ValueError, UnicodeDecodeError) as e:  # JSONDecodeError, huge numbers, NaN
        raise ModelFileError(f"{where}: model.json is not valid JSON ({str(e)[:200]})") from None
    if not isinstance(meta, dict) or meta.get("schema") != SCHEMA:
        schema = meta.get("schema") if isinstance(meta, dict) else None
        raise ModelFileError(f"{where}: model.json is not a {SCHEMA} file (schema {str(schema)[:80]!r})")
    version = meta.get("schema_version")
    if type(version) is not int:  # bool is an int subclass: true must not pass for 1
        raise ModelFileError(f"{where}: schema_version must be an integer, got {str(version)[:40]!r}; this "
                             f"version of remus100-gym reads version {SCHEMA_VERSION}")
    if version != SCHEMA_VERSION:
        raise ModelFileError(f"{where}: schema_version {version!r}; this version of "
                             f"remus100-gym reads version {SCHEMA_VERSION}")
    for key in ("kind", "tensors_sha256", "tensors", "config"):
        if key not in meta:
            raise ModelFileError(f"{where}: model.json lacks {key!r}")
    types: dict[str, tuple[tuple[type, ...], str]] = {
        "kind": ((str,), "a string"), "tensors_sha256": ((str,), "a string"), "tensors": ((dict,), "an object"),
        "config": ((dict,), "an object"), "training": ((dict,), "an object"),
        "scaler": ((dict, type(None)), "an object or null"), "package_version": ((str,), "a string")}
    for key, (allowed, described) in types.items():
        if key in meta and not isinstance(meta[key], allowed):
            raise ModelFileError(f"{where}: model.json {key!r} must be {described}, got {type(meta[key]).__name__}")
    for key in ("outputs", "inputs", "units", "input_units"):
        if key in meta and not (isinstance(meta[key], list) and all(isinstance(v, str) for v in meta[key])):
            raise ModelFileError(f"{where}: model.json {key!r} must be a list of names")
    scaler = meta.get("scaler")
    for top, inner in ((("outputs", "inputs"), "variables"), (("units", "input_units"), "units")):
        if all(k in meta for k in top) and isinstance(scaler, dict) and inner in scaler \
                and meta[top[0]] + meta[top[1]] != scaler[inner]:
            raise ModelFileError(f"{where}: model.json's {top[0]} and {top[1]} {meta[top[0]] + meta[top[1]]} are "
                                 f"not its scaler's {inner} {str(scaler[inner])[:200]}")
    for key in ("n_outputs", "n_inputs"):
        if key in meta and not (type(meta[key]) is int and meta[key] >= 1):
            raise ModelFileError(f"{where}: model.json {key!r} must be a positive integer, got {str(meta[key])[:40]!r}")
    if not all(isinstance(v, dict) for v in meta["tensors"].values()):
        raise ModelFileError(f"{where}: model.json 'tensors' must map each tensor name to its shape and dtype")
    return meta


def _torch_reason(e: Exception) -> str:
    """Why ``torch.load`` refused a file, without torch's advice to load it unsafely."""
    message = str(e)
    if isinstance(e, pickle.UnpicklingError) or "weights_only" in message or "Weights only" in message:
        found = re.search(r"GLOBAL ([\w.]+)", message)
        what = f" (it refers to the Python object {found.group(1)})" if found else ""
        return (f"it holds something other than plain tensors{what}, and remus100-gym never unpickles "
                f"model files: save the model again with model.save()")
    first = message.strip().splitlines()[0] if message.strip() else ""
    return f"{type(e).__name__}: {first[:200]}"


def _read_tensors(path: Path, where: str) -> dict[str, torch.Tensor]:
    """A tensors file loaded without unpickling, checked to be a flat dict of dense tensors."""
    try:
        tensors = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as e:  # corrupt zip, truncated file, pickled objects refused by weights_only
        raise ModelFileError(f"{where}: {path.name} is corrupt or not a plain tensor file ({_torch_reason(e)})") from None
    if not isinstance(tensors, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                                for k, v in tensors.items()):
        raise ModelFileError(f"{where}: {path.name} must hold a dict of named tensors")
    odd = sorted(k for k, v in tensors.items() if v.layout != torch.strided or v.dtype not in _DTYPES)
    if odd:
        raise ModelFileError(f"{where}: {path.name}: tensors {odd} are not dense tensors of a numeric type")
    return tensors


def _mismatch(meta: dict[str, Any], tensors: dict[str, torch.Tensor]) -> "str | None":
    """Why ``tensors`` are not the ones model.json describes, or None when they are."""
    if set(tensors) != set(meta["tensors"]):
        return f"tensors {sorted(tensors)[:20]} are not model.json's {sorted(meta['tensors'])[:20]}"
    if tensors_sha256(tensors) != meta["tensors_sha256"]:
        return "the SHA-256 of the tensors is not model.json's checksum"
    return None


def load_model_files(directory: "str | os.PathLike[str]") -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Read and verify a model directory; returns (metadata, tensors).

    When ``tensors.pt`` does not match model.json's checksum but the previous version that an
    interrupted overwrite leaves beside it (:func:`remus_env.files.previous_version`) does, that
    previous version is loaded with a ``RuntimeWarning`` saying so.

    :param directory: the model directory
    :raises ModelFileError: anything wrong with the directory (and no other exception)
    """
    directory = Path(directory)
    where = f"model {directory}"
    if not directory.is_dir():
        raise ModelFileError(f"{where}: directory not found")
    meta_path, tensor_path = directory / "model.json", directory / "tensors.pt"
    for path, missing in ((meta_path, "model.json is missing (not a model directory?)"),
                          (tensor_path, "tensors.pt is missing")):
        if not path.exists():
            raise ModelFileError(f"{where}: {missing}")
        if not path.is_file():
            raise ModelFileError(f"{where}: {path.name} is not a file (a directory?)")
    with pair_lock(tensor_path, exclusive=False):  # no writer replaces the pair between the two reads
        meta = _read_meta(meta_path, where)
        tensors = _read_tensors(tensor_path, where)
    problem = _mismatch(meta, tensors)
    if problem is None:
        return meta, tensors
    backup = previous_version(tensor_path)
    if backup is not None:
        try:
            old = _read_tensors(backup, where)
        except ModelFileError:
            old = None
        if old is not None and _mismatch(meta, old) is None:
            warnings.warn(f"{where}: tensors.pt does not match model.json, but the previous version kept beside it "
                          f"({backup.name}) does: an interrupted write (a save stopped between its two renames). "
                          f"Loaded the previous version, which model.json describes; save the model again",
                          RuntimeWarning, stacklevel=2)
            return meta, old
    raise ModelFileError(f"{where}: tensors.pt does not match model.json's checksum ({problem}): an interrupted "
                         f"write or files from different saves"
                         + ("; the previous version kept beside it does not match either" if backup else ""))


# ----------------------------------------------------------------------------- content checks
def checked_tensor(tensors: dict[str, torch.Tensor], name: str, shape: "Sequence[int] | None" = None,
                   positive: bool = False, optional: bool = False) -> "torch.Tensor | None":
    """A tensor of a model's state, checked: present, floating point, finite, of ``shape``, > 0
    where ``positive``; for a kind's ``from_state``.

    :param tensors: the model's tensors
    :param name: the tensor's name
    :param shape: the expected shape (None: any)
    :param positive: every entry must be > 0 (widths, variances)
    :param optional: None when missing instead of an error
    :raises ValueError: naming the tensor and the problem
    """
    if name not in tensors:
        if optional:
            return None
        raise ValueError(f"tensor {name!r} is missing")
    t = tensors[name]
    if not isinstance(t, torch.Tensor) or not t.is_floating_point():
        raise ValueError(f"tensor {name!r} must be floating point, got {getattr(t, 'dtype', type(t).__name__)}")
    if shape is not None and tuple(t.shape) != tuple(shape):
        raise ValueError(f"tensor {name!r} has shape {tuple(t.shape)}, expected {tuple(shape)}")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"tensor {name!r} holds NaN or inf")
    if positive and not bool((t > 0).all()):
        raise ValueError(f"tensor {name!r} must be > 0 everywhere, its smallest entry is {float(t.min()):.3g}")
    return t


def _number(value: Any) -> bool:
    """A finite JSON number (bool is not; an int too large for a float is not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return -1e308 < value < 1e308  # compares huge ints exactly, without converting them


def read_training(meta: dict[str, Any]) -> dict[str, Any]:
    """The ``training`` section of a model's metadata, checked: ``train_seconds`` (a number >= 0,
    default 0), ``datasets`` (names, default none), ``sample_time`` (seconds > 0 or None), plus
    the section's other keys as they are.

    :param meta: the model's metadata
    :raises ValueError: naming the field and the problem
    """
    training = meta.get("training", {})
    if not isinstance(training, dict):
        raise ValueError(f"'training' must be an object, got {type(training).__name__}")
    out = dict(training)
    seconds = training.get("train_seconds", 0.0)
    if not (_number(seconds) and seconds >= 0):
        raise ValueError(f"training.train_seconds must be a number >= 0, got {str(seconds)[:40]!r}")
    out["train_seconds"] = float(seconds)
    datasets = training.get("datasets", [])
    if not (isinstance(datasets, list) and all(isinstance(d, str) for d in datasets)):
        raise ValueError("training.datasets must be a list of record names")
    out["datasets"] = list(datasets)
    dt = training.get("sample_time")
    if dt is not None and not (_number(dt) and dt > 0):
        raise ValueError(f"training.sample_time must be a positive number of seconds or null, got {str(dt)[:40]!r}")
    out["sample_time"] = None if dt is None else float(dt)
    return out


# ----------------------------------------------------------------------------- the kinds' base
class SavedModel:
    """What every model kind shares about its files: one :meth:`save`, the metadata it was
    loaded with (:attr:`meta`), its training provenance (:attr:`provenance`, written to
    ``model.json``) and how a horizon calibration is stored (:meth:`set_calibration`).

    A kind implements ``state() -> (metadata, tensors)`` and ``from_state``;
    :func:`surrogates.registry.load` sets :attr:`meta` and :attr:`provenance` of what it loads.
    """

    #: ``model.json`` as loaded (empty for a model built in this process; an instance's own once set)
    meta: Mapping[str, Any] = MappingProxyType({})
    #: how the model was trained: kind or preset, settings, budget, timings, calibration records
    provenance: Mapping[str, Any] = MappingProxyType({})
    #: how the model scales records (None until trained or loaded)
    scaler: "Scaler | None"

    def state(self) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
        raise NotImplementedError

    def save(self, directory: "str | os.PathLike[str]") -> Path:
        """Write the model to ``directory`` (``model.json`` + ``tensors.pt``, :func:`save_model_files`)."""
        meta, tensors = self.state()
        provenance = getattr(self, "provenance", None)
        if provenance:
            meta = {**meta, "provenance": dict(provenance)}
        return save_model_files(directory, meta, tensors)

    def restore_training(self, training: Mapping[str, Any]) -> None:
        """Set what every kind keeps of its ``model.json`` training record (checked on load): the
        training seconds, the dataset names, the sample time and the device it was trained on."""
        self.train_seconds = training["train_seconds"]
        self.trained_on = training["datasets"]
        self.sample_time = training["sample_time"]
        trained_device = training.get("device")
        self.trained_device = trained_device if isinstance(trained_device, str) else None

    def restore_scaled(self, meta: Mapping[str, Any], narx: Any) -> dict[str, Any]:
        """Set what a kind that scales its records keeps of ``model.json``: the scaler (required;
        its channels checked against ``narx``) and the horizon calibrations; return the checked
        training record (:func:`read_training`).

        :raises ValueError: naming the problem (the kind's ``from_state`` words it as a
            :class:`ModelFileError`)
        """
        from .calibration import tables_from_dict
        from .narx import Scaler, check_model_channels

        if meta.get("scaler") is None:
            raise ValueError("model.json has no scaler: the model could not scale a record")
        self.scaler = Scaler.from_dict(meta["scaler"])
        check_model_channels(narx, self.scaler)
        training = read_training(dict(meta))
        self.calibration = tables_from_dict(meta.get("calibration"), "calibration", self.scaler.outputs)
        return training

    def warm_start(self) -> dict[str, Any]:
        """Settings that start a new model of this kind from this trained one (a refit on more
        data): none by default; the grey-box gives its identified coefficients as the nominal set."""
        return {}

    def set_calibration(self, calibration: Any) -> None:
        """Store a horizon calibration (:func:`surrogates.horizon.calibrate`) under its propagation;
        ``ValueError`` for a kind without a predictive variance."""
        tables = getattr(self, "calibration", None)
        if not isinstance(tables, dict):
            raise ValueError(f"{getattr(self, 'kind', type(self).__name__)} has no predictive variance to calibrate")
        tables[calibration.propagation] = calibration
