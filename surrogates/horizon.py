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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

from remus_env.dataset import Dataset, split_dataset
from remus_env.simulator import Remus100Simulator
from remus_env.state import POSE

from .calibration import COVERAGE, MAX_HORIZON, HorizonCalibration, coverage
from .narx import check_dataset, check_sample_time, record_sample_time
from .propagation import Propagator, known_pose

__all__ = ["HorizonPrediction", "calibrate", "predict_ahead", "split_for_calibration"]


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
              stride: int = 1, particles: int = 32, seed: int = 0) -> HorizonCalibration:
    """Measure the horizon calibration of ``model`` on held-out ``records`` and return it
    (the caller stores it: ``model.set_calibration(cal)``; :func:`surrogates.training.train` does).

    :param model: a trained model with a predictive variance
    :param records: held-out records (never those it was trained on)
    :param horizon: H, steps per run
    :param propagation: the propagation to calibrate
    :param stride: keep every stride-th start
    :param particles: Monte Carlo particles
    :param seed: Monte Carlo seed
    :raises ValueError: no record long enough for the lags and the horizon, or a model without variance
    """
    horizon = int(horizon)
    if not 1 <= horizon <= MAX_HORIZON:
        raise ValueError(f"the calibration horizon must be in 1..{MAX_HORIZON}, got {horizon}")
    z_parts, raw = [], []
    used = []
    for d in records:
        if len(d) < model.narx.max_lag + horizon + 1:
            continue
        hp = predict_ahead(model, d, horizon, propagation, stride, particles, seed, calibrated=False)
        if not hp.has_variance:
            raise ValueError(f"{model.kind} has no predictive variance to calibrate")
        ok = ~hp.diverged
        std = np.sqrt(hp.var[ok]) + 1e-12
        err = np.abs(hp.truth[ok] - hp.mean[ok])
        z_parts.append(err / std)  # (b, H, 6)
        raw.append((err, std))
        used.append(d.name)
    if not z_parts:
        raise ValueError(f"no held-out record is long enough for {model.narx.max_lag} lags and a horizon of {horizon}")
    z = np.concatenate(z_parts)
    table = np.quantile(z, COVERAGE, axis=0) / 2.0  # (H, 6)
    table = np.maximum.accumulate(np.maximum(table, 1e-6), axis=0)
    err = np.concatenate([r[0] for r in raw])
    std = np.concatenate([r[1] for r in raw])
    cov_raw = coverage(err, std)
    return HorizonCalibration(propagation, table, tuple(used), tuple(float(c) for c in cov_raw), int(len(z)),
                              tuple(model.scaler.outputs))


def physics_ahead(params: Any, ds: Dataset, horizon: int, L: int = 1) -> dict[str, np.ndarray]:
    """H-step predictions of the first-principles model (:class:`remus_env.simulator.Remus100Simulator`)
    under ``params`` from every start of ``ds`` (the same starts and indexing as
    :func:`predict_ahead`): ``starts`` (B,), ``states`` (B, H, 12) and the record's ``truth``
    (B, H, 12). The reference a learned model's horizon errors are read against.

    :param params: the parameter set (:func:`remus_env.params.resolve_params`)
    :param ds: the record (its commands drive the predictions)
    :param horizon: H
    :param L: the first start
    """
    n = len(ds)
    ks = np.arange(L, n - horizon + 1)
    sim = Remus100Simulator(len(ks), ds.sample_time, params=params)
    sim.set_state(np.arange(len(ks)), ds.states[ks - 1].copy(), ds.commands[ks - 1].copy())
    states = np.zeros((len(ks), horizon, 12))
    for h in range(horizon):
        sim.step(ds.commands[ks - 1 + h])
        states[:, h] = sim.state
    idx = ks[:, None] + np.arange(horizon)[None, :]
    return {"starts": ks, "states": states, "truth": ds.states[idx]}
