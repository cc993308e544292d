"""Closed-loop *control* datasets: an autopilot tracking random set-points, perturbed on its outputs.

:func:`collect_control` records ``episodes`` episodes on
:class:`~remus_env.vector_env.Remus100VectorEnv` s (one vehicle per episode, task ``"free"``; in
chunks of episodes, :func:`control_episodes`, so memory does not grow with ``episodes``). Each
episode follows its own :class:`SetpointSchedule` -- piecewise-constant depth, heading and
propeller set-points -- with :class:`ScheduledAutopilot` on the fins, and adds to the three
commands a random perturbation (:class:`ControlExcitation`) whose amplitude and hold times are
drawn per episode, from gentle to violent (hard-over fins), from fast (a new level every sample)
to slow (20 s holds). A model trained on them sees the vehicle's operating envelope: turns at
full rudder, dives and climbs at the pitch limit, speed changes over the whole propeller range.

Row semantics (the NARX convention; as :func:`remus_env.collect.collect_batch`): the env runs
with ``dt = sample_time`` and integrates internally at ``integration_step`` (0.02 s). The
controller is evaluated once per sample, at the sampled state, and its command is held (ZOH)
until the next sample, so row k is ``(t_k, state at t_k, command applied over [t_k, t_k+1))``;
the command is the saturated one (``env.action_to_physical(env.physical_to_action(demand))``),
with no actuator lag and no sensor noise. ``psi`` is continuous (not wrapped).

Per episode, drawn in this order from ``numpy.random.default_rng(seed)`` (after the domain
randomisation draws, which come first, as in ``collect_batch``):

- the start: depth U(10, 90) m, heading U(-180, 180) deg, propeller U(800, 2000) rpm. The vehicle
  starts at u = :func:`~remus_env.simulator.cruise_speed` of that rpm, level, and runs an
  unrecorded settle phase (``settle_seconds``, 30 s) with the autopilot holding the start
  set-points and no perturbation; the record starts (t = 0) where the settle phase ends.
- the set-point schedule (:meth:`SetpointSchedule.draw`): the start values, then every U(20, 120) s
  a new depth U(5, 95) m, heading = previous heading + U(-180, 180) deg, propeller U(800, 2000) rpm.
  The speed set-point *is* the propeller command (open loop on speed): rpm is what the operator of
  a REMUS sets.
- the perturbation (:meth:`ControlExcitation.draw_perturbation`), per channel (propeller, rudder,
  stern plane): amplitude A (fins U(0.05, 1) x max_fin = 13.6 deg, propeller U(0, 300) rpm), a
  characteristic hold time h log-uniform in [0.5, 20] s, and a waveform: with probability 2/3 an
  amplitude-modulated PRBS (new level every U(0.5, h) s, level +/-A or U(-A, A) with equal odds),
  else a random-phase multisine of 8 frequencies log-uniform in [f/30, f], f = 1 / (2 h), scaled
  to a peak of A. Fins = autopilot output + perturbation, saturated at +/-13.6 deg (hard-over fins
  are intended); propeller = set-point + perturbation, saturated to [0, 2000] rpm.

What this vehicle does at low speed (Prestero's Appendix B model, 7 N positively buoyant): below
about 1250 rpm it has no level trim -- the stern plane saturates, the vehicle pitches nose down,
slows to ~0.15-0.4 m/s and still rises. Episodes at such set-points record that (the model has no
free surface: a negative depth is only a number).

Autopilot at 0.5 s: :class:`~remus_env.collect.DepthHeadingAutopilot`'s gains (tuned at 0.1 s,
1500 rpm) limit-cycle at a 0.5 s hold from 1750 rpm up (period 2 samples, rudder bang-bang,
r +/-0.15 rad/s). :class:`ScheduledAutopilot` keeps those gains at the cruise speed and scales the
fin commands by (u_ref / u)^2 (fin lift goes with u^2), which is stable from 1300 to 2000 rpm at
0.2 and 0.5 s. At 1 s and longer no gains of this law stabilise the open-loop unstable vehicle at
cruise speed, hence :data:`MAX_CONTROL_SAMPLE_TIME`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from . import __version__
from .collect import DepthHeadingAutopilot, DomainRandomization, _progress, check_seed
from .dataset import MAX_SAMPLES, Dataset
from .experiments import MAX_RECORD_SECONDS, check_sample_time, n_samples
from .limits import check_allocation, max_memory
from .params import Remus100Params, provenance, resolve_params
from .signals import Multisine
from .simulator import _lag_constants, cruise_speed, positive_seconds
from .state import PSI, U, Z
from .vector_env import Remus100VectorEnv

#: the largest sample time the autopilot, evaluated once per sample, keeps stable [s]: at 1 s the
#: heading and pitch loops limit-cycle at cruise speed whatever the gains (module docstring)
MAX_CONTROL_SAMPLE_TIME = 0.5

#: the simulator's integration step used by the closed-loop collectors [s]
INTEGRATION_STEP = 0.02

#: unrecorded settle phase before every record [s]
SETTLE_SECONDS = 30.0

#: the surge speed at which :class:`ScheduledAutopilot` uses the base gains: cruise at 1500 rpm [m/s]
REFERENCE_SPEED = cruise_speed(Remus100Params())

DEG = math.pi / 180.0

#: the domain randomisation of ``remus collect --experiment control --randomize``: hydrodynamic
#: coefficients within +/-10 %, a current of up to 0.2 m/s in any horizontal direction
DEFAULT_RANDOMIZATION = DomainRandomization(coefficient_scale=0.1, current_speed=(0.0, 0.2))


@dataclass(frozen=True)
class ScheduledAutopilot(DepthHeadingAutopilot):
    """:class:`~remus_env.collect.DepthHeadingAutopilot` with its fin commands gain-scheduled on speed.

    g = clip((reference_speed / max(u, min_speed))^2, gain_range)
    [delta_r, delta_s] = g * DepthHeadingAutopilot.command(...)

    The fin forces go with u^2, so g keeps the loop gains of the base law (tuned at 1500 rpm) over
    800..2000 rpm: unscheduled, the base gains limit-cycle at a 0.5 s hold from 1750 rpm up.

    :param reference_speed: speed of the base gains [m/s] (1.5436 m/s, cruise at 1500 rpm)
    :param min_speed: speed floor of the schedule [m/s]
    :param gain_range: (min, max) of g
    """

    reference_speed: float = REFERENCE_SPEED
    min_speed: float = 0.3
    gain_range: tuple[float, float] = (0.25, 4.0)

    def gain(self, obs: np.ndarray) -> np.ndarray:
        """The schedule g (n,) at the observations (n, 12)."""
        u = np.maximum(obs[:, U], self.min_speed)
        return np.clip((self.reference_speed / u) ** 2, *self.gain_range)

    def command(self, obs: np.ndarray, ref: np.ndarray, integral: np.ndarray, dt: float) -> np.ndarray:
        """Fin commands (n, 2) [delta_r, delta_s]; updates ``integral`` (n,) in place.

        :param obs: observations (n, 12); :param ref: (n, 2) [depth, heading] references
        :param integral: the depth-error integrals (n,); :param dt: the controller's period [s]
        """
        return super().command(obs, ref, integral, dt) * self.gain(obs)[:, None]

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["gain_range"] = list(self.gain_range)
        return {"type": "ScheduledAutopilot", **d}


def _pair(name: str, value: Any, low: float = 0.0, high: float = math.inf) -> tuple[float, float]:
    """``value`` as (a, b) with low <= a <= b <= high (ValueError naming ``name``)."""
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be a pair (min, max), got {value!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and low <= a <= b <= high):
        raise ValueError(f"{name} must satisfy {low:g} <= min <= max <= {high:g}, got {value!r}")
    return a, b


@dataclass(frozen=True)
class SetpointSchedule:
    """Piecewise-constant set-points: ``depth[j]`` [m], ``heading[j]`` [rad] (continuous, not
    wrapped) and ``rpm[j]`` hold from ``times[j]`` [s] (``times[0] = 0``) to the next time."""

    times: tuple[float, ...]
    depth: tuple[float, ...]
    heading: tuple[float, ...]
    rpm: tuple[float, ...]

    def __call__(self, t: "float | np.ndarray") -> np.ndarray:
        """Set-points [depth, heading, rpm] at time(s) ``t``: (3,) for a float, (len(t), 3) for an array."""
        j = np.searchsorted(np.asarray(self.times), np.asarray(t, dtype=float), side="right") - 1
        j = np.clip(j, 0, len(self.times) - 1)
        return np.stack([np.asarray(self.depth)[j], np.asarray(self.heading)[j], np.asarray(self.rpm)[j]], axis=-1)

    @classmethod
    def draw(cls, rng: np.random.Generator, record_seconds: float, start: Sequence[float],
             excitation: "ControlExcitation") -> "SetpointSchedule":
        """The start set-points, then new ones every U(``setpoint_hold``) s until ``record_seconds``.

        :param rng: the generator
        :param record_seconds: record length [s]
        :param start: [depth, heading, rpm] of the first segment
        :param excitation: the ranges (:class:`ControlExcitation`)
        """
        e = excitation
        times, values = [0.0], [list(map(float, start))]
        t = rng.uniform(*e.setpoint_hold)
        while t < record_seconds:
            psi = values[-1][1] + rng.uniform(-1.0, 1.0) * e.heading_change_deg * DEG
            values.append([rng.uniform(*e.depth_range), psi, rng.uniform(*e.rpm_range)])
            times.append(float(t))
            t += rng.uniform(*e.setpoint_hold)
        depth, heading, rpm = (tuple(float(v[i]) for v in values) for i in range(3))
        return cls(tuple(times), depth, heading, rpm)

    def to_dict(self) -> dict[str, Any]:
        return {"times": list(self.times), "depth": list(self.depth), "heading": list(self.heading),
                "rpm": list(self.rpm), "units": {"times": "s", "depth": "m", "heading": "rad", "rpm": "rpm"}}


@dataclass(frozen=True)
class ControlExcitation:
    """The ranges :func:`collect_control` draws each episode from (see the module docstring).

    :param depth_range: depth set-points [m]
    :param start_depth_range: start depth [m]
    :param rpm_range: propeller set-points and start [rpm], within [0, 2000]
    :param setpoint_hold: how long a set-point holds [s]
    :param heading_change_deg: largest heading set-point change [deg], at most 180
    :param fin_amplitude: perturbation amplitude of each fin, as a fraction of ``max_fin``
    :param rpm_amplitude: perturbation amplitude of the propeller [rpm]
    :param perturbation_hold: range of the characteristic hold time h [s] (log-uniform); the
        shortest hold is its lower end, rounded up to one sample
    :param multisine_probability: chance that a channel's perturbation is a multisine (else an
        amplitude-modulated PRBS)
    :raises ValueError: naming a range that is not (min, max) within its limits
    """

    depth_range: tuple[float, float] = (5.0, 95.0)
    start_depth_range: tuple[float, float] = (10.0, 90.0)
    rpm_range: tuple[float, float] = (800.0, 2000.0)
    setpoint_hold: tuple[float, float] = (20.0, 120.0)
    heading_change_deg: float = 180.0
    fin_amplitude: tuple[float, float] = (0.05, 1.0)
    rpm_amplitude: tuple[float, float] = (0.0, 300.0)
    perturbation_hold: tuple[float, float] = (0.5, 20.0)
    multisine_probability: float = 1.0 / 3.0

    def __post_init__(self) -> None:
        _pair("depth_range", self.depth_range)
        _pair("start_depth_range", self.start_depth_range)
        _pair("rpm_range", self.rpm_range, 0.0, 2000.0)
        if _pair("setpoint_hold", self.setpoint_hold)[0] <= 0:
            raise ValueError(f"setpoint_hold must be positive seconds, got {self.setpoint_hold!r}")
        if not 0.0 <= float(self.heading_change_deg) <= 180.0:
            raise ValueError(f"heading_change_deg must be in [0, 180], got {self.heading_change_deg!r}")
        _pair("fin_amplitude", self.fin_amplitude, 0.0, 10.0)
        _pair("rpm_amplitude", self.rpm_amplitude, 0.0, 2000.0)
        if _pair("perturbation_hold", self.perturbation_hold)[0] <= 0:
            raise ValueError(f"perturbation_hold must be positive seconds, got {self.perturbation_hold!r}")
        if not 0.0 <= float(self.multisine_probability) <= 1.0:
            raise ValueError(f"multisine_probability must be in [0, 1], got {self.multisine_probability!r}")

    def draw_start(self, rng: np.random.Generator) -> np.ndarray:
        """[depth, heading, rpm] of an episode's start."""
        return np.array([rng.uniform(*self.start_depth_range), rng.uniform(-math.pi, math.pi),
                         rng.uniform(*self.rpm_range)])

    def draw_perturbation(self, rng: np.random.Generator, steps: int, sample_time: float,
                          max_fin: float) -> tuple[np.ndarray, dict[str, Any]]:
        """One episode's perturbation: values (steps, 3) [rpm, rad, rad] at t_k = k sample_time and
        its description for the metadata.

        :param rng: the generator
        :param steps: samples in the record
        :param sample_time: [s]
        :param max_fin: the fin limit [rad]
        """
        t = np.arange(steps) * sample_time
        out = np.zeros((steps, 3))
        spec: dict[str, Any] = {}
        amplitudes = (rng.uniform(*self.rpm_amplitude), rng.uniform(*self.fin_amplitude) * max_fin,
                      rng.uniform(*self.fin_amplitude) * max_fin)
        h_lo, h_hi = self.perturbation_hold
        for c, name in enumerate(("propeller", "rudder", "stern")):
            a = float(amplitudes[c])
            h = float(math.exp(rng.uniform(math.log(h_lo), math.log(h_hi))))
            if rng.random() < self.multisine_probability:
                f_hi = 1.0 / (2.0 * h)
                freqs = np.exp(rng.uniform(math.log(f_hi / 30.0), math.log(f_hi), 8))
                sig = Multisine(tuple(freqs), (1.0,) * 8, tuple(rng.uniform(-math.pi, math.pi, 8)))
                x = sig(t)
                peak = float(np.abs(x).max()) or 1.0
                out[:, c] = x * (a / peak)
                spec[name] = {"kind": "multisine", "amplitude": a, "hold": h, "peak_scale": a / peak,
                              "signal": sig.to_dict()}
            else:
                out[:, c] = a * _aprbs(rng, steps, sample_time, h_lo, h)
                spec[name] = {"kind": "aprbs", "amplitude": a, "hold": [h_lo, h],
                              "levels": "+/-amplitude or U(-amplitude, amplitude), equal odds"}
        return out, spec

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}


