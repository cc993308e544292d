"""``remus reproduce --executor ray`` (remus_app.executors) on a small local Ray cluster.

One cluster (2 CPUs, no dashboard, its files in a short temporary folder) serves the module and is
shut down at its end. The study is the 240 s record of experiment 4 with the MOGP (Taylor run
included) and RNN1, plus RNN2 on the same record in the sensitivity stage (3 units, the tiny
budgets of tests/test_study.py), always with one thread per unit so the local reference and the
Ray runs have the same fingerprints. Ray runs are compared with the local executor's run on
everything ``results.json`` holds per model except the timings (they must be equal, not close).
The whole file takes about 50 s on 2 quiet cores (the killed-driver test, a second driver process
joining the cluster with ``--address``, about 17 s of it), so none of it is marked slow.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("torch")
ray = pytest.importorskip("ray")

from helpers import RAY_STUDY  # noqa: E402

from remus_app import executors, study, units  # noqa: E402
from remus_app.executors import ExecutorError  # noqa: E402
from remus_app.study import run_study  # noqa: E402

CFG = RAY_STUDY
UNITS = 3
TIMINGS = ("train_seconds", "simulate_seconds")
#: Ray's title of a worker process while it runs a unit (the task's name)
UNIT_TITLE = "ray::remus unit runs/"


def _quiet(_: str) -> None:
    pass


def _strip_timings(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _strip_timings(v) for k, v in x.items() if k not in TIMINGS}
    if isinstance(x, list):
        return [_strip_timings(v) for v in x]
    return x


def metrics(results: dict[str, Any]) -> dict[str, Any]:
    """Every per-model number of results.json but the timings, and the averages."""
    doc = json.loads(json.dumps(results))
    return _strip_timings({"experiments": [e["models"] for e in doc["experiments"]],
                           "sensitivity": [s["models"] for s in doc["sensitivity"]], "average": doc["average"]})


def unit_results(out: Path) -> dict[str, dict[str, Any]]:
    return {str(f.parent.relative_to(out)): json.loads(f.read_text()) for f in sorted(out.glob("runs/*/*/result.json"))}


def unit_workers() -> dict[int, str]:
    """{pid: title} of the Ray worker processes running a unit now (from /proc)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            title = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        if title.startswith(UNIT_TITLE):
            found[int(entry.name)] = title[len("ray::remus unit "):].strip()
    return found


