"""RNN2, the seed paper's Elman network: Levenberg-Marquardt through time with exact forward
sensitivities of the unrolled recursion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..narx import (
    NARXConfig,
)
from ..rnn_lm import LMConfig

if TYPE_CHECKING:
    pass
from .base import (
    F64,
    ParamLayout,
    _check_common,
    _check_ints,
    _ConfigIO,
    _LMNetwork,
    _uniform,
    one_thread,
)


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
