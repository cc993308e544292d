"""One resource budget per process, and bounded parsing of the JSON, TOML and YAML the package reads.

**Memory.** Every reader and generator that allocates in proportion to its input (a resampling
grid, a batch of simulated episodes, a variable of a MAT file, the columns of a CSV) estimates
what it will allocate *before* allocating and calls :func:`check_allocation`, which refuses an
estimate beyond the budget in one line naming the option that would shrink it and the setting
that raises the budget. The budget is one setting per process, the environment variable
:data:`ENV` (``REMUS_MAX_MEMORY``): a number of bytes, or with a binary suffix (``512M``,
``4G``, ``1T``; ``K``/``M``/``G``/``T``, optionally ``iB``/``B``); the default is
:data:`DEFAULT_MAX_MEMORY` (4 GiB).

**Documents.** :func:`load_json`, :func:`load_toml` and :func:`check_document` bound what a file
may hold before the rest of the package walks it: nesting at most :data:`MAX_DEPTH` levels,
every float finite, every integer within int64 (the range numpy and Ray sample in), no
``NaN``/``Infinity`` constants. A violation is one error naming the file and the key path
(``target.value.x``), raised as the caller's own error class, so each reader keeps its
documented exception type. The checks are hand-written because neither :mod:`json`,
:mod:`tomllib` nor PyYAML offers a depth limit or an integer range; the walk is iterative, so a
deep document cannot exhaust the interpreter's stack in the check itself.
"""

from __future__ import annotations

import json
import math
import os
import re
from typing import Any

#: the environment variable holding the process's memory budget
ENV = "REMUS_MAX_MEMORY"
#: the budget when :data:`ENV` is not set [bytes]
DEFAULT_MAX_MEMORY = 4 * 2 ** 30
#: deepest nesting of objects and arrays a document may have (a mapping or sweep space needs 4)
MAX_DEPTH = 64
#: the integer range of every number read from a document (int64)
INT_MIN, INT_MAX = -(2 ** 63), 2 ** 63 - 1

_SIZE = re.compile(r"^\s*(\d+(?:\.\d*)?)\s*([KMGT]?)(?:i?B)?\s*$", re.IGNORECASE)
_FACTORS = {"": 1, "K": 2 ** 10, "M": 2 ** 20, "G": 2 ** 30, "T": 2 ** 40}


class BudgetError(ValueError):
    """An allocation estimate beyond the memory budget (a ``ValueError``: the command line's one line)."""


def max_memory() -> int:
    """The process's memory budget [bytes]: :data:`ENV` if set, else :data:`DEFAULT_MAX_MEMORY`.

    :raises BudgetError: :data:`ENV` is set to something that is not a positive size
    """
    text = os.environ.get(ENV)
    if text is None or not text.strip():
        return DEFAULT_MAX_MEMORY
    m = _SIZE.match(text)
    value = float(m.group(1)) * _FACTORS[m.group(2).upper()] if m else 0.0
    if not (math.isfinite(value) and value >= 1):
        raise BudgetError(f"{ENV}={text!r} is not a size in bytes (e.g. 4G, 512M, 1073741824)")
    return int(value)


def format_bytes(n: float) -> str:
    """``n`` bytes in the largest binary unit that keeps it >= 1 (``"3.5 GiB"``)."""
    for unit, factor in (("TiB", 2 ** 40), ("GiB", 2 ** 30), ("MiB", 2 ** 20), ("KiB", 2 ** 10)):
        if n >= factor:
            return f"{n / factor:.3g} {unit}"
    return f"{int(n)} B"


def check_allocation(nbytes: float, what: str, remedy: "str | None" = None,
                     error: "type[Exception]" = BudgetError) -> None:
    """Refuse an estimated allocation beyond :func:`max_memory`, in one line.

    :param nbytes: the estimate [bytes] (a float: an estimate may overflow any integer type)
    :param what: what would be allocated, with where it comes from (the message's start)
    :param remedy: what makes it smaller, naming the option, e.g. ``"give a longer --sample-time"``
    :param error: the exception class to raise (the caller's documented one)
    :raises error: the estimate exceeds the budget
    """
    budget = max_memory()
    if not nbytes <= budget:  # also NaN
        smaller = f"{remedy}, or " if remedy else ""
        raise error(f"{what} would need {format_bytes(nbytes)}, more than the memory budget of "
                    f"{format_bytes(budget)}: {smaller}raise {ENV} (e.g. {ENV}=16G)")


