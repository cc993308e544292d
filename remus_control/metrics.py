"""Tracking metrics of an :class:`~remus_control.episode.Episode` against its
:class:`~remus_control.schedules.Schedule`, and their summary over several schedules.

Errors: depth e_z = z - z_ref [m], heading e_psi = wrap(psi - psi_ref) [deg], speed e_u =
u - u_ref [m/s] (surge through the water), from the exact states.

Per set-point segment [t_start, t_end] (the samples t_start <= t <= t_end; the state at t_end is
still the outcome of this segment's set-point), against this segment's set-point:

- ``*_settle_s``: the settling time, the time after t_start from which |error| stays inside the
  band (``depth_band`` m, ``heading_band_deg`` deg, ``speed_band`` m/s) until t_end; 0 when it
  never leaves it; None when the last sample is outside, or when the episode ended (terminated)
  before t_end.
- ``*_abs_error_*``: the mean |error| over the second half of the segment, [(t_start + t_end) / 2,
  t_end]. A fixed window, not "after settling", so that a controller that never settles is still
  scored; None when the episode ended before the window starts.
- ``*_step``: whether this channel's set-point changed at t_start by more than its band (from
  the previous segment's, or for the first segment from the episode's start state: its depth,
  heading and surge speed). The run's settling summaries use only those segments: where a set-point holds,
  the settling time measures nothing but the disturbance of the other channels.

Over the whole run:

- ``return``: the sum of the rewards (the depth-heading task reward; speed is not in it)
- ``*_settle_s``: the mean settling time over the stepped segments that settled, None if none
  did; ``*_unsettled``: the number of stepped segments that did not settle
- ``*_abs_error_*``: the mean over segments of their second-half means
- ``*_p90_error_*``: the 90th percentile of |error| over the samples of every segment's second half
- ``last_quarter_*``: the mean |error| (against ``episode.setpoints``) over the samples of the
  last quarter of the recorded run, t >= 0.75 t_end
- ``max_abs_pitch_deg``: max |theta| over the run
- ``fin_effort_deg2``: the mean of delta_r^2 + delta_s^2 over the applied commands
  (``commands[1:]``) [deg^2]; ``fin_rate_deg``: the mean |change| of a fin per step, over both
  fins and all steps, the first against the start's command [deg]
- ``mean_rpm``: the mean applied propeller speed
- ``plan_seconds_median``, ``plan_seconds_p90``: of the ``act`` wall times
- ``termination``: '' or the reason the episode ended early

Everything is a plain float, int, str, bool, None, list or dict (JSON-serialisable).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from remus_env.state import PSI, THETA, U, Z
from remus_env.tasks import wrap_angle

from .episode import Episode
from .schedules import Schedule

__all__ = ["tracking_metrics", "summary", "settle_time", "CHANNELS"]

#: the channels: (name, unit suffix of the error keys)
CHANNELS = (("depth", "m"), ("heading", "deg"), ("speed", "mps"))

#: tolerance on sample times [s] (t = k dt accumulates no error, but schedules may be given in
#: times that are not multiples of dt)
_EPS = 1e-9


def settle_time(t: np.ndarray, error: np.ndarray, band: float) -> "float | None":
    """The first time from which |error| <= ``band`` to the end, relative to ``t[0]``: 0 when it
    is never outside, None when the last sample is outside (or there are no samples).

    :param t: (n,) sample times [s]
    :param error: (n,) errors
    :param band: the band's half-width, > 0
    """
    if len(t) == 0:
        return None
    outside = np.flatnonzero(~(np.abs(error) <= band))  # NaN counts as outside
    if outside.size == 0:
        return 0.0
    if outside[-1] == len(error) - 1:
        return None
    return float(t[outside[-1] + 1] - t[0])


def _mean(values: np.ndarray) -> "float | None":
    """The mean of ``values`` as a float, None when there are none.

    :param values: the numbers
    """
    return float(np.mean(values)) if len(values) else None


def _errors(states: np.ndarray, setpoints: np.ndarray) -> np.ndarray:
    """(n, 3) [depth m, heading deg, speed m/s] errors of ``states`` to ``setpoints``.

    :param states: (n, 12) states
    :param setpoints: (n, 3) [depth m, heading rad, speed m/s]
    """
    return np.column_stack([states[:, Z] - setpoints[:, 0],
                            np.degrees(wrap_angle(states[:, PSI] - setpoints[:, 1])),
                            states[:, U] - setpoints[:, 2]])


def tracking_metrics(episode: Episode, schedule: Schedule, *, depth_band: float = 0.5, heading_band_deg: float = 3.0,
                     speed_band: float = 0.05) -> dict[str, Any]:
    """The tracking metrics of ``episode`` on ``schedule`` (see the module docstring).

    :param episode: the run
    :param schedule: the schedule it ran (its segments and set-points)
    :param depth_band: depth settling band [m], > 0
    :param heading_band_deg: heading settling band [deg], > 0
    :param speed_band: speed settling band [m/s], > 0
    :raises ValueError: for a non-positive band
    """
    bands = np.array([depth_band, heading_band_deg, speed_band], dtype=float)
    if not (np.isfinite(bands).all() and (bands > 0).all()):
        raise ValueError(f"depth_band, heading_band_deg and speed_band must be finite and > 0, got {bands.tolist()}")
    t, s = np.asarray(episode.t, dtype=float), np.asarray(episode.states, dtype=float)
    t_last = float(t[-1])
    previous = np.array([s[0, Z], s[0, PSI], s[0, U]])  # the start
    segments = []
    second_halves: list[np.ndarray] = []
    for (t0, t1), sp in zip(schedule.segments(), schedule.values):
        mask = (t >= t0 - _EPS) & (t <= t1 + _EPS)
        e = _errors(s[mask], np.broadcast_to(sp, (int(mask.sum()), 3)))
        ts = t[mask]
        complete = t_last >= t1 - _EPS
        second = ts >= 0.5 * (t0 + t1) - _EPS
        change = np.abs(np.array([sp[0] - previous[0], math.degrees(float(wrap_angle(sp[1] - previous[1]))),
                                  sp[2] - previous[2]]))
        seg: dict[str, Any] = {"t_start": float(t0), "t_end": float(t1), "complete": bool(complete),
                               "depth_setpoint_m": float(sp[0]), "heading_setpoint_deg": math.degrees(float(sp[1])),
                               "speed_setpoint_mps": float(sp[2])}
        for j, (name, unit) in enumerate(CHANNELS):
            seg[f"{name}_step"] = bool(change[j] > bands[j])
            seg[f"{name}_settle_s"] = settle_time(ts, e[:, j], bands[j]) if complete else None
            seg[f"{name}_abs_error_{unit}"] = _mean(np.abs(e[second, j]))
        segments.append(seg)
        second_halves.append(np.abs(e[second]))
        previous = sp
    e_all = _errors(s, np.asarray(episode.setpoints, dtype=float))
    tail = t >= 0.75 * t_last - _EPS
    fins = np.degrees(np.asarray(episode.commands, dtype=float)[:, 1:])
    plan = np.asarray(episode.plan_seconds, dtype=float)
    out: dict[str, Any] = {"schedule": episode.schedule, "controller": episode.controller, "steps": episode.steps,
                           "duration_s": t_last, "termination": episode.termination,
                           "return": float(np.sum(episode.rewards))}
    for j, (name, unit) in enumerate(CHANNELS):
        stepped = [seg[f"{name}_settle_s"] for seg in segments if seg[f"{name}_step"]]
        settled = [v for v in stepped if v is not None]
        out[f"{name}_settle_s"] = float(np.mean(settled)) if settled else None
        out[f"{name}_unsettled"] = len(stepped) - len(settled)
        means = [seg[f"{name}_abs_error_{unit}"] for seg in segments if seg[f"{name}_abs_error_{unit}"] is not None]
        out[f"{name}_abs_error_{unit}"] = float(np.mean(means)) if means else None
        out[f"last_quarter_{name}_abs_error_{unit}"] = _mean(np.abs(e_all[tail, j]))
        pooled = np.concatenate([h[:, j] for h in second_halves]) if second_halves else np.empty(0)
        out[f"{name}_p90_error_{unit}"] = float(np.percentile(pooled, 90)) if len(pooled) else None
    out.update({
        "max_abs_pitch_deg": float(np.degrees(np.abs(s[:, THETA]).max())),
        "fin_effort_deg2": _mean((fins[1:] ** 2).sum(axis=1)),
        "fin_rate_deg": _mean(np.abs(np.diff(fins, axis=0)).ravel()),
        "mean_rpm": _mean(np.asarray(episode.commands, dtype=float)[1:, 0]),
        "plan_seconds_median": float(np.median(plan)) if len(plan) else None,
        "plan_seconds_p90": float(np.percentile(plan, 90)) if len(plan) else None,
        "segments": segments,
    })
    return out


def summary(metrics_list: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate :func:`tracking_metrics` of several schedules (one controller).

    Each float metric: the mean over the schedules where it is not None (None if it is None in
    all); each count (``*_unsettled``, ``steps``): the sum; plus ``schedules`` (their names),
    ``runs`` and ``terminated_runs``.

    :param metrics_list: the per-schedule metrics
    :raises ValueError: for an empty list
    """
    if not metrics_list:
        raise ValueError("metrics_list is empty")
    out: dict[str, Any] = {"schedules": [m["schedule"] for m in metrics_list],
                           "controller": metrics_list[0]["controller"], "runs": len(metrics_list),
                           "terminated_runs": sum(bool(m["termination"]) for m in metrics_list)}
    keys = [k for k in metrics_list[0] if k not in ("schedule", "controller", "termination", "segments")]
    for key in keys:
        values = [m.get(key) for m in metrics_list]
        if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            out[key] = int(sum(values))  # type: ignore[arg-type]
        else:
            numbers = [float(v) for v in values if v is not None]
            out[key] = float(np.mean(numbers)) if numbers else None
    return out
