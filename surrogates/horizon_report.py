"""What the held-out horizon benchmarks report: scores of H-step predictions, how far a test
record lies from the training records, the planner's rollout time, the figure of predicted
against true tracks with ±2 sigma, and the JSON they write.

One implementation for ``benchmarks/bench_horizon.py`` (open loop) and
``benchmarks/bench_closed_loop.py`` (the rate damping closed around the model); the predictions
themselves are :func:`surrogates.horizon.predict_ahead` and
:func:`surrogates.horizon.predict_closed_loop`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from remus_env.files import atomic_write
from remus_env.timing import median_time

__all__ = ["VARIANTS", "figure", "outside_training", "pooled", "rollout_seconds", "scores", "track_of", "tracks_for",
           "variant_scores", "variant_variances", "write_result"]


def outside_training(train: list, test: Any) -> dict[str, float]:
    """How far a test record lies from the training records: share of its samples with any of
    u v w p q r phi theta outside the training range, and the median / 90th percentile distance
    to the nearest training sample in per-channel standard deviations."""
    from remus_env.state import PHI, THETA

    cols = [0, 1, 2, 3, 4, 5, PHI, THETA]
    T = np.concatenate([d.states[:, cols] for d in train])
    X = test.states[:, cols]
    lo, hi, sd = T.min(0), T.max(0), T.std(0) + 1e-12
    out = ((X < lo) | (X > hi)).any(axis=1).mean()
    Ts = torch.from_numpy(T / sd)
    Xs = torch.from_numpy(X / sd)
    dist = torch.cdist(Xs, Ts).min(dim=1).values.numpy()
    return {"share_outside_range": float(out), "nn_distance_median": float(np.median(dist)),
            "nn_distance_p90": float(np.quantile(dist, 0.9))}


def scores(vel: np.ndarray, vel_true: np.ndarray, pose: np.ndarray, pose_true: np.ndarray,
           var: "np.ndarray | None", var_raw: "np.ndarray | None") -> dict[str, Any]:
    """The benchmark's numbers for runs (B, H, .): velocities scaled, poses physical."""
    from remus_env.tasks import wrap_angle

    from .calibration import coverage, nlpd, scale_interval

    err = vel - vel_true
    dz = np.abs(pose[:, -1, 2] - pose_true[:, -1, 2])
    dpsi = np.degrees(np.abs(wrap_angle(pose[:, -1, 5] - pose_true[:, -1, 5])))
    out: dict[str, Any] = {
        "runs": int(len(vel)),
        "velocity_rmse": float(np.sqrt(np.mean(err ** 2))),
        "velocity_rmse_per_output": np.sqrt(np.mean(err ** 2, axis=(0, 1))).tolist(),
        "depth_error_median": float(np.median(dz)), "depth_error_p90": float(np.quantile(dz, 0.9)),
        "heading_error_median_deg": float(np.median(dpsi)), "heading_error_p90_deg": float(np.quantile(dpsi, 0.9)),
    }
    for tag, v in (("raw", var_raw), ("calibrated", var)):
        if v is None:
            continue
        v = np.maximum(v, 1e-30)
        out[f"coverage_{tag}"] = coverage(err, np.sqrt(v)).tolist()
        out[f"nlpd_{tag}"] = nlpd(err, v)
        out[f"std_growth_{tag}"] = float(np.sqrt(v[:, -1]).mean() / np.sqrt(v[:, 0]).mean())
        # the multipliers of this band that would put these runs at 90-98 % (an oracle's room)
        out[f"scale_90_98_{tag}"] = scale_interval(err, np.sqrt(v)).tolist()
    return out


#: the calibration variants scored beside the stored one: (run key, score tag, what is replaced)
VARIANTS: tuple[tuple[str, str, dict[str, Any]], ...] = (("var_regimes", "calibrated_regimes", {"key": "regimes"}),
            ("var_spread", "calibrated_spread", {"key": "spread"}),
            ("var_pooled", "calibrated_pooled", {"regimes": None, "spread": None}),
            ("var_open", "calibrated_open_loop", {}))


def variant_scores(sc: dict[str, Any], r: dict[str, np.ndarray]) -> dict[str, Any]:
    """``sc`` plus the coverage, NLPD and 90-98 % multiplier interval of the calibration variants
    (:data:`VARIANTS`) that the runs ``r`` carry."""
    from .calibration import coverage, nlpd, scale_interval

    for key, tag, _ in VARIANTS:
        if r.get(key) is not None:
            v = np.maximum(r[key], 1e-30)
            err = r["vel"] - r["vel_true"]
            sc[f"coverage_{tag}"] = coverage(err, np.sqrt(v)).tolist()
            sc[f"nlpd_{tag}"] = nlpd(err, v)
            sc[f"scale_90_98_{tag}"] = scale_interval(err, np.sqrt(v)).tolist()
    return sc


