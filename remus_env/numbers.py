"""The one test of "a finite real number" that every entry point of the simulator uses.

Python integers are unbounded: ``math.isfinite(10**400)`` and ``float(10**400)`` raise
``OverflowError``, and ``True`` is an ``int``. :func:`finite_real` answers the question for any
object without raising, so a validator can give its own ``ValueError`` naming the argument.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def is_real(value: Any) -> bool:
    """Whether ``value`` is a real number (Python or numpy int/float), booleans excluded."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def finite_real(value: Any) -> "float | None":
    """``value`` as a float if it is a real number (:func:`is_real`) inside the float range and
    finite; ``None`` otherwise (NaN, inf, an integer beyond 1.8e308, a bool, a string, ...).

    :param value: anything a caller passed
    """
    if not is_real(value):
        return None
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the float range
        return None
    return v if math.isfinite(v) else None
