"""Excitation signals for system identification of the REMUS 100 simulator.

Every signal is a small immutable object (a frozen dataclass) that

* evaluates at any time ``t`` (seconds): ``sig(t)`` takes a float or an array
  of any shape and returns a new ``float64`` ndarray of the same shape (a
  python float gives a 0-d array; use ``float(sig(t))`` for a scalar);
* serialises to a JSON-compatible dict with :meth:`Signal.to_dict`, rebuilt by
  :func:`signal_from_dict` (also :func:`signal_to_json` /
  :func:`signal_from_json`).  A round trip gives an equal object.

The family: :class:`Constant`, :class:`Step`, :class:`Ramp`, :class:`Chirp`,
:class:`Multisine`, :class:`PRBS` (primitives); :class:`Sum`, :class:`Scaled`,
:class:`Sequence`, :class:`Clipped`, :class:`Lagged` (combinators).  ``a + b``,
``a - b``, ``k * a`` and ``-a`` build :class:`Sum` / :class:`Scaled`.

Time convention: all signals use the same absolute time axis, starting at
``t = 0`` (the start of an episode).  Nothing is shifted implicitly: a
segment of a :class:`Sequence` and the inner signal of a :class:`Lagged` are
evaluated at the absolute time ``t``; signals with a ``start`` parameter
(:class:`Chirp`, :class:`PRBS`) hold ``offset`` before it.  Steps and segment
switches are right-continuous (the new value holds at the switching time).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import MISSING, dataclass, field, fields
from functools import lru_cache
from typing import Any, Callable, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .numbers import finite_real, is_real

FloatArray = NDArray[np.float64]

__all__ = [
    "Signal",
    "Constant",
    "Chirp",
    "Step",
    "Ramp",
    "Multisine",
    "PRBS",
    "PRBS_TAPS",
    "Lagged",
    "Sum",
    "Scaled",
    "Sequence",
    "Clipped",
    "signal_from_dict",
    "signal_to_json",
    "signal_from_json",
]

_REGISTRY: dict[str, type[Signal]] = {}


# ----------------------------------------------------------------- helpers --
def _register(kind: str) -> Callable[[type[Signal]], type[Signal]]:
    """Class decorator: record ``cls`` under the serialisation name ``kind``."""

    def deco(cls: type[Signal]) -> type[Signal]:
        cls.kind = kind
        _REGISTRY[kind] = cls
        return cls

    return deco


def _real(name: str, x: Any, *, positive: bool = False, nonnegative: bool = False) -> float:
    """Check that ``x`` is a finite real number and return it as a float.

    :param name: parameter name used in the error message.
    :param x: the value.
    :param positive: require ``x > 0``.
    :param nonnegative: require ``x >= 0``.
    """
    if not is_real(x):
        raise ValueError(f"{name} must be a real number, got {x!r}"[:300])
    v = finite_real(x)
    if v is None:
        raise ValueError(f"{name} must be finite, got {x!r}"[:300])
    if positive and v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {v}")
    if nonnegative and v < 0.0:
        raise ValueError(f"{name} must be >= 0, got {v}")
    return v


def _integer(name: str, x: Any, low: int, high: int) -> int:
    """Check that ``x`` is an integer in ``[low, high]`` and return it."""
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {x!r}")
    if not low <= int(x) <= high:
        raise ValueError(f"{name} must be in [{low}, {high}], got {x}")
    return int(x)


def _signal(name: str, x: Any) -> Signal:
    if not isinstance(x, Signal):
        raise ValueError(f"{name} must be a Signal, got {type(x).__name__}")
    return x


def _set(obj: object, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)  # frozen dataclasses: normalise in __post_init__


def _encode(v: Any) -> Any:
    if isinstance(v, Signal):
        return v.to_dict()
    if isinstance(v, (tuple, list)):
        return [_encode(x) for x in v]
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


def _decode(v: Any) -> Any:
    if isinstance(v, Mapping):
        return signal_from_dict(v)
    if isinstance(v, (list, tuple)):
        return tuple(_decode(x) for x in v)
    return v


# -------------------------------------------------------------------- base --
class Signal:
    """Base class of all excitation signals (see the module docstring)."""

    kind: ClassVar[str] = ""

    def __call__(self, t: ArrayLike) -> FloatArray:
        """Evaluate the signal.

        :param t: time(s) in seconds, float or array of any shape.
        :return: float64 array of the same shape as ``t`` (0-d for a scalar).
        """
        arr = np.asarray(t, dtype=np.float64)
        return np.asarray(self._eval(arr.reshape(-1)), dtype=np.float64).reshape(arr.shape)

    def _eval(self, t: FloatArray) -> FloatArray:
        """Evaluate on a 1-d array; must return a new array."""
        raise NotImplementedError

    def _breaks(self, horizon: float) -> FloatArray:
        """Times in ``[0, horizon]`` where the signal may jump or have a kink."""
        return np.empty(0)

    def _is_piecewise_linear(self) -> bool:
        """True when the signal is exactly linear between its :meth:`_breaks`."""
        return False

    def to_dict(self) -> dict[str, Any]:
        """Return ``{"type": kind, **fields}`` using only JSON types."""
        d: dict[str, Any] = {"type": self.kind}
        for f in fields(self):  # type: ignore[arg-type]
            if f.init:
                d[f.name] = _encode(getattr(self, f.name))
        return d

    # arithmetic -------------------------------------------------------------
    @staticmethod
    def _coerce(x: Any) -> Signal | None:
        if isinstance(x, Signal):
            return x
        if is_real(x):
            return Constant(x)
        return None

    def __add__(self, other: Any) -> Sum:
        o = Signal._coerce(other)
        if o is None:
            return NotImplemented
        parts: list[Signal] = []
        for s in (self, o):
            parts.extend(s.signals if isinstance(s, Sum) else (s,))
        return Sum(tuple(parts))

    def __radd__(self, other: Any) -> Sum:
        o = Signal._coerce(other)
        return NotImplemented if o is None else o.__add__(self)

    def __mul__(self, gain: Any) -> Signal:
        if not is_real(gain):
            return NotImplemented
        if isinstance(self, Constant):
            return Constant(self.value * float(gain))
        if isinstance(self, Scaled):
            return Scaled(self.signal, self.gain * float(gain))
        return Scaled(self, gain)

    __rmul__ = __mul__

    def __neg__(self) -> Signal:
        return self * -1.0

    def __sub__(self, other: Any) -> Sum:
        o = Signal._coerce(other)
        return NotImplemented if o is None else self + (-o)

    def __rsub__(self, other: Any) -> Sum:
        o = Signal._coerce(other)
        return NotImplemented if o is None else o + (-self)


# -------------------------------------------------------------- primitives --
@_register("constant")
@dataclass(frozen=True)
class Constant(Signal):
    """Constant value.

    :param value: the value.
    """

    value: float

    def __post_init__(self) -> None:
        _set(self, "value", _real("value", self.value))

    def _eval(self, t: FloatArray) -> FloatArray:
        return np.full(t.shape, self.value)

    def _is_piecewise_linear(self) -> bool:
        return True


@_register("chirp")
@dataclass(frozen=True)
class Chirp(Signal):
    """Frequency sweep ``offset + amplitude * sin(phase + 2*pi*integral(f))``.

    The frequency goes from ``f0`` to ``f1`` (Hz) over ``[start, start+duration]``
    with the exact closed-form phase (as ``scipy.signal.chirp``, but sin-based
    and in radians, so the value at ``start`` is ``offset`` when ``phase=0``).
    Outside that window (before ``start`` and after ``start+duration``) the
    value is ``offset``; this may be a jump at either end.

    :param amplitude: amplitude.
    :param f0: frequency at ``start`` (Hz), >= 0.
    :param f1: frequency at ``start + duration`` (Hz), >= 0.
    :param duration: sweep length (s), > 0.
    :param offset: value around which the sweep oscillates.
    :param start: sweep start time (s).
    :param method: ``"linear"``: f = f0 + (f1-f0) tau/duration;
        ``"logarithmic"``: f = f0 (f1/f0)**(tau/duration), needs f0, f1 > 0.
    :param phase: initial phase (rad).
    """

    amplitude: float
    f0: float
    f1: float
    duration: float
    offset: float = 0.0
    start: float = 0.0
    method: str = "linear"
    phase: float = 0.0

    METHODS: ClassVar[tuple[str, ...]] = ("linear", "logarithmic")

    def __post_init__(self) -> None:
        _set(self, "amplitude", _real("amplitude", self.amplitude))
        _set(self, "f0", _real("f0", self.f0, nonnegative=True))
        _set(self, "f1", _real("f1", self.f1, nonnegative=True))
        _set(self, "duration", _real("duration", self.duration, positive=True))
        _set(self, "offset", _real("offset", self.offset))
        _set(self, "start", _real("start", self.start))
        _set(self, "phase", _real("phase", self.phase))
        if self.method not in self.METHODS:
            raise ValueError(f"method must be one of {self.METHODS}, got {self.method!r}")
        if self.method == "logarithmic" and (self.f0 <= 0.0 or self.f1 <= 0.0):
            raise ValueError(f"logarithmic chirp needs f0 > 0 and f1 > 0, got f0={self.f0}, f1={self.f1}")

    def _sweep_phase(self, tau: FloatArray) -> FloatArray:
        """2*pi*integral of the frequency from 0 to ``tau`` (rad)."""
        f0, f1, d = self.f0, self.f1, self.duration
        if self.method == "linear":
            return 2.0 * np.pi * (f0 * tau + 0.5 * (f1 - f0) * tau**2 / d)
        if f0 == f1:
            return 2.0 * np.pi * f0 * tau
        lr = math.log(f1 / f0)
        return 2.0 * np.pi * f0 * d / lr * np.expm1(lr * tau / d)

    def instantaneous_frequency(self, t: ArrayLike) -> FloatArray:
        """Frequency (Hz) at time(s) ``t``; 0 outside the sweep window.

        :param t: time(s) in seconds.
        """
        tau = np.asarray(t, dtype=np.float64) - self.start
        active = (tau >= 0.0) & (tau <= self.duration)
        r = np.clip(tau, 0.0, self.duration) / self.duration
        if self.method == "linear":
            f = self.f0 + (self.f1 - self.f0) * r
        else:
            f = self.f0 * (self.f1 / self.f0) ** r
        return np.where(active, f, 0.0)

    def _eval(self, t: FloatArray) -> FloatArray:
        tau = t - self.start
        active = (tau >= 0.0) & (tau <= self.duration)
        ph = self._sweep_phase(np.where(active, tau, 0.0))
        return np.where(active, self.offset + self.amplitude * np.sin(self.phase + ph), self.offset)

    def _breaks(self, horizon: float) -> FloatArray:
        return np.array([self.start, self.start + self.duration])


@_register("step")
@dataclass(frozen=True)
class Step(Signal):
    """``before`` for ``t < time``, ``after`` for ``t >= time``.

    :param time: switching time (s).
    :param before: value before ``time``.
    :param after: value from ``time`` on.
    """

    time: float
    before: float
    after: float

    def __post_init__(self) -> None:
        for name in ("time", "before", "after"):
            _set(self, name, _real(name, getattr(self, name)))

    def _eval(self, t: FloatArray) -> FloatArray:
        return np.where(t < self.time, self.before, self.after)

    def _breaks(self, horizon: float) -> FloatArray:
        return np.array([self.time])

    def _is_piecewise_linear(self) -> bool:
        return True


@_register("ramp")
@dataclass(frozen=True)
class Ramp(Signal):
    """``v0`` until ``start``, linear to ``v1`` at ``end``, ``v1`` afterwards.

    :param start: ramp start time (s).
    :param end: ramp end time (s), > start.
    :param v0: initial value.
    :param v1: final value.
    """

    start: float
    end: float
    v0: float
    v1: float

    def __post_init__(self) -> None:
        for name in ("start", "end", "v0", "v1"):
            _set(self, name, _real(name, getattr(self, name)))
        if self.end <= self.start:
            raise ValueError(f"end must be > start, got start={self.start}, end={self.end}")

    def _eval(self, t: FloatArray) -> FloatArray:
        return np.interp(t, [self.start, self.end], [self.v0, self.v1])

    def _breaks(self, horizon: float) -> FloatArray:
        return np.array([self.start, self.end])

    def _is_piecewise_linear(self) -> bool:
        return True


def _schroeder_phases(k_total: int) -> tuple[float, ...]:
    return tuple(-math.pi * k * (k - 1) / k_total for k in range(1, k_total + 1))


@_register("multisine")
@dataclass(frozen=True)
class Multisine(Signal):
    """``offset + sum_k amplitudes[k] * sin(2*pi*frequencies[k]*t + phases[k])``.

    With ``phases=None`` the Schroeder phases ``phi_k = -pi*k*(k-1)/K``
    (k = 1..K) are used, which give a low crest factor; they are stored
    explicitly, so ``to_dict`` always lists the phases.  Sequences are stored
    as tuples of floats.

    :param frequencies: frequencies (Hz), each >= 0.
    :param amplitudes: amplitudes, one per frequency.
    :param phases: phases (rad), one per frequency, or None for Schroeder.
    :param offset: constant offset.
    """

    frequencies: tuple[float, ...]
    amplitudes: tuple[float, ...]
    phases: tuple[float, ...] | None = None
    offset: float = 0.0

    def __post_init__(self) -> None:
        def floats(name: str, xs: Any, **kw: bool) -> tuple[float, ...]:
            if isinstance(xs, (str, bytes)) or not isinstance(xs, Iterable):
                raise ValueError(f"{name} must be a sequence of numbers, got {xs!r}")
            return tuple(_real(f"{name}[{i}]", x, **kw) for i, x in enumerate(xs))

        freqs = floats("frequencies", self.frequencies, nonnegative=True)
        if not freqs:
            raise ValueError("frequencies must not be empty")
        amps = floats("amplitudes", self.amplitudes)
        if len(amps) != len(freqs):
            raise ValueError(f"amplitudes has {len(amps)} entries, frequencies has {len(freqs)}")
        phases = _schroeder_phases(len(freqs)) if self.phases is None else floats("phases", self.phases)
        if len(phases) != len(freqs):
            raise ValueError(f"phases has {len(phases)} entries, frequencies has {len(freqs)}")
        _set(self, "frequencies", freqs)
        _set(self, "amplitudes", amps)
        _set(self, "phases", phases)
        _set(self, "offset", _real("offset", self.offset))

    def _eval(self, t: FloatArray) -> FloatArray:
        f = np.asarray(self.frequencies)
        a = np.asarray(self.amplitudes)
        p = np.asarray(self.phases)
        return self.offset + np.sin(2.0 * np.pi * t[:, None] * f + p) @ a


#: Feedback taps of the Fibonacci LFSR for each supported PRBS order: the
#: primitive polynomial x^n + sum x^tap + 1 (taps listed from bit n down,
#: bit 1 being the newest).  All give maximum-length sequences (checked in
#: the tests).
PRBS_TAPS: dict[int, tuple[int, ...]] = {
    2: (2, 1),
    3: (3, 2),
    4: (4, 3),
    5: (5, 3),
    6: (6, 5),
    7: (7, 6),
    8: (8, 6, 5, 4),
    9: (9, 5),
    10: (10, 7),
    11: (11, 9),
    12: (12, 11, 10, 4),
    13: (13, 12, 11, 8),
    14: (14, 13, 12, 2),
    15: (15, 14),
    16: (16, 15, 13, 4),
}


@lru_cache(maxsize=64)
def _mls(order: int, seed: int) -> bytes:
    """One period of the maximum-length sequence (bits 0/1) from a Fibonacci LFSR.

    The register holds ``order`` bits (bit n at the LSB); each step outputs
    the LSB, shifts right and feeds the XOR of the tapped bits in at the top.
    """
    shifts = [order - tap for tap in PRBS_TAPS[order]]
    n = (1 << order) - 1
    out = bytearray(n)
    state = seed
    for i in range(n):
        out[i] = state & 1
        fb = 0
        for s in shifts:
            fb ^= state >> s
        state = (state >> 1) | ((fb & 1) << (order - 1))
    return bytes(out)


@_register("prbs")
@dataclass(frozen=True)
class PRBS(Signal):
    """Pseudo-random binary sequence: ``offset +/- amplitude``.

    A maximum-length sequence (period ``2**order - 1`` bits, ``2**(order-1)``
    ones per period) from a Fibonacci LFSR with the taps in :data:`PRBS_TAPS`.
    Bit ``k`` (1 -> ``+amplitude``, 0 -> ``-amplitude``) holds on
    ``[start + k*bit_time, start + (k+1)*bit_time)``; the sequence repeats with
    period ``(2**order - 1) * bit_time``.  Before ``start`` the value is
    ``offset``.  Bit boundaries are resolved with a tolerance of 1e-9 bit so
    that sampling exactly at ``k*bit_time`` gives bit ``k`` despite rounding.
    Deterministic; no global RNG is used.

    :param amplitude: half the peak-to-peak value.
    :param bit_time: duration of one bit (s), > 0.
    :param offset: mean level.
    :param order: LFSR length, 2..16.
    :param seed: initial register, 1 .. 2**order - 1 (different seeds give
        cyclic shifts of the same sequence).
    :param start: time of the first bit (s).
    """

    amplitude: float
    bit_time: float
    offset: float = 0.0
    order: int = 9
    seed: int = 1
    start: float = 0.0

    _TOL: ClassVar[float] = 1e-9

    def __post_init__(self) -> None:
        _set(self, "amplitude", _real("amplitude", self.amplitude))
        _set(self, "bit_time", _real("bit_time", self.bit_time, positive=True))
        _set(self, "offset", _real("offset", self.offset))
        _set(self, "order", _integer("order", self.order, 2, 16))
        _set(self, "seed", _integer("seed", self.seed, 1, (1 << self.order) - 1))
        _set(self, "start", _real("start", self.start))

    @property
    def period(self) -> float:
        """Period of the signal in seconds."""
        return ((1 << self.order) - 1) * self.bit_time

    def bits(self) -> NDArray[np.uint8]:
        """One period of the bit sequence (0/1), read-only."""
        return np.frombuffer(_mls(self.order, self.seed), dtype=np.uint8)

    def _eval(self, t: FloatArray) -> FloatArray:
        bits = self.bits()
        k = np.floor((t - self.start) / self.bit_time + self._TOL)
        active = k >= 0.0
        idx = np.mod(np.where(active, k, 0.0), bits.size).astype(np.int64)
        level = np.where(bits[idx] == 1, self.amplitude, -self.amplitude)
        return np.where(active, self.offset + level, self.offset)

    def _breaks(self, horizon: float) -> FloatArray:
        k0 = max(0, math.ceil(-self.start / self.bit_time))
        k1 = math.floor((horizon - self.start) / self.bit_time)
        return self.start + np.arange(k0, max(k0, k1 + 1), dtype=np.float64) * self.bit_time

    def _is_piecewise_linear(self) -> bool:
        return True


# ------------------------------------------------------------- combinators --
@_register("sum")
@dataclass(frozen=True)
class Sum(Signal):
    """Sum of signals (``a + b`` builds one, flattening nested sums).

    :param signals: the terms (at least one), stored as a tuple.
    """

    signals: tuple[Signal, ...]

    def __post_init__(self) -> None:
        sigs = tuple(_signal(f"signals[{i}]", s) for i, s in enumerate(self.signals))
        if not sigs:
            raise ValueError("signals must not be empty")
        _set(self, "signals", sigs)

    def _eval(self, t: FloatArray) -> FloatArray:
        out = np.zeros(t.shape)
        for s in self.signals:
            out += s(t)
        return out

    def _breaks(self, horizon: float) -> FloatArray:
        return np.concatenate([s._breaks(horizon) for s in self.signals])

    def _is_piecewise_linear(self) -> bool:
        return all(s._is_piecewise_linear() for s in self.signals)


@_register("scaled")
@dataclass(frozen=True)
class Scaled(Signal):
    """``gain * signal(t)`` (built by ``gain * signal``; a Constant is scaled in place).

    :param signal: inner signal.
    :param gain: factor.
    """

    signal: Signal
    gain: float

    def __post_init__(self) -> None:
        _signal("signal", self.signal)
        _set(self, "gain", _real("gain", self.gain))

    def _eval(self, t: FloatArray) -> FloatArray:
        return self.gain * self.signal(t)

    def _breaks(self, horizon: float) -> FloatArray:
        return self.signal._breaks(horizon)

    def _is_piecewise_linear(self) -> bool:
        return self.signal._is_piecewise_linear()


@_register("sequence")
@dataclass(frozen=True)
class Sequence(Signal):
    """Piecewise selection: at ``t`` the value of the last segment whose start is <= t.

    Before the first start the first segment is used.  The segment's signal is
    evaluated at the absolute time ``t`` (not ``t - start``), so e.g. a
    ``Step(time=30, ...)`` in a segment starting at 20 switches at 30.

    :param segments: ``(start_time, signal)`` pairs with strictly increasing
        start times (at least one); stored as a tuple of tuples.
    """

    segments: tuple[tuple[float, Signal], ...]

    def __post_init__(self) -> None:
        segs: list[tuple[float, Signal]] = []
        for i, seg in enumerate(self.segments):
            if isinstance(seg, (str, bytes)) or not isinstance(seg, Iterable) or len(tuple(seg)) != 2:
                raise ValueError(f"segments[{i}] must be a (start_time, signal) pair, got {seg!r}")
            t0, sig = tuple(seg)
            segs.append((_real(f"segments[{i}] start time", t0), _signal(f"segments[{i}] signal", sig)))
        if not segs:
            raise ValueError("segments must not be empty")
        for i in range(1, len(segs)):
            if segs[i][0] <= segs[i - 1][0]:
                raise ValueError(
                    f"segments start times must be strictly increasing, got {segs[i - 1][0]} then {segs[i][0]}"
                )
        _set(self, "segments", tuple(segs))

    def _eval(self, t: FloatArray) -> FloatArray:
        starts = np.array([s for s, _ in self.segments])
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
        out = np.empty(t.shape)
        for i, (_, sig) in enumerate(self.segments):
            mask = idx == i
            if mask.any():
                out[mask] = sig(t[mask])
        return out

    def _breaks(self, horizon: float) -> FloatArray:
        starts = np.array([s for s, _ in self.segments])
        return np.concatenate([starts] + [sig._breaks(horizon) for _, sig in self.segments])

    def _is_piecewise_linear(self) -> bool:
        return all(sig._is_piecewise_linear() for _, sig in self.segments)


@_register("clipped")
@dataclass(frozen=True)
class Clipped(Signal):
    """``clip(signal(t), low, high)``; ``None`` means unbounded on that side.

    :param signal: inner signal.
    :param low: lower bound or None.
    :param high: upper bound or None (>= low).
    """

    signal: Signal
    low: float | None = None
    high: float | None = None

    def __post_init__(self) -> None:
        _signal("signal", self.signal)
        if self.low is not None:
            _set(self, "low", _real("low", self.low))
        if self.high is not None:
            _set(self, "high", _real("high", self.high))
        if self.low is not None and self.high is not None and self.low > self.high:
            raise ValueError(f"low must be <= high, got low={self.low}, high={self.high}")

    def _eval(self, t: FloatArray) -> FloatArray:
        x = self.signal(t)
        lo = -np.inf if self.low is None else self.low
        hi = np.inf if self.high is None else self.high
        return np.clip(x, lo, hi)

    def _breaks(self, horizon: float) -> FloatArray:
        return self.signal._breaks(horizon)


def _lag_response(y0: FloatArray, c: FloatArray, s: FloatArray, tau: FloatArray, T: float) -> FloatArray:
    """Exact solution at ``tau`` of ``T y' = c + s*tau - y`` with ``y(0) = y0``."""
    a = np.exp(-tau / T)
    em = -np.expm1(-tau / T)
    return a * y0 + c * em + s * (tau - T * em)


