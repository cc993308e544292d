"""Optional dependencies of the application layer, and the one-line hint when one is missing.

The base install (``pip install remus100-gym``) has the simulator, its envs and ``remus
collect``; learning needs the ``learn`` extra (torch, ...), the reinforcement-learning examples
the ``rl`` extra (stable-baselines3). :func:`require` imports a module or raises
:class:`MissingDependency`, whose message names the command and the ``pip install`` that fixes
it; :func:`remus_app.cli.main` prints that one line to stderr and exits with status 2 (no
traceback). Scripts use :func:`require_or_exit`.

The other things a command needs before it starts work live here too: an output folder it can
write (:func:`check_out_dir`) and the turning of a library's documented error into the
command's one line (:func:`reported`).
"""

from __future__ import annotations

import importlib
import os
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Iterator

#: distribution name (``pip install "remus100-gym[extra]"``)
DISTRIBUTION = "remus100-gym"
#: the extra that provides each optional top-level module
EXTRAS = {"torch": "learn", "threadpoolctl": "learn", "stable_baselines3": "rl",
          "minari": "minari", "ray": "scale", "yaml": "rl"}
#: what pip calls the module's project, where that differs from the module name
PROJECTS = {"stable_baselines3": "stable-baselines3", "yaml": "pyyaml"}


class UsageError(Exception):
    """An error the command line reports as one line on stderr, exit status 2."""

    exit_status = 2


class MissingDependency(UsageError, ImportError):
    """An optional dependency is not installed; the message says how to install it."""


def hint(module: str, who: str) -> str:
    """``"<who>: needs <project>; install with pip install "remus100-gym[<extra>]""``."""
    project = PROJECTS.get(module, module)
    extra = EXTRAS.get(module)
    fix = f'pip install "{DISTRIBUTION}[{extra}]"' if extra else f"pip install {project}"
    return f"{who}: needs {project}; install with {fix}"


def require(module: str, who: str) -> ModuleType:
    """Import ``module`` (a top-level package such as ``"torch"``) for ``who`` (the command or
    script, e.g. ``"remus train"``); :class:`MissingDependency` with :func:`hint` otherwise."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        if (e.name or module).split(".")[0] != module.split(".")[0]:
            raise  # the module is there but something it imports is broken: show that
        raise MissingDependency(hint(module, who)) from None


def require_torch(who: str) -> ModuleType:
    """:func:`require` ``("torch", who)``."""
    return require("torch", who)


def require_or_exit(module: str, who: str) -> ModuleType:
    """:func:`require` for scripts: print the hint to stderr and exit with status 2."""
    try:
        return require(module, who)
    except MissingDependency as e:
        print(e, file=sys.stderr)
        raise SystemExit(UsageError.exit_status) from None


def check_out_dir(out: "str | os.PathLike[str]", who: str, option: str = "--out") -> Path:
    """Make sure ``out`` is a folder that ``who`` can write, before any work: create it (and its
    parents) if missing, then create and remove a temporary file in it; returns the folder.

    :param out: the output folder
    :param who: the command, e.g. ``"remus train"`` (the message's prefix)
    :param option: the option that named it
    :raises UsageError: ``out`` exists and is not a folder, cannot be created or is not writable
    """
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{who}: {option} {path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"{who}: cannot create {option} {path}: {e.strerror or e}") from None
    try:
        with tempfile.TemporaryFile(dir=path, prefix=".remus-write-test-"):
            pass
    except OSError as e:
        raise UsageError(f"{who}: cannot write in {option} {path}: {e.strerror or e}") from None
    return path


@contextmanager
def reported(who: str, *errors: type[Exception]) -> Iterator[None]:
    """Turn the given (documented, user-facing) exceptions raised inside the block into
    :class:`UsageError` ``"<who>: <message>"``; anything else passes through untouched, so a
    real bug still shows its traceback. Use it around the one library call whose errors are
    about the user's input, e.g. ``with reported("remus train", ValueError): model.fit(...)``.

    :param who: the command (the message's prefix)
    :param errors: the exception classes to report (an ``OSError`` is told as ``FILE: reason``)
    """
    try:
        yield
    except errors as e:
        if isinstance(e, OSError) and e.strerror:  # a file error: the file meant (a rename's target), not a temporary
            target = e.filename2 if e.filename2 is not None else e.filename
            raise UsageError(f"{who}: {target}: {e.strerror}" if target is not None else f"{who}: {e.strerror}") from None
        raise UsageError(f"{who}: {e}") from None
