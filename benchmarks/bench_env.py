"""Speed and accuracy of ``Remus100-v0``; prints one JSON object.

- ``single_env``: steps/s of one env made by ``gym.make("Remus100-v0")`` (all default wrappers)
  at dt 0.1 s with a fixed cruise action, resetting when an episode ends; median of repeats.
  ``gymnasium.utils.performance.benchmark_step`` (which also samples a random action every
  step) is reported beside it.
- ``vector_env``: vehicle-steps/s of the native vector env at 1, 64 and 4096 vehicles.
- ``accuracy``: a 60 s manoeuvre (rudder +/-10 deg steps, stern plane +/-5 deg steps, 1500 rpm)
  integrated with the default integration step and, per 0.1 s zero-order-hold interval, with
  ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-10, atol 1e-12). Error per velocity component
  is max_t |x - x_ref| / max_t |x_ref|; the bar is 1e-4.

Run: ``python benchmarks/bench_env.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys

import gymnasium as gym
import numpy as np

import remus_env  # noqa: F401  (registers the envs)
from remus_env.dynamics import state_derivative
from remus_env.params import Remus100Params
from remus_env.timing import single_env_rates, vector_env_steps_per_second


def single_env_steps_per_second(n_steps: int, repeats: int) -> dict:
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


def main(argv: "list[str] | None" = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (for smoke tests)")
    args = parser.parse_args(argv)
    q = args.quick
    result = {
        "benchmark": "env",
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                    "processor": platform.processor(), "cpus": __import__("os").cpu_count()},
        "single_env": single_env_steps_per_second(2000 if q else 20000, 1 if q else 5),
        "vector_env": [vector_env_steps_per_second(n, 0.2 if q else 2.0, 1 if q else 5) for n in (1, 64, 4096)],
        "accuracy": accuracy(5.0 if q else 60.0),
    }
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
