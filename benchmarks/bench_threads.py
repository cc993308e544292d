"""What the ``remus`` command's thread policy (:mod:`remus_app.threads`) buys on busy cores;
prints one JSON object.

A torch workload of many small parallel steps (1500 products of 256 x 256 float64 matrices, the
grain of a GP's or a network's training step) runs in a fresh process per setting: torch's
default (one thread per core, OpenMP's default wait), the same threads with
``OMP_WAIT_POLICY=PASSIVE``, and one thread. ``--busy N`` starts N busy loops
(``while True: pass``) for the measurement, as a machine's other work would be, and stops them
after; the load average before and after is recorded. Run it alone and with ``--busy`` one loop
per core to see the difference.

Run: ``python benchmarks/bench_threads.py [--busy N] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

WORK = """
import time, torch
a = torch.randn(256, 256, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
t = time.perf_counter()
for _ in range(1500):
    b = a @ a
    a = b / b.norm()
print(torch.get_num_threads(), time.perf_counter() - t)
"""

SETTINGS = {
    "default": {},
    "passive_wait": {"OMP_WAIT_POLICY": "PASSIVE"},
    "one_thread": {"OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"},
}


def run(setting: dict[str, str]) -> tuple[int, float]:
    """(torch threads, seconds) of the workload in a fresh process with ``setting`` in its environment."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OMP_WAIT_POLICY", "REMUS_THREADS")}
    env.update(setting)
    out = subprocess.run([sys.executable, "-c", WORK], env=env, capture_output=True, text=True, check=True)
    threads, seconds = out.stdout.split()
    return int(threads), float(seconds)


def main(argv: "list[str] | None" = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--busy", type=int, default=0, help="busy loops to start beside the measurement (default 0)")
    ap.add_argument("--repeats", type=int, default=1, help="runs per setting; the median is reported (default 1)")
    args = ap.parse_args(argv)
    loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    try:
        time.sleep(2.0 if loops else 0.0)
        load_before = os.getloadavg()[0]
        results = {}
        for name, setting in SETTINGS.items():
            runs = [run(setting) for _ in range(args.repeats)]
            results[name] = {"torch_threads": runs[0][0], "seconds": statistics.median(s for _, s in runs),
                             "runs": [s for _, s in runs]}
        load_after = os.getloadavg()[0]
    finally:
        for p in loops:
            p.kill()
            p.wait()
    doc = {"benchmark": "threads", "cpus": os.cpu_count(), "busy_loops": args.busy,
           "load_average_1min": [load_before, load_after], "results": results}
    print(json.dumps(doc, indent=1))
    return doc


if __name__ == "__main__":
    main()
