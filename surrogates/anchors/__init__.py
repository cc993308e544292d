"""Anchors: other libraries' models beside ours, as registered kinds scored by the same code.

They need the ``anchors`` extra (``pip install "remus100-gym[anchors]"``: GPyTorch). The kinds'
modules import without it; using one without it raises :class:`MissingExtra`, one line naming
the extra (``remus train`` and ``remus evaluate`` print it as their one error line).
"""

from __future__ import annotations

import importlib
from types import ModuleType

#: the extra that installs the anchors' libraries
EXTRA = "anchors"


class MissingExtra(ImportError, ValueError):
    """A model kind needs an optional library that is not installed; the message says how to
    install it. A ``ValueError`` too, so that the command line reports it as its one line."""


def require(module: str, kind: str) -> ModuleType:
    """Import ``module`` for the model kind ``kind``, or raise :class:`MissingExtra`.

    :param module: the top-level package (``"gpytorch"``)
    :param kind: the registry kind that needs it (the message's subject)
    """
    try:
        return importlib.import_module(module)
    except ImportError as e:
        if (e.name or module).split(".")[0] != module:
            raise  # the library is there but something it imports is broken: show that
        raise MissingExtra(f'{kind} needs {module}; install with pip install "remus100-gym[{EXTRA}]"') from None
