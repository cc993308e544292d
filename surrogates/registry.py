"""The one registry of model kinds: what the CLI, the study, loading, the report and the
surrogate env know about a model.

Each :class:`ModelKind` names a kind once (the same spelling on the command line, in
``model.json``, in ``results.json`` and in the code), says how to build an untrained model,
which family it belongs to and which protocol of :mod:`surrogates.contract` it steps with.
Adding a model kind is one module implementing those protocols plus one line in
:data:`KINDS` (see ``docs/design.md``, *Adding a model*).

:func:`load` reads any saved model directory and rebuilds it through its kind's class.

Devices: :func:`make` and :func:`load` take ``device`` (default ``"cpu"``; :mod:`surrogates.device`).
A model always loads whatever device it was trained on (the files hold CPU tensors); the
device is checked before the files are read, so an unavailable one is a
:class:`~surrogates.device.DeviceError`, never a :class:`ModelFileError`.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from .contract import Surrogate, SurrogateClass
from .device import DeviceLike, resolve_device
from .greybox import GreyBox, GreyBoxConfig
from .mogp import MOGP, MOGPConfig
from .narx import NARXConfig
from .persistence import ModelFileError, load_model_files
from .rnn import GRU, RNN1, RNN2, _Network

#: what a model kind's ``stepping`` may be (one protocol of :mod:`surrogates.contract` each)
STEPPINGS = ("gaussian", "deterministic", "recurrent")
#: the free-run propagations (:mod:`surrogates.propagation`); each kind has some of them
PROPAGATIONS = ("naive", "mc", "taylor")


@dataclass(frozen=True)
class ModelKind:
    """One model kind.

    :param name: the kind's one spelling (CLI ``--model``, ``model.json`` ``kind``, results keys)
    :param title: short title for tables and figures
    :param family: ``"gp"`` or ``"network"``
    :param stepping: ``"gaussian"``, ``"deterministic"`` or ``"recurrent"`` (the protocol)
    :param cls: the model class (``cls(config)``, ``cls.from_state(meta, tensors, where)``)
    :param build: ``build(narx, seed, settings) -> untrained model``
    :param settings: training-budget keys ``build`` accepts
    :param taylor: the model has an analytic mean Jacobian (Taylor propagation)
    :param leave_one_out: the model has closed-form leave-one-out (``press_loo``)
    :param physics: the model has a nominal physics step (``nominal_pose``, the grey-box): the
        propagator corrects the pose integration with it
    :param description: one line for ``--help``
    """

    name: str
    title: str
    family: str
    stepping: str
    cls: SurrogateClass
    build: Callable[[NARXConfig, int, Mapping[str, Any]], Any]
    settings: frozenset[str]
    taylor: bool = False
    leave_one_out: bool = False
    physics: bool = False
    description: str = ""

    @property
    def has_variance(self) -> bool:
        """True for kinds with a predictive distribution (naive, Monte Carlo, Taylor propagation)."""
        return self.stepping == "gaussian"

    @property
    def propagations(self) -> tuple[str, ...]:
        """The propagations this kind has: ``"naive"`` always, ``"mc"`` with a predictive
        variance, ``"taylor"`` with an analytic mean Jacobian."""
        return ("naive",) + (("mc",) if self.has_variance else ()) + (("taylor",) if self.taylor else ())

    def check_propagation(self, propagation: str, where: str = "") -> None:
        """Raise ``ValueError`` naming the propagations this kind has unless it has ``propagation``.

        :param propagation: ``"naive"``, ``"mc"`` or ``"taylor"``
        :param where: prefix of the message (e.g. ``"model models/rnn1: "``)
        """
        if propagation not in PROPAGATIONS:
            raise ValueError(f"{where}propagation must be one of {PROPAGATIONS}, got {propagation!r}")
        if propagation in self.propagations:
            return
        if not self.has_variance:
            why = f"{self.name} has no predictive variance"
        else:
            why = f"{self.name} has no analytic mean Jacobian (Taylor propagation needs that of an exact GP)"
        have = ", ".join(repr(p) for p in self.propagations)
        raise ValueError(f"{where}{why}: propagation {propagation!r} is not available; {self.name} has only {have}")

    def make(self, narx: "NARXConfig | None" = None, seed: int = 0,
             settings: "Mapping[str, Any] | None" = None, device: DeviceLike = "cpu") -> Any:
        """An untrained model of this kind.

        :param narx: lags, layout and target (default :class:`NARXConfig`)
        :param seed: training seed
        :param settings: budget keys among :attr:`settings` (e.g. ``restarts``, ``max_iter``,
            ``epochs``)
        :param device: where it trains and computes (:mod:`surrogates.device`)
        :raises surrogates.device.DeviceError: an unknown or unavailable device
        """
        dev = resolve_device(device)
        settings = dict(settings or {})
        unknown = set(settings) - self.settings
        if unknown:
            raise ValueError(f"{self.name}: unknown settings {sorted(unknown)}; allowed {sorted(self.settings)}")
        return self.build(narx or NARXConfig(), int(seed), settings).to(dev)


def _gp(coupled: bool, inference: str) -> Callable[[NARXConfig, int, Mapping[str, Any]], MOGP]:
    def build(narx: NARXConfig, seed: int, settings: Mapping[str, Any]) -> MOGP:
        return MOGP(MOGPConfig(narx=narx, coupled=coupled, inference=inference, seed=seed, **settings))

    return build


def _greybox(narx: NARXConfig, seed: int, settings: Mapping[str, Any]) -> GreyBox:
    """Builder of a grey-box model; a NARX configuration without attitude gets ``attitude="sin"``
    (the nominal physics starts from roll and pitch)."""
    if narx.attitude == "none":
        narx = dataclasses.replace(narx, attitude="sin")
    return GreyBox(GreyBoxConfig(narx=narx, seed=seed, **settings))


def _network(cls: type[_Network], lm: bool) -> Callable[[NARXConfig, int, Mapping[str, Any]], _Network]:
    """Builder of a network; ``lm``: ``epochs`` counts Levenberg-Marquardt epochs (``config.lm``)."""

    def build(narx: NARXConfig, seed: int, settings: Mapping[str, Any]) -> _Network:
        config = cls.config_cls()
        changes: dict[str, Any] = {"seed": seed, "narx": narx}
        if "restarts" in settings:
            changes["restarts"] = int(settings["restarts"])
        if "epochs" in settings:
            if lm:
                changes["lm"] = dataclasses.replace(config.lm, epochs=int(settings["epochs"]))
            else:
                changes["epochs"] = int(settings["epochs"])
        return cls(dataclasses.replace(config, **changes))

    return build


_GP_SETTINGS = frozenset({"restarts", "max_iter", "max_iter_independent"})
_SPARSE_SETTINGS = _GP_SETTINGS | {"num_inducing"}
_NET_SETTINGS = frozenset({"restarts", "epochs"})
_GREYBOX_SETTINGS = _SPARSE_SETTINGS | {"nominal", "inference", "coupled", "identify"}

#: every model kind, in the order tables list them
KINDS: dict[str, ModelKind] = {k.name: k for k in (
    ModelKind("mogp", "MOGP", "gp", "gaussian", MOGP, _gp(True, "exact"), _GP_SETTINGS, taylor=True,
              leave_one_out=True, description="convolved multi-output GP, exact inference"),
    ModelKind("independent_gp", "indep. GP", "gp", "gaussian", MOGP, _gp(False, "exact"), _GP_SETTINGS,
              taylor=True, leave_one_out=True, description="one GP per output (the MOGP without coupling)"),
    ModelKind("mogp_pitc", "MOGP PITC", "gp", "gaussian", MOGP, _gp(True, "pitc"), _SPARSE_SETTINGS,
              description="sparse MOGP, PITC (predictions PIC)"),
    ModelKind("mogp_fitc", "MOGP FITC", "gp", "gaussian", MOGP, _gp(True, "fitc"), _SPARSE_SETTINGS,
              description="sparse MOGP, FITC"),
    ModelKind("greybox", "grey-box", "gp", "gaussian", GreyBox, _greybox, _GREYBOX_SETTINGS, physics=True,
              description="nominal physics (a given parameter set) + GP on its residual"),
    ModelKind("rnn1", "RNN1", "network", "deterministic", RNN1, _network(RNN1, lm=True), _NET_SETTINGS,
              description="NARX MLP, Levenberg-Marquardt (the paper's RNN1)"),
    ModelKind("rnn2", "RNN2", "network", "recurrent", RNN2, _network(RNN2, lm=True), _NET_SETTINGS,
              description="Elman network, Levenberg-Marquardt through time (the paper's RNN2)"),
    ModelKind("gru", "GRU", "network", "recurrent", GRU, _network(GRU, lm=False), _NET_SETTINGS,
              description="GRU, Adam with truncated backpropagation through time"),
)}


def get(name: str) -> ModelKind:
    """The registry entry of ``name``; ``ValueError`` naming the known kinds otherwise."""
    try:
        return KINDS[name]
    except KeyError:
        raise ValueError(f"unknown model kind {name!r}; known kinds: {', '.join(KINDS)}") from None


def kind_of(model: Surrogate) -> ModelKind:
    """The registry entry of a model object (by its ``kind``); ``ValueError`` for anything else."""
    name = getattr(model, "kind", None)  # the one place that looks at an object to find its kind
    if not isinstance(name, str) or name not in KINDS:
        raise ValueError(f"{type(model).__name__} is not a model of a registered kind ({', '.join(KINDS)})")
    return KINDS[name]


def make(name: str, narx: "NARXConfig | None" = None, seed: int = 0,
         settings: "Mapping[str, Any] | None" = None, device: DeviceLike = "cpu") -> Any:
    """An untrained model of kind ``name`` (see :meth:`ModelKind.make`)."""
    return get(name).make(narx, seed, settings, device)


def load(directory: "str | os.PathLike[str]", device: DeviceLike = "cpu") -> Any:
    """Load any saved model from its directory (``model.json`` + ``tensors.pt``).

    :param directory: the model directory
    :param device: where the loaded model computes, whatever device it was trained on
    :raises surrogates.device.DeviceError: an unknown or unavailable device (checked first)
    :raises surrogates.persistence.ModelFileError: missing, corrupt, foreign, of an unknown kind
        or not fitting its configuration -- the only exception bad directory content raises
    """
    dev = resolve_device(device)
    meta, tensors = load_model_files(directory)
    where = f"model {directory}"
    entry = KINDS.get(meta["kind"])
    if entry is None:
        raise ModelFileError(f"{where}: unknown model kind {meta['kind'][:80]!r}; known kinds: {', '.join(KINDS)}")
    try:
        model = entry.cls.from_state(meta, tensors, where=where, device=dev)
    except ModelFileError:
        raise
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, OverflowError, RuntimeError) as e:
        # a check the kind's from_state does not make itself: still bad content, never a traceback
        raise ModelFileError(f"{where}: the {entry.name} model's content does not fit together "
                             f"({type(e).__name__}: {str(e)[:300]})") from None
    if model.kind != entry.name:
        raise ModelFileError(f"{where}: model.json says kind {entry.name!r} but its configuration is that of "
                             f"{model.kind!r}")
    return model
