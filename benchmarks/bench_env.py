"""Speed and accuracy of ``Remus100-v0``; prints one JSON object.

- ``single_env``: steps/s of one env made by ``gym.make("Remus100-v0")`` (all default wrappers)
  at dt 0.1 s with a fixed cruise action, resetting when an episode ends; median of repeats.
  ``gymnasium.utils.performance.benchmark_step`` (which also samples a random action every
  step) is reported beside it.
- ``vector_env``: vehicle-steps/s of the native vector env at 1, 64 and 4096 vehicles.
- ``accuracy``: a 60 s manoeuvre (rudder +/-10 deg steps, stern plane +/-5 deg steps, 1500 rpm)
  integrated with the default integration step and, per 0.1 s zero-order-hold interval, with
  ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-10, atol 1e-12). Error per velocity component
  is max_t |x - x_ref| / max_t |x_ref|; the accepted error is at most 1e-4.

Run: ``python benchmarks/bench_env.py [--quick]``.

A/B against other revisions (``--baseline REV``, repeatable, e.g. ``--baseline db337da
--baseline f50fa15``): each revision is checked out into a temporary git worktree and the same
workloads run against it and against this tree, **one process per run**, interleaved (every
round runs each workload once in every tree, the order of the trees rotated from round to
round), so that a machine's changing load hits all of them alike:

- ``single_free`` / ``single_path_following``: steps/s of ``gym.make("Remus100-v0", dt=0.1,
  task=...)`` (default wrappers) with the cruise action, reset when an episode ends;
- ``vector_free_1024`` / ``vector_path_following_1024`` / ``vector_free_4096``: vehicle-steps/s
  of the native vector env (cruise actions, autoreset);
- ``peer``: steps/s of Fossen's PythonVehicleSimulator ``remus100`` (its ``dynamics`` and
  ``attitudeEuler`` at 0.1 s, one call each per step) when it is importable, the common
  yardstick across machines.

Every run reports wall-clock and CPU-time (``time.process_time``) rates; the summary gives per
workload and tree the medians over the rounds, and per baseline the median of the per-round
ratios this tree / baseline, beside the best (largest) rate of every tree and their ratio (on a
machine busy with other work the best run is the one least disturbed). ``--out FILE`` also writes the
JSON (atomically).
``python benchmarks/bench_env.py --baseline db337da --rounds 5 --out docs/results/env/ab.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np

import remus_env  # noqa: F401  (registers the envs)
from remus_env.dynamics import state_derivative
from remus_env.params import Remus100Params

# the cruise command, as in remus_env.timing (here too: the A/B workers run this file against older trees)
CRUISE_ACTION = np.array([0.5, 0.0, 0.0], dtype=np.float32)


def single_env_steps_per_second(n_steps: int, repeats: int) -> dict:
    # imported here, not at the top: the A/B workers run this file against older trees
    from remus_env.timing import single_env_rates

    env, rates = single_env_rates(n_steps, repeats)
    from gymnasium.utils.performance import benchmark_step

    env.reset(seed=0)
    sampled = benchmark_step(env, target_duration=2)
    return {"steps_per_second_median": statistics.median(rates), "repeats": rates,
            "benchmark_step_random_actions": sampled, "dt": 0.1, "bar": 25000}


def manoeuvre_command(t: float) -> np.ndarray:
    deg = np.pi / 180
    dr = 10 * deg if 5 <= t < 25 else (-10 * deg if 25 <= t < 45 else 0.0)
    ds = 5 * deg if 10 <= t < 30 else (-5 * deg if 30 <= t < 50 else 0.0)
    return np.array([1500.0, dr, ds])


def accuracy(seconds: float = 60.0, dt: float = 0.1) -> dict:
    from scipy.integrate import solve_ivp

    p = Remus100Params()
    env = gym.make("Remus100-v0", dt=dt, max_episode_steps=-1).unwrapped
    env.reset(seed=0)
    x_ref = env.state
    n = int(round(seconds / dt))
    sim, ref = [env.state], [x_ref]
    for k in range(n):
        info = env.step(env.physical_to_action(manoeuvre_command(k * dt)))[-1]
        c = info["command"]  # the applied command (float32 action -> rpm, rad)
        sim.append(env.state)
        sol = solve_ivp(lambda t, y, c=c: state_derivative(y, c, p), (k * dt, (k + 1) * dt), x_ref,
                        method="DOP853", rtol=1e-10, atol=1e-12)
        x_ref = sol.y[:, -1]
        ref.append(x_ref)
    sim, ref = np.array(sim)[:, :6], np.array(ref)[:, :6]
    err = np.abs(sim - ref).max(axis=0) / np.abs(ref).max(axis=0)
    names = ("u", "v", "w", "p", "q", "r")
    return {"seconds": seconds, "integration_step": env.sim.integration_step,
            "relative_error": dict(zip(names, err.tolist())), "max_relative_error": float(err.max()),
            "bar": 1e-4}


#: the A/B workloads: name -> (kind, task, vehicles)
WORKLOADS = {
    "single_free": ("single", "free", 1),
    "single_path_following": ("single", "path_following", 1),
    "vector_free_1024": ("vector", "free", 1024),
    "vector_path_following_1024": ("vector", "path_following", 1024),
    "vector_free_4096": ("vector", "free", 4096),
}


def timed_rates(step: Callable[[], object], per_call: int, seconds: float) -> dict:
    """Wall-clock and CPU-time rates of ``step`` (``per_call`` units each) over about ``seconds``,
    after three untimed calls (the first of a process loads the kernels and runs the env
    checker) and an untimed fifth of ``seconds`` that sets the number of calls."""
    for _ in range(3):
        step()
    t0 = time.perf_counter()
    n = 0
    while time.perf_counter() - t0 < 0.2 * seconds:
        step()
        n += 1
    calls = max(3, int(n / 0.2))
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(calls):
        step()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return {"wall": per_call * calls / wall, "cpu": per_call * calls / max(cpu, 1e-9), "calls": calls}


def worker(workload: str, seconds: float) -> dict:
    """One A/B run in this process (the ``remus_env`` it imports is the tree measured)."""
    if workload == "peer":
        return peer_rates(seconds)
    kind, task, n = WORKLOADS[workload]
    if kind == "single":
        env = gym.make("Remus100-v0", dt=0.1, task=task)
        env.reset(seed=0)

        def step() -> None:
            _, _, terminated, truncated, _ = env.step(CRUISE_ACTION)
            if terminated or truncated:
                env.reset()

        return timed_rates(step, 1, seconds)
    vec = gym.make_vec("Remus100-v0", num_envs=n, vectorization_mode="vector_entry_point", task=task)
    vec.reset(seed=0)
    actions = np.tile(CRUISE_ACTION, (n, 1))
    return timed_rates(lambda: vec.step(actions), n, seconds)


def peer_rates(seconds: float) -> dict:
    """Fossen's ``remus100`` (PythonVehicleSimulator) stepped at 0.1 s with a fixed command."""
    from python_vehicle_simulator.lib.gnc import attitudeEuler
    from python_vehicle_simulator.vehicles import remus100

    vehicle = remus100()
    state = {"eta": np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0]), "nu": np.array(vehicle.nu, dtype=float),
             "u": np.array(vehicle.u_actual, dtype=float)}
    command = np.array(vehicle.u_actual, dtype=float)

    def step() -> None:
        state["nu"], state["u"] = vehicle.dynamics(state["eta"], state["nu"], state["u"], command, 0.1)
        state["eta"] = attitudeEuler(state["eta"], state["nu"], 0.1)

    return timed_rates(step, 1, seconds)


