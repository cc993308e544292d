"""What the three networks share: parameter layouts, training records and their split, the
configuration checks and the base classes (:class:`_Network`: data handling, restarts, the
free-run API and persistence; :class:`_LMNetwork`: Levenberg-Marquardt training).
"""

from __future__ import annotations

import dataclasses
import math
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Callable, Iterator, Mapping, Sequence

import numpy as np
import torch

from remus_env.dataset import Dataset
from remus_env.state import PHI, THETA

from ..device import DeviceLike, resolve_device
from ..narx import (
    NARXConfig,
    Scaler,
    attitude_regressors,
    check_dataset,
    check_model_channels,
    common_sample_time,
    record_segments,
)
from ..persistence import ModelFileError, SavedModel, read_training
from ..rnn_lm import LMConfig, LMResult, levenberg_marquardt

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

F64 = torch.float64
F32 = torch.float32
Callback = Callable[[int, float], None]


# ----------------------------------------------------------------------------- helpers
@dataclass(frozen=True)
class ParamLayout:
    """Names and shapes of the tensors packed into one flat parameter vector (for LM)."""

    shapes: tuple[tuple[str, tuple[int, ...]], ...]

    @property
    def size(self) -> int:
        return sum(math.prod(s) for _, s in self.shapes)

    def unflatten(self, theta: torch.Tensor) -> dict[str, torch.Tensor]:
        """Views of ``theta`` (P,) as named tensors."""
        out, i = {}, 0
        for name, shape in self.shapes:
            n = math.prod(shape)
            out[name] = theta[i:i + n].reshape(shape)
            i += n
        return out

    def flatten(self, params: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([params[name].reshape(-1) for name, _ in self.shapes])

    def check(self, tensors: dict[str, torch.Tensor], where: str) -> None:
        """Raise :class:`ModelFileError` unless ``tensors`` has exactly these names and shapes."""
        expected = dict(self.shapes)
        if set(tensors) != set(expected):
            raise ModelFileError(f"{where}: tensors {sorted(tensors)} do not match the configuration's {sorted(expected)}")
        bad = [f"{k} {tuple(tensors[k].shape)} (expected {expected[k]})" for k in expected
               if tuple(tensors[k].shape) != tuple(expected[k])]
        if bad:
            raise ModelFileError(f"{where}: tensor shapes do not fit the configuration: {', '.join(bad)}")


@contextmanager
def one_thread() -> Iterator[None]:
    """Run a block on one intra-op thread, then restore the setting.

    Recurrences are chains of small operations: extra threads only add synchronisation, and
    on a busy machine each parallel region waits for a descheduled thread (measured on a
    busy 2-core machine: RNN2 epochs 12x, RNN1 epochs 4x slower with 2 threads than with 1).
    """
    n = torch.get_num_threads()
    if n == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _uniform(gen: torch.Generator, shape: tuple[int, ...], bound: float, dtype: torch.dtype = F64) -> torch.Tensor:
    return (torch.rand(shape, generator=gen, dtype=dtype, device=gen.device) * 2.0 - 1.0) * bound


@dataclass
class _Record:
    """One training record in scaled units: ``v`` (n, 6), ``c`` (n, 3); samples ``< n_fit`` are
    for fitting, the rest the validation block."""

    v: torch.Tensor
    c: torch.Tensor
    n_fit: int
    dataset: Dataset

    @property
    def n(self) -> int:
        return int(self.v.shape[0])


def _split_point(n: int, val_fraction: float, L: int, name: str) -> int:
    """First sample of the validation block of a record of ``n`` samples (``n`` if none)."""
    n_val = int(round(val_fraction * n)) if val_fraction > 0 else 0
    n_fit = n - n_val
    if val_fraction > 0 and n_val < 1:
        raise ValueError(f"dataset {name!r}: {n} samples are too few for a {val_fraction:.0%} validation block")
    if n_fit < L + 2:
        raise ValueError(f"dataset {name!r}: {n} samples are too few: {n_fit} before the validation block, "
                         f"need at least {L + 2} for {L} lags")
    return n_fit


def _finite_list(values: Sequence[float]) -> list["float | None"]:
    return [float(v) if math.isfinite(v) else None for v in values]


def _mse_or_inf(pred: torch.Tensor, truth: torch.Tensor) -> float:
    value = float(torch.mean((pred - truth) ** 2))
    return value if math.isfinite(value) else math.inf


# ----------------------------------------------------------------------------- configs
class _ConfigIO:
    """to_dict / from_dict shared by the network configs (nested LMConfig and NARXConfig)."""

    def to_dict(self: DataclassInstance) -> dict[str, Any]:  # the configs using it are dataclasses
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]):
        return cls(**_nested(d))


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_number(value: Any) -> bool:
    """A finite number (not bool; an int too large for a float is not)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        return False
    return bool(-1e308 < value < 1e308)  # compares huge ints exactly, without converting them


def _check_ints(config: Any, names: Sequence[str], least: int = 1) -> None:
    """Integer fields >= ``least`` (not bool, not float: they size tensors), stored as int."""
    for name in names:
        value = getattr(config, name)
        if not _is_int(value) or value < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
        object.__setattr__(config, name, int(value))


def _check_common(config: Any) -> None:
    if not isinstance(config.narx, NARXConfig):
        raise ValueError(f"narx must be a NARXConfig, got {type(config.narx).__name__}")
    lm = getattr(config, "lm", None)
    if lm is not None and not isinstance(lm, LMConfig):
        raise ValueError(f"lm must be an LMConfig, got {type(lm).__name__}")
    if not _is_number(config.val_fraction) or not 0.0 <= config.val_fraction < 0.5:
        raise ValueError(f"val_fraction must be in [0, 0.5), got {config.val_fraction}")
    _check_ints(config, ("restarts",))
    _check_ints(config, ("seed",), least=0)


def _nested(d: dict[str, Any]) -> dict[str, Any]:
    d = dict(d)
    d["narx"] = NARXConfig(**d["narx"])
    if "lm" in d:
        d["lm"] = LMConfig(**d["lm"])
    return d


# ----------------------------------------------------------------------------- base class
class _Network(SavedModel):
    """Shared data handling, restarts, free-run API and persistence of the three networks."""

    kind = ""
    config_cls: Any = None
    description = ""
    #: the NARX regressors may hold the attitude (RNN1 and its ensemble; not the recurrent networks)
    narx_attitude = False

    def __init__(self, config: Any = None, device: DeviceLike = "cpu") -> None:
        self.config = config or self.config_cls()
        #: where the weights live and the network computes
        self.device = resolve_device(device)
        #: the device ``fit`` ran on (recorded in ``model.json``; None before training)
        self.trained_device: "str | None" = None
        self.narx: NARXConfig = self.config.narx
        self.scaler: "Scaler | None" = None
        self.train_seconds = 0.0
        self.history: list[float] = []
        self.training: dict[str, Any] = {}
        self.sample_time: "float | None" = None
        self.trained_on: list[str] = []

    @property
    def name(self) -> str:
        return self.kind

    @classmethod
    def configure(cls, narx: NARXConfig, seed: int, settings: Mapping[str, Any]) -> Any:
        """The configuration of registry ``settings`` (``restarts``, ``epochs``: Levenberg-Marquardt
        epochs where the network trains with it, ``hidden``: units per layer, ``layers``: RNN1's
        hidden layers, 1..8) on the defaults.

        :raises ValueError: a size or layer count the network cannot have
        """
        config = cls.config_cls()
        changes: dict[str, Any] = {"seed": int(seed), "narx": narx}
        if "restarts" in settings:
            changes["restarts"] = int(settings["restarts"])
        if "epochs" in settings:
            if hasattr(config, "lm"):
                changes["lm"] = dataclasses.replace(config.lm, epochs=int(settings["epochs"]))
            else:
                changes["epochs"] = int(settings["epochs"])
        if "hidden" in settings or "layers" in settings:
            current = config.hidden
            size = settings.get("hidden", current[0] if isinstance(current, tuple) else current)
            if isinstance(current, tuple):
                layers = settings.get("layers", len(current))
                if isinstance(layers, bool) or not isinstance(layers, int) or not 1 <= layers <= 8:
                    raise ValueError(f"layers must be an integer in 1..8, got {layers!r}")
                size = (size,) * layers
            changes["hidden"] = size
        return dataclasses.replace(config, **changes)

    def settings(self) -> dict[str, Any]:
        """The registry settings of this network's configuration (:meth:`configure`'s keys)."""
        c = self.config
        hidden = c.hidden
        out = {"restarts": int(c.restarts), "epochs": int(c.lm.epochs if hasattr(c, "lm") else c.epochs),
               "hidden": int(hidden[0]) if isinstance(hidden, tuple) else int(hidden)}
        if isinstance(hidden, tuple):
            out["layers"] = len(hidden)
        return out

    def training_steps(self) -> tuple[int, str]:
        """(steps ``fit``'s callback counts up to, their unit): epochs over all restarts."""
        return max(1, int(self.total_epochs)), "epoch"

    @property
    def init_window(self) -> int:
        """L: true velocities given to :meth:`free_run` (= ``narx.max_lag``)."""
        return self.narx.max_lag

    @property
    def total_epochs(self) -> int:
        """Upper bound of the epochs reported to ``fit``'s callback (all restarts)."""
        return self._epochs_per_restart() * self.config.restarts

    @property
    def trained(self) -> bool:
        raise NotImplementedError

    # ------------------------------------------------------------------ data
    def _records(self, datasets: Sequence[Dataset]) -> list[_Record]:
        """Check the datasets, fit the scaler on them and split each into fit / validation."""
        datasets = list(datasets)
        if not datasets:
            raise ValueError("no training data")
        self._resize(self.narx.sized_for(datasets))
        L = self.init_window
        for d in datasets:
            check_dataset(d, self.narx)
        sample_time = common_sample_time(datasets)  # ValueError naming both records and times
        self.scaler = Scaler.fit(datasets)  # ValueError naming two records of different channels
        pieces = [piece for d in datasets for piece in self._pieces(d)]
        splits = [_split_point(len(d), self.config.val_fraction, L, d.name) for d in pieces]
        out = []
        for d, n_fit in zip(pieces, splits):
            v = torch.as_tensor(self.scaler.scale_outputs(d.outputs), dtype=F64, device=self.device)
            c = torch.as_tensor(self.scaler.scale_inputs(d.inputs), dtype=F64, device=self.device)
            out.append(_Record(v, c, n_fit, d))
        self.trained_on = [d.name for d in datasets]
        self.sample_time = sample_time
        return out

    def _pieces(self, ds: Dataset) -> list[Dataset]:
        """A record's segments (``meta["segments"]``) long enough for the lags and a validation
        block, each trained on as a record of its own (no window crosses a gap); the record
        itself when it has no gaps.

        :raises ValueError: a record with gaps none of whose segments is long enough
        """
        pieces = record_segments(ds)
        if len(pieces) == 1:
            return pieces
        usable = []
        for piece in pieces:
            try:
                _split_point(len(piece), self.config.val_fraction, self.init_window, ds.name)
            except ValueError:
                continue
            usable.append(piece)
        if not usable:
            raise ValueError(f"dataset {ds.name!r}: none of its {len(pieces)} segments (longest "
                             f"{max(len(p) for p in pieces)} samples) is long enough for {self.init_window} lags and "
                             f"a validation block")
        return usable

    def _resize(self, narx: NARXConfig) -> None:
        """Take the NARX configuration sized for the training data (into ``config`` too, so it is saved)."""
        if narx is not self.narx:
            self.config = dataclasses.replace(self.config, narx=narx)
            self.narx = narx

    # ------------------------------------------------------------------ training
    def fit(self, datasets: Sequence[Dataset], callback: "Callback | None" = None) -> "_Network":
        """Train on records (e.g. first halves), keeping the best of ``restarts`` seeded runs.

        :param datasets: training records
        :param callback: ``callback(epoch, loss)`` after every epoch; epochs count on across
            restarts (at most :attr:`total_epochs`), the loss is the training MSE (scaled units)
        :returns: ``self``; ``history`` is the kept restart's training MSE per epoch (LM nets:
            ``history[0]`` before the first step; GRU: mean over each epoch's batches),
            ``training`` the restarts' seeds, epochs, stop reasons and validation scores
        """
        t0 = time.perf_counter()
        records = self._records(datasets)
        best, runs, offset = None, [], 0
        for r in range(self.config.restarts):
            seed = self.config.seed + r
            gen = torch.Generator().manual_seed(seed)
            shifted = None if callback is None else (lambda e, loss, o=offset: callback(o + e, loss))
            params, info = self._train_once(records, gen, shifted)
            offset += info["epochs"]
            score = self._validation_score(params, records)
            info.update(seed=seed, val_score=score)
            runs.append(info)
            if best is None or score < best[1]:
                best = (params, score, r)
        assert best is not None  # restarts >= 1 (checked with the config)
        self._set_params(best[0])
        self.history = list(runs[best[2]]["history"])
        self.training = {"restarts": runs, "selected": best[2], "val_score": best[1]}
        self.train_seconds = time.perf_counter() - t0
        self.trained_device = str(self.device)
        return self

    def to(self, device: DeviceLike) -> "_Network":
        """Move the weights to ``device`` (in place, like ``torch.nn.Module.to``; returns the model).

        :param device: ``"cpu"``, ``"cuda"``, ... (:func:`surrogates.device.resolve_device`)
        :raises surrogates.device.DeviceError: an unknown or unavailable device
        """
        dev = resolve_device(device)
        if dev != self.device:
            self.device = dev
            if self.trained:
                self._move(dev)
        return self

    def _validation_score(self, params: Any, records: Sequence[_Record]) -> float:
        """Free-run MSE over the validation blocks (the fitting part where there is none)."""
        L = self.init_window
        errs = []
        with torch.no_grad(), one_thread():
            for rec in records:
                out = self._run(params, rec.c, rec.v[:L], self._recorded_attitude(rec))
                lo = rec.n_fit if rec.n_fit < rec.n else L
                errs.append(((out[lo:] - rec.v[lo:].to(out.dtype)) ** 2).reshape(-1))
        value = float(torch.cat(errs).mean())
        return value if math.isfinite(value) else math.inf

    def _recorded_attitude(self, rec: _Record) -> "torch.Tensor | None":
        """The record's attitude regressors (n, 2) where the NARX regressors hold the attitude
        (RNN1 with ``attitude="sin"``): the validation free run, which only ranks the restarts,
        takes the recorded attitude instead of integrating a pose (:mod:`surrogates.propagation`
        does that for every real free run)."""
        if self.narx.n_attitude == 0 or not self.narx_attitude:
            return None
        st = rec.dataset.states
        return torch.as_tensor(attitude_regressors(st[:, PHI], st[:, THETA]), dtype=F64, device=self.device)

    # ------------------------------------------------------------------ free run
    def free_run(self, commands_scaled: np.ndarray, initial_velocities_scaled: np.ndarray) -> np.ndarray:
        """Simulate from true initial velocities with the true commands, feeding back outputs.

        :param commands_scaled: (n, 3) scaled commands of the whole record
        :param initial_velocities_scaled: (L, 6) true scaled velocities of samples 0..L-1
        :returns: (n, 6) float64; rows < L are the given velocities. Never raises on blow-up
        """
        if not self.trained:
            raise RuntimeError(f"{self.kind}: the model is not trained")
        c = np.asarray(commands_scaled, dtype=float)
        v0 = np.asarray(initial_velocities_scaled, dtype=float)
        L = self.init_window
        if c.ndim != 2 or c.shape[1] != self.narx.n_inputs:
            raise ValueError(f"commands must have shape (n, {self.narx.n_inputs}), got {c.shape}")
        if v0.shape != (L, self.narx.n_outputs):
            raise ValueError(f"initial velocities must have shape ({L}, {self.narx.n_outputs}), got {v0.shape}")
        if c.shape[0] < L:
            raise ValueError(f"{c.shape[0]} command samples are fewer than the initialisation window {L}")
        with torch.no_grad(), one_thread():
            out = self._run(self._params(), torch.as_tensor(c, dtype=F64, device=self.device),
                            torch.as_tensor(v0, dtype=F64, device=self.device))
        return out.to(F64).cpu().numpy().copy()

    # ------------------------------------------------------------------ persistence
    def state(self) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
        """(metadata, tensors) describing the trained model (see :mod:`surrogates.persistence`)."""
        if not self.trained:
            raise RuntimeError(f"{self.kind}: the model is not trained")
        training = {"train_seconds": self.train_seconds, "history": _finite_list(self.history),
                    "datasets": self.trained_on, "sample_time": self.sample_time,
                    **({} if self.trained_device is None else {"device": self.trained_device}),
                    "selected_restart": self.training.get("selected"),
                    "val_score": _finite_list([self.training.get("val_score", math.inf)])[0],
                    "restarts": [{k: (_finite_list(v) if k == "history" else
                                      _finite_list([v])[0] if isinstance(v, float) else v)
                                  for k, v in run.items()} for run in self.training.get("restarts", [])]}
        meta = {"kind": self.kind, "config": self.config.to_dict(), "protocol_key": f"model.{self.kind}",
                "description": self.description,
                "scaler": None if self.scaler is None else self.scaler.to_dict(),
                **({} if self.scaler is None else self.scaler.channels()),
                "init_window": self.init_window, "training": training,
                "predictive_variance": "none (deterministic network; naive free run only)"}
        return meta, self._tensors()


    @classmethod
    def from_state(cls, meta: dict[str, Any], tensors: dict[str, torch.Tensor], where: str = "model",
                   device: DeviceLike = "cpu") -> "_Network":
        """Rebuild a saved model on ``device``; :class:`ModelFileError` when the files do not fit together."""
        try:
            config = cls.config_cls.from_dict(meta["config"])
        except (KeyError, TypeError, ValueError, OverflowError) as e:
            raise ModelFileError(f"{where}: incompatible {cls.kind} configuration ({e})") from None
        model = cls(config, device)
        try:
            model.scaler = Scaler.from_dict(meta["scaler"])
        except (KeyError, TypeError, ValueError) as e:
            raise ModelFileError(f"{where}: missing or bad scaler ({e})") from None
        try:
            check_model_channels(config.narx, model.scaler)
        except ValueError as e:
            raise ModelFileError(f"{where}: {e}") from None
        bad = sorted(k for k, v in tensors.items() if not v.is_floating_point() or not bool(torch.isfinite(v).all()))
        if bad:
            raise ModelFileError(f"{where}: weight tensors {bad} are not floating point or hold NaN or inf")
        model._load_tensors(tensors, where)
        try:
            training = read_training(meta)
            model.history = [math.inf if v is None else float(v) for v in training.get("history", [])]
            val_score = training.get("val_score")
            model.training = {"restarts": list(training.get("restarts", [])),
                              "selected": training.get("selected_restart"),
                              "val_score": math.inf if val_score is None else float(val_score)}
        except (TypeError, ValueError, OverflowError) as e:
            raise ModelFileError(f"{where}: bad training record in model.json ({e})") from None
        model.restore_training(training)
        return model

    # ------------------------------------------------------------------ per network
    def _epochs_per_restart(self) -> int:
        raise NotImplementedError

    def _train_once(self, records: Sequence[_Record], gen: torch.Generator,
                    callback: "Callback | None") -> tuple[Any, dict[str, Any]]:
        """One seeded training: (parameters, info with at least "epochs" and "history")."""
        raise NotImplementedError

    def _run(self, params: Any, c: torch.Tensor, v0: torch.Tensor,
             attitude: "torch.Tensor | None" = None) -> torch.Tensor:
        """Free run (n, 6) from commands (n, 3) and the true window (L, 6); rows < L = v0."""
        raise NotImplementedError

    def _params(self) -> Any:
        raise NotImplementedError

    def _set_params(self, params: Any) -> None:
        raise NotImplementedError

    def _tensors(self) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def _load_tensors(self, tensors: dict[str, torch.Tensor], where: str) -> None:
        raise NotImplementedError

    def _move(self, device: torch.device) -> None:
        """Move the trained weights to ``device``."""
        raise NotImplementedError


class _LMNetwork(_Network):
    """A network whose parameters are one flat float64 vector trained by Levenberg-Marquardt."""

    def __init__(self, config: Any = None, device: DeviceLike = "cpu") -> None:
        super().__init__(config, device)
        self.layout = self._layout()
        self.theta: "torch.Tensor | None" = None

    def _resize(self, narx: NARXConfig) -> None:
        super()._resize(narx)
        self.layout = self._layout()  # the parameter shapes follow the numbers of outputs and inputs

    @property
    def trained(self) -> bool:
        return self.theta is not None

    @property
    def params(self) -> dict[str, torch.Tensor]:
        """The named weight tensors (views of the flat parameter vector)."""
        if self.theta is None:
            raise RuntimeError(f"{self.kind}: the model is not trained")
        return self.layout.unflatten(self.theta)

    def _layout(self) -> ParamLayout:
        raise NotImplementedError

    def _epochs_per_restart(self) -> int:
        return self.config.lm.epochs

    def _params(self) -> torch.Tensor:
        assert self.theta is not None  # callers check ``trained``
        return self.theta

    def _set_params(self, params: torch.Tensor) -> None:
        self.theta = params.detach().to(F64).clone()

    def _tensors(self) -> dict[str, torch.Tensor]:
        return {k: v.clone() for k, v in self.params.items()}

    def _load_tensors(self, tensors: dict[str, torch.Tensor], where: str) -> None:
        self.layout.check(tensors, where)
        self.theta = self.layout.flatten({k: v.to(device=self.device, dtype=F64) for k, v in tensors.items()}).clone()

    def _move(self, device: torch.device) -> None:
        assert self.theta is not None
        self.theta = self.theta.to(device)

    def _run_lm(self, residual_fn: Callable, theta0: torch.Tensor, jacobian_fn: "Callable | None",
                validation_fn: "Callable | None", callback: "Callback | None") -> tuple[torch.Tensor, dict[str, Any]]:
        res: LMResult = levenberg_marquardt(residual_fn, theta0, self.config.lm, jacobian_fn, validation_fn, callback)
        info = {"epochs": res.epochs, "history": res.history, "best_epoch": res.best_epoch,
                "stop_reason": res.stop_reason, "final_mu": res.mu}
        return res.theta, info
