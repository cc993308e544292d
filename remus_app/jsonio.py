"""Strict JSON for every file the application layer writes (``metrics.json``, ``result.json``,
``results.json``, ``bench.json``).

Python's :mod:`json` writes ``NaN`` and ``Infinity`` by default, which strict parsers (``jq``,
JavaScript, most other languages) reject. A diverged free run has infinite or NaN metrics, so
every document goes through :func:`finite` first (non-finite floats become ``null``: the
document says "diverged" or "failed" beside it) and is then written with ``allow_nan=False``,
atomically (:func:`remus_env.files.atomic_write`).
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from remus_env.files import atomic_write


def finite(x: Any) -> Any:
    """``x`` with every non-finite float replaced by None, numpy scalars and arrays turned into
    Python numbers and lists, tuples into lists (JSON without NaN/Infinity).

    :param x: a JSON-like document (dicts, lists, numbers, strings, numpy values)
    """
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return finite(x.tolist())
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite(v) for v in x]
    return x


def dumps(doc: Any) -> str:
    """Strict JSON text of ``doc`` (see :func:`finite`), indented, with a final newline.

    :param doc: the document
    """
    return json.dumps(finite(doc), indent=2, allow_nan=False) + "\n"


def write_json(path: "str | os.PathLike[str]", doc: Any) -> None:
    """Write :func:`dumps` ``(doc)`` to ``path`` atomically.

    :param path: the file
    :param doc: the document
    """
    data = dumps(doc).encode()
    atomic_write(path, lambda f: f.write(data))
