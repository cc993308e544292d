"""Figures of identification datasets (matplotlib, Agg backend, PNG written atomically)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .dataset import Dataset
from .files import save_figure

VELOCITY_LABELS = ("u [m/s]", "v [m/s]", "w [m/s]", "p [rad/s]", "q [rad/s]", "r [rad/s]")
COMMAND_LABELS = ("propeller [rpm]", "rudder [deg]", "stern plane [deg]")


def plot_dataset(ds: Dataset, path: "str | os.PathLike[str]", split: float = 0.5) -> Path:
    """Commands and the six body velocities over time, the training/validation split marked.

    :param ds: the dataset
    :param path: PNG to write
    :param split: fraction of the record marked as the end of the training half
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 10))
    FigureCanvasAgg(fig)
    axes = fig.subplots(9, 1, sharex=True)
    cmd = ds.commands.copy()
    cmd[:, 1:] = np.degrees(cmd[:, 1:])
    t_split = ds.t[0] + split * (ds.t[-1] - ds.t[0]) if len(ds) else 0.0
    for i, ax in enumerate(axes):
        if i < 3:
            ax.plot(ds.t, cmd[:, i], lw=0.8, color="C1")
            ax.set_ylabel(COMMAND_LABELS[i], fontsize=7)
        else:
            ax.plot(ds.t, ds.states[:, i - 3], lw=0.8, color="C0")
            ax.set_ylabel(VELOCITY_LABELS[i - 3], fontsize=7)
        ax.axvline(t_split, color="k", ls="--", lw=0.8)
        ax.tick_params(labelsize=7)
    axes[0].set_title(f"{ds.name}: {ds.meta.get('title', '')} ({ds.meta.get('mode', '')} loop, "
                      f"{ds.sample_time:g} s samples; dashed: end of training half)", fontsize=9)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return save_figure(fig, path)
