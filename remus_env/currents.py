"""Ocean currents that vary in time: first-order Gauss-Markov speed, direction and vertical angle.

``Remus100-v0`` (and its vector env) takes ``current=`` as

- ``None`` (still water, the default) or 3 NED components [m/s] (a constant current, as
  before; the vector env also takes (N, 3)), handled by :mod:`remus_env.simulator`;
- a dict ``{"model": "gauss_markov", ...}`` (JSON, validated by :func:`gauss_markov_spec`):
  a current whose speed V_c, horizontal direction beta_c and vertical angle alpha_c each follow
  a first-order Gauss-Markov (Ornstein-Uhlenbeck) process (Fossen, *Handbook of Marine Craft
  Hydrodynamics and Motion Control*, 2011, Sec. 8.3)::

      V_c' + mu V_c = w        (about the mean: (V_c - m)' = -mu (V_c - m) + w)

Keys (defaults in brackets), all numbers, angles in radians:

| key | meaning |
|---|---|
| ``mean_speed`` | stationary mean m of the speed [m/s], in [0, 10] (required) |
| ``mu`` [0.01] | inverse time constant of the speed process [1/s], > 0 |
| ``sigma`` [0.0] | **stationary** standard deviation of the speed [m/s] (not the white-noise intensity) |
| ``speed_range`` [[0, 10]] | bounds on the speed [m/s]; must contain ``mean_speed`` |
| ``direction`` [0.0] | mean direction the water flows *towards*, clockwise from north [rad] |
| ``direction_mu`` [= ``mu``] | inverse time constant of the direction [1/s], > 0 |
| ``direction_sigma`` [0.0] | stationary standard deviation of the direction [rad], at most pi |
| ``vertical_angle`` [0.0] | mean vertical angle alpha_c, positive downwards [rad], in [-pi/2, pi/2] |
| ``vertical_mu`` [= ``mu``] | inverse time constant of the vertical angle [1/s], > 0 |
| ``vertical_sigma`` [0.0] | stationary standard deviation of the vertical angle [rad], at most pi/2 |
| ``vertical_range`` [[-pi/2, pi/2]] | bounds on the vertical angle [rad]; must contain ``vertical_angle`` |

The NED current is ``V_c [cos(alpha_c) cos(beta_c), cos(alpha_c) sin(beta_c), sin(alpha_c)]``
(spherical: its norm is exactly V_c; Fossen's eq. 8.6 places the angles slightly differently,
which matters only for large vertical angles).

Decisions:

- **sigma is the stationary standard deviation** of each process, so the configured mean and
  variance are what a long run shows; the white noise w has the intensity 2 mu sigma^2.
- **Discretisation: the exact exponential of the linear process** over one control period dt
  (the current is held over the period, like the commands)::

      x_{k+1} = m + exp(-mu dt) (x_k - m) + sigma sqrt(1 - exp(-2 mu dt)) n_k,  n_k ~ N(0, 1)

  so the statistics do not depend on dt (lag-k autocorrelation exp(-mu k dt)).
- **Bounded** as Fossen requires: after each update the speed is clipped to ``speed_range``
  and the vertical angle to ``vertical_range`` (the clipped value is the next step's state).
  Bounds several sigmas away from the mean leave the statistics unchanged; a bound near the
  mean biases them (a mean of 0.1 m/s with a sigma of 0.1 m/s is clipped at 0 m/s: its mean
  rises). The direction is an unbounded continuous angle.
- **Each vehicle its own realisation**, from its own generator: at every start a vehicle's
  process is seeded with ``reset(options={"current_seed": s})`` (one integer >= 0, or one per
  vehicle in the vector env) or, without it, with an integer drawn from the env's generator;
  so ``reset(seed=...)`` makes the current reproducible, and the vector env with per-vehicle
  seeds equals single envs with the same seeds. Each process starts drawn from its stationary
  distribution (the statistics hold from t = 0).
- A :class:`~remus_env.simulator.Remus100Simulator` driven without an env (no reset, e.g. a
  planner's model) starts every process at its means with the generator seed 0, the same for
  every vehicle, until :meth:`~remus_env.simulator.Remus100Simulator.start_current` seeds it.
- Datasets: :func:`remus_env.collect.collect_batch` records the current of every sample in
  the optional ``current`` array (n, 3) and the configuration as ``meta["current"]``
  (:mod:`remus_env.dataset`). ``set_current`` (domain randomisation) sets constant currents
  only.
- Updated once per control period, after the integration: ``info["current"]`` (NED [m/s]) is
  the current at ``info["time"]``, held over the next period. The velocities of the state are
  through the water; the current moves the position only (:mod:`remus_env.dynamics`). Its
  slow change between periods (of order sigma sqrt(2 mu) m/s per sqrt(s)) is neglected in the
  relative-velocity dynamics, as in Fossen's and gym-auv-3D's simulators.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping

import numba
import numpy as np

from .numbers import finite_real

GAUSS_MARKOV = "gauss_markov"
#: largest accepted current speed [m/s] (the simulator's ``MAX_CURRENT``)
MAX_SPEED = 10.0
#: largest inverse time constant [1/s]: a time constant of 1 ms, far below any control period
MAX_MU = 1000.0
#: normals drawn at once per vehicle (3 per step): a block of this many steps
BLOCK = 64
DEFAULTS: dict[str, Any] = {
    "mu": 0.01, "sigma": 0.0, "speed_range": [0.0, MAX_SPEED], "direction": 0.0, "direction_mu": None,
    "direction_sigma": 0.0, "vertical_angle": 0.0, "vertical_mu": None, "vertical_sigma": 0.0,
    "vertical_range": [-math.pi / 2, math.pi / 2],
}
KEYS = ("model", "mean_speed", *DEFAULTS)


@dataclass(frozen=True)
class GaussMarkovSpec:
    """A validated Gauss-Markov current (see the module docstring for every field)."""

    mean_speed: float
    mu: float
    sigma: float
    speed_range: tuple[float, float]
    direction: float
    direction_mu: float
    direction_sigma: float
    vertical_angle: float
    vertical_mu: float
    vertical_sigma: float
    vertical_range: tuple[float, float]

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (what datasets record as ``meta["current"]``); :func:`gauss_markov_spec` reads it back."""
        d = asdict(self)
        d["speed_range"] = list(self.speed_range)
        d["vertical_range"] = list(self.vertical_range)
        return {"model": GAUSS_MARKOV, **d}

    @property
    def means(self) -> np.ndarray:
        """(3,) stationary means of [speed, direction, vertical angle]."""
        return np.array([self.mean_speed, self.direction, self.vertical_angle])

    @property
    def sigmas(self) -> np.ndarray:
        """(3,) stationary standard deviations of [speed, direction, vertical angle]."""
        return np.array([self.sigma, self.direction_sigma, self.vertical_sigma])

    @property
    def mus(self) -> np.ndarray:
        """(3,) inverse time constants [1/s] of [speed, direction, vertical angle]."""
        return np.array([self.mu, self.direction_mu, self.vertical_mu])


