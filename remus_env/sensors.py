"""A sensor layer: what the vehicle's own instruments would report instead of the true state.

:class:`SensorObservation` wraps a single REMUS env (``Remus100-v0``, ``Remus100Surrogate-v0``
or anything with ``unwrapped.state`` and ``info["time"]``) and replaces its observation by the
readings of four sensors; :class:`SensorSuite` is the same model for a batch of n vehicles
(what the wrapper runs with n = 1, and what a Kalman-filter test can drive directly)::

    env = SensorObservation(gym.make("Remus100-v0", current=[0.1, 0.0, 0.0]), seabed_depth=30.0,
                            sensors={"dvl": {"dropout": 0.1}, "gps": {"rate": 2.0}})

Sensors (defaults in :data:`DEFAULTS`; ``sensors={name: {key: value}}`` overrides them):

- ``depth`` (10 Hz): z [m], read as z + ``bias`` + N(0, ``noise``^2).
- ``dvl`` (5 Hz): the body velocity over the ground ``[u v w]`` [m/s], read as
  v_r + R(Theta)^T V_c + ``bias`` (3 values) + N(0, ``noise``^2); bottom lock only while the
  altitude ``seabed_depth`` - z is within [``min_altitude``, ``max_altitude``]; each ping is
  lost with probability ``dropout``.
- ``ahrs`` (10 Hz): the rates ``[p q r]`` [rad/s] and the attitude ``[phi theta psi]`` [rad], read
  as truth + b + N(0, noise^2) (``rate_noise``, ``attitude_noise``); the biases b start at 0
  at every reset and random-walk, b += ``rate_bias_walk`` (``attitude_bias_walk``)
  sqrt(elapsed) N(0, 1) at every reading, elapsed the seconds since the previous reading, so
  that Var b(t) = walk^2 t.
- ``gps`` (1 Hz): the position ``[x y]`` north, east [m], read as x, y + N(0, ``noise``^2); a
  fix only at the surface (z < ``max_depth``, 0.5 m).

The sea floor is flat at ``seabed_depth`` (default 30 m); it only decides the DVL's bottom
lock (the dynamics know no bottom). The DVL measures over the ground (bottom track): with an
ocean current it is the velocity through the water plus the current in body axes (the current is ``info["current"]`` of
``Remus100-v0``, zeros when the env has none). ``psi`` is continuous, like the state's.

Observation (decisions): a flat ``Box(-3.4e38, 3.4e38, (20,), float32)`` (an MLP policy takes
it as it is), ``wrapper.observation_names`` = :data:`OBSERVATION_NAMES`::

    [depth, dvl_u, dvl_v, dvl_w, imu_p, imu_q, imu_r, ahrs_phi, ahrs_theta, ahrs_psi, gps_x, gps_y,
     depth_fresh, dvl_fresh, ahrs_fresh, gps_fresh, depth_age, dvl_age, ahrs_age, gps_age]

- **Rates and missing readings: the last value is held**, with two flags per sensor rather
  than NaN (NaN is outside every ``Box`` and breaks the env checkers and most learners):
  ``*_fresh`` is 1.0 when the sensor gave a reading at this step and 0.0 otherwise, ``*_age``
  the seconds since its last reading (-1 before the first one, whose held value reads 0). A
  filter takes a reading where ``fresh`` is 1.
- A sensor samples on the env's step grid: it is due at a step whose time has reached its next
  sample time (``1 / rate`` apart from the episode start, a reading at the reset included); a
  sensor faster than the control rate reads at every step. A due DVL ping without bottom lock
  or lost to a dropout, or a due GPS fix under water, gives no reading (``fresh`` 0).
- The true state stays available: ``info["state"]`` (12 float64, ``[u v w p q r x y z phi
  theta psi]``), as do the wrapped env's other ``info`` keys. The wrapped env's own
  observation (and its ``sensor_noise``) is not used.
- The noise is seeded from the env's generator: at every reset (after the wrapped env's) one
  integer is drawn from ``env.unwrapped.np_random`` to seed the sensors' own generator, so
  ``reset(seed=...)`` repeats the readings exactly and the env's draws within the episode are
  those it makes unwrapped.
- Every sensor is always present (a fixed layout); to ignore one, drop its columns.
"""