@_register("lagged")
@dataclass(frozen=True)
class Lagged(Signal):
    """First-order lag ``T y' = x(t) - y`` of an inner signal ``x``, from ``t = 0``.

    ``y(0) = initial`` (default: ``x(0)``); for ``t < 0`` the value is
    ``y(0)``.  Evaluation (vectorised, any ``t`` >= 0) uses the exact solution
    for an input that is linear between knots:

    * if the inner signal is piecewise linear (built only of Constant, Step,
      Ramp, PRBS via Sum / Scaled / Sequence), the knots are its breakpoints
      and the result is exact up to rounding;
    * otherwise the knots are a uniform grid of step ``min(T/50, 0.01 s)``
      plus the inner signal's known jump times, the input on each interval is
      replaced by the straight line through its values at the two
      Gauss-Legendre points (error O(h^2) pointwise but orthogonal to
      linear functions, so the lagged output is accurate to ~1e-7 for
      sweeps of a few Hz).

    The knot values are computed once over ``[0, H]`` and cached (``H``
    doubles when a later call needs more); the uniform grid is fixed, so
    values do not depend on the order of calls.

    :param signal: inner signal ``x``.
    :param time_constant: ``T`` (s), > 0.
    :param initial: ``y(0)``, or None for ``x(0)``.
    """

    signal: Signal
    time_constant: float
    initial: float | None = None
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _signal("signal", self.signal)
        _set(self, "time_constant", _real("time_constant", self.time_constant, positive=True))
        if self.initial is not None:
            _set(self, "initial", _real("initial", self.initial))

    def _y0(self) -> float:
        return float(self.signal(0.0)) if self.initial is None else self.initial

    def _solution(self, t_max: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Knots ``b``, input line ``c + s*(t-b)`` per interval and ``y`` at knots."""
        sol = self._cache.get("sol")
        if sol is not None and sol[0] >= t_max:
            return sol[1:]
        T = self.time_constant
        old = sol[0] if sol is not None else 0.0
        if self.signal._is_piecewise_linear():
            horizon = max(t_max, 2.0 * old, 1.0)
            grid: FloatArray = np.empty(0)
        else:
            h = min(T / 50.0, 0.01)
            n = max(math.ceil(t_max / h), 2 * round(old / h), 100)
            if n * h < t_max:
                n += 1
            horizon = n * h
            grid = np.arange(n + 1, dtype=np.float64) * h
        tol = 1e-9 * max(1.0, horizon)
        br = np.asarray(self.signal._breaks(horizon), dtype=np.float64)
        br = br[(br > tol) & (br < horizon - tol)]
        b = np.unique(np.concatenate(([0.0, horizon], grid, br)))
        b = b[np.concatenate(([True], np.diff(b) > tol))]
        left, length = b[:-1], np.diff(b)
        g = 0.5 / math.sqrt(3.0)
        p1, p2 = left + (0.5 - g) * length, left + (0.5 + g) * length
        x = self.signal(np.concatenate((p1, p2)))
        x1, x2 = x[: left.size], x[left.size :]
        s = (x2 - x1) / (p2 - p1)
        c = x1 - s * (p1 - left)
        a = np.exp(-length / T)
        em = -np.expm1(-length / T)
        u = c * em + s * (length - T * em)
        ys = [self._y0()]
        y = ys[0]
        for ai, ui in zip(a.tolist(), u.tolist()):
            y = ai * y + ui
            ys.append(y)
        result = (b, c, s, np.array(ys))
        self._cache["sol"] = (horizon, *result)
        return result

    def _eval(self, t: FloatArray) -> FloatArray:
        if not np.all(np.isfinite(t)):
            raise ValueError("Lagged: t must be finite")
        out = np.full(t.shape, self._y0())
        pos = t >= 0.0
        if pos.any():
            tp = t[pos]
            b, c, s, yb = self._solution(float(tp.max()))
            i = np.clip(np.searchsorted(b, tp, side="right") - 1, 0, b.size - 2)
            out[pos] = _lag_response(yb[i], c[i], s[i], tp - b[i], self.time_constant)
        return out

    def _breaks(self, horizon: float) -> FloatArray:
        return self.signal._breaks(horizon)


# ----------------------------------------------------------- serialisation --
def signal_from_dict(d: Mapping[str, Any]) -> Signal:
    """Rebuild a signal (recursively) from :meth:`Signal.to_dict` output.

    :param d: dict with a ``"type"`` key and the fields of that class.
    :raises ValueError: unknown type, missing or extra fields, bad values.
    """
    if not isinstance(d, Mapping):
        raise ValueError(f"a signal description must be a dict, got {type(d).__name__}")
    if "type" not in d:
        raise ValueError(f"signal description has no 'type' field: {dict(d)!r}")
    kind = d["type"]
    cls = _REGISTRY.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ValueError(f"unknown signal type {kind!r}; known types: {sorted(_REGISTRY)}")
    init = [f for f in fields(cls) if f.init]  # type: ignore[arg-type]
    names = {f.name for f in init}
    required = {f.name for f in init if f.default is MISSING and f.default_factory is MISSING}
    given = set(d) - {"type"}
    if required - given:
        raise ValueError(f"{kind}: missing field(s) {sorted(required - given)}")
    if given - names:
        raise ValueError(f"{kind}: unknown field(s) {sorted(given - names)}; expected {sorted(names)}")
    kwargs = {k: _decode(v) for k, v in d.items() if k != "type"}
    try:
        return cls(**kwargs)
    except ValueError as e:
        raise ValueError(f"{kind}: {e}") from e


def signal_to_json(sig: Signal, **kwargs: Any) -> str:
    """Serialise a signal to a JSON string.

    :param sig: the signal.
    :param kwargs: passed to :func:`json.dumps` (e.g. ``indent=2``).
    """
    return json.dumps(sig.to_dict(), allow_nan=False, **kwargs)


def signal_from_json(s: str) -> Signal:
    """Rebuild a signal from :func:`signal_to_json` output.

    :param s: JSON text.
    :raises ValueError: invalid JSON or invalid signal description.
    """
    return signal_from_dict(json.loads(s))
