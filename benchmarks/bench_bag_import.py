"""Import speed of a long ROS 2 bag: one hour of a REMUS log at 50 Hz through ``remus_io.import_log``.

    python benchmarks/bench_bag_import.py [--seconds 3600] [--rate 50] [--repeats 3] [--out DIR]
    python benchmarks/bench_bag_import.py --quick     # 10 min of log, one repeat (``remus bench --quick``)

The log: a closed-loop control episode of ``Remus100-v0`` (:func:`remus_env.control_data.collect_control`,
0.1 s samples, ``--seconds`` long, seed 0), brought to ``--rate`` by linear interpolation of
every state and command (the simulator's control period is 0.1 s; a 50 Hz log is what the
vehicle's navigation would write), then written as an MCAP bag by
:func:`remus_io.bag.write_bag`: one nav_msgs/msg/Odometry per sample on ``/odom`` (the 12 states)
and one std_msgs/msg/Float64MultiArray on ``/cmd`` (the 3 commands), 2 messages per sample. Timed
(median of ``--repeats`` after one untimed warm-up): :func:`remus_io.api.import_log` with the
mapping the export returns (15 channels: the quaternion's roll/pitch/yaw computed, the heading
unwrapped, the cleaning timeline run: sorted, de-duplicated, checked for gaps and outliers),
once onto the log's own grid and once resampled to 0.5 s (the anti-aliasing path,
``scipy.signal.resample_poly``). Writing the bag is timed once. Prints JSON (and writes
``OUT/bag_import.json``); the target is <= 30 s for one hour at 50 Hz (``meets_bar``:
the median within 30 s per hour of log).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from remus_env.files import dumps, write_json
from remus_env.timing import median_time


def long_log(seconds: float, rate: float) -> Any:
    """A REMUS dataset of ``seconds`` at ``rate`` Hz (module docstring)."""
    from remus_env.control_data import collect_control

    ds = collect_control(1, sample_time=0.1, record_seconds=seconds, seed=0)[0]
    t = np.arange(int(round(seconds * rate))) / rate
    states = np.column_stack([np.interp(t, ds.t, ds.states[:, j]) for j in range(ds.states.shape[1])])
    commands = np.column_stack([np.interp(t, ds.t, ds.commands[:, j]) for j in range(ds.commands.shape[1])])
    meta = {**ds.meta, "sample_time": 1.0 / rate, "name": f"log_{rate:g}hz"}
    return dataclasses.replace(ds, t=t, states=states, commands=commands, meta=meta, demanded=None, current=None)


def on_grid(mapping: dict[str, Any], sample_time: float) -> dict[str, Any]:
    """The export's mapping with another sample time (and a gap threshold that fits it)."""
    cleaning = {**mapping["cleaning"], "max_gap": max(mapping["cleaning"]["max_gap"], 5 * sample_time)}
    return {**mapping, "sample_time": sample_time, "cleaning": cleaning}


def main(argv: "list[str] | None" = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="600 s of log, one repeat")
    ap.add_argument("--seconds", type=float, default=None, help="log length [s] (default 3600; --quick 600)")
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--repeats", type=int, default=None, help="timed imports per grid (default 3; --quick 1)")
    ap.add_argument("--out", default=None, help="folder for bag_import.json (default: print only)")
    args = ap.parse_args(argv)
    args.seconds = args.seconds or (600.0 if args.quick else 3600.0)
    args.repeats = args.repeats or (1 if args.quick else 3)
    from remus_io.api import import_log
    from remus_io.bag import write_bag

    t0 = time.perf_counter()
    ds = long_log(args.seconds, args.rate)
    collect_s = time.perf_counter() - t0
    result: dict[str, Any] = {"benchmark": "bag_import", "quick": args.quick, "log_seconds": args.seconds,
                              "rate_hz": args.rate,
                              "samples": len(ds), "messages": 2 * len(ds), "channels": 15, "storage": "mcap",
                              "repeats": args.repeats, "collect_seconds": collect_s, "bar_seconds": 30.0,
                              "machine": {"python": platform.python_version(), "cpus": os.cpu_count()}, "imports": {}}
    with tempfile.TemporaryDirectory(prefix="bench_bag_") as tmp:
        bag = Path(tmp) / "log"
        t0 = time.perf_counter()
        mapping = write_bag(ds, bag)
        result["write_seconds"] = time.perf_counter() - t0
        result["bag_bytes"] = sum(f.stat().st_size for f in bag.rglob("*") if f.is_file())
        for label, sample_time in (("own_grid", 1.0 / args.rate), ("resampled_0.5s", 0.5)):
            m = on_grid(mapping, sample_time)
            rows = len(import_log(bag, m))
            secs = median_time(lambda m=m: import_log(bag, m), repeats=args.repeats, warmup=0)
            result["imports"][label] = {"sample_time": sample_time, "rows": rows, "seconds_median": secs,
                                        "meets_bar": bool(secs <= 30.0 * args.seconds / 3600.0)}
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        write_json(Path(args.out) / "bag_import.json", result)
    print(dumps(result), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
