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

:func:`surrogates.horizon.split_for_calibration` decides what is held out: with at least 5 records, every 5th
record (whole episodes, so that the held-out errors are those of unseen manoeuvres); with
fewer, the last ``fraction`` of every record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .narx import MAX_CHANNELS, VELOCITY_NAMES

__all__ = ["COVERAGE", "MAX_HORIZON", "HorizonCalibration", "coverage", "nlpd", "tables_from_dict"]

#: the share of held-out errors the calibrated ±2 sigma band is to cover
COVERAGE = 0.95
#: the largest horizon a calibration table may hold (keeps model files bounded)
MAX_HORIZON = 10_000


@dataclass(frozen=True)
class HorizonCalibration:
    """Per-step, per-output standard-deviation factors of one propagation.

    :param propagation: the propagation they were measured for
    :param table: (H, D) factors s_{h,d}, row h - 1 for step h (D outputs; REMUS: 6)
    :param records: names of the held-out records they were measured on
    :param coverage_raw: (D,) 2-sigma coverage of the raw std over steps 1..H on those records
    :param runs: number of H-step runs measured
    :param outputs: the names of the D outputs (the model's)
    """

    propagation: str
    table: np.ndarray
    records: tuple[str, ...] = ()
    coverage_raw: tuple[float, ...] = ()
    runs: int = 0
    outputs: tuple[str, ...] = VELOCITY_NAMES

    @property
    def horizon(self) -> int:
        return int(self.table.shape[0])

    def factors(self, age: np.ndarray) -> np.ndarray:
        """(B, D) factors for runs ``age`` (B,) steps after their start (>= 1)."""
        age = np.maximum(np.asarray(age, dtype=np.int64), 1)
        H = self.horizon
        s = self.table[np.minimum(age, H) - 1]
        grow = np.sqrt(np.maximum(age, H) / H)
        return s * grow[:, None]

    def to_dict(self) -> dict[str, Any]:
        return {"propagation": self.propagation, "table": self.table.tolist(), "records": list(self.records),
                "coverage_raw": list(self.coverage_raw), "runs": int(self.runs), "target": COVERAGE,
                "outputs": list(self.outputs)}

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
        return cls(str(prop), table, tuple(records), tuple(float(c) for c in cov), runs, tuple(outputs))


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


def nlpd(err: np.ndarray, var: np.ndarray) -> float:
    """Mean Gaussian negative log predictive density of errors ``err`` under variances ``var``."""
    var = np.maximum(var, 1e-300)
    return float(np.mean(0.5 * (np.log(2.0 * math.pi * var) + err ** 2 / var)))
