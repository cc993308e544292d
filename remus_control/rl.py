"""Training an SB3 agent on a compute budget: the one helper the RL examples share.

:func:`train_sac` runs stable-baselines3's SAC (default hyperparameters) until a budget of
**CPU seconds of this process** (:func:`clock`, ``time.process_time``) or of env steps is
spent. CPU time, not wall time: with torch on one thread it equals the wall time on an idle
core and does not depend on what else the machine runs, so agents trained one after another
on a shared machine get the same compute. stable-baselines3 (and torch) are imported only
when it is called.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Callable

__all__ = ["clock", "train_sac"]


def clock() -> float:
    """The budget's clock: this process's CPU time [s]."""
    return time.process_time()


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def train_sac(env: Any, seed: int, *, seconds: "float | None" = None, steps: "int | None" = None,
              label: str = "sac", log: "Callable[[str], None] | None" = None,
              learning_starts: int = 1000) -> tuple[Any, int, float]:
    """SAC on ``env`` until ``seconds`` of :func:`clock` time or ``steps`` env steps, whichever
    is given (both: the first reached); a progress line every 60 CPU seconds.

    :param env: a Gymnasium env with a Box action space
    :param seed: SAC's seed
    :param seconds: the CPU-time budget [s]
    :param steps: the env-step budget
    :param label: names the agent in the progress lines
    :param log: where progress lines go (default: stderr)
    :param learning_starts: SAC's random-action warm-up, at most a quarter of ``steps``
    :returns: (the agent, env steps taken, CPU seconds spent)
    :raises ValueError: when neither budget is given
    """
    if seconds is None and steps is None:
        raise ValueError("train_sac needs a budget: seconds and/or steps")
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    say = log or _stderr

    class Budget(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.t0, self.next_log = clock(), 60.0

        def _on_step(self) -> bool:
            elapsed = clock() - self.t0
            if elapsed >= self.next_log:
                say(f"{label}: {self.num_timesteps} steps after {elapsed:.0f} CPU s")
                self.next_log += 60.0
            return seconds is None or elapsed < seconds

    total = steps if steps is not None else 10 ** 9
    agent = SAC("MlpPolicy", env, seed=seed, verbose=0, learning_starts=min(learning_starts, total // 4))
    t0 = clock()
    agent.learn(total_timesteps=total, callback=Budget())
    return agent, int(agent.num_timesteps), clock() - t0