def _aprbs(rng: np.random.Generator, steps: int, sample_time: float, hold_min: float, hold_max: float) -> np.ndarray:
    """Amplitude-modulated PRBS in [-1, 1] over ``steps`` samples: each level holds U(hold_min,
    hold_max) seconds (rounded to whole samples, at least one) and is +/-1 or U(-1, 1), equal odds."""
    holds = np.maximum(1, np.rint(rng.uniform(hold_min, hold_max, steps) / sample_time)).astype(np.int64)
    binary = rng.random(steps) < 0.5
    levels = np.where(binary, rng.choice([-1.0, 1.0], steps), rng.uniform(-1.0, 1.0, steps))
    k = int(np.searchsorted(np.cumsum(holds), steps)) + 1
    return np.repeat(levels[:k], holds[:k])[:steps]


# ----------------------------------------------------------------------------- the closed loop
@dataclass
class ClosedLoopRecord:
    """What :func:`run_closed_loop` recorded for n vehicles over at most N samples.

    :param states: (N, n, 12) states at t_k
    :param commands: (N, n, 3) applied (saturated) commands held over [t_k, t_k+1)
    :param lengths: (n,) samples recorded per vehicle (shorter after a termination)
    :param ended: per vehicle None or {"time", "reason"} (``"phase": "settle"`` when it ended
        before the record)
    """

    states: np.ndarray
    commands: np.ndarray
    lengths: np.ndarray
    ended: list["dict[str, Any] | None"]


