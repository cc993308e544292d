"""The one training entry point: :func:`train` builds a model of a kind (or preset), fits it,
calibrates its predictive band over a horizon on held-out records and records how it was made.

``remus train``, ``remus sweep``, the study's units, :mod:`remus_control.learning` and the
benchmarks all train through it, so a kind's regressors, settings and budgets
(:class:`surrogates.registry.ModelKind`) are read in one place::

    from surrogates.training import Calibrate, train

    model = train("greybox", records, budget="quick", settings={"nominal": "added_mass:0.3:1"},
                  calibrate=Calibrate(horizon=24))
    model.save("models/greybox")

The model's :attr:`~surrogates.persistence.SavedModel.provenance` (written to ``model.json``)
holds the kind or preset, the settings and budget, the training and calibration seconds and the
names of the records held out for the calibration.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from remus_env.dataset import Dataset

from . import registry
from .device import DeviceLike
from .narx import NARXConfig, check_training

#: ``progress(done, total, unit, loss)``: ``done`` of ``total`` steps (``unit``: ``"eval"``,
#: likelihood evaluations, or ``"epoch"``), ``loss`` the current training loss
Progress = Callable[[int, int, str, float], None]

#: the share of the training records held out for the calibration when none are given
CALIBRATION_FRACTION = 0.2


@dataclass(frozen=True)
class Calibrate:
    """How :func:`train` calibrates the predictive band (kinds with a predictive variance).

    :param horizon: H, steps of each held-out prediction (:func:`surrogates.horizon.calibrate`)
    :param held: the held-out records; None: :func:`surrogates.horizon.split_for_calibration`
        holds out ``fraction`` of the training records (fitted on the rest)
    :param fraction: the share held out when ``held`` is None
    :param propagation: the propagation calibrated (``"naive"``, ``"mc"``, ``"taylor"``)
    :param if_variance: skip the calibration of a kind without a predictive variance (a loop over
        every kind) instead of refusing it
    """

    horizon: int
    held: "Sequence[Dataset] | None" = None
    fraction: float = CALIBRATION_FRACTION
    propagation: str = "naive"
    if_variance: bool = False


def build(kind: "str | registry.ModelKind", *, narx: "NARXConfig | Mapping[str, Any] | str | None" = None,
          settings: "Mapping[str, Any] | None" = None, budget: "str | None" = None, seed: int = 0,
          device: DeviceLike = "cpu") -> Any:
    """The untrained model :func:`train` fits (same arguments), its provenance set.

    :raises ValueError: an unknown kind, preset, budget, regressor preset or setting
    """
    name = kind.name if isinstance(kind, registry.ModelKind) else str(kind)
    entry, preset = registry.resolve(name)
    chosen = {**(entry.budget(budget) if budget is not None else {}), **preset, **dict(settings or {})}
    if narx is None or isinstance(narx, str):
        config = entry.narx(narx or "default")
    elif isinstance(narx, NARXConfig):
        config = narx
    else:
        config = entry.narx("default", **dict(narx))
    model = entry.make(config, seed, chosen, device)
    model.provenance = {"kind": entry.name, **({"preset": name} if name != entry.name else {}),
                        **({"budget": budget} if budget is not None else {}), "seed": int(seed),
                        "settings": {k: _jsonable(v) for k, v in chosen.items()}}
    return model


@dataclass
class Training:
    """A checked training, ready to run (:func:`prepare`): the untrained model, the records it
    fits and those held out for its calibration."""

    model: Any
    records: list[Dataset]
    held: list[Dataset]
    calibrate: "Calibrate | None"

    def run(self, progress: "Progress | None" = None) -> Any:
        """Fit, calibrate and record the provenance; returns the trained model."""
        from .horizon import calibrate as measure

        model, plan = self.model, self.calibrate
        callback = None
        if progress is not None:
            total, unit = model.training_steps()

            def callback(i: int, loss: float) -> None:
                progress(min(int(i), total), total, unit, float(loss))

        t0 = time.perf_counter()
        model.fit(self.records, callback=callback)
        record: dict[str, Any] = {**model.provenance, "train_seconds": time.perf_counter() - t0,
                                  "training_records": [d.name for d in self.records],
                                  "training_samples": int(sum(len(d) for d in self.records))}
        if plan is not None:
            t0 = time.perf_counter()
            model.set_calibration(measure(model, self.held, plan.horizon, plan.propagation))
            record.update(calibration_seconds=time.perf_counter() - t0, calibration_horizon=int(plan.horizon),
                          calibration_propagation=plan.propagation, calibration_records=[d.name for d in self.held],
                          calibration_samples=int(sum(len(d) for d in self.held)))
        model.provenance = record
        return model


def prepare(kind: "str | registry.ModelKind", datasets: Sequence[Dataset], *,
            narx: "NARXConfig | Mapping[str, Any] | str | None" = None, settings: "Mapping[str, Any] | None" = None,
            calibrate: "Calibrate | int | None" = None, budget: "str | None" = None, seed: int = 0,
            device: DeviceLike = "cpu") -> Training:
    """Everything :func:`train` checks before any work (same arguments): the model is built, the
    records checked, the calibration's records held out and checked.

    :raises ValueError: as :func:`train`
    """
    from .horizon import split_for_calibration

    model = build(kind, narx=narx, settings=settings, budget=budget, seed=seed, device=device)
    entry = registry.kind_of(model)
    records = list(datasets)
    if not records:
        raise ValueError("no training data")
    check_training(records, model.narx)  # channels, sample time, long enough
    plan = Calibrate(int(calibrate)) if isinstance(calibrate, int) else calibrate
    if plan is not None and plan.if_variance and not entry.has_variance:
        plan = None
    held: list[Dataset] = []
    if plan is not None:
        if not entry.has_variance:
            raise ValueError(f"{entry.name} has no predictive variance to calibrate")
        if plan.held is None:
            records, held = split_for_calibration(records, plan.fraction)
        else:
            held = list(plan.held)
        check_calibration(held, model.narx, plan.horizon)
    return Training(model, records, held, plan)


def train(kind: "str | registry.ModelKind", datasets: Sequence[Dataset], *,
          narx: "NARXConfig | Mapping[str, Any] | str | None" = None, settings: "Mapping[str, Any] | None" = None,
          calibrate: "Calibrate | int | None" = None, progress: "Progress | None" = None,
          budget: "str | None" = None, seed: int = 0, device: DeviceLike = "cpu") -> Any:
    """Fit a model of ``kind`` on ``datasets``, calibrate it and record its provenance
    (:func:`prepare`, then :meth:`Training.run`).

    :param kind: a registry kind or preset name (:data:`surrogates.registry.PRESETS`), or a kind
    :param datasets: the training records (all at one sample time)
    :param narx: the regressors: a :class:`NARXConfig`, a mapping of its fields over the kind's
        default, or the name of one of the kind's presets (``"default"``, ``"planning"``);
        None: the kind's default
    :param settings: settings of the kind, over the budget's and the preset's
    :param calibrate: a :class:`Calibrate` (or its horizon H alone); None: no calibration
    :param progress: called as training goes (:data:`Progress`)
    :param budget: a named budget of the kind (:attr:`surrogates.registry.ModelKind.budgets`)
    :param seed: the training seed
    :param device: where it trains and computes (:mod:`surrogates.device`)
    :raises ValueError: an unknown kind or setting, records the model cannot use, a calibration
        of a kind without variance or with no held-out record long enough
    """
    return prepare(kind, datasets, narx=narx, settings=settings, calibrate=calibrate, budget=budget, seed=seed,
                   device=device).run(progress)


def check_calibration(held: Sequence[Dataset], narx: NARXConfig, horizon: int) -> None:
    """Refuse a calibration no held-out record is long enough for (``ValueError`` saying what
    is needed and what the longest has)."""
    need = narx.max_lag + int(horizon) + 1
    if not held or not any(len(d) >= need for d in held):
        longest = max((len(d) for d in held), default=0)
        raise ValueError(f"calibration over {horizon} steps: no held-out record is long enough ({need} samples "
                         f"needed for {narx.max_lag} lags and {horizon} steps, the longest has {longest}); "
                         f"calibrate over fewer steps or hold out more")


def _jsonable(value: Any) -> Any:
    """A setting as JSON (dataclasses as dicts, tuples as lists)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    if isinstance(value, tuple):
        return list(value)
    return value
