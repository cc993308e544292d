"""Strict JSON for every file the application layer writes (``metrics.json``, ``result.json``,
``results.json``, ``bench.json``): :func:`remus_env.files.finite`, :func:`~remus_env.files.dumps`
and :func:`~remus_env.files.write_json` (non-finite numbers as ``null``, written atomically),
under the names the application layer has always used.
"""

from __future__ import annotations

from remus_env.files import dumps, finite, write_json

__all__ = ["dumps", "finite", "write_json"]