def _number(key: str, value: Any, low: float, high: float, open_low: bool = False) -> float:
    v = finite_real(value)
    if v is None or v < low or v > high or (open_low and v == low):
        side = f"({low:g}" if open_low else f"[{low:g}"
        raise ValueError(f"current[{key!r}] must be a finite number in {side}, {high:g}], got {value!r}"[:300])
    return v


def _range(key: str, value: Any, low: float, high: float, mean_key: str, mean: float) -> tuple[float, float]:
    try:
        a, b = value
    except (TypeError, ValueError):
        raise ValueError(f"current[{key!r}] must be a pair [min, max], got {value!r}"[:300]) from None
    lo, hi = _number(key, a, low, high), _number(key, b, low, high)
    if not lo <= mean <= hi:
        raise ValueError(f"current[{key!r}] = [{lo:g}, {hi:g}] must contain current[{mean_key!r}] = {mean:g}")
    return lo, hi


def gauss_markov_spec(current: Mapping[str, Any]) -> GaussMarkovSpec:
    """``current={"model": "gauss_markov", ...}`` checked (module docstring).

    :param current: the env's ``current`` kwarg as a dict
    :raises ValueError: naming the key and the problem (an unknown model or key, a missing
        ``mean_speed``, a value out of its range, a range not containing its mean)
    """
    model = current.get("model")
    if model != GAUSS_MARKOV:
        raise ValueError(f"current['model'] must be {GAUSS_MARKOV!r} (or give 3 NED components for a constant "
                         f"current), got {model!r}"[:300])
    unknown = [k for k in current if k not in KEYS]
    if unknown:
        raise ValueError(f"unknown current key(s) {sorted(map(str, unknown))}; a Gauss-Markov current takes {list(KEYS)}")
    if "mean_speed" not in current:
        raise ValueError("current['mean_speed'] is required for a Gauss-Markov current (m/s)")
    c = {**DEFAULTS, **current}
    mean_speed = _number("mean_speed", c["mean_speed"], 0.0, MAX_SPEED)
    mu = _number("mu", c["mu"], 0.0, MAX_MU, open_low=True)
    d_mu = mu if c["direction_mu"] is None else _number("direction_mu", c["direction_mu"], 0.0, MAX_MU, True)
    v_mu = mu if c["vertical_mu"] is None else _number("vertical_mu", c["vertical_mu"], 0.0, MAX_MU, True)
    vertical = _number("vertical_angle", c["vertical_angle"], -math.pi / 2, math.pi / 2)
    return GaussMarkovSpec(
        mean_speed=mean_speed, mu=mu, sigma=_number("sigma", c["sigma"], 0.0, MAX_SPEED),
        speed_range=_range("speed_range", c["speed_range"], 0.0, MAX_SPEED, "mean_speed", mean_speed),
        direction=_number("direction", c["direction"], -1e3, 1e3), direction_mu=d_mu,
        direction_sigma=_number("direction_sigma", c["direction_sigma"], 0.0, math.pi),
        vertical_angle=vertical, vertical_mu=v_mu,
        vertical_sigma=_number("vertical_sigma", c["vertical_sigma"], 0.0, math.pi / 2),
        vertical_range=_range("vertical_range", c["vertical_range"], -math.pi / 2, math.pi / 2, "vertical_angle",
                              vertical))