from __future__ import annotations

import copy
import math
from typing import Any, Mapping

import gymnasium as gym
import numba
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from .numbers import finite_real
from .state import PHI, PSI, THETA, P, U, X, Y, Z

SENSORS = ("depth", "dvl", "ahrs", "gps")
#: the defaults of every sensor (rates [Hz], noise standard deviations, walks per sqrt(s))
DEFAULTS: dict[str, dict[str, Any]] = {
    "depth": {"rate": 10.0, "noise": 0.02, "bias": 0.0},
    "dvl": {"rate": 5.0, "noise": 0.01, "bias": [0.0, 0.0, 0.0], "dropout": 0.02, "min_altitude": 0.5,
            "max_altitude": 30.0},
    "ahrs": {"rate": 10.0, "rate_noise": 0.001, "rate_bias_walk": 1e-4, "attitude_noise": 0.002,
             "attitude_bias_walk": 1e-4},
    "gps": {"rate": 1.0, "noise": 1.5, "max_depth": 0.5},
}
#: the readings' columns, sensor by sensor
CHANNELS = {"depth": ("depth",), "dvl": ("dvl_u", "dvl_v", "dvl_w"),
            "ahrs": ("imu_p", "imu_q", "imu_r", "ahrs_phi", "ahrs_theta", "ahrs_psi"), "gps": ("gps_x", "gps_y")}
READING_NAMES = tuple(name for s in SENSORS for name in CHANNELS[s])
OBSERVATION_NAMES = READING_NAMES + tuple(f"{s}_fresh" for s in SENSORS) + tuple(f"{s}_age" for s in SENSORS)
#: the columns of each sensor within the readings
_COLS = {"depth": slice(0, 1), "dvl": slice(1, 4), "ahrs": slice(4, 10), "gps": slice(10, 12)}
N_READINGS = len(READING_NAMES)
N_OBS = len(OBSERVATION_NAMES)
#: default sea-floor depth [m] (a coastal survey area): the default start (10 m) is 20 m above
#: it, within the DVL's default 30 m range; the DVL keeps lock from the surface to 29.5 m
DEFAULT_SEABED_DEPTH = 30.0
#: largest accepted rate [Hz], noise, bias or walk (in the sensor's units), altitude or depth [m]
MAX_RATE = 1000.0
MAX_VALUE = 1000.0
OBS_BOUND = float(np.finfo(np.float32).max)


def _value(where: str, value: Any, low: float, high: float, size: int = 1) -> np.ndarray:
    """``value`` as ``size`` finite floats in [low, high] (a ValueError naming ``where`` otherwise)."""
    raw = list(value) if size > 1 and isinstance(value, (list, tuple, np.ndarray)) else [value]
    vals = [finite_real(v) for v in raw]
    if len(vals) != size or any(v is None or not low <= v <= high for v in vals):
        what = "a finite number" if size == 1 else f"{size} finite numbers"
        raise ValueError(f"{where} must be {what} in [{low:g}, {high:g}], got {value!r}"[:300])
    return np.array(vals, dtype=float)


