"""Optional export of datasets to Minari (offline-RL format); needs ``pip install minari``.

Each dataset becomes one episode: observations are the N recorded states (float32), actions
the N - 1 normalised commands between them, rewards 0, the last step truncated. The episode
options carry the excitation and the sample time. The env spec is ``Remus100-v0`` with
``dt = sample_time``; note that the record itself held each command for ``control_period``
seconds, so the spec is the nearest Gymnasium description, not an exact replay recipe.
The project's own ``.npz`` + ``.json`` stays the primary format.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator, Sequence

import numpy as np

from .dataset import Dataset


@contextmanager
def _datasets_path(path: "str | None") -> Iterator[None]:
    old = os.environ.get("MINARI_DATASETS_PATH")
    if path is not None:
        os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if path is not None:
            if old is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = old


def export_minari(datasets: Sequence[Dataset], dataset_id: str, path: "str | None" = None,
                  author: str = "remus100-gym"):
    """Write ``datasets`` as the Minari dataset ``dataset_id`` (e.g. ``"remus100/paper-v0"``).

    :param datasets: records that share one sample time
    :param dataset_id: Minari id ``namespace/name-vN``
    :param path: root folder for Minari datasets (default: Minari's own, ``~/.minari``)
    :returns: the ``MinariDataset``
    :raises ImportError: if minari is not installed, with the command that installs it
    """
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError as e:  # pragma: no cover - exercised only without minari
        raise ImportError("Minari export needs the minari package: pip install minari") from e
    import gymnasium as gym

    import remus_env  # noqa: F401  registers Remus100-v0

    from .env import Remus100Env

    if not datasets:
        raise ValueError("no datasets to export")
    sample_time = datasets[0].sample_time
    if any(d.sample_time != sample_time for d in datasets):
        raise ValueError("all datasets of a Minari export must share one sample_time")
    env = Remus100Env(dt=sample_time)
    buffers = []
    for i, d in enumerate(datasets):
        if len(d) < 2:
            raise ValueError(f"dataset {d.name!r} has {len(d)} samples; an episode needs at least 2")
        actions = env.physical_to_action(d.commands[:-1])
        n = len(actions)
        buffers.append(EpisodeBuffer(
            id=i, seed=int(d.meta.get("seed", 0)),
            options={"name": d.name, "sample_time": sample_time, "signal": str(d.meta.get("signal"))},
            observations=d.states.astype(np.float32), actions=actions,
            rewards=[0.0] * n, terminations=[False] * n, truncations=[False] * (n - 1) + [True],
        ))
    import dataclasses

    spec = dataclasses.replace(gym.spec("Remus100-v0"), kwargs={"dt": sample_time})
    with _datasets_path(path):
        return minari.create_dataset_from_buffers(
            dataset_id=dataset_id, buffer=buffers, env=spec, algorithm_name="excitation",
            author=author, description="REMUS 100 identification records exported from remus100-gym",
            action_space=env.action_space, observation_space=env.observation_space,
        )
