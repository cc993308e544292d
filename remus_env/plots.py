"""Figures of datasets, manoeuvres and tracks (matplotlib, Agg backend, PNG written atomically).

- :func:`plot_dataset`: the commands and the six body velocities of a record;
- :func:`plot_manoeuvre`: a standard manoeuvre (:mod:`remus_env.manoeuvres`) with its measures:
  zigzag (heading change and rudder over time, track from above), turning circle (track from
  above with advance, transfer and tactical diameter marked; yaw rate and speed over time), spiral
  (steady yaw rate against rudder angle, both legs: the hysteresis loop; yaw rate and rudder over
  time);
- :func:`plot_track_3d`: one or several 3-D tracks, optionally with the path they follow, **depth
  downwards** (the z axis is NED depth, inverted so that down is down), axes north x / east y
  drawn as east to the right and north into the picture; the depth axis is stretched to at least
  a quarter of the horizontal extent so that a flat track still shows its depth changes.

Every figure is drawn on a new :class:`matplotlib.figure.Figure` with the Agg canvas (no screen,
no pyplot state) and returned; a PNG is written (atomically, :func:`remus_env.files.save_figure`)
where a path is given.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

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


def _figure(size: tuple[float, float]) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    FigureCanvasAgg(fig)
    return fig


def plot_manoeuvre(ds: Dataset, path: "str | os.PathLike[str] | None" = None,
                   metrics: "dict[str, Any] | None" = None) -> Any:
    """A standard manoeuvre and its measures (see the module docstring); returns the figure.

    :param ds: a zigzag, turning-circle or spiral record of :func:`remus_env.manoeuvres.run_manoeuvres`
    :param path: PNG to write, or None
    :param metrics: its measures (default: :func:`remus_env.manoeuvres.manoeuvre_metrics`)
    :raises ValueError: ``ds`` is not such a manoeuvre
    """
    from .manoeuvres import manoeuvre_metrics

    m = metrics if metrics is not None else manoeuvre_metrics(ds)
    if m is None:
        raise ValueError(f"dataset {ds.name!r} is not a zigzag, turning-circle or spiral manoeuvre")
    fig = _figure((11.0, 4.2))
    ax1, ax2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": (1.6, 1.0)})
    t, s = ds.t, ds.states
    rudder = np.degrees(ds.commands[:, 1])
    if "first_overshoot_deg" in m:
        first = float(np.sign(ds.commands[0, 1])) or 1.0
        change = -first * np.degrees(s[:, 11] - s[0, 11])
        ax1.plot(t, change, lw=1.3, label="heading change [deg]")
        ax1.plot(t, first * rudder, lw=1.1, label="rudder [deg]")
        for h in (m["heading_deg"], -m["heading_deg"]):
            ax1.axhline(h, color="k", ls=":", lw=0.8)
        ax1.set_xlabel("t [s]")
        ax1.set_title(f"{ds.name}: overshoots {_num(m['first_overshoot_deg'])} / {_num(m['second_overshoot_deg'])} "
                      f"deg, period {_num(m['period_s'])} s", fontsize=9)
        ax1.legend(loc="upper right", fontsize=7)
        _track(ax2, s)
    elif "tactical_diameter_m" in m:
        _track(ax2, s)
        k0 = int(np.searchsorted(t, float(ds.meta["spec"]["turn_start"]) - 1e-9))
        ax2.plot(s[k0, 7], s[k0, 6], "k^", ms=6, label="rudder execute")
        ax2.legend(loc="best", fontsize=7)
        ax2.set_title(f"advance {_num(m['advance_m'])} m, transfer {_num(m['transfer_m'])} m,\ntactical diameter "
                      f"{_num(m['tactical_diameter_m'])} m, steady diameter {_num(m['steady_diameter_m'])} m",
                      fontsize=8)
        ax1.plot(t, np.degrees(s[:, 5]), lw=1.2, label="yaw rate r [deg/s]")
        ax1.plot(t, rudder, lw=1.1, label="rudder [deg]")
        ax1b = ax1.twinx()
        ax1b.plot(t, s[:, 0], lw=1.1, color="C2", label="surge u [m/s]")
        ax1b.set_ylabel("u [m/s]", fontsize=8)
        ax1.set_xlabel("t [s]")
        ax1.set_title(f"{ds.name}: steady {_num(m['steady_turn_rate_deg_s'])} deg/s at "
                      f"{_num(m['steady_speed'], '.2f')} m/s", fontsize=9)
        ax1.legend(loc="upper right", fontsize=7)
        ax1b.legend(loc="lower right", fontsize=7)
    else:
        for leg, marker in (("down", "o-"), ("up", "s--")):
            pts = [p for p in m["points"] if p["leg"] == leg]
            if pts:
                ax2.plot([p["rudder_applied_deg"] for p in pts], [p["r_deg_s"] for p in pts], marker, ms=4, lw=1,
                         label=f"{leg} leg")
        ax2.axhline(0.0, color="k", lw=0.6)
        ax2.axvline(0.0, color="k", lw=0.6)
        ax2.set_xlabel("rudder [deg] (+: nose to port)")
        ax2.set_ylabel("steady yaw rate r [deg/s]")
        loop = m["loop_rudder_deg"]
        ax2.set_title("spiral: " + (f"hysteresis loop over {min(loop):g}..{max(loop):g} deg" if loop
                                    else "no hysteresis loop"), fontsize=9)
        ax2.legend(loc="best", fontsize=7)
        ax1.plot(t, np.degrees(s[:, 5]), lw=1.0, label="yaw rate r [deg/s]")
        ax1.plot(t, rudder, lw=1.0, label="rudder [deg]")
        ax1.set_xlabel("t [s]")
        ax1.set_title(f"{ds.name}: {m['hold_seconds']:g} s holds", fontsize=9)
        ax1.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig


def _num(v: Any, fmt: str = ".1f") -> str:
    return "n/a" if v is None else format(v, fmt)


def _track(ax: Any, s: np.ndarray) -> None:
    """The horizontal track (east to the right, north up) on ``ax``."""
    ax.plot(s[:, 7], s[:, 6], lw=1.2)
    ax.plot(s[:1, 7], s[:1, 6], "o", color="C2", ms=4)
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.set_aspect("equal", adjustable="datalim")


def _positions(track: Any, where: str) -> np.ndarray:
    """(N, 3) NED positions of a track: a (N, 12) state array, a (N, 3) position array or a Dataset."""
    states = track.states if isinstance(track, Dataset) else np.asarray(track, dtype=float)
    if states.ndim != 2 or states.shape[1] not in (3, 12) or len(states) < 1:
        raise ValueError(f"{where}: a track is a (N, 12) state array or a (N, 3) array of [x, y, z] positions, "
                         f"got shape {states.shape}")
    pos = states[:, 6:9] if states.shape[1] == 12 else states
    if not np.isfinite(pos).all():
        raise ValueError(f"{where}: the positions hold NaN or inf (row {int(np.argwhere(~np.isfinite(pos))[0, 0])})")
    return pos


def plot_track_3d(states: Any, path: Any = None, *, out: "str | os.PathLike[str] | None" = None,
                  labels: "Sequence[str] | None" = None, title: str = "") -> Any:
    """3-D track(s) with depth downwards, and the path followed if given; returns the figure.

    :param states: one track or a list of tracks, each a (N, 12) state array (positions in
        columns 6..8), a (N, 3) array of NED ``[x, y, z]`` positions or a Dataset
    :param path: the reference drawn dashed: a :class:`~remus_env.paths.Path3D`, its dict, or
        (K, 3) waypoints; None for none
    :param out: PNG to write, or None
    :param labels: one legend label per track
    :param title: the figure title
    :raises ValueError: a track or the path of the wrong shape, or non-finite positions
    """
    from .paths import Path3D

    single = isinstance(states, Dataset) or (isinstance(states, np.ndarray) and states.ndim == 2)
    tracks = [states] if single else list(states)
    if not tracks:
        raise ValueError("plot_track_3d: no track to plot")
    positions = [_positions(tr, f"plot_track_3d: track {i}") for i, tr in enumerate(tracks)]
    if labels is not None and len(labels) != len(positions):
        raise ValueError(f"plot_track_3d: {len(labels)} labels for {len(positions)} tracks")
    ref = None
    if path is not None:
        ref = (path if isinstance(path, Path3D) else Path3D.from_option(path, "plot_track_3d path")).sample(1.0)
    fig = _figure((7.5, 6.0))
    ax = fig.add_subplot(projection="3d")
    if ref is not None:
        ax.plot(ref[:, 1], ref[:, 0], ref[:, 2], "k--", lw=1.0, label="path")
    for i, pos in enumerate(positions):
        ax.plot(pos[:, 1], pos[:, 0], pos[:, 2], lw=1.4, label=labels[i] if labels else None)
        ax.scatter(pos[:1, 1], pos[:1, 0], pos[:1, 2], color=f"C{i}", s=12)
    allpos = np.concatenate(positions + ([ref] if ref is not None else []))
    span = np.ptp(allpos, axis=0)
    horizontal = max(span[0], span[1], 1.0)
    ax.set_box_aspect((max(span[1], 1e-3 * horizontal), max(span[0], 1e-3 * horizontal),
                       max(span[2], 0.25 * horizontal)))
    lo, hi = allpos[:, 2].min(), allpos[:, 2].max()
    pad = max(0.5, 0.05 * (hi - lo))
    ax.set_zlim(hi + pad, lo - pad)  # depth downwards: the deepest point at the bottom
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.set_zlabel("depth z [m]")
    if title:
        ax.set_title(title, fontsize=10)
    if labels or ref is not None:
        ax.legend(loc="upper left", fontsize=8)
    if out is not None:
        save_figure(fig, out)
    return fig
