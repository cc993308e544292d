"""H-step-ahead predictions from every start of a record: what a planner asks of a model.

:func:`predict_ahead` starts one run of the free-run recursion
(:class:`surrogates.propagation.Propagator`, the code ``simulate``, the surrogate envs and
``rollout`` step) at each chosen sample of a record, from the record's true lag window and
pose, drives all runs at once with the record's commands for ``horizon`` steps and returns the
predicted velocities, covariances and poses beside the truth. The horizon calibration
(:mod:`surrogates.calibration`) is fitted on these predictions and the held-out manoeuvre
benchmark (``benchmarks/bench_horizon.py``) scores them. :func:`calibrate` and
:func:`split_for_calibration` are the calibration procedure of :mod:`surrogates.calibration`.

Indexing. A run whose first predicted sample is k1 is started from v_{k1-1}, ..., v_{k1-ny}, the
older commands of its window and the pose at t_{k1-1}; it predicts v_{k1}, ..., v_{k1+H-1}.
Every k1 in [max_lag, n - H] can start a run (``stride`` keeps every stride-th one).

Closed loop. What a planner under an inner loop asks (``remus_control``: the candidates are
outer offsets a_t, the vehicle applies ``clip(a_t + K(s_t), -1, 1)`` with K a state feedback such
as :class:`remus_control.feedback.RateDamping`) is :func:`predict_closed_loop`: the same inner
loop closed around the model's own predicted state, through :func:`surrogates.rollout.rollout`
with ``inner_loop=K``, the call the planning backend (:class:`remus_control.backends.SurrogateModel`)
makes, here with one run per start and the record's lag window per run. Its records are flown by
the true simulator through the same loop (:func:`fly_closed_loop`), so the truth obeys the same
feedback; :func:`outer_of` turns any recorded command sequence into the outer offsets that,
flown through the loop, give those commands back. :func:`physics_ahead` with ``outer`` and
``inner_loop`` is the first-principles reference under the same protocol.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable, Sequence

import numpy as np
import torch

from remus_env.dataset import Dataset, split_dataset
from remus_env.params import resolve_params
from remus_env.simulator import Remus100Simulator
from remus_env.state import POSE
from remus_env.tasks import DepthHeadingTask

from .calibration import (
    COVERAGE,
    MAX_HORIZON,
    MAX_REGIMES,
    MIN_REGIME_RUNS,
    REGIME_LEVELS,
    SPREAD_LEVELS,
    HorizonCalibration,
    Regimes,
    SpreadRegimes,
    coverage,
)
from .narx import check_dataset, check_sample_time, record_sample_time
from .propagation import Propagator, known_pose

__all__ = ["FlownRecord", "HorizonPrediction", "calibrate", "closed_loop_starts", "fly_closed_loop", "outer_of",
           "physics_ahead", "predict_ahead", "predict_closed_loop", "regime_factors", "split_for_calibration",
           "spread_factors", "choose_key"]

#: the first start of closed-loop runs: room for any lag window the planning backend keeps
#: (:class:`remus_control.backends.History` keeps 16 samples)
CLOSED_LOOP_FIRST = 16


@dataclass
class HorizonPrediction:
    """B runs of H steps (velocities in the model's scaled units, poses physical).

    :param starts: (B,) first predicted sample k1 of each run
    :param mean: (B, H, D) predicted outputs (REMUS: the six velocities)
    :param cov: (B, H, D, D) reported predictive covariances (zeros for models without variance)
    :param truth: (B, H, D) recorded outputs
    :param pose: (B, H, 6) predicted [x y z phi theta psi] (NaN for a model of other outputs)
    :param pose_truth: (B, H, 6) recorded poses (NaN likewise)
    :param diverged: (B,) runs whose prediction diverged (their values after it are frozen)
    :param has_variance: the model has a predictive variance
    :param calibrated: the covariances are calibrated ones
    """

    starts: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    truth: np.ndarray
    pose: np.ndarray
    pose_truth: np.ndarray
    diverged: np.ndarray
    has_variance: bool
    calibrated: bool

    @property
    def var(self) -> np.ndarray:
        """(B, H, D) predictive variances."""
        return np.clip(np.diagonal(self.cov, axis1=2, axis2=3), 0.0, None)


def predict_ahead(model: object, dataset: Dataset, horizon: int, propagation: str = "naive", stride: int = 1,
                  particles: int = 32, seed: int = 0, calibrated: bool = True,
                  starts: "np.ndarray | None" = None) -> HorizonPrediction:
    """Predict ``horizon`` steps ahead from every ``stride``-th start of ``dataset`` (all at once).

    :param model: a trained model of any registered kind
    :param dataset: the record: its commands drive the runs, its velocities and poses are the truth
    :param horizon: H, steps per run (>= 1)
    :param propagation: ``"naive"``, ``"mc"`` or ``"taylor"``
    :param stride: keep every stride-th start (counted in each segment from its first start)
    :param particles: Monte Carlo particles per run
    :param seed: Monte Carlo seed
    :param calibrated: report calibrated covariances where the model has a calibration
    :param starts: explicit first predicted samples k1 (overrides ``stride``)
    :raises ValueError: a record too short for the lags and the horizon, an explicit start whose
        window crosses a gap between segments, a record of other channels or of another sample
        time than the model's

    A record with several segments (``Dataset.segment_bounds``: an imported log with gaps) is
    predicted segment by segment: no run's lag window or horizon spans a gap.
    """
    narx = model.narx  # type: ignore[attr-defined]
    horizon, stride = int(horizon), int(stride)
    if horizon < 1 or stride < 1:
        raise ValueError(f"horizon and stride must be >= 1, got {horizon} and {stride}")
    check_dataset(dataset, narx, model.scaler)  # type: ignore[attr-defined]
    check_sample_time(model.sample_time, record_sample_time(dataset),  # type: ignore[attr-defined]
                      f"model {model.kind}", f"the sample time of record {dataset.name!r}")  # type: ignore[attr-defined]
    n, L = len(dataset), narx.max_lag
    probe = Propagator(model, 1, propagation, particles, dt=record_sample_time(dataset))
    ny, nu = probe.velocity_lags, probe.command_history + 1
    L = max(L, ny)
    # a run's window (L lags before its start k, H steps from it) must lie in one segment: no run
    # crosses a gap of a record with several (an imported log); every segment's starts, in order
    bounds = dataset.segment_bounds or [(0, n)]
    if starts is None:
        if max(b - a for a, b in bounds) - horizon < L:
            longest = "" if len(bounds) == 1 else f" (its longest segment has {max(b - a for a, b in bounds)})"
            raise ValueError(f"record {dataset.name!r}: {n} samples{longest} are too few for {L} lags and a "
                             f"horizon of {horizon}")
        ks = np.concatenate([np.arange(a + L, b - horizon + 1, stride, dtype=np.int64) for a, b in bounds])
    else:
        ks = np.asarray(starts, dtype=np.int64)
        if ks.ndim != 1 or len(ks) == 0 or ks.min() < L or ks.max() > n - horizon:
            raise ValueError(f"starts must lie in [{L}, {n - horizon}] for record {dataset.name!r}")
        inside = np.zeros(len(ks), dtype=bool)
        for a, b in bounds:
            inside |= (ks - L >= a) & (ks + horizon <= b)
        if not inside.all():
            k = int(ks[~inside][0])
            raise ValueError(f"start {k} of record {dataset.name!r}: its window ({L} lags, horizon {horizon}) "
                             f"crosses a gap between the segments {[list(x) for x in bounds]}")
    B = len(ks)
    gen = torch.Generator().manual_seed(int(seed))
    prop = Propagator(model, B, propagation, particles, gen, dt=record_sample_time(dataset), calibrated=calibrated)
    scaler = model.scaler  # type: ignore[attr-defined]
    truth_all = scaler.scale_outputs(dataset.outputs)
    cmds = scaler.scale_inputs(dataset.inputs)
    D, n_in = narx.n_outputs, narx.n_inputs
    first = narx.command_offsets()[0] if not prop.recurrent else 1
    vel = np.stack([truth_all[ks - j] for j in range(1, ny + 1)], axis=1)
    old = np.stack([cmds[ks - first - j] for j in range(1, nu)], axis=1) if nu > 1 else np.zeros((B, 0, n_in))
    start_pose, unknown = None, np.ones(6, dtype=bool)
    if prop.kinematics:
        start_pose, unknown = known_pose(dataset.states[ks - 1][:, POSE])
    prop.start(vel, old.reshape(B, nu - 1, n_in), pose=start_pose)
    mean = np.zeros((B, horizon, D))
    cov = np.zeros((B, horizon, D, D))
    pose = np.full((B, horizon, 6), np.nan)
    diverged = np.zeros(B, dtype=bool)
    for h in range(horizon):
        step = prop.step(cmds[ks + h - first])
        ok = ~diverged
        mean[:, h] = np.where(ok[:, None], step.mean, mean[:, h - 1] if h else step.mean)
        if step.cov is not None:
            cov[:, h] = np.where(ok[:, None, None], step.cov, cov[:, h - 1] if h else step.cov)
        if step.pose is not None:
            pose[:, h] = np.where(ok[:, None], step.pose, pose[:, h - 1] if h else step.pose)
        diverged |= step.diverged
    idx = ks[:, None] + np.arange(horizon)[None, :]
    pose[..., unknown] = np.nan  # columns the record does not know
    pose_truth = dataset.states[idx][..., POSE] if prop.kinematics else np.full((B, horizon, 6), np.nan)
    return HorizonPrediction(ks, mean, cov, truth_all[idx], pose, pose_truth, diverged,
                             prop.variance, prop.calibration is not None)


def split_for_calibration(datasets: Sequence[Dataset], fraction: float = 0.2,
                          min_samples: int = 40) -> tuple[list[Dataset], list[Dataset]]:
    """(training records, held-out calibration records) from the training records.

    :param datasets: all training records
    :param fraction: share held out when records are split in time (fewer than 5 records)
    :param min_samples: the least samples of a held-out tail
    """
    datasets = list(datasets)
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"the calibration fraction must be in (0, 1), got {fraction!r}")
    if len(datasets) >= 5:
        step = max(2, int(round(1.0 / fraction)))
        held = [d for i, d in enumerate(datasets) if i % step == step - 1]
        return [d for i, d in enumerate(datasets) if i % step != step - 1], held
    train, held = [], []
    for d in datasets:
        if len(d) * fraction < min_samples:
            raise ValueError(f"record {d.name!r}: {len(d)} samples leave fewer than {min_samples} for calibration; "
                             f"train without calibration or on longer records")
        first, rest = split_dataset(d, 1.0 - fraction)
        train.append(first)
        held.append(rest)
    return train, held


def calibrate(model: Any, records: Sequence[Dataset], horizon: int = 24, propagation: str = "naive",
              stride: int = 1, particles: int = 32, seed: int = 0,
              regimes: "Sequence[float] | None" = REGIME_LEVELS,
              inner_loop: "Callable[[np.ndarray], np.ndarray] | None" = None,
              spread: "Sequence[float] | None" = SPREAD_LEVELS) -> HorizonCalibration:
    """Measure the horizon calibration of ``model`` on held-out ``records`` and return it
    (the caller stores it: ``model.set_calibration(cal)``; :func:`surrogates.training.train` does).

    :param model: a trained model with a predictive variance
    :param records: held-out records (never those it was trained on)
    :param horizon: H, steps per run
    :param propagation: the propagation to calibrate
    :param stride: keep every stride-th start
    :param particles: Monte Carlo particles
    :param seed: Monte Carlo seed
    :param regimes: quantile levels of the predicted |r| that split the runs into regimes, one
        factor table each (:class:`surrogates.calibration.Regimes`); None or () or a model without
        a yaw-rate output: the pooled table only
    :param inner_loop: calibrate the closed-loop predictions under this state feedback instead
        (:func:`predict_closed_loop`): each record's commands become its outer sequence
        (:func:`outer_of`) and the record is flown again through the loop by the true simulator
        (:func:`fly_closed_loop`; the records are training records, so this is still training data)
    :param spread: quantile levels of the held-out raw standard deviation, per step and output,
        that split the runs into spread bins, one factor table each
        (:class:`surrogates.calibration.SpreadRegimes`); None or (): none
    :raises ValueError: no record long enough for the lags and the horizon, or a model without variance
    """
    horizon = int(horizon)
    if not 1 <= horizon <= MAX_HORIZON:
        raise ValueError(f"the calibration horizon must be in 1..{MAX_HORIZON}, got {horizon}")
    z_parts, raw, means = [], [], []
    used = []
    for d in records:
        if inner_loop is not None:
            flown = fly_closed_loop(d.name, d.states[0], outer_of(d, inner_loop), inner_loop, d.sample_time)
            if len(flown.dataset) < CLOSED_LOOP_FIRST + horizon:
                continue
            hp = predict_closed_loop(model, flown, horizon, inner_loop, propagation, stride=stride,
                                     particles=particles, seed=seed, calibrated=False)
        elif len(d) < model.narx.max_lag + horizon + 1:
            continue
        else:
            hp = predict_ahead(model, d, horizon, propagation, stride, particles, seed, calibrated=False)
        if not hp.has_variance:
            raise ValueError(f"{model.kind} has no predictive variance to calibrate")
        ok = ~hp.diverged
        std = np.sqrt(hp.var[ok]) + 1e-12
        err = np.abs(hp.truth[ok] - hp.mean[ok])
        z_parts.append(err / std)  # (b, H, 6)
        raw.append((err, std))
        means.append(hp.mean[ok])
        used.append(d.name)
    if not z_parts:
        raise ValueError(f"no held-out record is long enough for {model.narx.max_lag} lags and a horizon of {horizon}")
    z = np.concatenate(z_parts)
    table = np.quantile(z, COVERAGE, axis=0) / 2.0  # (H, 6)
    table = np.maximum.accumulate(np.maximum(table, 1e-6), axis=0)
    err = np.concatenate([r[0] for r in raw])
    std = np.concatenate([r[1] for r in raw])
    cov_raw = coverage(err, std)
    outputs = tuple(model.scaler.outputs)
    regime_tables = None
    if regimes and "r" in outputs:
        regime_tables = regime_factors(z, np.concatenate(means), table, outputs.index("r"), model.scaler, regimes)
    spread_tables = spread_factors(z, std, table, spread) if spread else None
    key = "regimes"
    if regimes and spread and regime_tables is not None and spread_tables is not None:
        key = choose_key(z_parts, [r[1] for r in raw], means, outputs.index("r"), model.scaler, regimes, spread)
    return HorizonCalibration(propagation, table, tuple(used), tuple(float(c) for c in cov_raw), int(len(z)),
                              outputs, regime_tables, spread_tables, key)


def choose_key(z: Sequence[np.ndarray], std: Sequence[np.ndarray], mean: Sequence[np.ndarray], output: int,
               scaler: Any, regimes: Sequence[float], spread: Sequence[float], low: float = 0.90,
               high: float = 0.98) -> str:
    """``"regimes"`` or ``"spread"``: the state-adaptive key whose factors, fitted on all held-out
    records but one, put the one left out closer to ``low``-``high`` coverage per output (the
    shortfalls and excesses summed over records and outputs); the regimes on a tie or with fewer
    than two records.

    :param z: per record, the standardised errors (runs, H, D)
    :param std: per record, the raw scaled standard deviations (runs, H, D)
    :param mean: per record, the predicted scaled means (runs, H, D)
    """
    if sum(len(x) > 0 for x in z) < 2:
        return "regimes"
    miss = {"regimes": 0.0, "spread": 0.0}
    for i in range(len(z)):
        if not len(z[i]):
            continue
        rest = [j for j in range(len(z)) if j != i and len(z[j])]
        zr, sr, mr = (np.concatenate([a[j] for j in rest]) for a in (z, std, mean))
        pooled = np.maximum.accumulate(np.maximum(np.quantile(zr, COVERAGE, axis=0) / 2.0, 1e-6), axis=0)
        cal = HorizonCalibration("naive", pooled, regimes=regime_factors(zr, mr, pooled, output, scaler, regimes),
                                 spread=spread_factors(zr, sr, pooled, spread))
        H = pooled.shape[0]
        for key in miss:
            use = replace(cal, key=key)
            f = np.stack([use.factors(np.full(len(z[i]), h + 1), mean[i][:, h], std[i][:, h]) for h in range(H)],
                         axis=1)
            cov = (z[i] <= 2.0 * f).reshape(-1, f.shape[-1]).mean(axis=0)
            miss[key] += float(np.sum(np.maximum(low - cov, 0.0) + np.maximum(cov - high, 0.0)))
    return "spread" if miss["spread"] < miss["regimes"] else "regimes"


def spread_factors(z: np.ndarray, std: np.ndarray, pooled: np.ndarray, levels: Sequence[float]) -> SpreadRegimes:
    """The spread factors of :mod:`surrogates.calibration` from the standardised held-out errors
    ``z`` (runs, H, D) and the raw scaled standard deviations ``std`` (runs, H, D): per step and
    output, the runs are binned at the ``levels`` quantiles of their std and each bin gets the
    95 % quantile of its z over 2 (a bin of fewer than :data:`MIN_REGIME_RUNS` runs keeps
    ``pooled``); kept non-decreasing in h within each bin."""
    if not all(0.0 < float(q) < 1.0 for q in levels) or len(levels) + 1 > MAX_REGIMES:
        raise ValueError(f"spread levels must lie in (0, 1), at most {MAX_REGIMES - 1}, got {list(levels)}")
    edges = np.moveaxis(np.quantile(std, sorted(float(q) for q in levels), axis=0), 0, -1)  # (H, D, K - 1)
    edges = np.maximum.accumulate(np.maximum(edges, 0.0), axis=2)
    first = SpreadRegimes(edges, np.zeros((edges.shape[2] + 1,) + pooled.shape))
    tables = np.repeat(pooled[None], edges.shape[2] + 1, axis=0)
    for h in range(pooled.shape[0]):
        which = first.index(np.full(len(z), h), std[:, h])  # (runs, D)
        for k in range(edges.shape[2] + 1):
            for d in range(pooled.shape[1]):
                sel = which[:, d] == k
                if sel.sum() >= MIN_REGIME_RUNS:
                    tables[k, h, d] = max(float(np.quantile(z[sel, h, d], COVERAGE)) / 2.0, 1e-6)
    tables = np.maximum.accumulate(tables, axis=1)
    return SpreadRegimes(edges, tables)


def regime_factors(z: np.ndarray, mean: np.ndarray, pooled: np.ndarray, output: int, scaler: Any,
                   levels: Sequence[float]) -> Regimes:
    """The state-adaptive factors of :mod:`surrogates.calibration` from the standardised held-out
    errors ``z`` (runs, H, D) and the predicted scaled means ``mean`` (runs, H, D).

    :param pooled: (H, D) the pooled factors (a cell with too few runs takes them)
    :param output: the output whose predicted |value| picks the regime
    :param scaler: the model's scaler (the regime edges are physical)
    :param levels: quantile levels of the edges, in (0, 1)
    """
    if not all(0.0 < float(q) < 1.0 for q in levels) or len(levels) + 1 > MAX_REGIMES:
        raise ValueError(f"regime levels must lie in (0, 1), at most {MAX_REGIMES - 1}, got {list(levels)}")
    a, b = float(scaler.a[output]), float(scaler.b[output])
    value = np.abs((mean[..., output] - b) / a)  # (runs, H) physical |r| of the prediction
    edges = np.unique(np.quantile(value, sorted(float(q) for q in levels)))
    first = Regimes(output, (a, b), tuple(float(e) for e in edges), np.zeros((len(edges) + 1,) + pooled.shape))
    which = first.index(mean.reshape(-1, mean.shape[-1])).reshape(value.shape)
    tables = np.repeat(pooled[None], len(edges) + 1, axis=0)
    for k in range(len(edges) + 1):
        for h in range(pooled.shape[0]):
            sel = which[:, h] == k
            if sel.sum() >= MIN_REGIME_RUNS:
                tables[k, h] = np.maximum(np.quantile(z[sel, h], COVERAGE, axis=0) / 2.0, 1e-6)
        tables[k] = np.maximum.accumulate(tables[k], axis=0)
    return Regimes(output, (a, b), first.edges, tables)


def physics_ahead(params: Any, ds: Dataset, horizon: int, L: int = 1, outer: "np.ndarray | None" = None,
                  inner_loop: "Callable[[np.ndarray], np.ndarray] | None" = None,
                  starts: "np.ndarray | None" = None) -> dict[str, np.ndarray]:
    """H-step predictions of the first-principles model (:class:`remus_env.simulator.Remus100Simulator`)
    under ``params`` from every start of ``ds`` (the same starts and indexing as
    :func:`predict_ahead`): ``starts`` (B,), ``states`` (B, H, 12) and the record's ``truth``
    (B, H, 12). The reference a learned model's horizon errors are read against.

    :param params: the parameter set (:func:`remus_env.params.resolve_params`)
    :param ds: the record (its commands drive the predictions)
    :param horizon: H
    :param L: the first start
    :param outer: (n, 3) normalised outer actions of a closed-loop record (:class:`FlownRecord`);
        with ``inner_loop`` the runs apply ``clip(outer + inner_loop(state), -1, 1)`` as the record
        was flown, instead of the recorded commands
    :param inner_loop: the state feedback of the closed loop
    :param starts: the first predicted samples k1 (default every one from ``L``)
    """
    n = len(ds)
    ks = np.arange(L, n - horizon + 1) if starts is None else np.asarray(starts, dtype=np.int64)
    sim = Remus100Simulator(len(ks), ds.sample_time, params=params)
    sim.set_state(np.arange(len(ks)), ds.states[ks - 1].copy(), ds.commands[ks - 1].copy())
    states = np.zeros((len(ks), horizon, 12))
    for h in range(horizon):
        if outer is None or inner_loop is None:
            sim.step(ds.commands[ks - 1 + h])
        else:
            sim.step_actions(np.clip(outer[ks - 1 + h] + inner_loop(sim.state), -1.0, 1.0))
        states[:, h] = sim.state
    idx = ks[:, None] + np.arange(horizon)[None, :]
    return {"starts": ks, "states": states, "truth": ds.states[idx]}


# ----------------------------------------------------------------------------- closed loop
@dataclass
class FlownRecord:
    """A record flown by the true simulator through an inner loop (:func:`fly_closed_loop`).

    :param dataset: the record (row k: t_k, the state at t_k, the command held over [t_k, t_k+1))
    :param outer: (n, 3) the normalised outer actions, row k held over [t_k, t_k+1); the command
        of row k is ``clip(outer[k] + inner_loop(state[k]), -1, 1)`` mapped to physical units
    """

    dataset: Dataset
    outer: np.ndarray


def _action_of(command: np.ndarray, params: Any) -> np.ndarray:
    """Physical commands (..., 3) -> normalised actions (float64; the simulator's mapping inverted)."""
    p = resolve_params(params)
    c = np.asarray(command, dtype=np.float64)
    return np.stack([2.0 * c[..., 0] / p.max_rpm - 1.0, c[..., 1] / p.max_fin, c[..., 2] / p.max_fin], axis=-1)


def outer_of(dataset: Dataset, inner_loop: Callable[[np.ndarray], np.ndarray], params: Any = None) -> np.ndarray:
    """(n, 3) outer actions that, flown through ``inner_loop`` from the record's own states, give
    its recorded commands back: ``action(c_k) - inner_loop(s_k)``. A recorded manoeuvre (an
    autopilot's or a script's commands) becomes an outer command sequence this way.

    :param dataset: the record
    :param inner_loop: the state feedback (normalised actions)
    :param params: the parameter set of the action mapping
    """
    return _action_of(dataset.commands, params) - np.asarray(inner_loop(dataset.states), dtype=np.float64)


def fly_closed_loop(name: str, start: np.ndarray, outer: np.ndarray, inner_loop: Callable[[np.ndarray], np.ndarray],
                    sample_time: float = 0.5, params: Any = None, integration_step: float = 0.02,
                    meta: "dict[str, Any] | None" = None) -> FlownRecord:
    """Fly ``outer`` (n, 3) through ``inner_loop`` with the true simulator from ``start`` (12,):
    each period applies ``clip(outer[k] + inner_loop(s_k), -1, 1)``. The record stops early (its
    rows up to there) where the vehicle leaves :class:`remus_env.tasks.DepthHeadingTask`'s
    envelope (surfaced, deeper than 100 m, |pitch| > 30 deg) or blows up.

    :param name: the record's name
    :param start: the start state
    :param outer: normalised outer actions, one row per period
    :param inner_loop: the state feedback
    :param sample_time: the period [s] (of the record and of the loop)
    :param params: the true parameter set
    :param integration_step: the largest RK4 step [s]
    :param meta: extra metadata of the record
    """
    outer = np.asarray(outer, dtype=np.float64)
    if outer.ndim != 2 or outer.shape[1] != 3 or len(outer) < 2 or not np.isfinite(outer).all():
        raise ValueError(f"outer actions must be finite numbers of shape (n >= 2, 3), got {outer.shape}")
    sim = Remus100Simulator(1, sample_time, integration_step, params)
    sim.set_state(np.array([0]), np.asarray(start, dtype=np.float64)[None].copy())
    task = DepthHeadingTask()
    n = len(outer)
    states, commands = np.zeros((n, 12)), np.zeros((n, 3))
    m = n
    for k in range(n):
        states[k] = sim.state[0]
        if k and (task.termination(sim.state)[0] != ""):
            m = k
            break
        a = np.clip(outer[k:k + 1] + inner_loop(sim.state), -1.0, 1.0)
        commands[k] = sim.action_to_physical(a)[0]
        if sim.step_actions(a)[0]:
            m = k + 1
            break
    t = np.arange(m) * sample_time
    info = {"name": name, "mode": "closed_loop", "sample_time": sample_time, "integration_step": integration_step,
            "inner_loop": getattr(inner_loop, "to_dict", lambda: repr(inner_loop))(), **(meta or {})}
    ds = Dataset(t, commands[:m].copy(), states[:m].copy(), info, commands[:m].copy())
    return FlownRecord(ds, outer[:m].copy())


def closed_loop_starts(n: int, horizon: int, stride: int = 1, first: int = CLOSED_LOOP_FIRST,
                       name: str = "record", sample_time: float = 0.5) -> np.ndarray:
    """The first predicted samples k1 of closed-loop runs on a record of ``n`` samples.

    :raises ValueError: the horizon is beyond the record
    """
    if horizon < 1:
        raise ValueError(f"the horizon must be >= 1 step, got {horizon}")
    if n - horizon < first:
        raise ValueError(f"a horizon of {horizon} steps ({horizon * sample_time:g} s) is beyond record {name!r}: "
                         f"it has {n} samples, {first} of them before the first start")
    return np.arange(first, n - horizon + 1, max(int(stride), 1), dtype=np.int64)


def predict_closed_loop(model: Any, record: FlownRecord, horizon: int,
                        inner_loop: Callable[[np.ndarray], np.ndarray], propagation: str = "naive",
                        starts: "np.ndarray | None" = None, stride: int = 1, particles: int = 32, seed: int = 0,
                        calibrated: bool = True) -> HorizonPrediction:
    """H-step closed-loop predictions from the starts of a flown record, all at once: each run
    starts at the record's state s_{k1-1} with its recorded lag window and applies
    ``clip(outer + inner_loop(predicted state), -1, 1)`` through :func:`surrogates.rollout.rollout`
    (the planners' prediction; see the module docstring).

    :param model: a trained model of any registered kind (or a prepared one)
    :param record: the flown record (its outer actions drive the runs)
    :param horizon: H, steps per run
    :param inner_loop: the inner loop the record was flown with
    :param propagation: ``"naive"``, ``"mc"`` or ``"taylor"``
    :param starts: the first predicted samples k1 (default :func:`closed_loop_starts`)
    :param stride: keep every stride-th default start
    :param particles: Monte Carlo particles per run
    :param seed: Monte Carlo seed
    :param calibrated: calibrated covariances where the model carries a calibration
    :raises ValueError: the model's sample time is not the loop's period, a horizon beyond the record
    """
    from .rollout import SurrogateBatch, prepare_model, rollout

    ds = record.dataset
    prepared = prepare_model(model, propagation)
    trained = prepared.model.sample_time
    dt = record_sample_time(ds)
    if trained is not None and dt is not None and not np.isclose(float(trained), float(dt), rtol=1e-9, atol=0):
        raise ValueError(f"{prepared.spec.name}: trained at a sample time of {float(trained):g} s, but the inner loop "
                         f"of record {ds.name!r} runs every {float(dt):g} s: fly the records at the model's sample time")
    horizon = int(horizon)
    ks = closed_loop_starts(len(ds), horizon, stride, name=ds.name, sample_time=float(dt or 0.5)) \
        if starts is None else np.asarray(starts, dtype=np.int64)
    probe = SurrogateBatch(prepared, 1, propagation, particles)
    ny, nc = max(probe.ny, 1), max(probe.nu - 1, 1)
    if ks.ndim != 1 or len(ks) == 0 or ks.min() < max(ny, nc + 1) or ks.max() > len(ds) - horizon:
        raise ValueError(f"starts must lie in [{max(ny, nc + 1)}, {len(ds) - horizon}] for record {ds.name!r}")
    now = ks - 1
    hist = {"states": ds.states[now[:, None] + np.arange(-ny + 1, 1)[None, :]],
            "commands": ds.commands[now[:, None] + np.arange(-nc, 0)[None, :]]}
    actions = record.outer[now[:, None] + np.arange(horizon)[None, :]]
    res = rollout(prepared, ds.states[now], actions, propagation, task="free", history=hist, particles=particles,
                  seed=seed, variance=True, inner_loop=inner_loop, calibrated=calibrated)
    scaler = prepared.model.scaler
    assert scaler is not None  # prepare_model checked it
    a = scaler.a[:6]
    mean = scaler.scale_outputs(res.means)
    B = len(ks)
    cov = np.zeros((B, horizon, 6, 6)) if res.covariances is None else res.covariances * np.multiply.outer(a, a)
    idx = ks[:, None] + np.arange(horizon)[None, :]
    truth = scaler.scale_outputs(ds.outputs)[idx]
    has_cal = bool(getattr(prepared.model, "calibration", {}).get(propagation))
    return HorizonPrediction(ks, mean, cov, truth, res.states[:, 1:, 6:12], ds.states[idx][..., POSE],
                             res.terminated, prepared.has_variance, calibrated and prepared.has_variance and has_cal)