def run_closed_loop(
    env: Remus100VectorEnv,
    pilot: DepthHeadingAutopilot,
    sample_time: float,
    settle_steps: int,
    start: np.ndarray,
    samples: np.ndarray,
    reference: Callable[[int], np.ndarray],
    adjust: "Callable[[int, np.ndarray, np.ndarray], np.ndarray] | None" = None,
    bar: Any = None,
) -> ClosedLoopRecord:
    """Settle, then record n vehicles of ``env`` (whose ``dt`` is ``sample_time``) under ``pilot``.

    Each sample k: demand = [rpm_ref, pilot fins] at the state s_k, ``adjust(k, s_k, demand)``
    (perturbations, scripted rudders), saturation, one env step of ``sample_time`` (ZOH).

    :param env: the vehicles, already reset at their start states
    :param pilot: the fin autopilot (its integral starts at 0 and runs through the settle phase)
    :param sample_time: the controller's and the record's period [s]
    :param settle_steps: unrecorded steps holding ``start`` before t = 0
    :param start: (n, 3) [depth, heading, rpm] references of the settle phase
    :param samples: (n,) samples to record per vehicle (the loop runs to the largest)
    :param reference: k -> (n, 3) [depth, heading, rpm] references at sample k
    :param adjust: k, states (n, 12), demand (n, 3) -> demand, or None
    :param bar: a tqdm bar updated by ``sample_time`` per sample, or None
    """
    n = env.num_envs
    integral = np.zeros(n)
    active = np.ones(n, dtype=bool)
    ended: list["dict[str, Any] | None"] = [None] * n

    def demand_at(state: np.ndarray, ref: np.ndarray) -> np.ndarray:
        fins = pilot.command(state, ref[:, :2], integral, sample_time)
        return np.column_stack([ref[:, 2], fins])

    for s in range(settle_steps):
        _, _, terminated, _, info = env.step(env.physical_to_action(demand_at(env.sim.state, start)))
        for j in np.flatnonzero(terminated & active):
            ended[j] = {"time": float((s + 1 - settle_steps) * sample_time), "reason": str(info["termination"][j]),
                        "phase": "settle"}
        active &= ~terminated
    samples = np.asarray(samples, dtype=np.int64)
    total = int(samples.max())
    states = np.zeros((total, n, 12))
    commands = np.zeros((total, n, 3))
    lengths = np.zeros(n, dtype=np.int64)
    for k in range(total):
        state = env.sim.state.copy()
        demand = demand_at(state, reference(k))
        if adjust is not None:
            demand = adjust(k, state, demand)
        action = env.physical_to_action(demand)
        states[k] = state
        commands[k] = env.action_to_physical(action)  # the saturated demand, as the env applies it
        lengths[active & (k < samples)] = k + 1
        _, _, terminated, _, info = env.step(action)
        for j in np.flatnonzero(terminated & active & (k < samples)):
            ended[j] = {"time": float((k + 1) * sample_time), "reason": str(info["termination"][j])}
        active &= ~terminated
        if bar is not None:
            bar.update(sample_time)
        if not (active & (k + 1 < samples)).any():
            break
    return ClosedLoopRecord(states, commands, lengths, ended)


