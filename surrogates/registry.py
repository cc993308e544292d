"""The one registry of model kinds: what the CLI, the study, loading, the report and the
surrogate env know about a model.

Each :class:`ModelKind` names a kind once (the same spelling on the command line, in
``model.json``, in ``results.json`` and in the code), says how to build an untrained model,
which protocol of :mod:`surrogates.contract` it steps with, its default regressors, its
settings (schema and defaults), its named budgets and what its training costs. The layers above
ask the kind, never its family. Adding a model kind is one module implementing those protocols
(with ``settings()`` and ``training_steps()``, on :class:`~surrogates.persistence.SavedModel`)
plus one entry in :data:`KINDS` (see ``docs/design.md``, *Adding a model*); a named variant of
a kind (settings that make it, e.g. a grey-box's nominal set) is one entry in :data:`PRESETS`.
:mod:`surrogates.training` trains any of them.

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

from .anchors import MissingExtra
from .anchors.gpytorch_lmc import GPyTorchLMC
from .anchors.gpytorch_lmc import build as _gpytorch_lmc
from .contract import Surrogate, SurrogateClass
from .device import DeviceLike, resolve_device
from .greybox import GreyBox, GreyBoxConfig, nominal_from_spec
from .mogp import MOGP, MOGPConfig
from .narx import NARXConfig
from .networks import GRU, RNN1, RNN2, GRUEnsemble, RNN1Ensemble, _Network
from .persistence import ModelFileError, load_model_files
from .svgp import SVGP, SVGPConfig

#: what a model kind's ``stepping`` may be (one protocol of :mod:`surrogates.contract` each)
STEPPINGS = ("gaussian", "deterministic", "recurrent")
#: the free-run propagations (:mod:`surrogates.propagation`); each kind has some of them
PROPAGATIONS = ("naive", "mc", "taylor")


@dataclass(frozen=True)
class Cost:
    """What training a kind costs, for planning a study (wall time and memory).

    :param seconds: measured single-job training + simulation seconds at paper size (667
        training samples, 2 cores, default budget)
    :param exponent: how the time grows with the training-set size (``(n / 667) ** exponent``)
    :param per: ``(setting, default)``: the time also scales with ``budget[setting] / default``
    :param matrices: float64 matrices of side N = training samples x outputs held at the peak
        (the coupled kernel of a GP; 0 for kinds whose memory does not grow that way)
    """

    seconds: float
    exponent: float
    per: "tuple[str, float] | None" = None
    matrices: int = 0

    def seconds_for(self, samples: float, budget: Mapping[str, Any]) -> float:
        """Rough single-job wall time [s] for ``samples`` training samples and ``budget``."""
        scale = (samples / 667.0) ** self.exponent
        if self.per is not None and self.per[0] in budget:
            scale *= float(budget[self.per[0]]) / self.per[1]
        return 8.0 + self.seconds * scale


@dataclass(frozen=True)
class ModelKind:
    """One model kind: everything the command line, the study, the sweep and the benchmarks know
    about it.

    :param name: the kind's one spelling (CLI ``--model``, ``model.json`` ``kind``, results keys)
    :param title: short title for tables and figures
    :param family: ``"gp"`` or ``"network"`` (a label for tables; code asks the kind's own fields)
    :param stepping: ``"gaussian"``, ``"deterministic"`` or ``"recurrent"`` (the protocol)
    :param cls: the model class (``cls(config)``, ``cls.from_state(meta, tensors, where)``)
    :param build: ``build(narx, seed, settings) -> untrained model``
    :param settings: the settings ``build`` accepts (the schema; :meth:`defaults` gives their values)
    :param regressors: named NARX presets (:class:`~surrogates.narx.NARXConfig` fields):
        ``"default"`` (what ``remus train`` uses without options) and ``"planning"`` (one lag of
        each and the attitude: the Markov regressors the planners use at 0.5 s)
    :param fixed: NARX fields the kind always has: ``{field: (value, why)}``
    :param refused: NARX field values the kind cannot use: ``{field: (value, why)}``
    :param budgets: named settings presets: ``"quick"`` and ``"full"`` (the planning benchmark
        at its two sizes), ``"loop"`` (each model of :mod:`remus_control.learning`'s loop),
        ``"sweep"`` (each trial of ``remus sweep``)
    :param cost: what training costs (:class:`Cost`)
    :param seeded: results vary from seed to seed (random initial weights): a study trains every
        seed; False: one seed (a GP starts from the data)
    :param likelihood: the model has a log marginal likelihood (``nll()``)
    :param taylor: the model has an analytic mean Jacobian (Taylor propagation)
    :param leave_one_out: the model has closed-form leave-one-out (``press_loo``)
    :param physics: the model has a nominal physics step (``nominal_pose``, the grey-box): the
        propagator corrects the pose integration with it
    :param ensemble: the model is a deep ensemble of K members with Gaussian heads
        (:class:`surrogates.contract.EnsembleStepModel`): it has a predictive variance whatever
        its stepping, and Monte Carlo draws one member per particle
    :param description: one line for ``--help``
    """

    name: str
    title: str
    family: str
    stepping: str
    cls: SurrogateClass
    build: Callable[[NARXConfig, int, Mapping[str, Any]], Any]
    settings: frozenset[str]
    regressors: Mapping[str, Mapping[str, Any]]
    budgets: Mapping[str, Mapping[str, Any]]
    cost: Cost
    fixed: Mapping[str, tuple[Any, str]] = dataclasses.field(default_factory=dict)
    refused: Mapping[str, tuple[Any, str]] = dataclasses.field(default_factory=dict)
    seeded: bool = False
    likelihood: bool = False
    taylor: bool = False
    leave_one_out: bool = False
    physics: bool = False
    ensemble: bool = False
    description: str = ""

    def narx(self, preset: str = "default", **changes: Any) -> NARXConfig:
        """The kind's NARX configuration ``preset`` (:attr:`regressors`) with ``changes``; the
        :attr:`fixed` fields always take the kind's value.

        :raises ValueError: an unknown preset or field
        """
        if preset not in self.regressors:
            raise ValueError(f"{self.name}: unknown regressors {preset!r}; known: {', '.join(self.regressors)}")
        fields = {**self.regressors[preset], **changes, **{k: v for k, (v, _) in self.fixed.items()}}
        return NARXConfig(**fields)

    def budget(self, name: str) -> dict[str, Any]:
        """The settings of the named budget (:attr:`budgets`); ``ValueError`` for an unknown one."""
        if name not in self.budgets:
            raise ValueError(f"{self.name}: unknown budget {name!r}; known: {', '.join(self.budgets)}")
        return dict(self.budgets[name])

    def training_score(self, model: Any) -> str:
        """How well a trained ``model`` of this kind fits, in words: its log marginal likelihood,
        or its final training loss."""
        if self.likelihood:
            return f"log marginal likelihood {-model.nll():.2f}"
        history = getattr(model, "history", [])
        return f"final training loss {history[-1]:.4g}" if history else ""

    def defaults(self) -> dict[str, Any]:
        """The value of every setting of :attr:`settings` when none is given (the model's own)."""
        return {k: v for k, v in self.make().settings().items() if k in self.settings}

    @property
    def has_variance(self) -> bool:
        """True for kinds with a predictive distribution (naive, Monte Carlo, Taylor propagation):
        the Gaussian kinds and the ensembles."""
        return self.stepping == "gaussian" or self.ensemble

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


def _svgp(narx: NARXConfig, seed: int, settings: Mapping[str, Any]) -> SVGP:
    return SVGP(SVGPConfig(narx=narx, seed=seed, **settings))


def _greybox(narx: NARXConfig, seed: int, settings: Mapping[str, Any]) -> GreyBox:
    """Builder of a grey-box model; a NARX configuration without attitude gets ``attitude="sin"``
    (the nominal physics starts from roll and pitch); a ``nominal`` spelled as a preset
    (``perturbed:0.3:1``, :func:`surrogates.greybox.nominal_from_spec`) becomes its parameter set."""
    if narx.attitude == "none":
        narx = dataclasses.replace(narx, attitude="sin")
    settings = dict(settings)
    if isinstance(settings.get("nominal"), str):
        settings["nominal"] = nominal_from_spec(settings["nominal"])
    return GreyBox(GreyBoxConfig(narx=narx, seed=seed, **settings))


def _network(cls: type[_Network]) -> Callable[[NARXConfig, int, Mapping[str, Any]], _Network]:
    """Builder of a network (its class turns the settings into a configuration)."""

    def build(narx: NARXConfig, seed: int, settings: Mapping[str, Any]) -> _Network:
        return cls(cls.configure(narx, seed, settings))

    return build


_BUDGET_SETTINGS = frozenset({"restarts", "max_iter", "max_iter_independent"})
#: the MOGP's: its budget, its hyperprior (``"none"``: ML-II; :mod:`surrogates.hyperprior`), its
#: latent processes and noise floor (a number or ``"auto"``: chosen by held-out NLPD)
_GP_SETTINGS = _BUDGET_SETTINGS | {"hyperprior", "Q", "noise_floor"}
_SPARSE_SETTINGS = _GP_SETTINGS | {"num_inducing"}
_NET_SETTINGS = frozenset({"restarts", "epochs", "hidden"})
#: the ensembles': K members (>= 2), their epochs and size, bootstrap resampling
_ENSEMBLE_SETTINGS = frozenset({"members", "epochs", "hidden", "bootstrap"})
_GREYBOX_SETTINGS = _BUDGET_SETTINGS | {"num_inducing", "nominal", "inference", "coupled", "identify"}

#: the paper's regressors (3 lags of each), and the planners' (one lag of each and the attitude)
_PAPER = {"output_lags": 3, "input_lags": 3, "layout": "all", "target": "absolute", "attitude": "none"}
_PLANNING = {"output_lags": 1, "input_lags": 1, "layout": "all", "target": "delta", "attitude": "sin"}
_REGRESSORS = {"default": _PAPER, "planning": _PLANNING}
#: the grey-box's: with the attitude, one lag of each is the vehicle's whole state; the GP learns
#: the residual of the absolute nominal step
_GREYBOX_DEFAULT = GreyBoxConfig().narx.to_dict()  # the class's own default, stated once there
_GREYBOX_REGRESSORS = {"default": _GREYBOX_DEFAULT, "planning": _GREYBOX_DEFAULT}
_GREYBOX_FIXED = {"attitude": ("sin", "its nominal physics starts from roll and pitch: it always uses --attitude sin"),
                  "target": ("absolute", "its GP learns the residual of the absolute nominal step")}
_RECURRENT_REFUSED = {"attitude": ("sin", "a recurrent network: its inputs are the commands only")}

_EXACT_SWEEP = {"restarts": 1, "max_iter": 20, "max_iter_independent": 20}
_SPARSE_SWEEP = {"restarts": 1, "max_iter": 25, "max_iter_independent": 25}
#: the nominal set the planning benchmark and the learning loop give the grey-box: every
#: hydrodynamic and fin coefficient off by +/-30 %, signs drawn with seed 1
_PLANNING_ERROR = "0.3:1"
PLANNING_NOMINAL = f"perturbed:{_PLANNING_ERROR}"
_SPARSE_QUICK = {"num_inducing": 96, "max_iter": 25}
_SPARSE_BUDGETS = {"quick": _SPARSE_QUICK, "full": {"num_inducing": 192, "max_iter": 40}, "loop": _SPARSE_QUICK,
                   "sweep": _SPARSE_SWEEP}
_EXACT_BUDGETS: dict[str, dict[str, Any]] = {"quick": {}, "full": {}, "loop": {}, "sweep": _EXACT_SWEEP}
#: the networks: Levenberg-Marquardt epochs over 24 000 rows are minutes each
_NET_FULL = {"restarts": 1, "epochs": 20}
_NET_BUDGETS = {"quick": {"restarts": 1, "epochs": 10}, "full": _NET_FULL, "loop": _NET_FULL, "sweep": _NET_FULL}
#: the ensembles: five members each; Adam epochs over all rows (RNN1) or of 4 window batches (GRU)
#: (their costs: ``benchmarks/bench_ensemble.py`` on 2 400 samples, 5 members, RNN1's 60 epochs 26.5 s, the
#: GRU's 40 epochs 158 s on two busy cores, scaled to 667 samples and the default epochs: upper bounds)
_RNN1_ENSEMBLE_BUDGETS = {"quick": {"members": 5, "epochs": 60}, "full": {"members": 5, "epochs": 100},
                          "loop": {"members": 5, "epochs": 100}, "sweep": {"members": 5, "epochs": 60}}
_GRU_ENSEMBLE_BUDGETS = {"quick": {"members": 5, "epochs": 40}, "full": {"members": 5, "epochs": 80},
                         "loop": {"members": 5, "epochs": 80}, "sweep": {"members": 5, "epochs": 40}}
#: float64 (N x N) matrices of the kernel over N = training samples x outputs a GP holds at its
#: peak (exact MOGP measured: about 10 to 15; e.g. 1.57 GB peak at N = 4002, the paper's size,
#: against 2.6 GB estimated)
_GP_MATRICES = 16
_GP_COST = Cost(100.0, 2.5, ("max_iter", 40.0), _GP_MATRICES)

#: the GPyTorch anchor (:mod:`surrogates.anchors.gpytorch_lmc`): L-BFGS iterations (exact),
#: inducing points and Adam epochs (variational)
_ANCHOR_SETTINGS = frozenset({"max_iter", "num_inducing", "epochs", "minibatch", "num_latents", "inference",
                              "exact_limit"})
#: (the benchmarks' quick budget takes the variational path at every size: the exact one costs
#: minutes per L-BFGS run near its 1 000-row limit)
_ANCHOR_QUICK: dict[str, Any] = {"num_inducing": 96, "epochs": 10}
_ANCHOR_BUDGETS: dict[str, dict[str, Any]] = {
    "quick": {**_ANCHOR_QUICK, "inference": "variational"}, "full": {"num_inducing": 192, "epochs": 8},
    "loop": _ANCHOR_QUICK, "sweep": {"max_iter": 20, "epochs": 20}}
#: the variational MOGP: epochs over the training rows (its minibatch follows the rows: svgp.default_batch)
_SVGP_SETTINGS = frozenset({"Q", "num_inducing", "batch_size", "epochs", "lr"})
_SVGP_BUDGETS = {"quick": {"epochs": 20}, "full": {"epochs": 30}, "loop": {"epochs": 20}, "sweep": {"epochs": 10}}
#: linear in the rows and the epochs (measured on shared cores: 428 s for 24 000 samples and 30 epochs)
_SVGP_COST = Cost(15.0, 1.0, ("epochs", 30.0))

#: every model kind, in the order tables list them
KINDS: dict[str, ModelKind] = {k.name: k for k in (
    ModelKind("mogp", "MOGP", "gp", "gaussian", MOGP, _gp(True, "exact"), _GP_SETTINGS, _REGRESSORS,
              _EXACT_BUDGETS, _GP_COST, likelihood=True, taylor=True, leave_one_out=True,
              description="convolved multi-output GP, exact inference"),
    ModelKind("independent_gp", "indep. GP", "gp", "gaussian", MOGP, _gp(False, "exact"), _GP_SETTINGS, _REGRESSORS,
              _EXACT_BUDGETS, Cost(35.0, 2.0, None, _GP_MATRICES), likelihood=True, taylor=True,
              leave_one_out=True, description="one GP per output (the MOGP without coupling)"),
    ModelKind("mogp_pitc", "MOGP PITC", "gp", "gaussian", MOGP, _gp(True, "pitc"), _SPARSE_SETTINGS, _REGRESSORS,
              _SPARSE_BUDGETS, _GP_COST, likelihood=True, description="sparse MOGP, PITC (predictions PIC)"),
    ModelKind("mogp_fitc", "MOGP FITC", "gp", "gaussian", MOGP, _gp(True, "fitc"), _SPARSE_SETTINGS, _REGRESSORS,
              _SPARSE_BUDGETS, _GP_COST, likelihood=True, description="sparse MOGP, FITC"),
    ModelKind("mogp_svgp", "MOGP SVGP", "gp", "gaussian", SVGP, _svgp, _SVGP_SETTINGS, _REGRESSORS, _SVGP_BUDGETS,
              _SVGP_COST, seeded=True,
              description="variational convolved MOGP: minibatches, natural gradients, Q latent processes"),
    ModelKind("greybox", "grey-box", "gp", "gaussian", GreyBox, _greybox, _GREYBOX_SETTINGS, _GREYBOX_REGRESSORS,
              {**{k: {**v, "nominal": PLANNING_NOMINAL} for k, v in _SPARSE_BUDGETS.items() if k != "sweep"},
               "sweep": _SPARSE_SWEEP}, _GP_COST, fixed=_GREYBOX_FIXED, likelihood=True,
              physics=True, description="nominal physics (a given parameter set) + GP on its residual"),
    ModelKind("rnn1", "RNN1", "network", "deterministic", RNN1, _network(RNN1), _NET_SETTINGS | {"layers"},
              _REGRESSORS, _NET_BUDGETS, Cost(30.0, 1.0, ("epochs", 200.0)), seeded=True,
              description="NARX MLP, Levenberg-Marquardt (the paper's RNN1)"),
    ModelKind("rnn2", "RNN2", "network", "recurrent", RNN2, _network(RNN2), _NET_SETTINGS, _REGRESSORS,
              _NET_BUDGETS, Cost(45.0, 1.0, ("epochs", 200.0)), refused=_RECURRENT_REFUSED, seeded=True,
              description="Elman network, Levenberg-Marquardt through time (the paper's RNN2)"),
    ModelKind("gru", "GRU", "network", "recurrent", GRU, _network(GRU), _NET_SETTINGS, _REGRESSORS,
              {**_NET_BUDGETS, "sweep": {"restarts": 1, "epochs": 40}}, Cost(40.0, 1.0, ("epochs", 300.0)),
              refused=_RECURRENT_REFUSED, seeded=True,
              description="GRU, Adam with truncated backpropagation through time"),
    ModelKind("rnn1_ensemble", "RNN1 ensemble", "network", "gaussian", RNN1Ensemble, _network(RNN1Ensemble),
              _ENSEMBLE_SETTINGS | {"layers"}, _REGRESSORS, _RNN1_ENSEMBLE_BUDGETS, Cost(12.0, 1.0, ("epochs", 100.0)),
              seeded=True, ensemble=True,
              description="deep ensemble of RNN1 MLPs with Gaussian heads (PETS): a predictive variance"),
    ModelKind("gru_ensemble", "GRU ensemble", "network", "recurrent", GRUEnsemble, _network(GRUEnsemble),
              _ENSEMBLE_SETTINGS, _REGRESSORS, _GRU_ENSEMBLE_BUDGETS, Cost(330.0, 1.0, ("epochs", 300.0)),
              refused=_RECURRENT_REFUSED, seeded=True, ensemble=True,
              description="deep ensemble of GRUs with Gaussian heads (PETS): a predictive variance"),
    ModelKind("gpytorch_lmc", "GPyTorch LMC", "gp", "gaussian", GPyTorchLMC, _gpytorch_lmc, _ANCHOR_SETTINGS,
              _REGRESSORS, _ANCHOR_BUDGETS, Cost(150.0, 3.0, ("max_iter", 40.0), _GP_MATRICES),
              description="GPyTorch multitask GP (LMC): exact up to 1 000 rows, variational above (anchors extra)"),
)}


@dataclass(frozen=True)
class Preset:
    """A named variant of a kind: the kind and the settings that make it (a user trains it with
    ``remus train --model NAME``; the saved model is of ``kind`` and records the preset's name).

    :param name: the preset's spelling
    :param kind: the registry kind it trains
    :param settings: settings it fixes (the command line's options may still override them)
    :param description: one line for ``--help``
    """

    name: str
    kind: str
    settings: Mapping[str, Any]
    description: str = ""


#: the hyperprior of the MAP presets: std 0.5 on the log of each width, sensitivity and noise
MOGP_PRIOR = "ell=0.5,S=0.5,noise=0.5"
#: the grey-box's variants: the nominal set of each has every hydrodynamic and fin coefficient
#: off by +/-30 % (signs drawn with seed 1, :data:`PLANNING_NOMINAL`), and one of them more
#: (:data:`surrogates.greybox.NOMINAL_PRESETS`)
PRESETS: dict[str, Preset] = {p.name: p for p in (
    Preset("greybox_fixed", "greybox", {"nominal": PLANNING_NOMINAL, "identify": False},
           "grey-box on a +/-30 % nominal set kept as given (the GP learns the whole residual)"),
    Preset("greybox_structural", "greybox", {"nominal": f"structural:{_PLANNING_ERROR}"},
           "grey-box whose nominal propeller law ignores the rpm (an error no coefficient can fix)"),
    Preset("greybox_added_mass", "greybox", {"nominal": f"added_mass:{_PLANNING_ERROR}"},
           "grey-box whose added masses and inertias are off by +/-30 % too (not identified)"),
    Preset("mogp_fitc_auto", "mogp_fitc", {"Q": "auto", "noise_floor": "auto"},
           "sparse MOGP, FITC, its latent processes (1-4) and noise floor chosen by held-out NLPD"),
    Preset("mogp_fitc_map", "mogp_fitc", {"hyperprior": MOGP_PRIOR},
           "sparse MOGP, FITC, trained by MAP (log-normal hyperpriors at the data's heuristic start)"),
    Preset("mogp_fitc_auto_map", "mogp_fitc", {"Q": "auto", "noise_floor": "auto", "hyperprior": MOGP_PRIOR},
           "mogp_fitc_auto trained by MAP"),
)}


def resolve(name: str) -> tuple[ModelKind, dict[str, Any]]:
    """(kind, settings) of a kind or :data:`PRESETS` name; ``ValueError`` naming both lists otherwise."""
    if name in PRESETS:
        preset = PRESETS[name]
        return KINDS[preset.kind], dict(preset.settings)
    if name in KINDS:
        return KINDS[name], {}
    raise ValueError(f"unknown model kind {name!r}; known kinds: {', '.join(KINDS)}; presets: {', '.join(PRESETS)}")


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
    """Load any saved model from its directory (``model.json`` + ``tensors.pt``), with its
    metadata: ``model.meta`` is the checked ``model.json``, ``model.provenance`` its training
    record (:class:`~surrogates.persistence.SavedModel`), so nothing reads the file again.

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
    except (ModelFileError, MissingExtra):
        raise
    except (ValueError, TypeError, KeyError, IndexError, AttributeError, OverflowError, RuntimeError) as e:
        # a check the kind's from_state does not make itself: still bad content, never a traceback
        raise ModelFileError(f"{where}: the {entry.name} model's content does not fit together "
                             f"({type(e).__name__}: {str(e)[:300]})") from None
    if model.kind != entry.name:
        raise ModelFileError(f"{where}: model.json says kind {entry.name!r} but its configuration is that of "
                             f"{model.kind!r}")
    provenance = meta.get("provenance", {})
    if not isinstance(provenance, dict):
        raise ModelFileError(f"{where}: model.json 'provenance' must be an object, got {type(provenance).__name__}")
    model.meta = meta
    model.provenance = provenance
    return model
