"""
## Description

``Remus100Surrogate-v0``: the REMUS 100 of ``Remus100-v0`` with a *learned* model in place of
the first-principles simulator, behind the same Gymnasium interface, so that the same policy,
planner or script runs on either. The body velocities come from a trained NARX model (the
multi-output GP, its independent / sparse variants, or the RNN1 network) at the model's sample
time ``dt = model.sample_time`` (1.5 s for the paper's data); the pose comes from the exact
Euler kinematics of the vehicle model integrated over each interval with RK4 sub-steps of at
most 0.1 s, the velocities interpolated linearly between the previous and the new sample
(:mod:`surrogates.pose`). Every step reports the model's predictive distribution of the new
velocities, so an agent or a planner can see how much the model trusts itself, be penalised
for uncertainty (MOPO-style) or stop where the model no longer knows.

The per-step recursion is :class:`surrogates.propagation.Propagator`, the very code
:func:`surrogates.simulate.simulate` (``remus evaluate``) runs: an episode driven by the
commands of a record from the record's lag window reproduces the free run and its metrics.

Supported models: ``mogp``, ``independent_gp``, ``mogp_pitc``, ``mogp_fitc`` (with variance) and
``rnn1`` (deterministic: zero variance, naive only). ``rnn2`` and ``gru`` carry a recurrent
hidden state and only offer a whole-record ``free_run``; they are refused at ``gym.make`` time
with a message saying so.

## Action Space

``Box(-1, 1, (3,), float32)``, as ``Remus100-v0``: ``[propeller, rudder, stern plane]``,
clipped, mapped by ``env.unwrapped.action_to_physical`` to ``[rpm, delta_r, delta_s]`` (rpm =
2000 (a + 1) / 2, fins 13.6 deg x a). The action is held over one sample interval ``dt``.

## Observation Space

``Box(-3.4e38, 3.4e38, (12,), float32)``, as ``Remus100-v0``: ``[u v w p q r x y z phi theta psi]``
(SI, rad, NED; ``env.unwrapped.observation_names``). The velocities are the predicted mean
(with ``propagation="mc"`` the mean of the particles); the pose is integrated from them.

## Rewards

The tasks of ``Remus100-v0`` (:mod:`remus_env.tasks`, the same code): ``"free"`` (0) or
``"depth_heading"`` (in [-0.05, 1], terms in ``info``). With ``uncertainty_penalty`` lambda > 0
the reward is ``raw_reward - lambda * mean(std_scaled)``, std_scaled being the six predictive
standard deviations in the model's scaled units (each velocity's training range is [-1, 1]);
``info["raw_reward"]`` and ``info["uncertainty_penalty"]`` hold both parts.

## Starting State

Default: straight and level cruise at 10 m depth, u = 1.5436 m/s, as ``Remus100-v0``, with a
steady history (the lag window holds that velocity and the cruise command [1500 rpm, 0, 0]).
``reset(options=...)``:

- ``"state"``: 12 floats, the start state (the lag window is then a steady history at it);
- ``"history"``: a recorded lag window ``{"states": (m, 12)`` or ``"velocities": (m, 6),
  "commands": (m', 3)}``, oldest row first: the last state/velocity row is the current sample
  (the start state; its pose too with ``"states"``), ``commands`` are those held over the
  intervals *before* it (the last row is c_{k-1}); the model needs the last ``output_lags``
  velocity rows and ``input_lags - 1`` command rows. For a record ``ds`` started at sample k:
  ``{"states": ds.states[k - 2:k + 1], "commands": ds.commands[k - 2:k]}`` (3 + 3 lags).
- ``"command"``: the command held before the start when no history gives it;
- the task's set-points (``"depth_setpoint"``, ``"heading_setpoint"``).

## Episode End

- Terminated: ``"model diverged"`` (a non-finite prediction or |scaled value| > 1e3: the state
  stays at its last finite value), ``"blown up"`` (the simulator's blow-up bounds), ``"uncertain"``
  (with ``max_std``: some std_scaled above it -- the model no longer knows), or the task's
  envelope (``"surfaced"``, ``"too deep"``, ``"pitch abort"``). ``info["termination"]`` says which.
- Truncated: ``max_episode_steps`` (registered 200 steps = 300 s at dt = 1.5 s).

## Info

The same keys at reset and every step: ``"mean"`` (6, predicted [u v w p q r], m/s and rad/s),
``"variance"`` (6, (m/s)^2 and (rad/s)^2), ``"std"`` (6, m/s and rad/s), ``"covariance"``
(6 x 6, products of those units), ``"std_scaled"`` (6, scaled units), ``"raw_reward"``,
``"uncertainty_penalty"``, ``"command"`` (applied [rpm, delta_r, delta_s]), ``"time"`` (s),
``"termination"`` (str) and the task's keys. The distribution is the predictive distribution of
the *recorded* velocity (latent plus noise variance), as ``simulate`` reports it; at reset the
mean is the start velocity and the (co)variances are zero. RNN1 reports zeros.

## Arguments

| kwarg | default | meaning |
|---|---|---|
| ``model`` | required | saved model directory (or an already-loaded model object) |
| ``propagation`` | ``"naive"`` | ``"naive"`` (mean feedback), ``"mc"`` (particles), ``"taylor"`` (first order) |
| ``particles`` | 32 | Monte Carlo particles |
| ``task`` | ``"free"`` | ``"free"`` or ``"depth_heading"`` |
| ``uncertainty_penalty`` | 0.0 | lambda of the MOPO-style penalty |
| ``max_std`` | None | terminate when max(std_scaled) exceeds it |
| ``lags`` | None | expected lags (``3`` or ``[3, 3]``): a model trained with others is refused |
| ``dt`` | None | sample time for a model that records none (must agree if it does) |
| ``params`` | None | parameter set of the action mapping and default start (as ``Remus100-v0``) |
| ``feedback`` | ``"latent"`` | uncertainty fed back through the lags: ``"latent"`` or ``"noisy"`` |
| ``render_mode`` | None | ``"rgb_array"``: the picture of ``Remus100-v0`` |

Errors at ``gym.make``: a missing directory, another schema or version, corrupt files
(:class:`surrogates.persistence.ModelFileError`); a recurrent model, ``command_lags="current"``,
other lags than ``lags``, other channels, no sample time, Taylor on a sparse GP, or mc/taylor on
a deterministic network (``ValueError``).

```python
import gymnasium as gym
import surrogates  # registers Remus100Surrogate-v0
env = gym.make("Remus100Surrogate-v0", model="models/mogp", propagation="taylor", task="depth_heading")
obs, info = env.reset(seed=0)
obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
info["std"], info["covariance"]
vec = gym.make_vec("Remus100Surrogate-v0", num_envs=64, model="models/mogp")  # native batch
```

## Version History

- v0: first release.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from remus_env.env import action_space, observation_space
from remus_env.simulator import COMMAND_NAMES, OBSERVATION_NAMES

from .rollout import BatchStep, SurrogateBatch


class SurrogateEnv(gym.Env):
    """The learned-model REMUS 100 (``Remus100Surrogate-v0``); see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}
    observation_names = OBSERVATION_NAMES
    command_names = COMMAND_NAMES

    def __init__(
        self,
        model: Any = None,
        propagation: str = "naive",
        particles: int = 32,
        task: str = "free",
        uncertainty_penalty: float = 0.0,
        max_std: "float | None" = None,
        lags: Any = None,
        dt: "float | None" = None,
        params: Any = None,
        feedback: str = "latent",
        render_mode: "str | None" = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.batch = SurrogateBatch(model, 1, propagation, particles, task, params, uncertainty_penalty,
                                    max_std, True, lags, dt, feedback)
        self.model = self.batch.model
        self.task = self.batch.task
        self.propagation = propagation
        self.dt = self.batch.dt
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": max(1, int(round(1.0 / self.dt)))}
        self.action_space = action_space()
        self.observation_space = observation_space()
        self._history: list[np.ndarray] = []

    # ----------------------------------------------------------------- API
    @property
    def state(self) -> np.ndarray:
        """The float64 state (12,)."""
        return self.batch.state[0].copy()

    @property
    def setpoints(self) -> np.ndarray:
        return self.batch.setpoints

    def action_to_physical(self, action: np.ndarray) -> np.ndarray:
        """Normalised action (3,) or (k, 3) -> [rpm, delta_r, delta_s] (rpm, rad), clipped."""
        return self.batch.sim.action_to_physical(action)

    def physical_to_action(self, command: np.ndarray) -> np.ndarray:
        """[rpm, delta_r, delta_s] -> normalised float32 action (saturated)."""
        return self.batch.sim.physical_to_action(command)

    def task_features(self) -> np.ndarray:
        """The task's error features for the current state (see ``remus_env.wrappers.TaskObservation``)."""
        return self.task.features(self.batch.state, self.batch.setpoints)[0]

    # ----------------------------------------------------------------- Env
    def reset(self, *, seed: "int | None" = None, options: "dict[str, Any] | None" = None):
        super().reset(seed=seed)
        self.batch.seed_sampler(self.np_random)
        self.batch.reset(np.arange(1), self.np_random, options)
        _, terms = self.task.reward(self.batch.state, np.zeros((1, 3)), self.batch.setpoints)
        self._history = [self._pose()] if self.render_mode else []
        zeros = np.zeros(6)
        info = self._info(self.batch.state[0, :6].copy(), np.zeros((6, 6)), zeros, 0.0, 0.0, terms, "")
        return self.batch.state[0].astype(np.float32), info

    def step(self, action: np.ndarray):
        a = np.array(action, dtype=np.float64, ndmin=2)
        if a.shape != (1, 3):
            raise ValueError(f"action must have shape (3,) [propeller, rudder, stern plane], got {np.shape(action)}")
        if not np.isfinite(a).all():
            raise ValueError(f"action contains NaN or inf: {a.ravel().tolist()}")
        out: BatchStep = self.batch.step(a)
        reason = str(out.reason[0])
        if self.render_mode:
            self._history.append(self._pose())
        info = self._info(out.mean[0], out.cov[0], out.std_scaled[0], float(out.raw_reward[0]),
                          float(out.penalty[0]), out.terms, reason)
        return self.batch.state[0].astype(np.float32), float(out.reward[0]), bool(reason), False, info

    def _info(self, mean: np.ndarray, cov: np.ndarray, std_scaled: np.ndarray, raw: float, penalty: float,
              terms: dict, reason: str) -> dict[str, Any]:
        var = np.clip(np.diagonal(cov).copy(), 0.0, None)
        info: dict[str, Any] = {
            "mean": np.asarray(mean, dtype=np.float64).copy(), "variance": var, "std": np.sqrt(var),
            "covariance": np.asarray(cov, dtype=np.float64).copy(), "std_scaled": np.asarray(std_scaled).copy(),
            "raw_reward": raw, "uncertainty_penalty": penalty,
            "command": self.batch.command[0].copy(), "time": float(self.batch.time[0]), "termination": reason,
        }
        for key, value in terms.items():
            info[key] = float(value[0])
        return info

    def _pose(self) -> np.ndarray:
        return np.concatenate([[self.batch.time[0]], self.batch.state[0, 6:12], self.batch.setpoints[0]])

    def render(self) -> "np.ndarray | None":
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; use render_mode='rgb_array'")
            return None
        from remus_env.render import render_frame

        return render_frame(np.array(self._history), self.task.setpoint_names)

    def close(self) -> None:
        self._history = []
