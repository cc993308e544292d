"""PPO (RLlib, new API stack, torch) on depth + heading tracking, the env runners stepping the
native ``Remus100VectorEnv``, on a local Ray cluster this script starts and shuts down.

    python examples/rllib_ppo.py --iterations 20 --env-runners 2 --envs-per-runner 32 \\
        --out docs/results/examples/rllib_ppo.json

How RLlib gets the native vector env (read from ``ray/rllib/env/single_agent_env_runner.py``,
Ray 2.61): ``SingleAgentEnvRunner.make_env`` calls ``gym.make_vec(config.env,
num_envs=num_envs_per_env_runner, vectorization_mode=gym.VectorizeMode(gym_env_vectorize_mode),
**env_config)`` and wraps the result in RLlib's ``DictInfoToList`` only. With
``gym_env_vectorize_mode=gym.VectorizeMode.VECTOR_ENTRY_POINT`` Gymnasium calls the id's
``vector_entry_point`` (``remus_env.vector_env:Remus100VectorEnv``) with ``num_envs`` and the
``env_config`` kwargs (``max_episode_steps`` passed as a kwarg, so truncation is the vector
env's own), so each env runner holds one ``Remus100VectorEnv`` of ``--envs-per-runner``
vehicles stepped by one batched kernel call, not a ``SyncVectorEnv`` of single envs. The
example asks every env runner for its env and writes the class to the JSON
(``env_runner_envs``); the test asserts on it.

Decisions:

- **The id is ``"remus_env:Remus100-v0"``** (the ``module:Id`` form): the env runners are
  separate Ray worker processes that never imported ``remus_env``, so a bare
  ``"Remus100-v0"`` is unknown there; with the module prefix ``gym.make_vec`` imports
  ``remus_env`` (which registers the id) before looking it up. It is passed as a string, not
  through ``tune.register_env``: a registered creator makes RLlib register its own
  ``rllib-single-agent-env-v0`` whose vector entry point is the creator, one step away from
  the id's own.
- **Nothing in remus_env had to change**: the vector env's autoreset is Gymnasium's
  ``NEXT_STEP``, which is what the env runner assumes (after a sub-env ends it opens a new
  episode and takes the next step's observation as its reset observation, the ignored
  action's reward 0 never stored); the spaces are plain float32 ``Box``es; ``reset(seed=...)``
  seeds the vector env's one generator (RLlib resets env runner i's env with seed ``--seed`` +
  i once, at its first sample; the networks are seeded too, so a run repeats: two 20-iteration
  runs with ``--seed 0`` gave the same returns to the last digit); ``render_mode`` stays None
  (the vector env refuses any other).
- **Observation**: the raw observation is the 12-state without the set-points, so nothing
  could learn to track. An env-to-module connector (:func:`make_env_to_module`, RLlib's
  ``SingleAgentObservationPreprocessor``) turns each vehicle's state and the set-points of
  its ``info`` (``depth_setpoint``, ``heading_setpoint``) into the body-frame tracking
  observation of :class:`remus_control.wrappers.TrackingObservation` (12 floats: ``u v w p q
  r phi theta``, the task's ``[(z - z_ref)/10, sin, cos of the heading error]``, ``z/100``;
  :func:`remus_control.wrappers.tracking_observation` with the task's own ``features``), then
  RLlib's ``MeanStdFilter`` normalises it (the part of SB3's ``VecNormalize`` the SB3 example
  uses for observations). The connector runs on the env runners, so the env RLlib steps is the
  unwrapped native vector env; the features are computed from the observation, which is the
  exact state (``sensor_noise`` off, the default). The actions go to the vehicle unchanged
  (no inner loop), as in ``examples/ppo_vec_env.py``.
- **Env**: ``task="depth_heading"``, ``dt=0.5`` s, ``max_episode_steps=200`` (100 s), as the
  SB3 examples.
- **PPO**: ``[64, 64]`` tanh networks (policy and value separate), ``gamma 0.98`` (as the SB3
  example), ``lambda 0.95``, ``lr 3e-4``, ``--train-batch`` env steps per iteration (the
  rollout fragment is that over runners x envs), minibatches of ``--minibatch``, ``--epochs``
  epochs; ``vf_clip_param`` 100 (RLlib's default 10 clips the value loss of returns of this
  size, up to ~50); one local learner in the driver process, on the CPU, one torch thread.
- **Ray**: ``ray.init(address="local", num_cpus=--env-runners, include_dashboard=False,
  _temp_dir=<a fresh short /tmp folder>)``, so the example always starts its own cluster (never
  joins one that happens to run on the machine) with one logical CPU per env runner (the
  learner lives in the driver), and ``ray.shutdown()`` in a ``finally``. When this file is
  imported as a module (the test) rather than run, it is registered with Ray's cloudpickle to be
  pickled by value, because the Ray workers cannot import it by name (``examples/`` is not on
  their path).
- **Numbers**: per iteration the mean return and length of the latest 100 episodes that ended
  (RLlib's ``env_runners/episode_return_mean``, ``metrics_num_episodes_for_smoothing=100``;
  None before the first one ends), the env steps sampled, ``env_steps_per_s`` = those over the
  iteration's wall time (sampling and learning: RLlib samples, then learns; its own timers are
  moving averages, not per-iteration times); ``wall_s`` since the start
  of training; at the end, ``collection``: every env runner sampling one ``--train-batch``
  share with the trained policy at once, timed alone (:func:`measure_collection`: env steps,
  connectors and policy inference, no learning). Written (``--out``, its folder created first)
  as strict JSON, atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

ENV_ID = "remus_env:Remus100-v0"
ENV_KWARGS: dict[str, Any] = dict(task="depth_heading", dt=0.5, max_episode_steps=200)
#: the PPO settings this example fixes (the CLI sets the batch sizes and epochs)
PPO_SETTINGS: dict[str, Any] = dict(lr=3e-4, gamma=0.98, lambda_=0.95, clip_param=0.2, vf_clip_param=100.0,
                                    entropy_coeff=0.0, fcnet_hiddens=[64, 64], fcnet_activation="tanh")


def tracking_preprocessor() -> type:
    """The env-to-module connector class (built when called, so that importing this file needs
    no Ray; not cached: a ``functools.cache`` wrapper does not pickle by value): 12-state + the
    ``info`` set-points -> the 12-float tracking observation. Its class body names no global of
    this file: on a Ray worker this function's globals are only those its own code names."""
    from gymnasium import spaces
    from ray.rllib.connectors.env_to_module.observation_preprocessor import SingleAgentObservationPreprocessor

    from remus_control.wrappers import tracking_observation
    from remus_env.tasks import make_task

    class TrackingPreprocessor(SingleAgentObservationPreprocessor):
        """``TrackingObservation`` as an RLlib connector (see the module docstring).

        :param task: the env's task name (one with set-points and features)
        """

        def __init__(self, task: str, *args: Any, **kwargs: Any) -> None:
            self.task = make_task(task)  # before the base class asks for the output space
            super().__init__(*args, **kwargs)

        def recompute_output_observation_space(self, input_observation_space: Any, input_action_space: Any) -> Any:
            k = int(self.task.features(np.zeros((1, 12)), np.zeros((1, len(self.task.setpoint_names)))).shape[1])
            bound = float(np.finfo(np.float32).max)
            return spaces.Box(-bound, bound, (8 + k + 1,), np.float32)

        def preprocess(self, observation: Any, episode: Any) -> np.ndarray:
            info = episode.get_infos(-1)
            try:
                setpoints = np.array([[info[name] for name in self.task.setpoint_names]], dtype=np.float64)
            except KeyError as e:
                raise KeyError(f"TrackingPreprocessor: the env's info has no {e}; it needs an env with the "
                               f"task {self.task.name!r}") from None
            state = np.asarray(observation, dtype=np.float64).reshape(1, 12)
            return tracking_observation(state[0], self.task.features(state, setpoints)[0])

    return TrackingPreprocessor