def wait_for(condition, timeout: float, what: str, step: float = 0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def cluster():
    """A local Ray cluster of 2 CPUs for the module; yields its address."""
    if not Path("/proc").is_dir():
        pytest.skip("finding the Ray workers needs /proc")
    temp = tempfile.mkdtemp(prefix="rt", dir="/tmp")  # Ray's sockets need a short path
    ray.init(num_cpus=2, include_dashboard=False, _temp_dir=temp, log_to_driver=False)
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()
        shutil.rmtree(temp, ignore_errors=True)


@pytest.fixture(scope="module")
def local_reference(tmp_path_factory):
    """The study on the local executor (this process, one thread per unit)."""
    out = tmp_path_factory.mktemp("local")
    return out, run_study(CFG, out, threads=1, progress=False, log=_quiet)


# ----------------------------------------------------------------------------- options
def test_cli_address_and_unit_memory_need_the_ray_executor(tmp_path, capsys):
    from remus_app.cli import main

    out = tmp_path / "never"
    for option in (["--address", "127.0.0.1:6379"], ["--unit-memory", "2"]):
        assert main(["reproduce", "--out", str(out), *option]) == 2
        assert capsys.readouterr().err == f"remus reproduce: {option[0]} is only for --executor ray\n"
    assert main(["reproduce", "--out", str(out), "--executor", "ray", "--unit-memory", "-1"]) == 2
    assert capsys.readouterr().err == ("remus reproduce: argument --unit-memory: must be a positive number of GiB, "
                                       "got '-1'\n")
    assert not out.exists()


def test_cli_without_ray_names_the_install(tmp_path, capsys, monkeypatch):
    from remus_app.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    out = tmp_path / "never"
    assert main(["reproduce", "--out", str(out), "--executor", "ray"]) == 2
    assert capsys.readouterr().err == ('remus reproduce: needs ray; install with '
                                       'pip install "remus100-gym[scale]"\n')
    assert not out.exists()


def test_unreachable_or_malformed_address_is_one_clear_error():
    with pytest.raises(ExecutorError, match=r"cannot reach the Ray cluster at 127\.0\.0\.1:1: "):
        executors._check_reachable("127.0.0.1:1")
    with pytest.raises(ExecutorError, match="is not host:port, auto or ray://host:port"):
        executors._check_reachable("headnode")
    with pytest.raises(ValueError, match="for the ray executor only"):
        with executors.open_executor("local", address="127.0.0.1:1"):
            pass
    with pytest.raises(ValueError, match="unknown executor 'dask'"):
        with executors.open_executor("dask"):
            pass


def test_memory_estimate_grows_with_the_gp_kernel(tmp_path):
    cfg = dataclasses.replace(CFG, sensitivity_seconds=(480.0,))
    paths = study.collect_datasets(cfg, tmp_path / "data", progress=False)
    planned = {(u.dataset, u.model): u for u in study.plan_units(cfg, paths, 1).units}
    small, large = planned[(study.study_experiments(cfg)[0][0].name, "mogp")], planned[("sensitivity_480s", "mogp")]
    n = [int(len(study.load_dataset(u.path)) * u.train_fraction) * 6 for u in (small, large)]
    assert n[1] > 1.9 * n[0]
    gp = [executors.unit_memory(u) - executors.BASE_MEMORY for u in (small, large)]
    assert gp[0] > 0 and gp[1] / gp[0] == pytest.approx((n[1] / n[0]) ** 2)  # the N x N matrices
    assert executors.unit_memory(planned[("sensitivity_480s", "rnn2")]) == executors.BASE_MEMORY


# ----------------------------------------------------------------------------- on the cluster
class _Stop(Exception):
    pass


def test_default_threads_come_from_the_cluster(cluster, tmp_path, monkeypatch):
    seen = []

    def stop(config, paths, threads=1):
        seen.append(threads)
        raise _Stop

    monkeypatch.setattr(study, "plan_units", stop)
    for kwargs in ({}, {"jobs": 2}, {"threads": 1}):
        with pytest.raises(_Stop):
            run_study(CFG, tmp_path, executor="ray", progress=False, log=_quiet, **kwargs)
    assert seen == [2, 1, 1]  # the node's 2 CPUs / jobs
    assert ray.is_initialized()  # a connection the study did not open is left open


def test_resources_no_node_has_are_refused(cluster, tmp_path):
    with pytest.raises(ExecutorError, match=r"--threads 3: no Ray node has that many CPUs \(largest 2\)"):
        run_study(CFG, tmp_path, executor="ray", threads=3, progress=False, log=_quiet)
    with pytest.raises(ExecutorError, match=r"--unit-memory 9\.31e\+05 GiB is more than any Ray node has"):
        run_study(CFG, tmp_path, executor="ray", threads=1, unit_memory=10**15, progress=False, log=_quiet)
    assert not list(tmp_path.glob("runs/*/*"))


def test_ray_gives_the_local_executors_results(cluster, local_reference, tmp_path, monkeypatch):
    ref_out, ref = local_reference

    def not_here(unit, folder):
        raise AssertionError("a unit ran in the driver")

    monkeypatch.setattr(units, "_train_and_evaluate", not_here)  # the workers have the real one
    logs: list[str] = []
    results = run_study(CFG, tmp_path, threads=1, executor="ray", progress=False, log=logs.append)
    assert f"{UNITS} units (0 already done), Ray tasks of 1 CPU(s) each on 1 node(s) with 2 CPUs" in logs[0]
    assert metrics(results) == metrics(ref)
    assert np.isfinite(results["experiments"][0]["models"]["mogp"]["taylor"]["rmse"])
    got, want = unit_results(tmp_path), unit_results(ref_out)
    assert len(got) == UNITS and got.keys() == want.keys()
    for name, r in got.items():
        assert r["fingerprint"] == want[name]["fingerprint"] and r["threads"] == 1
        assert _strip_timings(r["naive"]) == _strip_timings(want[name]["naive"])
        assert units.artefact_problem(tmp_path / name, r) is None


def test_a_killed_worker_is_rerun_by_ray(cluster, local_reference, tmp_path):
    _, ref = local_reference
    logs: list[str] = []
    box: dict[str, Any] = {}

    def drive():
        try:
            box["results"] = run_study(CFG, tmp_path, threads=1, executor="ray", progress=False, log=logs.append)
        except BaseException as e:  # noqa: BLE001 - handed to the test thread
            box["error"] = e

    driver = threading.Thread(target=drive)
    driver.start()
    try:
        def busy_unit():  # a worker inside a unit: its staging folder is being built
            for pid, folder in unit_workers().items():
                if units._staging(tmp_path / folder).is_dir():
                    return pid, folder
            return None

        pid, folder = wait_for(busy_unit, 120, "a Ray worker inside a unit")
        os.kill(pid, signal.SIGKILL)
        killed_at = time.time()
    finally:
        driver.join(300)
    assert not driver.is_alive() and "error" not in box, box.get("error")
    assert metrics(box["results"]) == metrics(ref)
    result = tmp_path / folder / "result.json"
    assert result.stat().st_mtime > killed_at  # written by the retry, after the kill
    assert "error" not in json.loads(result.read_text())
    assert not any("given up" in line for line in logs), logs


#: the driver process: ``remus reproduce --quick`` with the tiny study (``helpers`` is importable
#: there through the child's PYTHONPATH, which the test sets to the tests folder)
SUBPROCESS_DRIVER = """
import sys
import remus_app.study as study
from helpers import RAY_STUDY
study.QUICK = RAY_STUDY
from remus_app.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_resume_after_a_killed_driver_reruns_only_the_missing_units(cluster, local_reference, tmp_path):
    """``remus reproduce --executor ray --address ADDR`` (a driver process joining the cluster) is
    killed once a unit has finished; ``--resume`` then runs only the units it had not finished."""
    _, ref = local_reference
    out = tmp_path / "study"
    args = ["reproduce", "--quick", "--executor", "ray", "--address", cluster, "--threads", "1", "--quiet",
            "--out", str(out)]
    path = os.pathsep.join([str(Path(__file__).parent), *filter(None, [os.environ.get("PYTHONPATH")])])
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": path}
    code = SUBPROCESS_DRIVER
    proc = subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True, env=env)
    try:
        wait_for(lambda: out.is_dir() and list(out.glob("runs/*/*/result.json")) or proc.poll() is not None,
                 180, "the first finished unit", step=0.02)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:] if proc.stderr else ""
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    wait_for(lambda: not unit_workers(), 60, "Ray to end the dead driver's tasks")
    before = {name: (out / name / "result.json").stat().st_mtime_ns for name in unit_results(out)}
    assert 1 <= len(before) < UNITS, before
    logs: list[str] = []
    results = run_study(CFG, out, resume=True, threads=1, executor="ray", progress=False, log=logs.append)
    assert f"{UNITS} units ({len(before)} already done)" in logs[0], logs
    after = unit_results(out)
    assert len(after) == UNITS
    for name, mtime in before.items():
        assert (out / name / "result.json").stat().st_mtime_ns == mtime, f"{name} was rerun"
    assert not any("rerunning" in line for line in logs), logs
    assert metrics(results) == metrics(ref)
