"""A batch of REMUS 100 vehicles: actions, actuators, integration, sensors and blow-up checks.

:class:`Remus100Simulator` is what both Gymnasium envs drive (through the backend
:class:`remus_env.env.PhysicsVehicles` of :mod:`remus_env.vehicle_env`): ``Remus100Env`` is a
batch of one, ``Remus100VectorEnv`` a batch of N. It owns the physical state, maps normalised
actions to physical commands, integrates the dynamics (:func:`remus_env.dynamics.integrate`)
and makes the float32 observations. :func:`blown_up` is the project's one blow-up test (the
surrogate vehicles run it too). Tasks (reward, termination) live in :mod:`remus_env.tasks`;
the state's named indices in :mod:`remus_env.state`.

Action mapping (normalised action ``a`` in [-1, 1]^3, clipped; NaN/inf raise ``ValueError``)::

    rpm     = max_rpm * (a[0] + 1) / 2      in [0, max_rpm]
    delta_r = max_fin * a[1]                in [-max_fin, max_fin]   (+: trailing edge to port, nose to port)
    delta_s = max_fin * a[2]                in [-max_fin, max_fin]   (+: trailing edge down, dives)
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numba
import numpy as np

from .currents import GaussMarkovCurrent, GaussMarkovSpec, gauss_markov_spec
from .dynamics import _FASTMATH, N_ACT, N_STATE, PARALLEL_THRESHOLD, WORK_ROWS, integrate, pack_params, rk4_vehicle, substeps
from .numbers import finite_real
from .params import Remus100Params, resolve_params
from .state import STATE_NAMES, STATE_UNITS, THETA, P, U, Z

OBSERVATION_NAMES = STATE_NAMES
COMMAND_NAMES = ("rpm", "delta_r", "delta_s")
OBSERVATION_UNITS = STATE_UNITS
COMMAND_UNITS = ("rpm", "rad", "rad")

#: a state beyond these magnitudes has blown up: |u,v,w| [m/s], |p,q,r| [rad/s], |phi| [rad]
#: and |theta| [rad] (the Euler kinematics are singular at 90 deg of pitch)
BLOW_UP_SPEED = 50.0
BLOW_UP_RATE = 50.0
BLOW_UP_PITCH = math.radians(85.0)

#: default actuator time constants when ``actuator_lag=True`` [s]: propeller (Fossen's
#: remus100.py, 1.0 s), rudder and stern plane (0.1 s)
DEFAULT_LAGS = {"rpm": 1.0, "rudder": 0.1, "stern": 0.1}

CRUISE_RPM = 1500.0

#: largest accepted ocean-current speed [m/s]: the strongest tidal races run at about 5 m/s
#: (10 knots), four times the REMUS 100's 2.5 m/s top speed; twice that is the limit
MAX_CURRENT = 10.0

#: largest accepted sensor-noise standard deviation per observation: 10 m/s on u v w, 10 rad/s
#: on p q r (both far beyond the blow-up-free envelope), 1000 m on x y z, pi rad on the angles
#: (noise beyond a half turn carries no information). Finite bounds keep the float32
#: observation finite.
MAX_SENSOR_NOISE = np.array([10.0] * 3 + [10.0] * 3 + [1000.0] * 3 + [math.pi] * 3)
DEFAULT_DEPTH = 10.0

#: longest control period ``dt`` [s]
MAX_DT = 60.0
#: most RK4 sub-steps in one control period: ``integration_step`` >= ``dt`` / MAX_SUBSTEPS
#: (one step of one vehicle then costs at most about 10 ms)
MAX_SUBSTEPS = 10_000


@numba.njit(cache=True)
def _all_finite(a):
    """Whether every entry of the 2-D array ``a`` is finite."""
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            if not math.isfinite(a[i, k]):
                return False
    return True


@numba.njit(cache=True)
def _clip_to_command(a, i, max_rpm, max_fin, out):
    """Clip action row ``i`` of ``a`` to [-1, 1] in place and map it to [rpm, delta_r, delta_s] in
    ``out[i]`` (``max_rpm`` and ``max_fin`` that vehicle's)."""
    for k in range(3):
        a[i, k] = min(1.0, max(-1.0, a[i, k]))
    out[i, 0] = 0.5 * (a[i, 0] + 1.0) * max_rpm
    out[i, 1] = a[i, 1] * max_fin
    out[i, 2] = a[i, 2] * max_fin


@numba.njit(cache=True)
def _actions_to_commands(a, max_rpm, max_fin, out):
    """Clip (n, 3) actions to [-1, 1] in place and map them to [rpm, delta_r, delta_s] in ``out``;
    returns False, touching nothing, if any action is NaN or inf."""
    if not _all_finite(a):
        return False
    for i in range(a.shape[0]):
        _clip_to_command(a, i, max_rpm[i], max_fin[i], out)
    return True


@numba.njit(cache=True)
def _blown_row(s, i, before):
    """Whether row ``i`` of the states ``s`` (n, 12) blew up (:func:`blown_up`); if so it is put
    back to ``before`` (12 or more values)."""
    bad = False
    for j in range(12):
        if not math.isfinite(s[i, j]):
            bad = True
    for j in range(3):
        if abs(s[i, U + j]) > BLOW_UP_SPEED or abs(s[i, P + j]) > BLOW_UP_RATE:
            bad = True
    if abs(s[i, THETA]) > BLOW_UP_PITCH:
        bad = True
    if bad:
        for j in range(12):
            s[i, j] = before[j]
    return bad


@numba.njit(cache=True)
def blown_up(s, before, out):
    """The one blow-up test: ``out[i]`` = vehicle i of the (n, 12) states ``s`` blew up
    (non-finite, or beyond the ``BLOW_UP_*`` bounds); such rows of ``s`` are put back to
    ``before`` (n, 12), so that no observation is ever NaN. Returns whether any vehicle did.

    The simulator runs it after every integration (fused into its step kernel), the surrogate
    vehicles after every predicted step (:mod:`surrogates.surrogate_vehicles`).
    """
    any_bad = False
    for i in range(s.shape[0]):
        out[i] = _blown_row(s, i, before[i])
        any_bad |= out[i]
    return any_bad


#: floats per vehicle of the simulator's block (:func:`_views`): actions 3, state 12, actuators 3,
#: command 3, time 1, [max_rpm, max_fin] 2, the RK4 work rows
_PER_VEHICLE = 24 + WORK_ROWS * 15
#: the block's trailing constants: [RK4 step, dt, the 3 actuator time constants, RK4 sub-steps]
_CONSTS = 6


@numba.njit(cache=True, inline="always")
def _views(block, n):
    """The arrays of ``n`` vehicles in the simulator's one float64 block (each C-contiguous, a
    view): actions (n, 3), state (n, 12), actuators (n, 3), command (n, 3), time (n,), ranges
    (n, 2) [max_rpm, max_fin], RK4 work (n, WORK_ROWS, 15) and the :data:`_CONSTS` constants.
    One block, so that the fused step takes one argument for all of them."""
    return (block[0:3 * n].reshape((n, 3)), block[3 * n:15 * n].reshape((n, 12)),
            block[15 * n:18 * n].reshape((n, 3)), block[18 * n:21 * n].reshape((n, 3)), block[21 * n:22 * n],
            block[22 * n:24 * n].reshape((n, 2)), block[24 * n:_PER_VEHICLE * n].reshape((n, WORK_ROWS, 15)),
            block[_PER_VEHICLE * n:])


@numba.njit(cache=True, inline="always", fastmath=_FASTMATH, error_model="numpy")
def _step_one(i, a, ranges, cmd, state, act, coef, Minv, pidx, Vc, consts, n_sub, work, time, blown):
    """One vehicle's whole period: action to command, RK4 (:func:`~remus_env.dynamics.rk4_vehicle`,
    inlined with the integrators' fast-math flags), time, blow-up test against the state before
    (kept in ``work[i, 6]``). The action mapping and the blow-up test are called, not inlined,
    so that they keep their strict arithmetic. ``ranges`` (n, 2) is [max_rpm, max_fin] per
    vehicle, ``consts`` [RK4 step, dt, the 3 actuator time constants, ...]."""
    _clip_to_command(a, i, ranges[i, 0], ranges[i, 1], cmd)
    before = work[i, 6]
    for j in range(12):
        before[j] = state[i, j]
    rk4_vehicle(i, state, act, cmd, coef, Minv, pidx, Vc, consts[2:5], consts[0], n_sub, work)
    time[i] += consts[1]
    blown[i] = _blown_row(state, i, before)


@numba.njit(cache=True, fastmath=_FASTMATH, error_model="numpy")
def _step_serial(block, coef, Minv, pidx, Vc, blown):
    """The fused period of every vehicle (:func:`_step_one`) of the simulator's ``block``
    (:func:`_views`): -1, touching nothing, if any action is NaN or inf, else the number of
    vehicles that blew up (``blown`` (n,) their mask)."""
    a, state, act, cmd, time, ranges, work, consts = _views(block, pidx.shape[0])
    if not _all_finite(a):
        return -1
    n_sub = int(consts[5])
    count = 0
    for i in range(state.shape[0]):
        _step_one(i, a, ranges, cmd, state, act, coef, Minv, pidx, Vc, consts, n_sub, work, time, blown)
        count += blown[i]
    return count


@numba.njit(cache=True, fastmath=_FASTMATH, error_model="numpy", parallel=True)
def _step_parallel(block, coef, Minv, pidx, Vc, blown):
    """:func:`_step_serial` over threads (large batches)."""
    a, state, act, cmd, time, ranges, work, consts = _views(block, pidx.shape[0])
    if not _all_finite(a):
        return -1
    n_sub = int(consts[5])
    count = 0
    for i in numba.prange(state.shape[0]):
        _step_one(i, a, ranges, cmd, state, act, coef, Minv, pidx, Vc, consts, n_sub, work, time, blown)
        count += np.int64(blown[i])
    return count


def _non_finite(a: np.ndarray) -> ValueError:
    values = a.reshape(-1, N_ACT)
    return ValueError(f"action contains NaN or inf: {(values[0] if len(values) == 1 else values).tolist()}")


def cruise_speed(params: Remus100Params, rpm: float = CRUISE_RPM) -> float:
    """Surge-only steady speed sqrt(X_prop(rpm) / -Xuu) [m/s]; 1.5436 m/s at 1500 rpm.

    :param params: the parameters (``Xuu <= 0`` and ``Xprop >= 0`` are checked by
        :class:`~remus_env.params.Remus100Params`)
    :param rpm: propeller speed [rpm]
    :raises ValueError: when there is thrust but no axial drag (``Xuu = 0``): no steady speed
    """
    thrust, _ = params.thrust_torque(rpm)
    thrust = max(thrust, 0.0)
    if thrust == 0.0:
        return 0.0
    if params.Xuu == 0.0:
        raise ValueError(f"parameters {params.name!r}: Xuu = 0 (no axial drag) with a thrust of {thrust:g} N at "
                         f"{rpm:g} rpm has no steady cruise speed; give Xuu < 0 or no thrust (Xprop = 0)")
    return float(math.sqrt(thrust / -params.Xuu))


def default_state(params: Remus100Params, depth: float = DEFAULT_DEPTH) -> np.ndarray:
    """Straight, level cruise at 1500 rpm: u = :func:`cruise_speed`, z = ``depth``, all else 0."""
    s = np.zeros(N_STATE)
    s[U] = cruise_speed(params)
    s[Z] = depth
    return s


def positive_seconds(name: str, value: Any) -> float:
    """``value`` as a float of seconds, checked to be a finite, positive number.

    :param name: the argument's name, for the message
    :param value: what the caller gave
    :raises ValueError: naming ``name`` when ``value`` is not a finite number > 0
    """
    seconds = finite_real(value)
    if seconds is None or seconds <= 0:
        raise ValueError(f"{name} must be a positive, finite number of seconds, got {value!r}"[:300])
    return seconds


def _lag_constants(actuator_lag: Any) -> np.ndarray:
    if actuator_lag is None or actuator_lag is False:
        return np.zeros(N_ACT)
    if actuator_lag is True:
        lag = DEFAULT_LAGS
    elif isinstance(actuator_lag, Mapping):
        unknown = set(actuator_lag) - set(DEFAULT_LAGS)
        if unknown:
            raise ValueError(f"actuator_lag keys must be among {sorted(DEFAULT_LAGS)}, got {sorted(unknown)}")
        lag = {**DEFAULT_LAGS, **actuator_lag}
    else:
        try:
            values = np.asarray(actuator_lag, dtype=float)
        except (TypeError, ValueError, OverflowError):
            values = np.asarray(None)
        if values.shape != (N_ACT,):
            raise ValueError(f"actuator_lag must be a bool, a dict or 3 time constants, got {actuator_lag!r}"[:300])
        lag = dict(zip(DEFAULT_LAGS, values))
    try:
        T = np.array([lag["rpm"], lag["rudder"], lag["stern"]], dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"actuator time constants must be finite numbers >= 0, got {actuator_lag!r}"[:300]) from None
    if not np.all(np.isfinite(T)) or np.any(T < 0):
        raise ValueError(f"actuator time constants must be finite and >= 0, got {T.tolist()}")
    return T


def _noise_std(sensor_noise: Any) -> "np.ndarray | None":
    """The 12 sensor-noise standard deviations of ``sensor_noise`` (None when all are zero).

    :param sensor_noise: None, 12 standard deviations or ``{observation name: std}``; each must
        be finite, >= 0 and at most :data:`MAX_SENSOR_NOISE` (per channel)
    :raises ValueError: naming the channel and the problem
    """
    if sensor_noise is None:
        return None
    if isinstance(sensor_noise, Mapping):
        unknown = set(sensor_noise) - set(OBSERVATION_NAMES)
        if unknown:
            raise ValueError(f"sensor_noise keys must be observation names {OBSERVATION_NAMES}, "
                             f"got {sorted(map(str, unknown))}")
    try:
        if isinstance(sensor_noise, Mapping):
            std = np.array([float(sensor_noise.get(k, 0.0)) for k in OBSERVATION_NAMES])
        else:
            std = np.asarray(sensor_noise, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"sensor_noise must be a dict or 12 standard deviations (numbers), got {sensor_noise!r}") from None
    if std.shape != (N_STATE,):
        raise ValueError(f"sensor_noise must be a dict or 12 standard deviations, got shape {std.shape}")
    if not np.all(np.isfinite(std)) or np.any(std < 0):
        raise ValueError(f"sensor_noise standard deviations must be finite and >= 0, got {std.tolist()}")
    too_big = np.flatnonzero(std > MAX_SENSOR_NOISE)
    if too_big.size:
        j = too_big[0]
        raise ValueError(f"sensor_noise for {OBSERVATION_NAMES[j]!r} is {std[j]:g} {OBSERVATION_UNITS[j]}; at most "
                         f"{MAX_SENSOR_NOISE[j]:g} {OBSERVATION_UNITS[j]} is accepted (limits: "
                         + ", ".join(f"{n} {m:g}" for n, m in zip(OBSERVATION_NAMES, MAX_SENSOR_NOISE)) + ")")
    return std if np.any(std > 0) else None


def _current_vector(current: Any, n: int) -> np.ndarray:
    """The (n, 3) NED current [m/s] of ``current`` (None: still water).

    :param current: None, 3 NED components or (n, 3); each current's speed must be finite and at
        most :data:`MAX_CURRENT`
    :param n: number of vehicles
    :raises ValueError: for a wrong shape, a non-finite value or a speed above the limit
    """
    Vc = np.zeros((n, 3))
    if current is not None:
        try:
            c = np.asarray(current, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"current must be 3 finite NED components [m/s], got {current!r}") from None
        if c.shape not in ((3,), (n, 3)) or not np.all(np.isfinite(c)):
            raise ValueError("current must be 3 finite NED components [m/s]"
                             + (f" or ({n}, 3)" if n > 1 else "") + f", got {current!r}")
        rows = c.reshape(-1, 3)
        speed = float(np.abs(rows).max())  # a component first: 1e300 would overflow the norm
        if speed <= MAX_CURRENT:
            speed = float(np.max(np.linalg.norm(rows, axis=1)))
        if speed > MAX_CURRENT:
            raise ValueError(f"current speed {speed:g} m/s is above the {MAX_CURRENT:g} m/s accepted "
                             f"(twice the strongest tidal currents, four times the REMUS 100's top speed)")
        Vc[:] = c
    return Vc


class Remus100Simulator:
    """``n`` REMUS 100 vehicles integrated together.

    :param num_vehicles: batch size n
    :param dt: control period [s], at most :data:`MAX_DT`; commands are held (ZOH) over it
    :param integration_step: largest internal RK4 step [s] (default 0.02 s), at least
        ``dt`` / :data:`MAX_SUBSTEPS`
    :param params: parameter set name, dict of overrides, or :class:`Remus100Params`
    :param current: constant NED ocean current [m/s] (3 values, or (n, 3)), None, or a
        Gauss-Markov current ``{"model": "gauss_markov", ...}`` (:mod:`remus_env.currents`:
        each vehicle's process starts in :meth:`start_current` and is advanced after every
        period; ``self.current`` is the (n, 3) NED current held over the next period)
    :param sensor_noise: None, 12 standard deviations, or a dict {observation name: std}
    :param actuator_lag: False/None (instantaneous, Prestero), True (:data:`DEFAULT_LAGS`),
        a dict with keys ``rpm``, ``rudder``, ``stern`` or 3 time constants [s]
    """

    def __init__(
        self,
        num_vehicles: int = 1,
        dt: float = 0.1,
        integration_step: float = 0.02,
        params: Any = None,
        current: Any = None,
        sensor_noise: Any = None,
        actuator_lag: Any = None,
    ) -> None:
        if isinstance(num_vehicles, bool) or not isinstance(num_vehicles, (int, np.integer)) or num_vehicles < 1:
            raise ValueError(f"num_vehicles must be an integer >= 1, got {num_vehicles!r}")
        self.n = int(num_vehicles)
        self.dt = positive_seconds("dt", dt)
        if self.dt > MAX_DT:
            raise ValueError(f"dt must be at most {MAX_DT:g} s (one control period), got {dt!r}")
        self.integration_step = positive_seconds("integration_step", integration_step)
        self._n_sub = substeps(self.dt, self.integration_step)
        if self._n_sub > MAX_SUBSTEPS:
            raise ValueError(f"integration_step must be at least dt / {MAX_SUBSTEPS} = {self.dt / MAX_SUBSTEPS:g} s "
                             f"(at most {MAX_SUBSTEPS} RK4 sub-steps per step), got {integration_step!r}")
        self._h = self.dt / self._n_sub
        self.lag = _lag_constants(actuator_lag)
        self.noise_std = _noise_std(sensor_noise)
        #: the Gauss-Markov process (None: a constant current)
        self.current_process: "GaussMarkovCurrent | None" = None
        if isinstance(current, Mapping):
            self.current_process = GaussMarkovCurrent(gauss_markov_spec(current), self.n, self.dt)
            self.current = self.current_process.vel  # updated in place by the process
        else:
            self.current = _current_vector(current, self.n)
        # one float block holds the fused step's arrays (:func:`_views`); the attributes are its views,
        # updated in place, never replaced. The actions buffer is valid until the next step.
        self._block = np.zeros(_PER_VEHICLE * self.n + _CONSTS)
        (self._actions, self.state, self.act, self.command, self.time, self._ranges, self._work,
         self._consts) = _views(self._block, self.n)
        self.set_params([resolve_params(params)])
        self.state[:] = self.start_state
        self.act[:] = [CRUISE_RPM, 0.0, 0.0]
        self.command[:] = self.act
        self._consts[:] = [self._h, self.dt, *self.lag, self._n_sub]
        self._before = np.empty((self.n, N_STATE))
        self._action_shape = (N_ACT,) if self.n == 1 else (self.n, N_ACT)
        #: the blow-up mask of the last step
        self.blown = np.zeros(self.n, dtype=np.bool_)
        self._step_kernel = _step_parallel if self.n >= PARALLEL_THRESHOLD else _step_serial
        self._bind()

    def _bind(self) -> None:
        """The fused step's arguments after the block, gathered once (again whenever
        :meth:`set_params` or :meth:`set_current` replaces an array)."""
        if not hasattr(self, "blown"):  # set_params during __init__: bound at its end
            return
        self._step_args = (self._coef, self._Minv, self._pidx, self.current, self.blown)

    # ------------------------------------------------------------------ parameters
    def set_params(self, params_list: "Sequence[Any]", index: "np.ndarray | None" = None) -> None:
        """Use several parameter sets (domain randomisation): vehicle i gets ``params_list[index[i]]``.

        :param params_list: parameter specs (names, override dicts or :class:`Remus100Params`)
        :param index: (n,) indices into ``params_list``; default ``i % len(params_list)``
        """
        plist = [resolve_params(p) for p in params_list]
        if not plist:
            raise ValueError("params_list is empty")
        self.params_list = plist
        self.params = plist[0]
        #: the default start (:func:`default_state`) of the first parameter set
        self.start_state = default_state(self.params)
        self._coef, self._Minv = pack_params(plist)
        idx = np.arange(self.n) % len(plist) if index is None else np.asarray(index, dtype=np.int64)
        if idx.shape != (self.n,) or idx.min() < 0 or idx.max() >= len(plist):
            raise ValueError(f"index must hold {self.n} indices into params_list")
        self._pidx = np.ascontiguousarray(idx, dtype=np.int64)
        self.max_fin = np.array([p.max_fin for p in plist])[self._pidx]
        self.max_rpm = np.array([p.max_rpm for p in plist])[self._pidx]
        self._ranges[:, 0] = self.max_rpm
        self._ranges[:, 1] = self.max_fin
        self._bind()

    def set_current(self, current: Any) -> None:
        """Set a constant NED current [m/s]: 3 values for all vehicles or an (n, 3) array.

        :raises ValueError: with a Gauss-Markov current (give it as the ``current`` argument)
        """
        if self.current_process is not None or isinstance(current, Mapping):
            raise ValueError("set_current sets a constant current; a Gauss-Markov current is given as the "
                             "simulator's (the env's) current= argument")
        self.current = _current_vector(current, self.n)
        self._bind()

    @property
    def current_spec(self) -> "GaussMarkovSpec | None":
        """The Gauss-Markov configuration, or None for a constant current."""
        return None if self.current_process is None else self.current_process.spec

    def start_current(self, rows: np.ndarray, seeds: np.ndarray) -> None:
        """Restart the Gauss-Markov current of vehicles ``rows`` from generators seeded by ``seeds``
        (k,) (nothing to do for a constant current)."""
        if self.current_process is not None:
            self.current_process.start(rows, seeds)

    # ------------------------------------------------------------------ actions
    def _limits(self, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """(max_rpm, max_fin) broadcastable to ``shape[:-1]``: per vehicle for an (n, 3) batch,
        else those of vehicle 0 (the parameter set of a single env)."""
        if len(shape) == 2 and shape[0] == self.n:
            return self.max_rpm, self.max_fin
        return np.full(shape[:-1], self.max_rpm[0]), np.full(shape[:-1], self.max_fin[0])

    def action_to_physical(self, action: np.ndarray) -> np.ndarray:
        """Normalised action(s) (..., 3) -> physical [rpm, delta_r, delta_s] (clipped to [-1, 1])."""
        a = np.array(action, dtype=np.float64)
        if a.ndim == 0 or a.shape[-1] != N_ACT:
            raise ValueError(f"action must have shape (..., 3) [propeller, rudder, stern plane], got {a.shape}")
        max_rpm, max_fin = self._limits(a.shape)
        flat = a.reshape(-1, N_ACT)
        c = np.empty_like(flat)
        if not _actions_to_commands(flat, np.ravel(max_rpm), np.ravel(max_fin), c):
            raise _non_finite(a)
        return c.reshape(a.shape)

    def physical_to_action(self, command: np.ndarray) -> np.ndarray:
        """Physical command(s) (..., 3) -> normalised float32 action (saturated to the actuator range)."""
        c = np.asarray(command, dtype=np.float64)
        if c.ndim == 0 or c.shape[-1] != N_ACT:
            raise ValueError(f"command must have shape (..., 3) [rpm, delta_r, delta_s], got {c.shape}")
        max_rpm, max_fin = self._limits(c.shape)
        a = np.empty(c.shape)
        a[..., 0] = 2.0 * c[..., 0] / max_rpm - 1.0
        a[..., 1] = c[..., 1] / max_fin
        a[..., 2] = c[..., 2] / max_fin
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def validate_action(self, action: Any, finite: bool = True) -> np.ndarray:
        """Check an (n, 3) action batch (a single vehicle also takes (3,)): shape and, unless
        ``finite=False`` (:meth:`step_actions` checks it anyway), finiteness, with errors naming
        the problem; returns a float64 (n, 3) copy."""
        want = f"({N_ACT},)" if self.n == 1 else f"({self.n}, {N_ACT})"
        try:
            a = np.array(action, dtype=np.float64, ndmin=2)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"action must be numbers of shape {want} [propeller, rudder, stern plane], "
                             f"got {action!r}"[:300]) from None
        if a.shape != (self.n, N_ACT):
            raise ValueError(f"action must have shape {want} [propeller, rudder, stern plane], got {np.shape(action)}")
        if finite and not np.isfinite(a).all():
            raise _non_finite(a)
        return a

    # ------------------------------------------------------------------ state
    def set_state(self, index: np.ndarray, states: np.ndarray, command: "np.ndarray | None" = None) -> None:
        """Place vehicles ``index`` at ``states`` (k, 12) with actuators at ``command`` (k, 3)."""
        self.state[index] = states
        cmd = np.array([CRUISE_RPM, 0.0, 0.0]) if command is None else command
        self.act[index] = cmd
        self.command[index] = cmd
        self.time[index] = 0.0

    def step(self, command: np.ndarray) -> np.ndarray:
        """Hold physical ``command`` (n, 3) for one period; returns a (n,) bool mask of blow-ups.

        Vehicles that blow up (non-finite or beyond the ``BLOW_UP_*`` bounds) are put back at
        their state before the step, so that no observation is ever NaN.
        """
        self.command[:] = command
        return self._advance()

    def step_actions(self, actions: np.ndarray) -> np.ndarray:
        """Like :meth:`step` for normalised float64 ``actions`` (n, 3), clipped in place to [-1, 1]
        (``ValueError``, nothing stepped, if any is NaN or inf)."""
        self.advance_actions(actions)
        return self.blown.copy()

    def take_actions(self, action: Any) -> np.ndarray:
        """``action`` (what :meth:`validate_action` accepts, without the finiteness check, which
        the step does) in the simulator's float64 (n, 3) buffer: no new array for a float array
        of the right shape. The buffer is overwritten by the next call."""
        buf = self._actions
        if type(action) is np.ndarray and action.shape == self._action_shape and action.dtype.kind == "f":
            buf[...] = action
        else:
            buf[...] = self.validate_action(action, finite=False)
        return buf

    def advance_actions(self, actions: np.ndarray) -> int:
        """One period of normalised float64 ``actions`` (n, 3) (best: :meth:`take_actions`'s buffer,
        else copied into it), clipped in place to [-1, 1], in one compiled pass (action check and
        mapping, RK4, time, blow-up test); returns how many vehicles blew up (their mask is
        :attr:`blown`, valid until the next step).

        :raises ValueError: if any action is NaN or inf (nothing is stepped)
        """
        buf = self._actions
        given = actions is not buf
        if given:
            buf[...] = actions
        count = self._step_kernel(self._block, *self._step_args)
        if count < 0:
            raise _non_finite(buf)
        if given:
            actions[...] = buf
        if self.current_process is not None:
            self.current_process.advance()
        return count

    def _advance(self) -> np.ndarray:
        np.copyto(self._before, self.state)
        integrate(self.state, self.act, self.command, self._coef, self._Minv, self._pidx,
                  self.current, self.lag, self.dt, self.integration_step, self._work)
        self.time += self.dt
        if self.current_process is not None:
            self.current_process.advance()
        blown = np.empty(self.n, dtype=np.bool_)
        blown_up(self.state, self._before, blown)
        return blown

    def observe(self, rng: "np.random.Generator | None" = None) -> np.ndarray:
        """float32 observations (n, 12), with sensor noise drawn from ``rng`` if configured."""
        if self.noise_std is None:
            return self.state.astype(np.float32)
        if rng is None:
            raise ValueError("sensor noise needs a generator: observe(rng)")
        noise = rng.normal(size=self.state.shape) * self.noise_std
        return (self.state + noise).astype(np.float32)
