"""
## Description

``Remus100Surrogate-v0``: the REMUS 100 of ``Remus100-v0`` with a *learned* model in place of
the first-principles simulator, behind the same Gymnasium interface, so that the same policy,
planner or script runs on either. The body velocities come from a trained NARX model (any kind of
:mod:`surrogates.registry`: the multi-output GP, its independent / sparse variants, or the RNN1,
RNN2 and GRU networks) at the model's sample time ``dt = model.sample_time`` (1.5 s for the
paper's data); the pose comes from the exact Euler kinematics of the vehicle model integrated
over each interval with RK4 sub-steps of at most 0.1 s, the velocities interpolated linearly
between the previous and the new sample
(:mod:`surrogates.pose`). Every step reports the model's predictive distribution of the new
velocities, so an agent or a planner can see how much the model trusts itself, be penalised
for uncertainty (MOPO-style) or stop where the model no longer knows.

The per-step recursion is :class:`surrogates.propagation.Propagator`, the very code
:func:`surrogates.simulate.simulate` (``remus evaluate``) runs: an episode driven by the
commands of a record from the record's lag window reproduces the free run and its metrics.

Supported models: every kind of :mod:`surrogates.registry`. ``mogp``, ``independent_gp``,
``mogp_pitc`` and ``mogp_fitc`` have a predictive variance (every propagation; Taylor needs an
exact GP); ``rnn1`` (deterministic) and the recurrent ``rnn2`` and ``gru`` (the propagator
carries their hidden state, started from the lag window) report zero variance and run naive only.

The env is :class:`remus_env.vehicle_env.VehicleEnv` -- the plumbing ``Remus100-v0`` runs
(action checks, task, ``info`` layout, rendering) -- over the learned-model backend
:class:`surrogates.surrogate_vehicles.SurrogateBatch` with one vehicle.

## Action Space

``Box(-1, 1, (3,), float32)``, as ``Remus100-v0``: ``[propeller, rudder, stern plane]``,
clipped, mapped by ``env.unwrapped.action_to_physical`` to ``[rpm, delta_r, delta_s]`` (rpm =
2000 (a + 1) / 2, fins 13.6 deg x a). The action is held over one sample interval ``dt``.

## Observation Space

``Box(-3.4e38, 3.4e38, (12,), float32)``, as ``Remus100-v0``: ``[u v w p q r x y z phi theta psi]``
(SI, rad, NED; ``env.unwrapped.observation_names``). The velocities are the predicted mean
(with ``propagation="mc"`` the mean of the particles); the pose is integrated from them.

## Rewards

The tasks of ``Remus100-v0`` (:mod:`remus_env.tasks`, the same code): ``"free"`` (0),
``"depth_heading"`` (in [-0.05, 1], terms in ``info``) or ``"path_following"`` (a 3-D path from
``reset(options={"path": ...})`` or drawn at random). With ``uncertainty_penalty`` lambda > 0
the reward is ``raw_reward - lambda * mean(std_scaled)``, std_scaled being the six predictive
standard deviations in the model's scaled units (each velocity's training range is [-1, 1]);
``info["raw_reward"]`` and ``info["uncertainty_penalty"]`` hold both parts.

## Starting State

Default: straight and level cruise at 10 m depth, u = 1.5436 m/s (``remus_env.simulator.default_state``),
as ``Remus100-v0``, with a steady history (the lag window holds that velocity and the cruise command [1500 rpm, 0, 0]).
``reset(options=...)``:

- ``"state"``: 12 floats, the start state (the lag window is then a steady history at it);
- ``"history"``: a recorded lag window ``{"states": (m, 12)`` or ``"velocities": (m, 6),
  "commands": (m', 3)}``, oldest row first: the last state/velocity row is the current sample
  (the start state; its pose too with ``"states"``), ``commands`` are those held over the
  intervals *before* it (the last row is c_{k-1}); the model needs the last ``output_lags``
  velocity rows and ``input_lags - 1`` command rows (RNN2 / GRU: their ``init_window`` velocity
  rows, no commands). For a record ``ds`` started at sample k:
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
mean is the start velocity and the (co)variances are zero. The networks (RNN1, RNN2, GRU) report
zero (co)variances.

## Arguments

| kwarg | default | meaning |
|---|---|---|
| ``model`` | required | saved model directory (or an already-loaded model object) |
| ``propagation`` | ``"naive"`` | ``"naive"`` (mean feedback), ``"mc"`` (particles), ``"taylor"`` (first order) |
| ``particles`` | 32 | Monte Carlo particles |
| ``task`` | ``"free"`` | ``"free"``, ``"depth_heading"`` or ``"path_following"`` |
| ``uncertainty_penalty`` | 0.0 | lambda of the MOPO-style penalty |
| ``max_std`` | None | terminate when max(std_scaled) exceeds it |
| ``lags`` | None | expected lags (``3`` or ``[3, 3]``): a model trained with others is refused |
| ``dt`` | None | sample time for a model that records none (must agree if it does) |
| ``params`` | None | parameter set of the action mapping and default start (as ``Remus100-v0``) |
| ``feedback`` | ``"latent"`` | uncertainty fed back through the lags: ``"latent"`` or ``"noisy"`` |
| ``render_mode`` | None | ``"rgb_array"``: the picture of ``Remus100-v0`` |
| ``device`` | None | where the model predicts: ``"cpu"``, ``"cuda"`` (:mod:`surrogates.device`); None: CPU |

Errors at ``gym.make``: a missing directory, another schema or version, corrupt files, content
that does not fit together (NaN, infinite or zero hyperparameters or weights, a missing or
degenerate scaler, a bad configuration) (:class:`surrogates.persistence.ModelFileError`, never
another exception); an untrained model or an object of no registered kind,
``command_lags="current"``, other lags than ``lags``, other channels, no sample time, a ``dt``
other than the model's, or a propagation the kind does not have (the message lists those it
has) (``ValueError``). ``reset`` raises ``ValueError`` for a ``history`` with fewer rows than the
model needs or of the wrong shape (the message says which).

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

- v0, 0.1.0: first release.
- v0, 0.2.0 (additions only): the ``greybox`` kind, ``rnn2`` and ``gru`` (stepped
  through their hidden state), ``task="path_following"``, the pose integrated per Monte Carlo
  particle for models with attitude regressors, ``device``.
"""

from __future__ import annotations

from typing import Any

from remus_env.vehicle_env import VehicleEnv

from .surrogate_vehicles import SurrogateBatch


class SurrogateEnv(VehicleEnv):
    """The learned-model REMUS 100 (``Remus100Surrogate-v0``); see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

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
        device: "str | None" = None,
    ) -> None:
        batch = SurrogateBatch(model, 1, propagation, particles, params, uncertainty_penalty, max_std, True, lags, dt,
                               feedback, device=device)
        super().__init__(batch, task, render_mode)
        self.batch = batch
        self.model = batch.model
        self.propagation = propagation