def peer_available() -> "str | None":
    """None when Fossen's PythonVehicleSimulator imports, else why not."""
    try:
        import python_vehicle_simulator.vehicles  # noqa: F401
    except ImportError as err:
        return f"python_vehicle_simulator is not importable ({err}); it is not on PyPI"
    return None


def run_in(tree: Path, workload: str, seconds: float) -> dict:
    """One run of ``workload`` in a fresh process against the package in ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", workload,
                           "--seconds", str(seconds)], env=env, cwd=tree, capture_output=True, text=True,
                          timeout=900)
    if done.returncode:
        return {"error": (done.stderr.strip().splitlines() or ["failed"])[-1][:300]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def ab(baselines: "list[str]", rounds: int, seconds: float, workloads: "list[str]") -> dict:
    """The interleaved A/B of this tree against ``baselines`` (module docstring)."""
    root = Path(__file__).resolve().parents[1]
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # a terminated run still removes its worktrees
    base = Path(tempfile.mkdtemp(prefix="remus-ab-"))
    trees = {"current": root}
    commits = {"current": _git(root, "rev-parse", "HEAD") + (" (+ uncommitted changes)" if
                                                             _git(root, "status", "--porcelain", "--", "remus_env")
                                                             else "")}
    try:
        for rev in baselines:
            path = base / rev.replace("/", "_")
            _git(root, "worktree", "add", "--detach", str(path), rev)
            trees[rev] = path
            commits[rev] = _git(path, "rev-parse", "HEAD")
        if peer_available() is None:
            workloads = [*workloads, "peer"]
        for tree in trees.values():  # compile (or load) every kernel once, untimed
            for workload in workloads:
                if workload != "peer":
                    run_in(tree, workload, 0.2)
        runs: dict[str, dict[str, list]] = {w: {name: [] for name in trees} for w in workloads}
        loads = []
        names = list(trees)
        for r in range(rounds):
            loads.append(os.getloadavg()[0])
            for workload in workloads:
                order = names[r % len(names):] + names[:r % len(names)]
                for name in (order if workload != "peer" else order[:1]):
                    runs[workload][name].append(run_in(trees[name], workload, seconds))
    finally:
        for rev in baselines:
            if rev in trees:
                _git(root, "worktree", "remove", "--force", str(trees[rev]))
        shutil.rmtree(base, ignore_errors=True)
    return {"commits": commits, "rounds": rounds, "seconds_per_run": seconds, "load_average_1min": loads,
            "peer": peer_available() or "importable", "runs": runs,
            "summary": {w: _summary(by_tree, baselines) for w, by_tree in runs.items()}}


def _summary(by_tree: dict, baselines: "list[str]") -> dict:
    out: dict[str, Any] = {}
    for name, rs in by_tree.items():
        ok = [r for r in rs if "error" in r] == [] and rs
        out[name] = ({"wall_median": statistics.median(r["wall"] for r in rs),
                      "cpu_median": statistics.median(r["cpu"] for r in rs),
                      "wall_best": max(r["wall"] for r in rs), "cpu_best": max(r["cpu"] for r in rs)} if ok else
                     {"error": next((r["error"] for r in rs if "error" in r), "no runs")})
    cur = by_tree.get("current", [])
    for rev in baselines:
        pairs = [(c, b) for c, b in zip(cur, by_tree.get(rev, [])) if "error" not in c and "error" not in b]
        if pairs:
            out[f"current_over_{rev}"] = {"wall": statistics.median(c["wall"] / b["wall"] for c, b in pairs),
                                          "cpu": statistics.median(c["cpu"] / b["cpu"] for c, b in pairs),
                                          "wall_best": max(c["wall"] for c, _ in pairs) / max(b["wall"] for _, b in pairs),
                                          "cpu_best": max(c["cpu"] for c, _ in pairs) / max(b["cpu"] for _, b in pairs)}
    return out


def _git(cwd: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True).stdout.strip()


def main(argv: "list[str] | None" = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (for smoke tests)")
    parser.add_argument("--baseline", action="append", default=[], metavar="REV",
                        help="A/B against this git revision (repeatable)")
    parser.add_argument("--rounds", type=int, default=5, help="A/B rounds (one run per workload and tree each)")
    parser.add_argument("--seconds", type=float, default=2.0, help="timed seconds per A/B run")
    parser.add_argument("--workload", action="append", choices=sorted(WORKLOADS), help="A/B workloads (default all)")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--out", help="also write the JSON to this file")
    args = parser.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.worker, args.seconds)))
        return {}
    q = args.quick
    machine = {"python": sys.version.split()[0], "platform": platform.platform(),
               "processor": platform.processor(), "cpus": os.cpu_count()}
    if args.baseline:
        result = {"benchmark": "env_ab", "machine": machine,
                  **ab(args.baseline, 1 if q else args.rounds, 0.3 if q else args.seconds,
                       args.workload or list(WORKLOADS))}
    else:
        from remus_env.timing import vector_env_steps_per_second

        result = {
            "benchmark": "env",
            "machine": machine,
            "single_env": single_env_steps_per_second(2000 if q else 20000, 1 if q else 5),
            "vector_env": [vector_env_steps_per_second(n, 0.2 if q else 2.0, 1 if q else 5) for n in (1, 64, 4096)],
            "accuracy": accuracy(5.0 if q else 60.0),
        }
    if args.out:
        from remus_env.files import write_json

        write_json(args.out, result)
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
