"""Figures of learned models: free-run and one-step predictions with +/-2 sigma bands."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from remus_env.files import save_figure

from .narx import VELOCITY_NAMES, VELOCITY_UNITS
from .simulate import FreeRun


def _figure(rows: int = 6, cols: int = 1, size=(11, 12.0)):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(rows, cols, sharex=True, squeeze=False)[:, 0]


def plot_bands(t: np.ndarray, truth: np.ndarray, mean: np.ndarray, var: "np.ndarray | None",
               path: "str | os.PathLike[str]", title: str, marks: Sequence[tuple[float, str]] = (),
               labels: Sequence[str] = ("model",), names: Sequence[str] = VELOCITY_NAMES,
               units: Sequence[str] = VELOCITY_UNITS) -> Path:
    """One panel per output (physical units; REMUS: the six velocities u..r): data (thin),
    mean, +/-2 sigma band; RMSE in titles.

    ``mean``/``var`` may carry a leading model axis (k, n, D) to overlay several models.

    :param names: the outputs' names (the panels' labels; the model's ``scaler.outputs``)
    :param units: their units
    """
    means = mean[None] if mean.ndim == 2 else mean
    vars_ = None if var is None else (var[None] if var.ndim == 2 else var)
    D = truth.shape[1]
    if len(names) != D or len(units) != D:
        raise ValueError(f"plot_bands: {D} outputs but {len(names)} names and {len(units)} units")
    fig, axes = _figure(D, 1, (11, 2.0 * max(D, 2)))
    for i, ax in enumerate(axes):
        ax.plot(t, truth[:, i], color="k", lw=0.8, label="simulator")
        titles = []
        for m in range(means.shape[0]):
            mu = means[m][:, i]
            line, = ax.plot(t, mu, lw=1.0, label=labels[m] if m < len(labels) else f"model {m}")
            if vars_ is not None and vars_[m] is not None and np.any(vars_[m][:, i] > 0):
                s = 2.0 * np.sqrt(np.maximum(vars_[m][:, i], 0.0))
                ax.fill_between(t, mu - s, mu + s, color=line.get_color(), alpha=0.3, lw=0,
                                label="±2σ (95.4 %)" if m == 0 else None)
            ok = np.isfinite(mu)
            rmse = np.sqrt(np.mean((mu[ok] - truth[ok, i]) ** 2)) if ok.any() else np.nan
            titles.append(f"{labels[m] if m < len(labels) else m} RMSE {rmse:.3g}")
        for x, _label in marks:
            ax.axvline(x, color="grey", ls="--", lw=0.8)
        ax.set_ylabel(f"{names[i]} [{units[i]}]", fontsize=8)
        ax.set_title(", ".join(titles), fontsize=8, loc="left")
        ax.tick_params(labelsize=7)
    axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1].set_xlabel("t [s]" + ("   (dashed: " + ", ".join(lbl for _, lbl in marks) + ")" if marks else ""))
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_freerun(run: FreeRun, path: "str | os.PathLike[str]", title: str, train_fraction: float = 0.5) -> Path:
    """Free-run simulation against the record, +/-2 sigma of the chosen propagation."""
    t = run.t
    marks = [(t[run.start], "init window"), (t[int(round(train_fraction * len(t)))], "end of training half")]
    return plot_bands(t, run.truth_phys, run.mean_phys, run.var_phys if run.has_variance else None, path,
                      title, marks, labels=(f"free run ({run.propagation})",), names=run.scaler.outputs,
                      units=run.scaler.output_units)


def plot_one_step(model: Any, dataset, path: "str | os.PathLike[str]", title: str, train_fraction: float = 0.5) -> Path:
    """One-step-ahead predictions with the true lagged outputs (the paper's training and
    validation figures), +/-2 sigma including noise."""
    from .narx import regressors

    X, _ = regressors(dataset, model.narx, model.scaler)
    L = model.narx.max_lag
    pred = model.predict(X, full_cov=False)
    mean = pred["mean"].cpu().numpy()
    if model.narx.target == "delta":
        mean = mean + model.scaler.scale_outputs(dataset.outputs[L - 1:-1])
    mean = model.scaler.unscale_outputs(mean)
    var = model.scaler.unscale_variance(pred["var_y"].cpu().numpy())
    t = dataset.t[L:]
    return plot_bands(t, dataset.outputs[L:], mean, var, path, title,
                      [(dataset.t[int(round(train_fraction * len(dataset)))], "end of training half")],
                      labels=("one-step",), names=model.scaler.outputs, units=model.scaler.output_units)
