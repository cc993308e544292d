"""The ``rgb_array`` picture of an episode: track from above, depth over time, attitude."""

from __future__ import annotations

from typing import Sequence

import numpy as np


def render_frame(history: np.ndarray, setpoint_names: Sequence[str] = (),
                 size: tuple[float, float] = (9.0, 3.2), dpi: int = 80) -> np.ndarray:
    """Draw an episode so far as an (H, W, 3) uint8 image (matplotlib Agg, no screen needed).

    :param history: (T, 7 + k) rows ``[t, x, y, z, phi, theta, psi, setpoints...]``
    :param setpoint_names: names of the trailing set-point columns (``depth_setpoint`` and
        ``heading_setpoint`` are drawn as dashed lines)
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    h = np.atleast_2d(history)
    t, x, y, z = h[:, 0], h[:, 1], h[:, 2], h[:, 3]
    att = np.degrees(h[:, 4:7])
    sp = dict(zip(setpoint_names, h[:, 7:].T))

    fig = Figure(figsize=size, dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax1, ax2, ax3 = fig.subplots(1, 3)
    ax1.plot(y, x, lw=1.5)
    ax1.plot(y[-1:], x[-1:], "o", color="C3")
    ax1.set_xlabel("east y [m]")
    ax1.set_ylabel("north x [m]")
    ax1.set_title("track (from above)")
    ax1.set_aspect("equal", adjustable="datalim")
    ax2.plot(t, z, lw=1.5, label="z")
    if "depth_setpoint" in sp:
        ax2.plot(t, sp["depth_setpoint"], "--", color="k", lw=1, label="set-point")
        ax2.legend(loc="best", fontsize=7)
    ax2.invert_yaxis()
    ax2.set_xlabel("t [s]")
    ax2.set_ylabel("depth z [m]")
    ax2.set_title("depth")
    for i, name in enumerate(("roll", "pitch", "yaw")):
        ax3.plot(t, att[:, i], lw=1.2, label=name)
    if "heading_setpoint" in sp:
        ax3.plot(t, np.degrees(sp["heading_setpoint"]), "--", color="C2", lw=1, label="yaw set-point")
    ax3.set_xlabel("t [s]")
    ax3.set_ylabel("[deg]")
    ax3.set_title("attitude")
    ax3.legend(loc="best", fontsize=7)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