def check_control_sample_time(sample_time: Any) -> float:
    """``sample_time`` checked for the closed-loop collectors: a whole multiple of 0.1 s
    (:func:`~remus_env.experiments.check_sample_time`) and at most :data:`MAX_CONTROL_SAMPLE_TIME`.

    :raises ValueError: naming the problem
    """
    sample_time = check_sample_time(sample_time)
    if sample_time > MAX_CONTROL_SAMPLE_TIME + 1e-12:
        raise ValueError(f"sample_time {sample_time:g} s is longer than the {MAX_CONTROL_SAMPLE_TIME:g} s a "
                         f"closed-loop record accepts: the autopilot, evaluated once per sample, cannot "
                         f"stabilise the (open-loop unstable) vehicle at longer holds")
    return sample_time


def record_samples(record_seconds: Any, sample_time: float) -> tuple[float, int]:
    """(record_seconds, samples) checked: positive, at most ``MAX_RECORD_SECONDS``, 2 to ``MAX_SAMPLES`` samples."""
    seconds = positive_seconds("record_seconds", record_seconds)
    if seconds > MAX_RECORD_SECONDS:
        raise ValueError(f"record_seconds = {seconds:g} s is longer than the {MAX_RECORD_SECONDS:g} s accepted")
    count = n_samples(seconds, sample_time)
    if count < 2:
        raise ValueError(f"record_seconds {seconds:g} s holds fewer than 2 samples of sample_time {sample_time:g} s")
    if count > MAX_SAMPLES:
        raise ValueError(f"record_seconds {seconds:g} s at sample_time {sample_time:g} s gives {count} samples; "
                         f"at most {MAX_SAMPLES} are accepted")
    return seconds, count