def sensor_config(sensors: "Mapping[str, Any] | None") -> dict[str, dict[str, np.ndarray]]:
    """The defaults with ``sensors`` applied, checked: ``{sensor: {key: float array}}``.

    :param sensors: None or ``{sensor name: {key: value}}`` (module docstring)
    :raises ValueError: naming the sensor, the key and the problem
    """
    sensors = {} if sensors is None else sensors
    if not isinstance(sensors, Mapping):
        raise ValueError(f"sensors must be a dict {{sensor: {{key: value}}}}, got {sensors!r}"[:300])
    unknown = [s for s in sensors if s not in SENSORS]
    if unknown:
        raise ValueError(f"unknown sensor(s) {sorted(map(str, unknown))}; the sensors are {list(SENSORS)}")
    out: dict[str, dict[str, np.ndarray]] = {}
    for name in SENSORS:
        given = sensors.get(name) or {}
        if not isinstance(given, Mapping):
            raise ValueError(f"sensors[{name!r}] must be a dict of settings, got {given!r}"[:300])
        bad = [k for k in given if k not in DEFAULTS[name]]
        if bad:
            raise ValueError(f"unknown setting(s) {sorted(map(str, bad))} for sensor {name!r}; it takes "
                             f"{sorted(DEFAULTS[name])}")
        cfg = {**DEFAULTS[name], **given}
        checked = {}
        for key, value in cfg.items():
            where = f"sensors[{name!r}][{key!r}]"
            if key == "rate":
                v = _value(where, value, 0.0, MAX_RATE)
                if v[0] == 0.0:
                    raise ValueError(f"{where} must be > 0 Hz, got {value!r}")
            elif key == "dropout":
                v = _value(where, value, 0.0, 1.0)
            elif key == "bias":
                v = _value(where, value, -MAX_VALUE, MAX_VALUE, 3 if name == "dvl" else 1)
            else:
                v = _value(where, value, 0.0, MAX_VALUE)
            checked[key] = v
        out[name] = checked
    if out["dvl"]["min_altitude"][0] > out["dvl"]["max_altitude"][0]:
        raise ValueError(f"sensors['dvl']: min_altitude {out['dvl']['min_altitude'][0]:g} m is above max_altitude "
                         f"{out['dvl']['max_altitude'][0]:g} m")
    return out


#: normals drawn per vehicle and call: depth 1, DVL 3, AHRS bias walks 6 and noise 6, GPS 2
N_NORMALS = 18


@numba.njit(cache=True)
def _measure(state, time, current, normals, uniforms, prm, period, mem, out):
    """The readings of :meth:`SensorSuite.measure` for every vehicle (in place; ``out`` (n, 20)).

    ``prm``: depth bias, noise; DVL bias (3), noise, dropout, min and max altitude; AHRS rate
    noise, rate walk, attitude noise, attitude walk; GPS noise, max depth; seabed depth (NaN: none).
    ``mem`` (n, 31): the held readings (12), fresh flags (4), times of the last readings (4, NaN:
    none yet), next sample times (4), AHRS biases (6) and the time of the last AHRS reading.
    """
    for i in range(state.shape[0]):
        t = time[i]
        for k in range(4):
            f = t >= mem[i, 20 + k] - 1e-9
            if f:
                mem[i, 20 + k] += (math.floor((t - mem[i, 20 + k]) / period[k] + 1e-9) + 1.0) * period[k]
            mem[i, 12 + k] = 1.0 if f else 0.0
        z = state[i, Z]
        if mem[i, 12] > 0.5:
            mem[i, 0] = z + prm[0] + prm[1] * normals[i, 0]
        if mem[i, 13] > 0.5:
            lock = False
            if not math.isnan(prm[15]):
                altitude = prm[15] - z
                lock = prm[7] <= altitude <= prm[8]
            if uniforms[i] < prm[6]:
                lock = False
            mem[i, 13] = 1.0 if lock else 0.0
            if lock:  # over the ground: through the water plus R^T V_c
                cf, sf = math.cos(state[i, PHI]), math.sin(state[i, PHI])
                ct, st = math.cos(state[i, THETA]), math.sin(state[i, THETA])
                cp, sp = math.cos(state[i, PSI]), math.sin(state[i, PSI])
                cn, ce, cd = current[i, 0], current[i, 1], current[i, 2]
                vb0 = ct * cp * cn + ct * sp * ce - st * cd
                vb1 = (sf * st * cp - cf * sp) * cn + (sf * st * sp + cf * cp) * ce + sf * ct * cd
                vb2 = (cf * st * cp + sf * sp) * cn + (cf * st * sp - sf * cp) * ce + cf * ct * cd
                mem[i, 1] = state[i, U] + vb0 + prm[2] + prm[5] * normals[i, 1]
                mem[i, 2] = state[i, U + 1] + vb1 + prm[3] + prm[5] * normals[i, 2]
                mem[i, 3] = state[i, U + 2] + vb2 + prm[4] + prm[5] * normals[i, 3]
        if mem[i, 14] > 0.5:
            root = math.sqrt(max(t - mem[i, 30], 0.0))
            mem[i, 30] = t
            for j in range(3):
                mem[i, 24 + j] += prm[10] * root * normals[i, 4 + j]
                mem[i, 27 + j] += prm[12] * root * normals[i, 7 + j]
                mem[i, 4 + j] = state[i, P + j] + mem[i, 24 + j] + prm[9] * normals[i, 10 + j]
                mem[i, 7 + j] = state[i, PHI + j] + mem[i, 27 + j] + prm[11] * normals[i, 13 + j]
        if mem[i, 15] > 0.5:
            if z < prm[14]:
                mem[i, 10] = state[i, X] + prm[13] * normals[i, 16]
                mem[i, 11] = state[i, Y] + prm[13] * normals[i, 17]
            else:
                mem[i, 15] = 0.0
        for j in range(12):
            out[i, j] = mem[i, j]
        for k in range(4):
            if mem[i, 12 + k] > 0.5:
                mem[i, 16 + k] = t
            out[i, 12 + k] = mem[i, 12 + k]
            out[i, 16 + k] = -1.0 if math.isnan(mem[i, 16 + k]) else t - mem[i, 16 + k]


