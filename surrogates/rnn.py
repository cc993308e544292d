"""Recurrent-network baselines of the seed paper (RNN1, RNN2) and a modern GRU baseline.

All three work in the MOGP's scaled units (one [-1, 1] min-max scaler per variable from the
training data, :class:`surrogates.narx.Scaler`) and share one free-run API, the one
:func:`surrogates.simulate.simulate` runs for models without ``predict``::

    out = model.free_run(commands_scaled (n, 3), initial_velocities_scaled (L, 6))  # (n, 6)

where ``L = model.init_window = narx.max_lag`` (3) and rows ``< L`` of ``out`` are the given
true velocities, so the metrics start where the MOGP's do (``docs/paper-protocol.md``
section 5, item 18). A free run never raises on blown-up values: it returns them (inf, NaN
or huge) and ``simulate`` reports ``diverged``.

- :class:`RNN1` (protocol item 21, ``model.rnn1``): NARX MLP on the 27-value regressor
  [v_{k-1..k-3}, c_{k-1..k-3}] of :func:`surrogates.narx.regressors`, two logistic-sigmoid
  hidden layers (20 + 20), linear output (6); trained series-parallel (one step ahead) with
  Levenberg-Marquardt (:mod:`surrogates.rnn_lm`); evaluated in free run (own outputs fed
  back through the same lag layout).
- :class:`RNN2` (item 22, ``model.rnn2``): Elman network, h_k = sigmoid(W_x c + W_h h_{k-1}
  + b), y_k = W_o h_k + b_o, 40 hidden units; Levenberg-Marquardt through time on the whole
  training sequence (residuals = simulated outputs minus truth). The Jacobian of the unrolled
  recursion is exact, by forward sensitivities (:meth:`RNN2.sequence_jacobian`, O(T) cost);
  plain autograd of the unrolled sequence gives the same matrix (checked in the tests) but
  costs O(T^2): ~10 s (``jacfwd``) to ~30 s (``jacrev``) per Jacobian at paper size, against
  ~0.7 s, which would make 200 LM epochs take hours.
- :class:`GRU` [ours]: ``torch.nn.GRU`` on [c, previous predicted velocity], 64 hidden units,
  linear head; Adam with truncated backpropagation through time on a multi-step free-run loss.

Sizes: the input and output layers are the training records' numbers of outputs D and inputs
n_in (``narx.n_outputs`` / ``narx.n_inputs``, set by ``fit``; REMUS: 6 velocities and 3 commands,
the shapes above). A record with gaps (``meta["segments"]``) is trained on segment by segment,
each as a record of its own (a segment too short for the lags and a validation block is skipped).

Choices shared by the three [ours]:

- Command indexing follows ``NARXConfig.command_lags``: step k sees c_{k-1} (``"previous"``,
  paper eq. 3.16; commands are held from t_k so c_k cannot act on v_k) or c_k (``"current"``).
  RNN2 and the GRU use one command lag (they carry their own memory); ``input_lags`` only
  sets the initialisation window there.
- Initial state of RNN2 and the GRU: a learned map from the true velocities of the
  initialisation window to the hidden state at step L - 1, trained jointly with the rest
  (RNN2: h = sigmoid(A v_{L-1} + a); GRU: h = tanh(E [v_0 .. v_{L-1}] + e)).
- Data division: the last ``val_fraction`` (15 %) of every training record is held out as
  one block (MATLAB ``divideblock``; MATLAB's default would be random 70/15/15). RNN1 stops
  early on the one-step error of that block (``trainlm``); RNN2 on the free-run error of the
  block; the GRU keeps the epoch with the best free-run error.
- Restarts: ``restarts`` trainings seeded ``seed, seed + 1, ...``; the one with the lowest
  free-run MSE on the validation blocks (the network simulated from the start of each
  record) is kept.

Devices (:mod:`surrogates.device`): ``RNN1(config, device="cuda")`` and the others keep their
weights and training records on that device; the dtypes do not change with it (RNN1 and RNN2
float64: Levenberg-Marquardt's normal equations need it; the GRU float32). The initial weights
and the GRU's batch indices are drawn from a CPU ``torch.Generator`` and moved, so a seed gives
the same start on every device; ``free_run``, ``one_step`` and the step API return NumPy
arrays (copied to the host). These networks are small (20-64 units) and their recurrences
are chains of small operations: a GPU pays mainly for RNN1's batched Jacobians and large
batches of free runs (the planners' candidates), not for one free run.
"""

