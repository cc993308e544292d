"""Run excitations on the simulator and record identification datasets.

:func:`collect_batch` is the one driver: it steps a :class:`~remus_env.vector_env.Remus100VectorEnv`
(task ``"free"``: no envelope, only blow-ups end a record) with one experiment per vehicle, holds
each command for ``control_period`` seconds (ZOH) while the simulator integrates at its own
``integration_step``, and point-samples states and applied commands every ``sample_time``.
:func:`collect` is the batch of one.

Modes (recorded in the dataset metadata):

- ``"open"`` (the seed paper): the excitation is the actuator command.
- ``"closed"``: a depth and heading autopilot (:class:`DepthHeadingAutopilot`) holds the initial
  depth and heading with the fins; the fin excitations (minus their hold values) are added to
  the autopilot's output, the propeller excitation is applied directly. The inputs are then
  correlated with past outputs through the feedback; say so when reporting results.

Row k of a dataset holds the state at ``t[k]`` and the actuator values applied from ``t[k]``
on; with lags off these are the saturated commands. 2000 s at 1.5 s gives samples at
0, 1.5, ..., 1999.5 s: 1334 samples (the record covers [0, record_seconds)).

Batch mode with :class:`DomainRandomization` draws, per episode and from the seeded
generator, relative perturbations of the hydrodynamic coefficients, a horizontal current and
sensor noise, and records what was drawn in each dataset.

A current that varies (``current={"model": "gauss_markov", ...}``, :mod:`remus_env.currents`)
gives each vehicle its own realisation (seeded from ``seed``): the datasets then hold the
optional ``current`` array (n, 3), the NED current at each sample time, and ``meta["current"]``
is the configuration (a constant current stays 3 numbers in ``meta["current"]`` and no
array). Domain randomisation of the current (``current_speed``) draws a constant current per
episode, so it cannot be combined with a varying one (``ValueError``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Sequence, TypedDict

import numpy as np

from . import __version__
from .dataset import Dataset, split_dataset
from .experiments import Experiment, check_sample_time, n_samples, paper_experiment
from .params import Remus100Params, provenance, resolve_params
from .simulator import MAX_CURRENT, _lag_constants, _noise_std, positive_seconds
from .state import PHI, PSI, THETA, Q, R, Z
from .tasks import wrap_angle
from .vector_env import Remus100VectorEnv

MODES = ("open", "closed")

#: physical envelope of a REMUS 100 that a dataset's velocities and attitude must stay in:
#: speeds within the vehicle's ~2.5 m/s top speed, angular rates within 0.5 rad/s (29 deg/s;
#: roll 1 rad/s), roll within 45 deg and pitch within 60 deg (the Euler kinematics stay far
#: from their 90 deg singularity). Depth and position are not bounded: the model has no free
#: surface and no depth dependence.
PHYSICAL_ENVELOPE = {"u": (0.0, 2.5), "v": (-1.0, 1.0), "w": (-1.0, 1.0), "p": (-1.0, 1.0),
                     "q": (-0.5, 0.5), "r": (-0.5, 0.5),
                     "phi": (-math.radians(45), math.radians(45)), "theta": (-math.radians(60), math.radians(60))}
_ENVELOPE_COLUMNS = {"u": 0, "v": 1, "w": 2, "p": 3, "q": 4, "r": 5, "phi": PHI, "theta": THETA}


class _Episode(TypedDict):
    """What one vehicle's episode runs with (drawn per episode under domain randomisation)."""

    params: Remus100Params
    current: np.ndarray
    noise: float


def envelope_usage(ds: "Dataset") -> dict[str, float]:
    """How much of :data:`PHYSICAL_ENVELOPE` each channel uses: max over the record of
    x / bound on the side it is closest to (1.0 = at the edge, > 1 = outside)."""
    usage = {}
    for name, (low, high) in PHYSICAL_ENVELOPE.items():
        x = ds.states[:, _ENVELOPE_COLUMNS[name]]
        up = x.max() / high if high > 0 else 0.0
        down = x.min() / low if low < 0 else (1.0 + (low - x.min()) if x.min() < low else 0.0)
        usage[name] = float(max(up, down))
    return usage

#: Appendix B coefficients perturbed by domain randomisation (hydrodynamic, not mass properties)
RANDOMISED_COEFFICIENTS = (
    "Xuu", "Yvv", "Yrr", "Yuv", "Yur", "Zww", "Zqq", "Zuw", "Zuq", "Kpp", "Mww", "Mqq", "Muw",
    "Muq", "Nvv", "Nrr", "Nuv", "Nur", "Yuudr", "Zuuds", "Muuds", "Nuudr",
)