def make_env_to_module(env: Any, spaces: Any, device: Any) -> list[Any]:
    """``config.env_runners(env_to_module_connector=...)``: the tracking observation, then
    RLlib's ``MeanStdFilter``."""
    from ray.rllib.connectors.env_to_module import MeanStdFilter

    return [tracking_preprocessor()(ENV_KWARGS["task"]), MeanStdFilter()]


def build_config(env_runners: int = 2, envs_per_runner: int = 16, train_batch: int = 4096, minibatch: int = 512,
                 epochs: int = 5, seed: int = 0) -> Any:
    """The ``PPOConfig`` of this example (see the module docstring); builds nothing.

    :param env_runners: remote env runners (Ray actors), each holding one native vector env
    :param envs_per_runner: vehicles per env runner (``num_envs`` of its ``Remus100VectorEnv``)
    :param train_batch: env steps per training iteration
    :param minibatch: SGD minibatch size (env steps)
    :param epochs: passes over each training batch
    :param seed: seeds the env runners' envs and the networks
    :raises ValueError: a count that is not a positive integer, or a batch smaller than one
        step of every vehicle or than the minibatch
    """
    import gymnasium as gym
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    for name, value in (("env_runners", env_runners), ("envs_per_runner", envs_per_runner),
                        ("train_batch", train_batch), ("minibatch", minibatch), ("epochs", epochs)):
        if isinstance(value, bool) or int(value) != value or int(value) < 1:
            raise ValueError(f"rllib_ppo: {name} must be a positive integer, got {value!r}")
    if train_batch < env_runners * envs_per_runner:
        raise ValueError(f"rllib_ppo: train_batch ({train_batch}) must be at least env_runners x envs_per_runner "
                         f"({env_runners * envs_per_runner}): one step of every vehicle")
    if minibatch > train_batch:
        raise ValueError(f"rllib_ppo: minibatch ({minibatch}) must not exceed train_batch ({train_batch})")
    p = PPO_SETTINGS
    return (
        PPOConfig()
        .environment(ENV_ID, env_config=dict(ENV_KWARGS))
        .framework("torch")
        .env_runners(
            num_env_runners=int(env_runners),
            num_envs_per_env_runner=int(envs_per_runner),
            gym_env_vectorize_mode=gym.VectorizeMode.VECTOR_ENTRY_POINT,
            num_cpus_per_env_runner=1,
            # RLlib annotates a one-argument callable but calls it (env, spaces, device)
            env_to_module_connector=make_env_to_module,  # type: ignore[arg-type]
            rollout_fragment_length="auto",
        )
        .learners(num_learners=0, num_gpus_per_learner=0)
        .training(train_batch_size_per_learner=int(train_batch), minibatch_size=int(minibatch),
                  num_epochs=int(epochs), lr=p["lr"], gamma=p["gamma"], lambda_=p["lambda_"],
                  clip_param=p["clip_param"], vf_clip_param=p["vf_clip_param"], entropy_coeff=p["entropy_coeff"])
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=list(p["fcnet_hiddens"]),
                                                   fcnet_activation=p["fcnet_activation"], vf_share_layers=False))
        .debugging(seed=int(seed), log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=100)
    )