from __future__ import annotations

import dataclasses
import math
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Iterator, Mapping, Sequence

import numpy as np
import torch
from torch import nn

from remus_env.dataset import Dataset
from remus_env.state import PHI, THETA

from .device import DeviceLike, resolve_device
from .narx import (
    NARXConfig,
    Scaler,
    attitude_regressors,
    check_dataset,
    check_model_channels,
    common_sample_time,
    record_segments,
    regressors,
)
from .persistence import ModelFileError, SavedModel, read_training
from .rnn_lm import LMConfig, LMResult, levenberg_marquardt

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
    on a loaded machine each parallel region waits for a descheduled thread (measured on a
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


@dataclass(frozen=True)
class RNN1Config(_ConfigIO):
    """RNN1 (protocol item 21): NARX MLP trained one step ahead with Levenberg-Marquardt.

    :param hidden: logistic-sigmoid hidden layer sizes (paper: two layers, sizes unknown;
        ours 20 + 20)
    :param lm: Levenberg-Marquardt settings (MATLAB ``trainlm`` defaults, 200 epochs)
    :param val_fraction: last fraction of every record held out for early stopping (15 %,
        MATLAB's validation share, taken as one block [ours])
    :param restarts: seeded trainings, the best on the validation blocks kept [ours]
    :param seed: seed of the first restart
    :param narx: lag layout (paper: 3 + 3 lags, all six velocities, c_{k-1..k-3}); ``layout``
        must be ``"all"`` (one MLP sees the whole regressor)
    """

    hidden: tuple[int, ...] = (20, 20)
    lm: LMConfig = field(default_factory=LMConfig)
    val_fraction: float = 0.15
    restarts: int = 3
    seed: int = 0
    narx: NARXConfig = field(default_factory=NARXConfig)

    def __post_init__(self) -> None:
        if isinstance(self.hidden, (str, bytes)) or not all(_is_int(h) for h in self.hidden):
            raise ValueError(f"hidden must be one or more integer sizes, got {self.hidden!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"hidden must be one or more positive sizes, got {self.hidden}")
        if self.narx.layout != "all":
            raise ValueError("RNN1 uses the full NARX regressor: narx.layout must be 'all'")
        _check_common(self)


@dataclass(frozen=True)
class RNN2Config(_ConfigIO):
    """RNN2 (protocol item 22): Elman network trained with Levenberg-Marquardt through time.

    :param hidden: logistic-sigmoid hidden units with full recurrence (paper: one layer, size
        unknown; the ship code's layrecnet used 40; ours 40)
    :param lm: Levenberg-Marquardt settings (MATLAB ``trainlm`` defaults, 200 epochs)
    :param val_fraction: last fraction of every record held out for early stopping (15 %)
    :param restarts: seeded trainings, the best on the validation blocks kept [ours]
    :param seed: seed of the first restart
    :param narx: gives the command indexing and the initialisation window (max_lag)
    """

    hidden: int = 40
    lm: LMConfig = field(default_factory=LMConfig)
    val_fraction: float = 0.15
    restarts: int = 3
    seed: int = 0
    narx: NARXConfig = field(default_factory=NARXConfig)

    def __post_init__(self) -> None:
        _check_ints(self, ("hidden",))
        _check_common(self)


@dataclass(frozen=True)
class GRUConfig(_ConfigIO):
    """GRU baseline [ours]: torch.nn.GRU + linear head, Adam, multi-step (free-run) loss.

    :param hidden: GRU hidden size (64)
    :param feedback: also feed the previous predicted velocity (the true one at the start)
    :param window: length of the free-run training windows, steps (64)
    :param batch_size: windows per Adam step (32)
    :param batches_per_epoch: Adam steps per epoch (4)
    :param epochs: epochs (300)
    :param lr: Adam learning rate (3e-3), cosine-annealed to ``lr * lr_final_factor``
    :param lr_final_factor: final learning rate factor (0.1)
    :param clip: gradient-norm clipping (1.0)
    :param val_every: epochs between validation free runs (the best epoch is kept) (5)
    :param val_fraction: last fraction of every record held out as the validation block (15 %)
    :param restarts: seeded trainings, the best on the validation blocks kept (2)
    :param seed: seed of the first restart
    :param narx: gives the command indexing and the initialisation window (max_lag)
    """

    hidden: int = 64
    feedback: bool = True
    window: int = 64
    batch_size: int = 32
    batches_per_epoch: int = 4
    epochs: int = 300
    lr: float = 3e-3
    lr_final_factor: float = 0.1
    clip: float = 1.0
    val_every: int = 5
    val_fraction: float = 0.15
    restarts: int = 2
    seed: int = 0
    narx: NARXConfig = field(default_factory=NARXConfig)

    def __post_init__(self) -> None:
        _check_ints(self, ("hidden", "window", "batch_size", "batches_per_epoch", "val_every"))
        _check_ints(self, ("epochs",), least=0)
        if not isinstance(self.feedback, bool):
            raise ValueError(f"feedback must be true or false, got {self.feedback!r}")
        if not all(_is_number(getattr(self, name)) for name in ("lr", "lr_final_factor", "clip")):
            raise ValueError("lr, lr_final_factor and clip must be finite numbers")
        if self.epochs < 0 or self.lr <= 0 or self.clip <= 0:
            raise ValueError("epochs must be >= 0, lr and clip > 0")
        _check_common(self)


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
        if self.narx.n_attitude == 0 or self.kind != "rnn1":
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
        model.train_seconds = training["train_seconds"]
        model.trained_on = training["datasets"]
        model.sample_time = training["sample_time"]
        trained_device = training.get("device")
        model.trained_device = trained_device if isinstance(trained_device, str) else None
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


# ----------------------------------------------------------------------------- RNN1
def mlp(params: dict[str, torch.Tensor], X: torch.Tensor, n_layers: int) -> torch.Tensor:
    """Logistic-sigmoid MLP with a linear output layer: ``W{i}``, ``b{i}``, i < n_layers."""
    h = X
    for i in range(n_layers - 1):
        h = torch.sigmoid(h @ params[f"W{i}"].T + params[f"b{i}"])
    return h @ params[f"W{n_layers - 1}"].T + params[f"b{n_layers - 1}"]


class RNN1(_LMNetwork):
    """NARX MLP (paper's RNN1): series-parallel LM training, free-run evaluation.

    ``one_step(X)`` gives the one-step predictions of full NARX regressors (no ``predict``:
    that name would make :func:`surrogates.simulate.simulate` treat it as a GP).
    """

    kind = "rnn1"
    config_cls = RNN1Config
    description = ("NARX MLP: input [v_{k-1..k-ny}, c lags] (27), logistic-sigmoid hidden layers, linear output; "
                   "Levenberg-Marquardt, series-parallel; free-run evaluation")

    def _layout(self) -> ParamLayout:
        sizes = (self.narx.n_regressors, *self.config.hidden, self.narx.n_outputs)
        shapes = []
        for i in range(len(sizes) - 1):
            shapes += [(f"W{i}", (sizes[i + 1], sizes[i])), (f"b{i}", (sizes[i + 1],))]
        return ParamLayout(tuple(shapes))

    @property
    def n_layers(self) -> int:
        return len(self.config.hidden) + 1

    def forward(self, theta: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
        """Network output (B, 6) for scaled full regressors X (B, 27) with parameters theta."""
        return mlp(self.layout.unflatten(theta), X, self.n_layers)

    def one_step(self, X: np.ndarray) -> np.ndarray:
        """One-step-ahead predictions (B, 6) of the scaled velocities from regressors (B, 27)."""
        x = torch.as_tensor(np.asarray(X, dtype=float), dtype=F64, device=self.device)
        if x.ndim != 2 or x.shape[1] != self.narx.n_regressors:
            raise ValueError(f"regressors must have shape (B, {self.narx.n_regressors}), got {tuple(x.shape)}")
        if self.theta is None:
            raise RuntimeError("rnn1: the model is not trained")
        with torch.no_grad():
            y = self.forward(self.theta, x)
        if self.narx.target == "delta":
            y = y + x[:, :self.narx.n_outputs]
        return y.cpu().numpy().copy()

    def jacobian_fn(self, X: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        """theta -> d(residuals)/d theta ((B * 6) x P), per sample with vmap(jacrev)."""
        def single(theta: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
            return self.forward(theta, x[None])[0]

        per_sample = torch.func.vmap(torch.func.jacrev(single), in_dims=(None, 0))

        def jac(theta: torch.Tensor) -> torch.Tensor:
            return per_sample(theta, X).reshape(-1, theta.numel())

        return jac

    def init_params(self, gen: torch.Generator) -> torch.Tensor:
        """Initial theta: U(+-1/sqrt(fan_in)) weights and biases (torch's default) [ours;
        MATLAB uses Nguyen-Widrow]."""
        parts = []
        for name, shape in self.layout.shapes:
            fan_in = shape[1] if len(shape) == 2 else dict(self.layout.shapes)[name.replace("b", "W")][1]
            parts.append(_uniform(gen, shape, 1.0 / math.sqrt(fan_in)).reshape(-1))
        return torch.cat(parts).to(self.device)

    def _rows(self, records: Sequence[_Record]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(X_fit, Y_fit, X_val, Y_val) one-step rows, split at each record's validation block."""
        L = self.init_window
        assert self.scaler is not None  # set by _records
        parts: dict[str, list[torch.Tensor]] = {"Xf": [], "Yf": [], "Xv": [], "Yv": []}
        for rec in records:
            X, Y = (torch.as_tensor(a, dtype=F64, device=self.device)
                    for a in regressors(rec.dataset, self.narx, self.scaler))
            i = rec.n_fit - L  # row i predicts sample i + L
            for key, part in (("Xf", X[:i]), ("Yf", Y[:i]), ("Xv", X[i:]), ("Yv", Y[i:])):
                parts[key].append(part)
        Xf, Yf, Xv, Yv = (torch.cat(parts[k]) for k in ("Xf", "Yf", "Xv", "Yv"))
        return Xf, Yf, Xv, Yv

    def _train_once(self, records, gen, callback):
        Xf, Yf, Xv, Yv = self._rows(records)

        def residuals(theta: torch.Tensor) -> torch.Tensor:
            return (self.forward(theta, Xf) - Yf).reshape(-1)

        def validation(theta: torch.Tensor) -> float:
            with torch.no_grad():
                return _mse_or_inf(self.forward(theta, Xv), Yv)

        return self._run_lm(residuals, self.init_params(gen), self.jacobian_fn(Xf),
                            validation if len(Xv) else None, callback)

    def _run(self, theta: torch.Tensor, c: torch.Tensor, v0: torch.Tensor,
             attitude: "torch.Tensor | None" = None) -> torch.Tensor:
        L, ny = self.init_window, self.narx.output_lags
        offsets = list(self.narx.command_offsets())
        delta = self.narx.target == "delta"
        params = self.layout.unflatten(theta)
        out = torch.empty((c.shape[0], self.narx.n_outputs), dtype=F64, device=c.device)
        out[:L] = v0
        window = [v0[L - j] for j in range(1, ny + 1)]  # [v_{k-1}, ..., v_{k-ny}]
        if self.narx.n_attitude and attitude is None:
            raise ValueError("rnn1 with attitude regressors: this free run has no pose; use surrogates.simulate")
        for k in range(L, c.shape[0]):
            parts = window + [c[k - j] for j in offsets]
            if attitude is not None:
                parts.append(attitude[k - 1])
            x = torch.cat(parts)[None]
            y = mlp(params, x, self.n_layers)[0]
            if delta:
                y = y + window[0]
            out[k] = y
            window = [y] + window[:-1]
        return out


# ----------------------------------------------------------------------------- RNN2
def _block(M: torch.Tensor, start: int, rows: int, cols: int) -> torch.Tensor:
    """Writable view (cols, rows) of the diagonal of the Jacobian block of a (rows x cols)
    weight matrix stored row-major from column ``start`` of M (rows, ...): entry [j, i] is
    d(row i of M) / d W[i, j]."""
    blk = M[:, start: start + rows * cols].unflatten(1, (rows, cols))
    return torch.diagonal(blk, dim1=0, dim2=1)


class RNN2(_LMNetwork):
    """Elman network (paper's RNN2): LM through time on the whole training sequence.

    h_{L-1} = sigmoid(A v_{L-1} + a);  h_k = sigmoid(W_x c + W_h h_{k-1} + b);  y_k = W_o h_k + b_o
    for k >= L, with c = c_{k-1} (``command_lags="previous"``) or c_k (``"current"``).
    """

    kind = "rnn2"
    config_cls = RNN2Config
    description = ("Elman network: input one command lag (3), logistic-sigmoid hidden layer with full recurrence, "
                   "linear output (6), h at step L-1 = sigmoid(A v_{L-1} + a); Levenberg-Marquardt through time")

    def _layout(self) -> ParamLayout:
        H, n_out, n_in = self.config.hidden, self.narx.n_outputs, self.narx.n_inputs
        return ParamLayout((("Wx", (H, n_in)), ("Wh", (H, H)), ("b", (H,)), ("Wo", (n_out, H)), ("bo", (n_out,)),
                            ("A", (H, n_out)), ("a", (H,))))

    def init_params(self, gen: torch.Generator) -> torch.Tensor:
        """Initial theta: U(+-1/sqrt(fan_in)) with fan_in = 3 + H for the hidden layer, H for
        the output, 6 for the initial-state map [ours]."""
        H = self.config.hidden
        n_in, n_out = self.narx.n_inputs, self.narx.n_outputs
        bounds = {"Wx": n_in + H, "Wh": n_in + H, "b": n_in + H, "Wo": H, "bo": H, "A": n_out, "a": n_out}
        return torch.cat([_uniform(gen, shape, 1.0 / math.sqrt(bounds[name])).reshape(-1)
                          for name, shape in self.layout.shapes]).to(self.device)

    def simulate_sequence(self, theta: torch.Tensor, c: torch.Tensor, v_last: torch.Tensor, stop: int) -> torch.Tensor:
        """Outputs y_L .. y_{stop-1} (stop - L, 6), differentiable in theta.

        :param theta: flat parameters
        :param c: scaled commands (n, 3)
        :param v_last: the true v_{L-1} (6,)
        :param stop: one past the last simulated sample
        """
        p = self.layout.unflatten(theta)
        L, off = self.init_window, self.narx.command_offsets()[0]
        U = c[L - off: stop - off] @ p["Wx"].T + p["b"]  # (stop - L, H) input drive
        h = torch.sigmoid(p["A"] @ v_last + p["a"])
        hs = []
        for u in U.unbind(0):  # unbind, not U[i]: indexing would make autograd build a full-size zero per step
            h = torch.sigmoid(u + p["Wh"] @ h)
            hs.append(h)
        if not hs:
            return torch.empty((0, self.narx.n_outputs), dtype=theta.dtype, device=theta.device)
        return torch.stack(hs) @ p["Wo"].T + p["bo"]

    def sequence_jacobian(self, theta: torch.Tensor, c: torch.Tensor, v_last: torch.Tensor,
                          stop: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Outputs y_L .. y_{stop-1} and their exact Jacobian d y / d theta ((stop - L) * 6, P).

        Forward sensitivities (real-time recurrent learning): with z_k = W_x c + W_h h_{k-1} + b,
        S_k = dh_k/dtheta = diag(sigma'(z_k)) (W_h S_{k-1} + dz_k/dtheta|_local), where the
        local term is [I (x) c^T, I (x) h_{k-1}^T, I] in the (W_x, W_h, b) columns, and
        S_{L-1} = diag(sigma'(A v_{L-1} + a)) [I (x) v_{L-1}^T, I] in the (A, a) columns;
        dy_k/dtheta = W_o S_k + [I (x) h_k^T, I] in the (W_o, b_o) columns. Cost O(T H^2 P),
        linear in the sequence length (reverse mode for all T * 6 rows is O(T^2); see
        :meth:`autograd_jacobian` for the plain autograd version, used to check this one).
        """
        p = self.layout.unflatten(theta)
        H, P = self.config.hidden, theta.numel()
        L, off = self.init_window, self.narx.command_offsets()[0]
        o = self._offsets()
        C = c[L - off: stop - off]
        S = torch.zeros((H, P), dtype=F64, device=theta.device)
        h = torch.sigmoid(p["A"] @ v_last + p["a"])
        d = h * (1 - h)
        _block(S, o["A"], H, self.narx.n_outputs).add_(d[None] * v_last[:, None])
        _block(S, o["a"], H, 1)[0].add_(d)
        ys, rows = [], []
        for x in C.unbind(0):
            h_prev = h
            h = torch.sigmoid(p["Wx"] @ x + p["Wh"] @ h_prev + p["b"])
            S = p["Wh"] @ S
            _block(S, o["Wx"], H, self.narx.n_inputs).add_(x[:, None])
            _block(S, o["Wh"], H, H).add_(h_prev[:, None])
            _block(S, o["b"], H, 1)[0].add_(1.0)
            S.mul_((h * (1 - h))[:, None])
            Jk = p["Wo"] @ S
            _block(Jk, o["Wo"], self.narx.n_outputs, H).add_(h[:, None])
            _block(Jk, o["bo"], self.narx.n_outputs, 1)[0].add_(1.0)
            ys.append(p["Wo"] @ h + p["bo"])
            rows.append(Jk)
        if not rows:
            return (torch.empty((0, self.narx.n_outputs), dtype=F64, device=theta.device),
                    torch.empty((0, P), dtype=F64, device=theta.device))
        return torch.stack(ys), torch.cat(rows)

    def autograd_jacobian(self, theta: torch.Tensor, c: torch.Tensor, v_last: torch.Tensor, stop: int) -> torch.Tensor:
        """d y / d theta by forward-mode autograd through the unrolled recursion (slow; for checks)."""
        return torch.func.jacfwd(lambda t: self.simulate_sequence(t, c, v_last, stop).reshape(-1))(theta)

    def _offsets(self) -> dict[str, int]:
        out, i = {}, 0
        for name, shape in self.layout.shapes:
            out[name] = i
            i += math.prod(shape)
        return out

    def _train_once(self, records, gen, callback):
        L = self.init_window

        def jacobian(theta: torch.Tensor) -> torch.Tensor:
            with one_thread():
                return torch.cat([self.sequence_jacobian(theta, r.c, r.v[L - 1], r.n_fit)[1] for r in records])

        def residuals(theta: torch.Tensor) -> torch.Tensor:
            with one_thread():
                return torch.cat([(self.simulate_sequence(theta, r.c, r.v[L - 1], r.n_fit) - r.v[L:r.n_fit]).reshape(-1)
                                  for r in records])

        def validation(theta: torch.Tensor) -> float:
            return self._validation_score(theta, records)

        has_val = any(r.n_fit < r.n for r in records)
        return self._run_lm(residuals, self.init_params(gen), jacobian, validation if has_val else None, callback)

    def _run(self, theta: torch.Tensor, c: torch.Tensor, v0: torch.Tensor,
             attitude: "torch.Tensor | None" = None) -> torch.Tensor:
        L = self.init_window
        return torch.cat([v0, self.simulate_sequence(theta, c, v0[L - 1], c.shape[0])])

    # ------------------------------------------------------------------ step API
    @torch.no_grad()
    def initial_hidden(self, velocities: np.ndarray) -> np.ndarray:
        """h_{L-1} = sigmoid(A v_{L-1} + a) (B, H) from true windows (B, L, 6), oldest row first."""
        p = self.params
        v = torch.as_tensor(np.asarray(velocities, dtype=float)[:, -1], dtype=F64, device=self.device)
        return torch.sigmoid(v @ p["A"].T + p["a"]).cpu().numpy()

    @torch.no_grad()
    def step_hidden(self, hidden: np.ndarray, command: np.ndarray,
                    previous: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """h_k = sigmoid(W_x c + W_h h_{k-1} + b), y_k = W_o h_k + b_o for a batch (B, .);
        ``previous`` is unused (the Elman network feeds back only its hidden state)."""
        p = self.params
        h = torch.sigmoid(torch.as_tensor(command, dtype=F64, device=self.device) @ p["Wx"].T + p["b"]
                          + torch.as_tensor(hidden, dtype=F64, device=self.device) @ p["Wh"].T)
        return (h @ p["Wo"].T + p["bo"]).cpu().numpy(), h.cpu().numpy()


# ----------------------------------------------------------------------------- GRU
#: (validation score, state dict or None before the first validation, epoch) of the best GRU epoch
_Best = tuple[float, "dict[str, torch.Tensor] | None", int]


class _GRUNet(nn.Module):
    """encoder (true window -> h), torch.nn.GRU, linear head; float32."""

    def __init__(self, hidden: int, feedback: bool, window: int, n_out: int, n_in: int,
                 device: "torch.device | None" = None) -> None:
        super().__init__()
        self.feedback = feedback
        self.n_out = n_out
        self.encoder = nn.Linear(window * n_out, hidden, dtype=F32, device=device)
        self.gru = nn.GRU(n_in + (n_out if feedback else 0), hidden, dtype=F32, device=device)
        self.head = nn.Linear(hidden, n_out, dtype=F32, device=device)

    def forward(self, c: torch.Tensor, v_window: torch.Tensor) -> torch.Tensor:
        """Free-run outputs (T, B, 6).

        :param c: the command seen at each predicted step (T, B, 3)
        :param v_window: true velocities of the window before the first step (B, L, 6)
        """
        h = torch.tanh(self.encoder(v_window.reshape(v_window.shape[0], -1)))[None]
        if not self.feedback:
            out, _ = self.gru(c, h)
            return self.head(out)
        v, outs = v_window[:, -1], []
        for t in range(c.shape[0]):
            o, h = self.gru(torch.cat([c[t], v], dim=1)[None], h)
            v = self.head(o[0])
            outs.append(v)
        return torch.stack(outs) if outs else torch.empty((0, c.shape[1], self.n_out), dtype=c.dtype, device=c.device)


class GRU(_Network):
    """GRU baseline [ours]: Adam on multi-step free-run windows (truncated BPTT), float32."""

    kind = "gru"
    config_cls = GRUConfig
    description = ("torch.nn.GRU on [command lag, previous predicted velocity], linear head, hidden state from a "
                   "learned map of the true initial window; Adam, truncated BPTT on free-run windows")

    def __init__(self, config: "GRUConfig | None" = None, device: DeviceLike = "cpu") -> None:
        super().__init__(config, device)
        self.net: "_GRUNet | None" = None

    @property
    def trained(self) -> bool:
        return self.net is not None

    def _new_net(self, gen: "torch.Generator | None" = None, device: "torch.device | None" = None) -> _GRUNet:
        net = _GRUNet(self.config.hidden, self.config.feedback, self.init_window, self.narx.n_outputs,
                      self.narx.n_inputs, self.device if device is None else device)
        if gen is not None:  # torch's default U(+-1/sqrt(fan_in)) init, drawn from our generator
            with torch.no_grad():
                for name, p in net.named_parameters():
                    fan_in = net.encoder.in_features if name.startswith("encoder") else self.config.hidden
                    p.copy_(_uniform(gen, tuple(p.shape), 1.0 / math.sqrt(fan_in), F32))
        return net

    def _epochs_per_restart(self) -> int:
        return self.config.epochs

    def _params(self) -> _GRUNet:
        assert self.net is not None  # callers check ``trained``
        return self.net

    def _set_params(self, params: _GRUNet) -> None:
        self.net = params

    def _tensors(self) -> dict[str, torch.Tensor]:
        assert self.net is not None  # state() checks ``trained``
        return {k: v.detach().clone() for k, v in self.net.state_dict().items()}

    def _load_tensors(self, tensors: dict[str, torch.Tensor], where: str) -> None:
        # the expected shapes without allocating (the configuration may be wrong)
        shapes = self._new_net(device=torch.device("meta")).state_dict()
        expected = ParamLayout(tuple((k, tuple(v.shape)) for k, v in shapes.items()))
        expected.check(tensors, where)
        net = self._new_net()
        net.load_state_dict({k: v.to(F32) for k, v in tensors.items()})
        self.net = net

    def _move(self, device: torch.device) -> None:
        assert self.net is not None
        self.net.to(device)

    def _run(self, net: _GRUNet, c: torch.Tensor, v0: torch.Tensor,
             attitude: "torch.Tensor | None" = None) -> torch.Tensor:
        L, off = self.init_window, self.narx.command_offsets()[0]
        n = c.shape[0]
        cs = c[L - off: n - off].to(F32)[:, None]
        out = net(cs, v0.to(F32)[None])[:, 0]
        return torch.cat([v0.to(F32), out])

    # ------------------------------------------------------------------ step API
    @torch.no_grad()
    def initial_hidden(self, velocities: np.ndarray) -> np.ndarray:
        """h = tanh(E [v_0 .. v_{L-1}] + e) (B, H) from true windows (B, L, 6), oldest row first."""
        if self.net is None:
            raise RuntimeError("gru: the model is not trained")
        v = torch.as_tensor(np.asarray(velocities, dtype=float), dtype=F32, device=self.device)
        return torch.tanh(self.net.encoder(v.reshape(v.shape[0], -1))).to(F64).cpu().numpy()

    @torch.no_grad()
    def step_hidden(self, hidden: np.ndarray, command: np.ndarray,
                    previous: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One GRU step on [c, previous velocity] (or c alone without feedback), then the head."""
        if self.net is None:
            raise RuntimeError("gru: the model is not trained")
        x = torch.as_tensor(command, dtype=F32, device=self.device)
        if self.net.feedback:
            x = torch.cat([x, torch.as_tensor(previous, dtype=F32, device=self.device)], dim=1)
        o, h = self.net.gru(x[None], torch.as_tensor(hidden, dtype=F32, device=self.device)[None])
        return self.net.head(o[0]).to(F64).cpu().numpy(), h[0].to(F64).cpu().numpy()

    def _windows(self, records: Sequence[_Record]) -> tuple[list[tuple[int, int]], int]:
        """All (record, s) window starts (s = last true sample) and the window length."""
        L = self.init_window
        T = min(self.config.window, min(r.n_fit - L for r in records))
        starts = [(i, s) for i, r in enumerate(records) for s in range(L - 1, r.n_fit - T)]
        return starts, T

    def _batch(self, records, starts, T, idx) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(commands (T, B, 3), true windows (B, L, 6), targets (T, B, 6)) for window indices."""
        L, off = self.init_window, self.narx.command_offsets()[0]
        cs, ws, ys = [], [], []
        for j in idx.tolist():
            r, s = starts[j]
            rec = records[r]
            cs.append(rec.c[s + 1 - off: s + 1 - off + T])
            ws.append(rec.v[s - L + 1: s + 1])
            ys.append(rec.v[s + 1: s + 1 + T])
        return (torch.stack(cs, 1).to(F32), torch.stack(ws).to(F32), torch.stack(ys, 1).to(F32))

    def _train_once(self, records, gen, callback):
        with one_thread():  # small recurrent ops: see :func:`one_thread`
            return self._adam(records, gen, callback)

    def _adam(self, records: Sequence[_Record], gen: torch.Generator,
              callback: "Callback | None") -> tuple[_GRUNet, dict[str, Any]]:
        """One seeded Adam training on random free-run windows; keeps the best validation epoch."""
        cfg = self.config
        net = self._new_net(gen)
        starts, T = self._windows(records)
        opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
        total = max(cfg.epochs * cfg.batches_per_epoch, 1)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total, eta_min=cfg.lr * cfg.lr_final_factor)
        history: list[float] = []
        best: _Best = (math.inf, None, 0)
        for epoch in range(1, cfg.epochs + 1):
            losses = []
            for _ in range(cfg.batches_per_epoch):
                idx = torch.randint(len(starts), (cfg.batch_size,), generator=gen, device=gen.device)
                c, w, y = self._batch(records, starts, T, idx)
                loss = torch.mean((net(c, w) - y) ** 2)
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(net.parameters(), cfg.clip)
                opt.step()
                sched.step()
                losses.append(loss.item())
            history.append(float(np.mean(losses)))
            if callback is not None:
                callback(epoch, history[-1])
            if epoch % cfg.val_every == 0 or epoch == cfg.epochs:
                best = self._keep_best(net, records, epoch, best)
        state = best[1]
        if state is None:  # no epochs: the initial network
            state = {k: v.clone() for k, v in net.state_dict().items()}
            best = (math.inf, state, 0)
        net.load_state_dict(state)
        return net, {"epochs": cfg.epochs, "history": history, "best_epoch": best[2], "stop_reason": "epochs"}

    def _keep_best(self, net: _GRUNet, records: Sequence[_Record], epoch: int, best: _Best) -> _Best:
        score = self._validation_score(net, records)
        if best[1] is None or score < best[0]:
            return score, {k: v.detach().clone() for k, v in net.state_dict().items()}, epoch
        return best
