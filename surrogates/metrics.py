"""Accuracy and calibration metrics of free-run simulations (``docs/paper-protocol.md``
section 4.1, ``docs/mogp-math.md`` section 10).

Per output i over the evaluated samples t = 1..N, with e = y - mu:

- ``rmse`` = sqrt(mean e^2); ``mae`` = mean |e|;
- ``sse`` = sum e^2 -- the seed paper's "PRESS" (no leave-one-out, no division by N);
- ``nlpd`` = mean [1/2 log(2 pi s^2) + e^2 / (2 s^2)], s^2 the predictive variance with noise;
- ``coverage_2sigma`` = fraction with |e| <= 2 s (nominal 95.45 %);
- ``fit_percent`` = 100 (1 - ||e|| / ||y - mean(y)||) (MATLAB ``compare``; NRMSE by the std).

A free run of a record with gaps counts only its ``evaluated`` rows (each segment's own
initialisation window left out).

Averages over the outputs (REMUS: the six velocities; any model's D outputs, named by its
scaler) are plain means of the per-output values (the paper's way).
Everything is computed in normalised units (the training scaler's [-1, 1]) and in physical
units. ``press_loo`` (true leave-one-out PRESS) is a property of a GP, not of a free run: see
:meth:`surrogates.mogp.MOGP.press_loo`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .simulate import FreeRun

METRICS = ("rmse", "mae", "sse", "nlpd", "coverage_2sigma", "fit_percent")


def _per_output(y: np.ndarray, mu: np.ndarray, var: "np.ndarray | None") -> dict[str, np.ndarray]:
    e = y - mu
    out = {
        "rmse": np.sqrt(np.mean(e ** 2, axis=0)),
        "mae": np.mean(np.abs(e), axis=0),
        "sse": np.sum(e ** 2, axis=0),
        "fit_percent": 100.0 * (1.0 - np.linalg.norm(e, axis=0) / np.maximum(np.linalg.norm(y - y.mean(0), axis=0), 1e-300)),
    }
    if var is not None:
        s2 = np.maximum(var, 1e-300)
        out["nlpd"] = np.mean(0.5 * np.log(2 * np.pi * s2) + e ** 2 / (2 * s2), axis=0)
        out["coverage_2sigma"] = np.mean(np.abs(e) <= 2.0 * np.sqrt(s2), axis=0)
    return out


def evaluate(run: FreeRun, split: str = "all", train_fraction: float = 0.5) -> dict[str, Any]:
    """Metrics of a free run, as docs/design.md lays them out.

    :param run: from :func:`surrogates.simulate.simulate`
    :param split: ``"all"`` (the whole record after the initialisation window, as the paper),
        ``"validation"`` (the second part) or ``"train"``
    :param train_fraction: where the validation part starts
    :returns: ``{"metrics": {...}, "per_output": {"u": {...}, ...}, "physical": {"metrics": ...,
        "per_output": ...}, "range": ..., "diverged": bool, "diverged_step": ...}``, ``per_output``
        keyed by the model's output names (REMUS: u..r)
    """
    n = len(run.t)
    k = int(round(train_fraction * n))
    lo, hi = {"all": (run.start, n), "validation": (max(k, run.start), n), "train": (run.start, k)}[split]
    stop = hi if run.diverged_step is None else min(hi, run.diverged_step)
    counted = max(0, stop - lo) if run.evaluated is None else int(run.evaluated[lo:max(lo, stop)].sum())
    result: dict[str, Any] = {"range": {"split": split, "start": lo, "stop": hi, "samples": hi - lo,
                                        "evaluated": counted},
                              "diverged": bool(run.diverged), "diverged_step": run.diverged_step,
                              "propagation": run.propagation}
    names = list(run.scaler.outputs)
    for units, (y, mu, var) in {"normalised": (run.truth, run.mean, run.var),
                                "physical": (run.truth_phys, run.mean_phys, run.var_phys)}.items():
        if run.diverged and stop < hi:  # errors past the divergence are unbounded
            keys = METRICS if run.has_variance else ("rmse", "mae", "sse", "fit_percent")
            per = {key: np.full(len(names), np.inf if key in ("rmse", "mae", "sse", "nlpd") else np.nan) for key in keys}
        else:
            rows = np.arange(lo, max(lo, stop))
            if run.evaluated is not None:  # a record with gaps: each segment's own window left out
                rows = rows[run.evaluated[rows]]
            per = _per_output(y[rows], mu[rows], var[rows] if run.has_variance else None)
        avg = {key: float(np.mean(v)) for key, v in per.items()}
        per_out = {name: {key: float(v[i]) for key, v in per.items()} for i, name in enumerate(names)}
        if units == "normalised":
            result["metrics"], result["per_output"] = avg, per_out
        else:
            result["physical"] = {"metrics": avg, "per_output": per_out}
    return result


def validation_nrmse(model: Any, record: Any, scale: np.ndarray, horizon: int = 8,
                     train_fraction: float = 0.5) -> dict[str, Any]:
    """The free run of ``model`` over ``record``: per-output validation RMSE (physical) divided
    by ``scale`` (e.g. each output's standard deviation, so that the outputs share one scale);
    and the same for ``horizon``-step-ahead predictions from every validation start.

    :param model: a trained model
    :param record: the whole record (its first ``train_fraction`` the training part)
    :param scale: per-output divisors (D,)
    :param horizon: steps of the second, steadier measure
    :param train_fraction: where the validation part starts
    """
    from .horizon import predict_ahead
    from .simulate import simulate

    m = evaluate(simulate(model, record, "naive"), "validation", train_fraction)
    rmse = np.array([m["physical"]["per_output"][name]["rmse"] for name in record.output_names])
    nrmse = rmse / scale
    n = len(record)
    starts = np.arange(int(n * train_fraction), n - horizon + 1)
    ahead = predict_ahead(model, record, horizon, starts=starts)
    err = model.scaler.unscale_outputs(ahead.mean) - model.scaler.unscale_outputs(ahead.truth)
    h_nrmse = np.sqrt(np.mean(err ** 2, axis=(0, 1))) / scale
    return {"nrmse_mean": float(np.mean(nrmse)), "nrmse": nrmse.tolist(), "rmse_physical": rmse.tolist(),
            "diverged": m["diverged"], "horizon_nrmse_mean": float(np.mean(h_nrmse)), "horizon_nrmse": h_nrmse.tolist()}