def ned_velocity(x: np.ndarray) -> np.ndarray:
    """NED current (n, 3) [m/s] of ``x`` (n, 3) = [speed, direction, vertical angle] (module docstring)."""
    speed, beta, alpha = x[:, 0], x[:, 1], x[:, 2]
    ca = np.cos(alpha)
    return np.stack([speed * ca * np.cos(beta), speed * ca * np.sin(beta), speed * np.sin(alpha)], axis=1)


def seeds_option(value: Any, k: int) -> np.ndarray:
    """``options["current_seed"]`` as k integer seeds (one shared value or one per vehicle).

    :raises ValueError: for anything else than integers >= 0 of shape () or (k,)
    """
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):  # pragma: no cover - asarray accepts nearly anything
        a = np.asarray(None)
    ok = a.shape in ((), (k,)) and a.dtype.kind in "iu" and bool(np.all(a >= 0))
    if not ok:
        want = "one integer >= 0" + (f" or {k} of them" if k > 1 else "")
        raise ValueError(f"options['current_seed'] must be {want}, got {value!r}"[:300])
    return np.broadcast_to(a, (k,)).astype(np.uint64)


@numba.njit(cache=True)
def _advance(x, mean, decay, gain, low, high, block, cursor, vel):
    """One period of every vehicle's process (the exact discretisation, then the bounds) from the
    normals ``block[i, cursor[i]]``; writes the NED current into ``vel`` (n, 3)."""
    for i in range(x.shape[0]):
        c = cursor[i]
        for j in range(3):
            v = mean[j] + decay[j] * (x[i, j] - mean[j]) + gain[j] * block[i, c, j]
            x[i, j] = min(high[j], max(low[j], v))
        cursor[i] = c + 1
        ca = math.cos(x[i, 2])
        vel[i, 0] = x[i, 0] * ca * math.cos(x[i, 1])
        vel[i, 1] = x[i, 0] * ca * math.sin(x[i, 1])
        vel[i, 2] = x[i, 0] * math.sin(x[i, 2])


class GaussMarkovCurrent:
    """The Gauss-Markov current of ``n`` vehicles, each its own process and generator.

    :param spec: the validated configuration
    :param n: number of vehicles
    :param dt: update (control) period [s]
    """

    def __init__(self, spec: GaussMarkovSpec, n: int, dt: float) -> None:
        self.spec = spec
        self.n = n
        self.dt = float(dt)
        self._mean = spec.means
        self._decay = np.exp(-spec.mus * self.dt)
        self._gain = spec.sigmas * np.sqrt(-np.expm1(-2.0 * spec.mus * self.dt))
        self._low = np.array([spec.speed_range[0], -np.inf, spec.vertical_range[0]])
        self._high = np.array([spec.speed_range[1], np.inf, spec.vertical_range[1]])
        #: (n, 3) [speed, direction, vertical angle]; starts at the means until :meth:`start`
        self.x = np.tile(self._mean, (n, 1))
        self._gens: list[np.random.Generator] = [np.random.default_rng(0) for _ in range(n)]
        self._block = np.zeros((n, BLOCK, 3))
        self._cursor = np.full(n, BLOCK, dtype=np.int64)  # exhausted: refilled on first use
        self._left = 0  # periods until some vehicle's block runs out
        #: (n, 3) the NED current [m/s] now, updated in place
        self.vel = ned_velocity(self.x)

    def start(self, rows: np.ndarray, seeds: np.ndarray) -> None:
        """(Re)start vehicles ``rows`` with generators seeded by ``seeds`` (k,), each drawn from
        its stationary distribution (clipped to the bounds)."""
        for i, s in zip(np.asarray(rows).tolist(), np.asarray(seeds).tolist()):
            g = np.random.default_rng(int(s))
            self._gens[i] = g
            self.x[i] = np.clip(self._mean + self.spec.sigmas * g.standard_normal(3), self._low, self._high)
            self._cursor[i] = BLOCK
        self.vel[rows] = ned_velocity(self.x[rows])
        self._left = 0

    def advance(self) -> None:
        """One control period: the exact discretisation, then the bounds (module docstring);
        each vehicle's normals come from its generator, :data:`BLOCK` periods at a time."""
        if self._left <= 0:
            empty = np.flatnonzero(self._cursor >= BLOCK)
            for i in empty.tolist():
                self._block[i] = self._gens[i].standard_normal((BLOCK, 3))
            self._cursor[empty] = 0
            self._left = BLOCK - int(self._cursor.max())
        _advance(self.x, self._mean, self._decay, self._gain, self._low, self._high, self._block, self._cursor,
                 self.vel)
        self._left -= 1

    def velocity(self) -> np.ndarray:
        """(n, 3) the NED current [m/s] of every vehicle now (a copy)."""
        return self.vel.copy()