def start_states(params: Sequence[Remus100Params], start: np.ndarray) -> np.ndarray:
    """(n, 12) straight, level states at u = cruise speed of ``start[:, 2]`` rpm, depth ``start[:, 0]``
    and heading ``start[:, 1]`` (the settle phase then trims the vehicle)."""
    s = np.zeros((len(start), 12))
    s[:, U] = [cruise_speed(p, rpm) for p, rpm in zip(params, start[:, 2])]
    s[:, Z] = start[:, 0]
    s[:, PSI] = start[:, 1]
    return s


def record_metadata(name: str, title: str, family: str, mode: str, *, sample_time: float,
                    record_seconds: float, seed: int, params: Remus100Params, current: Any,
                    pilot: DepthHeadingAutopilot, settle_seconds: float,
                    ended: "dict[str, Any] | None", extra: dict[str, Any]) -> dict[str, Any]:
    """The sidecar of a closed-loop record: :func:`remus_env.collect.collect_batch`'s keys plus
    ``family`` and what ``extra`` adds."""
    return {
        "name": name,
        "title": title,
        "family": family,
        "sample_time": sample_time,
        "control_period": sample_time,
        "integration_step": INTEGRATION_STEP,
        "record_seconds": record_seconds,
        "settle_seconds": settle_seconds,
        "mode": mode,
        "controller": pilot.to_dict(),
        "seed": int(seed),
        "params": {"set": params.name, "provenance": provenance(params), "values": params.to_dict()},
        "current": np.asarray(current, dtype=float).tolist(),
        "velocities": "through the water (relative to the current)",
        "sensor_noise": None,
        "actuator_lag": _lag_constants(None).tolist(),
        "commands": "applied actuator values (saturated), held over [t_k, t_k+1)",
        "envelope_checks": False,
        "terminated": ended,
        "package_version": __version__,
        **extra,
    }