def env_runner_envs(algo: Any) -> list[dict[str, Any]]:
    """What every remote env runner steps: its env's wrappers (outside in), the unwrapped class,
    ``num_envs`` and autoreset mode."""

    def describe(runner: Any) -> dict[str, Any]:
        env, wrappers = runner.env, []
        while hasattr(env, "env") and env is not getattr(env, "unwrapped", env):
            wrappers.append(type(env).__name__)
            env = env.env
        inner = runner.env.unwrapped
        mode = inner.metadata.get("autoreset_mode")
        return {"class": f"{type(inner).__module__}.{type(inner).__qualname__}", "wrappers": wrappers,
                "num_envs": int(inner.num_envs), "autoreset_mode": getattr(mode, "value", str(mode)),
                "max_episode_steps": inner.max_episode_steps}

    return list(algo.env_runner_group.foreach_env_runner(describe, local_env_runner=False))


def measure_collection(algo: Any, steps_per_runner: int) -> dict[str, Any]:
    """Collection alone, with the trained policy (exploring, as in training): every remote env
    runner samples ``steps_per_runner`` env steps at once (``foreach_env_runner`` calls them in
    parallel); the rate is all their steps over the driver's wall time of the call.

    :param algo: the built algorithm
    :param steps_per_runner: env steps each runner samples
    """

    def sample(runner: Any) -> tuple[int, float]:
        import time as _time

        t = _time.perf_counter()
        episodes = runner.sample(num_timesteps=steps_per_runner, explore=True)
        return sum(len(e) for e in episodes), _time.perf_counter() - t

    t0 = time.perf_counter()
    out = algo.env_runner_group.foreach_env_runner(sample, local_env_runner=False)
    wall = time.perf_counter() - t0
    steps = sum(n for n, _ in out)
    return {"env_steps": int(steps), "wall_s": wall, "env_steps_per_s": steps / wall,
            "per_runner_env_steps_per_s": [n / s for n, s in out]}


def _get(d: dict[str, Any], *keys: str) -> Any:
    for key in keys:
        if not isinstance(d, dict) or key not in d:
            return None
        d = d[key]
    return d


def _number(x: Any) -> "float | None":
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def iteration_record(i: int, result: dict[str, Any], wall: float) -> dict[str, Any]:
    """The JSON row of training iteration ``i`` from RLlib's result dict."""
    steps = int(_get(result, "env_runners", "num_env_steps_sampled") or 0)
    dt = _number(result.get("time_this_iter_s")) or float("nan")
    return {
        "iteration": i,
        "episode_return_mean": _number(_get(result, "env_runners", "episode_return_mean")),
        "episode_len_mean": _number(_get(result, "env_runners", "episode_len_mean")),
        "episodes": int(_get(result, "env_runners", "num_episodes") or 0),
        "num_env_steps_sampled": steps,
        "num_env_steps_sampled_lifetime": int(_get(result, "env_runners", "num_env_steps_sampled_lifetime") or 0),
        "time_this_iter_s": dt,
        "env_steps_per_s": steps / dt if dt > 0 else None,
        "wall_s": wall,
    }


