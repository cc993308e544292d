"""Path-following benchmark: the LOS/ALOS baseline on 3-D lawnmower paths on ``Remus100-v0``; prints one JSON object.

Run: ``python benchmarks/bench_path_following.py [--quick] [--out DIR]``. Progress goes to
stderr; stdout holds only the JSON.

Paths (:func:`remus_env.paths.lawnmower_path`): 4 parallel legs of 150 m, 40 m apart, at 15, 20,
25 and 30 m depth (the depth changes by 5 m along each 40 m cross leg, a 7 deg slope), 720 m
of track:

- ``lawnmower``: sharp corners (straight segments only) -- the target's path;
- ``lawnmower_smooth``: the same with 20 m fillets at every corner (668 m of track);
- ``lawnmower_current``: ``lawnmower`` in a 0.2 m/s current towards the east (NED (0, 0.2, 0)):
  across the parallel legs, along the cross legs.

Controllers (:class:`remus_control.path_autopilot.PathAutopilot`, the
:class:`~remus_control.autopilot.PIDAutopilot` under the guidance of
:class:`~remus_control.guidance.LOSGuidance` with its defaults): ``alos`` (adaptive crab and
angle-of-attack estimates; the baseline) and ``los`` (plain LOS). Speed set-point 1.5 m/s.
Each run (:func:`~remus_control.path_autopilot.run_path_episode`) starts on the first
waypoint in steady cruise along the first leg and ends on ``"path complete"`` (or any other
termination of the task, which is then reported), at dt = 0.1 s (``--quick``: 0.5 s and only
``lawnmower``).

Reported per path and controller (``runs.PATH.CTRL``): :meth:`PathEpisode.summary` (mean, RMS
and max |cross-track| and |vertical-track| errors over every step, mean surge and speed over
ground, track length, time, return, termination) and ``wall_seconds``.

Bar (``bar``): ``alos`` on ``lawnmower``, mean |cross-track error| <= 1 m and mean
|vertical-track error| <= 0.5 m, mean surge within 0.05 m/s of 1.5 m/s, path completed.

Speed (``speed``): steps/s of one ``gym.make("Remus100-v0", task=...)`` env (default wrappers,
dt 0.1 s, cruise action, reset when an episode ends; median of 3 repeats) for ``free`` and
``path_following``, and vehicle-steps/s of the native vector env with 1024 vehicles on both.

Outputs (``--out``, default ``bench-out/path_following``): ``path_following.json`` (the JSON
printed) and ``path_following.png``: per path the 3-D track of both controllers with the path,
and their cross-track and vertical-track errors over time.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import remus_env  # noqa: F401  (registers Remus100-v0)
from remus_control.guidance import LOSGuidance
from remus_control.path_autopilot import PathAutopilot, PathEpisode, run_path_episode
from remus_env.files import dumps, write_json
from remus_env.paths import Path3D, lawnmower_path
from remus_env.timing import single_env_rates, vector_env_steps_per_second

SPEED = 1.5
CROSS_BAR_M = 1.0
VERTICAL_BAR_M = 0.5
SPEED_TOLERANCE = 0.05


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def paths(quick: bool) -> dict[str, tuple[Path3D, Any]]:
    """{name: (path, current)} of the benchmark."""
    base = {"legs": 4, "leg_length": 150.0, "spacing": 40.0, "depth": 15.0, "depth_step": 5.0}
    out: dict[str, tuple[Path3D, Any]] = {"lawnmower": (lawnmower_path(**base), None)}
    if not quick:
        out["lawnmower_smooth"] = (lawnmower_path(**base, radius=20.0), None)
        out["lawnmower_current"] = (lawnmower_path(**base), [0.0, 0.2, 0.0])
    return out


def figure(path: Path, runs: dict[str, dict[str, PathEpisode]]) -> None:
    """Per path: the 3-D track of every controller with the path, and the errors over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from remus_env.files import save_figure

    rows = len(runs)
    fig = plt.figure(figsize=(14, 4.2 * rows))
    for r, (pname, eps) in enumerate(runs.items()):
        ax3 = fig.add_subplot(rows, 3, 3 * r + 1, projection="3d")
        first = next(iter(eps.values()))
        pts = first.path.sample(1.0)
        ax3.plot(pts[:, 1], pts[:, 0], pts[:, 2], "k--", lw=1.0, label="path")
        for i, (cname, ep) in enumerate(eps.items()):
            s = ep.states
            ax3.plot(s[:, 7], s[:, 6], s[:, 8], color=f"C{i}", lw=1.0, label=cname)
        ax3.invert_zaxis()
        ax3.set_xlabel("east y [m]", fontsize=8)
        ax3.set_ylabel("north x [m]", fontsize=8)
        ax3.set_zlabel("depth z [m]", fontsize=8)
        ax3.set_title(pname, fontsize=9)
        ax3.legend(fontsize=7)
        for j, (key, label) in enumerate((("cross_track", "cross-track error y_e [m]"),
                                          ("vertical_track", "vertical-track error z_e [m]"))):
            ax = fig.add_subplot(rows, 3, 3 * r + 2 + j)
            for i, (cname, ep) in enumerate(eps.items()):
                err = getattr(ep, key)
                ax.plot(ep.t, err, color=f"C{i}", lw=0.9, label=f"{cname} (mean |.| {np.mean(np.abs(err)):.2f} m)")
            ax.axhline(0.0, color="k", lw=0.5)
            ax.set_xlabel("time [s]", fontsize=8)
            ax.set_ylabel(label, fontsize=8)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle(f"path following on Remus100-v0 at {SPEED} m/s: ALOS / LOS over the PID autopilot", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="dt 0.5 s, the target's path only, shorter speed runs")
    ap.add_argument("--out", default="bench-out/path_following", help="output folder (default bench-out/path_following)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    dt = 0.5 if args.quick else 0.1
    doc: dict[str, Any] = {"benchmark": "path_following", "quick": bool(args.quick), "dt": dt, "speed_setpoint": SPEED,
                           "paths": {}, "runs": {}}
    recorded: dict[str, dict[str, PathEpisode]] = {}
    for pname, (path, current) in paths(args.quick).items():
        doc["paths"][pname] = {**path.to_dict(), "length_m": path.total_length, "current": current}
        recorded[pname], doc["runs"][pname] = {}, {}
        for cname, adaptive in (("alos", True), ("los", False)):
            ctl = PathAutopilot(path, dt, speed=SPEED, guidance=LOSGuidance(path, dt, adaptive=adaptive))
            t0 = time.perf_counter()
            ep = run_path_episode(ctl, path, dt, env_kwargs={"current": current} if current else None)
            summary = {**ep.summary(), "wall_seconds": time.perf_counter() - t0, "guidance": ctl.guidance.to_dict()}
            recorded[pname][cname], doc["runs"][pname][cname] = ep, summary
            log(f"{cname} on {pname}: mean |y_e| {summary['mean_cross_track_m']:.3f} m (max "
                f"{summary['max_cross_track_m']:.2f}), mean |z_e| {summary['mean_vertical_track_m']:.3f} m (max "
                f"{summary['max_vertical_track_m']:.2f}), {summary['termination'] or 'stopped'} after "
                f"{summary['seconds']:.0f} s ({summary['wall_seconds']:.1f} s)")
    s = doc["runs"]["lawnmower"]["alos"]
    doc["bar"] = {"run": "runs.lawnmower.alos", "mean_cross_track_m": s["mean_cross_track_m"],
                  "cross_track_limit_m": CROSS_BAR_M, "mean_vertical_track_m": s["mean_vertical_track_m"],
                  "vertical_track_limit_m": VERTICAL_BAR_M, "mean_surge": s["mean_surge"],
                  "speed_tolerance": SPEED_TOLERANCE, "termination": s["termination"],
                  "passed": bool(s["mean_cross_track_m"] <= CROSS_BAR_M and s["mean_vertical_track_m"] <= VERTICAL_BAR_M
                                 and abs(s["mean_surge"] - SPEED) <= SPEED_TOLERANCE
                                 and s["termination"] == "path complete")}
    steps = 2000 if args.quick else 20000
    log("speed ...")
    doc["speed"] = {
        "single_env_steps_per_second": {task: statistics.median(single_env_rates(steps, 3, task)[1])
                                        for task in ("free", "path_following")},
        "vector_env_1024_vehicle_steps_per_second": {
            task: vector_env_steps_per_second(1024, 0.5 if args.quick else 3.0, 1, task)["vehicle_steps_per_second_median"]
            for task in ("free", "path_following")},
    }
    fig_path = out / "path_following.png"
    figure(fig_path, recorded)
    doc["files"] = {"json": str(out / "path_following.json"), "figure": str(fig_path)}
    doc["wall_seconds"] = time.perf_counter() - t_start
    write_json(out / "path_following.json", doc)
    sys.stdout.write(dumps(doc))
    sys.stdout.flush()
    log(f"done in {doc['wall_seconds']:.0f} s: bar passed {doc['bar']['passed']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