def make_dataset(rec: ClosedLoopRecord, i: int, meta: dict[str, Any], sample_time: float) -> Dataset:
    """Vehicle ``i`` of ``rec`` as a :class:`~remus_env.dataset.Dataset` (``demanded`` = ``commands``:
    no actuator lag)."""
    m = int(rec.lengths[i])
    t = np.arange(m) * sample_time
    commands = rec.commands[:m, i].copy()
    states = rec.states[:m, i].copy()
    meta = {**meta, "initial_state": states[0].tolist() if m else None}
    return Dataset(t, commands, states, meta, commands.copy())


# ----------------------------------------------------------------------------- the collector
#: most episodes :func:`control_episodes` simulates together on one vector env (a chunk): memory
#: then grows with the chunk, not with ``episodes``
CHUNK_EPISODES = 256
#: most episodes one collection records (each is a file pair: about 10 kB and a fraction of a
#: second per 600 s episode)
MAX_EPISODES = 100_000
#: memory of one episode besides its samples [bytes]: its metadata, schedule, parameter set
EPISODE_OVERHEAD = 64 * 2 ** 10
#: bytes per recorded sample of one episode: the run's states, commands, perturbation and
#: references, and the dataset's copies (float64)
SAMPLE_BYTES = 8 * (12 + 3 + 3 + 3 + 12 + 3 + 3 + 1)


def collect_control(episodes: int, **kwargs: Any) -> list[Dataset]:
    """Record ``episodes`` closed-loop control episodes (see the module docstring): the list of
    :func:`control_episodes`, whose arguments it takes.

    :returns: one :class:`~remus_env.dataset.Dataset` per episode, named ``control_s{seed}_{i:03d}``
    :raises ValueError: naming the argument and the problem
    """
    return list(control_episodes(episodes, **kwargs))


