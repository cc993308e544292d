"""Start-up time of ``Remus100-v0`` in a fresh process, with the numba cache warm; prints one JSON object.

    python benchmarks/bench_startup.py [--runs 5] [--out FILE]

Every run is a new interpreter executing ``import gymnasium; import remus_env;
env = gym.make("Remus100-v0"); env.reset(seed=0); env.step(cruise)``. Reported per setting:
``process_seconds`` (the whole subprocess, interpreter start included) and ``inside_seconds``
(from before ``import gymnasium`` to after the step, measured in the process), medians of
``--runs`` runs after one warm-up process, and whether each run printed the compile notice on
stderr (:mod:`remus_env.compile_cache`).

Settings:

- ``cold``: a fresh, empty ``NUMBA_CACHE_DIR``: the one-off compile (the warm-up of ``cached``);
- ``cached``: the same cache directory, now warm;
- ``read_only``: a copy of the package in a temporary directory with its write permissions
  removed, run as a non-writable install (as the ``nobody`` user when run as root, since root
  writes through permissions), ``NUMBA_CACHE_DIR`` unset and ``XDG_CACHE_HOME`` a fresh
  directory: the first process compiles into ``$XDG_CACHE_HOME/remus100-gym/numba``, the later
  ones load from it.

Bar (``bar``): ``cached`` and ``read_only`` processes at most 2 s, the compile notice printed by
the first process of each cold cache and by no later one.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from remus_env.files import dumps, write_json

ROOT = Path(__file__).resolve().parents[1]
NOTICE = "remus100-gym: compiling the numba kernels"
BAR_SECONDS = 2.0
PROGRAM = """
import time
t0 = time.perf_counter()
import gymnasium as gym
import numpy as np
import remus_env
env = gym.make("Remus100-v0")
env.reset(seed=0)
env.step(np.array([0.5, 0.0, 0.0], dtype=np.float32))
print(time.perf_counter() - t0)
"""


def run_once(env: dict, user: "list[str]") -> dict:
    """One fresh process: its wall time, its own measurement and whether it announced a compile."""
    import time

    t0 = time.perf_counter()
    done = subprocess.run([*user, sys.executable, "-c", PROGRAM], env=env, capture_output=True, text=True,
                          timeout=600, cwd=tempfile.gettempdir())
    wall = time.perf_counter() - t0
    if done.returncode:
        raise RuntimeError(f"the start-up process failed: {done.stderr.strip()[-500:]}")
    return {"process_seconds": wall, "inside_seconds": float(done.stdout.split()[-1]),
            "compile_notice": NOTICE in done.stderr}


def setting(env: dict, runs: int, user: "list[str]") -> dict:
    """One warm-up process (reported as ``first``) and ``runs`` timed ones."""
    first = run_once(env, user)
    timed = [run_once(env, user) for _ in range(runs)]
    return {"first": first, "runs": timed,
            "process_seconds_median": statistics.median(r["process_seconds"] for r in timed),
            "inside_seconds_median": statistics.median(r["inside_seconds"] for r in timed),
            "compile_notices_after_first": sum(r["compile_notice"] for r in timed)}


def read_only_copy(base: Path) -> Path:
    """The package copied under ``base`` with every write permission removed; returns its folder."""
    site = base / "site"
    shutil.copytree(ROOT / "remus_env", site / "remus_env",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc"))
    for path in [site, *site.rglob("*")]:
        path.chmod(0o555 if path.is_dir() else 0o444)
    return site


def main(argv: "list[str] | None" = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=5, help="timed processes per setting")
    parser.add_argument("--out", help="also write the JSON here")
    args = parser.parse_args(argv)
    base = Path(tempfile.mkdtemp(prefix="remus-startup-"))
    base.chmod(0o755)
    clean = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH", "XDG_CACHE_HOME")}
    try:
        cache = {**clean, "NUMBA_CACHE_DIR": str(base / "numba"), "PYTHONPATH": str(ROOT)}
        cached = setting(cache, args.runs, [])
        user: list[str] = []
        if os.geteuid() == 0 and shutil.which("setpriv"):
            user = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]
        xdg = base / "xdg"
        xdg.mkdir()
        if user:
            os.chown(xdg, 65534, 65534)
        read_only = {**clean, "PYTHONPATH": str(read_only_copy(base)), "XDG_CACHE_HOME": str(xdg),
                     "HOME": str(xdg)}
        ro = setting(read_only, args.runs, user)
        fallback = xdg / "remus100-gym" / "numba"
        ro["as_user"] = "nobody" if user else str(os.geteuid())
        ro["fallback_cache_files"] = sum(1 for _ in fallback.rglob("*.nbc")) if fallback.is_dir() else 0
    finally:
        for path in [base, *base.rglob("*")]:
            if path.is_dir() and not path.is_symlink():
                path.chmod(0o755)
        shutil.rmtree(base, ignore_errors=True)
    result = {
        "benchmark": "startup",
        "python": sys.version.split()[0],
        "load_average": os.getloadavg(),
        "cold": cached["first"],
        "cached": {k: v for k, v in cached.items() if k != "first"},
        "read_only": ro,
        "bar": {"seconds": BAR_SECONDS,
                "cached_met": cached["process_seconds_median"] <= BAR_SECONDS,
                "read_only_met": ro["process_seconds_median"] <= BAR_SECONDS,
                "notice_on_compile_only": bool(cached["first"]["compile_notice"] and ro["first"]["compile_notice"]
                                               and not cached["compile_notices_after_first"]
                                               and not ro["compile_notices_after_first"])},
    }
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        write_json(args.out, result)
    print(dumps(result), end="")
    return result


if __name__ == "__main__":
    main()