@dataclass(frozen=True)
class DepthHeadingAutopilot:
    """Cascaded depth -> pitch -> stern plane and heading -> rudder autopilot (batched).

    theta_ref = clip(k_z (z - z_ref) + k_i integral(z - z_ref), +/-max_pitch)
    delta_s   = k_theta (theta - theta_ref) + k_q q           (+delta_s: nose down)
    delta_r   = k_psi wrap(psi - psi_ref) + k_r r             (+delta_r: nose to port)

    Gains were tuned on the Appendix B model at 1500 rpm (see ``tests/test_collect.py`` for the
    depth band it holds). The integral term supplies the stern-plane trim the 7 N buoyancy needs.
    """

    k_z: float = 0.08
    k_i: float = 0.002
    max_pitch: float = math.radians(20.0)
    k_theta: float = 2.0
    k_q: float = 2.0
    k_psi: float = 1.0
    k_r: float = 2.0

    def command(self, obs: np.ndarray, ref: np.ndarray, integral: np.ndarray, dt: float) -> np.ndarray:
        """Fin commands (n, 2) [delta_r, delta_s]; updates ``integral`` (n,) in place.

        :param obs: observations (n, 12); :param ref: (n, 2) [depth, heading] references
        """
        e_z = obs[:, Z] - ref[:, 0]
        integral += e_z * dt
        limit = self.max_pitch / max(self.k_i, 1e-12)
        np.clip(integral, -limit, limit, out=integral)  # anti-windup
        theta_ref = np.clip(self.k_z * e_z + self.k_i * integral, -self.max_pitch, self.max_pitch)
        delta_s = self.k_theta * (obs[:, THETA] - theta_ref) + self.k_q * obs[:, Q]
        delta_r = self.k_psi * wrap_angle(obs[:, PSI] - ref[:, 1]) + self.k_r * obs[:, R]
        return np.stack([delta_r, delta_s], axis=1)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "DepthHeadingAutopilot", **dataclasses.asdict(self)}


#: the largest sensor-noise multiplier of :class:`DomainRandomization`
MAX_NOISE_SCALE = 10.0


def _check_range(name: str, value: Any, maximum: float, unit: str) -> None:
    """``value`` must be (min, max) with 0 <= min <= max <= ``maximum`` (ValueError naming ``name``)."""
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be a pair (min, max), got {value!r}") from None
    if not (0.0 <= low <= high <= maximum):
        raise ValueError(f"{name} must satisfy 0 <= min <= max <= {maximum:g}{' ' + unit if unit else ''}, "
                         f"got {value!r}")


@dataclass(frozen=True)
class DomainRandomization:
    """Per-episode randomisation for batch collection.

    :param coefficient_scale: relative half-width s: each of :data:`RANDOMISED_COEFFICIENTS`
        is multiplied by U(1 - s, 1 + s)
    :param current_speed: (min, max) horizontal current speed [m/s], direction uniform
    :param sensor_noise_scale: (min, max) multiplier of the base ``sensor_noise``
    """

    coefficient_scale: float = 0.0
    current_speed: tuple[float, float] = (0.0, 0.0)
    sensor_noise_scale: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self) -> None:
        s = self.coefficient_scale
        if isinstance(s, bool) or not isinstance(s, (int, float, np.integer, np.floating)) or not 0.0 <= s < 1.0:
            raise ValueError(f"coefficient_scale must be in [0, 1) (at 1 a coefficient could change sign), got {s!r}")
        _check_range("current_speed", self.current_speed, MAX_CURRENT, "m/s")
        _check_range("sensor_noise_scale", self.sensor_noise_scale, MAX_NOISE_SCALE, "")

    def draw(self, rng: np.random.Generator, base: Remus100Params) -> tuple[Remus100Params, np.ndarray, float]:
        """(params, NED current, noise multiplier) for one episode."""
        params = base
        if self.coefficient_scale > 0:
            s = self.coefficient_scale
            changes = {k: getattr(base, k) * rng.uniform(1 - s, 1 + s) for k in RANDOMISED_COEFFICIENTS}
            params = base.replace(name=f"{base.name}+randomised", **changes)
        speed = rng.uniform(*self.current_speed)
        beta = rng.uniform(-math.pi, math.pi)
        current = np.array([speed * math.cos(beta), speed * math.sin(beta), 0.0])
        return params, current, float(rng.uniform(*self.sensor_noise_scale))