def control_episodes(
    episodes: int,
    *,
    sample_time: float = 0.5,
    record_seconds: float = 600.0,
    seed: int = 0,
    params: Any = None,
    randomization: "DomainRandomization | None" = None,
    current: "Sequence[float] | None" = None,
    excitation: "ControlExcitation | None" = None,
    autopilot: "DepthHeadingAutopilot | None" = None,
    settle_seconds: float = SETTLE_SECONDS,
    progress: bool = False,
    chunk: "int | None" = None,
) -> Iterator[Dataset]:
    """The ``episodes`` closed-loop control episodes (see the module docstring), one at a time.

    The arguments are checked when this is called; the episodes are then simulated in chunks of
    ``chunk`` vehicles on one vector env each and yielded in order, so the memory held is one
    chunk's whatever ``episodes`` is. The chunk is at most :data:`CHUNK_EPISODES` and fits a
    quarter of the memory budget (:func:`remus_env.limits.max_memory`; one episode must fit it).
    The random draws are those of one batch of every episode (the domain randomisation of every
    episode first, then each episode's start, schedule and perturbation, from one generator), so
    the datasets are the same, bit for bit, whatever the chunk.

    :param episodes: number of episodes (vehicles), an integer in 1..:data:`MAX_EPISODES`
    :param sample_time: sample and controller period [s], a multiple of 0.1 s, at most
        :data:`MAX_CONTROL_SAMPLE_TIME`
    :param record_seconds: record length [s] (samples at 0, dt, ... < record_seconds), at most
        :data:`~remus_env.experiments.MAX_RECORD_SECONDS`, at least 2 samples
    :param seed: an integer >= 0; same seed, same arrays
    :param params: parameter set name / overrides / :class:`~remus_env.params.Remus100Params`
    :param randomization: per-episode :class:`~remus_env.collect.DomainRandomization` (coefficients,
        current), or None; its sensor-noise scale has no effect (no sensor noise here)
    :param current: constant NED current [m/s] for every episode (None: still water; replaced by
        the drawn one under ``randomization``)
    :param excitation: the ranges drawn from (default :class:`ControlExcitation`)
    :param autopilot: the fin autopilot (default :class:`ScheduledAutopilot`)
    :param settle_seconds: unrecorded settle phase at the start set-points [s], >= 0
    :param progress: show a tqdm progress bar over simulated time
    :param chunk: episodes simulated together (default: from the budget, see above)
    :returns: an iterator of one :class:`~remus_env.dataset.Dataset` per episode, named
        ``control_s{seed}_{i:03d}`` (mode ``"control"``); an episode that blew up ends early
        (``meta["terminated"]``)
    :raises ValueError: naming the argument and the problem (when called, before any simulation)
    """
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or not 1 <= episodes <= MAX_EPISODES:
        raise ValueError(f"episodes must be an integer in 1..{MAX_EPISODES}, got {episodes!r}")
    n = int(episodes)
    sample_time = check_control_sample_time(sample_time)
    record_seconds, steps = record_samples(record_seconds, sample_time)
    seed = check_seed(seed)
    settle = _settle_steps(settle_seconds, sample_time)
    if randomization is not None and not isinstance(randomization, DomainRandomization):
        raise ValueError(f"randomization must be a DomainRandomization or None, got {type(randomization).__name__}")
    if isinstance(current, Mapping):
        raise ValueError("collect_control takes a constant current (3 NED components [m/s]); a Gauss-Markov "
                         "current is recorded by remus_env.collect.collect_batch")
    per_episode = EPISODE_OVERHEAD + steps * SAMPLE_BYTES
    check_allocation(per_episode, f"one control episode of {steps} samples", "give a shorter --record-seconds")
    if chunk is None:
        chunk = int(max(1, min(CHUNK_EPISODES, max_memory() // 4 // per_episode)))
    elif isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
    spec = excitation or ControlExcitation()
    pilot = autopilot or ScheduledAutopilot()
    base = resolve_params(params)
    Remus100VectorEnv(num_envs=1, dt=sample_time, integration_step=INTEGRATION_STEP, params=base, task="free",
                      current=current, max_episode_steps=None).close()  # the env's own checks, now
    return _episodes(n, int(chunk), sample_time, record_seconds, steps, seed, settle, base, randomization, current,
                     spec, pilot, progress)


def _episodes(n: int, chunk: int, sample_time: float, record_seconds: float, steps: int, seed: int, settle: int,
              base: Remus100Params, randomization: "DomainRandomization | None", current: "Sequence[float] | None",
              spec: ControlExcitation, pilot: DepthHeadingAutopilot, progress: bool) -> Iterator[Dataset]:
    """The simulation of :func:`control_episodes` (its arguments checked), chunk by chunk."""
    rng = np.random.default_rng(seed)  # the randomisation draws of every episode, in order
    episode_rng = rng  # the per-episode draws, which follow all of them in the same stream
    if randomization is not None:
        episode_rng = np.random.default_rng()
        episode_rng.bit_generator.state = rng.bit_generator.state
        for _ in range(n):
            randomization.draw(episode_rng, base)
    still = np.asarray(current if current is not None else [0.0, 0.0, 0.0], dtype=float)
    chunks = range(0, n, chunk)
    bar = _progress(len(chunks) * steps * sample_time, progress)
    t = np.arange(steps) * sample_time
    for lo in chunks:
        m = min(chunk, n - lo)
        env = Remus100VectorEnv(num_envs=m, dt=sample_time, integration_step=INTEGRATION_STEP, params=base,
                                task="free", current=current, max_episode_steps=None)
        plist = [base] * m
        currents = np.tile(still, (m, 1))
        if randomization is not None:
            for i in range(m):
                plist[i], currents[i], _ = randomization.draw(rng, base)
            env.set_params(plist)
            env.set_current(currents)
        start = np.zeros((m, 3))
        schedules: list[SetpointSchedule] = []
        perturbation = np.zeros((steps, m, 3))
        perturbation_specs = []
        for i in range(m):
            start[i] = spec.draw_start(episode_rng)
            schedules.append(SetpointSchedule.draw(episode_rng, record_seconds, start[i], spec))
            perturbation[:, i], pspec = spec.draw_perturbation(episode_rng, steps, sample_time, plist[i].max_fin)
            perturbation_specs.append(pspec)
        references = np.stack([sch(t) for sch in schedules], axis=1)  # (steps, m, 3)
        env.reset(seed=seed, options={"state": start_states(plist, start),
                                      "command": np.column_stack([start[:, 2], np.zeros((m, 2))])})
        rec = run_closed_loop(env, pilot, sample_time, settle, start, np.full(m, steps),
                              references.__getitem__, _perturbed(perturbation), bar)
        env.close()
        for i in range(m):
            e = lo + i
            extra = {
                "setpoints": schedules[i].to_dict(),
                "start": {"depth": float(start[i, 0]), "heading": float(start[i, 1]), "rpm": float(start[i, 2])},
                "perturbation": perturbation_specs[i],
                "excitation": spec.to_dict(),
                "speed_setpoint": "the propeller command itself [rpm] (no speed loop)",
                "randomization": None if randomization is None else dataclasses.asdict(randomization),
                "episode": e,
                "episodes": n,
            }
            meta = record_metadata(f"control_s{seed}_{e:03d}", f"closed-loop control episode {e + 1} of {n}",
                                   "control", "control", sample_time=sample_time, record_seconds=record_seconds,
                                   seed=seed, params=plist[i], current=currents[i], pilot=pilot,
                                   settle_seconds=settle * sample_time, ended=rec.ended[i], extra=extra)
            yield make_dataset(rec, i, meta, sample_time)
    if bar is not None:
        bar.close()


def _perturbed(perturbation: np.ndarray) -> Callable[[int, np.ndarray, np.ndarray], np.ndarray]:
    """:func:`run_closed_loop`'s ``adjust``: the demand plus sample k's perturbation."""
    return lambda k, state, demand: demand + perturbation[k]


def _settle_steps(settle_seconds: Any, sample_time: float) -> int:
    """Whole samples of the settle phase (``settle_seconds`` >= 0, rounded to samples)."""
    try:
        seconds = float(settle_seconds)
    except (TypeError, ValueError, OverflowError):
        seconds = math.nan
    if not (math.isfinite(seconds) and 0.0 <= seconds <= MAX_RECORD_SECONDS):
        raise ValueError(f"settle_seconds must be a number of seconds in [0, {MAX_RECORD_SECONDS:g}], "
                         f"got {settle_seconds!r}")
    return int(round(seconds / sample_time))
