"""The model contract: what every learned surrogate offers, as :class:`typing.Protocol` s.

Three ways to step a model through the one free-run recursion
(:class:`surrogates.propagation.Propagator`), each a protocol below; a model kind says which
one it implements in its registry entry (:mod:`surrogates.registry`, field ``stepping``), so
nothing probes a model's attributes to find out what it can do:

- :class:`GaussianStepModel` (``stepping="gaussian"``): a NARX regressor row in, a Gaussian
  predictive distribution of the D next outputs (or their increments) out: the MOGP, the
  independent GPs, PITC and FITC. ``mean_jacobian`` (Taylor propagation) exists only where the
  registry entry says ``taylor=True``.
- :class:`DeterministicStepModel` (``stepping="deterministic"``): a NARX regressor row in, the
  next velocities out, no variance: RNN1.
- :class:`RecurrentStepModel` (``stepping="recurrent"``): a hidden state carried between
  steps, started from a window of true velocities: RNN2 and the GRU.

A kind whose registry entry says ``ensemble=True`` (the deep ensembles of the networks,
:mod:`surrogates.networks.ensemble`) also implements :class:`EnsembleStepModel`: K members,
each a Gaussian; it has a predictive variance whatever its stepping (``"gaussian"``: the RNN1
ensemble, whose ``predict`` gives the members' mixture; ``"recurrent"``: the GRU ensemble, whose
hidden state holds every member's and whose ``step_members`` gives their Gaussians), and Monte
Carlo propagation draws one member per particle.

A Gaussian kind whose registry entry says ``physics=True`` (the grey-box) also implements
:class:`PhysicsStepModel` (``nominal_pose``), with which the propagator corrects the pose.

All of them are :class:`Surrogate` s: they hold their NARX configuration and scaler, the
sample time of their training records, train with ``fit`` and save to a model directory
(``model.json`` + ``tensors.pt``, :mod:`surrogates.persistence`) that
:func:`surrogates.registry.load` reads back.

Devices (:mod:`surrogates.device`): every kind is built with ``device`` (``cls(config,
device="cpu")``, the default; ``"cuda"`` where there is one), has ``model.device`` and
``model.to(device)`` (in place, returning the model), and is rebuilt on any device by
``from_state(..., device=)``; a saved model loads on the CPU whatever it was trained on.
Tensors returned by ``predict``/``predict_mean``/``mean_jacobian`` are on the model's device;
NumPy arrays are on the host.

Units: every array in and out of these methods is in the model's scaled units
(:class:`surrogates.narx.Scaler`, each variable's training range mapped to [-1, 1]).

Sizes: D outputs and n_in inputs, the model's ``narx.n_outputs`` and ``narx.n_inputs`` (set by
``fit`` from the training records; REMUS: 6 velocities, 3 commands); the channel names are its
``scaler.outputs`` / ``scaler.inputs``. Callers read the sizes there, never by probing a model.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np
import torch

from remus_env.dataset import Dataset

from .calibration import HorizonCalibration
from .device import DeviceLike
from .narx import NARXConfig, Scaler

#: ``callback(iteration, loss)`` reported by ``fit``
FitCallback = Callable[[int, float], None]


class Surrogate(Protocol):
    """What every model kind has, whatever its family."""

    #: registry name of the kind (``"mogp"``, ``"independent_gp"``, ``"rnn1"``, ...)
    @property
    def kind(self) -> str: ...

    narx: NARXConfig
    scaler: "Scaler | None"
    #: sample time [s] of the training records (None before training if unknown)
    sample_time: "float | None"
    train_seconds: float
    #: ``model.json`` as loaded, and how the model was trained
    #: (:class:`surrogates.persistence.SavedModel`, the base of every kind)
    meta: Mapping[str, Any]
    provenance: Mapping[str, Any]

    @property
    def device(self) -> torch.device:
        """Where the model computes (:func:`surrogates.device.resolve_device`)."""
        ...

    @property
    def trained(self) -> bool: ...

    def fit(self, datasets: Sequence[Dataset], /, *, callback: "FitCallback | None" = None) -> Any:
        """Train on records (returns the model); pass ``callback`` by keyword (the GPs' second
        positional parameter is a scaler)."""
        ...

    def state(self) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
        """(JSON metadata, plain tensors) of the trained model."""
        ...

    def settings(self) -> dict[str, Any]:
        """The registry settings of its configuration (:attr:`surrogates.registry.ModelKind.settings`)."""
        ...

    def training_steps(self) -> tuple[int, str]:
        """(steps ``fit``'s callback counts up to, their unit)."""
        ...

    def warm_start(self) -> dict[str, Any]:
        """Settings that start a new model of this kind from this one (a refit on more data)."""
        ...

    def save(self, directory: "str | os.PathLike[str]") -> Path:
        """Write ``directory/model.json`` + ``directory/tensors.pt`` atomically."""
        ...

    def to(self, device: DeviceLike) -> Any:
        """Move the model to ``device`` in place (its tensors, its cached factors); returns the model."""
        ...


class SurrogateClass(Protocol):
    """A model kind's class as a class object (the registry's ``ModelKind.cls``): built from a
    configuration, rebuilt from a saved model's ``(meta, tensors)``."""

    def __call__(self, config: Any = None, device: DeviceLike = "cpu") -> Surrogate:
        """An untrained model (default configuration for None) on ``device``."""
        ...

    def from_state(self, meta: dict[str, Any], tensors: dict[str, torch.Tensor], where: str = "model",
                   device: DeviceLike = "cpu") -> Surrogate:
        """The trained model described by :meth:`Surrogate.state` on ``device``; ``where`` names it in errors."""
        ...


class GaussianStepModel(Surrogate, Protocol):
    """A NARX model with a Gaussian predictive distribution (GP family).

    The targets are the next velocities, or their increments when ``narx.target == "delta"``
    (the propagator adds the previous velocity back).
    """

    #: horizon calibrations by propagation (:mod:`surrogates.calibration`; empty: uncalibrated)
    calibration: "dict[str, HorizonCalibration]"

    def predict(self, X: "np.ndarray | torch.Tensor", full_cov: bool = True) -> dict[str, torch.Tensor]:
        """``{"mean": (B, D), "cov_f": (B, D, D) latent, "cov_y": (B, D, D) with noise, ...}``."""
        ...

    def predict_mean(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        """(B, D) predictive mean only."""
        ...

    def mean_jacobian(self, X: "np.ndarray | torch.Tensor") -> torch.Tensor:
        """(B, D, p) d mean / d regressors (only where the registry entry has ``taylor=True``)."""
        ...

    @property
    def noise_variance(self) -> np.ndarray:
        """(D,) observation-noise variances (scaled units)."""
        ...

    def nll(self) -> float:
        """Negative log marginal likelihood at the trained hyperparameters."""
        ...


class PhysicsStepModel(GaussianStepModel, Protocol):
    """A Gaussian step model built on a nominal physics step (registry ``physics=True``: the grey-box)."""

    def nominal_pose(self, X: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(scaled nominal velocities (B, 6), nominal pose (B, 6) at the end of the interval) from
        the state [velocities of X, ``pose``] under the command of X (physical pose units)."""
        ...


class EnsembleStepModel(Surrogate, Protocol):
    """A deep ensemble (registry ``ensemble=True``): K members with Gaussian heads.

    A ``"gaussian"`` ensemble (RNN1's) also has :class:`GaussianStepModel`'s ``predict`` and
    ``predict_mean`` (the members' mixture; no ``noise_variance``: each member's variance depends
    on the input and is part of what ``predict`` reports) and ``predict_members``; a
    ``"recurrent"`` one (the GRU's) has :class:`RecurrentStepModel`'s API (``step_hidden``: the
    mixture mean) and ``step_members``.
    """

    #: horizon calibrations by propagation (:mod:`surrogates.calibration`; empty: uncalibrated)
    calibration: "dict[str, HorizonCalibration]"

    @property
    def members(self) -> int:
        """K, the number of members (>= 2)."""
        ...

    def predict_members(self, X: "np.ndarray | torch.Tensor") -> tuple[torch.Tensor, torch.Tensor]:
        """(``"gaussian"`` ensembles) every member's (means, variances) (K, B, D) at regressors (B, p)."""
        ...

    def step_members(self, hidden: np.ndarray, command: np.ndarray,
                     previous: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(``"recurrent"`` ensembles) one step of every member: (means (K, B, D), variances
        (K, B, D), new hidden (B, H)) from the hidden states (B, H), the input (B, n_in) and the
        previous outputs (B, D)."""
        ...


class DeterministicStepModel(Surrogate, Protocol):
    """A NARX model without variance (RNN1)."""

    def one_step(self, X: np.ndarray) -> np.ndarray:
        """(B, D) next outputs (absolute, also for increment targets) at regressors (B, p)."""
        ...


class RecurrentStepModel(Surrogate, Protocol):
    """A model carrying a hidden state between steps (RNN2, GRU)."""

    #: L: true velocities that start the hidden state
    @property
    def init_window(self) -> int: ...

    def initial_hidden(self, velocities: np.ndarray) -> np.ndarray:
        """Hidden states (B, H) from true output windows (B, L, D), oldest row first."""
        ...

    def step_hidden(self, hidden: np.ndarray, command: np.ndarray,
                    previous: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One step: (outputs (B, D), new hidden (B, H)) from the hidden state (B, H), the
        input acting on the predicted sample (B, n_in) and the previous outputs (B, D)."""
        ...