def body_from_ned(attitude: np.ndarray, v_ned: np.ndarray) -> np.ndarray:
    """R(Theta)^T v: NED vectors (n, 3) in body axes, for zyx Euler angles ``attitude`` (n, 3)."""
    phi, theta, psi = attitude[:, 0], attitude[:, 1], attitude[:, 2]
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    n, e, d = v_ned[:, 0], v_ned[:, 1], v_ned[:, 2]
    x = ct * cp * n + ct * sp * e - st * d
    y = (sf * st * cp - cf * sp) * n + (sf * st * sp + cf * cp) * e + sf * ct * d
    z = (cf * st * cp + sf * sp) * n + (cf * st * sp - sf * cp) * e + cf * ct * d
    return np.stack([x, y, z], axis=1)


class SensorSuite:
    """The four sensors of n vehicles (module docstring): held readings, flags, AHRS biases.

    :param n: number of vehicles
    :param sensors: overrides of :data:`DEFAULTS` (:func:`sensor_config`)
    :param seabed_depth: depth of a flat sea floor [m] (> 0), or None for no bottom within the
        DVL's range (it never locks)
    """

    def __init__(self, n: int = 1, sensors: "Mapping[str, Any] | None" = None,
                 seabed_depth: "float | None" = DEFAULT_SEABED_DEPTH) -> None:
        self.config = sensor_config(sensors)
        if seabed_depth is None:
            self.seabed_depth = None
        else:
            self.seabed_depth = float(_value("seabed_depth", seabed_depth, 0.0, 1e5)[0])
            if self.seabed_depth == 0.0:
                raise ValueError("seabed_depth must be > 0 m (or None: no bottom in range)")
        self.n = int(n)
        self.period = np.array([1.0 / self.config[s]["rate"][0] for s in SENSORS])
        self._mem = np.zeros((n, 31))  # the kernel's memory, one array (views below)
        #: (n, 12) the held readings
        self.readings = self._mem[:, 0:12]
        #: (n, 4) 1.0 where a sensor read at the last call
        self.fresh = self._mem[:, 12:16]
        #: (n, 4) time of each sensor's last reading (NaN: none yet)
        self.last = self._mem[:, 16:20]
        #: (n, 4) next sample time of each sensor
        self.due = self._mem[:, 20:24]
        #: (n, 6) AHRS biases: rates [p q r], attitude [phi theta psi]
        self.bias = self._mem[:, 24:30]
        self.last[:] = np.nan
        self._still = np.zeros((n, 3))
        c = self.config
        self._params = np.concatenate([
            c["depth"]["bias"], c["depth"]["noise"], c["dvl"]["bias"], c["dvl"]["noise"], c["dvl"]["dropout"],
            c["dvl"]["min_altitude"], c["dvl"]["max_altitude"], c["ahrs"]["rate_noise"], c["ahrs"]["rate_bias_walk"],
            c["ahrs"]["attitude_noise"], c["ahrs"]["attitude_bias_walk"], c["gps"]["noise"], c["gps"]["max_depth"],
            [math.nan if self.seabed_depth is None else self.seabed_depth]])

    def start(self, rows: np.ndarray, time: np.ndarray) -> None:
        """Restart vehicles ``rows`` at ``time`` (k,): nothing read yet, biases 0, every sensor due now."""
        self.readings[rows] = 0.0
        self.fresh[rows] = 0.0
        self.last[rows] = np.nan
        self.due[rows] = np.asarray(time, dtype=float)[:, None]
        self.bias[rows] = 0.0
        self._mem[rows, 30] = time  # the AHRS walk's clock

    def measure(self, state: np.ndarray, time: np.ndarray, current: "np.ndarray | None",
                rng: np.random.Generator) -> np.ndarray:
        """Take the readings due at ``time`` (n,) from the true ``state`` (n, 12) and the NED
        ``current`` (n, 3) or None; returns the observations (n, 20) float32 (module docstring).

        Every call draws the same numbers from ``rng`` (18 normals and one uniform per vehicle,
        due or not), so the draws do not depend on which sensors are due.
        """
        n = self.n
        normals = rng.standard_normal((n, N_NORMALS))
        uniforms = rng.random(n)
        cur = self._still if current is None else np.ascontiguousarray(current, dtype=np.float64)
        out = np.empty((n, N_OBS), dtype=np.float32)
        _measure(np.ascontiguousarray(state, dtype=np.float64), np.ascontiguousarray(time, dtype=np.float64), cur,
                 normals, uniforms, self._params, self.period, self._mem, out)
        return out