# ----------------------------------------------------------------------------- documents
def check_document(doc: Any, where: str, error: "type[Exception]" = ValueError) -> Any:
    """``doc`` (a parsed JSON/TOML/YAML document) if it is bounded, else ``error``: nesting at most
    :data:`MAX_DEPTH`, floats finite, integers within int64, keys strings or numbers.

    :param doc: the document
    :param where: the file or option, the message's start
    :param error: the exception class to raise
    :returns: ``doc`` itself
    """
    stack: list[tuple[Any, str, int]] = [(doc, "", 0)]
    while stack:
        node, path, depth = stack.pop()
        at = f" at {path}" if path else ""
        if isinstance(node, (dict, list, tuple)):
            if depth >= MAX_DEPTH:
                raise error(f"{where}: nested more than {MAX_DEPTH} levels deep{at}")
            items = node.items() if isinstance(node, dict) else enumerate(node)
            for key, value in items:
                if isinstance(node, dict):
                    if not isinstance(key, (str, int, float, bool)) and key is not None:
                        raise error(f"{where}: a key of type {type(key).__name__}{at}")
                    child = f"{path}.{key}" if path else str(key)
                else:
                    child = f"{path}[{key}]"
                stack.append((value, child[:200], depth + 1))
        elif isinstance(node, bool):
            continue
        elif isinstance(node, int):
            if not INT_MIN <= node <= INT_MAX:
                raise error(f"{where}: the integer{at} is outside the 64-bit range "
                            f"({str(node)[:20]}{'...' if len(str(node)) > 20 else ''})")
        elif isinstance(node, float) and not math.isfinite(node):
            raise error(f"{where}: the number{at} is not finite ({node})")
    return doc


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"non-finite number {name} (strict JSON has no NaN or Infinity)")


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > 19:  # before int(): a long digit string costs quadratic time
        raise ValueError(f"the integer {text[:20]}... is outside the 64-bit range")
    return int(text)


def load_json(text: "str | bytes", where: str, error: "type[Exception]" = ValueError) -> Any:
    """Parse JSON ``text`` and :func:`check_document` it; ``error`` naming ``where`` for invalid
    JSON, ``NaN``/``Infinity``, integers beyond int64, nesting too deep.

    :param text: the document (bytes are decoded as UTF-8, a leading byte-order mark dropped)
    :param where: the file or option
    :param error: the exception class to raise
    """
    text = _decoded(text, where, error)
    try:
        doc = json.loads(text, parse_constant=_refuse_constant, parse_int=_bounded_int)
    except RecursionError:
        raise error(f"{where}: nested more than {MAX_DEPTH} levels deep") from None
    except ValueError as e:
        raise error(f"{where}: not a JSON file ({' '.join(str(e).split())[:200]})") from None
    return check_document(doc, where, error)


def load_toml(text: "str | bytes", where: str, error: "type[Exception]" = ValueError) -> Any:
    """Parse TOML ``text`` (:mod:`tomllib`, or ``tomli`` on Python 3.10) and :func:`check_document` it.

    :param text: the document (bytes are decoded as UTF-8, a leading byte-order mark dropped)
    :param where: the file
    :param error: the exception class to raise
    """
    text = _decoded(text, where, error)
    tomllib = _toml_module(where, error)
    try:
        doc = tomllib.loads(text)
    except RecursionError:
        raise error(f"{where}: nested more than {MAX_DEPTH} levels deep") from None
    except (tomllib.TOMLDecodeError, ValueError) as e:
        raise error(f"{where}: not valid TOML ({' '.join(str(e).split())[:200]})") from None
    return check_document(doc, where, error)


def load_yaml(text: "str | bytes", where: str, error: "type[Exception]" = ValueError) -> Any:
    """Parse YAML ``text`` with PyYAML's safe loader (no Python tags) and :func:`check_document` it.

    :param text: the document
    :param where: the file
    :param error: the exception class to raise
    """
    import yaml

    text = _decoded(text, where, error)
    try:
        doc = yaml.safe_load(text)
    except RecursionError:
        raise error(f"{where}: nested more than {MAX_DEPTH} levels deep") from None
    except yaml.YAMLError as e:
        raise error(f"{where}: not a YAML file ({' '.join(str(e).split())[:200]})") from None
    return check_document(doc, where, error)


def _decoded(text: "str | bytes", where: str, error: "type[Exception]") -> str:
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as e:
            raise error(f"{where}: not UTF-8 text ({e})") from None
    return text[1:] if text.startswith("\ufeff") else text


def _toml_module(where: str, error: "type[Exception]") -> Any:
    """:mod:`tomllib` (Python >= 3.11), else ``tomli``."""
    import importlib

    for name in ("tomllib", "tomli"):
        try:
            return importlib.import_module(name)
        except ModuleNotFoundError:  # pragma: no cover - Python 3.10 without tomli
            continue
    raise error(f"{where}: reading TOML on Python 3.10 needs tomli; install with pip install tomli")  # pragma: no cover

