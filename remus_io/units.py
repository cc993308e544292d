"""Units of logged channels and their conversion to the dataset's SI units.

Every channel has a *quantity* (:data:`QUANTITIES`): length, speed, angle, angular rate, shaft
speed, time or none. A unit names a factor to the quantity's SI unit (:data:`FACTORS`); the
values are multiplied by it (no unit here has an offset). The SI units are the ones of
:mod:`remus_env.simulator`: m, m/s, rad, rad/s, s, and for the shaft speed rpm (the REMUS
propeller command is in rpm, so rpm stays rpm: rps and rad/s are converted to rpm). ``"1"`` is
unit-less (a fin angle normalised to [-1, 1], a status, a count).

Decisions:

- Accepted spellings are listed per quantity (``"m/s"`` and ``"mps"``, ``"knots"``/``"kn"``/
  ``"kt"``, ``"deg"``/``"degrees"``, ...), case-sensitive except for the aliases written here.
- The quantity of a REMUS channel is known (:data:`REMUS_QUANTITIES`); for any other channel it
  is inferred from the declared unit (:func:`quantity_of`), so ``unit = "deg"`` makes it an angle.
  ``rad/s`` is an angular rate unless the channel is a shaft speed (``rpm``).
- Unit mistakes that can be seen in the data raise :class:`UnitError` (a ``ValueError``): an
  angle declared ``rad`` whose magnitude exceeds 2*pi in more than :data:`DEGREE_FRACTION` of
  its finite samples, or an angular rate declared ``rad/s`` above :data:`MAX_RATE_RAD_S` in as
  many, "looks like degrees". A heading logged continuously (unwrapped) over several turns
  would trip the angle check: declare it ``"rad_unwrapped"`` (same factor, no check).
"""

from __future__ import annotations

import math

import numpy as np

#: the SI (dataset) unit of each quantity
SI_UNITS = {"length": "m", "speed": "m/s", "angle": "rad", "rate": "rad/s", "shaft": "rpm", "time": "s",
            "none": "1"}
QUANTITIES = tuple(SI_UNITS)

#: factor to the SI unit, per quantity and unit spelling
FACTORS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "cm": 0.01, "mm": 0.001, "km": 1000.0, "ft": 0.3048},
    "speed": {"m/s": 1.0, "mps": 1.0, "knots": 1852.0 / 3600.0, "knot": 1852.0 / 3600.0, "kn": 1852.0 / 3600.0,
              "kt": 1852.0 / 3600.0, "km/h": 1.0 / 3.6, "kph": 1.0 / 3.6, "cm/s": 0.01, "mm/s": 0.001,
              "ft/s": 0.3048},
    "angle": {"rad": 1.0, "rad_unwrapped": 1.0, "deg": math.pi / 180.0, "degrees": math.pi / 180.0,
              "deg_unwrapped": math.pi / 180.0},
    "rate": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
    "shaft": {"rpm": 1.0, "rps": 60.0, "rad/s": 60.0 / (2.0 * math.pi), "hz": 60.0, "Hz": 60.0},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9},
    "none": {"1": 1.0, "": 1.0, "-": 1.0},
}

#: the quantity of each REMUS channel name
REMUS_QUANTITIES = {"u": "speed", "v": "speed", "w": "speed", "p": "rate", "q": "rate", "r": "rate",
                    "x": "length", "y": "length", "z": "length", "phi": "angle", "theta": "angle",
                    "psi": "angle", "rpm": "shaft", "delta_r": "angle", "delta_s": "angle"}

#: share of samples beyond the plausible range that makes a rad channel "look like degrees"
DEGREE_FRACTION = 0.05
#: angular rates above this [rad/s] (573 deg/s) are not a marine vehicle's: such a rad/s channel
#: holds degrees per second
MAX_RATE_RAD_S = 10.0


class UnitError(ValueError):
    """A unit that is unknown, does not fit the channel, or that the values contradict."""


def quantity_of(unit: str, channel: str) -> str:
    """The quantity of ``channel`` declared in ``unit``: the REMUS one for a REMUS name, else the
    first quantity (in :data:`QUANTITIES` order, rate before shaft) that knows the unit.

    :param unit: the unit as declared
    :param channel: the dataset channel name (for the REMUS quantity and the message)
    :raises UnitError: for a unit no quantity knows, or one that does not fit a REMUS channel
    """
    if channel in REMUS_QUANTITIES:
        q = REMUS_QUANTITIES[channel]
        if unit not in FACTORS[q]:
            raise UnitError(f"channel {channel!r}: unit {unit!r} is not a unit of {q} "
                            f"(accepted: {', '.join(repr(u) for u in FACTORS[q] if u)})")
        return q
    for q in QUANTITIES:
        if unit in FACTORS[q]:
            return q
    known = ", ".join(f"{q}: {' '.join(u for u in FACTORS[q] if u)}" for q in QUANTITIES)
    raise UnitError(f"channel {channel!r}: unknown unit {unit!r} (known units: {known})")


def si_unit(quantity: str) -> str:
    """The dataset unit of ``quantity`` (:data:`SI_UNITS`)."""
    return SI_UNITS[quantity]


def to_si(values: np.ndarray, unit: str, quantity: str, channel: str = "value") -> np.ndarray:
    """``values`` in ``unit`` converted to the SI unit of ``quantity`` (a new float64 array).

    :param values: the logged values (NaN kept)
    :param unit: their unit (:data:`FACTORS` of the quantity)
    :param quantity: one of :data:`QUANTITIES`
    :param channel: the channel name, for the messages
    :raises UnitError: for an unknown quantity or unit, or values that look like degrees
        while the unit says radians
    """
    if quantity not in FACTORS:
        raise UnitError(f"channel {channel!r}: unknown quantity {quantity!r} (one of {QUANTITIES})")
    if unit not in FACTORS[quantity]:
        raise UnitError(f"channel {channel!r}: unit {unit!r} is not a unit of {quantity} "
                        f"(accepted: {', '.join(repr(u) for u in FACTORS[quantity] if u)})")
    v = np.asarray(values, dtype=np.float64)
    check_plausible(v, unit, quantity, channel)
    return v * FACTORS[quantity][unit]


def check_plausible(values: np.ndarray, unit: str, quantity: str, channel: str) -> None:
    """Raise :class:`UnitError` when radians are declared but the values are degrees (module docstring).

    :param values: the logged values
    :param unit: the declared unit
    :param quantity: the channel's quantity
    :param channel: the channel name, for the message
    """
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return
    if quantity == "angle" and unit == "rad":
        share = float(np.mean(np.abs(finite) > 2.0 * math.pi))
        if share > DEGREE_FRACTION:
            raise UnitError(f"channel {channel!r}: declared 'rad' but {share:.0%} of its values exceed 2*pi "
                            f"in magnitude (largest {np.max(np.abs(finite)):.4g}): looks like degrees; declare "
                            f"unit = 'deg' (or 'rad_unwrapped' for a heading unwrapped over many turns)")
    if quantity == "rate" and unit == "rad/s":
        share = float(np.mean(np.abs(finite) > MAX_RATE_RAD_S))
        if share > DEGREE_FRACTION:
            raise UnitError(f"channel {channel!r}: declared 'rad/s' but {share:.0%} of its values exceed "
                            f"{MAX_RATE_RAD_S:g} rad/s (largest {np.max(np.abs(finite)):.4g}): looks like degrees "
                            f"per second; declare unit = 'deg/s'")