def sensor_space() -> spaces.Box:
    """The sensor observation space Box(-3.4e38, 3.4e38, (20,), float32)."""
    return spaces.Box(-OBS_BOUND, OBS_BOUND, (len(OBSERVATION_NAMES),), np.float32)


class SensorObservation(gym.Wrapper, RecordConstructorArgs):
    """A single REMUS env observed through its sensors (module docstring).

    :param env: the env (``unwrapped`` must have ``state``, the exact (12,) state, and
        ``np_random``; ``info`` must hold ``"time"`` and may hold ``"current"``)
    :param sensors: overrides of :data:`DEFAULTS`, ``{sensor: {key: value}}``
    :param seabed_depth: depth of a flat sea floor [m], or None (the DVL never locks)
    """

    observation_names = OBSERVATION_NAMES

    def __init__(self, env: gym.Env, sensors: "Mapping[str, Any] | None" = None,
                 seabed_depth: "float | None" = DEFAULT_SEABED_DEPTH) -> None:
        RecordConstructorArgs.__init__(self, sensors=copy.deepcopy(sensors), seabed_depth=seabed_depth)
        gym.Wrapper.__init__(self, env)
        self.suite = SensorSuite(1, sensors, seabed_depth)
        self.observation_space = sensor_space()
        self._rng = np.random.default_rng(0)
        self._time = np.zeros(1)

    def _observe(self, info: dict) -> tuple[np.ndarray, dict]:
        # the exact state, a float64 copy (VehicleEnv.state)
        truth: Any = self.env.unwrapped.state  # type: ignore[attr-defined]
        state = np.asarray(truth, dtype=np.float64)
        self._time[0] = info["time"]
        current = info.get("current")
        cur = None if current is None else np.asarray(current, dtype=np.float64).reshape(1, 3)
        obs = self.suite.measure(state.reshape(1, 12), self._time, cur, self._rng)
        info["state"] = state
        return obs[0], info

    def reset(self, *, seed: "int | None" = None, options: "dict[str, Any] | None" = None):
        _, info = self.env.reset(seed=seed, options=options)
        self._rng = np.random.default_rng(int(self.env.unwrapped.np_random.integers(0, 2 ** 63)))
        self.suite.start(np.arange(1), np.array([float(info["time"])]))
        return self._observe(info)

    def step(self, action: Any):
        _, reward, terminated, truncated, info = self.env.step(action)
        obs, info = self._observe(info)
        return obs, reward, terminated, truncated, info