def main(argv: "Sequence[str] | None" = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    parser.add_argument("--iterations", type=int, default=20, help="training iterations")
    parser.add_argument("--env-runners", type=int, default=2, help="remote env runners (Ray actors)")
    parser.add_argument("--envs-per-runner", type=int, default=32, help="vehicles per env runner's vector env")
    parser.add_argument("--train-batch", type=int, default=4096, help="env steps per iteration")
    parser.add_argument("--minibatch", type=int, default=512, help="SGD minibatch (env steps)")
    parser.add_argument("--epochs", type=int, default=5, help="SGD epochs per iteration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="write the JSON record here")
    args = parser.parse_args(argv)
    if args.iterations < 1:
        parser.error(f"--iterations must be at least 1, got {args.iterations}")
    if args.out:  # before any work: a folder for the file, and not a folder in its place
        out = Path(args.out)
        if out.is_dir():
            parser.error(f"--out {out} is a folder; give a file name")
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            parser.error(f"--out: cannot create the folder {out.parent}: {e.strerror or e}")

    from remus_app.requires import require_or_exit

    torch = require_or_exit("torch", "examples/rllib_ppo.py")
    ray = require_or_exit("ray", "examples/rllib_ppo.py")
    from ray import cloudpickle

    try:
        config = build_config(args.env_runners, args.envs_per_runner, args.train_batch, args.minibatch,
                              args.epochs, args.seed)
    except ValueError as e:
        parser.error(str(e))
    if __name__ != "__main__":  # imported (the test): the workers cannot import this file by name
        cloudpickle.register_pickle_by_value(sys.modules[__name__])
    torch.set_num_threads(1)

    temp_dir = tempfile.mkdtemp(prefix="rl", dir="/tmp" if os.path.isdir("/tmp") else None)
    t_start = time.perf_counter()
    ray.init(address="local", num_cpus=int(args.env_runners), include_dashboard=False, _temp_dir=temp_dir,
             log_to_driver=False, configure_logging=False)
    try:
        algo = config.build_algo()
        try:
            envs = env_runner_envs(algo)
            setup_s = time.perf_counter() - t_start
            rows, t0 = [], time.perf_counter()
            for i in range(1, args.iterations + 1):
                result = algo.train()
                rows.append(iteration_record(i, result, time.perf_counter() - t0))
                r = rows[-1]
                print(f"iter {i:3d}  return {r['episode_return_mean']}  steps {r['num_env_steps_sampled']}  "
                      f"{r['env_steps_per_s'] or 0:.0f} env steps/s", flush=True)
            train_s = time.perf_counter() - t0
            collection = measure_collection(algo, max(1, args.train_batch // args.env_runners))
        finally:
            algo.stop()
    finally:
        ray.shutdown()
        shutil.rmtree(temp_dir, ignore_errors=True)

    from remus_env.files import dumps, machine_info, write_json

    total_steps = rows[-1]["num_env_steps_sampled_lifetime"] or sum(r["num_env_steps_sampled"] for r in rows)
    record = {
        "env_id": ENV_ID,
        "env_kwargs": ENV_KWARGS,
        "observation": "tracking (remus_control.wrappers.tracking_observation) + MeanStdFilter",
        "config": {"iterations": args.iterations, "env_runners": args.env_runners,
                   "envs_per_runner": args.envs_per_runner, "train_batch": args.train_batch,
                   "minibatch": args.minibatch, "epochs": args.epochs, "seed": args.seed,
                   "gym_env_vectorize_mode": "vector_entry_point", **PPO_SETTINGS,
                   "rollout_fragment_length": config.get_rollout_fragment_length()},
        "ray_version": ray.__version__,
        "env_runner_envs": envs,
        "iterations": rows,
        "env_steps_sampled": int(total_steps),
        "train_s": train_s,
        "env_steps_per_s": total_steps / train_s if train_s > 0 else None,
        "collection": collection,
        "setup_s": setup_s,
        "machine": machine_info(),
    }
    if args.out:
        write_json(args.out, record)
    print(json.dumps({"env_steps_sampled": record["env_steps_sampled"], "train_s": train_s,
                      "env_steps_per_s": record["env_steps_per_s"],
                      "collection_env_steps_per_s": collection["env_steps_per_s"]}))
    return json.loads(dumps(record))


if __name__ == "__main__":
    main()
