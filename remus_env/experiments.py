"""Excitations and the seed paper's eight identification experiments.

An :class:`Excitation` is three signals (:mod:`remus_env.signals`) in physical units: propeller
[rpm], rudder [rad], stern plane [rad]. An :class:`Experiment` adds the record length, the
sample time and the initial state. :func:`paper_experiment` builds experiments 1..8 of the seed
paper (Table 2) for any record length; :data:`EXPERIMENT_NAMES` lists them.

Protocol (seed paper, ``docs/paper-protocol.md`` sections 2 and 5). The paper gives the
structure -- a chirp for the first half of the record, then a step or a ramp, 2000 s, sampled
every 1.5 s -- and nothing else. Our choices, and why:

- **Chirp**: linear, 0.005 -> 0.1 Hz over the first half (the band of the vehicle's slow
  sway/yaw and heave/pitch motions, well below the 1/3 Hz Nyquist rate of 1.5 s sampling).
  Amplitudes: propeller +/-250 rpm about 1500 rpm; fins +/-8 deg about 0 (below the ~12 deg
  stall angle and the 13.6 deg limit).
- **All surfaces** (4, 8): the three inputs are decorrelated -- rudder up-chirp, stern plane
  down-chirp (0.1 -> 0.005 Hz), propeller over a narrower, lower band (0.003 -> 0.05 Hz) --
  never three identical chirps.
- **Step** (5-8) at half time: propeller -> 1800 rpm; fins -> +10 deg. Beyond the chirp's
  amplitude, as the paper's validation data are "beyond the range of training data".
- **Ramp** (1-4): linear from the chirp centre at half time to the end value at the end:
  propeller 1500 -> 1900 rpm; fins 0 -> +12 deg.
- **Held inputs**: propeller 1500 rpm, fins 0 deg.
- **Initial state**: u = 1.5436 m/s (the surge-only steady speed at 1500 rpm), depth 50 m,
  everything else 0.
- **Open loop** (the paper): the signals are the actuator commands, applied with a zero-order
  hold every ``control_period`` (0.1 s) and point-sampled every 1.5 s.

What open loop means for this vehicle: the Appendix B model is open-loop unstable
(``docs/remus100-model.md`` section 10), so in every experiment the vehicle leaves level
flight within a minute and settles into a descending spiral (pitch 25-45 deg, surge 0.4-1.5 m/s,
depth growing by hundreds of metres; the model has no depth dependence, so the velocities
stay physical). The excitation rides on that motion. ``mode="closed"`` holds depth and heading
with an autopilot instead. docs/results.md reports the envelope each experiment reaches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .dataset import MAX_SAMPLES, check_name
from .params import Remus100Params
from .signals import Chirp, Constant, Ramp, Sequence, Signal, Step, signal_from_dict
from .simulator import cruise_speed, positive_seconds
from .state import U, Z

#: the surge-only steady speed at 1500 rpm, sqrt(3.86 / 1.62) = 1.5436 m/s (Appendix B)
CRUISE_SPEED = cruise_speed(Remus100Params())

DEG = math.pi / 180.0

#: longest record accepted [s]: 500 times the paper's 2000 s (11.6 days). The collector keeps the
#: command of every control period in memory (1e7 periods x 3 float64 = 240 MB per vehicle at the
#: default 0.1 s) besides every sample (at most :data:`remus_env.dataset.MAX_SAMPLES`)
MAX_RECORD_SECONDS = 1.0e6

#: the collector's default control period [s] (:func:`remus_env.collect.collect_batch`): the
#: simulator can only sample the state at the end of a control period, so a sample time must be
#: a whole multiple of it
DEFAULT_CONTROL_PERIOD = 0.1


def _seconds(name: str, value: Any, maximum: float = math.inf) -> float:
    """``value`` as positive, finite seconds (:func:`~remus_env.simulator.positive_seconds`) no
    larger than ``maximum`` (ValueError naming ``name``)."""
    seconds = positive_seconds(name, value)
    if seconds > maximum:
        raise ValueError(f"{name} = {seconds:g} s is longer than the {maximum:g} s accepted")
    return seconds


def check_sample_time(sample_time: Any, control_period: Any = DEFAULT_CONTROL_PERIOD) -> float:
    """``sample_time`` checked: positive, finite and a whole multiple of ``control_period``.

    :param sample_time: the dataset's sample time [s]
    :param control_period: the command (ZOH) period [s]; the state is sampled at its ends
    :raises ValueError: naming the parameter and the problem
    """
    sample_time = _seconds("sample_time", sample_time)
    control_period = _seconds("control_period", control_period)
    ratio = sample_time / control_period
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        k = max(1, round(ratio))
        raise ValueError(f"sample_time {sample_time:g} s must be a whole multiple of the control period "
                         f"{control_period:g} s (the state is sampled at the end of a control period), "
                         f"e.g. {k * control_period:g} s")
    return sample_time
INPUTS = ("propeller", "rudder", "stern")

#: paper Table 2: number -> (name, excited inputs, second-half shape)
EXPERIMENT_NAMES: dict[int, str] = {
    1: "chirp+ramp propeller",
    2: "chirp+ramp rudder",
    3: "chirp+ramp stern plane",
    4: "chirp+ramp all surfaces",
    5: "chirp+step propeller",
    6: "chirp+step rudder",
    7: "chirp+step stern plane",
    8: "chirp+step all surfaces",
}

#: our protocol choices (see the module docstring); recorded in every dataset's metadata
PROTOCOL: dict[str, Any] = {
    "hold": {"propeller": 1500.0, "rudder": 0.0, "stern": 0.0},
    "chirp": {
        "method": "linear",
        "band_hz": [0.005, 0.1],
        "amplitude": {"propeller": 250.0, "rudder": 8.0 * DEG, "stern": 8.0 * DEG},
        "per_input_all_surfaces": {"propeller": [0.003, 0.05], "rudder": [0.005, 0.1], "stern": [0.1, 0.005]},
    },
    "step": {"propeller": 1800.0, "rudder": 10.0 * DEG, "stern": 10.0 * DEG},
    "ramp_end": {"propeller": 1900.0, "rudder": 12.0 * DEG, "stern": 12.0 * DEG},
    "initial_depth": 50.0,
    "sample_time": 1.5,
    "record_seconds": 2000.0,
}


@dataclass(frozen=True)
class Excitation:
    """Physical command signals: propeller [rpm], rudder [rad], stern plane [rad]."""

    propeller: Signal = field(default_factory=lambda: Constant(1500.0))
    rudder: Signal = field(default_factory=lambda: Constant(0.0))
    stern: Signal = field(default_factory=lambda: Constant(0.0))

    def __call__(self, t: "float | np.ndarray") -> np.ndarray:
        """Commands at time(s) ``t``: shape (3,) for a float, (len(t), 3) for an array."""
        values = [np.asarray(sig(t), dtype=np.float64) for sig in (self.propeller, self.rudder, self.stern)]
        return np.stack(values, axis=-1)

    def to_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name).to_dict() for name in INPUTS}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Excitation":
        unknown = set(d) - set(INPUTS)
        if unknown:
            raise ValueError(f"excitation has unknown inputs {sorted(unknown)}; expected {INPUTS}")
        return cls(**{name: signal_from_dict(d[name]) for name in INPUTS if name in d})


@dataclass(frozen=True)
class Experiment:
    """An identification run: what to apply, for how long, sampled how often, from where.

    :param name: file-friendly name, e.g. ``"exp4_chirp_ramp_all"``
    :param title: the paper's name, e.g. ``"chirp+ramp all surfaces"``
    :param excitation: the command signals
    :param record_seconds: length of the record [s]
    :param sample_time: dataset sample time [s]
    :param initial_state: 12-state at t = 0
    :param number: paper experiment number (1..8) or 0 for a custom one
    """

    name: str
    title: str
    excitation: Excitation
    record_seconds: float = 2000.0
    sample_time: float = 1.5
    initial_state: tuple[float, ...] = (CRUISE_SPEED, 0, 0, 0, 0, 0, 0, 0, 50.0, 0, 0, 0)
    number: int = 0

    def __post_init__(self) -> None:
        check_name(self.name, f"experiment {self.name!r}")
        record = _seconds("record_seconds", self.record_seconds, MAX_RECORD_SECONDS)
        dt = _seconds("sample_time", self.sample_time)
        if n_samples(record, dt) > MAX_SAMPLES:
            raise ValueError(f"record_seconds {record:g} s at sample_time {dt:g} s gives {n_samples(record, dt)} "
                             f"samples; at most {MAX_SAMPLES} are accepted")
        try:
            state = np.asarray(self.initial_state, dtype=float)
        except (TypeError, ValueError, OverflowError):
            state = np.full(0, np.nan)
        if state.shape != (12,) or not np.isfinite(state).all():
            raise ValueError(f"initial_state must be 12 finite numbers, got {self.initial_state!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "title": self.title, "number": self.number,
                "record_seconds": self.record_seconds, "sample_time": self.sample_time,
                "initial_state": list(self.initial_state), "excitation": self.excitation.to_dict()}


def _chirp(inp: str, half: float, band: "list[float] | None" = None) -> Chirp:
    c = PROTOCOL["chirp"]
    f0, f1 = band or c["band_hz"]
    return Chirp(amplitude=c["amplitude"][inp], f0=f0, f1=f1, duration=half,
                 offset=PROTOCOL["hold"][inp], start=0.0, method=c["method"])


def excitation_for(inputs: "tuple[str, ...]", shape: str, record_seconds: float) -> Excitation:
    """Chirp over the first half on ``inputs``, then ``shape`` ("step" or "ramp") on them.

    :param inputs: subset of ``("propeller", "rudder", "stern")``
    :param shape: ``"step"`` or ``"ramp"``
    :param record_seconds: record length [s]; the switch is at half of it
    """
    if shape not in ("step", "ramp"):
        raise ValueError(f"shape must be 'step' or 'ramp', got {shape!r}")
    half = 0.5 * float(record_seconds)
    bands = PROTOCOL["chirp"]["per_input_all_surfaces"] if len(inputs) > 1 else {}
    signals: dict[str, Signal] = {}
    for inp in INPUTS:
        hold = PROTOCOL["hold"][inp]
        if inp not in inputs:
            signals[inp] = Constant(hold)
            continue
        if shape == "step":
            second: Signal = Step(time=half, before=hold, after=PROTOCOL["step"][inp])
        else:
            second = Ramp(start=half, end=float(record_seconds), v0=hold, v1=PROTOCOL["ramp_end"][inp])
        signals[inp] = Sequence(((0.0, _chirp(inp, half, bands.get(inp))), (half, second)))
    return Excitation(**signals)


def n_samples(record_seconds: float, sample_time: float) -> int:
    """Samples in a record covering [0, record_seconds): ceil(T / dt); 2000 s at 1.5 s -> 1334."""
    return int(math.ceil(record_seconds / sample_time - 1e-9))


def paper_experiment(number: int, record_seconds: float = 2000.0, sample_time: float = 1.5,
                     control_period: float = DEFAULT_CONTROL_PERIOD) -> Experiment:
    """The seed paper's experiment ``number`` (1..8) for a record of ``record_seconds``.

    :param number: the experiment, an integer 1..8 (:data:`EXPERIMENT_NAMES`)
    :param record_seconds: record length [s], in (0, :data:`MAX_RECORD_SECONDS`]
    :param sample_time: sample time [s], a whole multiple of ``control_period``; at most
        :data:`remus_env.dataset.MAX_SAMPLES` samples per record
    :param control_period: the control period the experiment will be collected with [s]
    :raises ValueError: naming the argument and the problem
    """
    if isinstance(number, bool) or not isinstance(number, (int, np.integer)) or number not in EXPERIMENT_NAMES:
        known = ", ".join(f"{k}: {v}" for k, v in EXPERIMENT_NAMES.items())
        raise ValueError(f"experiment must be an integer 1..8 ({known}), got {number!r}")
    number = int(number)
    record_seconds = _seconds("record_seconds", record_seconds, MAX_RECORD_SECONDS)
    sample_time = check_sample_time(sample_time, control_period)
    shape = "ramp" if number <= 4 else "step"
    inputs = {1: ("propeller",), 2: ("rudder",), 3: ("stern",), 4: INPUTS}[(number - 1) % 4 + 1]
    which = "all" if len(inputs) > 1 else {"propeller": "propeller", "rudder": "rudder", "stern": "stern"}[inputs[0]]
    state = [0.0] * 12
    state[U] = CRUISE_SPEED
    state[Z] = PROTOCOL["initial_depth"]
    return Experiment(
        name=f"exp{number}_chirp_{shape}_{which}",
        title=EXPERIMENT_NAMES[number],
        excitation=excitation_for(inputs, shape, record_seconds),
        record_seconds=float(record_seconds),
        sample_time=float(sample_time),
        initial_state=tuple(state),
        number=number,
    )


def sensitivity_experiment(record_seconds: float, sample_time: float = 1.5) -> Experiment:
    """Training-size study (paper section 4.3): chirp then ramp on all inputs, any length.

    :param record_seconds: record length [s], in (0, :data:`MAX_RECORD_SECONDS`]
    :param sample_time: sample time [s] (see :func:`paper_experiment`)
    :raises ValueError: naming the argument and the problem
    """
    e = paper_experiment(4, record_seconds, sample_time)
    return Experiment(name=f"sensitivity_{int(record_seconds)}s", title=f"chirp+ramp all surfaces, {record_seconds:g} s",
                      excitation=e.excitation, record_seconds=e.record_seconds, sample_time=sample_time,
                      initial_state=e.initial_state, number=0)
