"""Path following by MPC under the ALOS references, beside ALOS over the PID; prints one JSON object.

Run: ``python benchmarks/bench_path_mpc.py --model DIR [--fin-step-deg 0] [--current 0.2]``.

The path is ``bench_path_following.py``'s ``lawnmower`` (4 legs of 150 m, 40 m apart, 15-30 m
deep, sharp corners) in a ``--current`` m/s current towards the east (across the parallel legs),
at dt = 0.5 s. Controllers (:class:`remus_control.path_autopilot.PathAutopilot`, the guidance
:class:`~remus_control.guidance.LOSGuidance` with its adaptive crab estimate):

- ``alos``: the references flown by the PID autopilot (with the path's rate feed-forward);
- ``mpc-true``: the references flown by :func:`remus_control.mpc.make_mpc` on the true model
  (given the current), 64 candidates x 16 steps x 2 iterations, 0.25 s budget, rate weight 3;
- ``mpc-model``: the same on the surrogate saved in ``--model`` (no variance penalty).

Reported per controller: :meth:`PathEpisode.summary` (mean / max |cross-track| and
|vertical-track| errors, termination) and ``wall_seconds``.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import numpy as np

from remus_env.files import dumps

DT = 0.5


def controllers(path: Any, model: str, current: np.ndarray, fin_step: "float | None") -> dict[str, Any]:
    """The three controllers of the module docstring, by name."""
    from remus_control.backends import SurrogateModel, TrueModel
    from remus_control.guidance import LOSGuidance
    from remus_control.mpc import make_mpc
    from remus_control.objective import TrackingObjective
    from remus_control.path_autopilot import PathAutopilot

    out: dict[str, Any] = {"alos": PathAutopilot(path, DT)}
    for name, backend in (("mpc-true", TrueModel(DT, current=current)), ("mpc-model", SurrogateModel(model))):
        mpc = make_mpc(backend, horizon=16, candidates=64, iterations=2, time_budget=0.25,
                       objective=TrackingObjective(rate_weight=3.0), fin_step_deg=fin_step)
        out[name] = PathAutopilot(path, DT, guidance=LOSGuidance(path, DT), pilot=mpc, rate_feedforward=False)
    return out


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="a saved surrogate's folder (trained at 0.5 s)")
    ap.add_argument("--current", type=float, default=0.2, help="eastward current [m/s] (default 0.2)")
    ap.add_argument("--fin-step-deg", type=float, default=0.0, help="the MPC's fin limit [deg/step] (0: none)")
    args = ap.parse_args(argv)
    from remus_control.path_autopilot import run_path_episode
    from remus_env.paths import lawnmower_path

    path = lawnmower_path(legs=4, leg_length=150.0, spacing=40.0, depth=15.0, depth_step=5.0)
    current = np.array([0.0, args.current, 0.0])
    try:
        ctrls = controllers(path, args.model, current, args.fin_step_deg or None)
    except (OSError, ValueError) as e:
        raise SystemExit(f"bench_path_mpc: {e}") from None
    runs = {}
    for name, ctrl in ctrls.items():
        t0 = time.perf_counter()
        ep = run_path_episode(ctrl, path, DT, env_kwargs={"current": current})
        runs[name] = {**ep.summary(), "wall_seconds": time.perf_counter() - t0}
        print(f"[bench_path_mpc] {name}: mean |cross-track| {runs[name]['mean_cross_track_m']:.2f} m, "
              f"{runs[name]['termination'] or 'no termination'}", file=sys.stderr, flush=True)
    print(dumps({"benchmark": "path_mpc", "config": vars(args), "runs": runs}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