def variant_variances(model: Any, predict: Any, propagation: str, *args: Any, **kwargs: Any) -> dict[str, np.ndarray]:
    """The variances ``predict(model, *args, **kwargs)`` reports under the model's ``propagation``
    calibration keyed by the turn-rate regimes (``var_regimes``), by the raw spread
    (``var_spread``) and with neither (``var_pooled``: one factor per step and output), where it
    has them."""
    import dataclasses

    from .registry import kind_of

    cal = model.calibration.get(propagation) if kind_of(model).has_variance else None
    out: dict[str, np.ndarray] = {}
    if cal is None:
        return out
    try:
        has = {"var_regimes": cal.regimes, "var_spread": cal.spread, "var_pooled": cal.regimes or cal.spread}
        for key, _, change in VARIANTS[:3]:
            if has[key] is not None:
                model.calibration[propagation] = dataclasses.replace(cal, **change)
                out[key] = np.asarray(predict(model, *args, **kwargs).var)
    finally:
        model.calibration[propagation] = cal
    return out


def pooled(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if parts[0][k] is not None}


def rollout_seconds(model: Any, start: np.ndarray, horizon: int) -> float:
    from .rollout import prepare_model, rollout

    prepared = prepare_model(model)
    actions = np.random.default_rng(0).uniform(-1, 1, (256, horizon, 3))
    return median_time(lambda: rollout(prepared, start, actions, variance=True), repeats=3)


def figure(path: Path, tracks: dict[str, Any], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(tracks)
    fig, axes = plt.subplots(len(names), 3, figsize=(13, 2.6 * len(names)), squeeze=False)
    for i, name in enumerate(names):
        tr = tracks[name]
        t = tr["t"]
        for j, (key, label, scale) in enumerate((("depth", "depth z [m]", 1.0), ("heading", "heading psi [deg]", 1.0),
                                                 ("r", "yaw rate r [deg/s]", 1.0))):
            ax = axes[i, j]
            ax.plot(t, tr[key + "_true"] * scale, color="k", lw=1.2, label="truth")
            for s, (tt, m, sd) in enumerate(tr[key + "_runs"]):
                ax.plot(tt, m * scale, color="C0", lw=1.0, label="24-step prediction" if s == 0 else None)
                if sd is not None:
                    ax.fill_between(tt, (m - 2 * sd) * scale, (m + 2 * sd) * scale, color="C0", alpha=0.25,
                                    label="±2σ" if s == 0 else None)
            ax.set_ylabel(label, fontsize=8)
            if i == 0:
                ax.set_title(["depth", "heading", "yaw rate"][j], fontsize=9)
            if j == 0:
                ax.text(0.01, 0.9, name, transform=ax.transAxes, fontsize=8)
            if i == 0 and j == 2:
                ax.legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def tracks_for(model: Any, tests: list, horizon: int, every: int = 24, propagation: str = "naive") -> dict[str, Any]:
    """Predicted and true depth, heading and yaw rate of runs started every ``every`` samples."""
    from .horizon import predict_ahead

    return {ds.name: track_of(ds, predict_ahead(model, ds, horizon, propagation), model.scaler, every)
            for ds in tests}


def track_of(ds: Any, hp: Any, scaler: Any, every: int = 1) -> dict[str, Any]:
    """The figure's tracks of one record: its truth and every ``every``-th run of the predictions
    ``hp`` (:class:`surrogates.horizon.HorizonPrediction`), the yaw rate with its ±2σ."""
    horizon = hp.mean.shape[1]
    runs: dict[str, list] = {"depth": [], "heading": [], "r": []}
    for b in range(0, len(hp.starts), every):
        tt = (hp.starts[b] + np.arange(horizon)) * ds.sample_time
        runs["depth"].append((tt, hp.pose[b, :, 2], None))
        runs["heading"].append((tt, np.degrees(hp.pose[b, :, 5]), None))
        r = scaler.unscale_outputs(hp.mean[b])[:, 5]
        sd = np.sqrt(scaler.unscale_variance(hp.var[b]))[:, 5] if hp.has_variance else None
        runs["r"].append((tt, np.degrees(r), None if sd is None else np.degrees(sd)))
    return {"t": ds.t, "depth_true": ds.states[:, 8], "heading_true": np.degrees(ds.states[:, 11]),
            "r_true": np.degrees(ds.states[:, 5]), "depth_runs": runs["depth"],
            "heading_runs": runs["heading"], "r_runs": runs["r"]}


def write_result(out: "Path | None", name: str, result: dict[str, Any], best: "tuple | None",
                 title: "str | None") -> None:
    """``out/NAME.png`` of the best model's tracks (``best``: (kind, score, tracks)) and
    ``out/NAME.json`` (atomically; nothing without ``out``); the JSON on stdout."""
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        if best is not None:
            figure(out / f"{name}.png", best[2], title or best[0])
            result["figure"] = str(out / f"{name}.png")
        text = json.dumps(result, indent=1).encode()
        atomic_write(out / f"{name}.json", lambda f: f.write(text))
    print(json.dumps(result, indent=1))
