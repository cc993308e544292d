"""
## Description

The REMUS 100 autonomous underwater vehicle as Prestero (2001) modelled it: a six-degree-of-
freedom, first-principles model with added mass, rigid-body and added-mass Coriolis terms,
quadratic damping, body and fin lift, propeller thrust and torque, and hydrostatics, using
the thesis's Appendix B coefficients (W 299 N, B 306 N). The vehicle is slightly buoyant and,
like the real one, open-loop unstable at cruise (Munk moments): without control it slowly
spirals and porpoises. See ``docs/remus100-model.md`` for every equation and coefficient.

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
:class:`remus_env.wrappers.TaskObservation` to append them. ``task="path_following"``: follow
a 3-D waypoint path (``reset(options={"path": waypoints})`` or a random one from the env's
seed); reward = progress x closeness - effort, cross-track and vertical-track errors, progress
(``along_track``) and the path's geometry in ``info``; ends on leaving the corridor, at the
path's end or outside the envelope (:class:`remus_env.tasks.PathFollowingTask`).

## Starting State

Straight and level cruise at 10 m depth: u = sqrt(X_prop(1500 rpm) / -Xuu) = 1.5436 m/s, all
other states 0, actuators at the cruise command [1500 rpm, 0, 0]. ``reset_noise_scale`` > 0
perturbs it with seeded noise of that scale (0.1 m/s on u v w, 0.02 rad/s on p q r, 1 m on z,
0.05 rad on phi theta, 0.5 rad on psi). ``reset(options={"state": 12 floats})`` starts at an
exact state and ``options={"command": [rpm, delta_r, delta_s]}`` sets the initial actuators;
the depth-heading task also takes ``"depth_setpoint"`` and ``"heading_setpoint"``. ``options``
must be a dict (``TypeError`` otherwise) and unknown keys raise ``ValueError`` naming them.

Parameters are checked when the env is made (``ValueError`` naming the parameter): drag and
added-mass coefficients must be <= 0, thrust coefficients >= 0, masses, inertias and
``thruster_ref_rpm`` > 0, every value finite and at most 1e6 in magnitude, and the mass matrix
positive definite (see :class:`remus_env.params.Remus100Params`).

## Episode End

- Terminated: on a blown-up state (non-finite, speed > 50 m/s, rate > 50 rad/s or pitch >
  85 deg; the observation is then the last finite state), and for ``"depth_heading"`` on
  leaving the envelope: z < 0 (surfaced), z > 100 m, |theta| > 30 deg (``"path_following"``:
  also at the path's end and on leaving its corridor; :mod:`remus_env.tasks`). Whatever the cause, a
  step whose observation is not finite terminates with ``"non-finite observation"`` (its NaN
  entries then read 0, its infinities +/-3.4e38). ``info["termination"]`` says why ('' while
  running).
- Truncated: by ``max_episode_steps`` (1000 steps = 100 s at the default dt, registered).

## Info

Always, at reset and every step: ``"command"`` (applied [rpm, delta_r, delta_s] at the end of
the step, after saturation and lags), ``"time"`` (s), ``"termination"`` (str), ``"current"``
(the NED current [m/s] at that time, held over the next step; zeros in still water), plus the
task's keys. With a Gauss-Markov current, ``reset(options={"current_seed": s})`` seeds its
realisation (else it is drawn from the env's generator).

## Arguments

| kwarg | default | meaning |
|---|---|---|
| ``dt`` | 0.1 | control period [s], at most 60 s |
| ``integration_step`` | 0.02 | largest RK4 step [s], at least ``dt`` / 10 000 |
| ``params`` | None | set name or dict of overrides (below) |
| ``task`` | ``"free"`` | ``"free"``, ``"depth_heading"`` or ``"path_following"`` |
| ``current`` | None | NED current [m/s], 3 values, speed at most 10 m/s; or Gauss-Markov (below) |
| ``sensor_noise`` | None | 12 standard deviations or ``{name: std}`` (at most 10 m/s, 10 rad/s, 1000 m, pi rad) |
| ``actuator_lag`` | None | off; ``True`` (rpm 1.0 s, fins 0.1 s) or ``{"rpm": T, "rudder": T, "stern": T}`` |
| ``reset_noise_scale`` | 0.0 | scale of the seeded start-state perturbation, in [0, 10] |
| ``render_mode`` | None | ``"rgb_array"``: track from above, depth over time, attitude |

``current={"model": "gauss_markov", "mean_speed": 0.3, "mu": 0.01, "sigma": 0.05, ...}``: a
current whose speed, direction and vertical angle vary (:mod:`remus_env.currents`).

``params``: a set name (``"prestero_appendixB"``, ``"prestero_symmetric"``, ``"prestero_table82"``,
``"neutral"``) or a dict of overrides, e.g. ``{"B": 299.0}`` or ``{"set": "neutral", "thruster_law": "ariza"}``.

```python
import gymnasium as gym
import remus_env  # registers the envs
env = gym.make("Remus100-v0", task="depth_heading", params={"B": 299.0})
vec = gym.make_vec("Remus100-v0", num_envs=64, vectorization_mode="vector_entry_point")
```

## Version History

- v0: first release (Prestero 2001 Appendix B, scaled n|n| thruster law).
- v0, 0.2.0 (additions only; nothing 0.1.0 did changes): ``task="path_following"``, the
  Gauss-Markov current, ``info["current"]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .currents import seeds_option
from .numbers import finite_real
from .simulator import Remus100Simulator
from .vehicle_env import (
    OBS_BOUND,
    STATE_OPTIONS,
    SimulatorActions,
    VehicleEnv,
    VehicleStep,
    action_space,
    observation_space,
    start_command,
    state_option,
)

__all__ = ["Remus100Env", "PhysicsVehicles", "RESET_NOISE", "OBS_BOUND", "action_space", "observation_space",
           "start_states", "start_command"]

#: seeded start-state perturbation per unit of ``reset_noise_scale``
RESET_NOISE = np.array([0.1, 0.1, 0.1, 0.02, 0.02, 0.02, 0.0, 0.0, 1.0, 0.05, 0.05, 0.5])


#: largest ``reset_noise_scale``: at 10 the start is perturbed by 1 m/s on u v w, 0.2 rad/s on
#: p q r, 10 m in depth and 0.5 rad in roll and pitch, no longer "near cruise"; beyond it the
#: start states leave the envelope the simulator treats as physical (``BLOW_UP_*``)
MAX_RESET_NOISE_SCALE = 10.0


def reset_noise(scale: Any) -> float:
    """``reset_noise_scale`` checked: a finite number in [0, :data:`MAX_RESET_NOISE_SCALE`].

    :param scale: what the caller gave
    :raises ValueError: naming ``reset_noise_scale`` and the problem
    """
    value = finite_real(scale)
    if value is None:
        raise ValueError(f"reset_noise_scale must be a finite number, got {scale!r}"[:300])
    if not 0.0 <= value <= MAX_RESET_NOISE_SCALE:
        raise ValueError(f"reset_noise_scale must be in [0, {MAX_RESET_NOISE_SCALE:g}], got {scale!r}")
    return value


def start_states(sim: Remus100Simulator, rng: np.random.Generator, k: int,
                 noise_scale: float, options: "Mapping[str, Any] | None") -> np.ndarray:
    """Start states (k, 12): ``options["state"]`` exactly, else the default cruise (perturbed)."""
    s = state_option(k, options)
    if s is not None:
        return s
    s = np.tile(sim.start_state, (k, 1))
    if noise_scale > 0:
        s += noise_scale * RESET_NOISE * rng.normal(size=(k, 12))
    return s


#: the reset option of a Gauss-Markov current: one seed per vehicle (:mod:`remus_env.currents`)
CURRENT_SEED = "current_seed"


@dataclass
class PhysicsStep(VehicleStep):
    """A step of the first-principles backend; ``current`` (n, 3) is the NED current [m/s] after
    it (the simulator's own array, as are ``actions``; the backend refills one report every
    step: valid until the next step)."""

    current: "np.ndarray | None" = None

    def info(self) -> dict:
        """``{"current": (n, 3)}``: the NED current held from ``info["time"]`` on."""
        return {"current": self.current}


class PhysicsVehicles(SimulatorActions):
    """The first-principles backend (a :class:`~remus_env.vehicle_env.VehicleBatch`): ``num``
    vehicles of one :class:`~remus_env.simulator.Remus100Simulator` (``sim``), started at
    :func:`start_states` and ended on a blown-up state.

    With a Gauss-Markov current it also reads the reset option ``"current_seed"`` (one integer
    >= 0, or one per vehicle); without it each started vehicle's process is seeded with an
    integer drawn from the env's generator (after the start states). ``info["current"]`` is
    the NED current [m/s] at ``info["time"]`` (zeros in still water).

    :param reset_noise_scale: scale of the seeded start-state perturbation (:data:`RESET_NOISE`)

    The other arguments are the simulator's (``dt``, ``integration_step``, ``params``,
    ``current``, ``sensor_noise``, ``actuator_lag``).
    """

    def __init__(self, num: int = 1, dt: float = 0.1, integration_step: float = 0.02, params: Any = None,
                 current: Any = None, sensor_noise: Any = None, actuator_lag: Any = None,
                 reset_noise_scale: float = 0.0) -> None:
        self.reset_noise_scale = reset_noise(reset_noise_scale)
        self.sim = Remus100Simulator(num, dt, integration_step, params, current, sensor_noise, actuator_lag)
        self.num = self.sim.n
        self.dt = self.sim.dt
        varying = self.sim.current_process is not None
        self.option_axes: dict[str, Any] = {**STATE_OPTIONS, CURRENT_SEED: 0} if varying else STATE_OPTIONS
        self.observe = self.sim.observe  # type: ignore[method-assign]  # one call less per step
        self._report = PhysicsStep(self.sim._actions, {}, None, self.sim.current)

    @property
    def state(self) -> np.ndarray:
        return self.sim.state

    @property
    def command(self) -> np.ndarray:
        return self.sim.act

    @property
    def time(self) -> np.ndarray:
        return self.sim.time

    def seed(self, rng: np.random.Generator) -> None:
        pass

    def reset(self, rows: np.ndarray, rng: np.random.Generator, options: "Mapping[str, Any] | None") -> np.ndarray:
        k = len(rows)
        states = start_states(self.sim, rng, k, self.reset_noise_scale, options)
        self.sim.set_state(rows, states, start_command(k, options))
        if self.sim.current_process is not None:
            given = None if not options else options.get(CURRENT_SEED)
            seeds = rng.integers(0, 2 ** 63, size=k) if given is None else seeds_option(given, k)
            self.sim.start_current(rows, seeds)
        return states

    def step(self, actions: Any) -> PhysicsStep:
        sim = self.sim
        blown = sim.advance_actions(sim.take_actions(actions))  # raises on NaN / inf, clips in place
        report = self._report  # one report, refilled: it holds the simulator's buffers anyway
        report.failures = {"blown up": sim.blown.copy()} if blown else {}
        report.current = sim.current
        return report

    def observe(self, rng: np.random.Generator) -> np.ndarray:
        return self.sim.observe(rng)

    def start_info(self, rows: "np.ndarray | slice") -> dict:
        return {"current": self.sim.current[rows].copy()}


class Remus100Env(VehicleEnv):
    """The REMUS 100 first-principles simulator (``Remus100-v0``); see the module docstring."""

    def __init__(
        self,
        dt: float = 0.1,
        integration_step: float = 0.02,
        params: Any = None,
        task: str = "free",
        current: Any = None,
        sensor_noise: Any = None,
        actuator_lag: Any = None,
        reset_noise_scale: float = 0.0,
        render_mode: "str | None" = None,
    ) -> None:
        vehicles = PhysicsVehicles(1, dt, integration_step, params, current, sensor_noise, actuator_lag,
                                   reset_noise_scale)
        super().__init__(vehicles, task, render_mode)
        self.physics = vehicles
        self.sim = vehicles.sim

    @property
    def params(self):
        """The :class:`~remus_env.params.Remus100Params` in use."""
        return self.sim.params

    @property
    def reset_noise_scale(self) -> float:
        """Scale of the seeded start-state perturbation."""
        return self.physics.reset_noise_scale
