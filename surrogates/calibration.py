"""Horizon calibration: predictive standard deviations that hold over the planning horizon.

A GP's predictive variance is a one-step quantity; fed back over H steps (naive propagation)
it stays one-step sized, and even Monte Carlo or Taylor propagation inherits whatever
over- or under-confidence the hyperparameters have. :func:`surrogates.horizon.calibrate` measures it on records
the model was **not trained on** (a held-out part of the training records: the calibration
uses training data only) and stores, per propagation, per step h = 1..H after the start and per
output d, a factor s_{h,d} such that ±2 s_{h,d} sigma_{h,d} covers the chosen share (95 %) of
the held-out errors -- the split-conformal quantile of the standardised errors::

    z = |v_true - mu| / sigma          (every run, step h, output d)
    s_{h,d} = quantile_{0.95}(z) / 2,  made non-decreasing in h

The calibrated standard deviation is s_{h,d} sigma_{h,d}: it keeps the model's own shape (it
grows where the inputs leave the training data, because sigma does) and is rescaled to the
horizon's errors. Beyond H the last factor grows as sqrt(h / H) (a random-walk extrapolation;
documented, not measured). The raw (``calibrated=False``) and calibrated numbers are both
reported by ``remus train`` and the benchmark.

**State-adaptive factors (regimes).** One factor per step and output is one band for every
state: it over-covers where the held-out errors are small and under-covers where they are large.
Where the model's outputs include the yaw rate ``r``, :func:`surrogates.horizon.calibrate` also
splits the held-out (run, step) pairs into regimes by the turn rate |r| of the *predicted* mean at
that step (what is known when the band is reported) and stores one table per regime::

    regime k:  e_{k-1} <= |r_pred| < e_k      (e_0 = 0, e_K = inf)
    s_{k,h,d} = quantile_{0.95}(z over the pairs of regime k at step h) / 2

with the edges e_k at the turn rates of the held-out predictions that split them in equal shares
(:data:`REGIME_LEVELS`: straight runs, gentle and hard turns). The last regime is open: a state
turning harder than any held-out one gets the factor of the hardest held-out turns, and its band
widens beyond that through the model's own sigma (which grows away from the training data). A
(regime, step) cell with fewer than :data:`MIN_REGIME_RUNS` held-out runs takes the pooled factor.
Regime factors are kept non-decreasing in h within each regime. Files without regimes (older
ones) load and apply the pooled table.

**Factors by the model's own spread.** The turn rate is one key for all outputs; what a band
most often gets wrong is where the model's own spread is narrow although its errors are not
(inputs away from the data the model has no sense of). :func:`surrogates.horizon.calibrate` also
bins, per step h and output d, the held-out runs at the tertiles of their *raw* standard
deviation sigma_{h,d} (:data:`SPREAD_LEVELS`) and stores one factor per bin
(:class:`SpreadRegimes`)::

    bin k of (h, d):  c_{k-1,h,d} <= sigma_{h,d} < c_{k,h,d}
    s_{k,h,d} = quantile_{0.95}(z_{h,d} over the runs of bin k) / 2

The factors so become a non-linear, per-output map sigma -> s(sigma) sigma; they are applied
wherever the raw sigma is known (the propagators and free runs). Which of the two keys applies
(:attr:`HorizonCalibration.key`) is chosen on the held-out records alone, leaving one record out
at a time: each key's factors fitted on the others are scored on the one left out by how far its
per-output coverage falls outside 90-98 %, summed; the lower total wins (a tie, or fewer than
two held-out records: the turn-rate regimes). Files without them (older ones) load and apply the regimes or the pooled
table. :func:`scale_interval` and :func:`common_scale` measure how far a band is from 90-98 %
on one record and whether one multiplier could serve several.

:func:`surrogates.horizon.split_for_calibration` decides what is held out: with at least 5 records, every 5th
record (whole episodes, so that the held-out errors are those of unseen manoeuvres); with
fewer, the last ``fraction`` of every record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from .narx import MAX_CHANNELS, VELOCITY_NAMES

__all__ = ["COVERAGE", "KEYS", "MAX_HORIZON", "MAX_REGIMES", "MIN_REGIME_RUNS", "REGIME_LEVELS", "SPREAD_LEVELS",
           "HorizonCalibration", "Regimes", "SpreadRegimes", "common_scale", "coverage", "nlpd", "scale_interval",
           "tables_from_dict"]

#: the share of held-out errors the calibrated ±2 sigma band is to cover
COVERAGE = 0.95
#: the largest horizon a calibration table may hold (keeps model files bounded)
MAX_HORIZON = 10_000
#: quantile levels of the held-out predicted |r| at which the regime edges are put
REGIME_LEVELS = (1.0 / 3.0, 2.0 / 3.0)
#: quantile levels of the held-out raw standard deviation (per step and output) at which the spread edges are put
SPREAD_LEVELS = (1.0 / 3.0, 2.0 / 3.0)
#: the state-adaptive keys a calibration may apply
KEYS = ("regimes", "spread")
#: the least held-out runs a (regime, step) cell needs for its own factor
MIN_REGIME_RUNS = 30
#: the most regimes a calibration may hold
MAX_REGIMES = 16


@dataclass(frozen=True)
class Regimes:
    """Regimes of a state-adaptive calibration: bins of |output| of the predicted mean.

    :param output: index of the output that picks the regime (REMUS: 5, the yaw rate r)
    :param scale: (a, b) of that output's scaling (scaled = a * physical + b)
    :param edges: (K - 1,) ascending edges on the physical |value| [rad/s for r]
    :param tables: (K, H, D) factors per regime, step and output
    """

    output: int
    scale: tuple[float, float]
    edges: tuple[float, ...]
    tables: np.ndarray

    def index(self, mean: np.ndarray) -> np.ndarray:
        """(B,) regime of runs whose predicted (scaled) means are ``mean`` (B, D)."""
        a, b = self.scale
        value = np.abs((np.asarray(mean, dtype=np.float64)[:, self.output] - b) / a)
        return np.searchsorted(np.asarray(self.edges), np.nan_to_num(value, nan=np.inf), side="right")

    def to_dict(self, outputs: tuple[str, ...]) -> dict[str, Any]:
        return {"output": outputs[self.output], "scale": list(self.scale), "edges": list(self.edges),
                "tables": self.tables.tolist()}

    @classmethod
    def from_dict(cls, d: Any, outputs: tuple[str, ...], shape: tuple[int, int]) -> "Regimes":
        """The regimes of :meth:`to_dict`, checked against the pooled table's ``shape`` (H, D)."""
        if not isinstance(d, Mapping):
            raise ValueError("calibration regimes must be an object")
        name = d.get("output")
        if name not in outputs:
            raise ValueError(f"calibration regimes: output must be one of {list(outputs)}, got {str(name)[:40]!r}")
        try:
            scale = tuple(float(x) for x in d.get("scale", ()))
            edges = tuple(float(x) for x in d.get("edges", ()))
            tables = np.asarray(d.get("tables"), dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise ValueError("calibration regimes: scale, edges and tables must be numbers") from None
        if len(scale) != 2 or not all(math.isfinite(x) for x in scale) or scale[0] == 0:
            raise ValueError("calibration regimes: scale must be two finite numbers [a, b], a != 0")
        if not (all(math.isfinite(e) and e >= 0 for e in edges) and list(edges) == sorted(edges)):
            raise ValueError("calibration regimes: edges must be finite, >= 0 and ascending")
        K = len(edges) + 1
        if K > MAX_REGIMES or tables.shape != (K, *shape):
            raise ValueError(f"calibration regimes: tables must have shape ({K}, {shape[0]}, {shape[1]}) "
                             f"(at most {MAX_REGIMES} regimes), got {tables.shape}")
        if not (np.isfinite(tables).all() and (tables > 0).all()):
            raise ValueError("calibration regime factors must be finite and > 0")
        return cls(outputs.index(name), (scale[0], scale[1]), edges, tables)


@dataclass(frozen=True)
class SpreadRegimes:
    """Regimes by the model's own raw predictive spread: per step h and output d, bins of the raw
    (uncalibrated, scaled) standard deviation sigma_{h,d} at the held-out runs' quantiles.

    :param edges: (H, D, K - 1) ascending edges of the raw scaled std per step and output
    :param tables: (K, H, D) factors per bin, step and output
    """

    edges: np.ndarray
    tables: np.ndarray

    def index(self, row: np.ndarray, std: np.ndarray) -> np.ndarray:
        """(B, D) bins of runs at table rows ``row`` (B,) whose raw scaled stds are ``std`` (B, D)."""
        e = self.edges[row]  # (B, D, K - 1)
        s = np.nan_to_num(np.asarray(std, dtype=np.float64), nan=np.inf)
        return (s[:, :, None] >= e).sum(axis=2)

    def factors(self, row: np.ndarray, std: np.ndarray) -> np.ndarray:
        """(B, D) the factors of those runs."""
        k = self.index(row, std)
        return np.take_along_axis(self.tables[:, row, :], k[None], axis=0)[0]

    def to_dict(self) -> dict[str, Any]:
        return {"edges": self.edges.tolist(), "tables": self.tables.tolist()}

    @classmethod
    def from_dict(cls, d: Any, shape: tuple[int, int]) -> "SpreadRegimes":
        """The spread regimes of :meth:`to_dict`, checked against the pooled table's ``shape`` (H, D)."""
        if not isinstance(d, Mapping):
            raise ValueError("calibration spread regimes must be an object")
        try:
            edges = np.asarray(d.get("edges"), dtype=np.float64)
            tables = np.asarray(d.get("tables"), dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise ValueError("calibration spread regimes: edges and tables must be numbers") from None
        if edges.ndim != 3 or edges.shape[:2] != shape or not 1 <= edges.shape[2] + 1 <= MAX_REGIMES:
            raise ValueError(f"calibration spread regimes: edges must have shape ({shape[0]}, {shape[1]}, K - 1) "
                             f"(at most {MAX_REGIMES} regimes), got {edges.shape}")
        if not (np.isfinite(edges).all() and (edges >= 0).all() and (np.diff(edges, axis=2) >= 0).all()):
            raise ValueError("calibration spread regimes: edges must be finite, >= 0 and ascending")
        if tables.shape != (edges.shape[2] + 1, *shape):
            raise ValueError(f"calibration spread regimes: tables must have shape ({edges.shape[2] + 1}, {shape[0]}, "
                             f"{shape[1]}), got {tables.shape}")
        if not (np.isfinite(tables).all() and (tables > 0).all()):
            raise ValueError("calibration spread factors must be finite and > 0")
        return cls(edges, tables)


@dataclass(frozen=True)
class HorizonCalibration:
    """Per-step, per-output standard-deviation factors of one propagation.

    :param propagation: the propagation they were measured for
    :param table: (H, D) factors s_{h,d}, row h - 1 for step h (D outputs; REMUS: 6)
    :param records: names of the held-out records they were measured on
    :param coverage_raw: (D,) 2-sigma coverage of the raw std over steps 1..H on those records
    :param runs: number of H-step runs measured
    :param outputs: the names of the D outputs (the model's)
    :param regimes: state-adaptive factors (:class:`Regimes`; None: the pooled table for every state)
    :param spread: factors by the model's own raw spread (:class:`SpreadRegimes`); None: not
        measured (older files)
    :param key: which state-adaptive factors apply: ``"regimes"`` (by the predicted turn rate) or
        ``"spread"`` (by the raw spread, where it is given); chosen by
        :func:`surrogates.horizon.calibrate` on the held-out records (older files: ``"regimes"``)
    """

    propagation: str
    table: np.ndarray
    records: tuple[str, ...] = ()
    coverage_raw: tuple[float, ...] = ()
    runs: int = 0
    outputs: tuple[str, ...] = VELOCITY_NAMES
    regimes: "Regimes | None" = None
    spread: "SpreadRegimes | None" = None
    key: str = "regimes"

    @property
    def horizon(self) -> int:
        return int(self.table.shape[0])

    def factors(self, age: np.ndarray, mean: "np.ndarray | None" = None,
                std: "np.ndarray | None" = None) -> np.ndarray:
        """(B, D) factors for runs ``age`` (B,) steps after their start (>= 1) whose predicted
        (scaled) means at that step are ``mean`` (B, D) and raw (scaled) standard deviations
        ``std`` (B, D): the spread bin's factors where the calibration has them and ``std`` is
        given and :attr:`key` is ``"spread"``, else the turn-rate regime's where it has regimes and
        ``mean`` is given, else the pooled ones."""
        age = np.maximum(np.asarray(age, dtype=np.int64), 1)
        H = self.horizon
        row = np.minimum(age, H) - 1
        if self.key == "spread" and self.spread is not None and std is not None:
            s = self.spread.factors(row, std)
        elif self.regimes is not None and mean is not None:
            s = self.regimes.tables[self.regimes.index(mean), row]
        else:
            s = self.table[row]
        grow = np.sqrt(np.maximum(age, H) / H)
        return s * grow[:, None]

    def to_dict(self) -> dict[str, Any]:
        out = {"propagation": self.propagation, "table": self.table.tolist(), "records": list(self.records),
               "coverage_raw": list(self.coverage_raw), "runs": int(self.runs), "target": COVERAGE,
               "outputs": list(self.outputs)}
        if self.regimes is not None:
            out["regimes"] = self.regimes.to_dict(self.outputs)
        if self.spread is not None:
            out["spread"] = self.spread.to_dict()
        out["key"] = self.key
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "HorizonCalibration":
        """The calibration of :meth:`to_dict`, checked (``ValueError`` naming the problem)."""
        if not isinstance(d, Mapping):
            raise ValueError(f"a calibration must be an object, got {type(d).__name__}")
        prop = d.get("propagation")
        if prop not in ("naive", "mc", "taylor"):
            raise ValueError(f"calibration propagation must be 'naive', 'mc' or 'taylor', got {str(prop)[:40]!r}")
        try:
            table = np.asarray(d.get("table"), dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise ValueError("calibration table must be an (H, D) array of numbers") from None
        outputs = d.get("outputs", list(VELOCITY_NAMES))
        if not (isinstance(outputs, list) and all(isinstance(o, str) for o in outputs)
                and 1 <= len(outputs) <= MAX_CHANNELS):
            raise ValueError("calibration outputs must be a list of output names")
        D = len(outputs)
        if table.ndim != 2 or table.shape[1] != D or not 1 <= table.shape[0] <= MAX_HORIZON:
            raise ValueError(f"calibration table must have shape (H, {D}) (one column per output {outputs}) with "
                             f"1 <= H <= {MAX_HORIZON}, got {table.shape}")
        if not (np.isfinite(table).all() and (table > 0).all()):
            raise ValueError("calibration factors must be finite and > 0")
        records = d.get("records", [])
        cov = d.get("coverage_raw", [])
        runs = d.get("runs", 0)
        if not (isinstance(records, list) and all(isinstance(r, str) for r in records)):
            raise ValueError("calibration records must be a list of names")
        if not (isinstance(cov, list) and all(isinstance(c, (int, float)) for c in cov)):
            raise ValueError("calibration coverage_raw must be a list of numbers")
        if isinstance(runs, bool) or not isinstance(runs, int) or runs < 0:
            raise ValueError("calibration runs must be an integer >= 0")
        regimes = None if d.get("regimes") is None else Regimes.from_dict(d["regimes"], tuple(outputs), table.shape)
        spread = None if d.get("spread") is None else SpreadRegimes.from_dict(d["spread"], table.shape)
        key = d.get("key", "regimes")
        if key not in KEYS:
            raise ValueError(f"calibration key must be one of {list(KEYS)}, got {str(key)[:40]!r}")
        return cls(str(prop), table, tuple(records), tuple(float(c) for c in cov), runs, tuple(outputs), regimes,
                   spread, str(key))


def tables_from_dict(d: Any, where: str, outputs: "tuple[str, ...] | None" = None) -> "dict[str, HorizonCalibration]":
    """The ``{"naive": {...}, ...}`` calibrations of a model file (``ValueError`` naming ``where``).

    :param d: the model file's ``calibration`` section
    :param where: for the message
    :param outputs: the model's output names, which every table's must be (None: not checked)
    """
    if d is None:
        return {}
    if not isinstance(d, Mapping):
        raise ValueError(f"{where}: 'calibration' must be an object keyed by propagation")
    out = {}
    for key, value in d.items():
        cal = HorizonCalibration.from_dict(value)
        if cal.propagation != key:
            raise ValueError(f"{where}: calibration {key!r} holds a table for {cal.propagation!r}")
        if outputs is not None and cal.outputs != tuple(outputs):
            raise ValueError(f"{where}: calibration {key!r} is for outputs {list(cal.outputs)}, the model's are "
                             f"{list(outputs)}")
        out[key] = cal
    return out


def coverage(err: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Share of |err| <= 2 std over the leading axes: (..., D) -> (D,)."""
    e = np.abs(err).reshape(-1, err.shape[-1])
    s = std.reshape(-1, std.shape[-1])
    return (e <= 2.0 * s).mean(axis=0)


def scale_interval(err: np.ndarray, std: np.ndarray, low: float = 0.90, high: float = 0.98) -> np.ndarray:
    """(D, 2) the multipliers c of a band ``std`` for which ±2 c std covers between ``low`` and
    ``high`` of the errors ``err`` (..., D): [quantile_low(z) / 2, quantile_high(z) / 2] with
    z = |err| / std. On one record it is what an oracle factor for that record may be; the
    intersection over records (:func:`common_scale`) says whether one factor can serve them all."""
    if not 0.0 < low <= high < 1.0:
        raise ValueError(f"coverage levels must satisfy 0 < low <= high < 1, got {low!r}, {high!r}")
    z = (np.abs(err) / np.maximum(std, 1e-300)).reshape(-1, err.shape[-1])
    return np.stack([np.quantile(z, low, axis=0), np.quantile(z, high, axis=0)], axis=1) / 2.0


def common_scale(intervals: "Sequence[np.ndarray]") -> np.ndarray:
    """(D, 2) the intersection [max lo, min hi] of the (D, 2) :func:`scale_interval` of several
    records: where lo > hi no single multiplier of the band puts every record within the levels."""
    a = np.stack([np.asarray(i, dtype=np.float64) for i in intervals])
    return np.stack([a[:, :, 0].max(axis=0), a[:, :, 1].min(axis=0)], axis=1)


def nlpd(err: np.ndarray, var: np.ndarray) -> float:
    """Mean Gaussian negative log predictive density of errors ``err`` under variances ``var``."""
    var = np.maximum(var, 1e-300)
    return float(np.mean(0.5 * (np.log(2.0 * math.pi * var) + err ** 2 / var)))
