"""Tests for remus_env.signals (excitation signals)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import chirp as sp_chirp

from remus_env.signals import (  # noqa: E402
    PRBS,
    PRBS_TAPS,
    Chirp,
    Clipped,
    Constant,
    Lagged,
    Multisine,
    Ramp,
    Scaled,
    Sequence,
    Signal,
    Step,
    Sum,
    signal_from_dict,
    signal_from_json,
    signal_to_json,
)


def lag_reference(x, T: float, y0: float, t_eval: np.ndarray, breaks=()) -> np.ndarray:
    """Solve T y' = x(t) - y with solve_ivp, restarting at the input's jumps."""
    edges = [0.0] + [b for b in sorted(breaks) if 0.0 < b < t_eval[-1]] + [float(t_eval[-1])]
    out = np.empty_like(t_eval)
    y = y0
    for lo, hi in zip(edges[:-1], edges[1:]):
        # evaluate the input strictly inside the piece so jumps sit at the edges
        f = lambda t, yy, lo=lo, hi=hi: (x(min(max(t, lo + 1e-12), hi - 1e-12)) - yy) / T  # noqa: E731
        r = solve_ivp(f, (lo, hi), [y], rtol=1e-11, atol=1e-13, dense_output=True, max_step=0.05)
        m = (t_eval >= lo) & (t_eval <= hi)
        out[m] = r.sol(t_eval[m])[0]
        y = r.y[0, -1]
    return out


# ------------------------------------------------------------------ basics --
def test_constant_shapes_and_dtype() -> None:
    c = Constant(2.5)
    assert c(3.0).shape == () and float(c(3.0)) == 2.5
    t = np.zeros((2, 3), dtype=np.float32)
    v = c(t)
    assert v.shape == (2, 3) and v.dtype == np.float64 and np.all(v == 2.5)
    assert c([0, 1]).tolist() == [2.5, 2.5]


def test_linear_chirp_hand_and_scipy() -> None:
    A, f0, f1, D, off, t0 = 0.3, 0.05, 0.8, 40.0, 1.0, 5.0
    c = Chirp(A, f0, f1, D, offset=off, start=t0)
    for tau in (0.0, 1.3, 17.0, 40.0):
        ph = 2 * math.pi * (f0 * tau + (f1 - f0) * tau**2 / (2 * D))
        assert float(c(t0 + tau)) == pytest.approx(off + A * math.sin(ph), abs=1e-12)
    tau = np.linspace(0.0, D, 2001)
    ref = off + A * sp_chirp(tau, f0, D, f1, method="linear", phi=-90)
    np.testing.assert_allclose(c(t0 + tau), ref, atol=1e-10)
    # offset held before start and after the end of the sweep
    assert np.all(c(np.array([-1.0, 0.0, 4.999, 45.001, 100.0])) == off)
    assert float(c(t0)) == off  # phase 0: starts at the offset
    np.testing.assert_allclose(c.instantaneous_frequency([t0, t0 + D / 2, t0 + D]), [f0, (f0 + f1) / 2, f1])


def test_logarithmic_chirp_scipy_and_phase() -> None:
    A, f0, f1, D = 1.0, 0.02, 2.0, 30.0
    c = Chirp(A, f0, f1, D, method="logarithmic", phase=0.4)
    t = np.linspace(0.0, D, 3001)
    ref = A * sp_chirp(t, f0, D, f1, method="logarithmic", phi=math.degrees(0.4) - 90)
    np.testing.assert_allclose(c(t), ref, atol=1e-9)
    # hand value: phase = 2 pi f0 D / ln(f1/f0) ((f1/f0)^(tau/D) - 1)
    tau = 12.0
    ph = 2 * math.pi * f0 * D / math.log(f1 / f0) * ((f1 / f0) ** (tau / D) - 1)
    assert float(c(tau)) == pytest.approx(math.sin(0.4 + ph), abs=1e-12)
    # f0 == f1: a pure sine
    flat = Chirp(2.0, 0.5, 0.5, 10.0, method="logarithmic")
    np.testing.assert_allclose(flat(t[t <= 10]), 2 * np.sin(2 * np.pi * 0.5 * t[t <= 10]), atol=1e-12)


def test_step_edges() -> None:
    s = Step(2.0, -1.0, 3.0)
    assert float(s(1.999999)) == -1.0
    assert float(s(2.0)) == 3.0
    assert float(s(10.0)) == 3.0
    assert s(np.array([-5.0, 2.0])).tolist() == [-1.0, 3.0]


def test_ramp_start_mid_end() -> None:
    r = Ramp(1.0, 3.0, 2.0, -2.0)
    np.testing.assert_allclose(r([0.0, 1.0, 1.5, 2.0, 3.0, 9.0]), [2.0, 2.0, 1.0, 0.0, -2.0, -2.0])


def test_multisine_formula_and_schroeder() -> None:
    f = (0.1, 0.25, 0.7)
    a = (1.0, 0.5, 0.25)
    p = (0.3, -1.0, 2.0)
    m = Multisine(f, a, p, offset=0.2)
    t = np.linspace(0, 20, 501)
    ref = 0.2 + sum(ak * np.sin(2 * np.pi * fk * t + pk) for fk, ak, pk in zip(f, a, p))
    np.testing.assert_allclose(m(t), ref, atol=1e-12)
    K = 20
    schroeder = Multisine([0.05 * k for k in range(1, K + 1)], [1.0] * K)
    assert schroeder.phases == pytest.approx([-math.pi * k * (k - 1) / K for k in range(1, K + 1)])
    zero = Multisine(schroeder.frequencies, schroeder.amplitudes, [0.0] * K)
    tt = np.linspace(0, 20, 20001)  # one full period of the 0.05 Hz base

    def crest(x: np.ndarray) -> float:
        return float(np.max(np.abs(x)) / np.sqrt(np.mean(x**2)))

    assert crest(schroeder(tt)) < 0.5 * crest(zero(tt))


# -------------------------------------------------------------------- PRBS --
@pytest.mark.parametrize("order", sorted(PRBS_TAPS))
def test_prbs_maximal_length_all_orders(order: int) -> None:
    bits = PRBS(1.0, 1.0, order=order).bits()
    n = 2**order - 1
    assert bits.size == n
    assert int(bits.sum()) == 2 ** (order - 1)
    # every non-zero order-bit window appears exactly once per period
    ext = np.concatenate((bits, bits[: order - 1])).astype(np.int64)
    codes = sum(ext[j : j + n] << j for j in range(order))
    assert np.unique(codes).size == n and 0 not in codes


def test_prbs_levels_period_hold_and_determinism() -> None:
    p = PRBS(0.5, 0.2, offset=1.0, order=7, seed=5, start=3.0)
    n = 127
    t = 3.0 + np.arange(3 * n) * 0.2 + 0.1  # bit centres
    v = p(t)
    assert set(np.round(v, 12).tolist()) == {0.5, 1.5}
    np.testing.assert_array_equal(v[:n], v[n : 2 * n])
    assert p.period == pytest.approx(n * 0.2)
    assert not np.array_equal(v[:n], np.roll(v[:n], 1))
    # bits hold for bit_time; exact bit boundaries belong to the new bit
    k = np.arange(n)
    np.testing.assert_array_equal(p(3.0 + k * 0.2), p(3.0 + k * 0.2 + 0.199))
    np.testing.assert_array_equal(p(3.0 + k * 0.2), np.where(p.bits() == 1, 1.5, 0.5))
    assert float(p(2.99)) == 1.0  # offset before start
    # deterministic; another seed gives a cyclic shift of the same m-sequence
    assert np.array_equal(PRBS(0.5, 0.2, offset=1.0, order=7, seed=5, start=3.0)(t), v)
    b1, b5 = PRBS(1, 1, order=7, seed=1).bits(), p.bits()
    assert not np.array_equal(b1, b5)
    assert any(np.array_equal(np.roll(b1, s), b5) for s in range(n))


# ------------------------------------------------------------------ Lagged --
def test_lagged_step_response() -> None:
    T, t0, before, after = 0.7, 2.0, -1.0, 3.0
    lag = Lagged(Step(t0, before, after), T)
    t = np.linspace(-1.0, 12.0, 1301)
    ref = np.where(t < t0, before, after + (before - after) * np.exp(-(t - t0) / T))
    np.testing.assert_allclose(lag(t), ref, atol=1e-6)
    assert np.max(np.abs(lag(t) - ref)) < 1e-12  # exact path
    assert float(lag(-3.0)) == before


def test_lagged_initial_and_constant() -> None:
    lag = Lagged(Constant(2.0), 1.5, initial=-4.0)
    t = np.array([-1.0, 0.0, 0.3, 5.0, 100.0])
    ref = np.where(t < 0, -4.0, 2.0 + (-4.0 - 2.0) * np.exp(-np.maximum(t, 0) / 1.5))
    np.testing.assert_allclose(lag(t), ref, atol=1e-12)


def test_lagged_ramp_response_analytic() -> None:
    T, a, b, v0, v1 = 0.8, 1.0, 4.0, 0.5, 2.0
    lag = Lagged(Ramp(a, b, v0, v1), T)
    s = (v1 - v0) / (b - a)
    t = np.linspace(0.0, 10.0, 1001)
    tau = np.clip(t - a, 0.0, b - a)
    y_ramp = v0 + s * (tau - T + T * np.exp(-tau / T))
    y_end = v0 + s * ((b - a) - T + T * math.exp(-(b - a) / T))
    ref = np.where(t <= b, y_ramp, v1 + (y_end - v1) * np.exp(-(t - b) / T))
    np.testing.assert_allclose(lag(t), ref, atol=1e-10)


def test_lagged_chirp_numeric_vs_solve_ivp() -> None:
    c = Chirp(1.0, 0.1, 1.0, 10.0, offset=0.2, start=1.0, phase=0.5)  # jumps at 1 and 11
    T = 0.3
    lag = Lagged(c, T)
    t = np.linspace(0.0, 13.0, 521)
    ref = lag_reference(c, T, float(c(0.0)), t, breaks=(1.0, 11.0))
    np.testing.assert_allclose(lag(t), ref, atol=1e-4)
    assert np.max(np.abs(lag(t) - ref)) < 1e-6


def test_lagged_pl_sequence_vs_solve_ivp_and_call_order() -> None:
    x = Sequence([(0.0, Ramp(0.5, 2.0, 0.0, 1.0)), (3.0, PRBS(0.4, 0.5, order=4) + 0.5)])
    T = 0.6
    t = np.linspace(0.0, 9.0, 361)
    ref = lag_reference(x, T, 0.0, t, breaks=[3.0 + 0.5 * k for k in range(13)])
    lag = Lagged(x, T)
    np.testing.assert_allclose(lag(t[::-1]), ref[::-1], atol=1e-8)
    # values do not depend on the order of queries, shape preserved
    fresh = Lagged(Chirp(1.0, 0.2, 2.0, 30.0), 0.4)
    v_small = float(fresh(2.5))
    fresh(60.0)
    assert float(fresh(2.5)) == pytest.approx(v_small, abs=1e-12)
    assert float(Lagged(Chirp(1.0, 0.2, 2.0, 30.0), 0.4)(2.5)) == pytest.approx(v_small, abs=1e-12)
    assert fresh(np.ones((2, 2))).shape == (2, 2)


def test_lagged_multisine_steady_state() -> None:
    f, T = 0.5, 0.25
    lag = Lagged(Multisine([f], [1.0], [0.0]), T)
    w = 2 * math.pi * f
    t = np.linspace(20.0, 24.0, 81)  # transient decayed (e^-80)
    ref = np.sin(w * t - math.atan(w * T)) / math.sqrt(1 + (w * T) ** 2)
    np.testing.assert_allclose(lag(t), ref, atol=1e-6)


# ----------------------------------------------------------- combinators --
def test_sum_scaled_and_operators() -> None:
    a, b, c = Step(1.0, 0.0, 1.0), Ramp(0.0, 2.0, 0.0, 2.0), Constant(3.0)
    s = a + b + c
    assert isinstance(s, Sum) and s.signals == (a, b, c)  # flattened
    assert (a + (b + c)).signals == (a, b, c)
    t = np.array([0.0, 0.5, 1.0, 3.0])
    np.testing.assert_allclose(s(t), a(t) + b(t) + 3.0)
    np.testing.assert_allclose((2 * a)(t), 2 * a(t))
    np.testing.assert_allclose((a * -0.5)(t), -0.5 * a(t))
    assert isinstance(2 * a, Scaled) and (2 * (3 * a)) == Scaled(a, 6.0)
    np.testing.assert_allclose((a - b)(t), a(t) - b(t))
    np.testing.assert_allclose((1.0 + a)(t), 1.0 + a(t))
    np.testing.assert_allclose((1.0 - a)(t), 1.0 - a(t))
    with pytest.raises(TypeError):
        _ = a * b


def test_sequence_absolute_time() -> None:
    seq = Sequence([(1.0, Constant(5.0)), (2.0, Ramp(0.0, 10.0, 0.0, 10.0)), (4.0, Step(6.0, -1.0, 1.0))])
    t = np.array([-3.0, 1.0, 1.99, 2.0, 3.5, 4.0, 5.9, 6.0, 9.0])
    np.testing.assert_allclose(seq(t), [5.0, 5.0, 5.0, 2.0, 3.5, -1.0, -1.0, 1.0, 1.0])
    assert isinstance(seq.segments, tuple) and isinstance(seq.segments[0], tuple)


def test_clipped() -> None:
    r = Ramp(0.0, 10.0, -5.0, 5.0)
    c = Clipped(r, -1.0, 2.0)
    np.testing.assert_allclose(c([0.0, 4.5, 5.0, 6.0, 8.0, 10.0]), [-1.0, -0.5, 0.0, 1.0, 2.0, 2.0])
    np.testing.assert_allclose(Clipped(r, high=0.0)([0.0, 10.0]), [-5.0, 0.0])
    np.testing.assert_allclose(Clipped(r, low=0.0)([0.0, 10.0]), [0.0, 5.0])


# ---------------------------------------------------------- serialisation --
ALL_SIGNALS: list[Signal] = [
    Constant(1.5),
    Chirp(0.2, 0.01, 0.5, 100.0, offset=1.0, start=2.0, phase=0.1),
    Chirp(0.2, 0.01, 0.5, 100.0, method="logarithmic"),
    Step(3.0, 0.0, 0.1),
    Ramp(1.0, 2.0, 0.0, -1.0),
    Multisine([0.1, 0.2, 0.3], [1.0, 0.5, 0.2]),
    Multisine([0.1], [1.0], [0.3], offset=-2.0),
    PRBS(0.1, 0.5, offset=0.2, order=5, seed=7, start=1.0),
    Lagged(Step(1.0, 0.0, 1.0), 0.5),
    Lagged(Chirp(1.0, 0.1, 0.5, 5.0), 0.2, initial=0.3),
    Sum([Constant(1.0), Ramp(0.0, 1.0, 0.0, 1.0)]),
    Scaled(PRBS(1.0, 0.3, order=3), -0.5),
    Clipped(Multisine([0.2], [2.0]), -1.0, 1.0),
    Clipped(Step(1.0, 0.0, 3.0), high=2.0),
    Sequence(
        [
            (0.0, Sum([Lagged(Step(1.0, 0.0, 1.0), 0.5), Constant(0.2)])),
            (5.0, Clipped(Lagged(Chirp(1.0, 0.1, 1.0, 5.0, start=5.0), 0.3) + 0.5 * PRBS(0.2, 0.1), -0.8, 0.8)),
            (12.0, Lagged(Sequence([(0.0, Constant(1.0)), (14.0, Ramp(14.0, 16.0, 1.0, 0.0))]), 1.0)),
        ]
    ),
]


@pytest.mark.parametrize("sig", ALL_SIGNALS, ids=lambda s: s.kind)
def test_json_round_trip(sig: Signal) -> None:
    d = sig.to_dict()
    assert d["type"] == sig.kind
    text = signal_to_json(sig)
    assert json.loads(text) == d  # only JSON types
    back = signal_from_json(text)
    assert back == sig and type(back) is type(sig)
    assert signal_from_dict(d) == sig
    t = np.linspace(-1.0, 20.0, 211)
    np.testing.assert_array_equal(back(t), sig(t))
    assert hash(back) == hash(sig)


def test_all_classes_covered_by_round_trip() -> None:
    def kinds(d: object) -> set[str]:
        if isinstance(d, dict):
            return ({d["type"]} if "type" in d else set()) | set().union(*(kinds(v) for v in d.values()))
        if isinstance(d, list):
            return set().union(*(kinds(v) for v in d)) if d else set()
        return set()

    seen = set().union(*(kinds(s.to_dict()) for s in ALL_SIGNALS))
    assert seen == {c.kind for c in (Constant, Chirp, Step, Ramp, Multisine, PRBS, Lagged, Sum, Scaled, Sequence, Clipped)}


# ------------------------------------------------------------- bad input --
@pytest.mark.parametrize(
    ("make", "word"),
    [
        (lambda: Chirp(1.0, 0.1, 1.0, -5.0), "duration"),
        (lambda: Chirp(1.0, 0.1, 1.0, 0.0), "duration"),
        (lambda: Chirp(1.0, -0.1, 1.0, 5.0), "f0"),
        (lambda: Chirp(1.0, 0.0, 1.0, 5.0, method="logarithmic"), "f0"),
        (lambda: Chirp(1.0, 0.1, 1.0, 5.0, method="quadratic"), "method"),
        (lambda: Chirp(float("nan"), 0.1, 1.0, 5.0), "amplitude"),
        (lambda: Ramp(2.0, 2.0, 0.0, 1.0), "end"),
        (lambda: Multisine([0.1, 0.2], [1.0]), "amplitudes"),
        (lambda: Multisine([], []), "frequencies"),
        (lambda: PRBS(1.0, 0.0), "bit_time"),
        (lambda: PRBS(1.0, 0.1, order=17), "order"),
        (lambda: PRBS(1.0, 0.1, order=4, seed=0), "seed"),
        (lambda: PRBS(1.0, 0.1, order=4, seed=16), "seed"),
        (lambda: Lagged(Constant(1.0), 0.0), "time_constant"),
        (lambda: Lagged(1.0, 1.0), "signal"),  # type: ignore[arg-type]
        (lambda: Sequence([(1.0, Constant(0.0)), (1.0, Constant(1.0))]), "increasing"),
        (lambda: Sequence([(2.0, Constant(0.0)), (1.0, Constant(1.0))]), "increasing"),
        (lambda: Sequence([]), "segments"),
        (lambda: Sum([]), "signals"),
        (lambda: Clipped(Constant(0.0), 1.0, -1.0), "low"),
        (lambda: Constant("1.0"), "value"),  # type: ignore[arg-type]
    ],
)
def test_bad_arguments(make, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        make()


def test_bad_dicts() -> None:
    with pytest.raises(ValueError, match="unknown signal type 'sawtooth'"):
        signal_from_dict({"type": "sawtooth", "value": 1.0})
    with pytest.raises(ValueError, match=r"step: missing field\(s\) \['after'\]"):
        signal_from_dict({"type": "step", "time": 1.0, "before": 0.0})
    with pytest.raises(ValueError, match=r"constant: unknown field\(s\) \['gain'\]"):
        signal_from_dict({"type": "constant", "value": 1.0, "gain": 2.0})
    with pytest.raises(ValueError, match="'type'"):
        signal_from_dict({"value": 1.0})
    with pytest.raises(ValueError, match="chirp: duration"):
        signal_from_dict({"type": "chirp", "amplitude": 1, "f0": 0.1, "f1": 1, "duration": -2})
    nested = {"type": "sum", "signals": [{"type": "constant", "value": 1.0}, {"type": "bogus"}]}
    with pytest.raises(ValueError, match="bogus"):
        signal_from_dict(nested)
    with pytest.raises(ValueError):
        signal_from_json("{not json")
    with pytest.raises(ValueError, match="must be a dict"):
        signal_from_dict([1, 2])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="finite"):
        Lagged(Constant(1.0), 1.0)(np.array([0.0, np.nan]))


def test_frozen() -> None:
    s = Step(1.0, 0.0, 1.0)
    with pytest.raises(AttributeError):
        s.time = 2.0  # type: ignore[misc]