def check_seed(seed: Any) -> int:
    """``seed`` checked: an integer >= 0 (ValueError otherwise); the check of every collector."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer (numpy's generators refuse negative seeds), got {seed!r}")
    return int(seed)


def collect(experiment: Experiment, **kwargs: Any) -> Dataset:
    """Record one experiment (see :func:`collect_batch` for the keyword arguments)."""
    return collect_batch([experiment], **kwargs)[0]


def paper_halves(number: int, seconds: float, sample_time: float = 1.5) -> tuple[Dataset, Dataset]:
    """(record, its training half): the paper's experiment ``number`` of ``Remus100-v0``,
    ``seconds`` long at ``sample_time``, and its first half (the paper's split)."""
    record = collect(paper_experiment(number, seconds, sample_time))
    return record, split_dataset(record, 0.5)[0]


def collect_batch(
    experiments: Sequence[Experiment],
    *,
    mode: str = "open",
    seed: int = 0,
    params: Any = None,
    current: Any = None,
    sensor_noise: Any = None,
    actuator_lag: Any = None,
    control_period: float = 0.1,
    integration_step: float = 0.02,
    autopilot: "DepthHeadingAutopilot | None" = None,
    randomization: "DomainRandomization | None" = None,
    progress: bool = False,
) -> list[Dataset]:
    """Run ``experiments`` together (one vehicle each) and return one dataset per experiment.

    :param experiments: what to run; they must share ``sample_time``
    :param mode: ``"open"`` or ``"closed"`` (see the module docstring)
    :param seed: seeds sensor noise and randomisation (an integer >= 0); same seed, same arrays (byte for byte)
    :param params: parameter set name / overrides / :class:`Remus100Params`
    :param current: constant NED current [m/s] (3 values), or a Gauss-Markov current (a dict,
        :mod:`remus_env.currents`; recorded as the ``current`` array)
    :param sensor_noise: 12 standard deviations or ``{name: std}`` (added to recorded states)
    :param actuator_lag: as for ``Remus100-v0``
    :param control_period: command update (ZOH) period [s]; ``sample_time`` must be a whole multiple
    :raises ValueError: for an unknown mode or parameter set (the message lists the known ones), a
        negative seed, a sample time that is not a whole multiple of ``control_period``, or any
        argument out of its documented range
    :raises TypeError: when ``experiments`` holds something else than :class:`Experiment`
    :param integration_step: largest RK4 step [s]
    :param autopilot: closed-loop controller (default :class:`DepthHeadingAutopilot`)
    :param randomization: per-episode domain randomisation, or None
    :param progress: show a tqdm progress bar over simulated time
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    seed = check_seed(seed)
    experiments = list(experiments)
    if not experiments:
        raise ValueError("no experiments to collect")
    wrong = [e for e in experiments if not isinstance(e, Experiment)]
    if wrong:
        raise TypeError(f"experiments must be remus_env.experiments.Experiment objects, got {type(wrong[0]).__name__}")
    sample_time = experiments[0].sample_time
    if any(e.sample_time != sample_time for e in experiments):
        raise ValueError("all experiments of a batch must share one sample_time")
    control_period = positive_seconds("control_period", control_period)
    integration_step = positive_seconds("integration_step", integration_step)
    ratio = int(round(check_sample_time(sample_time, control_period) / control_period))
    n = len(experiments)
    rng = np.random.default_rng(seed)
    base = resolve_params(params)
    noise_std = _noise_std(sensor_noise)
    env = Remus100VectorEnv(num_envs=n, dt=control_period, integration_step=integration_step,
                            params=base, task="free", current=current,
                            actuator_lag=actuator_lag, max_episode_steps=None)
    spec = env.sim.current_spec
    if spec is not None and randomization is not None and randomization.current_speed[1] > 0:
        raise ValueError("domain randomisation draws a constant current per episode (current_speed); it cannot be "
                         "combined with a Gauss-Markov current: give current_speed=(0, 0) or a constant current")
    constant = np.zeros(3) if current is None or spec is not None else np.asarray(current, float)
    episode: list[_Episode] = [{"params": base, "current": constant, "noise": 1.0} for _ in range(n)]
    if randomization is not None:
        for ep in episode:
            ep["params"], ep["current"], ep["noise"] = randomization.draw(rng, base)
        env.set_params([ep["params"] for ep in episode])
        if spec is None:
            env.set_current(np.stack([ep["current"] for ep in episode]))
    pilot = autopilot or DepthHeadingAutopilot()
    initial = np.array([e.initial_state for e in experiments], dtype=float)
    env.reset(seed=seed, options={"state": initial, "command": np.stack([e.excitation(0.0) for e in experiments])})
    holds = _hold_values(experiments)
    ref = np.stack([initial[:, Z], initial[:, PSI]], axis=1)
    integral = np.zeros(n)

    n_samples = [n_samples_for(e.record_seconds, sample_time) for e in experiments]
    total_steps = max(n_samples) * ratio
    t_rows: list[list[float]] = [[] for _ in range(n)]
    cmd_rows: list[list[np.ndarray]] = [[] for _ in range(n)]
    dem_rows: list[list[np.ndarray]] = [[] for _ in range(n)]
    state_rows: list[list[np.ndarray]] = [[] for _ in range(n)]
    current_rows: list[list[np.ndarray]] = [[] for _ in range(n)]
    ended: list["dict | None"] = [None] * n
    active = np.ones(n, dtype=bool)
    noise_scale = np.array([ep["noise"] for ep in episode])

    times = np.arange(total_steps) * control_period
    demands = np.stack([e.excitation(times) for e in experiments], axis=1)  # (steps, n, 3)
    bar = _progress(total_steps * control_period, progress)
    for step in range(total_steps):
        t = times[step]
        demand = demands[step].copy()
        if mode == "closed":
            fins = pilot.command(env.sim.state, ref, integral, control_period)
            demand[:, 1:] = fins + (demand[:, 1:] - holds[:, 1:])
        action = env.physical_to_action(demand)
        applied = env.action_to_physical(action)  # saturated demand, as the env applies it
        if step % ratio == 0:
            k = step // ratio
            obs = env.sim.state.copy()
            if noise_std is not None:
                obs += rng.normal(size=obs.shape) * noise_std * noise_scale[:, None]
            for j in np.flatnonzero(active):
                if k < n_samples[j]:
                    t_rows[j].append(k * sample_time)
                    state_rows[j].append(obs[j])
                    current_rows[j].append(env.sim.current[j].copy())
                    dem_rows[j].append(applied[j])
                    # lags off: the command itself; on: the actuator state at t_k
                    cmd_rows[j].append(np.where(env.sim.lag > 0, env.sim.act[j], applied[j]))
        _, _, terminated, _, info = env.step(action)
        for j in np.flatnonzero(terminated & active):
            ended[j] = {"time": float(t + control_period), "reason": str(info["termination"][j])}
            active[j] = False
        if bar is not None and step % ratio == 0:
            bar.update(sample_time)
        if not active.any():
            break
    if bar is not None:
        bar.close()

    datasets = []
    for i, e in enumerate(experiments):
        p = episode[i]["params"]
        meta = {
            "name": e.name,
            "title": e.title,
            "experiment": e.to_dict(),
            "signal": e.excitation.to_dict(),
            "sample_time": sample_time,
            "control_period": control_period,
            "integration_step": integration_step,
            "record_seconds": e.record_seconds,
            "mode": mode,
            "controller": pilot.to_dict() if mode == "closed" else None,
            "references": {"depth": float(ref[i, 0]), "heading": float(ref[i, 1])} if mode == "closed" else None,
            "seed": int(seed),
            "initial_state": list(e.initial_state),
            "params": {"set": p.name, "provenance": provenance(p), "values": p.to_dict()},
            "current": episode[i]["current"].tolist() if spec is None else spec.to_dict(),
            "velocities": "through the water (relative to the current)",
            "sensor_noise": None if noise_std is None else (noise_std * noise_scale[i]).tolist(),
            "actuator_lag": _lag_constants(actuator_lag).tolist(),
            "commands": "applied actuator values (saturated; actuator state when lagged)",
            "envelope_checks": False,
            "randomization": None if randomization is None else dataclasses.asdict(randomization),
            "terminated": ended[i],
            "package_version": __version__,
        }
        datasets.append(Dataset(np.array(t_rows[i], dtype=float), np.array(cmd_rows[i], dtype=float).reshape(-1, 3),
                                np.array(state_rows[i], dtype=float).reshape(-1, 12), meta,
                                np.array(dem_rows[i], dtype=float).reshape(-1, 3),
                                None if spec is None else np.array(current_rows[i], dtype=float).reshape(-1, 3)))
    return datasets


def n_samples_for(record_seconds: float, sample_time: float) -> int:
    """Samples in a record covering [0, record_seconds): ceil(T / dt); 2000 s at 1.5 s -> 1334."""
    return n_samples(record_seconds, sample_time)


def _hold_values(experiments: Sequence[Experiment]) -> np.ndarray:
    """The excitation's rest values (n, 3): value of each signal before it starts (t = -1)."""
    return np.stack([e.excitation(-1.0) for e in experiments])


def _progress(total_seconds: float, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total_seconds, unit="sim s", unit_scale=False, leave=False, disable=None,
                bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]")
