"""
## Description

The REMUS 100 autonomous underwater vehicle as Prestero (2001) modelled it: a six-degree-of-
freedom, first-principles model with added mass, rigid-body and added-mass Coriolis terms,
quadratic damping, body and fin lift, propeller thrust and torque, and hydrostatics, using
the thesis's Appendix B coefficients (W 299 N, B 306 N). The vehicle is slightly buoyant and,
like the real one, open-loop unstable at cruise (Munk moments): without control it slowly
spirals and porpoises. See ``reference/remus100-model.md`` for every equation and coefficient.

The dynamics are integrated with fixed-step RK4 (internal step ``integration_step``, default
0.02 s) with the command held over each control period ``dt`` (default 0.1 s).

## Action Space

``Box(-1, 1, (3,), float32)``: ``[propeller, rudder, stern plane]``, normalised. Actions outside
[-1, 1] are clipped; NaN or inf raise ``ValueError``. ``env.unwrapped.action_to_physical(a)``
gives ``[rpm, delta_r, delta_s]`` and ``physical_to_action(c)`` inverts it:

| index | action      | physical                                         |
|-------|-------------|--------------------------------------------------|
| 0     | propeller   | rpm = max_rpm (a + 1) / 2, in [0, 2000] rpm      |
| 1     | rudder      | delta_r = 13.6 deg * a (+: nose turns to port)   |
| 2     | stern plane | delta_s = 13.6 deg * a (+: nose down, dives)      |

A cruise command (1500 rpm, fins 0) is ``a = [0.5, 0, 0]``.

## Observation Space

``Box(-3.4e38, 3.4e38, (12,), float32)`` (the float32 range: unbounded in practice, but finite
so that the env checkers do not warn), the state in SI units and radians, NED earth frame, body
axes x forward / y starboard / z down, origin at the centre of buoyancy
(``env.unwrapped.observation_names``):

| index | name  | meaning                          | unit  |
|-------|-------|----------------------------------|-------|
| 0-2   | u v w | body linear velocities           | m/s   |
| 3-5   | p q r | body angular rates               | rad/s |
| 6-8   | x y z | position north, east, down       | m     |
| 9-11  | phi theta psi | roll, pitch, yaw (zyx Euler) | rad |

``psi`` is continuous (not wrapped), so heading can be learned without jumps; wrap it with
``remus_env.tasks.wrap_angle`` if needed. With an ocean current the velocities are through
the water. With ``sensor_noise`` the observation is the state plus Gaussian noise (the
dynamics are not affected).

## Rewards

``task="free"`` (default): 0 (data collection). ``task="depth_heading"``: reward in [-0.05, 1]
for tracking random depth and heading set-points; see :mod:`remus_env.tasks`. The terms are
in ``info`` (``reward_depth``, ``reward_heading``, ``reward_effort``) with the set-points and
errors. The set-points are not in the observation: wrap the env in
:class:`remus_env.wrappers.TaskObservation` to append them.

## Starting State

Straight and level cruise at 10 m depth: u = sqrt(X_prop(1500 rpm) / -Xuu) = 1.5436 m/s, all
other states 0, actuators at the cruise command [1500 rpm, 0, 0]. ``reset_noise_scale`` > 0
perturbs it with seeded noise of that scale (0.1 m/s on u v w, 0.02 rad/s on p q r, 1 m on z,
0.05 rad on phi theta, 0.5 rad on psi). ``reset(options={"state": 12 floats})`` starts at an
exact state and ``options={"command": [rpm, delta_r, delta_s]}`` sets the initial actuators;
the depth-heading task also takes ``"depth_setpoint"`` and ``"heading_setpoint"``.

## Episode End

- Terminated: on a blown-up state (non-finite, speed > 50 m/s, rate > 50 rad/s or pitch >
  85 deg; the observation is then the last finite state), and for ``"depth_heading"`` on
  leaving the envelope: z < 0 (surfaced), z > 100 m, |theta| > 30 deg. ``info["termination"]``
  says why ('' while running).
- Truncated: by ``max_episode_steps`` (1000 steps = 100 s at the default dt, registered).

## Info

Always, at reset and every step: ``"command"`` (applied [rpm, delta_r, delta_s] at the end of
the step, after saturation and lags), ``"time"`` (s), ``"termination"`` (str), plus the task's
keys.

## Arguments

| kwarg | default | meaning |
|---|---|---|
| ``dt`` | 0.1 | control period [s] |
| ``integration_step`` | 0.02 | largest RK4 step [s] |
| ``params`` | None | set name (``"prestero_appendixB"``, ``"prestero_symmetric"``, ``"prestero_table82"``, ``"neutral"``) or dict of overrides, e.g. ``{"B": 299.0}`` or ``{"set": "neutral", "thruster_law": "ariza"}`` |
| ``task`` | ``"free"`` | ``"free"`` or ``"depth_heading"`` |
| ``current`` | None | constant NED current [m/s], 3 values |
| ``sensor_noise`` | None | 12 standard deviations or ``{name: std}`` |
| ``actuator_lag`` | None | off; ``True`` (rpm 1.0 s, fins 0.1 s) or ``{"rpm": T, "rudder": T, "stern": T}`` |
| ``reset_noise_scale`` | 0.0 | scale of the seeded start-state perturbation |
| ``render_mode`` | None | ``"rgb_array"``: track from above, depth over time, attitude |

```python
import gymnasium as gym
import remus_env  # registers the envs
env = gym.make("Remus100-v0", task="depth_heading", params={"B": 299.0})
vec = gym.make_vec("Remus100-v0", num_envs=64, vectorization_mode="vector_entry_point")
```

## Version History

- v0: first release (Prestero 2001 Appendix B, scaled n|n| thruster law).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .simulator import (
    COMMAND_NAMES,
    OBSERVATION_NAMES,
    Remus100Simulator,
    default_state,
)
from .tasks import make_task

#: seeded start-state perturbation per unit of ``reset_noise_scale``
RESET_NOISE = np.array([0.1, 0.1, 0.1, 0.02, 0.02, 0.02, 0.0, 0.0, 1.0, 0.05, 0.05, 0.5])


def action_space() -> spaces.Box:
    """The normalised action space Box(-1, 1, (3,), float32)."""
    return spaces.Box(-1.0, 1.0, (3,), np.float32)


#: observation bound: the whole float32 range. The state is unbounded in principle (position,
#: continuous heading); a finite bound instead of inf keeps both env checkers free of warnings.
OBS_BOUND = float(np.finfo(np.float32).max)


def observation_space() -> spaces.Box:
    """The 12-state observation space, Box(-3.4e38, 3.4e38, (12,), float32): unbounded in practice."""
    return spaces.Box(-OBS_BOUND, OBS_BOUND, (12,), np.float32)


def start_states(sim: Remus100Simulator, rng: np.random.Generator, k: int,
                 noise_scale: float, options: "dict[str, Any] | None") -> np.ndarray:
    """Start states (k, 12): ``options["state"]`` exactly, else the default cruise (perturbed)."""
    if options and options.get("state") is not None:
        s = np.asarray(options["state"], dtype=np.float64)
        if s.shape == (12,):
            s = np.tile(s, (k, 1))
        if s.shape != (k, 12):
            raise ValueError(f"options['state'] must have shape (12,)" + (f" or ({k}, 12)" if k > 1 else "")
                             + f" [u v w p q r x y z phi theta psi], got {np.shape(options['state'])}")
        if not np.isfinite(s).all():
            raise ValueError("options['state'] contains NaN or inf")
        return s
    s = np.tile(default_state(sim.params), (k, 1))
    if noise_scale > 0:
        s += noise_scale * RESET_NOISE * rng.normal(size=(k, 12))
    return s


def start_command(k: int, options: "dict[str, Any] | None") -> "np.ndarray | None":
    """Initial actuator values (k, 3) from ``options["command"]`` or None for cruise."""
    if not options or options.get("command") is None:
        return None
    c = np.asarray(options["command"], dtype=np.float64)
    if c.shape not in ((3,), (k, 3)) or not np.isfinite(c).all():
        raise ValueError(f"options['command'] must be 3 finite values [rpm, delta_r, delta_s], got {options['command']!r}")
    return np.broadcast_to(c, (k, 3)).copy()


class Remus100Env(gym.Env):
    """The REMUS 100 first-principles simulator (``Remus100-v0``); see the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    observation_names = OBSERVATION_NAMES
    command_names = COMMAND_NAMES

    def __init__(
        self,
        dt: float = 0.1,
        integration_step: float = 0.02,
        params: Any = None,
        task: str = "free",
        current: "list[float] | None" = None,
        sensor_noise: Any = None,
        actuator_lag: Any = None,
        reset_noise_scale: float = 0.0,
        render_mode: "str | None" = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.sim = Remus100Simulator(1, dt, integration_step, params, current, sensor_noise, actuator_lag)
        self.task = make_task(task)
        self.dt = float(dt)
        self.reset_noise_scale = float(reset_noise_scale)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": max(1, int(round(1.0 / self.dt)))}
        self.action_space = action_space()
        self.observation_space = observation_space()
        self.setpoints = np.zeros((1, len(self.task.setpoint_names)))
        self._history: list[np.ndarray] = []

    # ----------------------------------------------------------------- API
    @property
    def params(self):
        """The :class:`~remus_env.params.Remus100Params` in use."""
        return self.sim.params

    @property
    def state(self) -> np.ndarray:
        """The exact (noise-free) float64 state, shape (12,)."""
        return self.sim.state[0].copy()

    def action_to_physical(self, action: np.ndarray) -> np.ndarray:
        """Normalised action (3,) or (k, 3) -> [rpm, delta_r, delta_s] (rpm, rad), clipped."""
        return self.sim.action_to_physical(action)

    def physical_to_action(self, command: np.ndarray) -> np.ndarray:
        """[rpm, delta_r, delta_s] -> normalised float32 action (saturated)."""
        return self.sim.physical_to_action(command)

    def task_features(self) -> np.ndarray:
        """The task's error features for the current state (see ``TaskObservation``)."""
        return self.task.features(self.sim.state, self.setpoints)[0]

    # ----------------------------------------------------------------- Env
    def reset(self, *, seed: "int | None" = None, options: "dict[str, Any] | None" = None):
        super().reset(seed=seed)
        state = start_states(self.sim, self.np_random, 1, self.reset_noise_scale, options)
        self.sim.set_state(slice(None), state, start_command(1, options))
        self.setpoints = self.task.sample_setpoints(self.np_random, state, options)
        _, terms = self.task.reward(self.sim.state, np.zeros((1, 3)), self.setpoints)
        self._history = [self._pose()] if self.render_mode else []
        return self.sim.observe(self.np_random)[0], self._info(terms, "")

    def step(self, action: np.ndarray):
        a = np.array(action, dtype=np.float64, ndmin=2)
        if a.shape != (1, 3):
            raise ValueError(f"action must have shape (3,) [propeller, rudder, stern plane], got {np.shape(action)}")
        if not np.isfinite(a).all():
            raise ValueError(f"action contains NaN or inf: {a.ravel().tolist()}")
        blown = self.sim.step_actions(a)  # clips a in place
        reward, terms = self.task.reward(self.sim.state, a, self.setpoints)
        reason = "blown up" if blown[0] else self.task.termination(self.sim.state)[0]
        if self.render_mode:
            self._history.append(self._pose())
        obs = self.sim.observe(self.np_random)[0]
        return obs, float(reward[0]), bool(reason), False, self._info(terms, reason)

    def _info(self, terms: dict, reason: str) -> dict[str, Any]:
        info = {"command": self.sim.act[0].copy(), "time": float(self.sim.time[0]), "termination": reason}
        for key, value in terms.items():
            info[key] = float(value[0])
        return info

    def _pose(self) -> np.ndarray:
        return np.concatenate([[self.sim.time[0]], self.sim.state[0, 6:12], self.setpoints[0]])

    def render(self) -> "np.ndarray | None":
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; use render_mode='rgb_array'")
            return None
        from .render import render_frame

        return render_frame(np.array(self._history), self.task.setpoint_names)

    def close(self) -> None:
        self._history = []
