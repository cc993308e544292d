"""``remus bench``: every benchmark of ``benchmarks/`` in turn, one JSON with machine info.

Each benchmark is a script that prints one JSON object on stdout (``benchmarks/bench_*.py``);
they run one after another in fresh interpreters (never in parallel: timings on a shared
2-core machine are noisy, so quote medians and ratios). A benchmark that fails is recorded
with its error and the tail of its stderr; the others still run. ``OUT/bench.json`` is
rewritten (atomically) after every benchmark, so an interrupted run keeps what finished.
The scripts live in a source checkout, beside the packages (``benchmarks/``); an installed
(non-editable) package has no such folder, and ``remus bench`` says so in one line (exit 2).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from remus_env.files import machine_info

from .jsonio import write_json
from .requires import UsageError, check_out_dir, require_torch

BENCHMARKS = {
    "env": "bench_env.py",
    "mogp": "bench_mogp.py",
    "rnn": "bench_rnn.py",
    "surrogate": "bench_surrogate.py",
    "horizon": "bench_horizon.py",
    "closed_loop": "bench_closed_loop.py",
    "planning": "bench_planning.py",
    "path_following": "bench_path_following.py",
    "manoeuvres": "bench_manoeuvres.py",
    "import": "bench_import.py",
    "bag_import": "bench_bag_import.py",
    "sb3_vec_env": "bench_sb3_vec_env.py",
    "device": "bench_device.py",
}


#: benchmarks that run on the base install (the others import torch)
WITHOUT_TORCH = frozenset({"env", "path_following", "manoeuvres", "bag_import"})


def benchmarks_dir() -> Path:
    """``benchmarks/`` of the source checkout this package runs from.

    :raises UsageError: the package is installed (not run from a source checkout): there are no
        benchmark scripts beside it
    """
    root = Path(__file__).resolve().parents[1]
    here = root / "benchmarks"
    if not ((root / "pyproject.toml").is_file() and (here / BENCHMARKS["env"]).is_file()):
        raise UsageError("remus bench: needs a source checkout (the benchmarks/ scripts are not installed); "
                         "git clone the project and pip install -e . there")
    return here


def check_bench(out: "str | os.PathLike[str]", only: "Sequence[str] | None" = None) -> Path:
    """What ``remus bench`` checks before it runs anything: a source checkout, torch (unless only
    benchmarks of :data:`WITHOUT_TORCH` are asked for) and an output folder it can write;
    returns the benchmarks folder.

    :param out: the output folder (created if missing, and test-written:
        :func:`~remus_app.requires.check_out_dir`)
    :param only: the benchmarks asked for (default all)
    :raises UsageError: one of them is missing
    """
    folder = benchmarks_dir()
    if not set(only or BENCHMARKS) <= WITHOUT_TORCH:
        require_torch("remus bench")
    check_out_dir(out, "remus bench")
    return folder


def run_benchmarks(out: "str | os.PathLike[str]", quick: bool = False, only: "Sequence[str] | None" = None,
                   timeout: float = 3600.0) -> dict[str, Any]:
    """Run the benchmarks named in ``only`` (default all) and write ``out/bench.json``.

    :param out: output folder
    :param quick: pass ``--quick`` to every benchmark
    :param only: subset of :data:`BENCHMARKS`
    :param timeout: seconds per benchmark
    :returns: the document written, plus its ``path``
    """
    names = list(only or BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        raise UsageError(f"remus bench: unknown benchmark(s) {unknown}; choose from {list(BENCHMARKS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    folder = benchmarks_dir()
    doc: dict[str, Any] = {"machine": machine_info(), "quick": quick, "benchmarks": {}}
    path = out / "bench.json"
    for name in names:
        script = folder / BENCHMARKS[name]
        cmd = [sys.executable, str(script)] + (["--quick"] if quick else [])
        t0 = time.perf_counter()
        print(f"remus bench: {name} ({' '.join(cmd[1:])}) ...", flush=True)
        if not script.exists():
            doc["benchmarks"][name] = {"error": f"{script} not found"}
        else:
            try:
                proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=str(folder.parent))
                if proc.returncode != 0:
                    doc["benchmarks"][name] = {"error": f"exit status {proc.returncode}", "stderr": proc.stderr[-4000:]}
                else:
                    doc["benchmarks"][name] = _last_json(proc.stdout)
            except subprocess.TimeoutExpired:
                doc["benchmarks"][name] = {"error": f"timed out after {timeout:.0f} s"}
            except ValueError as e:
                doc["benchmarks"][name] = {"error": f"no JSON on stdout: {e}"}
        doc["benchmarks"][name]["command"] = " ".join(["python", f"benchmarks/{BENCHMARKS[name]}"] + cmd[2:])
        doc["benchmarks"][name]["wall_seconds"] = time.perf_counter() - t0
        _write_doc(path, doc)
    doc["path"] = str(path)
    return doc


def _write_doc(path: Path, doc: dict[str, Any]) -> None:
    """Write ``bench.json`` (strict JSON: a benchmark's NaN or inf becomes null)."""
    write_json(path, doc)


def _last_json(stdout: str) -> dict[str, Any]:
    """The JSON object a benchmark printed (the whole stdout, or its last ``{``-line onwards)."""
    text = stdout.strip()
    try:
        return json.loads(text)
    except ValueError:
        start = text.rfind("\n{")
        if start < 0:
            raise
        return json.loads(text[start + 1:])
