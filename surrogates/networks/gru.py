"""The GRU baseline [ours]: ``torch.nn.GRU`` on [command, previous predicted velocity], Adam with
truncated backpropagation through time on a multi-step free-run loss.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
import torch
from torch import nn

from ..device import DeviceLike
from ..narx import (
    NARXConfig,
)

if TYPE_CHECKING:
    pass
from .base import (
    F32,
    F64,
    Callback,
    ParamLayout,
    _check_common,
    _check_ints,
    _ConfigIO,
    _is_number,
    _Network,
    _Record,
    _uniform,
    one_thread,
)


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
                loss = self._loss(net, c, w, y)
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

    def _loss(self, net: Any, c: torch.Tensor, w: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """The training loss of a batch of free-run windows: the mean squared error."""
        return torch.mean((net(c, w) - y) ** 2)

    def _keep_best(self, net: _GRUNet, records: Sequence[_Record], epoch: int, best: _Best) -> _Best:
        score = self._validation_score(net, records)
        if best[1] is None or score < best[0]:
            return score, {k: v.detach().clone() for k, v in net.state_dict().items()}, epoch
        return best
