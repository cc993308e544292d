"""Model directories: ``model.json`` (metadata) + ``tensors.pt`` (a flat dict of tensors).

Nothing is pickled: tensors are saved as a plain ``dict[str, Tensor]`` and read back with
``torch.load(..., weights_only=True)``; everything else (kind, configuration, scaler,
training record, package version, tensor shapes and a SHA-256 of the tensors) is JSON.
Files are written to temporary names and renamed, tensors first. :func:`load_model_files` checks
the schema, the version and the checksum, or raises :class:`ModelFileError` saying what is
wrong; :func:`surrogates.registry.load` rebuilds the model through its kind's class.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path
from typing import Any

import torch

from remus_env.files import atomic_write

SCHEMA = "remus100-gym/model"
SCHEMA_VERSION = 1


class ModelFileError(ValueError):
    """A model directory is missing, corrupt, from another schema or of the wrong kind."""


def tensors_sha256(tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for key in sorted(tensors):
        t = tensors[key].detach().contiguous().cpu()
        h.update(f"{key}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def save_model_files(directory: "str | os.PathLike[str]", meta: dict[str, Any],
                     tensors: dict[str, torch.Tensor]) -> Path:
    """Write ``directory/tensors.pt`` then ``directory/model.json`` atomically."""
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
    atomic_write(directory / "tensors.pt", lambda f: f.write(buf.getvalue()))
    atomic_write(directory / "model.json", lambda f: f.write(text.encode()))
    return directory


def load_model_files(directory: "str | os.PathLike[str]") -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Read and verify a model directory; returns (metadata, tensors)."""
    directory = Path(directory)
    where = f"model {directory}"
    if not directory.is_dir():
        raise ModelFileError(f"{where}: directory not found")
    meta_path, tensor_path = directory / "model.json", directory / "tensors.pt"
    if not meta_path.exists():
        raise ModelFileError(f"{where}: model.json is missing (not a model directory?)")
    if not tensor_path.exists():
        raise ModelFileError(f"{where}: tensors.pt is missing")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ModelFileError(f"{where}: model.json is not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("schema") != SCHEMA:
        schema = meta.get("schema") if isinstance(meta, dict) else None
        raise ModelFileError(f"{where}: model.json is not a {SCHEMA} file (schema {schema!r})")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise ModelFileError(f"{where}: schema_version {meta.get('schema_version')!r}; this version of "
                             f"remus100-gym reads version {SCHEMA_VERSION}")
    for key in ("kind", "tensors_sha256", "tensors"):
        if key not in meta:
            raise ModelFileError(f"{where}: model.json lacks {key!r}")
    try:
        tensors = torch.load(tensor_path, weights_only=True, map_location="cpu")
    except Exception as e:  # corrupt zip, truncated file, pickled objects refused by weights_only
        raise ModelFileError(f"{where}: tensors.pt is corrupt or not a plain tensor file "
                             f"({type(e).__name__}: {e})") from None
    if not isinstance(tensors, dict) or not all(isinstance(v, torch.Tensor) for v in tensors.values()):
        raise ModelFileError(f"{where}: tensors.pt must hold a dict of tensors")
    if set(tensors) != set(meta["tensors"]):
        raise ModelFileError(f"{where}: tensors {sorted(tensors)} do not match model.json {sorted(meta['tensors'])}")
    if tensors_sha256(tensors) != meta["tensors_sha256"]:
        raise ModelFileError(f"{where}: tensors do not match model.json's checksum (files from different saves?)")
    return meta, tensors
